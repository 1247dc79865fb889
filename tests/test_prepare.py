"""``warpgs prepare`` (data_tools/sfm.py) the way a user meets it: photos in, a COLMAP dataset out, then trained.

The photos: 24 views of the built-in ``diffuse`` scene with ``textured=True`` (dead-leaves texture on the
objects, a floor and the walls around them: what SIFT needs) on an ``orbit`` walk (neighbours 15 degrees apart),
256 x 256, one ray per pixel, saved as JPEG (quality 95), plus a disc mask per photo. ``warpgs prepare`` runs
with its defaults (exhaustive matching, one SIMPLE_RADIAL camera) and ``--resolution 4 --masks``.

Checks: at least 22 of 24 photos registered; after a similarity alignment (Umeyama, with scale) of the
estimated camera centres onto the true ones, every centre within 1 % of the scene radius (the largest distance
of a true centre from their mean); the dataset layout and what the COLMAP loader reads from it; a short
training (300 iterations of the quick preset at 64 px, reflection off) on the result within 1 dB test PSNR of
the same training on the true cameras (true poses and intrinsics, the original photos, and the SfM points
moved into the true frame by the alignment: the same starting point). And the one-line errors.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import cv2
import numpy as np
import pycolmap
import pytest

from warpgs.data_tools.loaders import load_dataset
from warpgs.data_tools.synthetic import generate

N_PHOTOS, SIZE = 24, 256
TRAIN_ARGS = ["--resolution", "4", "--preset", "quick", "--iterations", "300", "--reflection", "off",
              "--no-progress"]  # fmt: skip


def warpgs(*args, timeout=600):
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    return subprocess.run([sys.executable, "-m", "warpgs.cli.main", *map(str, args)], capture_output=True,
                          text=True, env=env, timeout=timeout)  # fmt: skip


def one_line_error(p, what):
    assert p.returncode == 2, (p.returncode, p.stdout, p.stderr)
    lines = [ln for ln in p.stderr.splitlines() if ln.startswith("warpgs: error:")]
    assert len(lines) == 1 and what in lines[0], p.stderr
    assert "Traceback" not in p.stderr


def umeyama(src: np.ndarray, dst: np.ndarray):
    """(s, R, t) minimising sum |s R src + t - dst|^2 (Umeyama 1991)."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    U, S, Vt = np.linalg.svd(xd.T @ xs / len(src))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = float(np.trace(np.diag(S) @ D) / (xs**2).sum(1).mean())
    return s, R, mu_d - s * R @ mu_s


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """The photos, masks and true camera-to-world matrices (OpenCV axes) by photo name."""
    root = tmp_path_factory.mktemp("capture")
    scene = generate(str(root / "scene"), "diffuse", SIZE, SIZE, n_train=N_PHOTOS, n_test=0, seed=0, textured=True,
                     cameras="orbit", supersample=1)  # fmt: skip
    photos, masks = root / "photos", root / "masks"
    photos.mkdir()
    masks.mkdir()
    meta = json.loads((root / "scene" / "transforms_train.json").read_text())
    disc = np.zeros((SIZE, SIZE), np.uint8)
    cv2.circle(disc, (SIZE // 2, SIZE // 2), int(0.4 * SIZE), 255, -1)
    c2w = {}
    for fr in meta["frames"]:
        i = int(fr["file_path"].rsplit("_", 1)[1])
        name = f"view_{i:02d}.jpg"
        img = cv2.imread(os.path.join(scene, fr["file_path"] + ".png"), cv2.IMREAD_COLOR)
        assert cv2.imwrite(str(photos / name), img, [cv2.IMWRITE_JPEG_QUALITY, 95])
        assert cv2.imwrite(str(masks / f"view_{i:02d}.png"), disc)
        c2w[name] = np.asarray(fr["transform_matrix"]) @ np.diag([1.0, -1.0, -1.0, 1.0])  # Blender -> OpenCV axes
    focal = 0.5 * SIZE / np.tan(0.5 * meta["camera_angle_x"])
    return {"root": root, "photos": photos, "masks": masks, "c2w": c2w, "focal": focal}


@pytest.fixture(scope="module")
def prepared(capture):
    out = capture["root"] / "dataset"
    p = warpgs("prepare", capture["photos"], "--out", out, "--resolution", "4", "--masks", capture["masks"])
    assert p.returncode == 0, p.stderr
    assert "Traceback" not in p.stderr
    return out, p


@pytest.fixture(scope="module")
def alignment(capture, prepared):
    rec = pycolmap.Reconstruction(str(prepared[0] / "sparse" / "0"))
    names = sorted(im.name for im in rec.images.values())
    est = np.array([rec.find_image_with_name(n).projection_center() for n in names])
    true = np.array([capture["c2w"][n][:3, 3] for n in names])
    s, R, t = umeyama(est, true)
    err = np.linalg.norm((s * (R @ est.T)).T + t - true, axis=1)
    radius = float(np.linalg.norm(true - true.mean(0), axis=1).max())
    return {"rec": rec, "names": names, "sim": (s, R, t), "error_pct": 100.0 * err / radius}


def test_registers_and_aligns_with_the_true_cameras(prepared, alignment):
    _, p = prepared
    assert f"registered {len(alignment['names'])} / {N_PHOTOS} photos" in p.stdout, p.stdout
    for stage in ("reading", "features", "matching", "mapping", "undistorting"):
        assert stage in p.stderr, f"no progress bar for {stage}"
    err = alignment["error_pct"]
    print(f"\nprepare: registered {len(alignment['names'])} / {N_PHOTOS}, {alignment['rec'].num_points3D()} points, "
          f"camera centres after alignment: max {err.max():.3f} % / mean {err.mean():.3f} % of the scene radius")
    assert len(alignment["names"]) >= 22
    assert err.max() < 1.0


def test_dataset_layout_and_what_the_loader_reads(prepared, alignment):
    out, _ = prepared
    assert sorted(os.listdir(out)) == ["images", "images_4", "masks", "masks_4", "sparse"]
    rec = alignment["rec"]
    assert {c.model.name for c in rec.cameras.values()} == {"PINHOLE"}
    cam = next(iter(rec.cameras.values()))
    ds = load_dataset(str(out))
    views = ds.train + ds.test
    assert sorted(v.name + ".jpg" for v in views) == alignment["names"]
    for v in views:
        assert v.image.shape == (cam.height, cam.width, 3) and v.alpha is not None
        assert 0.0 < float((v.alpha > 0.5).mean()) < 1.0  # the disc, undistorted with its photo
    small = load_dataset(str(out), images="images_4")
    v4 = small.train[0]
    assert v4.image.shape[:2] == (round(cam.height / 4), round(cam.width / 4)) and v4.alpha is not None
    np.testing.assert_allclose(v4.camera.viewmat, ds.train[0].camera.viewmat)


def _true_dataset(capture, alignment, out):
    """The same photos with their true cameras and the SfM points moved into the true frame."""
    s, R, t = alignment["sim"]
    f = capture["focal"]
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(pycolmap.Camera(model="PINHOLE", width=SIZE, height=SIZE, camera_id=1,
                                                    params=[f, f, SIZE / 2, SIZE / 2]))  # fmt: skip
    (out / "images").mkdir(parents=True)
    for i, name in enumerate(alignment["names"]):
        viewmat = np.linalg.inv(capture["c2w"][name])
        rec.add_image_with_trivial_frame(pycolmap.Image(name=name, camera_id=1, image_id=i + 1),
                                         pycolmap.Rigid3d(viewmat[:3, :4]))  # fmt: skip
        (out / "images" / name).write_bytes((capture["photos"] / name).read_bytes())
    for p in alignment["rec"].points3D.values():
        rec.add_point3D(s * R @ p.xyz + t, pycolmap.Track(), p.color)
    (out / "sparse" / "0").mkdir(parents=True)
    rec.write(str(out / "sparse" / "0"))
    return out


def test_training_on_the_estimated_cameras_matches_the_true_ones(capture, prepared, alignment):
    truth = _true_dataset(capture, alignment, capture["root"] / "truth")
    psnr = {}
    for name, data in (("estimated", prepared[0]), ("true", truth)):
        run = capture["root"] / f"run_{name}"
        p = warpgs("train", data, "--out", run, *TRAIN_ARGS)
        assert p.returncode == 0, p.stderr
        psnr[name] = json.loads((run / "summary.json").read_text())["test"]["psnr"]
    print(f"\nprepare: test PSNR after 300 iterations, estimated cameras {psnr['estimated']:.2f} dB, "
          f"true cameras {psnr['true']:.2f} dB")
    assert psnr["estimated"] > psnr["true"] - 1.0


def test_sequential_matcher(capture, tmp_path):
    """Photos in walking order, each matched with its next 6: the same walk registers."""
    p = warpgs("prepare", capture["photos"], "--out", tmp_path / "seq", "--matcher", "sequential", "--overlap", 6,
               "--no-progress")  # fmt: skip
    assert p.returncode == 0, p.stderr
    rec = pycolmap.Reconstruction(str(tmp_path / "seq" / "sparse" / "0"))
    assert rec.num_reg_images() >= 22, p.stdout


@pytest.mark.parametrize("case", ["too_few", "unreadable", "no_model", "mixed_sizes", "out_not_empty",
                                  "bad_resolution", "no_folder"])  # fmt: skip
def test_bad_input_is_one_line_exit_2(tmp_path, capture, case):
    photos, out = tmp_path / "photos", tmp_path / "out"
    photos.mkdir()
    src = sorted(capture["photos"].iterdir())
    if case in ("unreadable", "mixed_sizes", "out_not_empty", "bad_resolution"):
        for f in src[:4]:
            (photos / f.name).write_bytes(f.read_bytes())
    if case == "too_few":
        (photos / src[0].name).write_bytes(src[0].read_bytes())
        (photos / "notes.txt").write_text("not a photo")
        p, what = warpgs("prepare", photos, "--out", out), "1 photo(s) found, at least 3 needed"
    elif case == "unreadable":
        (photos / "view_99.jpg").write_bytes(b"\xff\xd8\xff\xe0 truncated")
        p, what = warpgs("prepare", photos, "--out", out), "view_99.jpg: not a readable image"
    elif case == "no_model":
        for i in range(4):  # featureless: nothing to match
            cv2.imwrite(str(photos / f"grey_{i}.png"), np.full((64, 64, 3), 128, np.uint8))
        p, what = warpgs("prepare", photos, "--out", out, "--no-progress"), "no photo could be registered"
    elif case == "mixed_sizes":
        cv2.imwrite(str(photos / "view_98.png"), np.zeros((32, 48, 3), np.uint8))
        p, what = warpgs("prepare", photos, "--out", out), "48x32, but view_"
    elif case == "out_not_empty":
        out.mkdir()
        (out / "keep.txt").write_text("mine")
        p, what = warpgs("prepare", photos, "--out", out), "exists and is not an empty folder"
    elif case == "bad_resolution":
        p, what = warpgs("prepare", photos, "--out", out, "--resolution", "4,x"), "--resolution must be integers"
    else:
        p, what = warpgs("prepare", tmp_path / "nope", "--out", out), "nope: no such folder"
    one_line_error(p, what)
    if case == "out_not_empty":
        assert os.listdir(out) == ["keep.txt"]
    else:
        assert not os.path.exists(out), "nothing may be written for bad input"
    assert not [f for f in os.listdir(tmp_path) if ".tmp-" in f], "the work folder must be removed"
