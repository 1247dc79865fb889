"""The dataset abstraction every loader produces (Blender, and later COLMAP / LLFF / instant-ngp).

A :class:`Dataset` holds train and test :class:`View` s: a :class:`~warpgs.camera.Camera`, the image already
composited onto the background (float32 RGB in [0, 1]), and optional ground truth (alpha mask, world-space
normals). Images are decoded once by the loader and uploaded to the training device once, on first use.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from .camera import Camera


class DatasetError(ValueError):
    """A dataset that cannot be used (missing or unreadable files, inconsistent sizes, bad poses)."""


@dataclass
class View:
    camera: Camera
    image: np.ndarray  # float32 [H, W, 3], composited onto the dataset background
    name: str
    alpha: np.ndarray | None = None  # float32 [H, W] ground-truth alpha / mask
    normal: np.ndarray | None = None  # float32 [H, W, 3] world-space unit normals (ground truth)
    _device_images: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        H, W = self.camera.height, self.camera.width
        if self.image.shape != (H, W, 3):
            raise DatasetError(f"view {self.name!r}: image is {self.image.shape}, camera says {H}x{W}")
        for what, a, shape in (("alpha", self.alpha, (H, W)), ("normal", self.normal, (H, W, 3))):
            if a is not None and a.shape != shape:
                raise DatasetError(f"view {self.name!r}: {what} map is {a.shape}, expected {shape}")

    def image_on(self, device) -> wp.array:
        """The image as an [H, W] vec3 Warp array on ``device`` (uploaded once)."""
        key = str(wp.get_device(device))
        if key not in self._device_images:
            self._device_images[key] = wp.array(np.ascontiguousarray(self.image, np.float32), dtype=wp.vec3,
                                                device=device)  # fmt: skip
        return self._device_images[key]


@dataclass
class Dataset:
    train: list[View]
    test: list[View]
    background: np.ndarray  # (3,) RGB the images are composited onto
    source: str = ""  # where it was loaded from
    format: str = ""  # "blender", "colmap", ...
    points: np.ndarray | None = None  # [P, 3] initial points, if the format has them
    point_colors: np.ndarray | None = None  # [P, 3] in [0, 1]
    envmap_gt: str | None = None  # path of a ground-truth equirectangular env map, if known
    load_options: dict = field(default_factory=dict)  # how it was loaded (images, resolution, ...): runs record it

    def __post_init__(self):
        if not self.train:
            raise DatasetError(f"{self.source or 'dataset'}: no training views")
        self.background = np.asarray(self.background, np.float32).reshape(3)

    def composite_masks(self):
        """Composite every training image that has a mask (``View.alpha``) onto the background: what the mask
        excludes becomes background, which the renderer reproduces with transparency."""
        for v in self.train:
            if v.alpha is not None:
                a = v.alpha[..., None]
                v.image = (v.image * a + self.background * (1.0 - a)).astype(np.float32)
                v._device_images.clear()

    @property
    def scene_extent(self) -> float:
        """1.1 x the largest distance of a training camera from their mean centre (the reference's
        ``cameras_extent``; it scales the position learning rate and densification)."""
        centers = np.stack([v.camera.center for v in self.train])
        radius = float(np.linalg.norm(centers - centers.mean(0), axis=1).max())
        return 1.1 * max(radius, 1e-6)

    def fingerprint(self, poses_only: bool = False) -> str:
        """A hash of the cameras, image names and sizes: a checkpoint trained on another dataset is refused.
        ``poses_only``: names and poses alone (the same scene loaded at another resolution)."""
        h = hashlib.sha256()
        for split, views in (("train", self.train), ("test", self.test)):
            h.update(split.encode())
            for v in views:
                h.update(v.name.encode())
                if not poses_only:
                    h.update(np.asarray([v.camera.width, v.camera.height], np.int64).tobytes())
                h.update(np.round(v.camera.viewmat, 5).astype(np.float64).tobytes())
                if not poses_only:
                    h.update(np.round(v.camera.K, 4).astype(np.float64).tobytes())
        if not poses_only:
            h.update(np.round(self.background, 4).astype(np.float64).tobytes())
        return h.hexdigest()[:16]
