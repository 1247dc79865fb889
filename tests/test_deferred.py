"""Deferred reflection kernels (``warpgs.kernels.deferred``) vs the float64 reference (``reference_envmap``).

Per pixel (``deferred_forward`` / ``deferred_backward``) on a 37x23 image seen by a rotated camera with fx != fy
and an off-centre principal point; random C, N, R, alpha images including near-zero normals (|N| ~ 1e-8), exact
zero normals, alpha == 0 (and < 0) pixels and R == 0 pixels; two layouts of the ``extra`` image (E=4 with
normal_ch=0, refl_ch=3 and E=7 with normal_ch=3, refl_ch=1, the unused channels NaN so that reading them would
show); all activations; L = 4 and 16. Per Gaussian (``forward_shading_forward`` / ``backward``) likewise, with
radii == 0 Gaussians. Output contract (kernel comments): deferred_backward overwrites v_color and the normal /
strength channels of v_extra and accumulates v_tex; forward_shading_backward overwrites v_colors, v_refl and
accumulates v_normals, v_means, v_tex (radii == 0: v_colors = v_refl = 0, the accumulated ones untouched).

Tolerances (float32 kernel vs float64 reference on the same float32 inputs):
  shaded colour, E(r)     |got - ref| <= 2e-5 + 2e-5 |ref|   (E carries the float32 error of r, ~L 1e-7 texel)
  dL/dC                   1e-6 + 1e-5 |ref|
  dL/dR                   2e-5 sum_c |g_c| (1 + |E_c|)
  dL/dN, dL/dmeans        |got - ref| <= 1e-4 |ref| + 1e-4 (|ref vector| + median |ref vector|), per pixel /
                          Gaussian (the near-zero normals have gradients ~1e2..1e5 times the median, so a
                          global max-based floor would hide errors everywhere else); pixels whose reflected ray lies
                          within 2e-4 texel of a texel line or 2e-5 (relative) of a face edge are excluded (the
                          direction gradient jumps there and float32 may take the other side); at most 2% are
  dL/dtex                 1e-4 |ref| + 1e-5 max|ref|   (bilinear weights at a float32 r: ~L 1e-7 error each)
  alpha <= 0 pixels / radii == 0 Gaussians: exact (C returned bit for bit, zero gradients, accumulated outputs
  untouched).
"""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest
import torch
import warp as wp

sys.path.insert(0, os.path.dirname(__file__))

from warpgs._warp import init_warp  # noqa: E402

init_warp()

import reference_envmap as ref  # noqa: E402
from warpgs.kernels import deferred as kdef  # noqa: E402
from warpgs.kernels import envmap as kenv  # noqa: E402

DEVICES = [
    "cpu",
    pytest.param("cuda", marks=[pytest.mark.cuda,
                                pytest.mark.skipif(not wp.is_cuda_available(), reason="no CUDA device for warp")]),
]  # fmt: skip
ACTS = list(kenv.ACTIVATIONS)
LAYOUTS = {"E4_n0_r3": (4, 0, 3), "E7_n3_r1": (7, 3, 1)}
H, W = 23, 37

OUT_ATOL, OUT_RTOL = 2e-5, 2e-5
VC_ATOL, VC_RTOL = 1e-6, 1e-5
VR_TOL = 2e-5  # |err| <= VR_TOL * sum_c |g_c| (1 + |E_c|)   (E carries the float32 error of r)
VN_RTOL, VN_ATOL = 1e-4, 1e-4  # |err| <= VN_RTOL |ref| + VN_ATOL (|ref row| + median |ref row|)
TEX_RTOL, TEX_ATOL_FRAC = 1e-4, 1e-5  # the weights carry r's float32 error (~L 1e-7 per pixel)
MAX_AMBIGUOUS = 0.02


def f32(a):
    return np.ascontiguousarray(np.asarray(a, np.float64), dtype=np.float32)


def t64(a, grad=False):
    return torch.tensor(np.asarray(a).astype(np.float64), requires_grad=grad)


def assert_close(name, got, exp, *, atol, rtol=0.0, mask=None):
    got = np.asarray(got, np.float64)
    exp = np.asarray(exp, np.float64)
    assert got.shape == exp.shape, f"{name}: shape {got.shape} vs {exp.shape}"
    lim = np.broadcast_to(atol, exp.shape) + rtol * np.abs(exp)
    err = np.abs(got - exp)
    bad = ~(err <= lim)
    if mask is not None:
        m = np.asarray(mask, bool)
        while m.ndim < bad.ndim:
            m = m[..., None]
        bad &= m
    if bad.any():
        ratio = np.where(bad, np.nan_to_num(err / np.maximum(lim, 1e-300), nan=np.inf), 0.0)
        idx = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
        raise AssertionError(
            f"{name}: {int(bad.sum())}/{bad.size} elements out of tolerance; worst at {idx}: got={got[idx]:.9g} "
            f"ref={exp[idx]:.9g} |diff|={err[idx]:.3g} (limit {lim[idx]:.3g})")


def vec_atol(exp, frac=VN_ATOL, rows=None):
    """Per-row absolute floor frac * (|row vector| + median |row vector|) (rows = last axis; the median over the
    rows selected by `rows`, all by default)."""
    nrm = np.linalg.norm(exp, axis=-1, keepdims=True)
    med = np.median(nrm if rows is None else nrm[rows])
    return frac * (nrm + med) + 1e-30


def vr_atol(v_out, E):
    return VR_TOL * (np.abs(v_out) * (1.0 + np.abs(E))).sum(-1)


def random_raw(L, seed):
    return np.random.default_rng(seed).uniform(-2.0, 2.0, size=(6, L, L, 3)).astype(np.float32)


def rotation(axis, angle):
    a = np.asarray(axis, np.float64)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def random_normals(rng, n, n_tiny, n_zero):
    """Normals of random length in [0.2, 2], then n_tiny with |N| ~ 1e-8 and n_zero exact zeros (index order)."""
    N = rng.normal(size=(n, 3))
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    N *= rng.uniform(0.2, 2.0, (n, 1))
    N[:n_tiny] *= 1e-8 / np.linalg.norm(N[:n_tiny], axis=1, keepdims=True) * rng.uniform(0.5, 2.0, (n_tiny, 1))
    N[n_tiny : n_tiny + n_zero] = 0.0
    return N


def make_image_inputs(seed, layout):
    E, normal_ch, refl_ch = LAYOUTS[layout]
    rng = np.random.default_rng(seed)
    P = H * W
    perm = rng.permutation(P)  # disjoint pixel categories
    cat = {"tiny_n": perm[:40], "zero_n": perm[40:43], "alpha0": perm[43:143], "alpha_neg": perm[143:146],
           "r0": perm[146:226], "r1": perm[226:246]}  # fmt: skip
    N = random_normals(rng, P, 0, 0)
    N[cat["tiny_n"]] = random_normals(rng, 40, 40, 0)
    N[cat["zero_n"]] = 0.0
    R = rng.uniform(0.0, 1.0, P)
    R[cat["r0"]] = 0.0
    R[cat["r1"]] = 1.0
    alpha = rng.uniform(0.05, 1.0, P)
    alpha[cat["alpha0"]] = 0.0
    alpha[cat["alpha_neg"]] = -1e-3
    color = rng.uniform(0.0, 1.0, (P, 3))
    extra = np.full((P, E), np.nan)
    extra[:, normal_ch : normal_ch + 3] = N
    extra[:, refl_ch] = R
    Rv = rotation(rng.normal(size=3), 0.9)
    viewmat = np.eye(4)
    viewmat[:3, :3] = Rv
    viewmat[:3, 3] = rng.normal(size=3)
    fx, fy, cx, cy = 41.3, 37.9, 0.43 * W, 0.61 * H
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    masks = {k: np.zeros(P, bool) for k in cat}
    for k, idx in cat.items():
        masks[k][idx] = True
    masks = {k: v.reshape(H, W) for k, v in masks.items()}
    return dict(color=f32(color.reshape(H, W, 3)), extra=f32(extra.reshape(H, W, E)), alpha=f32(alpha.reshape(H, W)),
                viewmat=f32(viewmat), K=f32(K), E=E, normal_ch=normal_ch, refl_ch=refl_ch, masks=masks)  # fmt: skip


def run_deferred(inp, raw, act, device, v_out, want_tex=1, v_tex0=None, v_extra0=None, fresnel=0.0):
    L = raw.shape[1]
    dev = device
    color = wp.array(inp["color"], dtype=wp.vec3, device=dev)
    extra = wp.array(inp["extra"], dtype=float, device=dev)
    alpha = wp.array(inp["alpha"], dtype=float, device=dev)
    Rv = inp["viewmat"][:3, :3].astype(np.float64)
    c2w = wp.mat33(*Rv.T.flatten().tolist())
    K = inp["K"]
    intr = wp.vec4(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))
    tex = wp.array(raw, dtype=wp.vec3, device=dev)
    table = wp.array(kenv.build_edge_table(L), dtype=wp.vec3i, device=dev)
    aid = kenv.ACTIVATIONS[act]
    common = [color, extra, alpha, inp["normal_ch"], inp["refl_ch"], c2w, intr, tex, table, L, aid, float(fresnel)]
    out = wp.zeros((H, W), dtype=wp.vec3, device=dev)
    out_e = wp.zeros((H, W), dtype=wp.vec3, device=dev)
    out_w = wp.zeros((H, W), dtype=float, device=dev)
    wp.launch(kdef.deferred_forward, dim=(H, W), inputs=common + [0], outputs=[out, out_e, out_w], device=dev)
    res = dict(out=out.numpy().astype(np.float64), refl_color=out_e.numpy().astype(np.float64),
               weight=out_w.numpy().astype(np.float64))
    if v_out is None:
        return res
    v_color = wp.zeros((H, W), dtype=wp.vec3, device=dev)
    v_extra = wp.array(np.zeros((H, W, inp["E"]), np.float32) if v_extra0 is None else v_extra0, dtype=float,
                       device=dev)  # fmt: skip
    v_tex = wp.array(np.zeros((6, L, L, 3), np.float32) if v_tex0 is None else v_tex0, dtype=wp.vec3, device=dev)
    g = wp.array(v_out, dtype=wp.vec3, device=dev)
    wp.launch(kdef.deferred_backward, dim=(H, W), inputs=common + [g, want_tex, 0], outputs=[v_color, v_extra, v_tex],
              device=dev)  # fmt: skip
    res.update(v_color=v_color.numpy().astype(np.float64), v_extra=v_extra.numpy().astype(np.float64),
               v_tex=v_tex.numpy().astype(np.float64))  # fmt: skip
    return res


def run_deferred_ref(inp, raw, act, v_out, fresnel=0.0):
    nc, rc = inp["normal_ch"], inp["refl_ch"]
    color = t64(inp["color"], True)
    normal = t64(inp["extra"][..., nc : nc + 3], True)
    refl = t64(inp["extra"][..., rc], True)
    alpha = t64(inp["alpha"], True)
    tex = t64(raw, True)
    out, aux = ref.deferred_ref(color, normal, refl, alpha, t64(inp["viewmat"]), t64(inp["K"]), tex, act,
                                return_aux=True, fresnel=fresnel)  # fmt: skip
    (out * t64(v_out)).sum().backward()
    v_alpha = alpha.grad.numpy() if alpha.grad is not None else np.zeros((H, W))
    return dict(out=out.detach().numpy(), refl_color=aux["refl_color"].detach().numpy(),
                weight=aux["weight"].detach().numpy(), v_color=color.grad.numpy(),
                v_normal=normal.grad.numpy(), v_refl=refl.grad.numpy(), v_tex=tex.grad.numpy(), v_alpha=v_alpha,
                ambiguous=aux["ambiguous"].numpy(), E=aux["refl_color"].detach().numpy())  # fmt: skip


# --------------------------------------------------------------------------- deferred pass
@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("act", ACTS)
@pytest.mark.parametrize("L", [4, 16])
@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_deferred_matches_reference(layout, L, act, device):
    inp = make_image_inputs(seed=L + len(act), layout=layout)
    raw = random_raw(L, seed=L)
    v_out = f32(np.random.default_rng(7).normal(size=(H, W, 3)))
    sentinel = f32(np.random.default_rng(8).normal(size=(H, W, inp["E"])))
    k = run_deferred(inp, raw, act, device, v_out, v_extra0=sentinel)
    r = run_deferred_ref(inp, raw, act, v_out)
    m = inp["masks"]
    nc, rc = inp["normal_ch"], inp["refl_ch"]
    cov = inp["alpha"] > 0
    amb = r["ambiguous"]
    assert amb.mean() <= MAX_AMBIGUOUS, f"{amb.mean():.3f} of the pixels are ambiguous"

    assert_close("out", k["out"], r["out"], atol=OUT_ATOL, rtol=OUT_RTOL)
    assert_close("refl_color", k["refl_color"], r["refl_color"], atol=OUT_ATOL, rtol=OUT_RTOL)
    np.testing.assert_array_equal(k["weight"], np.where(cov, inp["extra"][..., rc], 0.0))  # k = 0: R' = R
    assert_close("dL/dC", k["v_color"], r["v_color"], atol=VC_ATOL, rtol=VC_RTOL)
    assert_close("dL/dR", k["v_extra"][..., rc], r["v_refl"], atol=vr_atol(v_out, r["E"]))
    vN = k["v_extra"][..., nc : nc + 3]
    vn_atol = vec_atol(r["v_normal"], rows=cov)
    assert_close("dL/dN", vN, r["v_normal"], atol=vn_atol, rtol=VN_RTOL, mask=~amb)
    assert_close("dL/dtex", k["v_tex"], r["v_tex"], atol=TEX_ATOL_FRAC * np.abs(r["v_tex"]).max(), rtol=TEX_RTOL)

    # channels other than the normal and strength are left alone
    others = [c for c in range(inp["E"]) if c not in (nc, nc + 1, nc + 2, rc)]
    np.testing.assert_array_equal(k["v_extra"][..., others], sentinel[..., others].astype(np.float64))
    # alpha <= 0: C returned bit for bit, E reported 0, dL/dC = g, no gradient to N, R
    unc = ~cov
    assert unc.sum() == 103
    np.testing.assert_array_equal(k["out"][unc], inp["color"][unc].astype(np.float64))
    np.testing.assert_array_equal(k["refl_color"][unc], 0.0)
    np.testing.assert_array_equal(k["v_color"][unc], v_out[unc].astype(np.float64))
    np.testing.assert_array_equal(k["v_extra"][unc][:, [nc, nc + 1, nc + 2, rc]], 0.0)
    # R == 0 (covered): out = C, but dL/dR = (E - C) . g, nonzero
    r0 = m["r0"]
    expect = ((r["E"] - inp["color"]) * v_out).sum(-1)
    assert_close("dL/dR at R=0", k["v_extra"][..., rc][r0], expect[r0], atol=vr_atol(v_out, r["E"])[r0])
    assert np.all(np.abs(expect[r0]) > 1e-6)
    assert_close("out at R=0", k["out"][r0], inp["color"][r0], atol=1e-7)
    # near-zero normals: large but accurate normal gradients; exact zeros: zero gradient
    tiny = m["tiny_n"] & ~amb
    assert np.median(np.linalg.norm(r["v_normal"][tiny], axis=-1)) > 1e3
    assert_close("dL/dN, |N|~1e-8", vN[tiny], r["v_normal"][tiny], atol=vn_atol[tiny], rtol=VN_RTOL)
    np.testing.assert_array_equal(vN[m["zero_n"]], 0.0)


@pytest.mark.parametrize("device", DEVICES)
def test_deferred_uncovered_pixels_send_nothing_to_the_env_map(device):
    """Loss only on alpha <= 0 pixels: dL/dtex, dL/dN, dL/dR are exactly zero everywhere; dL/dC = g."""
    inp = make_image_inputs(seed=3, layout="E4_n0_r3")
    raw = random_raw(8, seed=3)
    g = f32(np.random.default_rng(1).normal(size=(H, W, 3)))
    g[inp["alpha"] > 0] = 0.0
    k = run_deferred(inp, raw, "sigmoid", device, g)
    assert np.all(k["v_tex"] == 0.0)
    assert np.all(k["v_extra"] == 0.0)
    np.testing.assert_array_equal(k["v_color"], g.astype(np.float64))


@pytest.mark.parametrize("device", DEVICES)
def test_deferred_tex_grad_flag_and_accumulation(device):
    inp = make_image_inputs(seed=5, layout="E7_n3_r1")
    raw = random_raw(4, seed=5)
    g = f32(np.random.default_rng(2).normal(size=(H, W, 3)))
    base = f32(np.random.default_rng(3).normal(size=(6, 4, 4, 3)))
    on = run_deferred(inp, raw, "exp", device, g, want_tex=1)
    acc = run_deferred(inp, raw, "exp", device, g, want_tex=1, v_tex0=base)
    off = run_deferred(inp, raw, "exp", device, g, want_tex=0, v_tex0=base)
    np.testing.assert_array_equal(off["v_tex"], base.astype(np.float64))  # untouched
    assert_close("v_tex accumulates", acc["v_tex"], base + on["v_tex"], atol=1e-5 * np.abs(on["v_tex"]).max())
    for key in ("v_color", "v_extra"):
        np.testing.assert_array_equal(off[key], on[key])


@pytest.mark.parametrize("device", DEVICES)
def test_deferred_pixel_rays(device):
    """With N = 0 (r = d) and R = 1 the output is E along the view rays d = normalize(Rv^T ((j+.5-cx)/fx,
    (i+.5-cy)/fy, 1)), computed here in numpy and looked up with the (separately tested) lookup kernel."""
    inp = make_image_inputs(seed=9, layout="E4_n0_r3")
    inp["extra"][..., :3] = 0.0
    inp["extra"][..., 3] = 1.0
    inp["alpha"][:] = 1.0
    raw = random_raw(16, seed=9)
    out = run_deferred(inp, raw, "identity", device, None)["out"]
    K = inp["K"].astype(np.float64)
    Rv = inp["viewmat"][:3, :3].astype(np.float64)
    jj, ii = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    cam = np.stack([(jj - K[0, 2]) / K[0, 0], (ii - K[1, 2]) / K[1, 1], np.ones_like(jj)], -1)
    d = cam @ Rv  # Rv^T cam
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    L = 16
    dirs = wp.array(f32(d.reshape(-1, 3)), dtype=wp.vec3, device=device)
    e = wp.zeros(H * W, dtype=wp.vec3, device=device)
    wp.launch(kenv.lookup_forward, dim=H * W,
              inputs=[wp.array(raw, dtype=wp.vec3, device=device),
                      wp.array(kenv.build_edge_table(L), dtype=wp.vec3i, device=device), dirs, L, 3],
              outputs=[e], device=device)  # fmt: skip
    assert_close("E(view ray)", out, e.numpy().reshape(H, W, 3), atol=2e-5)


# --------------------------------------------------------------------------- forward shading (per Gaussian)
def make_gaussian_inputs(seed, M=300):
    rng = np.random.default_rng(seed)
    campos = rng.normal(size=3)
    u = rng.normal(size=(M, 3))
    means = campos + u / np.linalg.norm(u, axis=1, keepdims=True) * rng.uniform(1.0, 5.0, (M, 1))
    normals = random_normals(rng, M, 15, 2)
    refl = rng.uniform(0.0, 1.0, M)
    refl[20:40] = 0.0
    radii = rng.integers(1, 20, size=(M, 2)).astype(np.int32)
    hidden = rng.permutation(M)[:45]
    radii[hidden] = 0
    return dict(campos=f32(campos), means=f32(means), colors=f32(rng.uniform(0, 1, (M, 3))), normals=f32(normals),
                refl=f32(refl), radii=radii, M=M)  # fmt: skip


def run_forward_shading(inp, raw, act, device, v_out, v_means0, v_normals0=None, v_tex0=None, want_tex=1):
    L = raw.shape[1]
    dev = device
    M = inp["M"]
    arr = lambda a, dt: wp.array(a, dtype=dt, device=dev)  # noqa: E731
    common = [arr(inp["means"], wp.vec3), arr(inp["colors"], wp.vec3), arr(inp["normals"], wp.vec3),
              arr(inp["refl"], float), arr(inp["radii"], wp.vec2i), wp.vec3(*inp["campos"].tolist()),
              arr(raw, wp.vec3), arr(kenv.build_edge_table(L), wp.vec3i), L, kenv.ACTIVATIONS[act]]  # fmt: skip
    out = wp.zeros(M, dtype=wp.vec3, device=dev)
    wp.launch(kdef.forward_shading_forward, dim=M, inputs=common, outputs=[out], device=dev)
    s = np.random.default_rng(0)
    v_colors = arr(f32(s.normal(size=(M, 3))), wp.vec3)  # garbage: the kernel must overwrite it
    v_refl = arr(f32(s.normal(size=M)), float)
    v_normals = arr(np.zeros((M, 3), np.float32) if v_normals0 is None else v_normals0, wp.vec3)  # accumulated
    v_means = arr(v_means0, wp.vec3)
    v_tex = arr(np.zeros((6, L, L, 3), np.float32) if v_tex0 is None else v_tex0, wp.vec3)
    wp.launch(kdef.forward_shading_backward, dim=M, inputs=common + [arr(v_out, wp.vec3), want_tex],
              outputs=[v_colors, v_normals, v_refl, v_means, v_tex], device=dev)  # fmt: skip
    n = lambda a: a.numpy().astype(np.float64)  # noqa: E731
    return dict(out=n(out), v_colors=n(v_colors), v_normals=n(v_normals), v_refl=n(v_refl), v_means=n(v_means),
                v_tex=n(v_tex))  # fmt: skip


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("act", ACTS)
@pytest.mark.parametrize("L", [4, 16])
def test_forward_shading_matches_reference(L, act, device):
    inp = make_gaussian_inputs(seed=L + len(act))
    M = inp["M"]
    raw = random_raw(L, seed=L + 1)
    rng = np.random.default_rng(11)
    v_out = f32(rng.normal(size=(M, 3)))
    v_means0 = f32(rng.normal(size=(M, 3)))
    v_normals0 = f32(rng.normal(size=(M, 3)))
    k = run_forward_shading(inp, raw, act, device, v_out, v_means0, v_normals0)
    vis = inp["radii"][:, 0] != 0
    lv = {key: t64(inp[key], True) for key in ("means", "colors", "normals", "refl")}
    tex = t64(raw, True)
    out, aux = ref.forward_shading_ref(lv["means"], lv["colors"], lv["normals"], lv["refl"], t64(inp["campos"]), tex,
                                       act, visible=torch.tensor(vis), return_aux=True)  # fmt: skip
    (out * t64(v_out)).sum().backward()
    g = {key: v.grad.numpy() for key, v in lv.items()}
    amb = aux["ambiguous"].numpy()
    assert amb.mean() <= MAX_AMBIGUOUS

    assert_close("out", k["out"], out.detach().numpy(), atol=OUT_ATOL, rtol=OUT_RTOL)
    assert_close("dL/dcolors", k["v_colors"], g["colors"], atol=VC_ATOL, rtol=VC_RTOL)
    assert_close("dL/drefl", k["v_refl"], g["refl"], atol=vr_atol(v_out, aux["refl_color"].detach().numpy()))
    assert_close("dL/dnormals (accumulated)", k["v_normals"] - v_normals0, g["normals"],
                 atol=vec_atol(g["normals"], rows=vis), rtol=VN_RTOL, mask=~amb)  # fmt: skip
    assert_close("dL/dmeans (accumulated)", k["v_means"] - v_means0, g["means"],
                 atol=vec_atol(g["means"], rows=vis), rtol=VN_RTOL, mask=~amb)  # fmt: skip
    assert_close("dL/dtex", k["v_tex"], tex.grad.numpy(), atol=TEX_ATOL_FRAC * np.abs(tex.grad.numpy()).max(),
                 rtol=TEX_RTOL)  # fmt: skip
    # radii == 0: zero output, zero (overwritten) v_colors / v_refl, v_normals and v_means untouched
    hid = ~vis
    np.testing.assert_array_equal(k["out"][hid], 0.0)
    for key in ("v_colors", "v_refl"):
        np.testing.assert_array_equal(k[key][hid], 0.0)
    np.testing.assert_array_equal(k["v_means"][hid], v_means0[hid].astype(np.float64))
    np.testing.assert_array_equal(k["v_normals"][hid], v_normals0[hid].astype(np.float64))
    # exact zero normals: zero gradient (n = 0 -> dL/dn = 0)
    np.testing.assert_array_equal(k["v_normals"][15:17], v_normals0[15:17].astype(np.float64))
    # refl == 0 Gaussians still get dL/dR = (E - c) . g
    r0 = vis & (inp["refl"] == 0)
    assert r0.sum() > 10 and np.all(np.abs(k["v_refl"][r0]) > 1e-6)


@pytest.mark.parametrize("device", DEVICES)
def test_forward_shading_tex_grad_flag(device):
    inp = make_gaussian_inputs(seed=1)
    raw = random_raw(4, seed=1)
    rng = np.random.default_rng(2)
    v_out = f32(rng.normal(size=(inp["M"], 3)))
    zeros = np.zeros((inp["M"], 3), np.float32)
    base = f32(rng.normal(size=(6, 4, 4, 3)))
    on = run_forward_shading(inp, raw, "softplus", device, v_out, zeros)
    off = run_forward_shading(inp, raw, "softplus", device, v_out, zeros, zeros, v_tex0=base, want_tex=0)
    acc = run_forward_shading(inp, raw, "softplus", device, v_out, zeros, zeros, v_tex0=base, want_tex=1)
    np.testing.assert_array_equal(off["v_tex"], base.astype(np.float64))
    assert_close("v_tex accumulates", acc["v_tex"], base + on["v_tex"], atol=1e-5 * np.abs(on["v_tex"]).max())
    for key in ("out", "v_colors", "v_normals", "v_refl", "v_means"):
        np.testing.assert_array_equal(off[key], on[key])


def test_reference_gradcheck():
    """Autograd of deferred_ref vs finite differences on a small crop (colour, normal incl. |N| ~ 1e-8,
    strength, texels)."""
    inp = make_image_inputs(seed=4, layout="E4_n0_r3")
    rng = np.random.default_rng(0)
    h, w = 3, 4
    color = t64(inp["color"][:h, :w], True)
    N = random_normals(rng, h * w, 2, 0).reshape(h, w, 3)
    normal = t64(N, True)
    refl = t64(rng.uniform(0, 1, (h, w)), True)
    alpha = t64(np.array([[1.0, 0.0, 1.0, 1.0]] * h))
    tex = t64(random_raw(4, seed=4), True)
    vm, K = t64(inp["viewmat"]), t64(inp["K"])
    _, aux = ref.deferred_ref(color, normal, refl, alpha, vm, K, tex, "sigmoid", return_aux=True)
    assert not aux["ambiguous"].any()
    fn = lambda c, n, r, t: ref.deferred_ref(c, n, r, alpha, vm, K, t, "sigmoid")  # noqa: E731
    # |N| ~ 1e-8 pixels: d out / dN ~ 1e6, so finite differences need a step far below |N|
    assert torch.autograd.gradcheck(fn, (color, normal, refl, tex), eps=1e-10, atol=1e-4, rtol=1e-4)


def test_deferred_pass_has_no_alpha_gradient():
    """Alpha only decides which pixels pass through (alpha <= 0): the float64 reference's dL/dalpha is zero
    everywhere, so the adjoint kernel has no alpha output and ``warpgs.torch.deferred_shading`` gives alpha no
    gradient."""
    import warpgs.torch as wgt

    inp = make_image_inputs(seed=13, layout="E4_n0_r3")
    raw = random_raw(4, seed=13)
    g = f32(np.random.default_rng(14).normal(size=(H, W, 3)))
    np.testing.assert_array_equal(run_deferred_ref(inp, raw, "sigmoid", g)["v_alpha"], 0.0)
    nc, rc = inp["normal_ch"], inp["refl_ch"]
    leaves = dict(color=inp["color"], normal=inp["extra"][..., nc : nc + 3], strength=inp["extra"][..., rc],
                  alpha=inp["alpha"], tex=raw)  # fmt: skip
    leaves = {k: torch.tensor(np.ascontiguousarray(v), requires_grad=True) for k, v in leaves.items()}
    out = wgt.deferred_shading(leaves["color"], leaves["normal"], leaves["strength"], leaves["alpha"], leaves["tex"],
                               torch.tensor(inp["viewmat"]), torch.tensor(inp["K"]))  # fmt: skip
    (out["image"] * torch.tensor(g)).sum().backward()
    assert leaves["alpha"].grad is None
    assert leaves["strength"].grad.abs().max() > 0


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("kappa", [0.02, 0.6])
def test_deferred_fresnel_matches_reference(kappa, device):
    """The Fresnel strength R' (k > 0) and its adjoint, on the same hard pixels (R = 0 exactly, where the gate's
    right-hand slope 1/k is what lets R grow; zero and tiny normals; grazing rays)."""
    inp = make_image_inputs(seed=5, layout=list(LAYOUTS)[0])
    raw = random_raw(8, seed=5)
    v_out = f32(np.random.default_rng(7).normal(size=(H, W, 3)))
    k = run_deferred(inp, raw, "sigmoid", device, v_out, fresnel=kappa)
    r = run_deferred_ref(inp, raw, "sigmoid", v_out, fresnel=kappa)
    nc, rc = inp["normal_ch"], inp["refl_ch"]
    cov = inp["alpha"] > 0
    amb = r["ambiguous"]
    assert_close("out", k["out"], r["out"], atol=OUT_ATOL, rtol=OUT_RTOL)
    assert_close("weight R'", k["weight"], r["weight"], atol=1e-6)
    assert_close("dL/dC", k["v_color"], r["v_color"], atol=VC_ATOL, rtol=VC_RTOL)
    assert_close("dL/dR", k["v_extra"][..., rc], r["v_refl"], atol=vr_atol(v_out, r["E"]) * (1 + 1 / kappa))
    vN = k["v_extra"][..., nc : nc + 3]
    assert_close("dL/dN", vN, r["v_normal"], atol=vec_atol(r["v_normal"], rows=cov), rtol=VN_RTOL, mask=~amb)
    base = run_deferred(inp, raw, "sigmoid", device, None)
    assert np.abs(k["out"] - base["out"]).max() > 1e-3  # the grazing term changes the image
