"""Cube environment map kernels (``warpgs.kernels.envmap``) vs the float64 reference (``reference_envmap``).

* ``lookup_forward`` / ``lookup_backward`` (values, dL/dtex, dL/ddir) on random directions, exact face edges and
  corners, hairs off edges, axes, and footprints that cross each of the 24 face sides and touch each of the 8
  cube corners from each of its 3 faces; L = 1, 2, 4, 16; all activations.
* closed forms independent of any projection code: the value at a face centre / edge midpoint / cube corner is
  the mean of the 1-or-4 / 2-or-4 / 3 texels nearest to that direction.
* seams: lookups a float32 ulp on either side of every edge and corner agree (and would not with a clamped
  table: negative control); the direction gradient's component along an edge is continuous, and the whole
  gradient at edge midpoints.
* the edge table: equal to the geometric re-projection of the reference, reciprocal, on the right faces.
* ``EnvMap`` lat-long export/import: constant maps, the pixel convention (up = z and y), smooth round trips.

Tolerances (float32 kernel vs float64 reference, same float32 inputs):
  values               |got - ref| <= 1e-5 + 1e-5 |ref|
  dL/dtex              |got - ref| <= 1e-4 |ref| + 1e-6 max|ref|
  dL/ddir              |got - ref| <= 1e-4 |ref| + 1e-5 max|ref|   (random sets: directions within 1e-4 texel of a
                       texel line are excluded: the float32 floor may take the other cell, where the gradient jumps)
  seams                values 1e-5 (x max(1, |v|)), direction gradients 1e-4 max|g|
"""

from __future__ import annotations

import itertools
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
from warpgs.envmap import FRAMES, EnvMap  # noqa: E402
from warpgs.kernels import envmap as kenv  # noqa: E402

f64 = torch.float64

DEVICES = [
    "cpu",
    pytest.param("cuda", marks=[pytest.mark.cuda,
                                pytest.mark.skipif(not wp.is_cuda_available(), reason="no CUDA device for warp")]),
]  # fmt: skip
ACTS = list(kenv.ACTIVATIONS)
RESOLUTIONS = [1, 2, 4, 16]

VAL_ATOL, VAL_RTOL = 1e-5, 1e-5
TEX_RTOL, TEX_ATOL_FRAC = 1e-4, 1e-6
DIR_RTOL, DIR_ATOL_FRAC = 1e-4, 1e-5
SEAM_VAL_TOL = 1e-5
SEAM_GRAD_TOL_FRAC = 1e-4


# --------------------------------------------------------------------------- helpers
def random_raw(L, seed, lo=-2.0, hi=2.0):
    return np.random.default_rng(seed).uniform(lo, hi, size=(6, L, L, 3)).astype(np.float32)


def run_lookup(raw, dirs, act, device, v_out=None, table=None):
    """Kernel lookup (and adjoint when v_out is given). Returns numpy float64 (values[, v_tex, v_dirs])."""
    L = raw.shape[1]
    M = dirs.shape[0]
    tex = wp.array(raw, dtype=wp.vec3, device=device)
    tab = wp.array(kenv.build_edge_table(L) if table is None else table, dtype=wp.vec3i, device=device)
    d = wp.array(np.ascontiguousarray(dirs, np.float32), dtype=wp.vec3, device=device)
    out = wp.zeros(M, dtype=wp.vec3, device=device)
    aid = kenv.ACTIVATIONS[act]
    wp.launch(kenv.lookup_forward, dim=M, inputs=[tex, tab, d, L, aid], outputs=[out], device=device)
    if v_out is None:
        return out.numpy().astype(np.float64)
    v_tex = wp.zeros((6, L, L), dtype=wp.vec3, device=device)
    v_dirs = wp.zeros(M, dtype=wp.vec3, device=device)
    vo = wp.array(np.ascontiguousarray(v_out, np.float32), dtype=wp.vec3, device=device)
    wp.launch(kenv.lookup_backward, dim=M, inputs=[tex, tab, d, L, aid, vo], outputs=[v_tex, v_dirs], device=device)
    return out.numpy().astype(np.float64), v_tex.numpy().astype(np.float64), v_dirs.numpy().astype(np.float64)


def run_ref(raw, dirs, act, v_out=None):
    """Reference on exactly the float32 inputs the kernel sees. Returns (values, v_tex, v_dirs, footprint)."""
    tex = torch.tensor(raw.astype(np.float64), requires_grad=True)
    d = torch.tensor(np.asarray(dirs, np.float32).astype(np.float64), requires_grad=True)
    val, fp = ref.cube_lookup_ref(tex, d, act, return_footprint=True)
    if v_out is None:
        return val.detach().numpy(), None, None, fp
    (val * torch.tensor(np.asarray(v_out, np.float32).astype(np.float64))).sum().backward()
    return val.detach().numpy(), tex.grad.numpy(), d.grad.numpy(), fp


def assert_close(name, got, exp, *, atol, rtol=0.0, mask=None, labels=None):
    got = np.asarray(got, np.float64)
    exp = np.asarray(exp, np.float64)
    assert got.shape == exp.shape, f"{name}: shape {got.shape} vs {exp.shape}"
    lim = atol + rtol * np.abs(exp)
    err = np.abs(got - exp)
    bad = ~(err <= lim)  # NaN counts as bad
    if mask is not None:
        m = np.asarray(mask, bool)
        while m.ndim < bad.ndim:
            m = m[..., None]
        bad &= m
    if bad.any():
        ratio = np.where(bad, np.nan_to_num(err / lim, nan=np.inf), 0.0)
        idx = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
        where = f" [{labels[idx[0]]}]" if labels is not None else ""
        raise AssertionError(
            f"{name}: {int(bad.sum())}/{bad.size} elements outside atol={atol:.3g} rtol={rtol:.3g}; worst at "
            f"{idx}{where}: got={got[idx]:.9g} ref={exp[idx]:.9g} |diff|={err[idx]:.3g}")
    return float(err.max()) if err.size else 0.0


def check_lookup(raw, dirs, act, device, seed=0, dir_mask=None, labels=None):
    """Compare values, dL/dtex, dL/ddir of the kernel and the reference; returns the reference footprint."""
    v_out = np.random.default_rng(seed + 99).normal(size=dirs.shape).astype(np.float32)
    val, vtex, vdir = run_lookup(raw, dirs, act, device, v_out)
    rval, rtex, rdir, fp = run_ref(raw, dirs, act, v_out)
    assert_close("value", val, rval, atol=VAL_ATOL, rtol=VAL_RTOL, labels=labels)
    assert_close("dL/dtex", vtex, rtex, atol=TEX_ATOL_FRAC * max(np.abs(rtex).max(), 1e-30), rtol=TEX_RTOL)
    m = ~fp["near_line"].numpy()
    if dir_mask is not None:
        m &= dir_mask
    assert_close("dL/ddir", vdir, rdir, atol=DIR_ATOL_FRAC * max(np.abs(rdir).max(), 1e-30), rtol=DIR_RTOL,
                 mask=m, labels=labels)  # fmt: skip
    return fp


def f32(a):
    return np.ascontiguousarray(np.asarray(a, np.float64), dtype=np.float32)


EDGES = [(i, si, j, sj) for i, j in ((0, 1), (0, 2), (1, 2)) for si in (1, -1) for sj in (1, -1)]  # 12 edges
CORNERS = list(itertools.product((1.0, -1.0), repeat=3))  # 8 corners
AXIS_NAMES = "xyz"


def edge_point(edge, t):
    i, si, j, sj = edge
    k = 3 - i - j
    p = np.zeros(3)
    p[i], p[j], p[k] = si, sj, t
    return p


def bump(p, axis):
    """p with |p[axis]| increased by one float32 ulp (so the direction sits a hair inside that axis' face)."""
    q = f32(p)
    q[axis] = np.nextafter(q[axis], np.float32(2.0 * q[axis]))
    return q


# --------------------------------------------------------------------------- direction sets
def set_random(L, rng):
    d = rng.normal(size=(400, 3)) * rng.uniform(0.25, 4.0, size=(400, 1))
    return f32(d), ["random"] * 400


def set_axes(L, rng):
    d = np.concatenate([np.eye(3), -np.eye(3), 0.37 * np.eye(3), -5.5 * np.eye(3)])
    return f32(d), [f"axis {v}" for v in d]


def set_edges(L, rng):
    d, lab = [], []
    for e in EDGES:
        for t in (0.0, 0.3, -0.7, 0.999, -0.999):
            for s in (1.0, 2.5):
                d.append(s * edge_point(e, t))
                lab.append(f"on edge {d[-1]}")
    d.append([1.0, 1.0, 0.3])
    lab.append("on edge (1,1,0.3)")
    return f32(d), lab


def set_corners(L, rng):
    d = [np.array(c) * s for c in CORNERS for s in (1.0, 0.3)]
    return f32(d), [f"corner {v}" for v in d]


def set_near_edges(L, rng):
    d, lab = [], []
    for (i, si, j, sj) in EDGES:
        k = 3 - i - j
        for (a, b) in ((i, j), (j, i)):
            for t in (0.2, -0.55, 1.0 - 3e-6):
                p = np.zeros(3)
                p[a], p[b], p[k] = (si if a == i else sj), (sj if b == j else si) * (1.0 - 1e-6), t
                d.append(p)
                lab.append(f"near edge {p}")
    d.append([1.0, 1.0 - 1e-6, 0.2])
    lab.append("near edge (1, 1-1e-6, 0.2)")
    return f32(d), lab


def _band(L, rng, n):
    return 1.0 - rng.uniform(0.05, 0.95, n) / L  # |a| in the outer half texel


def set_edge_footprints(L, rng, per=6):
    """For every face and side, directions whose footprint crosses that side (away from the corners)."""
    d, lab, meta = [], [], []
    for f in range(6):
        for side in range(4):
            band = _band(L, rng, per) * (-1.0 if side in (0, 2) else 1.0)
            inner = rng.uniform(-1 + 1.0 / L, 1 - 1.0 / L, per) if L >= 2 else rng.uniform(-0.9, 0.9, per)
            a, b = (band, inner) if side < 2 else (inner, band)
            p = ref.face_direction(torch.full((per,), f), torch.tensor(a), torch.tensor(b)).numpy()
            p *= rng.uniform(0.3, 3.0, (per, 1))
            d.append(p)
            lab += [f"face {f} side {side}"] * per
            meta += [(f, side)] * per
    return f32(np.concatenate(d)), lab, meta


def set_corner_footprints(L, rng, per=3):
    """For every face and each of its 4 corners (= 8 cube corners x 3 faces), footprints with a missing tap."""
    d, lab, meta = [], [], []
    for f in range(6):
        for sa, sb in itertools.product((-1.0, 1.0), repeat=2):
            a = sa * _band(L, rng, per)
            b = sb * _band(L, rng, per)
            p = ref.face_direction(torch.full((per,), f), torch.tensor(a), torch.tensor(b)).numpy()
            d.append(p * rng.uniform(0.3, 3.0, (per, 1)))
            lab += [f"face {f} corner ({sa:+.0f},{sb:+.0f})"] * per
            meta += [(f, sa, sb)] * per
    return f32(np.concatenate(d)), lab, meta


DIRSETS = {
    "random": set_random,
    "axes": set_axes,
    "edges": set_edges,
    "corners": set_corners,
    "near_edges": set_near_edges,
    "edge_footprints": lambda L, rng: set_edge_footprints(L, rng)[:2],
    "corner_footprints": lambda L, rng: set_corner_footprints(L, rng)[:2],
}


# --------------------------------------------------------------------------- lookup vs reference
@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("act", ACTS)
@pytest.mark.parametrize("L", RESOLUTIONS)
@pytest.mark.parametrize("dirset", list(DIRSETS))
def test_lookup_matches_reference(dirset, L, act, device):
    rng = np.random.default_rng(1000 * L + len(dirset))
    dirs, labels = DIRSETS[dirset](L, rng)
    raw = random_raw(L, seed=L + 7)
    fp = check_lookup(raw, dirs, act, device, seed=L, labels=labels)
    if dirset == "random":
        assert int(fp["near_line"].sum()) <= 2  # the masked set stays negligible


def test_lookup_envmap_random_init():
    """The production initialisation (raw uniform in [-5, 5], sigmoid) at the default-ish resolution."""
    env = EnvMap.random(16, seed=3, device="cpu")
    rng = np.random.default_rng(5)
    dirs = f32(rng.normal(size=(1000, 3)))
    check_lookup(env.raw.numpy(), dirs, env.activation, "cpu", seed=5)


@pytest.mark.parametrize("act", ["exp", "softplus", "identity"])
def test_random_init_is_the_same_radiance_for_every_activation(act):
    """An HDR map starts from the LDR map's radiance (in (0, 1)), not from the same raw values."""
    ref = EnvMap.random(8, seed=3, device="cpu")
    env = EnvMap.random(8, seed=3, device="cpu", activation=act)
    want = 1.0 / (1.0 + np.exp(-ref.raw.numpy().astype(np.float64)))
    got = {"exp": np.exp, "softplus": lambda x: np.log1p(np.exp(x)), "identity": lambda x: x}[act](
        env.raw.numpy().astype(np.float64))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    assert 0.0 < got.min() and got.max() < 1.0


@pytest.mark.parametrize("L", RESOLUTIONS)
def test_footprint_sets_cover_every_side_and_corner(L):
    """The generated footprint sets do what they claim (according to the reference)."""
    rng = np.random.default_rng(L)
    dirs, _, meta = set_edge_footprints(L, rng)
    fp = ref.cube_footprint(torch.tensor(dirs.astype(np.float64)), L)
    face, i0, j0 = fp["face"].numpy(), fp["i0"].numpy(), fp["j0"].numpy()
    hit = set()
    for n, (f, side) in enumerate(meta):
        assert face[n] == f
        crosses = [j0[n] == -1, j0[n] + 1 == L, i0[n] == -1, i0[n] + 1 == L][side]
        assert crosses, (f, side, dirs[n])
        assert fp["out"][n].any()
        hit.add((f, side))
    assert len(hit) == 24
    dirs, _, meta = set_corner_footprints(L, rng)
    fp = ref.cube_footprint(torch.tensor(dirs.astype(np.float64)), L)
    corners = set()
    for n, (f, sa, sb) in enumerate(meta):
        assert fp["face"][n] == f and bool(fp["missing"][n].any()), (f, sa, sb)
        corners.add(tuple(np.sign(dirs[n]).astype(int)))
    assert len(corners) == 8


# --------------------------------------------------------------------------- closed forms (no projection code)
def _nearest_texel_mean(raw, direction, count):
    dirs = ref.texel_directions(raw.shape[1]).numpy().reshape(-1, 3)
    cos = dirs @ direction / np.linalg.norm(dirs, axis=1) / np.linalg.norm(direction)
    order = np.argsort(-cos)
    assert cos[order[count - 1]] - cos[order[count]] > 1e-9, "nearest texels not well separated"
    return raw.reshape(-1, 3)[order[:count]].astype(np.float64).mean(0)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("L", RESOLUTIONS)
def test_closed_form_face_centre_edge_midpoint_corner(L, device):
    """Bilinear at a face centre = mean of the 1 (odd L) or 4 (even L) nearest texels; at an edge midpoint = mean of
    the 2 / 4 nearest; at a cube corner = mean of the 3 corner texels (the documented missing-tap rule)."""
    raw = random_raw(L, seed=11 + L)
    pts, expect = [], []
    for ax in range(3):
        for s in (1.0, -1.0):
            p = np.zeros(3)
            p[ax] = s
            pts.append(p)
            expect.append(_nearest_texel_mean(raw, p, 1 if L % 2 else 4))
    for e in EDGES:
        p = edge_point(e, 0.0)
        pts.append(p)
        expect.append(_nearest_texel_mean(raw, p, 2 if L % 2 else 4))
    for c in CORNERS:
        pts.append(np.array(c))
        expect.append(_nearest_texel_mean(raw, np.array(c), 3))
    got = run_lookup(raw, f32(pts), "identity", device)
    assert_close("closed form", got, np.array(expect), atol=1e-6, labels=[str(p) for p in pts])
    rval = run_ref(raw, f32(pts), "identity")[0]
    assert_close("closed form (reference)", rval, np.array(expect), atol=1e-12, labels=[str(p) for p in pts])


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("L", [1, 4])
def test_zero_direction(L, device):
    """Documented: a zero direction gives face 0's centre value; the adjoint gives no direction gradient."""
    raw = random_raw(L, seed=2)
    val, _, vdir = run_lookup(raw, f32(np.zeros((1, 3))), "identity", device, v_out=f32(np.ones((1, 3))))
    assert_close("zero dir", val[0], _nearest_texel_mean(raw, np.array([1.0, 0, 0]), 1 if L % 2 else 4), atol=1e-6)
    assert np.all(vdir == 0.0)


@pytest.mark.parametrize("device", DEVICES)
def test_scale_invariance(device):
    rng = np.random.default_rng(4)
    raw = random_raw(4, seed=4)
    d = f32(rng.normal(size=(300, 3)))
    v_out = f32(rng.normal(size=(300, 3)))
    v1, _, g1 = run_lookup(raw, d, "sigmoid", device, v_out)
    v2, _, g2 = run_lookup(raw, f32(4.0 * d.astype(np.float64)), "sigmoid", device, v_out)  # exact in float32
    assert_close("value(4d)", v2, v1, atol=1e-6)
    assert_close("grad(4d) * 4", 4.0 * g2, g1, atol=1e-5 * np.abs(g1).max(), rtol=1e-5)
    # the direction gradient is orthogonal to the direction (scale invariance)
    radial = np.abs((g1 * d).sum(1)) / np.linalg.norm(d, axis=1)
    assert radial.max() <= 1e-5 * np.abs(g1).max()


# --------------------------------------------------------------------------- seams
def seam_pairs(L, rng):
    """Pairs of directions one float32 ulp on either side of an edge (faces i and j), with the edge tangent."""
    A, B, T = [], [], []
    ts = [0.0, 1 - 1e-3, -(1 - 1e-3), 1 - 0.3 / L, -(1 - 0.3 / L), *rng.uniform(-0.97, 0.97, 6)]
    for e in EDGES:
        i, _, j, _ = e
        for t in ts:
            p = edge_point(e, t)
            A.append(bump(p, i))
            B.append(bump(p, j))
            tan = np.zeros(3)
            tan[3 - i - j] = 1.0
            T.append(tan)
    return np.array(A), np.array(B), np.array(T), ts


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("act", ACTS)
@pytest.mark.parametrize("L", RESOLUTIONS)
def test_seam_continuity_values(L, act, device):
    rng = np.random.default_rng(L)
    raw = random_raw(L, seed=20 + L)
    A, B, _, _ = seam_pairs(L, rng)
    fa = ref.select_face(torch.tensor(A.astype(np.float64))).numpy()
    fb = ref.select_face(torch.tensor(B.astype(np.float64))).numpy()
    assert np.all(fa != fb)  # really on two different faces
    va, vb = run_lookup(raw, A, act, device), run_lookup(raw, B, act, device)
    tol = SEAM_VAL_TOL * np.maximum(1.0, np.abs(va))
    bad = ~(np.abs(va - vb) <= tol)
    assert not bad.any(), f"edge seam gap {np.abs(va - vb).max():.3g} at {A[np.argwhere(bad)[0][0]]}"
    # corners: the exact corner and a hair inside each of its three faces
    C = []
    for c in CORNERS:
        C += [f32(c)] + [bump(np.array(c), ax) for ax in range(3)]
    vc = run_lookup(raw, np.array(C), act, device).reshape(8, 4, 3)
    gap = np.abs(vc - vc[:, :1]).max(axis=(1, 2))
    assert np.all(gap <= SEAM_VAL_TOL * np.maximum(1.0, np.abs(vc).max(axis=(1, 2)))), gap


@pytest.mark.parametrize("L", [2, 4, 16])
def test_seam_check_detects_a_clamped_table(L):
    """Negative control: with an edge table that clamps to the face's own border texels, the same seam check fails."""
    raw = random_raw(L, seed=20 + L)
    table = kenv.build_edge_table(L).copy()
    t = np.arange(L)
    for f in range(6):
        table[f, 0] = np.stack([np.full(L, f), t, np.zeros(L, int)], -1)
        table[f, 1] = np.stack([np.full(L, f), t, np.full(L, L - 1)], -1)
        table[f, 2] = np.stack([np.full(L, f), np.zeros(L, int), t], -1)
        table[f, 3] = np.stack([np.full(L, f), np.full(L, L - 1), t], -1)
    A, B, _, _ = seam_pairs(L, np.random.default_rng(L))
    va = run_lookup(raw, A, "identity", "cpu", table=table)
    gap = np.abs(va - run_lookup(raw, B, "identity", "cpu", table=table))
    assert gap.max() > 0.05
    gap_ok = np.abs(run_lookup(raw, A, "identity", "cpu") - run_lookup(raw, B, "identity", "cpu"))
    assert gap_ok.max() <= 1e-5 * max(1.0, np.abs(raw).max())


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("act", ["sigmoid", "identity"])
@pytest.mark.parametrize("L", RESOLUTIONS)
def test_seam_continuity_direction_gradient(L, act, device):
    """Across an edge the value is continuous but only C0: the gradient's component along the edge is continuous
    (except where the along-edge coordinate sits exactly on a texel line: the midpoint for odd L, a kink), its
    component across the edge only at edge midpoints (where the along-edge face coordinate is 0 on both faces).
    The float64 reference shows the across-edge jump elsewhere, so the split is not an artefact."""
    rng = np.random.default_rng(L + 1)
    raw = random_raw(L, seed=30 + L)
    A, B, T, ts = seam_pairs(L, rng)
    Ne = []  # unit vector across the edge, orthogonal to the edge tangent and to the direction
    for (i, si, j, sj) in EDGES:
        n = np.zeros(3)
        n[i], n[j] = si, -sj
        Ne += [n / np.sqrt(2.0)] * len(ts)
    Ne = np.array(Ne)
    v_out = f32(np.repeat(rng.normal(size=(len(EDGES), 1, 3)), len(ts), axis=1).reshape(-1, 3))
    _, _, ga = run_lookup(raw, A, act, device, v_out)
    _, _, gb = run_lookup(raw, B, act, device, v_out)
    scale = max(np.abs(ga).max(), np.abs(gb).max())
    tol = SEAM_GRAD_TOL_FRAC * scale
    mid = np.array([t == 0.0 for _ in EDGES for t in ts])
    kink = mid & (L % 2 == 1)
    lab = [f"{a}|{b}" for a, b in zip(A, B)]
    assert_close("along-edge gradient", (ga * T).sum(1), (gb * T).sum(1), atol=tol, mask=~kink, labels=lab)
    assert_close("across-edge gradient at edge midpoints", (ga * Ne).sum(1)[mid], (gb * Ne).sum(1)[mid], atol=tol)
    if L % 2 == 0:
        assert_close("gradient at edge midpoints", ga[mid], gb[mid], atol=tol)
    _, _, ra, _ = run_ref(raw, A, act, v_out)
    _, _, rb, _ = run_ref(raw, B, act, v_out)
    assert_close("reference along-edge gradient", (ra * T).sum(1), (rb * T).sum(1), atol=1e-5 * scale, mask=~kink)
    assert_close("reference across-edge gradient at midpoints", (ra * Ne).sum(1)[mid], (rb * Ne).sum(1)[mid],
                 atol=1e-5 * scale)  # fmt: skip
    if L >= 2:
        assert np.abs((ra * Ne).sum(1)[~mid] - (rb * Ne).sum(1)[~mid]).max() > 1e-2 * scale


# --------------------------------------------------------------------------- edge table
@pytest.mark.parametrize("L", RESOLUTIONS + [3, 7])
def test_edge_table_matches_geometric_reprojection(L):
    table = kenv.build_edge_table(L)
    assert table.shape == (6, 4, L, 3)
    t = torch.arange(L)
    for f in range(6):
        for side in range(4):
            row = t if side < 2 else torch.full((L,), -1 if side == 2 else L)
            col = torch.full((L,), -1 if side == 0 else L) if side < 2 else t
            rf, rr, rc, miss = ref.resolve_texel(torch.full((L,), f), row, col, L)
            assert not miss.any()
            np.testing.assert_array_equal(table[f, side], torch.stack([rf, rr, rc], -1).numpy(),
                                          err_msg=f"face {f} side {side}")  # fmt: skip


@pytest.mark.parametrize("L", RESOLUTIONS + [3])
def test_edge_table_reciprocal_and_adjacent(L):
    """Every entry lies on the face across that side, on its border, and that face's table points back."""
    table = kenv.build_edge_table(L)
    for f in range(6):
        centre = ref.face_direction(torch.tensor(f), torch.tensor(0.0), torch.tensor(0.0)).numpy()
        S = ref.face_direction(torch.tensor(f), torch.tensor(1.0), torch.tensor(0.0)).numpy() - centre
        Tt = ref.face_direction(torch.tensor(f), torch.tensor(0.0), torch.tensor(1.0)).numpy() - centre
        across = [-S, S, -Tt, Tt]
        for side in range(4):
            for pos in range(L):
                f2, r2, c2 = (int(v) for v in table[f, side, pos])
                axis2 = np.zeros(3)
                axis2[f2 // 2] = 1.0 if f2 % 2 == 0 else -1.0
                np.testing.assert_array_equal(axis2, across[side], err_msg=f"face {f} side {side}")
                er, ec = [(pos, 0), (pos, L - 1), (0, pos), (L - 1, pos)][side]
                back = []
                for s2, (onb, p2) in enumerate([(c2 == 0, r2), (c2 == L - 1, r2), (r2 == 0, c2), (r2 == L - 1, c2)]):
                    if onb and int(table[f2, s2, p2, 0]) == f:
                        back.append(tuple(int(v) for v in table[f2, s2, p2]))
                assert back == [(f, er, ec)], (f, side, pos, (f2, r2, c2), back)


# --------------------------------------------------------------------------- lat-long
def latlong_dirs(H, W, up="z"):
    """World directions of lat-long pixel centres per the documented convention (local z-up, then FRAMES[up])."""
    th = np.pi * (np.arange(H) + 0.5) / H
    ph = np.pi - 2 * np.pi * (np.arange(W) + 0.5) / W
    th, ph = np.meshgrid(th, ph, indexing="ij")
    loc = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1)
    return loc @ FRAMES[up].T


def unit_texel_dirs(L):
    d = ref.texel_directions(L).numpy()
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def smooth_values(d):
    return np.stack([0.5 + 0.4 * d[..., 0], 0.5 + 0.3 * d[..., 1] * d[..., 2], 0.5 + 0.2 * d[..., 2] ** 3], -1)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("act", ACTS)
def test_latlong_constant(act, device):
    L, H = 8, 16
    raw = np.full((6, L, L, 3), 0.3, np.float32) + np.array([0.0, 0.1, -0.2], np.float32)
    env = EnvMap(wp.array(raw, dtype=wp.vec3, device=device), act)
    pano = env.to_latlong(H)
    assert pano.shape == (H, 2 * H, 3)
    expect = ref.activate(torch.tensor(raw[0, 0, 0].astype(np.float64)), act).numpy()
    assert_close("constant panorama", pano, np.broadcast_to(expect, pano.shape), atol=2e-6, rtol=2e-6)
    back = EnvMap.from_latlong(pano, resolution=L, device=device, activation=act)
    assert back.resolution == L and back.activation == act
    assert_close("constant panorama -> cube", back.values(), np.broadcast_to(expect, (6, L, L, 3)), atol=1e-5,
                 rtol=1e-5)  # fmt: skip


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("up", ["z", "y"])
def test_latlong_pixel_convention(up, device):
    """to_latlong: pixel (row, col) shows direction frame @ (sin th cos ph, sin th sin ph, cos th),
    th = pi (row+.5)/H, ph = pi - 2 pi (col+.5)/W: centre columns look along +x, the top row is the up axis
    (+z, or +y for up='y'), and with up='z' columns right of centre turn towards -y."""
    L, H = 32, 32
    W = 2 * H
    vals = 0.5 + 0.4 * unit_texel_dirs(L)  # linear in the direction: channel k shows d_k
    env = EnvMap.from_values(vals, device=device, activation="identity")
    pano = env.to_latlong(H, up=up)
    d = latlong_dirs(H, W, up)
    # bilinear interpolation of a function of the unit direction across the (gnomonic) faces: O(1/L^2)
    # deviation, observed max 2.3e-3 at L = 32 (a wrong orientation would be ~0.8); bound 5e-3
    assert_close("panorama vs documented directions", pano, 0.5 + 0.4 * d, atol=5e-3)
    upk = {"z": 2, "y": 1}[up]
    eq = pano[H // 2 - 1 : H // 2 + 1]  # the two rows around the equator
    assert set(np.argmax(eq[..., 0], axis=1)) <= {W // 2 - 1, W // 2}  # +x in the centre columns
    assert pano[0, :, upk].min() > 0.5 + 0.4 * np.cos(np.pi / H) - 5e-3  # top row looks up
    assert pano[-1, :, upk].max() < 0.5 - 0.4 * np.cos(np.pi / H) + 5e-3  # bottom row looks down
    if up == "z":
        assert set(np.argmin(eq[..., 1], axis=1)) <= {3 * W // 4 - 1, 3 * W // 4}  # right of centre: -y


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("up", ["z", "y"])
def test_from_latlong_convention(up, device):
    """from_latlong samples the panorama at each texel centre with the same convention."""
    H, L = 128, 16
    pano = 0.5 + 0.4 * latlong_dirs(H, 2 * H, up)
    env = EnvMap.from_latlong(pano.astype(np.float32), resolution=L, up=up, device=device, activation="identity")
    # bilinear in (th, ph) of sin/cos: observed max 5.0e-5 at H = 128; bound 3e-4
    assert_close("cube from panorama", env.values(), 0.5 + 0.4 * unit_texel_dirs(L), atol=3e-4)


@pytest.mark.parametrize("device", DEVICES)
def test_latlong_roundtrip_smooth(device):
    """cube (values = smooth function of the direction) -> panorama -> cube, sigmoid storage."""
    L, H = 32, 64
    vals = smooth_values(unit_texel_dirs(L))
    env = EnvMap.from_values(vals, device=device)
    pano = env.to_latlong(H)
    # observed max 1.6e-3 (cube bilinear, L = 32) and 1.2e-3 after the round trip; bounds 4e-3 / 4e-3
    assert_close("panorama of smooth map", pano, smooth_values(latlong_dirs(H, 2 * H)), atol=4e-3)
    back = EnvMap.from_latlong(pano, resolution=L, device=device)
    assert_close("round trip", back.values(), vals, atol=4e-3)


# --------------------------------------------------------------------------- the reference itself
@pytest.mark.parametrize("act", ACTS)
def test_reference_gradcheck(act):
    """Autograd of the float64 reference vs finite differences (tex and directions), on random directions and
    corner footprints away from texel lines (where the bilinear gradient jumps)."""
    L = 4
    rng = np.random.default_rng(8)
    d = np.concatenate([rng.normal(size=(40, 3)), set_corner_footprints(L, rng, per=1)[0].astype(np.float64)])
    fp = ref.cube_footprint(torch.tensor(d), L, line_margin=1e-2)
    d = d[~fp["near_line"].numpy()]
    tex = torch.tensor(random_raw(L, seed=1).astype(np.float64), requires_grad=True)
    dirs = torch.tensor(d, requires_grad=True)
    assert torch.autograd.gradcheck(lambda t, x: ref.cube_lookup_ref(t, x, act), (tex, dirs), eps=1e-6, atol=1e-6)
