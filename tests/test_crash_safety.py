"""Crash safety with real subprocesses: SIGKILL a training run twice, resume, and get exactly the uninterrupted
result (CPU). The many-kill version is benchmarks/kill_resume.py."""

import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))

import kill_resume  # noqa: E402


def test_two_kills_then_resume_equals_uninterrupted(tmp_path):
    # kill as soon as iteration 20, then 50, is logged (checkpoints every 7): never racing the machine's speed
    res = kill_resume.run_kills(kills=2, iterations=80, seed=1, min_delay=0, max_delay=0, workdir=str(tmp_path),
                                kill_at=[20, 50])  # fmt: skip
    assert res["final_rc"] == 0, res["final_stderr"]
    assert res["kills"] == 2, res["log"]
    assert res["identical"], res["differing"]
    assert not res["stale_temp_files"]
