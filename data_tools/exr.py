"""Panorama and EXR I/O: read and write linear float RGB images (environment maps, depth and normal maps).

Equirectangular convention (the same as Blender's world and ``warpgs.kernels.envmap``): world z up, a direction
(x, y, z) maps to u = 0.5 - atan2(y, x) / (2 pi), v = acos(z) / pi, (u, v) = (0, 0) at the top-left corner.
"""

from __future__ import annotations

import os

import numpy as np

from warpgs.atomic import atomic_path


class ImageReadError(ValueError):
    """A file that cannot be read as an image (missing, truncated, wrong format)."""


class OpenEXRMissing(ImportError):
    """The OpenEXR package (a dependency of warpgs) does not import."""


def openexr():
    """The OpenEXR module, or OpenEXRMissing with the install line (a broken install, not a traceback)."""
    try:
        import OpenEXR
    except ImportError:
        raise OpenEXRMissing("the OpenEXR package does not import: install it with `pip install OpenEXR`") from None
    return OpenEXR


def read_exr(path: str) -> np.ndarray:
    """float32 [H, W, 3] (RGB; a single-channel file is repeated to RGB)."""
    OpenEXR = openexr()

    if not os.path.isfile(path):
        raise ImageReadError(f"{path}: no such file")
    try:
        channels = OpenEXR.File(path).channels()  # pixels stay valid after the file object is gone
    except Exception as e:  # OpenEXR raises a bare Exception for corrupt files
        raise ImageReadError(f"{path}: not a readable EXR file ({e})") from None
    if "RGB" in channels:
        img = channels["RGB"].pixels
    elif "RGBA" in channels:
        img = channels["RGBA"].pixels[..., :3]
    elif all(c in channels for c in "RGB"):
        img = np.stack([channels[c].pixels for c in "RGB"], -1)
    elif len(channels) == 1:
        img = np.repeat(next(iter(channels.values())).pixels[..., None], 3, -1)
    else:
        raise ImageReadError(f"{path}: no RGB channels (has {sorted(channels)})")
    return np.ascontiguousarray(img, dtype=np.float32)


def write_exr(path: str, image: np.ndarray) -> None:
    """Write float32 [H, W, 3] (or [H, W]) as a ZIP-compressed EXR, atomically (temp file + rename)."""
    OpenEXR = openexr()

    img = np.ascontiguousarray(image, dtype=np.float32)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, -1)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"write_exr expects [H, W, 3] or [H, W], got {image.shape}")
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_path(path, ".exr") as tmp:
        with OpenEXR.File(header, {"RGB": img}) as f:
            f.write(tmp)


def read_panorama(path: str) -> np.ndarray:
    """A linear RGB float32 [H, W, 3] panorama from .exr (OpenEXR), .hdr (Radiance, via OpenCV) or an 8/16-bit
    PNG/JPEG (sRGB-decoded values scaled to [0, 1], no linearisation)."""
    ext = os.path.splitext(path)[1].lower()
    if ext == ".exr":
        img = read_exr(path)
    else:
        import cv2

        if not os.path.isfile(path):
            raise ImageReadError(f"{path}: no such file")
        raw = cv2.imread(path, cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH | cv2.IMREAD_COLOR)
        if raw is None:
            raise ImageReadError(f"{path}: not a readable image")
        if raw.ndim == 2:
            raw = np.repeat(raw[..., None], 3, -1)
        img = raw[..., 2::-1].astype(np.float32)  # BGR -> RGB
        if raw.dtype == np.uint8:
            img /= 255.0
        elif raw.dtype == np.uint16:
            img /= 65535.0
    if img.shape[1] != 2 * img.shape[0]:
        raise ImageReadError(f"{path}: an equirectangular panorama must be twice as wide as high, got "
                             f"{img.shape[1]}x{img.shape[0]}")  # fmt: skip
    if not np.all(np.isfinite(img)):
        raise ImageReadError(f"{path}: contains NaN or Inf values")
    return img
