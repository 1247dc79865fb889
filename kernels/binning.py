"""Tile binning: per-Gaussian tile lists, 64-bit keys, radix sort, per-tile ranges.

For every visible Gaussian the projection stage gives a tile rectangle ``[x0, x1) x [y0, y1)`` (16x16-pixel
tiles by default) and its area ``tiles_touched``. Then:

1. ``offsets = inclusive_scan(tiles_touched)`` in int64 (so an overflow is detected, not wrapped);
   the total is read back to the host once (the only host sync of a render).
2. ``emit_keys``: Gaussian ``g`` writes its entries at ``offsets[g] - tiles_touched[g]``, tiles row-major in
   its rectangle. ``key = tile_id << 32 | bits(depth)`` where ``bits`` is the float32 bit pattern of the
   camera depth: depths are > 0 after near culling, so the bit pattern orders like the float.
   ``value = g``.
3. a stable LSD radix sort of (key, value) pairs over the bits a key uses (32 + ceil(log2(tiles))): entries
   end up by tile, then by depth, ties by index.
4. ``tile_ranges``: ``ranges[tile] = (start, end)`` into the sorted list; empty tiles keep (0, 0).

Zero intersections is a normal case: the sort is skipped and every range is empty.
"""

import warp as wp
import numpy as np

INT32_MAX = 2**31 - 1


class IntersectionOverflowError(RuntimeError):
    """The number of (Gaussian, tile) pairs does not fit the int32 indices the sort uses."""


@wp.kernel(enable_backward=False)
def emit_keys(
    tile_rect: wp.array(dtype=wp.vec4i),
    tiles_touched: wp.array(dtype=wp.int64),
    offsets: wp.array(dtype=wp.int64),  # inclusive scan of tiles_touched
    depths: wp.array(dtype=float),
    tiles_x: int,
    keys: wp.array(dtype=wp.int64),
    values: wp.array(dtype=wp.int32),
):
    g = wp.tid()
    count = tiles_touched[g]
    if count == wp.int64(0):
        return
    pos = int(offsets[g] - count)
    rect = tile_rect[g]
    depth_bits = wp.int64(wp.cast(depths[g], wp.int32))
    for ty in range(rect[1], rect[3]):
        for tx in range(rect[0], rect[2]):
            tile = wp.int64(ty * tiles_x + tx)
            keys[pos] = (tile << wp.int64(32)) | depth_bits
            values[pos] = g
            pos += 1


@wp.kernel(enable_backward=False)
def tile_ranges(keys: wp.array(dtype=wp.int64), count: int, ranges: wp.array2d(dtype=wp.int32)):
    # each (tile, start|end) scalar has exactly one writer: the entry where the tile id changes
    k = wp.tid()
    tile = int(keys[k] >> wp.int64(32))
    if k == 0:
        ranges[tile, 0] = 0
    else:
        prev = int(keys[k - 1] >> wp.int64(32))
        if prev != tile:
            ranges[prev, 1] = k
            ranges[tile, 0] = k
    if k == count - 1:
        ranges[tile, 1] = count


class Binning:
    """The sorted intersection list of one render: ``keys``/``gaussian_ids`` of length ``count``, ``ranges``."""

    def __init__(self, keys, gaussian_ids, ranges, count):
        self.keys = keys
        self.gaussian_ids = gaussian_ids
        self.ranges = ranges
        self.count = count


def bin_gaussians(tile_rect, tiles_touched, depths, tiles_x: int, tiles_y: int, device, sort_end_bit=None) -> Binning:
    """Build the per-tile depth-sorted lists (see the module docstring). Returns a :class:`Binning`."""
    n = tiles_touched.shape[0]
    num_tiles = tiles_x * tiles_y
    ranges = wp.zeros((num_tiles, 2), dtype=wp.int32, device=device)
    count = 0
    if n > 0:
        offsets = wp.empty(n, dtype=wp.int64, device=device)
        wp.utils.array_scan(tiles_touched, offsets, inclusive=True)
        count = int(offsets[n - 1 : n].numpy()[0])
    if count > INT32_MAX // 2:
        raise IntersectionOverflowError(
            f"{count} Gaussian-tile intersections exceed the {INT32_MAX // 2} the int32 sort can index; "
            "render at a lower resolution, with fewer Gaussians, or with larger tiles"
        )
    if count == 0:
        empty_keys = wp.zeros(0, dtype=wp.int64, device=device)
        empty_ids = wp.zeros(0, dtype=wp.int32, device=device)
        return Binning(empty_keys, empty_ids, ranges, 0)
    # radix_sort_pairs needs 2x storage (the second half is scratch)
    keys = wp.empty(2 * count, dtype=wp.int64, device=device)
    values = wp.empty(2 * count, dtype=wp.int32, device=device)
    wp.launch(emit_keys, dim=n, inputs=[tile_rect, tiles_touched, offsets, depths, tiles_x], outputs=[keys, values],
              device=device)  # fmt: skip
    # only the bits a key uses: 32 depth bits + the tile id (fewer radix passes than the full 64)
    end_bit = sort_key_end_bit(tiles_x, tiles_y) if sort_end_bit is None else sort_end_bit
    wp.utils.radix_sort_pairs(keys, values, count, end_bit=end_bit)
    wp.launch(tile_ranges, dim=count, inputs=[keys, count], outputs=[ranges], device=device)
    return Binning(keys[:count], values[:count], ranges, count)


def sort_key_end_bit(tiles_x: int, tiles_y: int) -> int:
    """Bits a key actually uses: 32 depth bits plus enough for the tile id."""
    return 32 + max(1, int(np.ceil(np.log2(max(2, tiles_x * tiles_y)))))
