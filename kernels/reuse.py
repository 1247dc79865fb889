"""Host work reused between iterations: recorded launches (:func:`launch`) and a buffer pool (:func:`buffer`).

Why: on CUDA the rasterizer's forward+backward is bound by host time, and ``wp.launch`` packs every argument into
its C struct on every call (type checks, array descriptors) while an allocation costs Python time too; replaying
a recorded launch and reusing a buffer cost a fraction of that (``docs/performance.md``, host reuse).

**Recorded launches.** The first call of a launch site records the launch (``wp.launch(..., record_cmd=True)``);
later calls compare each argument's *signature* with the one last packed and repack
(``Launch.set_param_at_index``) only those that differ, then replay:

* an array's signature is what its packed descriptor holds: data and gradient pointers, shape, strides, dtype,
  device. A different array object at the same address with the same shape packs to the same bytes;
* a scalar compares by value, a vector or matrix by its bytes;
* an array that is the very object packed last matches at once (a weak reference: pooled buffers and cached
  views come back as the same objects), without building its signature.

A site keeps up to :data:`RECORDS_PER_SITE` records and replays the one whose signatures match best, so
buffers that alternate between iterations (the previous render is still alive while the next one is made)
hit every time. The records keep no reference to the arrays: like ``wp.launch``, the caller keeps them alive.
Records are per host thread (CPU launches of one kernel run concurrently from a thread pool).

**Buffer pool.** ``buffer(role, shape, dtype, device)`` returns an array of that role that nothing else
references any more (``sys.getrefcount``: views, torch tensors from ``wp.to_torch`` and numpy copies all hold a
reference), else allocates one. Up to :data:`BUFFERS_PER_ROLE` arrays per role are kept; a role asked for with
a new shape or dtype drops its old ones (so a growing Gaussian count does not pile up buffers). Reused memory
is stream-ordered on CUDA: the kernels that last used it were launched before on the same stream.
``capacity_buffer`` rounds the length up so that a size that varies from call to call (the intersection
count) reuses one allocation.

Inside ``with plain_calls():`` every call is a plain ``wp.launch`` / ``wp.empty`` / Warp view: the reference the
tests compare the reuse against.

Poisoned buffers (``WARPGS_POISON_BUFFERS=1``, or ``with poisoned_buffers():``; a debugging aid) fill every
buffer handed out without ``zero``, pooled or not (and those made by :func:`empty`), float ones with NaN and
integer ones with all bits set: a kernel that reads an element no one wrote (a gradient buffer left unzeroed, a
row a launch skipped) then shows as NaN or a wild index instead of as yesterday's values or a lucky zero. (A
uniform fill cannot show an unzeroed range table: its untouched (start, end) pairs read as empty ranges, as zeros
would.)
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import sys
import threading
import weakref

import warp as wp

from .options import poison_buffers

RECORDS_PER_SITE = 2  # ping-pong: the previous iteration's buffers are alive while the next are filled
BUFFERS_PER_ROLE = 3  # ping-pong plus one render held by the caller
CAPACITY_GROWTH = 1.25  # capacity_buffer: headroom when a variable-length buffer must grow

_records: dict = {}
_pool: dict = {}
_lock = threading.Lock()
_state = {"reuse": True, "poisoned": poison_buffers()}


@contextlib.contextmanager
def plain_calls():
    """Within the block: no recorded launch, pooled buffer or cached view (plain Warp calls), for comparison."""
    before = _state["reuse"]
    _state["reuse"] = False
    try:
        yield
    finally:
        _state["reuse"] = before


@contextlib.contextmanager
def poisoned_buffers(enabled: bool = True):
    """Within the block, buffers handed out without ``zero`` are poisoned (see the module docstring)."""
    before = _state["poisoned"]
    _state["poisoned"] = bool(enabled)
    try:
        yield
    finally:
        _state["poisoned"] = before


# ----------------------------------------------------------------------------------------------- launches
def _signature(v):
    if isinstance(v, wp.array):
        g = v.grad
        return (v.ptr, g.ptr if g is not None else None, v.shape, v.strides, v.dtype, v.device.ordinal)
    if isinstance(v, ctypes.Array):  # Warp vectors and matrices: their bytes (their == is slow Python)
        return (type(v), bytes(v))
    return v


def _same(s, old) -> bool:
    return s is old or (type(s) is type(old) and s == old)


def _ref(v):
    """A weak reference to an array argument (the record's fast check: the same object has the same
    descriptor), else None."""
    return weakref.ref(v) if isinstance(v, wp.array) else None


class _Record:
    __slots__ = ("cmd", "sigs", "refs", "dim")

    def __init__(self, cmd, args, dim):
        self.cmd, self.dim = cmd, dim
        self.sigs = [_signature(a) for a in args]
        self.refs = [_ref(a) for a in args]

    def misses(self, args, limit: int) -> list:
        """(index, signature) of the arguments that differ from what was packed last, or None when more
        than ``limit`` do. An array argument that is the very object packed last matches without its
        signature (pooled buffers and cached views come back as the same objects)."""
        out = []
        for i, (a, ref, old) in enumerate(zip(args, self.refs, self.sigs)):
            if ref is not None and ref() is a:
                continue
            sig = _signature(a)
            if _same(sig, old):
                if ref is not None:  # an equal array in another object: check that one by identity next time
                    self.refs[i] = _ref(a)
                continue
            out.append((i, sig))
            if len(out) > limit:
                return None
        return out


def launch(kernel, dim, inputs=(), outputs=(), device=None, block_dim=None, site=None) -> None:
    """``wp.launch(kernel, dim, inputs, outputs, device, block_dim)``, replayed from a record when possible.
    ``site`` separates launches of one kernel with unrelated argument sets within an iteration."""
    # (an empty launch runs nothing; Warp's deterministic mode records a different launch type: not replayed here)
    if not _state["reuse"] or dim == 0 or wp.config.deterministic != wp.config.DeterministicMode.NOT_GUARANTEED:
        wp.launch(kernel, dim=dim, inputs=inputs, outputs=outputs, device=device, block_dim=block_dim)
        return
    device = wp.get_device(device)
    args = (*inputs, *outputs)
    key = (kernel, device.ordinal, block_dim, site, threading.get_ident())
    records = _records.get(key)
    if records is None:
        records = _records[key] = []
    best, best_misses = None, None
    for rec in records:
        if len(rec.sigs) != len(args):
            continue
        misses = rec.misses(args, len(args) if best_misses is None else len(best_misses) - 1)
        if misses is not None:
            best, best_misses = rec, misses
            if not misses:
                break
    if best is None or (best_misses and len(records) < RECORDS_PER_SITE):
        with _lock:  # (recording loads the module: two CPU threads doing that at once crash Warp)
            cmd = wp.launch(kernel, dim=dim, inputs=inputs, outputs=outputs, device=device, block_dim=block_dim,
                            record_cmd=True)  # fmt: skip
        cmd.fwd_args = None  # kept by Warp only for CPU graph capture (unused here): do not hold the arrays
        records.append(_Record(cmd, args, dim))
        cmd.launch()
        return
    cmd = best.cmd
    for i, sig in best_misses:
        cmd.set_param_at_index(i, args[i])
        best.sigs[i], best.refs[i] = sig, _ref(args[i])
    if dim != best.dim:
        cmd.set_dim(dim)
        best.dim = dim
    cmd.launch()


# ------------------------------------------------------------------------------------------------ buffers
_FREE_REFS = 2  # references to a pooled array nobody else holds: its pool list's and getrefcount's argument


def _shape(shape) -> tuple:
    return (int(shape),) if isinstance(shape, int) else tuple(int(s) for s in shape)


def buffer(role, shape, dtype, device, zero: bool = False) -> wp.array:
    """An array of ``shape`` and ``dtype`` for ``role`` that no one else references (reused), else a new one;
    zeroed when ``zero``. Its contents are otherwise undefined. ``role`` names one use of one call site
    (a hashable; include a thread index where threads take buffers of one role)."""
    device = wp.get_device(device)
    shape = _shape(shape)
    if not _state["reuse"]:
        if zero:
            return wp.zeros(shape, dtype=dtype, device=device)
        return _undefined(wp.empty(shape, dtype=dtype, device=device))
    key = (role, device.ordinal, device.stream.cuda_stream if device.is_cuda else 0)  # (reuse is stream-ordered)
    with _lock:
        entry = _pool.get(key)
        if entry is None or entry[0] != shape or entry[1] is not dtype:
            entry = _pool[key] = (shape, dtype, [])
        arrays = entry[2]
        found = None
        for i in range(len(arrays)):
            if sys.getrefcount(arrays[i]) == _FREE_REFS:
                found = arrays[i]
                break
        if found is None:
            found = wp.empty(shape, dtype=dtype, device=device)
            if len(arrays) < BUFFERS_PER_ROLE:
                arrays.append(found)
    if zero:
        found.zero_()
        return found
    return _undefined(found)


def empty(shape, dtype, device) -> wp.array:
    """A new (not pooled) array whose contents are undefined: ``wp.empty``, poisoned where buffers are."""
    return _undefined(wp.empty(_shape(shape), dtype=dtype, device=device))


def _undefined(a: wp.array) -> wp.array:
    """``a``, its contents undefined: where buffers are poisoned, NaN for a float dtype and all bits set for an
    integer one (-1 signed, the largest value unsigned)."""
    if not _state["poisoned"]:
        return a
    scalar = getattr(a.dtype, "_wp_scalar_type_", a.dtype)
    if wp.types.type_is_float(scalar):
        a.fill_(float("nan"))
    elif wp.types.type_is_int(scalar):
        unsigned = scalar in (wp.uint8, wp.uint16, wp.uint32, wp.uint64)
        a.fill_((1 << (8 * wp.types.type_size_in_bytes(scalar))) - 1 if unsigned else -1)
    return a


def capacity_buffer(role, length: int, dtype, device) -> wp.array:
    """A 1-D array of at least ``length`` elements for a length that varies between calls: the pooled
    capacity is kept while it holds ``length`` and is at most 4x too large, else re-made ``CAPACITY_GROWTH``
    times larger than asked."""
    device = wp.get_device(device)
    if not _state["reuse"]:
        return wp.empty(length, dtype=dtype, device=device)
    entry = _pool.get((role, device.ordinal, device.stream.cuda_stream if device.is_cuda else 0))
    cap = entry[0][0] if entry is not None and entry[1] is dtype else 0
    if not (length <= cap <= 4 * max(length, 1)):
        cap = int(math.ceil(length * CAPACITY_GROWTH))
    return buffer(role, cap, dtype, device)


_views: dict = {}
VIEWS_KEPT = 1024  # cached row views (cleared when full: the keys are addresses, a stale entry is just unused)


def row_view(a: wp.array, start: int, stop: int) -> wp.array:
    """``a[start:stop]`` along the first axis for a launch argument (``warpgs.cpu_parallel`` hands each CPU
    thread its rows this way): the same memory and layout, but cached by address and layout and holding no
    reference to ``a`` (a Warp slice references its parent, so a kept slice would pin a pooled buffer forever;
    a cache hit also costs far less Python than a slice). Only for the call at hand: it stays
    valid as long as ``a``'s memory does, which the caller keeps alive."""
    if not _state["reuse"]:
        return a[start:stop]
    return _cached_view((a.ptr, start, stop, a.dtype, a.shape, a.strides, a.device.ordinal),
                        a.ptr + start * a.strides[0], a.dtype, (stop - start, *a.shape[1:]), a.strides, a.device)


def flat_float_view(a: wp.array) -> wp.array:
    """A 1-D float32 view of all of contiguous float32-based ``a`` (vectors and matrices flattened), cached like
    :func:`row_view` (by address and layout, holding no reference to ``a``; cheaper than Warp's ``flatten`` +
    ``view``). Only for the call at hand, as :func:`row_view`."""
    n = a.size * getattr(a.dtype, "_length_", 1)
    if not _state["reuse"]:
        f = a.flatten()
        return f if f.dtype is wp.float32 else f.view(wp.float32).flatten()
    return _cached_view(("flat", a.ptr, a.dtype, a.shape, a.strides, a.device.ordinal), a.ptr, wp.float32, (n,),
                        None, a.device)


def reshaped_view(a: wp.array, shape: tuple) -> wp.array:
    """``a.reshape(shape)`` for contiguous ``a``, cached like :func:`row_view` (by address and layout, holding no
    reference to ``a``; cheaper than Warp's reshape). Only for the call at hand."""
    shape = _shape(shape)
    if not _state["reuse"]:
        return a.reshape(shape)
    if not a.is_contiguous or math.prod(shape) != a.size:
        raise ValueError(f"cannot view an array of shape {a.shape} as {shape}")
    return _cached_view(("reshape", a.ptr, a.dtype, a.shape, shape, a.device.ordinal), a.ptr, a.dtype, shape, None,
                        a.device)  # fmt: skip


def _cached_view(key, ptr: int, dtype, shape: tuple, strides, device) -> wp.array:
    """The non-owning array at ``ptr`` for ``key`` (made once per key, see :func:`row_view`)."""
    v = _views.get(key)
    if v is None:
        if len(_views) >= VIEWS_KEPT:
            _views.clear()
        v = _views[key] = wp.array(ptr=ptr, dtype=dtype, shape=shape, strides=strides, device=device)
    return v


def kept(cache: dict, key, make, limit: int = 256):
    """``cache[key]``, made by ``make()`` the first time (host values derived from inputs that repeat, such as a
    training set's cameras; the cache is cleared when it holds ``limit`` entries). ``key`` must capture every
    input of ``make`` by value."""
    hit = cache.get(key)
    if hit is None:
        if len(cache) >= limit:
            cache.clear()
        hit = cache[key] = make()
    return hit


_placeholders: dict = {}


def placeholder(role, shape, dtype, device) -> wp.array:
    """A zeroed stand-in for an argument a kernel only reads (or does not touch) in this configuration, made
    once per role, shape and device and kept (not pooled: nothing may write it). Roles keep stand-ins of one
    call distinct (no aliased arguments)."""
    key = (role, _shape(shape), dtype, wp.get_device(device).ordinal)
    a = _placeholders.get(key)
    if a is None:
        a = _placeholders[key] = wp.zeros(key[1], dtype=dtype, device=device)
    return a


def clear() -> None:
    """Drop every record, pooled buffer and cached row view (tests; after kernels were rebuilt). Placeholders
    stay."""
    with _lock:
        _records.clear()
        _pool.clear()
        _views.clear()
