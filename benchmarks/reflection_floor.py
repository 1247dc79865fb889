#!/usr/bin/env python
"""The error floor of a per-pixel deferred model on the built-in reflective scene: each pixel shaded once
through its centre with the exact normal and the exact env map, against the generator's 3 x 3 supersampled
ground truth (both composited on white with the GT alpha). Per-object PSNR; the best a learned model with one
reflection direction per pixel can reach, so the gap to a trained model is what training has not learnt.

``--normal-noise`` repeats it with every reflected normal tilted by a fixed angle (degrees) about a random
tangent axis per pixel (seeded): how precise a deferred model's normals must be, per region, before reflection
beats what SH colour reaches there. Regions: each object, and the mirror sphere split by |d . n| (0.8-1 is its
centre, which reflects the directions around the camera; 0-0.2 its grazing rim).

    python benchmarks/reflection_floor.py --size 96 --views 4 --normal-noise 0,0.5,1,2,4
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", type=int, default=96)
    ap.add_argument("--views", type=int, default=4, help="test cameras of the generator (seed 0)")
    ap.add_argument("--envmap", default="sunrise")
    ap.add_argument("--normal-noise", default="0", help="comma-separated tilt angles of the reflected normals (deg)")
    ap.add_argument("--json", default=os.path.join(HERE, "results", "reflection_floor.json"))
    args = ap.parse_args(argv)

    sys.path.insert(0, HERE)
    from quality_regions import cos_bin_masks

    from warpgs.data_tools import synthetic as syn

    objs = syn.scene_objects("reflective")
    strength = np.array([o["strength"] for o in objs])
    latlong, _ = syn.load_envmap_source(args.envmap)
    look = syn._EnvLookup(latlong)
    _, test = syn.camera_poses(1, args.views, 0)
    W = args.size
    tilts = [float(t) for t in args.normal_noise.split(",")]
    sse = {t: {} for t in tilts}
    rng = np.random.default_rng(0)
    for c2w in test:
        ref, alpha, _ = syn.render_view(c2w, W, W, objs, look, ss=syn.SUPERSAMPLE)
        d = syn.pixel_rays(c2w, W, W, 1).reshape(-1, 3)
        _, k, n = syn.trace(c2w[:3, 3], d, objs)
        hit = k >= 0
        exact = np.zeros_like(d)
        exact[hit] = syn.shade(d[hit], k[hit], n[hit], objs, look)
        # a random unit tangent per pixel: the tilt axis
        axis = np.cross(n, rng.normal(size=n.shape))
        axis /= np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), 1e-12)
        cos_dn = np.abs(np.sum(d * n, -1))
        kk = k.reshape(W, W)
        regions = [("sphere", kk == 0), ("ring", kk == 1), ("box", kk == 2), ("image", np.ones_like(kk, bool))]
        regions += list(cos_bin_masks(cos_dn.reshape(W, W), kk == 0).items())
        a = alpha[..., None]
        for t in tilts:
            col = exact.copy()
            if t > 0:  # tilt only the normal the reflection uses (the base colour is learnt without it)
                th = np.radians(t)
                nt = n * np.cos(th) + np.cross(axis, n) * np.sin(th)
                m = hit & (strength[np.maximum(k, 0)] > 0)
                r_t = syn.reflect_dirs(d[m], nt[m])
                r_0 = syn.reflect_dirs(d[m], n[m])
                col[m] += strength[k[m]][:, None] * (look(r_t) - look(r_0))
            err = ((ref * a + 1 - a) - (col.reshape(W, W, 3) * a + 1 - a)) ** 2
            for name, msk in regions:
                s_ = sse[t].setdefault(name, [0.0, 0])
                s_[0] += float(err[msk].sum())
                s_[1] += int(msk.sum()) * 3
    res = {t: {k: 10 * np.log10(v[1] / max(v[0], 1e-20)) for k, v in r.items() if v[1]} for t, r in sse.items()}
    names = list(res[tilts[0]])
    print(f"centre-sample floor, {W} px, {args.views} views, PSNR dB by reflected-normal tilt (deg)")
    print(f"{'region':<22}" + "".join(f"{t:>8g}" for t in tilts))
    for nm in names:
        print(f"{nm:<22}" + "".join(f"{res[t].get(nm, float('nan')):8.2f}" for t in tilts))
    out = dict(psnr_db=res.get(0.0),
               by_tilt_deg={str(t): r for t, r in res.items()}, args=vars(args))
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    with open(args.json + ".tmp", "w") as f:
        json.dump(out, f, indent=1)
    os.replace(args.json + ".tmp", args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
