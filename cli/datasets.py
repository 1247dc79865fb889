"""Loading a dataset the way a run loaded it: the options ``train`` was given (images folder, resolution,
background, masks) travel with the run as ``Dataset.load_options`` (in every checkpoint's ``dataset_options``),
so ``eval``, ``render`` and ``--resume`` read the same pixels; their own ``--images`` / ``--resolution``
override them."""

from __future__ import annotations

import os

from .errors import UserError

FRUSTUM_INIT_FORMATS = ("llff", "ingp")  # loaders that sample initial points themselves
OVERRIDABLE = ("images", "resolution")  # what eval / render may change (the same cameras at other pixels)


def options_from_args(args) -> dict:
    """The loading options given on the command line (only those given)."""
    opts = {}
    if getattr(args, "background", None) is not None:
        opts["background"] = args.background
    if getattr(args, "images", None) is not None:
        opts["images"] = args.images
    if getattr(args, "resolution", None) is not None:
        if args.resolution < 1:
            raise UserError("--resolution must be a positive integer")
        opts["resolution"] = args.resolution
    if getattr(args, "mask_background", False):
        opts["mask_background"] = True
    return opts


def load(path: str, opts: dict, init_points: int | None = None):
    """The dataset at ``path`` loaded with ``opts`` (see :func:`options_from_args`; ``background`` a name or an
    RGB triple), which it records as ``load_options`` with the background resolved."""
    from warpgs.data_tools.loaders import detect_format, load_dataset
    from warpgs.dataset import DatasetError

    if not os.path.isdir(path):
        raise UserError(f"{path}: no such dataset folder")
    kw = {k: v for k, v in opts.items() if k in ("background", "images", "resolution") and v is not None}
    if isinstance(kw.get("background"), list):
        kw["background"] = tuple(float(x) for x in kw["background"])
    try:
        if init_points is not None and detect_format(path) in FRUSTUM_INIT_FORMATS:
            kw["init_points"] = init_points  # formats without points: sample this many
        dataset = load_dataset(path, **kw)
        if opts.get("mask_background"):
            dataset.composite_masks()
    except TypeError as e:  # an option the detected format does not take
        raise UserError(f"{path}: {e}") from None
    except (DatasetError, ValueError) as e:
        raise UserError(str(e)) from None
    dataset.load_options = {**{k: v for k, v in opts.items() if k != "background"},
                            "background": [float(x) for x in dataset.background]}  # fmt: skip
    return dataset


def recorded_options(meta: dict) -> dict:
    """The loading options a checkpoint records (older ones only their background)."""
    opts = dict(meta.get("dataset_options") or {})
    if "background" not in opts and "background" in meta:
        opts["background"] = list(meta["background"])
    return opts
