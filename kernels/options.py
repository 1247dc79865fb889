"""The code choices a caller can make, in one place: :class:`KernelOptions`, and the few environment variables.

:class:`KernelOptions` is a frozen value passed down explicitly, in the spirit of ``warp.config`` (every field
documented below): ``warpgs.rasterize(..., options=)``, ``warpgs.render(..., options=)`` and
``warpgs.torch.rasterize(..., options=)`` take one, and the rasterization keeps it for its adjoint. The default
is what the measurements chose (``docs/performance.md``); every other code path of the kernels is either the
only one or chosen by the device, the tile size and the channel count.

The environment is read here and nowhere else, for what a user sets from outside a program:

* ``WARPGS_CPU_THREADS``: threads for CPU launches (default: every core). Results are deterministic for a given
  count;
* ``WARPGS_VERBOSE=1``: Warp's module-load messages;
* ``WARPGS_VERIFY_CUDA=1`` (debugging, slow): Warp checks for a CUDA error after every launch, so a fault names
  its kernel;
* ``WARPGS_POISON_BUFFERS=1`` (debugging): every buffer handed out without zeroing is filled with NaN (integers:
  all bits set), so a kernel that reads what no one wrote shows (``warpgs.kernels.reuse``).

Warp's own kernel cache follows ``WARP_CACHE_PATH``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

CPU_THREADS_VARIABLE = "WARPGS_CPU_THREADS"


@dataclass(frozen=True)
class KernelOptions:
    """Choices of the splatting kernels that a caller may want to change; the defaults are the measured best."""

    fixed_order_adjoint: bool = False
    """Sum the blend adjoint's per-warp partial gradient rows per Gaussian in a fixed order instead of with float
    atomics: run-to-run reproducible gradients on CUDA, at about twice the adjoint's time. Always on in Warp's
    deterministic mode on CUDA (``warpgs._warp.set_deterministic``, ``warpgs train --deterministic``), whose
    deterministic atomics cannot bound this kernel's atomic count. CPU gradients are deterministic either way
    (fixed partition and reduction order); there it only selects the same path, for tests."""

    max_registers_forward: int | None = None
    """CUDA register cap (``__maxnreg__``) of the blend forward kernel; None: the compiler's choice, which fits
    the 256-thread tile blocks well as it is."""

    max_registers_backward: int | None = 80
    """CUDA register cap of the blend adjoint kernel; None: the compiler's choice. At 80 a 256-thread block with
    four extra channels (the trainer's deferred render) fits three times per SM instead of twice, for a few
    bytes of spills; a GPU with another register file may want another value (``docs/performance.md``)."""

    def __post_init__(self):
        for name in ("max_registers_forward", "max_registers_backward"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, int) or isinstance(v, bool) or not 16 <= v <= 255):
                raise ValueError(f"KernelOptions.{name} must be None or an int in [16, 255], got {v!r}")


DEFAULT_OPTIONS = KernelOptions()


def cpu_threads_from_environment() -> int | None:
    """``WARPGS_CPU_THREADS`` as a thread count (at least 1), or None when unset or empty."""
    value = os.environ.get(CPU_THREADS_VARIABLE)
    return max(1, int(value)) if value else None


def verbose() -> bool:
    """``WARPGS_VERBOSE=1``: show Warp's module-load messages."""
    return os.environ.get("WARPGS_VERBOSE", "0") == "1"


def verify_cuda() -> bool:
    """``WARPGS_VERIFY_CUDA=1``: check for a CUDA error after every launch (debugging; slow)."""
    return os.environ.get("WARPGS_VERIFY_CUDA", "0") == "1"


def poison_buffers() -> bool:
    """``WARPGS_POISON_BUFFERS=1``: fill every buffer handed out without zeroing with NaN / all bits set."""
    return os.environ.get("WARPGS_POISON_BUFFERS", "0") == "1"
