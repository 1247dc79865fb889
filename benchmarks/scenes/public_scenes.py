"""Fetch-and-convert public scenes (data that is not ours) into datasets warpgs reads, with a fixed split.

``lego``: NeRF-synthetic ``lego`` (Mildenhall et al., ECCV 2020), from the ``lego/`` folder of
https://github.com/RongLiu-Leo/beta-splatting at commit 25d2db34dbacc77bd8619e449beb5db5ec1476a2, which
carries the original training split unchanged: 100 RGBA 800x800 PNGs ``train/r_<i>.png`` and
``transforms_train.json`` (camera_angle_x 0.6911112070083618). Only that split is used (it is what the public
copies reliably hold), divided so that every tool sees the same views, in the Blender layout:

* test  = every 8th training view: r_0, r_8, ..., r_96 (13 views), written to ``test/r_<i>.png``;
* train = the other 87 views, ``train/r_<i>.png`` (original names and camera matrices kept).

``fox``: instant-ngp's real capture with static lighting, ``data/nerf/fox`` of https://github.com/NVlabs/instant-ngp
at commit abe236ee00cf90cfca6e36e65c00435d5b21f50a (50 JPEGs 1080x1920 + ``transforms.json`` with OpenCV
distortion; NVIDIA Source Code License, research use). It is copied with the 17 frames whose image the
repository no longer holds dropped from ``transforms.json``: warpgs reads the instant-ngp format
(:mod:`warpgs.data_tools.ingp`), test = every 8th frame sorted by file name (``test_every=8``, the loader's
default), which other tools reproduce from the same rule.

Each output gets ``source.json``: the repository, commit, the git blob id of every file (a checksum) and the
split rule. Usage::

    python benchmarks/scenes/public_scenes.py lego --source /path/to/beta-splatting [--out /work/data/lego]
    python benchmarks/scenes/public_scenes.py fox --source /path/to/instant-ngp [--out /work/data/fox]

``--source`` is a clone of the repository (``git clone URL``), a bare git directory of it (read with
``git --git-dir DIR archive``), or an extracted scene folder. The output is written to ``OUT.tmp`` and renamed
when complete; an existing OUT is refused.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile

SCENES = {
    "lego": {"repository": "https://github.com/RongLiu-Leo/beta-splatting",
             "commit": "25d2db34dbacc77bd8619e449beb5db5ec1476a2", "subdir": "lego",
             "paths": ("transforms_train.json", "train"), "marker": "transforms_train.json"},
    "fox": {"repository": "https://github.com/NVlabs/instant-ngp",
            "commit": "abe236ee00cf90cfca6e36e65c00435d5b21f50a", "subdir": "data/nerf/fox",
            "paths": ("transforms.json", "images"), "marker": "transforms.json"},
}  # fmt: skip
HOLDOUT_EVERY = 8
LEGO_CAMERA_ANGLE_X = 0.6911112070083618
LEGO_VIEWS = 100


class SourceError(Exception):
    pass


def _git(git_dir: str, *args: str, binary: bool = False):
    r = subprocess.run(["git", "--git-dir", git_dir, *args], capture_output=True, check=False)
    if r.returncode != 0:
        raise SourceError(f"git --git-dir {git_dir} {' '.join(args)}: {r.stderr.decode(errors='replace').strip()}")
    return r.stdout if binary else r.stdout.decode()


def _git_dir(source: str) -> str | None:
    for cand in (source, os.path.join(source, ".git")):
        if os.path.isfile(os.path.join(cand, "HEAD")) and os.path.isdir(os.path.join(cand, "objects")):
            return cand
    return None


def read_source(scene: str, source: str, commit: str, staging: str) -> tuple[str, dict, str]:
    """The scene's folder (under ``staging`` when read from git), {relative path: git blob id}, origin."""
    s = SCENES[scene]
    git_dir = _git_dir(source)
    if git_dir is None:
        for folder in (source, os.path.join(source, s["subdir"])):
            if os.path.isfile(os.path.join(folder, s["marker"])):
                return folder, {}, os.path.abspath(folder)
        raise SourceError(f"{source}: neither a git repository nor a folder with {s['marker']} (or {s['subdir']}/)")
    try:
        _git(git_dir, "cat-file", "-e", f"{commit}^{{commit}}")
    except SourceError:
        raise SourceError(f"{git_dir}: commit {commit} not found (fetch {s['repository']} first)") from None
    paths = [f"{s['subdir']}/{p}" for p in s["paths"]]
    blobs = {}
    for line in _git(git_dir, "ls-tree", "-r", commit, *paths).splitlines():
        meta, path = line.split("\t", 1)
        blobs[path[len(s["subdir"]) + 1:]] = meta.split()[2]
    if not blobs:
        raise SourceError(f"{git_dir}: no {s['subdir']}/ at {commit}")
    with tarfile.open(fileobj=io.BytesIO(_git(git_dir, "archive", "--format=tar", commit, *paths, binary=True))) as t:
        t.extractall(staging, filter="data")
    return os.path.join(staging, s["subdir"]), blobs, f"{s['repository']} @ {commit}"


def _write_json(path: str, obj) -> None:
    with open(path, "w") as f:
        json.dump(obj, f, indent=2)
        f.write("\n")


def _lego(folder: str, blobs: dict, tmp: str) -> dict:
    with open(os.path.join(folder, "transforms_train.json")) as f:
        meta = json.load(f)
    frames = meta.get("frames", [])
    if len(frames) != LEGO_VIEWS or abs(meta.get("camera_angle_x", 0) - LEGO_CAMERA_ANGLE_X) > 1e-9:
        raise SourceError(f"{folder}: expected NeRF-synthetic lego ({LEGO_VIEWS} frames, camera_angle_x "
                          f"{LEGO_CAMERA_ANGLE_X}), got {len(frames)} frames")  # fmt: skip
    split, files = {"train": [], "test": []}, {}
    for which in split:
        os.makedirs(os.path.join(tmp, which))
    for fr in frames:
        name = os.path.basename(fr["file_path"])  # r_<i>
        which = "test" if int(name.split("_")[1]) % HOLDOUT_EVERY == 0 else "train"
        src = os.path.join(folder, "train", name + ".png")
        if not os.path.isfile(src):
            raise SourceError(f"{src}: missing")
        shutil.copyfile(src, os.path.join(tmp, which, name + ".png"))
        split[which].append(dict(fr, file_path=f"./{which}/{name}"))
        files[f"{which}/{name}.png"] = {"from": f"train/{name}.png", "git_blob": blobs.get(f"train/{name}.png")}
    for which, fr in split.items():
        _write_json(os.path.join(tmp, f"transforms_{which}.json"), {"camera_angle_x": meta["camera_angle_x"], "frames": fr})
    return {"dataset": "NeRF-synthetic lego (Mildenhall et al., ECCV 2020), training split", "format": "blender",
            "split": f"test = training views r_i with i % {HOLDOUT_EVERY} == 0, train = the others",
            "n_train": len(split["train"]), "n_test": len(split["test"]), "files": files}  # fmt: skip


def _fox(folder: str, blobs: dict, tmp: str) -> dict:
    with open(os.path.join(folder, "transforms.json")) as f:
        meta = json.load(f)
    # the repository thinned its images (commit 3aeb1cf) but kept every frame in transforms.json
    frames = [fr for fr in meta.get("frames", []) if os.path.isfile(os.path.join(folder, fr["file_path"]))]
    dropped = len(meta.get("frames", [])) - len(frames)
    if not frames:
        raise SourceError(f"{folder}: no frame of transforms.json has its image")
    _write_json(os.path.join(tmp, "transforms.json"), dict(meta, frames=frames))
    os.makedirs(os.path.join(tmp, "images"))
    for fr in frames:
        shutil.copyfile(os.path.join(folder, fr["file_path"]), os.path.join(tmp, fr["file_path"]))
    n_test = len(range(0, len(frames), HOLDOUT_EVERY))
    return {"dataset": "instant-ngp fox (NVlabs/instant-ngp data/nerf/fox), a real capture, static lighting",
            "format": "instant-ngp transforms.json (OpenCV radial-tangential distortion)",
            "license": "NVIDIA Source Code License (instant-ngp's LICENSE.txt): research use",
            "frames_without_image_dropped": dropped,
            "split": f"test = every {HOLDOUT_EVERY}th frame sorted by file path (warpgs test_every={HOLDOUT_EVERY})",
            "n_train": len(frames) - n_test, "n_test": n_test,
            "files": {k: {"git_blob": v} for k, v in sorted(blobs.items())}}  # fmt: skip


def convert(scene: str, source: str, out: str, commit: str | None = None) -> str:
    s = SCENES[scene]
    commit = commit or s["commit"]
    if os.path.exists(out):
        raise SourceError(f"{out} exists: remove it first")
    tmp = out + ".tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    os.makedirs(tmp)
    with tempfile.TemporaryDirectory(dir=os.path.dirname(os.path.abspath(out))) as staging:
        folder, blobs, origin = read_source(scene, source, commit, staging)
        info = (_lego if scene == "lego" else _fox)(folder, blobs, tmp)
    _write_json(os.path.join(tmp, "source.json"), {"scene": scene, "origin": origin, "repository": s["repository"],
                                                   "commit": commit, **info})  # fmt: skip
    os.replace(tmp, out)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", choices=sorted(SCENES))
    ap.add_argument("--source", required=True, help="clone, bare git dir or extracted scene folder (see above)")
    ap.add_argument("--out", default=None, help="output dataset folder (default /work/data/<scene>)")
    ap.add_argument("--commit", default=None, help="commit to read from a git source (default: the documented one)")
    args = ap.parse_args(argv)
    try:
        out = convert(args.scene, args.source, args.out or f"/work/data/{args.scene}", args.commit)
    except (SourceError, OSError, ValueError) as e:
        print(f"warpgs: error: {e}", file=sys.stderr)
        return 2
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
