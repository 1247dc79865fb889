#!/usr/bin/env python
"""GPU diagnostic: where the host time of one rasterizer forward+backward goes (cProfile).

    python benchmarks/gpu/diag_host.py [--device cuda] [--gaussians 300000] [--size 800] [--iters 50]

bench_blend_ab.py showed the torch-API forward+backward at 800x800 / 300k Gaussians host-bound on an H100
(host 4.4-4.8 ms until Python returns, device busy 2.9-4.0 ms). This runs the same call under cProfile and
prints the functions by own time and by cumulative time, plus the wall time per call with and without the
profiler, so the host cost can be attributed (launch packing, allocations, torch interop, the count readback).
"""

import argparse
import cProfile
import io
import os
import pstats
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import bench_raster as BR  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser()
    BR.add_diag_scene_args(ap)
    ap.add_argument("--iters", type=int, default=50)
    ap.add_argument("--top", type=int, default=35)
    args = ap.parse_args(argv)

    s, run = BR.diag_scene(args)

    def loop(n):
        for _ in range(n):
            BR._zero(s["params"])
            run(True)
        BR._sync(args.device)

    loop(5)
    t0 = time.perf_counter()
    loop(args.iters)
    wall = (time.perf_counter() - t0) / args.iters * 1e3
    pr = cProfile.Profile()
    t0 = time.perf_counter()
    pr.enable()
    loop(args.iters)
    pr.disable()
    prof = (time.perf_counter() - t0) / args.iters * 1e3
    print(f"f+b wall {wall:.3f} ms per call; under cProfile {prof:.3f} ms (N={args.gaussians}, {args.size}px, "
          f"C={args.channels}, {args.iters} calls)")
    for key in ("tottime", "cumtime"):
        buf = io.StringIO()
        pstats.Stats(pr, stream=buf).sort_stats(key).print_stats(args.top)
        print(f"---- by {key} (seconds over {args.iters} calls)")
        print("\n".join(line for line in buf.getvalue().splitlines() if line.strip())[:12000])
    return 0


if __name__ == "__main__":
    sys.exit(main())
