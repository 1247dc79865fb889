"""``warpgs`` command line: ``train``, ``render``, ``eval``, ``export``, ``prepare``, ``view``.

User mistakes (missing folders, unreadable files, bad options) print one ``warpgs: error: ...`` line and exit
with status 2; nothing half-written is left behind.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys

from . import prepare, scene_cmds, view
from .errors import EXIT_USAGE, UserError

FRUSTUM_INIT_FORMATS = ("llff", "ingp")  # loaders that sample initial points themselves


def _fail(msg: str) -> int:
    print(f"warpgs: error: {msg}", file=sys.stderr)
    return EXIT_USAGE


def build_parser() -> argparse.ArgumentParser:
    from warpgs import __version__

    p = argparse.ArgumentParser(
        prog="warpgs",
        description="Gaussian splatting with deferred reflection, in NVIDIA Warp (CPU and CUDA).",
    )
    p.add_argument("--version", action="version", version=f"warpgs {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    t = sub.add_parser("train", help="train a scene (with no DATA: the built-in reflective scene)",
                       description="Train Gaussians with deferred reflection on a dataset folder. Without DATA, "
                                   "the built-in reflective scene is generated into OUT/scene and trained.")  # fmt: skip
    t.add_argument("data", nargs="?", help="dataset folder (Blender / NeRF-synthetic format)")
    t.add_argument("--out", required=True, help="run directory (checkpoints, metrics.jsonl, summary.json)")
    t.add_argument("--device", choices=("cpu", "cuda"), help="default: cuda when available, else cpu")
    t.add_argument("--preset", choices=("synthetic", "real", "quick"), default=None,
                   help="synthetic: the full 61k schedule; real: the reference's real-scene schedule (97k, longer "
                        "propagation); quick: the same phases in 3k iterations (default: quick for the built-in "
                        "scene, synthetic otherwise)")
    t.add_argument("--iterations", type=int, help="total iterations; every phase boundary scales with it")
    t.add_argument("--reflection", choices=("auto", "on", "off"), default=None,
                   help="auto (default): drop reflection if discovery finds no reflective Gaussian; off: plain 3DGS")
    t.add_argument("--config", help="JSON file overriding config fields, e.g. {\"schedule\": {\"eval_every\": 500}}")
    t.add_argument("--resume", help="continue from a checkpoint file or a run directory (its newest checkpoint)")
    t.add_argument("--seed", type=int, default=None)
    t.add_argument("--background", choices=("white", "black"), default=None,
                   help="background the images are composited onto (default: white for Blender-format "
                        "datasets, black for real captures)")
    t.add_argument("--images", help="image folder of a real capture (e.g. images_4); default images")
    t.add_argument("--resolution", type=int, help="downscale images by K on load (intrinsics scaled to match)")
    t.add_argument("--mask-background", action="store_true",
                   help="composite training images onto the background with their masks (when the dataset has masks)")
    t.add_argument("--scope", help="sphere domain for real scenes: 'auto' or cx,cy,cz,r (Gaussians outside are kept "
                                   "out of normal propagation and their reflection is penalised)")
    t.add_argument("--builtin-size", type=int, default=None, help="image size of the generated built-in scene")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.add_argument("--init-ply", help="start from the Gaussians of a 3DGS PLY (ours or another tool's)")
    t.add_argument("--deterministic", action="store_true",
                   help="CUDA: run-to-run deterministic atomics (slower; for reproducing a run). CPU is always")
    scene_cmds.add_parsers(sub)
    prepare.add_parser(sub)
    view.add_parser(sub)
    return p


def _merge(base: dict, override: dict, where: str) -> dict:
    out = dict(base)
    for k, v in override.items():
        if k not in base:
            raise UserError(f"{where}: unknown config key {k!r}")
        out[k] = _merge(base[k], v, f"{where}.{k}") if isinstance(base[k], dict) and isinstance(v, dict) else v
    return out


def _config(args):
    from warpgs.config import TrainConfig, preset

    try:
        cfg = preset(args.preset, args.iterations)
    except ValueError as e:
        raise UserError(str(e)) from None
    if args.config:
        try:
            with open(args.config) as f:
                override = json.load(f)
        except OSError as e:
            raise UserError(f"{args.config}: cannot read config file ({e.strerror})") from None
        except ValueError as e:
            raise UserError(f"{args.config}: invalid JSON ({e})") from None
        if not isinstance(override, dict):
            raise UserError(f"{args.config}: the config must be a JSON object")
        try:
            cfg = TrainConfig.from_dict(_merge(cfg.to_dict(), override, args.config))
        except (TypeError, ValueError) as e:
            raise UserError(f"{args.config}: {e}") from None
    if args.reflection is not None:
        cfg.reflection.mode = args.reflection
    if args.seed is not None:
        cfg.seed = args.seed
    return cfg


def _check_writable(out: str):
    probe_dir = out if os.path.isdir(out) else os.path.dirname(os.path.abspath(out)) or "."
    if os.path.exists(out) and not os.path.isdir(out):
        raise UserError(f"--out {out}: exists and is not a directory")
    while not os.path.isdir(probe_dir):
        probe_dir = os.path.dirname(probe_dir)
    if not os.access(probe_dir, os.W_OK | os.X_OK):
        raise UserError(f"--out {out}: not writable")


def cmd_train(args) -> int:
    from warpgs._warp import resolve_device
    from warpgs.checkpoint import CheckpointError
    from warpgs.data_tools.loaders import detect_format, load_dataset
    from warpgs.dataset import DatasetError
    from warpgs.runner import CheckpointWriteError, train
    from warpgs.train import TrainingDiverged

    builtin = args.data is None
    if args.preset is None:
        args.preset = "quick" if builtin else "synthetic"
    cfg = _config(args)
    _check_writable(args.out)
    if args.deterministic:
        from warpgs._warp import set_deterministic

        set_deterministic(True)
    if args.device == "cuda":
        import warp as wp

        resolve_device(None)
        if not wp.is_cuda_available():
            raise UserError("--device cuda: no CUDA device is available")
    device = resolve_device(args.device)
    print(f"warpgs: training on {device} ({'CUDA' if device.is_cuda else 'CPU'})"
          + ("" if args.device else " -- the default: CUDA when available, else CPU"), file=sys.stderr)  # fmt: skip
    if builtin:
        from warpgs.data_tools.synthetic import generate

        data_dir = os.path.join(args.out, "scene")
        if not os.path.isfile(os.path.join(data_dir, "transforms_train.json")):
            size = args.builtin_size or 96
            print(f"warpgs: generating the built-in reflective scene ({size}x{size}) into {data_dir}", file=sys.stderr)
            tmp_dir = f"{data_dir}.tmp-{os.getpid()}"  # generated aside, then renamed: never half a scene
            shutil.rmtree(tmp_dir, ignore_errors=True)
            generate(tmp_dir, scene="reflective", width=size, height=size, seed=cfg.seed)
            shutil.rmtree(data_dir, ignore_errors=True)
            os.replace(tmp_dir, data_dir)
        args.data = data_dir
    if not os.path.isdir(args.data):
        raise UserError(f"{args.data}: no such dataset folder")
    opts = {} if args.background is None else {"background": args.background}
    if args.images is not None:
        opts["images"] = args.images
    if args.resolution is not None:
        if args.resolution < 1:
            raise UserError("--resolution must be a positive integer")
        opts["resolution"] = args.resolution
    try:
        if detect_format(args.data) in FRUSTUM_INIT_FORMATS:
            opts["init_points"] = cfg.init.random_points  # formats without points: sample this many
        dataset = load_dataset(args.data, **opts)
        if args.mask_background:
            dataset.composite_masks()
        if args.scope is not None:
            _apply_scope(args.scope, dataset, cfg)
    except TypeError as e:  # an option the detected format does not take
        raise UserError(f"{args.data}: {e}") from None
    except (DatasetError, ValueError) as e:
        raise UserError(str(e)) from None
    if dataset.points is not None and len(dataset.points) > cfg.densify.max_gaussians:
        raise UserError(f"{args.data}: the point cloud has {len(dataset.points)} points, more than the "
                        f"{cfg.densify.max_gaussians} Gaussians allowed (densify.max_gaussians)")
    init_params = None
    if args.init_ply:
        from warpgs.data_tools.ply import PlyError, read_ply

        try:
            init_params, _env, _act = read_ply(args.init_ply)
        except (PlyError, OSError) as e:
            raise UserError(str(e)) from None
    os.makedirs(args.out, exist_ok=True)
    try:
        summary = train(dataset, cfg, args.out, device, resume=args.resume, progress=not args.no_progress,
                        init_params=init_params)  # fmt: skip
    except CheckpointError as e:
        raise UserError(str(e)) from None
    except KeyboardInterrupt:
        print(f"warpgs: interrupted; checkpoint saved in {os.path.join(args.out, 'checkpoints')}", file=sys.stderr)
        return 130
    except CheckpointWriteError as e:
        print(f"warpgs: error: {e}", file=sys.stderr)
        return 1
    except TrainingDiverged as e:
        print(f"warpgs: error: {e} (in {os.path.join(args.out, 'checkpoints')})", file=sys.stderr)
        return 1
    _print_summary(summary)
    return 0


def _apply_scope(text: str, dataset, cfg):
    from warpgs.scope import estimate_scope, parse_scope, validate_scope

    parsed = parse_scope(text)
    center, radius = estimate_scope(dataset) if parsed is None else parsed
    validate_scope(dataset, center, radius)
    cfg.scope.center = [float(x) for x in center]
    cfg.scope.radius = float(radius)
    print(f"warpgs: scope centre {[round(x, 4) for x in cfg.scope.center]} radius {radius:.4g}"
          + (" (estimated: --scope auto)" if parsed is None else ""), file=sys.stderr)  # fmt: skip


def _print_summary(s: dict):
    test = s.get("test") or {}
    lines = [
        f"iterations      {s['iterations']}",
        f"train time      {s['train_seconds']:.1f} s",
        f"gaussians       {s['num_gaussians']}",
        f"reflection      {'on' if s['reflection_active'] else 'off'} ({s['reflective_gaussians']} with r > 0.1)",
        f"test PSNR/SSIM  {test.get('psnr', float('nan')):.2f} dB / {test.get('ssim', float('nan')):.4f}",
        "phases          " + ", ".join(f"{p['phase']}@{p['start']}" for p in s["phase_history"]),
        f"checkpoint      {s['checkpoint']}",
    ]
    print("\n".join(lines))


COMMANDS = {"train": cmd_train, **scene_cmds.COMMANDS, **prepare.COMMANDS, **view.COMMANDS}


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    try:
        return COMMANDS[args.command](args)
    except UserError as e:
        return _fail(str(e))


if __name__ == "__main__":
    sys.exit(main())
