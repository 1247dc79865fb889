"""Edge cases: tiny / huge scales, Gaussians behind the camera or on the near
plane, opacity at/above the 0.99 cap, a Gaussian covering the whole image,
everything culled, no Gaussians at all, hundreds of Gaussians stacked on one
pixel (termination).  Every test also asserts no NaN/Inf in any output or
gradient."""

from __future__ import annotations

import math

import pytest
import torch

from conftest import (
    Scene,
    assert_all_finite,
    compare_grads,
    compare_images,
    grads_of,
    impl_and_ref_with_grads,
    make_scene,
    run_impl,
    run_ref,
)

f64 = torch.float64


def cam_points_to_world(scene: Scene, t_cam: torch.Tensor) -> torch.Tensor:
    V = scene.viewmat.double()
    return ((t_cam.double() - V[:3, 3]) @ V[:3, :3]).float()


def pixel_to_cam(scene: Scene, u, v, z):
    K = scene.K.double()
    u, v, z = (torch.as_tensor(a, dtype=f64) for a in (u, v, z))
    return torch.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], -1)


def check_finite(out, gi):
    assert_all_finite({k: v for k, v in out.items() if isinstance(v, torch.Tensor)}, "output ")
    assert_all_finite(gi, "grad ")


def full_check(scene, device, **kw):
    out, r, gi, gr = impl_and_ref_with_grads(scene, device, **kw)
    check_finite(out, gi)
    compare_images(out, r)
    compare_grads(gi, gr)
    return out, r, gi, gr


# --------------------------------------------------------------------------- scales
@pytest.mark.parametrize("antialiased", [False, True], ids=["plain", "aa"])
def test_tiny_scales(antialiased, device):
    """scales ~1e-6 (anisotropic, so quats still get a ~1e-12-sized gradient):
    the 2D footprint is eps2d only; antialiased: rho = 0.005, so only
    o >= 0.785 survives the o_eff >= 1/255 cull."""
    scene = make_scene(seed=40, n=200, width=37, height=23, antialiased=antialiased, n_extra=2)
    g = torch.Generator().manual_seed(1)
    scene.scales = 1e-6 * (1 + 3 * torch.rand(scene.scales.shape, generator=g))
    # antialiased: every pixel has alpha < 0.005, where the expected-depth
    # gradient (z_i - D)/alpha is a float32 cancellation (the float32 run of
    # the reference is off by 1.3e-3 of max too): depth is checked forward only
    keys = ("color", "alpha", "extra") if antialiased else ("color", "alpha", "depth", "extra")
    out, r, gi, gr = impl_and_ref_with_grads(scene, device, keys=keys)
    check_finite(out, gi)
    compare_images(out, r)
    compare_grads(gi, gr)
    vis = r["proj"]["visible"]
    if antialiased:
        assert torch.equal(vis, r["proj"]["candidate"] & (scene.opacities.double() * 0.005 >= 1 / 255) & vis)
        assert 0 < vis.sum() < 100
    else:
        assert vis.sum() > 50


def test_huge_scales_cover_image(device):
    """A few Gaussians with scale 1e2 (radii of thousands of px, clamped tile
    rects) in front of ordinary ones, plus one huge one behind them."""
    scene = make_scene(seed=41, n=100, width=64, height=48, background="rgb")
    sc = scene.scales.clone()
    sc[:4] = 1e2
    sc[4] = torch.tensor([1e2, 3e1, 1e-3])  # huge and flat
    op = scene.opacities.clone()
    op[:5] = torch.tensor([0.1, 0.2, 0.15, 0.3, 0.25])
    scene.scales, scene.opacities = sc, op
    out, r, gi, gr = full_check(scene, device)
    assert (r["proj"]["radii"][:5] > 1000).all()
    assert (r["alpha"] > 0.3).all(), "huge Gaussians should cover the whole image"


def test_single_gaussian_covering_image(device):
    scene = make_scene(seed=42, n=1, width=37, height=23, background="pixel", normals="shortest_axis")
    scene.means = cam_points_to_world(scene, pixel_to_cam(scene, 15.0, 11.0, 3.0)[None])
    scene.scales = torch.tensor([[10.0, 8.0, 0.3]])
    scene.opacities = torch.tensor([0.7])
    out, r, gi, gr = full_check(scene, device)
    assert (r["alpha"] > 0.3).all()


# --------------------------------------------------------------------------- near plane / behind
def test_behind_camera_and_near_plane(device):
    """Means behind the camera, at z = 0, just in front of / on the near
    plane (culled, radii 0, exactly zero gradients), and means just beyond
    the near plane whose extent straddles it (kept; must match the reference)."""
    scene = make_scene(seed=43, n=120, width=37, height=23, n_extra=2, normals="shortest_axis", background="rgb")
    zs = torch.tensor([-5.0, -1.0, -0.3, 0.0, 1e-4, 0.005, 0.0099])
    n_cull = len(zs)
    t = pixel_to_cam(scene, 10.0 + 2 * torch.arange(n_cull, dtype=f64), 12.0, torch.ones(n_cull, dtype=f64))
    t[:, 0] *= zs.double()
    t[:, 1] *= zs.double()
    t[:, 2] = zs.double()
    # straddling ones: centre just beyond the near plane, big extent
    ts = pixel_to_cam(scene, torch.tensor([18.0, 20.0]), torch.tensor([11.0, 9.0]), torch.tensor([0.05, 0.2]))
    means = scene.means.clone()
    means[:n_cull] = cam_points_to_world(scene, t)
    means[n_cull:n_cull + 2] = cam_points_to_world(scene, ts)
    sc = scene.scales.clone()
    sc[:n_cull + 2] = 0.5
    scene.means, scene.scales = means, sc
    out, r, gi, gr = full_check(scene, device)
    radii = out["radii"].cpu()
    assert torch.all(radii[:n_cull] == 0), f"Gaussians behind / on the near plane not culled: {radii[:n_cull].tolist()}"
    assert bool(r["proj"]["visible"][n_cull]) and (radii[n_cull] > 0).all()
    for k in ("means", "quats", "scales", "opacities", "colors_or_sh", "extra"):
        assert torch.all(gi[k][:n_cull] == 0), f"culled Gaussians got a nonzero {k} gradient"


@pytest.mark.parametrize("bg", [None, "rgb", "pixel"])
def test_all_culled(bg, device):
    """Every Gaussian behind the camera: color == background, alpha == 0,
    depth == 0, per-Gaussian gradients exactly 0, background gradient exact."""
    scene = make_scene(seed=44, n=50, width=37, height=23, background=bg, n_extra=3, normals="shortest_axis")
    t = pixel_to_cam(scene, torch.rand(50, dtype=f64) * 37, torch.rand(50, dtype=f64) * 23, torch.ones(50, dtype=f64))
    t = t * -2.0  # behind
    scene.means = cam_points_to_world(scene, t)
    out, r, gi, gr = impl_and_ref_with_grads(scene, device)
    check_finite(out, gi)
    assert not r["proj"]["visible"].any()
    H, W = 23, 37
    bgimg = torch.zeros(H, W, 3) if bg is None else scene.background.expand(H, W, 3)
    assert torch.equal(out["color"].cpu(), bgimg), "color must equal the background exactly"
    assert torch.equal(out["alpha"].cpu(), torch.zeros(H, W))
    assert torch.equal(out["depth"].cpu(), torch.zeros(H, W))
    assert torch.equal(out["extra"].cpu(), torch.zeros(H, W, 3))
    assert torch.equal(out["normal"].cpu(), torch.zeros(H, W, 3))
    assert torch.all(out["radii"].cpu() == 0)
    for k in ("means", "quats", "scales", "opacities", "colors_or_sh", "extra"):
        assert torch.all(gi[k] == 0), f"{k} gradient must be exactly 0"
    if bg is not None:
        compare_grads(gi, gr, names=("background",))
    out2, _ = run_impl(scene, device, grad=False, return_meta=True)
    meta = out2["meta"]
    assert meta["isect_keys"].numel() == 0 and meta["isect_ids"].numel() == 0
    ranges = meta["tile_ranges"].cpu()
    assert torch.all(ranges[:, 0] == ranges[:, 1])


def test_zero_gaussians(device):
    """N = 0 (e.g. after pruning everything): background image, no crash."""
    scene = make_scene(seed=45, n=4, width=37, height=23, background="rgb")
    for k in ("means", "quats", "scales", "opacities", "colors_or_sh"):
        setattr(scene, k, getattr(scene, k)[:0])
    out, lv = run_impl(scene, device)
    assert torch.equal(out["color"].cpu(), scene.background.expand(23, 37, 3))
    assert torch.equal(out["alpha"].cpu(), torch.zeros(23, 37))
    (out["color"].sum() + out["alpha"].sum() + out["depth"].sum()).backward()
    torch.testing.assert_close(lv["background"].grad.cpu(), torch.full((3,), 23.0 * 37.0), rtol=1e-6, atol=0)


# --------------------------------------------------------------------------- opacity cap / stacking
def test_opacity_at_and_above_cap(device):
    """opacities 0.99 .. 0.9999 (alpha capped at 0.99, zero gradient through
    the cap) mixed with ordinary ones."""
    scene = make_scene(seed=46, n=150, width=37, height=23, background="rgb", log_scale_range=(math.log(0.05), math.log(0.3)))
    op = scene.opacities.clone()
    op[::3] = 0.995
    op[1::7] = 0.9999
    op[2::11] = 0.99
    scene.opacities = op
    out, r, gi, gr = full_check(scene, device)


@pytest.mark.parametrize("opacity", [0.5, 0.98, 0.995])
def test_hundreds_stacked_on_a_pixel(opacity, device):
    """300 Gaussians on one line of sight, same 2D footprint (scale ∝ z),
    distinct depths; the centre pixel terminates after a handful."""
    scene = make_scene(seed=47, n=300, width=37, height=23, background="rgb", n_extra=4)
    n = 300
    z = 2.0 + 0.01 * torch.arange(n, dtype=f64)
    g = torch.Generator().manual_seed(0)
    u = 18.5 + 0.8 * torch.randn(n, generator=g, dtype=f64)
    v = 11.5 + 0.8 * torch.randn(n, generator=g, dtype=f64)
    u[0], v[0] = 18.5, 11.5
    scene.means = cam_points_to_world(scene, pixel_to_cam(scene, u, v, z))
    scene.scales = (0.04 * z[:, None] * (0.7 + 0.6 * torch.rand(n, 3, generator=g, dtype=f64))).float()
    scene.opacities = torch.full((n,), opacity)
    # the shuffled index order must not matter: sort is by depth
    perm = torch.randperm(n, generator=g)
    for k in ("means", "quats", "scales", "opacities", "colors_or_sh", "extra"):
        setattr(scene, k, getattr(scene, k)[perm])
    out, r, gi, gr = full_check(scene, device)
    assert bool(r["terminated"][11, 18]), "centre pixel must terminate"
    assert r["terminated"].sum() >= 5
    assert r["n_contrib"][11, 18] < 40
    assert r["n_contrib"].max() > 100, "off-centre pixels composite many faint Gaussians"


def test_no_nan_extreme_mix(device):
    """Everything at once, antialiased, SH degree 3: tiny, huge, behind,
    near-plane, capped opacity, FOV-clamped Gaussians; finite everything."""
    scene = make_scene(seed=48, n=200, width=37, height=23, sh_degree=3, antialiased=True, n_extra=2,
                       normals="shortest_axis", background="pixel", margin=1.0)
    sc = scene.scales.clone()
    sc[0:10] = 1e-6
    sc[10:13] = 1e2
    op = scene.opacities.clone()
    op[20:40] = 0.999
    m = scene.means.clone()
    t = pixel_to_cam(scene, torch.full((6,), 18.0), torch.full((6,), 11.0), torch.tensor([-1.0, 0.0, 0.005, 0.011, 0.05, 0.5]))
    m[40:46] = cam_points_to_world(scene, t)
    sc[40:46] = 0.3
    scene.scales, scene.opacities, scene.means = sc, op, m
    out, r, gi, gr = full_check(scene, device)


def test_scale_ties_normals(device):
    """Exactly tied smallest scales: the normal is the *first* minimal axis."""
    scene = make_scene(seed=49, n=150, width=37, height=23, normals="shortest_axis", n_extra=1)
    sc = scene.scales.clone()
    sc[0::3, 1] = sc[0::3, 0]  # axes 0 and 1 tie for the minimum (axis 2 larger)
    sc[0::3, 2] = sc[0::3, 0] * 3.0
    sc[1::3, 2] = sc[1::3, 1]  # axes 1 and 2 tie
    sc[1::3, 0] = sc[1::3, 1] * 2.5
    sc[2::6] = sc[2::6, :1].expand(-1, 3)  # isotropic: axis 0
    scene.scales = sc
    out, r, gi, gr = full_check(scene, device)


def test_exact_depth_ties_broken_by_index(device):
    """Groups of Gaussians sharing one mean (bit-identical depths in both
    precisions): the blend order inside a group is the index order.  The
    reference's depth-tie band is switched off here because these ties are
    exact, not float32 rounding."""
    scene = make_scene(seed=50, n=60, width=37, height=23, background="rgb", n_extra=2,
                       log_scale_range=(math.log(0.05), math.log(0.3)))
    m = scene.means.clone()
    for gstart in range(0, 60, 4):
        m[gstart:gstart + 4] = m[gstart]
    scene.means = m
    nob = dict(bands=dict(depth_rel=-1.0))
    r, rl = run_ref(scene, **nob)
    from conftest import ambiguous_fraction_ok, loss_weights, weighted_loss

    ambiguous_fraction_ok(r)
    W = loss_weights(r)
    out, lv = run_impl(scene, device)
    weighted_loss(out, W).backward()
    weighted_loss(r, W).backward()
    gi, gr = grads_of(lv), grads_of(rl)
    check_finite(out, gi)
    compare_images(out, r)
    compare_grads(gi, gr)
    # swapping the index order inside the groups changes the image (the test has teeth)
    perm = torch.arange(60).reshape(-1, 4).flip(-1).reshape(-1)
    sw = Scene(**{**scene.__dict__})
    for k in ("means", "quats", "scales", "opacities", "colors_or_sh", "extra"):
        setattr(sw, k, getattr(scene, k)[perm])
    r2, _ = run_ref(sw, grad=False, **nob)
    assert (r2["color"] - r["color"].detach()).abs().max() > 1e-3
