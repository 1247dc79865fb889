"""Tile binning: per-Gaussian tile lists, a depth sort and a tile sort, per-tile ranges.

For every visible Gaussian the projection stage gives a tile rectangle ``[x0, x1) x [y0, y1)`` (16x16-pixel
tiles on CUDA, 8x8 on CPU by default) and its area ``tiles_touched``. Then:

1. (with the footprint, as the rasterizer always passes it) ``count_tiles``: only the tiles of the rectangle
   the ellipse actually reaches count: tile ``t`` is kept iff the minimum of
   ``sigma(d) = 0.5 (a dx^2 + c dy^2) + b dx dy`` over the rectangle spanned by its pixel centres is at most
   ``tau = 0.5 extend^2`` (the level the projection's box is cut at, ``extend = min(3.33, sqrt(2 ln(255 o)))``;
   a relative margin of 1e-4 absorbs float32 rounding). A convex quadratic's minimum over a box is 0 when
   the centre lies inside, else on an edge, where it is a 1-D quadratic minimised in closed form: exact, so
   every pixel the blend would give alpha >= 1/255 keeps its tile, and the corners of the box around a
   thin, tilted ellipse are dropped (fewer pairs to sort and to blend). Without the footprint the
   rectangle's area counts.
2. depth order: the Gaussians are sorted once by camera depth (a stable radix sort of N float32 keys, ties
   by index): ``order[i]`` is the Gaussian of depth rank ``i``, ``rank[g]`` the rank of Gaussian ``g``;
   ``offsets = inclusive_scan(counts in rank order)`` in int64 (so an overflow is detected, not wrapped);
   the total is read back to the host once (the only host sync of a render).
3. ``emit_tiles``: Gaussian ``g`` writes its entries at ``offsets[rank[g]] - count[g]`` (reading its own
   rows in index order, which keeps the loads coalesced on CUDA and cache-friendly on CPU), tiles
   row-major in its rectangle, ``key = tile id`` (int32), ``value = g``. For a rectangle of at most
   ``MASK_TILES`` (64) tiles it replays step 1's decisions, which ``count_tiles`` stored as one bit per tile
   (``reached``, bit ``i`` = the rectangle's ``i``-th tile in row-major order): the ellipse test runs once
   per tile instead of twice (the same lists; ``docs/performance.md``). A larger rectangle re-runs the test,
   and two compiled kernels need not round alike (on CUDA the compiler may fuse multiply-adds differently in each),
   so a Gaussian never writes outside its own slots: extra tiles are dropped, and missing ones are filled
   with the sentinel tile id ``num_tiles``, which sorts after every real tile and which ``tile_ranges``
   leaves out of every range. (Without this guard an unwritten slot's garbage tile id would make
   ``tile_ranges`` write out of bounds.)
4. a stable LSD radix sort of (tile id, value) pairs over the bits a tile id uses (ceil(log2(tiles + 1))).
   Step 3 laid the entries out in depth order, so they end up by tile, then by depth, ties by index: the
   order of sorting 64-bit ``tile << 32 | bits(depth)`` keys (the Inria / gsplat key), from a sort of 32-bit
   keys over ~12 bits instead of 64-bit keys over ~44 (half the key bytes; with 8-bit digits 2 passes
   instead of 6).
   ``isect_keys`` (the 64-bit form) is rebuilt only where asked for (``warpgs.torch``'s ``meta``).
5. ``tile_ranges``: ``ranges[tile] = (start, end)`` into the sorted list; empty tiles keep (0, 0).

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
MASK_TILES = wp.constant(64)  # rectangles of at most this many tiles pass count_tiles' decisions to emit_tiles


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
    reached: wp.array(dtype=wp.uint64),  # out: the decisions, bit i = i-th tile of the rectangle (row-major)
):
    g = wp.tid()
    rect = tile_rect[g]
    count = wp.int64(0)
    bits = wp.uint64(0)
    if rect[2] > rect[0] and rect[3] > rect[1]:
        m = means2d[g]
        con = conics[g]
        tau = cut_level(opacities[g])
        i = int(0)
        for ty in range(rect[1], rect[3]):
            for tx in range(rect[0], rect[2]):
                if tile_reached(m, con, tau, tx, ty, tile_size, width, height):
                    count += wp.int64(1)
                    if i < MASK_TILES:
                        bits = bits | (wp.uint64(1) << wp.uint64(i))
                i += 1
    tiles_touched[g] = count
    reached[g] = bits


@wp.kernel(enable_backward=False)
def depth_sort_input(depths: wp.array(dtype=float), keys: wp.array(dtype=float), order: wp.array(dtype=wp.int32)):
    g = wp.tid()
    keys[g] = depths[g]
    order[g] = g


@wp.kernel(enable_backward=False)
def rank_counts(order: wp.array(dtype=wp.int32), tiles_touched: wp.array(dtype=wp.int64),
                counts_by_rank: wp.array(dtype=wp.int64), rank: wp.array(dtype=wp.int32)):  # fmt: skip
    i = wp.tid()
    g = order[i]
    counts_by_rank[i] = tiles_touched[g]
    rank[g] = i


@wp.kernel(enable_backward=False)
def emit_tiles(
    rank: wp.array(dtype=wp.int32),  # each Gaussian's position in depth order
    order: wp.array(dtype=wp.int32),  # the Gaussian at each position (so a CPU row range knows its global ids)
    tiles_touched: wp.array(dtype=wp.int64),
    offsets: wp.array(dtype=wp.int64),  # inclusive scan of the counts in depth order
    tile_rect: wp.array(dtype=wp.vec4i),
    tiles_x: int,
    num_tiles: int,  # also the sentinel tile id of slots the re-run test left unfilled
    tight: int,  # 1: only the tiles count_tiles counted (same test); 0: the whole rectangle
    means2d: wp.array(dtype=wp.vec2),
    conics: wp.array(dtype=wp.vec3),
    opacities: wp.array(dtype=float),
    tile_size: int,
    width: int,
    height: int,
    reached: wp.array(dtype=wp.uint64),  # count_tiles' decisions (read when tight and the rectangle fits the mask)
    keys: wp.array(dtype=wp.int32),
    values: wp.array(dtype=wp.int32),
):
    g = wp.tid()  # the row (in a CPU row range: relative to the range's start)
    count = tiles_touched[g]
    if count == wp.int64(0):
        return
    r = rank[g]
    gid = order[r]
    end = offsets[r]
    pos = end - count
    rect = tile_rect[g]
    m = wp.vec2(0.0)
    con = wp.vec3(0.0)
    tau = float(0.0)
    bits = wp.uint64(0)
    masked = int(0)  # 1: replay count_tiles' decisions instead of re-running the test
    if tight != 0:
        if (rect[2] - rect[0]) * (rect[3] - rect[1]) <= MASK_TILES:
            bits = reached[g]
            masked = 1
        else:
            m = means2d[g]
            con = conics[g]
            tau = cut_level(opacities[g])
    i = int(0)
    for ty in range(rect[1], rect[3]):
        for tx in range(rect[0], rect[2]):
            keep = tight == 0
            if masked != 0:
                keep = ((bits >> wp.uint64(i)) & wp.uint64(1)) != wp.uint64(0)
            elif tight != 0:
                keep = tile_reached(m, con, tau, tx, ty, tile_size, width, height)
            if pos < end and keep:
                keys[pos] = ty * tiles_x + tx
                values[pos] = gid
                pos += wp.int64(1)
            i += 1
    while pos < end:  # count_tiles counted a tile this run of the test did not reach
        keys[pos] = num_tiles
        values[pos] = gid
        pos += wp.int64(1)


@wp.kernel(enable_backward=False)
def tile_ranges(keys: wp.array(dtype=wp.int32), count: int, num_tiles: int, ranges: wp.array2d(dtype=wp.int32)):
    # each (tile, start|end) scalar has exactly one writer: the entry where the tile id changes; sentinel
    # entries (tile id num_tiles, sorted last) belong to no range
    k = wp.tid()
    tile = keys[k]
    real = tile < num_tiles
    if k == 0:
        if real:
            ranges[tile, 0] = 0
    else:
        prev = keys[k - 1]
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
    """The sorted intersection list of one render: ``tile_ids``/``gaussian_ids`` of length ``count`` (int32,
    by tile, then depth), ``ranges``. Kernels take ``id_storage``, the sort's whole buffer (its first
    ``count`` entries are ``gaussian_ids``): the same array every call while the capacity holds, so a recorded
    launch does not repack it, and no view is made (a Warp slice costs ~30 us of Python)."""

    def __init__(self, tile_storage, id_storage, ranges, count):
        self.tile_storage = tile_storage
        self.id_storage = id_storage
        self.ranges = ranges
        self.count = count

    @property
    def tile_ids(self):
        return _prefix(self.tile_storage, self.count)

    @property
    def gaussian_ids(self):
        return _prefix(self.id_storage, self.count)


def _prefix(a, count: int):
    return a if a.shape[0] == count else a[:count]  # (Warp refuses the slice [:0])


def one_launch(kernel, n, inputs, outputs, per_row, device):
    launch(kernel, dim=n, inputs=inputs, outputs=outputs, device=device)


def bin_gaussians(tile_rect, tiles_touched, depths, tiles_x: int, tiles_y: int, device, footprint=None,
                  launch_rows=one_launch) -> Binning:  # fmt: skip
    """Build the per-tile depth-sorted lists (see the module docstring). Returns a :class:`Binning`.
    ``footprint = (means2d, conics, opacities, tile_size, width, height)`` keeps only the tiles the ellipse
    reaches (step 1); without it every tile of the rectangle counts (``tiles_touched`` as given).
    ``launch_rows(kernel, n, inputs, outputs, per_row, device)`` runs the two per-Gaussian kernels that test
    tiles (``count_tiles``, ``emit_tiles``); ``per_row`` lists the positions in ``inputs + outputs`` of the
    arguments whose row ``i`` belongs to thread ``i`` alone, so a CPU caller may split ``[0, n)`` over threads
    (``warpgs.cpu_parallel``) with the same result bit for bit; default: one launch."""
    n = tiles_touched.shape[0]
    num_tiles = tiles_x * tiles_y
    ranges = buffer("tile_ranges", (num_tiles, 2), wp.int32, device, zero=True)  # (pooled: reuse.py)
    count = 0
    tight = footprint is not None
    reached = placeholder("no_reached", 1, wp.uint64, device)
    if tight and n > 0:
        tiles_touched = buffer("tight_tiles_touched", n, wp.int64, device)
        reached = buffer("tiles_reached", n, wp.uint64, device)
        # every array argument is per row: tile_rect, means2d, conics, opacities, tiles_touched, reached
        launch_rows(count_tiles, n, [tile_rect, *footprint], [tiles_touched, reached], (0, 1, 2, 3, 7, 8), device)
    if not tight:  # emit_tiles never reads these
        footprint = (placeholder("no_means2d", 1, wp.vec2, device), placeholder("no_conics", 1, wp.vec3, device),
                     placeholder("no_opacities", 1, float, device), 1, 1, 1)  # fmt: skip
    if n > 0:
        # radix_sort_pairs needs 2x storage (the second half is scratch)
        depth_keys = buffer("depth_keys", 2 * n, float, device)
        order = buffer("depth_order", 2 * n, wp.int32, device)
        launch(depth_sort_input, dim=n, inputs=[depths], outputs=[depth_keys, order], device=device)
        wp.utils.radix_sort_pairs(depth_keys, order, n)
        counts_by_rank = buffer("counts_by_rank", n, wp.int64, device)
        rank = buffer("depth_rank", n, wp.int32, device)
        launch(rank_counts, dim=n, inputs=[order, tiles_touched], outputs=[counts_by_rank, rank], device=device)
        offsets = buffer("tile_offsets", n, wp.int64, device)
        wp.utils.array_scan(counts_by_rank, offsets, inclusive=True)
        count = _read_last(offsets, n, device)
    if count > INT32_MAX // 2:
        raise IntersectionOverflowError(
            f"{count} Gaussian-tile intersections exceed the {INT32_MAX // 2} the int32 sort can index; "
            "render at a lower resolution, with fewer Gaussians, or with larger tiles"
        )
    if count == 0:
        empty = wp.zeros(0, dtype=wp.int32, device=device)
        return Binning(empty, empty, ranges, 0)
    keys = capacity_buffer("sort_tile_ids", 2 * count, wp.int32, device)
    values = capacity_buffer("sort_values", 2 * count, wp.int32, device)
    # Gaussian g reads row g of the per-Gaussian arrays and offsets[rank[g]], and writes only its own slots
    per_row = (0, 2, 4) + ((8, 9, 10, 14) if tight else ())  # rank, tiles_touched, tile_rect (+ the footprint's)
    launch_rows(emit_tiles, n, [rank, order, tiles_touched, offsets, tile_rect, tiles_x, num_tiles, int(tight),
                                *footprint, reached], [keys, values], per_row, device)  # fmt: skip
    wp.utils.radix_sort_pairs(keys, values, count, end_bit=tile_key_bits(tiles_x, tiles_y))
    launch(tile_ranges, dim=count, inputs=[keys, count, num_tiles], outputs=[ranges], device=device)
    return Binning(keys, values, ranges, count)


def tile_key_bits(tiles_x: int, tiles_y: int) -> int:
    """Bits a tile key uses: enough for the tile ids 0 .. num_tiles (the sentinel)."""
    return max(1, int(np.ceil(np.log2(tiles_x * tiles_y + 1))))
