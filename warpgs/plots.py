"""Training curves from ``metrics.jsonl``: loss, test PSNR, Gaussian count and reflective count (r > 0.1),
against iterations and against wall time, with the phases shaded. Every run writes ``curves.png`` beside its
``metrics.jsonl``; ``warpgs plot RUN [RUN...] --out FILE.png`` overlays several runs.

matplotlib is the optional extra ``warpgs[plot]``; without it :class:`PlotUnavailable` says how to get it."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np

from .atomic import atomic_path

METRICS_FILE = "metrics.jsonl"
CURVES_FILE = "curves.png"
INSTALL_HINT = "curves need matplotlib: pip install 'warpgs[plot]' (or pip install matplotlib)"
PHASE_COLOURS = {"bootstrap": "#d9d9d9", "discovery": "#fdd9a8", "refinement": "#c6dbef"}
RUN_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf")


class PlotUnavailable(RuntimeError):
    """matplotlib is not installed."""


@dataclass
class RunCurves:
    """One run's curves, read from its ``metrics.jsonl`` (what a resume, a rollback or the reflection decision's
    rewind redid counted once; the time it cost stays in the wall-time axis)."""

    name: str
    train: dict = field(default_factory=dict)  # iteration, elapsed, loss, gaussians: arrays
    reflective: dict = field(default_factory=dict)  # iteration, elapsed, count
    evals: dict = field(default_factory=dict)  # iteration, elapsed, psnr (the periodic test evaluation)
    final: dict | None = None  # the final evaluation on every test view: iteration, elapsed, psnr
    phases: list = field(default_factory=list)  # (phase, first iteration)

    def elapsed_at(self, iterations) -> np.ndarray:
        """Wall time (training seconds) at ``iterations``, interpolated between logged iterations."""
        it, el = self.train.get("iteration", np.zeros(0)), self.train.get("elapsed", np.zeros(0))
        if len(it) == 0:
            return np.zeros(len(np.atleast_1d(iterations)))
        return np.interp(iterations, np.concatenate([[0], it]), np.concatenate([[0.0], el]))


def metrics_path(run: str) -> str:
    """``run``'s metrics file: the run directory's ``metrics.jsonl``, or the file itself."""
    return os.path.join(run, METRICS_FILE) if os.path.isdir(run) else run


def read_run(run: str) -> RunCurves:
    """Parse ``run`` (a run directory or its metrics file). Raises OSError / ValueError for a missing or
    unreadable file."""
    path = metrics_path(run)
    records = []
    with open(path) as f:
        for n, line in enumerate(f, 1):
            line = line.strip()
            if not line:
                continue
            try:
                rec = json.loads(line)
            except ValueError:
                if n == 1:
                    raise ValueError(f"{path}: not a warpgs metrics file (line 1 is not JSON)") from None
                continue  # a line cut short by a kill
            if isinstance(rec, dict):
                records.append(rec)
    kept: list = []
    for rec in records:
        back_to = None
        if rec.get("event") == "resume":
            back_to = rec.get("iteration")
        elif rec.get("event") in ("rollback", "rewind"):  # (rewind: auto dropped reflection, back to the bootstrap)
            back_to = rec.get("to")
        if back_to is not None:  # what came after that state was redone: keep the latest account only
            kept = [r for r in kept if "iteration" not in r or r["iteration"] <= back_to]
        else:
            kept.append(rec)
    name = os.path.basename(os.path.dirname(os.path.abspath(path))) if os.path.isfile(path) else run
    out = RunCurves(name=name)
    train = [r for r in kept if r.get("event") == "train" and "loss" in r]
    cols = ("iteration", "elapsed", "loss", "gaussians")
    out.train = {k: np.asarray([float(r.get(k, np.nan)) for r in train]) for k in cols}
    refl = [r for r in train if "reflective" in r]
    out.reflective = {"iteration": np.asarray([r["iteration"] for r in refl], float),
                      "elapsed": np.asarray([r.get("elapsed", np.nan) for r in refl], float),
                      "count": np.asarray([r["reflective"] for r in refl], float)}  # fmt: skip
    evals = [r for r in kept if r.get("event") == "eval" and "psnr" in r]
    out.evals = {k: np.asarray([float(r.get(k, np.nan)) for r in evals])
                 for k in ("iteration", "elapsed", "psnr", "views")}  # fmt: skip
    finals = [r for r in kept if r.get("event") == "final_eval" and "psnr" in r]
    if finals:
        out.final = {k: float(finals[-1].get(k, np.nan)) for k in ("iteration", "elapsed", "psnr")}
    phases = [("bootstrap", 1)]
    for r in kept:
        if r.get("event") == "phase" and r.get("phase") in PHASE_COLOURS:
            if r.get("iteration", 0) <= 1:
                phases = []  # a continuation starts in refinement
            phases.append((r["phase"], int(r["iteration"])))
    out.phases = phases
    return out


def pyplot():
    """matplotlib's pyplot on the file-only backend; :class:`PlotUnavailable` without matplotlib."""
    try:
        import matplotlib
    except ImportError:
        raise PlotUnavailable(INSTALL_HINT) from None
    matplotlib.use("Agg")  # files only, never a window
    import matplotlib.pyplot as plt

    return plt


def _smooth(y: np.ndarray, width: int) -> np.ndarray:
    """Moving average over ``width`` points (shorter at the ends), NaN-free input."""
    if width <= 1 or len(y) < 3:
        return y
    k = np.ones(min(width, len(y)))
    return np.convolve(y, k, "same") / np.convolve(np.ones_like(y), k, "same")


def _phase_spans(run: RunCurves, end: float):
    """(phase, first iteration, last iteration) of ``run``'s phases up to iteration ``end``."""
    spans = []
    for i, (phase, start) in enumerate(run.phases):
        stop = run.phases[i + 1][1] if i + 1 < len(run.phases) else end
        if stop > start:
            spans.append((phase, start, stop))
    return spans


def plot_runs(runs: list, out_path: str, title: str | None = None) -> str:
    """Draw ``runs`` (:class:`RunCurves`) into one figure at ``out_path`` (PNG, written atomically). One run:
    its phases shaded; several: overlaid in colours, the first one's phases shaded and the others' phase
    starts dotted in their colour."""
    plt = pyplot()
    from matplotlib.patches import Patch
    from matplotlib.ticker import FuncFormatter

    rows = ("loss", "test PSNR (dB)", "Gaussians", "reflective Gaussians (r > 0.1)")
    fig, axes = plt.subplots(len(rows), 2, figsize=(13, 11), sharex="col", squeeze=False)
    many = len(runs) > 1
    for k, run in enumerate(runs):
        colour = RUN_COLOURS[k % len(RUN_COLOURS)]
        label = run.name
        tr = run.train
        for col, xkey in enumerate(("iteration", "elapsed")):
            ax = axes[:, col]
            if len(tr.get("iteration", [])):
                x, loss = tr[xkey], tr["loss"]
                ax[0].plot(x, loss, color=colour, alpha=0.25, lw=0.6)
                ax[0].plot(x, _smooth(loss, max(1, len(loss) // 60)), color=colour, lw=1.4, label=label)
                ax[2].plot(x, tr["gaussians"], color=colour, lw=1.4, label=label)
            ev = run.evals
            if len(ev.get("iteration", [])):
                views = f"periodic, {int(ev['views'][0])} views" if len(ev.get("views", [])) else "periodic"
                ax[1].plot(ev[xkey], ev["psnr"], "o-", color=colour, ms=3.5, lw=1.4,
                           label=label if many else views)  # fmt: skip
            if run.final is not None:
                ax[1].plot([run.final[xkey]], [run.final["psnr"]], "*", color=colour, ms=12, mec="black", mew=0.6)
                ax[1].annotate(f"{run.final['psnr']:.2f}", (run.final[xkey], run.final["psnr"]), ha="right",
                               textcoords="offset points", xytext=(-8, -14), fontsize=8, color=colour)  # fmt: skip
            rf = run.reflective
            if len(rf.get("iteration", [])):
                ax[3].plot(rf[xkey], rf["count"], color=colour, lw=1.4, label=label)
    _shade_phases(axes, runs)
    for col, key in enumerate(("iteration", "elapsed")):
        ends = [r.train[key][-1] for r in runs if len(r.train.get(key, []))]
        axes[0, col].set_xlim(0, max(ends) * 1.01 if ends and max(ends) > 0 else None)
    for r, name in enumerate(rows):
        axes[r, 0].set_ylabel(name)
        for ax in axes[r]:
            ax.grid(True, alpha=0.3, lw=0.5)
            if r == 0:
                ax.set_yscale("log")
            if r in (2, 3):
                ax.yaxis.set_major_formatter(FuncFormatter(_count_label))
            if not ax.lines:
                ax.text(0.5, 0.5, "not logged", transform=ax.transAxes, ha="center", va="center", color="grey")
    axes[-1, 0].set_xlabel("iteration")
    axes[-1, 1].set_xlabel("wall time (s of training)")
    axes[1, 0].plot([], [], "*", color="grey", ms=10, mec="black", mew=0.6, label="final (all test views)")
    axes[1, 0].legend(loc="lower right", fontsize=8)
    present = {p for p, _ in runs[0].phases}
    handles = [Patch(color=c, alpha=0.6, label=p) for p, c in PHASE_COLOURS.items() if p in present]
    if many:
        handles += [plt.Line2D([], [], color=RUN_COLOURS[k % len(RUN_COLOURS)], lw=2, label=r.name)
                    for k, r in enumerate(runs)]  # fmt: skip
    fig.legend(handles=handles, loc="upper center", ncol=min(len(handles), 6), frameon=False, fontsize=9,
               bbox_to_anchor=(0.5, 0.955))  # fmt: skip
    fig.suptitle(title or _title(runs), fontsize=12, y=0.985)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    return save_png(plt, fig, out_path)


def save_png(plt, fig, path: str) -> str:
    """Write ``fig`` to ``path`` as a PNG atomically (temporary file, then rename) and close it."""
    with atomic_path(path, ".png") as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
    return path


def _count_label(v, _pos):
    return f"{v / 1000:g}k" if abs(v) >= 1000 else f"{v:g}"


def _title(runs) -> str:
    if len(runs) > 1:
        return f"{len(runs)} runs"
    r = runs[0]
    parts = [r.name]
    if r.final is not None:
        parts.append(f"test PSNR {r.final['psnr']:.2f} dB at {int(r.final['iteration'])} its, "
                     f"{r.final['elapsed']:.0f} s")  # fmt: skip
    elif len(r.train.get("iteration", [])):
        parts.append(f"{int(r.train['iteration'][-1])} its, {r.train['elapsed'][-1]:.0f} s")
    return ": ".join(parts)


def _shade_phases(axes, runs):
    first = runs[0]
    end = float(first.train["iteration"][-1]) if len(first.train.get("iteration", [])) else 1.0
    for phase, start, stop in _phase_spans(first, end):
        e0, e1 = first.elapsed_at([start - 1, stop - 1])
        for ax in axes[:, 0]:
            ax.axvspan(start - 1, stop - 1, color=PHASE_COLOURS[phase], alpha=0.45, lw=0, zorder=0)
        for ax in axes[:, 1]:
            ax.axvspan(e0, e1, color=PHASE_COLOURS[phase], alpha=0.45, lw=0, zorder=0)
    for k, run in enumerate(runs[1:], 1):
        colour = RUN_COLOURS[k % len(RUN_COLOURS)]
        for _phase, start in run.phases[1:]:
            (e,) = run.elapsed_at([start - 1])
            for ax in axes[:, 0]:
                ax.axvline(start - 1, color=colour, ls=":", lw=1.0, zorder=1)
            for ax in axes[:, 1]:
                ax.axvline(e, color=colour, ls=":", lw=1.0, zorder=1)


def write_run_curves(run_dir: str) -> str:
    """``run_dir/curves.png`` from ``run_dir/metrics.jsonl``. Raises :class:`PlotUnavailable` without
    matplotlib."""
    pyplot()
    return plot_runs([read_run(run_dir)], os.path.join(run_dir, CURVES_FILE))
