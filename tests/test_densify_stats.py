"""The densification statistic: colour-only 2D-mean gradient, its per-view norm and visibility count.

Uses the Warp-level API (``warpgs.rasterize``), which must work without torch tensors."""

import numpy as np
import pytest
import warp as wp

import warpgs
from warpgs.kernels.binning import IntersectionOverflowError, bin_gaussians

DEVICES = ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(not wp.is_cuda_available(), reason="no CUDA device"))]


def _scene(rng, n=150, device="cpu"):
    means = rng.uniform(-1, 1, (n, 3)).astype(np.float32)
    quats = rng.normal(size=(n, 4)).astype(np.float32)
    scales = np.exp(rng.uniform(np.log(0.03), np.log(0.2), (n, 3))).astype(np.float32)
    opac = rng.uniform(0.1, 0.9, n).astype(np.float32)
    colors = rng.uniform(0, 1, (n, 3)).astype(np.float32)
    extra = rng.normal(size=(n, 2)).astype(np.float32)
    viewmat = np.eye(4, dtype=np.float32)
    viewmat[2, 3] = 4.0
    K = np.array([[40.0, 0, 20.0], [0, 40.0, 13.0], [0, 0, 1]], np.float32)
    arrs = dict(means=wp.array(means, dtype=wp.vec3, device=device), quats=wp.array(quats, dtype=wp.vec4, device=device),
                scales=wp.array(scales, dtype=wp.vec3, device=device), opacities=wp.array(opac, dtype=float, device=device),
                colors_or_sh=wp.array(colors, dtype=wp.vec3, device=device))  # fmt: skip
    return arrs, wp.array(extra, dtype=float, device=device), viewmat, K


@pytest.mark.parametrize("device", DEVICES)
def test_color_only_mean2d_gradient(device):
    rng = np.random.default_rng(0)
    arrs, extra, viewmat, K = _scene(rng, device=device)
    W, H = 41, 27
    r = warpgs.rasterize(**arrs, viewmat=viewmat, K=K, width=W, height=H, extra=extra, normals=True)
    v_color = rng.normal(size=(H, W, 3)).astype(np.float32)
    v_extra = rng.normal(size=(H, W, 5)).astype(np.float32)
    both = r.backward(v_color=wp.array(v_color, dtype=wp.vec3, device=device),
                      v_extra=wp.array(v_extra, dtype=float, device=device))  # fmt: skip
    color_only = r.backward(v_color=wp.array(v_color, dtype=wp.vec3, device=device))
    stat = both.means2d_color.numpy()
    full_color = color_only.means2d.numpy()
    full_both = both.means2d.numpy()
    scale = np.abs(full_color).max()
    assert scale > 0
    # the statistic ignores the extra channels: equals the mean2d gradient of a colour-only cotangent
    np.testing.assert_allclose(stat, full_color, rtol=1e-5, atol=1e-6 * scale)
    # ... and differs from the all-channel gradient (the test could fail)
    assert np.abs(full_both - full_color).max() > 1e-3 * scale

    # accumulate: |v * (W/2, H/2)| summed over views, visibility counted
    grad_sum = wp.zeros(150, dtype=float, device=device)
    count = wp.zeros(150, dtype=wp.int32, device=device)
    max_radius = wp.zeros(150, dtype=float, device=device)
    for _ in range(2):
        warpgs.accumulate_densify_stats(both.means2d_color, r, grad_sum, count, max_radius)
    visible = r.radii.numpy()[:, 0] > 0
    expect = 2 * np.linalg.norm(stat * np.array([W / 2, H / 2]), axis=1) * visible
    np.testing.assert_allclose(grad_sum.numpy(), expect, rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(count.numpy(), 2 * visible.astype(np.int32))
    np.testing.assert_array_equal(max_radius.numpy(), r.radii.numpy().max(1) * visible)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("num_extra", [0, 2])
def test_adjoint_without_the_statistic(device, num_extra):
    """``color_stat=False`` (after densification): the adjoint compiled without the separate statistic gives
    every other gradient bit for bit (on CUDA to 1e-5 of its largest value: float atomics), and no statistic
    (with no extra channel it is ``means2d`` either way)."""
    rng = np.random.default_rng(2)
    arrs, extra, viewmat, K = _scene(rng, device=device)
    W, H = 41, 27
    r = warpgs.rasterize(**arrs, viewmat=viewmat, K=K, width=W, height=H, extra=extra if num_extra else None,
                         normals=bool(num_extra))  # fmt: skip
    v_color = wp.array(rng.normal(size=(H, W, 3)).astype(np.float32), dtype=wp.vec3, device=device)
    e = r.extra.shape[2]
    v_extra = wp.array(rng.normal(size=(H, W, e)).astype(np.float32), dtype=float, device=device) if num_extra else None
    with_stat = r.backward(v_color=v_color, v_extra=v_extra)
    without = r.backward(v_color=v_color, v_extra=v_extra, color_stat=False)
    def same(got, want, name):
        if device == "cpu":  # CPU sums in a fixed order: bit for bit
            np.testing.assert_array_equal(got, want, err_msg=name)
        else:  # CUDA float atomics sum in any order, from one call to the next too
            scale = max(float(np.abs(want).max()), 1e-12)
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-5 * scale, err_msg=name)

    for name in ("means", "quats", "scales", "opacities", "colors_or_sh", "means2d"):
        same(getattr(without, name).numpy(), getattr(with_stat, name).numpy(), name)
    if num_extra:
        same(without.extra.numpy(), with_stat.extra.numpy(), "extra")
        assert without.means2d_color is None
        assert np.abs(with_stat.means2d_color.numpy()).max() > 0
    else:
        same(without.means2d_color.numpy(), with_stat.means2d.numpy(), "means2d_color")  # the same array


def test_intersection_overflow_is_a_clear_error():
    """More Gaussian-tile pairs than the int32 sort can index: a clear error before any huge allocation."""
    n = 3
    tiles_touched = wp.array(np.full(n, 2**30, np.int64), dtype=wp.int64)
    rect = wp.zeros(n, dtype=wp.vec4i)
    depths = wp.ones(n, dtype=float)
    with pytest.raises(IntersectionOverflowError, match="intersections exceed"):
        bin_gaussians(rect, tiles_touched, depths, 4, 4, "cpu")
