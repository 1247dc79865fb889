#!/usr/bin/env python
"""When does discovery make reflection visible? Rendered reflection strength during discovery, reflection on.

    python benchmarks/diffuse_timeline.py --scene reflective --size 32 --until 11000
    python benchmarks/diffuse_timeline.py --scene diffuse --size 32 --until 11000

Trains a built-in scene with ``--reflection on`` (``--preset``, default synthetic, with ``--points`` random
initial points) and, every ``--every`` iterations of discovery (one iteration before each multiple, i.e.
just before the propagation / opacity-reset boundaries), renders a fixed sample of 4 training views in deferred
mode and prints the share of foreground pixels (rendered alpha > 0.5) whose strength exceeds 0.1, 0.3 and 0.5,
with the number of Gaussians above r > 0.1. This is what `--reflection auto`'s diffuse check looks at; its
window and threshold per preset (warpgs/config.py) come from these tables. Writes JSON (``--json``).
"""

import argparse
import json
import os
import sys
import tempfile
import time

THRESHOLDS = (0.1, 0.3, 0.5)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="reflective", choices=("reflective", "diffuse"))
    ap.add_argument("--size", type=int, default=32)
    ap.add_argument("--preset", default="synthetic")
    ap.add_argument("--points", type=int, default=20000)
    ap.add_argument("--until", type=int, default=11000)
    ap.add_argument("--every", type=int, default=500)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    from warpgs._warp import resolve_device
    from warpgs.config import preset
    from warpgs.data_tools.loaders import load_dataset
    from warpgs.data_tools.synthetic import generate
    from warpgs.train import Phase, Trainer

    work = tempfile.mkdtemp(prefix="warpgs_diffuse_timeline_")
    ds = load_dataset(generate(os.path.join(work, "scene"), args.scene, width=args.size, height=args.size))
    cfg = preset(args.preset)
    cfg.init.random_points = args.points
    cfg.reflection.mode = "on"
    t = Trainer(ds, cfg, resolve_device(args.device))
    views = ds.train[:: max(1, len(ds.train) // 4)][:4]
    rows = []
    t0 = time.time()
    print(f"{args.scene} {args.size} px, {args.preset} preset, reflection on; % of foreground pixels above")
    print(f"{'iteration':>9} {'into disc.':>10} {'G > 0.1':>8} " + " ".join(f"{'> ' + str(th):>7}" for th in THRESHOLDS))
    while t.iteration < args.until:
        t.step()
        it = t.iteration
        if t.phase == Phase.DISCOVERY and it % args.every == args.every - 1:
            s = t.foreground_strengths(views)
            fr = {str(th): float((s > th).mean()) if s.size else 0.0 for th in THRESHOLDS}
            row = dict(iteration=it, into_discovery=it - t._discovery_start() + 1, gaussians=t.gaussians.count,
                       above_01=t.count_reflective(), fraction_above=fr, seconds=round(time.time() - t0, 1))  # fmt: skip
            rows.append(row)
            print(f"{it:>9} {row['into_discovery']:>10} {row['above_01']:>8} "
                  + " ".join(f"{100 * fr[str(th)]:>7.3f}" for th in THRESHOLDS), flush=True)  # fmt: skip
    path = args.json or os.path.join(os.path.dirname(os.path.abspath(__file__)), "results",
                                     f"diffuse_timeline_{args.scene}_{args.size}.json")  # fmt: skip
    with open(path + ".tmp", "w") as f:
        json.dump(dict(args=vars(args), rows=rows), f, indent=1)
    os.replace(path + ".tmp", path)
    print(f"wrote {path}")


if __name__ == "__main__":
    sys.exit(main())
