"""The side-by-side tables of issue #31 from the rows score_renders.py wrote, and the speed ratio of two runs.

    python benchmarks/peers/peer_table.py table [--results FILE] [--tools warpgs,warpgs-on,3dgs,3dgs-dr]
    python benchmarks/peers/peer_table.py curve lego [--warpgs-run RUN] [--plot PNG]
    python benchmarks/peers/peer_table.py speed --authors DR_RUN --warpgs RUN [--at 10000] [--scene SCENE] [--note TEXT]

``table``: per scene and tool the latest row of its final iteration (PSNR, SSIM, normal MAE, training time), the
means over the specular scenes, and the targets (``--ours``, ``--authors``, ``--plain`` name the tools; the speed
target reads, for each scene, the latest ``peer_speed`` row of the longest span timed on it, and is met when the
slowest ratio is; every span is listed below it). ``curve``: PSNR
against iteration on one scene, from the rows of ``score_renders.py --iteration all`` and, with ``--warpgs-run``,
warpgs's periodic evaluations (its ``metrics.jsonl``, taken before each iteration's events: the settled points).
``speed``: seconds to reach iteration ``--at`` in each tool's training loop, timed alone on the same card: the
authors' from ``timing.json`` (its progress bar; ``elapsed_at``), warpgs's from ``metrics.jsonl`` (its ``train``
record, evaluations and checkpoints excluded); appends a row to ``benchmarks/results/peer_speed.jsonl``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from results_log import RESULTS_DIR, append_row  # noqa: E402

TARGETS_DB = dict(mean_gain=0.0, worst_scene=-0.3, plain_gain=1.0)  # issue #31
SPEED_TARGET = 5.0


class TableError(Exception):
    pass


def read_rows(path: str) -> list[dict]:
    if not os.path.isfile(path):
        raise TableError(f"{path}: no such file (score_renders.py writes it)")
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def final_rows(rows: list[dict]) -> dict[tuple[str, str], dict]:
    """(tool, scene) -> the latest row of the highest iteration (a row without an iteration is a final render)."""
    best = {}
    for r in rows:
        o = r["options"]
        if o.get("first_views"):  # a curve's point on a few test views, not a final score
            continue
        key = (o["tool"], o["scene"])
        rank = (float("inf") if o.get("iteration") is None else o["iteration"], r["date"])
        if key not in best or rank >= best[key][0]:
            best[key] = (rank, r)
    return {k: v[1] for k, v in best.items()}


def _f(x, spec="{:.2f}") -> str:
    return "-" if x is None else spec.format(x)


def speed_scene(row: dict) -> str:
    """The scene of a ``peer_speed`` row: its ``scene`` option, else its authors' run's folder (``dr_SCENE``, a
    ``_10k`` kind of suffix dropped)."""
    o = row["options"]
    if o.get("scene"):
        return o["scene"]
    name = os.path.basename(os.path.normpath(o.get("authors_run", "")))
    return re.sub(r"_\d+k$", "", name[3:] if name.startswith("dr_") else name)


def speed_spans(rows: list[dict]) -> dict[tuple[str, int], dict]:
    """(scene, iterations timed) -> the latest ``peer_speed`` row of that scene and span."""
    out = {}
    for r in rows:
        k = (speed_scene(r), r["options"]["at"])
        if k not in out or r["date"] >= out[k]["date"]:
            out[k] = r
    return out


def latest_speed(rows: list[dict]) -> dict:
    """scene -> the row the speed target reads: of the longest span timed on it (a whole schedule is the training
    time a user waits for; its first 10k iterations are a part of it), the latest."""
    return {s: r for (s, _), r in sorted(speed_spans(rows).items())}  # (sorted: each scene's longest span last)


def table(rows: list[dict], tools: list[str], ours: str, authors: str, plain: str, speed: list[dict]) -> str:
    fin = final_rows(rows)
    tools = list(tools) + sorted({t for t, _ in fin} - set(tools))  # variants (e.g. warpgs+fresnel01) after the named
    scenes = sorted({s for _, s in fin}, key=lambda s: (fin_label(fin, s) != "specular", s))
    out = ["| scene | label | tool | settings | PSNR | SSIM | normal MAE (deg) | train s | it/s | Gaussians |",
           "|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    any_shared = False
    for s in scenes:
        for t in tools:
            r = fin.get((t, s))
            if r is None:
                continue
            m, o = r["metrics"], r["options"]
            n = o.get("shared_card") or 1
            shared = f" (x{n})" if n > 1 and m.get("train_seconds") else ""
            any_shared = any_shared or bool(shared)
            out.append(f"| {s} | {o.get('label') or '-'} | {t} | {o['settings'] or '-'} | {_f(m['psnr'])} | "
                       f"{_f(m['ssim'], '{:.4f}')} | {_f(m['normal_mae_deg'])} | "
                       f"{_f(m.get('train_seconds'), '{:.0f}')}{shared} | {_f(m.get('it_per_s'), '{:.1f}')}{shared} | "
                       f"{m.get('gaussians', '-')} |")  # fmt: skip
    for s in scenes:  # every tool must have been scored against the same ground truth
        hashes = {r["options"].get("gt_hash") for (_, sc), r in fin.items() if sc == s} - {None}
        if len(hashes) > 1:
            out.append(f"| {s} | WARNING | the rows were scored against {len(hashes)} different ground truths "
                       f"(gt_hash {', '.join(sorted(hashes))}) |||||||")  # fmt: skip
    if any_shared:
        out.append("\n(xN): trained while N trainings shared the card: a time, not a speed (the speed row has that).")
    spec = [s for s in scenes if fin_label(fin, s) == "specular"]

    def per_scene(tool, key):
        return {s: fin[(tool, s)]["metrics"][key] for s in spec if (tool, s) in fin}

    out += ["", "| mean over the specular scenes | scenes | PSNR | SSIM | normal MAE (deg) |", "|---|---|---|---|---|"]
    for t in tools:
        p, q, n = per_scene(t, "psnr"), per_scene(t, "ssim"), per_scene(t, "normal_mae_deg")
        if p:
            nn = [v for v in n.values() if v is not None]
            out.append(f"| {t} | {len(p)} | {_f(sum(p.values()) / len(p))} | {_f(sum(q.values()) / len(q), '{:.4f}')} | "
                       f"{_f(sum(nn) / len(nn) if nn else None)} |")  # fmt: skip
    out += ["", "| target (#31) | measured | met |", "|---|---|---|"]
    ours_p, auth_p, plain_p = per_scene(ours, "psnr"), per_scene(authors, "psnr"), per_scene(plain, "psnr")
    ours_n, auth_n = per_scene(ours, "normal_mae_deg"), per_scene(authors, "normal_mae_deg")

    def line(name, diffs, ok, unit="dB"):
        if not diffs:
            out.append(f"| {name} | no rows | - |")
            return
        worst = min(diffs, key=diffs.get)
        out.append(f"| {name} | worst {worst} {diffs[worst]:+.2f} {unit} "
                   f"({', '.join(f'{s} {d:+.2f}' for s, d in sorted(diffs.items()))}) | {'yes' if ok(diffs[worst]) else 'NO'} |")  # fmt: skip

    both = [s for s in ours_p if s in auth_p]
    if both:
        gain = sum(ours_p[s] - auth_p[s] for s in both) / len(both)
        out.append(f"| {ours} at least as good as {authors} on average (specular) | {gain:+.2f} dB over {len(both)} "
                   f"scenes | {'yes' if gain >= TARGETS_DB['mean_gain'] else 'NO'} |")  # fmt: skip
    line(f"{ours} never more than 0.3 dB below {authors} (specular)", {s: ours_p[s] - auth_p[s] for s in both},
         lambda d: d >= TARGETS_DB["worst_scene"])  # fmt: skip
    line(f"{ours} normal MAE at most {authors}'s (specular; {authors} minus {ours})",
         {s: auth_n[s] - ours_n[s] for s in ours_n if s in auth_n and None not in (ours_n[s], auth_n[s])},
         lambda d: d >= 0.0, unit="deg")  # fmt: skip
    line(f"{ours} beats {plain} by at least 1 dB (specular)", {s: ours_p[s] - plain_p[s] for s in ours_p if s in plain_p},
         lambda d: d >= TARGETS_DB["plain_gain"])  # fmt: skip
    by_scene = latest_speed(speed)
    if by_scene:
        worst = min(by_scene, key=lambda s: by_scene[s]["metrics"]["ratio"])
        each = ", ".join(f"{s} {r['metrics']['ratio']:.2f}x ({r['metrics']['authors_seconds']:.0f} vs "
                         f"{r['metrics']['warpgs_seconds']:.0f} s to iteration {r['options']['at']}, {r['device']})"
                         for s, r in sorted(by_scene.items()))  # fmt: skip
        ok = by_scene[worst]["metrics"]["ratio"] >= SPEED_TARGET
        out.append(f"| {ours} trains at least 5x faster than {authors} | worst {worst} "
                   f"{by_scene[worst]['metrics']['ratio']:.2f}x ({each}) | {'yes' if ok else 'NO'} |")  # fmt: skip
        spans = speed_spans(speed)
        if len(spans) > len(by_scene):
            out.append("\nEvery span timed: " + "; ".join(
                f"{s} to iteration {at} {r['metrics']['ratio']:.2f}x ({r['metrics']['authors_seconds']:.0f} vs "
                f"{r['metrics']['warpgs_seconds']:.1f} s, {r['device']})" for (s, at), r in sorted(spans.items())) + ".")
        for (s, at), r in sorted(spans.items()):
            if r["options"].get("note"):
                out.append(f"\n{s} to iteration {at}: {r['options']['note']}")
            if "trial" in r["metrics"]:
                out.append(f"\n{s} to iteration {at}: {trial_text(r['metrics']['trial'])}")
    else:
        out.append(f"| {ours} trains at least 5x faster than {authors} | no peer_speed row | - |")
    return "\n".join(out)


def fin_label(fin, scene):
    return next((r["options"].get("label") for (_, s), r in fin.items() if s == scene), None)


def warpgs_records(run: str) -> tuple[dict | None, list[dict], list[dict]]:
    """A warpgs run's ``metrics.jsonl`` as (rewind, trial, kept): without a rewind (None, [], every record); after
    ``--reflection auto`` dropped reflection, the records up to its rewind (the evaluation of the rewound
    iteration, logged just after it, included) and the ones after."""
    path = os.path.join(run, "metrics.jsonl")
    if not os.path.isfile(path):
        raise TableError(f"{path}: no such file (a warpgs run directory?)")
    with open(path) as f:
        recs = [json.loads(x) for x in f if x.strip()]
    rewind = next((r for r in recs if r.get("event") == "rewind"), None)
    if rewind is None:
        return None, [], recs
    cut = recs.index(rewind) + 1
    while cut < len(recs) and recs[cut].get("event") == "eval" and recs[cut]["iteration"] == rewind["iteration"]:
        cut += 1
    return rewind, recs[:cut], recs[cut:]


def by_iteration(recs: list[dict], event: str, field: str) -> dict[int, float]:
    return {r["iteration"]: r[field] for r in recs if r.get("event") == event}


def kept_path(rewind: dict | None, before: dict, after: dict) -> tuple[dict, dict]:
    """(the values along the path a run kept, the discovery trial's own) of one quantity by iteration, from its
    values before and after the rewind (:func:`warpgs_records`; without a rewind everything is ``after``)."""
    if rewind is None:
        return after, {}
    to = rewind["to"]
    return {**{i: v for i, v in before.items() if i <= to}, **after}, {i: v for i, v in before.items() if i > to}


def curve_points(rows: list[dict], scene: str, warpgs_run: str | None) -> dict[str, dict[int, float]]:
    """Test PSNR by iteration for each tool's rows of ``scene`` and, from a warpgs run, its periodic evaluations
    (the kept path, and a rewound discovery trial's as its own series)."""
    pts: dict[str, dict[int, float]] = {}
    mine = [r for r in rows if r["options"]["scene"] == scene and r["options"].get("iteration") is not None]
    subset = {(r["options"]["tool"], r["options"]["iteration"]): r["options"]["first_views"]
              for r in mine if r["options"].get("first_views")}  # fmt: skip
    for r in mine:
        o = r["options"]
        if not o.get("first_views") and subset.get((o["tool"], o["iteration"]), 0) >= r["metrics"]["views"]:
            continue  # (its curve's point there covers the same views)
        name = o["tool"] + (f" (first {o['first_views']} test views)" if o.get("first_views") else "")
        pts.setdefault(name, {})[o["iteration"]] = r["metrics"]["psnr"]
    if warpgs_run:
        rewind, trial_recs, kept_recs = warpgs_records(warpgs_run)
        counts = {r["views"] for r in trial_recs + kept_recs if r.get("event") == "eval" and r.get("views")}
        on = f", first {counts.pop()} test views" if len(counts) == 1 else ""
        kept, trial = kept_path(rewind, by_iteration(trial_recs, "eval", "psnr"), by_iteration(kept_recs, "eval", "psnr"))
        pts[f"warpgs (periodic eval{on})"] = kept
        if trial:
            pts[f"warpgs discovery trial (rewound{on})"] = trial
    if not pts:
        raise TableError(f"no rows with an iteration for scene {scene!r} (score_renders.py --iteration all)")
    return pts


def curve(pts: dict[str, dict[int, float]]) -> str:
    tools = sorted(pts)
    its = sorted({i for p in pts.values() for i in p})
    out = ["| iteration | " + " | ".join(tools) + " |", "|---" * (len(tools) + 1) + "|"]
    out += [f"| {i} | " + " | ".join(_f(pts[t].get(i)) for t in tools) + " |" for i in its]
    return "\n".join(out)


def plot_curve(pts: dict[str, dict[int, float]], scene: str, path: str) -> str:
    """The curve as a PNG at ``path`` (written atomically); needs the ``plot`` extra (matplotlib)."""
    from warpgs.plots import RUN_COLOURS, PlotUnavailable, pyplot, save_png

    try:
        plt = pyplot()
    except PlotUnavailable as e:
        raise TableError(str(e)) from None
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for k, name in enumerate(sorted(pts)):
        its = sorted(pts[name])
        ax.plot(its, [pts[name][i] for i in its], "o--" if "trial" in name else "o-", ms=3.5, lw=1.4,
                color=RUN_COLOURS[k % len(RUN_COLOURS)], label=name)  # fmt: skip
    ax.set_xlabel("iteration")
    ax.set_ylabel("test PSNR (dB)")
    ax.set_title(f"{scene}: test PSNR against iteration")
    ax.grid(True, alpha=0.3, lw=0.5)
    ax.legend(loc="lower right", fontsize=9)
    fig.tight_layout()
    return save_png(plt, fig, path)


def trial_text(t: dict) -> str:
    """The speed row's note on a run whose ``--reflection auto`` dropped reflection (its trial is in its time)."""
    txt = f"warpgs's time includes its discovery trial (iterations {t['rewound_to'] + 1}-{t['rewound_from']}, then the rewind"
    txt += f": {t['seconds']:.1f} s)" if "seconds" in t else ")"
    if "reflective_at" in t:
        txt += (f"; over its first {t['reflective_at']} iterations, reflection on as in the authors' method: "
                f"{t['authors_seconds_at']:.0f} vs {t['reflective_seconds']:.1f} s, {t['reflective_ratio']:.2f}x")
    return txt + "."


def speed(authors_run: str, warpgs_run: str, at: int, scene: str | None = None,
          note: str | None = None) -> tuple[dict, dict, str | None]:
    tpath = os.path.join(authors_run, "timing.json")
    try:
        with open(tpath) as f:
            t = json.load(f)
    except (OSError, ValueError) as e:
        raise TableError(f"{tpath}: not readable ({e})") from None
    ea = {int(k): v for k, v in (t.get("elapsed_at") or {}).items()}
    if at in ea:
        a = float(ea[at])
    elif t.get("iterations") == at and t.get("train_seconds"):
        a = float(t["train_seconds"])
    else:
        raise TableError(f"{tpath}: its training did not reach iteration {at}")
    rewind, trial_recs, kept_recs = warpgs_records(warpgs_run)
    before, after = by_iteration(trial_recs, "train", "elapsed"), by_iteration(kept_recs, "train", "elapsed")
    kept = kept_path(rewind, before, after)[0]
    if at not in kept:
        raise TableError(f"{os.path.join(warpgs_run, 'metrics.jsonl')}: no train record at iteration {at} (not reached, "
                         "or not a multiple of 10)")
    w = kept[at]
    metrics = dict(authors_seconds=a, warpgs_seconds=w, ratio=a / w, authors_it_per_s=at / a, warpgs_it_per_s=at / w)
    if rewind:  # --reflection auto dropped reflection: its discovery trial is in warpgs's time
        frm, to = rewind["iteration"], rewind["to"]
        trial = dict(rewound_from=frm, rewound_to=to)
        post = sorted(after)
        if to in before and len(post) >= 2:  # its seconds: from `to` to the rewind, the decision included
            first = post[0] - to  # (the kept iterations up to the first record after the rewind taken out)
            trial["seconds"] = after[post[0]] - before[to] - (after[post[1]] - after[post[0]]) * first / (post[1] - post[0])
        k = max((i for i in ea if i <= frm and i in before), default=None)
        if k:  # the same iterations with reflection on, before the decision: the authors' method on both sides
            trial.update(reflective_at=k, reflective_seconds=before[k], authors_seconds_at=float(ea[k]),
                         reflective_ratio=float(ea[k]) / before[k])  # fmt: skip
        metrics["trial"] = trial
    options = dict(at=at, authors_run=os.path.abspath(authors_run), warpgs_run=os.path.abspath(warpgs_run),
                   authors_settings=t.get("settings"), note=note)  # fmt: skip
    options["scene"] = scene or speed_scene(dict(options=options))
    return metrics, options, t.get("gpu")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    default = os.path.join(RESULTS_DIR, "peer_scores.jsonl")
    t = sub.add_parser("table")
    t.add_argument("--results", default=default)
    t.add_argument("--speed-results", default=os.path.join(RESULTS_DIR, "peer_speed.jsonl"))
    t.add_argument("--tools", default="warpgs,warpgs-on,3dgs,3dgs-dr", help="column order (tool names in the rows; the others follow)")
    t.add_argument("--ours", default="warpgs")
    t.add_argument("--authors", default="3dgs-dr")
    t.add_argument("--plain", default="3dgs")
    c = sub.add_parser("curve")
    c.add_argument("scene")
    c.add_argument("--results", default=default)
    c.add_argument("--warpgs-run", metavar="RUN")
    c.add_argument("--plot", metavar="PNG", help="also draw the curve into this PNG (needs matplotlib)")
    s = sub.add_parser("speed")
    s.add_argument("--authors", required=True, metavar="DR_RUN", help="dr_authors.sh train's OUT")
    s.add_argument("--warpgs", required=True, metavar="RUN", help="warpgs run directory")
    s.add_argument("--at", type=int, default=10_000)
    s.add_argument("--scene", help="the scene (default: from the authors' run folder, dr_SCENE)")
    s.add_argument("--results", help="JSON-lines file (default benchmarks/results/peer_speed.jsonl; '-': none)")
    s.add_argument("--commit", help="the commit measured, where this copy of the tree has no git")
    s.add_argument("--note", help="how the pair was timed, where not back to back on one machine (in the row and "
                   "the table)")  # fmt: skip
    args = ap.parse_args(argv)
    try:
        if args.cmd == "table":
            sp = read_rows(args.speed_results) if os.path.isfile(args.speed_results) else []
            tools = [x for x in args.tools.split(",") if x]
            print(table(read_rows(args.results), tools, args.ours, args.authors, args.plain, sp))
        elif args.cmd == "curve":
            pts = curve_points(read_rows(args.results), args.scene, args.warpgs_run)
            print(curve(pts))
            if args.plot:
                print(f"curve: {plot_curve(pts, args.scene, args.plot)}")
        else:
            metrics, options, gpu = speed(args.authors, args.warpgs, args.at, args.scene, args.note)
            append_row("peer_speed", device=gpu or "unknown", options=options, metrics=metrics, path=args.results,
                       commit=args.commit)  # fmt: skip
            print(f"to iteration {args.at}: 3dgs-dr {metrics['authors_seconds']:.1f} s ({metrics['authors_it_per_s']:.1f} "
                  f"it/s), warpgs {metrics['warpgs_seconds']:.1f} s ({metrics['warpgs_it_per_s']:.1f} it/s): "
                  f"{metrics['ratio']:.2f}x")  # fmt: skip
            if "trial" in metrics:
                print(trial_text(metrics["trial"]))
    except TableError as e:
        print(f"warpgs: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
