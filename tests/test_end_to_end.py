"""End to end: raw parameters -> render (deferred or forward shading) -> fused L1+SSIM loss -> every gradient
(all Gaussian parameters and the env-map texels), Warp pipeline (``warpgs.render`` + ``warpgs.losses``) against
the float64 dense references (``reference``, ``reference_envmap``, ``reference_loss``) on tiny scenes.

The SSIM window spreads each pixel's cotangent over its neighbours, so ambiguous pixels (a float32 rounding
could flip a discrete decision) cannot be masked out of the loss; the test instead picks seeds whose scene has
none, and asserts that."""

import numpy as np
import pytest
import torch
import warp as wp

import reference as ref
import reference_envmap as ref_env
import reference_loss as ref_loss
from conftest import assert_grad_close, make_scene

import warpgs
from warpgs.losses import image_loss

DEVICES = ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(not wp.is_cuda_available(), reason="no CUDA device"))]
GRAD_RTOL = 1e-3  # float32 vs float64, as tests/tolerances.py
GRAD_ATOL_FRAC = 2e-4
L_ENV = 8


def _unambiguous_scene(mode, first_seed):
    """A scene whose reference flags no ambiguous pixel (rasterizer or cube-map lookup)."""
    for seed in range(first_seed, first_seed + 40):
        sc = make_scene(seed=seed, n=40, width=26, height=19, sh_degree=3, background="rgb")
        gen = torch.Generator().manual_seed(seed)
        refl = 0.05 + 0.6 * torch.rand(sc.means.shape[0], generator=gen, dtype=torch.float64)
        tex = torch.rand(6, L_ENV, L_ENV, 3, generator=gen, dtype=torch.float64) * 6.0 - 3.0
        target = torch.rand(sc.height, sc.width, 3, generator=gen, dtype=torch.float64)
        leaves, image, amb = _reference(sc, refl, tex, target, mode)
        if not amb:
            return sc, refl, tex, target
    raise AssertionError("no unambiguous scene found: the ambiguity bands or the scene builder changed")


def _reference(sc, refl, tex, target, mode):
    f64 = torch.float64
    leaves = dict(
        means=sc.means.to(f64).clone().requires_grad_(True),
        quats=sc.quats.to(f64).clone().requires_grad_(True),
        log_scales=sc.scales.to(f64).log().clone().requires_grad_(True),
        opacity_logits=torch.logit(sc.opacities.to(f64)).clone().requires_grad_(True),
        sh=sc.colors_or_sh.to(f64).clone().requires_grad_(True),
        refl_logits=torch.logit(refl).clone().requires_grad_(True),
        envmap=tex.clone().requires_grad_(True),
    )
    scales = leaves["log_scales"].exp()
    opac = torch.sigmoid(leaves["opacity_logits"])
    R = torch.sigmoid(leaves["refl_logits"])
    vm, K, bg = sc.viewmat.to(f64), sc.K.to(f64), sc.background.to(f64)
    kw = dict(extra=R[:, None], background=bg, normals="shortest_axis")
    if mode == "deferred":
        out = ref.rasterize_dense(leaves["means"], leaves["quats"], scales, opac, leaves["sh"], vm, K, sc.width,
                                  sc.height, sh_degree=sc.sh_degree, **kw)  # fmt: skip
        image, aux = ref_env.deferred_ref(out["color"], out["normal"], out["extra"][..., 0], out["alpha"], vm, K,
                                          leaves["envmap"], return_aux=True)  # fmt: skip
        amb = bool(out["ambiguous"].any() or aux["ambiguous"].any())
    else:
        campos = ref.camera_center(vm)
        d = leaves["means"] - campos
        colors = ref.eval_sh(leaves["sh"], d / d.norm(dim=-1, keepdim=True), sc.sh_degree)
        normals = ref.shortest_axis_normals(leaves["means"], leaves["quats"], scales, campos)
        proj = ref.project(leaves["means"], leaves["quats"], scales, opac, vm, K, sc.width, sc.height)
        shaded, aux = ref_env.forward_shading_ref(leaves["means"], colors, normals, R, campos, leaves["envmap"],
                                                  visible=proj["visible"], return_aux=True)  # fmt: skip
        out = ref.rasterize_dense(leaves["means"], leaves["quats"], scales, opac, shaded, vm, K, sc.width, sc.height,
                                  **kw)  # fmt: skip
        image = out["color"]
        amb = bool(out["ambiguous"].any() or aux["ambiguous"].any())
    return leaves, image, amb


@pytest.mark.parametrize("mode,seed", [("deferred", 100), ("forward", 200)])
@pytest.mark.parametrize("device", DEVICES)
def test_render_loss_gradients_match_reference(mode, seed, device):
    sc, refl, tex, target = _unambiguous_scene(mode, seed)
    leaves, image, _ = _reference(sc, refl, tex, target, mode)
    L_ref = ref_loss.image_loss(image, target)[0]
    L_ref.backward()

    params = {k: leaves[k].detach().numpy() for k in warpgs.model.PARAM_NAMES}
    g = warpgs.Gaussians.from_numpy(params, device=device)
    cam = warpgs.Camera(sc.viewmat.numpy(), sc.K.numpy(), sc.width, sc.height)
    env = warpgs.EnvMap(wp.array(tex.numpy().astype(np.float32), dtype=wp.vec3, device=device))
    r = warpgs.render(g, cam, env, mode=mode, sh_degree=sc.sh_degree, background=sc.background.numpy())
    y = wp.array(target.numpy().astype(np.float32), dtype=wp.vec3, device=device)
    values, v_image = image_loss(r.image, y)
    grads = r.backward(v_image)

    np.testing.assert_allclose(r.image.numpy(), image.detach().numpy(), atol=3e-5)
    assert abs(values["loss"] - L_ref.item()) < 1e-5
    for name, t in leaves.items():
        got = torch.from_numpy(getattr(grads, name).numpy().reshape(t.shape))
        assert torch.isfinite(got).all(), f"{name} gradient not finite"
        assert t.grad.abs().max() > 0, f"reference {name} gradient is all zero: the test would not catch a bug"
        assert_grad_close(got, t.grad, f"{mode} {name}", rtol=GRAD_RTOL, atol_frac=GRAD_ATOL_FRAC)


def test_color_mode_does_no_envmap_work():
    sc = make_scene(seed=5, n=30, width=20, height=16, sh_degree=0)
    params = dict(means=sc.means.numpy(), quats=sc.quats.numpy(), log_scales=np.log(sc.scales.numpy()),
                  opacity_logits=np.log(sc.opacities.numpy() / (1 - sc.opacities.numpy())),
                  sh=sc.colors_or_sh.numpy(), refl_logits=np.full(30, -6.9, np.float32))  # fmt: skip
    g = warpgs.Gaussians.from_numpy(params)
    cam = warpgs.Camera(sc.viewmat.numpy(), sc.K.numpy(), sc.width, sc.height)
    r = warpgs.render(g, cam, None, mode="color", sh_degree=0)
    assert r.raster.num_extra == 0, "colour-only render must use the 3-channel blend"
    grads = r.backward(wp.zeros((16, 20), dtype=wp.vec3))
    assert grads.envmap is None and grads.refl_logits is None


@pytest.mark.parametrize("device", DEVICES)
def test_torch_render_deferred_matches_reference(device):
    """``warpgs.torch.render_deferred`` (autograd) against the dense reference: image and every gradient."""
    import warpgs.torch as wgt

    sc, refl, tex, target = _unambiguous_scene("deferred", 300)
    leaves, image, _ = _reference(sc, refl, tex, target, "deferred")
    W = torch.rand(image.shape, generator=torch.Generator().manual_seed(7), dtype=torch.float64)
    (image * W).sum().backward()
    dev = torch.device(device)
    ins = dict(means=leaves["means"], quats=leaves["quats"], scales=leaves["log_scales"].exp(),
               opacities=torch.sigmoid(leaves["opacity_logits"]), sh=leaves["sh"],
               refl=torch.sigmoid(leaves["refl_logits"]), envmap_raw=leaves["envmap"])  # fmt: skip
    ins = {k: v.detach().float().to(dev).requires_grad_(True) for k, v in ins.items()}
    out = wgt.render_deferred(ins["means"], ins["quats"], ins["scales"], ins["opacities"], ins["sh"], ins["refl"],
                              ins["envmap_raw"], sc.viewmat.to(dev), sc.K.to(dev), sc.width, sc.height,
                              sh_degree=sc.sh_degree, background=sc.background.to(dev))  # fmt: skip
    assert set(out) >= {"image", "color", "normal", "strength", "reflection", "alpha", "depth"}
    np.testing.assert_allclose(out["image"].detach().cpu().numpy(), image.detach().numpy(), atol=3e-5)
    (out["image"] * W.float().to(dev)).sum().backward()
    # chain the reference's raw-parameter gradients to activated inputs where the torch API takes those
    f64 = torch.float64
    s = leaves["log_scales"].detach().exp()
    o = torch.sigmoid(leaves["opacity_logits"].detach())
    rr = torch.sigmoid(leaves["refl_logits"].detach())
    expect = dict(means=leaves["means"].grad, quats=leaves["quats"].grad, scales=leaves["log_scales"].grad / s,
                  opacities=leaves["opacity_logits"].grad / (o * (1 - o)), sh=leaves["sh"].grad,
                  refl=leaves["refl_logits"].grad / (rr * (1 - rr)), envmap_raw=leaves["envmap"].grad)  # fmt: skip
    for name, t in ins.items():
        assert_grad_close(t.grad.cpu().to(f64), expect[name], f"torch deferred {name}", rtol=GRAD_RTOL,
                          atol_frac=GRAD_ATOL_FRAC)  # fmt: skip
