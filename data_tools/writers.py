"""Atomic writers for rendered outputs: PNG (8/16-bit), EXR (via exr.py) and MP4 (OpenCV)."""

from __future__ import annotations

import numpy as np

from warpgs.atomic import atomic_path


def write_png(path: str, image: np.ndarray, bits: int = 8) -> None:
    """[H, W, 3] or [H, W] values in [0, 1] (clipped) as an 8- or 16-bit PNG, atomically."""
    import cv2

    img = np.clip(np.asarray(image, np.float64), 0.0, 1.0)
    scale, dtype = (255.0, np.uint8) if bits == 8 else (65535.0, np.uint16)
    img = (img * scale + 0.5).astype(dtype)
    if img.ndim == 3:
        img = img[..., ::-1]
    with atomic_path(path, ".png") as tmp:
        if not cv2.imwrite(tmp, np.ascontiguousarray(img)):
            raise OSError(f"{path}: could not write PNG")


def write_mp4(path: str, frames: list, fps: float = 30.0) -> None:
    """RGB frames in [0, 1] as an MP4 (mp4v), atomically."""
    import cv2

    if not frames:
        raise ValueError("no frames to write")
    h, w = frames[0].shape[:2]
    with atomic_path(path, ".mp4") as tmp:
        writer = cv2.VideoWriter(tmp, cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
        if not writer.isOpened():
            raise OSError(f"{path}: OpenCV cannot write MP4 here")
        for f in frames:
            writer.write(np.ascontiguousarray((np.clip(f, 0, 1) * 255 + 0.5).astype(np.uint8)[..., ::-1]))
        writer.release()
