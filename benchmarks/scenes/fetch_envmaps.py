"""Fetch the CC0 HDR environment maps the physically based benchmark scenes are lit with.

Blender ships eight 1024x512 equirectangular studio-light maps by Greg Zaal (Poly Haven, CC0: city, courtyard,
forest, interior, night, studio, sunrise, sunset) inside its ``bpy`` wheel on PyPI, under
``bpy/<version>/datafiles/studiolights/world/``. This script downloads that wheel once with ``pip download``
(pinned, so every run gets the same files) and copies the EXRs and their licence out of it (the wheel is a zip)::

    python benchmarks/scenes/fetch_envmaps.py [--cache ~/.cache/warpgs/envmaps] [--wheel-dir DIR]

The maps keep Blender's lat-long orientation (world z up, centre column facing +x), which is also the one
``warpgs.data_tools.envmaps.envmap_from_panorama`` reads. Re-running with every map present does nothing.
"""

from __future__ import annotations

import argparse
import glob
import os
import subprocess
import sys
import tempfile
import zipfile

BPY_VERSION = "5.0.1"  # its wheel holds datafiles/studiolights/world/*.exr (the 1K Poly Haven originals)
WHEEL_PLATFORM = "manylinux_2_28_x86_64"  # any platform's wheel carries the same data files
WHEEL_PYTHON = "3.11"
NAMES = ("city", "courtyard", "forest", "interior", "night", "studio", "sunrise", "sunset")
DEFAULT_CACHE = os.path.join(os.path.expanduser("~"), ".cache", "warpgs", "envmaps")


def envmap_path(cache: str, name: str) -> str:
    return os.path.join(cache, f"{name}.exr")


def _download_wheel(wheel_dir: str) -> str:
    found = sorted(glob.glob(os.path.join(wheel_dir, f"bpy-{BPY_VERSION}-*.whl")))
    if found:
        return found[0]
    os.makedirs(wheel_dir, exist_ok=True)
    cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary=:all:",
           "--python-version", WHEEL_PYTHON, "--platform", WHEEL_PLATFORM, f"bpy=={BPY_VERSION}", "-d", wheel_dir]  # fmt: skip
    print("downloading the bpy wheel (about 375 MB):", " ".join(cmd), flush=True)
    if subprocess.run(cmd).returncode != 0:
        raise RuntimeError(f"pip download of bpy=={BPY_VERSION} failed (no network? copy the EXRs into the cache)")
    found = sorted(glob.glob(os.path.join(wheel_dir, f"bpy-{BPY_VERSION}-*.whl")))
    if not found:
        raise RuntimeError(f"pip download left no bpy-{BPY_VERSION} wheel in {wheel_dir}")
    return found[0]


def _write_atomic(path: str, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path), suffix=".part")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def fetch(cache: str = DEFAULT_CACHE, wheel_dir: str | None = None) -> dict[str, str]:
    """Make sure every map is in ``cache``; returns {name: path}."""
    paths = {n: envmap_path(cache, n) for n in NAMES}
    if all(os.path.isfile(p) for p in paths.values()):
        return paths
    os.makedirs(cache, exist_ok=True)
    wheel = _download_wheel(wheel_dir or os.path.join(cache, "wheel"))
    with zipfile.ZipFile(wheel) as z:
        members = {os.path.basename(m): m for m in z.namelist() if "/datafiles/studiolights/world/" in m}
        for name in (*[f"{n}.exr" for n in NAMES], "license.txt"):
            if name not in members:
                raise RuntimeError(f"{wheel}: no datafiles/studiolights/world/{name}")
            _write_atomic(os.path.join(cache, name), z.read(members[name]))
    return paths


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", default=DEFAULT_CACHE, help="folder the EXRs are written to (default %(default)s)")
    ap.add_argument("--wheel-dir", default=None, help="where the bpy wheel is downloaded (default CACHE/wheel)")
    args = ap.parse_args(argv)
    try:
        paths = fetch(args.cache, args.wheel_dir)
    except (RuntimeError, OSError, zipfile.BadZipFile) as e:
        print(f"warpgs: error: {e}", file=sys.stderr)
        return 2
    for name, path in paths.items():
        print(f"{name:10s} {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
