"""Front-to-back alpha blending of colour and any number of extra channels, forward and adjoint.

One thread per pixel; threads are numbered tile-major (``tid = tile * tile_size^2 + local``), so on CUDA a
block of 256 threads is one 16x16 tile (the CUDA default) and walks the same depth-sorted list; any tile of a
multiple of 32 pixels keeps every warp inside one tile, which the adjoint's lane sums need. On CPU (where one
Warp launch runs on one core) the host deals the tiles out in chunks to several threads, one launch per thread
(``schedule`` maps a launch's j-th tile to its global tile, see ``_pixel_of``); the adjoint then accumulates into
one gradient buffer per thread, summed afterwards in a fixed order. Pixel (row i, col j) has its
centre at ``(j + 0.5, i + 0.5)``; ``d = mean2d - centre``.

Forward, per pixel, over the tile's Gaussians in increasing depth::

    sigma = 0.5 (a dx^2 + c dy^2) + b dx dy            skip if sigma < 0 (or sigma > ln(255 o) + 1e-3, below)
    alpha = min(0.99, o exp(-sigma))                    skip if alpha < 1/255
    if T (1 - alpha) < 1e-4: stop (this Gaussian excluded)
    w = alpha T;  C += w c;  F += w f;  D += w z;  T *= 1 - alpha

    color = C + T bg,  extra = F,  alpha_out = 1 - T,  depth = D / max(alpha_out, 1e-10)

Stored for the adjoint: the final ``T`` and the sorted index of the last contributor. The pre-test
``sigma > ln(255 o) + 1e-3`` (the projection's per-Gaussian ``sigma_cuts``) rejects, before the ``exp``, only
entries the alpha test would reject too (most of the entries a pixel visits in a trained scene); the margin
leaves every boundary case to the exact alpha test, so no decision changes.

Adjoint, back to front from the last contributor, recovering ``T_i = T_{i+1} / (1 - alpha_i)`` and keeping
the "behind" sums ``B = sum_{j > i} w_j x_j`` (x any channel)::

    dL/dx_i     = w_i dL/dX                                          (per channel)
    dL/dalpha_i = sum_ch (x_i T_i - (B + T_final bg) / (1 - alpha_i)) dL/dX + T_final / (1 - alpha_i) dL/dalpha_out
    dL/do       = exp(-sigma) dL/dalpha_i;   dL/dsigma = -o exp(-sigma) dL/dalpha_i
    dL/dmean2d  = dL/dsigma (a dx + b dy, b dx + c dy)                (pixels)
    dL/dconic   = dL/dsigma (dx^2 / 2, dx dy, dy^2 / 2)

**The 0.99 cap:** where ``o exp(-sigma) > 0.99`` alpha is the constant 0.99, so its true derivative with
respect to opacity, mean and conic is zero and we return zero for those three (gsplat's convention; Inria
lets the unclamped gradient through). We follow the math, which is also what autograd of the reference gives,
so the tests can compare exactly; the colour and channel gradients still flow.

**CUDA shared-memory batches** (``batch > 0``, the launch's block = one tile): the tile's list is walked in
rounds of ``batch`` entries; in each round every thread copies one entry (id, mean, conic, opacity, colour,
depth, extras) into the block's shared buffer, then all pixels read the round from there (the pattern of the
Inria and gsplat rasterizers: one coalesced gather per round instead of a dependent global load per entry per
warp). An entry is stored as quads of 4 floats that every lane reads with one broadcast 128-bit load: the
geometry in two, colour and depth in one, the extras in one per 4. The forward rounds go front to back and stop
once every pixel of the tile has saturated; the adjoint's go back to front from the tile's deepest last
contributor, each warp skipping entries deeper than its own.
With ``batch = 0`` (CPU, or a tile or channel count the buffer cannot hold) each thread reads the entries
from global memory in one round, their geometry from ``geometry``: a copy of each sorted entry's mean, conic,
opacity and sigma cut, one 32-byte row per entry in list order (:func:`pack_geometry`, made once per render and
read by the forward and the adjoint), so a pixel walks its tile's list through one contiguous array instead of
gathering from four arrays by Gaussian id. Colour, depth and extras, read only for the entries that pass the
alpha test, are still gathered by id. The two ways are compiled as separate kernels (``batch`` is a compile-time
constant), so neither carries the other's branches in its inner loop; the per-pixel arithmetic and its order
are the same either way (``docs/performance.md`` has the measurements of both layouts).

**CUDA atomics:** the adjoint's loop is warp-uniform (every lane of a 32-thread warp walks the same
Gaussians, from the warp's deepest last contributor; lanes past their own add zeros), so each Gaussian's
gradients are summed across the warp before they reach memory. With shared batches one reduce-scatter
(``warp_lanes.lane_scatter16`` / ``32``) leaves lane ``c`` with the warp's sum of field ``c`` of the Gaussian's
gradient row, and 16 (or 32) lanes add the row to ``v_lanes`` in one atomic instruction, unpacked into the
per-field gradients after the kernel (``unpack_lanes``); otherwise each field is summed with shuffles and lane 0
issues one atomic per field. In deterministic mode (``slots > 0``) the leaders write their sums to their own
rows of a partial buffer instead, and ``reduce_partials`` adds each Gaussian's rows in (sorted intersection,
slot) order: bit-reproducible without float atomics. On CPU each thread is its own leader; the math is the same.

The densification statistic (the 2D-mean gradient of the colour channels only, as the reference
implementation: ``dL/dalpha`` summed over the colour channels) is accumulated separately when extra channels
exist; with none it equals the full gradient. Once densification has ended nothing reads it: ``color_stat=False``
compiles the adjoint without it (one vec2 lane sum and atomic fewer per Gaussian and warp).

The channel count ``E`` is a compile-time constant: :func:`blend_kernels` builds (and caches) one kernel set
per ``E`` and configuration, so a colour-only render does not pay for unused channels.
"""

import functools

import warp as wp

from .options import DEFAULT_OPTIONS, KernelOptions
from .warp_lanes import (
    BATCH_BUFFER_FLOATS,
    batch_buffer,
    block_all,
    block_max,
    block_sync,
    lane_any,
    lane_component16,
    lane_component32,
    lane_leader,
    lane_max,
    lane_sum,
    lane_sum2,
    lane_sum3,
    lane_scatter16,
    lane_scatter32,
    float_bits,
    int_bits,
    shared_load4,
    shared_store4,
)

ALPHA_THRESHOLD = wp.constant(1.0 / 255.0)
MAX_ALPHA = wp.constant(0.99)
T_EPS = wp.constant(1.0e-4)
MIN_ALPHA_FOR_DEPTH = wp.constant(1.0e-10)
PARTIAL_WIDTH = wp.constant(12)  # deterministic-mode row: colour 3, depth, opacity, conic 3, mean2d 2, colour mean2d 2
# a staged Gaussian in the shared batch buffer: quads of 4 floats, quad-major (quad q of slot j is the 16 bytes at
# float (q * batch + j) * 4), so a pixel reads each quad of the entry every lane looks at with one broadcast
# 128-bit load: (mean2d 2, conic a, b), (conic c, opacity, sigma cut, id bits), (colour 3, depth), then the extra
# channels, 4 a quad (the last zero-padded)
Q_GEOMETRY = wp.constant(0)
Q_GEOMETRY2 = wp.constant(1)
Q_COLOR_DEPTH = wp.constant(2)
Q_EXTRA = wp.constant(3)
BATCH_FIELDS = 12  # floats before the extra channels
MAX_BATCH = 256
# an entry's geometry in list order (batch 0): mean2d 2, conic 3, opacity, sigma cut, one unused float
GEOMETRY_WIDTH = 8
geometry_row = wp.types.vector(length=GEOMETRY_WIDTH, dtype=wp.float32)


def batch_size(device, tile_size: int, num_extra: int) -> int:
    """Gaussians a CUDA block stages per round (one per pixel-thread of its tile), or 0: read each Gaussian
    from global memory instead (CPU, or a tile/channel count the shared buffer cannot hold)."""
    per_tile = tile_size * tile_size
    if not device.is_cuda or per_tile > MAX_BATCH:
        return 0
    if batch_floats_per_entry(num_extra) * per_tile > BATCH_BUFFER_FLOATS:
        return 0
    return per_tile


def batch_floats_per_entry(num_extra: int) -> int:
    """Floats a staged entry takes in the shared batch buffer (whole quads)."""
    return BATCH_FIELDS + 4 * ((int(num_extra) + 3) // 4)


@wp.func
def _pixel_of(tid: int, tile_size: int, tiles_x: int, schedule: wp.vec3i):
    """(tile, px, py, pixel index in the tile) of this launch's thread ``tid``. ``schedule = (C, S, p)``: with
    C > 0 the launch's tiles are chunks p, p + S, p + 2S, ... of C consecutive tiles (CPU thread p of S);
    (0, 1, 0): the launch covers every tile in order."""
    ppt = tile_size * tile_size
    j = tid // ppt
    local = tid - j * ppt
    tile = j
    C = schedule[0]
    if C > 0:
        tile = ((j // C) * schedule[1] + schedule[2]) * C + j % C
    px = (tile % tiles_x) * tile_size + local % tile_size
    py = (tile // tiles_x) * tile_size + local // tile_size
    return wp.vec4i(tile, px, py, local)


@wp.func
def _sigma(m: wp.vec2, con: wp.vec3, cx: float, cy: float):
    dx = m[0] - cx
    dy = m[1] - cy
    return wp.vec3(0.5 * (con[0] * dx * dx + con[2] * dy * dy) + con[1] * dx * dy, dx, dy)


@wp.func
def _put4(smem: wp.uint64, batch: int, slot: int, quad: int, v: wp.vec4):
    shared_store4(smem, quad * batch + slot, v)


@wp.func
def _get4(smem: wp.uint64, batch: int, slot: int, quad: int):
    return shared_load4(smem, quad * batch + slot)


@wp.func
def _extra_quad(extras: wp.array2d(dtype=float), g: int, quad: int, num_extra: int):
    """Extra channels 4 quad .. 4 quad + 3 of Gaussian ``g`` from global memory (past ``num_extra``: zero)."""
    v = wp.vec4(0.0)
    for r in range(4):
        if 4 * quad + r < num_extra:
            v[r] = extras[g, 4 * quad + r]
    return v


@wp.func
def _stage(smem: wp.uint64, batch: int, slot: int, k: int, valid: int, ids: wp.array(dtype=wp.int32),
           means2d: wp.array(dtype=wp.vec2), conics: wp.array(dtype=wp.vec3), opacities: wp.array(dtype=float),
           sigma_cuts: wp.array(dtype=float), colors: wp.array(dtype=wp.vec3), depths: wp.array(dtype=float),
           extras: wp.array2d(dtype=float), num_extra: int):  # fmt: skip
    """CUDA: this thread copies sorted entry ``k`` (if ``valid``) into ``slot`` of the block's batch: its
    geometry, colour, depth and extra channels."""
    if valid != 0:
        g = ids[k]
        m = means2d[g]
        con = conics[g]
        _put4(smem, batch, slot, Q_GEOMETRY, wp.vec4(m[0], m[1], con[0], con[1]))
        _put4(smem, batch, slot, Q_GEOMETRY2, wp.vec4(con[2], opacities[g], sigma_cuts[g], int_bits(g)))
        col = colors[g]
        _put4(smem, batch, slot, Q_COLOR_DEPTH, wp.vec4(col[0], col[1], col[2], depths[g]))
        for q in range((num_extra + 3) // 4):
            _put4(smem, batch, slot, Q_EXTRA + q, _extra_quad(extras, g, q, num_extra))


@wp.kernel(enable_backward=False)
def pack_geometry(ids: wp.array(dtype=wp.int32), means2d: wp.array(dtype=wp.vec2), conics: wp.array(dtype=wp.vec3),
                  opacities: wp.array(dtype=float), sigma_cuts: wp.array(dtype=float),
                  geometry: wp.array(dtype=geometry_row)):  # fmt: skip
    """geometry[k] = (mean2d, conic, opacity, sigma cut, 0) of sorted entry k (Gaussian ids[k])."""
    k = wp.tid()
    g = ids[k]
    m = means2d[g]
    con = conics[g]
    geometry[k] = geometry_row(m[0], m[1], con[0], con[1], con[2], opacities[g], sigma_cuts[g], 0.0)


@wp.func
def _staged_geometry(smem: wp.uint64, batch: int, slot: int):
    """(id, mean2d, conic, opacity, sigma cut) of the entry staged in ``slot`` of the shared batch."""
    a = _get4(smem, batch, slot, Q_GEOMETRY)
    b = _get4(smem, batch, slot, Q_GEOMETRY2)
    return float_bits(b[3]), wp.vec2(a[0], a[1]), wp.vec3(a[2], a[3], b[0]), b[1], b[2]


@wp.func
def _listed_geometry(k: int, ids: wp.array(dtype=wp.int32), geometry: wp.array(dtype=geometry_row)):
    """The same for sorted entry ``k``, from its packed ``geometry`` row (no shared batch)."""
    p = geometry[k]
    return ids[k], wp.vec2(p[0], p[1]), wp.vec3(p[2], p[3], p[4]), p[5], p[6]


@wp.func
def _staged_color_depth(smem: wp.uint64, batch: int, slot: int):
    """(colour, depth) of the entry staged in ``slot`` of the shared batch."""
    q = _get4(smem, batch, slot, Q_COLOR_DEPTH)
    return wp.vec3(q[0], q[1], q[2]), q[3]


@wp.func
def _fetch_extra_quad(smem: wp.uint64, batch: int, staged: int, slot: int, g: int, quad: int, num_extra: int,
                      extras: wp.array2d(dtype=float)):  # fmt: skip
    """Extra channels 4 quad .. 4 quad + 3 of the entry: from the batch (``staged``), else global memory."""
    if staged != 0:
        return _get4(smem, batch, slot, Q_EXTRA + quad)
    return _extra_quad(extras, g, quad, num_extra)


def blend_kernels(num_extra: int, depth_grad: bool = True, batch: int = 0, color_stat: bool = True,
                  scatter: bool = False, options: KernelOptions = DEFAULT_OPTIONS):
    """(forward, backward, reduce_partials) kernels specialised for ``num_extra`` extra channels; with
    ``depth_grad=False`` the adjoint treats dL/ddepth as zero and skips the depth terms (the trainer's case);
    ``color_stat=False``: no separate colour statistic (``v_means2d_color`` is then neither read nor written);
    ``scatter``: the shared (CUDA) adjoint reduces each Gaussian's gradients across the warp with one
    reduce-scatter into ``v_lanes`` rows instead of a lane sum per field and lane 0's atomics (see
    :func:`lane_row_width`; unpack with the returned ``unpack_lanes``); ``batch > 0``: the CUDA variant that
    stages ``batch`` entries a round in shared-memory (``batch_size(...)``), else (0) the one that reads the
    packed ``geometry`` rows. Both are compile-time, so neither path carries the other's branches
    and the shared buffer's field offsets are constants. Built with the CUDA register caps of ``options``
    (:class:`~warpgs.kernels.options.KernelOptions`)."""
    stat = bool(color_stat) and int(num_extra) > 0  # (with no extra channel the statistic is v_means2d itself)
    lanes = lane_row_width(num_extra) if scatter and batch > 0 else 0
    return _blend_kernels(int(num_extra), bool(depth_grad), int(batch), stat, lanes, options.max_registers_forward,
                          options.max_registers_backward)  # fmt: skip


def lane_row_width(num_extra: int) -> int:
    """Floats per Gaussian of the reduce-scatter's ``v_lanes`` rows (the partial-row layout: colour 3, depth,
    opacity, conic 3, mean2d 2, colour mean2d 2, then the extras, padded to 16 or 32), or 0 when the fields
    do not fit in 31 (the kernel's mask of used fields is an int32)."""
    k = PARTIAL_WIDTH + int(num_extra)
    return 16 if k <= 16 else (32 if k <= 31 else 0)


@functools.lru_cache(maxsize=None)
def _blend_kernels(num_extra: int, depth_grad: bool, batch: int, color_stat: bool, lanes: int, max_regs_fwd,
                   max_regs_bwd):  # fmt: skip
    """(forward, adjoint, reduce_partials, unpack_lanes) of one configuration (see :func:`blend_kernels`)."""
    return (_forward_kernel(num_extra, batch, max_regs_fwd),
            _adjoint_kernel(num_extra, depth_grad, batch, color_stat, lanes, max_regs_bwd),
            *_row_kernels(num_extra, color_stat))  # fmt: skip


@wp.func
def _falloff(sigma: float):
    """exp(-sigma), the same way in the forward and the adjoint (so both make the same alpha decisions)."""
    return wp.exp(-sigma)


@functools.lru_cache(maxsize=None)
def _forward_kernel(num_extra: int, batch: int, max_regs):
    """The blend forward for ``num_extra`` extra channels, staging ``batch`` entries a round through shared
    memory (0: the packed geometry rows), built with the CUDA register cap ``max_regs``."""
    E = int(num_extra)
    QUADS = (E + 3) // 4  # the extra channels' quads in a staged entry
    BATCH = int(batch)  # entries staged per round (a constant: the shared buffer's offsets fold), 0: no staging
    SHARED = BATCH > 0
    vecE = wp.types.vector(length=max(E, 1), dtype=wp.float32)

    @wp.kernel(enable_backward=False, module="unique", cuda_max_registers=max_regs)
    def blend_forward(
        means2d: wp.array(dtype=wp.vec2),
        conics: wp.array(dtype=wp.vec3),
        opacities: wp.array(dtype=float),
        sigma_cuts: wp.array(dtype=float),  # ln(255 o) + margin: beyond it alpha < 1/255 (skip without the exp)
        geometry: wp.array(dtype=geometry_row),  # batch 0: pack_geometry's rows (else a stand-in, not read)
        colors: wp.array(dtype=wp.vec3),
        extras: wp.array2d(dtype=float),  # [N, E] (a dummy [1, 1] when E == 0)
        depths: wp.array(dtype=float),
        ranges: wp.array2d(dtype=wp.int32),
        ids: wp.array(dtype=wp.int32),
        background: wp.array2d(dtype=wp.vec3),  # [H, W] or [1, 1]
        bg_per_pixel: int,
        width: int,
        height: int,
        tile_size: int,
        tiles_x: int,
        schedule: wp.vec3i,  # which tiles this launch covers (CPU threads: see _pixel_of)
        # outputs
        out_color: wp.array2d(dtype=wp.vec3),
        out_extra: wp.array3d(dtype=float),  # [H, W, E]
        out_alpha: wp.array2d(dtype=float),
        out_depth: wp.array2d(dtype=float),
        out_T: wp.array2d(dtype=float),
        out_last: wp.array2d(dtype=wp.int32),
    ):
        # No early return: with batch > 0 every thread of the block takes part in staging and barriers.
        tp = _pixel_of(wp.tid(), tile_size, tiles_x, schedule)
        px = tp[1]
        py = tp[2]
        inside = px < width and py < height
        cx = float(px) + 0.5
        cy = float(py) + 0.5
        start = ranges[tp[0], 0]
        end = ranges[tp[0], 1]
        T = float(1.0)
        acc_c = wp.vec3(0.0)
        acc_e = vecE()
        acc_d = float(0.0)
        last = start - 1
        done = int(0)
        if not inside:
            done = 1
        slot_self = tp[3]
        smem = wp.uint64(0)
        rounds = int(0)
        step = end - start  # batch 0: the whole list in one round, read from global memory
        if wp.static(SHARED):
            smem = batch_buffer()
            step = BATCH
        if step > 0:
            rounds = (end - start + step - 1) // step
        for rnd in range(rounds):
            lo = start + rnd * step
            n_here = wp.min(step, end - lo)
            if wp.static(SHARED):
                if block_all(done) != 0:  # every pixel of the tile has saturated
                    break
                _stage(smem, BATCH, slot_self, lo + slot_self, int(slot_self < n_here), ids, means2d, conics,
                       opacities, sigma_cuts, colors, depths, extras, E)  # fmt: skip
                block_sync()
            if done == 0:
                for j in range(n_here):
                    k = lo + j
                    if wp.static(SHARED):
                        g, m, con, o, cut = _staged_geometry(smem, BATCH, j)
                    else:
                        g, m, con, o, cut = _listed_geometry(k, ids, geometry)
                    sd = _sigma(m, con, cx, cy)
                    if sd[0] < 0.0 or sd[0] > cut:
                        continue
                    a = wp.min(MAX_ALPHA, o * _falloff(sd[0]))
                    if a < ALPHA_THRESHOLD:
                        continue
                    next_T = T * (1.0 - a)
                    if next_T < T_EPS:
                        done = 1
                        break
                    w = a * T
                    if wp.static(SHARED):
                        c, z = _staged_color_depth(smem, BATCH, j)
                        for q in range(QUADS):
                            f4 = _fetch_extra_quad(smem, BATCH, 1, j, g, q, E, extras)
                            for r in range(4):
                                if 4 * q + r < E:
                                    acc_e[4 * q + r] += w * f4[r]
                    else:
                        c = colors[g]
                        z = depths[g]
                        for e in range(E):
                            acc_e[e] += w * extras[g, e]
                    acc_c += w * c
                    acc_d += w * z
                    T = next_T
                    last = k
        if inside:
            bg = background[0, 0]
            if bg_per_pixel != 0:
                bg = background[py, px]
            alpha = 1.0 - T
            out_color[py, px] = acc_c + T * bg
            for e in range(E):
                out_extra[py, px, e] = acc_e[e]
            out_alpha[py, px] = alpha
            out_depth[py, px] = acc_d / wp.max(alpha, MIN_ALPHA_FOR_DEPTH)
            out_T[py, px] = T
            out_last[py, px] = last

    return blend_forward


@functools.lru_cache(maxsize=None)
def _adjoint_kernel(num_extra: int, depth_grad: bool, batch: int, color_stat: bool, lanes: int, max_regs):
    """The blend adjoint of one configuration (see :func:`blend_kernels`), built with the CUDA register cap
    ``max_regs``."""
    E = int(num_extra)
    QUADS = (E + 3) // 4  # the extra channels' quads in a staged entry
    BATCH = int(batch)  # entries staged per round (a constant: the shared buffer's offsets fold), 0: no staging
    SHARED = BATCH > 0
    DEPTH = 1 if depth_grad else 0
    STAT = 1 if color_stat else 0  # the separate colour statistic is accumulated (only ever with E > 0)
    vecE = wp.types.vector(length=max(E, 1), dtype=wp.float32)
    LANES = int(lanes)  # reduce-scatter row width (16 / 32), 0: lane sums and lane 0's atomics
    vecL = wp.types.vector(length=max(LANES, 1), dtype=wp.float32)
    # the row's fields that carry a gradient in this configuration (depth and the statistic may not)
    USED = sum(1 << c for c in range(PARTIAL_WIDTH + E) if (c != 3 or DEPTH) and (c not in (10, 11) or STAT))

    @wp.kernel(enable_backward=False, module="unique", cuda_max_registers=max_regs)
    def blend_backward(
        means2d: wp.array(dtype=wp.vec2),
        conics: wp.array(dtype=wp.vec3),
        opacities: wp.array(dtype=float),
        sigma_cuts: wp.array(dtype=float),
        geometry: wp.array(dtype=geometry_row),
        colors: wp.array(dtype=wp.vec3),
        extras: wp.array2d(dtype=float),
        depths: wp.array(dtype=float),
        ranges: wp.array2d(dtype=wp.int32),
        ids: wp.array(dtype=wp.int32),
        background: wp.array2d(dtype=wp.vec3),
        bg_per_pixel: int,
        width: int,
        height: int,
        tile_size: int,
        tiles_x: int,
        schedule: wp.vec3i,
        out_alpha: wp.array2d(dtype=float),
        out_depth: wp.array2d(dtype=float),
        out_T: wp.array2d(dtype=float),
        out_last: wp.array2d(dtype=wp.int32),
        # incoming gradients
        v_color: wp.array2d(dtype=wp.vec3),
        v_extra: wp.array3d(dtype=float),
        v_alpha_out: wp.array2d(dtype=float),
        v_depth_out: wp.array2d(dtype=float),
        # outputs (accumulated with atomics; zero them first)
        v_means2d: wp.array(dtype=wp.vec2),
        v_conics: wp.array(dtype=wp.vec3),
        v_opacities: wp.array(dtype=float),
        v_colors: wp.array(dtype=wp.vec3),
        v_extras: wp.array2d(dtype=float),
        v_depths: wp.array(dtype=float),
        v_means2d_color: wp.array(dtype=wp.vec2),  # colour-only statistic (written only when STAT)
        v_background: wp.array2d(dtype=wp.vec3),  # per pixel: T_final dL/dcolor
        # deterministic mode (slots > 0): instead of atomics each warp leader writes its sums to its own row
        # k * slots + slot of ``partials`` ([isect * slots, PARTIAL_WIDTH + E], zeroed), summed afterwards per
        # Gaussian in a fixed order by ``reduce_partials``; ``lanes`` = 32 on CUDA, 1 on CPU
        slots: int,
        lanes: int,
        partials: wp.array2d(dtype=float),
        v_lanes: wp.array2d(dtype=float),  # LANES > 0 and slots == 0: [N, LANES] rows, zeroed (else a stand-in)
    ):
        # Warp-uniform loop (see warp_lanes): every lane of a CUDA warp walks the same Gaussians, from the
        # warp's deepest last contributor to the front, so per-Gaussian gradients can be summed across lanes
        # before one atomic. Lanes outside the image or past their own last contributor add zeros.
        tp = _pixel_of(wp.tid(), tile_size, tiles_x, schedule)
        px = tp[1]
        py = tp[2]
        inside = px < width and py < height
        cx = float(px) + 0.5
        cy = float(py) + 0.5
        start = ranges[tp[0], 0]
        last = start - 1
        T_final = float(1.0)
        vc = wp.vec3(0.0)
        ve = vecE()
        v_alpha_total = float(0.0)
        v_D = float(0.0)
        bg_term = wp.vec3(0.0)
        if inside:
            T_final = out_T[py, px]
            vc = v_color[py, px]
            v_background[py, px] = T_final * vc
            last = out_last[py, px]
            for e in range(E):
                ve[e] = v_extra[py, px, e]
            # depth = D / max(alpha, eps): route its gradient to D and to alpha_out
            alpha = out_alpha[py, px]
            v_alpha_total = v_alpha_out[py, px]
            if DEPTH != 0:
                v_D = v_depth_out[py, px] / wp.max(alpha, MIN_ALPHA_FOR_DEPTH)
                if alpha > MIN_ALPHA_FOR_DEPTH:
                    v_alpha_total -= v_depth_out[py, px] * out_depth[py, px] / alpha
            bg = background[0, 0]
            if bg_per_pixel != 0:
                bg = background[py, px]
            bg_term = T_final * bg
        warp_top = lane_max(last)
        # rounds walk back to front from the block's deepest last contributor (batch > 0: staged into shared
        # memory, block-uniform), or from the warp's (batch 0: the whole range in one round, global memory)
        slot_self = tp[3]
        smem = wp.uint64(0)
        top = warp_top
        step = top - start + 1
        if wp.static(SHARED):
            smem = batch_buffer()
            top = block_max(last)
            step = BATCH
        rounds = int(0)
        if top >= start:
            rounds = (top - start + step) // step

        T = T_final
        buf_c = bg_term  # the colour behind entry i plus the background's share (only their sum is read)
        va_T = v_alpha_total * T_final  # (loop-invariant: dL/dalpha_out's term, over 1 - alpha_i)
        buf_e = vecE()
        buf_d = float(0.0)
        for rnd in range(rounds):
            hi = top - rnd * step
            n_here = wp.min(step, hi - start + 1)
            if wp.static(SHARED):
                block_sync()  # the previous round's batch is no longer read
                _stage(smem, BATCH, slot_self, hi - slot_self, int(slot_self < n_here), ids, means2d, conics,
                       opacities, sigma_cuts, colors, depths, extras, E)  # fmt: skip
                block_sync()
            for j in range(wp.max(0, hi - warp_top), n_here):  # warp-uniform: skips what no lane needs
                k = hi - j
                contributes = int(0)
                sd = wp.vec3(0.0)
                G = float(0.0)
                a_raw = float(0.0)
                a = float(0.0)
                if wp.static(SHARED):
                    g, m, con, o, cut = _staged_geometry(smem, BATCH, j)
                else:
                    g, m, con, o, cut = _listed_geometry(k, ids, geometry)
                if k <= last:
                    sd = _sigma(m, con, cx, cy)
                    if sd[0] >= 0.0 and sd[0] <= cut:
                        G = _falloff(sd[0])
                        a_raw = o * G
                        a = wp.min(MAX_ALPHA, a_raw)
                        if a >= ALPHA_THRESHOLD:
                            contributes = 1
                if lane_any(contributes) == 0:
                    continue
                g_col = wp.vec3(0.0)
                g_dep = float(0.0)
                g_ext = vecE()
                g_opa = float(0.0)
                g_con = wp.vec3(0.0)
                g_m2d = wp.vec2(0.0)
                g_m2d_col = wp.vec2(0.0)
                if contributes != 0:
                    inv_one_minus_a = 1.0 / (1.0 - a)  # (one division; the terms below multiply)
                    T_i = T * inv_one_minus_a
                    w = a * T_i
                    if wp.static(SHARED):
                        c, z = _staged_color_depth(smem, BATCH, j)
                    else:
                        c = colors[g]
                        z = depths[g]
                    g_col = w * vc
                    va_color = wp.dot(c * T_i - buf_c * inv_one_minus_a, vc)
                    va = va_color + va_T * inv_one_minus_a
                    if DEPTH != 0:
                        g_dep = w * v_D
                        va += (z * T_i - buf_d * inv_one_minus_a) * v_D
                        buf_d += w * z
                    for q in range(QUADS):
                        f4 = _fetch_extra_quad(smem, BATCH, int(SHARED), j, g, q, E, extras)  # (batch 0: global)
                        for r in range(4):
                            e = 4 * q + r
                            if e < E:
                                f = f4[r]
                                g_ext[e] = w * ve[e]
                                va += (f * T_i - buf_e[e] * inv_one_minus_a) * ve[e]
                                buf_e[e] += w * f
                    buf_c += w * c
                    T = T_i
                    if a_raw <= MAX_ALPHA:
                        dx = sd[1]
                        dy = sd[2]
                        dsig = wp.vec2(con[0] * dx + con[1] * dy, con[1] * dx + con[2] * dy)
                        v_sigma = -o * G * va
                        g_opa = G * va
                        g_con = v_sigma * wp.vec3(0.5 * dx * dx, dx * dy, 0.5 * dy * dy)
                        g_m2d = v_sigma * dsig
                        if STAT != 0:
                            g_m2d_col = (-o * G * va_color) * dsig
                if wp.static(LANES > 0):  # (the host never pairs it with the deterministic mode: slots == 0)
                    row_v = vecL()
                    row_v[0] = g_col[0]
                    row_v[1] = g_col[1]
                    row_v[2] = g_col[2]
                    row_v[3] = g_dep
                    row_v[4] = g_opa
                    row_v[5] = g_con[0]
                    row_v[6] = g_con[1]
                    row_v[7] = g_con[2]
                    row_v[8] = g_m2d[0]
                    row_v[9] = g_m2d[1]
                    row_v[10] = g_m2d_col[0]
                    row_v[11] = g_m2d_col[1]
                    for e in range(E):
                        row_v[PARTIAL_WIDTH + e] = g_ext[e]
                    total = float(0.0)
                    comp = int(-1)
                    if wp.static(LANES == 16):
                        total = lane_scatter16(row_v)
                        comp = lane_component16()
                    else:
                        total = lane_scatter32(row_v)
                        comp = lane_component32()
                    if comp >= 0:
                        if ((USED >> comp) & 1) != 0:
                            wp.atomic_add(v_lanes, g, comp, total)
                else:
                    g_col = lane_sum3(g_col)
                    if DEPTH != 0:
                        g_dep = lane_sum(g_dep)
                    for e in range(E):
                        g_ext[e] = lane_sum(g_ext[e])
                    g_opa = lane_sum(g_opa)
                    g_con = lane_sum3(g_con)
                    g_m2d = lane_sum2(g_m2d)
                    if STAT != 0:
                        g_m2d_col = lane_sum2(g_m2d_col)
                    if lane_leader() == 0:
                        continue
                    if slots > 0:
                        row = k * slots + slot_self // lanes
                        _write_partial(partials, row, g_col, g_dep, g_opa, g_con, g_m2d, g_m2d_col)
                        for e in range(E):
                            partials[row, PARTIAL_WIDTH + e] = g_ext[e]
                    else:
                        wp.atomic_add(v_colors, g, g_col)
                        if DEPTH != 0:
                            wp.atomic_add(v_depths, g, g_dep)
                        for e in range(E):
                            wp.atomic_add(v_extras, g, e, g_ext[e])
                        wp.atomic_add(v_opacities, g, g_opa)
                        wp.atomic_add(v_conics, g, g_con)
                        wp.atomic_add(v_means2d, g, g_m2d)
                        if STAT != 0:
                            wp.atomic_add(v_means2d_color, g, g_m2d_col)

    return blend_backward


@functools.lru_cache(maxsize=None)
def _row_kernels(num_extra: int, color_stat: bool):
    """(reduce_partials, unpack_lanes): the adjoint's per-Gaussian rows (the partial-row layout: PARTIAL_WIDTH
    fields, then the ``num_extra`` extra channels) into the per-field gradients."""
    E = int(num_extra)
    STAT = 1 if color_stat else 0  # the separate colour statistic is written (only ever with E > 0)
    vecP = wp.types.vector(length=PARTIAL_WIDTH + E, dtype=wp.float32)

    @wp.func
    def _store_fields(acc: vecP, g: int, v_means2d: wp.array(dtype=wp.vec2), v_conics: wp.array(dtype=wp.vec3),
                      v_opacities: wp.array(dtype=float), v_colors: wp.array(dtype=wp.vec3),
                      v_extras: wp.array2d(dtype=float), v_depths: wp.array(dtype=float),
                      v_means2d_color: wp.array(dtype=wp.vec2)):  # fmt: skip
        """Gaussian g's gradients from one row in the partial-row layout (PARTIAL_WIDTH fields, then extras)."""
        v_colors[g] = wp.vec3(acc[0], acc[1], acc[2])
        v_depths[g] = acc[3]
        v_opacities[g] = acc[4]
        v_conics[g] = wp.vec3(acc[5], acc[6], acc[7])
        v_means2d[g] = wp.vec2(acc[8], acc[9])
        if STAT != 0:
            v_means2d_color[g] = wp.vec2(acc[10], acc[11])
        for e in range(E):
            v_extras[g, e] = acc[PARTIAL_WIDTH + e]

    @wp.kernel(enable_backward=False, module="unique")
    def reduce_partials(
        seg_start: wp.array(dtype=wp.int32),
        seg_end: wp.array(dtype=wp.int32),
        sorted_isect: wp.array(dtype=wp.int32),
        partials: wp.array2d(dtype=float),
        slots: int,
        v_means2d: wp.array(dtype=wp.vec2),
        v_conics: wp.array(dtype=wp.vec3),
        v_opacities: wp.array(dtype=float),
        v_colors: wp.array(dtype=wp.vec3),
        v_extras: wp.array2d(dtype=float),
        v_depths: wp.array(dtype=float),
        v_means2d_color: wp.array(dtype=wp.vec2),
    ):
        """Deterministic mode: Gaussian g's gradients = the sum of its partial rows, intersections in sorted
        (tile, depth) order, slots in order. Overwrites the outputs."""
        g = wp.tid()
        acc = vecP()
        for i in range(seg_start[g], seg_end[g]):
            base = sorted_isect[i] * slots
            for sl in range(slots):
                for c in range(PARTIAL_WIDTH + E):
                    acc[c] += partials[base + sl, c]
        _store_fields(acc, g, v_means2d, v_conics, v_opacities, v_colors, v_extras, v_depths, v_means2d_color)

    @wp.kernel(enable_backward=False, module="unique")
    def unpack_lanes(
        v_lanes: wp.array2d(dtype=float),  # [N, LANES] from the reduce-scatter adjoint
        v_means2d: wp.array(dtype=wp.vec2),
        v_conics: wp.array(dtype=wp.vec3),
        v_opacities: wp.array(dtype=float),
        v_colors: wp.array(dtype=wp.vec3),
        v_extras: wp.array2d(dtype=float),
        v_depths: wp.array(dtype=float),
        v_means2d_color: wp.array(dtype=wp.vec2),
    ):
        """The reduce-scatter adjoint's rows into the per-field gradients (overwritten; an unused field's
        column, e.g. the depth without a depth gradient, is zero)."""
        g = wp.tid()
        acc = vecP()
        for c in range(PARTIAL_WIDTH + E):
            acc[c] = v_lanes[g, c]
        _store_fields(acc, g, v_means2d, v_conics, v_opacities, v_colors, v_extras, v_depths, v_means2d_color)

    return reduce_partials, unpack_lanes


@wp.func
def _write_partial(partials: wp.array2d(dtype=float), row: int, col: wp.vec3, dep: float, opa: float,
                   con: wp.vec3, m2d: wp.vec2, m2d_col: wp.vec2):  # fmt: skip
    partials[row, 0] = col[0]
    partials[row, 1] = col[1]
    partials[row, 2] = col[2]
    partials[row, 3] = dep
    partials[row, 4] = opa
    partials[row, 5] = con[0]
    partials[row, 6] = con[1]
    partials[row, 7] = con[2]
    partials[row, 8] = m2d[0]
    partials[row, 9] = m2d[1]
    partials[row, 10] = m2d_col[0]
    partials[row, 11] = m2d_col[1]


@wp.kernel(enable_backward=False)
def gaussian_segments(sorted_ids: wp.array(dtype=wp.int32), count: int, seg_start: wp.array(dtype=wp.int32),
                      seg_end: wp.array(dtype=wp.int32)):  # fmt: skip
    """[start, end) of each Gaussian's run in the intersection list sorted by Gaussian id (zeroed first)."""
    i = wp.tid()
    g = sorted_ids[i]
    if i == 0 or sorted_ids[i - 1] != g:
        seg_start[g] = i
    if i == count - 1 or sorted_ids[i + 1] != g:
        seg_end[g] = i + 1


@wp.kernel(enable_backward=False)
def accumulate_grad2d_stats(
    v_means2d: wp.array(dtype=wp.vec2),
    radii: wp.array(dtype=wp.vec2i),
    scale: wp.vec2,  # converts pixel gradients to the units the threshold is expressed in
    grad2d_sum: wp.array(dtype=float),
    visible_count: wp.array(dtype=wp.int32),
    max_radius: wp.array(dtype=float),
):
    """Densification statistics: sum over views of |dL/dmean2d| (colour channels only), the view count, and
    the largest screen radius (pixels) seen."""
    g = wp.tid()
    r = radii[g]
    if r[0] == 0:
        return
    v = v_means2d[g]
    grad2d_sum[g] = grad2d_sum[g] + wp.length(wp.vec2(v[0] * scale[0], v[1] * scale[1]))
    visible_count[g] = visible_count[g] + 1
    max_radius[g] = wp.max(max_radius[g], float(wp.max(r[0], r[1])))


@wp.kernel(enable_backward=False)
def iota(out: wp.array(dtype=wp.int32)):
    i = wp.tid()
    out[i] = i


@wp.kernel(enable_backward=False)
def sum_background_grad(v_background: wp.array2d(dtype=wp.vec3), width: int, out: wp.array(dtype=wp.vec3)):
    # one thread per image row, one atomic per row: a per-pixel atomic on the single output serialises
    i = wp.tid()
    acc = wp.vec3(0.0)
    for j in range(width):
        acc += v_background[i, j]
    wp.atomic_add(out, 0, acc)


@wp.kernel(enable_backward=False)
def pack_extras(
    normals: wp.array(dtype=wp.vec3),
    with_normals: int,
    user_extra: wp.array2d(dtype=float),
    num_user: int,
    packed: wp.array2d(dtype=float),
):
    """packed[g] = [normal (3, if with_normals), user extras (num_user)]: the blend's extra channels."""
    g = wp.tid()
    off = int(0)
    if with_normals != 0:
        n = normals[g]
        packed[g, 0] = n[0]
        packed[g, 1] = n[1]
        packed[g, 2] = n[2]
        off = 3
    for c in range(num_user):
        packed[g, off + c] = user_extra[g, c]


@wp.kernel(enable_backward=False)
def unpack_extras_grad(
    v_packed: wp.array2d(dtype=float),
    with_normals: int,
    num_user: int,
    v_normals: wp.array(dtype=wp.vec3),
    v_user_extra: wp.array2d(dtype=float),
):
    g = wp.tid()
    off = int(0)
    if with_normals != 0:
        v_normals[g] = wp.vec3(v_packed[g, 0], v_packed[g, 1], v_packed[g, 2])
        off = 3
    for c in range(num_user):
        v_user_extra[g, c] = v_packed[g, off + c]


@wp.kernel(enable_backward=False)
def add_into(dst: wp.array(dtype=float), src: wp.array(dtype=float)):
    """dst += src (flat float views): the fixed-order reduction of per-thread CPU gradient buffers."""
    i = wp.tid()
    dst[i] = dst[i] + src[i]
