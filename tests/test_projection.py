"""Projection outputs of warpgs.torch.rasterize (means2d, conics, depths,
radii, visibility) against the float64 reference ``reference.project``, and
gradients w.r.t. means/quats/scales/opacities through the image path.

Forward checks only on Gaussians visible in both and not flagged by the
reference (``visible_ambiguous``); radii exact except where the ceil
argument lies within 1e-4 relative of an integer (then +-1).  Projection
outputs are not tested for gradients (they are forward diagnostics); the
gradients of everything projection feeds are tested through alpha+depth
images (which do not depend on colours) and, in test_rasterize.py, through
the full image set.
"""

from __future__ import annotations

import math

import pytest
import torch

import reference as ref
import tolerances as tol
from conftest import (
    assert_field_close,
    compare_grads,
    compare_images,
    impl_and_ref_with_grads,
    make_scene,
    run_impl,
)

# (id, make_scene kwargs, extra rasterize kwargs)
CASES = [
    ("64x48", dict(seed=20), {}),
    ("37x23", dict(seed=21, width=37, height=23), {}),
    ("64x48_aa", dict(seed=22, antialiased=True), {}),
    ("37x23_aa_wide_margin", dict(seed=23, width=37, height=23, antialiased=True, margin=0.8), {}),
    ("64x64_eps0.1_near3_far6", dict(seed=24, width=64, height=64), dict(eps2d=0.1, near_plane=3.0, far_plane=6.0)),
]


def _ref_project(scene, **kw):
    k = dict(scene.kwargs)
    k.pop("normals", None)
    k.update(kw)
    return ref.project(
        scene.means, scene.quats, scene.scales, scene.opacities, scene.viewmat, scene.K,
        scene.width, scene.height, **k,
    )


@pytest.mark.parametrize("case,kw", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_projection_forward(case, kw, device):
    scene = make_scene(n=400, **case)
    out, _ = run_impl(scene, device, grad=False, **kw)
    p = _ref_project(scene, **kw)
    N = scene.n
    assert out["radii"].dtype == torch.int32 and tuple(out["radii"].shape) == (N, 2)
    radii = out["radii"].cpu().long()
    vis_impl = (radii > 0).all(-1)
    assert torch.equal(vis_impl, (radii > 0).any(-1)), "radii must be both zero (culled) or both positive"
    vis = p["visible"]
    amb = p["visible_ambiguous"]
    bad = (vis_impl != vis) & ~amb
    assert not bad.any(), (
        f"visibility differs on {int(bad.sum())} unambiguous Gaussians, e.g. index {int(torch.nonzero(bad)[0])}: "
        f"impl radii {radii[bad][0].tolist()}, ref radii {p['radii'][bad][0].tolist()}, "
        f"ref depth {p['raw']['depths'][bad][0].item():.6g}, ref o_eff {p['raw']['opacities_eff'][bad][0].item():.6g}, "
        f"ref means2d {p['raw']['means2d'][bad][0].tolist()}"
    )
    assert vis.sum() > 0.2 * N, "scene should have plenty of visible Gaussians"
    if "near_plane" in kw:  # the planes really cull something on both sides
        z = scene.means.double() @ scene.viewmat[2, :3].double() + scene.viewmat[2, 3].double()
        assert (z < kw["near_plane"]).any() and (z > kw["far_plane"]).any()
    both = vis & vis_impl & ~amb
    # radii: exact unless the ceil argument is within float rounding of an integer
    rdiff = (radii - p["radii"]).abs()
    r_ok = (rdiff == 0) | ((rdiff <= 1) & p["radius_ambiguous"])
    badr = ~r_ok & both[:, None]
    assert not badr.any(), (
        f"radii differ on {int(badr.any(-1).sum())} Gaussians, e.g. index {int(torch.nonzero(badr.any(-1))[0])}: "
        f"impl {radii[badr.any(-1)][0].tolist()} ref {p['radii'][badr.any(-1)][0].tolist()} "
        f"(ceil args {p['radius_arg'][badr.any(-1)][0].tolist()})"
    )
    # culled: zeros in radii
    assert torch.all(radii[~vis_impl] == 0)
    m = both
    assert_field_close(out["means2d"][m.to(out["means2d"].device)], p["means2d"][m], "means2d",
                       atol=tol.MEANS2D_ATOL, rtol=tol.MEANS2D_RTOL)
    assert_field_close(out["depths"][m.to(out["depths"].device)], p["depths"][m], "depths",
                       atol=tol.DEPTHS_ATOL, rtol=tol.DEPTHS_RTOL)
    con_ref = p["conics"][m]
    scale = torch.maximum(con_ref[:, 0].abs(), con_ref[:, 2].abs())[:, None]
    con_impl = out["conics"][m.to(out["conics"].device)].cpu().double()
    # compare conics relative to each conic's own magnitude
    assert_field_close(con_impl / scale, con_ref / scale, "conics / max(|a|,|c|)",
                       atol=tol.CONICS_RTOL_OF_MAX)


@pytest.mark.parametrize("antialiased", [False, True], ids=["plain", "antialiased"])
def test_projection_gradients_through_alpha_depth(antialiased, device):
    """Gradients of sum(W_a alpha + W_d depth) w.r.t. means/quats/scales/opacities:
    these images depend on the Gaussians only through the projection."""
    scene = make_scene(seed=25, n=300, width=64, height=48, antialiased=antialiased, margin=0.4)
    out, r, gi, gr = impl_and_ref_with_grads(scene, device, keys=("alpha", "depth"))
    compare_images(out, r, keys=("alpha", "depth"))
    compare_grads(gi, gr, names=("means", "quats", "scales", "opacities"))
    # colours do not enter alpha/depth
    assert torch.all(gi["colors_or_sh"] == 0)


def test_fov_clamp_gradients(device):
    """Large Gaussians whose centres lie beyond the Jacobian's FOV clamp
    (|x/z| > lim) but that still cover the image: the clamped x/y gradient
    is rerouted into z (autograd of the clamp), as in the reference."""
    scene = make_scene(seed=26, n=120, width=37, height=23, margin=1.0,
                       log_scale_range=(math.log(0.2), math.log(0.8)))
    p = _ref_project(scene)
    fx, cx, W = float(scene.K[0, 0]), float(scene.K[0, 2]), scene.width
    t = scene.means.double() @ scene.viewmat[:3, :3].double().T + scene.viewmat[:3, 3].double()
    u = t[:, 0] / t[:, 2]
    lim_pos = (W - cx) / fx + 0.3 * 0.5 * W / fx
    lim_neg = cx / fx + 0.3 * 0.5 * W / fx
    clamped_vis = ((u > lim_pos) | (u < -lim_neg)) & p["visible"]
    assert clamped_vis.sum() >= 3, "scene should contain visible Gaussians beyond the FOV clamp"
    out, r, gi, gr = impl_and_ref_with_grads(scene, device, keys=("color", "alpha", "depth"))
    compare_images(out, r, keys=("color", "alpha", "depth"))
    compare_grads(gi, gr)
