#!/usr/bin/env python
"""Binning choices side by side: tight vs whole-rectangle tile lists, tile sizes, the sort. Pairs and time per stage.

    python benchmarks/bench_binning.py --device cpu [--run RUN_DIR] [--size 256 --gaussians 20000] \
        [--tile-sizes 16,8,4] [--key64]

Scenes: the random scene of bench_raster.py (``--size``, ``--gaussians``), and with ``--run`` every test view
of a trained run (a quality_builtin run directory; its scene is found from the name). Variants: whole-rectangle
and tight binning (kernels/binning.py step 1) at the first tile size, then tight binning at each further tile
size; with ``--key64`` also ``key64/<tile>``: tight binning sorted the way the Inria / gsplat rasterizers (and
warpgs before session 13) do it, one radix sort of 64-bit ``tile << 32 | bits(depth)`` keys over 32 + tile bits,
against warpgs' depth sort of the Gaussians then 32-bit tile-id sort of the entries (the same order). For
each: the number of (Gaussian, tile) pairs, the per-stage times of deferred render + loss + backward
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


def key64_binning():
    """The single-sort binning (64-bit keys) as a drop-in for ``kernels.binning.bin_gaussians``: the baseline
    of ``--key64``. It reuses the library's tile test and returns the same :class:`Binning` (tile ids split off
    the sorted keys in the range pass)."""
    import warp as wp

    from warpgs.kernels import binning as kb

    @wp.kernel(enable_backward=False)
    def emit_keys64(tile_rect: wp.array(dtype=wp.vec4i), tiles_touched: wp.array(dtype=wp.int64),
                    offsets: wp.array(dtype=wp.int64), depths: wp.array(dtype=float), tiles_x: int, num_tiles: int,
                    means2d: wp.array(dtype=wp.vec2), conics: wp.array(dtype=wp.vec3),
                    opacities: wp.array(dtype=float), tile_size: int, width: int, height: int,
                    keys: wp.array(dtype=wp.int64), values: wp.array(dtype=wp.int32)):  # fmt: skip
        g = wp.tid()
        count = tiles_touched[g]
        if count == wp.int64(0):
            return
        end = offsets[g]
        pos = end - count
        rect = tile_rect[g]
        depth_bits = wp.int64(wp.cast(depths[g], wp.int32)) & wp.int64(0xFFFFFFFF)
        m = means2d[g]
        con = conics[g]
        tau = kb.cut_level(opacities[g])
        for ty in range(rect[1], rect[3]):
            for tx in range(rect[0], rect[2]):
                if pos < end and kb.tile_reached(m, con, tau, tx, ty, tile_size, width, height):
                    keys[pos] = (wp.int64(ty * tiles_x + tx) << wp.int64(32)) | depth_bits
                    values[pos] = g
                    pos += wp.int64(1)
        while pos < end:
            keys[pos] = (wp.int64(num_tiles) << wp.int64(32)) | depth_bits
            values[pos] = g
            pos += wp.int64(1)

    @wp.kernel(enable_backward=False)
    def ranges64(keys: wp.array(dtype=wp.int64), count: int, num_tiles: int, ranges: wp.array2d(dtype=wp.int32),
                 tile_ids: wp.array(dtype=wp.int32)):  # fmt: skip
        k = wp.tid()
        tile = int(keys[k] >> wp.int64(32))
        tile_ids[k] = tile
        real = tile < num_tiles
        if k == 0:
            if real:
                ranges[tile, 0] = 0
        else:
            prev = int(keys[k - 1] >> wp.int64(32))
            if prev != tile:
                ranges[prev, 1] = k
                if real:
                    ranges[tile, 0] = k
        if k == count - 1 and real:
            ranges[tile, 1] = count

    def bin_gaussians(tile_rect, tiles_touched, depths, tiles_x, tiles_y, device, footprint=None, launch_rows=None):
        n = tiles_touched.shape[0]
        num_tiles = tiles_x * tiles_y
        ranges = wp.zeros((num_tiles, 2), dtype=wp.int32, device=device)
        touched = wp.empty(n, dtype=wp.int64, device=device)
        reached = wp.empty(n, dtype=wp.uint64, device=device)  # (not read: emit_keys64 re-runs the test)
        wp.launch(kb.count_tiles, dim=n, inputs=[tile_rect, *footprint], outputs=[touched, reached], device=device)
        offsets = wp.empty(n, dtype=wp.int64, device=device)
        wp.utils.array_scan(touched, offsets, inclusive=True)
        count = kb._read_last(offsets, n, device) if n else 0
        if count == 0:
            empty = wp.zeros(0, dtype=wp.int32, device=device)
            return kb.Binning(empty, empty, ranges, 0)
        keys = wp.empty(2 * count, dtype=wp.int64, device=device)
        values = wp.empty(2 * count, dtype=wp.int32, device=device)
        wp.launch(emit_keys64, dim=n, inputs=[tile_rect, touched, offsets, depths, tiles_x, num_tiles, *footprint],
                  outputs=[keys, values], device=device)  # fmt: skip
        wp.utils.radix_sort_pairs(keys, values, count, end_bit=32 + kb.tile_key_bits(tiles_x, tiles_y))
        tile_ids = wp.empty(count, dtype=wp.int32, device=device)
        wp.launch(ranges64, dim=count, inputs=[keys, count, num_tiles], outputs=[ranges, tile_ids], device=device)
        return kb.Binning(tile_ids, values[:count], ranges, count)

    return bin_gaussians


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--gaussians", type=int, default=20000)
    ap.add_argument("--run", default=None)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--tile-sizes", default=None, help="comma list; default: the device's default tile size")
    ap.add_argument("--key64", action="store_true", help="also the single 64-bit-key sort (see the docstring)")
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
    if args.key64:
        variants += [(f"key64/{t}", key64_binning(), t) for t in tiles]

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
