"""Storage order of the Gaussians: Morton (Z-order) codes of their means.

A Gaussian's row in every per-Gaussian array is only a storage slot: the render sorts by tile and depth
and never reads the row number. Keeping nearby Gaussians in nearby rows lets the blend's per-entry gathers
(colour, depth, extra channels) and the adjoint's gradient adds of one tile hit the same cache lines. The
code interleaves the bits of the mean's cell in a ``2^MORTON_BITS`` grid per axis over the box ``[lo, lo +
1 / scale]``: bit ``b`` of x, y, z goes to bit ``3 b``, ``3 b + 1``, ``3 b + 2``. Coordinates outside the box
(or not finite) clamp to its faces (NaN to the low one).
"""

import warp as wp

MORTON_BITS = 10  # 30-bit codes: fit an int32 sort key
MORTON_CELLS = wp.constant(float((1 << MORTON_BITS) - 1))


@wp.func
def _spread_bits(v: int):
    """The low 10 bits of ``v`` moved to every third bit (bit b -> bit 3 b)."""
    x = v & 0x3FF
    x = (x | (x << 16)) & 0x030000FF
    x = (x | (x << 8)) & 0x0300F00F
    x = (x | (x << 4)) & 0x030C30C3
    x = (x | (x << 2)) & 0x09249249
    return x


@wp.func
def _cell(x: float, lo: float, scale: float):
    t = (x - lo) * scale * MORTON_CELLS
    if not (t >= 0.0):  # below the box, or NaN
        return 0
    return int(wp.min(t, MORTON_CELLS))


@wp.kernel(enable_backward=False)
def morton_codes(means: wp.array(dtype=wp.vec3), src: wp.array(dtype=wp.int32), lo: wp.vec3, scale: wp.vec3,
                 codes: wp.array(dtype=wp.int32), rows: wp.array(dtype=wp.int32)):  # fmt: skip
    """codes[i] = the Morton code of means[src[i]]; rows[i] = src[i] (the values a key sort carries along, so the
    sorted ``rows`` are the source rows in Morton order: a subset, e.g. the rows a prune keeps, or all of them)."""
    i = wp.tid()
    s = src[i]
    p = means[s]
    codes[i] = (_spread_bits(_cell(p[0], lo[0], scale[0])) | (_spread_bits(_cell(p[1], lo[1], scale[1])) << 1)
                | (_spread_bits(_cell(p[2], lo[2], scale[2])) << 2))  # fmt: skip
    rows[i] = s
