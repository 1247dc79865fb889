#!/usr/bin/env python
"""Where a trained run's error lies on the built-in reflective scene: PSNR and share of the squared error per
image region, for one or more runs of ``benchmarks/quality_builtin.py``.

    python benchmarks/quality_regions.py RUN_DIR [RUN_DIR ...] [--scene SCENE_DIR] [--json out.json]

Regions over the test views (GT alpha from the dataset, object ids re-traced with the generator's own
functions): the silhouette band (pixels within 1 px of a partly covered one, 0.02 < alpha < 0.98), the part of
that band around the mirror sphere, the interior of the foreground (alpha >= 0.98 outside the band), the
sphere's interior, the background away from any object, and per object (majority object of the 3 x 3
sub-rays), and the sphere split by the angle between view ray and true normal (``COS_BINS``). PSNR is of the
squared error pooled over all test views (the trainer averages per-view PSNRs, so its image figure is ~0.2 dB
higher). This is how the auto-vs-off gap was taken apart (session 9's protocol runs): inside the mirror the method
gains ~2 dB (+4 to +7 dB where |d.n| is 0.2-0.6, -3 dB at the centre), but about half of either run's error
sits in the silhouette band, where plain 3DGS is about as bad.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
OBJECTS = ("sphere", "ring", "box")  # synthetic.scene_objects("reflective") order
# the mirror sphere split by |d . n| (view ray, true normal): 0.8-1 is its centre, which reflects the directions
# around the camera and needs the most precise normals; 0-0.2 its grazing rim (reflection_floor.py uses the same)
COS_BINS = ((0.0, 0.2), (0.2, 0.4), (0.4, 0.6), (0.6, 0.8), (0.8, 1.0))


def cos_bin_masks(cos_dn: np.ndarray, sphere: np.ndarray) -> dict:
    """{"sphere |d.n| lo-hi": mask} for the bins of COS_BINS (the last one closed at 1)."""
    return {f"sphere |d.n| {lo:.1f}-{hi:.1f}": sphere & (cos_dn >= lo) & ((cos_dn < hi) | (hi >= 1.0))
            for lo, hi in COS_BINS}  # fmt: skip


def region_masks(view, obj: np.ndarray) -> dict:
    import cv2
    from quality_builtin import view_rays

    a = view.alpha
    partly = ((a > 0.02) & (a < 0.98)).astype(np.uint8)
    band = cv2.dilate(partly, np.ones((3, 3), np.uint8)) > 0
    near_sphere = cv2.dilate((obj == 0).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    masks = {"silhouette band": band, "band around the sphere": band & near_sphere,
             "foreground interior": (a >= 0.98) & ~band, "sphere interior": (obj == 0) & (a >= 0.98) & ~band,
             "background away": (a <= 0.02) & ~band}  # fmt: skip
    for j, name in enumerate(OBJECTS):
        masks[f"{name} (alpha > 0.5)"] = (obj == j) & (a > 0.5)
    d = view_rays(view)[1]
    masks.update(cos_bin_masks(np.abs(np.sum(d * view.normal, -1)), masks["sphere (alpha > 0.5)"]))
    masks["image"] = np.ones_like(band)
    return masks


def run_regions(run_dir: str, dataset) -> dict:
    from quality_builtin import gt_strength_and_object, load_trainer

    tr = load_trainer(run_dir, dataset)
    sse, count = {}, {}
    for v in dataset.test:
        mode = "deferred" if tr.envmap is not None else "color"
        m = tr.render_view(v.camera, mode).maps()
        err = np.sum((m["final"].astype(np.float64) - v.image) ** 2, -1)
        _, obj = gt_strength_and_object(v)
        for name, mask in region_masks(v, obj).items():
            sse[name] = sse.get(name, 0.0) + float(err[mask].sum())
            count[name] = count.get(name, 0) + int(mask.sum())
    total_sse, total_px = sse["image"], count["image"]
    return {name: dict(psnr=10.0 * math.log10(3.0 * count[name] / max(sse[name], 1e-30)),
                       pixel_share=count[name] / total_px, error_share=sse[name] / total_sse)
            for name in sse}  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--scene", default=None, help="default: found from the first run's name")
    ap.add_argument("--json", default=os.path.join(HERE, "results", "quality_regions.json"))
    args = ap.parse_args(argv)
    sys.path.insert(0, HERE)
    from diffuse_evidence import scene_for

    from warpgs.data_tools.loaders import load_dataset
    from warpgs.runner import write_json_atomic

    dataset = load_dataset(args.scene or scene_for(args.runs[0]))
    results = {}
    for run in args.runs:
        res = run_regions(run, dataset)
        results[run] = res
        print(os.path.basename(os.path.normpath(run)))
        print(f"  {'region':<26} {'pixels':>7} {'PSNR':>7} {'error share':>12}")
        for name, r in res.items():
            print(f"  {name:<26} {r['pixel_share'] * 100:6.1f}% {r['psnr']:7.2f} {r['error_share'] * 100:11.1f}%")
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    write_json_atomic(args.json, dict(scene=dataset.source, runs=results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
