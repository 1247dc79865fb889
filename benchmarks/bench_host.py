#!/usr/bin/env python
"""Host cost of one rasterizer forward+backward through ``warpgs.torch``, with host reuse off and on.

    python benchmarks/bench_host.py [--device cpu|cuda] [--gaussians 64] [--size 32] [--rounds 5] [--iters 300]

A scene so small that the kernels take next to no time (bench_raster.py's random scene with 64 Gaussians at
32x32 by default, SH degree 3, one CPU thread), so the time per call is what the host spends: argument packing,
allocations, torch interop, autograd. ``kernels/reuse.py`` (recorded launches and the buffer pool) is switched
off and on in alternating rounds (``reuse.RECORDED`` / ``reuse.POOLED``); each round times ``--iters`` calls and
the table gives the median and the best round. Prints a table, writes JSON.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

os.environ.setdefault("WARPGS_CPU_THREADS", "1")
HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import bench_raster as BR  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--gaussians", type=int, default=64)
    ap.add_argument("--size", type=int, default=32)
    ap.add_argument("--channels", type=int, default=0)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--iters", type=int, default=300)
    ap.add_argument("--json", default=os.path.join(HERE, "results", "bench_host.json"))
    args = ap.parse_args(argv)

    import warpgs.torch as wgt
    from warpgs.kernels import reuse

    s = BR.make_scene(args.gaussians, args.size, args.size, args.channels, 3, 0, args.device)
    run = BR.ours_fn(wgt, s)
    variants = {"reuse off": False, "reuse on": True}
    per_call = {v: [] for v in variants}

    def select(on):
        reuse.RECORDED = reuse.POOLED = on

    for v in variants.values():  # warm-up: compile, record, fill the pool
        select(v)
        for _ in range(20):
            BR._zero(s["params"])
            run(True)
    for _ in range(args.rounds):
        for name, v in variants.items():
            select(v)
            BR._sync(args.device)
            t0 = time.perf_counter()
            for _ in range(args.iters):
                BR._zero(s["params"])
                run(True)
            BR._sync(args.device)
            per_call[name].append((time.perf_counter() - t0) / args.iters * 1e3)
    select(True)
    rows = [dict(variant=v, median_ms=statistics.median(t), best_ms=min(t), rounds_ms=t) for v, t in per_call.items()]
    print(f"forward+backward through warpgs.torch, {args.gaussians} Gaussians at {args.size}x{args.size}, "
          f"C={args.channels}, {BR.device_name(args.device)}: ms per call")
    print(f"{'variant':26s} {'median':>8s} {'best':>8s}")
    for r in rows:
        print(f"{r['variant']:26s} {r['median_ms']:8.3f} {r['best_ms']:8.3f}")
    ratio = rows[1]["median_ms"] / rows[0]["median_ms"]
    print(f"on / off: {ratio:.3f}")
    out = dict(args=vars(args), device_name=BR.device_name(args.device), rows=rows, ratio_on_off=ratio)
    BR.write_results(args.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
