"""CPU scaling of the blend forward and backward over threads (Warp runs one CPU launch on one core; warpgs
splits the tiles over ``WARPGS_CPU_THREADS`` threads). Times the blend kernels alone, on the scene of
bench_raster.py, for 1..N threads (the forward as the trainer runs it, its chunks claimed as the threads go, and
with the fixed deal of chunks the adjoint uses); prints a table and appends one row to
``benchmarks/results/bench_cpu_threads.jsonl`` (``--results``: another file, ``-``: none).

    python benchmarks/bench_cpu_threads.py --size 256 --gaussians 20000 --threads 1,2
    python benchmarks/bench_cpu_threads.py --train-points 100000,20000      # + whole training steps
    python benchmarks/bench_cpu_threads.py --ceiling                        # + what the cores allow

With ``--ceiling``, also what the machine's cores give at all: the blend forward over the whole image on one
thread, against two threads each running that same whole launch at once (identical work, separate outputs: no
split, no imbalance), against the two-thread split with the fixed deal of chunks, interleaved, medians. On a
shared VM whose cores run at different, drifting speeds a fixed split waits for the slower core; the ceiling
says how much of a shortfall is the machine's.

With ``--train-points``, also whole training steps (deferred render, loss, backward, Adam) on the built-in
reflective scene (``--train-size`` px, synthetic preset, reflection discovery, no densification in the window,
every learning rate 0 so that the model and the work stay fixed) initialised with that many random points, with the per-Gaussian launches (projection, SH, activations, Adam)
split over the threads (``warpgs.cpu_parallel.launch_rows``) and not split, in alternating blocks, medians.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from results_log import append_row  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--gaussians", type=int, default=20000)
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--iters", type=int, default=15, help="repetitions (each runs every thread count once)")
    ap.add_argument("--train-points", default="", help="comma-separated initial Gaussian counts (empty: skip)")
    ap.add_argument("--train-size", type=int, default=96)
    ap.add_argument("--train-blocks", type=int, default=6, help="alternating blocks per setting")
    ap.add_argument("--train-block-steps", type=int, default=8)
    ap.add_argument("--ceiling", action="store_true", help="also two whole launches at once (see above)")
    ap.add_argument("--results", default=None,
                        help="JSON-lines file for the row (default results/bench_cpu_threads.jsonl; '-': none)")
    args = ap.parse_args(argv)

    import numpy as np
    import warp as wp

    import warpgs
    from warpgs.kernels import blend as _blend
    from warpgs import profiling

    R = importlib.import_module("warpgs.rasterize")  # the module (warpgs.rasterize is also the function)

    rng = np.random.default_rng(0)
    n, W = args.gaussians, args.size
    means = rng.uniform(-1, 1, (n, 3)).astype(np.float32)
    scales = np.exp(rng.uniform(-5, -3.5, (n, 3))).astype(np.float32)
    quats = rng.normal(size=(n, 4)).astype(np.float32)
    opac = (1 / (1 + np.exp(-rng.normal(size=n)))).astype(np.float32)
    sh = (rng.normal(size=(n, 16, 3)) * 0.5).astype(np.float32)
    viewmat = np.eye(4, dtype=np.float32)
    viewmat[2, 3] = 3.5
    f = (W / 2) / np.tan(0.345)
    K = np.array([[f, 0, W / 2], [0, f, W / 2], [0, 0, 1]], np.float32)
    a = lambda x, t: wp.array(x, dtype=t)  # noqa: E731
    r = warpgs.rasterize(a(means, wp.vec3), a(quats, wp.vec4), a(scales, wp.vec3), a(opac, float),
                         a(sh, wp.vec3), viewmat, K, W, W, sh_degree=3)  # fmt: skip
    v_color = a(rng.uniform(size=(W, W, 3)).astype(np.float32), wp.vec3)
    counts = [int(x) for x in args.threads.split(",")]
    fwd = _blend.blend_kernels(0)[0]
    ins, outs = r.blend_forward_args

    def forward_ms(dynamic):
        t0 = time.perf_counter()
        R._launch_tiles(fwd, r.settings, r.device, lambda k: ins, lambda k: outs, dynamic=dynamic)
        return (time.perf_counter() - t0) * 1e3

    def time_once(t):
        """(blend forward, blend backward incl. its reduction, whole backward, blend forward with the fixed deal
        of chunks) in ms, one run each."""
        os.environ["WARPGS_CPU_THREADS"] = str(t)
        t_fwd = forward_ms(True)
        t0 = time.perf_counter()
        with profiling.collect() as stages:
            r.backward(v_color=v_color)
        t_bwd = (time.perf_counter() - t0) * 1e3
        return t_fwd, stages["blend_backward"] * 1e3, t_bwd, forward_ms(False)

    for t in counts:  # warm (compile, thread pool)
        time_once(t)
    # the thread counts alternate within every repetition and the median is reported, so a shared or
    # throttled VM's drift hits every count alike (one block per count spreads widely on a shared machine)
    samples = {t: [] for t in counts}
    for _ in range(args.iters):
        for t in counts:
            samples[t].append(time_once(t))
    med = {t: np.median(np.array(samples[t]), axis=0) for t in counts}
    base = med[counts[0]]
    rows = []
    for t in counts:
        t_fwd, t_blend_bwd, t_bwd, t_fixed = (float(x) for x in med[t])
        spread = np.array(samples[t])
        rows.append(dict(threads=t, tile_size=r.settings.tile_size, dynamic_forward=True,
                         blend_fwd_ms=t_fwd, blend_bwd_ms=t_blend_bwd, backward_ms=t_bwd, blend_fwd_fixed_deal_ms=t_fixed,
                         speedup_fwd=base[0] / t_fwd, speedup_blend_bwd=base[1] / t_blend_bwd,
                         speedup_bwd=base[2] / t_bwd, speedup_fwd_fixed_deal=base[0] / t_fixed,
                         blend_fwd_ms_range=[float(spread[:, 0].min()), float(spread[:, 0].max())]))  # fmt: skip
        print(f"threads {t}: blend forward {t_fwd:8.1f} ms (x{base[0] / t_fwd:.2f}; fixed deal {t_fixed:.1f} ms, "
              f"x{base[0] / t_fixed:.2f})   blend backward {t_blend_bwd:8.1f} ms (x{base[1] / t_blend_bwd:.2f})   "
              f"whole backward (+ SH, projection, serial) {t_bwd:8.1f} ms (x{base[2] / t_bwd:.2f})   "
              f"[median of {args.iters}, counts interleaved]", flush=True)  # fmt: skip
    ceiling = ceiling_row(fwd, r, ins, outs, args.iters) if args.ceiling else None
    train_rows = [train_step_row(args, int(p)) for p in args.train_points.split(",") if p.strip()]
    if args.results != "-":
        append_row("bench_cpu_threads", device="cpu", path=args.results,
                   options={k: v for k, v in vars(args).items() if k != "results"},
                   metrics=dict(rows=rows, ceiling=ceiling, train_steps=train_rows, cores=os.cpu_count()))
    return 0


def ceiling_row(fwd, r, ins, outs, iters: int) -> dict:
    """Two-thread contention ceiling of the blend forward (see the module docstring), ms medians."""
    import threading

    import numpy as np
    import warp as wp

    R = importlib.import_module("warpgs.rasterize")
    s = r.settings
    dim = s.tiles_x * s.tiles_y * s.tile_size**2
    outs_b = [wp.clone(o) if isinstance(o, wp.array) else o for o in outs]

    def whole(o):
        wp.launch(fwd, dim=dim, inputs=[*ins, R.ALL_TILES], outputs=o, device=r.device)

    def split():
        """ms of the two-thread forward with the fixed deal of chunks (as _launch_tiles makes it)."""
        os.environ["WARPGS_CPU_THREADS"] = "2"
        t0 = time.perf_counter()
        R._launch_tiles(fwd, s, r.device, lambda k: ins, lambda k: outs, dynamic=False)
        return (time.perf_counter() - t0) * 1e3

    def at_once(a, b):
        """(wall, thread a, thread b) ms of ``a()`` and ``b()`` started together on two threads."""
        spans = [0.0, 0.0]

        def run(k, fn):
            t0 = time.perf_counter()
            fn()
            spans[k] = (time.perf_counter() - t0) * 1e3

        threads = [threading.Thread(target=run, args=(k, fn)) for k, fn in enumerate((a, b))]
        t0 = time.perf_counter()
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        return [(time.perf_counter() - t0) * 1e3, *spans]

    samples = {"alone": [], "two_whole": [], "split": []}
    for rep in range(iters + 1):  # the first round warms
        t0 = time.perf_counter()
        whole(outs)
        alone = (time.perf_counter() - t0) * 1e3
        two = at_once(lambda: whole(outs), lambda: whole(outs_b))
        split_ms = split()
        if rep:
            samples["alone"].append(alone)
            samples["two_whole"].append(two)
            samples["split"].append(split_ms)
    alone = float(np.median(samples["alone"]))
    two = [float(x) for x in np.median(np.array(samples["two_whole"]), axis=0)]
    split_ms = float(np.median(samples["split"]))
    row = dict(alone_ms=alone, two_whole_ms=two, split_ms=split_ms, ceiling_speedup=2 * alone / two[0],
               split_speedup=alone / split_ms, samples=samples)  # fmt: skip
    print(f"ceiling: one whole launch {alone:.1f} ms; two at once {two[0]:.1f} ms (threads {two[1]:.1f} / {two[2]:.1f}):"
          f" the cores give {row['ceiling_speedup']:.2f}x; the fixed-deal split {split_ms:.1f} ms:"
          f" {row['split_speedup']:.2f}x   [medians of {iters}, interleaved]", flush=True)  # fmt: skip
    return row


def freeze_learning_rates(trainer) -> None:
    """Every learning rate 0 from now on: the model stays put while each step does the same work (Adam still
    advances its moments), so the settings compare step for step."""
    trainer._update_lrs = lambda it: None
    for name in trainer.opt.groups:
        trainer.opt.set_lr(name, 0.0)


def train_step_row(args, points: int) -> dict:
    """ms per training step with the per-Gaussian launches split over the threads vs one launch each."""
    import tempfile

    import numpy as np

    from warpgs import cpu_parallel
    from warpgs.config import preset
    from warpgs.data_tools.loaders import load_dataset
    from warpgs.data_tools.synthetic import generate
    from warpgs.train import Phase, Trainer

    os.environ.pop("WARPGS_CPU_THREADS", None)  # all cores
    scene = os.path.join(tempfile.mkdtemp(prefix="warpgs_threads_"), "scene")
    generate(scene, "reflective", width=args.train_size, height=args.train_size)
    cfg = preset("synthetic")
    cfg.init.random_points = points
    trainer = Trainer(load_dataset(scene), cfg, "cpu")
    trainer._enter(Phase.DISCOVERY, trainer.iteration + 1)
    # frozen model: each step costs the same, so the two settings see the same work whatever order they run in
    freeze_learning_rates(trainer)
    default = (cpu_parallel.MIN_ROWS_PER_THREAD, cpu_parallel.MEMORY_BOUND_MIN_ROWS)
    settings = {"split": default, "whole": (1 << 62, 1 << 62)}
    times = {k: [] for k in settings}

    def use(thresholds):
        cpu_parallel.MIN_ROWS_PER_THREAD, cpu_parallel.MEMORY_BOUND_MIN_ROWS = thresholds

    for k in settings:  # warm (compile)
        use(settings[k])
        trainer.step()
    for _ in range(args.train_blocks):
        for k, thresholds in settings.items():
            use(thresholds)
            t0 = time.perf_counter()
            for _ in range(args.train_block_steps):
                trainer.step()
            times[k].append((time.perf_counter() - t0) / args.train_block_steps * 1e3)
    use(default)
    med = {k: float(np.median(v)) for k, v in times.items()}
    row = dict(points=points, gaussians=trainer.gaussians.count, size=args.train_size,
               threads=cpu_parallel.cpu_threads(), ms_per_step_split=med["split"], ms_per_step_whole=med["whole"],
               speedup=med["whole"] / med["split"], samples=times)  # fmt: skip
    print(f"training step, {row['gaussians']} Gaussians, {args.train_size} px, {row['threads']} threads: "
          f"per-Gaussian launches split {med['split']:.1f} ms, whole {med['whole']:.1f} ms (x{row['speedup']:.2f})",
          flush=True)  # fmt: skip
    return row


if __name__ == "__main__":
    sys.exit(main())
