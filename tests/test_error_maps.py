"""benchmarks/error_maps.py: the pixel classes on a hand-made image, and a run on a tiny trained scene."""

import json
import os
import sys

import numpy as np

from test_cli import run

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))

import error_maps  # noqa: E402


def test_classes_partition_the_image():
    gt = np.full((4, 4, 3), 0.3, np.float32)
    gt[0, 0] = 0.9  # a clipped highlight on the object
    gt[3, 3] = 1.0  # background
    alpha = np.ones((4, 4), np.float32)
    alpha[3, 3], alpha[2, 3] = 0.0, 0.5
    c = error_maps.classify(gt, alpha)
    assert sum(m.astype(int) for m in c.values()).tolist() == np.ones((4, 4), int).tolist()
    assert c["highlight"][0, 0] and c["background"][3, 3] and c["rim"][2, 3] and c["object"].sum() == 13


def test_on_a_trained_scene(tmp_path):
    out = tmp_path / "run"
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"init": {"random_points": 300}, "reflection": {"envmap_resolution": 8, "mode": "on"}}))
    p = run("train", "--out", str(out), "--builtin-size", "24", "--iterations", "40", "--no-progress", "--device",
            "cpu", "--config", str(cfg))  # fmt: skip
    assert p.returncode == 0, p.stderr
    rows = tmp_path / "rows.jsonl"
    assert error_maps.main(["--ckpt", str(out), "--out", str(tmp_path / "maps"), "--images", "1", "--device", "cpu",
                            "--results", str(rows)]) == 0  # fmt: skip
    m = json.loads(rows.read_text())["metrics"]
    assert abs(sum(c["pixel_share"] for c in m["classes"].values()) - 1) < 1e-9
    assert abs(sum(c["error_share"] for c in m["classes"].values()) - 1) < 1e-6
    assert m["classes"]["object"]["normal_mae_deg"] is not None and m["envmap_psnr"] is not None
    assert m["psnr_without_highlights"] >= m["psnr_pooled"]
    assert len(os.listdir(tmp_path / "maps")) == 1
    assert error_maps.main(["--ckpt", str(tmp_path / "nope"), "--results", "-"]) == 2
