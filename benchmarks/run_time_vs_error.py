#!/usr/bin/env python
"""Run time against error: sweep image sizes, iteration budgets and presets on a built-in scene; for each point
train, then measure test PSNR / SSIM and the normal error of the reflective objects. Prints a table, appends one
row to ``benchmarks/results/run_time_vs_error.jsonl`` (``--results``: another file, ``-``: none) and draws a PNG
plot (PSNR against train time, one line per preset and size). The curve a user reads to choose settings.

    python benchmarks/run_time_vs_error.py --device cpu --sizes 64,96 --iterations 1000,2000,3000
    python benchmarks/run_time_vs_error.py --device cuda --sizes 200,400,800 --iterations 3000,10000 \
        --presets quick,synthetic --views 60

Protocol: scenes from ``warpgs.data_tools.synthetic.generate`` (``--views`` train views, 10 test views, seed 0);
``cfg = preset(P, iterations=I)`` (phase boundaries scale with the total; ``synthetic`` at its own 61k when
``I`` is 0); training with ``warpgs.runner.run_training``; ``train_seconds`` excludes evaluation and checkpoints; the
errors come from ``quality_builtin.evaluate_run`` (the same protocol as the quality bar).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from results_log import append_row  # noqa: E402
sys.path.insert(0, HERE)


def _ints(s: str) -> list[int]:
    return [int(x) for x in s.split(",") if x.strip()]


def plot(rows: list[dict], path: str, title: str) -> None:
    """PSNR (y) against train seconds (x, log scale) with OpenCV: no plotting dependency."""
    import cv2

    W, H, m = 900, 560, 70
    img = np.full((H, W, 3), 255, np.uint8)
    pts = [(r["train_seconds"], r["psnr"]) for r in rows if r.get("psnr") is not None]
    if not pts:
        return
    xs = np.log10([max(p[0], 1e-3) for p in pts])
    ys = np.array([p[1] for p in pts])
    x0, x1 = xs.min() - 0.1, xs.max() + 0.1
    y0, y1 = np.floor(ys.min() - 1), np.ceil(ys.max() + 1)

    def to_px(t, p):
        x = m + (np.log10(max(t, 1e-3)) - x0) / (x1 - x0) * (W - 2 * m)
        y = H - m - (p - y0) / (y1 - y0) * (H - 2 * m)
        return int(round(x)), int(round(y))

    cv2.rectangle(img, (m, m), (W - m, H - m), (0, 0, 0), 1)
    for dec in range(int(np.floor(x0)), int(np.ceil(x1)) + 1):
        for mult in (1, 2, 5):
            v = np.log10(mult) + dec
            if x0 <= v <= x1:
                x, _ = to_px(10**v, y0)
                cv2.line(img, (x, H - m), (x, H - m + 5), (0, 0, 0), 1)
                cv2.putText(img, f"{mult * 10.0**dec:g}", (x - 12, H - m + 22), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                            (0, 0, 0), 1)  # fmt: skip
    for p in np.arange(y0, y1 + 1e-9, max(1.0, round((y1 - y0) / 8))):
        _, y = to_px(10**x0, p)
        cv2.line(img, (m - 5, y), (m, y), (0, 0, 0), 1)
        cv2.putText(img, f"{p:.0f}", (m - 35, y + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    cv2.putText(img, "train time (s, log)", (W // 2 - 70, H - 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1)
    cv2.putText(img, "test PSNR (dB)", (5, m - 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1)
    cv2.putText(img, title, (m, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1)
    palette = [(200, 60, 30), (30, 120, 220), (40, 160, 40), (150, 40, 160), (0, 140, 140), (90, 90, 90)]
    groups = sorted({(r["preset"], r["size"]) for r in rows})
    for gi, key in enumerate(groups):
        col = palette[gi % len(palette)]
        g = sorted((r for r in rows if (r["preset"], r["size"]) == key and r.get("psnr") is not None),
                   key=lambda r: r["train_seconds"])  # fmt: skip
        prev = None
        for r in g:
            q = to_px(r["train_seconds"], r["psnr"])
            cv2.circle(img, q, 5, col, -1)
            cv2.putText(img, f"{r['iterations']}", (q[0] + 6, q[1] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.4, col, 1)
            if prev is not None:
                cv2.line(img, prev, q, col, 2)
            prev = q
        cv2.putText(img, f"{key[0]} {key[1]}px", (W - m - 160, H - m - 15 - 20 * (len(groups) - 1 - gi)),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.5, col, 2)  # fmt: skip
    tmp = path + ".tmp.png"
    cv2.imwrite(tmp, img)
    os.replace(tmp, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--scene", default="reflective", choices=("reflective", "diffuse"))
    ap.add_argument("--sizes", default="64,96")
    ap.add_argument("--iterations", default="1000,2000,3000", help="totals (0: the preset's own)")
    ap.add_argument("--presets", default="quick")
    ap.add_argument("--views", type=int, default=60, help="training views of the generated scene")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", default=os.path.join(tempfile.gettempdir(), "warpgs_rte"))
    ap.add_argument("--results", default=None,
                        help="JSON-lines file for the row (default results/run_time_vs_error.jsonl; '-': none)")
    ap.add_argument("--plot", default=None, help="default: WORK/run_time_vs_error_<device>.png")
    args = ap.parse_args(argv)

    import quality_builtin as qb
    from warpgs._warp import init_warp, resolve_device
    from warpgs.config import preset
    from warpgs.data_tools.loaders import load_dataset
    from warpgs.runner import run_training

    init_warp()
    device = str(resolve_device(args.device))
    dev_tag = "cuda" if device.startswith("cuda") else "cpu"
    png_path = args.plot or os.path.join(args.work, f"run_time_vs_error_{dev_tag}.png")
    import warp as wp

    dev_name = wp.get_device(device).name
    rows = []
    for size in _ints(args.sizes):
        ds = load_dataset(qb.scene_dir(args.work, args.scene, size, args.views, None, args.seed))
        for pname in args.presets.split(","):
            for its in _ints(args.iterations):
                cfg = preset(pname, its or None)
                cfg.seed = args.seed
                run_dir = os.path.join(args.work, "runs", f"{pname}_{size}_{its}")
                shutil.rmtree(run_dir, ignore_errors=True)
                t = time.perf_counter()
                s = run_training(ds, cfg, run_dir, device, progress=False)
                wall = time.perf_counter() - t
                ev = qb.evaluate_run(run_dir, ds, device)
                test = s.get("test") or {}
                row = dict(device=device, device_name=dev_name, scene=args.scene, size=size, preset=pname,
                           iterations=s["iterations"], train_seconds=s["train_seconds"], wall_seconds=wall,
                           psnr=test.get("psnr"), ssim=test.get("ssim"),
                           normal_err_refl_deg=ev["normal_err_refl_deg"], gaussians=s["num_gaussians"],
                           reflection_active=s["reflection_active"],
                           its_per_s=s["iterations"] / max(s["train_seconds"], 1e-9))  # fmt: skip
                rows.append(row)
                print(f"{pname:9s} {size:4d}px {row['iterations']:6d} it  {row['train_seconds']:8.1f} s  "
                      f"{row['its_per_s']:7.1f} it/s  PSNR {row['psnr']:.2f}  SSIM {row['ssim']:.4f}  normal "
                      f"{row['normal_err_refl_deg']:.1f} deg  {row['gaussians']} G", flush=True)
                shutil.rmtree(run_dir, ignore_errors=True)
                plot(rows, png_path, f"{args.scene} scene, {dev_name}: test PSNR vs train time")
    print(f"\n{'preset':9s} {'size':>5s} {'iters':>7s} {'train s':>9s} {'it/s':>7s} {'PSNR':>6s} {'SSIM':>7s} "
          f"{'normal':>7s} {'Gauss':>7s}")  # fmt: skip
    for r in rows:
        print(f"{r['preset']:9s} {r['size']:5d} {r['iterations']:7d} {r['train_seconds']:9.1f} {r['its_per_s']:7.1f} "
              f"{r['psnr']:6.2f} {r['ssim']:7.4f} {r['normal_err_refl_deg']:7.1f} {r['gaussians']:7d}")  # fmt: skip
    if args.results != "-":
        append_row("run_time_vs_error", device=dev_name, path=args.results,
                   options={k: v for k, v in vars(args).items() if k not in ("results", "work", "plot")},
                   metrics=dict(rows=rows, cpu_count=os.cpu_count()))
    print(f"wrote {png_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
