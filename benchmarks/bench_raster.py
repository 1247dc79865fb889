#!/usr/bin/env python
"""Benchmark ``warpgs.torch.rasterize``: forward, forward+backward and peak memory, optionally vs gsplat.

Examples::

    python benchmarks/bench_raster.py --device cpu --sizes 64x64 --gaussians 2000 --iters 3 --warmup 1
    python benchmarks/bench_raster.py --device cuda --sizes 800x800 --gaussians 100000,300000 \
        --channels 0,4 --gsplat --pipeline

Prints a table per configuration (ours, gsplat, their ratios) and a summary, and appends one row per device to
``benchmarks/results/bench_raster.jsonl`` (``--results``: another file, ``-``: none).

Scene (the agreed comparison; fixed seed, generated on the CPU with torch.Generator then moved to the device):

* means uniform in [-1,1]^3; scales exp(U(-5,-3.5)) per axis; opacities sigmoid(N(0,1)) with shape [N];
  quaternions (wxyz) = normalised N(0,1)^4, i.e. uniformly random unit quaternions;
* colours: SH degree 3 (default) coefficients [N,16,3] ~ N(0,1)*0.5 (``--sh-degree -1``: plain RGB [N,3] ~ U(0,1));
* extra channels (``--channels C``): per-Gaussian features [N,C] ~ U(0,1);
* camera: identity rotation, viewmat translation (0,0,3.5) (camera 3.5 units from the origin looking down +z,
  OpenCV convention), fx = fy = (W/2)/tan(0.345), cx = W/2, cy = H/2; near 0.01, far 1e10, eps2d 0.3, classic
  (not antialiased), black background;
* loss = sum(color[H,W,3] * Wc) + sum(extra[H,W,C] * We), Wc, We fixed U(0,1) tensors.

Timings: "fwd" = rasterize() + loss, "fwd+bwd" = the same + loss.backward() (grads set to None before each
iteration, outside the timed region); inputs require grad in both. Each iteration is synchronised
(torch.cuda.synchronize on cuda) and timed with time.perf_counter; mean (also median/min/std) over the timed
iterations after the warm-up ones. Peak memory comes from one extra fwd+bwd pass:

* cuda: torch.cuda.max_memory_allocated() - memory_allocated() before (reset_peak_memory_stats first), plus,
  separately, Warp's own allocations (peak from wp.ScopedMemoryTracker), since Warp does not allocate
  through the torch caching allocator;
* cpu: Warp's tracked peak (wp.ScopedMemoryTracker; the number in the table; torch CPU tensors are not
  counted), plus in the row the resource.getrusage ru_maxrss delta (process high-water mark, so 0 when an
  earlier pass peaked higher, as it usually does after the warm-up) and a sampled RSS peak delta
  (/proc/self/statm every ~1 ms).

gsplat (``--gsplat``, cuda only): ``gsplat.rasterization(means, quats, scales, opacities, sh [N,K,3],
viewmat[None], K[None], W, H, sh_degree=3, packed=False, ...)`` on the same tensors with the same loss. With extra
channels gsplat gets colors [N,3+C] = cat(clamp_min(SH(means - campos) + 0.5, 0), extra), computed every
iteration with gsplat.spherical_harmonics inside the timed region (the same colour gsplat computes
internally from SH), and sh_degree=None. The ratio columns are ours / gsplat (> 1: we are slower).
"""

from __future__ import annotations

import argparse
import datetime
import gc
import math
import os
import platform
import re
import resource
import socket
import statistics
import sys
import threading
import time
import traceback

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from results_log import append_row  # noqa: E402

try:
    import torch
except Exception as e:  # pragma: no cover
    print(f"ERROR: cannot import torch ({e})", file=sys.stderr)
    sys.exit(1)


def _die_import(what: str, e: BaseException) -> None:
    print(
        f"ERROR: cannot import {what}: {type(e).__name__}: {e}\n"
        "  Install warpgs first (pip install -e . from the repository root, or on the GPU machine\n"
        "  bash benchmarks/gpu/setup.sh && source /root/wp/env.sh).",
        file=sys.stderr,
    )
    sys.exit(1)


# --------------------------------------------------------------------------------------------- CLI
def _split(values, conv=str):
    out = []
    for v in values or []:
        for p in str(v).split(","):
            p = p.strip()
            if p:
                out.append(conv(p))
    return out


def _size(s: str):
    m = re.fullmatch(r"(\d+)[xX*](\d+)", s)
    if not m:
        raise argparse.ArgumentTypeError(f"size must be WxH, got {s!r}")
    return int(m.group(1)), int(m.group(2))


def _count(s: str) -> int:
    s = s.lower().replace("_", "")
    mult = 1
    if s.endswith("k"):
        mult, s = 1000, s[:-1]
    elif s.endswith("m"):
        mult, s = 1000000, s[:-1]
    return int(float(s) * mult)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument("--device", action="append", help="cpu|cuda (repeatable or comma list; default cpu)")
    p.add_argument("--sizes", action="append", help="WxH list, e.g. 256x256,800x800 (default 256x256)")
    p.add_argument("--gaussians", action="append", help="N list, e.g. 20000,100k (default 20000)")
    p.add_argument("--channels", action="append", help="extra channel counts, e.g. 0,4 (default 0)")
    p.add_argument("--sh-degree", type=int, default=3, help="SH degree (default 3; -1 = plain RGB colours)")
    p.add_argument("--warmup", type=int, default=10)
    p.add_argument("--iters", type=int, default=50)
    p.add_argument("--time-budget", type=float, default=60.0,
                   help="stop a timing loop early after this many seconds (at least 3 iterations; default 60)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--results", default=None,
                   help="JSON-lines file the rows are appended to (default benchmarks/results/bench_raster.jsonl; "
                        "'-': none)")
    p.add_argument("--gsplat", action="store_true", help="also time gsplat.rasterization (cuda only)")
    p.add_argument("--gsplat-channels", choices=("precompute", "skip"), default="precompute",
                   help="with extra channels: give gsplat colors [N,3+C] (default) or skip gsplat")
    p.add_argument("--no-memory", action="store_true", help="skip the peak-memory pass")
    p.add_argument("--deterministic", action="store_true", help="Warp's run-to-run deterministic atomics")
    p.add_argument("--pipeline", action="store_true",
                   help="also time the training step on Warp arrays (render + L1/SSIM loss + backward + Adam) in "
                        "'color' and 'deferred' mode, with a per-stage table (projection, binning+sort, blend, "
                        "deferred, loss, Adam; forward and backward)")
    a = p.parse_args(argv)
    a.device = _split(a.device) or ["cpu"]
    a.sizes = [_size(s) for s in _split(a.sizes)] or [(256, 256)]
    a.gaussians = _split(a.gaussians, _count) or [20000]
    a.channels = _split(a.channels, int) or [0]
    for d in a.device:
        if d not in ("cpu", "cuda") and not d.startswith("cuda:"):
            p.error(f"--device must be cpu or cuda, got {d!r}")
    return a


# ------------------------------------------------------------------------------------------- scene
def make_scene(n, width, height, channels, sh_degree, seed, device):
    g = torch.Generator().manual_seed(seed)
    means = torch.rand(n, 3, generator=g) * 2.0 - 1.0
    scales = torch.exp(torch.rand(n, 3, generator=g) * 1.5 - 5.0)  # exp(U(-5, -3.5))
    opacities = torch.sigmoid(torch.randn(n, generator=g))
    quats = torch.randn(n, 4, generator=g)
    quats = quats / quats.norm(dim=-1, keepdim=True)
    if sh_degree >= 0:
        colors = torch.randn(n, (sh_degree + 1) ** 2, 3, generator=g) * 0.5
    else:
        colors = torch.rand(n, 3, generator=g)
    extra = torch.rand(n, channels, generator=g) if channels > 0 else None
    viewmat = torch.eye(4)
    viewmat[2, 3] = 3.5
    f = (width / 2.0) / math.tan(0.345)
    K = torch.tensor([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])
    w_color = torch.rand(height, width, 3, generator=g)
    w_extra = torch.rand(height, width, channels, generator=g) if channels > 0 else None

    def dev(t, grad):
        if t is None:
            return None
        t = t.to(device=device, dtype=torch.float32).contiguous()
        return t.requires_grad_(True) if grad else t

    s = dict(means=dev(means, True), quats=dev(quats, True), scales=dev(scales, True),
             opacities=dev(opacities, True), colors=dev(colors, True), extra=dev(extra, True),
             viewmat=dev(viewmat, False), K=dev(K, False), w_color=dev(w_color, False),
             w_extra=dev(w_extra, False), width=width, height=height, channels=channels,
             sh_degree=sh_degree, n=n)
    s["params"] = [s[k] for k in ("means", "quats", "scales", "opacities", "colors", "extra") if s[k] is not None]
    return s


def ours_fn(wgt, s):
    deg = s["sh_degree"] if s["sh_degree"] >= 0 else None

    def run(backward: bool):
        out = wgt.rasterize(s["means"], s["quats"], s["scales"], s["opacities"], s["colors"], s["viewmat"],
                            s["K"], s["width"], s["height"], sh_degree=deg, extra=s["extra"],
                            near_plane=0.01, far_plane=1e10, eps2d=0.3, antialiased=False)
        loss = (out["color"] * s["w_color"]).sum()
        if s["channels"]:
            loss = loss + (out["extra"] * s["w_extra"]).sum()
        if backward:
            loss.backward()
        return out, loss

    return run


def gsplat_fn(gsplat, s):
    deg = s["sh_degree"] if s["sh_degree"] >= 0 else None
    C = s["channels"]
    campos = torch.inverse(s["viewmat"])[:3, 3]

    def run(backward: bool):
        if C == 0:
            colors, sh_degree = s["colors"], deg
        else:
            if deg is not None:
                rgb = gsplat.spherical_harmonics(deg, s["means"] - campos, s["colors"])
                rgb = torch.clamp_min(rgb + 0.5, 0.0)
            else:
                rgb = s["colors"]
            colors, sh_degree = torch.cat([rgb, s["extra"]], dim=-1), None
        render, alpha, _meta = gsplat.rasterization(
            s["means"], s["quats"], s["scales"], s["opacities"], colors, s["viewmat"][None], s["K"][None],
            s["width"], s["height"], near_plane=0.01, far_plane=1e10, eps2d=0.3, sh_degree=sh_degree,
            packed=False, rasterize_mode="classic")
        img = render[0]
        loss = (img[..., :3] * s["w_color"]).sum()
        if C:
            loss = loss + (img[..., 3:3 + C] * s["w_extra"]).sum()
        if backward:
            loss.backward()
        return {"color": img[..., :3], "extra": img[..., 3:] if C else None, "alpha": alpha[0]}, loss

    return run


# ----------------------------------------------------------------------------------------- timing
def _sync(device):
    if device.startswith("cuda"):
        torch.cuda.synchronize(device)


def _zero(params):
    for p in params:
        p.grad = None


def time_run(run, params, device, backward, warmup, iters, budget):
    first = None
    for i in range(max(warmup, 0)):
        _zero(params)
        t0 = time.perf_counter()
        run(backward)
        _sync(device)
        if i == 0:
            first = time.perf_counter() - t0
    times = []
    start = time.perf_counter()
    for _ in range(max(iters, 1)):
        _zero(params)
        _sync(device)
        t0 = time.perf_counter()
        run(backward)
        _sync(device)
        times.append((time.perf_counter() - t0) * 1e3)
        if len(times) >= 3 and time.perf_counter() - start > budget:
            break
    _zero(params)
    return {
        "mean_ms": statistics.fmean(times),
        "median_ms": statistics.median(times),
        "min_ms": min(times),
        "std_ms": statistics.pstdev(times) if len(times) > 1 else 0.0,
        "iters": len(times),
        "first_call_s": first,
    }


class _RssSampler:
    """Samples this process's resident set size (Linux /proc/self/statm) in a background thread."""

    def __init__(self, interval=0.001):
        self.interval, self.peak, self._stop = interval, 0, threading.Event()
        self._page = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096

    def rss(self):
        try:
            with open("/proc/self/statm") as f:
                return int(f.read().split()[1]) * self._page
        except Exception:
            return 0

    def _loop(self):
        while not self._stop.is_set():
            self.peak = max(self.peak, self.rss())
            time.sleep(self.interval)

    def __enter__(self):
        self.base = self.rss()
        self.peak = self.base
        self._t = threading.Thread(target=self._loop, daemon=True)
        self._t.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._t.join()
        self.peak = max(self.peak, self.rss())


def _warp_tracked_peak(wp, fn, device):
    """Run fn() under wp.ScopedMemoryTracker; return Warp's peak bytes on `device` (None if unavailable)."""
    if wp is None or not hasattr(wp, "ScopedMemoryTracker"):
        fn()
        return None
    texts = []
    tracker = wp.ScopedMemoryTracker("bench", print=True, report_func=texts.append)
    with tracker:
        if hasattr(tracker, "clear"):
            tracker.clear()
        fn()
    if not texts:
        return 0
    units = {"B": 1, "bytes": 1, "KB": 1024, "MB": 1024 ** 2, "GB": 1024 ** 3, "TB": 1024 ** 4}
    want = "cpu" if device == "cpu" else ("cuda:0" if device == "cuda" else device)
    peak, in_peak = {}, False
    for line in texts[-1].splitlines():
        if line.strip().startswith("Peak usage"):
            in_peak = True
            continue
        if in_peak:
            m = re.match(r"\s+(\S+)\s+([\d.]+)\s*(B|bytes|KB|MB|GB|TB)\s*$", line)
            if not m:
                break
            peak[m.group(1)] = float(m.group(2)) * units[m.group(3)]
    if not peak:
        return 0
    if want in peak:
        return int(peak[want])
    return int(sum(v for k, v in peak.items() if k.startswith(want.split(":")[0])))


def measure_memory(run, params, device, wp):
    _zero(params)
    gc.collect()
    res = {}
    if device.startswith("cuda"):
        torch.cuda.synchronize(device)
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats(device)
        base = torch.cuda.memory_allocated(device)

        def go():
            run(True)
            torch.cuda.synchronize(device)

        wpeak = _warp_tracked_peak(wp, go, device)
        res["torch_peak_delta_mb"] = (torch.cuda.max_memory_allocated(device) - base) / 2 ** 20
        res["warp_tracked_peak_mb"] = None if wpeak is None else wpeak / 2 ** 20
        res["peak_mb"] = res["torch_peak_delta_mb"] + (res["warp_tracked_peak_mb"] or 0.0)
        res["method"] = ("torch.cuda.max_memory_allocated delta + Warp ScopedMemoryTracker peak "
                         "(sum of the two peaks: an upper bound)")
    else:
        ru0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
        with _RssSampler() as smp:
            wpeak = _warp_tracked_peak(wp, lambda: run(True), device)
        ru1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        res["ru_maxrss_delta_mb"] = (ru1 - ru0) / 1024.0
        res["rss_sampled_peak_delta_mb"] = (smp.peak - smp.base) / 2 ** 20
        res["warp_tracked_peak_mb"] = None if wpeak is None else wpeak / 2 ** 20
        res["peak_mb"] = res["warp_tracked_peak_mb"]
        res["method"] = ("peak_mb = Warp ScopedMemoryTracker peak (Warp's own buffers; torch CPU tensors such as "
                         "outputs/grads not counted); also resource ru_maxrss delta (process high-water mark: "
                         "0 when below an earlier peak) and a sampled RSS peak delta (/proc/self/statm, ~1 ms; "
                         "small when malloc reuses memory freed by the earlier iterations)")
    _zero(params)
    return res


def _finite(out, params):
    ok = all(bool(torch.isfinite(v).all()) for v in out.values() if isinstance(v, torch.Tensor) and v.is_floating_point())
    return ok and all(p.grad is None or bool(torch.isfinite(p.grad).all()) for p in params)


# ----------------------------------------------------------------------------- pipeline (Warp API)
def scene_gaussians(n, width, height, sh_degree, seed, device):
    """The random scene of :func:`make_scene` as raw ``warpgs.Gaussians`` (refl logits ~ N(-2, 1)) and its camera."""
    import numpy as np

    import warpgs

    s = make_scene(n, width, height, 0, sh_degree, seed, "cpu")
    rng = np.random.default_rng(seed)
    o = s["opacities"].detach().numpy()
    params = dict(means=s["means"].detach().numpy(), quats=s["quats"].detach().numpy(),
                  log_scales=np.log(s["scales"].detach().numpy()), opacity_logits=np.log(o / (1 - o)),
                  sh=s["colors"].detach().numpy(), refl_logits=rng.normal(-2.0, 1.0, n).astype(np.float32))  # fmt: skip
    g = warpgs.Gaussians.from_numpy(params, device=device)
    return g, warpgs.Camera(s["viewmat"].numpy(), s["K"].numpy(), width, height)


def bench_pipeline(device, width, height, n, args):
    """render(mode) -> fused L1+SSIM loss -> backward -> Adam, on Warp arrays (what the trainer runs per
    iteration). Rows: mode 'color' (3-channel blend, no env map) and 'deferred' (normal + strength channels, the
    per-pixel reflection pass against a 128^2 cube map). Then the same step once more per iteration inside
    ``warpgs.profiling.collect()`` (each stage synchronised) for the per-stage table."""
    import numpy as np
    import warp as wp

    import warpgs
    from warpgs import profiling
    from warpgs.losses import image_loss
    from warpgs.model import PARAM_NAMES
    from warpgs.optim import Adam

    g, cam = scene_gaussians(n, width, height, max(args.sh_degree, 0), args.seed, device)
    rng = np.random.default_rng(args.seed)
    env = warpgs.EnvMap.random(128, seed=args.seed, device=device)
    target = wp.array(rng.uniform(0, 1, (height, width, 3)).astype(np.float32), dtype=wp.vec3, device=device)
    opt = Adam()
    for name in PARAM_NAMES:
        opt.add_group(name, getattr(g, name), 0.0)  # lr 0: the step runs, the scene stays fixed
    opt.add_group("envmap", env.raw, 0.0, per_gaussian=False)
    rows = {}
    for mode in ("color", "deferred"):
        def run(backward, mode=mode):
            r = warpgs.render(g, cam, env, mode=mode)
            if backward:
                _values, grad = image_loss(r.image, target, sync=False)
                grads = r.backward(grad, envmap_grad=mode != "color")
                step = {name: getattr(grads, name) for name in PARAM_NAMES}
                step["envmap"] = grads.envmap if mode != "color" else None
                if mode == "color":
                    step["refl_logits"] = None
                opt.step(step)
            return r

        def timed(backward):
            for _ in range(max(args.warmup, 1)):
                run(backward)
            wp.synchronize_device(device)
            times = []
            start = time.perf_counter()
            for _ in range(max(args.iters, 1)):
                t0 = time.perf_counter()
                run(backward)
                wp.synchronize_device(device)
                times.append((time.perf_counter() - t0) * 1e3)
                if len(times) >= 3 and time.perf_counter() - start > args.time_budget:
                    break
            return {"mean_ms": statistics.fmean(times), "median_ms": statistics.median(times), "iters": len(times)}

        rows[mode] = {"render_ms": timed(False), "render_loss_backward_ms": timed(True)}
        iters = max(3, min(args.iters, 20))
        with profiling.collect() as stages:
            for _ in range(iters):
                run(True)
        rows[mode]["stages_ms"] = {k: 1e3 * v / iters for k, v in stages.items()}
        print(f"   stages {mode} (ms, each synchronised): "
              + ", ".join(f"{k} {v:.3f}" for k, v in rows[mode]["stages_ms"].items()), flush=True)
    c, d = rows["color"], rows["deferred"]
    rows["ratio_render"] = d["render_ms"]["mean_ms"] / c["render_ms"]["mean_ms"]
    rows["ratio_train_step"] = d["render_loss_backward_ms"]["mean_ms"] / c["render_loss_backward_ms"]["mean_ms"]
    print(f"   pipeline {device} {width}x{height} N={n}: render color {c['render_ms']['mean_ms']:.2f} ms, "
          f"deferred {d['render_ms']['mean_ms']:.2f} ms (x{rows['ratio_render']:.3f}); render+loss+backward "
          f"color {c['render_loss_backward_ms']['mean_ms']:.2f} ms, deferred "
          f"{d['render_loss_backward_ms']['mean_ms']:.2f} ms (x{rows['ratio_train_step']:.3f})", flush=True)
    return rows


# ------------------------------------------------------------------------------------------ driver
def bench_one(impl_name, run, s, device, args, wp):
    r = {"impl": impl_name}
    try:
        r["fwd"] = time_run(run, s["params"], device, False, args.warmup, args.iters, args.time_budget)
        r["fwd_bwd"] = time_run(run, s["params"], device, True, args.warmup, args.iters, args.time_budget)
        if not args.no_memory:
            r["memory"] = measure_memory(run, s["params"], device, wp)
        _zero(s["params"])
        out, _ = run(True)
        _sync(device)
        r["finite"] = _finite(out, s["params"])
        _zero(s["params"])
        with torch.no_grad():
            o, _ = run(False)
        r["_image"] = o["color"].detach().float().clone()
    except Exception as e:
        r["error"] = f"{type(e).__name__}: {e}"
        r["traceback"] = traceback.format_exc()
        print(f"  !! {impl_name} failed: {r['error']}", file=sys.stderr)
    finally:
        _zero(s["params"])
        if device.startswith("cuda"):
            torch.cuda.empty_cache()
    return r


def device_name(device):
    if device.startswith("cuda"):
        return torch.cuda.get_device_name(device)
    name = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    name = line.split(":", 1)[1].strip()
                    break
    except Exception:
        pass
    return f"{name} ({os.cpu_count()} logical CPUs, torch threads {torch.get_num_threads()})"


def _fmt(v, nd=2):
    return "-" if v is None else (f"{v:.{nd}f}" if isinstance(v, float) else str(v))


def print_table(rows):
    hdr = ["device", "size", "N", "C", "fwd ms", "f+b ms", "peak MB", "gs fwd", "gs f+b", "gs MB",
           "fwd x", "f+b x", "mem x", "note"]
    lines = []
    for r in rows:
        o, g = r.get("ours", {}), r.get("gsplat") or {}
        note = []
        if "error" in o:
            note.append("ours: " + o["error"][:60])
        if o.get("finite") is False:
            note.append("ours: non-finite")
        if r.get("gsplat_skipped"):
            note.append("gsplat: " + r["gsplat_skipped"][:50])
        elif "error" in g:
            note.append("gsplat: " + g["error"][:60])
        if r.get("image_rel_diff") is not None:
            note.append(f"img rel diff {r['image_rel_diff']:.1e}")
        lines.append([r["device"], f"{r['width']}x{r['height']}", str(r["n"]), str(r["channels"]),
                      _fmt(o.get("fwd", {}).get("mean_ms")), _fmt(o.get("fwd_bwd", {}).get("mean_ms")),
                      _fmt(o.get("memory", {}).get("peak_mb"), 1),
                      _fmt(g.get("fwd", {}).get("mean_ms")), _fmt(g.get("fwd_bwd", {}).get("mean_ms")),
                      _fmt(g.get("memory", {}).get("peak_mb"), 1),
                      _fmt(r.get("ratio_fwd")), _fmt(r.get("ratio_fwd_bwd")), _fmt(r.get("ratio_mem")),
                      "; ".join(note)])
    w = [max(len(h), *(len(l[i]) for l in lines)) if lines else len(h) for i, h in enumerate(hdr)]
    fmt = lambda cells: "  ".join(c.rjust(w[i]) if i < len(hdr) - 1 else c for i, c in enumerate(cells))
    print(fmt(hdr))
    print("  ".join("-" * x for x in w))
    for l in lines:
        print(fmt(l))
    print("(times: mean ms per iteration; x = ours / gsplat; peak MB: see 'memory.method' in the row)")


def _versions(wp, gsplat):
    v = {"python": sys.version.split()[0], "torch": torch.__version__, "torch_cuda": torch.version.cuda,
         "warp": getattr(wp, "__version__", None), "numpy": None, "gsplat": None, "warpgs": None}
    try:
        import numpy
        v["numpy"] = numpy.__version__
    except Exception:
        pass
    if gsplat is not None:
        v["gsplat"] = getattr(gsplat, "__version__", "?")
    try:
        import warpgs
        v["warpgs"] = getattr(warpgs, "__version__", None)
        if v["warpgs"] is None:
            from importlib.metadata import version
            v["warpgs"] = version("warpgs")
    except Exception:
        pass
    return v


def main(argv=None):
    args = parse_args(argv)
    try:
        import warp as wp
        wp.config.quiet = True
    except Exception as e:
        _die_import("warp (warp-lang)", e)
    if args.deterministic:
        from warpgs._warp import set_deterministic

        set_deterministic(True)
    try:
        import warpgs.torch as wgt
    except Exception as e:
        traceback.print_exc()
        _die_import("warpgs.torch", e)
    if not hasattr(wgt, "rasterize"):
        print("ERROR: warpgs.torch has no rasterize()", file=sys.stderr)
        sys.exit(1)

    gsplat, gsplat_err = None, None
    if args.gsplat:
        try:
            import gsplat  # noqa: F811  (its CUDA extension JIT-compiles on the first call, ~minutes)
        except Exception as e:
            gsplat_err = f"import failed: {type(e).__name__}: {e}"
            print(f"WARNING: --gsplat given but gsplat does not import ({e}); timing ours only", file=sys.stderr)

    devices = []
    for d in args.device:
        if d.startswith("cuda") and not torch.cuda.is_available():
            print(f"WARNING: {d} requested but torch.cuda.is_available() is False; skipping", file=sys.stderr)
            continue
        devices.append(d)
    if not devices:
        print("ERROR: no usable device", file=sys.stderr)
        sys.exit(1)

    scene_desc = {
        "means": "U[-1,1]^3", "scales": "exp(U(-5,-3.5)) per axis", "opacities": "sigmoid(N(0,1)), shape [N]",
        "quats": "normalised N(0,1)^4 (wxyz), uniform random unit quaternions",
        "colors": (f"SH degree {args.sh_degree}: [N,{(args.sh_degree + 1) ** 2},3] ~ N(0,1)*0.5"
                   if args.sh_degree >= 0 else "RGB [N,3] ~ U(0,1)"),
        "extra": "[N,C] ~ U(0,1)",
        "camera": "identity rotation, viewmat translation (0,0,3.5), fx=fy=(W/2)/tan(0.345), cx=W/2, cy=H/2",
        "render": "near 0.01, far 1e10, eps2d 0.3, classic (antialiased=False), black background",
        "loss": "sum(color*Wc) + sum(extra*We), Wc/We fixed U(0,1) [H,W,3]/[H,W,C]",
        "timing": ("fwd = rasterize + loss; fwd_bwd = + loss.backward(); inputs require grad; per-iteration "
                   "synchronised perf_counter; mean over timed iterations after warm-up"),
        "gsplat": ("gsplat.rasterization(..., colors=sh [N,K,3], sh_degree, packed=False, classic); with C>0 "
                   "colors=[N,3+C]=cat(clamp_min(gsplat.spherical_harmonics(deg, means-campos, sh)+0.5,0), extra) "
                   "computed inside the timed region, sh_degree=None" if args.gsplat_channels == "precompute"
                   else "skipped when C>0"),
        "seed": args.seed,
    }

    def meta_for(devs):
        return {
            "benchmark": "bench_raster", "timestamp": datetime.datetime.now().astimezone().isoformat(),
            "host": socket.gethostname(), "platform": platform.platform(), "argv": sys.argv,
            "devices": {d: device_name(d) for d in devs}, "versions": _versions(wp, gsplat),
            "params": {"sizes": [f"{w}x{h}" for w, h in args.sizes], "gaussians": args.gaussians,
                       "channels": args.channels, "sh_degree": args.sh_degree, "warmup": args.warmup,
                       "iters": args.iters, "time_budget_s": args.time_budget, "gsplat": args.gsplat,
                       "gsplat_channels": args.gsplat_channels, "seed": args.seed},
            "scene": scene_desc, "gsplat_import_error": gsplat_err,
        }

    all_rows, failures = [], 0
    for device in devices:
        print(f"== device {device}: {device_name(device)}")
        for (W, H) in args.sizes:
            for n in args.gaussians:
                for C in args.channels:
                    print(f"-- {device} {W}x{H} N={n} C={C}", flush=True)
                    s = make_scene(n, W, H, C, args.sh_degree, args.seed, device)
                    row = {"device": device, "width": W, "height": H, "n": n, "channels": C,
                           "sh_degree": args.sh_degree}
                    row["ours"] = bench_one("warpgs", ours_fn(wgt, s), s, device, args, wp)
                    if "error" in row["ours"]:
                        failures += 1
                    if args.gsplat:
                        if gsplat is None:
                            row["gsplat_skipped"] = gsplat_err or "not importable"
                        elif not device.startswith("cuda"):
                            row["gsplat_skipped"] = "gsplat is CUDA-only"
                        elif C > 0 and args.gsplat_channels == "skip":
                            row["gsplat_skipped"] = "extra channels (--gsplat-channels skip)"
                        else:
                            row["gsplat"] = bench_one("gsplat", gsplat_fn(gsplat, s), s, device, args, None)
                    o, g = row["ours"], row.get("gsplat") or {}
                    if "fwd" in o and "fwd" in g:
                        row["ratio_fwd"] = o["fwd"]["mean_ms"] / g["fwd"]["mean_ms"]
                        row["ratio_fwd_bwd"] = o["fwd_bwd"]["mean_ms"] / g["fwd_bwd"]["mean_ms"]
                        gm, om = g.get("memory", {}).get("peak_mb"), o.get("memory", {}).get("peak_mb")
                        row["ratio_mem"] = om / gm if gm and om is not None else None
                    ia, ib = o.pop("_image", None), g.pop("_image", None)
                    if ia is not None and ib is not None:
                        row["image_rel_diff"] = float((ia - ib).norm() / ib.norm().clamp_min(1e-12))
                        row["image_max_abs_diff"] = float((ia - ib).abs().max())
                    if args.pipeline and C == args.channels[0]:
                        try:
                            row["pipeline"] = bench_pipeline(device, W, H, n, args)
                        except Exception as e:
                            row["pipeline_error"] = f"{type(e).__name__}: {e}"
                            traceback.print_exc()
                            failures += 1
                    all_rows.append(row)
                    print_table([row])
                    del s
                    gc.collect()
        if args.results != "-":
            meta = meta_for([device])
            append_row("bench_raster", device=meta["devices"][device], path=args.results,
                       options=dict(meta["params"], deterministic=args.deterministic, pipeline=args.pipeline),
                       metrics=dict(results=[r for r in all_rows if r["device"] == device], versions=meta["versions"]))

    print()
    print("== summary")
    print_table(all_rows)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
