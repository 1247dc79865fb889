#!/usr/bin/env python
"""A/B of the blend's shared-memory batches, and where the rasterizer's forward+backward time goes.

    python benchmarks/bench_blend_ab.py --device cuda [--size 800] [--gaussians 300000] [--channels 0,4]
                                        [--rounds 4] [--iters 20] [--json PATH]

The scene and the loss are bench_raster.py's (random Gaussians, ``sum(image * w)`` through the torch API). For
each channel count, the variants (``--variants``, see ``_select``: ``batched`` (kernels/blend.py staging through
shared memory, the default), ``batched_geometry`` (the forward stages only the geometry and reads
colour/depth/extras of contributing entries from global memory), ``lanesums`` (the adjoint without the
reduce-scatter), ``global`` (no batches: every entry's
geometry read from the packed list-order rows, as on CPU, colour/depth/extras by id), ``noreuse`` (no recorded
launches or pooled buffers), ``regs_f<F>_b<B>`` (blend register caps), ``fast_exp`` / ``accurate_exp`` (the
falloff by the GPU's fast exponential / by ``expf``)) run in alternating rounds (medians
over rounds, so drift hits all alike). Per variant:

* ``fb_ms``: forward + backward, synchronised, as bench_raster times it;
* ``host_ms``: the same call until Python returns, without the final sync (host-side cost; the binning's one
  count readback is inside it);
* ``device_ms``: the sum of Warp's recorded CUDA activities per iteration (``wp.timing_begin``; torch's own
  kernels for the loss are not in it) and the largest ones by name;
* ``stages_ms``: ``warpgs.profiling`` stage times (each stage synchronised).

CPU works too (no device activities; batches are CUDA-only, so both variants are the same code there).
"""

import argparse
import importlib
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import bench_raster as BR  # noqa: E402


VARIANTS = ("batched", "batched_geometry", "global", "lanesums", "fast_exp", "accurate_exp")
DEFAULT_VARIANTS = "batched,batched_geometry,global,noreuse"
_DEFAULTS: dict = {}  # the blend module's build settings at the first _select (restored for each variant)


def _select(R, variant):
    """Set the module switches for ``variant`` (everything else at its default):

    * ``batched``: shared-memory batches, the forward staging geometry and payload, the reduce-scatter adjoint
      (warpgs.rasterize.LANE_SCATTER = True);
    * ``batched_geometry``: the forward stages geometry only; ``global``: no batches (packed geometry rows);
    * ``lanesums``: ``batched`` with the adjoint summing every field across the warp and lane 0 adding them
      (LANE_SCATTER = False; the reduce-scatter is the default since session 18's H200 A/B);
    * ``noreuse``: recorded launches and pooled buffers off (kernels/reuse.py), i.e. the host cost without them;
    * ``regs_f<F>_b<B>``: the blend kernels built with at most F (forward) / B (backward) registers per thread
      (``f-`` or ``b-``: uncapped), trading occupancy for spills (kernels/blend.py MAX_REGISTERS_*; every other
      variant builds with the defaults);
    * ``fast_exp`` / ``accurate_exp``: ``batched`` with the falloff by ``__expf`` / ``expf`` (kernels/blend.py
      FAST_EXP = True / False)."""
    from warpgs.kernels import blend, reuse

    defaults = _DEFAULTS.setdefault("blend", (blend.MAX_REGISTERS_FORWARD, blend.MAX_REGISTERS_BACKWARD,
                                              blend.FAST_EXP))  # fmt: skip

    R.SHARED_BATCHES = variant != "global"
    R.FORWARD_STAGES_PAYLOAD = variant != "batched_geometry"
    R.LANE_SCATTER = variant != "lanesums"  # (every other variant with the reduce-scatter)
    reuse.RECORDED = reuse.POOLED = variant != "noreuse"
    blend.MAX_REGISTERS_FORWARD, blend.MAX_REGISTERS_BACKWARD, fast_exp = defaults
    blend.FAST_EXP = {"fast_exp": True, "accurate_exp": False}.get(variant, fast_exp)
    if variant.startswith("regs_"):
        fwd, bwd = variant[len("regs_"):].split("_")
        blend.MAX_REGISTERS_FORWARD = None if fwd == "f-" else int(fwd[1:])
        blend.MAX_REGISTERS_BACKWARD = None if bwd == "b-" else int(bwd[1:])
    elif variant not in (*VARIANTS, "noreuse"):
        raise SystemExit(f"unknown variant {variant!r}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--size", type=int, default=800)
    ap.add_argument("--gaussians", type=int, default=300000)
    ap.add_argument("--channels", default="0,4")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--iters", type=int, default=20)
    ap.add_argument("--variants", default=DEFAULT_VARIANTS, help="comma-separated, see _select")
    ap.add_argument("--json", default="benchmarks/results/bench_blend_ab.json")
    args = ap.parse_args(argv)

    import torch
    import warp as wp

    R = importlib.import_module("warpgs.rasterize")  # the module (warpgs.rasterize is also the function)
    import warpgs.torch as wgt
    from warpgs import profiling

    device = args.device
    cuda = device.startswith("cuda")
    results = {"args": vars(args), "device_name": BR.device_name(device), "rows": []}
    for channels in [int(c) for c in args.channels.split(",")]:
        s = BR.make_scene(args.gaussians, args.size, args.size, channels, 3, 0, device)
        run = BR.ours_fn(wgt, s)
        variants = [v for v in args.variants.split(",") if v]
        samples = {v: {"fb": [], "host": [], "device": [], "stages": [], "activities": {}} for v in variants}
        for v in samples:  # warm-up: compile every variant
            _select(R, v)
            for _ in range(3):
                BR._zero(s["params"])
                run(True)
            BR._sync(device)
        for _ in range(args.rounds):
            for v, acc in samples.items():
                _select(R, v)
                fb, host = [], []
                for _ in range(args.iters):
                    BR._zero(s["params"])
                    BR._sync(device)
                    t0 = time.perf_counter()
                    run(True)
                    t1 = time.perf_counter()
                    BR._sync(device)
                    fb.append((time.perf_counter() - t0) * 1e3)
                    host.append((t1 - t0) * 1e3)
                acc["fb"].append(statistics.median(fb))
                acc["host"].append(statistics.median(host))
                if cuda:
                    wp.timing_begin(cuda_filter=wp.TIMING_ALL)
                    for _ in range(args.iters):
                        BR._zero(s["params"])
                        run(True)
                    BR._sync(device)
                    recs = wp.timing_end()
                    acc["device"].append(sum(r.elapsed for r in recs) / args.iters)
                    for r in recs:
                        acc["activities"][r.name] = acc["activities"].get(r.name, 0.0) + r.elapsed / (
                            args.iters * args.rounds)  # fmt: skip
                with profiling.collect() as stages:
                    for _ in range(args.iters):
                        BR._zero(s["params"])
                        run(True)
                acc["stages"].append({k: 1e3 * t / args.iters for k, t in stages.items()})
        _select(R, "batched")
        for v, acc in samples.items():
            row = {
                "channels": channels, "variant": v, "fb_ms": statistics.median(acc["fb"]),
                "fb_ms_rounds": acc["fb"], "host_ms": statistics.median(acc["host"]),
                "device_ms": statistics.median(acc["device"]) if acc["device"] else None,
                "stages_ms": {k: statistics.median(st[k] for st in acc["stages"]) for k in acc["stages"][0]},
                "top_activities_ms": dict(sorted(acc["activities"].items(), key=lambda kv: -kv[1])[:10]),
            }  # fmt: skip
            results["rows"].append(row)
            dev = "-" if row["device_ms"] is None else f"{row['device_ms']:.3f}"
            print(f"C={channels} {v:16s} f+b {row['fb_ms']:7.3f} ms  host {row['host_ms']:7.3f} ms  device busy "
                  f"{dev} ms  | " + ", ".join(f"{k} {t:.3f}" for k, t in row["stages_ms"].items()), flush=True)
            for name, t in row["top_activities_ms"].items():
                print(f"        {t:7.3f} ms  {name}")
        del s, run
        if cuda:
            torch.cuda.empty_cache()
    BR.write_results(args.json, results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
