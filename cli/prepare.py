"""``warpgs prepare PHOTOS --out DATASET``: structure from motion (:mod:`warpgs.data_tools.sfm`)."""

from __future__ import annotations

import argparse
import sys

from .errors import UserError


def add_parser(sub, formatter=None):
    from warpgs.data_tools.sfm import CAMERA_MODELS, MATCHERS, PrepareOptions

    d = PrepareOptions()
    p = sub.add_parser("prepare", formatter_class=formatter or argparse.HelpFormatter, help="photos -> a COLMAP dataset (SIFT, matching, mapping, undistortion)",
                       description="Run structure from motion (COLMAP, through pycolmap) on a folder of photos and "
                                   "write a COLMAP dataset that 'warpgs train' reads: images/, sparse/0 (PINHOLE "
                                   "cameras), optional masks/ and downscaled images_K/.")  # fmt: skip
    p.add_argument("photos", metavar="PHOTOS", help="folder of photos (.jpg, .png, .tif, .bmp)")
    p.add_argument("--out", required=True, metavar="DATASET", help="new (or empty) dataset folder")
    p.add_argument("--matcher", choices=MATCHERS, default=d.matcher,
                   help="exhaustive: every pair (up to a few hundred photos); sequential: neighbours in name order "
                        "(video frames)")  # fmt: skip
    p.add_argument("--overlap", type=int, default=d.sequential_overlap, help="sequential matcher: neighbours a photo "
                                                                            "is matched with")  # fmt: skip
    p.add_argument("--camera-model", choices=CAMERA_MODELS, default=d.camera_model,
                   help="lens model COLMAP fits before undistorting (default: COLMAP's SIMPLE_RADIAL)")
    p.add_argument("--per-photo-camera", action="store_true",
                   help="one camera per photo (several cameras or zooms); default: all share one")
    p.add_argument("--masks", metavar="DIR", help="masks to carry along (same file stems; white = foreground)")
    p.add_argument("--resolution", metavar="K[,K...]",
                   help="also write copies downscaled by K: images_K (and masks_K), e.g. 2,4")
    p.add_argument("--max-image-size", type=int, default=d.max_image_size,
                   help="SIFT runs on photos downscaled to at most this many pixels a side")
    p.add_argument("--max-features", type=int, default=d.max_features, help="SIFT features per photo")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--verbose", action="store_true", help="COLMAP's own log on stderr")


def _resolutions(text: str | None) -> tuple[int, ...]:
    if not text:
        return ()
    try:
        ks = tuple(int(k) for k in text.split(","))
    except ValueError:
        ks = ()
    if not ks or any(k < 2 for k in ks):
        raise UserError(f"--resolution must be integers >= 2 (downscale factors), e.g. 2,4; got {text!r}")
    return tuple(sorted(set(ks)))


def cmd_prepare(args) -> int:
    from warpgs.data_tools.sfm import PrepareOptions, prepare
    from warpgs.dataset import DatasetError

    opts = PrepareOptions(matcher=args.matcher, camera_model=args.camera_model,
                          single_camera=not args.per_photo_camera, masks=args.masks,
                          resolutions=_resolutions(args.resolution), max_image_size=args.max_image_size,
                          max_features=args.max_features, sequential_overlap=args.overlap, seed=args.seed,
                          verbose=args.verbose)  # fmt: skip
    try:
        opts.validate()
        summary = prepare(args.photos, args.out, opts, progress=not args.no_progress)
    except (DatasetError, ValueError) as e:  # PrepareError is a DatasetError
        raise UserError(" ".join(str(e).split())) from None
    except KeyboardInterrupt:
        print(f"warpgs: interrupted; nothing written to {args.out}", file=sys.stderr)
        return 130
    print(f"warpgs: {summary.line()}")
    print(f"warpgs: wrote {args.out}; train it with: warpgs train {args.out} --out runs/NAME")
    return 0


COMMANDS = {"prepare": cmd_prepare}
