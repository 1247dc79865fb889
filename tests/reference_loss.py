"""Float64 PyTorch reference of the image loss, written like the 3DGS reference ``utils/loss_utils.py``.

Images are [H, W, 3] tensors; ``ssim`` uses ``F.conv2d(..., padding=5, groups=3)`` with an 11x11 Gaussian window
(sigma 1.5, normalised 1D taps, outer product), i.e. zero padding without renormalisation. ``padding_mode``
other than "zeros" exists only to show that the tests can tell the conventions apart.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

C1 = 0.01**2
C2 = 0.03**2


def gaussian_window(window_size=11, sigma=1.5, dtype=torch.float64):
    g = torch.tensor([math.exp(-((k - window_size // 2) ** 2) / (2.0 * sigma**2)) for k in range(window_size)],
                     dtype=dtype)  # fmt: skip
    g = g / g.sum()
    return torch.outer(g, g)


def ssim_map(x, y, window_size=11, sigma=1.5, padding_mode="zeros"):
    """SSIM map [3, H, W] of [H, W, 3] images."""
    dtype = x.dtype
    w2 = gaussian_window(window_size, sigma, dtype)
    win = w2.expand(3, 1, window_size, window_size).contiguous()
    r = window_size // 2
    X = x.permute(2, 0, 1)[None]
    Y = y.permute(2, 0, 1)[None]

    def filt(t):
        if padding_mode == "zeros":
            return F.conv2d(t, win, padding=r, groups=3)
        return F.conv2d(F.pad(t, (r, r, r, r), mode=padding_mode), win, groups=3)

    mu1, mu2 = filt(X), filt(Y)
    mu1_sq, mu2_sq, mu1_mu2 = mu1 * mu1, mu2 * mu2, mu1 * mu2
    s11 = filt(X * X) - mu1_sq
    s22 = filt(Y * Y) - mu2_sq
    s12 = filt(X * Y) - mu1_mu2
    m = ((2 * mu1_mu2 + C1) * (2 * s12 + C2)) / ((mu1_sq + mu2_sq + C1) * (s11 + s22 + C2))
    return m[0]


def ssim(x, y, **kw):
    return ssim_map(x, y, **kw).mean()


def l1(x, y):
    return (x - y).abs().mean()


def image_loss(x, y, lam=0.2, **kw):
    """(L, L1, SSIM) with L = (1 - lam) L1 + lam (1 - SSIM)."""
    a = l1(x, y)
    s = ssim(x, y, **kw)
    return (1.0 - lam) * a + lam * (1.0 - s), a, s


def loss_and_grad(x, y, lam=0.2, **kw):
    """Float64 values (L, L1, SSIM) as floats and dL/dx [H, W, 3] (float64) by autograd."""
    xx = x.detach().to(torch.float64).clone().requires_grad_(True)
    yy = y.detach().to(torch.float64)
    L, a, s = image_loss(xx, yy, lam, **kw)
    (g,) = torch.autograd.grad(L, xx)
    return (L.item(), a.item(), s.item()), g
