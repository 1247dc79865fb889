"""Dense float64 PyTorch reference of the warpgs rasterizer.

Pure torch (no warp import).  Every formula follows ``docs/conventions.md``
literally; read that file together with this one.  The reference evaluates
every (pixel, visible Gaussian) pair (no tiles) and composites front to back
with ``cumprod`` and detached masks, so ``torch.autograd`` differentiates it.

All functions work in the dtype of their inputs; ``rasterize_dense`` and
``project`` cast to ``dtype`` (float64 by default).  Running them in float32
is only used to calibrate the ambiguity bands (``tests/test_reference_selfcheck.py``).

Ambiguity ("could float32 rounding flip a discrete decision here?")
---------------------------------------------------------------------
The implementation under test runs in float32, the reference in float64.
Discrete decisions (skip alpha < 1/255, alpha cap at 0.99, termination
T < 1e-4, depth order, per-Gaussian culling) may legitimately come out
differently when a value sits within float32 rounding of a threshold.  Such
pixels are flagged in ``out["ambiguous"]``; tests drop them from forward
comparisons and zero the loss cotangent there for both implementations
instead of loosening any tolerance.  Bands (see ``BANDS``):

* ``alpha_rel`` (1e-4): a reached pair with |alpha_raw - 1/255| <= 1e-4 * 1/255
  or |alpha_raw - 0.99| <= 1e-4 * 0.99.  alpha_raw = o_eff exp(-sigma); a float32
  sigma is off by ~1e-6..1e-5 absolute, i.e. alpha off by that much relatively.
* ``T_rel`` (5e-4): a contributing pair whose inclusive transmittance
  T (1 - alpha) is within 5e-4 relative of 1e-4.  T is a product of up to
  hundreds of factors (1 - alpha); each carries a relative error
  alpha/(1-alpha) * d(alpha), so T's float32 error is ~1e-5..1e-4 relative.
* ``sigma_rel`` (1e-5): sigma <= 1e-5 * (0.5(|a|dx^2 + |c|dy^2) + |b dx dy|) (the
  sigma < 0 skip could flip for nearly degenerate conics).
* ``depth_rel`` (1e-5): two visible Gaussians whose depths differ by less than
  1e-5 relative may sort differently in float32; a pixel where two members
  of such a tie group both contribute is ambiguous.
* Per-Gaussian visibility (``project(...)["visible_ambiguous"]``): depth within
  1e-6 relative of the near/far plane, o_eff within ``alpha_rel`` of 1/255, or
  the box-outside-image test changing when the ceil argument moves by
  ``radius_rel`` (1e-4 relative) and mean2d by 1e-4 px.  Pixels where such a
  Gaussian reaches alpha_raw >= (1 - alpha_rel)/255 are ambiguous.
* ``radius_ambiguous`` [N, 2]: the ceil argument is within 1e-4 relative of an
  integer (the float32 radius may then be off by one).

Discrete decisions that are not banded because they are measure-zero for
random scenes: the SH ``max(., 0)`` clamp, the FOV clamp of the Jacobian,
the normal's argmin / flip, antialiasing's max(0.005, .).
"""

from __future__ import annotations

import math

import torch

ALPHA_MIN = 1.0 / 255.0
ALPHA_MAX = 0.99
T_MIN = 1e-4

BANDS = dict(
    alpha_rel=1e-4,
    T_rel=5e-4,
    sigma_rel=1e-5,
    depth_rel=1e-5,
    plane_rel=1e-6,
    radius_rel=1e-4,
    mean2d_abs=1e-4,
)

SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
SH_C3 = (
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
)


# --------------------------------------------------------------------------- geometry
def quat_to_rotmat(q: torch.Tensor) -> torch.Tensor:
    """[N,4] wxyz (any norm) -> [N,3,3]; normalises inside (gradient flows through it)."""
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    r = torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    )
    return r.reshape(q.shape[:-1] + (3, 3))


def covariance_3d(quats: torch.Tensor, scales: torch.Tensor) -> torch.Tensor:
    """Sigma3D = R S^2 R^T, [N,3,3]."""
    R = quat_to_rotmat(quats)
    M = R * scales[..., None, :]  # R S (scales the columns)
    return M @ M.transpose(-1, -2)


def camera_center(viewmat: torch.Tensor) -> torch.Tensor:
    """campos = -Rv^T tv."""
    Rv = viewmat[:3, :3]
    tv = viewmat[:3, 3]
    return -(Rv.transpose(0, 1) @ tv)


def shortest_axis_normals(means, quats, scales, campos) -> torch.Tensor:
    """Column argmin(scales) of R(q^), flipped towards the camera.  [N,3].

    argmin (first minimum on ties) and the flip are discrete: the gradient only
    reaches ``quats`` (through R); ``means``/``scales`` get none from here.
    """
    R = quat_to_rotmat(quats)
    k = torch.argmin(scales.detach(), dim=-1)  # first minimum on ties
    n = torch.gather(R, 2, k[:, None, None].expand(-1, 3, 1))[..., 0]  # column k
    with torch.no_grad():
        s = torch.where(((campos[None, :] - means) * n).sum(-1) < 0, -1.0, 1.0).to(n.dtype)
    return n * s[:, None]


# --------------------------------------------------------------------------- SH
def sh_basis(dirs: torch.Tensor, degree: int) -> torch.Tensor:
    """Real SH basis of 3DGS, [N, (degree+1)^2]; dirs must be unit."""
    x, y, z = dirs.unbind(-1)
    out = [torch.full_like(x, SH_C0)]
    if degree >= 1:
        out += [-SH_C1 * y, SH_C1 * z, -SH_C1 * x]
    if degree >= 2:
        xx, yy, zz = x * x, y * y, z * z
        out += [
            SH_C2[0] * x * y,
            SH_C2[1] * y * z,
            SH_C2[2] * (2 * zz - xx - yy),
            SH_C2[3] * x * z,
            SH_C2[4] * (xx - yy),
        ]
    if degree >= 3:
        out += [
            SH_C3[0] * y * (3 * xx - yy),
            SH_C3[1] * x * y * z,
            SH_C3[2] * y * (4 * zz - xx - yy),
            SH_C3[3] * z * (2 * zz - 3 * xx - 3 * yy),
            SH_C3[4] * x * (4 * zz - xx - yy),
            SH_C3[5] * z * (xx - yy),
            SH_C3[6] * x * (xx - 3 * yy),
        ]
    if degree > 3:
        raise ValueError("sh degree <= 3 only")
    return torch.stack(out, dim=-1)


def eval_sh(coeffs: torch.Tensor, dirs: torch.Tensor, degree: int) -> torch.Tensor:
    """coeffs [N,K,3], dirs [N,3] unit, active degree d: colour = max(sum_k c_k Y_k + 0.5, 0).

    Only the first (d+1)^2 coefficients are used (the rest get zero gradient).
    """
    nb = (degree + 1) ** 2
    if coeffs.shape[-2] < nb:
        raise ValueError(f"sh degree {degree} needs {nb} coefficients, got {coeffs.shape[-2]}")
    basis = sh_basis(dirs, degree)  # [N, nb]
    c = (basis[..., None] * coeffs[..., :nb, :]).sum(-2)
    return torch.clamp_min(c + 0.5, 0.0)


def sh_degree_of(k: int) -> int:
    d = int(round(math.sqrt(k))) - 1
    if (d + 1) ** 2 != k:
        raise ValueError(f"K={k} is not a square")
    return d


# --------------------------------------------------------------------------- projection
def project(
    means,
    quats,
    scales,
    opacities,
    viewmat,
    K,
    width,
    height,
    near_plane=0.01,
    far_plane=1e10,
    eps2d=0.3,
    antialiased=False,
    dtype=torch.float64,
    bands=None,
):
    """Per-Gaussian projection exactly per the conventions.

    Returns dict: means2d [N,2], conics [N,3], depths [N], radii [N,2] (long),
    opacities_eff [N], visible [N] bool (culled entries zeroed), plus
    diagnostics: ``raw`` (the same quantities before zeroing, for candidates),
    ``candidate`` (passes near/far and det>0), ``visible_ambiguous`` [N],
    ``radius_ambiguous`` [N,2], ``radius_arg`` [N,2] (the ceil arguments).
    """
    b = dict(BANDS, **(bands or {}))
    means, quats, scales, opacities, viewmat, K = (
        t.to(dtype) for t in (means, quats, scales, opacities, viewmat, K)
    )
    N = means.shape[0]
    Rv = viewmat[:3, :3]
    tv = viewmat[:3, 3]
    t = means @ Rv.transpose(0, 1) + tv
    x, y, z = t.unbind(-1)
    zd = z.detach()
    in_range = (zd >= near_plane) & (zd <= far_plane)
    one = torch.ones_like(z)
    zs = torch.where(in_range, z, one)  # safe z: no inf/NaN in masked-out branches
    xs = torch.where(in_range, x, 0 * x)
    ys = torch.where(in_range, y, 0 * y)

    cov3d = covariance_3d(quats, scales)
    covc = Rv[None] @ cov3d @ Rv.transpose(0, 1)[None]

    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    tan_fovx = 0.5 * width / fx
    tan_fovy = 0.5 * height / fy
    lim_x_pos = (width - cx) / fx + 0.3 * tan_fovx
    lim_x_neg = cx / fx + 0.3 * tan_fovx
    lim_y_pos = (height - cy) / fy + 0.3 * tan_fovy
    lim_y_neg = cy / fy + 0.3 * tan_fovy
    txc = zs * torch.clamp(xs / zs, min=-lim_x_neg, max=lim_x_pos)
    tyc = zs * torch.clamp(ys / zs, min=-lim_y_neg, max=lim_y_pos)

    zero = torch.zeros_like(zs)
    J = torch.stack(
        [
            torch.stack([fx / zs, zero, -fx * txc / (zs * zs)], -1),
            torch.stack([zero, fy / zs, -fy * tyc / (zs * zs)], -1),
        ],
        dim=-2,
    )  # [N,2,3]
    cov2d = J @ covc @ J.transpose(-1, -2)
    s00, s01, s11 = cov2d[:, 0, 0], cov2d[:, 0, 1], cov2d[:, 1, 1]
    det_orig = s00 * s11 - s01 * s01
    s00 = s00 + eps2d
    s11 = s11 + eps2d
    det = s00 * s11 - s01 * s01
    det_ok = det.detach() > 0
    dets = torch.where(det_ok, det, torch.ones_like(det))
    conic = torch.stack([s11 / dets, -s01 / dets, s00 / dets], -1)

    if antialiased:
        r = (det_orig / dets).detach()
        big = r > 0.005 ** 2
        ratio = torch.where(big, det_orig / dets, torch.ones_like(det))
        rho = torch.where(big, torch.sqrt(ratio), torch.full_like(det, 0.005))
        o_eff = opacities * rho
    else:
        o_eff = opacities

    mx = fx * xs / zs + cx
    my = fy * ys / zs + cy
    means2d = torch.stack([mx, my], -1)

    candidate = in_range & det_ok
    with torch.no_grad():
        oe = o_eff.detach()
        opac_ok = oe >= ALPHA_MIN
        extend = torch.clamp_max(torch.sqrt(torch.clamp_min(2 * torch.log(255.0 * oe), 0.0)), 3.33)
        sd = torch.sqrt(torch.clamp_min(torch.stack([s00, s11], -1).detach(), 0.0))
        arg = extend[:, None] * sd  # ceil arguments
        radius = torch.ceil(arg)
        mxd, myd = mx.detach(), my.detach()

        def box_in(rx, ry, tol):
            return (
                (mxd + rx > tol) & (mxd - rx < width - tol) & (myd + ry > tol) & (myd - ry < height - tol)
            )

        in_box = box_in(radius[:, 0], radius[:, 1], 0.0)
        visible = candidate & opac_ok & in_box

        # ---- ambiguity of the per-Gaussian discrete decisions
        frac_dist = (arg - torch.round(arg)).abs()
        radius_amb = frac_dist <= b["radius_rel"] * arg.clamp_min(1.0)
        r_lo = torch.ceil(arg * (1 - b["radius_rel"]))
        r_hi = torch.ceil(arg * (1 + b["radius_rel"]))
        tol = b["mean2d_abs"]
        box_pess = box_in(r_lo[:, 0], r_lo[:, 1], tol)
        box_opt = box_in(r_hi[:, 0], r_hi[:, 1], -tol)
        box_amb = box_opt & ~box_pess
        opac_amb = (oe - ALPHA_MIN).abs() <= b["alpha_rel"] * ALPHA_MIN
        plane_amb = ((zd - near_plane).abs() <= b["plane_rel"] * max(abs(near_plane), 1e-30)) | (
            (zd - far_plane).abs() <= b["plane_rel"] * abs(far_plane)
        )
        # box ambiguity only matters when the opacity test is (possibly) passed
        maybe_opaque = oe >= ALPHA_MIN * (1 - b["alpha_rel"])
        vis_amb = plane_amb | (candidate & (opac_amb | (box_amb & maybe_opaque)))

    vf = visible.to(dtype)
    out = dict(
        means2d=torch.where(visible[:, None], means2d, torch.zeros_like(means2d)),
        conics=torch.where(visible[:, None], conic, torch.zeros_like(conic)),
        depths=torch.where(visible, zs, torch.zeros_like(zs)),
        radii=(radius * vf[:, None]).long(),
        opacities_eff=torch.where(visible, o_eff, torch.zeros_like(o_eff)),
        visible=visible,
        candidate=candidate,
        visible_ambiguous=vis_amb,
        radius_ambiguous=radius_amb & visible[:, None],
        radius_arg=arg,
        raw=dict(means2d=means2d, conics=conic, depths=zs, opacities_eff=o_eff, cov2d=torch.stack([s00, s01, s11], -1)),
    )
    assert out["radii"].shape == (N, 2)
    return out


# --------------------------------------------------------------------------- rasterization
def _pixel_centres(width, height, dtype, device):
    jj = torch.arange(width, dtype=dtype, device=device) + 0.5
    ii = torch.arange(height, dtype=dtype, device=device) + 0.5
    py, px = torch.meshgrid(ii, jj, indexing="ij")
    return px.reshape(-1), py.reshape(-1)


def _sigma(means2d, conics, px, py):
    """sigma [P, n] and its absolute-term magnitude (for the sigma<0 band)."""
    dx = means2d[None, :, 0] - px[:, None]
    dy = means2d[None, :, 1] - py[:, None]
    a, bb, c = conics[None, :, 0], conics[None, :, 1], conics[None, :, 2]
    sig = 0.5 * (a * dx * dx + c * dy * dy) + bb * dx * dy
    mag = 0.5 * (a.abs() * dx * dx + c.abs() * dy * dy) + (bb * dx * dy).abs()
    return sig, mag


def rasterize_dense(
    means,
    quats,
    scales,
    opacities,
    colors_or_sh,
    viewmat,
    K,
    width,
    height,
    *,
    sh_degree=None,
    extra=None,
    background=None,
    normals=None,
    near_plane=0.01,
    far_plane=1e10,
    eps2d=0.3,
    antialiased=False,
    dtype=torch.float64,
    bands=None,
):
    """Dense reference rasterization.  Returns dict with color [H,W,3], alpha [H,W],
    depth [H,W], extra [H,W,C] (if extra given), normal [H,W,3] (if normals ==
    "shortest_axis"), ambiguous [H,W] bool, T_final [H,W], n_contrib [H,W]
    (number of composited Gaussians), terminated [H,W] bool (the T < 1e-4 stop
    fired), order (visible indices in depth order) and the projection dict
    under "proj".

    Inputs are cast to ``dtype`` (autograd flows back to the caller's tensors).
    """
    b = dict(BANDS, **(bands or {}))
    if normals not in (None, "shortest_axis"):
        raise ValueError(f"normals must be None or 'shortest_axis', got {normals!r}")
    W_, H_ = int(width), int(height)
    means, quats, scales, opacities, colors_or_sh, viewmat, K = (
        t.to(dtype) for t in (means, quats, scales, opacities, colors_or_sh, viewmat, K)
    )
    dev = means.device
    proj = project(
        means, quats, scales, opacities, viewmat, K, W_, H_,
        near_plane=near_plane, far_plane=far_plane, eps2d=eps2d, antialiased=antialiased,
        dtype=dtype, bands=bands,
    )
    campos = camera_center(viewmat)

    # ---- depth order of the visible Gaussians (stable: ties by index)
    vis = proj["visible"]
    idx = torch.nonzero(vis, as_tuple=False)[:, 0]
    zv = proj["raw"]["depths"].detach()[idx]
    _, perm = torch.sort(zv, stable=True)
    order = idx[perm]
    n = order.numel()

    # ---- per-Gaussian features, only for the visible ones (in depth order),
    # so that culled Gaussians cannot inject NaN into the backward pass
    if colors_or_sh.dim() == 3:
        deg = sh_degree_of(colors_or_sh.shape[1]) if sh_degree is None else int(sh_degree)
        d = means[order] - campos[None]
        dirs = d / torch.linalg.vector_norm(d, dim=-1, keepdim=True)
        colors = eval_sh(colors_or_sh[order], dirs, deg)
    elif colors_or_sh.dim() == 2:
        colors = colors_or_sh[order]
    else:
        raise ValueError("colors_or_sh must be [N,3] or [N,K,3]")
    feats = [colors]
    widths = [3]
    if extra is not None:
        extra = extra.to(dtype)
        feats.append(extra[order])
        widths.append(extra.shape[-1])
    if normals == "shortest_axis":
        feats.append(shortest_axis_normals(means[order], quats[order], scales[order], campos))
        widths.append(3)
    feats.append(proj["raw"]["depths"][order][:, None])
    F = torch.cat(feats, dim=-1)  # [n, Ctot], depth order

    px, py = _pixel_centres(W_, H_, dtype, dev)
    P = px.numel()
    m2 = proj["raw"]["means2d"][order]
    con = proj["raw"]["conics"][order]
    oe = proj["raw"]["opacities_eff"][order]
    sig, mag = _sigma(m2, con, px, py)
    alpha_raw = oe[None, :] * torch.exp(-sig)  # [P, n]
    with torch.no_grad():
        ar = alpha_raw.detach()
        valid = (sig.detach() >= 0) & (ar >= ALPHA_MIN)
    alpha = torch.clamp(alpha_raw, max=ALPHA_MAX)
    a = torch.where(valid, alpha, torch.zeros_like(alpha))
    with torch.no_grad():
        T_pre = torch.cumprod(1 - a.detach(), dim=1)  # inclusive transmittance without termination
        keep = ~(T_pre < T_MIN)  # T non-increasing: once below, stays below -> stop before it
        reached = torch.cat([torch.ones(P, 1, dtype=torch.bool, device=dev), keep[:, :-1]], 1) if n else keep
    a2 = torch.where(keep, a, torch.zeros_like(a))
    T_incl = torch.cumprod(1 - a2, dim=1)
    T_excl = torch.cat([torch.ones(P, 1, dtype=dtype, device=dev), T_incl[:, :-1]], 1) if n else T_incl
    w = a2 * T_excl  # [P, n]
    T_final = T_incl[:, -1] if n else torch.ones(P, dtype=dtype, device=dev)

    acc = w @ F  # [P, Ctot]
    alpha_img = 1 - T_final

    if background is None:
        bg = torch.zeros(P, 3, dtype=dtype, device=dev)
    else:
        bgt = background.to(dtype)
        if bgt.shape == (3,):
            bg = bgt[None, :].expand(P, 3)
        elif bgt.shape == (H_, W_, 3):
            bg = bgt.reshape(P, 3)
        else:
            raise ValueError(f"background must be [3] or [H,W,3], got {tuple(bgt.shape)}")

    out = {}
    c0 = 0
    out["color"] = (acc[:, 0:3] + T_final[:, None] * bg).reshape(H_, W_, 3)
    c0 = 3
    if extra is not None:
        C = widths[1]
        out["extra"] = acc[:, c0:c0 + C].reshape(H_, W_, C)
        c0 += C
    if normals == "shortest_axis":
        out["normal"] = acc[:, c0:c0 + 3].reshape(H_, W_, 3)
        c0 += 3
    out["alpha"] = alpha_img.reshape(H_, W_)
    out["depth"] = (acc[:, c0] / torch.clamp_min(alpha_img, 1e-10)).reshape(H_, W_)

    # ---- ambiguity mask (per reason, for diagnostics)
    with torch.no_grad():
        reasons = {}
        zeros_p = torch.zeros(P, dtype=torch.bool, device=dev)
        for k in ("alpha_min", "alpha_max", "T", "sigma", "depth_tie", "visibility"):
            reasons[k] = zeros_p.clone()
        if n:
            sig_d = sig.detach()
            sig_ok = sig_d >= 0
            near_min = (ar - ALPHA_MIN).abs() <= b["alpha_rel"] * ALPHA_MIN
            near_max = (ar - ALPHA_MAX).abs() <= b["alpha_rel"] * ALPHA_MAX
            reasons["alpha_min"] = (near_min & sig_ok & reached).any(1)
            reasons["alpha_max"] = (near_max & sig_ok & reached).any(1)
            reasons["T"] = (valid & reached & ((T_pre - T_MIN).abs() <= b["T_rel"] * T_MIN)).any(1)
            magd = mag.detach()
            sig_amb = (sig_d <= b["sigma_rel"] * magd) & (magd > 0)
            reasons["sigma"] = (sig_amb & (oe.detach()[None, :] >= ALPHA_MIN * (1 - b["alpha_rel"])) & reached).any(1)
            # depth ties: two members of a tie group both contributing
            zs_sorted = zv[perm]
            if n > 1:
                gap = zs_sorted[1:] - zs_sorted[:-1]
                tie = gap <= b["depth_rel"] * zs_sorted[1:].abs()
                if bool(tie.any()):
                    group = torch.cat([torch.zeros(1, dtype=torch.long, device=dev), torch.cumsum(~tie, 0)])
                    contrib = valid & reached
                    for g in torch.unique(group[1:][tie]):
                        members = group == g
                        reasons["depth_tie"] |= contrib[:, members].sum(1) >= 2
        # Gaussians whose visibility itself is ambiguous
        va = proj["visible_ambiguous"] & proj["candidate"]
        if bool(va.any()):
            ia = torch.nonzero(va, as_tuple=False)[:, 0]
            s2, _ = _sigma(proj["raw"]["means2d"].detach()[ia], proj["raw"]["conics"].detach()[ia], px, py)
            ar2 = proj["raw"]["opacities_eff"].detach()[ia][None, :] * torch.exp(-s2)
            reasons["visibility"] = (ar2 >= ALPHA_MIN * (1 - b["alpha_rel"])).any(1)
        amb = zeros_p.clone()
        for v in reasons.values():
            amb |= v
        n_contrib = (valid & keep).sum(1) if n else torch.zeros(P, dtype=torch.long, device=dev)
        terminated = ~keep[:, -1] if n else torch.zeros(P, dtype=torch.bool, device=dev)

    out["ambiguous"] = amb.reshape(H_, W_)
    out["ambiguous_reasons"] = {k: v.reshape(H_, W_) for k, v in reasons.items()}
    out["T_final"] = T_final.reshape(H_, W_)
    out["n_contrib"] = n_contrib.reshape(H_, W_)
    out["terminated"] = terminated.reshape(H_, W_)
    out["proj"] = proj
    out["order"] = order
    return out


