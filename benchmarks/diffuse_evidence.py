#!/usr/bin/env python
"""The evidence ``--reflection auto`` uses to call a scene diffuse, measured on finished runs' checkpoints.

    python benchmarks/diffuse_evidence.py RUN_DIR[:SCENE_DIR] [RUN_DIR[:SCENE_DIR] ...] [--json out.json]

For every checkpoint of every run (runs of ``benchmarks/quality_builtin.py``: ``--work``/runs/*, the scene
folder is found from the run's name when not given): the number of Gaussians with r > 0.1 (the paper's count)
and, over the foreground pixels (alpha > 0.5) of every 6th training view rendered in deferred mode, the share
whose rendered reflection strength exceeds 0.1 / 0.2 / 0.3 / 0.5, and the 99th percentile. This is how
``reflection.diffuse_pixel_strength`` (0.5) and ``diffuse_min_pixel_fraction`` (1 %) were chosen.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import re
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
THRESHOLDS = (0.1, 0.2, 0.3, 0.5)


def scene_for(run_dir: str) -> str:
    """<work>/runs/<name>_<scene>_<size>_<mode> -> <work>/scenes/<scene>_<size>."""
    m = re.search(r"_(reflective|diffuse)_(\d+)_(auto|on|off)$", os.path.basename(os.path.normpath(run_dir)))
    if not m:
        raise SystemExit(f"{run_dir}: cannot tell its scene; pass RUN_DIR:SCENE_DIR")
    return os.path.join(os.path.dirname(os.path.dirname(os.path.normpath(run_dir))), "scenes",
                        f"{m.group(1)}_{m.group(2)}")  # fmt: skip


def evidence(trainer, dataset, every: int = 6) -> dict:
    s = trainer.foreground_strengths(dataset.train[::every])
    return dict(reflective_gaussians=trainer.count_reflective(), foreground_pixels=int(s.size),
                above={str(t): float((s > t).mean()) for t in THRESHOLDS}, p99=float(np.percentile(s, 99)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", help="RUN_DIR or RUN_DIR:SCENE_DIR")
    ap.add_argument("--json", default=os.path.join(HERE, "results", "diffuse_evidence.json"))
    args = ap.parse_args(argv)

    from warpgs import checkpoint as ckpt
    from warpgs.config import TrainConfig
    from warpgs.data_tools.loaders import load_dataset
    from warpgs.train import Trainer

    rows = []
    print(f"{'run':<48} {'iter':>5} {'G r>0.1':>7} " + " ".join(f"{'>' + str(t):>7}" for t in THRESHOLDS) + "    p99")
    for spec in args.runs:
        run, _, scene = spec.partition(":")
        ds = load_dataset(scene or scene_for(run))
        for path in sorted(glob.glob(os.path.join(run, "checkpoints", "ckpt_*.npz"))):
            meta, arrays = ckpt.load(path)
            cfg = TrainConfig.from_dict(meta["config"])
            cfg.init.random_points = 16  # replaced by the checkpoint at once
            tr = Trainer(ds, cfg, "cpu")
            tr.load_state(meta, arrays)
            if tr.envmap is None:
                continue  # reflection already dropped: nothing to measure
            e = dict(run=run, iteration=tr.iteration, **evidence(tr, ds))
            rows.append(e)
            print(f"{os.path.basename(os.path.normpath(run)):<48} {e['iteration']:>5} {e['reflective_gaussians']:>7} "
                  + " ".join(f"{e['above'][str(t)]:7.4f}" for t in THRESHOLDS) + f"  {e['p99']:.3f}")  # fmt: skip
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    with open(args.json + ".tmp", "w") as f:
        json.dump(dict(command=" ".join(sys.argv), rows=rows), f, indent=2)
    os.replace(args.json + ".tmp", args.json)
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
