#!/usr/bin/env python
"""Numerical stress sweep: a grid over adversarial Gaussian parameters through ``warpgs.torch.rasterize`` (forward
and backward) and the deferred pipeline (``warpgs.torch.render_deferred``), against the float64 references.

    python benchmarks/stress_sweep.py                      # the full grid, CPU, a few minutes
    python benchmarks/stress_sweep.py --quick              # a subset (~30 s)
    python benchmarks/stress_sweep.py --device cuda --json /tmp/stress_sweep_cuda.json   # + every configuration

Grid (each configuration: adversarial Gaussians mixed into 60 ordinary ones, 37x23 image, colour + normal + one
extra channel + RGB background, random cotangents on all five image outputs; ``tests/stress/stress_common.py``),
repeated with ``--seeds`` reseeded placements and rotations (default 3):

* ``scale``: 8 isotropic Gaussians of scale 1e-7 .. 1e4 (23 values, log-spaced; faint from 1e2 up);
* ``aniso``: scales (s, s/r, s/sqrt(r)), r = 1 .. 1e6 (13, log-spaced), s in {0.01, 0.1, 1, 10}, random rotations;
* ``opacity``: 8 pairs stacked on one line of sight, o = 0.5 .. 1 - 1e-7 and 1 (13 values around the 0.99 cap);
* ``near``: 3 Gaussians at camera depth near (1 + delta), delta = -1e-3 .. 10 (15 values), axis camera (exact
  depth, the reference given float32(near)) and rotated camera (default near; float32 world -> camera
  cancellation);
* ``qnorm``: |q| = 0, 1e-30 .. 1e20 (the known bug below ~1e-21 and above ~1.8e19);
* ``stack``: 10 .. 10000 faint, wide Gaussians in one 16x16 tile (16x16 image; up to ~2300 composite per pixel);
* ``misc``: exactly at a pixel centre, 1e6 px outside (small to giant), the camera inside (scale 10 .. 1e4),
  behind the camera, a radius above 1e9 px (the known bug);
* ``deferred``: the cube-edge/corner mirror (L = 3, 4, 5; sigmoid, identity), cancelling normals (exact, ring,
  grazing), adversarial Gaussians through render_deferred (3 seeds).

Per configuration and quantity: max |impl - ref| ("abs") and abs / max|ref| ("rel") on the compared pixels /
Gaussian rows, the tolerance ratio of tests/tolerances.py ("ratio" <= 1 passes), non-finite counts (over
everything, masks ignored) and the compared fraction. Masks: the reference's ambiguity bands plus the two
float32-conditioning masks of ``stress_common`` (``ill_conditioned``: cond_eff > 1e3 or a mean2d error estimate
> 1e-3 px; ``culled_side_plane_pixels``). To show that what those masks remove is float32 rounding rather than a
kernel error, every rasterizer configuration also reports the colour error on the pixels they remove, for the
implementation and for the float32 run of the same reference (``color_masked_impl`` / ``color_masked_f32ref``).

Also: visible Gaussians whose float32 conic is not positive definite (a c - b^2 <= 0), by cond(Sigma_2D) bucket,
on 20000 random extreme Gaussians. Prints the tables and appends one row (the per-group maxima, the summary and
the census) to ``benchmarks/results/stress_sweep.jsonl`` (``--results``: another file, ``-``: none).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import traceback

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, os.path.join(ROOT, "tests", "stress"))
sys.path.insert(0, os.path.join(ROOT, "tests"))
sys.path.insert(0, HERE)

import numpy as np  # noqa: E402
import torch  # noqa: E402

import stress_common as sc  # noqa: E402
from stress_common import f64  # noqa: E402
from results_log import append_row  # noqa: E402

RASTER_Q = ["color", "alpha", "depth", "normal", "extra", "grad_means", "grad_quats", "grad_scales",
            "grad_opacities", "grad_colors_or_sh", "grad_extra", "grad_background"]  # fmt: skip
DEFERRED_Q = ["image", "reflection", "image_stage", "normal", "alpha", "grad_means", "grad_quats", "grad_scales",
              "grad_opacities", "grad_sh", "grad_refl", "grad_envmap_raw"]  # fmt: skip
SHORT = {"grad_means": "g_mean", "grad_quats": "g_quat", "grad_scales": "g_scale", "grad_opacities": "g_opac",
         "grad_colors_or_sh": "g_col", "grad_extra": "g_extra", "grad_background": "g_bg", "grad_sh": "g_sh",
         "grad_refl": "g_refl", "grad_envmap_raw": "g_env", "reflection": "refl", "image_stage": "img_stage"}


# --------------------------------------------------------------------------- configurations
def _place(cam, n, seed, z=(2.0, 6.0)):
    gen = torch.Generator().manual_seed(seed)
    u = torch.rand(n, generator=gen, dtype=f64) * cam.width
    v = torch.rand(n, generator=gen, dtype=f64) * cam.height
    zz = z[0] + (z[1] - z[0]) * (torch.arange(n, dtype=f64) + 0.5) / n
    return sc.pixel_to_cam(cam, u, v, zz)


def _rot():
    cam = sc.rotated_camera(37, 23, seed=5)
    return cam, sc.background_scene(cam, 60, seed=1)


def _axis():
    cam = sc.axis_camera(37, 23)
    return cam, sc.background_scene(cam, 60, seed=1)


EXACT = dict(depth_rel=-1.0)


def raster_configs(quick: bool, rep: int = 0):
    """Yields (group, name, thunk -> (scene, compare kwargs)); ``rep`` reseeds the adversarial placements and
    rotations (and the stacks)."""
    R = 100 * rep
    scales = [1e-7, 1e-4, 1e-1, 1e2, 1e4] if quick else list(np.logspace(-7, 4, 23))
    for s in scales:
        def mk(s=s):
            cam, base = _rot()
            adv = sc.adversarial(cam, _place(cam, 8, 2 + R), s * torch.tensor([1.0, 0.8, 1.2]),
                                 opacities=0.05 if s >= 1e2 else 0.7, seed=3 + R)  # fmt: skip
            return sc.concat(base, **adv), {}
        yield "scale", f"s={s:.0e}", mk
    ratios = [1.0, 1e2, 1e4, 1e6] if quick else list(np.logspace(0, 6, 13))
    bigs = [0.1, 10.0] if quick else [0.01, 0.1, 1.0, 10.0]
    for r in ratios:
        for big in bigs:
            def mk(r=r, big=big):
                cam, base = _rot()
                s = torch.tensor([big, big / r, big / math.sqrt(r)], dtype=f64)
                adv = sc.adversarial(cam, _place(cam, 8, 4 + R), s, opacities=0.05 if big >= 1 else 0.6, seed=5 + R)
                return sc.concat(base, **adv), {}
            yield "aniso", f"r={r:.0e} s={big:g}", mk
    opac = [0.5, 0.99, 0.9999999] if quick else [0.5, 0.9, 0.98, 0.98999, 0.99, 0.99001, 0.995, 0.999, 0.9999,
                                                  0.99999, 0.999999, 0.9999999, 1.0]  # fmt: skip
    for o in opac:
        def mk(o=o):
            cam, base = _rot()
            t = _place(cam, 8, 10 + R)
            adv = sc.adversarial(cam, torch.cat([t, t * 1.1]), torch.tensor([0.2, 0.15, 0.1]), opacities=o,
                                 seed=11 + R)  # fmt: skip
            return sc.concat(base, **adv), {}
        yield "opacity", f"o={o!r}", mk
    near32 = float(np.float32(sc.NEAR))
    deltas = [-1e-5, 0.0, 1e-5, 1.0] if quick else [-1e-3, -1e-4, -1e-5, -1e-6, -1e-7, 0.0, 1e-7, 1e-6, 1e-5, 1e-4,
                                                     1e-3, 1e-2, 1e-1, 1.0, 10.0]  # fmt: skip
    for dl in deltas:
        for camkind in ("axis", "rot"):
            def mk(dl=dl, camkind=camkind):
                cam, base = _axis() if camkind == "axis" else _rot()
                z = float(np.float32(near32 * (1.0 + dl)))
                t = sc.pixel_to_cam(cam, torch.tensor([6.0, 18.5, 30.0]), torch.tensor([6.0, 11.5, 17.0]),
                                    torch.tensor([z, z * (1 + 3e-7), z * (1 + 6e-7)]))  # fmt: skip
                if camkind == "axis":
                    t[:, 2] = torch.tensor(np.float32(t[:, 2].numpy()), dtype=f64)
                adv = sc.adversarial(cam, t, 0.1 * torch.tensor([0.002, 0.0015, 0.001]), opacities=0.6, seed=12 + R)
                kw = dict(bands=dict(EXACT, plane_rel=-1.0), near_plane=near32) if camkind == "axis" else {}
                return sc.concat(base, **adv), kw
            yield "near", f"{camkind} d={dl:+.0e}", mk
    qn = [1e-20, 1e-22, 0.0, 1e20] if quick else [1e-30, 1e-23, 1e-22, 1e-21, 1e-20, 1e-19, 1e-10, 1.0, 1e10,
                                                 1e19, 1e20, 0.0]  # fmt: skip
    for q in qn:
        def mk(q=q):
            cam, base = _rot()
            adv = sc.adversarial(cam, _place(cam, 8, 6 + R), torch.tensor([0.2, 0.05, 0.1]), opacities=0.7, seed=7 + R)
            adv["quats"] = adv["quats"] / adv["quats"].norm(dim=-1, keepdim=True) * q
            return sc.concat(base, **adv), {}
        yield "qnorm", f"|q|={q:.0e}", mk
    stacks = [10, 1000, 3000] if quick else [10, 100, 300, 1000, 2000, 3000, 5000, 10000]
    for n in stacks:
        def mk(n=n):
            cam = sc.axis_camera(16, 16)
            gen = torch.Generator().manual_seed(n + R)
            z = 2.0 + 6.0 * (torch.randperm(n, generator=gen).double() + 0.5) / n
            u = 8.0 + 3 * torch.randn(n, generator=gen, dtype=f64)
            v = 8.0 + 3 * torch.randn(n, generator=gen, dtype=f64)
            s = 30.0 / float(cam.K[0, 0]) * z[:, None] * (0.7 + 0.6 * torch.rand(n, 3, generator=gen, dtype=f64))
            lo = 0.0045 if n >= 1000 else 0.05
            op = lo + (lo / 3) * torch.rand(n, generator=gen, dtype=f64)
            scene = sc.build_scene(cam, sc.pixel_to_cam(cam, u, v, z), sc.random_quats(n, gen), s, op,
                                   torch.rand(n, 3, generator=gen), extra=torch.randn(n, 1, generator=gen),
                                   background=torch.rand(3, generator=gen), normals="shortest_axis")  # fmt: skip
            return scene, dict(bands=EXACT)
        yield "stack", f"n={n}", mk

    def pixel_centre():
        cam, base = _axis()
        t = torch.tensor([[0.0, 0.0, 2.5], [0.0, 0.0, 3.0], [0.0, 0.0, 3.5]], dtype=f64)
        s = torch.tensor([[0.01, 0.02, 0.015], [1e-7, 1e-7, 1e-7], [0.5, 0.3, 1e-3]], dtype=f64)
        return sc.concat(base, **sc.adversarial(cam, t, s, opacities=0.7, seed=14 + R)), dict(bands=EXACT)
    yield "misc", "pixel centre", pixel_centre
    for size in ([0.01, 1e5] if quick else [0.01, 1e3, 3e4, 1e5]):
        def far(size=size):
            cam, base = _axis()
            t = sc.pixel_to_cam(cam, torch.tensor([1e6, -1e6, 18.0, 1e6]), torch.tensor([11.0, 5.0, -1e6, 1e6]),
                                torch.tensor([4.0, 5.0, 6.0, 3.5]))  # fmt: skip
            adv = sc.adversarial(cam, t, size * torch.tensor([1.0, 0.7, 0.5]), opacities=0.3, seed=16 + R)
            return sc.concat(base, **adv), dict(bands=EXACT)
        yield "misc", f"1e6 px out s={size:g}", far
    for s in ([10.0, 1e4] if quick else [10.0, 1e2, 1e3, 1e4]):
        def inside(s=s):
            cam, base = _axis()
            t = torch.tensor([[0.0, 0.0, 0.02], [0.01, -0.02, 0.5], [0.3, 0.1, 1.0]], dtype=f64)
            adv = sc.adversarial(cam, t, s * torch.tensor([1.0, 0.5, 0.7]), opacities=0.3, seed=17 + R)
            return sc.concat(base, **adv), dict(bands=EXACT)
        yield "misc", f"camera inside s={s:g}", inside

    def behind():
        cam, base = _axis()
        t = torch.tensor([[0.0, 0.0, -1e-7], [0.001, 0.0, -sc.NEAR], [0.3, -0.2, -1.0], [10.0, 5.0, -1e3],
                          [0.0, 0.0, 0.0], [0.0, 0.0, -0.5]], dtype=f64)  # fmt: skip
        s = torch.tensor([[1e-3] * 3, [1e-7] * 3, [1.0, 0.5, 0.7], [1e4] * 3, [100.0, 50.0, 70.0], [1e4, 1e2, 1e3]])
        return sc.concat(base, **sc.adversarial(cam, t, s.double(), opacities=0.5, seed=13 + R)), dict(bands=EXACT)
    yield "misc", "behind / at campos", behind

    def radius_1e9():
        cam = sc.axis_camera(37, 23, fx=1000.0)
        base = sc.background_scene(cam, 40, seed=1)
        adv = sc.adversarial(cam, torch.tensor([[0.001, 0.0, 0.02]], dtype=f64), torch.tensor([1e4, 0.6e4, 0.8e4]),
                             opacities=0.3, seed=18 + R)  # fmt: skip
        return sc.concat(base, **adv), dict(bands=EXACT)
    yield "misc", "radius > 1e9 px", radius_1e9


def deferred_configs(quick: bool):
    import test_stress_deferred as tsd  # the cases of the test-suite (tests/stress is on sys.path)

    for L in ([3, 4] if quick else [3, 4, 5]):
        for act in ("sigmoid", "identity"):
            yield "deferred", f"mirror L={L} {act}", (lambda L=L, act=act: (tsd._mirror_case(L, act),
                                                                            dict(cube_mask=(L % 2 == 0))))
    for v in tsd.CANCEL_VARIANTS:
        yield "deferred", f"cancel {v}", (lambda v=v: (tsd._cancel_case(v), dict(bands=EXACT, normal_min=0.02)))
    for seed in ([0] if quick else [0, 1, 2]):
        yield "deferred", f"adversarial seed={seed}", (lambda seed=seed: (tsd._adversarial_deferred_case(seed),
                                                                          dict(normal_min=0.02)))


# --------------------------------------------------------------------------- running
def _own_mask(ref):
    """The reference's ambiguity mask without the float32-conditioning extension."""
    m = torch.zeros_like(ref["ambiguous"])
    for k, v in ref["ambiguous_reasons"].items():
        if k != "ill_conditioned":
            m |= v
    return m


def run_raster(scene, kw, device, with_f32):
    t0 = time.perf_counter()
    c = sc.compare(scene, device=device, **kw)
    rec = dict(metrics={k: {kk: float(vv) for kk, vv in m.items()} for k, m in c.metrics.items()},
               compared=1.0 - c.ambiguous_fraction, n=int(scene.n), visible=int(sc.visible(c).sum()),
               visible_ref=int(c.ref["proj"]["visible"].sum()),
               reasons={k: int(v.sum()) for k, v in c.ref["ambiguous_reasons"].items() if int(v.sum())})  # fmt: skip
    # colour error on the pixels the float32-conditioning mask removes: implementation vs float32 reference
    ill = c.ref["ambiguous_reasons"].get("ill_conditioned", torch.zeros_like(c.ref["ambiguous"]))
    removed = ill & ~_own_mask(c.ref)
    rec["masked_pixels"] = int(removed.sum())
    if bool(removed.any()):
        e = c.ref["color"].detach()
        rec["color_masked_impl"] = float((c.out["color"].detach().cpu().double() - e).abs()[removed].max())
        if with_f32:
            bands = kw.get("bands")
            extra = {k: v for k, v in kw.items() if k not in ("bands",)}
            with sc.torch_single_thread():
                r32, _ = sc.run_ref(scene, grad=False, dtype=torch.float32, bands=bands, **extra)
            rec["color_masked_f32ref"] = float((r32["color"].detach().double() - e).abs()[removed].max())
    rec["seconds"] = time.perf_counter() - t0
    return rec


def run_deferred(case, kw, device):
    t0 = time.perf_counter()
    c = sc.deferred_compare(case, device=device, **kw)
    return dict(metrics={k: {kk: float(vv) for kk, vv in m.items()} for k, m in c.metrics.items()},
                compared=1.0 - c.ambiguous_fraction, n=int(case.scene.n),
                reasons={k: int(v.sum()) for k, v in c.ref["ambiguous_reasons"].items() if int(v.sum())},
                seconds=time.perf_counter() - t0)  # fmt: skip


def conic_pd_census(n=20000, seed=0, device="cpu"):
    """Visible Gaussians with a non-positive-definite float32 conic, by cond(Sigma_2D) (float64) bucket."""
    cam = sc.rotated_camera(37, 23, seed=5)
    gen = torch.Generator().manual_seed(seed)
    u = torch.rand(n, generator=gen, dtype=f64) * 37
    v = torch.rand(n, generator=gen, dtype=f64) * 23
    z = 10 ** (-2 + 4 * torch.rand(n, generator=gen, dtype=f64))
    s = 10 ** (-7 + 11 * torch.rand(n, 3, generator=gen, dtype=f64))
    scene = sc.build_scene(cam, sc.pixel_to_cam(cam, u, v, z), sc.random_quats(n, gen), s,
                           torch.full((n,), 0.9, dtype=f64), torch.rand(n, 3, generator=gen, dtype=f64))  # fmt: skip
    with sc.torch_single_thread():
        out, _ = sc.run_impl(scene, device, grad=False)
        p = sc.ref.project(scene.means, scene.quats, scene.scales, scene.opacities, scene.viewmat, scene.K, 37, 23)
    vis = (out["radii"].cpu() > 0).all(-1)
    con = out["conics"].detach().cpu().double()
    pd = (con[:, 0] > 0) & (con[:, 2] > 0) & (con[:, 0] * con[:, 2] - con[:, 1] ** 2 > 0)
    cv = p["raw"]["cov2d"].detach()
    S = torch.stack([torch.stack([cv[:, 0], cv[:, 1]], -1), torch.stack([cv[:, 1], cv[:, 2]], -1)], -2)
    ev = torch.linalg.eigvalsh(S)
    cond = ev[:, 1] / ev[:, 0].clamp_min(1e-300)
    edges = [1.0, 1e3, 1e5, 1e6, 1e7, 1e8, 1e10, math.inf]
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = vis & (cond >= lo) & (cond < hi)
        rows.append(dict(cond_lo=lo, cond_hi=hi, visible=int(m.sum()), non_pd=int((m & ~pd).sum())))
    bad = vis & ~pd
    ex = None
    if bool(bad.any()):
        i = int(torch.nonzero(bad)[0])
        ex = dict(scales=scene.scales[i].tolist(), quat=scene.quats[i].tolist(), depth=float(z[i]),
                  conic=con[i].tolist(), cond=float(cond[i]))  # fmt: skip
    return dict(n=n, visible=int(vis.sum()), non_pd=int(bad.sum()),
                nonfinite_conics=int((~torch.isfinite(con[vis])).sum()), buckets=rows, example=ex)  # fmt: skip


# --------------------------------------------------------------------------- output
def _fmt(x):
    if x is None:
        return "-"
    if x == 0:
        return "0"
    if not math.isfinite(x):
        return "inf" if x > 0 else "nan"
    return f"{x:.1e}"


def print_table(title, records, quantities, key):
    cols = [SHORT.get(q, q) for q in quantities]
    w = max(24, max((len(r["name"]) + len(r["group"]) + 1 for r in records), default=24))
    head = f"{'config':<{w}} " + " ".join(f"{c:>8}" for c in cols) + f" {'cmp%':>5} {'nonfin':>6}"
    print(f"\n{title}")
    print(head)
    print("-" * len(head))
    for r in records:
        if "error" in r:
            print(f"{r['group'] + ' ' + r['name']:<{w}} ERROR {r['error']}")
            continue
        m = r["metrics"]
        vals = " ".join(f"{_fmt(m[q][key]) if q in m else '-':>8}" for q in quantities)
        nf = sum(int(v["nonfinite"]) for v in m.values())
        print(f"{r['group'] + ' ' + r['name']:<{w}} {vals} {100 * r['compared']:5.1f} {nf:6d}")


def known_bug(group, name):
    """Configurations that exercise the kernel bugs tests/stress documents (xfail there)."""
    if group == "qnorm":
        q = float(name.split("=")[1].split()[0])
        return q == 0.0 or q <= 1e-21 or q >= 1e20
    return name.startswith("radius > 1e9")


def group_table(records, quantities, title):
    """One row per group (known-bug configurations in their own rows): max over its configurations."""
    groups = {}
    for r in records:
        if "metrics" not in r:
            continue
        key = r["group"] + (" (known bug)" if known_bug(r["group"], r["name"].split(" #")[0]) else "")
        if r["group"] == "near":
            key = f"near {r['name'].split()[0]}" + key[4:]
        groups.setdefault(key, []).append(r)
    cols = [SHORT.get(q, q) for q in quantities]
    print(f"\n{title}")
    head = f"{'group':<22} {'n':>4} {'stat':>5} " + " ".join(f"{c:>8}" for c in cols) + f" {'cmp%':>5} {'nonfin':>6}"
    print(head)
    print("-" * len(head))
    out = {}
    for key, rs in groups.items():
        agg = {}
        for stat in ("abs", "rel", "ratio"):
            vals = [max((r["metrics"][q][stat] for r in rs if q in r["metrics"]), default=None) for q in quantities]
            nf = sum(int(m["nonfinite"]) for r in rs for m in r["metrics"].values())
            cmp_ = min(r["compared"] for r in rs)
            print(f"{key if stat == 'abs' else '':<22} {len(rs) if stat == 'abs' else '':>4} {stat:>5} "
                  + " ".join(f"{_fmt(v):>8}" for v in vals) + (f" {100 * cmp_:5.1f} {nf:6d}" if stat == "abs" else ""))
            agg[stat] = dict(zip(quantities, vals))
        agg.update(configs=len(rs), nonfinite=nf, min_compared=cmp_)
        out[key] = agg
    return out


def summarize(records, quantities):
    out = {}
    for q in quantities:
        best = dict(abs=0.0, rel=0.0, ratio=0.0, nonfinite=0, worst_ratio_config=None)
        for r in records:
            m = r.get("metrics", {}).get(q)
            if m is None:
                continue
            best["nonfinite"] += int(m["nonfinite"])
            for k in ("abs", "rel"):
                best[k] = max(best[k], m[k])
            if m["ratio"] >= best["ratio"]:
                best["ratio"] = m["ratio"]
                best["worst_ratio_config"] = f"{r['group']} {r['name']}"
        out[q] = best
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--quick", action="store_true", help="a subset of the grid")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--seeds", type=int, default=None, help="reseeded repetitions of the grid (default 3; 1 quick)")
    ap.add_argument("--no-f32-reference", action="store_true", help="skip the float32-reference column")
    ap.add_argument("--results", default=None,
                        help="JSON-lines file for the row (default results/stress_sweep.jsonl; '-': none)")
    ap.add_argument("--json", default=None, help="also write every configuration's errors to this JSON file")
    a = ap.parse_args(argv)
    a.seeds = a.seeds or (1 if a.quick else 3)

    import warp as wp

    from warpgs._warp import init_warp

    init_warp()
    t_start = time.perf_counter()
    raster, deferred = [], []
    configs = [(g, n if rep == 0 else f"{n} #{rep}", mk) for rep in range(a.seeds)
               for g, n, mk in raster_configs(a.quick, rep)]  # fmt: skip
    for group, name, mk in configs:
        rec = dict(group=group, name=name)
        try:
            scene, kw = mk()
            rec.update(run_raster(scene, kw, a.device, not a.no_f32_reference))
        except Exception as e:  # keep sweeping; the error is part of the result
            rec["error"] = f"{type(e).__name__}: {e}"
            traceback.print_exc()
        raster.append(rec)
        print(f"  {group:8s} {name:24s} {rec.get('seconds', 0):6.2f} s", file=sys.stderr)
    for group, name, mk in deferred_configs(a.quick):
        rec = dict(group=group, name=name)
        try:
            case, kw = mk()
            rec.update(run_deferred(case, kw, a.device))
        except Exception as e:
            rec["error"] = f"{type(e).__name__}: {e}"
            traceback.print_exc()
        deferred.append(rec)
        print(f"  {group:8s} {name:24s} {rec.get('seconds', 0):6.2f} s", file=sys.stderr)
    census = conic_pd_census(device=a.device)
    elapsed = time.perf_counter() - t_start

    print_table("rasterizer: max |impl - ref64| on compared pixels / rows", raster, RASTER_Q, "abs")
    print_table("rasterizer: max rel error (abs / max|ref|)", raster, RASTER_Q, "rel")
    print_table("rasterizer: tolerance ratio (tests/tolerances.py; <= 1 passes)", raster, RASTER_Q, "ratio")
    print("\nrasterizer: colour error on the pixels the float32-conditioning mask removes")
    print(f"{'config':<32} {'pixels':>6} {'impl':>9} {'f32 ref':>9}")
    for r in raster:
        if r.get("masked_pixels"):
            print(f"{r['group'] + ' ' + r['name']:<32} {r['masked_pixels']:6d} {_fmt(r.get('color_masked_impl')):>9} "
                  f"{_fmt(r.get('color_masked_f32ref')):>9}")
    print_table("deferred: max |impl - ref64|", deferred, DEFERRED_Q, "abs")
    print_table("deferred: tolerance ratio", deferred, DEFERRED_Q, "ratio")
    g_r = group_table(raster, RASTER_Q, "rasterizer, per group: max over its configurations (min compared %)")
    g_d = group_table(deferred, DEFERRED_Q, "deferred, per group")
    s_r = summarize([r for r in raster if not known_bug(r["group"], r["name"].split(" #")[0])], RASTER_Q)
    s_d = summarize(deferred, DEFERRED_Q)
    print("\nsummary over all configurations except the known-bug ones (|q| == 0, <= 1e-21 or >= 1e20; radius > 1e9 "
          "px)")
    print(f"{'quantity':<22} {'max abs':>9} {'max rel':>9} {'max ratio':>9} {'nonfinite':>9}  worst")
    for title, summ in (("raster", s_r), ("deferred", s_d)):
        for q, m in summ.items():
            print(f"{title + ' ' + q:<22} {_fmt(m['abs']):>9} {_fmt(m['rel']):>9} {_fmt(m['ratio']):>9} "
                  f"{m['nonfinite']:9d}  {m['worst_ratio_config']}")
    print(f"\nconic census: {census['visible']} visible of {census['n']} extreme random Gaussians, "
          f"{census['non_pd']} with a c - b^2 <= 0 (float32), {census['nonfinite_conics']} non-finite")
    for b in census["buckets"]:
        print(f"  cond(Sigma_2D) in [{b['cond_lo']:.0e}, {b['cond_hi']:.0e}): {b['non_pd']:5d} / {b['visible']:5d}")
    if census["example"]:
        print(f"  e.g. {census['example']}")
    print(f"\n{len(raster) + len(deferred)} configurations in {elapsed:.1f} s on {a.device}")

    masks = ("reference ambiguity bands + stress_common.ill_conditioned (cond_eff > 1e3 or mean2d error estimate > "
             "1e-3 px) + stress_common.culled_side_plane_pixels; deferred: + the cube-map band (except the odd-L "
             "mirrors) and, for the cotangent only, |N| < 0.02")
    summary = dict(seconds=elapsed, configurations=len(raster) + len(deferred), groups=dict(raster=g_r, deferred=g_d),
                   summary=dict(raster_without_known_bugs=s_r, deferred=s_d), conic_census=census,
                   versions=dict(torch=torch.__version__, warp=wp.__version__))  # fmt: skip
    if a.results != "-":
        append_row("stress_sweep", device=a.device, path=a.results, metrics=summary,
                   options=dict(quick=a.quick, seeds=a.seeds, f32_reference=not a.no_f32_reference, masks=masks))
    if a.json:
        from warpgs.runner import write_json_atomic

        write_json_atomic(a.json, dict(summary, raster=raster, deferred=deferred, masks=masks))
        print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
