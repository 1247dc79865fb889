#!/usr/bin/env python
"""GPU diagnostic: the host and device timeline of one rasterizer forward+backward through ``warpgs.torch``.

    python benchmarks/gpu/diag_timeline.py [--device cuda] [--gaussians 300000] [--size 800] [--calls 5] [--json F]

bench_blend_ab.py gives totals (H200, session 15: the call returns after 2.8 ms of host time, the GPU is busy
2.5 ms, the call takes 4.2 ms); this says *when* things happen. Every kernel launch (``kernels/reuse.py``), the
two radix sorts, the scan and the intersection-count readback of one call are timed on the host
(``perf_counter`` before and after), and on CUDA a timing event recorded after each marks when the GPU got
through it. Buffers from the pool, zeroing, Warp -> torch conversions and the rest are summed per kind. The
table then shows where the host spends the time before the blend adjoint is launched (after that the GPU is
the bound), how long the readback waits, and where the GPU waits for the host. The events add a few us each;
the totals are printed with and without them. ``--calls`` calls are traced after a warm-up, the median call
is printed. Writes JSON.
"""

from __future__ import annotations

import argparse
import collections
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import bench_raster as BR  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser()
    BR.add_diag_scene_args(ap)
    ap.add_argument("--calls", type=int, default=5)
    ap.add_argument("--json", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "results",
                                                   "diag_timeline.json"))
    args = ap.parse_args(argv)

    import warp as wp

    import warpgs.torch as wgt
    from warpgs.kernels import binning, reuse

    s, run = BR.diag_scene(args)
    dev = wp.get_device(args.device)
    cuda = dev.is_cuda

    def call():
        BR._zero(s["params"])
        run(True)
        BR._sync(args.device)

    for _ in range(10):
        call()
    t0 = time.perf_counter()
    for _ in range(20):
        call()
    plain_ms = (time.perf_counter() - t0) / 20 * 1e3

    events: list = []  # (name, host start, host end, event or None)
    summed = collections.defaultdict(lambda: [0, 0.0])  # kind -> [count, host seconds]
    state = {"on": False}

    def timed(fn, record):
        """``fn`` that, while tracing is on, hands its host start and end to ``record(args, kwargs, h0, h1)``."""

        def wrapper(*a, **k):
            if not state["on"]:
                return fn(*a, **k)
            h0 = time.perf_counter()
            out = fn(*a, **k)
            record(a, k, h0, time.perf_counter())
            return out

        return wrapper

    def traced(name_of, fn):  # an event row, with a CUDA event for when the GPU got through it
        def record(a, k, h0, h1):
            ev = None
            if cuda:
                ev = wp.Event(dev, enable_timing=True)
                wp.record_event(ev)
            events.append((name_of(a, k), h0, h1, ev))

        return timed(fn, record)

    def summed_as(kind, fn):  # counted and summed per kind
        def record(a, k, h0, h1):
            acc = summed[kind]
            acc[0] += 1
            acc[1] += h1 - h0

        return timed(fn, record)

    def mark(name, fn):
        def wrapper(*a, **k):
            if state["on"]:
                events.append((name, time.perf_counter(), None, None))
            return fn(*a, **k)

        return wrapper

    reuse.launch = traced(lambda a, k: a[0].key, reuse.launch)
    for mod in (binning, sys.modules["warpgs.rasterize"], sys.modules["warpgs.cpu_parallel"],
                sys.modules["warpgs.optim"]):  # fmt: skip
        if hasattr(mod, "launch"):
            mod.launch = reuse.launch
        if hasattr(mod, "buffer"):
            mod.buffer = summed_as("pool buffer", mod.buffer)
    wp.utils.radix_sort_pairs = traced(lambda a, k: f"radix_sort_pairs({a[2]})", wp.utils.radix_sort_pairs)
    wp.utils.array_scan = traced(lambda a, k: "array_scan", wp.utils.array_scan)
    binning._read_last = traced(lambda a, k: "count readback (sync)", binning._read_last)
    wp.array.zero_ = summed_as("zero_ (memset)", wp.array.zero_)
    wgt._torch = summed_as("wp.to_torch", wgt._torch)
    wgt._wp = summed_as("_wp view", wgt._wp)
    fwd, bwd = wgt._Rasterize.forward, wgt._Rasterize.backward
    wgt._Rasterize.forward = staticmethod(mark("autograd forward entered", fwd))
    wgt._Rasterize.backward = staticmethod(mark("autograd backward entered", bwd))

    traces = []
    for _ in range(args.calls):
        events.clear()
        summed.clear()
        BR._zero(s["params"])
        BR._sync(args.device)
        start = None
        if cuda:
            start = wp.Event(dev, enable_timing=True)
            wp.record_event(start)
        state["on"] = True
        h_start = time.perf_counter()
        run(True)
        h_return = time.perf_counter()
        state["on"] = False
        BR._sync(args.device)
        h_done = time.perf_counter()
        rows = []
        for name, h0, h1, ev in events:
            gpu = wp.get_event_elapsed_time(start, ev) if ev is not None else None
            rows.append(dict(op=name, host_start_ms=(h0 - h_start) * 1e3,
                             host_ms=None if h1 is None else (h1 - h0) * 1e3, gpu_done_ms=gpu))  # fmt: skip
        traces.append(dict(rows=rows, host_return_ms=(h_return - h_start) * 1e3, wall_ms=(h_done - h_start) * 1e3,
                           summed={k: dict(count=v[0], host_ms=v[1] * 1e3) for k, v in summed.items()}))  # fmt: skip

    med = sorted(traces, key=lambda t: t["wall_ms"])[len(traces) // 2]
    walls = ", ".join(f"{t['wall_ms']:.2f}" for t in traces)
    print(f"{BR.device_name(args.device)}: N={args.gaussians}, {args.size}px, C={args.channels}; untraced call "
          f"{plain_ms:.3f} ms; traced median call: host returns at {med['host_return_ms']:.3f} ms, done at "
          f"{med['wall_ms']:.3f} ms (walls {walls})")
    print(f"{'host at':>8s} {'host ms':>8s} {'GPU done':>9s}  op")
    for r in med["rows"]:
        hm = "" if r["host_ms"] is None else f"{r['host_ms']:8.3f}"
        gd = "" if r["gpu_done_ms"] is None else f"{r['gpu_done_ms']:9.3f}"
        print(f"{r['host_start_ms']:8.3f} {hm:>8s} {gd:>9s}  {r['op']}")
    print("summed per kind (host):")
    for k, v in sorted(med["summed"].items(), key=lambda kv: -kv[1]["host_ms"]):
        print(f"  {k:24s} {v['count']:4d} calls  {v['host_ms']:7.3f} ms")
    traced_ms = sum(r["host_ms"] or 0.0 for r in med["rows"])
    print(f"traced ops' own host time {traced_ms:.3f} ms of {med['host_return_ms']:.3f}")
    BR.write_results(args.json, dict(args=vars(args), device_name=BR.device_name(args.device), untraced_ms=plain_ms,
                                     median=med, walls_ms=[t["wall_ms"] for t in traces]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
