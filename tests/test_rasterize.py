"""Forward images and all input gradients of warpgs.torch.rasterize against
the float64 dense reference (tests/reference.py).

Loss = sum over outputs of (out * fixed random weight); the weights are
zeroed on pixels the reference flags as ambiguous (a float32 rounding could
flip a discrete decision there), for both implementations.  Tolerances live
in tests/tolerances.py.
"""

from __future__ import annotations

import importlib

import pytest
import torch

from conftest import (
    DENSE,
    IMAGE_KEYS,
    compare_grads,
    compare_images,
    impl_and_ref_with_grads,
    make_scene,
    run_impl,
)

# (id, make_scene kwargs).  Covers SH degree 0..3 with K=16 (and K=4 fully
# used), colours given directly, 0 / 4 extra channels, normals on/off, no /
# RGB / per-pixel background, two image sizes, antialiasing, a crowded
# scene that terminates on most pixels.
CONFIGS = [
    ("colors_64x48", dict(seed=0)),
    ("colors_37x23_extra4_rgbbg", dict(seed=1, width=37, height=23, n_extra=4, background="rgb")),
    ("sh0_K16", dict(seed=2, sh_degree=0, background="rgb")),
    ("sh1_K4_pixbg", dict(seed=3, sh_degree=1, sh_coeffs=4, background="pixel")),
    ("sh1_K16_normals", dict(seed=4, sh_degree=1, normals="shortest_axis", width=37, height=23)),
    ("sh2_K16_extra4_normals_pixbg", dict(seed=5, sh_degree=2, n_extra=4, normals="shortest_axis", background="pixel")),
    ("sh3_K16_all", dict(seed=6, sh_degree=3, n_extra=4, normals="shortest_axis", background="pixel", width=37, height=23)),
    ("sh3_antialiased_rgbbg", dict(seed=7, sh_degree=3, antialiased=True, background="rgb", n_extra=4)),
    ("dense_terminating_colors_normals", dict(seed=8, n=500, width=37, height=23, normals="shortest_axis", background="rgb", **DENSE)),
    ("dense_terminating_sh3_extra_aa", dict(seed=9, n=500, width=37, height=23, sh_degree=3, n_extra=4, antialiased=True, background="pixel", **DENSE)),
]


@pytest.mark.parametrize("cfg", [c[1] for c in CONFIGS], ids=[c[0] for c in CONFIGS])
def test_forward_and_gradients(cfg, device):
    scene = make_scene(**cfg).to("cpu")
    out, r, gi, gr = impl_and_ref_with_grads(scene, device)
    if cfg.get("opacity_range") == DENSE["opacity_range"]:
        assert r["terminated"].double().mean() > 0.2, "crowded config no longer exercises termination"
    compare_images(out, r)
    compare_grads(gi, gr)
    # unused SH coefficients (index >= (d+1)^2) get exactly zero gradient
    if scene.sh_degree is not None:
        nb = (scene.sh_degree + 1) ** 2
        if scene.colors_or_sh.shape[1] > nb:
            assert torch.all(gi["colors_or_sh"][:, nb:] == 0), "unused SH coefficients must get zero gradient"
    # culled Gaussians: exactly zero gradient on every per-Gaussian input
    culled = ~r["proj"]["visible"] & ~r["proj"]["visible_ambiguous"]
    for k in ("means", "quats", "scales", "opacities", "colors_or_sh", "extra"):
        if k in gi:
            assert torch.all(gi[k][culled] == 0), f"culled Gaussians got a nonzero {k} gradient"


def test_output_keys_and_dtypes(device):
    scene = make_scene(seed=10, n=50, width=37, height=23, n_extra=3, normals="shortest_axis")
    out, _ = run_impl(scene, device, grad=False)
    H, W, N = 23, 37, 50
    exp = {
        "color": ((H, W, 3), torch.float32), "alpha": ((H, W), torch.float32), "depth": ((H, W), torch.float32),
        "radii": ((N, 2), torch.int32), "means2d": ((N, 2), torch.float32), "conics": ((N, 3), torch.float32),
        "depths": ((N,), torch.float32), "extra": ((H, W, 3), torch.float32), "normal": ((H, W, 3), torch.float32),
    }
    for k, (shape, dt) in exp.items():
        assert k in out, f"missing output {k!r}"
        assert tuple(out[k].shape) == shape and out[k].dtype == dt, f"{k}: {tuple(out[k].shape)} {out[k].dtype}, expected {shape} {dt}"
        assert out[k].device.type == torch.device(device).type, f"{k} on {out[k].device}, expected {device}"
    out2, _ = run_impl(make_scene(seed=10, n=50, width=37, height=23), device, grad=False)
    assert "extra" not in out2 and "normal" not in out2, "extra/normal returned although not requested"


def test_deterministic_forward(device):
    """Two identical calls give bit-identical images (no races in the forward)."""
    scene = make_scene(seed=12, n=300, width=37, height=23, n_extra=4, normals="shortest_axis")
    a, _ = run_impl(scene, device, grad=False)
    b, _ = run_impl(scene, device, grad=False)
    for k in ("color", "alpha", "depth", "extra", "normal", "radii", "means2d", "conics", "depths"):
        assert torch.equal(a[k], b[k]), f"{k} differs between two identical calls"


def test_background_only_affects_color(device):
    """Changing the background changes color by T_final * delta_bg and nothing else."""
    scene = make_scene(seed=13, n=200, width=37, height=23, background="rgb", n_extra=2)
    bg_a = scene.background.clone()
    bg_b = torch.tensor([1.0, 0.0, 0.5])
    a, _ = run_impl(scene, device, grad=False)
    scene.background = bg_b
    b, _ = run_impl(scene, device, grad=False)
    for k in ("alpha", "depth", "extra"):
        assert torch.equal(a[k], b[k]), f"{k} depends on the background"
    T = (1 - a["alpha"]).double().cpu()
    d = (b["color"].double() - a["color"].double()).cpu()
    exp = T[..., None] * (bg_b - bg_a).double()
    err = (d - exp).abs().max().item()
    assert err < 2e-5, f"color(bg_b) - color(bg_a) != T_final (bg_b - bg_a): max err {err:.3g}"


def test_sh_degree_default_is_highest(device):
    """sh_degree=None with K=9 coefficients means degree 2 (all used)."""
    scene = make_scene(seed=14, n=200, width=37, height=23, sh_degree=2, sh_coeffs=9, background="rgb")
    scene.sh_degree = None
    out, r, gi, gr = impl_and_ref_with_grads(scene, device)
    compare_images(out, r)
    compare_grads(gi, gr)
    assert torch.all(gi["colors_or_sh"][:, 4:].abs().sum(-1).amax(0) > 0), "degree-2 coefficients must get gradient"


# CUDA shared-memory batches (kernels/blend.py): the same renders with the batches off (every entry read from
# global memory, as on CPU) are the comparison; lists longer than one batch, a partial last round, tiles that
# saturate (the forward's block-wide early exit), 8x8 tiles (64-entry batches) and a channel count too large for
# the shared buffer (the global-load fallback) are the hard cases.
BATCH_CASES = [
    ("long_lists_sh3_extra4_normals_pixbg", dict(seed=20, n=3000, sh_degree=3, n_extra=4, normals="shortest_axis",
                                                  background="pixel"), {}),  # fmt: skip
    ("dense_saturating", dict(seed=21, n=2000, normals="shortest_axis", background="rgb", **DENSE), {}),
    ("tile8", dict(seed=22, n=3000, n_extra=1, background="rgb"), {"tile_size": 8}),
    ("too_many_channels_fall_back", dict(seed=23, n=800, n_extra=9, normals="shortest_axis"), {}),
]


def test_shared_batch_holds_whole_quads_up_to_the_buffer():
    """kernels/blend.py batch_size: an entry takes 12 floats plus its extra channels rounded up to quads of 4; a
    16x16 tile stages 256 entries while they fit the 20 KiB buffer (up to 8 extra channels), else none (global
    loads); an 8x8 tile stages 64; CPU never stages."""
    from types import SimpleNamespace

    from warpgs.kernels import blend as B
    from warpgs.kernels.warp_lanes import BATCH_BUFFER_FLOATS

    cuda = SimpleNamespace(is_cuda=True)
    assert [B.batch_floats_per_entry(e) for e in (0, 1, 4, 5, 8, 9)] == [12, 16, 16, 20, 20, 24]
    assert [B.batch_size(cuda, 16, e) for e in range(10)] == [256] * 9 + [0]
    assert B.batch_size(cuda, 8, 9) == 64 and B.batch_size(cuda, 32, 0) == 0  # (1024 entries > MAX_BATCH)
    assert B.batch_size(SimpleNamespace(is_cuda=False), 16, 0) == 0
    assert B.batch_floats_per_entry(8) * 256 == BATCH_BUFFER_FLOATS


def test_kernel_options_are_checked_and_kept_for_the_adjoint():
    """``KernelOptions`` is frozen and checks its register caps; ``rasterize`` refuses anything else as
    ``options`` and keeps the one it was given for the adjoint."""
    import dataclasses

    from warpgs import KernelOptions

    with pytest.raises(ValueError, match="max_registers_backward"):
        KernelOptions(max_registers_backward=8)
    with pytest.raises(ValueError, match="max_registers_forward"):
        KernelOptions(max_registers_forward=True)
    with pytest.raises(dataclasses.FrozenInstanceError):
        KernelOptions().fixed_order_adjoint = True
    scene = make_scene(seed=9, n=50, width=16, height=16)
    with pytest.raises(TypeError, match="KernelOptions"):
        run_impl(scene, "cpu", options={"fixed_order_adjoint": True})
    chosen = KernelOptions(fixed_order_adjoint=True)
    out, _ = run_impl(scene, "cpu", return_meta=True, options=chosen)
    assert out["meta"]["rasterization"].options is chosen
    out, _ = run_impl(scene, "cpu", return_meta=True)
    assert out["meta"]["rasterization"].options == KernelOptions()


GLOBAL_LOAD_TILE = 24  # 576 entries a round: more than a shared batch holds (MAX_BATCH), so every entry is read
# from global memory, as on CPU; the images do not depend on the tile size


@pytest.mark.cuda
@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
@pytest.mark.parametrize("cfg,kw", [c[1:] for c in BATCH_CASES], ids=[c[0] for c in BATCH_CASES])
def test_shared_batches_match_global_loads_cuda(cfg, kw):
    """The CUDA blend staging each tile's entries through shared memory (with the adjoint's reduce-scatter), and
    the same built with tight register caps (spills), against the global-load kernels (with the per-field lane
    sums) that a tile too large for the shared batch takes: images to 1e-6, gradients to 1e-4 of their largest
    value (float atomics). Every unzeroed buffer is handed out as NaN, so a gradient the adjoint leaves unwritten
    cannot pass on the last run's values."""
    from warpgs import KernelOptions
    from warpgs.kernels import blend as B
    from warpgs.kernels import reuse
    from warpgs.kernels.warp_lanes import BATCH_BUFFER_FLOATS

    scene = make_scene(**cfg)
    variants = {"batched": dict(kw), "capped": dict(kw, options=KernelOptions(max_registers_forward=32,
                                                                            max_registers_backward=64)),
                "global": dict(kw, tile_size=GLOBAL_LOAD_TILE)}  # fmt: skip
    runs = {}
    with reuse.poisoned_buffers():
        for variant, variant_kw in variants.items():
            out, lv = run_impl(scene, "cuda", return_meta=True, **variant_kw)
            gen = torch.Generator().manual_seed(5)
            loss = sum((out[k] * torch.randn(out[k].shape, generator=gen).to(out[k].device)).sum()
                       for k in IMAGE_KEYS if k in out)  # fmt: skip
            loss.backward()
            images = {k: out[k].detach().clone() for k in IMAGE_KEYS if k in out}  # (pooled: the next run reuses it)
            runs[variant] = (images, {k: v.grad.detach().cpu() for k, v in lv.items()}, out["meta"])
    out_g, g_g, meta_g = runs["global"]
    meta_b = runs["batched"][2]
    batch = meta_b["rasterization"].batch
    assert meta_g["rasterization"].batch == 0
    num_extra = cfg.get("n_extra", 0) + 3 * ("normals" in cfg)
    if B.batch_floats_per_entry(num_extra) * kw.get("tile_size", 16) ** 2 > BATCH_BUFFER_FLOATS:
        assert batch == 0, "the channels do not fit the shared buffer: the global-load path must be taken"
    else:
        assert batch == kw.get("tile_size", 16) ** 2, "shared batches not used"
        ranges = meta_b["tile_ranges"]
        longest = (ranges[:, 1] - ranges[:, 0]).max().item()
        assert longest > batch, f"longest tile list {longest}: the case no longer needs several rounds"
    for variant in ("batched", "capped"):
        out_b, g_b, _ = runs[variant]
        for k in IMAGE_KEYS:
            if k in out_b:
                err = (out_b[k] - out_g[k]).abs().max().item()
                assert err <= 1e-6, f"{k}: {variant} vs global loads differ by {err:.3g}"
        for k, gb in g_b.items():
            gg = g_g[k]
            scale = gg.abs().max().item() + 1e-12
            err = (gb - gg).abs().max().item()
            assert err <= 1e-4 * scale, f"d loss / d {k}: {variant} vs global differ by {err:.3g} (max |g| {scale:.3g})"


def test_unused_depth_skips_its_adjoint_terms(device, monkeypatch):
    """A loss that does not read depth runs the adjoint compiled without the depth terms (v_depth is None);
    its gradients equal those of the full adjoint fed a zero depth gradient."""
    R = importlib.import_module("warpgs.rasterize")  # the module (warpgs.rasterize is also the function)

    built = R._blend.blend_kernels
    requested = []
    monkeypatch.setattr(R._blend, "blend_kernels", lambda *a, **kw: requested.append(a) or built(*a, **kw))
    scene = make_scene(seed=30, n=400, width=37, height=23, n_extra=2, normals="shortest_axis", background="rgb")
    grads = {}
    for with_zero_depth in (False, True):
        out, lv = run_impl(scene, device)
        gen = torch.Generator().manual_seed(3)
        loss = sum((out[k] * torch.randn(out[k].shape, generator=gen).to(out[k].device)).sum()
                   for k in ("color", "alpha", "extra", "normal"))  # fmt: skip
        if with_zero_depth:
            loss = loss + 0.0 * out["depth"].sum()
        requested.clear()
        loss.backward()
        assert [a[:2] for a in requested] == [(5, with_zero_depth)], \
            f"adjoint variant {requested}, expected depth_grad={with_zero_depth}"
        grads[with_zero_depth] = {k: v.grad.detach().cpu() for k, v in lv.items()}
    for k, g0 in grads[False].items():
        g1 = grads[True][k]
        err = (g0 - g1).abs().max().item()
        assert err <= 1e-6 * (g1.abs().max().item() + 1e-12), f"d loss / d {k}: {err:.3g} apart"


def test_sigma_cut_pretest_changes_no_decision(device):
    """The blend's pre-test (skip sigma > ln(255 o) + margin before the exp) only drops entries the alpha test
    drops too: relaunching the forward with the pre-test disabled (infinite cuts) gives bit-identical images,
    transmittance and last contributors. Opacities span the whole range, so cuts run from ~0 to ln(255)."""
    import numpy as np
    import warp as wp

    R = importlib.import_module("warpgs.rasterize")
    scene = make_scene(seed=31, n=1500, n_extra=2, normals="shortest_axis", opacity_range=(0.004, 0.99))
    out, _ = run_impl(scene, device, grad=False, return_meta=True)
    r = out["meta"]["rasterization"]
    fwd = R._blend.blend_kernels(r.num_extra, batch=r.batch)[0]
    ins, outs = r.blend_forward_args
    before = [a.numpy().copy() for a in outs]
    no_cut = wp.full(r.sigma_cuts.shape[0], float("inf"), dtype=float, device=r.device)
    no_cut_geometry = R.pack_blend_geometry(r, sigma_cuts=no_cut)  # (CPU: the cuts are read from the packed rows)
    ins = [no_cut if a is r.sigma_cuts else no_cut_geometry if a is r.geometry else a for a in ins]
    R._launch_tiles(fwd, r.settings, r.device, lambda t: ins, lambda t: outs)
    names = ("color", "extra", "alpha", "depth", "final_T", "last_contributor")
    for name, a, b in zip(names, before, (x.numpy() for x in outs)):
        assert np.array_equal(a, b), f"{name} changes when the sigma pre-test is disabled"
    cuts = r.sigma_cuts.numpy()[r.radii.numpy()[:, 0] > 0]
    assert cuts.min() < 1.0 and cuts.max() > 5.0, "opacities no longer cover the cut range"
