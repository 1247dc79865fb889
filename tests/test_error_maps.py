"""benchmarks/error_maps.py: the pixel classes on a hand-made image, and a run on a tiny trained scene."""

import json
import os
import sys

import numpy as np

from test_cli import run

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))

import error_maps  # noqa: E402
import scene_rays  # noqa: E402  (benchmarks/scenes, on the path error_maps sets)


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
    assert len(m["by_elevation"]) == 5 and m["mirrored"] is None  # normals, but no analytic scene.json
    assert abs(sum(b["pixel_share"] for b in m["by_elevation"]) - m["classes"]["object"]["pixel_share"]
               - m["classes"]["highlight"]["pixel_share"]) < 1e-9
    assert len(os.listdir(tmp_path / "maps")) == 1
    assert error_maps.main(["--ckpt", str(tmp_path / "nope"), "--results", "-"]) == 2


def test_scene_rays_hit_the_analytic_shapes():
    objects = [dict(shape="sphere", center=[0, 0, 0], radius=1.0, bsdf=dict(type="conductor")),
               dict(shape="cube", center=[4, 0, 0], half=[0.5, 0.5, 0.5], rotate=[0, 0, 45], bsdf=dict(type="diffuse")),
               dict(shape="cylinder", center=[0, 4, 0], radius=0.5, height=2.0, bsdf=dict(type="diffuse"))]  # fmt: skip
    org = np.array([[-5.0, 0, 0], [8.0, 0, 0], [0, 8.0, 0], [0, 4.0, 5.0], [-5.0, 3.0, 0]])
    d = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0], [1.0, 0, 0]])
    idx, t, n = scene_rays.first_hit(objects, org, d)
    # the sphere's near side; the cube's corner (rotated 45 deg: at x = 4 + 0.5 sqrt 2); the cylinder's side and cap
    assert idx.tolist() == [0, 1, 2, 2, -1]
    np.testing.assert_allclose(t[:4], [4.0, 4.0 - 0.5 * 2**0.5, 3.5, 4.0], atol=1e-12)
    np.testing.assert_allclose(n[[0, 2, 3]], [[-1, 0, 0], [0, 1, 0], [0, 0, 1]], atol=1e-12)
    assert scene_rays.supported(objects) and not scene_rays.supported(objects + [dict(shape="mesh")])


def test_glossy_masks_find_the_interreflection():
    from warpgs.camera import Camera

    # a camera on -x looking at a mirror sphere at the origin: its centre pixel reflects straight back, the rim
    # pixels sideways; a diffuse box beside the camera (at +y) is what the upper-left part of the sphere mirrors
    view = np.eye(4)
    view[:3, :3] = [[0, -1, 0], [0, 0, -1], [1, 0, 0]]  # world -> camera: looking along +x, x_cam = -y, y_cam = -z
    view[:3, 3] = -view[:3, :3] @ np.array([-5.0, 0, 0])
    cam = Camera(viewmat=view, K=np.array([[40.0, 0, 16], [0, 40.0, 16], [0, 0, 1]]), width=32, height=32)
    sphere = dict(shape="sphere", center=[0, 0, 0], radius=1.0, bsdf=dict(type="conductor"))
    box = dict(shape="cube", center=[-3.0, 3.0, 0], half=[1.0, 1.0, 3.0], bsdf=dict(type="diffuse"))
    glossy, mirrored = scene_rays.glossy_masks([sphere], cam)
    assert glossy[16, 16] and not glossy[0, 0] and not mirrored.any()
    glossy2, mirrored = scene_rays.glossy_masks([sphere, box], cam)
    assert (glossy2 == glossy).all()  # the box hides none of the sphere
    assert mirrored.any() and (mirrored <= glossy2).all()
    # x_cam = -y: the box at +y is seen on the image's left, and so is the part of the sphere that mirrors it
    assert mirrored[:, :16].sum() > 0 and mirrored[:, 17:].sum() == 0
