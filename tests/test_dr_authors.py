"""benchmarks/peers/dr_authors.sh and dr_helper.py on CPU, against a stand-in for the authors' code (small files
of our own with the few lines the edits look for, a train.py that prints a progress bar like theirs, modules with
their API that render the ground truth): the edits, the argument errors, training with its timing,
and render output that score_renders.py reads back."""

import json
import os
import subprocess
import sys
import textwrap

import pytest

from warpgs.data_tools.synthetic import generate

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PEERS = os.path.join(ROOT, "benchmarks", "peers")
SCRIPT = os.path.join(PEERS, "dr_authors.sh")
EXTENSIONS = ("diff-gaussian-rasterization_c3", "diff-gaussian-rasterization_c7", "simple-knn", "cubemapencoder")

# the lines of the authors' files that the edits look for, in files that are otherwise ours
TARGETS = {
    "submodules/diff-gaussian-rasterization_c3/cuda_rasterizer/rasterizer_impl.h": "#pragma once\n\n#include <vector>\n",
    "submodules/diff-gaussian-rasterization_c7/cuda_rasterizer/rasterizer_impl.h": "#pragma once\n\n#include <vector>\n",
    "submodules/simple-knn/simple_knn.cu": "#define N 1\n\n#include <vector>\n",
    "utils/general_utils.py": "import numpy as np\nimport open3d as o3d\n\nX = 1\n",
    "utils/loss_utils.py": "import torch\nfrom kornia.filters import bilateral_blur\n",
    "scene/dataset_readers.py": "x = np.array(arr*255.0, dtype=np.byte)\n",
}

FAKE_TRAIN = '''
import argparse, os, sys, time
from tqdm import tqdm
ap = argparse.ArgumentParser()
ap.add_argument("-s"); ap.add_argument("-m"); ap.add_argument("--iterations", type=int)
ap.add_argument("--eval", action="store_true"); ap.add_argument("--white_background", action="store_true")
ap.add_argument("--densification_interval_when_prop", type=int); ap.add_argument("--fail", action="store_true")
a = ap.parse_args()
open(os.path.join(a.m, "cfg_args"), "w").write(f"Namespace(source_path={a.s!r}, model_path={a.m!r}, "
                                               f"white_background={a.white_background}, sh_degree=3)")
bar = tqdm(range(a.iterations + 1), desc="Training progress")
for it in range(1, a.iterations + 1):
    if it % 10 == 0:
        bar.update(10)
    if it == a.iterations // 2:
        print(f"\\n[ITER {it}] Evaluating test: L1 0.0123 PSNR 30.25")
    time.sleep(0.0005)
if a.fail:
    sys.exit(3)
d = os.path.join(a.m, "point_cloud", f"iteration_{a.iterations}")
os.makedirs(d)
open(os.path.join(d, "point_cloud.ply"), "wb").write(b"ply\\nformat binary_little_endian 1.0\\nelement vertex 123\\n")
'''

# their API as dr_helper.py render uses it; rendering returns the ground truth
FAKE_MODULES = {
    "arguments/__init__.py": '''
        import sys
        from argparse import Namespace
        class _Group:
            def __init__(self, parser, names):
                self.names = names
                for n in names:
                    parser.add_argument("--" + n, *(["-" + n[0]] if n in ("source_path", "model_path") else []))
            def extract(self, args):
                g = Namespace()
                for n in self.names:
                    setattr(g, n, getattr(args, n, None))
                return g
        class ModelParams(_Group):
            def __init__(self, parser, sentinel=False):
                super().__init__(parser, ["source_path", "model_path", "white_background", "sh_degree"])
        class PipelineParams(_Group):
            def __init__(self, parser):
                super().__init__(parser, ["debug"])
        def get_combined_args(parser):
            cmd = parser.parse_args(sys.argv[1:])
            merged = vars(eval(open(cmd.model_path + "/cfg_args").read()))
            merged.update({k: v for k, v in vars(cmd).items() if v is not None})
            return Namespace(**merged)
        ''',
    "scene/__init__.py": '''
        import torch
        from types import SimpleNamespace
        from warpgs.data_tools.loaders import load_dataset
        class Scene:
            def __init__(self, args, gaussians, load_iteration=None, shuffle=True):
                assert not shuffle and load_iteration
                self.gaussians = gaussians
                self.cams = [SimpleNamespace(image_name=v.name, refl_mask=1, normal=torch.tensor(v.normal).permute(2, 0, 1),
                                             original_image=torch.tensor(v.image).permute(2, 0, 1))
                             for v in load_dataset(args.source_path).test]
            def getTestCameras(self):
                return self.cams
        ''',
    "gaussian_renderer/__init__.py": '''
        import torch
        class GaussianModel:
            def __init__(self, sh_degree):
                self.get_xyz = torch.zeros(123, 3)
            def load_ply(self, path):
                assert path.endswith("point_cloud.ply")
        def render(view, pc, pipe, bg):
            assert view.refl_mask is None and bg.tolist() == [1.0, 1.0, 1.0]
            return {"render": view.original_image, "normal_map": view.normal}
        ''',
}


def make_src(root):
    src = os.path.join(root, "src")
    for m in EXTENSIONS:
        os.makedirs(os.path.join(src, "submodules", m), exist_ok=True)
        open(os.path.join(src, "submodules", m, "setup.py"), "w").close()
    files = dict(TARGETS)
    files["train.py"] = FAKE_TRAIN + '\nif 0:\n            tb_writer.add_image("#envmap/x")\n'
    files.update({k: textwrap.dedent(v) for k, v in FAKE_MODULES.items()})
    for rel, text in files.items():
        os.makedirs(os.path.dirname(os.path.join(src, rel)), exist_ok=True)
        with open(os.path.join(src, rel), "w") as f:
            f.write(text)
    return src


def built(src):
    """What `build` leaves behind, without a compiler: env.sh."""
    os.makedirs(os.path.join(src, ".dr_site"), exist_ok=True)
    open(os.path.join(src, ".dr_site", "env.sh"), "w").write("export PYTHONPATH=\n")
    return src


def sh(*args, timeout=120):
    env = dict(os.environ, PYTHON=sys.executable)
    return subprocess.run(["bash", SCRIPT, *args], capture_output=True, text=True, timeout=timeout, env=env)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    d = str(tmp_path_factory.mktemp("dr") / "scene")
    generate(d, "reflective", width=24, height=24, n_train=3, n_test=2)
    return d


def test_edits_apply_once_and_only_whole(tmp_path):
    src = make_src(str(tmp_path))
    p = sh("patch", src, "--check")
    assert p.returncode == 0 and p.stdout.count("would apply") == 7, p.stdout + p.stderr
    assert open(os.path.join(src, "utils/general_utils.py")).read() == TARGETS["utils/general_utils.py"]
    p = sh("patch", src)
    assert p.returncode == 0 and p.stdout.count("applied") == 7, p.stdout + p.stderr
    h = open(os.path.join(src, "submodules/simple-knn/simple_knn.cu")).read()
    assert h == "#define N 1\n\n#include <cstdint>\n#include <cfloat>\n#include <vector>\n"
    g = open(os.path.join(src, "utils/general_utils.py")).read()
    assert "try:\n    import open3d as o3d\nexcept ImportError:" in g and "    o3d = None\n" in g
    assert "dtype=np.uint8" in open(os.path.join(src, "scene/dataset_readers.py")).read()
    assert "if tb_writer: tb_writer.add_image" in open(os.path.join(src, "train.py")).read()
    for rel in ("utils/general_utils.py", "utils/loss_utils.py"):
        compile(open(os.path.join(src, rel)).read(), rel, "exec")
    p = sh("patch", src)
    assert p.returncode == 0 and p.stdout.count("already") == 7

    other = make_src(str(tmp_path / "other"))
    with open(os.path.join(other, "scene/dataset_readers.py"), "w") as f:
        f.write("x = 1\n")  # another revision: nothing may be written
    p = sh("patch", other)
    assert p.returncode == 2 and p.stderr.startswith("warpgs: error: ") and "dataset_readers.py" in p.stderr
    assert open(os.path.join(other, "utils/general_utils.py")).read() == TARGETS["utils/general_utils.py"]


def test_argument_errors(tmp_path, data):
    src = make_src(str(tmp_path))
    out = str(tmp_path / "out")
    cases = [
        (("frobnicate",), "unknown command"),
        (("build", str(tmp_path / "nowhere")), "no such folder"),
        (("build", str(tmp_path)), "not a copy of the authors' code"),
        (("train", src, data, out), "--shiny"),
        (("train", src, data, out, "--shiny", "--iterations", "x"), "positive integer"),
        (("train", src, data, out, "--shiny", "--what"), "unknown argument"),
        (("train", src, str(tmp_path), out, "--shiny"), "transforms_train.json: not found"),
        (("train", src, data, out, "--shiny"), "not built"),
        (("render", src, out, "--iteration", "x"), "N, all or latest"),
        (("render", src, str(tmp_path / "nowhere")), "no such folder"),
    ]
    for args, needle in cases:
        p = sh(*args)
        assert p.returncode == 2, (args, p.stdout, p.stderr)
        assert p.stderr.startswith("warpgs: error: ") and p.stderr.count("\n") == 1 and needle in p.stderr, (args, p.stderr)
    assert sh().returncode == 2 and "usage:" in sh().stderr


def test_train_timing_and_failure(tmp_path, data):
    src = built(make_src(str(tmp_path)))
    out = str(tmp_path / "lego")
    p = sh("train", src, data, out, "--nerf-synthetic", "--iterations", "400")
    assert p.returncode == 0, p.stdout + p.stderr
    t = json.load(open(os.path.join(out, "timing.json")))
    assert t["tool"] == "3dgs-dr" and t["kind"] == "nerf-synthetic" and t["exit_status"] == 0
    assert t["settings"].split() == "--eval --iterations 400 --white_background --densification_interval_when_prop 100".split()
    assert t["iterations"] == 400 and t["iterations_done"] == 400 and t["gaussians"] == 123
    assert t["saved_iterations"] == [400] and t["test_psnr_own"] == {"200": 30.25}
    assert t["train_seconds"] is not None and t["wall_seconds"] >= t["train_seconds"]
    assert t["it_per_s"] == (400 / t["train_seconds"] if t["train_seconds"] else None)
    p = sh("train", src, data, out, "--shiny")
    assert p.returncode == 2 and "already holds a training run" in p.stderr

    p = sh("train", src, data, str(tmp_path / "ball"), "--shiny", "--iterations", "300")
    assert p.returncode == 0, p.stdout + p.stderr
    t = json.load(open(os.path.join(tmp_path, "ball", "timing.json")))
    assert t["kind"] == "shiny" and t["settings"] == "--eval --iterations 300 --white_background"

    bad = str(tmp_path / "bad")
    p = sh("train", src, data, bad, "--shiny", "--iterations", "50", "--", "--fail")
    assert p.returncode == 1 and "status 3" in p.stderr
    assert json.load(open(os.path.join(bad, "timing.json")))["exit_status"] == 3


def test_timing_clock_parser():
    sys.path.insert(0, PEERS)
    import dr_helper

    line = "Training progress:  98%|#########8| 60000/61001 [1:02:03<01:01, 16.11it/s, Loss=0.0123456]"
    (n, total, clock), = dr_helper._BAR.findall("\r" + line + "\r")
    assert (int(n), int(total), dr_helper._clock(clock)) == (60000, 61001, 3723)


def test_timing_from_a_log(tmp_path):
    sys.path.insert(0, PEERS)
    import dr_helper

    bar = "\rTraining progress:   2%|1         | {n}/61001 [{t}<23:20, 43.60it/s, Loss=0.0100000]"
    log = tmp_path / "train.log"
    log.write_text("Output folder: x\n" + "".join(bar.format(n=n, t=t) for n, t in
                   ((990, "00:22"), (1010, "00:23"), (2500, "00:57"), (3000, "01:09")))
                   + "\n[ITER 3000] Evaluating test: L1 0.02 PSNR 27.5\n")  # fmt: skip
    t = dr_helper.timing(str(log), 100.0, 175.0, 3000, str(tmp_path), str(tmp_path), str(tmp_path), "shiny", "", 0)
    assert t["elapsed_at"] == {1000: 23, 2000: 57, 3000: 69} and t["train_seconds"] == 69
    assert t["iterations_done"] == 3000 and abs(t["it_per_s"] - 3000 / 69) < 1e-9 and t["wall_seconds"] == 75.0
    assert t["test_psnr_own"] == {3000: 27.5} and t["gaussians"] is None and t["exit_status"] == 0


def test_render_output_scores(tmp_path, data):
    src = built(make_src(str(tmp_path)))
    model = str(tmp_path / "model")
    assert sh("train", src, data, model, "--shiny", "--iterations", "100").returncode == 0
    p = sh("render", src, model, "--iteration", "all")
    assert p.returncode == 0, p.stdout + p.stderr
    base = os.path.join(model, "test", "ours_100")
    assert sorted(os.listdir(os.path.join(base, "renders", "rgb"))) == ["00000.png", "00001.png"]
    assert json.load(open(os.path.join(base, "views.json")))["names"] == ["r_0", "r_1"]
    rows = str(tmp_path / "rows.jsonl")
    p = subprocess.run([sys.executable, os.path.join(PEERS, "score_renders.py"), "--data", data, "--renders", model,
                        "--tool", "3dgs-dr", "--timing", os.path.join(model, "timing.json"), "--device", "cpu",
                        "--results", rows], capture_output=True, text=True)  # fmt: skip
    assert p.returncode == 0, p.stdout + p.stderr
    m = json.loads(open(rows).read())["metrics"]
    assert m["psnr"] > 50 and m["normal_mae_deg"] < 0.05 and m["iterations"] == 100 and m["gaussians"] == 123
    assert len(json.loads(open(rows).read())["options"]["gt_hash"]) == 16
    p = sh("render", src, model, "--iteration", "7")
    assert p.returncode == 2 and "saved iterations are 100" in p.stderr
    p = sh("render", src, model, "--views", "1")
    assert p.returncode == 0, p.stdout + p.stderr
    first = os.path.join(model, "test_first1", "ours_100")
    assert os.listdir(os.path.join(first, "renders", "rgb")) == ["00000.png"]
    assert json.load(open(os.path.join(first, "views.json")))["names"] == ["r_0"]
    assert sh("render", src, model, "--views", "0").returncode == 2

