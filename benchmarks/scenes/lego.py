"""Convert NeRF-synthetic ``lego`` (public data, not ours) into a warpgs Blender-layout dataset with a held-out split.

Source: the ``lego/`` folder of https://github.com/RongLiu-Leo/beta-splatting at commit
25d2db34dbacc77bd8619e449beb5db5ec1476a2, which carries the original NeRF-synthetic (Mildenhall et al. 2020)
lego training split unchanged: 100 RGBA 800x800 PNGs ``train/r_<i>.png`` and ``transforms_train.json``
(camera_angle_x 0.6911112070083618). Only the training split is used, because that is what the public copies
reliably hold; it is divided so that every tool sees the same split:

* test  = every 8th training view: r_0, r_8, ..., r_96 (13 views), written to ``test/r_<i>.png``;
* train = the other 87 views, ``train/r_<i>.png`` (original names and camera matrices kept).

``transforms_{train,test}.json`` keep the original frames (file_path pointing at the copied image) and
``camera_angle_x``; ``source.json`` records the repository, commit, the git blob id of every image (a checksum)
and the split rule. Usage::

    python benchmarks/scenes/lego.py --source /path/to/beta-splatting[.git] [--out /work/data/lego]

``--source`` is a clone of that repository (``git clone https://github.com/RongLiu-Leo/beta-splatting``), a bare
git directory of it (read with ``git --git-dir DIR archive``), or any folder that holds ``transforms_train.json`` and
``train/`` (an extracted NeRF-synthetic ``lego``). The output is written to ``OUT.tmp`` and renamed when complete.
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

REPO_URL = "https://github.com/RongLiu-Leo/beta-splatting"
COMMIT = "25d2db34dbacc77bd8619e449beb5db5ec1476a2"
SUBDIR = "lego"
HOLDOUT_EVERY = 8
CAMERA_ANGLE_X = 0.6911112070083618
N_VIEWS = 100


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


def read_source(source: str, commit: str, staging: str) -> tuple[str, dict, str]:
    """Put the scene's ``transforms_train.json`` and ``train/`` under ``staging``; returns (folder, blob ids, origin)."""
    git_dir = _git_dir(source)
    if git_dir is None:
        folder = source if os.path.isfile(os.path.join(source, "transforms_train.json")) else os.path.join(source, SUBDIR)
        if not os.path.isfile(os.path.join(folder, "transforms_train.json")):
            raise SourceError(f"{source}: neither a git repository nor a folder with transforms_train.json (or {SUBDIR}/)")
        return folder, {}, os.path.abspath(folder)
    try:
        _git(git_dir, "cat-file", "-e", f"{commit}^{{commit}}")
    except SourceError:
        raise SourceError(f"{git_dir}: commit {commit} not found (fetch {REPO_URL} first)") from None
    listing = _git(git_dir, "ls-tree", "-r", commit, f"{SUBDIR}/train/", f"{SUBDIR}/transforms_train.json")
    blobs = {}
    for line in listing.splitlines():
        meta, path = line.split("\t", 1)
        blobs[path[len(SUBDIR) + 1:]] = meta.split()[2]
    tar = _git(git_dir, "archive", "--format=tar", commit, f"{SUBDIR}/transforms_train.json", f"{SUBDIR}/train",
               binary=True)  # fmt: skip
    with tarfile.open(fileobj=io.BytesIO(tar)) as t:
        t.extractall(staging, filter="data")
    return os.path.join(staging, SUBDIR), blobs, f"{REPO_URL} @ {commit}"


def convert(source: str, out: str, commit: str = COMMIT) -> str:
    if os.path.isdir(out):
        raise SourceError(f"{out} exists: remove it first")
    tmp = out + ".tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    os.makedirs(os.path.join(tmp, "train"))
    os.makedirs(os.path.join(tmp, "test"))
    with tempfile.TemporaryDirectory(dir=os.path.dirname(os.path.abspath(out))) as staging:
        folder, blobs, origin = read_source(source, commit, staging)
        with open(os.path.join(folder, "transforms_train.json")) as f:
            meta = json.load(f)
        frames = meta.get("frames", [])
        if len(frames) != N_VIEWS or abs(meta.get("camera_angle_x", 0) - CAMERA_ANGLE_X) > 1e-9:
            raise SourceError(f"{folder}: expected NeRF-synthetic lego ({N_VIEWS} frames, camera_angle_x "
                              f"{CAMERA_ANGLE_X}), got {len(frames)} frames")  # fmt: skip
        split = {"train": [], "test": []}
        images = {}
        for fr in frames:
            name = os.path.basename(fr["file_path"])  # r_<i>
            index = int(name.split("_")[1])
            which = "test" if index % HOLDOUT_EVERY == 0 else "train"
            src = os.path.join(folder, "train", name + ".png")
            if not os.path.isfile(src):
                raise SourceError(f"{src}: missing")
            shutil.copyfile(src, os.path.join(tmp, which, name + ".png"))
            split[which].append(dict(fr, file_path=f"./{which}/{name}"))
            images[f"{which}/{name}.png"] = {"from": f"train/{name}.png", "git_blob": blobs.get(f"train/{name}.png")}
    for which, fr in split.items():
        with open(os.path.join(tmp, f"transforms_{which}.json"), "w") as f:
            json.dump({"camera_angle_x": meta["camera_angle_x"], "frames": fr}, f, indent=2)
            f.write("\n")
    with open(os.path.join(tmp, "source.json"), "w") as f:
        json.dump({"scene": "lego", "dataset": "NeRF-synthetic (Mildenhall et al., ECCV 2020), training split",
                   "origin": origin, "repository": REPO_URL, "commit": commit,
                   "split": f"test = training views r_i with i % {HOLDOUT_EVERY} == 0, train = the others",
                   "n_train": len(split["train"]), "n_test": len(split["test"]), "images": images}, f, indent=2)  # fmt: skip
        f.write("\n")
    os.replace(tmp, out)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--source", required=True, help="clone, bare git dir or extracted folder (see above)")
    ap.add_argument("--out", default="/work/data/lego", help="output dataset folder (default %(default)s)")
    ap.add_argument("--commit", default=COMMIT, help="commit to read from a git source (default: the documented one)")
    args = ap.parse_args(argv)
    try:
        out = convert(args.source, args.out, args.commit)
    except (SourceError, OSError, ValueError) as e:
        print(f"warpgs: error: {e}", file=sys.stderr)
        return 2
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
