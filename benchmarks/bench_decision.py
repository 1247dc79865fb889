#!/usr/bin/env python
"""The ``--reflection auto`` decision's evaluation at a given Gaussian count and image size, as the trainer runs it.

    python benchmarks/bench_decision.py [--gaussians 300000] [--size 800] [--views 104] [--device cuda] [--rounds 3]

A trainer holds ``--gaussians`` random Gaussians (the `synthetic` preset; the rows of
``bench_densify.py``) and ``--views`` training cameras on a sphere around them (images of zeros: the time does
not depend on them); each round times what the decision evaluates, the device synchronised before and after:
``Strategy.fit_view_independent`` on its sample of training views (16 by default: deferred and plain renders,
two adjoints each) and ``Strategy.reflection_evidence`` on the held-out views (every 8th: 13 of lego's 104
training views). Prints the rounds and their medians; appends one row to ``benchmarks/results/bench_decision.jsonl``
(``--results``: another file, ``-``: none).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_densify import random_params  # noqa: E402
from results_log import append_row  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gaussians", type=int, default=300_000)
    ap.add_argument("--size", type=int, default=800, help="image width and height")
    ap.add_argument("--views", type=int, default=104, help="training views (lego: 104 before the test split)")
    ap.add_argument("--device", default=None)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--results", default=None,
                    help="JSON-lines file for the row (default results/bench_decision.jsonl; '-': none)")
    args = ap.parse_args(argv)
    if min(args.gaussians, args.size, args.views, args.rounds) < 1:
        ap.error("--gaussians, --size, --views and --rounds must be positive")

    import numpy as np
    import warp as wp

    from warpgs import Camera
    from warpgs._warp import resolve_device
    from warpgs.config import preset
    from warpgs.dataset import Dataset, View
    from warpgs.kernels.sh import num_sh_coeffs
    from warpgs.train import Trainer

    device = resolve_device(args.device)
    cfg = preset("synthetic")
    cfg.reflection.mode = "auto"
    rng = np.random.default_rng(args.seed)
    views = []
    for i in range(args.views):
        d = rng.normal(size=3)
        cam = Camera.look_at(d / np.linalg.norm(d) * 4.0, (0, 0, 0), (0, 0, 1), 0.7, args.size, args.size, name=f"v{i}")
        views.append(View(cam, np.zeros((args.size, args.size, 3), np.float32), cam.name))
    data = Dataset(views, [], np.ones(3, np.float32), source="bench_decision", format="memory")
    t = Trainer(data, cfg, device, init_params=random_params(args.gaussians, rng, num_sh_coeffs(cfg.sh_degree)))
    st = t.strategy
    fit_views, judge = st.evidence_views(t)
    fit_s, judge_s = [], []
    for r in range(args.rounds + 1):  # round 0 compiles and warms
        wp.synchronize_device(t.device)
        t0 = time.perf_counter()
        fit = st.fit_view_independent(t, fit_views)
        wp.synchronize_device(t.device)
        t1 = time.perf_counter()
        st.reflection_evidence(t, judge, fit)
        wp.synchronize_device(t.device)
        if r:
            fit_s.append(t1 - t0)
            judge_s.append(time.perf_counter() - t1)
    total = [a + b for a, b in zip(fit_s, judge_s)]
    print(f"device {device}  Gaussians {args.gaussians}  {args.size}x{args.size}  fit views {len(fit_views)}  "
          f"held-out views {len(judge)}")  # fmt: skip
    print("  rounds s (fit + evidence) " + " ".join(f"{a:.2f}+{b:.2f}" for a, b in zip(fit_s, judge_s)))
    print(f"  median {statistics.median(total):.2f} s")
    append_row("bench_decision", device=device, options=vars(args), path=args.results,
               metrics=dict(median_s=statistics.median(total), fit_s=fit_s, evidence_s=judge_s,
                            fit_views=len(fit_views), held_out_views=len(judge)))  # fmt: skip


if __name__ == "__main__":
    main()
