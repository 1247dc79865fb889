"""Full training checkpoints: one ``.npz`` per save, written atomically (temp file + rename).

A checkpoint holds everything needed to continue exactly: parameters, Adam moments and step counts, the env
map, phase, iteration, densification statistics, termination counters, RNG state, config, elapsed training
time and the dataset fingerprint. Scalars and nested state travel as one JSON document (``meta``), arrays
under their own keys.
"""

from __future__ import annotations

import glob
import json
import os
import re
import zipfile

import numpy as np

from .atomic import atomic_open

FORMAT_VERSION = 1
NAME_RE = re.compile(r"^ckpt_(\d{8})\.npz$")


class CheckpointError(ValueError):
    """A checkpoint that cannot be used (missing, corrupt, incompatible)."""


def checkpoint_name(iteration: int) -> str:
    return f"ckpt_{iteration:08d}.npz"


def save(path: str, meta: dict, arrays: dict) -> str:
    """Write ``meta`` (JSON-able) and ``arrays`` (name -> numpy) to ``path`` atomically; the previous file of
    that name survives a crash mid-write."""
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    payload = dict(arrays)
    payload["meta"] = np.frombuffer(json.dumps(dict(meta, format_version=FORMAT_VERSION)).encode(), dtype=np.uint8)
    with atomic_open(path, binary=True, fsync=True, prefix=".ckpt_") as f:
        np.savez(f, **payload)
    return path


def load(path: str) -> tuple[dict, dict]:
    """(meta, arrays) of a checkpoint file; :class:`CheckpointError` if unreadable or of another format."""
    if not os.path.isfile(path):
        raise CheckpointError(f"{path}: no such checkpoint")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        raise CheckpointError(f"{path}: not a readable warpgs checkpoint ({type(e).__name__})") from None
    if "meta" not in arrays:
        raise CheckpointError(f"{path}: not a warpgs checkpoint (no metadata)")
    try:
        meta = json.loads(arrays.pop("meta").tobytes().decode())
    except ValueError:
        raise CheckpointError(f"{path}: corrupt checkpoint metadata") from None
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        raise CheckpointError(f"{path}: checkpoint format {version} is not supported (this warpgs reads "
                              f"format {FORMAT_VERSION})")  # fmt: skip
    _drop_deferred_blend(meta, path)
    return meta, arrays


def _drop_deferred_blend(meta: dict, path: str) -> None:
    """Older checkpoints record the deferred pass's blend (top level and in the config's ``reflection``): the
    paper's, ``reference``, is the only one warpgs renders, so that key is dropped and any other value refused."""
    config = meta.get("config")
    for where in (meta, config.get("reflection") if isinstance(config, dict) else None):
        blend = where.pop("deferred_blend", "reference") if isinstance(where, dict) else "reference"
        if blend != "reference":
            raise CheckpointError(f"{path}: trained with the deferred blend {blend!r}; warpgs renders the paper's "
                                  f"blend ('reference') only")  # fmt: skip


def resolve(path: str) -> str:
    """A checkpoint file is itself; a directory (a run directory or its ``checkpoints/``) means its newest
    complete checkpoint."""
    if os.path.isfile(path):
        return path
    if not os.path.isdir(path):
        raise CheckpointError(f"{path}: no such checkpoint file or run directory")
    for d in (os.path.join(path, "checkpoints"), path):
        names = sorted(n for n in (os.path.basename(p) for p in glob.glob(os.path.join(d, "ckpt_*.npz")))
                       if NAME_RE.match(n))  # fmt: skip
        if names:
            return os.path.join(d, names[-1])
    raise CheckpointError(f"{path}: no checkpoint in this directory")


def remove_stale_temps(directory: str) -> None:
    """Delete temp files a killed process left mid-write (they never carry a checkpoint's final name)."""
    for p in glob.glob(os.path.join(directory, ".ckpt_*.tmp")):
        try:
            os.remove(p)
        except OSError:
            pass
