"""benchmarks/gpu/peers.sh on CPU: its argument errors and an empty wait (its steps need the GPU machine)."""

import os
import subprocess

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_gpu_runner_arguments(tmp_path):
    runner = os.path.join(ROOT, "benchmarks", "gpu", "peers.sh")
    env = dict(os.environ, WP_DIR=str(tmp_path / "wp"))

    def run(*args):
        return subprocess.run(["bash", runner, *args], capture_output=True, text=True, env=env, timeout=60)

    assert run().returncode == 2 and "usage:" in run().stderr
    for args, needle in ((("bogus",), "unknown step"), (("wg-train", "sometimes", "lego"), "auto, on or off"),
                         (("dr-train", "lego"), "not built"), (("dr-build",), "not staged")):  # fmt: skip
        p = run(*args)
        assert p.returncode == 2 and p.stderr.startswith("warpgs: error: ") and needle in p.stderr, (args, p.stderr)
    for tag, args, needle in (("Bad", "--fresnel 0.1", "lower-case letters"), ("fr", "", "give its options")):
        env.update(WG_TAG=tag, WG_ARGS=args)
        p = run("wg-train", "on", "lego")
        assert p.returncode == 2 and p.stderr.startswith("warpgs: error: ") and needle in p.stderr, (tag, p.stderr)
    env.update(WG_TAG="", WG_ARGS="")
    assert run("wait", "1").returncode == 0  # no jobs
