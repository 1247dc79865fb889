"""Quality of ``--reflection auto`` against ``on`` and ``off`` (plain 3DGS) on labelled scenes: complete training
runs, then test PSNR, SSIM and normal MAE (object pixels) and the training time.

    python benchmarks/pbr_quality.py --data /work/data/pbr/256/* --modes auto,on,off --preset quick --seed 0 \\
        --work /work/runs/pbr_quality

A run whose folder already holds a finished run is evaluated, not retrained (so the table accumulates). Prints a
table and appends one row per (scene, mode, seed) to ``benchmarks/results/pbr_quality.jsonl``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

from reflection_decision import scene_label  # noqa: E402
from results_log import append_row  # noqa: E402

VAL_EVERY = 8


def run_one(data: str, mode: str, seed: int, args, device, variant: tuple[str, dict] | None = None) -> dict:
    from warpgs.config import preset
    from warpgs.data_tools.loaders import load_dataset
    from warpgs.evaluate import evaluate
    from warpgs.runner import SUMMARY_FILE, run_training
    from warpgs.scene_io import load_run

    from warpgs.config import TrainConfig

    name = os.path.basename(os.path.normpath(data))
    out = os.path.join(args.work, f"{name}_{mode}_s{seed}" + (f"_{variant[0]}" if variant else "")
                       + ("_val" if args.split == "val" else ""))
    ds = load_dataset(data)
    if args.split == "val":  # every 8th training view becomes the evaluation set; the test views stay unseen
        ds = dataclasses.replace(ds, train=[v for i, v in enumerate(ds.train) if i % VAL_EVERY],
                                 test=ds.train[::VAL_EVERY])
    cfg = preset(args.preset, args.iterations)
    cfg.reflection.mode = mode
    cfg.seed = seed
    if variant:
        d = cfg.to_dict()
        for group, fields in variant[1].items():
            d[group].update(fields)
        cfg = TrainConfig.from_dict(d)
    summary_path = os.path.join(out, SUMMARY_FILE)
    summary = json.load(open(summary_path)) if os.path.isfile(summary_path) else None
    if summary is None or summary.get("interrupted") or summary["iterations"] < cfg.schedule.total:
        t0 = time.time()
        summary = run_training(ds, cfg, out, device, progress=False)
        print(f"  trained {name} {mode} seed {seed} in {time.time() - t0:.0f} s", flush=True)
    scene = load_run(out, device)
    ev = evaluate(scene, ds, "test")
    return dict(scene=name, label=scene_label(data), mode=mode, variant=variant[0] if variant else None, seed=seed,
                psnr=ev["psnr"], ssim=ev["ssim"],
                normal_mae_deg=ev["normal_mae_deg"], train_seconds=summary["train_seconds"],
                gaussians=summary["num_gaussians"], reflection_active=summary["reflection_active"],
                decision=summary.get("reflection_decision"), run=out)  # fmt: skip


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", nargs="+", required=True)
    ap.add_argument("--modes", default="auto,on,off")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--iterations", type=int, default=None)
    ap.add_argument("--device", default=None)
    ap.add_argument("--split", choices=("test", "val"), default="test",
                    help="test: train on the training views, score the test views; val: hold out every 8th "
                         "training view and score those (for choosing methods and settings)")
    ap.add_argument("--variant", action="append", default=[], metavar="NAME=JSON",
                    help='also train each mode with these config overrides, e.g. color={"densify": '
                         '{"grad_channels": "color"}} (repeatable)')
    ap.add_argument("--results", default=None, help="JSON-lines file for the rows (default "
                    "benchmarks/results/pbr_quality.jsonl)")
    ap.add_argument("--work", required=True, help="folder of the runs (kept: a finished run is not retrained)")
    args = ap.parse_args(argv)

    from warpgs._warp import resolve_device

    device = resolve_device(args.device)
    os.makedirs(args.work, exist_ok=True)
    variants = [None] + [(v.split("=", 1)[0], json.loads(v.split("=", 1)[1])) for v in args.variant]
    rows = []
    for data in args.data:
        for mode, variant in [(m, v) for v in variants for m in args.modes.split(",")]:
            row = run_one(data, mode, args.seed, args, device, variant)
            rows.append(row)
            append_row("pbr_quality", path=args.results, device=device,
                       options=dict(data=data, mode=mode, seed=args.seed, preset=args.preset, iterations=args.iterations,
                                    variant=variant, split=args.split),
                       metrics={k: v for k, v in row.items() if k not in ("run",)})  # fmt: skip
            nm = row["normal_mae_deg"]
            print(f"  {row['scene']:24s} {mode:4s} {row['variant'] or '':12s} PSNR {row['psnr']:6.2f}  SSIM {row['ssim']:.4f}  normal "
                  f"{'-' if nm is None else f'{nm:5.1f}'}  {row['train_seconds']:6.0f} s  "
                  f"refl {'on' if row['reflection_active'] else 'off'}", flush=True)
    print()
    print(f"{'scene':24s} {'label':9s} {'mode':5s} {'variant':12s} {'PSNR':>7s} {'SSIM':>7s} {'normal':>7s} {'time s':>7s}")
    for r in rows:
        nm = r["normal_mae_deg"]
        print(f"{r['scene']:24s} {r['label'] or '-':9s} {r['mode']:5s} {r['variant'] or '-':12s} {r['psnr']:7.2f} {r['ssim']:7.4f} "
              f"{'-' if nm is None else f'{nm:.1f}':>7s} {r['train_seconds']:7.0f}")


if __name__ == "__main__":
    main()
