"""Validate the float64 dense reference itself (no warpgs import here).

* quaternion -> rotation matrix and the SH basis are checked against
  independent properties (orthonormality, scale invariance);
* projection and image of simple Gaussians against closed forms;
* the vectorised cumprod/mask compositing against a literal per-pixel loop;
* termination on a fully opaque stack, exactly as specified;
* float64 torch.autograd.gradcheck on few-Gaussian scenes away from
  discontinuities;
* the ambiguity bands are wide enough that a float32 run of the same
  formulas only flips discrete decisions on flagged pixels.
"""

from __future__ import annotations

import math

import pytest
import torch

import reference as ref
from conftest import DENSE, make_scene, run_ref

f64 = torch.float64


# --------------------------------------------------------------------------- helpers
def rotmat_to_quat(R: torch.Tensor) -> torch.Tensor:
    """Rotation matrix -> wxyz unit quaternion (R = quat_to_rotmat(q) convention)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    w = torch.sqrt(1 + tr) / 2
    x = (R[2, 1] - R[1, 2]) / (4 * w)
    y = (R[0, 2] - R[2, 0]) / (4 * w)
    z = (R[1, 0] - R[0, 1]) / (4 * w)
    return torch.stack([w, x, y, z])


def simple_camera(width, height, f, cx, cy, angle=0.4):
    """Rotated camera with fx = fy = f, returns viewmat, K (float64), campos, forward (world)."""
    ax = torch.tensor([0.3, -0.5, 0.8], dtype=f64)
    ax = ax / ax.norm()
    kx = torch.tensor([[0, -ax[2], ax[1]], [ax[2], 0, -ax[0]], [-ax[1], ax[0], 0]], dtype=f64)
    Rv = torch.eye(3, dtype=f64) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx
    tv = torch.tensor([0.4, -0.2, 1.3], dtype=f64)
    V = torch.eye(4, dtype=f64)
    V[:3, :3] = Rv
    V[:3, 3] = tv
    K = torch.tensor([[f, 0, cx], [0, f, cy], [0, 0, 1]], dtype=f64)
    campos = -Rv.T @ tv
    return V, K, campos, Rv


def cam_to_world(V, t):
    Rv, tv = V[:3, :3], V[:3, 3]
    return Rv.T @ (t - tv)


# --------------------------------------------------------------------------- geometry / SH
def test_quat_to_rotmat_orthonormal_and_scale_invariant():
    g = torch.Generator().manual_seed(0)
    q = torch.randn(64, 4, generator=g, dtype=f64)
    R = ref.quat_to_rotmat(q)
    I = torch.eye(3, dtype=f64).expand(64, 3, 3)
    torch.testing.assert_close(R @ R.transpose(1, 2), I, atol=1e-12, rtol=0)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(64, dtype=f64), atol=1e-12, rtol=0)
    torch.testing.assert_close(ref.quat_to_rotmat(3.7 * q), R, atol=1e-12, rtol=0)
    # wxyz: rotation by angle th about z is q = (cos th/2, 0, 0, sin th/2)
    th = 0.7
    Rz = ref.quat_to_rotmat(torch.tensor([[math.cos(th / 2), 0, 0, math.sin(th / 2)]], dtype=f64))[0]
    exp = torch.tensor([[math.cos(th), -math.sin(th), 0], [math.sin(th), math.cos(th), 0], [0, 0, 1]], dtype=f64)
    torch.testing.assert_close(Rz, exp, atol=1e-12, rtol=0)
    # round trip with the test helper
    torch.testing.assert_close(ref.quat_to_rotmat(rotmat_to_quat(R[0])[None])[0], R[0], atol=1e-12, rtol=0)


def test_covariance_3d():
    g = torch.Generator().manual_seed(1)
    q = torch.randn(8, 4, generator=g, dtype=f64)
    s = torch.rand(8, 3, generator=g, dtype=f64) + 0.1
    C = ref.covariance_3d(q, s)
    R = ref.quat_to_rotmat(q)
    exp = R @ torch.diag_embed(s * s) @ R.transpose(1, 2)
    torch.testing.assert_close(C, exp, atol=1e-12, rtol=0)
    torch.testing.assert_close(torch.linalg.eigvalsh(C), torch.sort(s * s, dim=1).values, atol=1e-12, rtol=0)


def test_sh_basis_orthonormal():
    """The 16 basis functions are orthonormal on the sphere (Fibonacci quadrature)."""
    n = 40000
    i = torch.arange(n, dtype=f64) + 0.5
    zc = 1 - 2 * i / n
    phi = i * math.pi * (3 - math.sqrt(5))
    r = torch.sqrt(1 - zc * zc)
    dirs = torch.stack([r * torch.cos(phi), r * torch.sin(phi), zc], -1)
    Y = ref.sh_basis(dirs, 3)
    G = 4 * math.pi * (Y.T @ Y) / n
    torch.testing.assert_close(G, torch.eye(16, dtype=f64), atol=2e-3, rtol=0)


def test_eval_sh_degrees_and_unused_coeffs():
    g = torch.Generator().manual_seed(2)
    c = torch.randn(10, 16, 3, generator=g, dtype=f64, requires_grad=True)
    d = torch.randn(10, 3, generator=g, dtype=f64)
    d = d / d.norm(dim=-1, keepdim=True)
    # degree 0 is the DC term only
    col0 = ref.eval_sh(c, d, 0)
    torch.testing.assert_close(col0, torch.clamp_min(ref.SH_C0 * c[:, 0] + 0.5, 0), atol=1e-14, rtol=0)
    # degree 1 explicit
    x, y, z = d.unbind(-1)
    lin = ref.SH_C0 * c[:, 0] - ref.SH_C1 * y[:, None] * c[:, 1] + ref.SH_C1 * z[:, None] * c[:, 2] - ref.SH_C1 * x[:, None] * c[:, 3]
    torch.testing.assert_close(ref.eval_sh(c, d, 1), torch.clamp_min(lin + 0.5, 0), atol=1e-14, rtol=0)
    # unused coefficients get exactly zero gradient; clamped channels too
    for deg in range(4):
        c.grad = None
        out = ref.eval_sh(c, d, deg)
        out.sum().backward()
        nb = (deg + 1) ** 2
        assert torch.all(c.grad[:, nb:] == 0)
        clamped = (out == 0)
        assert torch.all(c.grad[:, :nb].permute(0, 2, 1)[clamped] == 0)


def test_shortest_axis_normals_flip_and_grad():
    g = torch.Generator().manual_seed(3)
    q = torch.randn(20, 4, generator=g, dtype=f64, requires_grad=True)
    s = torch.rand(20, 3, generator=g, dtype=f64, requires_grad=True)
    m = torch.randn(20, 3, generator=g, dtype=f64, requires_grad=True)
    campos = torch.tensor([0.1, 0.2, -3.0], dtype=f64)
    n = ref.shortest_axis_normals(m, q, s, campos)
    R = ref.quat_to_rotmat(q.detach())
    k = torch.argmin(s.detach(), 1)
    for i in range(20):
        col = R[i, :, k[i]]
        exp = col if torch.dot(campos - m[i].detach(), col) >= 0 else -col
        torch.testing.assert_close(n[i].detach(), exp, atol=1e-14, rtol=0)
    assert torch.all(((campos - m.detach()) * n.detach()).sum(-1) >= 0)
    (n * torch.randn(20, 3, generator=g, dtype=f64)).sum().backward()
    assert m.grad is None or torch.all(m.grad == 0)
    assert s.grad is None or torch.all(s.grad == 0)
    assert q.grad is not None and q.grad.abs().max() > 0


# --------------------------------------------------------------------------- closed forms
def test_projection_closed_form():
    """Axis-aligned (in camera space) anisotropic Gaussian: Sigma2D is diagonal
    with (f s_x / z)^2 + eps, means2d = K t / z."""
    W, H, f, cx, cy = 41, 25, 30.0, 19.3, 12.8
    V, K, campos, Rv = simple_camera(W, H, f, cx, cy)
    t = torch.tensor([0.0, 0.0, 3.0], dtype=f64)
    mean = cam_to_world(V, t)[None]
    q = 2.5 * rotmat_to_quat(Rv.T)[None]  # R(q) = Rv^T: axes aligned with camera axes; non-unit norm
    sc = torch.tensor([[0.2, 0.1, 0.05]], dtype=f64)
    o = torch.tensor([0.7], dtype=f64)
    p = ref.project(mean, q, sc, o, V, K, W, H)
    s00 = (f * 0.2 / 3.0) ** 2 + 0.3
    s11 = (f * 0.1 / 3.0) ** 2 + 0.3
    torch.testing.assert_close(p["means2d"][0], torch.tensor([cx, cy], dtype=f64), atol=1e-12, rtol=0)
    torch.testing.assert_close(p["conics"][0], torch.tensor([1 / s00, 0.0, 1 / s11], dtype=f64), atol=1e-12, rtol=0)
    torch.testing.assert_close(p["depths"][0], torch.tensor(3.0, dtype=f64), atol=1e-12, rtol=0)
    ext = math.sqrt(2 * math.log(255 * 0.7))
    assert p["radii"][0].tolist() == [math.ceil(ext * math.sqrt(s00)), math.ceil(ext * math.sqrt(s11))]
    assert bool(p["visible"][0])
    # off-axis mean: means2d is K t / z (unclamped)
    t2 = torch.tensor([0.7, -0.4, 2.0], dtype=f64)
    p2 = ref.project(cam_to_world(V, t2)[None], q, sc, o, V, K, W, H)
    torch.testing.assert_close(p2["means2d"][0], torch.tensor([f * 0.35 + cx, -f * 0.2 + cy], dtype=f64), atol=1e-12, rtol=0)
    # antialiased opacity: rho = sqrt(det_orig / det)
    pa = ref.project(mean, q, sc, o, V, K, W, H, antialiased=True)
    rho = math.sqrt(((s00 - 0.3) * (s11 - 0.3)) / (s00 * s11))
    torch.testing.assert_close(pa["opacities_eff"][0], torch.tensor(0.7 * rho, dtype=f64), atol=1e-12, rtol=0)


@pytest.mark.parametrize("bg_kind", [None, "rgb", "pixel"])
def test_isotropic_gaussian_closed_form(bg_kind):
    """One isotropic Gaussian on the optical axis of a rotated camera: every
    pixel equals o exp(-r^2 / (2 s^2)) blended over the background, with
    s^2 = (f s3d / z)^2 + eps2d (pixels below 1/255 are skipped)."""
    W, H, f, cx, cy = 23, 17, 25.0, 11.2, 8.9
    V, K, campos, Rv = simple_camera(W, H, f, cx, cy)
    z, s3, o = 4.0, 0.3, 0.8
    mean = cam_to_world(V, torch.tensor([0.0, 0.0, z], dtype=f64))[None]
    quat = torch.tensor([[0.3, -1.2, 0.5, 0.9]], dtype=f64)
    col = torch.tensor([[0.2, 0.5, 0.9]], dtype=f64)
    if bg_kind is None:
        bg = None
        bgp = torch.zeros(H, W, 3, dtype=f64)
    elif bg_kind == "rgb":
        bg = torch.tensor([0.3, 0.1, 0.6], dtype=f64)
        bgp = bg.expand(H, W, 3)
    else:
        bg = torch.rand(H, W, 3, generator=torch.Generator().manual_seed(0), dtype=f64)
        bgp = bg
    extra = torch.tensor([[1.5, -2.0]], dtype=f64)
    out = ref.rasterize_dense(
        mean, quat, torch.full((1, 3), s3, dtype=f64), torch.tensor([o], dtype=f64), col, V, K, W, H,
        background=bg, extra=extra, normals="shortest_axis",
    )
    s2 = (f * s3 / z) ** 2 + 0.3
    jj, ii = torch.meshgrid(torch.arange(W, dtype=f64) + 0.5, torch.arange(H, dtype=f64) + 0.5, indexing="xy")
    r2 = (jj - cx) ** 2 + (ii - cy) ** 2
    a = o * torch.exp(-r2 / (2 * s2))
    a = torch.where(a >= 1 / 255, a, torch.zeros_like(a))
    torch.testing.assert_close(out["alpha"], a, atol=1e-12, rtol=0)
    torch.testing.assert_close(out["color"], a[..., None] * col[0] + (1 - a[..., None]) * bgp, atol=1e-12, rtol=0)
    torch.testing.assert_close(out["extra"], a[..., None] * extra[0], atol=1e-12, rtol=0)
    depth_exp = torch.where(a > 0, torch.full_like(a, z), torch.zeros_like(a))
    torch.testing.assert_close(out["depth"], depth_exp, atol=1e-10, rtol=0)
    # isotropic: argmin is axis 0 (ties -> first), flipped towards the camera
    n = ref.quat_to_rotmat(quat)[0][:, 0]
    if torch.dot(campos - mean[0], n) < 0:
        n = -n
    torch.testing.assert_close(out["normal"], a[..., None] * n, atol=1e-12, rtol=0)
    assert not out["ambiguous"].any()


def test_opaque_stack_termination():
    """Gaussians stacked on one pixel centre: alpha_i = o_i exactly there.
    o = (0.995 -> capped 0.99, 0.5, 0.97, 0.5): T = 1, 0.01, 0.005, 1.5e-4,
    then test_T = 7.5e-5 < 1e-4 stops *before* the 4th (exclusive)."""
    W, H, f = 21, 15, 20.0
    cx, cy = 10.5, 7.5  # pixel centre of (row 7, col 10)
    V, K, campos, Rv = simple_camera(W, H, f, cx, cy)
    zs = [2.0, 3.0, 4.0, 5.0, 6.0]
    ops = [0.995, 0.5, 0.97, 0.5, 0.9]
    means = torch.stack([cam_to_world(V, torch.tensor([0.0, 0.0, z], dtype=f64)) for z in zs])
    n = len(zs)
    quats = torch.tensor([[1.0, 0.0, 0.0, 0.0]] * n, dtype=f64, requires_grad=True)
    scales = torch.full((n, 3), 1e-3, dtype=f64, requires_grad=True)
    opac = torch.tensor(ops, dtype=f64, requires_grad=True)
    cols = torch.rand(n, 3, generator=torch.Generator().manual_seed(0), dtype=f64, requires_grad=True)
    bg = torch.tensor([0.25, 0.5, 0.75], dtype=f64, requires_grad=True)
    means = means.clone().requires_grad_(True)
    # shuffle the index order: sorting by depth must restore it
    perm = torch.tensor([3, 0, 4, 2, 1])
    args = [means[perm], quats[perm], scales[perm], opac[perm], cols[perm]]
    out = ref.rasterize_dense(*args, V, K, W, H, background=bg)
    i, j = 7, 10
    w = [0.99, 0.01 * 0.5, 0.005 * 0.97]
    T = 0.005 * 0.03
    exp_col = w[0] * cols[0] + w[1] * cols[1] + w[2] * cols[2] + T * bg
    torch.testing.assert_close(out["color"][i, j], exp_col.detach(), atol=1e-12, rtol=0)
    torch.testing.assert_close(out["alpha"][i, j], torch.tensor(1 - T, dtype=f64), atol=1e-12, rtol=0)
    torch.testing.assert_close(out["T_final"][i, j], torch.tensor(T, dtype=f64), atol=1e-15, rtol=0)
    torch.testing.assert_close(
        out["depth"][i, j], torch.tensor((w[0] * 2 + w[1] * 3 + w[2] * 4) / (1 - T), dtype=f64), atol=1e-12, rtol=0
    )
    assert bool(out["terminated"][i, j]) and int(out["n_contrib"][i, j]) == 3
    assert not bool(out["ambiguous"][i, j])
    # gradient of the centre pixel: capped Gaussian has zero opacity grad,
    # terminated ones have zero grads
    out["color"][i, j].sum().backward()
    g = opac.grad
    assert g[0] == 0, "alpha cap: gradient through min(0.99, .) must be zero"
    assert g[1] != 0 and g[2] != 0
    assert g[3] == 0 and g[4] == 0
    assert torch.all(cols.grad[3:] == 0) and torch.all(cols.grad[:3] != 0)
    torch.testing.assert_close(bg.grad, torch.full((3,), T, dtype=f64), atol=1e-15, rtol=0)


# --------------------------------------------------------------------------- literal loop
def _loop_render(proj, feats, order, width, height, bg):
    """Literal per-pixel front-to-back loop from the conventions (python floats)."""
    m2 = proj["raw"]["means2d"].detach()
    con = proj["raw"]["conics"].detach()
    oe = proj["raw"]["opacities_eff"].detach()
    z = proj["raw"]["depths"].detach()
    C = feats.shape[1]
    img = torch.zeros(height, width, C, dtype=f64)
    alpha = torch.zeros(height, width, dtype=f64)
    depth = torch.zeros(height, width, dtype=f64)
    for i in range(height):
        for j in range(width):
            px, py = j + 0.5, i + 0.5
            T = 1.0
            acc = [0.0] * C
            dacc = 0.0
            for g in order.tolist():
                dx, dy = m2[g, 0].item() - px, m2[g, 1].item() - py
                a, b, c = con[g].tolist()
                sig = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy
                if sig < 0:
                    continue
                al = min(0.99, oe[g].item() * math.exp(-sig))
                if al < 1 / 255:
                    continue
                tt = T * (1 - al)
                if tt < 1e-4:
                    break
                for k in range(C):
                    acc[k] += al * T * feats[g, k].item()
                dacc += al * T * z[g].item()
                T = tt
            img[i, j] = torch.tensor(acc, dtype=f64) + (T * bg[i, j] if bg is not None else 0)
            alpha[i, j] = 1 - T
            depth[i, j] = dacc / max(1 - T, 1e-10)
    return img, alpha, depth


@pytest.mark.parametrize("dense", [False, True])
def test_vectorised_matches_literal_loop(dense):
    kw = dict(opacity_range=(0.6, 0.95), log_scale_range=(math.log(0.15), math.log(0.6)), depth_range=(2.0, 6.0)) if dense else {}
    sc = make_scene(seed=11, n=60 if not dense else 150, width=16, height=12, background="pixel", **kw)
    out, _ = run_ref(sc, grad=False)
    proj = out["proj"]
    img, alpha, depth = _loop_render(proj, sc.colors_or_sh.to(f64), out["order"], 16, 12, sc.background.to(f64))
    if dense:
        assert out["terminated"].any(), "dense scene should exercise termination"
    torch.testing.assert_close(out["color"], img, atol=1e-12, rtol=0)
    torch.testing.assert_close(out["alpha"], alpha, atol=1e-12, rtol=0)
    torch.testing.assert_close(out["depth"], depth, atol=1e-10, rtol=0)


# --------------------------------------------------------------------------- gradcheck
def _gradcheck_scene(kind):
    W, H, f, cx, cy = 12, 10, 14.0, 5.7, 5.2
    V, K, campos, Rv = simple_camera(W, H, f, cx, cy)
    g = torch.Generator().manual_seed(5)
    if kind == "termination":
        ts = [[0.05, 0.02, 3.0], [-0.1, 0.05, 3.5], [0.08, -0.06, 4.0], [0.0, 0.04, 4.5], [0.1, 0.1, 5.0], [-0.1, -0.1, 5.5]]
        ops = [0.93, 0.91, 0.94, 0.92, 0.95, 0.9]
        scl = 0.6
    else:
        ts = [[-0.5, -0.3, 3.0], [0.4, 0.2, 3.6], [0.05, 0.35, 4.2]]
        ops = [0.6, 0.8, 0.45]
        scl = 0.25
    means = torch.stack([cam_to_world(V, torch.tensor(t, dtype=f64)) for t in ts])
    n = len(ts)
    quats = torch.randn(n, 4, generator=g, dtype=f64) * 1.3
    scales = scl * (0.6 + 0.8 * torch.rand(n, 3, generator=g, dtype=f64))
    opac = torch.tensor(ops, dtype=f64)
    return V, K, W, H, means, quats, scales, opac, g


@pytest.mark.parametrize(
    "kind,antialiased",
    [("colors", False), ("sh_extra_normals_bg", False), ("colors", True), ("termination", False)],
)
def test_gradcheck(kind, antialiased):
    V, K, W, H, means, quats, scales, opac, g = _gradcheck_scene(kind)
    n = means.shape[0]
    if kind == "sh_extra_normals_bg":
        cols = 0.3 * torch.randn(n, 16, 3, generator=g, dtype=f64)
        cols[:, 0] += 1.0
        extra = torch.randn(n, 2, generator=g, dtype=f64)
        bg = torch.rand(H, W, 3, generator=g, dtype=f64)
        kw = dict(sh_degree=3, normals="shortest_axis")
    else:
        cols = torch.rand(n, 3, generator=g, dtype=f64)
        extra = None
        bg = torch.rand(3, generator=g, dtype=f64)
        kw = {}
    kw["antialiased"] = antialiased
    # discontinuities: check the scene is far (100x the float32 bands) from them
    wide = {k: v * 100 for k, v in ref.BANDS.items()}
    chk = ref.rasterize_dense(means, quats, scales, opac, cols, V, K, W, H, extra=extra, background=bg, bands=wide, **kw)
    keepmask = ~chk["ambiguous"]
    assert keepmask.double().mean() > 0.8, "gradcheck scene too close to discontinuities"
    if kind == "termination":
        assert (chk["terminated"] & keepmask).any(), "termination scene must terminate somewhere"

    inputs = [means, quats, scales, opac, cols] + ([extra] if extra is not None else []) + [bg]
    inputs = [x.clone().requires_grad_(True) for x in inputs]

    def fn(*xs):
        m, q, s, o, c = xs[:5]
        e = xs[5] if extra is not None else None
        b = xs[-1]
        out = ref.rasterize_dense(m, q, s, o, c, V, K, W, H, extra=e, background=b, **kw)
        parts = [out["color"][keepmask], out["alpha"][keepmask], out["depth"][keepmask]]
        if e is not None:
            parts.append(out["extra"][keepmask])
        if "normal" in out:
            parts.append(out["normal"][keepmask])
        return torch.cat([p.reshape(-1) for p in parts])

    assert torch.autograd.gradcheck(fn, tuple(inputs), eps=1e-6, atol=1e-5, rtol=1e-3)


# --------------------------------------------------------------------------- band sanity
@pytest.mark.parametrize("seed,dense,aa", [(0, False, False), (1, True, False), (2, False, True), (3, True, True)])
def test_float32_reference_flips_only_on_ambiguous(seed, dense, aa):
    """Run the reference itself in float32: every discrete decision that
    differs from float64 (visibility, contributor count, termination) must lie
    on a flagged pixel / Gaussian, and unflagged pixels agree to ~1e-5."""
    kw = dict(DENSE) if dense else {}
    sc = make_scene(seed, n=400, width=37, height=23, background="rgb", antialiased=aa, n_extra=2, **kw)
    o64, _ = run_ref(sc, grad=False)
    o32, _ = run_ref(sc, grad=False, dtype=torch.float32)
    amb = o64["ambiguous"]
    assert amb.double().mean() < 0.05
    p64, p32 = o64["proj"], o32["proj"]
    flip = p64["visible"] != p32["visible"]
    assert not (flip & ~p64["visible_ambiguous"]).any()
    rflip = (p64["radii"] != p32["radii"]) & (p64["visible"] & p32["visible"])[:, None]
    assert not (rflip & ~p64["radius_ambiguous"]).any()
    both = (p64["visible"] & p32["visible"])[:, None]
    assert ((p64["radii"] - p32["radii"]).abs() <= 1)[both.expand(-1, 2)].all()
    for k in ("n_contrib", "terminated"):
        assert not ((o64[k] != o32[k]) & ~amb).any(), k
    for k, tol in (("color", 2e-5), ("alpha", 2e-5), ("extra", 5e-5), ("depth", 2e-4)):
        d = (o32[k].double() - o64[k]).abs()
        m = ~amb if d.dim() == 2 else (~amb)[..., None].expand_as(d)
        assert d[m].max() < tol, (k, d[m].max().item())
    if dense:
        assert o64["terminated"].any()


def test_culled_gaussians_zero_grad_no_nan():
    sc = make_scene(seed=4, n=40, width=16, height=12)
    m = sc.means.clone().to(f64)
    V = sc.viewmat.to(f64)
    # push the first 10 behind the camera / onto the near plane
    for i in range(10):
        t = torch.tensor([0.1 * i, -0.05 * i, [-3.0, -0.5, 0.0, 0.005, 0.0099][i % 5]], dtype=f64)
        m[i] = cam_to_world(V, t)
    sc.means = m.to(torch.float32)
    out, lv = run_ref(sc)
    loss = out["color"].sum() + out["alpha"].sum() + out["depth"].sum()
    loss.backward()
    assert not out["proj"]["visible"][:10].any()
    for k, v in lv.items():
        assert torch.isfinite(v.grad).all(), k
        assert torch.all(v.grad[:10] == 0), k
