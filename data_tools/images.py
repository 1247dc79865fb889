"""Shared helpers for loaders of real captures (COLMAP, LLFF, instant-ngp): image folders, downscaling with
correctly scaled intrinsics, the every-8th test split, masks, and OpenCV undistortion maps.

Conventions (the same as the rest of warpgs):

* Pixel centres at +0.5: pixel column ``i`` covers ``[i, i + 1)``; ``K`` uses that convention (COLMAP's too).
  OpenCV's remap/undistort functions put pixel centres at integers; :func:`opencv_undistorter` converts
  (``cx - 0.5``, ``cy - 0.5`` on the way in, map values are OpenCV pixel indices on the way out).
* Images are float32 RGB ``[H, W, 3]`` in [0, 1] (:func:`read_image`), masks float32 ``[H, W]`` in [0, 1]
  (1 = foreground / keep).
* ``resolution=K`` downscales to ``round(W / K) x round(H / K)`` (at least 1, K need not divide the size) with
  ``cv2.INTER_AREA``; ``fx, cx`` scale by ``W' / W`` and ``fy, cy`` by ``H' / H`` (:func:`scale_intrinsics`,
  exact for area averaging with +0.5 pixel centres). The same rule rescales a camera to an ``images_N`` folder.
* Test split: names sorted, every ``test_every``-th (index % test_every == 0, the first included) is a test
  view (the reference 3DGS ``llffhold = 8`` rule); ``test_every`` 0 / None: no test views.
* Errors are one-line :class:`~warpgs.dataset.DatasetError` naming the file or folder.

API (kept small and stable; other loaders import it):

``IMAGE_EXTS``, ``read_image(file)``, ``list_images(folder)``, ``find_by_stem(folder, stem)``,
``mask_folder_name(images)``, ``read_mask(file)``, ``read_rgb(file, background)``, ``composite(rgb, alpha,
background)``, ``check_resolution(resolution)``, ``downscaled_size(width, height, resolution)``,
``scale_intrinsics(K, old_size, new_size)``, ``resize_area(a, size)``, ``split_every(names, test_every)``,
``Undistorter`` (``K``, ``size``, ``map_x``, ``map_y``, ``valid``, ``apply(a, fill=None)``),
``opencv_undistorter(K, dist, size, new_K=None, fisheye=False)``.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field

import numpy as np

from warpgs.dataset import DatasetError

from .blender import _IMAGE_EXTS, read_image  # noqa: F401  (re-exported)

IMAGE_EXTS = _IMAGE_EXTS  # lower-case extensions recognised as images (".png", ".jpg", ...)


# ---------------------------------------------------------------------------------------------- folders


def scene_file(path, name: str, kind: str) -> tuple[str, str]:
    """(root, root/name) of a scene folder that must hold ``name``; one-line DatasetError otherwise
    (``kind``, e.g. "an LLFF", names the format in the message)."""
    root = os.fspath(path)
    if not os.path.isdir(root):
        raise DatasetError(f"{root}: no such folder" if not os.path.exists(root) else f"{root}: not a folder")
    file = os.path.join(root, name)
    if not os.path.isfile(file):
        raise DatasetError(f"{file}: not found, not {kind} scene folder")
    return root, file


def list_images(folder: str) -> list[str]:
    """File names (not paths) of the images directly in ``folder`` (extension in :data:`IMAGE_EXTS`, any
    case; hidden files skipped), sorted. Raises :class:`DatasetError` when the folder does not exist."""
    folder = os.fspath(folder)
    if not os.path.isdir(folder):
        raise DatasetError(f"{folder}: image folder not found" if not os.path.exists(folder)
                           else f"{folder}: not a folder")  # fmt: skip
    return sorted(f for f in os.listdir(folder)
                  if not f.startswith(".") and os.path.splitext(f)[1].lower() in IMAGE_EXTS
                  and os.path.isfile(os.path.join(folder, f)))  # fmt: skip


def find_by_stem(folder: str, stem: str) -> str | None:
    """The path of an image in ``folder`` whose name without extension is ``stem`` (any image extension),
    or None. ``stem`` may contain sub-folders (``"cam0/img_001"``). Used for masks: ``masks/img_001.png``
    for ``images/img_001.jpg``; ``masks/img_001.jpg.png`` (the full image name plus an extension) is also
    accepted. Several candidates: ``.png`` first, then sorted."""
    folder = os.fspath(folder)
    sub, base = os.path.split(stem)
    d = os.path.join(folder, sub)
    if not os.path.isdir(d):
        return None
    cands = sorted(f for f in os.listdir(d)
                   if os.path.splitext(f)[0] == base and os.path.splitext(f)[1].lower() in IMAGE_EXTS)  # fmt: skip
    if not cands:
        return None
    cands.sort(key=lambda f: os.path.splitext(f)[1].lower() != ".png")
    return os.path.join(d, cands[0])


def mask_folder_name(images: str = "images") -> str:
    """The mask folder that goes with an image folder: ``images`` -> ``masks``, ``images_4`` -> ``masks_4``
    (any other name -> ``masks``; the suffix after the last ``_<digits>`` is kept)."""
    m = re.search(r"_(\d+)$", os.path.basename(os.path.normpath(images)))
    return f"masks_{m.group(1)}" if m else "masks"


# ---------------------------------------------------------------------------------------------- pixels


def read_mask(file: str) -> np.ndarray:
    """A mask image as float32 ``[H, W]`` in [0, 1] (1 = foreground). Grey images: the grey value; RGB: the
    mean of the channels; RGBA: the alpha channel, unless it is fully opaque (then the RGB mean). 8/16-bit or
    float. Raises :class:`DatasetError` naming the file (via :func:`read_image`)."""
    m = read_image(file)
    if m.shape[2] == 4 and float(m[..., 3].min()) < 1.0:
        out = m[..., 3]
    else:
        out = m[..., :3].mean(axis=2)
    return np.ascontiguousarray(np.clip(out, 0.0, 1.0), np.float32)


def composite(rgb: np.ndarray, alpha: np.ndarray, background) -> np.ndarray:
    """``rgb * alpha + background * (1 - alpha)``, float32 ``[H, W, 3]``."""
    a = np.asarray(alpha, np.float32)[..., None]
    bg = np.asarray(background, np.float32).reshape(1, 1, 3)
    return np.ascontiguousarray(rgb[..., :3] * a + bg * (1.0 - a), np.float32)


def read_rgb(file: str, background) -> tuple[np.ndarray, np.ndarray | None]:
    """Decode an image (:func:`read_image`): ``(rgb [H, W, 3], None)``, or for an RGBA file
    ``(rgb composited onto background, alpha [H, W])``."""
    img = read_image(file)
    if img.shape[2] == 4:
        alpha = np.ascontiguousarray(np.clip(img[..., 3], 0.0, 1.0), np.float32)
        return composite(img, alpha, background), alpha
    return img, None


# ---------------------------------------------------------------------------------------------- sizes


def check_resolution(resolution) -> int:
    """``resolution`` as an int >= 1, else ValueError (a caller bug / bad CLI value, not a dataset error)."""
    if not isinstance(resolution, (int, np.integer)) or isinstance(resolution, bool) or resolution < 1:
        raise ValueError(f"resolution must be an integer >= 1 (downscale factor), got {resolution!r}")
    return int(resolution)


def downscaled_size(width: int, height: int, resolution: int) -> tuple[int, int]:
    """``(round(W / K), round(H / K))``, each at least 1."""
    return max(1, round(width / resolution)), max(1, round(height / resolution))


def scale_intrinsics(K, old_size: tuple[int, int], new_size: tuple[int, int]) -> np.ndarray:
    """``K`` (3x3, +0.5 pixel centres) for the image resized from ``old_size = (W, H)`` to ``new_size``:
    row 0 (fx, skew, cx) times ``W' / W``, row 1 (fy, cy) times ``H' / H``. Returns a new float64 array."""
    K = np.array(K, np.float64).reshape(3, 3)
    K[0] *= new_size[0] / old_size[0]
    K[1] *= new_size[1] / old_size[1]
    return K


def resize_area(a: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize ``[H, W]`` or ``[H, W, C]`` to ``size = (W', H')`` with ``cv2.INTER_AREA`` (no-op when equal);
    the channel axis is kept. float32 out."""
    import cv2

    a = np.asarray(a, np.float32)
    if (a.shape[1], a.shape[0]) == tuple(size):
        return np.ascontiguousarray(a)
    out = cv2.resize(a, tuple(int(s) for s in size), interpolation=cv2.INTER_AREA)
    if a.ndim == 3 and out.ndim == 2:
        out = out[..., None]
    return np.ascontiguousarray(out, np.float32)


# ---------------------------------------------------------------------------------------------- split


def split_every(names, test_every: int | None = 8) -> tuple[list[str], list[str]]:
    """Sort ``names`` and split them: ``(train, test)`` with every ``test_every``-th name (sorted index %
    test_every == 0) in test. ``test_every`` None or 0: everything is train."""
    names = sorted(names)
    if not test_every:
        return names, []
    if int(test_every) < 0:
        raise ValueError(f"test_every must be >= 0, got {test_every!r}")
    k = int(test_every)
    return [n for i, n in enumerate(names) if i % k != 0], [n for i, n in enumerate(names) if i % k == 0]


# ---------------------------------------------------------------------------------------------- undistortion


@dataclass
class Undistorter:
    """An undistortion remap, computed once per camera and applied to every image (and mask) of it.

    ``map_x, map_y``: float32 ``[H', W']`` source pixel coordinates in OpenCV's convention (pixel centres at
    integers) for each output pixel; ``K``: the output (pinhole) intrinsics, +0.5 convention; ``size``:
    ``(W', H')`` of the output; ``src_size``: ``(W, H)`` of the distorted input. ``valid``: bool ``[H', W']``,
    True where the source point lies inside the input image (within its pixel area ``[-0.5, W - 0.5]``);
    elsewhere the information was lost (or never captured)."""

    map_x: np.ndarray
    map_y: np.ndarray
    K: np.ndarray
    src_size: tuple[int, int]
    valid: np.ndarray = field(init=False)

    def __post_init__(self):
        self.map_x = np.ascontiguousarray(self.map_x, np.float32)
        self.map_y = np.ascontiguousarray(self.map_y, np.float32)
        self.K = np.asarray(self.K, np.float64).reshape(3, 3)
        W, H = self.src_size
        mx, my = self.map_x, self.map_y
        self.valid = (np.isfinite(mx) & np.isfinite(my) & (mx >= -0.5) & (mx <= W - 0.5)
                      & (my >= -0.5) & (my <= H - 0.5))  # fmt: skip
        self.map_x = np.where(self.valid, mx, -1e4).astype(np.float32)  # NaNs would upset cv2.remap
        self.map_y = np.where(self.valid, my, -1e4).astype(np.float32)

    @property
    def size(self) -> tuple[int, int]:
        return int(self.map_x.shape[1]), int(self.map_x.shape[0])

    def apply(self, a: np.ndarray, fill=None) -> np.ndarray:
        """Remap ``[H, W]`` or ``[H, W, C]`` (bilinear; edge pixels replicated for the half pixel at the
        border). ``fill`` (scalar or per-channel): value written where not :attr:`valid` (default: 0)."""
        import cv2

        a = np.asarray(a, np.float32)
        if (a.shape[1], a.shape[0]) != tuple(self.src_size):
            raise ValueError(f"undistort: image is {a.shape[1]}x{a.shape[0]}, the camera is "
                             f"{self.src_size[0]}x{self.src_size[1]}")  # fmt: skip
        out = cv2.remap(a, self.map_x, self.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        if a.ndim == 3 and out.ndim == 2:
            out = out[..., None]
        fill_v = np.zeros(a.shape[2:], np.float32) if fill is None else np.broadcast_to(
            np.asarray(fill, np.float32), a.shape[2:])  # fmt: skip
        out = np.where(self.valid.reshape(self.valid.shape + (1,) * (a.ndim - 2)), out, fill_v)
        return np.ascontiguousarray(out, np.float32)


def opencv_undistorter(K, dist, size: tuple[int, int], new_K=None, fisheye: bool = False) -> Undistorter:
    """The undistortion map of an OpenCV camera model.

    Args:
        K: 3x3 intrinsics of the distorted camera, +0.5 pixel centres (COLMAP / warpgs convention).
        dist: OpenCV distortion coefficients: ``(k1, k2, p1, p2[, k3[, k4, k5, k6]])`` for the standard
            model (``cv2.initUndistortRectifyMap``), ``(k1, k2, k3, k4)`` for ``fisheye=True``
            (``cv2.fisheye``, the equidistant model of COLMAP's OPENCV_FISHEYE).
        size: ``(W, H)`` of the distorted images; the output has the same size.
        new_K: 3x3 output pinhole intrinsics (+0.5 convention); default ``K`` itself (same fx, fy, cx, cy:
            no zoom, so pixels near the border whose source falls outside the input are not :attr:`valid`).
            Pass e.g. a ``cv2.getOptimalNewCameraMatrix(..., alpha=0)`` result (shifted to +0.5) to crop.
    """
    import cv2

    K = np.asarray(K, np.float64).reshape(3, 3)
    new_K = K if new_K is None else np.asarray(new_K, np.float64).reshape(3, 3)
    shift = np.array([[1.0, 0.0, -0.5], [0.0, 1.0, -0.5], [0.0, 0.0, 1.0]])  # +0.5 centres -> OpenCV's
    Kc, Pc = shift @ K, shift @ new_K
    d = np.asarray(dist, np.float64).reshape(-1)
    W, H = int(size[0]), int(size[1])
    if fisheye:
        if d.size != 4:
            raise ValueError(f"fisheye distortion needs 4 coefficients (k1..k4), got {d.size}")
        mx, my = cv2.fisheye.initUndistortRectifyMap(Kc, d.reshape(4, 1), np.eye(3), Pc, (W, H), cv2.CV_32FC1)
    else:
        if d.size not in (4, 5, 8, 12, 14):
            raise ValueError(f"OpenCV distortion needs 4, 5, 8, 12 or 14 coefficients, got {d.size}")
        mx, my = cv2.initUndistortRectifyMap(Kc, d, np.eye(3), Pc, (W, H), cv2.CV_32FC1)
    return Undistorter(mx, my, new_K.copy(), (W, H))
