#!/usr/bin/env python
"""Quality of ``--reflection auto`` vs ``--reflection off`` on the built-in scenes (a script, not a test).

Examples::

    python benchmarks/quality_builtin.py                       # both scenes, auto vs off, quick preset, 96x96
    python benchmarks/quality_builtin.py --size 64 --jobs 2    # two runs at a time (timings then share 2 cores)
    python benchmarks/quality_builtin.py --scenes reflective --modes auto \
        --override '{"reflection": {"envmap_resolution": 32}}' --tag env32   # an experiment (not the preset)

Protocol (fixed once; every number in the table comes from it):

* Scenes: ``warpgs.data_tools.synthetic.generate(dir, scene, width=height=--size, n_train, n_test, seed)`` with
  the generator's default view counts (60 train, 10 test) unless ``--train-views/--test-views`` say otherwise,
  into ``<work>/scenes/<scene>_<size>`` (reused when already there; ``--work`` defaults to
  ``$TMPDIR/warpgs_quality_builtin``, runs go to ``<work>/runs/``); loaded with ``load_dataset`` (white
  background, the Blender convention).
* Training: ``warpgs.runner.run_training(dataset, cfg, run_dir, --device, progress=False)`` (default cpu) with
  ``cfg = warpgs.config.preset(--preset, iterations=--iterations)`` (default: quick, its own total),
  ``cfg.seed = --seed`` and ``cfg.reflection.mode`` = auto / off; nothing else changes (``--override`` merges a
  JSON object into the config for experiments, and the row records it).
* PSNR / SSIM: the summary's final evaluation (every test view, the trainer's own ``evaluate``).
* Train time: the summary's ``train_seconds`` (training steps only: evaluation and checkpoint writing excluded).
* Normal error: the final checkpoint is loaded (``warpgs.checkpoint.load``) into a fresh ``Trainer`` with
  ``load_state``; every test view is rendered with ``warpgs.render(..., mode="deferred")`` (a run whose env map
  was dropped, or ``off``, gets a throw-away env map: the normal map does not depend on it), the blended normal
  map is normalised (zero-length: counted as 90 degrees) and compared with the view's ground-truth world-space
  normal (``View.normal``, from ``test/r_<i>_normal.png``). Mean angle in degrees over the pixels with GT
  alpha > 0.5 that belong to the *reflective objects*.
* Reflective-object pixels: re-traced analytically. ``synthetic.pixel_rays`` gives the generator's own 3 x 3
  sub-pixel rays for the view's camera, ``synthetic.trace`` the object each ray hits, and the material strength
  of that object is read from ``synthetic.scene_objects("reflective")``; the per-pixel GT strength is the mean
  over the covered rays (exactly how the generator averages colour). Mask = GT alpha > 0.5 and GT strength > 0
  (mirror sphere and ring, and the few sphere/box edge pixels). The diffuse scene has the same geometry with
  every strength 0, so the same reflective-scene strengths define the same pixels there (its "reflective
  objects" are the sphere and the ring, painted diffuse). This is exact, needs no extra file, and uses the
  generator's own code; scene.json holds the same objects, but not the pixels.
  Also reported: the error over all foreground pixels, the mean rendered strength on the sphere (GT 0.9),
  the ring (GT 0.5) and the box (GT 0), and the learned env map against ``envmap_gt.exr`` (PSNR over the
  directions the reflective surfaces actually reflect in the test views).

Acceptance bar: reflective: auto - off >= 3 dB test PSNR, auto normal error < 10 deg;
diffuse: |auto - off| <= 0.3 dB, auto switched reflection off by itself, auto train time <= 1.1 x off.
Measured with ``--size 128 --jobs 2`` (the bar, seed 0) and at ``--size 96`` (what ``warpgs train`` generates):
the reflective gain grows with the image, as the silhouette band (where both methods are about equally bad)
carries less of the error; ``--jobs 2`` runs one scene's two modes side by side, so their times compare.

Prints one line per finished run, the table and the bar's verdict, and appends one row to
``benchmarks/results/quality_builtin.jsonl`` (``--results``: another file, ``-``: none).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import tempfile
import time
import traceback

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from results_log import append_row  # noqa: E402

DEFAULT_WORK = os.path.join(tempfile.gettempdir(), "warpgs_quality_builtin")
SCENES = ("reflective", "diffuse")
MODES = ("auto", "off")


# --------------------------------------------------------------------------- scenes
def scene_dir(out: str, scene: str, size: int, n_train, n_test, seed: int, envmap: str = "sunrise") -> str:
    from warpgs.data_tools.synthetic import generate

    tag = f"{scene}_{size}" + (f"_tr{n_train}" if n_train else "") + (f"_te{n_test}" if n_test else "") \
        + (f"_s{seed}" if seed else "") + (f"_{envmap}" if envmap != "sunrise" else "")  # fmt: skip
    d = os.path.join(out, "scenes", tag)
    kw = {}
    if n_train:
        kw["n_train"] = n_train
    if n_test:
        kw["n_test"] = n_test
    # a cached scene is reused only if the generator and its arguments are the ones that made it (a stale scene
    # from an older generator once stood in for the current one)
    stamp = _generator_stamp(dict(scene=scene, size=size, seed=seed, envmap=envmap, **kw))
    stamp_file = os.path.join(d, "generator_stamp.txt")
    if not (os.path.isfile(stamp_file) and open(stamp_file).read() == stamp):
        tmp = f"{d}.tmp-{os.getpid()}"  # per process: concurrent runs (--jobs, or two scripts) must not share it
        shutil.rmtree(tmp, ignore_errors=True)
        generate(tmp, scene=scene, width=size, height=size, seed=seed, envmap=envmap, **kw)
        with open(os.path.join(tmp, "generator_stamp.txt"), "w") as f:
            f.write(stamp)
        if os.path.isfile(stamp_file) and open(stamp_file).read() == stamp:
            shutil.rmtree(tmp, ignore_errors=True)  # another process finished the same scene first: keep its copy
        else:
            shutil.rmtree(d, ignore_errors=True)
            os.replace(tmp, d)
    return d


def _generator_stamp(args: dict) -> str:
    """Hash of the scene generator's source, its packaged assets and the generation arguments."""
    import hashlib

    from warpgs.data_tools import synthetic

    h = hashlib.sha256(json.dumps(args, sort_keys=True).encode())
    h.update(open(synthetic.__file__, "rb").read())
    assets = os.path.join(os.path.dirname(synthetic.__file__), "assets")
    for name in sorted(os.listdir(assets)) if os.path.isdir(assets) else []:
        h.update(name.encode())
        h.update(open(os.path.join(assets, name), "rb").read())
    return h.hexdigest()


def _c2w_blender(viewmat: np.ndarray) -> np.ndarray:
    """Inverse of ``blender.c2w_blender_to_viewmat``: OpenCV world-to-camera -> Blender camera-to-world."""
    m = np.linalg.inv(np.asarray(viewmat, np.float64))
    m[:3, 1:3] *= -1.0
    return m


def view_rays(view, ss: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(Blender camera-to-world [4, 4], unit world rays [H ss, W ss, 3]) of a dataset view's pixel sub-samples
    (``ss = 1``: through the pixel centres), with the generator's own ray function."""
    from warpgs.data_tools.synthetic import pixel_rays

    c2w = _c2w_blender(view.camera.viewmat)
    return c2w, pixel_rays(c2w, view.camera.width, view.camera.height, ss)


def gt_strength_and_object(view) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel GT reflection strength (mean over the covered 3 x 3 sub-rays, reflective-scene materials) and
    the per-pixel majority object index (-1: background), re-traced with the generator's own functions."""
    from warpgs.data_tools import synthetic as syn

    W, H = view.camera.width, view.camera.height
    ss = syn.SUPERSAMPLE
    c2w, d = view_rays(view, ss)
    _, k, _ = syn.trace(c2w[:3, 3], d.reshape(-1, 3), syn.scene_objects("reflective"))
    strengths = np.array([o["strength"] for o in syn.scene_objects("reflective")] + [0.0])
    s = strengths[k].reshape(H, ss, W, ss).sum((1, 3))
    hit = (k >= 0).reshape(H, ss, W, ss).sum((1, 3))
    strength = s / np.maximum(hit, 1)
    kk = k.reshape(H, ss, W, ss).transpose(0, 2, 1, 3).reshape(H, W, ss * ss)
    n_obj = len(strengths) - 1
    votes = np.stack([(kk == j).sum(-1) for j in range(n_obj)], -1)
    obj = np.where(hit > 0, votes.argmax(-1), -1)
    return strength, obj


# --------------------------------------------------------------------------- evaluation of a trained run
def load_trainer(run_dir: str, dataset, device: str = "cpu"):
    from warpgs import checkpoint as ckpt
    from warpgs.config import TrainConfig
    from warpgs.train import Trainer

    meta, arrays = ckpt.load(ckpt.resolve(run_dir))
    cfg = TrainConfig.from_dict(meta["config"])
    cfg.init.random_points = 16  # the fresh Trainer's own init is replaced by the checkpoint at once
    tr = Trainer(dataset, cfg, device)
    tr.load_state(meta, arrays)
    return tr


def envmap_psnr(trainer, dataset, masks) -> float | None:
    """PSNR of the learned env map against the GT cube map over the reflected directions of the reflective
    pixels of the test views (the only directions the images constrain)."""
    if trainer.envmap is None or not dataset.envmap_gt:
        return None
    from warpgs import EnvMap
    from warpgs.data_tools.exr import read_exr

    gt = EnvMap.from_latlong(read_exr(dataset.envmap_gt)[..., :3], resolution=64, activation="identity",
                             device=trainer.envmap.device)  # fmt: skip
    dirs = []
    for v, m in zip(dataset.test, masks):
        if not m.any():
            continue
        n = v.normal[m].astype(np.float64)
        d = view_rays(v)[1][m]
        dirs.append(d - 2.0 * np.sum(d * n, -1, keepdims=True) * n)
    if not dirs:
        return None
    dirs = np.concatenate(dirs)
    mse = float(np.mean((trainer.envmap.lookup(dirs) - np.clip(gt.lookup(dirs), 0, 1)) ** 2))
    return 10.0 * math.log10(1.0 / max(mse, 1e-12))


def evaluate_run(run_dir: str, dataset, device: str = "cpu") -> dict:
    from warpgs import EnvMap, render

    tr = load_trainer(run_dir, dataset, device)
    env = tr.envmap if tr.envmap is not None else EnvMap.random(8, seed=0, device=device)
    err_refl, err_fg, psnrs = [], [], []
    strength = {0: [], 1: [], 2: []}
    masks = []
    for v in dataset.test:
        if v.normal is None or v.alpha is None:
            raise SystemExit(f"{dataset.source}: test view {v.name} has no GT normal/alpha")
        r = render(tr.gaussians, v.camera, env, mode="deferred", sh_degree=tr.sh_degree,
                   background=dataset.background, eps2d=tr.cfg.raster.eps2d)  # fmt: skip
        m = r.maps()
        n = m["normal"].astype(np.float64)
        nn = np.linalg.norm(n, axis=-1, keepdims=True)
        n = np.where(nn > 1e-6, n / np.maximum(nn, 1e-12), 0.0)
        cos = np.clip(np.sum(n * v.normal, -1), -1.0, 1.0)
        ang = np.degrees(np.arccos(cos))
        gt_s, obj = gt_strength_and_object(v)
        fg = v.alpha > 0.5
        refl = fg & (gt_s > 0)
        masks.append(refl)
        err_refl.append(ang[refl])
        err_fg.append(ang[fg])
        for j in strength:
            strength[j].append(m["strength"][fg & (obj == j)])
        if tr.reflection_active:
            img = m["final"]
        else:  # what the trainer renders: colour only
            img = tr.render_view(v.camera, "color").image.numpy()
        mse = float(np.mean((img - v.image) ** 2))
        psnrs.append(10 * math.log10(1.0 / max(mse, 1e-12)))
    cat = lambda xs: np.concatenate(xs) if xs else np.zeros(0)  # noqa: E731
    er, ef = cat(err_refl), cat(err_fg)
    st = {name: (float(cat(strength[j]).mean()) if cat(strength[j]).size else None)
          for j, name in ((0, "sphere"), (1, "ring"), (2, "box"))}  # fmt: skip
    return dict(
        normal_err_refl_deg=float(er.mean()) if er.size else None,
        normal_err_refl_median_deg=float(np.median(er)) if er.size else None,
        normal_err_fg_deg=float(ef.mean()) if ef.size else None,
        refl_pixels=int(er.size), fg_pixels=int(ef.size),
        strength_mean=st, envmap_psnr=envmap_psnr(tr, dataset, masks),
        psnr_recomputed=float(np.mean(psnrs)), reflective_gaussians=tr.count_reflective(),
    )  # fmt: skip


# --------------------------------------------------------------------------- one run
def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        if k not in base:
            raise SystemExit(f"--override: unknown config key {k!r}")
        out[k] = _merge(base[k], v) if isinstance(base[k], dict) and isinstance(v, dict) else v
    return out


def make_cfg(mode: str, iterations, seed: int, override: dict | None, preset_name: str = "quick"):
    from warpgs.config import TrainConfig, preset

    cfg = preset(preset_name, iterations=iterations)
    if override:
        cfg = TrainConfig.from_dict(_merge(cfg.to_dict(), override))
    cfg.seed = seed
    cfg.reflection.mode = mode
    return cfg


def one_run(job: dict) -> dict:
    from warpgs._warp import init_warp
    from warpgs.data_tools.loaders import load_dataset
    from warpgs.runner import run_training

    init_warp()
    ds = load_dataset(job["scene_dir"])
    cfg = make_cfg(job["mode"], job["iterations"], job["seed"], job["override"], job["preset"])
    device = job["device"]
    run_dir = job["run_dir"]
    if os.path.isdir(run_dir):
        import shutil

        shutil.rmtree(run_dir)
    t0 = time.perf_counter()
    summary = run_training(ds, cfg, run_dir, device, progress=False)
    wall = time.perf_counter() - t0
    ev = evaluate_run(run_dir, ds, device)
    test = summary.get("test") or {}
    phases = {p["phase"]: p["start"] for p in summary["phase_history"]}
    return dict(
        scene=job["scene"], mode=job["mode"], size=job["size"], iterations=summary["iterations"], device=device,
        psnr=test.get("psnr"), ssim=test.get("ssim"), train_seconds=summary["train_seconds"], wall_seconds=wall,
        gaussians=summary["num_gaussians"], reflection_active=summary["reflection_active"],
        reflection_switched_off=job["mode"] == "auto" and not summary["reflection_active"],
        refinement_start=phases.get("refinement"), phase_history=summary["phase_history"],
        run_dir=run_dir, **ev,
    )  # fmt: skip


def _run_safe(job):
    try:
        return one_run(job)
    except Exception:
        return dict(scene=job["scene"], mode=job["mode"], error=traceback.format_exc())


# --------------------------------------------------------------------------- report
def _f(v, fmt):
    return "-" if v is None else format(v, fmt)


def table(rows: list[dict]) -> str:
    head = (f"{'scene':<10} {'mode':<5} {'PSNR':>6} {'SSIM':>6} {'n_err':>6} {'n_fg':>6} {'r_sph':>5} "
            f"{'r_ring':>6} {'r_box':>5} {'envP':>5} {'time s':>7} {'N':>6} {'refl':>4} {'refine@':>7}")  # fmt: skip
    lines = [head, "-" * len(head)]
    for r in rows:
        if "error" in r:
            lines.append(f"{r['scene']:<10} {r['mode']:<5} ERROR: {r['error'].strip().splitlines()[-1]}")
            continue
        s = r["strength_mean"]
        lines.append(
            f"{r['scene']:<10} {r['mode']:<5} {_f(r['psnr'], '6.2f')} {_f(r['ssim'], '6.4f')} "
            f"{_f(r['normal_err_refl_deg'], '6.1f')} {_f(r['normal_err_fg_deg'], '6.1f')} "
            f"{_f(s['sphere'], '5.2f')} {_f(s['ring'], '6.2f')} {_f(s['box'], '5.2f')} {_f(r['envmap_psnr'], '5.1f')} "
            f"{r['train_seconds']:7.1f} {r['gaussians']:6d} {'on' if r['reflection_active'] else 'off':>4} "
            f"{_f(r['refinement_start'], '7d')}")  # fmt: skip
    return "\n".join(lines)


def verdict(rows: list[dict]) -> dict:
    by = {(r["scene"], r["mode"]): r for r in rows if "error" not in r}
    out = {}
    ra, ro = by.get(("reflective", "auto")), by.get(("reflective", "off"))
    if ra and ro:
        out["reflective_psnr_gain_db"] = ra["psnr"] - ro["psnr"]
        out["reflective_psnr_gain_ok"] = ra["psnr"] - ro["psnr"] >= 3.0
    if ra:
        out["reflective_normal_err_deg"] = ra["normal_err_refl_deg"]
        out["reflective_normal_err_ok"] = ra["normal_err_refl_deg"] is not None and ra["normal_err_refl_deg"] < 10.0
    da, do = by.get(("diffuse", "auto")), by.get(("diffuse", "off"))
    if da and do:
        out["diffuse_psnr_diff_db"] = da["psnr"] - do["psnr"]
        out["diffuse_psnr_ok"] = abs(da["psnr"] - do["psnr"]) <= 0.3
        out["diffuse_time_ratio"] = da["train_seconds"] / do["train_seconds"]
        out["diffuse_time_ok"] = da["train_seconds"] <= 1.1 * do["train_seconds"]
    if da:
        out["diffuse_switched_off_ok"] = bool(da["reflection_switched_off"])
    checks = [v for k, v in out.items() if k.endswith("_ok")]
    out["all_ok"] = bool(checks) and all(checks)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--size", type=int, default=96, help="image width = height of the generated scenes (96: the "
                   "size `warpgs train` generates the built-in scene at)")
    p.add_argument("--iterations", type=int, default=None, help="default: the preset's own total")
    p.add_argument("--preset", default="quick", help="training preset (quick: the CPU protocol; synthetic: the "
                   "full schedule, scaled by --iterations)")
    p.add_argument("--device", default="cpu", help="cpu (the protocol's timings) or cuda")
    p.add_argument("--seed", type=int, default=0, help="scene generation and training seed")
    p.add_argument("--scenes", default="reflective,diffuse")
    p.add_argument("--modes", default="auto,off")
    p.add_argument("--train-views", type=int, default=None, help="default: the generator's (60)")
    p.add_argument("--test-views", type=int, default=None, help="default: the generator's (10)")
    p.add_argument("--envmap", default="sunrise", help="environment of the generated scenes: sunrise (the "
                   "packaged CC0 map, the default built-in scene) or procedural (analytic sky)")
    p.add_argument("--jobs", type=int, default=1, help="runs at a time, within one scene (>1: timings share the CPU)")
    p.add_argument("--override", default=None, help="JSON merged into the config (experiments only)")
    p.add_argument("--tag", default=None, help="run-directory name suffix (recorded in the row)")
    p.add_argument("--results", default=None,
                       help="JSON-lines file for the row (default results/quality_builtin.jsonl; '-': none)")
    p.add_argument("--work", default=DEFAULT_WORK, help="folder of the generated scenes and the run directories")
    a = p.parse_args(argv)
    scenes = [s for s in a.scenes.split(",") if s]
    modes = [m for m in a.modes.split(",") if m]
    for s in scenes:
        if s not in SCENES:
            p.error(f"unknown scene {s!r}")
    for m in modes:
        if m not in ("auto", "on", "off"):
            p.error(f"unknown mode {m!r}")
    override = json.loads(a.override) if a.override else None
    tag = a.tag or ("" if override is None else "override")
    name = "quality_builtin" + (f"_{tag}" if tag else "")
    jobs = []
    for s in scenes:
        d = scene_dir(a.work, s, a.size, a.train_views, a.test_views, a.seed, a.envmap)
        for m in modes:
            jobs.append(dict(scene=s, mode=m, size=a.size, scene_dir=d, iterations=a.iterations, seed=a.seed,
                             override=override, preset=a.preset, device=a.device, run_dir=os.path.join(a.work, "runs", f"{name}_{s}_{a.size}_{m}")))  # fmt: skip
    t0 = time.perf_counter()
    rows = []
    if a.jobs > 1:
        import multiprocessing as mp

        import signal

        # a SIGTERM to this process leaves the with-block, whose exit terminates the pool's workers (without
        # the handler the interpreter dies at once and the training runs keep going)
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
        # one scene at a time, its modes side by side: auto and off then share the CPU alike, so the time ratio
        # means something (a pool over all runs paired the diffuse runs with whatever reflective run was left)
        with mp.get_context("spawn").Pool(min(a.jobs, len(modes))) as pool:
            for s in scenes:
                rows += pool.map(_run_safe, [j for j in jobs if j["scene"] == s], chunksize=1)
    else:
        for j in jobs:  # one line per finished run, so a run cut short still reports what finished
            rows.append(_run_safe(j))
            print("RUN " + json.dumps({k: v for k, v in rows[-1].items() if k != "phase_history"}, default=float),
                  flush=True)  # fmt: skip
    print(table(rows))
    v = verdict(rows)
    print("\nbar:", json.dumps(v, indent=None, default=float))
    for r in rows:
        if "error" in r:
            print(r["error"], file=sys.stderr)
    columns = dict(PSNR="test PSNR dB (summary final eval)", SSIM="test SSIM", n_err="mean normal angle error deg, "
                   "reflective-object pixels (GT alpha > 0.5, GT strength > 0)", n_fg="same, all foreground",
                   r_sph="mean rendered strength on the sphere (GT 0.9)", r_ring="ring (GT 0.5)", r_box="box (GT 0)",
                   envP="learned env map PSNR vs GT over the reflected test directions", time="train_seconds",
                   N="final Gaussians", refl="reflection active at the end", refine="iteration discovery ended")
    if a.results != "-":
        cfg = make_cfg("auto", a.iterations, a.seed, override, a.preset)
        append_row("quality_builtin", device=a.device, path=a.results,
                   options=dict(size=a.size, iterations=a.iterations, preset=a.preset, seed=a.seed, scenes=scenes,
                                modes=modes, envmap=a.envmap, jobs=a.jobs, override=override, tag=a.tag,
                                raster_eps2d=cfg.raster.eps2d),
                   metrics=dict(rows=[{k: v for k, v in r.items() if k != "run_dir"} for r in rows], bar=v,
                                columns=columns, total_wall_seconds=time.perf_counter() - t0))  # fmt: skip
    return 0 if not any("error" in r for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
