"""The physically based scenes' conventions (docs/pbr_scenes.md), checked on a tiny Mitsuba render.

A mirror sphere under an environment map whose texels encode their own lat-long coordinates (u, v) must show,
in every pixel, the map at the camera ray reflected about the analytic sphere normal, mapped with the documented
formula u = 0.5 - atan2(y, x) / (2 pi), v = acos(z) / pi (world z up). warpgs' own lookup of that map
(``envmap_from_panorama`` + ``EnvMap.lookup``) must agree, so both tools share one orientation. The same render
checks the camera frame (the sphere where the pinhole model puts it), the depth and the normal encodings, and a
render with Mitsuba's own (y-up) env-map frame must fail the check.
"""

from __future__ import annotations

import importlib.util
import math
import os

import numpy as np
import pytest

from warpgs.data_tools.synthetic import pixel_rays, reflect_dirs

if importlib.util.find_spec("mitsuba") is None:
    pytest.skip("mitsuba is not installed (pip install '.[bench]'): the PBR scene conventions are untested",
                allow_module_level=True)  # fmt: skip

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SIZE, SUB = 32, 8  # image size; analytic sub-samples per pixel side
CAMERA_ANGLE_X = 0.6911112070083618
ENV_W, ENV_H = 256, 128
TOL_COLOUR = 0.01  # encoded (u, v) values: a half-texel shift of the map is 0.004, a 2 deg turn 0.018
TOL_DEPTH = 0.01  # world units
TOL_NORMAL_DEG = 1.0


def _load_make_pbr():
    spec = importlib.util.spec_from_file_location("make_pbr", os.path.join(ROOT, "benchmarks", "scenes", "make_pbr.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def latlong_uv(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The documented lat-long formula (Blender's): world z up, (0, 0) the top-left corner."""
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    u = (0.5 - np.arctan2(d[..., 1], d[..., 0]) / (2.0 * np.pi)) % 1.0
    v = np.arccos(np.clip(d[..., 2], -1.0, 1.0)) / np.pi
    return u, v


def encode(u, v) -> np.ndarray:
    """Smooth and periodic in u, so averaging over a pixel's footprint never crosses a seam."""
    return np.stack([0.5 + 0.5 * np.cos(2 * np.pi * u), 0.5 + 0.5 * np.sin(2 * np.pi * u), v], -1)


def uv_envmap() -> np.ndarray:
    u = (np.arange(ENV_W) + 0.5) / ENV_W
    v = (np.arange(ENV_H) + 0.5) / ENV_H
    U, V = np.meshgrid(u, v)
    return encode(U, V).astype(np.float32)


def camera() -> np.ndarray:
    """Camera-to-world (OpenGL axes) looking at the origin from above, rolled 20 deg so that a left-right or
    up-down flip of the image cannot pass."""
    eye = np.array([2.6, -2.2, 2.0])
    back = eye / np.linalg.norm(eye)
    right = np.cross(-back, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    c, s = math.cos(math.radians(20)), math.sin(math.radians(20))
    right, up = c * right + s * up, -s * right + c * up
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, up, back, eye
    return m


def analytic(c2w: np.ndarray) -> dict:
    """Per pixel over SUB x SUB rays: coverage, mean encoded reflection, its spread, mean camera z, mean normal."""
    d = pixel_rays(c2w, SIZE, SIZE, SUB).reshape(-1, 3)
    o = c2w[:3, 3]
    b = d @ o
    disc = b * b - (o @ o - 1.0)
    hit = disc > 0
    t = -b - np.sqrt(np.maximum(disc, 0.0))
    p = o + t[:, None] * d
    n = p  # unit sphere at the origin
    refl = reflect_dirs(d, n)
    enc = encode(*latlong_uv(refl))
    z = t * (d @ -c2w[:3, 2])

    def per_pixel(a):
        a = np.where(hit.reshape(-1, *([1] * (a.ndim - 1))), a, 0.0)
        return a.reshape(SIZE, SUB, SIZE, SUB, -1).sum((1, 3))

    cnt = per_pixel(hit.astype(np.float64)[:, None])[..., 0]
    safe = np.maximum(cnt, 1)[..., None]
    mean_enc = per_pixel(enc) / safe
    spread = np.sqrt(np.maximum(per_pixel(enc**2) / safe - mean_enc**2, 0.0)).max(-1)
    pole = per_pixel((np.abs(refl[:, 2]) > 0.97).astype(np.float64)[:, None])[..., 0] > 0
    return {"coverage": cnt / SUB**2, "enc": mean_enc, "spread": spread, "pole": pole, "dirs": refl, "hit": hit,
            "depth": per_pixel(z[:, None])[..., 0] / np.maximum(cnt, 1), "normal": per_pixel(n)}  # fmt: skip


@pytest.fixture(scope="module")
def pbr():
    M = _load_make_pbr()
    mi = M.import_mitsuba("llvm_ad_rgb")  # a broken LLVM fails here, it does not skip
    return M, mi


def _render(M, mi, env, c2w, envmap_to_world=None):
    objects = [dict(shape="sphere", center=[0, 0, 0], radius=1.0, bsdf=dict(type="conductor", material="none"))]
    saved = M.ENVMAP_TO_WORLD
    if envmap_to_world is not None:
        M.ENVMAP_TO_WORLD = envmap_to_world
    try:
        scene = M.build_scene(mi, objects, env, SIZE, CAMERA_ANGLE_X)
    finally:
        M.ENVMAP_TO_WORLD = saved
    return M.render_view(mi, scene, "conventions", "test", 0, c2w, passes=1)


def _checked(ref: dict, raw: np.ndarray) -> np.ndarray:
    """Pixels where the comparison is sharp: fully covered in both, footprint small, away from the poles."""
    return (ref["coverage"] == 1.0) & (raw[..., 3] > 0.999) & (ref["spread"] < 0.05) & ~ref["pole"]


def _colour_error(ref, raw, mask) -> float:
    rgb = raw[..., :3] / np.maximum(raw[..., 3:4], 1e-6)
    return float(np.abs(rgb - ref["enc"])[mask].max())


def test_mitsuba_mirror_sphere_matches_documented_conventions(pbr):
    M, mi = pbr
    env, c2w = uv_envmap(), camera()
    ref = analytic(c2w)
    raw = _render(M, mi, env, c2w)

    # camera frame: the sphere covers exactly the pixels the pinhole model says (edges may differ by sampling)
    alpha = raw[..., 3]
    assert np.abs(alpha - ref["coverage"]).max() < 0.2, "sphere not where the OpenGL camera-to-world puts it"
    ii, jj = np.mgrid[0:SIZE, 0:SIZE]
    shift = [float((w * alpha).sum() / alpha.sum() - (w * ref["coverage"]).sum() / ref["coverage"].sum()) for w in (ii, jj)]
    assert np.abs(shift).max() < 0.05, f"the sphere's centroid is off by {shift} pixels (pixel-centre convention)"

    mask = _checked(ref, raw)
    assert mask.sum() >= 200, f"only {mask.sum()} pixels usable: the test scene lost its resolution"
    err = _colour_error(ref, raw, mask)
    assert err < TOL_COLOUR, f"mirror reflection differs from the documented lat-long formula by {err:.3f}"

    # the dataset encodings: depth = camera z, normals = world-space unit normals * 0.5 + 0.5 (16-bit)
    out = M.decode(raw, c2w)
    full = (ref["coverage"] == 1.0) & (out["rgba8"][..., 3] == 255)
    dz = np.abs(out["depth"] - ref["depth"])[full].max()
    assert dz < TOL_DEPTH, f"depth differs from the analytic camera z by {dz:.4f}"
    assert np.all(out["depth"][out["rgba8"][..., 3] == 0] == 0)
    n = out["normal16"].astype(np.float64) / 65535.0 * 2.0 - 1.0
    n_ref = ref["normal"] / np.linalg.norm(ref["normal"], axis=-1, keepdims=True).clip(1e-12)
    ang = np.degrees(np.arccos(np.clip(np.sum(n * n_ref, -1), -1, 1)))[full].max()
    assert ang < TOL_NORMAL_DEG, f"normals differ from the analytic ones by up to {ang:.2f} deg"
    assert np.all(out["normal16"][out["rgba8"][..., 3] == 0] == 0)


def test_warpgs_envmap_lookup_agrees_with_mitsuba(pbr, tmp_path):
    from warpgs.data_tools.envmaps import envmap_from_panorama
    from warpgs.data_tools.exr import write_exr

    M, mi = pbr
    env, c2w = uv_envmap(), camera()
    path = str(tmp_path / "uv.exr")
    write_exr(path, env)
    cube = envmap_from_panorama(path, resolution=128)
    ref = analytic(c2w)
    raw = _render(M, mi, env, c2w)
    looked = np.zeros((len(ref["dirs"]), 3))
    looked[ref["hit"]] = cube.lookup(ref["dirs"][ref["hit"]])
    ours = looked.reshape(SIZE, SUB, SIZE, SUB, 3).sum((1, 3)) / SUB**2
    mask = _checked(ref, raw)
    rgb = raw[..., :3] / np.maximum(raw[..., 3:4], 1e-6)
    err = float(np.abs(ours - rgb)[mask].max())
    assert err < TOL_COLOUR, f"warpgs' lookup of envmap_gt.exr and Mitsuba's differ by {err:.3f}"


def test_wrong_envmap_frame_is_detected(pbr):
    """Mitsuba's own y-up env-map frame (identity to_world) must fail the same check: the test can fail."""
    M, mi = pbr
    env, c2w = uv_envmap(), camera()
    ref = analytic(c2w)
    raw = _render(M, mi, env, c2w, envmap_to_world=np.eye(4))
    assert _colour_error(ref, raw, _checked(ref, raw)) > 10 * TOL_COLOUR
