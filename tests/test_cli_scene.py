"""``warpgs eval`` / ``render`` / ``export`` end to end through the CLI (subprocesses), and their bad inputs."""

import json
import os

import pytest

from test_cli import _one_line_error, run

from warpgs.data_tools.ply import read_header
from warpgs.scene_io import load_trained

EVAL_KEYS = {"psnr", "psnr_clamped", "ssim", "normal_mae_deg", "normal_mae_deg_weighted", "envmap_psnr", "fps",
             "num_gaussians", "train_seconds", "split", "per_image"}  # fmt: skip


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "run"
    cfg = out.parent / "c.json"
    cfg.write_text(json.dumps({"init": {"random_points": 500}, "reflection": {"envmap_resolution": 8,
                                                                                "mode": "on"}}))  # fmt: skip
    p = run("train", "--out", str(out), "--builtin-size", "24", "--iterations", "80", "--no-progress", "--device",
            "cpu", "--config", str(cfg))  # fmt: skip
    assert p.returncode == 0, p.stderr
    return out


def test_eval_json_and_table(trained, tmp_path):
    js = tmp_path / "eval.json"
    p = run("eval", "--ckpt", str(trained), "--json", str(js), "--device", "cpu",
            "--envmap-gt", str(trained / "scene" / "envmap_gt.exr"))  # fmt: skip
    assert p.returncode == 0, p.stderr
    res = json.loads(js.read_text())
    assert EVAL_KEYS <= set(res)
    assert res["split"] == "test" and len(res["per_image"]) > 0
    assert res["normal_mae_deg"] is not None and 0 <= res["normal_mae_deg"] <= 180  # built-in test views have GT normals
    assert res["envmap_psnr"] is not None and res["fps"] > 0
    assert {"name", "psnr", "ssim", "normal_mae_deg"} <= set(res["per_image"][0])
    assert "mean (test)" in p.stdout


def test_render_maps_path_and_relight(trained, tmp_path):
    out = tmp_path / "r"
    p = run("render", "--ckpt", str(trained), "--out", str(out), "--device", "cpu")
    assert p.returncode == 0, p.stderr
    names = set(os.listdir(out))
    for m in ("final", "base", "reflection", "strength", "normal", "depth", "alpha"):
        assert f"r_0_{m}.png" in names, m
    assert {"r_0_normal.exr", "r_0_depth.exr", "r_0_gt.png", "r_0_compare.png", "envmap_learned.exr",
            "envmap_learned.png"} <= names  # fmt: skip
    p = run("render", "--ckpt", str(trained), "--out", str(out / "orbit"), "--path", "orbit", "--frames", "4",
            "--envmap", str(trained / "scene" / "envmap_gt.exr"), "--device", "cpu")  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert os.path.getsize(out / "orbit" / "orbit.mp4") > 0


def test_export_ply(trained, tmp_path):
    ply = tmp_path / "scene.ply"
    p = run("export", "--ckpt", str(trained), "--ply", str(ply), "--device", "cpu")
    assert p.returncode == 0, p.stderr
    assert ply.read_bytes().startswith(b"ply\n")
    # the dilation the scene was trained with travels in the header (viewers default to their own, e.g. 0.3)
    assert float(read_header(str(ply)).warpgs["eps2d"]) == load_trained(str(trained), device="cpu").eps2d


@pytest.mark.parametrize("case", ["missing_ckpt", "corrupt_ckpt", "dataset_mismatch", "bad_outputs", "bad_envmap",
                                  "unwritable_json", "unwritable_ply"])
def test_bad_input_is_one_line_exit_2(trained, tmp_path, case):
    if case == "missing_ckpt":
        p, what = run("eval", "--ckpt", str(tmp_path / "nope")), "no such checkpoint"
    elif case == "corrupt_ckpt":
        bad = tmp_path / "ckpt_00000001.npz"
        bad.write_bytes(b"garbage")
        p, what = run("eval", "--ckpt", str(bad)), "not a readable"
    elif case == "dataset_mismatch":
        from warpgs.data_tools.synthetic import generate

        other = generate(str(tmp_path / "other"), "diffuse", width=24, height=24, n_train=3, n_test=1, seed=5)
        p, what = run("eval", "--ckpt", str(trained), "--data", other), "not the dataset this checkpoint"
    elif case == "bad_outputs":
        p, what = run("render", "--ckpt", str(trained), "--out", str(tmp_path / "o"), "--outputs", "final,foo"), "foo"
    elif case == "bad_envmap":
        p, what = run("render", "--ckpt", str(trained), "--out", str(tmp_path / "o"), "--envmap",
                      str(tmp_path / "missing.exr")), "no such file"  # fmt: skip
    elif case == "unwritable_json":
        p, what = run("eval", "--ckpt", str(trained), "--json", str(tmp_path / "no" / "dir" / "e.json")), "cannot write"
    else:
        p, what = run("export", "--ckpt", str(trained), "--ply", str(tmp_path / "no" / "x.ply")), "cannot write"
    _one_line_error(p, what)


def test_train_from_exported_ply(trained, tmp_path):
    ply = tmp_path / "scene.ply"
    assert run("export", "--ckpt", str(trained), "--ply", str(ply), "--device", "cpu").returncode == 0
    out = tmp_path / "again"
    p = run("train", str(trained / "scene"), "--out", str(out), "--init-ply", str(ply), "--iterations", "20",
            "--preset", "quick", "--no-progress", "--device", "cpu")  # fmt: skip
    assert p.returncode == 0, p.stderr
    first = json.loads((out / "metrics.jsonl").read_text().splitlines()[0])
    from warpgs.data_tools.ply import read_ply

    n = len(read_ply(str(ply))[0]["means"])
    assert first == {"event": "init", "source": "params", "gaussians": n}  # started from the PLY's Gaussians
    p = run("train", str(trained / "scene"), "--out", str(tmp_path / "x"), "--init-ply", str(tmp_path / "no.ply"))
    _one_line_error(p, "no.ply")
