"""Adam on flat float32 arrays, and the row bookkeeping (gather, zero, flags) that densification needs.

**Step** (``torch.optim.Adam``'s non-capturable single-tensor form; ``t`` the group's step count after the
increment, bias corrections ``bc1 = 1 - b1^t``, ``bc2 = 1 - b2^t`` computed on the host in float64)::

    m <- b1 m + (1 - b1) g
    v <- b2 v + (1 - b2) g^2
    p <- p - (lr s / bc1) m / (sqrt(v) / sqrt(bc2) + eps)        only if update_params != 0

``s`` is 1, or ``lr_scale[i % row]`` (the position within the row) for a group with a per-row learning-rate
pattern (one SH array whose DC term and higher bands have different rates, as the reference's f_dc / f_rest
groups).

**Row prefix** (``adam_step_prefix``): the launch covers only the first ``active`` floats of every row (thread
``t`` updates float ``(t // active) row + t % active``; launch ``rows * active`` threads): the SH bands above
the degree in use have zero gradient and zero moments, so the step leaves them exactly as they are (m, v stay 0
and the update is 0 / (0 + eps) = 0), and skipping them changes no bit. ``active`` is the last argument of both
kernels (ignored by the plain one).

``1 - b1`` and ``1 - b2`` are passed in (rounded from float64) rather than formed in float32, where
``1 - 0.999f`` is off by 1.3e-5 relative. ``update_params = 0`` advances the moments and leaves ``p``: torch's
Adam with ``lr = 0`` (the host also advances ``t``).

**Rows.** A per-Gaussian parameter of ``n`` rows is handled as a flat array of ``n * row`` floats, row ``r``
at ``[r * row, (r + 1) * row)``. :func:`mask_to_flags` turns any bool/uint8/int8/int32 mask into int32 0/1 flags;
with their exclusive scan ``offsets``, :func:`scatter_kept_rows` writes the kept row indices in order, and
:func:`gather_rows3` copies those rows of (param, m, v), :func:`gather_rows` those of one array (the parameter
rows that densification copies). :func:`zero_rows` / :func:`zero_rows_flagged` clear the moments of a row subset.
"""

from typing import Any

import warp as wp


def _adam_kernel(prefix: bool):
    """The step kernel; ``prefix``: thread ``t`` maps to float ``(t // active) row + t % active`` (resolved at
    compile time, so the plain step carries no index division: it would cost it ~10-35 % on CPU)."""

    @wp.kernel(enable_backward=False, module="unique")
    def adam_step(
        param: wp.array(dtype=float),
        grad: wp.array(dtype=float),
        m: wp.array(dtype=float),
        v: wp.array(dtype=float),
        beta1: float,
        one_minus_beta1: float,
        beta2: float,
        one_minus_beta2: float,
        step_size: float,  # lr / (1 - beta1^t)
        sqrt_bc2: float,  # sqrt(1 - beta2^t)
        eps: float,
        update_params: int,
        lr_scale: wp.array(dtype=float),  # per position within a row (e.g. SH DC vs higher bands), if has_lr_scale
        row: int,
        has_lr_scale: int,
        active: int,  # prefix kernel: floats stepped at the start of every row (rows * active threads); else unused
    ):
        t = wp.tid()
        i = t
        j = int(0)  # position within the row
        if wp.static(prefix):
            r = t // active
            j = t - r * active
            i = r * row + j
        elif has_lr_scale != 0:
            j = t % row
        g = grad[i]
        mi = beta1 * m[i] + one_minus_beta1 * g
        vi = beta2 * v[i] + one_minus_beta2 * g * g
        m[i] = mi
        v[i] = vi
        if update_params != 0:
            step = step_size
            if has_lr_scale != 0:
                step = step * lr_scale[j]
            param[i] = param[i] - step * mi / (wp.sqrt(vi) / sqrt_bc2 + eps)

    return adam_step


adam_step = _adam_kernel(False)
adam_step_prefix = _adam_kernel(True)


# ------------------------------------------------------------------------------------------- grouped step
MAX_GROUPS = 8  # groups one adam_step_groups launch covers (the trainer has 6-7)
group_ptrs = wp.types.vector(length=MAX_GROUPS, dtype=wp.uint64)
group_ints = wp.types.vector(length=MAX_GROUPS, dtype=wp.int32)
group_floats = wp.types.vector(length=MAX_GROUPS, dtype=wp.float32)
# columns of the group table (adam_group_table writes it, adam_step_groups reads it)
PTR_PARAM, PTR_GRAD, PTR_M, PTR_V, PTR_LR_SCALE = range(5)  # addresses; lr scale 0: none
INT_FIRST, INT_FLOATS, INT_ROW, INT_ACTIVE, INT_UPDATE = range(5)
FLOAT_STEP_SIZE, FLOAT_SQRT_BC2 = range(2)


@wp.kernel(enable_backward=False)
def adam_group_table(
    params: group_ptrs,  # addresses of each group's flat float32 param, grad, m, v
    grads: group_ptrs,
    ms: group_ptrs,
    vs: group_ptrs,
    lr_scales: group_ptrs,  # the group's per-position factors [row], or 0: none
    first: group_ints,  # first thread of group k (increasing; threads first[k] .. first[k+1]-1 are group k's)
    floats: group_ints,  # floats in group k's arrays
    rows: group_ints,  # floats per row
    actives: group_ints,  # floats stepped at the start of every row (the prefix step), or 0: the whole array
    update_params: group_ints,
    step_sizes: group_floats,  # lr / (1 - beta1^t) of group k
    sqrt_bc2s: group_floats,  # sqrt(1 - beta2^t)
    ptr_table: wp.array2d(dtype=wp.uint64),  # [MAX_GROUPS, 5]
    int_table: wp.array2d(dtype=wp.int32),  # [MAX_GROUPS, 5]
    float_table: wp.array2d(dtype=wp.float32),  # [MAX_GROUPS, 2]
):
    """dim = MAX_GROUPS: row ``k`` of the group table from the launch's vectors. The step kernel reads the
    table from memory: indexing a vector argument by a per-thread group number would make every thread copy
    all the vectors (~600 bytes) first (Warp's generated code copies each argument into a local)."""
    k = wp.tid()
    ptr_table[k, PTR_PARAM] = params[k]
    ptr_table[k, PTR_GRAD] = grads[k]
    ptr_table[k, PTR_M] = ms[k]
    ptr_table[k, PTR_V] = vs[k]
    ptr_table[k, PTR_LR_SCALE] = lr_scales[k]
    int_table[k, INT_FIRST] = first[k]
    int_table[k, INT_FLOATS] = floats[k]
    int_table[k, INT_ROW] = rows[k]
    int_table[k, INT_ACTIVE] = actives[k]
    int_table[k, INT_UPDATE] = update_params[k]
    float_table[k, FLOAT_STEP_SIZE] = step_sizes[k]
    float_table[k, FLOAT_SQRT_BC2] = sqrt_bc2s[k]


@wp.kernel(enable_backward=False)
def adam_step_groups(
    ptr_table: wp.array2d(dtype=wp.uint64),
    int_table: wp.array2d(dtype=wp.int32),
    float_table: wp.array2d(dtype=wp.float32),
    num_groups: int,
    beta1: float,
    one_minus_beta1: float,
    beta2: float,
    one_minus_beta2: float,
    eps: float,
):
    """:func:`adam_step` / :func:`adam_step_prefix` for up to :data:`MAX_GROUPS` groups in one launch (the
    same arithmetic, so the same bits), described by the group table (:func:`adam_group_table`): thread ``t``
    belongs to the last group ``k`` with ``first[k] <= t`` and updates float ``l = t - first[k]`` of it (with
    ``active > 0``, float ``(l // active) row + l % active``). One launch instead of one per group: on CUDA the
    step is bound by the host's launch cost, not by these kernels."""
    t = wp.tid()
    k = int(0)
    for q in range(1, num_groups):
        if t >= int_table[q, INT_FIRST]:
            k = q
    local = t - int_table[k, INT_FIRST]
    row = int_table[k, INT_ROW]
    active = int_table[k, INT_ACTIVE]
    scale_ptr = ptr_table[k, PTR_LR_SCALE]
    has_lr_scale = scale_ptr != wp.uint64(0)
    i = local
    j = int(0)  # position within the row
    if active > 0:
        r = local // active
        j = local - r * active
        i = r * row + j
    elif has_lr_scale:
        j = local % row
    n = int_table[k, INT_FLOATS]
    param = wp.array(ptr=ptr_table[k, PTR_PARAM], shape=(n,), dtype=float)
    grad = wp.array(ptr=ptr_table[k, PTR_GRAD], shape=(n,), dtype=float)
    m = wp.array(ptr=ptr_table[k, PTR_M], shape=(n,), dtype=float)
    v = wp.array(ptr=ptr_table[k, PTR_V], shape=(n,), dtype=float)
    g = grad[i]
    mi = beta1 * m[i] + one_minus_beta1 * g
    vi = beta2 * v[i] + one_minus_beta2 * g * g
    m[i] = mi
    v[i] = vi
    if int_table[k, INT_UPDATE] != 0:
        step = float_table[k, FLOAT_STEP_SIZE]
        if has_lr_scale:
            scale = wp.array(ptr=scale_ptr, shape=(row,), dtype=float)
            step = step * scale[j]
        param[i] = param[i] - step * mi / (wp.sqrt(vi) / float_table[k, FLOAT_SQRT_BC2] + eps)


@wp.kernel(enable_backward=False)
def mask_to_flags(mask: wp.array(dtype=Any), flags: wp.array(dtype=wp.int32)):
    i = wp.tid()
    if mask[i]:
        flags[i] = 1
    else:
        flags[i] = 0


for _t in (wp.bool, wp.uint8, wp.int8, wp.int32):
    wp.overload(mask_to_flags, {"mask": wp.array(dtype=_t), "flags": wp.array(dtype=wp.int32)})


@wp.kernel(enable_backward=False)
def count_flags(flags: wp.array(dtype=wp.int32), offsets: wp.array(dtype=wp.int32), total: wp.array(dtype=wp.int32)):
    """dim=1: total[0] = offsets[n-1] + flags[n-1] (the number of set flags, from the exclusive scan)."""
    n = flags.shape[0]
    if n == 0:
        total[0] = 0
    else:
        total[0] = offsets[n - 1] + flags[n - 1]


@wp.kernel(enable_backward=False)
def scatter_kept_rows(flags: wp.array(dtype=wp.int32), offsets: wp.array(dtype=wp.int32),
                      kept: wp.array(dtype=wp.int32)):  # fmt: skip
    i = wp.tid()
    if flags[i] != 0:
        kept[offsets[i]] = i


@wp.kernel(enable_backward=False)
def gather_rows(rows: wp.array(dtype=wp.int32), row: int, src: wp.array(dtype=float), dst: wp.array(dtype=float)):
    """dst row r = src row rows[r] (``row`` floats each; launch ``len(rows) * row`` threads)."""
    o = wp.tid()
    r = o // row
    dst[o] = src[rows[r] * row + (o - r * row)]


@wp.kernel(enable_backward=False)
def gather_rows3(
    rows: wp.array(dtype=wp.int32),  # [n_out] source row of each output row
    row: int,  # floats per row
    src0: wp.array(dtype=float),
    src1: wp.array(dtype=float),
    src2: wp.array(dtype=float),
    dst0: wp.array(dtype=float),
    dst1: wp.array(dtype=float),
    dst2: wp.array(dtype=float),
):
    o = wp.tid()
    r = o // row
    s = rows[r] * row + (o - r * row)
    dst0[o] = src0[s]
    dst1[o] = src1[s]
    dst2[o] = src2[s]


@wp.kernel(enable_backward=False)
def zero_rows(rows: wp.array(dtype=wp.int32), row: int, m: wp.array(dtype=float), v: wp.array(dtype=float)):
    o = wp.tid()
    r = o // row
    s = rows[r] * row + (o - r * row)
    m[s] = 0.0
    v[s] = 0.0


@wp.kernel(enable_backward=False)
def zero_rows_flagged(flags: wp.array(dtype=wp.int32), row: int, m: wp.array(dtype=float),
                      v: wp.array(dtype=float)):  # fmt: skip
    o = wp.tid()
    if flags[o // row] != 0:
        m[o] = 0.0
        v[o] = 0.0
