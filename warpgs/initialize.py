"""Initial Gaussians: random points in a cube (synthetic scenes) or given points, with kNN scales."""

from __future__ import annotations

import numpy as np
import warp as wp

from ._warp import init_warp
from .config import Init, TrainConfig
from .kernels import knn as _knn
from .model import Gaussians
from .kernels.reuse import launch


def knn_scales(points: np.ndarray, k: int = 3, min_scale: float = 1e-7, device=None) -> np.ndarray:
    """sqrt(mean squared distance to the k nearest other points) per point, via ``wp.HashGrid``."""
    init_warp()
    pts = np.ascontiguousarray(points, np.float32)
    n = len(pts)
    if n <= 1:
        return np.full(n, 0.01, np.float32)
    k = min(k, n - 1, _knn.MAX_K)
    lo, hi = pts.min(0), pts.max(0)
    volume = float(np.prod(np.maximum(hi - lo, 1e-6)))
    radius = 2.0 * (volume * k / n) ** (1.0 / 3.0)  # a few expected neighbour spacings
    dev = wp.get_device(device)
    p = wp.array(pts, dtype=wp.vec3, device=dev)
    mean_sq = wp.zeros(n, dtype=float, device=dev)
    found = wp.zeros(n, dtype=wp.int32, device=dev)
    todo = np.arange(n, dtype=np.int32)
    for _ in range(40):  # the radius doubles each round, so this ends long before 40
        dims = int(np.clip(np.ceil((hi - lo).max() / radius), 1, 128))
        grid = wp.HashGrid(dims, dims, dims, device=dev)
        grid.build(p, radius)
        idx = wp.array(todo, dtype=wp.int32, device=dev)
        launch(_knn.knn_mean_sq_dist, dim=len(todo), inputs=[grid.id, p, radius, k, idx],
               outputs=[mean_sq, found], device=dev)  # fmt: skip
        todo = todo[found.numpy()[todo] < k]
        if len(todo) == 0:
            break
        radius *= 2.0
    return np.sqrt(np.maximum(mean_sq.numpy(), min_scale**2)).astype(np.float32)


def random_init(cfg: TrainConfig, scene_extent: float, rng: np.random.Generator, device=None) -> Gaussians:
    """The reference's synthetic-scene init: ``cfg.init.random_points`` uniform points in a cube of half-width
    1.3 (scaled by scene extent relative to NeRF-synthetic's), grey colour, opacity 0.1, refl 1e-3."""
    ini: Init = cfg.init
    half = ini.random_extent * scene_extent / ini.reference_scene_extent
    pts = rng.uniform(-half, half, (ini.random_points, 3)).astype(np.float32)
    colors = rng.uniform(0.0, 1.0, (ini.random_points, 3)) / 255.0 + 0.5  # [3dgs] SH2RGB(rand/255): ~grey
    return points_init(pts, colors, cfg, device)


def points_init(points: np.ndarray, colors: np.ndarray, cfg: TrainConfig, device=None) -> Gaussians:
    scales = knn_scales(points, cfg.init.knn, cfg.init.min_scale, device)
    return Gaussians.from_points(points, colors, scales, cfg.sh_degree, opacity=cfg.init.opacity,
                                 refl=cfg.reflection.init_refl, device=device)  # fmt: skip
