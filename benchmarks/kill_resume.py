"""Crash safety: SIGKILL ``warpgs train`` at random moments (checkpoint writes included), ``--resume`` each time,
and check the finished run equals an uninterrupted one exactly (CPU).

    python benchmarks/kill_resume.py --kills 20

Each kill lands after a random delay; the run is configured to checkpoint every few iterations, so many kills
fall during or between checkpoint writes. Prints a table and appends one row to
``benchmarks/results/kill_resume.jsonl`` (``--results``: another file, ``-``: none).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from results_log import append_row  # noqa: E402


def train_cmd(out, data, iterations, cfg_path, resume):
    cmd = [sys.executable, "-m", "warpgs.cli.main", "train", data, "--out", out, "--iterations", str(iterations),
           "--preset", "quick", "--no-progress", "--device", "cpu", "--config", cfg_path]  # fmt: skip
    if resume:
        cmd += ["--resume", out]
    return cmd


def newest(out):
    d = os.path.join(out, "checkpoints")
    names = sorted(n for n in os.listdir(d) if n.startswith("ckpt_") and n.endswith(".npz")) if os.path.isdir(d) else []
    return os.path.join(d, names[-1]) if names else None


def compare(a, b) -> list[str]:
    from warpgs import checkpoint as ckpt

    ma, xa = ckpt.load(a)
    mb, xb = ckpt.load(b)
    diffs = [k for k in xa if k not in xb or not np.array_equal(xa[k], xb[k])]
    for k in ("iteration", "phase", "phase_history", "rng", "num_gaussians", "best_reflective"):
        if ma[k] != mb[k]:
            diffs.append(f"meta.{k}")
    return diffs


def _logged_iteration(out) -> int:
    path = os.path.join(out, "metrics.jsonl")
    if not os.path.exists(path):
        return 0
    last = 0
    with open(path) as f:
        for line in f:
            try:
                rec = json.loads(line)
            except ValueError:  # a line being written
                continue
            if rec.get("event") == "train":
                last = rec["iteration"]
    return last


def run_kills(kills: int, iterations: int, seed: int, min_delay: float, max_delay: float, workdir: str,
              kill_at: list | None = None) -> dict:  # fmt: skip
    """SIGKILL after a random delay in [min_delay, max_delay] s, or (``kill_at``, for tests that must not race
    the machine's speed) as soon as the run has logged that iteration; resume after each kill."""
    from warpgs.data_tools.synthetic import generate

    rng = random.Random(seed)
    data = generate(os.path.join(workdir, "scene"), "reflective", width=24, height=24, n_train=8, n_test=2)
    cfg_path = os.path.join(workdir, "cfg.json")
    with open(cfg_path, "w") as f:
        json.dump({"init": {"random_points": 600}, "reflection": {"envmap_resolution": 8, "mode": "on"},
                   "schedule": {"checkpoint_every": 7}}, f)  # fmt: skip
    ref_out = os.path.join(workdir, "reference")
    t0 = time.time()
    subprocess.run(train_cmd(ref_out, data, iterations, cfg_path, False), check=True, capture_output=True)
    ref_seconds = time.time() - t0
    out = os.path.join(workdir, "killed")
    log = []
    for k in range(kills):
        resume = newest(out) is not None
        p = subprocess.Popen(train_cmd(out, data, iterations, cfg_path, resume), stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE)  # fmt: skip
        delay = rng.uniform(min_delay, max_delay)
        finished = False
        if kill_at is not None:
            t_start = time.time()
            while p.poll() is None and _logged_iteration(out) < kill_at[k]:
                time.sleep(0.02)
            delay = time.time() - t_start
            finished = p.poll() is not None
            if not finished:
                p.send_signal(signal.SIGKILL)
                p.wait()
        else:
            try:
                p.wait(timeout=delay)
                finished = True
            except subprocess.TimeoutExpired:
                p.send_signal(signal.SIGKILL)
                p.wait()
        ck = newest(out)
        log.append(dict(kill=k, delay_s=round(delay, 3), finished_before_kill=finished, rc=p.returncode,
                        newest=os.path.basename(ck) if ck else None))  # fmt: skip
        if finished:
            break
    final = subprocess.run(train_cmd(out, data, iterations, cfg_path, newest(out) is not None), capture_output=True,
                           text=True)  # fmt: skip
    diffs = compare(newest(ref_out), newest(out)) if final.returncode == 0 else ["final run failed"]
    stale = [n for n in os.listdir(os.path.join(out, "checkpoints")) if n.endswith(".tmp")]
    return dict(kills=sum(not r["finished_before_kill"] for r in log), iterations=iterations,
                reference_seconds=ref_seconds, final_rc=final.returncode, final_stderr=final.stderr[-2000:],
                identical=not diffs, differing=diffs, stale_temp_files=stale, log=log)  # fmt: skip


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kills", type=int, default=20)
    ap.add_argument("--iterations", type=int, default=150)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--min-delay", type=float, default=2.0, help="seconds (Warp's start-up is ~1-2 s of it)")
    ap.add_argument("--max-delay", type=float, default=6.0)
    ap.add_argument("--results", default=None,
                        help="JSON-lines file for the row (default results/kill_resume.jsonl; '-': none)")
    args = ap.parse_args(argv)
    work = tempfile.mkdtemp(prefix="warpgs_kill_")
    try:
        res = run_kills(args.kills, args.iterations, args.seed, args.min_delay, args.max_delay, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(f"{'kill':>4} {'delay s':>8} {'newest checkpoint after the kill':>34}")
    for r in res["log"]:
        print(f"{r['kill']:>4} {r['delay_s']:>8.2f} {str(r['newest']):>34}" + ("  (finished)" if r["finished_before_kill"] else ""))
    print(f"kills: {res['kills']}  final rc: {res['final_rc']}  identical to the uninterrupted run: {res['identical']}"
          f"  stale temp files: {len(res['stale_temp_files'])}")  # fmt: skip
    if res["differing"]:
        print("differing:", ", ".join(res["differing"]))
    if args.results != "-":
        append_row("kill_resume", device="cpu", path=args.results, metrics=res,
                   options={k: v for k, v in vars(args).items() if k != "results"})
    return 0 if res["identical"] and res["final_rc"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
