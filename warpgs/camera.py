"""Pinhole camera: world-to-camera ``viewmat`` (OpenCV axes: x right, y down, z forward) and intrinsics."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from .kernels.reuse import kept


_WARP_VALUES: dict = {}  # see Camera._warp_values


def intrinsics_vec4(K) -> wp.vec4:
    """``wp.vec4(fx, fy, cx, cy)`` of a 3x3 intrinsic matrix (the layout the kernels take)."""
    return wp.vec4(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))


@dataclass
class Camera:
    viewmat: np.ndarray  # [4, 4] world-to-camera
    K: np.ndarray  # [3, 3]
    width: int
    height: int
    name: str = ""

    def __post_init__(self):
        self.viewmat = np.asarray(self.viewmat, np.float64).reshape(4, 4)
        self.K = np.asarray(self.K, np.float64).reshape(3, 3)
        if not np.all(np.isfinite(self.viewmat)) or not np.all(np.isfinite(self.K)):
            raise ValueError(f"camera {self.name!r}: pose or intrinsics contain NaN/Inf")
        R = self.viewmat[:3, :3]
        if abs(np.linalg.det(R) - 1.0) > 1e-3 or np.abs(R @ R.T - np.eye(3)).max() > 1e-3:
            raise ValueError(f"camera {self.name!r}: the rotation of the pose is not orthonormal")
        if self.K[0, 0] <= 0 or self.K[1, 1] <= 0:
            raise ValueError(f"camera {self.name!r}: focal lengths must be positive")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"camera {self.name!r}: image size must be positive")

    @property
    def center(self) -> np.ndarray:
        return -self.viewmat[:3, :3].T @ self.viewmat[:3, 3]

    @property
    def cam_to_world_rotation(self) -> wp.mat33:
        return self._warp_values()[0]

    @property
    def intrinsics(self) -> wp.vec4:
        return self._warp_values()[1]

    def _warp_values(self) -> tuple:
        """(camera-to-world rotation ``wp.mat33``, ``wp.vec4(fx, fy, cx, cy)``), kept per camera by value (the
        deferred pass asks for them every render, and building them costs more Python time than the lookup)."""

        def make():
            return wp.mat33(*self.viewmat[:3, :3].T.astype(np.float32).flatten().tolist()), intrinsics_vec4(self.K)

        return kept(_WARP_VALUES, (self.viewmat.tobytes(), self.K.tobytes()), make)

    @staticmethod
    def look_at(eye, target, up, fov_x: float, width: int, height: int, name: str = "") -> "Camera":
        """A camera at ``eye`` looking at ``target`` (OpenCV axes; ``up`` is world up), horizontal FOV in radians."""
        eye, target, up = (np.asarray(v, np.float64) for v in (eye, target, up))
        z = target - eye
        z /= np.linalg.norm(z)
        x = np.cross(z, up)
        if np.linalg.norm(x) < 1e-9:
            raise ValueError("look_at: view direction is parallel to up")
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z])  # rows: camera axes in world coordinates
        viewmat = np.eye(4)
        viewmat[:3, :3] = R
        viewmat[:3, 3] = -R @ eye
        f = 0.5 * width / np.tan(0.5 * fov_x)
        K = np.array([[f, 0, 0.5 * width], [0, f, 0.5 * height], [0, 0, 1]])
        return Camera(viewmat, K, int(width), int(height), name)
