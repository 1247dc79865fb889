"""Per-stage timing for benchmarks: ``with profiling.collect() as t: ...`` then ``t`` maps stage name -> seconds.

Stages are marked in the pipeline with ``with profiling.stage("blend_forward", device):``. Outside
``collect()`` a stage costs one global lookup; inside, the device is synchronised before and after each stage,
so the numbers add up to the (slightly slower) synchronised total. For benchmarks only.
"""

from __future__ import annotations

import time
from collections import defaultdict
from contextlib import contextmanager

import warp as wp

_active: dict | None = None
_calls: dict | None = None
_depth = 0  # stages open inside collect()


@contextmanager
def stage(name: str, device):
    tok = begin(device)
    try:
        yield
    finally:
        end(tok, name)


@contextmanager
def collect(calls: dict | None = None):
    """Collect stage seconds into the yielded dict; ``calls``: also count each stage's calls into it."""
    global _active, _calls, _depth
    prev = _active, _calls, _depth
    _active, _calls, _depth = defaultdict(float), calls, 0
    try:
        yield _active
    finally:
        _active, _calls, _depth = prev


def begin(device):
    """Start a stage without a ``with`` block: ``tok = begin(dev); ...; end(tok, "name")``. A stage inside another
    is not recorded on its own: its time belongs to the outer one (a densification's renders, say)."""
    global _depth
    if _active is None:
        return None
    _depth += 1
    if _depth > 1:
        return (device, None)
    wp.synchronize_device(device)
    return (device, time.perf_counter())


def end(token, name: str):
    global _depth
    if token is None or _active is None:
        return
    _depth -= 1
    if token[1] is None:
        return
    wp.synchronize_device(token[0])
    _active[name] += time.perf_counter() - token[1]
    if _calls is not None:
        _calls[name] = _calls.get(name, 0) + 1


@contextmanager
def suspended():
    """Record nothing inside (work outside the timed training, e.g. the runner's periodic evaluation)."""
    global _active
    prev, _active = _active, None
    try:
        yield
    finally:
        _active = prev
