"""``warpgs eval``, ``warpgs render`` and ``warpgs export``: commands that read a trained scene."""

from __future__ import annotations

import os
import sys

import numpy as np

from .errors import UserError

MAP_NAMES = ("final", "base", "reflection", "strength", "normal", "depth", "alpha")


def add_parsers(sub):
    e = sub.add_parser("eval", help="metrics of a trained scene (PSNR, SSIM, normal and env-map error, FPS)")
    _common(e)
    e.add_argument("--split", choices=("test", "train", "all"), default="test")
    e.add_argument("--json", help="also write the numbers here")
    e.add_argument("--envmap-gt", help="ground-truth equirectangular env map (.exr/.hdr) for the env-map error")

    r = sub.add_parser("render", help="render maps, comparisons, camera paths (MP4) and relit views")
    _common(r)
    r.add_argument("--split", choices=("test", "train", "all"), default="test")
    r.add_argument("--out", required=True, help="output folder")
    r.add_argument("--outputs", default="final,base,reflection,strength,normal,depth,alpha",
                   help=f"comma list of {','.join(MAP_NAMES)}")
    r.add_argument("--path", choices=("orbit", "spiral"), help="render a camera path fitted to the training cameras")
    r.add_argument("--frames", type=int, default=120)
    r.add_argument("--envmap", help="relight: replace the learned env map by this equirectangular panorama")
    r.add_argument("--exposure", type=float, default=1.0, help="scale for --envmap values before the LDR clip")

    x = sub.add_parser("export", help="export a trained scene as a standard 3DGS PLY (+ env map EXR)")
    x.add_argument("--ckpt", required=True, help="checkpoint file or run directory")
    x.add_argument("--ply", required=True, help="output .ply")
    x.add_argument("--device", choices=("cpu", "cuda"))


def _common(p):
    p.add_argument("--ckpt", required=True, help="checkpoint file or run directory (its newest checkpoint)")
    p.add_argument("--data", help="dataset folder (default: the one recorded in the checkpoint)")
    p.add_argument("--device", choices=("cpu", "cuda"))


def _scene(args):
    from warpgs._warp import resolve_device
    from warpgs.checkpoint import CheckpointError
    from warpgs.scene_io import load_trained

    device = resolve_device(args.device)
    try:
        return load_trained(args.ckpt, device)
    except CheckpointError as e:
        raise UserError(str(e)) from None


def _dataset(args, scene):
    from warpgs.data_tools.loaders import load_dataset
    from warpgs.dataset import DatasetError

    data = args.data or scene.dataset_source
    if not data:
        raise UserError("the checkpoint records no dataset: pass --data")
    try:
        ds = load_dataset(data, background=tuple(float(x) for x in scene.background))
    except DatasetError as e:
        raise UserError(str(e)) from None
    if ds.fingerprint() != scene.meta.get("dataset"):
        raise UserError(f"{data}: not the dataset this checkpoint was trained on")
    return ds


def cmd_eval(args) -> int:
    from warpgs.data_tools.exr import ImageReadError, read_panorama
    from warpgs.evaluate import evaluate

    scene = _scene(args)
    ds = _dataset(args, scene)
    gt_env = None
    if args.envmap_gt:
        try:
            gt_env = read_panorama(args.envmap_gt)
        except ImageReadError as e:
            raise UserError(str(e)) from None
    if args.json:
        _check_parent_writable(args.json)
    res = evaluate(scene, ds, args.split, gt_env)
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


def relight_envmap(scene, path: str, exposure: float = 1.0):
    """The env map that relights ``scene`` with the equirectangular panorama at ``path``: the resolution and
    activation of its learned one. Raises ImageReadError (a ValueError) for an unreadable file."""
    from warpgs.data_tools.envmaps import envmap_from_panorama

    res = scene.envmap.resolution if scene.envmap is not None else 128
    act = scene.envmap.activation if scene.envmap is not None else "sigmoid"
    return envmap_from_panorama(path, res, exposure=exposure, activation=act, device=scene.gaussians.device)


def cmd_render(args) -> int:
    from warpgs.camera_paths import fit_path
    from warpgs.data_tools.envmaps import save_envmap
    from warpgs.data_tools.exr import ImageReadError, write_exr
    from warpgs.data_tools.writers import write_mp4, write_png
    from warpgs.evaluate import render_scene, views_of

    outputs = [o.strip() for o in args.outputs.split(",") if o.strip()]
    bad = [o for o in outputs if o not in MAP_NAMES]
    if bad:
        raise UserError(f"--outputs: unknown map(s) {', '.join(bad)} (known: {', '.join(MAP_NAMES)})")
    scene = _scene(args)
    ds = _dataset(args, scene)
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
            path = os.path.join(args.out, f"{prefix}_{name}")
            if name == "normal":
                n = m / np.maximum(np.linalg.norm(m, axis=-1, keepdims=True), 1e-12)
                write_png(path + ".png", n * 0.5 + 0.5)
                write_exr(path + ".exr", n)
            elif name == "depth":
                write_exr(path + ".exr", m)
                d = m[maps["alpha"] > 0.5] if (maps["alpha"] > 0.5).any() else m
                lo, hi = np.percentile(d, 1), np.percentile(d, 99)
                write_png(path + ".png", (m - lo) / max(hi - lo, 1e-9), bits=16)
            elif name == "strength" or name == "alpha":
                write_png(path + ".png", m)
            else:
                write_png(path + ".png", m)
        if gt is not None:
            write_png(os.path.join(args.out, f"{prefix}_gt.png"), gt)
            write_png(os.path.join(args.out, f"{prefix}_compare.png"), np.concatenate([gt, maps["final"]], axis=1))
        return maps["final"]

    count = 0
    if args.path:
        try:
            cams = fit_path(ds, args.path, args.frames)
        except ValueError as e:
            raise UserError(str(e)) from None
        frames = []
        for cam in cams:
            view = type("PathView", (), {"camera": cam})
            frames.append(render_scene(scene, view, env).maps()["final"])
        write_mp4(os.path.join(args.out, f"{args.path}.mp4"), frames)
        count += len(frames)
    else:
        for v in views_of(ds, args.split):
            save_maps(v.name, render_scene(scene, v, env), v.image)
            count += 1
    if scene.envmap is not None:
        save_envmap(scene.envmap, os.path.join(args.out, "envmap_learned"))
    print(f"warpgs: wrote {count} {'frames' if args.path else 'views'} to {args.out}")
    return 0


def cmd_export(args) -> int:
    from warpgs.data_tools.ply import write_ply

    scene = _scene(args)
    _check_parent_writable(args.ply)
    write_ply(args.ply, scene.gaussians.to_numpy(), envmap=scene.envmap, eps2d=scene.eps2d)
    print(f"warpgs: wrote {scene.gaussians.count} Gaussians to {args.ply}")
    return 0


COMMANDS = {"eval": cmd_eval, "render": cmd_render, "export": cmd_export}
