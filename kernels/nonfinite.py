"""Cheap non-finite detection for NaN safety: one flag per array, no host sync until it is read."""

import warp as wp


@wp.kernel(enable_backward=False)
def flag_nonfinite(values: wp.array(dtype=float), slot: int, flags: wp.array(dtype=wp.int32)):
    i = wp.tid()
    if not wp.isfinite(values[i]):
        flags[slot] = 1  # benign race: every writer writes 1
