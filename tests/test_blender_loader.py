"""Blender / NeRF-synthetic loader (data_tools/blender.py) and format dispatch (data_tools/loaders.py).

Every fixture is a tiny synthetic scene written here into tmp_path (numpy + cv2): 20x16 RGBA PNGs with known
alpha, camera poses from a look-at function in Blender's camera axes, one 16-bit world-space normal map.
"""

from __future__ import annotations

import json
import math
import os

import cv2
import numpy as np
import pytest

from warpgs.camera import Camera
from warpgs.data_tools.blender import load_blender
from warpgs.data_tools.loaders import detect_format, load_dataset
from warpgs.dataset import DatasetError

W, H = 20, 16
FOV_X = 0.8
TARGET = np.array([0.1, -0.2, 0.5])
UP = np.array([0.0, 0.0, 1.0])  # Blender world up


# --------------------------------------------------------------------------- fixture writer
def blender_c2w(eye, target, up=UP) -> np.ndarray:
    """Blender camera-to-world (camera x right, y up, z back: it looks along its -z) at ``eye`` facing ``target``."""
    eye = np.asarray(eye, np.float64)
    f = target - eye
    f /= np.linalg.norm(f)
    r = np.cross(f, up)
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    c2w = np.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = r, u, -f, eye
    return c2w


def eye_of(i: int) -> np.ndarray:
    a = 0.7 + 1.3 * i
    return TARGET + np.array([4.0 * math.cos(a), 4.0 * math.sin(a), 1.0 + 0.4 * i])


def write_png(path, img: np.ndarray) -> None:
    """Write RGB(A) (uint8/uint16) as PNG (OpenCV wants BGR(A))."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    bgr = img[..., [2, 1, 0, 3]] if img.shape[2] == 4 else img[..., ::-1]
    assert cv2.imwrite(str(path), np.ascontiguousarray(bgr))


def make_rgba(seed: int, bits: int = 8, w: int = W, h: int = H) -> np.ndarray:
    """Random RGB with a known alpha: column 0 fully transparent, last column opaque, a ramp in between."""
    rng = np.random.default_rng(seed)
    top = 255 if bits == 8 else 65535
    dtype = np.uint8 if bits == 8 else np.uint16
    rgb = rng.integers(0, top + 1, (h, w, 3))
    a = np.round(np.linspace(0.0, 1.0, w) * top)[None, :].repeat(h, 0)
    a[: h // 4] = top  # a few opaque rows too
    return np.concatenate([rgb, a[..., None]], -1).astype(dtype)


def true_normals(h: int = H, w: int = W) -> np.ndarray:
    yy, xx = np.meshgrid(np.linspace(-0.8, 0.8, h), np.linspace(-0.8, 0.8, w), indexing="ij")
    n = np.stack([xx, yy, np.ones_like(xx)], -1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


class Scene:
    """A written Blender folder and what the loader should find in it."""

    def __init__(self, root, n_train=3, n_test=2, n_val=1):
        self.root = str(root)
        self.images = {}  # (split, name) -> decoded RGBA float64 in [0, 1]
        self.eyes = {}
        counter = 0
        for split, n, bits, ext in (("train", n_train, 8, ""), ("val", n_val, 8, ".png"), ("test", n_test, 16, ".png")):
            frames = []
            for i in range(n):
                name = f"r_{i}"
                img = make_rgba(100 * counter + i, bits)
                write_png(os.path.join(self.root, split, name + ".png"), img)
                self.images[split, name] = img.astype(np.float64) / (255.0 if bits == 8 else 65535.0)
                eye = eye_of(counter)
                self.eyes[split, name] = eye
                counter += 1
                # train file paths without extension (NeRF-synthetic style), val/test with one
                frames.append({"file_path": f"./{split}/{name}{ext}", "rotation": 0.0,
                               "transform_matrix": blender_c2w(eye, TARGET).tolist()})  # fmt: skip
            self.write_json(split, {"camera_angle_x": FOV_X, "frames": frames})
        # one 16-bit normal map (test view r_0), background texels garbage on purpose (alpha == 0 there)
        n = true_normals()
        enc = np.round((n * 0.5 + 0.5) * 65535).astype(np.uint16)
        enc[H // 4 :, 0] = 123  # where alpha == 0 (make_rgba)
        write_png(os.path.join(self.root, "test", "r_0_normal.png"), enc)
        self.normal = n

    def json_path(self, split):
        return os.path.join(self.root, f"transforms_{split}.json")

    def read_json(self, split):
        with open(self.json_path(split)) as f:
            return json.load(f)

    def write_json(self, split, meta):
        with open(self.json_path(split), "w") as f:
            json.dump(meta, f)

    def edit_json(self, split, fn):
        meta = self.read_json(split)
        fn(meta)
        self.write_json(split, meta)

    def image_path(self, split, name):
        return os.path.join(self.root, split, name + ".png")


@pytest.fixture
def scene(tmp_path):
    return Scene(tmp_path / "scene")


def project(cam: Camera, p) -> tuple[float, float, float]:
    """World point -> (u, v) pixel coordinates (pixel centres at +0.5) and camera depth, via K and viewmat."""
    pc = cam.viewmat[:3, :3] @ np.asarray(p, np.float64) + cam.viewmat[:3, 3]
    uvw = cam.K @ pc
    return uvw[0] / uvw[2], uvw[1] / uvw[2], pc[2]


def composite(rgba, bg):
    a = rgba[..., 3:]
    return rgba[..., :3] * a + np.asarray(bg, np.float64) * (1.0 - a)


# --------------------------------------------------------------------------- conventions
def test_poses_are_world_to_camera_opencv(scene):
    ds = load_blender(scene.root)
    assert [v.name for v in ds.train] == ["r_0", "r_1", "r_2"]
    assert [v.name for v in ds.test] == ["r_0", "r_1"]
    for split, views in (("train", ds.train), ("test", ds.test)):
        for v in views:
            cam, eye = v.camera, scene.eyes[split, v.name]
            expected = Camera.look_at(eye, TARGET, UP, FOV_X, W, H).viewmat
            np.testing.assert_allclose(cam.viewmat, expected, atol=1e-9)
            np.testing.assert_allclose(cam.center, eye, atol=1e-9)
            # the look-at target lands on the image centre, in front of the camera
            u, v_, z = project(cam, TARGET)
            assert z > 0
            np.testing.assert_allclose([u, v_], [W / 2, H / 2], atol=1e-9)
            # a point above the target (world +z, Blender up) lands above the centre: smaller row
            u, v_, z = project(cam, TARGET + [0.0, 0.0, 0.3])
            assert v_ < H / 2 - 0.5 and abs(u - W / 2) < 1e-6
            # a point to the camera's right (Blender camera +x) lands right of the centre: larger column
            right = blender_c2w(eye, TARGET)[:3, 0]
            u, v_, z = project(cam, TARGET + 0.3 * right)
            assert u > W / 2 + 0.5 and abs(v_ - H / 2) < 1e-6


def test_intrinsics(scene):
    ds = load_blender(scene.root)
    f = 0.5 * W / math.tan(0.5 * FOV_X)
    for v in ds.train + ds.test:
        assert (v.camera.width, v.camera.height) == (W, H)
        np.testing.assert_allclose(v.camera.K, [[f, 0, W / 2], [0, f, H / 2], [0, 0, 1]], rtol=1e-12)


def test_per_frame_camera_angle_overrides_global(scene):
    scene.edit_json("train", lambda m: m["frames"][1].update(camera_angle_x=0.5))
    ds = load_blender(scene.root)
    f_global, f_frame = 0.5 * W / math.tan(0.5 * FOV_X), 0.5 * W / math.tan(0.25)
    assert ds.train[0].camera.K[0, 0] == pytest.approx(f_global)
    assert ds.train[1].camera.K[0, 0] == pytest.approx(f_frame)
    assert ds.train[1].camera.K[1, 1] == pytest.approx(f_frame)


# --------------------------------------------------------------------------- images
@pytest.mark.parametrize("background, bg",
                         [("white", (1, 1, 1)), ("black", (0, 0, 0)), ((0.2, 0.4, 0.6), (0.2, 0.4, 0.6))])
def test_compositing_and_alpha(scene, background, bg):
    ds = load_blender(scene.root, background=background)
    np.testing.assert_allclose(ds.background, bg, atol=1e-7)
    for split, views in (("train", ds.train), ("test", ds.test)):  # 8-bit train, 16-bit test
        for v in views:
            rgba = scene.images[split, v.name]
            assert v.image.dtype == np.float32 and v.image.shape == (H, W, 3)
            np.testing.assert_allclose(v.image, composite(rgba, bg), atol=1e-6)
            assert v.alpha is not None and v.alpha.dtype == np.float32
            np.testing.assert_allclose(v.alpha, rgba[..., 3], atol=1e-6)
            assert v.alpha[H // 4 :, 0].max() == 0.0 and v.alpha[:, -1].min() == 1.0
            assert 0.0 < v.alpha[H // 2, W // 2] < 1.0
            # fully transparent pixels are the background, opaque ones the image
            np.testing.assert_allclose(v.image[H // 2 :, 0], np.broadcast_to(bg, (H - H // 2, 3)), atol=1e-6)
            np.testing.assert_allclose(v.image[:, -1], rgba[:, -1, :3], atol=1e-6)


def test_rgb_images_have_no_alpha(scene):
    rgb = (np.random.default_rng(7).integers(0, 256, (H, W, 3))).astype(np.uint8)
    write_png(scene.image_path("train", "r_1"), rgb)
    ds = load_blender(scene.root, background="black")
    assert ds.train[1].alpha is None
    np.testing.assert_allclose(ds.train[1].image, rgb / 255.0, atol=1e-6)
    assert ds.train[0].alpha is not None


@pytest.mark.parametrize("K", [2, 3])
def test_resolution_downscale(scene, K):
    full = load_blender(scene.root, background="white")
    ds = load_blender(scene.root, background="white", resolution=K)
    w2, h2 = round(W / K), round(H / K)  # 10x8 for K=2, 7x5 for K=3 (K need not divide the size)
    f = 0.5 * W / math.tan(0.5 * FOV_X)
    for a, b in zip(full.train + full.test, ds.train + ds.test):
        assert (b.camera.width, b.camera.height) == (w2, h2)
        assert b.image.shape == (h2, w2, 3) and b.alpha.shape == (h2, w2)
        np.testing.assert_allclose(b.camera.K, [[f * w2 / W, 0, w2 / 2], [0, f * h2 / H, h2 / 2], [0, 0, 1]],
                                   rtol=1e-12)  # fmt: skip
        np.testing.assert_array_equal(b.camera.viewmat, a.camera.viewmat)
        # same projection geometry: the look-at target still lands on the image centre
        u, v, _ = project(b.camera, TARGET)
        np.testing.assert_allclose([u, v], [w2 / 2, h2 / 2], atol=1e-9)
        np.testing.assert_allclose(b.image, cv2.resize(a.image, (w2, h2), interpolation=cv2.INTER_AREA), atol=1e-5)
        np.testing.assert_allclose(b.alpha, cv2.resize(a.alpha, (w2, h2), interpolation=cv2.INTER_AREA), atol=1e-5)
    if K == 2:  # exact 2x2 box average
        a, b = full.train[0], ds.train[0]
        np.testing.assert_allclose(b.image, a.image.reshape(H // 2, 2, W // 2, 2, 3).mean((1, 3)), atol=1e-5)
        n = ds.test[0].normal
        assert n.shape == (h2, w2, 3)
        lens = np.linalg.norm(n, axis=-1)
        np.testing.assert_allclose(lens[ds.test[0].alpha > 0], 1.0, atol=1e-5)


def test_bad_arguments(scene):
    with pytest.raises(ValueError, match="resolution"):
        load_blender(scene.root, resolution=0)
    with pytest.raises(ValueError, match="resolution"):
        load_blender(scene.root, resolution=1.5)
    with pytest.raises(ValueError, match="background"):
        load_blender(scene.root, background="grey")


def test_normal_maps(scene):
    ds = load_blender(scene.root)
    v = ds.test[0]
    assert v.normal is not None and v.normal.dtype == np.float32 and v.normal.shape == (H, W, 3)
    fg = v.alpha > 0
    np.testing.assert_allclose(np.linalg.norm(v.normal[fg], axis=-1), 1.0, atol=1e-6)
    assert np.all(v.normal[~fg] == 0.0)
    np.testing.assert_allclose(v.normal[fg], scene.normal[fg], atol=1e-4)  # 16-bit quantisation
    assert ds.test[1].normal is None and all(t.normal is None for t in ds.train)


def test_file_paths_with_and_without_extension(scene):
    meta = scene.read_json("train")
    assert all(not fr["file_path"].endswith(".png") for fr in meta["frames"])
    assert all(fr["file_path"].endswith(".png") for fr in scene.read_json("test")["frames"])
    scene.edit_json("train", lambda m: m["frames"][1].update(file_path="./train/r_1.png"))  # mixed
    ds = load_blender(scene.root)
    assert [v.name for v in ds.train] == ["r_0", "r_1", "r_2"]
    np.testing.assert_allclose(ds.train[1].alpha, scene.images["train", "r_1"][..., 3], atol=1e-6)


def test_frames_kept_in_listed_order(scene):
    scene.edit_json("train", lambda m: m["frames"].reverse())
    ds = load_blender(scene.root)
    assert [v.name for v in ds.train] == ["r_2", "r_1", "r_0"]
    np.testing.assert_allclose(ds.train[0].camera.center, scene.eyes["train", "r_2"], atol=1e-9)


def test_test_split_falls_back_to_val_then_empty(scene):
    os.remove(scene.json_path("test"))
    ds = load_blender(scene.root)
    assert [v.name for v in ds.test] == ["r_0"]
    np.testing.assert_allclose(ds.test[0].camera.center, scene.eyes["val", "r_0"], atol=1e-9)
    os.remove(scene.json_path("val"))
    ds = load_blender(scene.root)
    assert ds.test == [] and len(ds.train) == 3


def test_splits_option(scene):
    ds = load_blender(scene.root, splits=(("train", "val"), "test"))
    assert len(ds.train) == 4 and len(ds.test) == 2
    ds = load_blender(scene.root, splits=("train", None))
    assert ds.test == []
    ds = load_blender(scene.root, splits=("train", "val"))
    assert [v.name for v in ds.test] == ["r_0"]


def test_dataset_metadata(scene):
    ds = load_blender(scene.root)
    assert ds.format == "blender" and ds.source == scene.root
    assert ds.points is None and ds.envmap_gt is None
    open(os.path.join(scene.root, "envmap_gt.exr"), "wb").close()
    ds = load_blender(scene.root)
    assert ds.envmap_gt == os.path.join(scene.root, "envmap_gt.exr")
    assert ds.scene_extent > 0 and len(ds.fingerprint()) == 16
    assert load_blender(scene.root, num_workers=1).fingerprint() == ds.fingerprint()


# --------------------------------------------------------------------------- dispatch
def test_detect_format_and_load_dataset(scene, tmp_path):
    assert detect_format(scene.root) == "blender"
    ds = load_dataset(scene.root, background="black", resolution=2)
    assert ds.format == "blender" and ds.train[0].image.shape == (H // 2, W // 2, 3)
    np.testing.assert_allclose(ds.background, 0.0)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DatasetError, match="transforms_train.json") as e:
        detect_format(empty)
    assert "empty" in str(e.value)
    with pytest.raises(DatasetError, match="no such folder"):
        load_dataset(tmp_path / "missing")
    with pytest.raises(ValueError, match="unknown dataset format"):
        load_dataset(scene.root, format="nope")


# --------------------------------------------------------------------------- errors
def _set_pose(split, i, fn):
    def edit(meta):
        m = np.array(meta["frames"][i]["transform_matrix"])
        meta["frames"][i]["transform_matrix"] = fn(m).tolist()

    return lambda s: s.edit_json(split, edit)


def _nan(m):
    m[0, 3] = float("nan")
    return m


def _inf(m):
    m[1, 1] = float("inf")
    return m


def _singular(m):
    m[:3, :3] = 0.0
    return m


def _scaled(m):
    m[:3, :3] *= 2.0
    return m


def _mirrored(m):
    m[:3, 0] *= -1.0
    return m


def _truncate(path):
    data = open(path, "rb").read()
    open(path, "wb").write(data[: len(data) // 2])


def _resize_image(s, split, name, w, h):
    write_png(s.image_path(split, name), make_rgba(99, 8, w, h))


ERRORS = {
    "no transforms json": (lambda s: [os.remove(s.json_path(x)) for x in ("train", "val", "test")],
                           "transforms_train.json"),
    "only test json": (lambda s: os.remove(s.json_path("train")), "transforms_train.json"),
    "invalid json": (lambda s: open(s.json_path("train"), "w").write('{"camera_angle_x": 0.8, "frames": ['),
                     "transforms_train.json"),
    "invalid test json": (lambda s: open(s.json_path("test"), "w").write("not json"), "transforms_test.json"),
    "missing camera_angle_x": (lambda s: s.edit_json("train", lambda m: m.pop("camera_angle_x")),
                               "transforms_train.json"),
    "missing frames": (lambda s: s.edit_json("train", lambda m: m.pop("frames")), "transforms_train.json"),
    "missing transform_matrix": (lambda s: s.edit_json("train", lambda m: m["frames"][1].pop("transform_matrix")),
                                 "r_1.png"),
    "missing image": (lambda s: os.remove(s.image_path("train", "r_1")), "r_1.png"),
    "missing test image": (lambda s: os.remove(s.image_path("test", "r_1")), os.path.join("test", "r_1.png")),
    "unreadable image": (lambda s: open(s.image_path("train", "r_1"), "wb").write(b"definitely not a png"),
                         "r_1.png"),
    "empty image": (lambda s: open(s.image_path("train", "r_1"), "wb").close(), "r_1.png"),
    "truncated image": (lambda s: _truncate(s.image_path("train", "r_1")), "r_1.png"),
    "truncated normal map": (lambda s: _truncate(os.path.join(s.root, "test", "r_0_normal.png")), "r_0_normal.png"),
    "normal map size": (lambda s: write_png(os.path.join(s.root, "test", "r_0_normal.png"),
                                            np.zeros((H, W + 2, 3), np.uint16)), "r_0_normal.png"),
    "image size differs": (lambda s: _resize_image(s, "train", "r_2", W + 1, H), "r_2.png"),
    "test image size differs": (lambda s: _resize_image(s, "test", "r_1", W, H - 2), "r_1.png"),
    "image size differs from w/h": (lambda s: s.edit_json("train", lambda m: m.update(w=W + 2, h=H)), "r_0.png"),
    "NaN in pose": (_set_pose("train", 1, _nan), "r_1.png"),
    "Inf in pose": (_set_pose("train", 2, _inf), "r_2.png"),
    "singular pose": (_set_pose("train", 1, _singular), "r_1.png"),
    "scaled pose": (_set_pose("train", 1, _scaled), "r_1.png"),
    "mirrored pose": (_set_pose("test", 0, _mirrored), os.path.join("test", "r_0.png")),
}


@pytest.mark.parametrize("case", list(ERRORS))
def test_errors_name_the_file(scene, case):
    breaker, must_contain = ERRORS[case]
    load_blender(scene.root)  # loads before the damage
    breaker(scene)
    with pytest.raises(DatasetError) as e:
        load_blender(scene.root)
    msg = str(e.value)
    assert must_contain in msg, f"{case}: {msg!r} does not name {must_contain!r}"
    assert "\n" not in msg, f"{case}: error message should be one line: {msg!r}"


def test_missing_folder(tmp_path):
    with pytest.raises(DatasetError, match="no such folder") as e:
        load_blender(tmp_path / "nope")
    assert "nope" in str(e.value) and "\n" not in str(e.value)
    f = tmp_path / "file.txt"
    f.write_text("x")
    with pytest.raises(DatasetError, match="not a folder"):
        load_blender(f)
