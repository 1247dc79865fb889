"""Where a trained scene's error is: per-view error maps and the share of the squared error by kind of pixel.

    python benchmarks/error_maps.py --ckpt RUN --out DIR [--data DATA] [--split test|val] [--images 4]

Classes of pixels (ground-truth alpha and colour): ``highlight`` object pixels whose darkest channel is above
0.85 (clipped reflections of bright lights), ``rim`` partly covered pixels (0.02 < alpha < 0.98), ``object`` the
other covered pixels, ``background`` the rest. For each: its share of the pixels, of the squared error (render
clipped to [0, 1], as its PNG) and its normal MAE where the dataset has ground-truth normals. Also the pooled
PSNR and the pooled PSNR without the highlight pixels' error, the median reflection strength over object pixels,
and the learned env map against ``envmap_gt.exr`` when the dataset has one (PSNR in the map's lat-long).

Where the dataset has ground-truth normals, ``by_elevation`` splits the covered pixels by the height (world z) of
the view ray mirrored about the true normal: each band's share of the pixels and of the error, and its median
strength (a map that is learned only where reflections look shows which directions it failed to learn). Where its
``scene.json`` has only analytic objects (benchmarks/scenes/scene_rays.py), the bands hold the glossy objects'
pixels only, and ``mirrored`` is those whose mirror reflection hits an object: an inter-reflection, which a
distant env map cannot show.

``--split val`` scores every 8th training view (the validation split of ``pbr_quality.py --split val``, for a run
trained on the others). Writes ``DIR/<view>_errors.png`` for the first ``--images`` views: ground truth, render,
base colour, strength, reflected colour / squared error, normal error (0-60 deg), and one row to
``benchmarks/results/error_maps.jsonl``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(HERE, "scenes"))

import scene_rays  # noqa: E402
from pbr_quality import val_split  # noqa: E402
from results_log import append_row  # noqa: E402

HIGHLIGHT = 0.85
CLASSES = ("highlight", "rim", "object", "background")
ELEVATION_BANDS = (-1.0, -0.5, 0.0, 0.5, 0.8, 1.0)  # z of the mirrored ray


def mirrored_z(camera, normal: np.ndarray) -> np.ndarray:
    """[H, W] world z of each pixel's view ray mirrored about ``normal`` [H, W, 3]."""
    return scene_rays.mirror(scene_rays.pixel_rays(camera), normal.astype(np.float64))[..., 2]


def scene_objects(data: str) -> list | None:
    """The analytic objects of ``DATA/scene.json``, or None (no spec, or a mesh among them)."""
    path = os.path.join(data, "scene.json")
    if not os.path.isfile(path):
        return None
    with open(path) as f:
        objects = json.load(f).get("objects", [])
    return objects if scene_rays.supported(objects) else None


def classify(gt: np.ndarray, alpha: np.ndarray | None) -> dict:
    """Boolean masks [H, W] of the pixel classes (module docstring); without alpha everything is ``object``."""
    if alpha is None:
        alpha = np.ones(gt.shape[:2], np.float32)
    covered = alpha > 0.5
    rim = (alpha > 0.02) & (alpha < 0.98)
    highlight = covered & (gt.min(-1) > HIGHLIGHT) & ~rim
    return dict(highlight=highlight, rim=rim, object=covered & ~rim & ~highlight, background=~covered & ~rim)


def heat(x: np.ndarray, hi: float) -> np.ndarray:
    """[H, W] values in [0, hi] as an RGB image in [0, 1] (OpenCV's inferno map)."""
    import cv2

    u8 = (np.clip(x / hi, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    return cv2.applyColorMap(u8, cv2.COLORMAP_INFERNO)[..., ::-1].astype(np.float32) / 255.0


def psnr_of(se_sum: float, count: int) -> float:
    return float("inf") if se_sum <= 0 else float(-10.0 * np.log10(se_sum / count))


def envmap_against_gt(scene, data: str) -> dict | None:
    """The learned env map against ``DATA/envmap_gt.exr`` as ``warpgs eval --envmap-gt`` scores it, or None."""
    path = os.path.join(data, "envmap_gt.exr")
    if scene.envmap is None or scene.render_mode == "color" or not os.path.isfile(path):
        return None
    from warpgs import metrics
    from warpgs.data_tools.exr import read_exr

    gt = read_exr(path)
    return metrics.envmap_error(scene.envmap.to_latlong(gt.shape[0])[:, : gt.shape[1]], gt)


def pooled(parts: list, fn) -> float | None:
    """``fn`` of the concatenated pixel values, or None when there are none."""
    a = np.concatenate(parts) if parts else np.empty(0)
    return float(fn(a)) if a.size else None


def error_grid(view, maps: dict, final: np.ndarray, err: np.ndarray, ne: np.ndarray | None) -> np.ndarray:
    """Ground truth, render, base colour, strength / reflected colour, error, normal error, as one image."""
    blank = np.zeros_like(final)
    strength = np.repeat(np.clip(maps["strength"], 0.0, 1.0)[..., None], 3, -1) if "strength" in maps else blank
    first = [view.image, final, maps["base"], strength]
    second = [maps.get("reflection", blank), heat(err, 0.05), heat(ne, 60.0) if ne is not None else blank, blank]
    return np.concatenate([np.concatenate(first, 1), np.concatenate(second, 1)], 0)


def analyse(scene, views, images: int, out: str | None, objects: list | None = None) -> dict:
    from warpgs.data_tools.writers import write_png
    from warpgs.evaluate import render_scene
    from warpgs.metrics import normal_angles_deg

    se = dict.fromkeys(CLASSES, 0.0)
    px = dict.fromkeys(CLASSES, 0)
    nerr = {c: [] for c in CLASSES}
    strength = []
    bands = [dict(se=0.0, px=0, strength=[]) for _ in ELEVATION_BANDS[:-1]]
    mir = dict(se=0.0, px=0, strength=[]) if objects is not None else None
    for i, v in enumerate(views):
        m = render_scene(scene, v, None).maps()
        final = np.clip(m["final"], 0.0, 1.0)
        err = ((final - v.image) ** 2).sum(-1) / 3.0
        cls = classify(v.image, v.alpha)
        ne = None
        if v.normal is not None and "normal" in m:
            ne = np.where(cls["background"], 0.0, normal_angles_deg(m["normal"], v.normal))  # no GT normal there
        for c, mask in cls.items():
            se[c] += float(err[mask].sum())
            px[c] += int(mask.sum())
            if ne is not None and c != "background":
                nerr[c].append(ne[mask])
        covered = cls["object"] | cls["highlight"]
        if "strength" in m:
            strength.append(m["strength"][covered])
        parts = []
        if objects is not None:
            glossy, mirrored = scene_rays.glossy_masks(objects, v.camera)
            covered &= glossy
            parts.append((mir, mirrored & ~cls["background"]))
        if v.normal is not None:
            z = mirrored_z(v.camera, v.normal)
            parts += [(b, covered & (z >= lo) & (z < hi if k < len(bands) - 1 else z <= hi))
                      for k, (b, lo, hi) in enumerate(zip(bands, ELEVATION_BANDS[:-1], ELEVATION_BANDS[1:]))]
        for acc, mask in parts:
            acc["se"] += float(err[mask].sum())
            acc["px"] += int(mask.sum())
            if "strength" in m:
                acc["strength"].append(m["strength"][mask])
        if out is not None and i < images:
            write_png(os.path.join(out, f"{v.name}_errors.png"), error_grid(v, m, final, err, ne))
    total_se, total_px = sum(se.values()), sum(px.values())

    def part(acc: dict) -> dict:
        return dict(pixel_share=acc["px"] / total_px, error_share=acc["se"] / total_se if total_se > 0 else 0.0,
                    median_strength=pooled(acc["strength"], np.median))

    return dict(
        views=len(views), psnr_pooled=psnr_of(total_se, total_px),
        psnr_without_highlights=psnr_of(total_se - se["highlight"], total_px),
        median_strength=pooled(strength, np.median),
        classes={c: dict(pixel_share=px[c] / total_px, error_share=se[c] / total_se if total_se > 0 else 0.0,
                         normal_mae_deg=pooled(nerr[c], np.mean)) for c in CLASSES},
        by_elevation=[dict(z=[lo, hi], **part(b)) for b, lo, hi in zip(bands, ELEVATION_BANDS[:-1], ELEVATION_BANDS[1:])]
        if views and all(v.normal is not None for v in views) else None,
        mirrored=None if mir is None else part(mir),
    )  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ckpt", required=True, metavar="RUN", help="a run folder or checkpoint")
    ap.add_argument("--data", metavar="DIR", help="the dataset (default: the one the run records)")
    ap.add_argument("--split", choices=("test", "val"), default="test")
    ap.add_argument("--out", metavar="DIR", help="where the error images go (default: none written)")
    ap.add_argument("--images", type=int, default=4, metavar="N", help="error images for the first N views")
    ap.add_argument("--device", default=None)
    ap.add_argument("--results", metavar="FILE", help="JSON-lines file (default benchmarks/results/error_maps.jsonl)")
    ap.add_argument("--commit", help="the commit measured, where this copy of the tree has no git")
    args = ap.parse_args(argv)
    from warpgs._warp import resolve_device
    from warpgs.data_tools.loaders import load_dataset
    from warpgs.scene_io import load_run

    device = resolve_device(args.device)
    try:
        scene = load_run(args.ckpt, device)
        data = args.data or scene.dataset_source
        if not data:
            raise ValueError(f"{args.ckpt}: the run records no dataset: pass --data")
        ds = load_dataset(data)
    except (OSError, ValueError) as e:
        print(f"warpgs: error: {e}", file=sys.stderr)
        return 2
    if args.split == "val":
        ds = val_split(ds)
    if args.out:
        os.makedirs(args.out, exist_ok=True)
    res = analyse(scene, ds.test, args.images, args.out, scene_objects(data))
    env = envmap_against_gt(scene, data)
    res["envmap_psnr"] = None if env is None else env["envmap_psnr"]
    print(f"{args.ckpt}: {args.split} views {res['views']}, pooled PSNR {res['psnr_pooled']:.2f} dB, without the "
          f"highlights' error {res['psnr_without_highlights']:.2f} dB, median strength "
          f"{res['median_strength'] if res['median_strength'] is None else round(res['median_strength'], 3)}, "
          f"env map PSNR {res['envmap_psnr'] if res['envmap_psnr'] is None else round(res['envmap_psnr'], 2)}")
    print(f"{'class':12s} {'pixels':>8s} {'error':>8s} {'normal MAE':>11s}")
    for c, r in res["classes"].items():
        mae = "-" if r["normal_mae_deg"] is None else f"{r['normal_mae_deg']:.1f} deg"
        print(f"{c:12s} {100 * r['pixel_share']:7.2f}% {100 * r['error_share']:7.1f}% {mae:>11s}")
    rows = [(f"z {b['z'][0]:+.1f}..{b['z'][1]:+.1f}", b) for b in res["by_elevation"] or []]
    rows += [("mirrored", res["mirrored"])] if res["mirrored"] else []
    if rows:
        print(f"{'reflected':12s} {'pixels':>8s} {'error':>8s} {'strength':>11s}  (covered pixels by their mirror ray)")
    for name, b in rows:
        st = "-" if b["median_strength"] is None else f"{b['median_strength']:.3f}"
        print(f"{name:12s} {100 * b['pixel_share']:7.2f}% {100 * b['error_share']:7.1f}% {st:>11s}")
    append_row("error_maps", device=device, options=dict(ckpt=os.path.abspath(args.ckpt), data=os.path.abspath(data),
                                                         split=args.split), metrics=res, path=args.results,
               commit=args.commit)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
