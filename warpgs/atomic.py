"""Atomic file writes: a temp file beside the target, renamed over it when complete, with the permissions a
plain ``open()`` would give (0o666 less the umask; ``mkstemp`` alone leaves 0600). A crash or an error
mid-write leaves the previous file (or none) and no temp file."""

from __future__ import annotations

import contextlib
import os
import tempfile


def file_mode() -> int:
    """0o666 less the process umask. Linux reports the umask in /proc (no race with threads); elsewhere it is
    read by setting it, so call it from the main thread there."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return 0o666 & ~int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    umask = os.umask(0o022)
    os.umask(umask)
    return 0o666 & ~umask


@contextlib.contextmanager
def atomic_path(path: str, suffix: str = ".tmp", mode: int | None = None, prefix: str = ".tmp_"):
    """Yield a temp path in ``path``'s folder for a writer that takes a file name (OpenCV, OpenEXR,
    matplotlib); on success it gets ``mode`` (default :func:`file_mode`) and replaces ``path``. The suffix keeps
    the extension writers pick their format by; ``prefix`` names the temps a cleanup may look for."""
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=prefix, suffix=suffix, dir=directory)
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, file_mode() if mode is None else mode)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


@contextlib.contextmanager
def atomic_open(path: str, binary: bool = False, fsync: bool = False, suffix: str = ".tmp", prefix: str = ".tmp_"):
    """Yield a file object writing to a temp file that replaces ``path`` when the block completes.
    ``fsync``: flush it to the disk first (checkpoints, whose loss would cost hours)."""
    with atomic_path(path, suffix, prefix=prefix) as tmp:
        with open(tmp, "wb" if binary else "w") as f:
            yield f
            if fsync:
                f.flush()
                os.fsync(f.fileno())
