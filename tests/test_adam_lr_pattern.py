"""Adam with a per-row learning-rate pattern (one SH array: DC at lr, higher bands at lr/20) equals two torch
Adam groups with those rates."""

import numpy as np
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
