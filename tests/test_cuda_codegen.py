"""Every Warp kernel of the package builds for CUDA (sm_90 through NVRTC) on any machine, GPU or not.

The CPU test run never compiles the CUDA-only code paths (the blend's shared-memory batches and warp-lane sums,
the register caps, ``wp.static`` branches taken only on CUDA). ``wp.compile_aot_module(..., device=None,
arch=90)`` builds a module ahead of time for an H100 with the NVRTC that Warp's wheel ships, without a driver,
so a CUDA-only syntax or type error fails here instead of on the GPU machine. It checks that the code builds,
not what it computes (the ``[cuda]`` tests do that on a GPU), and that no kernel outside
``LOCAL_MEMORY_ALLOWED`` keeps per-thread arrays in local memory (read from the PTX).
"""

from __future__ import annotations

import importlib
import pkgutil
import re

import pytest
import warp as wp

import warpgs
import warpgs.kernels
from warpgs._warp import init_warp

ARCH = 90  # H100 / H200: the GPUs the benchmarks run on

# the kernel factories' variants: (num_extra, depth_grad, batch (entries staged a round, 0: packed geometry rows),
# color_stat, reduce-scatter row width, max registers forward / backward)
BLEND_VARIANTS = [
    (0, True, 256, False, 0, None, None),
    (4, False, 256, True, 0, None, None),
    (4, False, 0, True, 0, None, None),  # the packed-geometry path (CUDA runs it for tiles too big to stage)
    (4, False, 256, True, 0, 40, 64),  # a register-capped build (KernelOptions)
    (4, False, 256, True, 16, None, 80),  # the reduce-scatter adjoint (the trainer's deferred render)
    (4, False, 256, False, 16, None, 80),  # ... after densification
    (0, True, 256, False, 16, None, 80),  # ... colour only, with depth
    (9, True, 64, True, 32, None, None),  # ... the 32-float rows, 8x8 tiles
]


def _nvrtc_archs() -> set:
    init_warp()
    from warp._src.context import runtime  # (no public accessor for NVRTC's architectures)

    return set(getattr(runtime, "nvrtc_supported_archs", None) or ())


def _package_kernels() -> list:
    """Every ``wp.Kernel`` defined at module level in warpgs and warpgs.kernels, plus the factory variants."""
    from warpgs.kernels import blend

    kernels = []
    for pkg in (warpgs, warpgs.kernels):
        for info in pkgutil.iter_modules(pkg.__path__, pkg.__name__ + "."):
            if info.name == "warpgs.torch":  # torch is optional; it defines no kernels
                continue
            mod = importlib.import_module(info.name)
            # (by the defining Python module: "unique"-module kernels have generated module names)
            kernels += [v for v in vars(mod).values()
                        if isinstance(v, wp.Kernel) and v.func.__module__.startswith("warpgs")]
    for args in BLEND_VARIANTS:
        kernels += list(blend._blend_kernels(*args))
    return kernels


def _modules() -> dict:
    mods = {}
    for k in _package_kernels():
        mods.setdefault(k.module.name, k.module)
    return mods


# kernels whose PTX keeps an array in local (per-thread stack) memory, and why that is fine: a vector or matrix
# indexed at run time (Warp copies every argument and most values into locals, and a run-time index keeps the
# copy in memory). A hot kernel doing so costs local-memory traffic per thread (an Adam step that indexed its
# group vectors per thread: ~600 bytes each), so a kernel not listed here fails the test.
LOCAL_MEMORY_ALLOWED = {
    "adam_group_table": "MAX_GROUPS threads copy the launch's vectors into the group table",
    "deferred_forward": "cube-map face tables indexed by the face; one thread per pixel, 0.02 ms at 800x800",
    "deferred_backward": "as deferred_forward",
    "forward_shading_forward": "the deferred pass's lookups per Gaussian",
    "forward_shading_backward": "as forward_shading_forward",
    "lookup_forward": "cube-map lookup (tests, tools)",
    "lookup_backward": "as lookup_forward",
    "cube_to_latlong": "env-map conversion (export)",
    "latlong_to_cube": "env-map conversion (import)",
    "knn_mean_sq_dist": "initialisation, once per run",
    "project_forward": "the 3x3 covariance built by rows; 0.04 ms at 300k Gaussians",
    "project_backward": "as project_forward",
}


def _local_memory_kernels(ptx: str) -> set:
    """Kernel names (without Warp's hash suffix) whose PTX loads or stores local memory."""
    found = set()
    for entry in re.split(r"\n(?=\.visible \.entry|\.entry)", ptx):
        m = re.match(r"\.(?:visible )?\.?entry (\S+)\(", entry.strip())
        if m and re.search(r"\b(?:ld|st)\.local", entry):
            name = m.group(1).split("_cuda_kernel_")[0]
            found.add(re.sub(r"_[0-9a-f]{8}$", "", name).split("_locals__")[-1])
    return found


@pytest.mark.skipif(ARCH not in _nvrtc_archs(), reason=f"this Warp build has no NVRTC for sm_{ARCH}")
def test_every_kernel_module_compiles_for_cuda(tmp_path):
    """Builds PTX (NVRTC's front end: every syntax and type error) and checks it for local-memory use."""
    mods = _modules()
    assert len(mods) >= 20, f"only {len(mods)} kernel modules found: the discovery misses some"
    failed = []
    local = set()
    for name, module in sorted(mods.items()):
        try:
            paths = wp.compile_aot_module(module, device=None, arch=ARCH, module_dir=str(tmp_path / "aot"),
                                          use_ptx=True)  # fmt: skip
        except Exception as e:  # report every module that fails, not just the first
            failed.append(f"{name}: {str(e).splitlines()[0] if str(e) else type(e).__name__}")
            continue
        for path in paths:
            if str(path).endswith(".ptx"):
                local |= _local_memory_kernels(open(path).read())
    assert not failed, "CUDA build failed:\n" + "\n".join(failed)
    assert "adam_group_table" in local, f"the PTX scan found no local memory where it is known: {sorted(local)}"
    unexpected = sorted(local - set(LOCAL_MEMORY_ALLOWED))
    assert not unexpected, f"kernels using local memory (see LOCAL_MEMORY_ALLOWED): {unexpected}"
