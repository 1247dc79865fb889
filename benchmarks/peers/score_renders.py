"""Score any tool's saved test renders against a Blender-layout dataset: PSNR, SSIM and normal MAE, one shared
definition for every tool (:mod:`warpgs.metrics`, what ``warpgs eval`` computes).

    python benchmarks/peers/score_renders.py --data DATA --renders DIR --tool warpgs --settings "default, synthetic"
    python benchmarks/peers/score_renders.py --data DATA --renders MODEL --tool 3dgs-dr --iteration all \\
        --settings "--eval --iterations 61000 --white_background"

Ground truth: the dataset's test split as :func:`warpgs.data_tools.loaders.load_dataset` reads it (RGBA composited
onto ``--background``, white by default as for Blender scenes), and its normals ``test/<view>_normal.png``.

* PSNR and SSIM over the whole image, of the saved PNG (clipped to [0, 1] and quantised, for every tool alike)
  against the composited ground truth, per view, then the mean over the views (all test views, or the first
  ``--views N``: a curve's points, not a final score).
* Normal MAE: the angle in degrees between the rendered normal map (read as ``n * 0.5 + 0.5``, 8 or 16 bit,
  world space, renormalised) and the ground truth over object pixels (GT alpha > 0.5), and the alpha-weighted
  variant; null where the tool saved no normal maps or the dataset has no ground-truth normals.

Layouts (``--layout auto`` tells them apart by their files):

``warpgs``   ``warpgs render --ckpt RUN --split test --outputs final,normal --out DIR``: ``DIR/<view>_final.png``,
             ``DIR/<view>_normal.png``, and ``DIR/<view>_gt.png`` (warpgs' ground truth); ``<view>`` is the image
             file's stem (``r_0``).
``authors``  the authors' code (``eval.py --save_images``, or ``dr_authors.sh render``):
             ``MODEL/test/ours_<iteration>/renders/rgb/<index>.png`` and ``renders/normal/<index>.png``, ``<index>``
             = ``00000``, ``00001``, ... the view's position in ``transforms_test.json``; ``gt/<index>.png`` beside
             ``renders/`` and ``views.json`` (the view names) where ``dr_authors.sh render`` wrote them. Vanilla
             3DGS's ``renders/<index>.png`` (no ``rgb/``) is read as well. ``--renders`` may name MODEL,
             ``MODEL/test``, ``ours_<iteration>`` or its ``renders``; ``--iteration`` picks among several
             ``ours_*`` (default: the highest; ``all``: each, a row each).

Where a folder holds the tool's own ground truth, it must match ours (at least ``GT_MATCH_DB``): renders of another
dataset, another view order or another background are refused, as are missing, extra or mis-sized renders (one
``warpgs: error:`` line, exit status 2). Prints a table and appends one row per render folder to
``benchmarks/results/peer_scores.jsonl``.
"""

from __future__ import annotations

import argparse
import glob
import hashlib
import json
import os
import re
import sys
from dataclasses import dataclass

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from reflection_decision import scene_label  # noqa: E402
from results_log import append_row  # noqa: E402

BENCHMARK = "peer_scores"
LAYOUTS = ("warpgs", "authors")
GT_MATCH_DB = 35.0  # a tool's 8-bit copy of the same ground truth scores above 48 dB; another view, far below 30
_INDEX_PNG = re.compile(r"^(\d+)\.png$")
_OURS = re.compile(r"^ours_(\d+)$")
TIMING_KEYS = ("train_seconds", "iterations", "it_per_s", "wall_seconds", "gaussians")


class ScoreError(Exception):
    """Bad input: reported as one ``warpgs: error:`` line, exit status 2."""


@dataclass
class RenderSet:
    """One tool's renders of the test split: a file per view, in the split's order."""

    layout: str
    folder: str
    rgb: list[str]
    normal: list[str] | None = None
    gt: list[str] | None = None
    names: list[str] | None = None  # the view names the tool recorded, where it did
    iteration: int | None = None


# ------------------------------------------------------------------------------------------- finding renders
def detect_layout(path: str) -> str:
    if not os.path.isdir(path):
        raise ScoreError(f"{path}: no such folder" if not os.path.exists(path) else f"{path}: not a folder")
    if glob.glob(os.path.join(glob.escape(path), "*_final.png")):
        return "warpgs"
    if (any(os.path.isdir(os.path.join(path, d)) for d in ("test", "renders", "rgb"))
            or _ours_dirs(path) or _index_pngs(path)):  # fmt: skip
        return "authors"
    raise ScoreError(f"{path}: no renders found: neither <view>_final.png (warpgs render) nor "
                     f"test/ours_<iteration>/renders/ (the authors' code)")  # fmt: skip


def _all_or_none(files: list[str], what: str) -> list[str] | None:
    present = [os.path.isfile(f) for f in files]
    if not any(present):
        return None
    if not all(present):
        missing = files[present.index(False)]
        raise ScoreError(f"{missing}: not found ({present.count(False)} of {len(files)} test views have no {what})")
    return files


def warpgs_set(folder: str, names: list[str]) -> RenderSet:
    rgb = [os.path.join(folder, f"{n}_final.png") for n in names]
    missing = [f for f in rgb if not os.path.isfile(f)]
    if missing:
        raise ScoreError(f"{missing[0]}: not found ({len(missing)} of the {len(names)} test views have no render: "
                         f"renders of another dataset or split, or of another layout?)")  # fmt: skip
    return RenderSet("warpgs", folder, rgb,
                     normal=_all_or_none([os.path.join(folder, f"{n}_normal.png") for n in names], "normal map"),
                     gt=_all_or_none([os.path.join(folder, f"{n}_gt.png") for n in names], "ground-truth copy"))  # fmt: skip


def _ours_dirs(path: str) -> dict[int, str]:
    out = {}
    for d in os.listdir(path):
        m = _OURS.match(d)
        if m and os.path.isdir(os.path.join(path, d)):
            out[int(m.group(1))] = os.path.join(path, d)
    return out


def _index_pngs(folder: str) -> list[str]:
    return sorted(f for f in os.listdir(folder) if _INDEX_PNG.match(f)) if os.path.isdir(folder) else []


def _indexed(folder: str, count: int, what: str) -> list[str] | None:
    """``folder/00000.png`` ... one per test view; None when the folder does not exist."""
    if not os.path.isdir(folder):
        return None
    found = _index_pngs(folder)
    if len(found) != count:
        raise ScoreError(f"{folder}: {len(found)} {what} named <index>.png, the test split has {count} views "
                         f"(renders of another dataset or split?)")  # fmt: skip
    files = [os.path.join(folder, f"{i:05d}.png") for i in range(count)]
    return _all_or_none(files, what)


def authors_set(folder: str, count: int, iteration: int | None) -> RenderSet:
    renders = os.path.join(folder, "renders") if os.path.isdir(os.path.join(folder, "renders")) else folder
    if os.path.isdir(os.path.join(renders, "rgb")):
        rgb_dir, normal_dir = os.path.join(renders, "rgb"), os.path.join(renders, "normal")
    else:
        rgb_dir, normal_dir = renders, os.path.join(folder, "normal")
    rgb = _indexed(rgb_dir, count, "renders")
    if rgb is None or not rgb:
        raise ScoreError(f"{rgb_dir}: no renders named 00000.png, 00001.png, ... (the authors' layout)")
    gt = _indexed(os.path.join(folder, "gt"), count, "ground-truth copies") if renders != folder else None
    names = None
    meta = os.path.join(folder, "views.json")
    if os.path.isfile(meta):
        try:
            with open(meta) as f:
                names = json.load(f).get("names")
        except (OSError, ValueError, AttributeError) as e:
            raise ScoreError(f"{meta}: unreadable ({e})") from None
    return RenderSet("authors", folder, rgb, normal=_indexed(normal_dir, count, "normal maps"), gt=gt, names=names,
                     iteration=iteration)  # fmt: skip


def authors_sets(path: str, count: int, iteration: str | None) -> list[RenderSet]:
    base = os.path.join(path, "test") if os.path.isdir(os.path.join(path, "test")) else path
    ours = _ours_dirs(base)
    if not ours:
        if iteration is not None:
            raise ScoreError(f"{path}: --iteration needs the folder above ours_<iteration>/, found none in {base}")
        m = _OURS.match(os.path.basename(os.path.normpath(path)))
        return [authors_set(path, count, int(m.group(1)) if m else None)]
    if iteration == "all":
        chosen = sorted(ours)
    elif iteration is None:
        chosen = [max(ours)]
    else:
        if int(iteration) not in ours:
            raise ScoreError(f"{base}: no ours_{iteration} (found ours_{', ours_'.join(map(str, sorted(ours)))})")
        chosen = [int(iteration)]
    return [authors_set(ours[i], count, i) for i in chosen]


def find_renders(path: str, layout: str, names: list[str], iteration: str | None) -> list[RenderSet]:
    if not os.path.isdir(path):
        raise ScoreError(f"{path}: no such folder" if not os.path.exists(path) else f"{path}: not a folder")
    layout = detect_layout(path) if layout == "auto" else layout
    if layout == "warpgs":
        if iteration is not None:
            raise ScoreError("--iteration applies to the authors' layout (ours_<iteration>/ folders)")
        sets = [warpgs_set(path, names)]
    else:
        sets = authors_sets(path, len(names), iteration)
    for s in sets:
        if s.names is not None and list(s.names) != list(names):
            raise ScoreError(f"{s.folder}: its views.json lists the views {s.names[:3]}..., the test split "
                             f"{names[:3]}...: renders of another dataset or view order")  # fmt: skip
    return sets


# ------------------------------------------------------------------------------------------- scoring
def read_png(file: str, shape: tuple[int, int], background: np.ndarray) -> np.ndarray:
    """[H, W, 3] float32 in [0, 1]; an RGBA image is composited onto ``background``."""
    from warpgs.data_tools.blender import read_image
    from warpgs.dataset import DatasetError

    try:
        img = read_image(file)
    except DatasetError as e:
        raise ScoreError(str(e)) from None
    if img.shape[:2] != tuple(shape):
        raise ScoreError(f"{file}: image is {img.shape[1]}x{img.shape[0]}, its test view is {shape[1]}x{shape[0]}")
    if img.shape[2] == 4:
        a = img[..., 3:4]
        return (img[..., :3] * a + background * (1.0 - a)).astype(np.float32)
    return img[..., :3]


def score_set(rs: RenderSet, views, background: np.ndarray, device=None) -> dict:
    from warpgs import metrics

    per_image = []
    for i, v in enumerate(views):
        shape = v.image.shape[:2]
        if rs.gt is not None:
            theirs = read_png(rs.gt[i], shape, background)
            match = metrics.psnr(theirs, v.image)
            if match < GT_MATCH_DB:
                raise ScoreError(f"{rs.gt[i]}: this tool's ground truth differs from test view {v.name} "
                                 f"({match:.1f} dB < {GT_MATCH_DB:g} dB): renders of another dataset, view order "
                                 f"or background")  # fmt: skip
        img = read_png(rs.rgb[i], shape, background)
        row = dict(name=v.name, psnr=metrics.psnr(img, v.image), ssim=metrics.ssim(img, v.image, device=device),
                   normal_mae_deg=None, normal_mae_deg_weighted=None)  # fmt: skip
        if rs.normal is not None and v.normal is not None:
            n = read_png(rs.normal[i], shape, np.zeros(3, np.float32)) * 2.0 - 1.0
            alpha = v.alpha if v.alpha is not None else (np.linalg.norm(v.normal, axis=-1) > 0.5).astype(np.float32)
            row["normal_mae_deg"], row["normal_mae_deg_weighted"] = metrics.normal_mae(n, v.normal, alpha)
        per_image.append(row)

    def mean(key):
        vals = [r[key] for r in per_image if r[key] is not None]
        return float(np.mean(vals)) if vals else None

    notes = []
    if rs.normal is None:
        notes.append("no normal maps among the renders: normal MAE is null")
    elif not any(v.normal is not None for v in views):
        notes.append("no ground-truth normals in the test split: normal MAE is null")
    return dict(views=len(views), psnr=mean("psnr"), ssim=mean("ssim"), normal_mae_deg=mean("normal_mae_deg"),
                normal_mae_deg_weighted=mean("normal_mae_deg_weighted"), per_image=per_image, notes=notes)  # fmt: skip


def load_timing(path: str) -> dict:
    """Training time and speed from ``dr_authors.sh train``'s timing.json or a warpgs run's summary.json."""
    try:
        with open(path) as f:
            j = json.load(f)
    except (OSError, ValueError) as e:
        raise ScoreError(f"{path}: not a readable JSON file ({e})") from None
    if not isinstance(j, dict):
        raise ScoreError(f"{path}: expected a JSON object")
    out = {k: j[k] for k in TIMING_KEYS if j.get(k) is not None}
    if "gaussians" not in out and j.get("num_gaussians") is not None:  # warpgs summary.json
        out["gaussians"] = j["num_gaussians"]
    if "train_seconds" not in out or "iterations" not in out:
        raise ScoreError(f"{path}: has no train_seconds and iterations (expected dr_authors.sh's timing.json or a "
                         f"warpgs run's summary.json)")  # fmt: skip
    out.setdefault("it_per_s", out["iterations"] / out["train_seconds"] if out["train_seconds"] else None)
    return out


def load_test_views(data: str, background: str):
    from warpgs.data_tools.loaders import detect_format, load_dataset
    from warpgs.dataset import DatasetError

    try:
        if detect_format(data) != "blender":
            raise ScoreError(f"{data}: not a Blender-layout dataset (transforms_train.json, transforms_test.json)")
        # the test split in the train slot: only its images are decoded
        views = load_dataset(data, format="blender", background=background, splits=("test", None)).train
    except DatasetError as e:
        raise ScoreError(str(e)) from None
    return views


def ground_truth_hash(views) -> str:
    """A hash of the test split's names, images and normals as loaded: rows of the same hash were scored against
    the same ground truth (a scene re-rendered in another GPU period must match)."""
    h = hashlib.sha256()
    for v in views:
        h.update(v.name.encode())
        for a in (v.image, v.alpha, v.normal):
            if a is not None:
                h.update(np.ascontiguousarray(a, np.float32).tobytes())
    return h.hexdigest()[:16]


def _fmt(x, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def print_table(rows: list[dict]) -> None:
    print(f"{'tool':10s} {'scene':18s} {'iter':>6s} {'views':>5s} {'PSNR':>7s} {'SSIM':>7s} {'normal':>7s} "
          f"{'(wtd)':>6s} {'train s':>8s} {'it/s':>7s}  settings")  # fmt: skip
    for r in rows:
        o, m = r["options"], r["metrics"]
        print(f"{o['tool'][:10]:10s} {o['scene'][:18]:18s} {_fmt(o['iteration'], 'd'):>6s} {m['views']:5d} "
              f"{_fmt(m['psnr'], '.2f'):>7s} {_fmt(m['ssim'], '.4f'):>7s} {_fmt(m['normal_mae_deg'], '.2f'):>7s} "
              f"{_fmt(m['normal_mae_deg_weighted'], '.2f'):>6s} {_fmt(m.get('train_seconds'), '.0f'):>8s} "
              f"{_fmt(m.get('it_per_s'), '.1f'):>7s}  {o['settings']}")  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--data", required=True, metavar="DIR", help="Blender-layout dataset the renders are of")
    ap.add_argument("--renders", required=True, nargs="+", metavar="DIR", help="render folder(s), a row each")
    ap.add_argument("--tool", required=True, metavar="NAME", help="what made the renders, e.g. warpgs, 3dgs-dr")
    ap.add_argument("--settings", default="", metavar="TEXT", help="how it was trained (recorded in the row)")
    ap.add_argument("--scene", metavar="NAME", help="scene name in the row (default: the dataset folder's name)")
    ap.add_argument("--layout", choices=("auto",) + LAYOUTS, default="auto", help="naming scheme of the renders")
    ap.add_argument("--iteration", metavar="N|all", help="authors' layout: which ours_<N> (default: the highest)")
    ap.add_argument("--views", type=int, metavar="N", help="score only the first N test views (a curve's points, "
                    "as warpgs's periodic evaluation takes them); the row is not a final score")  # fmt: skip
    ap.add_argument("--background", choices=("white", "black"), default="white",
                    help="background the ground truth is composited onto (both tools must have trained on it)")
    ap.add_argument("--timing", metavar="FILE", help="training time to record: dr_authors.sh's timing.json or a "
                    "warpgs run's summary.json (with one render folder)")  # fmt: skip
    ap.add_argument("--shared-card", type=int, metavar="N",
                    help="the most trainings that ran on the card at once during this one (itself included): "
                         "recorded so that a time measured beside others is not read as a speed")
    ap.add_argument("--device", help="Warp device for SSIM (default: CUDA when available)")
    ap.add_argument("--results", metavar="FILE", help=f"JSON-lines file for the rows (default "
                    f"benchmarks/results/{BENCHMARK}.jsonl; '-': none)")  # fmt: skip
    ap.add_argument("--commit", help="the commit measured, where this copy of the tree has no git")
    args = ap.parse_args(argv)
    try:
        if args.iteration not in (None, "all") and not args.iteration.isdigit():
            raise ScoreError(f"--iteration must be a number or 'all', got {args.iteration!r}")
        if args.timing and len(args.renders) > 1:
            raise ScoreError("--timing goes with one render folder")
        if args.shared_card is not None and args.shared_card < 1:
            raise ScoreError(f"--shared-card must be at least 1, got {args.shared_card}")
        if args.views is not None and args.views < 1:
            raise ScoreError(f"--views must be at least 1, got {args.views}")
        timing = load_timing(args.timing) if args.timing else {}
        views = load_test_views(args.data, args.background)
        if args.views is not None:
            if args.views > len(views):
                raise ScoreError(f"--views {args.views}: the test split of {args.data} has {len(views)} views")
            views = views[: args.views]
        names = [v.name for v in views]
        sets = [s for path in args.renders for s in find_renders(path, args.layout, names, args.iteration)]
        from warpgs._warp import resolve_device

        device = resolve_device(args.device)
        bg = np.asarray([1.0, 1.0, 1.0] if args.background == "white" else [0.0, 0.0, 0.0], np.float32)
        scene = args.scene or os.path.basename(os.path.normpath(args.data))
        gt_hash = ground_truth_hash(views)
        rows = []
        for rs in sets:
            m = score_set(rs, views, bg, device)
            m.update(timing)
            opts = dict(tool=args.tool, scene=scene, label=scene_label(args.data), settings=args.settings,
                        data=os.path.abspath(args.data), renders=os.path.abspath(rs.folder), layout=rs.layout,
                        iteration=rs.iteration, background=args.background, timing=args.timing,
                        shared_card=args.shared_card, gt_hash=gt_hash, first_views=args.views)  # fmt: skip
            rows.append(append_row(BENCHMARK, device=device, options=opts, metrics=m, path=args.results,
                                   commit=args.commit))  # fmt: skip
    except ScoreError as e:
        print(f"warpgs: error: {e}", file=sys.stderr)
        return 2
    print_table(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
