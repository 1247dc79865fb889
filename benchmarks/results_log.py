"""One append-only JSON-lines file per benchmark under ``benchmarks/results/``: every run of a benchmark script
appends one row with the measurement date, the commit, the device, the exact command line, the options in force
and the metrics. Tables in ``docs/performance.md`` are read off these rows.

    from results_log import append_row
    append_row("bench_train", device="cpu", options=vars(args), metrics={"psnr": 30.1})
"""

from __future__ import annotations

import datetime
import json
import os
import shlex
import subprocess
import sys

RESULTS_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")


def git_commit() -> str | None:
    """The checked-out commit (with ``+dirty`` when tracked files other than the results differ from it), or None
    outside git."""
    here = os.path.dirname(os.path.abspath(__file__))
    try:
        sha = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=here, capture_output=True, text=True,
                             check=True).stdout.strip()  # fmt: skip
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
                                ":!benchmarks/results"], cwd=os.path.dirname(here), capture_output=True, text=True,
                               check=True).stdout.strip()  # (the rows appended here do not make the code dirty)
    except (OSError, subprocess.CalledProcessError):
        return None
    return sha + ("+dirty" if dirty else "")


def device_name(device) -> str:
    """A readable name of a Warp device: the GPU's name on CUDA, the CPU model otherwise."""
    name = str(device)
    try:
        import warp as wp

        d = wp.get_device(device)
        if d.is_cuda:
            return d.name
    except Exception:  # noqa: BLE001 - a name is best effort
        pass
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return f"cpu: {line.split(':', 1)[1].strip()} x{os.cpu_count()}"
    except OSError:
        pass
    return name


def append_row(benchmark: str, *, device, options: dict, metrics: dict, command: str | None = None,
               date: str | None = None, commit: str | None = None, path: str | None = None) -> dict:  # fmt: skip
    """Append one row to ``benchmarks/results/<benchmark>.jsonl`` (or ``path``; ``"-"``: nowhere) and return it.
    ``command`` defaults to this process's command line; ``device`` is a Warp device or a name."""
    row = dict(
        date=date or datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        commit=commit if commit is not None else git_commit(),
        device=device if isinstance(device, str) else device_name(device),
        command=command if command is not None else shlex.join([os.path.basename(sys.executable)] + sys.argv),
        options=options,
        metrics=metrics,
    )
    if path == "-":
        return row
    path = path or os.path.join(RESULTS_DIR, f"{benchmark}.jsonl")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "a") as f:
        f.write(json.dumps(row, sort_keys=True, default=str) + "\n")
    return row
