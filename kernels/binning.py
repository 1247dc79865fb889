"""Tile binning: per-Gaussian tile lists, 64-bit keys, radix sort, per-tile ranges.

For every visible Gaussian the projection stage gives a tile rectangle ``[x0, x1) x [y0, y1)`` (16x16-pixel
tiles on CUDA, 8x8 on CPU by default) and its area ``tiles_touched``. Then:

0. (with the footprint, as the rasterizer always passes it) ``count_tiles``: only the tiles of the rectangle
   the ellipse actually reaches count: tile ``t`` is kept iff the minimum of
   ``sigma(d) = 0.5 (a dx^2 + c dy^2) + b dx dy`` over the rectangle spanned by its pixel centres is at most
   ``tau = 0.5 extend^2`` (the level the projection's box is cut at, ``extend = min(3.33, sqrt(2 ln(255 o)))``;
   a relative margin of 1e-4 absorbs float32 rounding). A convex quadratic's minimum over a box is 0 when
   the centre lies inside, else on an edge, where it is a 1-D quadratic minimised in closed form: exact, so
   every pixel the blend would give alpha >= 1/255 keeps its tile, and the corners of the box around a
   thin, tilted ellipse are dropped (fewer pairs to sort and to blend).
1. ``offsets = inclusive_scan(tiles_touched)`` in int64 (so an overflow is detected, not wrapped);
   the total is read back to the host once (the only host sync of a render).
2. ``emit_keys``: Gaussian ``g`` writes its entries at ``offsets[g] - tiles_touched[g]``, tiles row-major in
   its rectangle. ``key = tile_id << 32 | bits(depth)`` where ``bits`` is the float32 bit pattern of the
   camera depth: depths are > 0 after near culling, so the bit pattern orders like the float.
   ``value = g``. It re-runs step 0's test, and two compiled kernels need not round alike (on CUDA the
   compiler may fuse multiply-adds differently in each), so a Gaussian never writes outside its own slots:
   extra tiles are dropped, and missing ones are filled with the sentinel tile id ``num_tiles``, which sorts
   after every real tile and which ``tile_ranges`` leaves out of every range. (Without this guard an
   unwritten slot's garbage tile id made ``tile_ranges`` write out of bounds: a CUDA illegal address, seen
   on an H200 in the first iterations of a 800x800 training run.)
3. a stable LSD radix sort of (key, value) pairs over the bits a key uses (32 + ceil(log2(tiles + 1))): entries
   end up by tile, then by depth, ties by index.
4. ``tile_ranges``: ``ranges[tile] = (start, end)`` into the sorted list; empty tiles keep (0, 0).

Zero intersections is a normal case: the sort is skipped and every range is empty.
"""

import threading

import numpy as np
import warp as wp

from .projection import opacity_extend
from .reuse import buffer, capacity_buffer, launch, placeholder

INT32_MAX = 2**31 - 1


class IntersectionOverflowError(RuntimeError):
    """The number of (Gaussian, tile) pairs does not fit the int32 indices the sort uses."""


TILE_MARGIN = wp.constant(1.0e-4)


@wp.func
def _sigma_at(a: float, b: float, c: float, dx: float, dy: float):
    return 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy


@wp.func
def tile_reached(m: wp.vec2, con: wp.vec3, tau: float, tx: int, ty: int, tile_size: int, width: int, height: int):
    """True iff some point of the rectangle spanned by tile (tx, ty)'s pixel centres has sigma <= tau."""
    x_lo = float(tx * tile_size) + 0.5
    x_hi = float(wp.min((tx + 1) * tile_size, width) - 1) + 0.5
    y_lo = float(ty * tile_size) + 0.5
    y_hi = float(wp.min((ty + 1) * tile_size, height) - 1) + 0.5
    dx0 = m[0] - x_hi  # d = mean - pixel centre ranges over [dx0, dx1] x [dy0, dy1]
    dx1 = m[0] - x_lo
    dy0 = m[1] - y_hi
    dy1 = m[1] - y_lo
    if dx0 <= 0.0 and dx1 >= 0.0 and dy0 <= 0.0 and dy1 >= 0.0:
        return True
    a = con[0]
    b = con[1]
    c = con[2]
    best = _sigma_at(a, b, c, dx0, wp.clamp(-b * dx0 / c, dy0, dy1))
    best = wp.min(best, _sigma_at(a, b, c, dx1, wp.clamp(-b * dx1 / c, dy0, dy1)))
    best = wp.min(best, _sigma_at(a, b, c, wp.clamp(-b * dy0 / a, dx0, dx1), dy0))
    best = wp.min(best, _sigma_at(a, b, c, wp.clamp(-b * dy1 / a, dx0, dx1), dy1))
    return best <= tau * (1.0 + TILE_MARGIN) + TILE_MARGIN


@wp.func
def cut_level(o: float):
    """tau = 0.5 extend^2: sigma where the projection's opacity-aware box is cut."""
    e = opacity_extend(o)
    return 0.5 * e * e


@wp.kernel(enable_backward=False)
def count_tiles(
    tile_rect: wp.array(dtype=wp.vec4i),
    means2d: wp.array(dtype=wp.vec2),
    conics: wp.array(dtype=wp.vec3),
    opacities: wp.array(dtype=float),  # effective (after any antialiasing compensation)
    tile_size: int,
    width: int,
    height: int,
    tiles_touched: wp.array(dtype=wp.int64),  # out
):
    g = wp.tid()
    rect = tile_rect[g]
    count = wp.int64(0)
    if rect[2] > rect[0] and rect[3] > rect[1]:
        m = means2d[g]
        con = conics[g]
        tau = cut_level(opacities[g])
        for ty in range(rect[1], rect[3]):
            for tx in range(rect[0], rect[2]):
                if tile_reached(m, con, tau, tx, ty, tile_size, width, height):
                    count += wp.int64(1)
    tiles_touched[g] = count


@wp.kernel(enable_backward=False)
def emit_keys(
    tile_rect: wp.array(dtype=wp.vec4i),
    tiles_touched: wp.array(dtype=wp.int64),
    offsets: wp.array(dtype=wp.int64),  # inclusive scan of tiles_touched
    depths: wp.array(dtype=float),
    tiles_x: int,
    num_tiles: int,  # also the sentinel tile id of slots the re-run test left unfilled
    tight: int,  # 1: only the tiles count_tiles counted (same test); 0: the whole rectangle
    means2d: wp.array(dtype=wp.vec2),
    conics: wp.array(dtype=wp.vec3),
    opacities: wp.array(dtype=float),
    tile_size: int,
    width: int,
    height: int,
    keys: wp.array(dtype=wp.int64),
    values: wp.array(dtype=wp.int32),
):
    g = wp.tid()
    count = tiles_touched[g]
    if count == wp.int64(0):
        return
    end = offsets[g]
    pos = offsets[g] - count
    rect = tile_rect[g]
    depth_bits = wp.int64(wp.cast(depths[g], wp.int32))
    m = wp.vec2(0.0)
    con = wp.vec3(0.0)
    tau = float(0.0)
    if tight != 0:
        m = means2d[g]
        con = conics[g]
        tau = cut_level(opacities[g])
    for ty in range(rect[1], rect[3]):
        for tx in range(rect[0], rect[2]):
            if pos < end and (tight == 0 or tile_reached(m, con, tau, tx, ty, tile_size, width, height)):
                tile = wp.int64(ty * tiles_x + tx)
                keys[pos] = (tile << wp.int64(32)) | depth_bits
                values[pos] = g
                pos += wp.int64(1)
    while pos < end:  # count_tiles counted a tile this run of the test did not reach
        keys[pos] = (wp.int64(num_tiles) << wp.int64(32)) | depth_bits
        values[pos] = g
        pos += wp.int64(1)


@wp.kernel(enable_backward=False)
def tile_ranges(keys: wp.array(dtype=wp.int64), count: int, num_tiles: int, ranges: wp.array2d(dtype=wp.int32)):
    # each (tile, start|end) scalar has exactly one writer: the entry where the tile id changes; sentinel
    # entries (tile id num_tiles, sorted last) belong to no range
    k = wp.tid()
    tile = int(keys[k] >> wp.int64(32))
    real = tile < num_tiles
    if k == 0:
        if real:
            ranges[tile, 0] = 0
    else:
        prev = int(keys[k - 1] >> wp.int64(32))
        if prev != tile:
            ranges[prev, 1] = k  # prev < tile <= num_tiles: prev is a real tile
            if real:
                ranges[tile, 0] = k
    if k == count - 1 and real:
        ranges[tile, 1] = count


_COUNT_HOST: dict = {}


def _read_last(offsets, n: int, device) -> int:
    """``offsets[n - 1]`` on the host: the one synchronisation of a render. On CUDA through a pinned buffer
    kept per device and host thread (``.numpy()`` of a slice allocates and copies through pageable memory)."""
    device = wp.get_device(device)
    if not device.is_cuda:
        return int(offsets.numpy()[n - 1])  # a view of host memory, no copy
    key = (device.ordinal, threading.get_ident())
    host = _COUNT_HOST.get(key)
    if host is None:
        host = _COUNT_HOST[key] = wp.empty(1, dtype=wp.int64, device="cpu", pinned=True)
    wp.copy(host, offsets, src_offset=n - 1, count=1)
    wp.synchronize_stream(device.stream)
    return int(host.numpy()[0])


class Binning:
    """The sorted intersection list of one render: ``keys``/``gaussian_ids`` of length ``count``, ``ranges``."""

    def __init__(self, keys, gaussian_ids, ranges, count):
        self.keys = keys
        self.gaussian_ids = gaussian_ids
        self.ranges = ranges
        self.count = count


def bin_gaussians(tile_rect, tiles_touched, depths, tiles_x: int, tiles_y: int, device, sort_end_bit=None,
                  footprint=None) -> Binning:  # fmt: skip
    """Build the per-tile depth-sorted lists (see the module docstring). Returns a :class:`Binning`.
    ``footprint = (means2d, conics, opacities, tile_size, width, height)`` keeps only the tiles the ellipse
    reaches (step 0); without it every tile of the rectangle counts (``tiles_touched`` as given)."""
    n = tiles_touched.shape[0]
    num_tiles = tiles_x * tiles_y
    ranges = buffer("tile_ranges", (num_tiles, 2), wp.int32, device, zero=True)  # (pooled: reuse.py)
    count = 0
    tight = footprint is not None
    if tight and n > 0:
        tiles_touched = buffer("tight_tiles_touched", n, wp.int64, device)
        launch(count_tiles, dim=n, inputs=[tile_rect, *footprint], outputs=[tiles_touched], device=device)
    if not tight:  # emit_keys never reads these
        footprint = (placeholder("no_means2d", 1, wp.vec2, device), placeholder("no_conics", 1, wp.vec3, device),
                     placeholder("no_opacities", 1, float, device), 1, 1, 1)  # fmt: skip
    if n > 0:
        offsets = buffer("tile_offsets", n, wp.int64, device)
        wp.utils.array_scan(tiles_touched, offsets, inclusive=True)
        count = _read_last(offsets, n, device)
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
    keys = capacity_buffer("sort_keys", 2 * count, wp.int64, device)
    values = capacity_buffer("sort_values", 2 * count, wp.int32, device)
    launch(emit_keys, dim=n, inputs=[tile_rect, tiles_touched, offsets, depths, tiles_x, num_tiles, int(tight),
                                     *footprint],
           outputs=[keys, values], device=device)  # fmt: skip
    # only the bits a key uses: 32 depth bits + the tile id (fewer radix passes than the full 64)
    end_bit = sort_key_end_bit(tiles_x, tiles_y) if sort_end_bit is None else sort_end_bit
    wp.utils.radix_sort_pairs(keys, values, count, end_bit=end_bit)
    launch(tile_ranges, dim=count, inputs=[keys, count, num_tiles], outputs=[ranges], device=device)
    return Binning(keys[:count], values[:count], ranges, count)


def sort_key_end_bit(tiles_x: int, tiles_y: int) -> int:
    """Bits a key actually uses: 32 depth bits plus enough for the tile ids 0 .. num_tiles (the sentinel)."""
    return 32 + max(1, int(np.ceil(np.log2(tiles_x * tiles_y + 1))))
