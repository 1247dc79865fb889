"""``warpgs view RUN_OR_PLY``: the browser viewer (:mod:`warpgs.viewer`) on a run, a checkpoint or a PLY."""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from .errors import UserError


def add_parser(sub, formatter=None):
    v = sub.add_parser("view", formatter_class=formatter or argparse.HelpFormatter, help="look at a trained scene in the browser: orbit, fly, switch maps, relight",
                       description="Serve a trained scene to a web browser (viser): orbit and fly the camera, show "
                                   "the final image or any map, relight it with an EXR. Needs the viewer extra: "
                                   "pip install 'warpgs[viewer]'.")  # fmt: skip
    v.add_argument("scene", metavar="RUN_OR_PLY", help="run directory, checkpoint file, or a 3DGS PLY")
    v.add_argument("--port", type=int, default=8080, help="port to serve on (taken: the next free one)")
    v.add_argument("--host", default="127.0.0.1", help="address to serve on (0.0.0.0: reachable from other machines)")
    v.add_argument("--device", choices=("cpu", "cuda"), help="default: cuda when available, else cpu")
    v.add_argument("--data", help="dataset folder for the start view and the training views (default: the one the "
                                  "run recorded, when it is there)")  # fmt: skip
    v.add_argument("--output", default="final", help="map shown first: final, base, normal, strength, reflection, "
                                                     "alpha or depth")  # fmt: skip
    v.add_argument("--max-size", type=int, default=1024, help="long side of the still image, px")
    v.add_argument("--moving-scale", type=float, default=0.33, help="resolution factor while the camera moves")
    v.add_argument("--envmap", help="start relit by this equirectangular panorama (.exr/.hdr)")
    v.add_argument("--exposure", type=float, default=1.0, help="scale for relighting panoramas before the LDR clip")
    v.add_argument("--up", help="world up x,y,z for scenes without cameras (a PLY; default 0,0,1)")


def load_scene(path: str, device):
    """A run directory or checkpoint (:func:`warpgs.load_run`), or a 3DGS PLY
    (:func:`warpgs.data_tools.ply.load_scene`: deferred with its env map, else colour only)."""
    from warpgs.checkpoint import CheckpointError
    from warpgs.data_tools.ply import PlyError
    from warpgs.data_tools.ply import load_scene as load_ply_scene
    from warpgs.scene_io import load_run

    try:
        if path.lower().endswith(".ply"):
            return load_ply_scene(path, device)
        return load_run(path, device)
    except (CheckpointError, PlyError, OSError, ValueError) as e:
        raise UserError(" ".join(str(e).split())) from None


def dataset_cameras(scene, data: str | None = None):
    """The training cameras of ``data`` (default: the dataset the run recorded, when it is there) and where they
    look, or (None, None) without one."""
    from warpgs.data_tools.loaders import load_dataset
    from warpgs.dataset import DatasetError
    from warpgs.sphere_domain import estimate_scope

    folder = data or scene.meta.get("dataset_source") or ""
    if not folder or not os.path.isdir(folder):
        if data:
            raise UserError(f"--data {data}: no such dataset folder")
        return None, None
    try:
        ds = load_dataset(folder, background=tuple(float(x) for x in scene.background))
    except (DatasetError, TypeError, ValueError) as e:
        if data:
            raise UserError(str(e)) from None
        print(f"warpgs: note: cannot read the run's dataset ({' '.join(str(e).split())}); starting from a view of "
              "the Gaussians", file=sys.stderr)  # fmt: skip
        return None, None
    return [v.camera for v in ds.train], estimate_scope(ds)[0]


def _up(text: str | None) -> np.ndarray:
    if text is None:
        return np.array([0.0, 0.0, 1.0])
    try:
        up = np.array([float(x) for x in text.split(",")])
    except ValueError:
        up = np.zeros(0)
    if up.shape != (3,) or not np.all(np.isfinite(up)) or np.linalg.norm(up) == 0:
        raise UserError(f"--up must be three numbers x,y,z, not all zero, got {text!r}")
    return up / np.linalg.norm(up)


def cmd_view(args) -> int:
    from warpgs._warp import resolve_device
    from warpgs.data_tools.exr import ImageReadError
    from warpgs.viewer import OUTPUTS, Viewer, ViewerError, ViewerOptions, start_view_from_cameras, \
        start_view_from_gaussians  # fmt: skip

    from .scene_cmds import relight_envmap

    if args.output not in OUTPUTS.values():
        raise UserError(f"--output must be one of {', '.join(OUTPUTS.values())}, got {args.output!r}")
    if args.max_size < 64:
        raise UserError("--max-size must be at least 64")
    if not 0.0 < args.moving_scale <= 1.0:
        raise UserError("--moving-scale must be in (0, 1]")
    if not 0 <= args.port <= 65535:
        raise UserError(f"--port must be 0-65535, got {args.port}")
    up = _up(args.up)
    if args.device == "cuda":
        import warp as wp

        resolve_device(None)
        if not wp.is_cuda_available():
            raise UserError("--device cuda: no CUDA device is available")
    device = resolve_device(args.device)
    scene = load_scene(args.scene, device)
    cams, target = dataset_cameras(scene, args.data)
    start = start_view_from_cameras(cams, target) if cams else start_view_from_gaussians(
        scene.gaussians.means.numpy(), up)  # fmt: skip

    def load_envmap(path, exposure):
        if not os.path.isfile(path):
            raise OSError(f"{path}: no such file")
        return relight_envmap(scene, path, exposure)

    opts = ViewerOptions(host=args.host, port=args.port, max_size=args.max_size, moving_scale=args.moving_scale,
                         output=args.output, exposure=args.exposure)  # fmt: skip
    try:
        viewer = Viewer(scene, opts, start, views=cams, load_envmap=load_envmap)
    except ValueError as e:
        raise UserError(f"--output: {e}") from None
    if args.envmap:
        try:
            viewer.relight(load_envmap(args.envmap, args.exposure), os.path.basename(args.envmap))
        except (ImageReadError, OSError) as e:
            raise UserError(str(e)) from None
    try:
        url = viewer.start()
    except ViewerError as e:
        raise UserError(str(e)) from None
    print(f"warpgs: viewing {args.scene} ({scene.gaussians.count} Gaussians, {device}) at {url}  (Ctrl-C stops)",
          flush=True)  # fmt: skip
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        print("warpgs: viewer stopped", file=sys.stderr)
    finally:
        viewer.stop()
    return 0


COMMANDS = {"view": cmd_view}
