"""COLMAP loader (data_tools/colmap.py) and the shared real-capture helpers (data_tools/images.py).

Fixtures, generated here (license-clean, CPU, a few seconds): the built-in ``reflective`` scene (48 x 40, 8 train
+ 2 test views, Blender format) is loaded with ``load_blender(background="black")`` and written as a COLMAP
model with pycolmap (binary and text): one shared camera (PINHOLE, or OPENCV / RADIAL with distortion), the 10
poses, 200 random coloured points3D, the images as 8-bit RGB PNGs named ``img_00.png`` .. ``img_09.png`` and
the alpha channels as ``masks/img_XX.png``. For a distorted camera the images (and masks) are *distorted*:
each distorted pixel centre is unprojected with pycolmap's ``cam_from_img`` (independent of the loader's OpenCV
path), projected with the pinhole K, and the original sampled there (``cv2.remap``, bilinear).

Tolerances: cameras (viewmat, K) within 1e-5 of the Blender originals. Undistorted images: over the interior
(pixels at least ``MARGIN`` = 3 px from the border, all of which have data), mean |error| < 0.02 and the 99th
percentile < 0.15 (two bilinear resamplings of a 48 x 40 render with sharp silhouettes: the distorted input
itself is off by > 2x that mean). OpenCV maps vs pycolmap's projection: < 2e-3 px.
"""

from __future__ import annotations

import os
import struct

import cv2
import numpy as np
import pytest

from warpgs.data_tools import images as imgs
from warpgs.data_tools.blender import load_blender
from warpgs.data_tools.colmap import generic_undistorter, load_colmap, undistorter_for
from warpgs.data_tools.loaders import detect_format, load_dataset
from warpgs.data_tools.synthetic import generate
from warpgs.dataset import DatasetError

import pycolmap  # noqa: E402  (a dependency: a missing pycolmap is a failure, not a skip)

W, H = 48, 40
MARGIN = 3
OPENCV_DIST = (-0.4, 0.1, 0.004, -0.003)  # k1, k2, p1, p2 (barrel, up to 3 px at the corners)
RADIAL_DIST = (0.2, 0.0)
N_POINTS = 200


# --------------------------------------------------------------------------- fixture writer
@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """The built-in scene's 10 views (train + test): viewmats, K, RGB (composited on black, 8-bit), alpha."""
    root = tmp_path_factory.mktemp("blender")
    generate(str(root), "reflective", width=W, height=H, n_train=8, n_test=2)
    ds = load_blender(str(root), background="black")
    views = ds.train + ds.test
    rgb = [np.round(v.image * 255.0) / 255.0 for v in views]
    alpha = [np.round(v.alpha * 255.0) / 255.0 for v in views]
    rng = np.random.default_rng(3)
    pts = rng.uniform(-1.0, 1.0, (N_POINTS, 3))
    cols = rng.integers(0, 256, (N_POINTS, 3)).astype(np.uint8)
    return {"viewmats": [v.camera.viewmat for v in views], "K": views[0].camera.K.copy(), "rgb": rgb,
            "alpha": alpha, "points": pts, "colors": cols}  # fmt: skip


def make_camera(model: str, K: np.ndarray, width=W, height=H) -> pycolmap.Camera:
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    params = {"PINHOLE": [fx, fy, cx, cy], "SIMPLE_PINHOLE": [fx, cx, cy],
              "OPENCV": [fx, fy, cx, cy, *OPENCV_DIST], "RADIAL": [fx, cx, cy, *RADIAL_DIST]}[model]  # fmt: skip
    return pycolmap.Camera(model=model, width=width, height=height, params=params, camera_id=1)


def distort_map(cam: pycolmap.Camera, K: np.ndarray):
    """For each pixel of the *distorted* image: where to sample the pinhole (undistorted) image (cv2 indices)."""
    u, v = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
    xy = np.asarray(cam.cam_from_img(np.stack([u.ravel(), v.ravel()], -1)), np.float64)
    mx = K[0, 0] * xy[:, 0] + K[0, 2] - 0.5
    my = K[1, 1] * xy[:, 1] + K[1, 2] - 0.5
    return mx.reshape(u.shape).astype(np.float32), my.reshape(u.shape).astype(np.float32)


def write_png(file, a):
    a = np.asarray(a, np.float64)
    q = np.round(np.clip(a, 0.0, 1.0) * 255.0).astype(np.uint8)
    os.makedirs(os.path.dirname(file), exist_ok=True)
    assert cv2.imwrite(str(file), q[..., ::-1] if q.ndim == 3 else q)


def write_colmap(dst, scene, model="PINHOLE", fmt="bin", sparse="sparse/0", masks=True, points=True,
                 images=True, n=None):  # fmt: skip
    """Write ``scene`` as a COLMAP scene folder ``dst``; returns the pycolmap camera."""
    dst = str(dst)
    cam = make_camera(model, scene["K"])
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(cam)
    n = len(scene["viewmats"]) if n is None else n
    for i in range(n):
        im = pycolmap.Image(name=f"img_{i:02d}.png", camera_id=1, image_id=i + 1)
        rec.add_image_with_trivial_frame(im, pycolmap.Rigid3d(scene["viewmats"][i][:3, :4]))
    if points:
        for p, c in zip(scene["points"], scene["colors"]):
            rec.add_point3D(p, pycolmap.Track(), c)
    model_dir = os.path.join(dst, sparse)
    os.makedirs(model_dir, exist_ok=True)
    (rec.write_binary if fmt == "bin" else rec.write_text)(model_dir)
    dmap = None if model in ("PINHOLE", "SIMPLE_PINHOLE") else distort_map(cam, scene["K"])
    for i in range(n if images else 0):
        rgb, a = scene["rgb"][i], scene["alpha"][i]
        if dmap is not None:
            rgb = cv2.remap(rgb.astype(np.float32), *dmap, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            a = cv2.remap(a.astype(np.float32), *dmap, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        write_png(os.path.join(dst, "images", f"img_{i:02d}.png"), rgb)
        if masks:
            write_png(os.path.join(dst, "masks", f"img_{i:02d}.png"), a)
    return cam


def all_views(ds):
    return sorted(ds.train + ds.test, key=lambda v: v.name)


def interior(a):
    return a[MARGIN:-MARGIN, MARGIN:-MARGIN]


def one_line_error(excinfo, *needles):
    msg = str(excinfo.value)
    assert "\n" not in msg, msg
    for s in needles:
        assert s in msg, msg
    return msg


# --------------------------------------------------------------------------- pinhole
@pytest.mark.parametrize("fmt", ["bin", "txt"])
def test_pinhole_cameras_images_points_masks(tmp_path, scene, fmt):
    write_colmap(tmp_path, scene, "PINHOLE", fmt)
    ds = load_colmap(tmp_path)
    assert ds.format == "colmap" and np.array_equal(ds.background, [0, 0, 0])
    views = all_views(ds)
    assert [v.name for v in views] == [f"img_{i:02d}" for i in range(10)]
    assert [v.name for v in ds.test] == ["img_00", "img_08"]  # every 8th of the sorted names
    for i, v in enumerate(views):
        assert (v.camera.width, v.camera.height) == (W, H)
        np.testing.assert_allclose(v.camera.viewmat, scene["viewmats"][i], atol=1e-5)
        np.testing.assert_allclose(v.camera.K, scene["K"], atol=1e-5)
        np.testing.assert_allclose(v.image, scene["rgb"][i], atol=1e-6)  # lossless 8-bit round trip
        np.testing.assert_allclose(v.alpha, scene["alpha"][i], atol=1e-6)
    np.testing.assert_allclose(ds.points, scene["points"], atol=1e-6)
    np.testing.assert_allclose(ds.point_colors, scene["colors"] / 255.0, atol=1e-6)
    assert ds.points.dtype == np.float32 and ds.points.shape == (N_POINTS, 3)


def test_load_dataset_detects_colmap(tmp_path, scene):
    write_colmap(tmp_path, scene, "PINHOLE", "bin")
    assert detect_format(tmp_path) == "colmap"
    ds = load_dataset(tmp_path, resolution=2)
    assert ds.format == "colmap" and ds.train[0].camera.width == W // 2


@pytest.mark.parametrize("fmt", ["bin", "txt"])
def test_sparse_without_0_and_old_layout(tmp_path, scene, fmt):
    """``sparse/`` directly, and a pre-4.0 model (no rigs / frames files)."""
    write_colmap(tmp_path, scene, "SIMPLE_PINHOLE", fmt, sparse="sparse")
    for f in ("rigs", "frames"):
        os.remove(os.path.join(tmp_path, "sparse", f"{f}.{fmt}"))
    ds = load_colmap(tmp_path)
    assert len(ds.train) + len(ds.test) == 10
    np.testing.assert_allclose(ds.train[0].camera.K, scene["K"], atol=1e-5)
    np.testing.assert_allclose(all_views(ds)[3].camera.viewmat, scene["viewmats"][3], atol=1e-5)


def test_split_options(tmp_path, scene):
    write_colmap(tmp_path, scene, "PINHOLE", "bin", points=False)
    ds = load_colmap(tmp_path, test_every=0)
    assert len(ds.train) == 10 and not ds.test
    assert ds.points is not None and len(ds.points) > 0  # no points3D: frustum-sampled initial points
    assert [v.name for v in load_colmap(tmp_path, test_every=3).test] == ["img_00", "img_03", "img_06", "img_09"]
    with open(os.path.join(tmp_path, "test_list.txt"), "w") as f:
        f.write("img_02.png\nimg_05\n")
    assert [v.name for v in load_colmap(tmp_path).test] == ["img_02", "img_05"]
    with open(os.path.join(tmp_path, "test_list.txt"), "w") as f:
        f.write("img_77.png\n")
    with pytest.raises(DatasetError) as e:
        load_colmap(tmp_path)
    one_line_error(e, "test_list.txt", "img_77.png")


def test_masks_options(tmp_path, scene):
    write_colmap(tmp_path, scene, "PINHOLE", "bin")
    assert all(v.alpha is None for v in load_colmap(tmp_path, masks=False).train)
    ds = load_colmap(tmp_path, background="white", mask_background=True)
    v = all_views(ds)[1]
    a = scene["alpha"][1][..., None]
    np.testing.assert_allclose(v.image, scene["rgb"][1] * a + (1 - a), atol=1e-6)
    # masks in another format / extension are found by stem; a wrong-size mask is an error
    m = os.path.join(tmp_path, "masks", "img_01.png")
    cv2.imwrite(m.replace(".png", ".jpg"), cv2.imread(m))
    os.remove(m)
    assert all_views(load_colmap(tmp_path))[1].alpha is not None
    cv2.imwrite(m, np.zeros((H + 1, W), np.uint8))
    with pytest.raises(DatasetError) as e:
        load_colmap(tmp_path)
    one_line_error(e, "img_01.png", "mask")


# --------------------------------------------------------------------------- resolution / image folders
def test_resolution_2_halves_sizes_and_intrinsics(tmp_path, scene):
    write_colmap(tmp_path, scene, "PINHOLE", "txt")
    full, half = all_views(load_colmap(tmp_path)), all_views(load_colmap(tmp_path, resolution=2))
    for f, h in zip(full, half):
        assert (h.camera.width, h.camera.height) == (W // 2, H // 2)
        np.testing.assert_allclose(h.camera.K[:2], f.camera.K[:2] / 2, atol=1e-9)
        np.testing.assert_allclose(h.camera.viewmat, f.camera.viewmat)
        np.testing.assert_allclose(h.image, cv2.resize(f.image, (W // 2, H // 2), interpolation=cv2.INTER_AREA),
                                   atol=1e-6)  # fmt: skip
        assert h.alpha.shape == (H // 2, W // 2)
    # a non-divisor: round(48 / 5) x round(40 / 5) = 10 x 8, K scaled by 10/48 and 8/40
    v = load_colmap(tmp_path, resolution=5).train[0]
    assert (v.camera.width, v.camera.height) == (10, 8)
    np.testing.assert_allclose(v.camera.K[0], scene["K"][0] * 10 / 48, atol=1e-9)
    np.testing.assert_allclose(v.camera.K[1], scene["K"][1] * 8 / 40, atol=1e-9)
    with pytest.raises(ValueError):
        load_colmap(tmp_path, resolution=0)


def test_images_N_folder_scales_intrinsics(tmp_path, scene):
    write_colmap(tmp_path, scene, "PINHOLE", "bin")
    for sub in ("images", "masks"):
        os.makedirs(os.path.join(tmp_path, f"{sub}_2"))
        for f in os.listdir(os.path.join(tmp_path, sub)):
            a = cv2.imread(os.path.join(tmp_path, sub, f), cv2.IMREAD_UNCHANGED)
            cv2.imwrite(os.path.join(tmp_path, f"{sub}_2", f), cv2.resize(a, (24, 20), interpolation=cv2.INTER_AREA))
    ds = load_colmap(tmp_path, images="images_2")
    for i, v in enumerate(all_views(ds)):
        assert (v.camera.width, v.camera.height) == (24, 20) and v.alpha.shape == (20, 24)
        np.testing.assert_allclose(v.camera.K[:2], scene["K"][:2] / 2, atol=1e-9)
        np.testing.assert_allclose(v.camera.viewmat, scene["viewmats"][i], atol=1e-5)
    v = load_colmap(tmp_path, images="images_2", resolution=2).train[0]  # both: 12 x 10, K / 4
    assert (v.camera.width, v.camera.height) == (12, 10)
    np.testing.assert_allclose(v.camera.K[:2], scene["K"][:2] / 4, atol=1e-9)


# --------------------------------------------------------------------------- distortion
@pytest.mark.parametrize("model", ["OPENCV", "RADIAL"])
@pytest.mark.parametrize("fmt", ["bin", "txt"])
def test_distorted_images_are_undistorted(tmp_path, scene, model, fmt):
    write_colmap(tmp_path, scene, model, fmt)
    ds = load_colmap(tmp_path)
    und = undistorter_for(make_camera(model, scene["K"]), (W, H))
    assert interior(und.valid).all()  # the margin covers every pixel without data
    if model == "RADIAL":
        assert not und.valid.all()  # pincushion: corners without data
    errs, a_errs, lp_err, lp_raw = [], [], [], []
    for i, v in enumerate(all_views(ds)):
        np.testing.assert_allclose(v.camera.K, scene["K"], atol=1e-5)  # the model's fx, fy, cx, cy are kept
        np.testing.assert_allclose(v.camera.viewmat, scene["viewmats"][i], atol=1e-5)
        assert np.all(v.image[~und.valid] == 0.0) and np.all(v.alpha[~und.valid] == 0.0)  # no data: background
        errs.append(interior(np.abs(v.image - scene["rgb"][i])))
        a_errs.append(np.abs(interior(v.alpha - scene["alpha"][i])).mean())
        distorted = imgs.read_image(os.path.join(tmp_path, "images", f"img_{i:02d}.png"))
        lp_err.append(interior(np.abs(lowpass(v.image) - lowpass(scene["rgb"][i]))).mean())
        lp_raw.append(interior(np.abs(lowpass(distorted) - lowpass(scene["rgb"][i]))).mean())
    err = np.stack(errs)
    assert err.mean() < 0.02, err.mean()
    assert np.percentile(err, 99) < 0.15, np.percentile(err, 99)
    assert max(a_errs) < 0.06, a_errs  # masks: 0/1 silhouettes, the largest resampling error
    # undistortion did something: low-passed (sigma 1 px, to discount the resampling blur) the distorted input
    # is much further from the original than the output
    assert np.mean(lp_raw) > 1.5 * np.mean(lp_err), (np.mean(lp_raw), np.mean(lp_err))


def lowpass(a):
    return cv2.GaussianBlur(np.asarray(a, np.float32), (0, 0), 1.0)


DIST_PARAMS = {
    "SIMPLE_RADIAL": [-0.2], "RADIAL": [-0.2, 0.05], "OPENCV": [-0.2, 0.05, 0.004, -0.003],
    "FULL_OPENCV": [-0.2, 0.05, 0.004, -0.003, 0.01, 0.02, -0.01, 0.005],
    "SIMPLE_RADIAL_FISHEYE": [0.05], "RADIAL_FISHEYE": [0.05, -0.01], "OPENCV_FISHEYE": [0.05, -0.01, 0.004, -0.002],
    # generic path (pycolmap img_from_cam)
    "FOV": [0.3], "SIMPLE_DIVISION": [-0.1], "DIVISION": [-0.1], "SIMPLE_FISHEYE": [], "FISHEYE": [],
    "THIN_PRISM_FISHEYE": [0.05, -0.01, 0.002, -0.001, 0.001, 0.0, 0.001, -0.001],
    "RAD_TAN_THIN_PRISM_FISHEYE": [0.05, -0.01, 0.0, 0.0, 0.0, 0.0, 0.002, -0.001, 0.001, 0.0, 0.001, 0.0],
    "EUCM": [0.3, 1.0],
}  # fmt: skip


@pytest.mark.parametrize("model", sorted(DIST_PARAMS))
def test_undistortion_maps_match_pycolmap(model):
    """Every distorted model: each output pixel's map, unprojected by pycolmap (``cam_from_img``), is the
    pinhole ray of that pixel; for the OpenCV-handled models the map also equals the generic pycolmap map."""
    size = (60, 44)
    c = pycolmap.Camera.create_from_model_name(1, model, 50.0, *size)
    p = np.asarray(c.params, np.float64)
    fi, pi, ei = list(c.focal_length_idxs()), list(c.principal_point_idxs()), list(c.extra_params_idxs())
    p[fi] = [52.0, 49.0][: len(fi)]
    p[pi] = [31.2, 21.7]
    p[ei] = DIST_PARAMS[model]
    c.params = p
    for (w, h) in (size, (30, 22)):  # the camera's size and a half-size image folder
        und = undistorter_for(c, (w, h))
        K = und.K
        u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
        ok = und.valid
        assert ok.mean() > 0.5
        src = np.stack([(und.map_x[ok] + 0.5) * size[0] / w, (und.map_y[ok] + 0.5) * size[1] / h], -1)
        xy = np.asarray(c.cam_from_img(src), np.float64)
        ray = np.stack([(u[ok] - K[0, 2]) / K[0, 0], (v[ok] - K[1, 2]) / K[1, 1]], -1)
        # map error in output pixels: 2e-3 px (float32 maps, OpenCV's own iterations for fisheye)
        assert np.abs((xy - ray) * [K[0, 0], K[1, 1]]).max() < 2e-3, model
        gen = generic_undistorter(c, (w, h))
        both = ok & gen.valid
        assert np.abs(gen.map_x - und.map_x)[both].max() < 2e-3 and np.abs(gen.map_y - und.map_y)[both].max() < 2e-3
        np.testing.assert_allclose(gen.K, K)


def test_generic_model_end_to_end(tmp_path, scene):
    """A model without an OpenCV equivalent (FOV) goes through the generic map."""
    write_colmap(tmp_path, scene, "PINHOLE", "txt")
    f = os.path.join(tmp_path, "sparse", "0", "cameras.txt")
    lines = open(f).read().splitlines()
    lines = [ln.replace("PINHOLE", "FOV") + " 0.0001" if ln and not ln.startswith("#") else ln for ln in lines]
    open(f, "w").write("\n".join(lines) + "\n")
    v = all_views(load_colmap(tmp_path))[2]
    np.testing.assert_allclose(v.camera.K, scene["K"], atol=1e-5)
    assert np.abs(interior(v.image - scene["rgb"][2])).mean() < 0.01


# --------------------------------------------------------------------------- errors
def _cameras_txt(root):
    return os.path.join(root, "sparse", "0", "cameras.txt")


def test_error_unknown_camera_model_text(tmp_path, scene):
    write_colmap(tmp_path, scene, "PINHOLE", "txt")
    s = open(_cameras_txt(tmp_path)).read().replace(" PINHOLE ", " FOOCAM ")
    open(_cameras_txt(tmp_path), "w").write(s)
    with pytest.raises(DatasetError) as e:
        load_colmap(tmp_path)
    one_line_error(e, "cameras.txt", "FOOCAM", "unknown camera model")


def test_error_unknown_camera_model_binary(tmp_path, scene):
    write_colmap(tmp_path, scene, "PINHOLE", "bin")
    f = os.path.join(tmp_path, "sparse", "0", "cameras.bin")
    data = bytearray(open(f, "rb").read())
    struct.pack_into("<i", data, 12, 99)  # num_cameras u64, camera_id i32, model_id i32
    open(f, "wb").write(bytes(data))
    with pytest.raises(DatasetError) as e:
        load_colmap(tmp_path)
    one_line_error(e, "cameras.bin", "unknown camera model id 99")


def test_error_wrong_parameter_count(tmp_path, scene):
    write_colmap(tmp_path, scene, "PINHOLE", "txt")
    s = open(_cameras_txt(tmp_path)).read().replace(" PINHOLE ", " OPENCV ")  # 4 params for an 8-param model
    open(_cameras_txt(tmp_path), "w").write(s)
    with pytest.raises(DatasetError) as e:
        load_colmap(tmp_path)
    one_line_error(e, "cameras.txt", "parameters")


def test_error_image_size_differs_from_camera(tmp_path, scene):
    write_colmap(tmp_path, scene, "PINHOLE", "txt")
    s = open(_cameras_txt(tmp_path)).read().replace(f" PINHOLE {W} {H} ", f" PINHOLE {W} {H + 10} ")
    open(_cameras_txt(tmp_path), "w").write(s)
    with pytest.raises(DatasetError) as e:
        load_colmap(tmp_path)
    one_line_error(e, "img_00.png", f"{W}x{H}", f"{W}x{H + 10}")
    # images of one camera with different sizes
    write_colmap(tmp_path / "b", scene, "PINHOLE", "bin", masks=False)
    f = os.path.join(tmp_path, "b", "images", "img_04.png")
    cv2.imwrite(f, cv2.resize(cv2.imread(f), (24, 20), interpolation=cv2.INTER_AREA))
    with pytest.raises(DatasetError) as e:
        load_colmap(tmp_path / "b")
    one_line_error(e, "img_04.png", "24x20", "same camera")


def test_error_non_perspective_model(tmp_path, scene):
    write_colmap(tmp_path, scene, "PINHOLE", "txt")
    lines = open(_cameras_txt(tmp_path)).read().splitlines()
    lines = [f"1 EQUIRECTANGULAR {W} {H} {W} {H}" if ln and not ln.startswith("#") else ln for ln in lines]
    open(_cameras_txt(tmp_path), "w").write("\n".join(lines) + "\n")
    with pytest.raises(DatasetError) as e:
        load_colmap(tmp_path)
    one_line_error(e, "cameras.txt", "EQUIRECTANGULAR", "not a perspective")


@pytest.mark.parametrize("fmt", ["bin", "txt"])
def test_error_missing_image(tmp_path, scene, fmt):
    write_colmap(tmp_path, scene, "PINHOLE", fmt)
    os.remove(os.path.join(tmp_path, "images", "img_05.png"))
    with pytest.raises(DatasetError) as e:
        load_colmap(tmp_path)
    one_line_error(e, "img_05.png", "not found")


def test_error_unreadable_image_and_model(tmp_path, scene):
    write_colmap(tmp_path, scene, "PINHOLE", "bin")
    open(os.path.join(tmp_path, "images", "img_03.png"), "wb").write(b"not a png")
    with pytest.raises(DatasetError) as e:
        load_colmap(tmp_path)
    one_line_error(e, "img_03.png")
    f = os.path.join(tmp_path, "sparse", "0", "images.bin")
    open(f, "wb").write(open(f, "rb").read()[:30])  # truncated
    with pytest.raises(DatasetError) as e:
        load_colmap(tmp_path)
    one_line_error(e, "sparse")
    os.remove(f)
    with pytest.raises(DatasetError) as e:
        load_colmap(tmp_path)
    one_line_error(e, "images.bin", "missing")


@pytest.mark.parametrize("fmt", ["bin", "txt"])
def test_error_empty_model(tmp_path, scene, fmt):
    write_colmap(tmp_path, scene, "PINHOLE", fmt, n=0, images=False)
    os.makedirs(os.path.join(tmp_path, "images"), exist_ok=True)
    with pytest.raises(DatasetError) as e:
        load_colmap(tmp_path)
    one_line_error(e, "empty model")


def test_error_no_model_and_no_folder(tmp_path):
    with pytest.raises(DatasetError) as e:
        load_colmap(tmp_path / "nope")
    one_line_error(e, "no such folder")
    os.makedirs(tmp_path / "s" / "sparse" / "0")
    with pytest.raises(DatasetError) as e:
        load_colmap(tmp_path / "s")
    one_line_error(e, "no COLMAP model")


# --------------------------------------------------------------------------- shared helpers
def test_images_helpers(tmp_path):
    assert imgs.mask_folder_name("images") == "masks" and imgs.mask_folder_name("images_8") == "masks_8"
    assert imgs.split_every(["c", "a", "b"], 2) == (["b"], ["a", "c"])
    assert imgs.downscaled_size(49, 3, 4) == (12, 1)
    K = np.array([[10.0, 0, 5], [0, 12, 4], [0, 0, 1]])
    np.testing.assert_allclose(imgs.scale_intrinsics(K, (10, 8), (5, 2)), [[5, 0, 2.5], [0, 3, 1], [0, 0, 1]])
    d = tmp_path / "f"
    d.mkdir()
    for n in ("b.JPG", "a.png", ".hidden.png", "notes.txt"):
        (d / n).write_bytes(b"x")
    assert imgs.list_images(d) == ["a.png", "b.JPG"]
    assert imgs.find_by_stem(d, "b") == os.path.join(d, "b.JPG") and imgs.find_by_stem(d, "zz") is None
    with pytest.raises(DatasetError):
        imgs.list_images(tmp_path / "missing")
    # an identity undistorter keeps images; a mask from an RGBA file is its alpha
    und = imgs.opencv_undistorter(K, [0, 0, 0, 0], (10, 8))
    a = np.random.default_rng(0).random((8, 10, 3)).astype(np.float32)
    np.testing.assert_allclose(und.apply(a), a, atol=1e-5)
    rgba = np.zeros((8, 10, 4), np.uint8)
    rgba[..., 3] = 128
    cv2.imwrite(str(tmp_path / "m.png"), rgba)
    np.testing.assert_allclose(imgs.read_mask(str(tmp_path / "m.png")), 128 / 255, atol=1e-6)
