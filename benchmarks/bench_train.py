"""Training throughput and quality on a built-in scene (or any dataset): iterations per second per phase, peak
device memory, final test metrics, time to reach PSNR levels.

    python benchmarks/bench_train.py --device cuda --size 800 --views 100       # the full synthetic schedule
    python benchmarks/bench_train.py --device cuda --size 800 --views 30 --iterations 6100
    python benchmarks/bench_train.py --data path/to/scene --device cuda --preset synthetic
    python benchmarks/bench_train.py --data path/to/lego --device cuda --stop-after 10000 --stages  # where the time goes

Trains with ``warpgs.runner.run_training`` (the run's own timer: ``train_seconds`` excludes evaluation and checkpoints),
then reads the run's ``metrics.jsonl``: iterations per second per phase from its training records, the test PSNR
curve from its evaluations. Prints the summary and appends one row to ``benchmarks/results/bench_train.jsonl``
(``--results``: another file, ``-``: none).
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import os
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from results_log import append_row  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", help="dataset folder (default: generate the built-in scene)")
    ap.add_argument("--scene", default="reflective", choices=("reflective", "diffuse"))
    ap.add_argument("--size", type=int, default=800)
    ap.add_argument("--views", type=int, default=30, help="training views of the generated scene")
    ap.add_argument("--device", default=None)
    ap.add_argument("--preset", default="synthetic")
    ap.add_argument("--iterations", type=int, default=None)
    ap.add_argument("--reflection", default="auto")
    ap.add_argument("--stop-after", type=int, default=None,
                    help="end after this many iterations of the (unscaled) schedule, as an interrupted run")
    ap.add_argument("--deterministic", action="store_true")
    ap.add_argument("--psnr-levels", default="20,25,30")
    ap.add_argument("--results", default=None,
                        help="JSON-lines file for the row (default results/bench_train.jsonl; '-': none)")
    ap.add_argument("--checkpoint-every", type=int, default=None, help="default: the preset's")
    ap.add_argument("--stages", action="store_true",
                    help="time every stage of the step and every periodic event (the device synchronised around "
                         "each: a slower run, for finding where the time goes)")
    ap.add_argument("--work", default=None, help="folder for the run (checkpoints kept; default: a new temp folder)")
    ap.add_argument("--commit", help="the commit measured, where this copy of the tree has no git")
    args = ap.parse_args(argv)

    import warp as wp

    from warpgs._warp import resolve_device, set_deterministic
    from warpgs.config import preset
    from warpgs.data_tools.loaders import load_dataset
    from warpgs import profiling
    from warpgs.runner import run_training

    if args.deterministic:
        set_deterministic(True)
    device = resolve_device(args.device)
    work = args.work or tempfile.mkdtemp(prefix="warpgs_bench_train_")
    data = args.data
    gen_s = None
    if data is None:
        from warpgs.data_tools.synthetic import generate

        t = time.time()
        data = generate(os.path.join(work, "scene"), args.scene, width=args.size, height=args.size,
                        n_train=args.views, n_test=max(2, args.views // 8))  # fmt: skip
        gen_s = time.time() - t
    ds = load_dataset(data)
    cfg = preset(args.preset, args.iterations)
    cfg.reflection.mode = args.reflection
    cfg.schedule.eval_every = max(1, cfg.schedule.total // 10)
    if args.checkpoint_every is not None:
        cfg.schedule.checkpoint_every = args.checkpoint_every
    out = os.path.join(work, "run")
    if device.is_cuda:
        wp.synchronize_device(device)
    t0 = time.time()
    interrupted = False
    calls = {}
    try:
        with profiling.collect(calls) if args.stages else contextlib.nullcontext({}) as stages:  # (kept after it)
            summary = run_training(ds, cfg, out, device, progress=False, stop_after=args.stop_after)
    except KeyboardInterrupt:  # e.g. `timeout -s INT`: the runner saved a checkpoint and its summary
        interrupted = True
        with open(os.path.join(out, "summary.json")) as f:
            summary = json.load(f)
    wall = time.time() - t0
    records = [json.loads(x) for x in open(os.path.join(out, "metrics.jsonl"))]
    train_recs = [r for r in records if r["event"] == "train"]
    per_phase = collections.defaultdict(lambda: [0, 0.0])
    for a, b in zip(train_recs[:-1], train_recs[1:]):
        if b["iteration"] <= a["iteration"]:  # a rewind (a dropped reflection) between the two records
            continue
        per_phase[b["phase"]][0] += b["iteration"] - a["iteration"]
        per_phase[b["phase"]][1] += b["elapsed"] - a["elapsed"]
    evals = [r for r in records if r["event"] in ("eval", "final_eval")]
    levels = [float(x) for x in args.psnr_levels.split(",") if x]
    reach = {str(lv): next((dict(iteration=e["iteration"], seconds=e["elapsed"]) for e in evals if e["psnr"] >= lv), None)
             for lv in levels}  # fmt: skip
    mem = None
    if device.is_cuda:
        try:
            mem = wp.get_mempool_used_mem_high(device) / 2**20
        except Exception:
            mem = None
    res = dict(device=str(device), device_name=device.name, dataset=data, generated_seconds=gen_s,
               iterations=summary["iterations"], train_seconds=summary["train_seconds"], wall_seconds=wall,
               it_per_s=summary["iterations"] / max(summary["train_seconds"], 1e-9),
               it_per_s_by_phase={k: v[0] / max(v[1], 1e-9) for k, v in per_phase.items()},
               peak_mempool_mb=mem, test=summary.get("test"), gaussians=summary["num_gaussians"],
               reflection_active=summary["reflection_active"], phase_history=summary["phase_history"],
               psnr_reached=reach, deterministic=args.deterministic, preset=args.preset,
               schedule_total=cfg.schedule.total, interrupted=interrupted, evals=evals)  # fmt: skip
    if args.stages:
        res["stages"] = {k: dict(seconds=v, calls=calls.get(k, 0), ms_per_call=1e3 * v / max(calls.get(k, 0), 1))
                         for k, v in sorted(stages.items(), key=lambda kv: -kv[1])}  # fmt: skip
    print(("INTERRUPTED  " if interrupted else "")
          + f"device {res['device_name']}  iterations {res['iterations']}  train {res['train_seconds']:.1f} s  "
          f"{res['it_per_s']:.1f} it/s  Gaussians {res['gaussians']}  reflection {res['reflection_active']}")
    for k, v in res["it_per_s_by_phase"].items():
        print(f"  {k:<11} {v:8.1f} it/s")
    if res["test"]:
        print(f"  test PSNR {res['test']['psnr']:.2f}  SSIM {res['test']['ssim']:.4f}")
    for lv, r in reach.items():
        print(f"  PSNR >= {lv}: " + (f"iteration {r['iteration']}, {r['seconds']:.1f} s" if r else "not reached"))
    if args.stages:
        print(f"  {'stage':<20} {'calls':>7} {'seconds':>9} {'ms/call':>9} {'of wall':>8}")
        for k, v in res["stages"].items():
            print(f"  {k:<20} {v['calls']:>7} {v['seconds']:>9.2f} {v['ms_per_call']:>9.3f} "
                  f"{100 * v['seconds'] / max(wall, 1e-9):>7.1f}%")
        rest = wall - sum(v["seconds"] for v in res["stages"].values())
        print(f"  {'(outside the stages)':<20} {'':>7} {rest:>9.2f} {'':>9} {100 * rest / max(wall, 1e-9):>7.1f}%")
    if args.results != "-":
        options = {k: v for k, v in vars(args).items() if k not in ("results", "work", "commit")}
        metrics = {k: v for k, v in res.items() if k not in ("device", "device_name", "dataset", "deterministic",
                                                               "preset")}  # fmt: skip
        append_row("bench_train", device=device, options=options, metrics=metrics, path=args.results,
                   commit=args.commit)
    return 0


if __name__ == "__main__":
    sys.exit(main())
