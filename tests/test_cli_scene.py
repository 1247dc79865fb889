"""``warpgs eval`` / ``render`` / ``export`` end to end through the CLI (subprocesses), and their bad inputs."""

import json
import os

import numpy as np
import pytest

from test_cli import _one_line_error, run

from warpgs.data_tools.ply import read_header
from warpgs.scene_io import load_run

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
    own = load_run(str(trained), device="cpu")
    assert float(read_header(str(ply)).warpgs["eps2d"]) == own.eps2d
    assert float(read_header(str(ply)).warpgs["fresnel"]) == own.fresnel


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


def _export(trained, tmp_path):
    ply = tmp_path / "scene.ply"
    p = run("export", "--ckpt", str(trained), "--ply", str(tmp_path / "scene"), "--device", "cpu")  # no extension
    assert p.returncode == 0 and ply.is_file() and not (tmp_path / "scene").exists(), p.stderr
    return ply


def _foreign(ply, dst):
    """Another tool's 3DGS PLY of the same Gaussians: no warpgs comments, no refl property, no sidecar."""
    from warpgs.data_tools.ply import read_ply

    params, _, _ = read_ply(str(ply))
    n, k = params["sh"].shape[:2]
    rest = np.transpose(params["sh"][:, 1:], (0, 2, 1)).reshape(n, -1)
    cols = [params["means"], params["sh"][:, 0], rest, params["opacity_logits"][:, None], params["log_scales"],
            params["quats"]]  # fmt: skip
    names = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2"] + [f"f_rest_{j}" for j in range(3 * (k - 1))]
    names += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    head = "\n".join(["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
                     + [f"property float {x}" for x in names] + ["end_header"]) + "\n"  # fmt: skip
    dst.write_bytes(head.encode() + np.concatenate(cols, 1).astype("<f4").tobytes())
    return dst


def _eval_json(tmp_path, *args):
    js = tmp_path / f"e{len(os.listdir(tmp_path))}.json"
    p = run("eval", *args, "--device", "cpu", "--json", str(js))
    assert p.returncode == 0, p.stderr
    return json.loads(js.read_text()), p


def test_eval_and_render_take_a_ply(trained, tmp_path):
    ply = _export(trained, tmp_path)
    assert read_header(str(ply)).warpgs["preset"] == "quick"
    ours, _ = _eval_json(tmp_path, "--ckpt", str(trained))
    assert ours["envmap_psnr"] is not None, "a built-in run's env-map error needs no --envmap-gt"
    from_ply, _ = _eval_json(tmp_path, "--ckpt", str(ply), "--data", str(trained / "scene"))
    for key in ("psnr", "ssim", "normal_mae_deg", "envmap_psnr"):
        assert from_ply[key] == pytest.approx(ours[key], abs=1e-6), key
    _one_line_error(run("eval", "--ckpt", str(ply)), "a PLY records no dataset: pass --data")
    other, _ = _eval_json(tmp_path, "--ckpt", str(_foreign(ply, tmp_path / "other.ply")), "--data",
                          str(trained / "scene"))  # fmt: skip
    assert other["normal_mae_deg"] is None and other["envmap_resolution"] is None  # colour only
    assert any("without reflection" in n for n in other["notes"])
    p = run("render", "--ckpt", str(ply), "--data", str(trained / "scene"), "--out", str(tmp_path / "r"),
            "--outputs", "final", "--device", "cpu")  # fmt: skip
    assert p.returncode == 0 and (tmp_path / "r" / "r_0_final.png").is_file(), p.stderr


def test_init_ply_continues_the_model(trained, tmp_path):
    ply = _export(trained, tmp_path)
    own, _ = _eval_json(tmp_path, "--ckpt", str(ply), "--data", str(trained / "scene"))
    out = tmp_path / "again"
    p = run("train", str(trained / "scene"), "--out", str(out), "--init-ply", str(ply), "--iterations", "10",
            "--no-progress", "--device", "cpu")  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "continuing" in p.stderr and "with its env map" in p.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["phase_history"] == [{"phase": "refinement", "start": 1, "reason": "continuation"}]
    assert s["sh_degree"] == int(read_header(str(ply)).warpgs["sh_degree"]) and s["reflection_active"]
    assert s["test"]["psnr"] > own["psnr"] - 0.1, (s["test"]["psnr"], own["psnr"])  # not undone
    records = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    from warpgs.data_tools.ply import read_ply

    n = len(read_ply(str(ply))[0]["means"])
    assert records[0] == {"event": "init", "source": "params", "gaussians": n}  # started from the PLY's Gaussians
    assert not {r["event"] for r in records} & {"densify", "opacity_reset", "propagation"}
    meta = load_run(str(out), device="cpu").meta
    assert meta["config"]["preset"] == "quick" and meta["eps2d"] == float(read_header(str(ply)).warpgs["eps2d"])
    # another tool's PLY: plain 3DGS refinement; with --reflection on, the whole schedule from its Gaussians
    other = _foreign(ply, tmp_path / "other.ply")
    p = run("train", str(trained / "scene"), "--out", str(tmp_path / "o"), "--init-ply", str(other), "--iterations",
            "10", "--preset", "quick", "--no-progress", "--device", "cpu")  # fmt: skip
    assert p.returncode == 0 and "as plain 3DGS" in p.stderr, p.stderr
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert not s["reflection_active"] and [h["phase"] for h in s["phase_history"]] == ["refinement"]
    p = run("train", str(trained / "scene"), "--out", str(tmp_path / "x"), "--init-ply", str(tmp_path / "no.ply"))
    _one_line_error(p, "no.ply")


def test_render_a_nerfstudio_camera_path(trained, tmp_path):
    """A 5-frame camera_path.json of test cameras renders the frames ``render --split test`` renders; in
    nerfstudio's normalised frame with its dataparser_transforms.json, the same."""
    from warpgs.camera_paths import camera_path_json
    from warpgs.data_tools.loaders import load_dataset

    ds = load_dataset(str(trained / "scene"))
    views = ds.test[:5]
    path = tmp_path / "camera_path.json"
    path.write_text(json.dumps(camera_path_json([v.camera for v in views], fps=12)))
    p = run("render", "--ckpt", str(trained), "--out", str(tmp_path / "split"), "--outputs", "final", "--device", "cpu")
    assert p.returncode == 0, p.stderr
    p = run("render", "--ckpt", str(trained), "--out", str(tmp_path / "path"), "--path", str(path), "--frames-png",
            "--device", "cpu")  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "wrote 5 frames" in p.stdout and (tmp_path / "path" / "camera_path.mp4").stat().st_size > 0
    import cv2

    cap = cv2.VideoCapture(str(tmp_path / "path" / "camera_path.mp4"))
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(12) and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 5
    for i, v in enumerate(views):
        want = cv2.imread(str(tmp_path / "split" / f"{v.name}_final.png"))
        got = cv2.imread(str(tmp_path / "path" / f"camera_path_{i:04d}.png"))
        assert np.abs(got.astype(int) - want.astype(int)).max() <= 1, v.name
    # the same path in a normalised frame: rotated, shifted and scaled as nerfstudio's dataparser does
    a = np.radians(30)
    t = np.array([[np.cos(a), -np.sin(a), 0, 0.3], [np.sin(a), np.cos(a), 0, -0.2], [0, 0, 1, 0.5]])
    doc = json.loads(path.read_text())
    for c in doc["camera_path"]:
        m = np.asarray(c["camera_to_world"]).reshape(4, 4)
        m = np.vstack([t @ m, [0, 0, 0, 1]])
        m[:3, 3] *= 0.25
        c["camera_to_world"] = m.ravel().tolist()
    ns = tmp_path / "ns_path.json"
    ns.write_text(json.dumps(doc))
    (tmp_path / "dataparser_transforms.json").write_text(json.dumps({"transform": t.tolist(), "scale": 0.25}))
    p = run("render", "--ckpt", str(trained), "--out", str(tmp_path / "ns"), "--path", str(ns), "--frames-png",
            "--dataparser-transforms", str(tmp_path / "dataparser_transforms.json"), "--device", "cpu")  # fmt: skip
    assert p.returncode == 0, p.stderr
    for i in range(5):
        want = cv2.imread(str(tmp_path / "path" / f"camera_path_{i:04d}.png"))
        got = cv2.imread(str(tmp_path / "ns" / f"ns_path_{i:04d}.png"))
        assert np.abs(got.astype(int) - want.astype(int)).max() <= 1
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(dict(doc, camera_type="fisheye")))
    _one_line_error(run("render", "--ckpt", str(trained), "--out", str(tmp_path / "b"), "--path", str(bad)),
                    "perspective only")  # fmt: skip


def test_render_without_openexr_is_one_line_and_writes_nothing(trained, tmp_path):
    # a broken install: OpenEXR shadowed by a module that fails to import, as on a machine that lacks it
    shadow = tmp_path / "shadow"
    shadow.mkdir()
    (shadow / "OpenEXR.py").write_text("raise ImportError('No module named OpenEXR')\n")
    out = tmp_path / "r"
    p = run("render", "--ckpt", str(trained), "--out", str(out), "--outputs", "final,normal", "--device", "cpu",
            env={"PYTHONPATH": os.pathsep.join([str(shadow), os.environ.get("PYTHONPATH", "")])})  # fmt: skip
    _one_line_error(p, "pip install OpenEXR")
    assert not out.exists() or not os.listdir(out)
