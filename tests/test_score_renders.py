"""benchmarks/peers/score_renders.py: the shared scorer of every tool's saved test renders, on a tiny built-in
dataset, in both layouts (warpgs render's and the authors' code's), with known answers; and its bad-input paths."""

import importlib.util
import json
import math
import os
import shutil
import subprocess
import sys

import cv2
import numpy as np
import pytest

from warpgs.data_tools.loaders import load_dataset
from warpgs.data_tools.synthetic import generate
from warpgs.data_tools.writers import write_png

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPT = os.path.join(ROOT, "benchmarks", "peers", "score_renders.py")


def _module():
    spec = importlib.util.spec_from_file_location("score_renders", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # (dataclasses look their module up)
    spec.loader.exec_module(mod)
    return mod


sr = _module()


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    d = str(tmp_path_factory.mktemp("peer") / "scene")
    generate(d, "reflective", width=32, height=32, n_train=4, n_test=3)
    return d


@pytest.fixture(scope="module")
def views(data):
    return load_dataset(data).test


def _write16(path, img):
    write_png(path, img, bits=16)


def _offset(img, d):
    """``img`` moved by exactly ``d`` per channel, inward so that nothing clips: MSE = d^2."""
    return np.where(img <= 1.0 - d, img + d, img - d)


def _tilted(n, deg):
    """Unit normals at exactly ``deg`` degrees from ``n`` (zero vectors stay zero)."""
    a = np.where(np.abs(n[..., 2:3]) < 0.9, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    t = np.cross(n, a)
    t /= np.maximum(np.linalg.norm(t, axis=-1, keepdims=True), 1e-12)
    r = math.radians(deg)
    return np.where(np.linalg.norm(n, axis=-1, keepdims=True) > 0, math.cos(r) * n + math.sin(r) * t, 0.0)


def warpgs_renders(folder, data, views, image=None, normal=None):
    """``warpgs render --outputs final,normal``'s files: exact copies of the GT normal PNGs unless ``normal`` is
    given (16-bit, n * 0.5 + 0.5); renders are 16-bit when ``image`` is given, else 8-bit GT copies."""
    os.makedirs(folder, exist_ok=True)
    for v in views:
        if image is None:
            write_png(os.path.join(folder, f"{v.name}_final.png"), v.image)
        else:
            _write16(os.path.join(folder, f"{v.name}_final.png"), image(v))
        write_png(os.path.join(folder, f"{v.name}_gt.png"), v.image)
        npath = os.path.join(folder, f"{v.name}_normal.png")
        if normal is None:
            shutil.copyfile(os.path.join(data, "test", f"{v.name}_normal.png"), npath)
        else:
            _write16(npath, normal(v) * 0.5 + 0.5)
    return folder


def authors_renders(model, iteration, data, views, image=None, gt=True, normals=True, names=None):
    """``test/ours_<it>/renders/{rgb,normal}/<index>.png`` (+ ``gt/``): RGBA copies of the dataset's own test
    images (so the composite equals the ground truth bit for bit) unless ``image`` is given."""
    base = os.path.join(model, "test", f"ours_{iteration}")
    for sub in ("renders/rgb", "renders/normal", "gt"):
        os.makedirs(os.path.join(base, sub), exist_ok=True)
    for i, v in enumerate(views):
        f = f"{i:05d}.png"
        if image is None:
            shutil.copyfile(os.path.join(data, "test", f"{v.name}.png"), os.path.join(base, "renders/rgb", f))
        else:
            _write16(os.path.join(base, "renders/rgb", f), image(v))
        if normals:
            shutil.copyfile(os.path.join(data, "test", f"{v.name}_normal.png"), os.path.join(base, "renders/normal", f))
        if gt:
            write_png(os.path.join(base, "gt", f), v.image)
    if not normals:
        shutil.rmtree(os.path.join(base, "renders/normal"))
    if not gt:
        shutil.rmtree(os.path.join(base, "gt"))
    if names is not None:
        with open(os.path.join(base, "views.json"), "w") as fh:
            json.dump({"names": names}, fh)
    return model


def score(data, renders, tmp_path, *extra, tool="t", settings="s"):
    """main()'s exit status and the rows it appended."""
    results = str(tmp_path / "rows.jsonl")
    if os.path.exists(results):
        os.remove(results)
    renders = renders if isinstance(renders, list) else [renders]
    rc = sr.main(["--data", data, "--renders", *renders, "--tool", tool, "--settings", settings, "--device", "cpu",
                  "--results", results, *extra])  # fmt: skip
    rows = [json.loads(x) for x in open(results)] if os.path.exists(results) else []
    return rc, rows


def test_ground_truth_against_itself_both_layouts(data, views, tmp_path):
    rc, rows = score(data, authors_renders(str(tmp_path / "dr"), 7000, data, views, names=[v.name for v in views]),
                     tmp_path, tool="3dgs-dr", settings="--eval --iterations 7000")  # fmt: skip
    assert rc == 0 and len(rows) == 1
    m, o = rows[0]["metrics"], rows[0]["options"]
    assert m["psnr"] == math.inf and m["ssim"] > 0.9999
    assert m["normal_mae_deg"] < 1e-4 and m["normal_mae_deg_weighted"] < 1e-4
    assert m["views"] == 3 and [r["name"] for r in m["per_image"]] == ["r_0", "r_1", "r_2"]
    assert o["tool"] == "3dgs-dr" and o["settings"] == "--eval --iterations 7000" and o["iteration"] == 7000
    assert o["layout"] == "authors" and o["scene"] == "scene" and o["label"] == "specular"
    assert rows[0]["command"] and "date" in rows[0] and "commit" in rows[0]

    rc, rows = score(data, warpgs_renders(str(tmp_path / "wg"), data, views), tmp_path, tool="warpgs")
    assert rc == 0
    m = rows[0]["metrics"]
    assert rows[0]["options"]["layout"] == "warpgs" and rows[0]["options"]["iteration"] is None
    # 8-bit copies of the composited ground truth: rounding alone, |error| <= 0.5 / 255 (>= 54.2 dB)
    assert 54.0 < m["psnr"] < math.inf and m["ssim"] > 0.999
    assert m["normal_mae_deg"] < 1e-4


def test_known_perturbations(data, views, tmp_path):
    d, deg = 0.05, 10.0
    folder = warpgs_renders(str(tmp_path / "wg"), data, views, image=lambda v: _offset(v.image, d),
                            normal=lambda v: _tilted(v.normal, deg))  # fmt: skip
    rc, rows = score(data, folder, tmp_path)
    assert rc == 0
    m = rows[0]["metrics"]
    assert abs(m["psnr"] - (-20.0 * math.log10(d))) < 0.01  # 26.02 dB, up to 16-bit rounding
    assert abs(m["normal_mae_deg"] - deg) < 0.02 and abs(m["normal_mae_deg_weighted"] - deg) < 0.02
    assert all(abs(r["psnr"] - m["psnr"]) < 0.02 for r in m["per_image"])
    assert m["ssim"] < 0.99


def test_eight_bit_normals_and_iterations(data, views, tmp_path):
    model = str(tmp_path / "dr")
    authors_renders(model, 1000, data, views, gt=False)
    authors_renders(model, 2000, data, views, gt=False, image=lambda v: _offset(v.image, 0.1))
    # the authors' eval.py saves 8-bit normal maps: quantisation costs a fraction of a degree
    for i, v in enumerate(views):
        write_png(os.path.join(model, "test/ours_1000/renders/normal", f"{i:05d}.png"), v.normal * 0.5 + 0.5)
    rc, rows = score(data, model, tmp_path)  # default: the highest iteration
    assert rc == 0 and [r["options"]["iteration"] for r in rows] == [2000]
    assert abs(rows[0]["metrics"]["psnr"] - 20.0) < 0.01
    rc, rows = score(data, model, tmp_path, "--iteration", "all")
    assert rc == 0 and [r["options"]["iteration"] for r in rows] == [1000, 2000]
    assert rows[0]["metrics"]["psnr"] == math.inf and 0.0 < rows[0]["metrics"]["normal_mae_deg"] < 0.5
    rc, rows = score(data, os.path.join(model, "test", "ours_1000", "renders"), tmp_path)  # a deeper folder
    assert rc == 0 and rows[0]["metrics"]["psnr"] == math.inf


def test_first_views(data, views, tmp_path):
    """--views N scores the first N test views of renders that hold only those (a curve's points)."""
    model = str(tmp_path / "dr")
    authors_renders(model, 3000, data, views[:2], image=lambda v: _offset(v.image, 0.1))
    rc, rows = score(data, model, tmp_path, "--iteration", "all", "--views", "2")
    assert rc == 0 and rows[0]["metrics"]["views"] == 2 and rows[0]["options"]["first_views"] == 2
    assert abs(rows[0]["metrics"]["psnr"] - 20.0) < 0.01
    rc, _ = score(data, model, tmp_path)  # the whole split: two renders for three views
    assert rc == 2
    rc, _ = score(data, model, tmp_path, "--views", "4")  # more than the split has
    assert rc == 2


def test_no_normals_and_timing(data, views, tmp_path):
    model = authors_renders(str(tmp_path / "dr"), 5, data, views, normals=False)
    timing = tmp_path / "timing.json"
    timing.write_text(json.dumps({"train_seconds": 50.0, "iterations": 1000, "wall_seconds": 60.0}))
    rc, rows = score(data, model, tmp_path, "--timing", str(timing), "--shared-card", "6")
    assert rc == 0
    m = rows[0]["metrics"]
    assert m["normal_mae_deg"] is None and m["notes"] and m["it_per_s"] == 20.0 and m["wall_seconds"] == 60.0
    assert rows[0]["options"]["shared_card"] == 6


def _error(capsys, rc, *needles):
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert err.startswith("warpgs: error: ") and "\n" not in err, err
    for n in needles:
        assert n in err, err


def test_bad_inputs_exit_2(data, views, tmp_path, capsys):
    rc, _ = score(data, str(tmp_path / "nowhere"), tmp_path)
    _error(capsys, rc, "no such folder")
    empty = tmp_path / "empty"
    empty.mkdir()
    rc, _ = score(data, str(empty), tmp_path)
    _error(capsys, rc, "no renders found")
    rc, _ = score(str(empty), str(empty), tmp_path)
    _error(capsys, rc, "unknown dataset format")
    rc, _ = score(data, str(empty), tmp_path, "--shared-card", "0")
    _error(capsys, rc, "--shared-card must be at least 1")

    wg = warpgs_renders(str(tmp_path / "wg"), data, views)
    os.remove(os.path.join(wg, "r_1_final.png"))
    rc, rows = score(data, wg, tmp_path)
    _error(capsys, rc, "r_1_final.png: not found")
    assert rows == []
    os.remove(os.path.join(wg, "r_2_normal.png"))
    write_png(os.path.join(wg, "r_1_final.png"), views[1].image)
    rc, _ = score(data, wg, tmp_path)
    _error(capsys, rc, "r_2_normal.png: not found")

    model = authors_renders(str(tmp_path / "dr"), 100, data, views)
    rc, _ = score(data, model, tmp_path, "--layout", "warpgs")
    _error(capsys, rc, "r_0_final.png: not found")
    rc, _ = score(data, model, tmp_path, "--iteration", "300")
    _error(capsys, rc, "no ours_300")
    rgb = os.path.join(model, "test/ours_100/renders/rgb")
    shutil.copyfile(os.path.join(rgb, "00000.png"), os.path.join(rgb, "00003.png"))
    rc, _ = score(data, model, tmp_path)
    _error(capsys, rc, "4 renders", "has 3 views")
    os.remove(os.path.join(rgb, "00003.png"))
    cv2.imwrite(os.path.join(rgb, "00001.png"), np.zeros((16, 32, 3), np.uint8))
    rc, _ = score(data, model, tmp_path)
    _error(capsys, rc, "00001.png: image is 32x16")


def test_mismatched_ground_truth_or_order(data, views, tmp_path, capsys):
    model = authors_renders(str(tmp_path / "dr"), 100, data, views)
    gt = os.path.join(model, "test/ours_100/gt")
    os.rename(os.path.join(gt, "00000.png"), os.path.join(gt, "tmp.png"))
    os.rename(os.path.join(gt, "00001.png"), os.path.join(gt, "00000.png"))
    os.rename(os.path.join(gt, "tmp.png"), os.path.join(gt, "00001.png"))
    rc, _ = score(data, model, tmp_path)
    _error(capsys, rc, "gt/00000.png", "differs from test view r_0")
    rc, _ = score(data, model, tmp_path, "--background", "black")  # the same files on another background
    _error(capsys, rc, "differs from test view r_0")
    other = authors_renders(str(tmp_path / "dr2"), 1, data, views, gt=False, names=["r_2", "r_1", "r_0"])
    rc, _ = score(data, other, tmp_path)
    _error(capsys, rc, "views.json", "view order")


def test_command_line_error_is_one_line(data, tmp_path):
    p = subprocess.run([sys.executable, SCRIPT, "--data", data, "--renders", str(tmp_path / "x"), "--tool", "t",
                        "--results", "-"], capture_output=True, text=True, cwd=ROOT)  # fmt: skip
    assert p.returncode == 2
    assert p.stderr.strip().count("\n") == 0 and p.stderr.startswith("warpgs: error: ") and "Traceback" not in p.stderr
