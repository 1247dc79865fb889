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


def test_trainings_spread_over_the_cards(tmp_path):
    """With CARDS=2 each detached training takes the card with the fewest running ones; the card is recorded."""
    runner = os.path.join(ROOT, "benchmarks", "gpu", "peers.sh")
    wp = tmp_path / "wp"
    for s in ("a", "b", "c"):
        (wp / "pbr512" / s).mkdir(parents=True)
        (wp / "pbr512" / s / "transforms_train.json").write_text("{}")
    (wp / "env.sh").write_text("")
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    fake = bin_dir / "warpgs"
    fake.write_text('#!/bin/sh\necho "card $CUDA_VISIBLE_DEVICES"\nsleep 3\n')
    fake.chmod(0o755)
    env = dict(os.environ, WP_DIR=str(wp), CARDS="2", DEVICE="cpu", PATH=f"{bin_dir}:{os.environ['PATH']}")
    p = subprocess.run(["bash", runner, "wg-train", "auto", "a", "b", "c"], capture_output=True, text=True, env=env,
                       timeout=60)  # fmt: skip
    assert p.returncode == 0, p.stdout + p.stderr
    jobs = wp / "peers" / "jobs"
    assert [(jobs / f"wg_auto_{s}" / "card").read_text().strip() for s in "abc"] == ["0", "1", "0"]
    p = subprocess.run(["bash", runner, "wait", "30"], capture_output=True, text=True, env=env, timeout=60)
    assert p.returncode == 0, p.stdout + p.stderr
    assert (jobs / "wg_auto_b" / "log").read_text().strip() == "card 1"
