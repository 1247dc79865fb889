"""Where a trained scene's error is: per-view error maps and the share of the squared error by kind of pixel.

    python benchmarks/error_maps.py --ckpt RUN --out DIR [--data DATA] [--split test|val] [--images 4]

Classes of pixels (ground-truth alpha and colour): ``highlight`` object pixels whose darkest channel is above
0.85 (clipped reflections of bright lights), ``rim`` partly covered pixels (0.02 < alpha < 0.98), ``object`` the
other covered pixels, ``background`` the rest. For each: its share of the pixels, of the squared error (render
clipped to [0, 1], as its PNG) and its normal MAE where the dataset has ground-truth normals. Also the pooled
PSNR and the pooled PSNR without the highlight pixels' error, the median reflection strength over object pixels,
and the learned env map against ``envmap_gt.exr`` when the dataset has one (PSNR in the map's lat-long).

``--split val`` scores every 8th training view (the validation split of ``pbr_quality.py --split val``, for a run
trained on the others). Writes ``DIR/<view>_errors.png`` for the first ``--images`` views: ground truth, render,
base colour, strength, reflected colour / squared error, normal error (0-60 deg), and one row to
``benchmarks/results/error_maps.jsonl``.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

from pbr_quality import val_split  # noqa: E402
from results_log import append_row  # noqa: E402

HIGHLIGHT = 0.85
CLASSES = ("highlight", "rim", "object", "background")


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


def analyse(scene, views, images: int, out: str | None) -> dict:
    from warpgs.data_tools.writers import write_png
    from warpgs.evaluate import render_scene
    from warpgs.metrics import normal_angles_deg

    se = dict.fromkeys(CLASSES, 0.0)
    px = dict.fromkeys(CLASSES, 0)
    nerr = {c: [] for c in CLASSES}
    strength = []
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
        if "strength" in m:
            strength.append(m["strength"][cls["object"] | cls["highlight"]])
        if out is not None and i < images:
            write_png(os.path.join(out, f"{v.name}_errors.png"), error_grid(v, m, final, err, ne))
    total_se, total_px = sum(se.values()), sum(px.values())
    return dict(
        views=len(views), psnr_pooled=psnr_of(total_se, total_px),
        psnr_without_highlights=psnr_of(total_se - se["highlight"], total_px),
        median_strength=pooled(strength, np.median),
        classes={c: dict(pixel_share=px[c] / total_px, error_share=se[c] / total_se if total_se > 0 else 0.0,
                         normal_mae_deg=pooled(nerr[c], np.mean)) for c in CLASSES},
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
    res = analyse(scene, ds.test, args.images, args.out)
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
    append_row("error_maps", device=device, options=dict(ckpt=os.path.abspath(args.ckpt), data=os.path.abspath(data),
                                                         split=args.split), metrics=res, path=args.results,
               commit=args.commit)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
