#!/usr/bin/env python
"""One densification (clone, split, prune, storage order) or one normal propagation at a given Gaussian count, as
the trainer runs it.

    python benchmarks/bench_densify.py [--gaussians 300000] [--device cuda] [--rounds 5] [--grow 0.03]
    python benchmarks/bench_densify.py --op propagation [--gaussians 300000] [--device cuda]

Each round builds a trainer holding ``--gaussians`` random Gaussians (the `synthetic` preset, SH degree 3 rows, a
tiny built-in scene for the cameras), sets the densification statistics so that a ``--grow`` share of them pass
the gradient threshold (clones and splits by their sizes) and about 1 % are transparent (pruned), and times
``Strategy.densify_and_prune`` with the device synchronised before and after: the host's decisions and copies
and the device's gathers and sort together, what a densification costs the training loop beyond its
iterations. ``--op propagation`` times ``Strategy.normal_propagation`` on the same trainer instead (opacity and
strength floors, the enlarged axes, the colour noise: the host's share and the transfers). Prints the rounds
and their median; appends one row to ``benchmarks/results/bench_densify.jsonl`` (``--results``: another file,
``-``: none).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from results_log import append_row  # noqa: E402


def random_params(n: int, rng, sh_coeffs: int) -> dict:
    import numpy as np

    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    opacity = rng.normal(2.0, 1.0, n)
    opacity[rng.random(n) < 0.01] = -8.0  # transparent: pruned
    p = dict(means=rng.uniform(-1.0, 1.0, (n, 3)), quats=q, log_scales=rng.uniform(-7.0, -3.0, (n, 3)),
             opacity_logits=opacity, sh=rng.normal(0.0, 0.1, (n, sh_coeffs, 3)), refl_logits=rng.normal(-4.0, 1.0, n))
    return {k: v.astype(np.float32) for k, v in p.items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gaussians", type=int, default=300_000)
    ap.add_argument("--device", default=None)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--grow", type=float, default=0.03, help="share of the Gaussians past the gradient threshold")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--op", choices=("densify", "propagation"), default="densify", help="the periodic event timed")
    ap.add_argument("--results", default=None,
                    help="JSON-lines file for the row (default results/bench_densify.jsonl; '-': none)")
    args = ap.parse_args(argv)
    if args.gaussians < 1 or args.rounds < 1 or not 0.0 <= args.grow <= 1.0:
        ap.error("--gaussians and --rounds must be positive, --grow in [0, 1]")

    import numpy as np
    import warp as wp

    from warpgs._warp import resolve_device
    from warpgs.config import preset
    from warpgs.data_tools.loaders import load_dataset
    from warpgs.data_tools.synthetic import generate
    from warpgs.kernels.sh import num_sh_coeffs
    from warpgs.train import Trainer

    device = resolve_device(args.device)
    cfg = preset("synthetic")
    with tempfile.TemporaryDirectory(prefix="warpgs_bench_densify_") as work:
        data = load_dataset(generate(os.path.join(work, "scene"), "reflective", width=16, height=16, n_train=2,
                                     n_test=0, supersample=1))  # fmt: skip
        rng = np.random.default_rng(args.seed)
        thr = cfg.densify.grad_threshold
        times, counts = [], []
        for r in range(args.rounds + 1):  # round 0 compiles and warms
            t = Trainer(data, cfg, device, init_params=random_params(args.gaussians, rng, num_sh_coeffs(cfg.sh_degree)))
            n = t.gaussians.count
            grads = np.where(rng.random(n) < args.grow, thr * (1.0 + rng.random(n)), thr * 0.5 * rng.random(n))
            t.visible_count.assign(np.ones(n, np.int32))
            t.grad2d_sum.assign(grads.astype(np.float32))
            wp.synchronize_device(t.device)
            t0 = time.perf_counter()
            if args.op == "densify":
                t.strategy.densify_and_prune(t, 1000, False)
            else:
                t.strategy.normal_propagation(t, 1000)
            wp.synchronize_device(t.device)
            if r:
                times.append((time.perf_counter() - t0) * 1e3)
                counts.append(t.gaussians.count)
    med = statistics.median(times)
    print(f"device {device}  {args.op}  Gaussians {args.gaussians} -> {counts[-1]}" +
          (f"  grow {args.grow}" if args.op == "densify" else ""))  # fmt: skip
    print("  rounds ms " + " ".join(f"{x:.1f}" for x in times))
    print(f"  median {med:.1f} ms  best {min(times):.1f} ms")
    append_row("bench_densify", device=device, options=vars(args), path=args.results,
               metrics=dict(median_ms=med, best_ms=min(times), rounds_ms=times, gaussians_after=counts[-1]))


if __name__ == "__main__":
    main()
