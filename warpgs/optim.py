"""Adam over named parameter groups of Warp arrays (no torch), with the row surgery densification needs, and
the 3DGS exponential learning-rate schedule. Kernels and the update formula: :mod:`warpgs.kernels.adam`.

Every group is one float32 Warp array of any vector/scalar dtype and shape (vec3 [N], float [N], vec4 [N],
vec3 [N, K], float [N, C], ...), contiguous. The optimizer updates it *in place* through a flat float32 view of
the same memory (``arr.flatten().view(wp.float32).flatten()``), so the caller's array object sees every
step. ``compact``/``extend`` must change sizes, so they allocate new parameter arrays and return them; the
optimizer then holds those (``opt.params[name]``) and the caller rebinds its references.

Semantics follow ``torch.optim.Adam`` (``betas=(0.9, 0.999)``, ``eps=1e-15`` as the 3DGS reference):

- a group's state (m, v, step count) starts at zero; ``step(grads)`` advances only the groups given a gradient,
  a missing or ``None`` gradient costs nothing and does not advance that group's step count;
- ``lr == 0`` advances the moments and the step count but leaves the parameter (``update_params = 0``);
- ``reset_moments`` zeroes m and v of some rows and keeps the step count (3DGS's opacity reset replaces the
  moments by zeros the same way);
- ``compact``/``extend`` keep the step count; appended rows start with zero moments (3DGS's
  ``cat_tensors_to_optimizer`` / ``_prune_optimizer``);
- ``set_row_prefix`` limits a group's step to the first floats of every row (the trainer: the SH bands up to
  the degree in use). The floats left out keep their values and moments; where they have no gradient and zero
  moments, as the bands above the degree do, that is what the full step does too, bit for bit.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np
import warp as wp

from ._warp import init_warp
from . import profiling
from .cpu_parallel import Rows, launch_rows
from .kernels import adam as _adam
from .kernels.reuse import empty, flat_float_view, launch

_MASK_DTYPES = (wp.bool, wp.uint8, wp.int8, wp.int32)
PREFIX_MAX_SHARE = 4  # [ours] set_row_prefix steps a prefix on its own only when it is at most 1/4 of the row
INT32_MAX = 2**31 - 1


def _vector(vtype, code: str, values) -> "wp.types.vector":
    """A Warp vector argument from Python numbers (``struct`` code ``code``), much cheaper than ``vtype(*values)``
    (a fused Adam step passes 12)."""
    return vtype.from_buffer_copy(struct.pack(f"{len(values)}{code}", *values))


def _scalar_type(dtype):
    return getattr(dtype, "_wp_scalar_type_", dtype)


def flat_f32(a: wp.array) -> wp.array:
    """Zero-copy 1D float32 view (``numel`` floats) of a contiguous float32-based Warp array."""
    if _scalar_type(a.dtype) is not wp.float32:
        raise TypeError(f"expected a float32-based array, got dtype {a.dtype.__name__}")
    if not a.is_contiguous:
        raise ValueError("array must be contiguous")
    return flat_float_view(a)


def _np_shape(a: wp.array) -> tuple:
    """Shape of ``a.numpy()`` without the readback (vector/matrix dtypes add trailing dimensions)."""
    return tuple(a.shape) + tuple(getattr(a.dtype, "_shape_", ()))


@dataclass
class _Group:
    name: str
    param: wp.array
    flat: wp.array  # float32 view of param
    m: wp.array  # flat float32
    v: wp.array  # flat float32
    lr: float
    step: int
    per_gaussian: bool
    lr_scale: wp.array | None = None  # [row] per-position learning-rate factors, or None
    active: int | None = None  # floats stepped at the start of every row (None: the whole row); see set_row_prefix

    @property
    def device(self):
        return self.param.device

    @property
    def rows(self) -> int:
        return self.param.shape[0]

    @property
    def row(self) -> int:
        """floats per row (first-dimension index)."""
        return math.prod(self.param.shape[1:]) * wp.types.type_size(self.param.dtype)

    def rebind(self, param, m, v):
        self.param, self.flat, self.m, self.v = param, flat_f32(param), m, v


class Adam:
    """Adam over named groups; see the module docstring for the semantics."""

    def __init__(self, betas=(0.9, 0.999), eps: float = 1e-15):
        init_warp()
        self.beta1, self.beta2 = float(betas[0]), float(betas[1])
        self.eps = float(eps)
        self.groups: dict[str, _Group] = {}
        self.launches = 0  # Adam-step kernel launches so far (tests and profiling)
        # one launch for all groups (kernels/adam.py adam_step_groups; the same bits as a launch per group). None:
        # on CUDA, where the step is bound by host time; the CPU's kernels are the cost, and one launch per group
        # split over the cores is faster there
        self.fused: bool | None = None
        self._group_tables: dict = {}  # device alias -> the fused step's group tables

    # ------------------------------------------------------------------ groups
    def add_group(self, name: str, param: wp.array, lr: float, per_gaussian: bool = True,
                  row_lr_scale=None) -> None:  # fmt: skip
        """Register ``param`` (updated in place). ``per_gaussian=False`` (an env map, a global) keeps the group out
        of ``compact``/``extend``. ``row_lr_scale`` (one factor per float of a row) gives positions within a row
        their own learning rate: ``lr * row_lr_scale[j]``."""
        if name in self.groups:
            raise ValueError(f"group {name!r} already exists")
        flat = flat_f32(param)
        n = flat.shape[0]
        dev = param.device
        group = _Group(name, param, flat, wp.zeros(n, dtype=float, device=dev), wp.zeros(n, dtype=float, device=dev),
                       float(lr), 0, bool(per_gaussian))  # fmt: skip
        if row_lr_scale is not None:
            scale = np.asarray(row_lr_scale, np.float32).reshape(-1)
            if scale.size != group.row:
                raise ValueError(f"{name}: row_lr_scale has {scale.size} factors, a row has {group.row} floats")
            group.lr_scale = wp.array(scale, dtype=float, device=dev)
        self.groups[name] = group

    @property
    def params(self) -> dict[str, wp.array]:
        return {k: g.param for k, g in self.groups.items()}

    def param(self, name: str) -> wp.array:
        return self.groups[name].param

    def moments(self, name: str) -> tuple[wp.array, wp.array]:
        """(m, v) as flat float32 arrays."""
        g = self.groups[name]
        return g.m, g.v

    def step_count(self, name: str) -> int:
        return self.groups[name].step

    def set_row_prefix(self, name: str, floats: int | None) -> None:
        """Step only the first ``floats`` of every row of group ``name`` (None: the whole row; so is a prefix over
        a quarter of the row, which gives the same result where the rest has no gradient). For the trainer's
        SH array, the bands above the degree in use: they have no gradient and zero moments until the degree
        reaches them, so skipping them gives the same result bit for bit and saves their memory traffic (in
        the bootstrap 45 of the 48 SH floats, three quarters of Adam's work)."""
        g = self.groups[name]
        if floats is not None and not 0 < int(floats) <= g.row:
            raise ValueError(f"{name}: row prefix must be in [1, {g.row}], got {floats}")
        # a prefix over a quarter of the row is stepped as the whole row (the same result): its strided access
        # and index division cost more than the floats saved
        short = floats is not None and int(floats) * PREFIX_MAX_SHARE <= g.row
        g.active = int(floats) if short else None

    def get_lr(self, name: str) -> float:
        return self.groups[name].lr

    def set_lr(self, name: str, lr: float) -> None:
        self.groups[name].lr = float(lr)

    # ------------------------------------------------------------------ step
    def step(self, grads: dict) -> None:
        """One Adam step for every group with a gradient in ``grads`` (name -> Warp array with the parameter's
        number of floats, any float32 dtype/shape; ``None`` or missing = skip)."""
        tok = profiling.begin(next(iter(self.groups.values())).device) if self.groups else None
        self._step(grads)
        profiling.end(tok, "adam")

    def _step(self, grads: dict) -> None:
        stepped = []  # (group, flat gradient), checked before any group advances
        for name, grad in grads.items():
            if name not in self.groups:
                raise KeyError(f"gradient for unknown group {name!r}")
            if grad is None:
                continue
            g = self.groups[name]
            gf = flat_f32(grad)
            if gf.shape[0] != g.flat.shape[0]:
                raise ValueError(f"{name}: gradient has {gf.shape[0]} floats, parameter {g.flat.shape[0]}")
            if grad.device != g.device:
                raise ValueError(f"{name}: gradient on {grad.device}, parameter on {g.device}")
            stepped.append((g, gf))
        for g, _ in stepped:
            g.step += 1
        stepped = [(g, gf) for g, gf in stepped if g.flat.shape[0] > 0]
        if not stepped:
            return
        if self.fuses(stepped[0][0].device):
            for at in range(0, len(stepped), _adam.MAX_GROUPS):
                self._step_fused(stepped[at: at + _adam.MAX_GROUPS])
            return
        for g, gf in stepped:
            step_size, sqrt_bc2 = self._bias_corrected(g)
            row = max(g.row, 1)
            inputs = [Rows(g.flat), Rows(gf), Rows(g.m), Rows(g.v), self.beta1, 1.0 - self.beta1, self.beta2,
                      1.0 - self.beta2, step_size, sqrt_bc2, self.eps, int(g.lr != 0.0),
                      g.lr_scale if g.lr_scale is not None else gf, row, int(g.lr_scale is not None),
                      g.active or row]  # fmt: skip
            # row-aligned ranges: the kernel indexes the learning-rate pattern by the position in the row; a row
            # prefix launches `active` threads per row (split as the whole rows would be: a strided prefix costs
            # more per float, its cache lines are what a thread streams). A group with a pattern (the SH array)
            # is no plain stream: the position costs an integer division per float, so it splits from the
            # compute-bound threshold
            kernel = _adam.adam_step if g.active is None else _adam.adam_step_prefix
            self.launches += launch_rows(kernel, g.flat.shape[0], inputs=inputs, device=g.device, align=row,
                                         memory_bound=g.lr_scale is None, site=g.name,
                                         threads_per_align=g.active)  # fmt: skip

    def fuses(self, device) -> bool:
        """Whether a step on ``device`` launches once for up to MAX_GROUPS groups (else once per group)."""
        return self.fused if self.fused is not None else device.is_cuda

    def _bias_corrected(self, g: _Group) -> tuple[float, float]:
        """(lr / (1 - beta1^t), sqrt(1 - beta2^t)) for the group's step count t, in float64."""
        return g.lr / (1.0 - self.beta1**g.step), math.sqrt(1.0 - self.beta2**g.step)

    def _step_fused(self, stepped: list) -> None:
        """Up to ``MAX_GROUPS`` groups in one ``adam_step_groups`` launch (one thread per float stepped), after
        the launch that writes their table."""
        k = _adam.MAX_GROUPS
        ptrs = {role: [0] * k for role in ("param", "grad", "m", "v", "scale")}
        first, floats, rows, actives, update = ([0] * k for _ in range(5))
        step_sizes, sqrt_bc2s = [0.0] * k, [1.0] * k
        threads = 0
        for i, (g, gf) in enumerate(stepped):
            ptrs["param"][i], ptrs["grad"][i], ptrs["m"][i], ptrs["v"][i] = g.flat.ptr, gf.ptr, g.m.ptr, g.v.ptr
            ptrs["scale"][i] = g.lr_scale.ptr if g.lr_scale is not None else 0
            row = max(g.row, 1)
            first[i], floats[i], rows[i], actives[i] = threads, g.flat.shape[0], row, g.active or 0
            update[i] = int(g.lr != 0.0)
            step_sizes[i], sqrt_bc2s[i] = self._bias_corrected(g)
            threads += g.flat.shape[0] if g.active is None else g.flat.shape[0] // row * g.active
        for i in range(len(stepped), k):
            first[i] = threads
        if threads > INT32_MAX:
            raise ValueError(f"an Adam step of {threads} floats exceeds one launch's {INT32_MAX} threads")
        device = stepped[0][0].device
        tables = self._group_tables.get(device.alias)
        if tables is None:  # [ptr, int, float] group tables, kept per device (stream-ordered: written, then read)
            tables = self._group_tables[device.alias] = [wp.zeros((k, 5), dtype=wp.uint64, device=device),
                                                         wp.zeros((k, 5), dtype=wp.int32, device=device),
                                                         wp.zeros((k, 2), dtype=float, device=device)]  # fmt: skip
        vp, vi, vf = _adam.group_ptrs, _adam.group_ints, _adam.group_floats
        launch(_adam.adam_group_table, dim=_adam.MAX_GROUPS,
               inputs=[*(_vector(vp, "Q", ptrs[r]) for r in ("param", "grad", "m", "v", "scale")),
                       *(_vector(vi, "i", x) for x in (first, floats, rows, actives, update)),
                       _vector(vf, "f", step_sizes), _vector(vf, "f", sqrt_bc2s)],
               outputs=tables, device=device)  # fmt: skip
        launch(_adam.adam_step_groups, dim=threads,
               inputs=[*tables, len(stepped), self.beta1, 1.0 - self.beta1, self.beta2, 1.0 - self.beta2, self.eps],
               device=device)  # fmt: skip
        self.launches += 1

    # ------------------------------------------------------------------ row surgery
    def _flags(self, mask, n: int, device) -> wp.array:
        """int32 0/1 flags [n] on ``device`` from a bool-like Warp array or anything numpy takes."""
        if isinstance(mask, wp.array):
            if mask.dtype not in _MASK_DTYPES:
                raise TypeError(f"mask dtype must be one of bool/uint8/int8/int32, got {mask.dtype.__name__}")
            if mask.ndim != 1 or mask.shape[0] != n:
                raise ValueError(f"mask must be [{n}], got {tuple(mask.shape)}")
            if mask.device != device:
                raise ValueError(f"mask on {mask.device}, parameters on {device}")
            flags = wp.empty(n, dtype=wp.int32, device=device)
            if n > 0:
                launch(_adam.mask_to_flags, dim=n, inputs=[mask], outputs=[flags], device=device)
            return flags
        m = np.asarray(mask)
        if m.shape != (n,):
            raise ValueError(f"mask must be [{n}], got {m.shape}")
        return wp.array(m.astype(bool).astype(np.int32), dtype=wp.int32, device=device)

    def _gaussian_groups(self) -> list[_Group]:
        gs = [g for g in self.groups.values() if g.per_gaussian]
        if gs:
            n, dev = gs[0].rows, gs[0].device
            for g in gs:
                if g.rows != n or g.device != dev:
                    raise ValueError(f"per-Gaussian groups disagree: {gs[0].name} has {n} rows on {dev}, "
                                     f"{g.name} {g.rows} on {g.device}")  # fmt: skip
        return gs

    def reset_moments(self, name: str, rows=None) -> None:
        """Zero m and v of some rows of one group (step count kept). ``rows``: None (all), a bool mask over
        rows (bool/uint8/int8 Warp array, or numpy bool), or row indices (int32 Warp array, or numpy ints)."""
        g = self.groups[name]
        dev, row = g.device, g.row
        if rows is None:
            g.m.zero_()
            g.v.zero_()
            return
        if isinstance(rows, wp.array):
            is_mask = rows.dtype in (wp.bool, wp.uint8, wp.int8)
            if not is_mask and rows.dtype is not wp.int32:
                raise TypeError(f"rows must be a bool mask or int32 indices, got {rows.dtype.__name__}")
        else:
            rows = np.asarray(rows)
            is_mask = rows.dtype == np.bool_
        if is_mask:
            flags = self._flags(rows, g.rows, dev)
            if g.rows * row > 0:
                launch(_adam.zero_rows_flagged, dim=g.rows * row, inputs=[flags, row, g.m, g.v], device=dev)
            return
        if isinstance(rows, wp.array):
            idx = rows
            if idx.device != dev:
                raise ValueError(f"indices on {idx.device}, parameter on {dev}")
        else:
            if rows.size and (rows.min() < 0 or rows.max() >= g.rows):
                raise IndexError(f"row index out of range [0, {g.rows})")
            idx = wp.array(rows.astype(np.int32).reshape(-1), dtype=wp.int32, device=dev)
        if idx.shape[0] * row > 0:
            launch(_adam.zero_rows, dim=idx.shape[0] * row, inputs=[idx, row, g.m, g.v], device=dev)

    def compact(self, keep_mask) -> dict[str, wp.array]:
        """Keep only the rows where ``keep_mask`` [N] is true in every per-Gaussian group (params and moments,
        order preserved). Returns the new parameter arrays (name -> array); one host readback (the count)."""
        gs = self._gaussian_groups()
        if not gs:
            return {}
        n, dev = gs[0].rows, gs[0].device
        flags = self._flags(keep_mask, n, dev)
        offsets = wp.empty(n, dtype=wp.int32, device=dev)
        total = wp.zeros(1, dtype=wp.int32, device=dev)
        if n > 0:
            wp.utils.array_scan(flags, offsets, inclusive=False)
        launch(_adam.count_flags, dim=1, inputs=[flags, offsets], outputs=[total], device=dev)
        k = int(total.numpy()[0])
        kept = wp.empty(k, dtype=wp.int32, device=dev)
        if n > 0:
            launch(_adam.scatter_kept_rows, dim=n, inputs=[flags, offsets], outputs=[kept], device=dev)
        return self._gather_rows(gs, kept)

    def reorder(self, order) -> dict[str, wp.array]:
        """Store every per-Gaussian group's rows (params and moments) in ``order``, a permutation of the rows
        (new row i = old row order[i]): [N] ints on the host (checked), or a device int32 array (trusted, e.g. a
        sort's output). Returns the new parameter arrays (name -> array)."""
        gs = self._gaussian_groups()
        if not gs:
            return {}
        n = gs[0].rows
        if isinstance(order, wp.array):
            if order.dtype != wp.int32 or order.shape != (n,):
                raise ValueError(f"reorder needs [{n}] int32 rows, got {order.dtype.__name__} {tuple(order.shape)}")
            return self._gather_rows(gs, order)
        order = np.asarray(order)
        if order.shape != (n,) or not np.array_equal(np.sort(order), np.arange(n)):
            raise ValueError(f"reorder needs a permutation of the {n} rows")
        return self._gather_rows(gs, wp.array(order.astype(np.int32), dtype=wp.int32, device=gs[0].device))

    def take(self, rows: wp.array) -> dict[str, wp.array]:
        """Keep exactly the rows ``rows`` (a device int32 array of distinct row indices, trusted: e.g. the kept
        rows in storage order, a sort's output) of every per-Gaussian group, params and moments, in that order:
        a prune and a reorder in one copy. Returns the new parameter arrays (name -> array)."""
        gs = self._gaussian_groups()
        if not gs:
            return {}
        if rows.dtype != wp.int32 or rows.ndim != 1 or rows.shape[0] > gs[0].rows:
            raise ValueError(f"take needs at most {gs[0].rows} int32 rows, got {rows.dtype.__name__} "
                             f"{tuple(rows.shape)}")  # fmt: skip
        return self._gather_rows(gs, rows)

    def param_rows(self, name: str, rows: wp.array) -> wp.array:
        """A new array holding the rows ``rows`` (device int32, trusted) of parameter ``name`` (moments untouched):
        the rows that densification copies, without a trip through the host."""
        g = self.groups[name]
        k = rows.shape[0]
        p = empty((k,) + tuple(g.param.shape[1:]), g.param.dtype, g.device)
        pf = flat_f32(p)
        if pf.shape[0] > 0:
            launch(_adam.gather_rows, dim=pf.shape[0], inputs=[rows, g.row, g.flat], outputs=[pf], device=g.device)
        return p

    @staticmethod
    def _gather_rows(gs: list[_Group], kept: wp.array) -> dict[str, wp.array]:
        """The rows ``kept`` (device int32 row indices) of the groups ``gs``, params and moments, rebound."""
        dev, k = kept.device, kept.shape[0]
        out = {}
        for g in gs:
            p = empty((k,) + tuple(g.param.shape[1:]), g.param.dtype, dev)
            pf = flat_f32(p)
            m = empty(pf.shape[0], float, dev)
            v = empty(pf.shape[0], float, dev)
            if pf.shape[0] > 0:
                launch(_adam.gather_rows3, dim=pf.shape[0], inputs=[kept, g.row, g.flat, g.m, g.v],
                       outputs=[pf, m, v], device=dev)  # fmt: skip
            g.rebind(p, m, v)
            out[g.name] = p
        return out

    def extend(self, name: str, new_rows: wp.array) -> wp.array:
        """Append ``new_rows`` (same dtype and trailing shape) to a per-Gaussian group; their moments start at
        zero. Returns the new parameter array. Prefer :meth:`extend_all`, which keeps all groups the same size."""
        g = self.groups[name]
        if not g.per_gaussian:
            raise ValueError(f"group {name!r} is not per-Gaussian")
        if new_rows.dtype != g.param.dtype or tuple(new_rows.shape[1:]) != tuple(g.param.shape[1:]):
            raise ValueError(f"{name}: new rows {new_rows.dtype.__name__} {tuple(new_rows.shape)} do not match "
                             f"{g.param.dtype.__name__} {tuple(g.param.shape)}")  # fmt: skip
        if new_rows.device != g.device:
            raise ValueError(f"{name}: new rows on {new_rows.device}, parameter on {g.device}")
        dev = g.device
        n_old = g.flat.shape[0]
        src = flat_f32(new_rows)
        p = empty((g.rows + new_rows.shape[0],) + tuple(g.param.shape[1:]), g.param.dtype, dev)
        pf = flat_f32(p)
        m = wp.zeros(pf.shape[0], dtype=float, device=dev)
        v = wp.zeros(pf.shape[0], dtype=float, device=dev)
        if n_old > 0:
            wp.copy(pf, g.flat, 0, 0, n_old)
            wp.copy(m, g.m, 0, 0, n_old)
            wp.copy(v, g.v, 0, 0, n_old)
        if src.shape[0] > 0:
            wp.copy(pf, src, n_old, 0, src.shape[0])
        g.rebind(p, m, v)
        return p

    def extend_all(self, new_rows: dict) -> dict[str, wp.array]:
        """:meth:`extend` every per-Gaussian group (``new_rows`` must name exactly those, with equal row counts)."""
        gs = self._gaussian_groups()
        names = {g.name for g in gs}
        if set(new_rows) != names:
            raise ValueError(f"extend_all needs rows for exactly the per-Gaussian groups {sorted(names)}, "
                             f"got {sorted(new_rows)}")  # fmt: skip
        counts = {k: a.shape[0] for k, a in new_rows.items()}
        if len(set(counts.values())) > 1:
            raise ValueError(f"row counts differ: {counts}")
        return {g.name: self.extend(g.name, new_rows[g.name]) for g in gs}

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self, on_device: bool = False) -> dict:
        """Everything as numpy/Python values: hyper-parameters and, per group, param, exp_avg, exp_avg_sq (shaped
        like ``param.numpy()``), step, lr, per_gaussian. ``on_device``: the arrays are device-side clones
        instead (no host copy; :meth:`load_state_dict` takes either)."""
        groups = {}
        for k, g in self.groups.items():
            if on_device:
                p, m, v = wp.clone(g.param), wp.clone(g.m), wp.clone(g.v)
            else:
                p = g.param.numpy().copy()  # state_dict is for checkpoints: one readback per array
                m, v = g.m.numpy().reshape(p.shape).copy(), g.v.numpy().reshape(p.shape).copy()
            groups[k] = dict(param=p, exp_avg=m, exp_avg_sq=v, step=int(g.step), lr=float(g.lr),
                             per_gaussian=bool(g.per_gaussian))  # fmt: skip
        return dict(betas=(self.beta1, self.beta2), eps=self.eps, groups=groups)

    def load_state_dict(self, state: dict) -> dict[str, wp.array]:
        """Restore a :meth:`state_dict`. Every group must already exist (it gives dtype and device) and the group
        sets must match. A stored parameter of the current shape is copied into the existing array (aliases kept);
        another size gets a new array. Returns the parameter arrays (name -> array)."""
        sg = state["groups"]
        if set(sg) != set(self.groups):
            raise KeyError(f"state groups {sorted(sg)} != optimizer groups {sorted(self.groups)}")
        self.beta1, self.beta2 = (float(b) for b in state["betas"])
        self.eps = float(state["eps"])
        for k, s in sg.items():
            g = self.groups[k]
            s = {key: (val.numpy() if isinstance(val, wp.array) else val) for key, val in s.items()}
            p_np = np.ascontiguousarray(s["param"], dtype=np.float32)
            if p_np.shape == _np_shape(g.param):
                p = g.param
                p.assign(wp.array(p_np, dtype=g.param.dtype, device=g.device))
            else:
                p = wp.array(p_np, dtype=g.param.dtype, device=g.device)
            numel = p_np.size
            m = wp.array(np.ascontiguousarray(s["exp_avg"], dtype=np.float32).reshape(numel), dtype=float,
                         device=g.device)  # fmt: skip
            v = wp.array(np.ascontiguousarray(s["exp_avg_sq"], dtype=np.float32).reshape(numel), dtype=float,
                         device=g.device)  # fmt: skip
            g.rebind(p, m, v)
            g.step, g.lr, g.per_gaussian = int(s["step"]), float(s["lr"]), bool(s["per_gaussian"])
        return self.params


def expon_lr(step: int, lr_init: float, lr_final: float, max_steps: int, delay_steps: int = 0,
             delay_mult: float = 1.0) -> float:  # fmt: skip
    """3DGS's ``get_expon_lr_func``: log-linear from ``lr_init`` (step 0) to ``lr_final`` (``max_steps``), then
    constant; with ``delay_steps > 0`` scaled by ``delay_mult + (1 - delay_mult) sin(pi/2 clip(step/delay, 0, 1))``.
    0 for a negative step or when both rates are 0. (Positions: ``1.6e-4 * extent -> 1.6e-6 * extent`` over
    30000 steps.)"""
    if step < 0 or (lr_init == 0.0 and lr_final == 0.0):
        return 0.0
    if delay_steps > 0:
        delay = delay_mult + (1.0 - delay_mult) * math.sin(0.5 * math.pi * min(max(step / delay_steps, 0.0), 1.0))
    else:
        delay = 1.0
    t = min(max(step / max_steps, 0.0), 1.0) if max_steps > 0 else 1.0
    return delay * math.exp(math.log(lr_init) * (1.0 - t) + math.log(lr_final) * t)
