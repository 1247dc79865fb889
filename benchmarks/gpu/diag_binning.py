#!/usr/bin/env python
"""GPU diagnostic: do the tight-binning kernels (count_tiles, emit_keys) agree on the trainer's own Gaussians?

    WARPGS_VERIFY_CUDA=1 python benchmarks/gpu/diag_binning.py DATA [--views 8] [--steps 30]

Builds the trainer on DATA (its initial 100k random Gaussians), renders ``--views`` training views and counts
the sentinel entries emit_keys had to write (slots count_tiles counted but the re-run test did not reach; see
kernels/binning.py), then runs ``--steps`` training steps. With WARPGS_VERIFY_CUDA=1 Warp checks for a CUDA
error after every launch, so a fault names its kernel. Prints one line per view and ``DIAG OK`` at the end; ``--json`` also writes the counts.
"""

import argparse
import sys

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("data")
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--json", default=None, help="write the per-view counts here")
    args = ap.parse_args(argv)

    from warpgs._warp import resolve_device
    from warpgs.config import preset
    from warpgs.data_tools.loaders import load_dataset
    from warpgs.render import render
    from warpgs.train import Trainer

    device = resolve_device(args.device)
    ds = load_dataset(args.data)
    trainer = Trainer(ds, preset("synthetic"), device)
    total = 0
    rows = []
    for i, view in enumerate(ds.train[: args.views]):
        r = render(trainer.gaussians, view.camera, None, mode="color", sh_degree=0, background=ds.background)
        b = r.raster.binning
        s = r.raster.settings
        tile_ids = b.tile_ids.numpy()
        sentinel = int(np.count_nonzero(tile_ids == s.tiles_x * s.tiles_y))
        total += sentinel
        rows.append(dict(view=i, intersections=int(b.count), sentinel=sentinel))
        print(f"train view {i}: {b.count} intersections, {sentinel} sentinel")
    print(f"sentinel entries over {args.views} views: {total}")
    for _ in range(args.steps):
        trainer.step()
    print(f"{args.steps} training steps, iteration {trainer.iteration}, {trainer.gaussians.count} Gaussians")
    if args.json:
        import json

        with open(args.json, "w") as f:
            json.dump(dict(device=str(device), views=rows, sentinel_total=total, steps=args.steps), f, indent=1)
    print("DIAG OK")


if __name__ == "__main__":
    sys.exit(main())
