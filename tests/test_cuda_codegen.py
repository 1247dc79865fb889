"""Every Warp kernel of the package builds for CUDA (sm_90 through NVRTC) on any machine, GPU or not.

The CPU test run never compiles the CUDA-only code paths (the blend's shared-memory batches and warp-lane sums,
the register caps, ``wp.static`` branches taken only on CUDA). ``wp.compile_aot_module(..., device=None,
arch=90)`` builds a module ahead of time for an H100 with the NVRTC that Warp's wheel ships, without a driver,
so a CUDA-only syntax or type error fails here instead of on the GPU machine. It checks that the code builds,
not what it computes (the ``[cuda]`` tests do that on a GPU).
"""

from __future__ import annotations

import importlib
import pkgutil

import pytest
import warp as wp

import warpgs
import warpgs.kernels
from warpgs._warp import init_warp

ARCH = 90  # H100 / H200: the GPUs the benchmarks run on

# the kernel factories' variants: (num_extra, depth_grad, stat_extra, shared, color_stat, reduce-scatter row
# width, max registers forward / backward)
BLEND_VARIANTS = [
    (0, True, 0, True, False, 0, None, None),
    (4, False, 3, True, True, 0, None, None),
    (4, False, 0, False, True, 0, None, None),  # the packed-geometry path (CUDA runs it for tiles too big to stage)
    (4, False, 0, True, True, 0, 40, 64),  # a register-capped build (benchmarks/bench_blend_ab.py)
    (4, False, 0, True, True, 16, None, None),  # the reduce-scatter adjoint (the trainer's deferred render)
    (4, False, 0, True, False, 16, None, None),  # ... after densification
    (0, True, 0, True, False, 16, None, None),  # ... colour only, with depth
    (9, True, 0, True, True, 32, None, None),  # ... the 32-float rows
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


@pytest.mark.skipif(ARCH not in _nvrtc_archs(), reason=f"this Warp build has no NVRTC for sm_{ARCH}")
def test_every_kernel_module_compiles_for_cuda(tmp_path):
    mods = _modules()
    assert len(mods) >= 20, f"only {len(mods)} kernel modules found: the discovery misses some"
    failed = []
    for name, module in sorted(mods.items()):
        try:
            wp.compile_aot_module(module, device=None, arch=ARCH, module_dir=str(tmp_path / "aot"))
        except Exception as e:  # report every module that fails, not just the first
            failed.append(f"{name}: {str(e).splitlines()[0] if str(e) else type(e).__name__}")
    assert not failed, "CUDA build failed:\n" + "\n".join(failed)
