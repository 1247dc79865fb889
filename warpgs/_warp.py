"""Warp start-up in one place: quiet output unless asked, and the CUDA debugging check."""

import warp as wp

from .kernels.options import verbose, verify_cuda

_initialised = False


def init_warp():
    """Initialise Warp once: no per-module load chatter unless ``WARPGS_VERBOSE=1``; ``WARPGS_VERIFY_CUDA=1``
    checks for a CUDA error after every launch (``warpgs.kernels.options``). Compiled kernels are cached where
    Warp keeps them (``WARP_CACHE_PATH``, else its per-user cache)."""
    global _initialised
    if _initialised:
        return
    if not verbose():
        wp.config.log_level = wp.LOG_WARNING
    if verify_cuda():  # debugging: a CUDA fault names its kernel (slow)
        wp.config.verify_cuda = True
    wp.init()
    _initialised = True


def resolve_device(device=None):
    """``None`` -> CUDA when available, else CPU; otherwise whatever Warp accepts ("cpu", "cuda", "cuda:0")."""
    init_warp()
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
