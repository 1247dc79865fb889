"""``warpgs eval``: per-image and mean metrics of a trained scene on a dataset split, and render speed."""

from __future__ import annotations

import time

import numpy as np
import warp as wp

from . import metrics
from .dataset import Dataset
from .render import render
from .scene_io import TrainedScene

FPS_WARMUP = 3  # [ours] renders before timing
FPS_MIN_FRAMES = 10  # [ours] at least this many timed renders (cycling the split's cameras)


def views_of(dataset: Dataset, split: str):
    if split == "test":
        return dataset.test
    if split == "train":
        return dataset.train
    if split == "all":
        return dataset.train + dataset.test
    raise ValueError(f"split must be test, train or all, got {split!r}")


def render_scene(scene: TrainedScene, view, envmap=None):
    """Render a trained scene from ``view`` with the settings it was trained with (mode, SH degree, background,
    dilation); ``envmap`` replaces its env map (relighting)."""
    env = envmap if envmap is not None else scene.envmap
    mode = scene.render_mode if env is not None else "color"
    return render(scene.gaussians, view.camera, env if mode != "color" else None, mode=mode,
                  sh_degree=scene.sh_degree, background=scene.background, eps2d=scene.eps2d,
                  fresnel=scene.fresnel)  # fmt: skip


def measure_fps(scene: TrainedScene, views) -> float:
    """Frames per second, render only, warm and synchronised on the device."""
    dev = scene.gaussians.device
    for v in views[:FPS_WARMUP]:
        render_scene(scene, v)
    wp.synchronize_device(dev)
    n = max(FPS_MIN_FRAMES, len(views))
    t0 = time.perf_counter()
    for i in range(n):
        render_scene(scene, views[i % len(views)])
    wp.synchronize_device(dev)
    return n / (time.perf_counter() - t0)


def evaluate(scene: TrainedScene, dataset: Dataset, split: str = "test", envmap_gt: np.ndarray | None = None) -> dict:
    views = views_of(dataset, split)
    per_image = []
    notes = []
    have_normals = any(v.normal is not None for v in views)
    for v in views:
        r = render_scene(scene, v)
        maps = r.maps()
        img = maps["final"]
        row = dict(name=v.name, psnr=metrics.psnr(img, v.image), psnr_clamped=metrics.psnr_clamped(img, v.image),
                   ssim=metrics.ssim(r.image, v.image_on(scene.gaussians.device)),
                   normal_mae_deg=None, normal_mae_deg_weighted=None)  # fmt: skip
        if v.normal is not None and "normal" in maps:
            alpha = v.alpha if v.alpha is not None else (np.linalg.norm(v.normal, axis=-1) > 0.5).astype(np.float32)
            row["normal_mae_deg"], row["normal_mae_deg_weighted"] = metrics.normal_mae(maps["normal"], v.normal, alpha)
        per_image.append(row)
    if not have_normals:
        notes.append("no ground-truth normals in this split: normal_mae_deg is null")
    elif scene.render_mode == "color":
        notes.append("the scene renders without reflection (no normal map): normal_mae_deg is null")

    def mean(key):
        vals = [r[key] for r in per_image if r[key] is not None]
        return float(np.mean(vals)) if vals else None

    out = dict(split=split, psnr=mean("psnr"), psnr_clamped=mean("psnr_clamped"), ssim=mean("ssim"),
               normal_mae_deg=mean("normal_mae_deg"), normal_mae_deg_weighted=mean("normal_mae_deg_weighted"),
               envmap_psnr=None, fps=measure_fps(scene, views) if views else None,
               num_gaussians=scene.gaussians.count,
               envmap_resolution=scene.envmap.resolution if scene.envmap is not None else None,
               train_seconds=scene.train_seconds, per_image=per_image, notes=notes)  # fmt: skip
    if envmap_gt is not None:
        if scene.envmap is None or scene.render_mode == "color":
            notes.append("the scene has no env map: envmap_psnr is null")
        else:
            h = envmap_gt.shape[0]
            err = metrics.envmap_error(scene.envmap.to_latlong(h)[:, : envmap_gt.shape[1]], envmap_gt)
            out.update(err)
    else:
        notes.append("no --envmap-gt given: envmap_psnr is null")
    return out
