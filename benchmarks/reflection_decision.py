"""The ``--reflection auto`` decision on labelled scenes: the evidence it sees over time, the confusion table, and
auto against the right manual choice.

    # the evidence (strategy.py) the decision would see at every settled point of discovery: judged on the
    # held-out views (as the decision does) and on the views the environment means were taken on
    python benchmarks/reflection_decision.py evidence --data /work/data/pbr/256/shiny_ball --preset quick --until 1400

    # the decision itself: `warpgs train --reflection auto` runs stopped once it is taken, scenes x seeds
    python benchmarks/reflection_decision.py confusion --data DIR1 DIR2 ... --seeds 0,1,2 --preset quick

Each prints a table and appends one row per run to ``benchmarks/results/reflection_decision.jsonl``. Scene
labels come from the scene's ``scene.json`` (``label``: ``specular`` / ``diffuse``; the built-in scenes'
``scene`` name: ``reflective`` / ``diffuse``). Quality runs (auto / on / off to the end) are
``benchmarks/pbr_quality.py``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

from results_log import append_row  # noqa: E402


def scene_label(data: str) -> str | None:
    """``specular`` / ``diffuse`` from the scene's metadata, or None when it has none."""
    path = os.path.join(data, "scene.json")
    if not os.path.isfile(path):
        return None
    with open(path) as f:
        meta = json.load(f)
    if meta.get("label") in ("specular", "diffuse"):
        return meta["label"]
    return {"reflective": "specular", "diffuse": "diffuse"}.get(meta.get("scene"))


def _config(args, mode: str, seed: int):
    from warpgs.config import preset

    cfg = preset(args.preset, args.iterations)
    cfg.reflection.mode = mode
    cfg.seed = seed
    if args.config:
        from warpgs.config import with_overrides

        try:
            with open(args.config) as f:
                cfg = with_overrides(cfg, json.load(f))
        except (OSError, TypeError, ValueError) as e:
            raise SystemExit(f"reflection_decision.py: error: --config {args.config}: {e}") from None
    return cfg


def cmd_evidence(args):
    from warpgs._warp import resolve_device
    from warpgs.data_tools.loaders import load_dataset
    from warpgs.train import Phase, Trainer

    device = resolve_device(args.device)
    ds = load_dataset(args.data)
    cfg = _config(args, "auto", args.seed)
    cfg.schedule.decision_window = 10**9  # probe every settled point; decide only if discovery ends
    t = Trainer(ds, cfg, device)
    rows = []
    t0 = time.time()

    def probe(it):
        if t.phase != Phase.DISCOVERY or not t.strategy.disturbs(it) or not t.strategy.deciding():
            return
        tp = time.time()
        st = t.strategy
        fit_views, judge = st.evidence_views(t)
        fit = st.fit_view_independent(t, fit_views)
        ev = st.reflection_evidence(t, judge, fit)
        ev_fit = st.reflection_evidence(t, fit_views, fit)
        rows.append(dict(iteration=it, into_discovery=it - t.discovery_start() + 1, judged=ev.as_dict(),
                         fitted=ev_fit.as_dict(), probe_seconds=time.time() - tp))  # fmt: skip
        print(f"  it {it:6d} (+{rows[-1]['into_discovery']:5d})  held-out gain {ev.gain_db:6.2f} dB "
              f"(R=0 {ev.psnr_deferred - ev.psnr_no_env:6.2f}, deferred {ev.psnr_deferred:6.2f})  fitted-view gain "
              f"{ev_fit.gain_db:6.2f} dB  r>0.1 {ev.reflective_gaussians:6d}  n {t.gaussians.count}", flush=True)

    t.before_events = probe
    steps = 0
    # once decided no probe can follow (probe's own guard), and a drop would retrain from the bootstrap
    while t.iteration < args.until and t.phase != Phase.DONE and t.strategy.deciding():
        t.step()
        steps += 1
    label = scene_label(args.data)
    print(f"{os.path.basename(os.path.normpath(args.data))} ({label}): {len(rows)} probes, {time.time() - t0:.0f} s")
    append_row("reflection_decision", path=args.results, device=device, commit=args.commit,
               options=dict(kind="evidence", data=args.data, preset=args.preset, seed=args.seed, until=args.until,
                            iterations=args.iterations, config=args.config),
               metrics=dict(label=label, scene=os.path.basename(os.path.normpath(args.data)), probes=rows,
                            steps=steps, wall_seconds=time.time() - t0))  # fmt: skip


def cmd_confusion(args):
    from warpgs._warp import resolve_device
    from warpgs.data_tools.loaders import load_dataset
    from warpgs.train import Phase, Trainer

    device = resolve_device(args.device)
    table = []
    for data in args.data:
        ds = load_dataset(data)
        label = scene_label(data)
        for seed in [int(x) for x in args.seeds.split(",")]:
            cfg = _config(args, "auto", seed)
            t = Trainer(ds, cfg, device)
            t0 = time.time()
            while t.strategy.reflection_decision is None and t.phase not in (Phase.REFINEMENT, Phase.DONE):
                t.step()
            d = t.strategy.reflection_decision or {}
            kept = bool(t.reflection_active)
            right = None if label is None else kept == (label == "specular")
            table.append((os.path.basename(os.path.normpath(data)), label, seed, kept, d.get("gain_db"), right))
            print(f"  {table[-1][0]:24s} {label or '-':9s} seed {seed}: {'kept' if kept else 'dropped':7s} "
                  f"gain {d.get('gain_db', float('nan')):6.2f} dB at it {d.get('iteration')}  "
                  f"{'ok' if right else ('WRONG' if right is False else '')}  ({time.time() - t0:.0f} s)", flush=True)
            append_row("reflection_decision", path=args.results, device=device, commit=args.commit,
                       options=dict(kind="confusion", data=data, preset=args.preset, seed=seed,
                                    iterations=args.iterations, config=args.config),
                       metrics=dict(label=label, scene=table[-1][0], kept=kept, right=right, decision=d,
                                    seconds=time.time() - t0))  # fmt: skip
    print()
    print(f"{'scene':24s} {'label':9s} {'seed':>4s} {'decision':8s} {'gain dB':>8s}")
    for name, label, seed, kept, gain, right in table:
        print(f"{name:24s} {label or '-':9s} {seed:4d} {'keep' if kept else 'drop':8s} "
              f"{gain if gain is not None else float('nan'):8.2f} {'' if right is None else ('ok' if right else 'WRONG')}")
    wrong = sum(1 for *_, r in table if r is False)
    print(f"{len(table)} runs, {wrong} wrong")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    for name in ("evidence", "confusion"):
        p = sub.add_parser(name)
        p.add_argument("--data", required=True, nargs="+" if name == "confusion" else None)
        p.add_argument("--preset", default="quick")
        p.add_argument("--iterations", type=int, default=None)
        p.add_argument("--device", default=None)
        p.add_argument("--config", default=None, help="JSON overrides, as `warpgs train --config`")
        p.add_argument("--results", default=None, help="JSON-lines file for the rows (default "
                       "benchmarks/results/reflection_decision.jsonl)")
        p.add_argument("--commit", help="the commit measured, for a copy of the tree without git (the GPU machine)")
        if name == "evidence":
            p.add_argument("--seed", type=int, default=0)
            p.add_argument("--until", type=int, default=1400, help="stop after this iteration")
        else:
            p.add_argument("--seeds", default="0,1,2")
    args = ap.parse_args(argv)
    {"evidence": cmd_evidence, "confusion": cmd_confusion}[args.cmd](args)


if __name__ == "__main__":
    main()
