#!/usr/bin/env python
"""Where a training iteration's time goes: host (Python) versus device, per step of the trainer.

    python benchmarks/profile_train.py --device cuda --size 800 --views 100
    python benchmarks/profile_train.py --device cpu --size 64 --views 8 --steps 50
    python benchmarks/profile_train.py --device cpu --data SCENE --ckpt RUN_DIR --steps 40   # a trained state

Builds a trainer on the built-in reflective scene (or ``--data``) with the ``synthetic`` preset and its default
initialisation (100k random points), then times two windows of ``--steps`` iterations each after ``--warmup``:
one in the bootstrap phase (colour-only render) and one after switching the trainer to reflection discovery
(deferred render). No densification event falls in the windows (the preset densifies from iteration 500), so
they measure the steady-state step. With ``--ckpt`` (a checkpoint, or the run directory of one trained on
``--data``) it times one window from that checkpoint's state instead (its phase, Gaussians and config; the steps
are training steps, events included; ``--frozen`` sets every learning rate to 0 and skips the training events,
so every step does the same work, for comparing code versions step for step). For each window it reports:

* wall time per iteration (device synchronised at the window ends only, as in training);
* host time per iteration with the device synchronised after every step (the step's own sync points kept);
* device busy time per iteration: the sum of Warp's recorded CUDA activities (kernels, memsets, copies;
  ``wp.timing_begin``), grouped by name;
* time per pipeline stage (``warpgs.profiling``: the device synchronised around every stage, so on CUDA the
  stages add up to a slower total);
* kernel launches (``wp.launch`` and replays of recorded launches) and Warp array allocations per iteration;
* the top host functions by own time (cProfile).

Also times the periodic work the runner adds (non-finite check, last-good snapshot, one densification).
Writes JSON (``--json``).
"""

from __future__ import annotations

import argparse
import collections
import cProfile
import io
import json
import os
import pstats
import sys
import tempfile
import time


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=None)
    ap.add_argument("--size", type=int, default=800)
    ap.add_argument("--views", type=int, default=100)
    ap.add_argument("--device", default=None)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--warmup", type=int, default=20)
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--ckpt", default=None, help="time one window from this checkpoint's state (trained on --data)")
    ap.add_argument("--frozen", action="store_true", help="learning rates 0, no densification or other events")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args.ckpt and not args.data:
        ap.error("--ckpt needs the --data it was trained on")

    import warp as wp

    from warpgs import checkpoint, profiling
    from warpgs._warp import resolve_device
    from warpgs.config import TrainConfig, preset
    from warpgs.data_tools.loaders import load_dataset
    from warpgs.train import Phase, Trainer

    device = resolve_device(args.device)
    data = args.data
    if data is None:
        from warpgs.data_tools.synthetic import generate

        data = generate(os.path.join(tempfile.mkdtemp(prefix="warpgs_profile_"), "scene"), "reflective",
                        width=args.size, height=args.size, n_train=args.views, n_test=2)  # fmt: skip
    ds = load_dataset(data)
    if args.ckpt:
        meta, arrays = checkpoint.load(checkpoint.resolve(args.ckpt))
        trainer = Trainer(ds, TrainConfig.from_dict(meta["config"]), device)
        trainer.load_state(meta, arrays, source=args.ckpt)
    else:
        trainer = Trainer(ds, preset("synthetic"), device)
    if args.frozen:
        freeze_learning_rates(trainer)
        trainer.strategy.after_step = lambda tr, it: None
    sync = (lambda: wp.synchronize_device(device)) if device.is_cuda else (lambda: None)

    counts = collections.Counter()
    real_launch, real_replay = wp.launch, wp.Launch.launch

    def counting_launch(*a, **k):  # plain launches; recorded ones (kernels/reuse.py) count when replayed
        counts["launch"] += 0 if k.get("record_cmd") else 1
        return real_launch(*a, **k)

    def counting_replay(self, *a, **k):
        counts["launch"] += 1
        return real_replay(self, *a, **k)

    def run_window(label: str) -> dict:
        for _ in range(args.warmup):
            trainer.step()
        sync()
        t0 = time.perf_counter()
        for _ in range(args.steps):
            trainer.step()
        sync()
        wall = (time.perf_counter() - t0) / args.steps
        host = []
        for _ in range(min(args.steps, 30)):
            sync()
            a = time.perf_counter()
            trainer.step()
            host.append(time.perf_counter() - a)  # enqueue time up to the step's own sync points
        sync()
        staged_steps = min(args.steps, 30)
        with profiling.collect() as stages:
            for _ in range(staged_steps):
                trainer.step()
        stage_ms = {k: 1e3 * v / staged_steps for k, v in sorted(stages.items(), key=lambda kv: -kv[1])}
        counts.clear()
        wp.launch, wp.Launch.launch = counting_launch, counting_replay
        allocs0 = _alloc_count()
        try:
            trainer.step()
        finally:
            wp.launch, wp.Launch.launch = real_launch, real_replay
        allocs = _alloc_count() - allocs0
        device_ms, by_name = None, {}
        if device.is_cuda:
            wp.timing_begin(cuda_filter=wp.TIMING_ALL)
            for _ in range(args.steps):
                trainer.step()
            results = wp.timing_end()
            agg = collections.defaultdict(float)
            for r in results:
                agg[r.name] += r.elapsed
            device_ms = sum(agg.values()) / args.steps
            by_name = {k: v / args.steps for k, v in sorted(agg.items(), key=lambda kv: -kv[1])}
        prof = cProfile.Profile()
        prof.enable()
        for _ in range(min(args.steps, 50)):
            trainer.step()
        sync()
        prof.disable()
        s = io.StringIO()
        pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(args.top)
        row = dict(phase=trainer.phase.value, mode=trainer.render_mode(), gaussians=trainer.gaussians.count,
                   wall_ms=1e3 * wall, host_ms_synced=1e3 * sorted(host)[len(host) // 2], device_ms=device_ms,
                   launches=counts["launch"], allocations=allocs, device_by_name=by_name, stage_ms=stage_ms,
                   iteration=trainer.iteration, cprofile=s.getvalue())
        print(f"== {label}: {row['mode']} render, {row['gaussians']} Gaussians: wall {row['wall_ms']:.2f} ms/it, "
              f"host (synced) {row['host_ms_synced']:.2f} ms, device busy "
              + (f"{device_ms:.2f} ms" if device_ms is not None else "n/a")
              + f", {row['launches']} launches, {allocs} allocations per iteration", flush=True)
        print("   stages (synchronised): " + ", ".join(f"{k} {v:.2f}" for k, v in stage_ms.items())
              + f"; sum {sum(stage_ms.values()):.2f} ms")
        for k, v in list(by_name.items())[:20]:
            print(f"     {v:8.3f} ms  {k}")
        print(s.getvalue()[:6000])
        return row

    res = dict(device=str(device), device_name=device.name, size=args.size, views=args.views, data=data,
               ckpt=args.ckpt, frozen=args.frozen)
    if args.ckpt:
        res["checkpoint"] = run_window(f"checkpoint at iteration {trainer.iteration} ({trainer.phase.value})")
    else:
        res["color"] = run_window("bootstrap")
        trainer._enter(Phase.DISCOVERY, trainer.iteration + 1)
        res["deferred"] = run_window("discovery")

    periodic = {}
    for name, fn in (("nonfinite_check", trainer.nonfinite), ("snapshot", trainer.snapshot),
                     ("densify_and_prune", lambda: trainer.strategy.densify_and_prune(trainer, trainer.iteration, True))):
        fn()  # the first call may compile or load a module
        sync()
        t = time.perf_counter()
        fn()
        sync()
        periodic[name] = 1e3 * (time.perf_counter() - t)
    res["periodic_ms"] = periodic
    print("periodic (ms): " + ", ".join(f"{k} {v:.2f}" for k, v in periodic.items()))
    path = args.json or os.path.join(os.path.dirname(os.path.abspath(__file__)), "results",
                                     f"profile_train_{str(device).replace(':', '')}.json")  # fmt: skip
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path + ".tmp", "w") as f:
        json.dump(res, f, indent=2)
    os.replace(path + ".tmp", path)
    return 0


def freeze_learning_rates(trainer) -> None:
    """Every learning rate 0 from now on: the model stays put while each step does the same work (Adam still
    advances its moments), so timings of code versions or settings compare step for step."""
    trainer._update_lrs = lambda it: None
    for name in trainer.opt.groups:
        trainer.opt.set_lr(name, 0.0)


def _alloc_count() -> int:
    """Warp arrays constructed so far (a class-level counter installed on first use)."""
    import warp as wp

    cls = wp.array
    if not hasattr(cls, "_warpgs_alloc_count"):
        cls._warpgs_alloc_count = 0
        orig = cls.__init__

        def counted(self, *a, **k):
            type(self)._warpgs_alloc_count += 1
            orig(self, *a, **k)

        cls.__init__ = counted
    return cls._warpgs_alloc_count


if __name__ == "__main__":
    sys.exit(main())
