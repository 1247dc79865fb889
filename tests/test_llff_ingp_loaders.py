"""LLFF (data_tools/llff.py) and instant-ngp (data_tools/ingp.py) loaders, and the random frustum init
(data_tools/frustum_init.py).

Fixtures are written here, into a temporary folder: the built-in reflective scene (48 x 40, 8 train + 2 test
views, :func:`warpgs.data_tools.synthetic.generate`) loaded with the Blender loader (background black) is the
reference; its cameras and images are re-written as

* LLFF: ``poses_bounds.npy`` built directly from the Blender ``transform_matrix`` (LLFF's column order: down,
  right, back, centre, [H, W, focal]), ``images/`` (8-bit RGB, composited onto black), ``masks/`` (the alpha),
  ``images_2/`` + ``masks_2/`` (INTER_AREA to 24 x 20);
* ingp "pinhole": per-frame ``fl_x fl_y cx cy w h``, the original RGBA PNGs (the loader composites onto black);
* ingp "angle": only a global ``camera_angle_x`` (no w/h, no fl_x): the fallback path;
* ingp "distorted": global intrinsics with ``k1 k2 p1 p2``; the images (16-bit RGB) and masks are distorted
  here: OpenCV's iterative ``undistortPoints(Iter)`` (run to convergence, checked against the Brown-Conrady
  formula in numpy) gives each distorted pixel's source point, then a bilinear remap; the loader (which uses
  ``initUndistortRectifyMap``, the forward model) has to invert it.

Every view is named ``<split>_r_<i>`` (the Blender scene has ``train/r_0`` and ``test/r_0``); loaders sort by
name and split every 8th, so views are compared by name.
"""

from __future__ import annotations

import json
import os
import shutil

import cv2
import numpy as np
import pytest

from warpgs.data_tools import synthetic
from warpgs.data_tools.blender import load_blender
from warpgs.data_tools.frustum_init import frustum_init, visible_counts
from warpgs.data_tools.ingp import load_ingp
from warpgs.data_tools.llff import llff_to_c2w, load_llff, viewmat_to_llff
from warpgs.data_tools.loaders import detect_format, load_dataset
from warpgs.dataset import DatasetError

W, H = 48, 40
POSE_TOL = 1e-5  # poses and intrinsics (the spec)
Q8 = 0.5 / 255 + 1e-6  # one 8-bit re-quantisation
DIST = (-0.50, 0.12, 0.004, -0.003)  # k1, k2, p1, p2: 3.3 px at the corners of 48 x 40 (f = 66.7), 2.1 inside
MARGIN = 3  # px: the border excluded from the undistorted-image comparisons
# Undistorted scene images vs the originals, interior, all views pooled. The fixture resamples twice (distort
# here, undistort in the loader, both bilinear) a 48 x 40 image whose objects have 1-pixel hard edges, so
# per-pixel errors at edges are large whatever the geometry. Measured: mean 0.014, p99 0.12, max 0.30 (not
# undistorting at all: mean 0.016, p99 0.20). Blurred (Gaussian sigma 1.5 px, which removes resampling error
# but keeps pixel misplacement): max 0.039 (not undistorting: 0.14). Alpha (masks): mean 0.028.
UNDIST_MEAN_TOL, UNDIST_P99_TOL, UNDIST_MAX_TOL = 0.02, 0.16, 0.4
UNDIST_BLUR_SIGMA, UNDIST_BLUR_MAX_TOL = 1.5, 0.06
UNDIST_ALPHA_MEAN_TOL = 0.04
# A smooth pattern distorted analytically, one bilinear remap in the loader: measured max 0.003 (a half-pixel
# error in the principal point would give 0.020)
PATTERN_MAX_TOL = 5e-3
BOUNDS = (2.5, 6.0)  # LLFF near/far written for every view (the objects are at depths ~4 +- 1.2: loose, as LLFF's)
SCENE_HALF = 1.2  # the objects lie in [-1.2, 1.2]^3
FAST = dict(init_points=3000)  # fewer random points where the test is not about them


# --------------------------------------------------------------------------- fixture writers
def _write(path, img) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    if img.ndim == 3:
        img = img[..., [2, 1, 0, 3]] if img.shape[2] == 4 else img[..., ::-1]
    assert cv2.imwrite(str(path), np.ascontiguousarray(img))


def _u8(a):
    return np.round(np.clip(a, 0, 1) * 255).astype(np.uint8)


def _u16(a):
    return np.round(np.clip(a, 0, 1) * 65535).astype(np.uint16)


def _opencv_K(K):
    Kc = np.array(K, np.float64)
    Kc[0, 2] -= 0.5
    Kc[1, 2] -= 0.5
    return Kc


def distort_maps(K, dist, w, h):
    """For each pixel of the distorted image (OpenCV integer centres), where its ray hits the pinhole image:
    undistorted OpenCV pixel coordinates (map_x, map_y), via cv2.undistortPointsIter, verified in numpy."""
    Kc = _opencv_K(K)
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pts = np.stack([xs, ys], -1).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
    d = np.array(dist, np.float64)
    if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4.x
        und = cv2.undistortPointsIter(pts, Kc, d, None, None, crit)
    else:  # OpenCV 5: undistortPoints takes the criteria
        und = cv2.undistortPoints(pts, Kc, d, R=None, P=None, criteria=crit)
    und = und.reshape(-1, 2)  # normalised (x, y)
    # forward Brown-Conrady model in numpy: must land back on the distorted pixel
    k1, k2, p1, p2 = dist
    x, y = und[:, 0], und[:, 1]
    r2 = x * x + y * y
    rad = 1 + k1 * r2 + k2 * r2 * r2
    xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    back = np.stack([Kc[0, 0] * xd + Kc[0, 2], Kc[1, 1] * yd + Kc[1, 2]], -1)
    assert np.abs(back - pts.reshape(-1, 2)).max() < 1e-6, "fixture: undistortPointsIter did not converge"
    ux = (Kc[0, 0] * x + Kc[0, 2]).reshape(h, w).astype(np.float32)
    uy = (Kc[1, 1] * y + Kc[1, 2]).reshape(h, w).astype(np.float32)
    return ux, uy


def distort(img, maps):
    return cv2.remap(np.asarray(img, np.float32), maps[0], maps[1], cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE)  # fmt: skip


def llff_row(c2w_blender, h, w, focal, bounds=BOUNDS):
    """LLFF's 17 numbers, from a Blender/OpenGL c2w (columns right, up, back): [down, right, back, t, hwf]."""
    c = np.asarray(c2w_blender, np.float64)
    m = np.concatenate([-c[:3, 1:2], c[:3, 0:1], c[:3, 2:3], c[:3, 3:4], [[h], [w], [focal]]], axis=1)
    return np.concatenate([m.reshape(-1), bounds])


@pytest.fixture(scope="module")
def fx(tmp_path_factory):
    base = tmp_path_factory.mktemp("llff_ingp")
    scene = synthetic.generate(str(base / "scene"), "reflective", width=W, height=H, n_train=8, n_test=2)
    ref_ds = load_blender(scene, background="black")
    ref2_ds = load_blender(scene, background="black", resolution=2)
    c2ws, ref, ref2, src = {}, {}, {}, {}
    for split, views, views2 in (("train", ref_ds.train, ref2_ds.train), ("test", ref_ds.test, ref2_ds.test)):
        frames = json.load(open(os.path.join(scene, f"transforms_{split}.json")))["frames"]
        for fr, v, v2 in zip(frames, views, views2):
            name = f"{split}_{v.name}"
            c2ws[name], ref[name], ref2[name] = np.array(fr["transform_matrix"]), v, v2
            src[name] = os.path.join(scene, fr["file_path"] + ".png")
    names = sorted(ref)
    K = ref[names[0]].camera.K
    focal = K[0, 0]

    # (a) LLFF
    llff = str(base / "llff")
    rows = []
    for n in names:
        v = ref[n]
        rows.append(llff_row(c2ws[n], H, W, focal))
        _write(os.path.join(llff, "images", n + ".png"), _u8(v.image))
        _write(os.path.join(llff, "masks", n + ".png"), _u8(v.alpha))
        _write(os.path.join(llff, "images_2", n + ".png"), _u8(cv2.resize(v.image, (W // 2, H // 2),
                                                                          interpolation=cv2.INTER_AREA)))
        _write(os.path.join(llff, "masks_2", n + ".png"), _u8(cv2.resize(v.alpha, (W // 2, H // 2),
                                                                         interpolation=cv2.INTER_AREA)))
    np.save(os.path.join(llff, "poses_bounds.npy"), np.stack(rows))

    # (b) ingp pinhole, per-frame intrinsics, original RGBA files
    pin = str(base / "ingp_pinhole")
    frames = []
    for n in names:
        Kn = ref[n].camera.K
        os.makedirs(os.path.join(pin, "images"), exist_ok=True)
        shutil.copy(src[n], os.path.join(pin, "images", n + ".png"))
        frames.append({"file_path": f"./images/{n}.png", "transform_matrix": c2ws[n].tolist(),
                       "fl_x": Kn[0, 0], "fl_y": Kn[1, 1], "cx": Kn[0, 2], "cy": Kn[1, 2], "w": W, "h": H})
    json.dump({"aabb_scale": 4, "frames": frames[::-1]}, open(os.path.join(pin, "transforms.json"), "w"))

    # (b') ingp with only a global camera_angle_x
    ang = str(base / "ingp_angle")
    shutil.copytree(os.path.join(pin, "images"), os.path.join(ang, "images"))
    json.dump({"camera_angle_x": synthetic.CAMERA_ANGLE_X,
               "frames": [{"file_path": f"images/{n}.png", "transform_matrix": c2ws[n].tolist()} for n in names]},
              open(os.path.join(ang, "transforms.json"), "w"))  # fmt: skip

    # (c) ingp, global intrinsics + OpenCV distortion; images and masks distorted here
    dis = str(base / "ingp_distorted")
    maps = distort_maps(K, DIST, W, H)
    for n in names:
        _write(os.path.join(dis, "images", n + ".png"), _u16(distort(ref[n].image, maps)))
        _write(os.path.join(dis, "masks", n + ".png"), _u16(distort(ref[n].alpha, maps)))
    k1, k2, p1, p2 = DIST
    json.dump({"fl_x": K[0, 0], "fl_y": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "w": W, "h": H,
               "k1": k1, "k2": k2, "p1": p1, "p2": p2, "aabb_scale": 16,
               "frames": [{"file_path": f"images/{n}.png", "transform_matrix": c2ws[n].tolist()} for n in names]},
              open(os.path.join(dis, "transforms.json"), "w"))  # fmt: skip
    return dict(base=base, ref=ref, ref2=ref2, names=names, c2ws=c2ws, K=K, maps=maps,
                llff=llff, pin=pin, ang=ang, dis=dis)


def _views(ds):
    return {v.name: v for v in ds.train + ds.test}


def assert_same_cameras(ds, ref, what):
    got = _views(ds)
    assert sorted(got) == sorted(ref), f"{what}: view names {sorted(got)} != {sorted(ref)}"
    for n, v in got.items():
        r = ref[n].camera
        assert (v.camera.width, v.camera.height) == (r.width, r.height), f"{what} {n}: size"
        dv = np.abs(v.camera.viewmat - r.viewmat).max()
        dk = np.abs(v.camera.K - r.K).max()
        assert dv < POSE_TOL and dk < POSE_TOL, f"{what} {n}: |d viewmat| {dv:.3g}, |d K| {dk:.3g}"


def assert_split(ds, names, every=8):
    test = sorted(names)[::every]
    assert [v.name for v in ds.test] == test
    assert [v.name for v in ds.train] == [n for n in sorted(names) if n not in test]


# --------------------------------------------------------------------------- LLFF
def test_llff_recovers_cameras_images_masks(fx):
    ds = load_llff(fx["llff"], **FAST)
    assert ds.format == "llff" and ds.source == fx["llff"]
    assert_same_cameras(ds, fx["ref"], "llff")
    assert_split(ds, fx["names"])
    for n, v in _views(ds).items():
        r = fx["ref"][n]
        assert np.abs(v.image - r.image).max() <= Q8, n
        assert v.alpha is not None and np.abs(v.alpha - r.alpha).max() <= Q8, n
    # the scene's centre (the cameras' target) projects onto the image centre: the axes are right
    for v in ds.train:
        p = v.camera.viewmat @ [0, 0, 0, 1]
        uv = (v.camera.K @ p[:3])[:2] / p[2]
        assert p[2] > 0 and np.abs(uv - [W / 2, H / 2]).max() < 1e-6
    assert all(v.alpha is None for v in load_llff(fx["llff"], masks=False, **FAST).train)  # RGB images


def test_llff_pose_convention_is_nerfs():
    """poses_bounds columns (down, right, back): NeRF's shuffle [1, -0, 2] gives (right, up, back)."""
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    right, up, back, t = q[:, 0], q[:, 1], q[:, 2], rng.normal(size=3)
    p = np.stack([-up, right, back, t, [40, 48, 60.0]], 1)  # down = -up
    c2w = llff_to_c2w(p)
    poses = p[None, :, :]
    nerf = np.concatenate([poses[:, :, 1:2], -poses[:, :, 0:1], poses[:, :, 2:]], 2)[0]  # NeRF's load_llff
    assert np.allclose(c2w[:3, :4], nerf[:, :4]) and np.allclose(c2w[:3, :3], q)
    vm = np.linalg.inv(c2w)
    vm[1:3] *= -1  # OpenGL -> OpenCV camera axes
    assert np.allclose(viewmat_to_llff(vm, 40, 48, 60.0), p)


def test_llff_images_2_and_resolution(fx):
    ds2 = load_llff(fx["llff"], images="images_2", **FAST)  # 24 x 20 images, poses_bounds says 48 x 40
    assert_same_cameras(ds2, fx["ref2"], "llff images_2")
    for n, v in _views(ds2).items():
        assert np.abs(v.image - fx["ref2"][n].image).max() <= 2 * Q8, n
        assert v.alpha.shape == (H // 2, W // 2)  # masks_2 goes with images_2
    dsr = load_llff(fx["llff"], resolution=2, **FAST)
    assert_same_cameras(dsr, fx["ref2"], "llff resolution=2")
    for n, v in _views(dsr).items():
        assert np.abs(v.image - _views(ds2)[n].image).max() <= 2 * Q8, n
        assert np.abs(v.alpha - _views(ds2)[n].alpha).max() <= 2 * Q8, n


# --------------------------------------------------------------------------- instant-ngp
@pytest.mark.parametrize("variant", ["pin", "ang"])
def test_ingp_pinhole_recovers_cameras_and_images(fx, variant):
    ds = load_ingp(fx[variant], **FAST)
    assert ds.format == "ingp" and np.all(ds.background == 0)
    assert_same_cameras(ds, fx["ref"], f"ingp {variant}")
    assert_split(ds, fx["names"])
    for n, v in _views(ds).items():  # the same RGBA files composited onto black, as the reference
        r = fx["ref"][n]
        assert np.abs(v.image - r.image).max() < 1e-6 and np.abs(v.alpha - r.alpha).max() < 1e-6, n


def test_ingp_background_and_resolution(fx):
    dsr = load_ingp(fx["pin"], resolution=2, **FAST)
    assert_same_cameras(dsr, fx["ref2"], "ingp resolution=2")
    for n, v in _views(dsr).items():
        assert np.abs(v.image - fx["ref2"][n].image).max() < 1e-5, n
    white = _views(load_ingp(fx["pin"], background="white", **FAST))
    for n, v in white.items():
        a = fx["ref"][n].alpha[..., None]
        assert np.abs(v.image - (fx["ref"][n].image + (1 - a))).max() < 1e-5, n


def _interior(a):
    return a[MARGIN:-MARGIN, MARGIN:-MARGIN]


def test_ingp_distorted_is_undistorted(fx):
    ds = load_ingp(fx["dis"], **FAST)
    assert_same_cameras(ds, fx["ref"], "ingp distorted")  # undistorted to the same pinhole K
    blur = lambda a: cv2.GaussianBlur(a, (0, 0), UNDIST_BLUR_SIGMA)  # noqa: E731
    err, base, err_blur, base_blur, err_alpha = [], [], [], [], []
    for n, v in _views(ds).items():
        r = fx["ref"][n]
        d = distort(r.image, fx["maps"])  # what the loader read (before 16-bit quantisation)
        err.append(np.abs(_interior(v.image - r.image)).ravel())
        base.append(np.abs(_interior(d - r.image)).ravel())
        err_blur.append(np.abs(_interior(blur(v.image) - blur(r.image))).ravel())
        base_blur.append(np.abs(_interior(blur(d) - blur(r.image))).ravel())
        err_alpha.append(np.abs(_interior(v.alpha - r.alpha)).ravel())
    e, b, eb, bb, ea = (np.concatenate(x) for x in (err, base, err_blur, base_blur, err_alpha))
    stats = (f"mean {e.mean():.4f} p99 {np.percentile(e, 99):.4f} max {e.max():.4f}, blurred max {eb.max():.4f}, "
             f"alpha mean {ea.mean():.4f} (not undistorted: mean {b.mean():.4f} p99 {np.percentile(b, 99):.4f}, "
             f"blurred max {bb.max():.4f})")  # fmt: skip
    assert e.mean() < UNDIST_MEAN_TOL and np.percentile(e, 99) < UNDIST_P99_TOL and e.max() < UNDIST_MAX_TOL, stats
    assert eb.max() < UNDIST_BLUR_MAX_TOL and eb.mean() < 0.5 * bb.mean(), stats
    assert ea.mean() < UNDIST_ALPHA_MEAN_TOL, stats


def test_ingp_undistortion_is_subpixel_exact(tmp_path, fx):
    """A smooth 16-bit pattern, distorted analytically (no resampling): the loader's one bilinear remap must
    give it back within PATTERN_MAX_TOL; a half-pixel error in the principal point would cost 0.020."""
    K = fx["K"]

    def pattern(u, v):  # u, v: warpgs pixel coordinates (+0.5 centres)
        ph = np.array([0.0, 1.0, 2.0])
        return 0.5 + 0.2 * np.sin(2 * np.pi * u[..., None] / 31 + ph) * np.cos(2 * np.pi * v[..., None] / 27 + ph)

    ux, uy = distort_maps(K, DIST, W, H)
    img = pattern(ux.astype(np.float64) + 0.5, uy.astype(np.float64) + 0.5)
    names = [fx["names"][0], fx["names"][3]]
    for n in names:
        _write(os.path.join(tmp_path, n + ".png"), _u16(img))
    k1, k2, p1, p2 = DIST
    frames = [{"file_path": n + ".png", "transform_matrix": fx["c2ws"][n].tolist(), "k1": k1, "k2": k2,
               "p1": p1, "p2": p2} for n in names]  # per-frame distortion, global pinhole part
    json.dump({"fl_x": K[0, 0], "fl_y": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "w": W, "h": H, "frames": frames},
              open(tmp_path / "transforms.json", "w"))  # fmt: skip
    ds = load_ingp(tmp_path, test_every=0, **FAST)
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    want = pattern(u, v)
    for view in ds.train:
        err = np.abs(_interior(view.image - want)).max()
        assert err < PATTERN_MAX_TOL, f"{view.name}: max error {err:.4g}"


# --------------------------------------------------------------------------- random init, dispatch
def test_frustum_init_points(fx):
    for ds in (load_llff(fx["llff"]), load_ingp(fx["pin"])):  # the default number of points
        pts, cams = ds.points, [v.camera for v in ds.train]
        assert pts.shape == (100_000, 3) and pts.dtype == np.float32 and np.all(np.isfinite(pts))
        assert ds.point_colors.shape == pts.shape and np.all(ds.point_colors == 0.5)
        front = np.stack([(pts @ c.viewmat[:3, :3].T + c.viewmat[:3, 3])[:, 2] > 0 for c in cams])
        assert front.all(), f"{ds.format}: {(~front).sum()} point-camera pairs behind the camera"
        seen = visible_counts(pts.astype(np.float64), cams, np.zeros(len(cams)), np.full(len(cams), np.inf))
        assert seen.min() >= len(cams) / 2, f"{ds.format}: a point is seen by {seen.min()} of {len(cams)} cameras"
        inside = np.all(np.abs(pts) <= 1.25 * SCENE_HALF, axis=1).mean()
        assert inside > 0.8, f"{ds.format}: only {inside:.1%} of the points inside 1.25 x the scene bounds"
    # deterministic; the LLFF bounds are the depth range
    a, _ = frustum_init(cams, 500, seed=3)
    assert np.array_equal(a, frustum_init(cams, 500, seed=3)[0])
    b, _ = frustum_init(cams, 2000, bounds=np.tile([3.5, 4.5], (len(cams), 1)))
    depth = np.stack([(b @ c.viewmat[:3, :3].T + c.viewmat[:3, 3])[:, 2] for c in cams])
    assert (((depth >= 3.5) & (depth <= 4.5)).sum(0) >= len(cams) / 2).all()


def test_load_dataset_detects_both(fx):
    assert detect_format(fx["llff"]) == "llff" and detect_format(fx["pin"]) == "ingp"
    a = load_dataset(fx["llff"], background="black", **FAST)  # the CLI passes background to every loader
    b = load_dataset(fx["dis"], resolution=2, **FAST)
    assert a.format == "llff" and b.format == "ingp" and b.train[0].camera.width == W // 2


# --------------------------------------------------------------------------- bad input
def _copy(fx, key, tmp_path, name="d"):
    dst = os.path.join(tmp_path, name)
    shutil.copytree(fx[key], dst)
    return dst


def _bad(call, *fragments):
    with pytest.raises(DatasetError) as e:
        call()
    msg = str(e.value)
    assert "\n" not in msg, f"not one line: {msg!r}"
    for f in fragments:
        assert f in msg, f"{f!r} not in {msg!r}"
    return msg


def _edit_npy(d, fn):
    f = os.path.join(d, "poses_bounds.npy")
    np.save(f, fn(np.load(f)))


def test_llff_bad_input(fx, tmp_path):
    d = _copy(fx, "llff", tmp_path)
    pb = os.path.join(d, "poses_bounds.npy")
    orig = np.load(pb)
    for bad in (orig[:, :15], orig.reshape(-1), orig.reshape(len(orig), 17, 1), orig[:0]):
        np.save(pb, bad)
        _bad(lambda: load_llff(d, **FAST), "poses_bounds.npy", "[N, 17]")
    np.save(pb, orig[:-1])  # one row fewer than images
    _bad(lambda: load_llff(d, **FAST), "images", "10 images", "9 poses")
    nan = orig.copy()
    nan[4, 7] = np.nan
    np.save(pb, nan)
    _bad(lambda: load_llff(d, **FAST), "poses_bounds.npy", "row 4", "NaN")
    scaled = orig.copy()
    scaled[2, :15] = (scaled[2, :15].reshape(3, 5) * [2, 2, 2, 1, 1]).reshape(-1)
    np.save(pb, scaled)
    _bad(lambda: load_llff(d, **FAST), "row 2", "rigid")
    with open(pb, "wb") as f:
        f.write(b"not an npy file")
    _bad(lambda: load_llff(d, **FAST), "poses_bounds.npy", "not a .npy file")
    np.save(pb, orig)
    os.remove(os.path.join(d, "images", fx["names"][3] + ".png"))  # missing image
    _bad(lambda: load_llff(d, **FAST), "images", "9 images", "10 poses")
    _bad(lambda: load_llff(d, images="nope", **FAST), "nope", "not found")
    d2 = _copy(fx, "llff", tmp_path, "d2")
    with open(os.path.join(d2, "images", fx["names"][5] + ".png"), "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\nbroken")
    _bad(lambda: load_llff(d2, **FAST), fx["names"][5] + ".png", "truncated")
    d3 = _copy(fx, "llff", tmp_path, "d3")
    os.remove(os.path.join(d3, "masks", fx["names"][1] + ".png"))
    _bad(lambda: load_llff(d3, **FAST), "masks", fx["names"][1])
    assert load_llff(d3, masks=False, **FAST).train[0].alpha is None
    d4 = _copy(fx, "llff", tmp_path, "d4")
    _write(os.path.join(d4, "images", fx["names"][2] + ".png"), np.zeros((H, W - 18, 3), np.uint8))
    _bad(lambda: load_llff(d4, **FAST), fx["names"][2] + ".png", "30x40", "not a scaled copy of the 48x40")
    _bad(lambda: load_llff(tmp_path / "missing"), "no such folder")


def _edit_json(d, fn):
    f = os.path.join(d, "transforms.json")
    meta = json.load(open(f))
    fn(meta)
    json.dump(meta, open(f, "w"))


def test_ingp_bad_input(fx, tmp_path):
    d = _copy(fx, "dis", tmp_path)
    tj = os.path.join(d, "transforms.json")
    with open(tj, "w") as f:
        f.write('{"frames": [')
    _bad(lambda: load_ingp(d, **FAST), "transforms.json", "invalid JSON")
    with open(tj, "w") as f:
        f.write("[1, 2]")
    _bad(lambda: load_ingp(d, **FAST), "transforms.json", "JSON object")

    def fresh():
        shutil.rmtree(d)
        shutil.copytree(fx["dis"], d)

    cases = [
        (lambda m: m.pop("frames"), ("transforms.json", "frames")),
        (lambda m: m.update(frames=[]), ("transforms.json", "empty")),
        (lambda m: m["frames"][2].pop("file_path"), ("frame 2", "file_path")),
        (lambda m: m["frames"][2].pop("transform_matrix"), ("frame 2", "transform_matrix")),
        (lambda m: m["frames"][1]["transform_matrix"][0].__setitem__(3, float("nan")), ("frame 1", "NaN")),
        (lambda m: m["frames"][1].update(transform_matrix=[[2, 0, 0, 0], [0, 2, 0, 0], [0, 0, 2, 4], [0, 0, 0, 1]]),
         ("frame 1", "rigid")),
        (lambda m: m.pop("fl_x"), ("focal",)),
        (lambda m: m.update(k1="strong"), ("transforms.json", "'k1'")),
        (lambda m: m.update(w=50), ("image is 48x40", "50x40")),
        (lambda m: m.update(camera_model="OPENCV_FISHEYE"), ("OPENCV_FISHEYE", "not supported")),
        (lambda m: m["frames"].append(dict(m["frames"][0])), ("listed twice",)),
        (lambda m: m["frames"][4].update(file_path="images/missing.png"), ("missing.png", "not found")),
    ]
    for edit, fragments in cases:
        fresh()
        _edit_json(d, edit)
        _bad(lambda: load_ingp(d, **FAST), *fragments)
    fresh()
    os.remove(os.path.join(d, "masks", fx["names"][6] + ".png"))
    _bad(lambda: load_ingp(d, **FAST), "masks", fx["names"][6])
    fresh()
    _bad(lambda: load_dataset(d, images="images_2", **FAST), "transforms.json", "images_2")
    os.remove(tj)
    _bad(lambda: load_ingp(d, **FAST), "transforms.json", "not found")
