"""Every temp-file-and-rename writer leaves its file with the permissions the umask gives, and no temp file."""

import os
import stat

import numpy as np
import pytest

from warpgs import checkpoint as ckpt
from warpgs.atomic import atomic_open, file_mode
from warpgs.data_tools.envmaps import save_envmap
from warpgs.data_tools.exr import write_exr
from warpgs.data_tools.ply import write_ply
from warpgs.data_tools.writers import write_mp4, write_png
from warpgs.envmap import EnvMap
from warpgs.runner import write_json_atomic


@pytest.fixture(params=[0o022, 0o027])
def umask(request):
    old = os.umask(request.param)
    yield request.param
    os.umask(old)


def _params(n=4):
    rng = np.random.default_rng(0)
    return dict(means=rng.normal(size=(n, 3)).astype(np.float32), quats=np.tile([1.0, 0, 0, 0], (n, 1)).astype(np.float32),
                log_scales=np.full((n, 3), -3.0, np.float32), opacity_logits=np.zeros(n, np.float32),
                sh=np.zeros((n, 1, 3), np.float32), refl_logits=np.zeros(n, np.float32))  # fmt: skip


def test_every_writer_honours_the_umask(tmp_path, umask):
    want = 0o666 & ~umask
    assert file_mode() == want
    img = np.full((8, 8, 3), 0.5, np.float32)
    env = EnvMap.from_values(np.full((6, 4, 4, 3), 0.5, np.float32), activation="identity")
    write_json_atomic(str(tmp_path / "a.json"), {"x": 1})
    ckpt.save(str(tmp_path / "ckpt_00000001.npz"), {"a": 1}, {"x": np.zeros(3)})
    write_png(str(tmp_path / "a.png"), img)
    write_mp4(str(tmp_path / "a.mp4"), [img, img])
    write_exr(str(tmp_path / "a.exr"), img)
    save_envmap(env, str(tmp_path / "env"), height=8)
    write_ply(str(tmp_path / "s.ply"), _params(), envmap=env, latlong_height=8)
    names = sorted(os.listdir(tmp_path))
    assert names == sorted(["a.json", "ckpt_00000001.npz", "a.png", "a.mp4", "a.exr", "env.exr", "env.png", "s.ply",
                            "s.envmap.exr", "s.envmap_latlong.exr", "s.envmap_latlong.png"])  # fmt: skip
    for n in names:
        assert stat.S_IMODE(os.stat(tmp_path / n).st_mode) == want, n


def test_generated_scene_honours_the_umask(tmp_path, umask):
    from warpgs.data_tools.synthetic import generate

    out = generate(str(tmp_path / "s"), "diffuse", width=8, height=8, n_train=2, n_test=1)
    want = 0o666 & ~umask
    for root, _, files in os.walk(out):
        for n in files:
            assert stat.S_IMODE(os.stat(os.path.join(root, n)).st_mode) == want, n


def test_a_failed_write_leaves_the_old_file_and_no_temp(tmp_path):
    path = tmp_path / "x.json"
    path.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_open(str(path)) as f:
            f.write("new, half")
            raise RuntimeError("disk on fire")
    assert path.read_text() == "old" and os.listdir(tmp_path) == ["x.json"]
