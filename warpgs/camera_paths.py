"""Camera paths fitted to the training cameras: ``orbit`` (a circle around where they look, at their mean
height) and ``spiral`` (the same circle with the height oscillating over two turns)."""

from __future__ import annotations

import numpy as np

from .camera import Camera
from .scope import estimate_scope


def fit_path(dataset, kind: str, frames: int) -> list[Camera]:
    if kind not in ("orbit", "spiral"):
        raise ValueError(f"--path must be orbit or spiral, got {kind!r}")
    if frames < 1:
        raise ValueError("--frames must be positive")
    cams = [v.camera for v in dataset.train]
    target, _ = estimate_scope(dataset)
    centers = np.stack([c.center for c in cams])
    up = -np.stack([c.viewmat[1, :3] for c in cams]).mean(0)  # OpenCV y points down
    up /= np.linalg.norm(up)
    rel = centers - target
    height = rel @ up
    flat = rel - np.outer(height, up)
    radius = float(np.linalg.norm(flat, axis=1).mean())
    e1 = flat[0] / max(np.linalg.norm(flat[0]), 1e-9)
    e2 = np.cross(up, e1)
    ref = cams[0]
    fov_x = 2.0 * np.arctan(0.5 * ref.width / ref.K[0, 0])
    out = []
    for i in range(frames):
        a = 2.0 * np.pi * i / frames
        h = height.mean() + (height.std() * np.sin(2 * a) if kind == "spiral" else 0.0)
        eye = target + radius * (np.cos(a) * e1 + np.sin(a) * e2) + h * up
        out.append(Camera.look_at(eye, target, up, fov_x, ref.width, ref.height, name=f"{kind}_{i:04d}"))
    return out
