"""benchmarks/gpu/peers.sh on CPU: its argument errors, an empty wait, the cards trainings take, and warpgs's side
of a period end to end on a tiny scene (the authors' side needs the GPU machine)."""

import json
import os
import subprocess
import tarfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RUNNER = os.path.join(ROOT, "benchmarks", "gpu", "peers.sh")


def peers(env: dict, *args, timeout=60) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", RUNNER, *args], capture_output=True, text=True, env=env, timeout=timeout)


def fake_machine(tmp_path, scenes: str, tool: str, script: str):
    """A set-up GPU machine's folder with empty scenes (one a letter) and ``tool`` on a PATH folder running the
    shell ``script``: (the machine's folder, the PATH folder)."""
    wp = tmp_path / "wp"
    for s in scenes:
        (wp / "pbr512" / s).mkdir(parents=True)
        (wp / "pbr512" / s / "transforms_train.json").write_text("{}")
    (wp / "env.sh").write_text("")
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    fake = bin_dir / tool
    fake.write_text(f"#!/bin/sh\n{script}\n")
    fake.chmod(0o755)
    return wp, bin_dir


def test_gpu_runner_arguments(tmp_path):
    env = dict(os.environ, WP_DIR=str(tmp_path / "wp"))

    def run(*args):
        return peers(env, *args)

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
    for variant, needle in (("", "auto, on or off"), ("C2F={}", "NAME={JSON}"), ("c2f", "NAME={JSON}"),
                            ("""c2f={"a": 'b'}""", "no single quotes")):  # fmt: skip
        env.update(VAL_VARIANT=variant)
        p = run("wg-val", "sometimes" if not variant else "auto", "lego")
        assert p.returncode == 2 and p.stderr.startswith("warpgs: error: ") and needle in p.stderr, (variant, p.stderr)
    env.update(VAL_VARIANT="")
    assert run("wait", "1").returncode == 0  # no jobs


def test_trainings_spread_over_the_cards(tmp_path):
    """With CARDS=2 each detached training takes the card with the fewest running ones; the card is recorded."""
    wp, bin_dir = fake_machine(tmp_path, "abc", "warpgs", 'echo "card $CUDA_VISIBLE_DEVICES"\nsleep 3')
    env = dict(os.environ, WP_DIR=str(wp), CARDS="2", DEVICE="cpu", PATH=f"{bin_dir}:{os.environ['PATH']}")
    p = peers(env, "wg-train", "auto", "a", "b", "c")
    assert p.returncode == 0, p.stdout + p.stderr
    jobs = wp / "peers" / "jobs"
    assert [(jobs / f"wg_auto_{s}" / "card").read_text().strip() for s in "abc"] == ["0", "1", "0"]
    p = peers(env, "wait", "30")
    assert p.returncode == 0, p.stdout + p.stderr
    assert (jobs / "wg_auto_b" / "log").read_text().strip() == "card 1"


def test_validation_jobs_run_pbr_quality_on_the_held_out_views(tmp_path):
    """wg-val starts detached pbr_quality.py jobs on the validation split of the synthetic preset, with the commit
    and the rows file of the period: the baseline once per scene and mode, each variant beside it on its own."""
    wp, bin_dir = fake_machine(tmp_path, "a", "python", 'for a in "$@"; do echo "$a"; done')
    variants = ['c2f={"reflection": {"envmap_resolution": 32, "envmap_refine_resolution": 128}}',
                'shiny={"schedule": {"densify_every_during_propagation": 500}}']
    env = dict(os.environ, WP_DIR=str(wp), DEVICE="cpu", COMMIT="0123abc", PATH=f"{bin_dir}:{os.environ['PATH']}")
    for v in variants:
        p = peers(dict(env, VAL_VARIANT=v), "wg-val", "auto", "a")
        assert p.returncode == 0, p.stdout + p.stderr
    assert "job val_auto_a exists" in p.stdout
    assert peers(env, "wait", "30").returncode == 0
    jobs = wp / "peers" / "jobs"
    assert sorted(d.name for d in jobs.iterdir()) == ["val_auto-c2f_a", "val_auto-shiny_a", "val_auto_a"]

    def options(job):
        args = (jobs / job / "log").read_text().splitlines()
        assert args[0] == "benchmarks/pbr_quality.py"
        flags = {a for a in args if a == "--variants-only"}
        opt = dict(zip(*[iter(a for a in args[1:] if a not in flags)] * 2))
        assert opt["--data"] == str(wp / "pbr512" / "a") and opt["--modes"] == "auto" and opt["--split"] == "val"
        assert opt["--preset"] == "synthetic" and opt["--commit"] == "0123abc"
        assert opt["--results"] == str(wp / "peers" / "rows" / "pbr_quality.jsonl")
        assert opt["--work"] == str(wp / "peers" / "runs" / job)
        return opt, flags

    opt, flags = options("val_auto_a")
    assert "--variant" not in opt and not flags
    for v in variants:
        opt, flags = options(f"val_auto-{v.split('=')[0]}_a")
        assert opt["--variant"] == v and flags == {"--variants-only"}
    # wait reports a job without a progress bar by its run's last training row
    run = wp / "peers" / "runs" / "val_auto_a" / "a_auto_s0_val"
    run.mkdir(parents=True)
    rows = [{"event": "train", "iteration": 10}, {"event": "train", "iteration": 20}, {"event": "eval", "iteration": 30}]
    (run / "metrics.jsonl").write_text("".join(json.dumps(r, sort_keys=True) + "\n" for r in rows))
    lines = peers(env, "wait", "30").stdout.splitlines()
    assert [ln.split()[2:] for ln in lines if ln.startswith("val_auto_a ")] == [["iteration", "20"]]


def test_evidence_jobs_run_the_decision_timeline(tmp_path):
    """wg-evidence starts one detached reflection_decision.py evidence per scene, to the synthetic preset's
    decision, with a variant's options, the commit and the period's rows file."""
    wp, bin_dir = fake_machine(tmp_path, "a", "python", 'for a in "$@"; do echo "$a"; done')
    env = dict(os.environ, WP_DIR=str(wp), DEVICE="cpu", COMMIT="0123abc", WG_TAG="c2f", WG_ARGS="--config /x.json",
               PATH=f"{bin_dir}:{os.environ['PATH']}")  # fmt: skip
    p = peers(env, "wg-evidence", "a")
    assert p.returncode == 0, p.stdout + p.stderr
    assert peers(env, "wait", "30").returncode == 0
    args = (wp / "peers" / "jobs" / "ev-c2f_a" / "log").read_text().splitlines()
    assert args[:2] == ["benchmarks/reflection_decision.py", "evidence"]
    opt = dict(zip(args[2::2], args[3::2]))
    assert opt == {"--data": str(wp / "pbr512" / "a"), "--preset": "synthetic", "--seed": "0", "--until": "9001",
                   "--device": "cpu", "--results": str(wp / "peers" / "rows" / "reflection_decision.jsonl"),
                   "--commit": "0123abc", "--config": "/x.json"}  # fmt: skip
    assert peers(dict(env, WG_TAG="C2F"), "wg-evidence", "a").returncode == 2
    assert "no such scene" in peers(env, "wg-evidence", "b").stderr


def test_finish_scores_a_warpgs_run_on_cpu(tmp_path):
    """wg-train, wait and finish end to end on a tiny scene (DEVICE=cpu): the score row, the error-map row and
    image, and the two archives that a GPU period brings back."""
    from warpgs.data_tools.synthetic import generate

    wp, out = tmp_path / "wp", tmp_path / "out"
    generate(str(wp / "pbr512" / "tiny"), "reflective", width=32, height=32, n_train=4, n_test=3)
    (wp / "env.sh").write_text("")
    env = dict(os.environ, WP_DIR=str(wp), OUT=str(out), DEVICE="cpu", CARDS="0", COMMIT="abc1234",
               WG_ARGS="--iterations 60 --preset quick")  # fmt: skip

    def run(*args):
        p = peers(env, *args, timeout=600)
        assert p.returncode == 0, (args, p.stdout + p.stderr)
        return p.stdout

    run("wg-train", "on", "tiny")
    run("wait", "300")
    assert "| tiny | specular | warpgs-on |" in run("finish")
    with tarfile.open(out / "peers.tgz") as t:
        rows = {os.path.basename(n): t.extractfile(n).read().decode() for n in t.getnames() if n.startswith("rows/")}
    score = json.loads(rows["peer_scores.jsonl"])
    assert score["options"]["tool"] == "warpgs-on" and score["commit"] == "abc1234" and score["metrics"]["views"] == 3
    errors = json.loads(rows["error_maps.jsonl"])
    assert errors["metrics"]["views"] == 3 and errors["commit"] == "abc1234"
    with tarfile.open(out / "errors.tgz") as t:
        assert t.getnames() == ["runs/wg_on_tiny/errors/r_0_errors.png"]
    run("finish")  # a second finish scores nothing again
    with tarfile.open(out / "peers.tgz") as t:
        assert len(t.extractfile("rows/peer_scores.jsonl").read().splitlines()) == 1
    (wp / "peers" / "runs" / "wg_on_tiny" / ".errors").unlink()  # as a finish cut off after the score row
    run("finish")
    with tarfile.open(out / "peers.tgz") as t:
        assert len(t.extractfile("rows/peer_scores.jsonl").read().splitlines()) == 1
        assert len(t.extractfile("rows/error_maps.jsonl").read().splitlines()) == 2
