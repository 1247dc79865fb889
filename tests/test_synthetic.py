"""Built-in synthetic scenes (warpgs.data_tools.synthetic): files, formats, geometry, and the shading model
recomputed independently (float64 numpy: own rays, ray-sphere, bilinear lat-long lookup of envmap_gt.exr)."""

from __future__ import annotations

import json
import math
import os

import cv2
import numpy as np
import pytest

from warpgs.data_tools import synthetic
from warpgs.data_tools.exr import read_exr

W_R, H_R, NTR_R, NTE_R = 24, 24, 4, 3  # reflective scene
W_D, H_D, NTR_D, NTE_D = 32, 32, 2, 6  # diffuse scene (more test views: the box must be seen twice)


@pytest.fixture(scope="module")
def refl(tmp_path_factory):
    return synthetic.generate(str(tmp_path_factory.mktemp("refl")), "reflective", W_R, H_R, NTR_R, NTE_R, seed=3)


@pytest.fixture(scope="module")
def diffuse(tmp_path_factory):
    return synthetic.generate(str(tmp_path_factory.mktemp("diff")), "diffuse", W_D, H_D, NTR_D, NTE_D, seed=5)


# --------------------------------------------------------------------------- independent helpers
def read_rgba(path):
    a = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    assert a is not None, path
    return a[..., [2, 1, 0, 3]]


def read_normal(path):
    n = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    assert n is not None, path
    return n[..., ::-1]


def normal_vectors(n16):
    """uint16 RGB -> float64 normals (0 stays as background, reported separately)."""
    return n16.astype(np.float64) / 65535.0 * 2.0 - 1.0


def load(out, split):
    with open(os.path.join(out, f"transforms_{split}.json")) as f:
        return json.load(f)


def subsample_rays(c2w, W, H, angle_x, rows, cols, ss=3):
    """Unit world rays of the ss x ss sub-samples of pixels (rows, cols): [P, ss*ss, 3]; OpenGL camera."""
    f = 0.5 * W / math.tan(0.5 * angle_x)
    off = (np.arange(ss) + 0.5) / ss
    oy, ox = np.meshgrid(off, off, indexing="ij")
    u = np.asarray(cols)[:, None] + ox.reshape(1, -1)
    v = np.asarray(rows)[:, None] + oy.reshape(1, -1)
    dcam = np.stack([(u - 0.5 * W) / f, -(v - 0.5 * H) / f, -np.ones_like(u)], -1)
    d = dcam @ np.asarray(c2w)[:3, :3].T
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def ray_sphere(o, d, c, r):
    """Nearest positive hit distance (nan on a miss)."""
    oc = o - c
    b = d @ oc
    disc = b * b - (oc @ oc - r * r)
    with np.errstate(invalid="ignore"):
        return -b - np.sqrt(disc)


def latlong_bilinear(img, dirs):
    """Blender lat-long lookup (u = 0.5 - atan2(y, x) / 2pi, v = acos(z) / pi), bilinear, wrap in u, clamp v."""
    H, W = img.shape[:2]
    d = dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)
    u = (0.5 - np.arctan2(d[..., 1], d[..., 0]) / (2 * np.pi)) % 1.0
    v = np.arccos(np.clip(d[..., 2], -1, 1)) / np.pi
    x, y = u * W - 0.5, v * H - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    xa, xb = x0 % W, (x0 + 1) % W
    ya, yb = np.clip(y0, 0, H - 1), np.clip(y0 + 1, 0, H - 1)
    im = img.astype(np.float64)
    return (1 - fy) * ((1 - fx) * im[ya, xa] + fx * im[ya, xb]) + fy * ((1 - fx) * im[yb, xa] + fx * im[yb, xb])


def project(c2w, W, H, angle_x, p):
    """Pixel (col, row) floats of world point p."""
    f = 0.5 * W / math.tan(0.5 * angle_x)
    c2w = np.asarray(c2w)
    q = c2w[:3, :3].T @ (np.asarray(p) - c2w[:3, 3])  # OpenGL camera coords, -z forward
    return 0.5 * W + f * q[0] / -q[2], 0.5 * H - f * q[1] / -q[2]


def sphere_of(scene):
    return next(o for o in scene["objects"] if o["type"] == "sphere")


# --------------------------------------------------------------------------- files and formats
def test_files_and_json(refl):
    for name in ("transforms_train.json", "transforms_val.json", "transforms_test.json", "envmap_gt.exr",
                 "scene.json"):  # fmt: skip
        assert os.path.isfile(os.path.join(refl, name)), name
    tr, va, te = load(refl, "train"), load(refl, "val"), load(refl, "test")
    assert len(tr["frames"]) == NTR_R and len(te["frames"]) == NTE_R and va == te
    angles = set()
    for split, js in (("train", tr), ("test", te)):
        assert abs(js["camera_angle_x"] - 0.6911112070083618) < 1e-12
        for i, fr in enumerate(js["frames"]):
            assert fr["file_path"] == f"./{split}/r_{i}"
            assert os.path.isfile(os.path.join(refl, split, f"r_{i}.png"))
            if split == "test":
                assert os.path.isfile(os.path.join(refl, split, f"r_{i}_normal.png"))
            M = np.asarray(fr["transform_matrix"])
            assert M.shape == (4, 4) and np.allclose(M[3], [0, 0, 0, 1])
            R, eye = M[:3, :3], M[:3, 3]
            assert np.allclose(R @ R.T, np.eye(3), atol=1e-9) and abs(np.linalg.det(R) - 1) < 1e-9
            assert abs(np.linalg.norm(eye) - 4.0) < 1e-9
            # Blender/OpenGL: the camera looks along -z, so +z (backward) points from the origin to the camera
            assert np.allclose(R[:, 2], eye / np.linalg.norm(eye), atol=1e-9)
            assert R[2, 1] > 0  # camera up has a positive world-z component (z-up world, no roll)
            angles.add(tuple(np.round(eye, 6)))
    assert len(angles) == NTR_R + NTE_R, "train and test cameras must be distinct"
    scene = json.load(open(os.path.join(refl, "scene.json")))
    assert scene["scene"] == "reflective" and scene["width"] == W_R
    strengths = {o["type"]: o["strength"] for o in scene["objects"]}
    assert strengths == {"sphere": 0.9, "torus": 0.5, "box": 0.0}
    for o in scene["objects"]:  # everything inside [-1.2, 1.2]^3
        c = np.asarray(o["center"])
        if o["type"] == "sphere":
            ext = np.full(3, o["radius"])
        elif o["type"] == "torus":  # the core circle's extent along each world axis, plus the tube
            axis = np.asarray(o["rotation"])[:, 2]
            ext = o["major_radius"] * np.sqrt(1.0 - axis**2) + o["minor_radius"]
        else:
            ext = np.abs(np.asarray(o["rotation"])) @ np.asarray(o["half_extents"])
        assert np.all(np.abs(c) + ext <= 1.2), o["name"]


def test_png_formats(refl):
    for split, n in (("train", NTR_R), ("test", NTE_R)):
        for i in range(n):
            a = cv2.imread(os.path.join(refl, split, f"r_{i}.png"), cv2.IMREAD_UNCHANGED)
            assert a.dtype == np.uint8 and a.shape == (H_R, W_R, 4)
            if split == "test":
                nm = cv2.imread(os.path.join(refl, split, f"r_{i}_normal.png"), cv2.IMREAD_UNCHANGED)
                assert nm.dtype == np.uint16 and nm.shape == (H_R, W_R, 3)
    env = read_exr(os.path.join(refl, "envmap_gt.exr"))
    assert env.shape == (256, 512, 3) and env.min() >= 0 and env.max() <= 1 + 1e-6


def test_alpha_corners_and_centre(refl):
    for split, n in (("train", NTR_R), ("test", NTE_R)):
        for i in range(n):
            a = read_rgba(os.path.join(refl, split, f"r_{i}.png"))[..., 3]
            for r, c in ((0, 0), (0, -1), (-1, 0), (-1, -1)):
                assert a[r, c] == 0
            assert a[H_R // 2, W_R // 2] == 255 and a[H_R // 2 - 1, W_R // 2 - 1] == 255  # the sphere
            assert 0 < (a == 255).mean() < 0.8 and (a == 0).mean() > 0.2
            assert np.any((a > 0) & (a < 255)), "edges must be antialiased"


def test_normals_unit_and_sphere_centre(refl):
    scene = json.load(open(os.path.join(refl, "scene.json")))
    sph = sphere_of(scene)
    tor = next(o for o in scene["objects"] if o["type"] == "torus")
    assert np.allclose(tor["center"], sph["center"])
    te = load(refl, "test")
    checked = 0
    for i, fr in enumerate(te["frames"]):
        a = read_rgba(os.path.join(refl, "test", f"r_{i}.png"))[..., 3]
        n16 = read_normal(os.path.join(refl, "test", f"r_{i}_normal.png"))
        assert np.all(n16[a == 0] == 0), "background normals must be 0"
        n = normal_vectors(n16)
        length = np.linalg.norm(n, axis=-1)
        assert np.all(np.abs(length[a == 255] - 1.0) < 1e-3)
        # sphere's projected centre: the normal of the ray through that pixel's centre (3x3 mean: tolerance).
        # The ring (same centre) can cover it only if R |cos(view, ring axis)| < r: skip such views.
        M = np.asarray(fr["transform_matrix"])
        v = (M[:3, 3] - np.asarray(sph["center"])) / np.linalg.norm(M[:3, 3] - np.asarray(sph["center"]))
        if tor["major_radius"] * abs(v @ np.asarray(tor["rotation"])[:, 2]) < 1.5 * tor["minor_radius"]:
            continue
        checked += 1
        col, row = (int(v) for v in project(M, W_R, H_R, te["camera_angle_x"], sph["center"]))
        d = subsample_rays(M, W_R, H_R, te["camera_angle_x"], [row], [col], ss=1)[0, 0]
        t = ray_sphere(M[:3, 3], d, np.asarray(sph["center"]), sph["radius"])
        n_true = (M[:3, 3] + t * d - np.asarray(sph["center"])) / sph["radius"]
        assert np.linalg.norm(n[row, col] - n_true) < 0.02, (i, n[row, col], n_true)
    assert checked >= 1


def _sphere_pixels(out, W, H, ss=3):
    """Per test view: pixels whose ss x ss sub-rays all hit the sphere and whose stored normal equals the
    analytic mean normal (so nothing occludes it), with the independently computed (d, n) of the sub-rays."""
    scene = json.load(open(os.path.join(out, "scene.json")))
    sph = sphere_of(scene)
    c = np.asarray(sph["center"])
    te = load(out, "test")
    rows, cols = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    rows, cols = rows.ravel(), cols.ravel()
    res = []
    for i, fr in enumerate(te["frames"]):
        M = np.asarray(fr["transform_matrix"])
        d = subsample_rays(M, W, H, te["camera_angle_x"], rows, cols, ss)
        t = ray_sphere(M[:3, 3], d, c, sph["radius"])
        full = np.all(np.isfinite(t), axis=1)
        nrm = (M[:3, 3] + np.nan_to_num(t)[..., None] * d - c) / sph["radius"]
        nmean = nrm.sum(1)
        nmean /= np.maximum(np.linalg.norm(nmean, axis=-1, keepdims=True), 1e-12)
        stored = normal_vectors(read_normal(os.path.join(out, "test", f"r_{i}_normal.png"))).reshape(-1, 3)
        rgba = read_rgba(os.path.join(out, "test", f"r_{i}.png")).reshape(-1, 4)
        ok = full & (np.linalg.norm(stored - nmean, axis=-1) < 2e-3) & (rgba[:, 3] == 255)
        res.append(dict(full=full, ok=ok, d=d[ok], n=nrm[ok], rgb=rgba[ok, :3] / 255.0, sphere=sph, scene=scene))
    return res


def _paper_colour(scene, sph, d, n, env):
    light = np.asarray(scene["light_dir"])
    base = np.asarray(sph["albedo"]) * (scene["ambient"] + scene["diffuse"] * np.maximum(n @ light, 0.0))[..., None]
    refl = d - 2.0 * np.sum(d * n, -1, keepdims=True) * n
    r = sph["strength"]
    return ((1 - r) * base + r * latlong_bilinear(env, refl)).mean(-2)  # mean over the sub-rays


def test_mirror_sphere_matches_paper_model(refl):
    """(1 - r) base + r E(reflect(d, n)) per sub-ray, averaged, vs the stored 8-bit colour. E here is a bilinear
    lookup of the 512x256 GT EXR (itself sampled from the 64^2 cube map the generator used): tolerance
    0.5/255 quantisation + the lat-long vs cube resampling difference: 0.02 per channel (max; measured up to
    0.014 over 10 views at 96x96) and 0.003 (mean; measured 0.001, mostly the 8-bit rounding)."""
    env = read_exr(os.path.join(refl, "envmap_gt.exr"))
    views = _sphere_pixels(refl, W_R, H_R)
    n_ok = sum(int(v["ok"].sum()) for v in views)
    n_full = sum(int(v["full"].sum()) for v in views)
    assert n_ok >= 0.5 * n_full and n_ok > 20, (n_ok, n_full)
    errs = []
    for v in views:
        expect = _paper_colour(v["scene"], v["sphere"], v["d"], v["n"], env)
        errs.append(np.abs(expect - v["rgb"]).ravel())
    err = np.concatenate(errs)
    assert err.max() < 0.02 and err.mean() < 0.003, (err.max(), err.mean())
    # the test has power: without the reflection term (r = 0) the prediction is far off
    errs0 = [np.abs(_paper_colour(v["scene"], dict(v["sphere"], strength=0.0), v["d"], v["n"], env) - v["rgb"])
             for v in views]  # fmt: skip
    assert np.concatenate([e.ravel() for e in errs0]).mean() > 0.05


def test_procedural_envmap_and_cube_lookup(tmp_path):
    """envmap="procedural": the GT EXR is the cube map of the procedural sky; the generator's E (the warpgs cube
    map) agrees with a bilinear lookup of the GT EXR on the mirror sphere (same tolerance as above)."""
    out = synthetic.generate(str(tmp_path / "p"), "reflective", 20, 20, 1, 2, seed=1, envmap="procedural")
    env = read_exr(os.path.join(out, "envmap_gt.exr"))
    src = synthetic.procedural_envmap(256)
    assert np.abs(env - src).mean() < 0.01
    assert json.load(open(os.path.join(out, "scene.json")))["envmap"]["source"] == "procedural"
    views = _sphere_pixels(out, 20, 20)
    err = np.concatenate([np.abs(_paper_colour(v["scene"], v["sphere"], v["d"], v["n"], env) - v["rgb"]).ravel()
                          for v in views])  # fmt: skip
    assert err.size > 30 and err.max() < 0.02 and err.mean() < 0.003


def test_envmap_array_and_path(tmp_path):
    sky = np.zeros((32, 64, 3), np.float32)
    sky[:16] = (0.2, 0.4, 0.9)
    sky[16:] = (0.3, 0.2, 0.1)
    out = synthetic.generate(str(tmp_path / "a"), "reflective", 12, 12, 1, 1, envmap=sky)
    env = read_exr(os.path.join(out, "envmap_gt.exr"))
    assert np.allclose(env[5], (0.2, 0.4, 0.9), atol=1e-5) and np.allclose(env[-5], (0.3, 0.2, 0.1), atol=1e-5)
    # an HDR path goes through the LDR rule
    hdr = sky * 10.0
    from warpgs.data_tools.exr import write_exr

    write_exr(str(tmp_path / "sky.exr"), hdr)
    ldr, _ = synthetic.load_envmap_source(str(tmp_path / "sky.exr"))
    assert np.allclose(ldr, synthetic.hdr_to_ldr(hdr))


def test_ldr_rule_and_asset():
    rng = np.random.default_rng(0)
    hdr = np.exp(rng.normal(0, 2, (64, 128, 3))).astype(np.float32)
    ldr = synthetic.hdr_to_ldr(hdr, size=None)
    lum = hdr.astype(np.float64) @ [0.2126, 0.7152, 0.0722]
    s = 0.5 / np.percentile(lum, 90)
    assert np.allclose(ldr, np.clip(hdr * s, 0, 1), atol=1e-6)
    img, source = synthetic.load_envmap_source(None)
    assert img.shape == (128, 256, 3) and img.dtype == np.float32 and "sunrise" in source
    assert img.min() >= 0 and img.max() == 1.0
    assert abs(np.percentile(img @ [0.2126, 0.7152, 0.0722], 90) - 0.5) < 0.01
    assert os.path.getsize(os.path.join(synthetic.ASSET_DIR, synthetic.SUNRISE_ASSET)) < 300_000


def test_determinism(tmp_path):
    a = synthetic.generate(str(tmp_path / "a"), "reflective", 16, 16, 2, 1, seed=7)
    b = synthetic.generate(str(tmp_path / "b"), "reflective", 16, 16, 2, 1, seed=7)
    c = synthetic.generate(str(tmp_path / "c"), "reflective", 16, 16, 2, 1, seed=8)
    files = sorted(os.path.relpath(os.path.join(r, f), a) for r, _, fs in os.walk(a) for f in fs)
    assert len(files) == 3 + 2 + 2 + 2 + 1  # 3 json, 2 env map files, 2 train, 1 test + 1 normal, scene.json
    for f in files:
        with open(os.path.join(a, f), "rb") as fa, open(os.path.join(b, f), "rb") as fb:
            assert fa.read() == fb.read(), f
    assert load(a, "train") != load(c, "train")


def test_diffuse_scene_is_view_independent(diffuse):
    """Every strength is 0; colour = albedo * (0.35 + 0.65 max(n.l, 0)) depends on the surface point only:
    (1) the centre of a box face seen from two views has the same colour (8-bit, +-1);
    (2) on the sphere, colour = f(normal) in every view (tolerance 0.01: 3x3-mean shading vs mean normal)."""
    scene = json.load(open(os.path.join(diffuse, "scene.json")))
    assert all(o["strength"] == 0.0 for o in scene["objects"])
    te = load(diffuse, "test")
    box = next(o for o in scene["objects"] if o["type"] == "box")
    R, c, h = np.asarray(box["rotation"]), np.asarray(box["center"]), np.asarray(box["half_extents"])
    seen = {}
    for i, fr in enumerate(te["frames"]):
        M = np.asarray(fr["transform_matrix"])
        rgba = read_rgba(os.path.join(diffuse, "test", f"r_{i}.png"))
        nmap = normal_vectors(read_normal(os.path.join(diffuse, "test", f"r_{i}_normal.png")))
        for ax in range(3):
            for sgn in (-1, 1):
                fn = sgn * R[:, ax]
                p = c + sgn * h[ax] * R[:, ax]
                if np.dot(M[:3, 3] - p, fn) <= 0:
                    continue
                col, row = (int(v) for v in project(M, W_D, H_D, te["camera_angle_x"], p))
                if not (1 <= row < H_D - 1 and 1 <= col < W_D - 1):
                    continue
                nb = nmap[row - 1:row + 2, col - 1:col + 2]
                if np.all(np.linalg.norm(nb - fn, axis=-1) < 2e-3) and rgba[row, col, 3] == 255:
                    seen.setdefault((ax, sgn), []).append(rgba[row, col, :3].astype(int))
    pairs = [v for v in seen.values() if len(v) >= 2]
    assert pairs, f"no box face seen unoccluded from two test views: {seen}"
    for v in pairs:
        assert np.abs(np.asarray(v) - v[0]).max() <= 1, v
    # sphere: the colour is a function of the normal alone
    env = read_exr(os.path.join(diffuse, "envmap_gt.exr"))
    views = _sphere_pixels(diffuse, W_D, H_D)
    assert sum(int(v["ok"].sum()) for v in views) > 50
    for v in views:
        expect = _paper_colour(scene, v["sphere"], v["d"], v["n"], env)
        assert np.abs(expect - v["rgb"]).max() < 0.01


def test_trace_against_brute_force_quartic():
    """The torus hit of warpgs' generator vs np.roots of the ray-torus quartic, per ray, on one view."""
    objs = synthetic.scene_objects()
    tor = next(o for o in objs if o["type"] == "torus")
    _, test = synthetic.camera_poses(1, 1, seed=2)
    M = test[0]
    d = synthetic.pixel_rays(M, 20, 20).reshape(-1, 3)
    t, _ = synthetic._hit_torus(M[:3, 3], d, tor)
    Rot, c = np.asarray(tor["rotation"]), np.asarray(tor["center"])
    Rm, rm = tor["major_radius"], tor["minor_radius"]
    o = Rot.T @ (M[:3, 3] - c)
    ref = np.full(len(d), np.inf)
    for i, dd in enumerate(d @ Rot):
        A = np.array([1.0, 2 * o @ dd, o @ o + Rm * Rm - rm * rm])
        xy = np.array([dd[0] ** 2 + dd[1] ** 2, 2 * (o[0] * dd[0] + o[1] * dd[1]), o[0] ** 2 + o[1] ** 2])
        roots = np.roots(np.polymul(A, A) - np.concatenate([[0, 0], 4 * Rm * Rm * xy]))
        real = roots[(np.abs(roots.imag) < 1e-7) & (roots.real > 0)].real
        if real.size:
            ref[i] = real.min()
    hit = np.isfinite(ref)
    assert hit.sum() > 50
    assert np.array_equal(np.isfinite(t), hit)
    assert np.abs(t[hit] - ref[hit]).max() < 1e-8


def test_orbit_cameras_walk_around_the_objects():
    """cameras="orbit": one turn, evenly spaced, looking at the origin from radius 4, elevations 20-40 degrees,
    test views half-way between train views."""
    train, test = synthetic.camera_poses(24, 4, seed=3, layout="orbit")
    eyes = np.array([m[:3, 3] for m in train])
    assert np.allclose(np.linalg.norm(eyes, axis=1), synthetic.CAMERA_RADIUS)
    elev = np.degrees(np.arcsin(eyes[:, 2] / synthetic.CAMERA_RADIUS))
    assert elev.min() >= 20.0 - 1e-9 and elev.max() <= 40.0 + 1e-9
    az = np.unwrap(np.arctan2(eyes[:, 1], eyes[:, 0]))
    assert np.allclose(np.diff(az), 2 * np.pi / 24)
    for m in train + test:  # looking at the origin (Blender camera: -z forward)
        assert np.allclose(-m[:3, 2], -m[:3, 3] / np.linalg.norm(m[:3, 3]))
    az_te = np.arctan2([m[1, 3] for m in test], [m[0, 3] for m in test])
    gap = np.angle(np.exp(1j * (az_te[:, None] - az[None, :])))
    assert np.allclose(np.abs(gap).min(axis=1), np.pi / 24)


def test_textured_scene(tmp_path):
    """textured=True: every pixel is covered (floor and walls), the objects' albedo carries the texture (a box
    face is no longer one colour), the floor faces up; supersample=1 renders one ray a pixel."""
    out = synthetic.generate(str(tmp_path / "t"), "diffuse", 48, 48, 2, 1, seed=2, textured=True, cameras="orbit",
                             supersample=1)  # fmt: skip
    rgba = cv2.imread(os.path.join(out, "train", "r_0.png"), cv2.IMREAD_UNCHANGED)
    assert rgba.shape == (48, 48, 4) and (rgba[..., 3] == 255).all()
    meta = json.load(open(os.path.join(out, "scene.json")))
    assert meta["textured"] and meta["supersample"] == 1
    objs = synthetic.scene_objects("diffuse")
    c2w = synthetic.camera_poses(2, 1, 2, "orbit")[0][0]
    look = synthetic._EnvLookup(synthetic.load_envmap_source(None)[0])
    plain, _, _ = synthetic.render_view(c2w, 48, 48, objs, look, ss=1)
    tex, alpha, nrm = synthetic.render_view(c2w, 48, 48, objs, look, ss=1, textured=True)
    assert (alpha == 1).all()
    d = synthetic.pixel_rays(c2w, 48, 48, 1).reshape(-1, 3)
    _, k, _ = synthetic.trace(c2w[:3, 3], d, objs)
    box = (k == 2).reshape(48, 48)
    assert box.sum() > 20
    def colours(img):
        return len(np.unique(np.round(img[box], 6), axis=0))

    assert colours(plain) <= 3 and colours(tex) > 10  # one colour per visible face, against a texture
    floor = ~(k >= 0).reshape(48, 48) & (nrm[..., 2] > 0.99)
    assert floor.sum() > 50  # the cameras look down at the floor


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError):
        synthetic.generate(str(tmp_path / "x"), scene="glossy")
    with pytest.raises(ValueError):
        synthetic.generate(str(tmp_path / "x"), width=0)
