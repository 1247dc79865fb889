"""A corpus of broken inputs generated here: every case is one ``warpgs: error:`` line, exit status 2, no traceback
and nothing written to ``--out``. The corpus size is printed by ``test_corpus_size`` (and quoted in the notes)."""

import json
import os
import shutil

import cv2
import numpy as np
import pytest

from warpgs.cli.main import main
from warpgs.data_tools.synthetic import generate


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    root = tmp_path_factory.mktemp("hostile")
    return generate(str(root / "good"), "reflective", width=16, height=16, n_train=3, n_test=1)


def _copy(good, tmp_path, name="data"):
    dst = tmp_path / name
    shutil.copytree(good, dst)
    return dst


def _frames(d, split="train"):
    return json.loads((d / f"transforms_{split}.json").read_text())


def _write_frames(d, meta, split="train"):
    (d / f"transforms_{split}.json").write_text(json.dumps(meta))


def _set_pose(d, value):
    meta = _frames(d)
    meta["frames"][0]["transform_matrix"] = value
    _write_frames(d, meta)


def _first_image(d):
    return d / (_frames(d)["frames"][0]["file_path"].lstrip("./") + ".png")


def _truncate(p):
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])


def _colmap(good, tmp_path):
    """A small COLMAP model of the good scene, written with pycolmap."""
    import pycolmap

    from warpgs.data_tools.blender import load_blender

    ds = load_blender(good)
    d = tmp_path / "colmap"
    (d / "images").mkdir(parents=True)
    (d / "sparse" / "0").mkdir(parents=True)
    rec = pycolmap.Reconstruction()
    K = ds.train[0].camera.K
    rec.add_camera_with_trivial_rig(pycolmap.Camera(model="PINHOLE", width=16, height=16,
                                                    params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], camera_id=1))
    for i, v in enumerate(ds.train + ds.test):
        name = f"img_{i:02d}.png"
        cv2.imwrite(str(d / "images" / name), (v.image[..., ::-1] * 255).astype(np.uint8))
        rec.add_image_with_trivial_frame(pycolmap.Image(name=name, camera_id=1, image_id=i + 1),
                                         pycolmap.Rigid3d(v.camera.viewmat[:3, :4]))
    rng = np.random.default_rng(0)
    for _ in range(20):
        rec.add_point3D(rng.uniform(-1, 1, 3), pycolmap.Track(), rng.integers(0, 255, 3).astype(np.uint8))
    rec.write(str(d / "sparse" / "0"))
    return d


def _make(case, good, tmp_path):
    """Returns (argv, expected text in the error line)."""
    out = str(tmp_path / "out")
    base = ["train", "--out", out, "--iterations", "5", "--no-progress", "--device", "cpu"]
    if case.startswith("colmap_"):
        d = _colmap(good, tmp_path)
        if case == "colmap_garbage_cameras":
            (d / "sparse" / "0" / "cameras.bin").write_bytes(b"\x00\x01garbage")
            return [*base[:1], str(d), *base[1:]], "cameras"
        if case == "colmap_huge_point_cloud":
            cfg = tmp_path / "c.json"
            cfg.write_text(json.dumps({"densify": {"max_gaussians": 10}}))
            return [*base[:1], str(d), *base[1:], "--config", str(cfg)], "more than the 10 Gaussians allowed"
        if case == "colmap_missing_image":
            os.remove(d / "images" / "img_01.png")
            return [*base[:1], str(d), *base[1:]], "img_01.png"
        raise AssertionError(case)
    if case == "llff_wrong_shape":
        d = tmp_path / "llff"
        (d / "images").mkdir(parents=True)
        np.save(d / "poses_bounds.npy", np.zeros((3, 15)))
        return [*base[:1], str(d), *base[1:]], "poses_bounds.npy"
    if case == "ingp_bad_json":
        d = tmp_path / "ingp"
        d.mkdir()
        (d / "transforms.json").write_text("{not json")
        return [*base[:1], str(d), *base[1:]], "transforms.json"
    d = _copy(good, tmp_path)
    args = [*base[:1], str(d), *base[1:]]
    if case == "truncated_png":
        _truncate(_first_image(d))
        return args, "r_0"
    if case == "truncated_jpeg":
        img = cv2.imread(str(_first_image(d)))
        jpg = _first_image(d).with_suffix(".jpg")
        cv2.imwrite(str(jpg), img)
        _truncate(jpg)
        os.remove(_first_image(d))
        meta = _frames(d)
        meta["frames"][0]["file_path"] += ".jpg"
        _write_frames(d, meta)
        return args, "r_0.jpg"
    if case == "zero_size_image":
        _first_image(d).write_bytes(b"")
        return args, "r_0"
    if case == "wrong_image_size":
        cv2.imwrite(str(_first_image(d)), np.zeros((9, 7, 4), np.uint8))
        return args, "r_0"
    if case == "missing_frame":
        os.remove(_first_image(d))
        return args, "r_0"
    if case == "non_numeric_pose":
        _set_pose(d, [["a", "b", "c", "d"]] * 4)
        return args, "transforms_train.json"
    if case == "nan_pose":
        m = np.eye(4).tolist()
        m[0][3] = float("nan")
        (d / "transforms_train.json").write_text(json.dumps(_frames(d)).replace('"transform_matrix": [[', '"x": [[', 0))
        _set_pose(d, m)
        return args, "r_0"
    if case == "singular_rotation":
        _set_pose(d, [[0, 0, 0, 1], [0, 0, 0, 1], [0, 0, 0, 1], [0, 0, 0, 1]])
        return args, "r_0"
    if case == "invalid_json":
        (d / "transforms_train.json").write_text("{")
        return args, "transforms_train.json"
    if case == "missing_camera_angle":
        meta = _frames(d)
        del meta["camera_angle_x"]
        _write_frames(d, meta)
        return args, "camera_angle_x"
    if case == "no_frames":
        meta = _frames(d)
        meta["frames"] = []
        _write_frames(d, meta)
        return args, "transforms_train.json"
    if case == "not_a_dataset":
        return [*base[:1], str(tmp_path), *base[1:]], "unknown dataset format"
    if case == "missing_folder":
        return [*base[:1], str(tmp_path / "nope"), *base[1:]], "no such"
    if case == "out_is_a_file":
        f = tmp_path / "file"
        f.write_text("x")
        return ["train", str(d), "--out", str(f), "--iterations", "5"], "not a directory"
    if case == "bad_scope":
        return [*args, "--scope", "1,2"], "--scope"
    if case == "scope_without_target":
        return [*args, "--scope", "100,0,0,0.1"], "contains no camera target"
    if case == "bad_resolution":
        return [*args, "--resolution", "0"], "--resolution"
    if case == "bad_init_ply":
        p = tmp_path / "x.ply"
        p.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\nend_header\n")
        return [*args, "--init-ply", str(p)], "x.ply"
    raise AssertionError(case)


CASES = ["truncated_png", "truncated_jpeg", "zero_size_image", "wrong_image_size", "missing_frame", "non_numeric_pose",
         "nan_pose", "singular_rotation", "invalid_json", "missing_camera_angle", "no_frames", "not_a_dataset",
         "missing_folder", "out_is_a_file", "bad_scope", "scope_without_target", "bad_resolution", "bad_init_ply",
         "colmap_garbage_cameras", "colmap_missing_image", "colmap_huge_point_cloud", "llff_wrong_shape",
         "ingp_bad_json"]  # fmt: skip


@pytest.mark.parametrize("case", CASES)
def test_hostile_dataset_input(case, good, tmp_path, capsys):
    argv, what = _make(case, good, tmp_path)
    rc = main(argv)
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("warpgs: error:")]
    assert rc == 2, err
    assert len(lines) == 1 and what in lines[0], err
    assert "Traceback" not in err
    if case != "out_is_a_file":
        assert not os.path.exists(tmp_path / "out"), "nothing may be written for bad input"


@pytest.fixture(scope="module")
def run_dir(good, tmp_path_factory):
    out = tmp_path_factory.mktemp("hostile_run") / "run"
    assert main(["train", good, "--out", str(out), "--iterations", "5", "--no-progress", "--device", "cpu",
                 "--preset", "quick"]) == 0  # fmt: skip
    return out


@pytest.mark.parametrize("case", ["other_version", "corrupt", "other_dataset"])
def test_hostile_checkpoint(case, good, run_dir, tmp_path, capsys):
    from warpgs import checkpoint as ckpt

    capsys.readouterr()
    src = ckpt.resolve(str(run_dir))
    bad = tmp_path / "ckpt_00000005.npz"
    if case == "other_version":
        with np.load(src) as z:
            payload = {k: z[k] for k in z.files}
        meta = json.loads(payload["meta"].tobytes())
        meta["format_version"] = 0
        payload["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
        np.savez(bad, **payload)
        data, what = good, "format 0 is not supported"
    elif case == "corrupt":
        bad.write_bytes(open(src, "rb").read()[:1000])
        data, what = good, "not a readable"
    else:
        shutil.copy(src, bad)
        data = generate(str(tmp_path / "other"), "diffuse", width=16, height=16, n_train=3, n_test=1, seed=9)
        what = "another dataset"
    rc = main(["train", data, "--out", str(tmp_path / "o"), "--resume", str(bad), "--no-progress", "--device", "cpu"])
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("warpgs: error:")]
    assert rc == 2 and len(lines) == 1 and what in lines[0], err


def test_corpus_size():
    print(f"hostile-input corpus: {len(CASES) + 3} cases")
    assert len(CASES) + 3 >= 25


def test_colmap_model_without_points_gets_frustum_points(good, tmp_path):
    """An empty point cloud is not an error: the cameras' common view region is sampled instead."""
    import pycolmap

    from warpgs.data_tools.colmap import load_colmap

    d = _colmap(good, tmp_path)
    rec = pycolmap.Reconstruction(str(d / "sparse" / "0"))
    for pid in list(rec.points3D):
        rec.delete_point3D(pid)
    rec.write(str(d / "sparse" / "0"))
    ds = load_colmap(str(d))
    assert ds.points is not None and len(ds.points) > 1000
