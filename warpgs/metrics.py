"""Evaluation metrics: PSNR, SSIM, normal angular error, env-map error.

* PSNR: ``20 log10(1 / sqrt(mse))`` on the render as-is against the background-composited ground truth (the
  reference implementation's protocol; renders can leave [0, 1] slightly), and on the render clamped to [0, 1].
* SSIM: 11x11 Gaussian window (sigma 1.5), the same kernel as the training loss (:mod:`warpgs.kernels.loss`).
* Normal MAE: mean angle in degrees between the rendered normal (normalised) and the ground truth over
  foreground pixels (GT alpha > 0.5); the alpha-weighted variant weights every pixel by its GT alpha (Ref-NeRF's
  protocol). Published numbers differ in which one they use, so both are reported.
* Env-map error: on lat-long images after equalising total energy (the prediction is scaled so its sum equals
  the ground truth's, as the paper does before comparing), PSNR with peak 1 on values clipped to [0, 1] and the
  mean absolute error.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .losses import image_loss
from .losses import psnr as _psnr

FOREGROUND_ALPHA = 0.5


def psnr(render: np.ndarray, gt: np.ndarray) -> float:
    return float(_psnr(render, gt))


def psnr_clamped(render: np.ndarray, gt: np.ndarray) -> float:
    return float(_psnr(np.clip(render, 0.0, 1.0), gt))


def ssim(render, gt, device=None) -> float:
    """SSIM of two [H, W, 3] images (numpy or Warp arrays)."""
    x = render if isinstance(render, wp.array) else wp.array(np.ascontiguousarray(render, np.float32), dtype=wp.vec3,
                                                              device=device)  # fmt: skip
    y = gt if isinstance(gt, wp.array) else wp.array(np.ascontiguousarray(gt, np.float32), dtype=wp.vec3,
                                                      device=x.device)  # fmt: skip
    values, _ = image_loss(x, y, want_grad=False)
    return float(values["ssim"])


def normal_angles_deg(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    p = np.asarray(pred, np.float64)
    p = p / np.maximum(np.linalg.norm(p, axis=-1, keepdims=True), 1e-12)
    g = np.asarray(gt, np.float64)
    g = g / np.maximum(np.linalg.norm(g, axis=-1, keepdims=True), 1e-12)
    return np.degrees(np.arccos(np.clip((p * g).sum(-1), -1.0, 1.0)))


def normal_mae(pred: np.ndarray, gt: np.ndarray, gt_alpha: np.ndarray) -> tuple[float | None, float | None]:
    """(MAE over pixels with GT alpha > 0.5, alpha-weighted MAE) in degrees; None where no pixel qualifies."""
    ang = normal_angles_deg(pred, gt)
    a = np.asarray(gt_alpha, np.float64)
    fg = a > FOREGROUND_ALPHA
    mae = float(ang[fg].mean()) if fg.any() else None
    weighted = float((ang * a).sum() / a.sum()) if a.sum() > 0 else None
    return mae, weighted


def envmap_error(pred_latlong: np.ndarray, gt_latlong: np.ndarray) -> dict:
    """PSNR and MAE of energy-equalised lat-long env maps (same size)."""
    p = np.asarray(pred_latlong, np.float64)
    g = np.asarray(gt_latlong, np.float64)
    if p.shape != g.shape:
        raise ValueError(f"env maps differ in size: {p.shape} vs {g.shape}")
    scale = g.sum() / max(p.sum(), 1e-12)
    p = p * scale
    return dict(envmap_psnr=psnr(np.clip(p, 0, 1), np.clip(g, 0, 1)), envmap_mae=float(np.abs(p - g).mean()),
                envmap_energy_scale=float(scale))  # fmt: skip
