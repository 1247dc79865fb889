#!/usr/bin/env python
"""Which learned factor limits a trained run's reflective sphere: swap in the ground truth one factor at a time.

    python benchmarks/reflection_factors.py RUN_DIR [SCENE_DIR] [--json out.json]

On every test view of the built-in reflective scene the run's deferred maps (base colour C, normal N, strength R)
are recomposed as ``C + R (E(reflect(d, N)) - C)`` (the renderer's formula on fully covered pixels) with the
learned or the ground-truth env map (``envmap_gt.exr``, clipped to [0, 1]), the learned or GT normals
(re-traced through each pixel centre), and the learned or GT strength, and the PSNR over the mirror-sphere
pixels (GT alpha > 0.5) is printed for each combination, with the normal error and mean strength there. The
first two rows must agree (the recomposition is the renderer's). Writes JSON (default
``benchmarks/results/reflection_factors.json``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run")
    ap.add_argument("scene", nargs="?", default=None, help="default: found from the run's name")
    ap.add_argument("--json", default=os.path.join(HERE, "results", "reflection_factors.json"))
    args = ap.parse_args(argv)
    sys.path.insert(0, HERE)
    from diffuse_evidence import scene_for
    from quality_builtin import gt_strength_and_object, load_trainer, view_rays

    from warpgs import EnvMap
    from warpgs.data_tools.exr import read_exr
    from warpgs.data_tools.loaders import load_dataset
    from warpgs.data_tools.synthetic import scene_objects, trace

    ds = load_dataset(args.scene or scene_for(args.run))
    tr = load_trainer(args.run, ds)
    if tr.envmap is None:
        raise SystemExit(f"{args.run}: no env map (reflection off)")
    gt_env = EnvMap.from_latlong(read_exr(ds.envmap_gt)[..., :3], resolution=128, activation="identity")
    sq = {}
    for v in ds.test:
        m = tr.render_view(v.camera, "deferred").maps()
        H, W = v.camera.height, v.camera.width
        c2w, d = view_rays(v)
        # GT normals re-traced through the pixel centres (the PNG's where the centre ray misses): the dataset's
        # normal PNGs hold the normalised mean of the 3 x 3 sub-ray normals, 0.3-0.6 deg off the centre normal on
        # the sphere interior, enough to cost a mirror recomposed with them 1 dB over the sphere (GT env + GT
        # normals 26.10 vs 27.05 dB, s9 run) and up to 10 dB on one view's interior
        _, hit_obj, traced = trace(c2w[:3, 3], d.reshape(-1, 3), scene_objects("reflective"))
        gt_n = np.where((hit_obj >= 0).reshape(H, W, 1), traced.reshape(H, W, 3), v.normal)
        n = m["normal"] / np.maximum(np.linalg.norm(m["normal"], axis=-1, keepdims=True), 1e-8)
        gt_s, obj = gt_strength_and_object(v)
        sphere = (obj == 0) & (v.alpha > 0.5)
        C, R = m["base"], m["strength"][..., None]

        def env(envmap, normals, clip=False):
            r = d - 2.0 * np.sum(d * normals, -1, keepdims=True) * normals
            e = envmap.lookup(r.reshape(-1, 3)).reshape(H, W, 3)
            return np.clip(e, 0.0, 1.0) if clip else e

        rows = {
            "model (renderer)": m["final"],
            "model (recomposed)": C + R * (env(tr.envmap, n) - C),
            "GT env, model normals": C + R * (env(gt_env, n, True) - C),
            "model env, GT normals": C + R * (env(tr.envmap, gt_n) - C),
            "GT env + GT normals": C + R * (env(gt_env, gt_n, True) - C),
            "GT env + GT normals + GT strength": C + gt_s[..., None] * (env(gt_env, gt_n, True) - C),
        }
        for k, img in rows.items():
            sq.setdefault(k, []).append(np.mean((img - v.image) ** 2, -1)[sphere])
        ang = np.degrees(np.arccos(np.clip(np.sum(n * gt_n, -1), -1.0, 1.0)))
        sq.setdefault("_normal_deg", []).append(ang[sphere])
        sq.setdefault("_strength", []).append(m["strength"][sphere])
    res = {k: 10.0 * math.log10(1.0 / float(np.mean(np.concatenate(x)))) for k, x in sq.items() if k[0] != "_"}
    res["normal_err_deg_mean"] = float(np.mean(np.concatenate(sq["_normal_deg"])))
    res["strength_mean"] = float(np.mean(np.concatenate(sq["_strength"])))
    for k, val in res.items():
        print(f"{k:<36} {val:7.2f}" + (" dB" if k[0].isupper() or k.startswith(("model", "GT")) else ""))
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    with open(args.json + ".tmp", "w") as f:
        json.dump(dict(run=args.run, sphere=res), f, indent=2)
    os.replace(args.json + ".tmp", args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
