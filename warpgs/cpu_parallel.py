"""Using every CPU core for Warp launches.

Warp runs one CPU launch on one thread (and releases the GIL while it runs), so the host splits work into
ranges launched from a thread pool:

* per-pixel blend launches: tiles in chunks, dealt round-robin over the threads (the adjoint) or claimed by
  them as they go (the forward; ``rasterize._launch_tiles``);
* per-row (per-Gaussian, per-parameter) launches: :func:`launch_rows` cuts ``[0, n)`` into one contiguous range
  per thread and passes *views* of the per-row arrays (marked with :class:`Rows`), so the kernels need no
  offset argument. Only for kernels where row ``i`` reads and writes row ``i`` of those arrays and nothing
  shared: then the result does not depend on the split, bit for bit;
* per-pixel image passes (the deferred reflection): :func:`row_bands` cuts the rows into one band per thread,
  the kernel taking its band's first row; :func:`run_bands` runs them.

``WARPGS_CPU_THREADS`` sets the thread count (default: the core count; read in ``warpgs.kernels.options``). On
CUDA every launch is one launch. The split thresholds below come from measurements on a 2-core machine
(``docs/performance.md``, CPU threads).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import warp as wp

from .kernels.options import cpu_threads_from_environment
from .kernels.reuse import launch, row_view

# [ours] rows per thread below which a split does not pay: waking the pool costs about half a millisecond, which
# compute-bound per-Gaussian kernels (projection, SH, the binning's tile tests) win back from ~8k rows a thread
# and memory-bound streaming kernels (Adam, activations) only from ~1M floats a thread.
MIN_ROWS_PER_THREAD = 8192
MEMORY_BOUND_MIN_ROWS = 1 << 20


_CORES = max(1, os.cpu_count() or 1)  # (read once: cpu_threads() runs for every launch)


def cpu_threads() -> int:
    """Threads for CPU launches: ``WARPGS_CPU_THREADS`` or the core count. Results are deterministic for a
    given count (fixed partition and reduction order), and for :func:`launch_rows` across counts too."""
    return cpu_threads_from_environment() or _CORES


_POOL: ThreadPoolExecutor | None = None


def pool(n: int) -> ThreadPoolExecutor:
    global _POOL
    if _POOL is None or _POOL._max_workers < n:
        _POOL = ThreadPoolExecutor(max_workers=n, thread_name_prefix="warpgs-cpu")
    return _POOL


def run_threads(work, n: int) -> None:
    """``work(t)`` for ``t = 0 .. n-1``, each on its own pool thread (one runs inline); returns when all are done
    (re-raising the first error)."""
    if n == 1:
        work(0)
        return
    for f in [pool(n).submit(work, t) for t in range(n)]:
        f.result()


class Rows:
    """Marks a launch argument of :func:`launch_rows` as per-row: row ``i`` of it belongs to thread ``i``."""

    __slots__ = ("array",)

    def __init__(self, array: wp.array):
        self.array = array


def _bind(args, a: int, b: int, split: bool):
    out = []
    for x in args:
        if isinstance(x, Rows):
            out.append(row_view(x.array, a, b) if split else x.array)
        else:
            out.append(x)
    return out


def launch_rows(kernel, n: int, inputs, outputs=(), device=None, align: int = 1, memory_bound: bool = False,
                min_rows: int | None = None, site=None, threads_per_align: int | None = None) -> int:  # fmt: skip
    """``launch(kernel, dim=n, ...)`` with :class:`Rows` arguments; on CPU split over ``cpu_threads()``
    threads in contiguous ranges whose starts are multiples of ``align`` (e.g. a kernel that indexes a
    per-position table with ``tid % row``), each at least ``min_rows`` long (default
    :data:`MIN_ROWS_PER_THREAD`, or :data:`MEMORY_BOUND_MIN_ROWS` for a ``memory_bound`` streaming kernel).
    ``threads_per_align``: launch that many threads per ``align`` rows instead of one per row (a kernel that
    works on a subset of every block, e.g. Adam on the first floats of each row; ``n`` and the :class:`Rows`
    slices still count rows). ``site``: see :func:`warpgs.kernels.reuse.launch`. Returns the number of
    launches."""
    device = wp.get_device(device)
    for x in (*inputs, *outputs):  # (longer is fine: a sort buffer's second half is scratch, left alone)
        if isinstance(x, Rows) and x.array.shape[0] < n:
            raise ValueError(f"{kernel.key}: a per-row argument has {x.array.shape[0]} rows, the launch {n}")
    if min_rows is None:
        min_rows = MEMORY_BOUND_MIN_ROWS if memory_bound else MIN_ROWS_PER_THREAD
    if threads_per_align is not None and n % align:
        raise ValueError(f"{kernel.key}: {n} rows are not whole blocks of {align}")

    def dim(a, b):
        return b - a if threads_per_align is None else (b - a) // align * threads_per_align

    threads = 1 if device.is_cuda else min(cpu_threads(), n // max(min_rows, 1))
    if threads <= 1:
        if n > 0:
            launch(kernel, dim=dim(0, n), inputs=_bind(inputs, 0, n, False), outputs=_bind(outputs, 0, n, False),
                   device=device, site=site)  # fmt: skip
        return int(n > 0)
    blocks = n // align  # (row kernels give the same result for any split, so the rounding here is free)
    bounds = [blocks * t // threads * align for t in range(threads)] + [n]

    def work(t):
        a, b = int(bounds[t]), int(bounds[t + 1])
        if b > a:
            launch(kernel, dim=dim(a, b), inputs=_bind(inputs, a, b, True), outputs=_bind(outputs, a, b, True),
                   device=device, site=site)  # fmt: skip

    run_threads(work, threads)
    return threads


# [ours] pixels per band below which a per-pixel pass is not split into row bands: below it the hand-off and the
# band's own texel-gradient buffer (zeroed, then summed) cost what the second core saves.
MIN_PIXELS_PER_BAND = 8192


def row_bands(height: int, width: int, device, min_pixels: int | None = None) -> list[tuple[int, int]]:
    """(first row, rows) of each band of an image's rows: one band per CPU thread, each of at least
    ``min_pixels`` (default :data:`MIN_PIXELS_PER_BAND`) pixels; a single band on CUDA."""
    device = wp.get_device(device)
    min_pixels = MIN_PIXELS_PER_BAND if min_pixels is None else min_pixels
    n = 1 if device.is_cuda else max(1, min(cpu_threads(), height, height * width // max(min_pixels, 1)))
    cuts = [height * t // n for t in range(n + 1)]
    return [(a, b - a) for a, b in zip(cuts, cuts[1:])]


def run_bands(work, bands: list[tuple]) -> None:
    """``work(t, *bands[t])`` for every band ``t`` (e.g. ``(first row, rows)`` of :func:`row_bands`), each on
    its own pool thread (see :func:`run_threads`)."""
    run_threads(lambda t: work(t, *bands[t]), len(bands))
