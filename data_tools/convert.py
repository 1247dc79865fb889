"""Write a loaded :class:`~warpgs.dataset.Dataset` in other formats (COLMAP, instant-ngp): for exchanging
camera sets with other tools, and for checking that every loader sees the same scene.

Views are written in an order where every 8th one (sorted by file name) is a test view, so the loaders'
default every-8th split recovers the original train/test split whenever ``n_test == ceil(n / 8)``; COLMAP
also gets a ``test_list.txt``. Images are written as they are in the dataset (composited onto its background),
as opaque PNGs; load them with the same background.
"""

from __future__ import annotations

import json
import os

import cv2
import numpy as np

from warpgs.dataset import Dataset


def _ordered(ds: Dataset):
    """(file stem, view, is_test) with test views at positions 0, 8, 16, ... while they last."""
    train, test = list(ds.train), list(ds.test)
    out = []
    total = len(train) + len(test)
    for p in range(total):
        take_test = bool((p % 8 == 0 and test) or not train)
        v = test.pop(0) if take_test else train.pop(0)
        out.append((f"{p:04d}_{v.name}", v, take_test))
    return out


def _write_rgba(path: str, view) -> None:
    # the view's image is already composited onto the dataset background: write it opaque, so a loader that
    # composites RGBA onto its background does not do it twice
    a = np.ones(view.image.shape[:2], np.float32)
    rgba = np.concatenate([view.image, a[..., None]], -1)
    img = (np.clip(rgba, 0, 1) * 255 + 0.5).astype(np.uint8)
    if not cv2.imwrite(path, img[..., [2, 1, 0, 3]]):
        raise OSError(f"could not write {path}")


def to_colmap(ds: Dataset, out_dir: str, points: np.ndarray | None = None, colors: np.ndarray | None = None) -> str:
    """A COLMAP scene folder (``images/``, ``sparse/0`` binary, ``test_list.txt``) with one PINHOLE camera per
    distinct intrinsics and the given points (default: the dataset's)."""
    import pycolmap

    os.makedirs(os.path.join(out_dir, "images"), exist_ok=True)
    os.makedirs(os.path.join(out_dir, "sparse", "0"), exist_ok=True)
    rec = pycolmap.Reconstruction()
    cams: dict = {}
    tests = []
    for i, (stem, v, is_test) in enumerate(_ordered(ds)):
        c = v.camera
        key = (c.width, c.height, *np.round(c.K[[0, 1, 0, 1], [0, 1, 2, 2]], 6))
        if key not in cams:
            cams[key] = len(cams) + 1
            rec.add_camera_with_trivial_rig(pycolmap.Camera(
                model="PINHOLE", width=c.width, height=c.height, camera_id=cams[key],
                params=[c.K[0, 0], c.K[1, 1], c.K[0, 2], c.K[1, 2]]))  # fmt: skip
        name = stem + ".png"
        _write_rgba(os.path.join(out_dir, "images", name), v)
        rec.add_image_with_trivial_frame(pycolmap.Image(name=name, camera_id=cams[key], image_id=i + 1),
                                         pycolmap.Rigid3d(c.viewmat[:3, :4]))  # fmt: skip
        if is_test:
            tests.append(name)
    pts = ds.points if points is None else points
    cols = ds.point_colors if colors is None else colors
    if pts is not None:
        cols = np.full_like(pts, 0.5) if cols is None else cols
        for p, col in zip(pts, cols):
            rec.add_point3D(np.asarray(p, np.float64), pycolmap.Track(), (np.clip(col, 0, 1) * 255).astype(np.uint8))
    rec.write(os.path.join(out_dir, "sparse", "0"))
    with open(os.path.join(out_dir, "test_list.txt"), "w") as f:
        f.write("\n".join(tests) + "\n")
    return out_dir


def to_ingp(ds: Dataset, out_dir: str) -> str:
    """An instant-ngp ``transforms.json`` (per-frame intrinsics, OpenGL camera-to-world) with RGBA images."""
    os.makedirs(os.path.join(out_dir, "images"), exist_ok=True)
    frames = []
    for stem, v, _ in _ordered(ds):
        c = v.camera
        _write_rgba(os.path.join(out_dir, "images", stem + ".png"), v)
        c2w = np.linalg.inv(c.viewmat)
        c2w[:3, 1:3] *= -1  # OpenCV camera axes -> OpenGL (y up, z back)
        frames.append(dict(file_path=f"images/{stem}.png", transform_matrix=c2w.tolist(), fl_x=c.K[0, 0],
                           fl_y=c.K[1, 1], cx=c.K[0, 2], cy=c.K[1, 2], w=c.width, h=c.height))  # fmt: skip
    with open(os.path.join(out_dir, "transforms.json"), "w") as f:
        json.dump(dict(frames=frames), f, indent=1)
    return out_dir
