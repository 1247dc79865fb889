"""Numerical stress suite, property tests (hypothesis; max_examples 25, no deadline): the cube-map lookup, SH,
the covariance and projected conic, and the image loss, each on the Warp kernels directly.

Properties and tolerances (float32 kernels; float64 references on the same float32 inputs):

* cube-map lookup (``lookup_forward`` / ``lookup_backward``), directions drawn uniformly, on and a hair off cube
  edges, corners and axes, at magnitudes 1e-30..1e30, any L in 1..9, texels from a seed:
  - with the identity activation the texel weights the adjoint scatters are >= 0 and sum to 1 (1e-6), the value
    is their weighted texel sum (1e-5 of the texel range) and lies in the per-channel hull [min, max] of the
    texels it reads (1e-6 of the range) -- which also covers the corner tap (mean of the other three);
  - continuity: |v(d + delta) - v(d)| <= 8 sqrt(3) L range |delta| / |d| + 1e-5 range (a Lipschitz bound of the
    bilinear lookup in the direction; across seams and corners too), for |delta| / |d| down to 1e-7;
  - scale invariance |v(s d) - v(d)| <= 1e-5 range; value and direction gradient finite for every magnitude;
  - equal to ``reference_envmap.cube_lookup_ref`` (1e-5 + 1e-5 |ref|) away from the reference's texel-line and
    edge bands, for every activation.
* SH (``sh_forward`` / ``sh_backward``), degree 0..3, unit directions (uniform, and the six axes), coefficients
  N(0, 0.5), camera-to-Gaussian distances 1e-3..1e6: colour within 2e-6 (1 + sum_k |c_k| |Y_k|) of
  ``reference.eval_sh``, dL/dsh within 1e-6 (1 + |ref|) and dL/dmean within 1e-4 |ref| + 1e-5 max|ref| / dist
  (examples where a channel sits within 1e-5 of the max(., 0) clamp are skipped: a discrete decision).
* covariance: Sigma_3D = M M^T (M = R(q) diag(s), the kernel's own ``quat_to_rotmat``), |q| in 1e-18..1e18 and
  scales in 1e-7..1e4 (anisotropy up to 1e11): bit-exactly symmetric, eigenvalues >= -3e-7 lambda_max, within
  1e-6 lambda_max of ``reference.covariance_3d``. Projected conic of every *visible* Gaussian (rasterize's
  ``conics``): finite with a > 0, c > 0; and positive definite (a c - b^2 > 0) where cond_eff <= 1e6
  (``stress_common.ill_conditioned``'s measure). Beyond, float32 can and does produce visible Gaussians with
  a c - b^2 <= 0 (see benchmarks/stress_sweep.py): no NaN (sigma < 0 is skipped) but not an ellipse.
* loss (``warpgs.losses.image_loss``), images in [0, 1] of 1x1..23x29 (random, constant, binary, a hair apart):
  L >= 0 and SSIM in [-1, 1] up to 2e-5 (float32 E[x^2] - mu^2 cancellation on flat images; the loss tests'
  bound), L1 in [0, 1], L == (1 - lam) L1 + lam (1 - SSIM) (1e-6), L1 == 0 and SSIM == 1
  (1e-6) and the gradient zero up to the noise floor 1e-6 lam / (3 H W C2) for identical images, gradient finite,
  L1 within 1e-6, SSIM within 1e-4 (the per-pixel cancellation bound; measured 2.0e-5 in 300 examples, on
  images 0.5 + 1e-4 U(0, 1)) and gradient within 4e-4 max|ref| + that floor of ``reference_loss`` (the loss
  tests' low-variance bounds; the floor matters for images a hair apart, whose true gradient is ~0).
"""

from __future__ import annotations

import math
import os
import tempfile

import numpy as np
import torch
import warp as wp
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.configuration import set_hypothesis_home_dir

import reference as ref
import reference_envmap as ref_env
import reference_loss as ref_loss
from stress_common import (
    build_scene,
    ill_conditioned,
    pixel_to_cam,
    rotated_camera,
    run_impl,
    run_ref,
    torch_single_thread,
)

from warpgs._warp import init_warp  # noqa: E402

init_warp()

from warpgs.kernels import envmap as kenv  # noqa: E402
from warpgs.kernels import projection as kproj  # noqa: E402
from warpgs.kernels import sh as ksh  # noqa: E402
from warpgs.losses import image_loss  # noqa: E402

# derandomized (the same 25 examples every run, so CI is reproducible) and no example database; hypothesis'
# remaining cache goes to a temporary folder rather than .hypothesis/ in the checkout
if "HYPOTHESIS_STORAGE_DIRECTORY" not in os.environ:
    set_hypothesis_home_dir(os.path.join(tempfile.gettempdir(), "warpgs-hypothesis"))
SETTINGS = settings(max_examples=25, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])  # fmt: skip
f64 = torch.float64

finite = dict(allow_nan=False, allow_infinity=False)


# --------------------------------------------------------------------------- direction strategies
@st.composite
def directions(draw):
    """A direction: uniform, on/near a cube edge, corner or axis (exact or off by a few ulp / a small offset),
    times a magnitude 1e-30..1e30."""
    kind = draw(st.sampled_from(["uniform", "edge", "corner", "axis"]))
    if kind == "uniform":
        v = np.array([draw(st.floats(-1, 1, **finite)) for _ in range(3)])
        assume(np.linalg.norm(v) > 1e-3)
    else:
        signs = [draw(st.sampled_from([-1.0, 1.0])) for _ in range(3)]
        if kind == "corner":
            v = np.array(signs)
        elif kind == "edge":
            free = draw(st.integers(0, 2))
            v = np.array(signs)
            v[free] = draw(st.floats(-1, 1, **finite))
        else:
            ax = draw(st.integers(0, 2))
            v = np.zeros(3)
            v[ax] = signs[0]
        nudge = draw(st.sampled_from(["none", "ulp", "offset"]))
        if nudge == "ulp":
            k = draw(st.integers(0, 2))
            v32 = v.astype(np.float32)
            for _ in range(draw(st.integers(1, 4))):
                v32[k] = np.nextafter(v32[k], np.float32(draw(st.sampled_from([-2.0, 2.0]))))
            v = v32.astype(np.float64)
        elif nudge == "offset":
            v = v + np.array([draw(st.floats(-1e-3, 1e-3, **finite)) for _ in range(3)])
    mag = 10.0 ** draw(st.floats(-30, 30, **finite))
    return (v * mag).astype(np.float32)


def _lookup(raw, dirs, act, v_out=None):
    L = raw.shape[1]
    tex = wp.array(raw, dtype=wp.vec3)
    tab = wp.array(kenv.build_edge_table(L), dtype=wp.vec3i)
    d = wp.array(np.ascontiguousarray(dirs, np.float32), dtype=wp.vec3)
    out = wp.zeros(len(dirs), dtype=wp.vec3)
    aid = kenv.ACTIVATIONS[act]
    wp.launch(kenv.lookup_forward, dim=len(dirs), inputs=[tex, tab, d, L, aid], outputs=[out])
    if v_out is None:
        return out.numpy().astype(np.float64)
    v_tex = wp.zeros((6, L, L), dtype=wp.vec3)
    v_dirs = wp.zeros(len(dirs), dtype=wp.vec3)
    vo = wp.array(np.ascontiguousarray(v_out, np.float32), dtype=wp.vec3)
    wp.launch(kenv.lookup_backward, dim=len(dirs), inputs=[tex, tab, d, L, aid, vo], outputs=[v_tex, v_dirs])
    return out.numpy().astype(np.float64), v_tex.numpy().astype(np.float64), v_dirs.numpy().astype(np.float64)


def _tex(L, seed, lo=-3.0, hi=3.0):
    return np.random.default_rng(seed).uniform(lo, hi, size=(6, L, L, 3)).astype(np.float32)


@SETTINGS
@given(d=directions(), L=st.integers(1, 9), seed=st.integers(0, 2**16))
def test_cube_lookup_convex_hull_of_the_texels_it_reads(d, L, seed):
    raw = _tex(L, seed)
    rng = raw.max() - raw.min()
    val, w3, vdir = _lookup(raw, d[None], "identity", v_out=np.ones((1, 3)))
    assert np.isfinite(val).all() and np.isfinite(vdir).all()
    # identity activation, v_out = 1: the scattered gradient is the texel weight, the same in every channel
    assert np.array_equal(w3[..., 0], w3[..., 1]) and np.array_equal(w3[..., 0], w3[..., 2])
    w = w3[..., 0]
    assert w.min() >= -1e-7, f"negative texel weight {w.min()}"
    assert abs(w.sum() - 1.0) <= 1e-6, f"weights sum to {w.sum()}"
    read = w > 0
    assert 1 <= read.sum() <= 6  # 4 taps; a missing corner tap spreads over the other three
    taps = raw[read].astype(np.float64)  # [n, 3]
    expect = (w[read][:, None] * taps).sum(0)
    assert np.abs(val[0] - expect).max() <= 1e-5 * rng, (val[0], expect)
    assert np.all(val[0] >= taps.min(0) - 1e-6 * rng) and np.all(val[0] <= taps.max(0) + 1e-6 * rng), \
        f"value {val[0]} outside the hull [{taps.min(0)}, {taps.max(0)}] of the texels it reads"


@SETTINGS
@given(d=directions(), L=st.integers(1, 9), seed=st.integers(0, 2**16), log_rel=st.floats(-7, -2, **finite),
       u=st.tuples(*[st.floats(-1, 1, **finite)] * 3), act=st.sampled_from(["identity", "sigmoid"]))
def test_cube_lookup_continuity(d, L, seed, log_rel, u, act):
    """A Lipschitz bound in the direction, across face edges and corners too: |dx/dd| <= L sqrt(3) |d|^-1 (1 + |a|)
    for the continuous texel coordinate, the bilinear slope is at most the texel range per texel in each of x and
    y, and the activations are 1-Lipschitz."""
    u = np.asarray(u, np.float64)
    assume(np.linalg.norm(u) > 1e-3)
    n = np.linalg.norm(d.astype(np.float64))
    assume(n > 0)
    delta = u / np.linalg.norm(u) * n * 10.0**log_rel
    d2 = (d.astype(np.float64) + delta).astype(np.float32)
    raw = _tex(L, seed)
    rng = float(raw.max() - raw.min())
    v = _lookup(raw, np.stack([d, d2]), act)
    step = np.linalg.norm(d2.astype(np.float64) - d.astype(np.float64)) / n
    bound = 8.0 * math.sqrt(3.0) * L * rng * step + 1e-5 * rng
    assert np.abs(v[0] - v[1]).max() <= bound, f"|dv| = {np.abs(v[0] - v[1]).max():.3g} > {bound:.3g}"


@SETTINGS
@given(d=directions(), L=st.integers(1, 9), seed=st.integers(0, 2**16), log_s=st.floats(-28, 30, **finite),
       act=st.sampled_from(list(kenv.ACTIVATIONS)))
def test_cube_lookup_scale_invariance_finiteness_and_reference(d, L, seed, log_s, act):
    """|s d| >= 1e-28 (below, the kernel's 1e-30 clamp of the major component distorts the lookup: see
    test_cube_lookup_tiny_direction_magnitude)."""
    raw = _tex(L, seed, -2.0, 2.0)
    d64 = d.astype(np.float64)
    n = np.linalg.norm(d64)
    assume(n > 0)
    d_unit = (d64 / n).astype(np.float32)
    s = 10.0**log_s
    d_s = (d_unit.astype(np.float64) * s).astype(np.float32)
    assume(np.all(np.isfinite(d_s)) and np.linalg.norm(d_s.astype(np.float64)) > 1e-30)
    g = np.random.default_rng(seed).normal(size=(3, 3))
    val, _, vdir = _lookup(raw, np.stack([d, d_unit, d_s]), act, v_out=g)
    assert np.isfinite(val).all() and np.isfinite(vdir).all(), (val, vdir)
    vr = ref_env.activate(torch.tensor(raw.astype(np.float64)), act)
    rng = float(vr.max() - vr.min()) + 1e-30
    assert np.abs(val[1] - val[0]).max() <= 1e-5 * rng and np.abs(val[2] - val[1]).max() <= 1e-5 * rng
    val_ref, fp = ref_env.cube_lookup_ref(torch.tensor(raw.astype(np.float64)),
                                          torch.tensor(np.stack([d, d_unit]).astype(np.float64)), act,
                                          return_footprint=True)  # fmt: skip
    ok = ~(fp["near_line"] | fp["near_edge"]).numpy()
    err = np.abs(val[:2] - val_ref.numpy())
    lim = 1e-5 + 1e-5 * np.abs(val_ref.numpy())
    assert np.all((err <= lim)[ok]), f"lookup vs reference: |diff| {err.max():.3g}"


# Kernel bug (kernels/envmap.py cube_lookup and cube_lookup_adjoint, `ma = wp.max(wp.abs(d[face // 2]), 1.0e-30)`):
# the guard against a zero direction also clamps *nonzero* major components below 1e-30, so a direction shorter
# than ~1e-30 is looked up at (sc / 1e-30, tc / 1e-30) instead of (sc / ma, tc / ma): not scale invariant
# although the docstring says directions "need not be unit". Found by hypothesis: d = (0, -1, -1) / sqrt(2) *
# 1.33e-30, L = 1, sigmoid, texels U(-2, 2) seed 0: (0.5764, 0.7946, 0.2743) vs (0.5551, 0.7954, 0.2867) for the
# unit direction. Harmless in the renderer (reflected rays are unit vectors), wrong for the batch lookup tool.
# Fix: clamp only the exact zero (e.g. ma = |d[m]|, and the face centre when ma == 0).
def test_cube_lookup_tiny_direction_magnitude():
    raw = _tex(1, 0, -2.0, 2.0)
    u = np.array([0.0, -1.0, -1.0]) / math.sqrt(2.0)
    d = np.stack([u, u * 1.33e-30]).astype(np.float32)
    v = _lookup(raw, d, "sigmoid")
    assert np.abs(v[1] - v[0]).max() <= 1e-5, v


def test_cube_lookup_zero_direction():
    """d == 0: face 0's centre (what d = +x gives, bit for bit), finite, no direction gradient; its texels
    still get the gradient."""
    raw = _tex(4, 1)
    val, vtex, vdir = _lookup(raw, np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], np.float32), "sigmoid",
                              v_out=np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]]))  # fmt: skip
    assert np.array_equal(val[0], val[1])
    assert np.all(vdir[0] == 0.0) and np.isfinite(vtex).all() and np.abs(vtex).sum() > 0


# --------------------------------------------------------------------------- SH
@st.composite
def unit_dirs(draw):
    if draw(st.booleans()):
        v = np.zeros(3)
        v[draw(st.integers(0, 2))] = draw(st.sampled_from([-1.0, 1.0]))
        return v
    v = np.array([draw(st.floats(-1, 1, **finite)) for _ in range(3)])
    assume(np.linalg.norm(v) > 1e-3)
    return v / np.linalg.norm(v)


@SETTINGS
@given(dirs=st.lists(unit_dirs(), min_size=1, max_size=8), degree=st.integers(0, 3), seed=st.integers(0, 2**16),
       log_dist=st.floats(-3, 6, **finite))
def test_sh_matches_reference(dirs, degree, seed, log_dist):
    n = len(dirs)
    rng = np.random.default_rng(seed)
    dist = 10.0**log_dist
    campos = rng.normal(size=3).astype(np.float32)
    means = (campos.astype(np.float64) + dist * np.asarray(dirs)).astype(np.float32)
    coeffs = (0.5 * rng.normal(size=(n, 16, 3))).astype(np.float32)
    coeffs[:, 0] += 1.0
    g = rng.normal(size=(n, 3)).astype(np.float32)
    # kernel
    m_wp = wp.array(means, dtype=wp.vec3)
    sh_wp = wp.array(coeffs, dtype=wp.vec3)
    radii = wp.array(np.ones((n, 2), np.int32), dtype=wp.vec2i)
    cp = wp.vec3(*campos.tolist())
    col = wp.zeros(n, dtype=wp.vec3)
    wp.launch(ksh.sh_forward, dim=n, inputs=[m_wp, sh_wp, degree, cp, radii], outputs=[col])
    v_sh = wp.zeros((n, 16), dtype=wp.vec3)
    v_m = wp.zeros(n, dtype=wp.vec3)
    wp.launch(ksh.sh_backward, dim=n, inputs=[m_wp, sh_wp, degree, cp, radii, col, wp.array(g, dtype=wp.vec3)],
              outputs=[v_sh, v_m])  # fmt: skip
    # reference on the same float32 inputs
    M = torch.tensor(means.astype(np.float64), requires_grad=True)
    C = torch.tensor(coeffs.astype(np.float64), requires_grad=True)
    dvec = M - torch.tensor(campos.astype(np.float64))
    d = dvec / dvec.norm(dim=-1, keepdim=True)
    raw = (ref.sh_basis(d, degree)[..., None] * C[:, : (degree + 1) ** 2]).sum(-2) + 0.5
    assume(bool((raw.detach().abs() > 1e-5).all()))  # the max(., 0) clamp is a discrete decision
    out = torch.clamp_min(raw, 0.0)
    (out * torch.tensor(g.astype(np.float64))).sum().backward()
    basis = ref.sh_basis(d.detach(), degree).abs()
    scale = 1.0 + (basis[..., None] * C.detach()[:, : (degree + 1) ** 2].abs()).sum(-2)
    got = col.numpy().astype(np.float64)
    assert np.all(np.abs(got - out.detach().numpy()) <= 2e-6 * scale.numpy()), np.abs(got - out.detach().numpy()).max()
    vs, vsr = v_sh.numpy().astype(np.float64), C.grad.numpy()
    assert np.all(np.abs(vs - vsr) <= 1e-6 * (1 + np.abs(vsr)))
    vm = v_m.numpy().astype(np.float64)
    vmr = np.zeros_like(vm) if M.grad is None else M.grad.numpy()  # degree 0: no direction dependence
    assert np.isfinite(vm).all()
    assert np.all(np.abs(vm - vmr) <= 1e-4 * np.abs(vmr) + 1e-5 * np.abs(vmr).max() + 1e-6 / dist), \
        np.abs(vm - vmr).max()


# --------------------------------------------------------------------------- covariance and conic
@wp.kernel
def _cov3d_kernel(q: wp.array(dtype=wp.vec4), s: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.mat33)):
    i = wp.tid()
    R = kproj.quat_to_rotmat(q[i])  # the kernel's own function, and the kernel's own product order
    M = R * wp.diag(s[i])
    out[i] = M * wp.transpose(M)


@st.composite
def quats_and_scales(draw, n):
    q = np.array([[draw(st.floats(-1, 1, **finite)) for _ in range(4)] for _ in range(n)])
    nq = np.linalg.norm(q, axis=1, keepdims=True)
    assume(bool((nq > 1e-3).all()))
    qn = q / nq * 10.0 ** np.array([[draw(st.floats(-18, 18, **finite))] for _ in range(n)])
    s = 10.0 ** np.array([[draw(st.floats(-7, 4, **finite)) for _ in range(3)] for _ in range(n)])
    return qn.astype(np.float32), s.astype(np.float32)


@SETTINGS
@given(qs=quats_and_scales(8))
def test_covariance_symmetric_psd(qs):
    q, s = qs
    out = wp.zeros(len(q), dtype=wp.mat33)
    wp.launch(_cov3d_kernel, dim=len(q), inputs=[wp.array(q, dtype=wp.vec4), wp.array(s, dtype=wp.vec3)],
              outputs=[out])  # fmt: skip
    S = out.numpy().astype(np.float64)
    assert np.isfinite(S).all()
    assert np.array_equal(S, np.swapaxes(S, 1, 2)), "Sigma_3D not bit-exactly symmetric"
    ev = np.linalg.eigvalsh(S)
    lmax = ev[:, -1]
    assert np.all(ev[:, 0] >= -3e-7 * lmax), f"negative eigenvalue {ev[:, 0]} vs lambda_max {lmax}"
    Sr = ref.covariance_3d(torch.tensor(q.astype(np.float64)), torch.tensor(s.astype(np.float64))).numpy()
    err = np.abs(S - Sr).max(axis=(1, 2))
    assert np.all(err <= 1e-6 * lmax), f"|Sigma - Sigma_ref| = {err} vs lambda_max {lmax}"


@SETTINGS
@given(seed=st.integers(0, 2**16), log_z=st.floats(-1.9, 2, **finite), qs=quats_and_scales(16))
def test_projected_conic_positive_definite_for_visible(seed, log_z, qs):
    q, s = qs
    n = len(q)
    cam = rotated_camera(24, 18, seed=seed % 7)
    rng = np.random.default_rng(seed)
    z = torch.tensor(10.0 ** (log_z + rng.uniform(-0.3, 0.3, n)))
    t = pixel_to_cam(cam, torch.tensor(rng.uniform(-5, 29, n)), torch.tensor(rng.uniform(-5, 23, n)), z)
    sc = build_scene(cam, t, torch.tensor(q), torch.tensor(s), torch.tensor(rng.uniform(0.05, 1.0, n)),
                     torch.tensor(rng.uniform(0, 1, (n, 3))))  # fmt: skip
    with torch_single_thread():
        out, _ = run_impl(sc, "cpu", grad=False)
        r, _ = run_ref(sc, grad=False)
    vis = (out["radii"] > 0).all(-1)
    con = out["conics"].double()
    assert torch.isfinite(con[vis]).all()
    a, b, c = con[:, 0], con[:, 1], con[:, 2]
    assert bool(((a > 0) & (c > 0))[vis].all()), con[vis & ~((a > 0) & (c > 0))]
    _, limited = ill_conditioned(sc, r, cond_max=1e6, pos_max=math.inf)
    pd = a * c - b * b > 0
    bad = vis & ~limited & ~pd
    assert not bool(bad.any()), f"visible, cond_eff <= 1e6, yet a c - b^2 <= 0: {con[bad].tolist()}"


# --------------------------------------------------------------------------- loss
@st.composite
def image_pairs(draw):
    h = draw(st.integers(1, 23))
    w = draw(st.integers(1, 29))
    seed = draw(st.integers(0, 2**16))
    rng = np.random.default_rng(seed)
    kind_x = draw(st.sampled_from(["random", "constant", "binary", "tiny_range"]))
    kind_y = draw(st.sampled_from(["random", "constant", "binary", "same", "hair"]))

    def img(kind):
        if kind == "random":
            return rng.random((h, w, 3))
        if kind == "constant":
            return np.full((h, w, 3), draw(st.floats(0, 1, **finite)))
        if kind == "binary":
            return (rng.random((h, w, 3)) > 0.5).astype(np.float64)
        return 0.5 + 1e-4 * rng.random((h, w, 3))

    x = img(kind_x).astype(np.float32)
    if kind_y == "same":
        y = x.copy()
    elif kind_y == "hair":
        y = np.clip(x + rng.choice([-1, 1], x.shape) * 1e-6, 0, 1).astype(np.float32)
    else:
        y = img(kind_y).astype(np.float32)
    return x, y


@SETTINGS
@given(xy=image_pairs(), lam=st.sampled_from([0.0, 0.2, 1.0]))
def test_loss_properties(xy, lam):
    with torch_single_thread():
        _loss_properties(*xy, lam)


def _loss_properties(x, y, lam):
    vals, g = image_loss(wp.array(x, dtype=wp.vec3), wp.array(y, dtype=wp.vec3), lam=lam)
    g = g.numpy().astype(np.float64)
    L, l1, ssim = vals["loss"], vals["l1"], vals["ssim"]
    assert all(math.isfinite(v) for v in (L, l1, ssim)) and np.isfinite(g).all()
    # SSIM's float32 E[x^2] - mu^2 cancellation (relative to C2) costs ~1e-5 on flat images: the range
    # allows the loss tests' 2e-5 (e.g. a constant 0.375 image against itself +- 1e-6 gives SSIM 1 + 1.2e-6)
    assert L >= -2e-5 * lam and 0.0 <= l1 <= 1.0 and -1.0 - 2e-5 <= ssim <= 1.0 + 2e-5, vals
    assert abs(L - ((1 - lam) * l1 + lam * (1 - ssim))) <= 1e-6
    # float32 noise floor of the SSIM adjoint: its terms are O(lam / (N C2)) and cancel to the O(1) result
    noise = 1e-6 * lam / (x.size * ref_loss.C2)
    if np.array_equal(x, y):
        assert l1 == 0.0 and abs(ssim - 1.0) <= 1e-6 and abs(L) <= 1e-6, vals
        assert np.abs(g).max() <= noise, np.abs(g).max()  # the SSIM maximum: zero up to rounding
    (Lr, l1r, sr), gr = ref_loss.loss_and_grad(torch.from_numpy(x), torch.from_numpy(y), lam)
    # SSIM: the per-pixel float32 error of E[x^2] - mu^2 is ~ulp(x^2) / C2 ~ 1e-4 of S for images near 0.5
    # with a tiny variance (measured 2.0e-5 on the mean in 300 examples; the loss tests allow 2e-5 on theirs)
    for got, exp, bound in ((L, Lr, 1e-4 * lam + 1e-6), (l1, l1r, 1e-6), (ssim, sr, 1e-4)):
        assert abs(got - exp) <= bound, (vals, (Lr, l1r, sr))
    gr = gr.numpy()
    assert np.abs(g - gr).max() <= 4e-4 * np.abs(gr).max() + noise + 1e-12, np.abs(g - gr).max()
