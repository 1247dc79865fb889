"""Running a training job: progress bar, JSON-lines metrics, periodic evaluation and checkpoints, Ctrl-C,
and the final summary. The state machine itself is :class:`warpgs.train.Trainer`."""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time

from tqdm import tqdm

from . import checkpoint as ckpt
from . import profiling
from .atomic import atomic_open
from .config import TrainConfig
from .dataset import Dataset
from .train import Phase, Trainer

METRICS_FILE = "metrics.jsonl"
SUMMARY_FILE = "summary.json"
LOG_EVERY = 10  # [ours] iterations between metrics-log lines (loss is read back only then)
REFLECTIVE_EVERY = 100  # [ours] iterations between logged counts of reflective Gaussians (a read-back of refl)


def write_json_atomic(path: str, obj) -> None:
    with atomic_open(path, suffix=".json") as f:
        json.dump(obj, f, indent=2, sort_keys=True, default=float)
        f.write("\n")


class RunLog:
    """Appends JSON lines to ``metrics.jsonl`` (one record per event, loss lines every LOG_EVERY iterations)."""

    def __init__(self, out_dir: str):
        self.path = os.path.join(out_dir, METRICS_FILE)
        self.file = open(self.path, "a")

    def __call__(self, record: dict):
        self.file.write(json.dumps(record, sort_keys=True, default=float) + "\n")
        self.file.flush()

    def close(self):
        self.file.close()


def _bar_text(trainer, rec: dict, last_eval) -> str:
    """The progress bar's postfix: phase, loss, the latest periodic test PSNR with its iteration, count."""
    psnr = "" if last_eval is None else f" test_psnr@{last_eval[0]}={last_eval[1]:.2f}"
    return f"{trainer.phase.value} loss={rec['loss']:.4f}{psnr} n={trainer.gaussians.count}"


class CheckpointWriteError(OSError):
    """The final checkpoint could not be written (the previous complete one is kept)."""


def _save_or_warn(trainer, ckpt_dir, log):
    """Write a checkpoint; on a full or read-only disk report it and go on (the previous file is intact)."""
    try:
        return trainer.save_checkpoint(ckpt_dir)
    except OSError as e:
        msg = f"checkpoint at iteration {trainer.iteration} not written: {e.strerror or e}"
        print(f"warpgs: warning: {msg}; the last complete checkpoint is kept", file=sys.stderr)
        try:
            log(dict(event="checkpoint_failed", iteration=trainer.iteration, error=str(e)))
        except OSError:
            pass
        return None


class _StopOnSigint:
    """The first Ctrl-C asks the loop to stop after the current iteration (so the checkpoint is consistent);
    a second one interrupts at once."""

    def __init__(self):
        self.requested = False
        self._previous = None
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)

    def _handle(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def restore(self):
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None


def _curves(out_dir: str, noted: list):
    """Redraw ``curves.png``; without matplotlib say once how to get it, and never stop a run over a plot."""
    from .plots import PlotUnavailable, write_run_curves

    try:
        write_run_curves(out_dir)
    except PlotUnavailable as e:
        if not noted:
            print(f"warpgs: note: no curves.png: {e}", file=sys.stderr)
            noted.append(True)
    except (OSError, ValueError, RuntimeError) as e:
        print(f"warpgs: warning: curves.png not written: {e}", file=sys.stderr)


def run_training(dataset: Dataset, cfg: TrainConfig, out_dir: str, device, *, resume: str | None = None,
          progress: bool = True, stop_after: int | None = None, init_params: dict | None = None,
          init_envmap=None, continuation: bool = False, extend_to: int | None = None,
          curves: bool = True) -> dict:  # fmt: skip
    """Train (or continue a run from ``resume``: a checkpoint file or a run directory) and return the summary.
    ``stop_after`` ends the run after that many iterations in total (a checkpoint is written), for tests and
    interrupted-run experiments. ``init_params`` (raw parameters, e.g. from a PLY) and ``init_envmap`` replace
    the initialisation; ``continuation``: they are a trained model, refined from the first iteration (``cfg``
    from :func:`warpgs.continuation.continuation_config`). ``extend_to``: a resumed run goes on to that many
    iterations (:meth:`Trainer.extend_schedule`; at least its schedule's total). ``curves``: keep
    ``curves.png`` up to date (at every checkpoint and at the end)."""
    meta = arrays = None
    if resume is not None:  # read before anything is written: a bad checkpoint leaves no trace
        path = ckpt.resolve(resume)
        meta, arrays = ckpt.load(path)
        if meta["dataset"] != dataset.fingerprint():
            raise ckpt.CheckpointError(f"{path}: it was trained on another dataset ({meta.get('dataset_source')})")
        try:  # a resumed run continues with the config it started with
            cfg = TrainConfig.from_dict(meta["config"])
        except ValueError as e:
            raise ckpt.CheckpointError(f"{path}: its config cannot be trained by this warpgs ({e})") from None
        if extend_to is not None and extend_to < cfg.schedule.total:
            raise ckpt.CheckpointError(f"{path}: its schedule ends at iteration {cfg.schedule.total}; a resumed run "
                                       f"can be extended, not shortened (asked for {extend_to})")  # fmt: skip
    os.makedirs(out_dir, exist_ok=True)
    ckpt_dir = os.path.join(out_dir, "checkpoints")
    ckpt.remove_stale_temps(ckpt_dir)
    log = RunLog(out_dir)
    fresh = meta is None
    trainer = Trainer(dataset, cfg, device, log=log, init_params=init_params if fresh else None,
                      init_envmap=init_envmap if fresh else None)  # fmt: skip
    if meta is not None:
        trainer.load_state(meta, arrays, source=path)
        log(dict(event="resume", iteration=trainer.iteration, checkpoint=path))
        if extend_to is not None and extend_to > trainer.schedule.total:
            trainer.extend_schedule(extend_to)
    elif continuation:
        trainer.continue_refinement()
    noted: list = []
    s = cfg.schedule
    end = s.total if stop_after is None else min(s.total, stop_after)
    bar = tqdm(total=s.total, initial=trainer.iteration, disable=not progress, dynamic_ncols=True, unit="it")
    last_eval = None  # (iteration, test PSNR) of the latest periodic evaluation, for the progress bar
    counted_reflective = False
    rb = cfg.robustness
    trainer.snapshot()
    stop = _StopOnSigint()
    evals = []  # (record, seconds) of the evaluation of this iteration

    def evaluate_before_events(it: int):
        """The periodic test eval sees the model before that iteration's events: an opacity reset or a normal
        propagation rewrites every opacity, and right after one the test PSNR measures the event, not the model."""
        nonlocal last_eval
        if s.eval_every and it % s.eval_every == 0 and dataset.test:
            t = time.perf_counter()
            with profiling.suspended():  # (not training time: the runner takes it out of the step's)
                ev = trainer.evaluate(dataset.test[: cfg.eval_views])
            trainer.last_psnr = ev["psnr"]
            last_eval = (it, ev["psnr"])
            evals.append((dict(event="eval", iteration=it, **ev), time.perf_counter() - t))

    trainer.before_events = evaluate_before_events
    try:
        while trainer.iteration < end and not stop.requested:
            t0 = time.perf_counter()
            evals.clear()
            before = trainer.iteration
            trainer.step()
            step_seconds = time.perf_counter() - t0 - sum(sec for _, sec in evals)
            it = trainer.iteration
            if it < before:  # the reflection decision went back to the end of the bootstrap
                bar.n = it
                trainer.train_seconds += step_seconds
                for rec, _ in evals:
                    log(dict(rec, elapsed=trainer.train_seconds))
                continue
            if trainer.phase == Phase.DONE:
                break
            if it % rb.check_every == 0 or it % rb.snapshot_every == 0:
                with profiling.stage("nonfinite_check", trainer.device):
                    bad = trainer.nonfinite()
                if bad:
                    trainer.rollback(bad)  # raises TrainingDiverged when it keeps failing
                    bar.n = trainer.iteration
                    continue
                if it % rb.snapshot_every == 0:
                    with profiling.stage("snapshot", trainer.device):
                        trainer.snapshot()
                    trainer.passed_snapshot()
            if it % LOG_EVERY == 0 or it == end:
                tok = profiling.begin(trainer.device)
                vals = trainer._last_values.numpy()  # the one host sync of a logged iteration
                rec = dict(event="train", iteration=it, phase=trainer.phase.value, loss=float(vals[0]),
                           l1=float(vals[1]), ssim=float(vals[2]), gaussians=trainer.gaussians.count,
                           elapsed=trainer.train_seconds + step_seconds)  # fmt: skip
                if it % REFLECTIVE_EVERY == 0 or it == end or not counted_reflective:
                    rec["reflective"] = trainer.count_reflective()
                    counted_reflective = True
                log(rec)
                bar.set_postfix_str(_bar_text(trainer, rec, last_eval), refresh=False)
                bar.update(LOG_EVERY if it % LOG_EVERY == 0 else it % LOG_EVERY)
                profiling.end(tok, "log")
            trainer.train_seconds += step_seconds
            for rec, _ in evals:
                log(dict(rec, elapsed=trainer.train_seconds))
            if s.checkpoint_every and it % s.checkpoint_every == 0:
                with profiling.stage("checkpoint", trainer.device):
                    _save_or_warn(trainer, ckpt_dir, log)
                if curves:
                    _curves(out_dir, noted)
    finally:
        stop.restore()
        bar.close()
    interrupted = stop.requested
    with profiling.stage("checkpoint", trainer.device):
        path = _save_or_warn(trainer, ckpt_dir, log)
    if path is None:
        raise CheckpointWriteError(f"could not write the final checkpoint to {ckpt_dir} (disk full or not "
                                   f"writable); the last complete checkpoint there is kept")  # fmt: skip
    summary = trainer.summary()
    summary.update(checkpoint=path, interrupted=interrupted, device=str(trainer.device), preset=cfg.preset,
                   dataset=dataset.source)  # fmt: skip
    if not interrupted and trainer.iteration >= s.total and dataset.test:
        with profiling.suspended():
            summary["test"] = trainer.evaluate(dataset.test)
        log(dict(event="final_eval", iteration=trainer.iteration, elapsed=trainer.train_seconds, **summary["test"]))
    write_json_atomic(os.path.join(out_dir, SUMMARY_FILE), summary)
    log.close()
    if curves:
        _curves(out_dir, noted)
    if interrupted:
        raise KeyboardInterrupt
    return summary
