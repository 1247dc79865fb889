"""Camera paths: fitted to the training cameras, ``orbit`` (a circle around where they look, at their mean
height) and ``spiral`` (the same circle with the height oscillating over two turns), or read from a nerfstudio
``camera_path.json`` (:func:`read_camera_path`)."""

from __future__ import annotations

import numpy as np

from .camera import Camera
from .sphere_domain import estimate_scope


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


GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])  # OpenGL camera axes (y up, z back) -> OpenCV (y down, z forward)


def _read_json(path: str, what: str):
    import json

    try:
        with open(path) as f:
            return json.load(f)
    except OSError as e:
        raise ValueError(f"{path}: cannot read the {what} ({e.strerror})") from None
    except ValueError as e:
        raise ValueError(f"{path}: the {what} is not valid JSON ({e})") from None


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)


def read_dataparser_transforms(path: str) -> tuple[np.ndarray, float]:
    """nerfstudio's ``dataparser_transforms.json``: the 3x4 ``transform`` and the ``scale`` it applied to the
    dataset's poses (``c2w_ns = transform @ c2w``, then its translation times ``scale``)."""
    d = _read_json(path, "dataparser transforms")
    t = np.asarray(d.get("transform") if isinstance(d, dict) else None, dtype=object)
    if t.shape != (3, 4) or not all(_number(v) for v in t.ravel()):
        raise ValueError(f"{path}: 'transform' must be a 3x4 matrix of numbers")
    scale = d.get("scale", 1.0)
    if not _number(scale) or scale <= 0:
        raise ValueError(f"{path}: 'scale' must be a positive number, got {scale!r}")
    return t.astype(np.float64), float(scale)


def read_camera_path(path: str, dataparser_transforms: str | None = None) -> tuple[list[Camera], float]:
    """The cameras and the frame rate of a nerfstudio ``camera_path.json``: ``camera_path[]`` entries with
    ``camera_to_world`` (16 numbers, row-major, OpenGL camera axes) and ``fov`` (vertical, degrees), the image
    size ``render_width`` x ``render_height``, ``fps`` (or ``seconds``: fps = frames / seconds); perspective
    cameras only, centred principal point, square pixels. The poses are in the dataset's world frame, or, with
    ``dataparser_transforms`` (nerfstudio's ``dataparser_transforms.json``), in nerfstudio's normalised frame,
    which is undone first. Raises ValueError naming the file and the problem."""
    d = _read_json(path, "camera path")
    if not isinstance(d, dict) or not isinstance(d.get("camera_path"), list) or not d["camera_path"]:
        raise ValueError(f"{path}: not a nerfstudio camera path (no 'camera_path' list of cameras)")
    kind = d.get("camera_type", "perspective")
    if kind != "perspective":
        raise ValueError(f"{path}: camera_type {kind!r} is not supported (perspective only)")
    w, h = d.get("render_width"), d.get("render_height")
    if not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in (w, h)):
        raise ValueError(f"{path}: render_width and render_height must be positive integers, got {w!r}, {h!r}")
    n = len(d["camera_path"])
    fps = d.get("fps")
    if fps is None and _number(d.get("seconds")) and d["seconds"] > 0:
        fps = n / d["seconds"]
    if not _number(fps) or fps <= 0:
        raise ValueError(f"{path}: needs a positive 'fps' (or 'seconds'), got {d.get('fps')!r}")
    undo = np.eye(4)
    scale = 1.0
    if dataparser_transforms is not None:
        t, scale = read_dataparser_transforms(dataparser_transforms)
        undo = np.linalg.inv(np.vstack([t, [0.0, 0.0, 0.0, 1.0]]))
    cams = []
    for i, c in enumerate(d["camera_path"]):
        m = c.get("camera_to_world") if isinstance(c, dict) else None
        if not isinstance(m, list) or len(m) != 16 or not all(_number(v) for v in m):
            raise ValueError(f"{path}: camera_path[{i}].camera_to_world must be 16 numbers (a row-major 4x4)")
        fov = c.get("fov")
        if not _number(fov) or not 0 < fov < 180:
            raise ValueError(f"{path}: camera_path[{i}].fov must be a vertical field of view in degrees in (0, 180), "
                             f"got {fov!r}")  # fmt: skip
        c2w = np.asarray(m, np.float64).reshape(4, 4)
        c2w[:3, 3] /= scale
        c2w = undo @ c2w @ GL_TO_CV
        f = 0.5 * h / np.tan(0.5 * np.radians(fov))
        K = np.array([[f, 0.0, 0.5 * w], [0.0, f, 0.5 * h], [0.0, 0.0, 1.0]])
        try:
            cams.append(Camera(np.linalg.inv(c2w), K, w, h, name=f"frame_{i:04d}"))
        except (ValueError, np.linalg.LinAlgError) as e:
            raise ValueError(f"{path}: camera_path[{i}]: {e}") from None
    return cams, float(fps)


def camera_path_json(cameras: list[Camera], fps: float) -> dict:
    """A nerfstudio ``camera_path.json`` document of ``cameras`` (one size, centred principal points, square
    pixels): the inverse of :func:`read_camera_path` without dataparser transforms."""
    w, h = cameras[0].width, cameras[0].height
    frames = []
    for c in cameras:
        c2w = np.linalg.inv(c.viewmat) @ GL_TO_CV
        frames.append(dict(camera_to_world=c2w.ravel().tolist(), fov=float(np.degrees(2 * np.arctan(0.5 * h / c.K[1, 1]))),
                           aspect=w / h))  # fmt: skip
    return dict(camera_type="perspective", render_width=w, render_height=h, fps=fps, seconds=len(cameras) / fps,
                camera_path=frames)  # fmt: skip
