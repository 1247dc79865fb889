"""Quality of ``--reflection auto`` against ``on`` and ``off`` (plain 3DGS) on labelled scenes: complete training
runs, then test PSNR, SSIM and normal MAE (object pixels) and the training time.

    python benchmarks/pbr_quality.py --data /work/data/pbr/256/* --modes auto,on,off --preset quick --seed 0 \\
        --work /work/runs/pbr_quality

A run whose folder already holds a finished run is evaluated, not retrained (so the table accumulates). Prints a
table and appends one row per (scene, mode, seed) trained by the call to ``benchmarks/results/pbr_quality.jsonl``
(a kept run's row is the one written when it was trained, with that commit), then the mean
over seeds per scene, mode and variant with each variant's paired difference from the same runs without it
(``--seed 0,1,2``). ``--summarize FILE`` prints that summary from the rows of an earlier run's file.

    python benchmarks/pbr_quality.py --data DATA... --modes on --seed 0,1,2 --split val \
        --variant 'fresnel={"reflection": {"fresnel": 0.02}}' --work /work/runs/val
    python benchmarks/pbr_quality.py --summarize benchmarks/results/pbr_quality.jsonl --split val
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


def val_split(ds):
    """Every 8th training view becomes the evaluation set, trained on the others; the test views stay unseen."""
    return dataclasses.replace(ds, train=[v for i, v in enumerate(ds.train) if i % VAL_EVERY],
                               test=ds.train[::VAL_EVERY])  # fmt: skip


def with_variant(cfg, name: str, overrides: dict):
    """``cfg`` with a ``--variant``'s overrides (``warpgs.config.with_overrides``: groups and fields as
    ``--config`` takes them); a bad key ends the script with a one-line error."""
    from warpgs.config import with_overrides

    try:
        return with_overrides(cfg, overrides)
    except (TypeError, ValueError) as e:
        raise SystemExit(f"pbr_quality.py: error: --variant {name}: {e}") from None


def run_one(data: str, mode: str, seed: int, args, device, variant: tuple[str, dict] | None = None) -> dict:
    from warpgs.config import preset
    from warpgs.data_tools.loaders import load_dataset
    from warpgs.evaluate import evaluate
    from warpgs.runner import SUMMARY_FILE, run_training
    from warpgs.scene_io import load_run

    name = os.path.basename(os.path.normpath(data))
    out = os.path.join(args.work, f"{name}_{mode}_s{seed}" + (f"_{variant[0]}" if variant else "")
                       + ("_val" if args.split == "val" else ""))
    ds = load_dataset(data)
    if args.split == "val":
        ds = val_split(ds)
    cfg = preset(args.preset, args.iterations)
    cfg.reflection.mode = mode
    cfg.seed = seed
    if variant:
        cfg = with_variant(cfg, *variant)
    summary_path = os.path.join(out, SUMMARY_FILE)
    summary = json.load(open(summary_path)) if os.path.isfile(summary_path) else None
    trained = summary is None or summary.get("interrupted") or summary["iterations"] < cfg.schedule.total
    if trained:
        t0 = time.time()
        summary = run_training(ds, cfg, out, device, progress=False)
        print(f"  trained {name} {mode} seed {seed} in {time.time() - t0:.0f} s", flush=True)
    scene = load_run(out, device)
    ev = evaluate(scene, ds, "test")
    return dict(scene=name, label=scene_label(data), mode=mode, variant=variant[0] if variant else None, seed=seed,
                psnr=ev["psnr"], ssim=ev["ssim"],
                normal_mae_deg=ev["normal_mae_deg"], train_seconds=summary["train_seconds"],
                gaussians=summary["num_gaussians"], reflection_active=summary["reflection_active"],
                decision=summary.get("reflection_decision"), run=out, trained=bool(trained))  # fmt: skip


def seed_summary(rows: list[dict]) -> list[dict]:
    """Per (dataset, mode, variant): PSNR mean, lowest and highest over its seeds, and for a variant the mean of
    (variant - no variant) over the seeds both have (paired: one seed's runs share their initial state). Rows
    carry ``data`` (the dataset's path: two sizes of one scene are two datasets) and the metrics of a run."""
    by = {}
    for r in rows:
        by.setdefault((os.path.normpath(r["data"]), r["mode"], r["variant"]), {})[r["seed"]] = r["psnr"]
    names = {}
    for data, _, _ in by:
        names.setdefault(os.path.basename(data), set()).add(data)
    out = []
    for (data, mode, variant), seeds in sorted(by.items(), key=lambda kv: tuple(map(str, kv[0]))):
        v = list(seeds.values())
        base = by.get((data, mode, None), {}) if variant is not None else {}
        common = sorted(set(seeds) & set(base))
        name = os.path.basename(data)
        if len(names[name]) > 1:  # the same scene at another size or from another folder
            name = os.path.join(os.path.basename(os.path.dirname(data)), name)
        out.append(dict(scene=name, mode=mode, variant=variant, seeds=sorted(seeds), mean=sum(v) / len(v),
                        low=min(v), high=max(v), paired_seeds=common,
                        delta=sum(seeds[k] - base[k] for k in common) / len(common) if common else None))
    return out


def print_seed_summary(rows: list[dict]) -> None:
    print(f"{'scene':24s} {'mode':5s} {'variant':12s} {'seeds':>7s} {'mean':>7s} {'low':>7s} {'high':>7s} "
          f"{'paired diff':>12s}")
    for s in seed_summary(rows):
        d = "-" if s["delta"] is None else f"{s['delta']:+.2f} ({len(s['paired_seeds'])})"
        print(f"{s['scene'][-24:]:24s} {s['mode']:5s} {s['variant'] or '-':12s} {','.join(map(str, s['seeds'])):>7s} "
              f"{s['mean']:7.2f} {s['low']:7.2f} {s['high']:7.2f} {d:>12s}")


def rows_of(path: str, split: str, preset: str, iterations: int | None) -> list[dict]:
    """The latest row per (dataset, mode, variant, seed) of a results file, for one split, preset and length."""
    latest = {}
    with open(path) as f:
        for n, line in enumerate(f, 1):
            try:
                r = json.loads(line)
                o, m = r["options"], r["metrics"]
                key = (os.path.normpath(o["data"]), m["mode"], m.get("variant"), m["seed"])
            except (ValueError, KeyError, TypeError) as e:
                raise SystemExit(f"warpgs: error: {path}:{n}: not a pbr_quality row ({e})")
            if o.get("split", "test") == split and o.get("preset") == preset and o.get("iterations") == iterations:
                latest[key] = dict(m, data=o["data"])
    return list(latest.values())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", nargs="+")
    ap.add_argument("--modes", default="auto,on,off")
    ap.add_argument("--seed", default="0", help="a seed or a comma-separated list (each run of each seed)")
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--iterations", type=int, default=None)
    ap.add_argument("--device", default=None)
    ap.add_argument("--split", choices=("test", "val"), default="test",
                    help="test: train on the training views, score the test views; val: hold out every 8th "
                         "training view and score those (for choosing methods and settings)")
    ap.add_argument("--variant", action="append", default=[], metavar="NAME=JSON",
                    help='also train each mode with these config overrides, e.g. color={"densify": '
                         '{"grad_channels": "color"}} (repeatable)')
    ap.add_argument("--variants-only", action="store_true",
                    help="train only the --variant runs: their runs without it come from another call that writes "
                         "the same --results file (variants trained at once beside one shared baseline)")
    ap.add_argument("--results", default=None, help="JSON-lines file for the rows (default "
                    "benchmarks/results/pbr_quality.jsonl)")
    ap.add_argument("--work", help="folder of the runs (kept: a finished run is not retrained)")
    ap.add_argument("--commit", help="the commit measured, for a copy of the tree without git (the GPU machine)")
    ap.add_argument("--summarize", metavar="FILE", help="only print the summary over seeds of FILE's rows "
                    "(those of --split, --preset and --iterations)")
    args = ap.parse_args(argv)
    if args.summarize:
        if not os.path.isfile(args.summarize):
            ap.error(f"{args.summarize}: no such file")
        print_seed_summary(rows_of(args.summarize, args.split, args.preset, args.iterations))
        return
    if not args.data or not args.work:
        ap.error("--data and --work are required (or --summarize FILE)")
    try:
        seeds = [int(x) for x in args.seed.split(",")]
    except ValueError:
        ap.error(f"--seed: expected integers separated by commas, got {args.seed!r}")

    from warpgs._warp import resolve_device

    device = resolve_device(args.device)
    os.makedirs(args.work, exist_ok=True)
    if args.variants_only and not args.variant:
        ap.error("--variants-only needs a --variant")
    variants = [(v.split("=", 1)[0], json.loads(v.split("=", 1)[1])) for v in args.variant]
    variants = variants if args.variants_only else [None] + variants
    rows = []
    for data, seed in [(d, s) for d in args.data for s in seeds]:
        for mode, variant in [(m, v) for v in variants for m in args.modes.split(",")]:
            row = run_one(data, mode, seed, args, device, variant)
            rows.append(dict(row, data=data))
            if row["trained"]:
                append_row("pbr_quality", path=args.results, device=device, commit=args.commit,
                           options=dict(data=data, mode=mode, seed=seed, preset=args.preset,
                                        iterations=args.iterations, variant=variant, split=args.split),
                           metrics={k: v for k, v in row.items() if k not in ("run", "trained")})  # fmt: skip
            nm = row["normal_mae_deg"]
            print(f"  {row['scene']:24s} {mode:4s} {row['variant'] or '':12s} PSNR {row['psnr']:6.2f}  SSIM {row['ssim']:.4f}  normal "
                  f"{'-' if nm is None else f'{nm:5.1f}'}  {row['train_seconds']:6.0f} s  "
                  f"refl {'on' if row['reflection_active'] else 'off'}", flush=True)
    print()
    print(f"{'scene':24s} {'label':9s} {'mode':5s} {'variant':12s} {'seed':>4s} {'PSNR':>7s} {'SSIM':>7s} {'normal':>7s} {'time s':>7s}")
    for r in rows:
        nm = r["normal_mae_deg"]
        print(f"{r['scene']:24s} {r['label'] or '-':9s} {r['mode']:5s} {r['variant'] or '-':12s} {r['seed']:4d} {r['psnr']:7.2f} {r['ssim']:7.4f} "
              f"{'-' if nm is None else f'{nm:.1f}':>7s} {r['train_seconds']:7.0f}")
    print()
    print_seed_summary(rows)


if __name__ == "__main__":
    main()
