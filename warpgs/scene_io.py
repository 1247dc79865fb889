"""A trained scene read back from a checkpoint, for rendering, evaluation and export."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from . import checkpoint as ckpt
from ._warp import init_warp
from .config import TrainConfig
from .envmap import EnvMap
from .kernels.projection import EPS2D_3DGS
from .model import PARAM_NAMES, Gaussians


@dataclass
class TrainedScene:
    gaussians: Gaussians
    envmap: EnvMap | None
    meta: dict
    path: str

    @property
    def config(self) -> TrainConfig:
        return TrainConfig.from_dict(self.meta["config"])

    @property
    def render_mode(self) -> str:
        return self.meta.get("render_mode", "deferred" if self.envmap is not None else "color")

    @property
    def eps2d(self) -> float:
        return float(self.meta.get("eps2d", EPS2D_3DGS))  # checkpoints from before the option

    @property
    def fresnel(self) -> float:
        return float(self.meta.get("fresnel", 0.0))  # runs from before the option: the paper's R' = R

    @property
    def sh_degree(self) -> int:
        return int(self.meta["sh_degree"])

    @property
    def background(self) -> np.ndarray:
        return np.asarray(self.meta.get("background", [0.0, 0.0, 0.0]), np.float32)

    @property
    def dataset_source(self) -> str:
        return self.meta.get("dataset_source", "")

    @property
    def train_seconds(self) -> float:
        return float(self.meta.get("train_seconds", 0.0))


def load_run(path: str, device=None) -> TrainedScene:
    """The newest complete checkpoint of a run directory, or a checkpoint file. Raises CheckpointError."""
    init_warp()
    file = ckpt.resolve(path)
    meta, arrays = ckpt.load(file)
    try:
        params = {name: arrays[f"opt/{name}/param"] for name in PARAM_NAMES}
    except KeyError as e:
        raise ckpt.CheckpointError(f"{file}: checkpoint lacks parameter {e.args[0]}") from None
    g = Gaussians.from_numpy(params, device=device)
    env = None
    if "opt/envmap/param" in arrays:
        env = EnvMap(wp.array(arrays["opt/envmap/param"], dtype=wp.vec3, device=g.device),
                     meta.get("envmap_activation") or "sigmoid")  # fmt: skip
    return TrainedScene(g, env, meta, file)
