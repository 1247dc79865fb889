"""Numerical stress suite, deferred reflection: cube-map edges and corners, normals of length ~0, and adversarial
Gaussians through the whole deferred pipeline, both ``warpgs.torch.render_deferred`` (autograd) and the
Warp-level ``warpgs.render`` + ``warpgs.losses.image_loss`` + ``Render.backward``, against the float64
reference chain (``reference`` -> ``reference_envmap.deferred_ref`` -> ``reference_loss``).

Tolerances (float32 vs float64 on the same float32 inputs):

* final image and reflected colour: 2e-5 + 2e-5 |ref| (tests/test_deferred.py); splatted maps: tests/tolerances.py;
* gradients of the whole chain: GRAD_RTOL |g| + 2e-4 max|g| per input (tests/test_end_to_end.py);
* loss value 1e-5 absolute; dL/dimage 1e-3 |ref| + 4e-4 max|ref| (it is evaluated at the float32 image; the loss
  tests' smooth-image bound);
* the deferred stage alone on the implementation's own maps (``test_short_normals_*``): tests/test_deferred.py's
  bounds, dL/dN per pixel 1e-4 |ref| + 1e-4 (|ref row| + median |ref row|).

Masks: the rasterizer's ambiguity bands, the reference's cube-map band (reflected ray within 2e-4 texel of a
texel line or 2e-5 of a face edge), ``stress_common.ill_conditioned``, and for the full chain pixels whose
splatted normal is shorter than 0.1 (the float32 normal has an absolute error of ~1e-7, so N/|N| of a normal of
length 1e-3 is only good to 1e-4; the stage test covers those pixels on exact float32 inputs).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import reference_envmap as ref_env
from stress_common import (
    DeferredCase,
    adversarial,
    assert_finite,
    assert_within,
    axis_camera,
    background_scene,
    build_scene,
    concat,
    deferred_compare,
    deferred_reference,
    f32,
    f64,
    pixel_to_cam,
    random_tex,
    rotated_camera,
    to_sh,
    torch_single_thread,
    warp_pipeline,
)

EXACT = dict(depth_rel=-1.0)


def _check(c, note="", min_compared=None):
    assert_finite(c, note)
    assert_within(c, note=note)
    if min_compared is not None:
        compared = 1.0 - c.ambiguous_fraction
        assert compared >= min_compared, f"only {compared:.2f} of the pixels were comparable {note}"


# --------------------------------------------------------------------------- cube-map edges and corners
def _mirror_case(L, act, seed=0):
    """A 17x17 axis camera with fx = fy = 8 and the principal point at (8.5, 8.5): the ray of pixel (i, j) is
    normalize(((j - 8) / 8, (i - 8) / 8, 1)), so border pixels have |d_x| or |d_y| == d_z *exactly* and the four
    image corners |d_x| == |d_y| == d_z. A single flat mirror Gaussian (quat (1,0,0,0), thinnest axis z, alpha
    ~0.9 on every pixel) splats N = (0, 0, -alpha) bit-exactly, N/|N| = (0, 0, -1) exactly in float32 (sqrt of a
    square is exact), and the reflected ray r = (d_x, d_y, -d_z): every border pixel reflects *exactly* onto a
    cube edge (ties go to x, then y), the four corners exactly onto cube corners (three faces, the missing tap)."""
    cam = axis_camera(17, 17, fx=8.0, fy=8.0, cx=8.5, cy=8.5)
    s = build_scene(cam, torch.tensor([[0.0, 0.0, 3.0]], dtype=f64), torch.tensor([[1.0, 0.0, 0.0, 0.0]]),
                    torch.tensor([[20.0, 20.0, 1e-3]]), torch.tensor([0.9]), to_sh(torch.tensor([[0.3, 0.6, 0.2]])),
                    background=torch.tensor([0.1, 0.2, 0.3]), normals="shortest_axis", sh_degree=0)  # fmt: skip
    return DeferredCase(s, torch.tensor([0.7]), random_tex(L, seed=seed + L), act)


@pytest.mark.parametrize("act", ["sigmoid", "identity"])
@pytest.mark.parametrize("L", [3, 5])
def test_mirror_reflects_exactly_onto_cube_edges_and_corners(L, act, device):
    """Compared on *every* pixel, the cube band switched off: in float32 the rays sit exactly on the edges; the
    float64 reference's N/sqrt(|N|^2 + 1e-12) is shorter by 5e-13, so its rays sit 2e-12 inside the face that the
    tie rule picks in float32 (x, then y) and on the same texel cell (odd L keeps texel lines off the rays)."""
    case = _mirror_case(L, act)
    c = deferred_compare(case, cube_mask=False, device=device)
    _check(c, f"mirror L={L} {act}", min_compared=1.0)
    # the construction does what it says: the reference's band flags exactly the border pixels that are not
    # image corners (rays on an edge, a hair inside one face in float64); the image corners reflect onto cube
    # corners (all three |components| equal to 1e-11)
    _, _, _, aux, _ = deferred_reference(case)
    border = torch.zeros(17, 17, dtype=torch.bool)
    border[0, :] = border[-1, :] = border[:, 0] = border[:, -1] = True
    corners = torch.zeros_like(border)
    corners[0, 0] = corners[0, -1] = corners[-1, 0] = corners[-1, -1] = True
    assert torch.equal(aux["ambiguous"], border & ~corners)
    r = aux["refl_dirs"][corners].abs()
    assert (r.max(-1).values - r.min(-1).values < 1e-11).all(), r


def test_mirror_texel_lines_masked(device):
    """L = 4: texel lines pass through the rays of whole pixel rows, where float32 and float64 floor to
    different cells (the direction gradient jumps there): those pixels are masked by the reference's band, the
    rest (edges and corners included) compared; nothing non-finite anywhere."""
    c = deferred_compare(_mirror_case(4, "sigmoid"), device=device)
    _check(c, "mirror L=4", min_compared=0.3)


# --------------------------------------------------------------------------- normals of length ~0
CANCEL_VARIANTS = {  # opacities of the pair, tilt theta of the normals out of the image plane
    "exact": ((0.25, 1.0 / 3.0), 0.0),
    "ring": ((0.3, 0.4), 0.0),
    "grazing": ((0.25, 1.0 / 3.0), 1e-3),
}


def _cancel_case(variant, L=8, seed=0):
    """A pair of Gaussians with the same mean (on the optical axis, projecting onto the centre (10.5, 7.5) of
    pixel (7, 10)) and the same covariance whose shortest axes are +-x (theta = 0: perpendicular to the ray, so the
    camera-facing flip leaves both alone, exactly) or (+-cos theta, 0, -sin theta) (grazing): the splatted normal
    N = w_A n_A + w_B n_B cancels. "exact": o = (1/4, 1/3), w_A = w_B = 1/4 at the centre, N = 0 exactly; "ring":
    o = (0.3, 0.4), N_x = 0 on the ring exp(-sigma) = 5/6; "grazing": N = (0, 0, -sin theta / 2) at the centre.
    Uncovered pixels (alpha = 0) pass the background through."""
    (oa, ob), theta = CANCEL_VARIANTS[variant]
    cam = axis_camera(21, 15, fx=20.0, fy=20.0, cx=10.5, cy=7.5)
    t = torch.tensor([[0.0, 0.0, 3.0], [0.0, 0.0, 3.0]], dtype=f64)

    def q_y(phi):  # rotation about y by phi: first column (cos phi, 0, -sin phi)
        return [math.cos(phi / 2), 0.0, math.sin(phi / 2), 0.0]

    if theta:
        quats = torch.tensor([q_y(theta), q_y(math.pi - theta)])
    else:
        quats = torch.tensor([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])  # R = I and diag(-1, -1, 1)
    sc = torch.tensor([[0.3, 0.5, 0.5]]).expand(2, 3)
    gen = torch.Generator().manual_seed(seed)
    col = torch.rand(2, 3, generator=gen, dtype=f64)
    s = build_scene(cam, t, quats, sc, torch.tensor([oa, ob]), col, background=torch.tensor([0.2, 0.3, 0.1]),
                    normals="shortest_axis")  # fmt: skip
    s.colors_or_sh = to_sh(s.colors_or_sh, 1, seed=seed, ac=0.05)
    s.sh_degree = 1
    return DeferredCase(s, torch.tensor([0.9, 0.8]), random_tex(L, seed=seed), "sigmoid")


@pytest.mark.parametrize("variant", list(CANCEL_VARIANTS))
def test_cancelling_normals_full_chain(variant, device):
    """Full chain. Forward: every pixel, with the image / reflection tolerance widened by the float64 stage's
    own response to the float32 maps' error (stress_common.deferred_compare). Backward: the cotangent is zeroed
    where |N| < 0.02 (the whole pair for "exact", whose |N| <= 1/48): there the float32 normal's ~1e-7 absolute
    error makes dL/dN ~ 1/|N| meaningless to compare with float64 (the stage test below covers those pixels)."""
    case = _cancel_case(variant)
    c = deferred_compare(case, bands=EXACT, normal_min=0.02, device=device)
    _check(c, f"cancelling normals ({variant})", min_compared=0.99)
    n = c.out["normal"].detach().norm(dim=-1)
    if variant == "exact":
        assert float(n[7, 10]) == 0.0, f"the centre pixel's normal should cancel exactly, |N| = {float(n[7, 10]):.3g}"
    elif variant == "grazing":
        assert 0.0 < float(n[7, 10]) < 1e-3


def _stage(color, normal, strength, alpha, tex, cam, act="sigmoid", seed=5, device="cpu"):
    """Deferred stage alone: wgt.deferred_shading on the given float32 maps vs ref_env.deferred_ref on the same
    values in float64. Returns (got, ref, grads_got, grads_ref, ambiguous)."""
    import warpgs.torch as wgt

    ins = dict(color=color, normal=normal, strength=strength, tex=tex)
    leaves = {k: v.detach().to(f32).to(device).clone().requires_grad_(True) for k, v in ins.items()}
    r64 = {k: v.detach().to(f32).to(f64).clone().requires_grad_(True) for k, v in ins.items()}
    gen = torch.Generator().manual_seed(seed)
    W = torch.randn(color.shape, generator=gen, dtype=f64)
    with torch_single_thread():
        out = wgt.deferred_shading(leaves["color"], leaves["normal"], leaves["strength"], alpha.to(f32).to(device),
                                   leaves["tex"], cam.viewmat, cam.K, activation=act)  # fmt: skip
        image, aux = ref_env.deferred_ref(r64["color"], r64["normal"], r64["strength"], alpha.to(f64),
                                          cam.viewmat.to(f64), cam.K.to(f64), r64["tex"], act, return_aux=True)
        amb = aux["ambiguous"]
        Wm = W * (~amb)[..., None]
        (out["image"] * Wm.to(f32).to(device)).sum().backward()
        (image * Wm).sum().backward()
    return (out["image"].detach().cpu().to(f64), image.detach(), {k: v.grad.cpu().to(f64) for k, v in leaves.items()},
            {k: v.grad for k, v in r64.items()}, amb)  # fmt: skip


def _close(name, got, exp, atol, rtol=0.0, mask=None):
    got, exp = np.asarray(got, np.float64), np.asarray(exp, np.float64)
    lim = atol + rtol * np.abs(exp)
    bad = ~(np.abs(got - exp) <= lim)
    if mask is not None:
        m = np.asarray(mask, bool)
        while m.ndim < bad.ndim:
            m = m[..., None]
        bad &= m
    assert not bad.any(), (f"{name}: {int(bad.sum())} elements out of tolerance, max |diff| "
                           f"{np.abs(got - exp)[bad].max():.3g}")  # fmt: skip


@pytest.mark.parametrize("variant", list(CANCEL_VARIANTS))
def test_short_normals_deferred_stage_on_float32_maps(variant, device):
    """The cancelling-normal maps the rasterizer produced (|N| from 0 to ~1e-8 and up), fed to the deferred stage
    alone against the float64 stage on the same float32 values: the short-normal pixels are compared too (the
    dL/dN there is ~1/|N| large and finite; N == 0 gives r = d and, by the safe normalisation, dL/dN = v_n / 1e-6)."""
    import warpgs.torch as wgt

    case = _cancel_case(variant)
    sc = case.scene
    dv = lambda t: t.to(device)  # noqa: E731
    with torch_single_thread():
        out = wgt.render_deferred(dv(sc.means), dv(sc.quats), dv(sc.scales), dv(sc.opacities), dv(sc.colors_or_sh),
                                  dv(case.refl), dv(case.tex), sc.viewmat, sc.K, sc.width, sc.height,
                                  sh_degree=sc.sh_degree, background=dv(sc.background))  # fmt: skip
    out = {k: v.detach().cpu() if isinstance(v, torch.Tensor) else v for k, v in out.items()}
    cam = axis_camera(21, 15, fx=20.0, fy=20.0, cx=10.5, cy=7.5)
    N = out["normal"].detach()
    nn = N.norm(dim=-1)
    cov = out["alpha"].detach() > 0
    assert float(nn[cov].min()) < 2e-3, f"no short normal on a covered pixel: min |N| {float(nn[cov].min()):.3g}"
    got, exp, gg, ge, amb = _stage(out["color"], N, out["strength"], out["alpha"], case.tex, cam, device=device)
    assert amb.double().mean() < 0.05
    for k, v in gg.items():
        assert torch.isfinite(v).all(), f"dL/d{k} not finite"
    _close("image", got, exp, 2e-5, 2e-5)
    _close("dL/dcolor", gg["color"], ge["color"], 1e-6, 1e-5)
    vN, eN = gg["normal"].numpy(), ge["normal"].numpy()
    nrm = np.linalg.norm(eN, axis=-1, keepdims=True)
    atol = 1e-4 * (nrm + np.median(nrm)) + 1e-30
    _close("dL/dN", vN, eN, atol, 1e-4, mask=~amb.numpy())
    short = (nn.numpy() < 2e-3) & (nn.numpy() > 0) & cov.numpy() & ~amb.numpy()
    zero = (nn.numpy() == 0) & cov.numpy()
    if variant == "exact":
        assert zero[7, 10]
    else:
        assert short.any()  # compared above, like every pixel off the cube band
    # N == 0: r = d, and reflect's derivative in n vanishes at n = 0 (r is quadratic in n): exactly zero
    assert np.all(vN[zero] == 0.0) and np.all(eN[zero] == 0.0)
    E = ref_env.deferred_ref(out["color"].detach().to(f64), N.to(f64), out["strength"].detach().to(f64),
                             out["alpha"].detach().to(f64), cam.viewmat.to(f64), cam.K.to(f64), case.tex.to(f64),
                             return_aux=True)[1]["refl_color"]  # fmt: skip
    g_out = torch.randn(got.shape, generator=torch.Generator().manual_seed(5), dtype=f64) * (~amb)[..., None]
    _close("dL/dR", gg["strength"], ge["strength"], (2e-5 * (g_out.abs() * (1 + E.abs())).sum(-1)).numpy())
    tex_scale = ge["tex"].abs().max().item()
    _close("dL/dtex", gg["tex"], ge["tex"], 1e-5 * tex_scale, 1e-4)


# --------------------------------------------------------------------------- adversarial Gaussians, deferred
def _adversarial_deferred_case(seed=0, L=8):
    """Ordinary Gaussians plus: tiny (1e-7) and huge (1e4, faint) scales, a 1e4-anisotropic needle, |q| = 1e-20,
    opacity 0.9999999, one exactly at a pixel centre, ones at the near plane (+1 ulp), behind the camera and 1e6
    px outside; SH degree 3, random env map."""
    cam = rotated_camera(26, 19, seed=9)
    base = background_scene(cam, 40, seed=4)
    gen = torch.Generator().manual_seed(seed)

    def place(n, s):  # distinct depths across parts (no depth ties)
        g = torch.Generator().manual_seed(s)
        return pixel_to_cam(cam, torch.rand(n, generator=g, dtype=f64) * 26, torch.rand(n, generator=g, dtype=f64)
                            * 19, 2.0 + 4.0 * (torch.arange(n, dtype=f64) + 0.5) / n + 0.037 * s)  # fmt: skip

    parts = [adversarial(cam, place(3, 1), torch.tensor([1e-7, 2e-7, 1.5e-7]), opacities=0.9),
             adversarial(cam, place(2, 2), torch.tensor([1e4, 0.8e4, 0.6e4]), opacities=0.02),
             adversarial(cam, place(2, 3), torch.tensor([0.2, 2e-5, 0.02]), opacities=0.6),
             adversarial(cam, place(3, 4), torch.tensor([0.1, 0.05, 0.08]), opacities=0.9999999)]
    q = adversarial(cam, place(2, 5), torch.tensor([0.1, 0.06, 0.03]), opacities=0.7)
    q["quats"] = q["quats"] / q["quats"].norm(dim=-1, keepdim=True) * 1e-20
    parts.append(q)
    parts.append(adversarial(cam, pixel_to_cam(cam, torch.tensor([13.5]), torch.tensor([9.5]), torch.tensor([3.0])),
                             torch.tensor([0.05, 0.03, 0.04]), opacities=0.8))  # pixel centre (to float32 rounding)
    zn = float(np.nextafter(np.float32(0.01), np.float32(1)))
    parts.append(adversarial(cam, pixel_to_cam(cam, torch.tensor([5.0]), torch.tensor([4.0]), torch.tensor([zn * 1.5])),
                             torch.tensor([0.001, 0.0008, 0.0012]), opacities=0.5))  # near the plane
    behind = torch.tensor([[0.1, 0.1, -1.0], [0.0, 0.0, 0.0]], dtype=f64)  # behind / at the camera centre
    parts.append(adversarial(cam, behind, torch.tensor([3.0] * 3)))
    parts.append(adversarial(cam, pixel_to_cam(cam, torch.tensor([1e6]), torch.tensor([3.0]), torch.tensor([3.0])),
                             torch.tensor([0.1] * 3)))  # fmt: skip
    s = base
    for p in parts:
        s = concat(s, **p)
    s.extra = None
    s.colors_or_sh = to_sh(s.colors_or_sh, 3, seed=seed, ac=0.15)
    s.sh_degree = 3
    refl = 0.02 + 0.9 * torch.rand(s.n, generator=gen)
    return DeferredCase(s, refl, random_tex(L, seed=seed), "sigmoid")


def test_adversarial_gaussians_torch_render_deferred(device):
    c = deferred_compare(_adversarial_deferred_case(), normal_min=0.02, device=device)
    _check(c, "adversarial deferred", min_compared=0.5)


def test_adversarial_gaussians_warp_render_loss_backward(device):
    """warpgs.render + image_loss + Render.backward on raw parameters: every output, the loss values and every
    raw-parameter and texel gradient finite with the full loss gradient; image, loss, dL/dimage and (with the
    loss gradient zeroed on ambiguous pixels) every gradient within tolerance of the float64 chain."""
    case = _adversarial_deferred_case(seed=1)
    target = torch.rand(19, 26, 3, generator=torch.Generator().manual_seed(2))
    res = warp_pipeline(case, target, device=device)
    assert np.isfinite(res["image"]).all() and np.isfinite(res["v_image"]).all()
    for k, v in res["grads_full"].items():
        assert v is None or np.isfinite(v).all(), f"{k} gradient not finite (full loss gradient)"
    bad = {k: m for k, m in res["metrics"].items() if m["nonfinite"] or m["ratio"] > 1.0}
    assert not bad, bad
    assert (~res["ambiguous"]).mean() >= 0.5


def test_identical_images_and_saturated_render_loss(device):
    """The loss of a render against itself is 0 (SSIM exactly 1) with a zero gradient; against a constant 0 and
    a constant 1 target it is finite with a finite gradient."""
    import warp as wp

    import warpgs
    from warpgs.losses import image_loss

    case = _adversarial_deferred_case(seed=2)
    sc = case.scene
    params = dict(means=sc.means.numpy(), quats=sc.quats.numpy(), log_scales=np.log(sc.scales.numpy()),
                  opacity_logits=np.log(sc.opacities.numpy() / (1 - sc.opacities.numpy())), sh=sc.colors_or_sh.numpy(),
                  refl_logits=np.log(case.refl.numpy() / (1 - case.refl.numpy())))  # fmt: skip
    g = warpgs.Gaussians.from_numpy(params, device=device)
    cam = warpgs.Camera(sc.viewmat.numpy(), sc.K.numpy(), sc.width, sc.height)
    env = warpgs.EnvMap(wp.array(case.tex.numpy(), dtype=wp.vec3, device=device))
    r = warpgs.render(g, cam, env, mode="deferred", sh_degree=3, background=sc.background.numpy())
    same = wp.array(r.image.numpy(), dtype=wp.vec3, device=device)
    vals, grad = image_loss(r.image, same)
    assert vals["l1"] == 0.0 and vals["ssim"] == 1.0 and abs(vals["loss"]) < 1e-7, vals
    assert np.abs(grad.numpy()).max() < 1e-8  # the SSIM maximum: zero up to float32 rounding
    for c in (0.0, 1.0):
        y = wp.array(np.full((sc.height, sc.width, 3), c, np.float32), dtype=wp.vec3, device=device)
        vals, grad = image_loss(r.image, y)
        assert all(math.isfinite(v) for v in vals.values()) and vals["loss"] >= 0.0, vals
        gr = r.backward(grad).as_dict()
        for k, v in gr.items():
            assert v is None or np.isfinite(v.numpy()).all(), f"{k} gradient not finite vs constant {c}"
