"""The built-in reflective scene trained from its Blender, COLMAP and instant-ngp forms (same cameras, images,
split, seed and quick schedule): test PSNR should agree within 0.5 dB. Prints a table and writes JSON.

    python benchmarks/formats_equivalence.py --size 64 --iterations 3000

The Blender and COLMAP runs start from the same points (the reference's random cube, grey) and so from the same
state; the instant-ngp form has no points and starts from frustum-sampled ones (the loader's rule), so it
differs by its initialisation as well.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--train-views", type=int, default=21)
    ap.add_argument("--test-views", type=int, default=3)
    ap.add_argument("--iterations", type=int, default=3000)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--json", default=os.path.join(HERE, "results", "formats_equivalence.json"))
    args = ap.parse_args(argv)

    import numpy as np

    from warpgs.config import preset
    from warpgs.data_tools.blender import load_blender
    from warpgs.data_tools.convert import to_colmap, to_ingp
    from warpgs.data_tools.loaders import load_dataset
    from warpgs.data_tools.synthetic import generate
    from warpgs.runner import train

    work = tempfile.mkdtemp(prefix="warpgs_formats_")
    blender = generate(os.path.join(work, "blender"), "reflective", width=args.size, height=args.size,
                       n_train=args.train_views, n_test=args.test_views)  # fmt: skip
    ds_b = load_blender(blender)
    cfg = preset("quick", args.iterations)
    rng = np.random.default_rng(cfg.seed)
    half = cfg.init.random_extent * ds_b.scene_extent / cfg.init.reference_scene_extent
    cube = rng.uniform(-half, half, (cfg.init.random_points, 3)).astype(np.float32)
    grey = np.full_like(cube, 0.5)
    forms = {"blender": blender, "colmap": to_colmap(ds_b, os.path.join(work, "colmap"), points=cube, colors=grey),
             "ingp": to_ingp(ds_b, os.path.join(work, "ingp"))}  # fmt: skip
    rows = []
    for name, path in forms.items():
        extra = {"init_points": cfg.init.random_points} if name == "ingp" else {}
        ds = load_dataset(path, background="white", **extra)
        if name == "blender":  # start from the same points as the COLMAP form (and the same RNG use)
            ds.points, ds.point_colors = cube, grey
        assert sorted(re.sub(r"^\d{4}_", "", v.name) for v in ds.test) == sorted(v.name for v in ds_b.test), name
        t = time.time()
        s = train(ds, preset("quick", args.iterations), os.path.join(work, f"run_{name}"), args.device,
                  progress=False)  # fmt: skip
        rows.append(dict(format=name, psnr=s["test"]["psnr"], ssim=s["test"]["ssim"], gaussians=s["num_gaussians"],
                         reflection=s["reflection_active"], seconds=time.time() - t, init_points=None if ds.points is None
                         else len(ds.points)))  # fmt: skip
        print(f"{name:<8} PSNR {rows[-1]['psnr']:.2f}  SSIM {rows[-1]['ssim']:.4f}  Gaussians {rows[-1]['gaussians']}  "
              f"{rows[-1]['seconds']:.0f} s", flush=True)  # fmt: skip
    ref = rows[0]["psnr"]
    for r in rows:
        r["delta_db"] = r["psnr"] - ref
    ok = all(abs(r["delta_db"]) <= 0.5 for r in rows)
    print(f"{'format':<8} {'PSNR':>7} {'dPSNR':>7} {'SSIM':>7} {'Gaussians':>9}")
    for r in rows:
        print(f"{r['format']:<8} {r['psnr']:7.2f} {r['delta_db']:+7.2f} {r['ssim']:7.4f} {r['gaussians']:9d}")
    print("within 0.5 dB of the Blender-format run:", ok)
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    with open(args.json + ".tmp", "w") as f:
        json.dump(dict(rows=rows, within_half_db=ok, args=vars(args)), f, indent=2)
    os.replace(args.json + ".tmp", args.json)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
