"""Runs through the CLI: what a run records and reuses (loading options, its dataset), extending and resuming,
curves and ``warpgs plot``, the progress text, the help, and what an early error leaves behind."""

import json
import os
import shutil

import cv2
import numpy as np
import pytest

from test_cli import _one_line_error, run

TINY = {"init": {"random_points": 300}, "reflection": {"envmap_resolution": 8}}


def _tiny_config(tmp_path):
    cfg = tmp_path / "tiny.json"
    cfg.write_text(json.dumps(TINY))
    return str(cfg)


@pytest.fixture(scope="module")
def builtin_run(tmp_path_factory):
    """The built-in scene (16 px), 40 iterations of the quick schedule."""
    root = tmp_path_factory.mktemp("runs")
    out = root / "run"
    p = run("train", "--out", str(out), "--builtin-size", "16", "--iterations", "40", "--no-progress", "--device",
            "cpu", "--config", _tiny_config(root))  # fmt: skip
    assert p.returncode == 0, p.stderr
    return out, p


def test_a_run_draws_its_curves(builtin_run, tmp_path):
    out, p = builtin_run
    png = cv2.imread(str(out / "curves.png"))
    assert png is not None and png.shape[0] > 500 and png.shape[1] > 800
    assert "Could not find or load the NVIDIA CUDA driver" not in p.stderr  # CPU work: no driver warning
    records = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert any("reflective" in r for r in records if r["event"] == "train")

    from warpgs.plots import read_run

    curves = read_run(str(out))
    assert curves.train["iteration"][-1] == 40 and curves.final is not None
    assert [p for p, _ in curves.phases][0] == "bootstrap"


def test_plot_overlays_runs_and_refuses_without_matplotlib(builtin_run, tmp_path):
    out, _ = builtin_run
    other = tmp_path / "other"
    shutil.copytree(out, other, ignore=shutil.ignore_patterns("scene", "checkpoints"))
    png = tmp_path / "both.png"
    p = run("plot", str(out), str(other), "--out", str(png))
    assert p.returncode == 0, p.stderr
    assert cv2.imread(str(png)) is not None and oct(os.stat(png).st_mode & 0o777) == oct(0o666 & ~_umask())
    _one_line_error(run("plot", str(tmp_path / "nowhere"), "--out", str(png)), "no metrics.jsonl")
    stub = tmp_path / "stub" / "matplotlib"
    stub.mkdir(parents=True)
    (stub / "__init__.py").write_text("raise ImportError('No module named matplotlib')\n")
    env = {"PYTHONPATH": str(tmp_path / "stub") + os.pathsep + os.environ.get("PYTHONPATH", "")}
    p = run("plot", str(out), "--out", str(tmp_path / "x.png"), env=env)
    _one_line_error(p, "pip install 'warpgs[plot]'")
    p = run("train", "--out", str(tmp_path / "r"), "--builtin-size", "16", "--iterations", "20", "--no-progress",
            "--device", "cpu", "--config", _tiny_config(tmp_path), env=env)  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert p.stderr.count("warpgs[plot]") == 1 and not (tmp_path / "r" / "curves.png").exists()


def _umask():
    m = os.umask(0o022)
    os.umask(m)
    return m


def test_resume_uses_the_recorded_dataset_and_extends(builtin_run, tmp_path):
    out, _ = builtin_run
    run2 = tmp_path / "run2"
    shutil.copytree(out, run2)  # the scene stays where the run recorded it (out/scene)
    shutil.rmtree(run2 / "scene")
    p = run("train", "--resume", str(run2), "--no-progress", "--device", "cpu")
    assert p.returncode == 0, p.stderr
    assert "the run is complete (40 of 40 iterations)" in p.stderr and "--iterations N" in p.stderr
    assert not (run2 / "scene").exists(), "--resume without DATA must not generate the built-in scene again"
    p = run("train", "--resume", str(run2), "--iterations", "60", "--no-progress", "--device", "cpu")
    assert p.returncode == 0, p.stderr
    s = json.loads((run2 / "summary.json").read_text())
    assert s["iterations"] == 60 and s["test"]["psnr"] > 5
    phases = [ph["phase"] for ph in s["phase_history"]]
    assert phases[0] == "bootstrap" and phases[-1] == "refinement" and phases.count("refinement") == 1
    assert sorted(os.listdir(run2 / "checkpoints"))[-1] == "ckpt_00000060.npz"
    _one_line_error(run("train", "--resume", str(run2), "--iterations", "30", "--device", "cpu"),
                    "cannot shorten it")  # fmt: skip
    p = run("train", "--resume", str(run2), "--preset", "quick", "--iterations", "60", "--device", "cpu")
    assert p.returncode == 0 and "--preset ignored: a resumed run continues with the config" in p.stderr, p.stderr


@pytest.mark.parametrize("case", ["resume_empty", "render_frames_0", "render_frames_with_file"])
def test_an_early_error_leaves_no_output_folder(builtin_run, tmp_path, case):
    out, _ = builtin_run
    target = tmp_path / "new" / "deeper"
    if case == "resume_empty":
        (tmp_path / "empty").mkdir()
        p, what = run("train", "--resume", str(tmp_path / "empty"), "--out", str(target)), "no checkpoint"
    elif case == "render_frames_0":
        p = run("render", "--ckpt", str(out), "--out", str(target), "--path", "orbit", "--frames", "0")
        what = "--frames must be positive"
    else:
        path = tmp_path / "camera_path.json"
        path.write_text("{}")
        p = run("render", "--ckpt", str(out), "--out", str(target), "--path", str(path), "--frames", "5",
                "--device", "cpu")  # fmt: skip
        what = "a camera-path file sets its own frame count"
    _one_line_error(p, what)
    assert not (tmp_path / "new").exists()


def test_progress_text_names_phase_and_eval_iteration():
    from types import SimpleNamespace

    from warpgs.runner import _bar_text
    from warpgs.train import Phase

    t = SimpleNamespace(phase=Phase.DISCOVERY, gaussians=SimpleNamespace(count=1234))
    assert _bar_text(t, {"loss": 0.01234}, None) == "discovery loss=0.0123 n=1234"
    assert _bar_text(t, {"loss": 0.01234}, (500, 27.456)) == "discovery loss=0.0123 test_psnr@500=27.46 n=1234"


def test_help_texts():
    p = run("train", "--help")
    assert p.returncode == 0
    text = " ".join(p.stdout.split())
    for needle in ("COLMAP", "LLFF", "instant-ngp", "CPU runs are always deterministic", "random seed", "--verbose"):
        assert needle in text, needle
    for cmd in ("eval", "render", "export", "plot"):
        p = run(cmd, "--help")
        assert p.returncode == 0
        usage, _, rest = p.stdout.partition("\n\n")
        assert rest.split("\n", 1)[0].strip() and not rest.startswith("options"), f"{cmd} has no description"
    assert "(default: 1.0)" in " ".join(run("render", "--help").stdout.split())


@pytest.mark.skipif(shutil.which("nvidia-smi") is not None, reason="the driver warning only shows without CUDA")
def test_the_cuda_driver_warning_only_when_asked(builtin_run):
    out, _ = builtin_run
    quiet = run("export", "--ckpt", str(out), "--ply", os.devnull + ".ply")
    assert "NVIDIA CUDA driver" not in quiet.stderr
    loud = run("eval", "--ckpt", str(out), "--device", "cpu", "--verbose")
    assert loud.returncode == 0 and "NVIDIA CUDA driver" in loud.stderr
    cuda = run("eval", "--ckpt", str(out), "--device", "cuda")
    assert "NVIDIA CUDA driver" in cuda.stderr
    _one_line_error(cuda, "--device cuda: no CUDA device is available")


# --------------------------------------------------------------------------- a real capture at a lower resolution
def _colmap_at_half_size(root):
    """A COLMAP scene (the built-in one, 48 x 40, 8 + 2 views) whose images exist only as images_2/ (24 x 20)."""
    from test_colmap_loader import write_colmap

    from warpgs.data_tools.blender import load_blender
    from warpgs.data_tools.synthetic import generate

    blender = generate(str(root / "blender"), "reflective", width=48, height=40, n_train=8, n_test=2)
    ds = load_blender(blender, background="black")
    views = ds.train + ds.test
    rng = np.random.default_rng(0)
    scene = {"viewmats": [v.camera.viewmat for v in views], "K": views[0].camera.K.copy(),
             "rgb": [v.image for v in views], "alpha": [v.alpha for v in views],
             "points": rng.uniform(-1, 1, (200, 3)), "colors": rng.integers(0, 256, (200, 3)).astype(np.uint8)}  # fmt: skip
    data = root / "colmap"
    write_colmap(data, scene, "PINHOLE", "bin", masks=False)
    os.makedirs(data / "images_2")
    for f in os.listdir(data / "images"):
        a = cv2.imread(str(data / "images" / f), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(data / "images_2" / f), cv2.resize(a, (24, 20), interpolation=cv2.INTER_AREA))
    shutil.rmtree(data / "images")
    return data


def test_eval_and_render_load_what_the_run_trained_on(tmp_path):
    data = _colmap_at_half_size(tmp_path)
    out = tmp_path / "run"
    p = run("train", str(data), "--out", str(out), "--images", "images_2", "--resolution", "2", "--preset", "quick",
            "--iterations", "20", "--no-progress", "--device", "cpu", "--config", _tiny_config(tmp_path))  # fmt: skip
    assert p.returncode == 0, p.stderr
    js = tmp_path / "e.json"
    p = run("eval", "--ckpt", str(out), "--device", "cpu", "--json", str(js))
    assert p.returncode == 0, p.stderr
    res = json.loads(js.read_text())
    assert len(res["per_image"]) == 2
    assert abs(res["psnr"] - json.loads((out / "summary.json").read_text())["test"]["psnr"]) < 1e-3
    p = run("render", "--ckpt", str(out), "--out", str(tmp_path / "r"), "--outputs", "final", "--device", "cpu")
    assert p.returncode == 0, p.stderr
    img = cv2.imread(str(tmp_path / "r" / "img_00_final.png"))
    assert img.shape[:2] == (10, 12), "render must use the run's images_2 at resolution 2"
    p = run("render", "--ckpt", str(out), "--out", str(tmp_path / "r1"), "--outputs", "final", "--resolution", "1",
            "--device", "cpu")  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert cv2.imread(str(tmp_path / "r1" / "img_00_final.png")).shape[:2] == (20, 24), "--resolution overrides"
    _one_line_error(run("eval", "--ckpt", str(out), "--images", "images", "--device", "cpu"), "images")


def test_curves_keep_the_run_that_counts_after_a_rewind(tmp_path):
    """A reflection decision that goes back to the end of the bootstrap: the curves show the run from there
    once (the abandoned discovery dropped from the iteration axis), its time still counted."""
    from warpgs.plots import read_run

    recs = [dict(event="phase", phase="discovery", iteration=21)]
    recs += [dict(event="train", iteration=i, loss=1.0, gaussians=10, elapsed=float(i)) for i in (10, 20, 30, 40)]
    recs += [dict(event="reflection_decision", iteration=40), dict(event="rewind", iteration=40, to=20),
             dict(event="phase", phase="refinement", iteration=21)]  # fmt: skip
    recs += [dict(event="train", iteration=i, loss=0.5, gaussians=10, elapsed=40.0 + i - 20) for i in (30, 40)]
    path = tmp_path / "metrics.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in recs))
    c = read_run(str(path))
    assert list(c.train["iteration"]) == [10, 20, 30, 40] and list(c.train["loss"]) == [1.0, 1.0, 0.5, 0.5]
    assert list(c.train["elapsed"]) == [10.0, 20.0, 50.0, 60.0]
    assert c.phases == [("bootstrap", 1), ("refinement", 21)]
