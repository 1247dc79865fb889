"""Python side of ``dr_authors.sh``: the run-time edits to a user's copy of the authors' code (github
gapszju/3DGS-DR, non-commercial licence: none of its code is in this repository), its test renders, and the
timing of its training runs.

    python dr_helper.py patch SRC [--check]       edits for today's toolchain (idempotent; --check: change nothing)
    python dr_helper.py render SRC MODEL [--iteration N|all] [--data DIR]
                                                  (in the authors' environment: their modules on sys.path)
    python dr_helper.py timing --log LOG --start T0 --end T1 --out FILE [...]

``render`` writes what the authors' ``eval.py --save_images`` writes, ``MODEL/test/ours_<it>/renders/rgb/<index>.png``
and ``renders/normal/<index>.png`` (``n * 0.5 + 0.5`` of the world-space normal map their renderer returns, here
16-bit), plus ``gt/<index>.png`` (their composited ground truth) and ``views.json`` (view names, render time), for
``score_renders.py``; ``<index>`` = the view's position in ``transforms_test.json``. It does not run ``eval.py``,
whose LPIPS network is downloaded at run time (the GPU machine has no network).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import re
import subprocess
import sys
import tempfile
import time

EXTENSIONS = ("diff-gaussian-rasterization_c3", "diff-gaussian-rasterization_c7", "simple-knn", "cubemapencoder")
INCLUDES = "#include <cstdint>\n#include <cfloat>\n"


class HelperError(Exception):
    """Bad input: one ``warpgs: error:`` line, exit status 2."""


# ----------------------------------------------------------------------------------------------- edits
def _prepend_includes(text: str) -> str | None:
    """<cstdint> and <cfloat> before the first #include (newer compilers no longer pull them in transitively)."""
    if "#include <cstdint>" in text and "#include <cfloat>" in text:
        return text
    m = re.search(r"^#include", text, re.M)
    return None if m is None else text[: m.start()] + INCLUDES + text[m.start():]


def _replace(old: str, new: str):
    def edit(text: str) -> str | None:
        if new in text:
            return text
        return text.replace(old, new, 1) if text.count(old) == 1 else None

    return edit


def _optional_import(statement: str, name: str, why: str):
    return _replace(statement + "\n", f"try:\n    {statement}\nexcept ImportError:  # {why}\n    {name} = None\n")


# (file, what and why, edit: text -> edited text, or None when the expected text is not there)
EDITS = [
    *[(f"submodules/diff-gaussian-rasterization_{c}/cuda_rasterizer/rasterizer_impl.h",
       "#include <cstdint>, <cfloat>", _prepend_includes) for c in ("c3", "c7")],
    ("submodules/simple-knn/simple_knn.cu", "#include <cstdint>, <cfloat> (FLT_MAX)", _prepend_includes),
    ("utils/general_utils.py", "open3d optional (only its point-cloud dump uses it)",
     _optional_import("import open3d as o3d", "o3d", "only the point-cloud dump needs it")),
    ("utils/loss_utils.py", "kornia optional (only a loss that training does not use needs it)",
     _optional_import("from kornia.filters import bilateral_blur", "bilateral_blur", "only an unused loss needs it")),
    ("scene/dataset_readers.py", "8-bit image conversion (uint8, not signed bytes)",
     _replace("np.array(arr*255.0, dtype=np.byte)", "np.array(arr*255.0, dtype=np.uint8)")),
    ("train.py", "the env-map log line only with a tensorboard writer",
     _replace('            tb_writer.add_image("#envmap/',
              '            if tb_writer: tb_writer.add_image("#envmap/')),
]  # fmt: skip


def check_src(src: str) -> str:
    src = os.path.abspath(src)
    need = ["train.py", "scene/dataset_readers.py", "gaussian_renderer/__init__.py"] + [f"submodules/{m}/setup.py"
                                                                                        for m in EXTENSIONS]  # fmt: skip
    missing = [n for n in need if not os.path.isfile(os.path.join(src, n))]
    if missing:
        raise HelperError(f"{src}: not a copy of the authors' code (github gapszju/3DGS-DR): no {missing[0]}")
    return src


def patch(src: str, check: bool = False) -> list[tuple[str, str]]:
    """Apply (or with ``check`` only test) every edit; [(file, state)], state "applied", "already" or "would
    apply". Nothing is written unless every edit applies."""
    src = check_src(src)
    plan, states = [], []
    for rel, what, edit in EDITS:
        path = os.path.join(src, rel)
        with open(path, encoding="utf-8") as f:
            text = f.read()
        new = edit(text)
        if new is None:
            raise HelperError(f"{path}: the text to edit ({what}) is not there: another revision of 3DGS-DR? "
                              f"(these edits were written for HEAD e285f6b)")  # fmt: skip
        state = "already" if new == text else ("would apply" if check else "applied")
        plan.append((path, new, state))
        states.append((rel, f"{state}: {what}"))
    if not check:
        for path, new, state in plan:
            if state == "applied":
                fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path), prefix=".dr_edit")
                with os.fdopen(fd, "w", encoding="utf-8") as f:
                    f.write(new)
                os.chmod(tmp, os.stat(path).st_mode & 0o7777)
                os.replace(tmp, path)
    return states


# ----------------------------------------------------------------------------------------------- render
def saved_iterations(model: str) -> list[int]:
    root = os.path.join(model, "point_cloud")
    its = [int(m.group(1)) for d in (os.listdir(root) if os.path.isdir(root) else [])
           if (m := re.fullmatch(r"iteration_(\d+)", d)) and os.path.isfile(os.path.join(root, d, "point_cloud.ply"))]  # fmt: skip
    return sorted(its)


def _png(path: str, chw, bits: int = 8) -> None:
    """A [3, H, W] tensor in [0, 1] as an RGB PNG, rounded as torchvision's save_image rounds, atomically."""
    import cv2
    import numpy as np

    scale, dtype = (255.0, np.uint8) if bits == 8 else (65535.0, np.uint16)
    img = (chw.detach().clamp(0.0, 1.0).permute(1, 2, 0).cpu().numpy().astype(np.float64) * scale + 0.5).astype(dtype)
    tmp = os.path.join(os.path.dirname(path), "." + os.path.basename(path))
    if not cv2.imwrite(tmp, np.ascontiguousarray(img[..., ::-1])):
        raise OSError(f"{path}: could not write PNG")
    os.replace(tmp, path)


def render(src: str, model: str, iteration: str | None, data: str | None, views: int | None = None) -> list[str]:
    """Test renders and normal maps of every chosen saved iteration (of the first ``views`` test views, into
    ``test_first<views>/`` instead of ``test/``, where given); returns the folders written."""
    src, model = check_src(src), os.path.abspath(model)
    if views is not None and views < 1:
        raise HelperError(f"--views must be at least 1, got {views}")
    if not os.path.isfile(os.path.join(model, "cfg_args")):
        raise HelperError(f"{model}: no cfg_args: not a model folder that the authors' train.py wrote")
    saved = saved_iterations(model)
    if not saved:
        raise HelperError(f"{model}: no point_cloud/iteration_<N>/point_cloud.ply: nothing trained yet")
    if iteration in (None, "latest"):
        chosen = [saved[-1]]
    elif iteration == "all":
        chosen = saved
    elif iteration.isdigit() and int(iteration) in saved:
        chosen = [int(iteration)]
    else:
        raise HelperError(f"--iteration {iteration}: saved iterations are {', '.join(map(str, saved))}")
    sys.path.insert(0, src)
    import torch
    from arguments import ModelParams, PipelineParams, get_combined_args
    from gaussian_renderer import GaussianModel
    from gaussian_renderer import render as dr_render
    from scene import Scene

    parser = argparse.ArgumentParser()
    mp, pp = ModelParams(parser, sentinel=True), PipelineParams(parser)
    sys.argv = [sys.argv[0], "-m", model] + (["-s", os.path.abspath(data)] if data else [])  # what they parse
    merged = get_combined_args(parser)
    dataset, pipe = mp.extract(merged), pp.extract(merged)
    dev = "cuda" if torch.cuda.is_available() else "cpu"  # (their renderer is CUDA-only; the CPU serves tests)
    sync = torch.cuda.synchronize if dev == "cuda" else (lambda: None)
    background = torch.tensor([1.0, 1.0, 1.0] if dataset.white_background else [0.0, 0.0, 0.0], device=dev)
    written = []
    with torch.no_grad():
        scene = Scene(dataset, GaussianModel(dataset.sh_degree), load_iteration=chosen[0], shuffle=False)
        cameras = scene.getTestCameras()
        if not cameras:
            raise HelperError(f"{dataset.source_path}: no test views (the model was trained without --eval?)")
        cameras = cameras[:views] if views else cameras
        for it in chosen:
            if it == chosen[0]:
                gaussians = scene.gaussians
            else:
                gaussians = GaussianModel(dataset.sh_degree)
                gaussians.load_ply(os.path.join(model, "point_cloud", f"iteration_{it}", "point_cloud.ply"))
            out = os.path.join(model, f"test_first{views}" if views else "test", f"ours_{it}")
            for sub in ("renders/rgb", "renders/normal", "gt"):
                os.makedirs(os.path.join(out, sub), exist_ok=True)
            seconds = 0.0
            for idx, view in enumerate(cameras):
                view.refl_mask = None  # (as their eval.py: no reflection mask at test time)
                sync()
                t0 = time.perf_counter()
                res = dr_render(view, gaussians, pipe, background)
                sync()
                seconds += time.perf_counter() - t0
                name = f"{idx:05d}.png"
                _png(os.path.join(out, "renders/rgb", name), res["render"])
                _png(os.path.join(out, "renders/normal", name), res["normal_map"] * 0.5 + 0.5, bits=16)
                _png(os.path.join(out, "gt", name), view.original_image[0:3])
            meta = dict(names=[v.image_name for v in cameras], iteration=it, gaussians=int(gaussians.get_xyz.shape[0]),
                        render_seconds=seconds, fps=len(cameras) / seconds if seconds else None)  # fmt: skip
            with open(os.path.join(out, "views.json"), "w") as f:
                json.dump(meta, f, indent=1)
            fps = "-" if meta["fps"] is None else f"{meta['fps']:.0f}"
            print(f"rendered {len(cameras)} test views of iteration {it} ({meta['gaussians']} Gaussians, {fps} fps) "
                  f"to {out}", flush=True)  # fmt: skip
            written.append(out)
    return written


# ----------------------------------------------------------------------------------------------- timing
_BAR = re.compile(r"Training progress:\s*\d+%\|[^|\r\n]*\|\s*(\d+)/(\d+)\s*\[([\d:]+)<")
_TEST = re.compile(r"\[ITER (\d+)\] Evaluating test: L1 ([-\d.e]+) PSNR ([-\d.e]+)")


def _clock(text: str) -> int:
    s = 0
    for part in text.split(":"):
        s = 60 * s + int(part)
    return s


def _ply_count(path: str) -> int | None:
    try:
        with open(path, "rb") as f:
            for line in f.read(4096).split(b"\n"):
                if line.startswith(b"element vertex"):
                    return int(line.split()[2])
    except (OSError, ValueError, IndexError):
        return None
    return None


def _git_commit(src: str) -> str | None:
    """The copy's commit: git's, else the ``.commit`` file a copy made with ``git archive`` carries."""
    try:
        r = subprocess.run(["git", "-C", src, "rev-parse", "HEAD"], capture_output=True, text=True, check=True)
        return r.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        pass
    try:
        with open(os.path.join(src, ".commit")) as f:
            return f.read().strip() or None
    except OSError:
        return None


def _gpu() -> str | None:
    try:
        r = subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"], capture_output=True,
                           text=True, timeout=20)  # fmt: skip
        return r.stdout.strip().splitlines()[0] if r.returncode == 0 and r.stdout.strip() else None
    except (OSError, subprocess.SubprocessError):
        return None


def timing(log: str, start: float, end: float, iterations: int, model: str, src: str, data: str, kind: str,
           settings: str, rc: int) -> dict:  # fmt: skip
    """Wall time of the training process and its training loop's time (tqdm's elapsed time, whole seconds,
    from its last progress line: the loop, its periodic test renders and saves, without start-up and loading)."""
    try:
        with open(log, errors="replace") as f:
            text = f.read()
    except OSError as e:
        raise HelperError(f"{log}: cannot read the training log ({e.strerror or e})") from None
    bars = [(int(n), _clock(c)) for n, _, c in _BAR.findall(text)]
    done, loop = bars[-1] if bars else (None, None)
    elapsed_at = {}  # seconds into the loop at every 1000th iteration: the first progress line that reached it
    for n, sec in bars:
        for k in range(1000 * (len(elapsed_at) + 1), n + 1, 1000):
            elapsed_at[k] = sec
    saved = saved_iterations(model)
    return dict(
        tool="3dgs-dr", date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        src=os.path.abspath(src), src_commit=_git_commit(src), data=os.path.abspath(data), model=os.path.abspath(model),
        kind=kind, settings=settings, iterations=iterations, iterations_done=done, exit_status=rc,
        wall_seconds=end - start, train_seconds=loop, it_per_s=(done or iterations) / loop if loop else None,
        it_per_s_wall=(done or iterations) / (end - start) if end > start else None,
        gaussians=_ply_count(os.path.join(model, "point_cloud", f"iteration_{saved[-1]}", "point_cloud.ply"))
        if saved else None,
        saved_iterations=saved, elapsed_at=elapsed_at,
        test_psnr_own={int(i): float(p) for i, _, p in _TEST.findall(text)},  # theirs: clamped, their 8-bit GT
        tensorboard="Tensorboard not available" not in text, gpu=_gpu(),
    )  # fmt: skip


def _write_json(path: str, obj: dict) -> None:
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".timing")
    with os.fdopen(fd, "w") as f:
        json.dump(obj, f, indent=1, sort_keys=True)
        f.write("\n")
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(tmp, 0o666 & ~mask)
    os.replace(tmp, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("patch")
    p.add_argument("src")
    p.add_argument("--check", action="store_true", help="only say what would change")
    r = sub.add_parser("render")
    r.add_argument("src")
    r.add_argument("model")
    r.add_argument("--iteration", help="N, all, or latest (default)")
    r.add_argument("--data", help="dataset folder, if it moved since training")
    r.add_argument("--views", type=int, help="only the first N test views (into MODEL/test_first<N>/)")
    t = sub.add_parser("timing")
    for name in ("--log", "--out", "--model", "--src", "--data", "--kind", "--settings"):
        t.add_argument(name, required=name not in ("--settings",), default="")
    t.add_argument("--start", type=float, required=True)
    t.add_argument("--end", type=float, required=True)
    t.add_argument("--iterations", type=int, required=True)
    t.add_argument("--rc", type=int, default=0)
    args = ap.parse_args(argv)
    try:
        if args.cmd == "patch":
            for rel, state in patch(args.src, args.check):
                print(f"  {rel}: {state}")
        elif args.cmd == "render":
            render(args.src, args.model, args.iteration, args.data, args.views)
        else:
            row = timing(args.log, args.start, args.end, args.iterations, args.model, args.src, args.data, args.kind,
                         args.settings, args.rc)  # fmt: skip
            _write_json(args.out, row)
            loop, ips = row["train_seconds"], row["it_per_s"]
            print(f"3dgs-dr: {row['iterations']} iterations, wall {row['wall_seconds']:.0f} s, training loop "
                  f"{'-' if loop is None else loop} s, {'-' if ips is None else f'{ips:.1f}'} it/s, "
                  f"{row['gaussians']} Gaussians; own test PSNR {row['test_psnr_own']} -> {args.out}")  # fmt: skip
    except HelperError as e:
        print(f"warpgs: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
