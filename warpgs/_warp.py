"""Warp start-up in one place: kernel cache location and quiet output."""

import os

import warp as wp

_initialised = False


def init_warp():
    """Initialise Warp once: a stable kernel cache (``WARPGS_KERNEL_CACHE`` or ``WARP_CACHE_PATH``, else
    Warp's per-user default) so repeated runs reuse compiled kernels, and no per-module load chatter unless
    ``WARPGS_VERBOSE=1``; ``WARPGS_VERIFY_CUDA=1`` checks for a CUDA error after every launch."""
    global _initialised
    if _initialised:
        return
    cache = os.environ.get("WARPGS_KERNEL_CACHE")
    if cache:
        wp.config.kernel_cache_dir = cache
    if os.environ.get("WARPGS_VERBOSE", "0") != "1":
        wp.config.log_level = wp.LOG_WARNING
    if os.environ.get("WARPGS_VERIFY_CUDA", "0") == "1":  # debugging: a CUDA fault names its kernel (slow)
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
    deterministic atomics cannot bound. CPU runs are always deterministic (fixed partition and reduction
    order). Must be set before the first kernel is compiled."""
    wp.config.deterministic = wp.config.DeterministicMode.RUN_TO_RUN if enabled else wp.config.DeterministicMode.NOT_GUARANTEED
