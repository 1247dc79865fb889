"""Dataset format detection and dispatch: ``load_dataset(path)`` picks the loader from the folder's contents.

Formats, tried in order:

======== ====================================================== ==========================================
format   recognised by                                          loader
======== ====================================================== ==========================================
blender  ``transforms_train.json``                              :func:`warpgs.data_tools.blender.load_blender`
colmap   ``sparse/0/cameras.{bin,txt}`` or ``sparse/cameras.*``  :func:`warpgs.data_tools.colmap.load_colmap`
llff     ``poses_bounds.npy``                                   :func:`warpgs.data_tools.llff.load_llff`
ingp     ``transforms.json``                                    :func:`warpgs.data_tools.ingp.load_ingp`
======== ====================================================== ==========================================
"""

from __future__ import annotations

import os

from warpgs.dataset import Dataset, DatasetError


def _load_blender(path, **opts) -> Dataset:
    from .blender import load_blender

    return load_blender(path, **opts)


def _load_colmap(path, **opts) -> Dataset:
    from .colmap import load_colmap

    return load_colmap(path, **opts)


def _load_llff(path, **opts) -> Dataset:
    from .llff import load_llff

    return load_llff(path, **opts)


def _load_ingp(path, **opts) -> Dataset:
    from .ingp import load_ingp

    return load_ingp(path, **opts)


# (format name, files that identify it (any of them), loader)
_FORMATS = [
    ("blender", ("transforms_train.json",), _load_blender),
    ("colmap", ("sparse/0/cameras.bin", "sparse/0/cameras.txt", "sparse/cameras.bin", "sparse/cameras.txt"),
     _load_colmap),
    ("llff", ("poses_bounds.npy",), _load_llff),
    ("ingp", ("transforms.json",), _load_ingp),
]


def formats() -> list[str]:
    """The format names :func:`load_dataset` accepts."""
    return [name for name, _, _ in _FORMATS]


def detect_format(path) -> str:
    """The format of the dataset folder ``path`` (``"blender"``, ...). Raises :class:`DatasetError` naming the
    folder and listing what was looked for when no format matches."""
    root = os.fspath(path)
    if not os.path.isdir(root):
        raise DatasetError(f"{root}: no such folder" if not os.path.exists(root) else f"{root}: not a folder")
    for name, markers, _ in _FORMATS:
        if any(os.path.isfile(os.path.join(root, m)) for m in markers):
            return name
    looked = "; ".join(f"{' or '.join(markers)} ({name})" for name, markers, _ in _FORMATS)
    raise DatasetError(f"{root}: unknown dataset format, looked for {looked}")


def load_dataset(path, format: str | None = None, **opts) -> Dataset:
    """Load the dataset at ``path`` with the loader of its (detected, or given) ``format``. ``opts``
    (``background``, ``resolution``, ``splits``, ...) are passed to the loader unchanged."""
    fmt = detect_format(path) if format is None else format
    for name, _, loader in _FORMATS:
        if name == fmt:
            return loader(path, **opts)
    raise ValueError(f"unknown dataset format {fmt!r} (known: {', '.join(formats())})")
