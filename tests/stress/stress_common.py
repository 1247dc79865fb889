"""Builders and the comparison harness of the numerical stress suite (``tests/stress``) and of the full sweep
(``benchmarks/stress_sweep.py``).

Adversarial scenes are built in *camera space* (pixel position, depth) and moved to world space through the
camera, so every case says exactly where its Gaussians land on screen. Two cameras:

* ``axis_camera``: identity rotation, zero translation (campos = 0), chosen focal lengths and principal point.
  Camera-space z of a Gaussian is then bit-exactly its float32 world z (needed for "z == near exactly") and a
  Gaussian on the optical axis projects bit-exactly onto the principal point (needed for "exactly at a pixel
  centre" and for the cube-map edge / corner mirror).
* ``rotated_camera``: the suite's usual rotated camera with fx != fy and an off-centre principal point
  (``conftest.make_camera``), for everything that need not be exact.

``compare`` runs ``warpgs.torch.rasterize`` (float32) and the dense float64 reference on the same float32 inputs,
backpropagates the masked random cotangents of ``conftest.loss_weights`` (zero on pixels the reference flags as
ambiguous) through both, and returns a :class:`Comparison` with the outputs, the gradients and the error
metrics the tests assert on and the sweep prints:

* images: ``abs`` = max |impl - ref| on unambiguous pixels, ``rel`` = abs / max|ref| on them, ``ratio`` = max of
  |impl - ref| / (atol + rtol |ref|) with the tolerances of ``tests/tolerances.py`` (<= 1 passes);
* gradients: ``abs`` = max |g - g_ref|, ``rel`` = abs / max|g_ref|, ``ratio`` = max of
  |g - g_ref| / (GRAD_RTOL |g_ref| + GRAD_ATOL_FRAC[k] max|g_ref|);
* ``nonfinite``: number of NaN/Inf in the implementation's output or gradient (anywhere, masks ignored).

"Unambiguous" is the reference's own mask plus two extensions these inputs need (each documented at its
function): ``ill_conditioned`` (footprints float32 cannot resolve: cond_eff(Sigma_2D) > 1e3, or a mean2d error
estimate > 1e-3 px from world -> camera cancellation; their gradient rows are left out too) and
``culled_side_plane_pixels`` (Gaussians within the plane band that the float64 reference culls but float32 may
keep). ``deferred_compare`` does the same for ``warpgs.torch.render_deferred`` against the float64 chain
reference -> reference_envmap.deferred_ref, and ``warp_pipeline`` for ``warpgs.render`` +
``warpgs.losses.image_loss`` + ``Render.backward`` against reference -> reference_envmap -> reference_loss.
No torch intra-op threads inside (``torch_single_thread``).
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
import sys
from dataclasses import dataclass, field

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
TESTS = os.path.dirname(HERE)
if TESTS not in sys.path:
    sys.path.insert(0, TESTS)

import reference as ref  # noqa: E402
import tolerances as tol  # noqa: E402
from conftest import Scene, grads_of, loss_weights, make_camera, run_impl, run_ref, weighted_loss  # noqa: E402

f64 = torch.float64
f32 = torch.float32

IMAGE_KEYS = ("color", "alpha", "depth", "extra", "normal")
IMAGE_TOL = {  # (atol, rtol), tests/tolerances.py
    "color": (tol.COLOR_ATOL, 0.0),
    "alpha": (tol.ALPHA_ATOL, 0.0),
    "depth": (tol.DEPTH_ATOL, tol.DEPTH_RTOL),
    "extra": (tol.EXTRA_ATOL, tol.EXTRA_RTOL),
    "normal": (tol.NORMAL_ATOL, 0.0),
}
NEAR = 0.01  # the default near plane (conventions)


@contextlib.contextmanager
def torch_single_thread():
    """The dense references are many small torch ops: on a loaded CI box intra-op threads cost more than they
    bring (measured 10 ms vs 60 us per 58k-element op on 2 busy cores). Restores the previous setting."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


def single_threaded(fn):
    @functools.wraps(fn)
    def wrapper(*a, **kw):
        with torch_single_thread():
            return fn(*a, **kw)

    return wrapper


# --------------------------------------------------------------------------- cameras and placement
@dataclass
class Cam:
    viewmat: torch.Tensor  # [4, 4] float32
    K: torch.Tensor  # [3, 3] float32
    width: int
    height: int


def axis_camera(width, height, fx=None, fy=None, cx=None, cy=None) -> Cam:
    """Identity viewmat; defaults fx = 1.1 max(W, H), fy = 0.95 fx, principal point at a pixel centre near the
    middle (so that the optical axis hits a pixel centre exactly)."""
    fx = 1.1 * max(width, height) if fx is None else fx
    fy = 0.95 * fx if fy is None else fy
    cx = math.floor(0.5 * width) + 0.5 if cx is None else cx
    cy = math.floor(0.5 * height) + 0.5 if cy is None else cy
    K = torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=f32)
    return Cam(torch.eye(4, dtype=f32), K, width, height)


def rotated_camera(width, height, seed=0, focal=None) -> Cam:
    gen = torch.Generator().manual_seed(seed)
    viewmat, K = make_camera(width, height, gen, focal=focal)
    return Cam(viewmat.to(f32), K.to(f32), width, height)


def pixel_to_cam(cam: Cam, u, v, z) -> torch.Tensor:
    """Camera-space points [n, 3] (float64) that project to pixel coordinates (u, v) at depth z."""
    K = cam.K.double()
    u, v, z = (torch.as_tensor(a, dtype=f64) for a in (u, v, z))
    u, v, z = torch.broadcast_tensors(u, v, z)
    return torch.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], -1)


def cam_to_world(cam: Cam, t: torch.Tensor) -> torch.Tensor:
    """World points (float32) of camera-space points t [n, 3]: Rv^T (t - tv)."""
    V = cam.viewmat.double()
    return ((t.double() - V[:3, 3]) @ V[:3, :3]).to(f32)


def random_quats(n, gen, norm=(0.5, 1.5)) -> torch.Tensor:
    q = torch.randn(n, 4, generator=gen, dtype=f64)
    q = q / q.norm(dim=-1, keepdim=True)
    lo, hi = norm
    return (q * (lo + (hi - lo) * torch.rand(n, 1, generator=gen, dtype=f64))).to(f32)


def build_scene(cam: Cam, t_cam, quats, scales, opacities, colors, *, extra=None, background=None, normals=None,
                sh_degree=None, **kw) -> Scene:  # fmt: skip
    """A conftest.Scene from camera-space means t_cam [n, 3] and float32-castable per-Gaussian tensors."""
    as32 = lambda x: None if x is None else torch.as_tensor(x).to(f32)  # noqa: E731
    kwargs = dict(kw)
    if normals is not None:
        kwargs["normals"] = normals
    return Scene(cam_to_world(cam, torch.as_tensor(t_cam)), as32(quats), as32(scales), as32(opacities),
                 as32(colors), cam.viewmat, cam.K, cam.width, cam.height, sh_degree, as32(extra), as32(background),
                 kwargs)  # fmt: skip


def background_scene(cam: Cam, n, seed, *, log_scale=(math.log(0.02), math.log(0.2)), depth=(2.0, 6.0), margin=0.1,
                     opacity=(0.1, 0.8), n_extra=1, normals="shortest_axis", background="rgb") -> Scene:  # fmt: skip
    """Ordinary random Gaussians (stratified depths, no float32 depth ties) for the adversarial ones to mix
    with, so that every case also checks that the adversarial Gaussians do not disturb their neighbours."""
    gen = torch.Generator().manual_seed(seed)
    strata = torch.randperm(n, generator=gen).to(f64)
    z = depth[0] + (depth[1] - depth[0]) * (strata + 0.1 + 0.8 * torch.rand(n, generator=gen, dtype=f64)) / n
    u = (-margin + (1 + 2 * margin) * torch.rand(n, generator=gen, dtype=f64)) * cam.width
    v = (-margin + (1 + 2 * margin) * torch.rand(n, generator=gen, dtype=f64)) * cam.height
    lo, hi = log_scale
    sc = torch.exp(lo + (hi - lo) * torch.rand(n, 3, generator=gen, dtype=f64))
    op = opacity[0] + (opacity[1] - opacity[0]) * torch.rand(n, generator=gen, dtype=f64)
    col = torch.rand(n, 3, generator=gen, dtype=f64)
    ex = torch.randn(n, n_extra, generator=gen, dtype=f64) if n_extra else None
    bg = torch.rand(3, generator=gen, dtype=f64) if background == "rgb" else None
    return build_scene(cam, pixel_to_cam(cam, u, v, z), random_quats(n, gen), sc, op, col, extra=ex, background=bg,
                       normals=normals)  # fmt: skip


def concat(base: Scene, **adv) -> Scene:
    """base + adversarial Gaussians appended (adv: means (world), quats, scales, opacities, colors_or_sh[, extra])."""
    n = adv["means"].shape[0]
    gen = torch.Generator().manual_seed(n)
    out = Scene(**{**base.__dict__})
    out.kwargs = dict(base.kwargs)
    for k in ("means", "quats", "scales", "opacities", "colors_or_sh"):
        setattr(out, k, torch.cat([getattr(base, k), torch.as_tensor(adv[k]).to(f32)], 0))
    if base.extra is not None:
        ex = adv.get("extra")
        if ex is None:
            ex = torch.randn(n, base.extra.shape[1], generator=gen)
        out.extra = torch.cat([base.extra, torch.as_tensor(ex).to(f32)], 0)
    return out


def adversarial(cam: Cam, t_cam, scales, *, quats=None, opacities=0.7, seed=0, extra_dim=1):
    """dict of adversarial Gaussians for :func:`concat` (world means from camera-space t_cam)."""
    t_cam = torch.as_tensor(t_cam, dtype=f64).reshape(-1, 3)
    n = t_cam.shape[0]
    gen = torch.Generator().manual_seed(1000 + seed)
    sc = torch.as_tensor(scales, dtype=f64)
    sc = sc.expand(n, 3) if sc.dim() <= 1 and sc.numel() in (1, 3) else sc.reshape(n, 3)
    q = random_quats(n, gen) if quats is None else torch.as_tensor(quats, dtype=f32).expand(n, 4)
    op = torch.as_tensor(opacities, dtype=f64).expand(n)
    return dict(means=cam_to_world(cam, t_cam), quats=q, scales=sc.clone(), opacities=op.clone(),
                colors_or_sh=torch.rand(n, 3, generator=gen, dtype=f64),
                extra=torch.randn(n, extra_dim, generator=gen, dtype=f64))  # fmt: skip


# --------------------------------------------------------------------------- comparison
@dataclass
class Comparison:
    out: dict
    ref: dict
    g_impl: dict
    g_ref: dict
    metrics: dict = field(default_factory=dict)  # name -> dict(abs, rel, ratio, nonfinite)

    @property
    def ambiguous_fraction(self) -> float:
        return float(self.ref["ambiguous"].double().mean())

    def nonfinite(self) -> dict:
        return {k: m["nonfinite"] for k, m in self.metrics.items() if m["nonfinite"]}


def _nonfinite(t) -> int:
    return int((~torch.isfinite(t.detach().cpu())).sum()) if t is not None and t.is_floating_point() else 0


def image_metrics(out, r, keys):
    amb = r["ambiguous"]
    ok = ~amb
    res = {}
    for k in keys:
        if k not in r:
            continue
        a = out[k].detach().cpu().to(f64)
        e = r[k].detach().cpu().to(f64)
        m = ok if a.dim() == 2 else ok[..., None].expand_as(a)
        nf = _nonfinite(out[k])
        if bool(m.any()):
            err = torch.nan_to_num((a - e).abs()[m], nan=math.inf)
            atol, rtol = IMAGE_TOL[k]
            scale = e.abs()[m].max().item()
            res[k] = dict(abs=err.max().item(), rel=err.max().item() / max(scale, 1e-30),
                          ratio=(err / (atol + rtol * e.abs()[m])).max().item(), nonfinite=nf)  # fmt: skip
        else:
            res[k] = dict(abs=0.0, rel=0.0, ratio=0.0, nonfinite=nf)
    return res


def grad_metrics(gi, gr, keys=None, rows=None):
    """Gradient metrics; ``rows`` [N] bool selects the per-Gaussian rows compared (all by default; background is
    never row-masked). Non-finite values are counted over every row."""
    res = {}
    for k in keys or gr.keys():
        a, e = gi[k], gr[k]
        nf = int((~torch.isfinite(a)).sum())
        if rows is not None and k != "background" and a.shape[0] == rows.shape[0]:
            a, e = a[rows], e[rows]
        scale = e.abs().max().item() if e.numel() else 0.0
        err = (a - e).abs()
        err = torch.where(torch.isfinite(err), err, torch.full_like(err, math.inf))
        floor = tol.GRAD_ATOL_FRAC.get(k, 2e-4) * scale if scale > 0 else 1e-12
        res[f"grad_{k}"] = dict(abs=err.max().item() if err.numel() else 0.0,
                                rel=(err.max().item() / scale if scale > 0 else 0.0) if err.numel() else 0.0,
                                ratio=(err / (tol.GRAD_RTOL * e.abs() + floor)).max().item() if err.numel() else 0.0,
                                nonfinite=nf, scale=scale)  # fmt: skip
    return res


def camera_coordinate_error(scene: Scene) -> tuple[torch.Tensor, torch.Tensor]:
    """(t [N, 3] camera coordinates in float64, err [N, 3]): a bound (10x float32's ~1e-7 relative rounding) on the
    error of the kernel's float32 t = Rv mean + tv: 1e-6 times the terms that round, i.e. the products
    Rv_kj mean_j with Rv_kj not in {0, +-1}, plus all of S_k = sum_j |Rv_kj mean_j| + |tv_k| when more than one
    term is nonzero (an axis-aligned camera at the origin transforms exactly: zero error)."""
    V = scene.viewmat.double()
    m = scene.means.double()
    t = m @ V[:3, :3].T + V[:3, 3]
    terms = torch.cat([m[:, None, :] * V[None, :3, :3], V[None, :3, 3, None].expand(m.shape[0], 3, 1)], -1)  # [N,3,4]
    exact_factor = (V[:3, :3] == 0) | (V[:3, :3].abs() == 1)  # [3, 3]
    inexact = (terms[..., :3].abs() * (~exact_factor)[None].to(f64)).sum(-1)
    several = (terms != 0).sum(-1) > 1
    return t, 1e-6 * (inexact + torch.where(several, terms.abs().sum(-1), torch.zeros_like(inexact)))


def ill_conditioned(scene: Scene, r: dict, cond_max: float, pos_max: float = 1e-3, near_plane: float = NEAR,
                    far_plane: float = 1e10):  # fmt: skip
    """(pixels [H, W], Gaussians [N]): visible Gaussians whose footprint float32 cannot resolve, and the pixels
    where that can show. Two input-conditioning limits of any float32 rasterizer (the implementation and the
    float32 run of the reference show the same errors, benchmarks/stress_sweep.py), estimated with 10x margin:

    * the conic. Sigma_2D = J Rv (R S^2 R^T) Rv^T J^T carries an absolute error of ~1e-7 of its largest
      *contributing* term |J|_F^2 max(s)^2 (the 3D covariance is formed first, so its big axis enters even when it
      points along the ray), and the conic is its inverse: sigma is off by up to ~3e-7 cond_eff relative (measured),
      cond_eff = max(lambda_max(Sigma_2D), |J|_F^2 max(s)^2) / lambda_min(Sigma_2D) (eps2d included). Flagged
      when cond_eff > cond_max; then delta_cov = 3e-6 cond_eff (plus the depth term below, capped at 1).
    * the position. t = Rv mean + tv cancels when the camera-space depth is small next to the terms it sums (a
      Gaussian near the near plane seen from a camera away from the origin): camera coordinate k is off by up to
      e_k (``camera_coordinate_error``, ~1e-6 S_k, S_k = sum_j |Rv_kj mean_j| + |tv_k|), so mean2d by up to
      dmu = (f / z) (max(e_x, e_y) + max(|x/z|, |y/z|) e_z) + 1e-6 |mean2d| px and the conic by 2 e_z / z.
      Flagged when dmu > pos_max px (ordinary Gaussians of these scenes: ~1e-4 px). A Gaussian whose depth is
      within e_z of the near or far plane may be culled by float32 although float64 keeps it: every pixel it may
      reach is flagged.

    For a flagged Gaussian, with dsigma = delta_cov sigma + |grad sigma| dmu, a pixel is flagged when it may be
    reached (o_eff exp(-(sigma - dsigma)) >= (1 - alpha_rel)/255) and either is not reached in float64 or its
    alpha may move by more than 2e-6 (alpha dsigma > 2e-6, a tenth of COLOR_ATOL). Huge faint Gaussians with
    sigma ~0 on every pixel stay compared. The returned Gaussians (rows left out of gradient comparisons) are the
    ill-conditioned ones and the position-limited ones that flag at least one pixel."""
    proj = r["proj"]
    H, W = r["alpha"].shape
    cv = proj["raw"]["cov2d"].detach()
    tr = cv[:, 0] + cv[:, 2]
    det = cv[:, 0] * cv[:, 2] - cv[:, 1] ** 2
    disc = torch.sqrt(torch.clamp_min(0.25 * tr * tr - det, 0.0))
    lmax = 0.5 * tr + disc
    lmin = det / torch.where(lmax > 0, lmax, torch.ones_like(lmax))
    t, terr = camera_coordinate_error(scene)
    K = scene.K.double()
    fx, fy = K[0, 0], K[1, 1]
    cx, cy = K[0, 2], K[1, 2]
    z = torch.where(t[:, 2].abs() > 1e-30, t[:, 2], torch.ones_like(t[:, 2]))
    tfx, tfy = 0.5 * W / fx, 0.5 * H / fy  # the Jacobian's FOV clamp (conventions)
    tx = z * torch.clamp(t[:, 0] / z, -(cx / fx + 0.3 * tfx), (W - cx) / fx + 0.3 * tfx)
    ty = z * torch.clamp(t[:, 1] / z, -(cy / fy + 0.3 * tfy), (H - cy) / fy + 0.3 * tfy)
    jf2 = (fx * fx + fy * fy) / z**2 + ((fx * tx) ** 2 + (fy * ty) ** 2) / z**4
    smax2 = scene.scales.double().abs().max(-1).values ** 2
    cond = torch.maximum(lmax, jf2 * smax2) / torch.clamp_min(lmin, 1e-300)
    dz_rel = terr[:, 2] / z.abs()
    dmu = (max(fx, fy) / z.abs()) * (terr[:, :2].max(-1).values + (t[:, :2] / z[:, None]).abs().max(-1).values
                                     * terr[:, 2])  # fmt: skip
    dmu = dmu + 1e-6 * proj["raw"]["means2d"].detach().abs().max(-1).values
    cond_bad = ~(cond <= cond_max)
    delta = torch.clamp(torch.where(cond_bad, 3e-6 * cond, torch.zeros_like(cond)) + 2.0 * dz_rel, max=1.0)
    at_plane = ((t[:, 2] - near_plane).abs() < terr[:, 2]) | ((t[:, 2] - far_plane).abs() < terr[:, 2])
    limited = cond_bad | ~(dmu <= pos_max) | at_plane
    bad_g = (proj["visible"] | proj["visible_ambiguous"]) & proj["candidate"] & limited
    pix = torch.zeros(H, W, dtype=torch.bool)
    if bool(bad_g.any()):
        ia = torch.nonzero(bad_g, as_tuple=False)[:, 0]
        jj = torch.arange(W, dtype=f64) + 0.5
        ii = torch.arange(H, dtype=f64) + 0.5
        py, px = torch.meshgrid(ii, jj, indexing="ij")
        px, py = px.reshape(-1), py.reshape(-1)
        m2 = proj["raw"]["means2d"].detach()[ia]
        con = proj["raw"]["conics"].detach()[ia]
        dx = m2[None, :, 0] - px[:, None]
        dy = m2[None, :, 1] - py[:, None]
        a_, b_, c_ = con[None, :, 0], con[None, :, 1], con[None, :, 2]
        sig = 0.5 * (a_ * dx * dx + c_ * dy * dy) + b_ * dx * dy
        grad = torch.sqrt((a_ * dx + b_ * dy) ** 2 + (b_ * dx + c_ * dy) ** 2)
        dsig = delta[ia][None, :] * sig.abs() + grad * dmu[ia][None, :]
        oe = proj["raw"]["opacities_eff"].detach()[ia][None, :]
        thr = (1 - ref.BANDS["alpha_rel"]) / 255.0
        may_reach = oe * torch.exp(-(sig - dsig)) >= thr
        a_raw = oe * torch.exp(-sig)
        moves = (a_raw < 1.0 / 255.0) | (a_raw * dsig > 2e-6) | at_plane[ia][None, :]
        hit = may_reach & moves
        pix = hit.any(1).reshape(H, W)
        # rows left out of gradient comparisons: ill-conditioned conics, and position-limited Gaussians that
        # flag a pixel (a Gaussian whose position error cannot show on any pixel keeps its gradient compared)
        rows = bad_g.clone()
        rows[ia] = cond_bad[ia] | hit.any(0)
        bad_g = rows
    return pix, bad_g


def culled_side_plane_pixels(scene: Scene, r: dict, near_plane=NEAR, far_plane=1e10, **kw) -> torch.Tensor:
    """Pixels [H, W] reached by Gaussians the reference culls by the near/far test although their depth lies within
    the reference's plane band (``visible_ambiguous`` and not ``candidate``): float32 may keep them (e.g. z ==
    float32(0.01) passes the kernel's float32 test z >= float32(near) but fails the reference's float64 one).
    The reference flags visibility ambiguity only for candidates (it has no footprint for the others), so the
    footprint is recomputed here with the planes widened. The same for Gaussians culled in float64 whose depth is
    within the float32 error bound of the camera transform (``camera_coordinate_error``) of a plane (a camera away
    from the origin: the reference's relative band is far too narrow there)."""
    p = r["proj"]
    t, terr = camera_coordinate_error(scene)
    z, dz = t[:, 2], terr[:, 2]
    near_f32 = ((z - near_plane).abs() < dz) | ((z - far_plane).abs() < dz)
    sel = (p["visible_ambiguous"] | near_f32) & ~p["candidate"]
    H, W = r["alpha"].shape
    if not bool(sel.any()):
        return torch.zeros(H, W, dtype=torch.bool)
    idx = torch.nonzero(sel, as_tuple=False)[:, 0]
    kw = {k: v for k, v in kw.items() if k in ("eps2d", "antialiased")}
    widen = float(dz[idx].max()) + 1e-5 * abs(near_plane)
    q = ref.project(scene.means[idx], scene.quats[idx], scene.scales[idx], scene.opacities[idx], scene.viewmat,
                    scene.K, W, H, near_plane=near_plane - widen, far_plane=far_plane * (1 + 1e-5) + widen, **kw)
    cand = q["candidate"]
    if not bool(cand.any()):
        return torch.zeros(H, W, dtype=torch.bool)
    jj = torch.arange(W, dtype=f64) + 0.5
    ii = torch.arange(H, dtype=f64) + 0.5
    py, px = torch.meshgrid(ii, jj, indexing="ij")
    px, py = px.reshape(-1), py.reshape(-1)
    m2 = q["raw"]["means2d"].detach()[cand]
    con = q["raw"]["conics"].detach()[cand]
    dx = m2[None, :, 0] - px[:, None]
    dy = m2[None, :, 1] - py[:, None]
    sig = 0.5 * (con[None, :, 0] * dx * dx + con[None, :, 2] * dy * dy) + con[None, :, 1] * dx * dy
    ar = q["raw"]["opacities_eff"].detach()[cand][None, :] * torch.exp(-sig)
    return (ar >= (1 - ref.BANDS["alpha_rel"]) / 255.0).any(1).reshape(H, W)


@single_threaded
def compare(scene: Scene, device="cpu", keys=IMAGE_KEYS, seed=1234, bands=None, grad=True, cond_max=1e3,
            **extra_kw) -> Comparison:  # fmt: skip
    """Implementation (float32) vs the dense float64 reference on the same inputs, forward and (masked-cotangent)
    backward. ``bands`` goes to the reference only (e.g. ``dict(depth_rel=-1.0)`` for exact depth ties).
    ``cond_max``: pixels reached by a Gaussian with cond(Sigma2D) above it are added to the ambiguity mask
    (:func:`ill_conditioned`; None: off); ``ref["ambiguous_reasons"]["ill_conditioned"]`` records them, and so are
    the pixels of :func:`culled_side_plane_pixels` (``["plane_culled_side"]``)."""
    r, rl = run_ref(scene, grad=grad, bands=bands, **extra_kw)
    kw = {**scene.kwargs, **extra_kw}
    plane = culled_side_plane_pixels(scene, r, near_plane=kw.get("near_plane", NEAR),
                                     far_plane=kw.get("far_plane", 1e10),
                                     **{k: v for k, v in kw.items() if k in ("eps2d", "antialiased")})  # fmt: skip
    r["ambiguous_reasons"]["plane_culled_side"] = plane
    r["ambiguous"] = r["ambiguous"] | plane
    if cond_max is not None:
        pix, bad_g = ill_conditioned(scene, r, cond_max, near_plane=kw.get("near_plane", NEAR),
                                     far_plane=kw.get("far_plane", 1e10))  # fmt: skip
        r["ambiguous_reasons"]["ill_conditioned"] = pix
        r["ill_conditioned_gaussians"] = bad_g
        r["ambiguous"] = r["ambiguous"] | pix
    out, lv = run_impl(scene, device, grad=grad, **extra_kw)
    if grad:
        W = loss_weights(r, seed=seed, keys=keys)
        weighted_loss(out, W).backward()
        weighted_loss(r, W).backward()
        gi, gr = grads_of(lv), grads_of(rl)
    else:
        gi, gr = {}, {}
    c = Comparison(out, r, gi, gr)
    c.metrics.update(image_metrics(out, r, [k for k in keys if k in r]))
    rows = None if cond_max is None else ~r["ill_conditioned_gaussians"]
    if grad:
        c.metrics.update(grad_metrics(gi, gr, rows=rows))
    for k in ("means2d", "conics", "depths"):
        c.metrics.setdefault(f"proj_{k}", dict(abs=0.0, rel=0.0, ratio=0.0, nonfinite=_nonfinite(out[k])))
    return c


def assert_finite(c: Comparison, note=""):
    bad = c.nonfinite()
    assert not bad, f"non-finite values in {bad} {note}"


def assert_within(c: Comparison, skip=(), note=""):
    """Every metric's tolerance ratio <= 1 (tests/tolerances.py), except the names in ``skip``."""
    failed = {k: m for k, m in c.metrics.items() if k not in skip and m["ratio"] > 1.0}
    assert not failed, "outside tolerance: " + "; ".join(
        f"{k}: ratio {m['ratio']:.3g} (abs {m['abs']:.3g}, rel {m['rel']:.3g})" for k, m in failed.items()
    ) + f" {note}"


def visible(c: Comparison) -> torch.Tensor:
    return (c.out["radii"].detach().cpu() > 0).all(-1)


# --------------------------------------------------------------------------- deferred pipeline
def to_sh(colors: torch.Tensor, degree=0, seed=0, ac=0.1) -> torch.Tensor:
    """[N, (degree+1)^2, 3] SH whose DC term gives ``colors`` (before the view-dependent bands, amplitude ac)."""
    n = colors.shape[0]
    k = (degree + 1) ** 2
    gen = torch.Generator().manual_seed(seed)
    sh = ac * torch.randn(n, k, 3, generator=gen, dtype=f64)
    sh[:, 0] = (colors.double() - 0.5) / ref.SH_C0
    return sh.to(f32)


def random_tex(L, seed=0, lo=-3.0, hi=3.0) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return (lo + (hi - lo) * torch.rand(6, L, L, 3, generator=gen, dtype=f64)).to(f32)


@dataclass
class DeferredCase:
    scene: Scene  # colors_or_sh is SH [N, K, 3], sh_degree set
    refl: torch.Tensor  # [N] activated strengths
    tex: torch.Tensor  # [6, L, L, 3] raw texels
    activation: str = "sigmoid"


DEFERRED_INPUTS = ("means", "quats", "scales", "opacities", "sh", "refl", "envmap_raw")


def deferred_reference(case: DeferredCase, bands=None, raw=False):
    """Float64 reference of render_deferred on leaves (activated inputs, or raw ones with ``raw``: log_scales,
    opacity_logits, refl_logits). Returns (leaves, image, raster_out, aux, ambiguous)."""
    sc = case.scene
    lv = dict(means=sc.means, quats=sc.quats, scales=sc.scales, opacities=sc.opacities, sh=sc.colors_or_sh,
              refl=case.refl, envmap_raw=case.tex)  # fmt: skip
    lv = {k: v.detach().to(f64).clone() for k, v in lv.items()}
    if raw:
        lv["scales"] = lv["scales"].log()
        lv["opacities"] = torch.logit(lv["opacities"])
        lv["refl"] = torch.logit(lv["refl"])
    for v in lv.values():
        v.requires_grad_(True)
    scales, opac, refl = lv["scales"], lv["opacities"], lv["refl"]
    if raw:
        scales, opac, refl = scales.exp(), torch.sigmoid(opac), torch.sigmoid(refl)
    vm, K = sc.viewmat.to(f64), sc.K.to(f64)
    bg = None if sc.background is None else sc.background.to(f64)
    out = ref.rasterize_dense(lv["means"], lv["quats"], scales, opac, lv["sh"], vm, K, sc.width, sc.height,
                              sh_degree=sc.sh_degree, extra=refl[:, None], background=bg, normals="shortest_axis",
                              bands=bands, **{k: v for k, v in sc.kwargs.items() if k != "normals"})  # fmt: skip
    import reference_envmap as ref_env

    image, aux = ref_env.deferred_ref(out["color"], out["normal"], out["extra"][..., 0], out["alpha"], vm, K,
                                      lv["envmap_raw"], case.activation, return_aux=True)  # fmt: skip
    amb = out["ambiguous"] | aux["ambiguous"]
    return lv, image, out, aux, amb


@single_threaded
def deferred_compare(case: DeferredCase, device="cpu", seed=7, bands=None, mask=None, cond_max=1e3,
                     normal_min=None, cube_mask=True) -> Comparison:  # fmt: skip
    """warpgs.torch.render_deferred (float32) vs the float64 reference chain, with random cotangents on the final
    image zeroed on ambiguous pixels (rasterizer bands, the reference's cube-map line/edge bands, ill-conditioned
    covariances, plus ``mask``; with ``normal_min``, the cotangent is also zeroed where the splatted normal is
    shorter than it: there the float32 normal's absolute error ~1e-7 makes dL/dN ~ 1/|N| meaningless to compare).
    The forward image and reflection are compared on every unambiguous pixel with their tolerance widened by
    twice the float64 stage's own response to the float32 maps' error (|stage(maps32) - stage(maps64)|).
    ``cube_mask=False`` drops the
    reference's cube-map band (for constructions whose reflected rays sit *exactly* on edges in float32 and a
    hair inside the same face in float64, where both pick the same face and cell by construction)."""
    import warpgs.torch as wgt

    sc = case.scene
    lv, image, rout, aux, amb = deferred_reference(case, bands=bands)
    reasons = dict(rout["ambiguous_reasons"], cube=aux["ambiguous"])
    if not cube_mask:
        amb = rout["ambiguous"].clone()
        reasons.pop("cube")
    plane = culled_side_plane_pixels(sc, rout)
    reasons["plane_culled_side"] = plane
    amb = amb | plane
    if cond_max is not None:
        pix, bad_g = ill_conditioned(sc, rout, cond_max)
        reasons["ill_conditioned"] = pix
        amb = amb | pix
    else:
        bad_g = torch.zeros(sc.n, dtype=torch.bool)
    if mask is not None:
        reasons["extra_mask"] = mask
        amb = amb | mask
    cot_mask = amb
    if normal_min is not None:  # backward only: the forward tolerance already absorbs the maps' error
        short = rout["normal"].detach().norm(dim=-1) < normal_min
        reasons["short_normal"] = short
        cot_mask = amb | short
    gen = torch.Generator().manual_seed(seed)
    Wt = torch.randn(image.shape, generator=gen, dtype=f64) * (~cot_mask)[..., None]
    (image * Wt).sum().backward()
    dev = torch.device(device)
    ins = {k: v.detach().to(f32).to(dev).requires_grad_(True) for k, v in lv.items()}
    bg = None if sc.background is None else sc.background.to(dev)
    out = wgt.render_deferred(ins["means"], ins["quats"], ins["scales"], ins["opacities"], ins["sh"], ins["refl"],
                              ins["envmap_raw"], sc.viewmat.to(dev), sc.K.to(dev), sc.width, sc.height,
                              sh_degree=sc.sh_degree, background=bg, activation=case.activation,
                              **{k: v for k, v in sc.kwargs.items() if k != "normals"})  # fmt: skip
    (out["image"] * Wt.to(f32).to(dev)).sum().backward()
    gi = {k: (torch.zeros_like(v) if v.grad is None else v.grad).detach().cpu().to(f64) for k, v in ins.items()}
    gr = {k: v.grad.detach().clone() for k, v in lv.items()}
    r = dict(image=image.detach(), reflection=aux["refl_color"].detach(), color=rout["color"].detach(),
             normal=rout["normal"].detach(), alpha=rout["alpha"].detach(), ambiguous=amb, cotangent_mask=cot_mask,
             ambiguous_reasons=reasons,
             raster=rout, ill_conditioned_gaussians=bad_g)  # fmt: skip
    # the deferred stage in float64 on the implementation's own (float32) maps: its distance to the full float64
    # chain is the exact stage's response to the maps' float32 error (which the map metrics bound); the final
    # image and the reflection are allowed that, twice, on top of the stage's own float32 tolerance
    import reference_envmap as ref_env

    with torch.no_grad():
        o64 = {k: out[k].detach().cpu().to(f64) for k in ("color", "normal", "strength", "alpha")}
        st_img, st_aux = ref_env.deferred_ref(o64["color"], o64["normal"], o64["strength"], o64["alpha"],
                                              sc.viewmat.to(f64), sc.K.to(f64), case.tex.to(f64), case.activation,
                                              return_aux=True)  # fmt: skip
    r["image_stage"], r["reflection_stage"] = st_img, st_aux["refl_color"]
    c = Comparison(out, r, gi, gr)
    ok = ~amb
    stage_ok = ok & ~st_aux["ambiguous"]
    specs = [("image", "image", (2e-5, 2e-5), "image_stage", ok), ("reflection", "reflection", (2e-5, 2e-5),
             "reflection_stage", ok), ("image_stage", "image", (2e-5, 2e-5), None, stage_ok),
             ("reflection_stage", "reflection", (2e-5, 2e-5), None, stage_ok),
             ("normal", "normal", IMAGE_TOL["normal"], None, ok), ("color", "color", IMAGE_TOL["color"], None, ok),
             ("alpha", "alpha", IMAGE_TOL["alpha"], None, ok)]  # fmt: skip
    for name, k, (atol, rtol), prop, mk in specs:
        a = out[k].detach().cpu().to(f64)
        e = r[name if name.endswith("_stage") else k].to(f64)
        lim = atol + rtol * e.abs()
        if prop is not None:
            lim = lim + 2.0 * (r[prop] - e).abs()
        m = mk if a.dim() == 2 else mk[..., None].expand_as(a)
        nf = _nonfinite(out[k])
        if bool(m.any()):
            err = torch.nan_to_num((a - e).abs()[m], nan=math.inf)
            c.metrics[name] = dict(abs=err.max().item(), rel=err.max().item() / max(e.abs()[m].max().item(), 1e-30),
                                   ratio=(err / lim[m]).max().item(), nonfinite=nf)  # fmt: skip
        else:
            c.metrics[name] = dict(abs=0.0, rel=0.0, ratio=0.0, nonfinite=nf)
    names = dict(sh="colors_or_sh", refl="extra", envmap_raw="background")  # tolerance classes of the same kind
    rows = ~bad_g
    for k in DEFERRED_INPUTS:
        a, e = gi[k], gr[k]
        nf = int((~torch.isfinite(a)).sum())
        if k != "envmap_raw":
            a, e = a[rows], e[rows]
        scale = e.abs().max().item() if e.numel() else 0.0
        err = (a - e).abs()
        err = torch.where(torch.isfinite(err), err, torch.full_like(err, math.inf))
        atol_frac = tol.GRAD_ATOL_FRAC.get(names.get(k, k), 2e-4)
        atol_frac = max(atol_frac, DEFERRED_GRAD_ATOL_FRAC)
        floor = atol_frac * scale if scale > 0 else 1e-12
        c.metrics[f"grad_{k}"] = dict(abs=err.max().item() if err.numel() else 0.0,
                                      rel=err.max().item() / scale if scale > 0 and err.numel() else 0.0,
                                      ratio=(err / (tol.GRAD_RTOL * e.abs() + floor)).max().item() if err.numel()
                                      else 0.0, nonfinite=nf, scale=scale)  # fmt: skip
    return c


# the end-to-end tests' floor for every gradient of the deferred chain (tests/test_end_to_end.py)
DEFERRED_GRAD_ATOL_FRAC = 2e-4


# --------------------------------------------------------------------------- Warp-level pipeline
def _wp_vec3(a, device):
    import warp as wp

    return wp.array(np.ascontiguousarray(np.asarray(a, np.float32)), dtype=wp.vec3, device=device)


@single_threaded
def warp_pipeline(case: DeferredCase, target: torch.Tensor, device="cpu", seed=7, cond_max=1e3, bands=None):
    """``warpgs.render`` (deferred) -> ``warpgs.losses.image_loss`` -> ``Render.backward`` on raw parameters
    (log scales, logits), twice: with the loss gradient itself (everything must be finite) and with the loss
    gradient zeroed on ambiguous pixels, compared with the float64 reference chain backpropagating the same
    cotangent (the SSIM window spreads a pixel's cotangent over its neighbours, so ambiguous pixels cannot be
    masked out of the loss itself, only out of the cotangent). Returns a dict with the raw outputs and metrics."""
    import warp as wp

    import reference_loss as ref_loss
    import warpgs
    from warpgs.losses import image_loss

    sc = case.scene
    lv, image, rout, aux, amb = deferred_reference(case, bands=bands, raw=True)
    amb = amb | culled_side_plane_pixels(sc, rout)
    if cond_max is not None:
        pix, bad_g = ill_conditioned(sc, rout, cond_max)
        amb = amb | pix
    else:
        bad_g = torch.zeros(sc.n, dtype=torch.bool)
    L_ref, l1_ref, ssim_ref = ref_loss.image_loss(image, target.to(f64))
    (v_image_ref,) = torch.autograd.grad(L_ref, image, retain_graph=True)

    params = dict(means=lv["means"], quats=lv["quats"], log_scales=lv["scales"], opacity_logits=lv["opacities"],
                  sh=lv["sh"], refl_logits=lv["refl"])  # fmt: skip
    g = warpgs.Gaussians.from_numpy({k: v.detach().numpy() for k, v in params.items()}, device=device)
    cam = warpgs.Camera(sc.viewmat.numpy(), sc.K.numpy(), sc.width, sc.height)
    env = warpgs.EnvMap(_wp_vec3(case.tex.numpy(), device), case.activation)
    bg = (0.0, 0.0, 0.0) if sc.background is None else sc.background.numpy()
    kw = {k: v for k, v in sc.kwargs.items() if k in ("antialiased", "near_plane", "far_plane")}
    r = warpgs.render(g, cam, env, mode="deferred", sh_degree=sc.sh_degree, background=bg, **kw)
    y = _wp_vec3(target.numpy(), device)
    values, v_image = image_loss(r.image, y)
    v_full = v_image.numpy().copy()
    grads_full = {k: (None if v is None else v.numpy().copy()) for k, v in r.backward(v_image).as_dict().items()}
    maps = r.maps()

    v_masked = v_full * (~amb).numpy()[..., None]
    grads = r.backward(wp.array(v_masked.astype(np.float32), dtype=wp.vec3, device=device)).as_dict()
    names = dict(means="means", quats="quats", log_scales="scales", opacity_logits="opacities", sh="sh",
                 refl_logits="refl", envmap="envmap_raw")  # fmt: skip
    gr = torch.autograd.grad(image, [lv[names[k]] for k in names], grad_outputs=torch.from_numpy(v_masked).to(f64),
                             allow_unused=True)  # fmt: skip
    res = dict(values=values, ref_values=(L_ref.item(), l1_ref.item(), ssim_ref.item()), image=maps["final"],
               ref_image=image.detach().numpy(), ambiguous=amb.numpy(), v_image=v_full,
               v_image_ref=v_image_ref.detach().numpy(), grads_full=grads_full, metrics={})  # fmt: skip
    nf = lambda a: 0 if a is None else int((~np.isfinite(a)).sum())  # noqa: E731
    m = res["metrics"]
    ok = ~res["ambiguous"]
    err = np.abs(res["image"] - res["ref_image"])[ok]
    m["image"] = dict(abs=float(err.max()) if err.size else 0.0, rel=float(err.max() / np.abs(res["ref_image"]).max())
                      if err.size else 0.0, ratio=float((err / (2e-5 + 2e-5 * np.abs(res["ref_image"][ok]))).max())
                      if err.size else 0.0, nonfinite=nf(res["image"]))  # fmt: skip
    m["loss"] = dict(abs=abs(values["loss"] - L_ref.item()), rel=abs(values["loss"] - L_ref.item()) / max(L_ref.item(),
                     1e-30), ratio=abs(values["loss"] - L_ref.item()) / 1e-5,
                     nonfinite=int(not all(math.isfinite(v) for v in values.values())))  # fmt: skip
    vi, vr = res["v_image"], res["v_image_ref"]
    scale = np.abs(vr).max()
    e = np.abs(vi - vr)
    # dL/dimage is evaluated at the float32 image (vs the float64 one), so it carries the image error through
    # the SSIM Hessian: the loss tests' smooth-image bound (4e-4 max|e|) with 1e-3 relative
    m["grad_image"] = dict(abs=float(e.max()), rel=float(e.max() / scale), ratio=float((e / (1e-3 * np.abs(vr) +
                           4e-4 * scale)).max()), nonfinite=nf(vi))  # fmt: skip
    rows = (~bad_g).numpy()
    for (k, name), t in zip(names.items(), gr):
        a = grads[k].numpy().astype(np.float64).reshape(tuple(lv[name].shape))
        e_ = np.zeros_like(a) if t is None else t.detach().numpy()
        if k != "envmap":
            a, e_ = a[rows], e_[rows]
        sc_ = np.abs(e_).max() if e_.size else 0.0
        err = np.abs(a - e_)
        err = np.where(np.isfinite(err), err, np.inf)
        floor = DEFERRED_GRAD_ATOL_FRAC * sc_ if sc_ > 0 else 1e-12
        m[f"grad_{k}"] = dict(abs=float(err.max()) if err.size else 0.0,
                              rel=float(err.max() / sc_) if sc_ > 0 and err.size else 0.0,
                              ratio=float((err / (tol.GRAD_RTOL * np.abs(e_) + floor)).max()) if err.size else 0.0,
                              nonfinite=nf(grads_full[k]) + nf(grads[k].numpy()), scale=float(sc_))  # fmt: skip
    return res
