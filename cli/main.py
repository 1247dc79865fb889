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

from . import datasets, prepare, scene_cmds, view
from .errors import EXIT_USAGE, UserError

FORMATS_HELP = ("Blender / NeRF-synthetic (transforms_train.json), COLMAP (sparse/0), LLFF (poses_bounds.npy) or "
                "instant-ngp (transforms.json), detected from its files")  # fmt: skip


def _fail(msg: str) -> int:
    print(f"warpgs: error: {msg}", file=sys.stderr)
    return EXIT_USAGE


class HelpFormatter(argparse.HelpFormatter):
    """Shows an option's default after its help, where it has a meaningful one."""

    def _get_help_string(self, action):
        text = action.help or ""
        d = action.default
        if "%(default)" in text or "default" in text or d in (None, False, argparse.SUPPRESS) or not action.option_strings:
            return text
        return f"{text} (default: %(default)s)"


def build_parser() -> argparse.ArgumentParser:
    from warpgs import __version__

    p = argparse.ArgumentParser(
        prog="warpgs", formatter_class=HelpFormatter,
        description="Gaussian splatting with deferred reflection, in NVIDIA Warp (CPU and CUDA).",
    )  # fmt: skip
    p.add_argument("--version", action="version", version=f"warpgs {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    t = sub.add_parser("train", help="train a scene (with no DATA: the built-in reflective scene)",
                       formatter_class=HelpFormatter,
                       description="Train Gaussians with deferred reflection on a dataset folder. Without DATA, "
                                   "the built-in reflective scene is generated into OUT/scene and trained. Writes "
                                   "checkpoints, metrics.jsonl, curves.png and summary.json into OUT.")  # fmt: skip
    t.add_argument("data", nargs="?", help=f"dataset folder: {FORMATS_HELP}. Without it: the built-in reflective "
                                           "scene, or with --resume the run's own dataset")  # fmt: skip
    t.add_argument("--out", metavar="DIR", help="run directory (checkpoints, metrics.jsonl, curves.png, summary.json); required "
                                 "unless --resume names a run, whose directory it then defaults to")  # fmt: skip
    t.add_argument("--device", choices=("cpu", "cuda"), help="default: cuda when available, else cpu")
    t.add_argument("--preset", choices=("synthetic", "real", "quick"), default=None,
                   help="synthetic: the full 61k schedule; real: the reference's real-scene schedule (97k, longer "
                        "propagation); quick: the same phases in 3k iterations (default: quick for the built-in "
                        "scene, with --init-ply the one the PLY records, synthetic otherwise)")
    t.add_argument("--iterations", metavar="N", type=int,
                   help="total iterations; every phase boundary scales with it. With --resume: extend the run to N "
                        "(its phases stay where they were, the refinement goes on at its final learning rates); "
                        "with --init-ply: the length of the continuation")  # fmt: skip
    t.add_argument("--reflection", choices=("auto", "on", "off"), default=None,
                   help="auto (default): keep reflection only where the environment term explains the training "
                        "views better than view-independent colours can (decided once, early in discovery); "
                        "on: always; off: plain 3DGS")  # fmt: skip
    t.add_argument("--fresnel", metavar="K", type=float, default=None,
                   help="Fresnel strength, for glossy dielectric objects (paint, plastic, ceramics, clear coats): "
                        "the reflection grows toward grazing angles as Schlick's curve, in full where the strength "
                        "is at least K (0.1: +0.2 to +0.6 dB on clear coats and plastic, about even on gold and "
                        "mirrors, -0.3 on rough copper). Default 0: the paper's constant strength "
                        "(docs/performance.md)")  # fmt: skip
    t.add_argument("--config", metavar="FILE", action="append",
                   help="JSON file overriding config fields, e.g. {\"schedule\": {\"eval_every\": 500}}; "
                        "repeatable, a later file overriding an earlier one")
    t.add_argument("--resume", metavar="RUN", help="continue from a checkpoint file or a run directory (its newest checkpoint), "
                                    "on the dataset the run recorded unless DATA is given")  # fmt: skip
    t.add_argument("--seed", metavar="S", type=int, default=None,
                   help="random seed of the initialisation, view order, densification and the built-in scene "
                        "(default: the config's, 0)")  # fmt: skip
    t.add_argument("--background", choices=("white", "black"), default=None,
                   help="background the images are composited onto (default: white for Blender-format "
                        "datasets, black for real captures)")
    t.add_argument("--images", metavar="DIR", help="image folder of a real capture (e.g. images_4; default: images)")
    t.add_argument("--resolution", metavar="K", type=int, help="downscale images by K on load (intrinsics scaled to match)")
    t.add_argument("--mask-background", action="store_true",
                   help="composite training images onto the background with their masks (when the dataset has masks)")
    t.add_argument("--scope", metavar="SPEC", help="sphere domain for real scenes: 'auto' or cx,cy,cz,r (Gaussians outside are kept "
                                   "out of normal propagation and their reflection is penalised)")
    t.add_argument("--builtin-size", metavar="PX", type=int, default=None, help="image size of the generated built-in scene "
                                                                  "(default: 96)")  # fmt: skip
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.add_argument("--init-ply", metavar="FILE",
                   help="continue a trained 3DGS PLY (ours, with the env-map EXR beside it, or another tool's): "
                        "refinement only, at its SH degree and dilation, final learning rates, no densification "
                        "or opacity reset. Without an env map it refines as plain 3DGS; with --reflection on "
                        "such a PLY instead starts the whole schedule (bootstrap, discovery) from its Gaussians")  # fmt: skip
    t.add_argument("--deterministic", action="store_true",
                   help="CUDA: run-to-run deterministic atomics (slower; for reproducing a run). CPU runs are "
                        "always deterministic")  # fmt: skip
    scene_cmds.add_verbose(t)
    scene_cmds.add_parsers(sub, HelpFormatter)
    prepare.add_parser(sub, HelpFormatter)
    view.add_parser(sub, HelpFormatter)
    return p


def _config(args):
    from warpgs.config import RANGES, preset, validate, with_overrides

    try:
        cfg = preset(args.preset, args.iterations)
    except ValueError as e:
        raise UserError(str(e)) from None
    for file in args.config or []:  # in order: a later file overrides an earlier one
        try:
            with open(file) as f:
                override = json.load(f)
        except OSError as e:
            raise UserError(f"{file}: cannot read config file ({e.strerror})") from None
        except ValueError as e:
            raise UserError(f"{file}: invalid JSON ({e})") from None
        try:
            cfg = with_overrides(cfg, override)
        except (TypeError, ValueError) as e:
            raise UserError(f"{file}: {e}") from None
    if args.reflection is not None:
        cfg.reflection.mode = args.reflection
    if args.seed is not None:
        cfg.seed = args.seed
    if args.fresnel is not None:
        cfg.reflection.fresnel = args.fresnel
        try:
            validate(cfg)
        except ValueError:
            raise UserError(f"--fresnel {args.fresnel}: must be {RANGES['reflection', 'fresnel'][2]}") from None
    return cfg


def _check_writable(out: str):
    probe_dir = out if os.path.isdir(out) else os.path.dirname(os.path.abspath(out)) or "."
    if os.path.exists(out) and not os.path.isdir(out):
        raise UserError(f"--out {out}: exists and is not a directory")
    while not os.path.isdir(probe_dir):
        probe_dir = os.path.dirname(probe_dir)
    if not os.access(probe_dir, os.W_OK | os.X_OK):
        raise UserError(f"--out {out}: not writable")


def _resumed(args):
    """(checkpoint path, meta) of ``--resume``, read before anything is written; ``--out`` defaults to its run."""
    from warpgs import checkpoint as ckpt

    try:
        path = ckpt.resolve(args.resume)
        meta, _ = ckpt.load(path)
    except ckpt.CheckpointError as e:
        raise UserError(str(e)) from None
    if args.out is None:
        d = os.path.dirname(os.path.abspath(path))
        args.out = os.path.dirname(d) if os.path.basename(d) == "checkpoints" else d
    total, done = meta["config"]["schedule"]["total"], meta["iteration"]
    if args.iterations is not None and args.iterations < total:
        raise UserError(f"--iterations {args.iterations}: the run's schedule ends at {total} (it is at {done}); "
                        f"--resume extends a run, it cannot shorten it")  # fmt: skip
    if done >= (args.iterations or total):
        print(f"warpgs: note: the run is complete ({done} of {total} iterations); pass --iterations N (> {done}) "
              f"to extend its refinement", file=sys.stderr)  # fmt: skip
    ignored = [flag for flag, given in (("--config", args.config), ("--preset", args.preset),
                                        ("--init-ply", args.init_ply), ("--reflection", args.reflection),
                                        ("--seed", args.seed), ("--scope", args.scope), ("--fresnel", args.fresnel),
                                        ("--builtin-size", args.builtin_size)) if given is not None]  # fmt: skip
    if ignored:
        print(f"warpgs: note: {', '.join(ignored)} ignored: a resumed run continues with the config it started with",
              file=sys.stderr)  # fmt: skip
    args.init_ply = args.scope = None
    return path, meta


def _builtin_scene(out: str, size: int | None, seed: int) -> str:
    """The built-in reflective scene in OUT/scene, generated aside and renamed (never half a scene)."""
    from warpgs.data_tools.synthetic import generate

    data_dir = os.path.join(out, "scene")
    if not os.path.isfile(os.path.join(data_dir, "transforms_train.json")):
        size = size or 96
        print(f"warpgs: generating the built-in reflective scene ({size}x{size}) into {data_dir}", file=sys.stderr)
        tmp_dir = f"{data_dir}.tmp-{os.getpid()}"
        shutil.rmtree(tmp_dir, ignore_errors=True)
        generate(tmp_dir, scene="reflective", width=size, height=size, seed=seed)
        shutil.rmtree(data_dir, ignore_errors=True)
        os.replace(tmp_dir, data_dir)
    return data_dir


def _ply_preset(path: str | None) -> str | None:
    """The preset a PLY of ours was trained with (its final learning rates are the continuation's)."""
    from warpgs.config import PRESETS
    from warpgs.data_tools.ply import PlyError, read_header

    if path is None:
        return None
    try:
        preset = read_header(path).warpgs.get("preset")
    except (PlyError, OSError) as e:
        raise UserError(str(e)) from None
    return preset if preset in PRESETS else None


def _init_ply(path: str, cfg, device):
    """(cfg, params, env map, continuation) for ``--init-ply``: a continuation config for a trained model; with
    ``--reflection on`` and no env map in the PLY, the preset's whole schedule from its Gaussians."""
    from warpgs.continuation import continuation_config
    from warpgs.data_tools.ply import PlyError, load_ply, ply_settings, read_header

    try:
        header = read_header(path)
        gaussians, env = load_ply(path, device)
        st = ply_settings(header)
    except (PlyError, OSError) as e:
        raise UserError(f"{path}: {e}" if isinstance(e, PlyError) and path not in str(e) else str(e)) from None
    params = gaussians.to_numpy()
    if env is None and cfg.reflection.mode == "on":
        print(f"warpgs: {path} has no env map: --reflection on trains it through the whole schedule",
              file=sys.stderr)  # fmt: skip
        return cfg, params, None, False
    reflection = env is not None and cfg.reflection.mode != "off"
    degree = int(round(params["sh"].shape[1] ** 0.5)) - 1
    try:
        cfg = continuation_config(cfg, sh_degree=degree, reflection=reflection, eps2d=st["eps2d"],
                                  render_mode=st["render_mode"] if reflection else None,
                                  fresnel=st["fresnel"])  # fmt: skip
    except ValueError as e:
        raise UserError(f"{path}: cannot continue this PLY ({e})") from None
    kind = "with its env map" if reflection else "as plain 3DGS (no env map)" if env is None else "without reflection"
    print(f"warpgs: continuing {path} {kind}: refinement at SH degree {degree}, final learning rates, "
          f"no densification", file=sys.stderr)  # fmt: skip
    return cfg, params, env if reflection else None, True


def cmd_train(args) -> int:
    from warpgs.checkpoint import CheckpointError
    from warpgs.runner import CheckpointWriteError, run_training
    from warpgs.train import TrainingDiverged

    resumed = _resumed(args) if args.resume else None
    if args.out is None:
        raise UserError("--out is required (the run directory), unless --resume names a run to continue")
    builtin = args.data is None and resumed is None
    if args.preset is None:
        args.preset = _ply_preset(args.init_ply) or ("quick" if builtin else "synthetic")
    cfg = _config(args)
    _check_writable(args.out)
    if args.deterministic:
        from warpgs._warp import set_deterministic

        set_deterministic(True)
    device = scene_cmds.device_of(args)
    opts = datasets.options_from_args(args)
    if resumed is not None:
        opts = {**datasets.recorded_options(resumed[1]), **opts}
        if args.data is None:
            args.data = resumed[1].get("dataset_source") or ""
            if not os.path.isdir(args.data):
                raise UserError(f"the run's dataset {args.data or '(not recorded)'} is not there: pass DATA")
    print(f"warpgs: training on {device} ({'CUDA' if device.is_cuda else 'CPU'})"
          + ("" if args.device else " -- the default: CUDA when available, else CPU"), file=sys.stderr)  # fmt: skip
    if builtin:
        args.data = _builtin_scene(args.out, args.builtin_size, cfg.seed)
    dataset = datasets.load(os.path.abspath(args.data), opts, init_points=cfg.init.random_points)
    if args.scope is not None:
        try:
            _apply_scope(args.scope, dataset, cfg)
        except ValueError as e:
            raise UserError(str(e)) from None
    if dataset.points is not None and len(dataset.points) > cfg.densify.max_gaussians:
        raise UserError(f"{args.data}: the point cloud has {len(dataset.points)} points, more than the "
                        f"{cfg.densify.max_gaussians} Gaussians allowed (densify.max_gaussians)")
    init_params = init_env = None
    continuation = False
    if args.init_ply:
        cfg, init_params, init_env, continuation = _init_ply(args.init_ply, cfg, device)
    os.makedirs(args.out, exist_ok=True)
    try:
        summary = run_training(dataset, cfg, args.out, device, resume=resumed[0] if resumed else None,
                        progress=not args.no_progress, init_params=init_params, init_envmap=init_env,
                        continuation=continuation, extend_to=args.iterations if resumed else None)  # fmt: skip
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
    from warpgs.sphere_domain import estimate_scope, parse_scope, validate_scope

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
        *([f"decision        {s['reflection_decision']['reason']}"] if s.get("reflection_decision") else []),
        f"test PSNR/SSIM  {test.get('psnr', float('nan')):.2f} dB / {test.get('ssim', float('nan')):.4f}",
        "phases          " + ", ".join(f"{p['phase']}@{p['start']}" for p in s["phase_history"]),
        f"checkpoint      {s['checkpoint']}",
    ]
    print("\n".join(lines))


COMMANDS = {"train": cmd_train, **scene_cmds.COMMANDS, **prepare.COMMANDS, **view.COMMANDS}


def _new_dirs(path) -> list:
    """``path`` and those of its parents that do not exist yet (deepest first)."""
    out = []
    while path and not os.path.exists(path):
        out.append(path)
        parent = os.path.dirname(os.path.abspath(path))
        if parent == os.path.abspath(path):
            break
        path = parent
    return out


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    out = getattr(args, "out", None)
    created = _new_dirs(out) if out else []
    from warpgs.data_tools.exr import OpenEXRMissing

    try:
        return COMMANDS[args.command](args)
    except (UserError, OpenEXRMissing) as e:
        for d in created:  # an early error leaves no empty output folder behind
            try:
                os.rmdir(d)
            except OSError:
                break
        return _fail(str(e))


if __name__ == "__main__":
    sys.exit(main())
