#!/usr/bin/env python
"""Tight tile binning (kernels/binning.py step 0) against whole-rectangle binning: pairs and time per stage.

    python benchmarks/bench_tight_binning.py --device cpu [--run RUN_DIR] [--size 256 --gaussians 20000]

Scenes: the random scene of bench_raster.py (``--size``, ``--gaussians``), and with ``--run`` every test view
of a trained run (a quality_builtin run directory; its scene is found from the name). For each: the number of
(Gaussian, tile) pairs and the per-stage times of render + loss + backward (``warpgs.profiling``, each stage
synchronised), tight vs whole rectangle, and whether the images are bit-identical. Writes JSON.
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
    ap.add_argument("--json", default=os.path.join(HERE, "results", "bench_tight_binning.json"))
    args = ap.parse_args(argv)
    sys.path.insert(0, HERE)
    import numpy as np
    import warp as wp

    import warpgs
    import warpgs.kernels.binning as binning
    from warpgs import profiling
    from warpgs.losses import image_loss

    full = binning.bin_gaussians
    rect_only = lambda *a, footprint=None, **k: full(*a, **k)  # noqa: E731

    cases = []
    if args.gaussians:
        from bench_raster import make_scene

        s = make_scene(args.gaussians, args.size, args.size, 0, 3, 0, "cpu")
        n = s["n"]
        rng = np.random.default_rng(0)
        params = dict(means=s["means"].detach().numpy(), quats=s["quats"].detach().numpy(),
                      log_scales=np.log(s["scales"].detach().numpy()),
                      opacity_logits=np.log(s["opacities"].detach().numpy() / (1 - s["opacities"].detach().numpy())),
                      sh=s["colors"].detach().numpy(), refl_logits=rng.normal(-2.0, 1.0, n).astype(np.float32))  # fmt: skip
        g = warpgs.Gaussians.from_numpy(params, device=args.device)
        cam = warpgs.Camera(s["viewmat"].numpy(), s["K"].numpy(), args.size, args.size)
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
        row = dict(case=name)
        images = {}
        for label, fn in (("rect", rect_only), ("tight", full)):
            binning.bin_gaussians = fn
            pairs, totals, stage_sum = 0, [], {}
            imgs = []
            for rep in range(args.repeats + 1):
                with profiling.collect() as st:
                    t0 = time.perf_counter()
                    for c, tgt in zip(cams, targets):
                        r = warpgs.render(g, c, env, mode="deferred", sh_degree=deg, background=bg)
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
            row[label] = dict(pairs=pairs, total_ms=1e3 * statistics.median(totals) / len(cams),
                              stages_ms={k: 1e3 * v / (args.repeats * len(cams)) for k, v in stage_sum.items()})  # fmt: skip
        binning.bin_gaussians = full
        row["identical_images"] = all(np.array_equal(a, b) for a, b in zip(images["rect"], images["tight"]))
        row["pair_ratio"] = row["tight"]["pairs"] / max(row["rect"]["pairs"], 1)
        row["time_ratio"] = row["tight"]["total_ms"] / row["rect"]["total_ms"]
        rows.append(row)
        print(f"{name}: pairs {row['rect']['pairs']} -> {row['tight']['pairs']} (x{row['pair_ratio']:.3f}); "
              f"render+loss+backward {row['rect']['total_ms']:.1f} -> {row['tight']['total_ms']:.1f} ms per view "
              f"(x{row['time_ratio']:.3f}); images identical: {row['identical_images']}")
        for k in row["tight"]["stages_ms"]:
            print(f"    {k:<24} {row['rect']['stages_ms'][k]:8.2f} -> {row['tight']['stages_ms'][k]:8.2f} ms")
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    with open(args.json + ".tmp", "w") as f:
        json.dump(dict(command=" ".join(sys.argv), device=args.device, rows=rows), f, indent=2)
    os.replace(args.json + ".tmp", args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
