#!/usr/bin/env python
"""Binning choices side by side: tight vs whole-rectangle tile lists, and tile sizes. Pairs and time per stage.

    python benchmarks/bench_binning.py --device cpu [--run RUN_DIR] [--size 256 --gaussians 20000] \
        [--tile-sizes 16,8,4]

Scenes: the random scene of bench_raster.py (``--size``, ``--gaussians``), and with ``--run`` every test view
of a trained run (a quality_builtin run directory; its scene is found from the name). Variants: whole-rectangle
and tight binning (kernels/binning.py step 0) at the first tile size, then tight binning at each further tile
size. For each: the number of (Gaussian, tile) pairs, the per-stage times of deferred render + loss + backward
per view (``warpgs.profiling``, each stage synchronised; median of ``--repeats`` after one warm-up pass), and
whether the images equal the first variant's bit for bit. Writes JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--gaussians", type=int, default=20000)
    ap.add_argument("--run", default=None)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--tile-sizes", default=None, help="comma list; default: the device's default tile size")
    ap.add_argument("--json", default=os.path.join(HERE, "results", "bench_binning.json"))
    args = ap.parse_args(argv)
    sys.path.insert(0, HERE)
    import numpy as np
    import warp as wp

    import warpgs
    import warpgs.kernels.binning as binning
    from warpgs import profiling
    from warpgs.losses import image_loss

    from warpgs.rasterize import default_tile_size

    full = binning.bin_gaussians
    rect_only = lambda *a, footprint=None, **k: full(*a, **k)  # noqa: E731
    tiles = [int(t) for t in args.tile_sizes.split(",")] if args.tile_sizes else [default_tile_size(args.device)]
    variants = [(f"rect/{tiles[0]}", rect_only, tiles[0])] + [(f"tight/{t}", full, t) for t in tiles]

    cases = []
    if args.gaussians:
        from bench_raster import scene_gaussians

        g, cam = scene_gaussians(args.gaussians, args.size, args.size, 3, 0, args.device)
        n = g.count
        env = warpgs.EnvMap.random(64, seed=0, device=args.device)
        cases.append((f"random {args.size}px N={n}", g, [cam], env, 3, (0.0, 0.0, 0.0)))
    if args.run:
        from diffuse_evidence import scene_for
        from quality_builtin import load_trainer

        from warpgs.data_tools.loaders import load_dataset

        ds = load_dataset(scene_for(args.run))
        tr = load_trainer(args.run, ds, args.device)
        env = tr.envmap if tr.envmap is not None else warpgs.EnvMap.random(16, seed=0, device=args.device)
        cases.append((f"trained {os.path.basename(os.path.normpath(args.run))} N={tr.gaussians.count}", tr.gaussians,
                      [v.camera for v in ds.test], env, tr.sh_degree, tuple(ds.background)))  # fmt: skip

    rows = []
    for name, g, cams, env, deg, bg in cases:
        targets = [wp.array(np.full((c.height, c.width, 3), 0.5, np.float32), dtype=wp.vec3, device=args.device)
                   for c in cams]  # fmt: skip
        row = dict(case=name, variants={})
        images = {}
        for label, fn, ts in variants:
            binning.bin_gaussians = fn
            pairs, totals, stage_sum = 0, [], {}
            imgs = []
            for rep in range(args.repeats + 1):
                with profiling.collect() as st:
                    t0 = time.perf_counter()
                    for c, tgt in zip(cams, targets):
                        r = warpgs.render(g, c, env, mode="deferred", sh_degree=deg, background=bg, tile_size=ts)
                        _, grad = image_loss(r.image, tgt, sync=False)
                        r.backward(grad)
                        if rep == 0:
                            pairs += r.raster.binning.count
                            imgs.append(r.image.numpy())
                    wp.synchronize_device(args.device)
                    dt = time.perf_counter() - t0
                if rep > 0:  # the first pass compiles
                    totals.append(dt)
                    for k, v in st.items():
                        stage_sum[k] = stage_sum.get(k, 0.0) + v
            images[label] = imgs
            first = variants[0][0]
            row["variants"][label] = dict(
                pairs=pairs, total_ms=1e3 * statistics.median(totals) / len(cams),
                stages_ms={k: 1e3 * v / (args.repeats * len(cams)) for k, v in stage_sum.items()},
                identical_images=all(np.array_equal(a, b) for a, b in zip(images[first], imgs)))  # fmt: skip
        binning.bin_gaussians = full
        rows.append(row)
        base = row["variants"][variants[0][0]]
        print(f"{name} (deferred render + loss + backward, ms per view):")
        stages = list(base["stages_ms"])
        print(f"  {'variant':<10} {'pairs':>9} {'total':>8} " + " ".join(f"{k[:14]:>14}" for k in stages)
              + "  same image")
        for label, v in row["variants"].items():
            print(f"  {label:<10} {v['pairs']:>9} {v['total_ms']:8.1f} "
                  + " ".join(f"{v['stages_ms'].get(k, 0.0):14.2f}" for k in stages)
                  + f"  {v['identical_images']}  (x{v['total_ms'] / base['total_ms']:.3f} time, "
                  f"x{v['pairs'] / max(base['pairs'], 1):.3f} pairs)")  # fmt: skip
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    with open(args.json + ".tmp", "w") as f:
        json.dump(dict(command=" ".join(sys.argv), device=args.device, rows=rows), f, indent=2)
    os.replace(args.json + ".tmp", args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
