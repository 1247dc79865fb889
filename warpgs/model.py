"""The trainable Gaussians: raw (pre-activation) parameters as Warp arrays."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from ._warp import init_warp

SH_C0 = 0.28209479177387814
INIT_REFL = 1e-3  # reference: refl strength initialised to sigmoid^-1(1e-3)
INIT_OPACITY = 0.1  # reference: sigmoid^-1(0.1)

# parameter names, in the order used for optimiser groups and checkpoints
PARAM_NAMES = ("means", "quats", "log_scales", "opacity_logits", "sh", "refl_logits")


def logit(p):
    """log(p / (1 - p)); -inf at 0 and +inf at 1 without a warning (a floor of 0 means no floor)."""
    p = np.asarray(p, np.float64)
    with np.errstate(divide="ignore"):
        return np.log(p / (1.0 - p))


def quat_to_rotmat(q) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of quaternions (..., 4) in (w, x, y, z) order, normalised first (float64)."""
    q = np.asarray(q, np.float64)
    w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)  # fmt: skip


def rgb_to_sh_dc(rgb):
    return (np.asarray(rgb, np.float64) - 0.5) / SH_C0


@dataclass
class Gaussians:
    means: wp.array  # [N] vec3
    quats: wp.array  # [N] vec4, wxyz, unnormalised
    log_scales: wp.array  # [N] vec3
    opacity_logits: wp.array  # [N] float
    sh: wp.array  # [N, K] vec3, K = (max_sh_degree + 1)^2
    refl_logits: wp.array  # [N] float

    @property
    def count(self) -> int:
        return int(self.means.shape[0])

    @property
    def max_sh_degree(self) -> int:
        return int(round(self.sh.shape[1] ** 0.5)) - 1

    @property
    def device(self):
        return self.means.device

    def arrays(self) -> dict:
        return {name: getattr(self, name) for name in PARAM_NAMES}

    def to_numpy(self) -> dict:
        return {name: a.numpy() for name, a in self.arrays().items()}

    @staticmethod
    def from_numpy(params: dict, device=None) -> "Gaussians":
        init_warp()
        dtypes = dict(means=wp.vec3, quats=wp.vec4, log_scales=wp.vec3, opacity_logits=wp.float32, sh=wp.vec3,
                      refl_logits=wp.float32)  # fmt: skip
        n = len(params["means"])
        for name in PARAM_NAMES:
            if len(params[name]) != n:
                raise ValueError(f"parameter {name} has {len(params[name])} rows, expected {n}")
        return Gaussians(**{name: wp.array(np.ascontiguousarray(params[name], dtype=np.float32), dtype=dtypes[name],
                                           device=device) for name in PARAM_NAMES})  # fmt: skip

    @staticmethod
    def from_points(points, colors, scales, max_sh_degree: int = 3, opacity: float = INIT_OPACITY,
                    refl: float = INIT_REFL, device=None) -> "Gaussians":  # fmt: skip
        """Isotropic, identity-rotation Gaussians at ``points`` with RGB ``colors`` and per-point ``scales``."""
        points = np.asarray(points, np.float32)
        n = len(points)
        sh = np.zeros((n, (max_sh_degree + 1) ** 2, 3), np.float32)
        sh[:, 0] = rgb_to_sh_dc(colors)
        quats = np.zeros((n, 4), np.float32)
        quats[:, 0] = 1.0
        log_scales = np.repeat(np.log(np.asarray(scales, np.float64).reshape(n, 1)), 3, axis=1)
        return Gaussians.from_numpy(
            dict(means=points, quats=quats, log_scales=log_scales, opacity_logits=np.full(n, logit(opacity)),
                 sh=sh, refl_logits=np.full(n, logit(refl))), device=device)  # fmt: skip
