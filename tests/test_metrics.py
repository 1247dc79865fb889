"""Evaluation metrics against independent computations on fixed images."""

import numpy as np
import torch

import reference_loss as ref_loss
from warpgs import metrics


def test_psnr_by_hand():
    gt = np.zeros((4, 5, 3), np.float32)
    render = np.full((4, 5, 3), 0.1, np.float32)  # mse 0.01 -> 20 dB
    assert abs(metrics.psnr(render, gt) - 20.0) < 1e-5
    over = render.copy()
    over[0, 0] = 1.5  # out of range values count as-is, and are clipped in the clamped variant
    mse = ((over.astype(np.float64) - gt) ** 2).mean()
    assert abs(metrics.psnr(over, gt) - (-10 * np.log10(mse))) < 1e-5
    mse_c = ((np.clip(over, 0, 1).astype(np.float64) - gt) ** 2).mean()
    assert abs(metrics.psnr_clamped(over, gt) - (-10 * np.log10(mse_c))) < 1e-5


def test_ssim_against_float64_reference():
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 1, (23, 37, 3)).astype(np.float32)
    b = np.clip(a + rng.normal(0, 0.1, a.shape), 0, 1).astype(np.float32)
    expect = ref_loss.ssim(torch.from_numpy(a).double(), torch.from_numpy(b).double()).item()
    assert abs(metrics.ssim(a, b) - expect) < 1e-5
    assert abs(metrics.ssim(a, a) - 1.0) < 1e-6


def test_normal_mae_known_answer():
    H, W = 6, 8
    gt = np.zeros((H, W, 3))
    gt[..., 2] = 1.0
    pred = np.zeros((H, W, 3))
    ang = np.radians(30.0)
    pred[..., 0], pred[..., 2] = np.sin(ang) * 3.0, np.cos(ang) * 3.0  # unnormalised on purpose
    pred[:, :4] = gt[:, :4] * 0.2  # left half exact
    alpha = np.zeros((H, W))
    alpha[:3] = 1.0  # foreground: top half
    alpha[3:, :] = 0.25  # weighted variant counts these a quarter
    mae, weighted = metrics.normal_mae(pred, gt, alpha)
    assert abs(mae - 15.0) < 1e-6  # half the foreground pixels at 0 deg, half at 30 deg
    w = alpha
    exact = np.zeros((H, W))
    exact[:, 4:] = 30.0
    assert abs(weighted - (exact * w).sum() / w.sum()) < 1e-9
    assert metrics.normal_mae(pred, gt, np.zeros((H, W))) == (None, None)


def test_envmap_error_equalises_energy():
    rng = np.random.default_rng(1)
    gt = rng.uniform(0.1, 0.9, (8, 16, 3))
    res = metrics.envmap_error(gt * 0.5, gt)  # half as bright: identical after equalisation
    assert res["envmap_mae"] < 1e-12 and abs(res["envmap_energy_scale"] - 2.0) < 1e-12
    res = metrics.envmap_error(gt + rng.normal(0, 0.05, gt.shape), gt)
    assert 20 < res["envmap_psnr"] < 40
