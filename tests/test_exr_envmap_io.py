"""EXR/panorama I/O and env-map import/export (data_tools)."""

import os

import numpy as np
import pytest

from warpgs.data_tools.envmaps import envmap_from_panorama, save_envmap
from warpgs.data_tools.exr import ImageReadError, read_exr, read_panorama, write_exr
from warpgs.envmap import EnvMap

SHARED_ENVMAPS = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "envmaps")


def test_exr_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    img = (rng.uniform(0, 4e4, (16, 32, 3)) ** rng.uniform(0, 1, (16, 32, 3))).astype(np.float32)
    p = str(tmp_path / "x.exr")
    write_exr(p, img)
    np.testing.assert_array_equal(read_exr(p), img)  # float32, lossless
    assert [f for f in os.listdir(tmp_path)] == ["x.exr"], "no temp file left behind"


def test_bad_files_give_clear_errors(tmp_path):
    bad = tmp_path / "bad.exr"
    bad.write_bytes(b"not an exr")
    with pytest.raises(ImageReadError, match="not a readable EXR"):
        read_exr(str(bad))
    with pytest.raises(ImageReadError, match="no such file"):
        read_panorama(str(tmp_path / "missing.hdr"))
    square = tmp_path / "sq.exr"
    write_exr(str(square), np.zeros((8, 8, 3), np.float32))
    with pytest.raises(ImageReadError, match="twice as wide"):
        read_panorama(str(square))


def test_panorama_to_envmap_and_back(tmp_path):
    """A smooth panorama -> cube map -> panorama again, within a stated error; files written atomically."""
    H = 64
    th = np.pi * (np.arange(H) + 0.5) / H
    ph = np.pi - 2 * np.pi * (np.arange(2 * H) + 0.5) / (2 * H)
    th, ph = np.meshgrid(th, ph, indexing="ij")
    d = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1)
    pano = (0.5 + 0.3 * d[..., [0, 1, 2]] * np.array([1.0, -1.0, 1.0])).astype(np.float32)
    p = str(tmp_path / "pano.exr")
    write_exr(p, pano)
    env = envmap_from_panorama(p, resolution=32)
    exr_path, png_path = save_envmap(env, str(tmp_path / "learned"), height=H)
    back = read_exr(exr_path)
    assert back.shape == pano.shape and os.path.getsize(png_path) > 0
    assert np.abs(back - pano).max() < 0.02, np.abs(back - pano).max()


@pytest.mark.skipif(not os.path.isdir(SHARED_ENVMAPS), reason="shared CC0 env maps not beside the checkout")
def test_shared_hdr_envmap_loads():
    env = envmap_from_panorama(os.path.join(SHARED_ENVMAPS, "sunrise.exr"), resolution=16, exposure=0.5)
    v = env.values()
    assert v.shape == (6, 16, 16, 3) and np.all(np.isfinite(v)) and 0.0 <= v.min() and v.max() <= 1.0
    assert isinstance(env, EnvMap)
