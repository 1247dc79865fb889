"""Trace a training run: every ``--every`` iterations the mean training L1 since the last record, the Gaussian
count, opacity and reflection-strength statistics, and every ``--eval-every`` the test PSNR; renders of one test
view (image, target, strength, normal) at the ``--snapshots`` iterations; every event the trainer logs
(propagation, opacity reset, densify with its prune reasons, phase changes). Records are taken at iterations
``k * every - 1``, just before the periodic events, so they show each cycle's settled state. For diagnosing what a schedule does
to a scene, not for timing. Writes ``OUT/trace.jsonl`` and ``OUT/snap_<it>.png`` and prints one line per record.

    python benchmarks/train_trace.py --data /tmp/scene32 --device cpu --reflection on --until 12000 --out /tmp/tr
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np


def _stats(trainer) -> dict:
    p = trainer.gaussians.to_numpy()
    o = 1.0 / (1.0 + np.exp(-p["opacity_logits"].astype(np.float64)))
    r = 1.0 / (1.0 + np.exp(-p["refl_logits"].astype(np.float64)))
    ms = np.exp(p["log_scales"].astype(np.float64)).max(1) / trainer.extent
    rc = trainer.cfg.reflection
    return dict(n=int(len(o)), opacity_mean=float(o.mean()) if len(o) else 0.0,
                opaque=int((o > 0.5).sum()), reflective=int((r > rc.reflective_threshold).sum()),
                refl_above_half=int((r > 0.5).sum()), refl_mean=float(r.mean()) if len(r) else 0.0,
                max_scale_median=float(np.median(ms)) if len(ms) else 0.0,
                max_scale_p99=float(np.percentile(ms, 99)) if len(ms) else 0.0)  # fmt: skip


def _snapshot(trainer, view, path: str):
    import cv2

    mode = trainer.render_mode()
    if mode == "color":
        mode = "deferred" if trainer.envmap is not None else "color"
    m = trainer.render_view(view.camera, mode).maps()
    img = np.clip(m["final"], 0, 1)
    row = [img, np.clip(view.image, 0, 1), np.abs(img - np.clip(view.image, 0, 1)) * 4]
    if "strength" in m:
        row.append(np.repeat(np.clip(m["strength"], 0, 1)[..., None], 3, -1))
    if "normal" in m:
        n = m["normal"] / (np.linalg.norm(m["normal"], axis=-1, keepdims=True) + 1e-6)
        row.append(np.clip(n * 0.5 + 0.5, 0, 1))
    out = np.concatenate([np.clip(x, 0, 1) for x in row], 1)
    cv2.imwrite(path, (out[..., ::-1] * 255 + 0.5).astype(np.uint8))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--device", default=None)
    ap.add_argument("--preset", default="synthetic")
    ap.add_argument("--iterations", type=int, default=None, help="schedule total (the preset's by default)")
    ap.add_argument("--until", type=int, default=None, help="stop after this iteration (default: the end)")
    ap.add_argument("--reflection", default="on")
    ap.add_argument("--set", action="append", default=[], help="config override, e.g. reflection.sabotage_noise=0")
    ap.add_argument("--every", type=int, default=250)
    ap.add_argument("--eval-every", type=int, default=1000)
    ap.add_argument("--eval-views", type=int, default=4)
    ap.add_argument("--snapshots", default="", help="comma-separated iterations")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)

    from warpgs._warp import resolve_device
    from warpgs.config import preset
    from warpgs.data_tools.loaders import load_dataset
    from warpgs.train import Phase, Trainer

    cfg = preset(args.preset, args.iterations)
    cfg.reflection.mode = args.reflection
    for kv in args.set:
        key, val = kv.split("=", 1)
        group, name = key.split(".")
        sub = getattr(cfg, group)
        setattr(sub, name, type(getattr(sub, name))(json.loads(val)))
    os.makedirs(args.out, exist_ok=True)
    ds = load_dataset(args.data)
    snaps = {int(x) for x in args.snapshots.split(",") if x}
    trace = open(os.path.join(args.out, "trace.jsonl"), "w")

    def emit(rec):
        trace.write(json.dumps(rec) + "\n")
        trace.flush()

    def on_event(e):
        if e.get("event") in ("propagation", "opacity_reset", "densify", "phase", "reflection_off",
                              "diffuse_check", "first_reflective", "envmap_refined"):  # fmt: skip
            emit(dict(e, kind="event"))

    device = resolve_device(args.device)
    t = Trainer(ds, cfg, device, log=on_event)
    emit(dict(kind="config", config=cfg.to_dict(), data=args.data, device=str(device)))
    until = min(args.until or cfg.schedule.total, cfg.schedule.total)
    test = ds.test[: args.eval_views]
    l1s = []
    t0 = time.time()
    while t.iteration < until and t.phase != Phase.DONE:
        t.step()
        l1s.append(float(t._last_values.numpy()[1]))  # (a reused buffer: read it now)
        it = t.iteration
        # records at it = k * every - 1: the state before the events (propagation, reset, densify) that end
        # iterations k * every, i.e. the settled state of each cycle, not the disturbed one
        if (it + 1) % args.every == 0:
            l1 = float(np.mean(l1s)) if l1s else float("nan")
            l1s = []
            rec = dict(kind="trace", iteration=it, phase=t.phase.value, sh_degree=t.sh_degree, train_l1=l1,
                       seconds=time.time() - t0, **_stats(t))  # fmt: skip
            if (it + 1) % args.eval_every == 0:
                rec["test_psnr"] = t.evaluate(test)["psnr"]
            emit(rec)
            print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in rec.items()
                           if k != "kind"), flush=True)  # fmt: skip
        if it in snaps:
            _snapshot(t, ds.test[0], os.path.join(args.out, f"snap_{it:06d}.png"))
    trace.close()


if __name__ == "__main__":
    main()
