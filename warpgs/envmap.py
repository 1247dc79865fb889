"""The learnable cube environment map: storage, initialisation, lat-long export/import.

Raw texels live in a ``(6, L, L)`` vec3 Warp array; the activation (``sigmoid`` by default, as the reference
implementation; see :data:`warpgs.kernels.envmap.ACTIVATIONS`) is applied after bilinear filtering, so callers
never depend on it. Face layout and lookup: :mod:`warpgs.kernels.envmap`.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from ._warp import init_warp
from .kernels import envmap as _k
from .kernels.reuse import empty, launch

DEFAULT_RESOLUTION = 128  # reference: CubemapEncoder(resolution=128)
INIT_RAW_RANGE = (-5.0, 5.0)  # reference: uniform in [-5, 5] before the sigmoid

# lat-long frames: local z-up -> world
FRAMES = {
    "z": np.eye(3),
    "y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),  # local z -> world +y
}


def _inverse_activation(v: np.ndarray, activation: str) -> np.ndarray:
    v = np.asarray(v, np.float64)
    if activation == "sigmoid":
        v = np.clip(v, 1e-4, 1.0 - 1e-4)
        return np.log(v / (1.0 - v))
    if activation == "exp":
        return np.log(np.maximum(v, 1e-6))
    if activation == "softplus":
        v = np.maximum(v, 1e-6)
        return np.where(v > 20.0, v, np.log(np.expm1(v)))
    return v


class EnvMap:
    def __init__(self, raw: wp.array, activation: str = "sigmoid"):
        init_warp()
        if activation not in _k.ACTIVATIONS:
            raise ValueError(f"unknown env-map activation {activation!r}; one of {sorted(_k.ACTIVATIONS)}")
        if raw.ndim != 3 or raw.shape[0] != 6 or raw.shape[1] != raw.shape[2]:
            raise ValueError(f"cube map texels must be (6, L, L) vec3, got {raw.shape}")
        self.raw = raw
        self.activation = activation
        self.table = _edge_table(self.resolution, raw.device)

    @property
    def resolution(self) -> int:
        return int(self.raw.shape[1])

    @property
    def device(self):
        return self.raw.device

    @property
    def activation_id(self) -> int:
        return _k.ACTIVATIONS[self.activation]

    @staticmethod
    def random(resolution: int = DEFAULT_RESOLUTION, seed: int = 0, device=None, activation: str = "sigmoid"):
        """The reference's initial map: radiance sigmoid(U(-5, 5)) in (0, 1) for every activation (the same raw
        values through exp would start texels at up to e^5 = 148)."""
        raw = np.random.default_rng(seed).uniform(*INIT_RAW_RANGE, size=(6, resolution, resolution, 3))
        if activation != "sigmoid":
            return EnvMap.from_values(1.0 / (1.0 + np.exp(-raw)), device=device, activation=activation)
        return EnvMap(wp.array(raw.astype(np.float32), dtype=wp.vec3, device=device), activation)

    @staticmethod
    def from_values(values: np.ndarray, device=None, activation: str = "sigmoid"):
        """From activated texel values (6, L, L, 3)."""
        raw = _inverse_activation(values, activation).astype(np.float32)
        return EnvMap(wp.array(raw, dtype=wp.vec3, device=device), activation)

    @staticmethod
    def from_latlong(image: np.ndarray, resolution: int = DEFAULT_RESOLUTION, up: str = "z", device=None,
                     activation: str = "sigmoid"):  # fmt: skip
        """From an equirectangular image [H, W, 3] (linear values; clipped to the activation's range)."""
        init_warp()
        img = wp.array(np.ascontiguousarray(image[..., :3], dtype=np.float32), dtype=wp.vec3, device=device)
        cube = empty((6, resolution, resolution), wp.vec3, img.device)
        launch(_k.latlong_to_cube, dim=(6, resolution, resolution),
               inputs=[img, _frame(up), resolution], outputs=[cube], device=img.device)  # fmt: skip
        return EnvMap.from_values(cube.numpy(), device=img.device, activation=activation)

    def lookup(self, dirs: np.ndarray, activation: str | None = None) -> np.ndarray:
        """Seamless bilinear values in directions ``dirs`` [M, 3] (need not be unit), float32 [M, 3] numpy;
        ``activation`` overrides the map's own (``"identity"``: interpolated raw values)."""
        act = _k.ACTIVATIONS[activation or self.activation]
        d = wp.array(np.ascontiguousarray(np.asarray(dirs).reshape(-1, 3), np.float32), dtype=wp.vec3,
                     device=self.device)  # fmt: skip
        out = empty(d.shape[0], wp.vec3, self.device)
        if d.shape[0] > 0:
            launch(_k.lookup_forward, dim=d.shape[0], inputs=[self.raw, self.table, d, self.resolution, act],
                   outputs=[out], device=self.device)  # fmt: skip
        return out.numpy()

    def resampled(self, resolution: int) -> "EnvMap":
        """The same map at another face resolution: raw (pre-activation) values bilinearly resampled at the new
        texel centres, seams included. Used to refine a coarse discovery map (coarse-to-fine)."""
        raw = self.lookup(_k.texel_directions_numpy(resolution), activation="identity")
        raw = raw.reshape(6, resolution, resolution, 3)
        return EnvMap(wp.array(raw, dtype=wp.vec3, device=self.device), self.activation)

    def values(self) -> np.ndarray:
        """Activated texel values (6, L, L, 3) (texel centres, no filtering)."""
        raw = self.raw.numpy().astype(np.float64)
        act = self.activation
        if act == "sigmoid":
            return 1.0 / (1.0 + np.exp(-raw))
        if act == "exp":
            return np.exp(raw)
        if act == "softplus":
            return np.where(raw > 20.0, raw, np.log1p(np.exp(raw)))
        return raw

    def to_latlong(self, height: int = 256, up: str = "z") -> np.ndarray:
        """Equirectangular image [height, 2*height, 3] of the activated, filtered env map."""
        out = empty((height, 2 * height), wp.vec3, self.device)
        launch(_k.cube_to_latlong, dim=(height, 2 * height),
               inputs=[self.raw, self.table, self.resolution, self.activation_id, _frame(up)], outputs=[out],
               device=self.device)  # fmt: skip
        return out.numpy()


_EDGE_TABLES: dict = {}


def _edge_table(resolution: int, device) -> wp.array:
    key = (resolution, str(device))
    if key not in _EDGE_TABLES:
        _EDGE_TABLES[key] = wp.array(_k.build_edge_table(resolution), dtype=wp.vec3i, device=device)
    return _EDGE_TABLES[key]


def _frame(up: str) -> wp.mat33:
    if up not in FRAMES:
        raise ValueError(f"lat-long up axis must be one of {sorted(FRAMES)}, got {up!r}")
    return wp.mat33(*FRAMES[up].astype(np.float32).flatten().tolist())
