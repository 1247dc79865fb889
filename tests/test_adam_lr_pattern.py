"""Adam with a per-row learning-rate pattern (one SH array: DC at lr, higher bands at lr/20) equals two torch
Adam groups with those rates."""

import numpy as np
import pytest
import torch
import warp as wp

from warpgs.optim import Adam


def test_row_lr_scale_matches_two_torch_groups():
    rng = np.random.default_rng(0)
    n, k = 7, 4
    p0 = rng.normal(size=(n, k, 3)).astype(np.float32)
    grads = [rng.normal(size=(n, k, 3)).astype(np.float32) for _ in range(5)]
    lr = 0.0025
    scale = np.full((k, 3), 1 / 20, np.float32)
    scale[0] = 1.0
    param = wp.array(p0, dtype=wp.vec3)
    opt = Adam()
    opt.add_group("sh", param, lr, row_lr_scale=scale.reshape(-1))
    dc = torch.tensor(p0[:, :1], dtype=torch.float64, requires_grad=True)
    rest = torch.tensor(p0[:, 1:], dtype=torch.float64, requires_grad=True)
    topt = torch.optim.Adam([{"params": [dc], "lr": lr}, {"params": [rest], "lr": lr / 20}], eps=1e-15)
    for g in grads:
        opt.step({"sh": wp.array(g, dtype=wp.vec3)})
        dc.grad = torch.tensor(g[:, :1], dtype=torch.float64)
        rest.grad = torch.tensor(g[:, 1:], dtype=torch.float64)
        topt.step()
    expect = torch.cat([dc, rest], 1).detach().numpy()
    np.testing.assert_allclose(param.numpy(), expect, rtol=1e-5, atol=1e-6)
    # and the pattern matters: a plain group would move the higher bands 20x further
    assert np.abs(param.numpy()[:, 1:] - p0[:, 1:]).max() < 0.2 * np.abs(param.numpy()[:, :1] - p0[:, :1]).max()


def _sh_run(prefix_schedule, grads, p0, scale, lr):
    param = wp.array(p0, dtype=wp.vec3)
    opt = Adam()
    opt.add_group("sh", param, lr, row_lr_scale=scale.reshape(-1))
    for bands, g in zip(prefix_schedule, grads):
        opt.set_row_prefix("sh", None if bands is None else 3 * bands)
        opt.step({"sh": wp.array(g, dtype=wp.vec3)})
    m, v = opt.moments("sh")
    return param.numpy(), m.numpy(), v.numpy(), opt.launches


def test_row_prefix_skips_bands_without_gradient_bit_for_bit():
    """The trainer's SH case: bands above the degree in use get zero gradient until the degree reaches them.
    Stepping only the used bands must give the full step's parameters and moments exactly (float32, every bit),
    including after the degree goes up; and a prefix must leave the rest of the row alone."""
    rng = np.random.default_rng(1)
    n, k = 9, 16
    p0 = rng.normal(size=(n, k, 3)).astype(np.float32)
    scale = np.full((k, 3), 1 / 20, np.float32)
    scale[0] = 1.0
    bands = [1] * 4 + [4] * 3 + [9] * 2 + [16] * 2  # degree 0, 1, 2, 3
    grads = []
    for b in bands:
        g = rng.normal(size=(n, k, 3)).astype(np.float32)
        g[:, b:] = 0.0  # what the SH adjoint writes for bands above the degree
        grads.append(g)
    full = _sh_run([None] * len(bands), grads, p0, scale, 0.01)
    prefix = _sh_run(bands, grads, p0, scale, 0.01)
    for a, b in zip(full[:3], prefix[:3]):
        np.testing.assert_array_equal(a, b)
    assert prefix[3] == full[3] == len(bands)
    # a prefix really skips: with a gradient in the tail, the tail stays put (and differs from the full step)
    g = rng.normal(size=(n, k, 3)).astype(np.float32)
    p_prefix = _sh_run([1], [g], p0, scale, 0.01)[0]
    p_full = _sh_run([None], [g], p0, scale, 0.01)[0]
    np.testing.assert_array_equal(p_prefix[:, 1:], p0[:, 1:])
    assert np.abs(p_full[:, 1:] - p0[:, 1:]).min() > 0
    np.testing.assert_array_equal(p_prefix[:, 0], p_full[:, 0])


def test_row_prefix_is_checked():
    opt = Adam()
    opt.add_group("sh", wp.zeros((3, 4), dtype=wp.vec3), 0.01)
    for bad in (0, 13, -1):
        with pytest.raises(ValueError, match="row prefix"):
            opt.set_row_prefix("sh", bad)
