"""warpgs: Gaussian splatting with deferred reflection, in NVIDIA Warp (CPU and CUDA).

Public API (Warp arrays, no torch needed): :func:`render` (Gaussians + camera + env map) and
:func:`rasterize` (the splatting core), both taking a :class:`KernelOptions` (the kernels' documented choices);
:func:`run_training` trains a run (what ``warpgs train`` does) and :func:`load_run` reads one back. The PyTorch API is :mod:`warpgs.torch`; PLY files are
:mod:`warpgs.data_tools.ply`.
"""

__version__ = "0.1.0"

from .camera import Camera
from .envmap import EnvMap
from .kernels.options import KernelOptions
from .model import Gaussians
from .rasterize import RasterGradients, Rasterization, RasterSettings, accumulate_densify_stats, rasterize
from .render import Render, RenderGradients, render
from .runner import run_training
from .scene_io import TrainedScene, load_run

__all__ = ["rasterize", "Rasterization", "RasterGradients", "RasterSettings", "accumulate_densify_stats", "render",
           "Render", "RenderGradients", "Camera", "EnvMap", "Gaussians", "KernelOptions", "TrainedScene", "load_run", "run_training", "__version__"]
