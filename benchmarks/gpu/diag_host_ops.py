#!/usr/bin/env python
"""GPU diagnostic: the host cost of each kind of operation a rasterizer forward+backward makes.

    python benchmarks/gpu/diag_host_ops.py [--device cuda] [--n 300000] [--reps 2000] [--json F]

The forward+backward through ``warpgs.torch`` is host-bound on CUDA (bench_blend_ab.py, H200: Python returns
after 2.8 ms, the GPU is busy 2.5 ms) and cProfile inflates small calls too much to say which of them matter.
This times each operation alone, ``--reps`` times after a warm-up, with no sync inside the loop (the sync
readback is timed as its own row): Warp <-> torch conversions, pooled buffers with and without zeroing,
launches (plain, recorded and replayed with 4 and 36 arguments), the radix sort and scan on a small input (all
host), the one-int readback, the torch operations of a loss and its backward, and an Adam step of the
trainer's seven parameter groups (``--adam-rows`` Gaussians) with one launch per group and with the fused
launch (``warpgs/optim.py FUSED_ON_CUDA``, the CUDA default). Multiply by the counts per
call (benchmarks/profile_train.py counts launches) to see where the host time goes. Prints a table, writes JSON.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, ".."))

import bench_raster as BR  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--n", type=int, default=300000)
    ap.add_argument("--reps", type=int, default=2000)
    ap.add_argument("--adam-rows", type=int, default=1000, help="Gaussians per Adam group (host cost: keep small)")
    ap.add_argument("--json", default=os.path.join(HERE, "..", "results", "diag_host_ops.json"))
    args = ap.parse_args(argv)

    import numpy as np
    import torch
    import warp as wp

    from warpgs._warp import init_warp
    from warpgs.kernels import binning, blend, reuse
    from warpgs.optim import Adam

    init_warp()
    dev = wp.get_device(args.device)
    tdev = torch.device(args.device)
    n = args.n
    a = wp.zeros(n, dtype=wp.vec3, device=dev)
    t = torch.zeros(n, 3, device=tdev)
    small_keys = wp.zeros(2048, dtype=wp.int32, device=dev)
    small_vals = wp.zeros(2048, dtype=wp.int32, device=dev)
    scan_in = wp.zeros(1024, dtype=wp.int64, device=dev)
    scan_out = wp.zeros(1024, dtype=wp.int64, device=dev)
    flat = wp.zeros(n, dtype=float, device=dev)
    many = [wp.zeros(16, dtype=float, device=dev) for _ in range(30)] + [1, 2, 3, 4.0, 5.0, 6]
    img = torch.zeros(800, 800, 3, device=tdev, requires_grad=True)
    w = torch.rand(800, 800, 3, device=tdev)

    @wp.kernel
    def four(x: wp.array(dtype=float), y: wp.array(dtype=float), s: float, k: int):
        i = wp.tid()
        if i < k:
            y[i] = x[i] * s

    @wp.kernel
    def thirty_six(a0: wp.array(dtype=float), a1: wp.array(dtype=float), a2: wp.array(dtype=float),
                   a3: wp.array(dtype=float), a4: wp.array(dtype=float), a5: wp.array(dtype=float),
                   a6: wp.array(dtype=float), a7: wp.array(dtype=float), a8: wp.array(dtype=float),
                   a9: wp.array(dtype=float), a10: wp.array(dtype=float), a11: wp.array(dtype=float),
                   a12: wp.array(dtype=float), a13: wp.array(dtype=float), a14: wp.array(dtype=float),
                   a15: wp.array(dtype=float), a16: wp.array(dtype=float), a17: wp.array(dtype=float),
                   a18: wp.array(dtype=float), a19: wp.array(dtype=float), a20: wp.array(dtype=float),
                   a21: wp.array(dtype=float), a22: wp.array(dtype=float), a23: wp.array(dtype=float),
                   a24: wp.array(dtype=float), a25: wp.array(dtype=float), a26: wp.array(dtype=float),
                   a27: wp.array(dtype=float), a28: wp.array(dtype=float), a29: wp.array(dtype=float),
                   k0: int, k1: int, k2: int, f0: float, f1: float, k3: int):  # fmt: skip
        i = wp.tid()
        a29[i] = a0[i] + f0

    sixteen = wp.zeros(16, dtype=float, device=dev)
    rec4 = wp.launch(four, dim=16, inputs=[sixteen, sixteen, 1.0, 16], device=dev, record_cmd=True)
    rec36 = wp.launch(thirty_six, dim=16, inputs=many, device=dev, record_cmd=True)

    # the trainer's groups: means, quats, scales, opacities, SH (16 vec3), reflection logits, env map
    adam_shapes = {"means": (wp.vec3, 1), "quats": (wp.vec4, 1), "scales": (wp.vec3, 1), "opacities": (float, 1),
                   "sh": (wp.vec3, 16), "refl_logits": (float, 1), "envmap": (wp.vec3, 6 * 16 * 16)}  # fmt: skip
    adam_steps, adam_grads = {}, {}
    for fused in (False, True):
        opt = adam_steps[fused] = Adam()
        opt.fused = fused
        for name, (dtype, per_row) in adam_shapes.items():
            rows = 1 if name == "envmap" else args.adam_rows
            shape = (rows,) if per_row == 1 else (rows, per_row)
            opt.add_group(name, wp.zeros(shape, dtype=dtype, device=dev), 1e-3, per_gaussian=name != "envmap")
            adam_grads[name] = wp.full(shape, 1e-3, dtype=dtype, device=dev)

    def sync():
        wp.synchronize_device(dev)
        if tdev.type == "cuda":
            torch.cuda.synchronize(tdev)

    def loss_backward():
        img.grad = None
        (img * w).sum().backward()

    ops = {
        "wp.to_torch (vec3 [n])": lambda: wp.to_torch(a, requires_grad=False),
        "wp.from_torch ([n,3] -> vec3)": lambda: wp.from_torch(t, dtype=wp.vec3, requires_grad=False),
        "torch.from_dlpack(wp.to_dlpack)": lambda: torch.from_dlpack(wp.to_dlpack(a)),
        "reuse.buffer (pool hit)": lambda: reuse.buffer("diag", n, wp.vec3, dev),
        "reuse.buffer zero=True": lambda: reuse.buffer("diag_zero", n, wp.vec3, dev, zero=True),
        "array.zero_ (memset)": lambda: flat.zero_(),
        "wp.empty (vec3 [n])": lambda: wp.empty(n, dtype=wp.vec3, device=dev),
        "wp.launch 4 args": lambda: wp.launch(four, dim=16, inputs=[sixteen, sixteen, 1.0, 16], device=dev),
        "replay 4 args": lambda: rec4.launch(),
        "reuse.launch 4 args": lambda: reuse.launch(four, dim=16, inputs=[sixteen, sixteen, 1.0, 16], device=dev),
        "wp.launch 36 args": lambda: wp.launch(thirty_six, dim=16, inputs=many, device=dev),
        "replay 36 args": lambda: rec36.launch(),
        "reuse.launch 36 args": lambda: reuse.launch(thirty_six, dim=16, inputs=many, device=dev),
        "radix_sort_pairs (1024)": lambda: wp.utils.radix_sort_pairs(small_keys, small_vals, 1024),
        "array_scan (1024 int64)": lambda: wp.utils.array_scan(scan_in, scan_out, inclusive=True),
        "count readback (sync + 1 int)": lambda: binning._read_last(scan_out, 1024, dev),
        "torch loss (img*w).sum().backward()": loss_backward,
        "blend_kernels lookup": lambda: blend.blend_kernels(0, False, 0, 256, False, False),
        "Adam step, 7 groups, a launch each": lambda: adam_steps[False].step(adam_grads),
        "Adam step, 7 groups, fused": lambda: adam_steps[True].step(adam_grads),
    }
    rows = []
    for name, fn in ops.items():
        for _ in range(20):
            fn()
        sync()
        per = []
        for _ in range(5):
            t0 = time.perf_counter()
            for _ in range(args.reps // 5):
                fn()
            per.append((time.perf_counter() - t0) / (args.reps // 5) * 1e6)
            sync()
        rows.append(dict(op=name, median_us=statistics.median(per), best_us=min(per)))
        print(f"{name:40s} {statistics.median(per):8.2f} us  (best {min(per):.2f})", flush=True)
    BR.write_results(args.json, dict(device=args.device, device_name=dev.name, n=n, reps=args.reps, rows=rows,
                                     numpy=np.__version__, torch=torch.__version__, warp=wp.config.version))
    return 0


if __name__ == "__main__":
    sys.exit(main())
