"""``warpgs eval``, ``render``, ``export`` and ``plot``: commands that read a trained scene or a run."""

from __future__ import annotations

import os
import sys

import numpy as np
from tqdm import tqdm

from .errors import UserError

MAP_NAMES = ("final", "base", "reflection", "strength", "normal", "depth", "alpha")


def add_verbose(p):
    p.add_argument("--verbose", action="store_true",
                   help="Warp's own messages (module loads, the CUDA driver probe on machines without a GPU)")


def add_parsers(sub, formatter):
    e = sub.add_parser("eval", help="metrics of a trained scene (PSNR, SSIM, normal and env-map error, FPS)",
                       formatter_class=formatter,
                       description="Per-image and mean PSNR, SSIM and normal error of a trained scene on a dataset "
                                   "split, the env-map error against a ground-truth panorama, and render speed.")  # fmt: skip
    _common(e)
    e.add_argument("--split", choices=("test", "train", "all"), default="test", help="views to evaluate")
    e.add_argument("--json", metavar="FILE", help="also write the numbers here")
    e.add_argument("--envmap-gt", metavar="FILE", help="ground-truth equirectangular env map (.exr/.hdr) for the env-map error "
                                       "(default: the dataset's own, e.g. the built-in scenes' envmap_gt.exr)")  # fmt: skip

    r = sub.add_parser("render", help="render maps, comparisons, camera paths (MP4) and relit views",
                       formatter_class=formatter,
                       description="Render a trained scene: every map (final, base, reflection, strength, normal, "
                                   "depth, alpha) with ground-truth comparisons for a dataset split, or an MP4 along "
                                   "a camera path; --envmap relights it with another panorama.")  # fmt: skip
    _common(r)
    r.add_argument("--split", choices=("test", "train", "all"), default="test", help="views to render (without --path)")
    r.add_argument("--out", metavar="DIR", required=True, help="output folder")
    r.add_argument("--outputs", metavar="LIST", default="final,base,reflection,strength,normal,depth,alpha",
                   help="comma list of maps to write, of " + ", ".join(MAP_NAMES))
    r.add_argument("--path", metavar="orbit|spiral|FILE",
                   help="render a camera path: orbit or spiral (fitted to the training cameras), or a nerfstudio "
                        "camera_path.json (poses in the dataset's world frame; its fps, size and frame count rule)")  # fmt: skip
    r.add_argument("--frames", metavar="N", type=int, help="frames of an orbit or spiral (default: 120)")
    r.add_argument("--frames-png", action="store_true", help="with --path: also write every frame as a PNG")
    r.add_argument("--dataparser-transforms", metavar="FILE",
                   help="nerfstudio's dataparser_transforms.json: the camera path is in nerfstudio's normalised "
                        "frame, undo it")  # fmt: skip
    r.add_argument("--envmap", metavar="FILE", help="relight: replace the learned env map by this equirectangular panorama")
    r.add_argument("--exposure", metavar="X", type=float, default=1.0, help="scale for --envmap values before the LDR clip")

    x = sub.add_parser("export", help="export a trained scene as a standard 3DGS PLY (+ env map EXR)",
                       formatter_class=formatter,
                       description="Write a trained scene as a standard 3DGS PLY (what Gaussian-splat viewers read) "
                                   "with our reflection strength, its render settings as header comments and the "
                                   "learned env map as EXR sidecars.")  # fmt: skip
    x.add_argument("--ckpt", metavar="RUN", required=True, help="checkpoint file or run directory")
    x.add_argument("--ply", metavar="FILE", required=True, help="output .ply (the extension is added when missing)")
    x.add_argument("--device", choices=("cpu", "cuda"), help="default: cuda when available, else cpu")
    add_verbose(x)

    p = sub.add_parser("plot", help="training curves of one or more runs (PNG)", formatter_class=formatter,
                       description="Loss, test PSNR, Gaussian count and reflective count against iterations and "
                                   "wall time, phases shaded; several runs are overlaid. Needs matplotlib "
                                   "(pip install 'warpgs[plot]').")  # fmt: skip
    p.add_argument("runs", nargs="+", metavar="RUN", help="run directory (or its metrics.jsonl)")
    p.add_argument("--out", metavar="FILE", required=True, help="output PNG")
    p.add_argument("--title", metavar="TEXT", help="figure title (default: the run and its final test PSNR, or the run count)")


def _common(p):
    p.add_argument("--ckpt", metavar="RUN|CKPT|PLY", required=True,
                   help="run directory (its newest checkpoint), checkpoint file, or 3DGS PLY (ours, with its env map "
                        "beside it, or another tool's, then rendered without reflection; needs --data)")  # fmt: skip
    p.add_argument("--data", metavar="DIR", help="dataset folder (default: the one recorded in the checkpoint)")
    p.add_argument("--images", metavar="DIR", help="image folder to load instead of the run's (e.g. images_2)")
    p.add_argument("--resolution", metavar="K", type=int, help="downscale factor to load at instead of the run's")
    p.add_argument("--device", choices=("cpu", "cuda"), help="default: cuda when available, else cpu")
    add_verbose(p)


def device_of(args):
    """The Warp device of ``--device`` (default: CUDA when available), Warp started with ``--verbose``'s
    messages; ``--device cuda`` without a CUDA device is a user error."""
    import warp as wp

    from warpgs._warp import init_warp, resolve_device

    init_warp(verbose=args.verbose or None, cuda_warning=args.device == "cuda")
    if args.device == "cuda" and not wp.is_cuda_available():
        raise UserError("--device cuda: no CUDA device is available")
    return resolve_device(args.device)


def _scene(args):
    from .view import load_scene

    return load_scene(args.ckpt, device_of(args))


def _dataset(args, scene):
    """The dataset as the run loaded it (its recorded options, ``--images`` / ``--resolution`` overriding), checked
    against the run's fingerprint; a PLY records none, so ``--data`` is needed and taken as it is."""
    from . import datasets

    ply = scene.meta.get("source_format") == "ply"
    data = args.data or scene.dataset_source
    if not data:
        raise UserError(f"{args.ckpt}: a PLY records no dataset: pass --data" if ply
                        else "the checkpoint records no dataset: pass --data")  # fmt: skip
    given = datasets.options_from_args(args)
    opts = {**datasets.recorded_options(scene.meta), **given}
    ds = datasets.load(data, opts)
    if ply:
        if "background" not in scene.meta:
            scene.meta["background"] = ds.background.tolist()
        return ds
    if set(given) & set(datasets.OVERRIDABLE):  # other pixels of the same cameras
        if scene.meta.get("dataset_poses") not in (None, ds.fingerprint(poses_only=True)):
            raise UserError(f"{data}: not the scene this checkpoint was trained on")
    elif ds.fingerprint() != scene.meta.get("dataset"):
        raise UserError(f"{data}: not the dataset this checkpoint was trained on")
    return ds


def cmd_eval(args) -> int:
    from warpgs.data_tools.exr import ImageReadError, read_panorama
    from warpgs.evaluate import evaluate

    if args.json:
        _check_parent_writable(args.json)
    scene = _scene(args)
    ds = _dataset(args, scene)
    gt_env = None
    gt_path = args.envmap_gt or ds.envmap_gt  # the built-in scenes carry their own
    if gt_path:
        try:
            gt_env = read_panorama(gt_path)
        except ImageReadError as e:
            raise UserError(str(e)) from None
    res = evaluate(scene, ds, args.split, gt_env)
    if gt_path and not args.envmap_gt and res["envmap_psnr"] is not None:
        res["notes"].append(f"env-map error against the dataset's {gt_path}")
    _print_eval(res)
    if args.json:
        from warpgs.runner import write_json_atomic

        write_json_atomic(args.json, res)
    return 0


def _fmt(v, spec):
    return "-" if v is None else format(v, spec)


def _print_eval(res):
    print(f"{'image':<24} {'PSNR':>7} {'PSNR[0,1]':>9} {'SSIM':>7} {'normal':>8} {'n.wtd':>7}")
    for r in res["per_image"]:
        print(f"{r['name'][:24]:<24} {_fmt(r['psnr'], '7.2f')} {_fmt(r['psnr_clamped'], '9.2f')} "
              f"{_fmt(r['ssim'], '7.4f')} {_fmt(r['normal_mae_deg'], '8.2f')} {_fmt(r['normal_mae_deg_weighted'], '7.2f')}")  # fmt: skip
    print(f"{'mean (' + res['split'] + ')':<24} {_fmt(res['psnr'], '7.2f')} {_fmt(res['psnr_clamped'], '9.2f')} "
          f"{_fmt(res['ssim'], '7.4f')} {_fmt(res['normal_mae_deg'], '8.2f')} {_fmt(res['normal_mae_deg_weighted'], '7.2f')}")  # fmt: skip
    print(f"env-map PSNR {_fmt(res['envmap_psnr'], '.2f')}   FPS {_fmt(res['fps'], '.1f')}   Gaussians "
          f"{res['num_gaussians']}   train time {res['train_seconds']:.1f} s")  # fmt: skip
    for n in res["notes"]:
        print(f"note: {n}")


def _check_parent_writable(path):
    d = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(d) or not os.access(d, os.W_OK):
        raise UserError(f"{path}: cannot write there")


def _camera_path(args, ds):
    """(cameras, fps, name) of ``--path``: orbit / spiral fitted to the training cameras, or a nerfstudio file."""
    from warpgs.camera_paths import fit_path, read_camera_path

    try:
        if args.path in ("orbit", "spiral"):
            if args.dataparser_transforms:
                raise UserError("--dataparser-transforms applies to a camera_path.json, not to orbit / spiral")
            return fit_path(ds, args.path, 120 if args.frames is None else args.frames), 30.0, args.path
        if args.frames is not None:
            raise UserError("--frames: a camera-path file sets its own frame count (and fps)")
        if not os.path.isfile(args.path):
            raise UserError(f"--path {args.path}: neither orbit, spiral nor a camera_path.json file")
        cams, fps = read_camera_path(args.path, args.dataparser_transforms)
        return cams, fps, os.path.splitext(os.path.basename(args.path))[0]
    except ValueError as e:
        raise UserError(str(e)) from None


def relight_envmap(scene, path: str, exposure: float = 1.0):
    """The env map that relights ``scene`` with the equirectangular panorama at ``path``: the resolution and
    activation of its learned one. Raises ImageReadError (a ValueError) for an unreadable file."""
    from warpgs.data_tools.envmaps import envmap_from_panorama

    res = scene.envmap.resolution if scene.envmap is not None else 128
    act = scene.envmap.activation if scene.envmap is not None else "sigmoid"
    return envmap_from_panorama(path, res, exposure=exposure, activation=act, device=scene.gaussians.device)


def cmd_render(args) -> int:
    from warpgs.data_tools.envmaps import save_envmap
    from warpgs.data_tools.exr import ImageReadError, openexr, write_exr
    from warpgs.data_tools.writers import write_mp4, write_png
    from warpgs.evaluate import render_scene, views_of

    outputs = [o.strip() for o in args.outputs.split(",") if o.strip()]
    bad = [o for o in outputs if o not in MAP_NAMES]
    if bad:
        raise UserError(f"--outputs: unknown map(s) {', '.join(bad)} (known: {', '.join(MAP_NAMES)})")
    if args.path is None and (args.frames is not None or args.frames_png or args.dataparser_transforms):
        raise UserError("--frames, --frames-png and --dataparser-transforms need --path")
    if args.frames is not None and args.frames < 1:
        raise UserError("--frames must be positive")
    if os.path.exists(args.out) and not os.path.isdir(args.out):
        raise UserError(f"--out {args.out}: exists and is not a directory")
    scene = _scene(args)
    ds = _dataset(args, scene)
    path = _camera_path(args, ds) if args.path else None
    if scene.envmap is not None or {"normal", "depth"} & set(outputs):
        openexr()  # before the first file (EXR maps go with every view); main reports it as one line
    env = None
    if args.envmap:
        try:
            env = relight_envmap(scene, args.envmap, args.exposure)
        except ImageReadError as e:
            raise UserError(str(e)) from None
        if scene.render_mode == "color":
            print("warpgs: note: this scene was trained without reflection; --envmap has no effect", file=sys.stderr)
    os.makedirs(args.out, exist_ok=True)
    if not os.access(args.out, os.W_OK):
        raise UserError(f"--out {args.out}: not writable")

    def save_maps(prefix, r, gt=None):
        maps = r.maps()
        for name in outputs:
            if name not in maps:
                continue
            m = maps[name]
            file = os.path.join(args.out, f"{prefix}_{name}")
            if name == "normal":
                n = m / np.maximum(np.linalg.norm(m, axis=-1, keepdims=True), 1e-12)
                write_png(file + ".png", n * 0.5 + 0.5)
                write_exr(file + ".exr", n)
            elif name == "depth":
                write_exr(file + ".exr", m)
                d = m[maps["alpha"] > 0.5] if (maps["alpha"] > 0.5).any() else m
                lo, hi = np.percentile(d, 1), np.percentile(d, 99)
                write_png(file + ".png", (m - lo) / max(hi - lo, 1e-9), bits=16)
            else:
                write_png(file + ".png", m)
        if gt is not None:
            write_png(os.path.join(args.out, f"{prefix}_gt.png"), gt)
            write_png(os.path.join(args.out, f"{prefix}_compare.png"), np.concatenate([gt, maps["final"]], axis=1))
        return maps["final"]

    count = 0
    if path is not None:
        cams, fps, name = path
        frames = []
        for i, cam in enumerate(tqdm(cams, desc="render", unit="frame", disable=len(cams) < 10, leave=False)):
            frames.append(render_scene(scene, _PathView(cam), env).maps()["final"])
            if args.frames_png:
                write_png(os.path.join(args.out, f"{name}_{i:04d}.png"), frames[-1])
        write_mp4(os.path.join(args.out, f"{name}.mp4"), frames, fps=fps)
        count += len(frames)
    else:
        for v in views_of(ds, args.split):
            save_maps(v.name, render_scene(scene, v, env), v.image)
            count += 1
    if scene.envmap is not None:
        save_envmap(scene.envmap, os.path.join(args.out, "envmap_learned"))
    print(f"warpgs: wrote {count} {'frames' if path else 'views'} to {args.out}")
    return 0


class _PathView:
    """A camera of a path, shaped like a dataset view for :func:`warpgs.evaluate.render_scene`."""

    def __init__(self, camera):
        self.camera = camera


def cmd_export(args) -> int:
    from warpgs.data_tools.ply import write_ply

    ply = args.ply if os.path.splitext(args.ply)[1] else args.ply + ".ply"
    _check_parent_writable(ply)
    scene = _scene(args)
    write_ply(ply, scene.gaussians.to_numpy(), envmap=scene.envmap, eps2d=scene.eps2d, render_mode=scene.render_mode,
              fresnel=scene.fresnel, background=scene.background,
              preset=scene.meta.get("config", {}).get("preset"))  # fmt: skip
    print(f"warpgs: wrote {scene.gaussians.count} Gaussians to {ply}")
    return 0


def cmd_plot(args) -> int:
    from warpgs.plots import PlotUnavailable, plot_runs, pyplot, read_run

    try:
        pyplot()
    except PlotUnavailable as e:
        raise UserError(str(e)) from None
    _check_parent_writable(args.out)
    runs = []
    for r in args.runs:
        try:
            runs.append(read_run(r))
        except OSError as e:
            raise UserError(f"{r}: no metrics.jsonl there ({e.strerror})") from None
        except ValueError as e:
            raise UserError(str(e)) from None
    plot_runs(runs, args.out, title=args.title)
    print(f"warpgs: wrote {args.out} ({len(runs)} run{'s' if len(runs) > 1 else ''})")
    return 0


COMMANDS = {"eval": cmd_eval, "render": cmd_render, "export": cmd_export, "plot": cmd_plot}
