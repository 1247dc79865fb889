"""The ``warpgs`` command in a subprocess: exit codes, one-line errors, nothing half-written."""

import json
import os
import subprocess
import sys

import pytest


def run(*args, cwd=None, env=None):
    env = dict(os.environ, PYTHONWARNINGS="ignore", **(env or {}))
    return subprocess.run([sys.executable, "-m", "warpgs.cli.main", *args], capture_output=True, text=True,
                          cwd=cwd, env=env, timeout=300)  # fmt: skip


def generate_tiny(path, scene="diffuse", size=16):
    from warpgs.data_tools.synthetic import generate

    return generate(str(path), scene, width=size, height=size, n_train=3, n_test=1)


def _one_line_error(p, what):
    assert p.returncode == 2, (p.returncode, p.stderr)
    lines = [line for line in p.stderr.splitlines() if line.startswith("warpgs: error:")]
    assert len(lines) == 1 and what in lines[0], p.stderr
    assert "Traceback" not in p.stderr


def test_version_and_help():
    p = run("--version")
    assert p.returncode == 0 and p.stdout.startswith("warpgs ")
    p = run("train", "--help")
    assert p.returncode == 0 and "--reflection" in p.stdout and "--resume" in p.stdout


@pytest.mark.parametrize("case", ["missing_data", "bad_config_json", "unknown_config_key", "bad_config_choice",
                                  "bad_config_type", "bad_config_range", "bad_config_group", "out_is_file",
                                  "bad_iterations", "bad_fresnel", "not_a_dataset"])
def test_bad_input_is_one_line_exit_2(tmp_path, case):
    out = str(tmp_path / "run")
    if case == "missing_data":
        p, what = run("train", str(tmp_path / "nope"), "--out", out), "no such dataset folder"
    elif case == "bad_config_json":
        cfg = tmp_path / "c.json"
        cfg.write_text("{oops")
        p, what = run("train", str(tmp_path), "--out", out, "--config", str(cfg)), "invalid JSON"
    elif case == "unknown_config_key":
        cfg = tmp_path / "c.json"
        cfg.write_text(json.dumps({"schedule": {"totl": 5}}))
        p = run("train", str(tmp_path), "--out", out, "--config", str(cfg))
        what = f"{cfg}: unknown config key schedule.totl (did you mean schedule.total?)"
    elif case == "bad_config_choice":
        cfg = tmp_path / "c.json"
        cfg.write_text(json.dumps({"densify": {"grad_channels": "fancy"}}))
        p = run("train", str(tmp_path), "--out", out, "--config", str(cfg))
        what = "densify.grad_channels must be one of color, all, got 'fancy'"
    elif case in ("bad_config_type", "bad_config_range", "bad_config_group"):
        value, what = {"bad_config_type": ({"schedule": {"eval_every": "abc"}}, "schedule.eval_every must be an integer, got 'abc'"),
                       "bad_config_range": ({"schedule": {"eval_every": -1}}, "schedule.eval_every must be >= 0, got -1"),
                       "bad_config_group": ({"schedule": 5}, "schedule must be an object")}[case]  # fmt: skip
        cfg = tmp_path / "c.json"
        cfg.write_text(json.dumps(value))
        data = generate_tiny(tmp_path / "data")  # a real dataset: the config is refused before training starts
        p = run("train", data, "--out", out, "--config", str(cfg), "--device", "cpu")
    elif case == "out_is_file":
        (tmp_path / "file").write_text("x")
        p, what = run("train", str(tmp_path), "--out", str(tmp_path / "file")), "not a directory"
    elif case == "bad_fresnel":
        data = generate_tiny(tmp_path / "data")
        p = run("train", data, "--out", out, "--fresnel", "1.5", "--device", "cpu")
        what = "--fresnel 1.5: must be in [0, 1]"
    elif case == "bad_iterations":
        p, what = run("train", str(tmp_path), "--out", out, "--iterations", "0"), "--iterations must be positive"
    else:
        (tmp_path / "data").mkdir()
        p, what = run("train", str(tmp_path / "data"), "--out", out), "unknown dataset format"
    _one_line_error(p, what)
    assert not os.path.exists(out), "nothing may be written for bad input"


def test_config_files_apply_in_order(tmp_path):
    """``--config`` repeats: each file overrides the preset and the files before it, field by field."""
    from warpgs.cli.main import _config, build_parser

    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps({"reflection": {"envmap_resolution": 32, "envmap_refine_resolution": 128}}))
    b.write_text(json.dumps({"reflection": {"envmap_resolution": 64}, "schedule": {"eval_every": 3000}}))
    def config(*files):
        return _config(build_parser().parse_args(["train", "--preset", "synthetic"] + [
            x for f in files for x in ("--config", str(f))]))

    cfg = config(a, b)
    assert cfg.reflection.envmap_resolution == 64 and cfg.reflection.envmap_refine_resolution == 128
    assert cfg.schedule.eval_every == 3000
    cfg = config(b, a)
    assert cfg.reflection.envmap_resolution == 32 and cfg.schedule.eval_every == 3000


def test_train_builtin_scene_end_to_end(tmp_path):
    """``warpgs train`` with no DATA generates the built-in scene and trains it; summary and logs written."""
    out = tmp_path / "run"
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"init": {"random_points": 500}, "reflection": {"envmap_resolution": 8}}))
    p = run("train", "--out", str(out), "--builtin-size", "24", "--iterations", "60", "--no-progress",
            "--device", "cpu", "--config", str(cfg), "--fresnel", "0.02")  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "training on cpu" in p.stderr
    from warpgs.scene_io import load_run

    assert load_run(str(out), device="cpu").fresnel == 0.02
    summary = json.loads((out / "summary.json").read_text())
    assert summary["iterations"] == 60 and summary["test"]["psnr"] > 5
    assert (out / "scene" / "transforms_train.json").exists()
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert any(r["event"] == "train" for r in lines) and any(r["event"] == "final_eval" for r in lines)
    assert sorted(os.listdir(out / "checkpoints"))[-1] == "ckpt_00000060.npz"
    assert "test PSNR/SSIM" in p.stdout


def test_ctrl_c_saves_a_consistent_checkpoint(tmp_path):
    import signal
    import time

    out = tmp_path / "run"
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"init": {"random_points": 500}, "reflection": {"envmap_resolution": 8}}))
    args = [sys.executable, "-m", "warpgs.cli.main", "train", "--out", str(out), "--builtin-size", "24",
            "--iterations", "100000", "--no-progress", "--device", "cpu", "--config", str(cfg)]  # fmt: skip
    p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    metrics = out / "metrics.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline and not (metrics.exists() and metrics.read_text().count('"train"') >= 3):
        time.sleep(0.2)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "interrupted; checkpoint saved" in err and "Traceback" not in err
    saved = sorted(os.listdir(out / "checkpoints"))
    assert saved, "Ctrl-C must leave a checkpoint"
    it = int(saved[-1][5:13])
    assert it >= 30
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] and summary["iterations"] == it
