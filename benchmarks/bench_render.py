#!/usr/bin/env python
"""Render-only speed of a trained scene: its deferred render against a colour-only render of the same Gaussians.

    python benchmarks/bench_render.py --ckpt RUN_DIR_OR_CHECKPOINT [--data DATASET] [--device cuda]
        [--frames 50] [--rounds 5]

The goal: at 800x800 the render-only frame rate within 10 % of the colour-only one (the paper: deferred
reflection almost free). Both modes render the scene's Gaussians with its trained settings (SH degree,
background, dilation) from the dataset's test cameras (``--data``, default the checkpoint's dataset); the
deferred mode is what ``warpgs render`` / ``warpgs eval`` run (``warpgs.evaluate.render_scene``), the colour mode
the same call with ``mode="color"`` (no normal / strength channels, no env-map pass). Per round and mode, after
warm-up: ``frames`` renders each synchronised (latency: median ms) and ``frames`` renders synchronised once at
the end (throughput: frames per second). The modes alternate within each round so that drift (clocks, other
work) hits both; the table gives the medians over rounds and the deferred / colour ratios. Appends one row to
``benchmarks/results/bench_render.jsonl`` (``--results``: another file, ``-``: none).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from results_log import append_row  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ckpt", required=True, help="a checkpoint file or a run directory (its newest checkpoint)")
    ap.add_argument("--data", default=None, help="dataset folder (default: the one the checkpoint was trained on)")
    ap.add_argument("--split", default="test", choices=("test", "train", "all"))
    ap.add_argument("--device", default=None)
    ap.add_argument("--frames", type=int, default=50, help="renders per timed block")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--results", default=None,
                        help="JSON-lines file for the row (default results/bench_render.jsonl; '-': none)")
    args = ap.parse_args(argv)

    import warp as wp

    from warpgs.data_tools.loaders import load_dataset
    from warpgs.evaluate import render_scene, views_of
    from warpgs.render import render
    from warpgs.scene_io import load_run

    from warpgs.checkpoint import CheckpointError
    from warpgs.dataset import DatasetError

    try:
        scene = load_run(args.ckpt, device=args.device)
        data = args.data or scene.dataset_source
        views = views_of(load_dataset(data), args.split)
    except (CheckpointError, DatasetError) as e:
        raise SystemExit(f"error: {e}") from None
    dev = scene.gaussians.device
    if not views:
        raise SystemExit(f"error: {data} has no {args.split} views")
    trained_mode = render_scene(scene, views[0]).mode
    if trained_mode == "color":
        print("note: the scene renders colour-only (no env map or reflection off): both rows are the same render")

    def render_color(v):
        return render(scene.gaussians, v.camera, None, mode="color", sh_degree=scene.sh_degree,
                      background=scene.background, eps2d=scene.eps2d)  # fmt: skip

    trained_name = trained_mode if trained_mode != "color" else "trained"
    modes = {"color": render_color, trained_name: lambda v: render_scene(scene, v)}

    def latency(fn) -> float:
        times = []
        for i in range(args.frames):
            t0 = time.perf_counter()
            fn(views[i % len(views)])
            wp.synchronize_device(dev)
            times.append((time.perf_counter() - t0) * 1e3)
        return statistics.median(times)

    def throughput(fn) -> float:
        wp.synchronize_device(dev)
        t0 = time.perf_counter()
        for i in range(args.frames):
            fn(views[i % len(views)])
        wp.synchronize_device(dev)
        return args.frames / (time.perf_counter() - t0)

    for fn in modes.values():
        for i in range(max(args.warmup, 1)):
            fn(views[i % len(views)])
    wp.synchronize_device(dev)
    per_round = {name: {"latency_ms": [], "fps": []} for name in modes}
    for _ in range(max(args.rounds, 1)):
        for name, fn in modes.items():
            per_round[name]["latency_ms"].append(latency(fn))
            per_round[name]["fps"].append(throughput(fn))
    rows = {name: {k: statistics.median(v) for k, v in r.items()} | {"rounds": r} for name, r in per_round.items()}

    cam = views[0].camera
    print(f"device {dev} ({wp.get_device(dev).name})  {cam.width}x{cam.height}  {scene.gaussians.count} Gaussians  "
          f"{len(views)} {args.split} views  {args.frames} frames x {args.rounds} rounds")
    print(f"{'mode':<10} {'latency ms':>10} {'fps':>8}")
    for name, r in rows.items():
        print(f"{name:<10} {r['latency_ms']:>10.3f} {r['fps']:>8.1f}")
    ratio_latency = rows[trained_name]["latency_ms"] / rows["color"]["latency_ms"]
    ratio_fps = rows["color"]["fps"] / rows[trained_name]["fps"]
    print(f"{trained_name} / color: latency x{ratio_latency:.3f}, frame time x{ratio_fps:.3f} (goal: <= 1.10)")
    if args.results != "-":
        append_row("bench_render", device=dev, path=args.results,
                   options=dict(ckpt=scene.path, data=data, split=args.split, frames=args.frames, rounds=args.rounds,
                                warmup=args.warmup),
                   metrics=dict(width=cam.width, height=cam.height, gaussians=scene.gaussians.count, rows=rows,
                                ratio_latency=ratio_latency, ratio_frame_time=ratio_fps))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
