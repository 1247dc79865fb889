"""Warp start-up in one place: quiet output unless asked, and the CUDA debugging check."""

import os
import sys
import tempfile

import warp as wp

from .kernels.options import verbose as verbose_output
from .kernels.options import verify_cuda

_initialised = False
CUDA_DRIVER_WARNING = "Could not find or load the NVIDIA CUDA driver"  # Warp's native start-up message


def init_warp(verbose: bool | None = None, cuda_warning: bool = False):
    """Initialise Warp once: no per-module load chatter unless ``verbose`` (default: ``WARPGS_VERBOSE=1``,
    ``warpgs.kernels.options``); ``WARPGS_VERIFY_CUDA=1`` checks for a CUDA error after every launch. Warp's
    warning that no CUDA driver was found is shown only when verbose or with ``cuda_warning`` (CUDA was asked
    for): on a CPU machine every command would print it. Compiled kernels are cached where Warp keeps them
    (``WARP_CACHE_PATH``, else its per-user cache)."""
    global _initialised
    if _initialised:
        return
    if verbose is None:
        verbose = verbose_output()
    if not verbose:
        wp.config.log_level = wp.LOG_WARNING
    if verify_cuda():  # debugging: a CUDA fault names its kernel (slow)
        wp.config.verify_cuda = True
    if verbose or cuda_warning:
        wp.init()
    else:
        _init_without_driver_warning()
    _initialised = True


def _init_without_driver_warning():
    """``wp.init()`` with its native stderr caught, passed on less the missing-driver line (Warp prints it
    from C, past Python's ``sys.stderr``)."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as caught:
        os.dup2(caught.fileno(), 2)
        try:
            wp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        caught.seek(0)
        text = caught.read().decode(errors="replace")
    sys.stderr.write("".join(line for line in text.splitlines(True) if CUDA_DRIVER_WARNING not in line))


def resolve_device(device=None):
    """``None`` -> CUDA when available, else CPU; otherwise whatever Warp accepts ("cpu", "cuda", "cuda:0")."""
    init_warp(cuda_warning=device is not None and str(device).startswith("cuda"))
    if device is None:
        return wp.get_device("cuda:0") if wp.is_cuda_available() else wp.get_device("cpu")
    return wp.get_device(device)


def set_deterministic(enabled: bool = True):
    """Run-to-run deterministic CUDA atomics (Warp's ``DeterministicMode.RUN_TO_RUN``): gradient sums no longer
    depend on thread timing. The blend adjoint then sums per-warp partial rows in a fixed order
    (``warpgs.rasterize.fixed_order_adjoint``) instead of using atomics, whose count per thread Warp's
    deterministic atomics cannot bound (``KernelOptions.fixed_order_adjoint``). CPU runs are always deterministic (fixed partition and reduction
    order). Must be set before the first kernel is compiled."""
    wp.config.deterministic = wp.config.DeterministicMode.RUN_TO_RUN if enabled else wp.config.DeterministicMode.NOT_GUARANTEED
