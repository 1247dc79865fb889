"""The blend adjoint's fixed-order path (deterministic mode on CUDA: per-warp partial rows summed per Gaussian
in sorted order, no float atomics) equals the atomic path up to float32 summation order, with and without
extra channels and CPU threads; on CUDA it is bit-identical run to run."""

import numpy as np
import pytest
import warp as wp

import warpgs
from warpgs import KernelOptions
from warpgs.model import Gaussians

NAMES = ("means", "quats", "log_scales", "opacity_logits", "sh", "refl_logits", "means2d_color")


def _scene(device, n=300, seed=0):
    rng = np.random.default_rng(seed)
    p = dict(means=rng.uniform(-1, 1, (n, 3)), quats=rng.normal(size=(n, 4)), log_scales=rng.normal(-2.5, 0.4, (n, 3)),
             opacity_logits=rng.normal(size=n), sh=rng.normal(size=(n, 16, 3)) * 0.3, refl_logits=rng.normal(size=n))
    g = Gaussians.from_numpy({k: v.astype(np.float32) for k, v in p.items()}, device=device)
    cam = warpgs.Camera.look_at((0, 0, 4), (0, 0, 0), (0, 1, 0), 0.7, 48, 40)
    return g, cam, warpgs.EnvMap.random(8, device=device), rng.normal(size=(40, 48, 3)).astype(np.float32)


def _grads(device, mode, fixed):
    g, cam, env, v = _scene(device)
    r = warpgs.render(g, cam, env, mode=mode, options=KernelOptions(fixed_order_adjoint=fixed))
    gr = r.backward(wp.array(v, dtype=wp.vec3, device=device))
    return {k: getattr(gr, k).numpy() for k in NAMES if getattr(gr, k) is not None}


@pytest.mark.parametrize("mode", ["color", "deferred"])
@pytest.mark.parametrize("threads", ["1", "2"])
def test_fixed_order_equals_atomics_cpu(mode, threads, monkeypatch):
    monkeypatch.setenv("WARPGS_CPU_THREADS", threads)
    a = _grads("cpu", mode, False)
    b = _grads("cpu", mode, True)
    assert set(a) == set(b) and len(a) >= 6
    for k in a:
        scale = max(float(np.abs(a[k]).max()), 1e-6)
        # summation order only: float32 rounding relative to the largest entry
        assert np.abs(a[k] - b[k]).max() <= 2e-6 * scale, k


@pytest.mark.skipif(not wp.is_cuda_available(), reason="no CUDA device")
@pytest.mark.parametrize("mode", ["color", "deferred"])
def test_fixed_order_cuda_matches_and_repeats(mode):
    a = _grads("cuda", mode, False)
    b1 = _grads("cuda", mode, True)
    b2 = _grads("cuda", mode, True)
    for k in a:
        scale = max(float(np.abs(a[k]).max()), 1e-6)
        assert np.abs(a[k] - b1[k]).max() <= 2e-6 * scale, k
        np.testing.assert_array_equal(b1[k], b2[k], err_msg=k)
