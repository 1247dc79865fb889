"""Fused L1 + SSIM loss (warpgs.losses / kernels/loss.py) against the float64 conv2d reference.

Tolerances (float32 kernels vs float64 autograd of the same float32 inputs; measured worst cases on CPU):
- random images: loss values rtol 1e-5 (measured <= 5e-7 relative, 200x150 included), dL/dx
  |a - e| <= 1e-4 |e| + 2e-6 max|e| elementwise (measured max |a - e| / max|e| <= 5e-7).
- smooth or piecewise-flat images (low local variance): float32 cancellation in ``E[x^2] - mu^2`` (relative
  to C2 = 9e-4) and in the adjoint's ``U + 2 x V + y W``, whose terms are O(1/C2) while the sum is O(1), cost
  about three digits: SSIM absolute error <= 5e-6 and dL/dx error <= 1e-4 max|e| measured, so the test allows
  2e-5 absolute on the values and 4e-4 max|e| on the gradient. Float32 ``F.conv2d`` (the 3DGS reference's own
  training loss) measured 2e-4 max|e| on the same images.
"""

import numpy as np
import pytest
import torch
import warp as wp

import reference_loss as ref
from warpgs._warp import init_warp
from warpgs.losses import ImageLoss, image_loss, psnr

init_warp()

DEVICES = [
    "cpu",
    pytest.param("cuda", marks=[pytest.mark.cuda,
                                pytest.mark.skipif(not wp.is_cuda_available(), reason="no CUDA device")]),
]  # fmt: skip

VAL_RTOL = 1e-5
GRAD_RTOL = 1e-4
GRAD_ATOL_FRAC = 2e-6
LAM = 0.2


def _images(h, w, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.random((h, w, 3)).astype(np.float32)
    y = rng.random((h, w, 3)).astype(np.float32)
    return x, y


def _wp(a, device):
    return wp.array(np.ascontiguousarray(a, dtype=np.float32), dtype=wp.vec3, device=device)


def _run(x, y, device, lam=LAM):
    vals, g = image_loss(_wp(x, device), _wp(y, device), lam=lam)
    return vals, g.numpy().astype(np.float64)


def _check_values(vals, ref_vals):
    for k, r in zip(("loss", "l1", "ssim"), ref_vals):
        assert vals[k] == pytest.approx(r, rel=VAL_RTOL, abs=1e-7), f"{k}: {vals[k]!r} vs reference {r!r}"


def _check_grad(g, g_ref, note="", rtol=GRAD_RTOL, atol_frac=GRAD_ATOL_FRAC):
    g_ref = g_ref.numpy() if isinstance(g_ref, torch.Tensor) else g_ref
    scale = np.abs(g_ref).max()
    err = np.abs(g - g_ref)
    lim = rtol * np.abs(g_ref) + atol_frac * scale
    bad = err > lim
    assert not bad.any(), (
        f"dL/dx {note}: {int(bad.sum())}/{bad.size} outside tolerance; max|diff|={err.max():.3g}, "
        f"max|ref|={scale:.3g}, worst at {np.unravel_index(np.argmax(err / lim), err.shape)}"
    )
    return err.max() / scale


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("shape", [(37, 23), (64, 48), (7, 5), (1, 13)])
def test_matches_reference(device, shape):
    x, y = _images(*shape, seed=shape[0])
    vals, g = _run(x, y, device)
    ref_vals, g_ref = ref.loss_and_grad(torch.from_numpy(x), torch.from_numpy(y), LAM)
    _check_values(vals, ref_vals)
    _check_grad(g, g_ref, f"{shape}")


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("lam", [0.0, 1.0])
def test_lambda_extremes(device, lam):
    x, y = _images(37, 23, seed=3)
    vals, g = _run(x, y, device, lam=lam)
    ref_vals, g_ref = ref.loss_and_grad(torch.from_numpy(x), torch.from_numpy(y), lam)
    _check_values(vals, ref_vals)
    _check_grad(g, g_ref, f"lam={lam}")


@pytest.mark.parametrize("device", DEVICES)
def test_constant_images(device):
    h, w = 37, 23
    n = 3 * h * w
    c = np.full((h, w, 3), 0.5, np.float32)
    # identical constant images: L1 = 0, SSIM = 1 (the zero padding makes the border variance non-zero, but
    # x = y still gives S = 1 exactly), and the gradient vanishes up to float32 rounding
    vals, g = _run(c, c, device)
    assert vals["l1"] == 0.0
    assert vals["ssim"] == pytest.approx(1.0, abs=1e-6)
    assert vals["loss"] == pytest.approx(0.0, abs=1e-6)
    # scale: one pixel's SSIM partials are O(1/C2) ~ 1e3, times lam/N
    assert np.abs(g).max() <= 1e-3 * LAM / n, np.abs(g).max() * n / LAM
    # constant render against a random target, and a random render against a constant target
    _, y = _images(h, w, seed=5)
    for a, b in ((c, y), (y, c)):
        vals, g = _run(a, b, device)
        ref_vals, g_ref = ref.loss_and_grad(torch.from_numpy(a), torch.from_numpy(b), LAM)
        _check_values(vals, ref_vals)
        _check_grad(g, g_ref, "constant")


def _low_variance_images():
    h, w = 64, 48
    ii, jj = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    ones = np.ones(3)
    smooth_x = (0.5 + 0.05 * np.sin(ii / 7.0)[..., None] * ones).astype(np.float32)
    smooth_y = (0.5 + 0.05 * np.cos(jj / 5.0)[..., None] * ones).astype(np.float32)
    near = (smooth_x + 0.001 * np.random.default_rng(0).standard_normal(smooth_x.shape)).astype(np.float32)
    blocks_x = np.full((h, w, 3), 0.9, np.float32)
    blocks_x[20:40, 10:30] = 0.1
    blocks_y = blocks_x.copy()
    blocks_y[22:42, 12:32] = 0.5
    return {"smooth": (smooth_x, smooth_y), "near_identical": (near, smooth_x), "flat_blocks": (blocks_x, blocks_y)}


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("case", ["smooth", "near_identical", "flat_blocks"])
def test_low_variance_images(device, case):
    x, y = _low_variance_images()[case]
    vals, g = _run(x, y, device)
    ref_vals, g_ref = ref.loss_and_grad(torch.from_numpy(x), torch.from_numpy(y), LAM)
    for k, r in zip(("loss", "l1", "ssim"), ref_vals):
        assert vals[k] == pytest.approx(r, abs=2e-5), f"{k}: {vals[k]!r} vs reference {r!r}"
    _check_grad(g, g_ref, case, rtol=0.0, atol_frac=4e-4)


@pytest.mark.parametrize("device", DEVICES)
def test_padding_convention(device):
    """Zero padding without renormalisation, as F.conv2d(padding=5): border gradients match that reference and
    are far (>> tolerance) from the replicate- or reflect-padded alternatives."""
    x, y = _images(37, 23, seed=11)
    vals, g = _run(x, y, device)
    tx, ty = torch.from_numpy(x), torch.from_numpy(y)
    ref_vals, g_ref = ref.loss_and_grad(tx, ty, LAM)
    g_ref = g_ref.numpy()
    scale = np.abs(g_ref).max()
    border = np.zeros(g.shape[:2], bool)
    border[:3], border[-3:], border[:, :3], border[:, -3:] = True, True, True, True
    corner_err = np.abs(g[0, 0] - g_ref[0, 0]).max()
    assert corner_err <= 1e-4 * np.abs(g_ref[0, 0]).max() + GRAD_ATOL_FRAC * scale
    _check_grad(g, g_ref, "zero padding")
    for mode in ("replicate", "reflect"):
        alt_vals, g_alt = ref.loss_and_grad(tx, ty, LAM, padding_mode=mode)
        g_alt = g_alt.numpy()
        diff = np.abs(g - g_alt)[border].max()
        assert diff > 100 * GRAD_ATOL_FRAC * scale, f"{mode}: border gradient indistinguishable ({diff:.3g})"
        assert abs(vals["ssim"] - alt_vals[2]) > 100 * VAL_RTOL * abs(alt_vals[2]), mode
        # far from the border (>= 2 radii) the conventions agree
        np.testing.assert_allclose(g[10:-10, 10:-10], g_alt[10:-10, 10:-10], rtol=GRAD_RTOL,
                                   atol=GRAD_ATOL_FRAC * scale)  # fmt: skip


@pytest.mark.parametrize("device", DEVICES)
def test_buffers_reused_and_options(device):
    h, w = 37, 23
    x1, y1 = _images(h, w, seed=1)
    x2, y2 = _images(h, w, seed=2)
    v1, g1 = image_loss(_wp(x1, device), _wp(y1, device))
    g1 = g1.numpy().copy()
    v2, g2 = image_loss(_wp(x2, device), _wp(y2, device))
    r2, gr2 = ref.loss_and_grad(torch.from_numpy(x2), torch.from_numpy(y2), LAM)
    _check_values(v2, r2)  # sums were re-zeroed
    _check_grad(g2.numpy(), gr2, "second call")
    # same (H, W, device) -> the same scratch buffer
    _, g3 = image_loss(_wp(x1, device), _wp(y1, device))
    assert g3.ptr == g2.ptr
    np.testing.assert_array_equal(g3.numpy(), g1)
    # forward only, device values, explicit output buffer
    v4, g4 = image_loss(_wp(x2, device), _wp(y2, device), want_grad=False, sync=False)
    assert g4 is None and isinstance(v4, wp.array)
    np.testing.assert_allclose(v4.numpy(), r2, rtol=VAL_RTOL)
    out = wp.zeros((h, w), dtype=wp.vec3, device=device)
    _, g5 = ImageLoss(h, w, device)(_wp(x2, device), _wp(y2, device), grad_out=out)
    assert g5 is out
    _check_grad(out.numpy(), gr2, "grad_out")
    with pytest.raises(ValueError):
        image_loss(_wp(x2, device), _wp(y2[:-1], device))


@pytest.mark.parametrize("shape", [(37, 23), (64, 40)])
def test_cpu_bands_match_one_launch(monkeypatch, shape):
    # CPU passes run as bands of rows on several threads (warpgs/losses.py): the gradient equals the one-launch
    # gradient bit for bit (every pixel's arithmetic is the same), the values to float64-sum rounding; 37 rows
    # = 3 strips of 16, the last one short
    import warpgs.losses as L

    h, w = shape
    x, y = _images(h, w, seed=5)
    monkeypatch.setattr(L, "MIN_PIXELS_PER_THREAD", 1)
    out = {}
    for threads in (1, 3):
        monkeypatch.setattr(L, "cpu_threads", lambda: threads)
        loss = ImageLoss(h, w, "cpu")
        assert len(loss.bands) == threads
        values, grad = loss(_wp(x, "cpu"), _wp(y, "cpu"))
        out[threads] = (values.numpy().copy(), grad.numpy().copy())
    np.testing.assert_array_equal(out[3][1], out[1][1])
    np.testing.assert_allclose(out[3][0], out[1][0], rtol=1e-6)
    r, gr = ref.loss_and_grad(torch.from_numpy(x), torch.from_numpy(y), LAM)
    _check_values(dict(zip(("loss", "l1", "ssim"), out[3][0].tolist())), r)
    _check_grad(out[3][1], gr, "bands")


@pytest.mark.parametrize("shape", [(37, 45), (20, 64)])
def test_cuda_forward_layout_on_cpu(monkeypatch, shape):
    # CUDA's ssim_forward_v layout (one row per thread, columns padded to 32, the sums spread over 32 rows)
    # run on CPU, where the lane sums are the identity: the same gradient bit for bit, the same values to
    # float64-sum rounding, and the padding lanes add nothing (45 columns -> 64)
    import warpgs.losses as L

    h, w = shape
    x, y = _images(h, w, seed=6)
    plain = ImageLoss(h, w, "cpu")
    v0, g0 = plain(_wp(x, "cpu"), _wp(y, "cpu"))
    v0, g0 = v0.numpy().copy(), g0.numpy().copy()
    cpu_layout = L.forward_v_layout
    monkeypatch.setattr(L, "forward_v_layout", lambda width, cuda: cpu_layout(width, True))
    cuda_like = ImageLoss(h, w, "cpu")
    assert cuda_like.rows_per_thread == 1 and cuda_like.launch_width % 32 == 0 and cuda_like.sums.shape[0] >= 32
    v1, g1 = cuda_like(_wp(x, "cpu"), _wp(y, "cpu"))
    np.testing.assert_array_equal(g1.numpy(), g0)
    np.testing.assert_allclose(v1.numpy(), v0, rtol=1e-6)
    assert np.count_nonzero(cuda_like.sums.numpy()[:, 1]) > 1  # the sums did spread over rows


def test_psnr():
    x, y = _images(16, 9, seed=4)
    mse = np.mean((x.astype(np.float64) - y) ** 2)
    assert psnr(x, y) == pytest.approx(20 * np.log10(1 / np.sqrt(mse)), rel=1e-12)
    assert psnr(_wp(x, "cpu"), _wp(y, "cpu")) == pytest.approx(psnr(x, y), rel=1e-12)
    assert psnr(x, x) == float("inf")
    assert psnr(np.zeros((4, 4, 3)), np.full((4, 4, 3), 0.1)) == pytest.approx(20.0, rel=1e-12)
