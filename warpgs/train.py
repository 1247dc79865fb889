"""The training state machine.

Phases and their transitions (all in :meth:`Trainer._advance_phase`; constants in :mod:`warpgs.config`)::

    BOOTSTRAP  --(it > bootstrap_until; reflection on/auto)------------------> DISCOVERY
    BOOTSTRAP  --(it > bootstrap_until; reflection off)----------------------> REFINEMENT
    DISCOVERY  --(r>0.1 count stalled for termination_window, or it > propagation_until)--> REFINEMENT
                 (auto: diffuse_window iterations into discovery, rendered strength > 0.5 on < 1 % of the
                  foreground of sample training views, or no Gaussian with r > 0.1 at all, and at the end no
                  Gaussian with r > 0.1 -> the scene is diffuse: drop the env map, plain 3DGS on)
    REFINEMENT --(it > total)------------------------------------------------> DONE

* BOOTSTRAP: view-independent: SH degree 0, colour-only render, no env map, refl frozen at its init value.
* DISCOVERY: deferred render; refl, env map and normals train. Every ``propagation_every`` iterations a
  normal-propagation step (opacity >= 0.9, refl >= 1e-3, two longest axes x1.5 for refl >= 0.02, colour
  sabotage for refl <= 0.05, opacity lr 0 for 200 iterations), never on an opacity-reset iteration.
* REFINEMENT: one more SH band every ``sh_up_every`` iterations; densification continues to ``densify_until``.

Densification (clone/split/prune, 3DGS) and the opacity reset run in every phase until ``densify_until``.
"""

from __future__ import annotations

import enum
import math
import os

import numpy as np
import warp as wp

from . import checkpoint as ckpt
from .config import TrainConfig
from .dataset import Dataset
from .envmap import EnvMap
from .initialize import points_init, random_init
from .losses import image_loss, psnr
from .model import PARAM_NAMES, SH_C0, Gaussians, logit
from .optim import Adam, expon_lr
from .rasterize import accumulate_densify_stats
from .render import render
from .kernels import order as _order
from .kernels import robust as _robust
from .kernels import scope as _scope
from .kernels.reuse import launch
from .kernels.sh import num_sh_coeffs


class TrainingDiverged(RuntimeError):
    """Non-finite values kept coming back after rollbacks with lower learning rates."""


class Phase(str, enum.Enum):
    BOOTSTRAP = "bootstrap"
    DISCOVERY = "discovery"
    REFINEMENT = "refinement"
    DONE = "done"


def _quat_to_rotmat_np(q: np.ndarray) -> np.ndarray:
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], 1)  # fmt: skip


class Trainer:
    def __init__(self, dataset: Dataset, cfg: TrainConfig, device, log=None, init_params: dict | None = None,
                 init_envmap: EnvMap | None = None):
        self.data = dataset
        self.cfg = cfg
        self.device = wp.get_device(device)
        self.log = log or (lambda record: None)
        self.extent = dataset.scene_extent
        self.rng = np.random.default_rng(cfg.seed)
        self.iteration = 0  # iterations completed
        self.phase = Phase.BOOTSTRAP
        self.phase_history = [dict(phase=Phase.BOOTSTRAP.value, start=1)]
        self.reflection_active = cfg.reflection.mode != "off"
        self.sh_degree = 0
        self.refinement_start = None
        self.best_reflective = 0
        self.best_reflective_at = 0
        self.opacity_frozen_until = 0
        self.train_seconds = 0.0
        self.view_order = np.zeros(0, np.int64)
        self.view_pos = 0
        self.last_loss = float("nan")
        self.last_psnr = float("nan")
        self.lr_scale: dict[str, float] = {}  # NaN-safety learning-rate factors per group
        self.decay_end = None  # set when a run is extended past its schedule: where the decays ended
        if init_params is not None:  # e.g. a PLY: SH bands beyond its degree start at zero
            k = (cfg.sh_degree + 1) ** 2
            sh = np.zeros((len(init_params["means"]), k, 3), np.float32)
            k_in = min(k, init_params["sh"].shape[1])
            sh[:, :k_in] = init_params["sh"][:, :k_in]
            self.gaussians = Gaussians.from_numpy(dict(init_params, sh=sh), device=self.device)
        elif dataset.points is not None and len(dataset.points) > 0:
            colors = dataset.point_colors if dataset.point_colors is not None else np.full_like(dataset.points, 0.5)
            self.gaussians = points_init(dataset.points, colors, cfg, self.device)
        else:
            self.gaussians = random_init(cfg, self.extent, self.rng, self.device)
        init_kind = "params" if init_params is not None else ("points" if dataset.points is not None
                                                                 and len(dataset.points) > 0 else "random")
        self.log(dict(event="init", source=init_kind, gaussians=self.gaussians.count))
        self.envmap = None
        if self.reflection_active and init_envmap is not None:  # e.g. a PLY's
            self.envmap = EnvMap(wp.clone(init_envmap.raw, device=self.device), init_envmap.activation)
        elif self.reflection_active:
            self.envmap = EnvMap.random(cfg.reflection.envmap_resolution, seed=cfg.seed, device=self.device,
                                        activation=cfg.reflection.envmap_activation)  # fmt: skip
        self._build_optimizer()
        self._store_in_spatial_order(self.gaussians.means.numpy())
        self._reset_stats()

    # ------------------------------------------------------------------ setup
    def _build_optimizer(self):
        lr = self.cfg.lr
        g = self.gaussians
        k = g.sh.shape[1]
        self.opt = Adam()
        self.opt.add_group("means", g.means, lr.position_init * self.extent)
        self.opt.add_group("quats", g.quats, lr.rotation)
        self.opt.add_group("log_scales", g.log_scales, lr.scaling)
        self.opt.add_group("opacity_logits", g.opacity_logits, lr.opacity)
        # one SH array: DC at the group's lr, the higher bands at 1/20 of it ([ref] f_dc vs f_rest)
        sh_scale = np.full((k, 3), lr.sh_rest / lr.sh_dc, np.float32)
        sh_scale[0] = 1.0
        self.opt.add_group("sh", g.sh, lr.sh_dc, row_lr_scale=sh_scale.reshape(-1))
        self.opt.add_group("refl_logits", g.refl_logits, lr.refl)
        if self.envmap is not None:
            self.opt.add_group("envmap", self.envmap.raw, lr.envmap, per_gaussian=False)

    def _rebind(self, params: dict):
        for name, arr in params.items():
            if name in PARAM_NAMES:
                setattr(self.gaussians, name, arr)

    def _store_in_spatial_order(self, means: np.ndarray):
        """Move every Gaussian's rows (parameters and Adam moments) into Morton order of the means
        (``cfg.densify.spatial_order``, kernels/order.py): a storage change only, nothing renders differently.
        ``means``: a host copy giving the bounding box (rows added since clamp to its faces)."""
        n = self.gaussians.count
        if not self.cfg.densify.spatial_order or n < 2:
            return
        finite = means[np.isfinite(means).all(axis=1)]
        if len(finite) == 0:
            return
        lo = finite.min(axis=0).astype(np.float64)
        scale = 1.0 / np.maximum(finite.max(axis=0) - lo, 1e-12)
        codes = wp.empty(2 * n, dtype=wp.int32, device=self.device)  # radix sort: second half is scratch
        rows = wp.empty(2 * n, dtype=wp.int32, device=self.device)
        launch(_order.morton_codes, dim=n, inputs=[self.gaussians.means, wp.vec3(*lo), wp.vec3(*scale)],
               outputs=[codes, rows], device=self.device)  # fmt: skip
        wp.utils.radix_sort_pairs(codes, rows, n)
        self._rebind(self.opt.reorder(rows[:n]))

    def _reset_stats(self):
        n = self.gaussians.count
        self.grad2d_sum = wp.zeros(n, dtype=float, device=self.device)
        self.visible_count = wp.zeros(n, dtype=wp.int32, device=self.device)
        self.max_radius = wp.zeros(n, dtype=float, device=self.device)

    # ------------------------------------------------------------------ schedule
    @property
    def schedule(self):
        return self.cfg.schedule

    def render_mode(self) -> str:
        if self.phase == Phase.BOOTSTRAP or not self.reflection_active:
            return "color"
        return self.cfg.reflection.render_mode

    def render_view(self, camera, mode: str):
        """Render the current model from ``camera`` in ``mode`` with the run's render settings."""
        return render(self.gaussians, camera, self.envmap if mode != "color" else None, mode=mode,
                      sh_degree=self.sh_degree, background=self.data.background,
                      deferred_blend=self.cfg.reflection.deferred_blend, eps2d=self.cfg.raster.eps2d)  # fmt: skip

    def _densify_interval(self, it: int) -> int:
        s = self.schedule
        if self.phase == Phase.DISCOVERY:
            return s.densify_every_during_propagation
        return s.densify_every

    def _is_opacity_reset(self, it: int) -> bool:
        s = self.schedule
        if it >= s.densify_until:
            return False
        white = bool(np.all(self.data.background >= 0.999))
        return it % s.opacity_reset_every == 0 or (white and s.opacity_reset_white_bg_at > 0
                                                    and it == s.opacity_reset_white_bg_at)  # fmt: skip

    def _advance_phase(self, it: int):
        """Phase transitions at the start of iteration ``it`` (1-based)."""
        s, rc = self.schedule, self.cfg.reflection
        if self.phase == Phase.BOOTSTRAP and it > s.bootstrap_until:
            self._enter(Phase.DISCOVERY if self.reflection_active else Phase.REFINEMENT, it)
        elif self.phase == Phase.DISCOVERY:
            stalled = rc.termination == "adaptive" and it - self.best_reflective_at > s.termination_window
            # (auto's diffuse check runs in _events, before that iteration's opacity reset or propagation)
            if stalled or it > s.propagation_until:
                if rc.mode == "auto" and self.count_reflective() == 0:
                    self._drop_reflection(it)
                self._enter(Phase.REFINEMENT, it, reason="stalled" if stalled else "propagation_until")
        if self.phase == Phase.REFINEMENT:
            steps = (it - self.refinement_start) // s.sh_up_every
            self.sh_degree = min(self.cfg.sh_degree, steps)
        if it > s.total:
            self._enter(Phase.DONE, it)

    def continue_refinement(self):
        """Trained parameters (``init_params``, e.g. a PLY) go on in refinement from the first iteration with every
        SH band of ``cfg.sh_degree`` in use (:func:`warpgs.continuation.continuation_config` gives the config:
        end-of-schedule learning rates, no densification, no opacity reset)."""
        self.phase = Phase.REFINEMENT
        self.phase_history = [dict(phase=Phase.REFINEMENT.value, start=1, reason="continuation")]
        self.refinement_start = 1 - self.cfg.sh_degree * self.schedule.sh_up_every  # every band already trained
        self.sh_degree = self.cfg.sh_degree
        self.log(dict(event="phase", phase=Phase.REFINEMENT.value, iteration=1, reason="continuation"))

    def extend_schedule(self, total: int):
        """Run on to ``total`` iterations: the phases stay where the schedule put them, the refinement goes on
        at the learning rates the schedule ends with."""
        if self.decay_end is None:
            self.decay_end = self.schedule.total
        self.cfg.schedule.total = int(total)
        if self.phase == Phase.DONE:
            self.phase = Phase.REFINEMENT
        self.log(dict(event="extend", iteration=self.iteration, total=int(total), decay_end=self.decay_end))

    def _enter(self, phase: Phase, it: int, **info):
        if phase == self.phase:
            return
        self.phase = phase
        if phase == Phase.REFINEMENT:
            self.refinement_start = it
            self._refine_envmap(it)
        if phase == Phase.DISCOVERY:
            self.best_reflective_at = it
        self.phase_history.append(dict(phase=phase.value, start=it, **info))
        self.log(dict(event="phase", phase=phase.value, iteration=it, **info))

    def _refine_envmap(self, it: int):
        """Coarse-to-fine env map: discovery learns a small map (few texels: each gets many gradient samples, so
        reflections appear early); refinement continues on it resampled to ``envmap_refine_resolution``."""
        target = self.cfg.reflection.envmap_refine_resolution
        if self.envmap is None or not target or target <= self.envmap.resolution:
            return
        old = self.envmap.resolution
        self.envmap = self.envmap.resampled(int(target))
        del self.opt.groups["envmap"]
        self.opt.add_group("envmap", self.envmap.raw, self.cfg.lr.envmap, per_gaussian=False)
        self.log(dict(event="envmap_refined", iteration=it, resolution=[old, int(target)]))

    def _drop_reflection(self, it: int):
        """``--reflection auto`` found no reflective Gaussian: plain 3DGS from here on (no env map, no deferred
        pass, no refl gradient)."""
        self.reflection_active = False
        self.envmap = None
        del self.opt.groups["envmap"]
        rc = self.cfg.reflection
        self.log(dict(event="reflection_off", iteration=it, reason=f"no visible reflection (rendered strength > "
                      f"{rc.diffuse_pixel_strength} on < {rc.diffuse_min_pixel_fraction:.1%} of the foreground) or "
                      f"no Gaussian with r > {rc.reflective_threshold}: the scene is diffuse"))  # fmt: skip

    def _is_propagation(self, it: int) -> bool:
        """A normal-propagation step ends discovery iteration ``it`` (never on an opacity reset's iteration)."""
        s = self.schedule
        return it % s.propagation_every == 0 and it < s.propagation_until and not self._is_opacity_reset(it)

    def _disturbs(self, it: int) -> bool:
        """An opacity reset or a normal propagation ends iteration ``it`` (both rewrite opacities)."""
        return self._is_opacity_reset(it) or self._is_propagation(it)

    def diffuse_check_iteration(self) -> int:
        """auto: the iteration whose end (before its own events) the diffuse check sees: the first one at least
        ``diffuse_window`` into discovery that an opacity reset or propagation ends, i.e. the most settled state
        of that cycle. A check just after an opacity reset sees every opacity <= 0.01, hence almost no pixel of
        rendered strength above the threshold, and calls any scene diffuse: in the synthetic preset the window
        (then 3000) ended exactly on the reset at 6000, which is how reflection was dropped on the reflective
        scene (800x800 on an H100)."""
        s = self.schedule
        base = self._discovery_start() + s.diffuse_window - 1
        cached = getattr(self, "_diffuse_check_cache", None)
        if cached is None or cached[0] != base:
            at = next((c for c in range(base, s.propagation_until + 1) if self._disturbs(c)), base)
            self._diffuse_check_cache = cached = (base, at)
        return cached[1]

    def _discovery_start(self) -> int:
        return next((p["start"] for p in self.phase_history if p["phase"] == Phase.DISCOVERY.value), -1)

    def foreground_strengths(self, views) -> np.ndarray:
        """Rendered reflection strength of every foreground pixel (alpha > 0.5) of ``views`` (deferred mode)."""
        out = []
        for v in views:
            m = self.render_view(v.camera, "deferred").maps()
            out.append(m["strength"][m["alpha"] > 0.5])
        return np.concatenate(out) if out else np.zeros(0, np.float32)

    def reflective_pixel_fraction(self) -> float:
        """Share of foreground pixels of a fixed sample of training views whose rendered reflection strength
        exceeds ``reflection.diffuse_pixel_strength``."""
        views = self.data.train[:: max(1, len(self.data.train) // self.cfg.eval_views)][: self.cfg.eval_views]
        s = self.foreground_strengths(views)
        return float((s > self.cfg.reflection.diffuse_pixel_strength).sum()) / max(s.size, 1)

    def _looks_diffuse(self, it: int) -> bool:
        if self.best_reflective == 0:  # no Gaussian above the threshold at all: nothing to render
            return True
        frac = self.reflective_pixel_fraction()
        self.log(dict(event="diffuse_check", iteration=it, reflective_pixel_fraction=frac,
                      min_fraction=self.cfg.reflection.diffuse_min_pixel_fraction))  # fmt: skip
        return frac < self.cfg.reflection.diffuse_min_pixel_fraction

    def count_reflective(self) -> int:
        thr = logit(self.cfg.reflection.reflective_threshold)
        return int((self.gaussians.refl_logits.numpy() > thr).sum())

    # ------------------------------------------------------------------ one iteration
    def _next_view(self):
        if self.view_pos >= len(self.view_order):
            self.view_order = self.rng.permutation(len(self.data.train))
            self.view_pos = 0
        v = self.data.train[int(self.view_order[self.view_pos])]
        self.view_pos += 1
        return v

    def _base_lrs(self, it: int) -> dict:
        lr = self.cfg.lr
        return dict(
            means=expon_lr(it, lr.position_init * self.extent, lr.position_final * self.extent, lr.position_max_steps),
            quats=self._refinement_lr(it, lr.rotation, lr.rotation_final), log_scales=lr.scaling, sh=lr.sh_dc,
            refl_logits=lr.refl, envmap=self._refinement_lr(it, lr.envmap, lr.envmap_final),
            opacity_logits=0.0 if it <= self.opacity_frozen_until else lr.opacity,
        )  # fmt: skip

    def _refinement_lr(self, it: int, start: float, final: float | None) -> float:
        """``start`` until refinement begins, then log-linear to ``final`` at the last iteration (None: constant)."""
        if final is None or self.refinement_start is None:
            return start
        span = max(1, (self.decay_end or self.schedule.total) - self.refinement_start)
        return expon_lr(it - self.refinement_start, start, final, span)

    def _update_lrs(self, it: int):
        for name, base in self._base_lrs(it).items():
            if name in self.opt.groups:
                self.opt.set_lr(name, base * self.lr_scale.get(name, 1.0))

    # ------------------------------------------------------------------ NaN safety
    def nonfinite(self) -> list[str]:
        """Names of what went non-finite: "loss" and/or parameter groups. One flag per group and one for the
        loss values, set on the device, then a single readback (the one sync)."""
        names = list(self.opt.groups)
        flags = wp.zeros(len(names) + 1, dtype=wp.int32, device=self.device)
        vals = getattr(self, "_last_values", None)
        for slot, arr in enumerate([self.opt.groups[n].flat for n in names] + [vals]):
            if arr is not None and arr.shape[0] > 0:
                launch(_robust.flag_nonfinite, dim=arr.shape[0], inputs=[arr, slot], outputs=[flags],
                       device=self.device, site=slot)  # fmt: skip
        f = flags.numpy()
        return (["loss"] if f[-1] else []) + [n for n, x in zip(names, f) if x]

    def snapshot(self):
        """Remember the current state as the last good one, as clones on the training device (a host copy of
        every parameter and moment each snapshot costs ~40 ms at 100k Gaussians on an H100, measured)."""
        self._good = self.state(on_device=True)
        self._good_iteration = self.iteration

    def rollback(self, bad: list[str]):
        """Return to the last good state with the offending groups' learning rates lowered; give up (raise
        :class:`TrainingDiverged`) after ``max_rollbacks`` rollbacks to the same state."""
        rb = self.cfg.robustness
        failed_at = self.iteration
        self.rollbacks = getattr(self, "rollbacks", 0) + 1
        if self.rollbacks > rb.max_rollbacks:
            raise TrainingDiverged(f"training diverged: non-finite {', '.join(bad)} at iteration {failed_at} after "
                                   f"{rb.max_rollbacks} rollbacks to iteration {self._good_iteration} with lower "
                                   "learning rates; last good checkpoint kept")  # fmt: skip
        groups = [b for b in bad if b in self.opt.groups] or list(self.opt.groups)
        scale = dict(self.lr_scale)
        for g in groups:
            scale[g] = scale.get(g, 1.0) * rb.lr_backoff
        meta, arrays = self._good
        self.load_state(meta, arrays, source="last good state")
        self.lr_scale = scale
        self._last_values = None
        self.log(dict(event="rollback", iteration=failed_at, to=self._good_iteration, nonfinite=bad,
                      lowered={g: scale[g] for g in groups}, attempt=self.rollbacks))  # fmt: skip

    def passed_snapshot(self):
        """Called when a new good state is reached: the rollback counter starts again."""
        self.rollbacks = 0

    def step(self):
        it = self.iteration + 1
        self._advance_phase(it)
        if self.phase == Phase.DONE:
            return
        self._update_lrs(it)
        view = self._next_view()
        mode = self.render_mode()
        r = self.render_view(view.camera, mode)
        values, v_image = image_loss(r.image, view.image_on(self.device), lam=self.cfg.loss.ssim_weight, sync=False)
        densifying = it < self.schedule.densify_until  # (the statistic is read only while densifying)
        grads = r.backward(v_image, envmap_grad=mode != "color",
                           stat_normals=self.cfg.densify.grad_channels == "color_normal",
                           statistic=densifying and self.cfg.densify.grad_channels != "all")  # fmt: skip
        step_grads = {name: getattr(grads, name) for name in PARAM_NAMES}
        if mode == "color":
            step_grads["refl_logits"] = None  # bootstrap / diffuse: refl frozen, costs nothing
        else:
            step_grads["envmap"] = grads.envmap
            if self.cfg.scope.center is not None:
                self._scope_penalty(grads.refl_logits)
        # SH bands above the degree in use have no gradient yet: Adam skips them (bit-identical, see optim)
        self.opt.set_row_prefix("sh", 3 * num_sh_coeffs(self.sh_degree))
        self.opt.step(step_grads)
        if densifying:
            stat = grads.means2d if self.cfg.densify.grad_channels == "all" else grads.means2d_color
            accumulate_densify_stats(stat, r.raster, self.grad2d_sum, self.visible_count,
                                     self.max_radius)  # fmt: skip
        self._events(it)
        self.iteration = it
        self._last_values = values

    def _events(self, it: int):
        s = self.schedule
        densifying = it < s.densify_until
        if densifying and it > s.densify_from and it % self._densify_interval(it) == 0:
            self.densify_and_prune(it, use_screen_size=self.cfg.densify.screen_size_prune and it > s.bootstrap_until)
        if (self.phase == Phase.DISCOVERY and self.cfg.reflection.mode == "auto"
                and it == self.diffuse_check_iteration() and self._looks_diffuse(it)):  # fmt: skip
            self._drop_reflection(it + 1)
            self._enter(Phase.REFINEMENT, it + 1, reason="no_reflection")
        if self._is_opacity_reset(it):  # (none from densify_until on)
            self.opacity_reset(it)
        if self.phase == Phase.DISCOVERY:
            if self._is_propagation(it):
                self.normal_propagation(it)
            if it % s.termination_check_every == 0:
                count = self.count_reflective()
                if count > self.best_reflective:
                    if self.best_reflective == 0:
                        self.log(dict(event="first_reflective", iteration=it, count=count))
                    self.best_reflective, self.best_reflective_at = count, it

    def _scope_penalty(self, v_refl_logits):
        """[ref] 0.4 * mean(sigmoid(refl)) over Gaussians outside the sphere domain (kernels/scope.py)."""
        sc = self.cfg.scope
        n = self.gaussians.count
        if n == 0:
            return
        c = wp.vec3(*[float(x) for x in sc.center])
        count = wp.zeros(1, dtype=wp.int32, device=self.device)
        launch(_scope.count_outside, dim=n, inputs=[self.gaussians.means, c, sc.radius**2], outputs=[count],
               device=self.device)  # fmt: skip
        launch(_scope.add_outside_refl_penalty, dim=n,
               inputs=[self.gaussians.means, c, sc.radius**2, self.gaussians.refl_logits, sc.refl_penalty, count],
               outputs=[v_refl_logits], device=self.device)  # fmt: skip

    def _inside_scope(self, means: np.ndarray) -> np.ndarray:
        """Gaussians the propagation steps may touch: all, or those inside the sphere domain."""
        sc = self.cfg.scope
        if sc.center is None:
            return np.ones(len(means), bool)
        return ((means - np.asarray(sc.center, np.float64)) ** 2).sum(1) <= sc.radius**2

    # ------------------------------------------------------------------ periodic operations
    def _params_np(self) -> dict:
        return self.gaussians.to_numpy()

    def _assign(self, name: str, value: np.ndarray):
        arr = getattr(self.gaussians, name)
        arr.assign(wp.array(np.ascontiguousarray(value, np.float32), dtype=arr.dtype, device=self.device))

    def opacity_reset(self, it: int):
        """[3dgs]/[ref] opacity <= 0.01 for all (moments zeroed), refl floored at 1e-3."""
        p = self._params_np()
        self._assign("opacity_logits", np.minimum(p["opacity_logits"], logit(0.01)))
        self.opt.reset_moments("opacity_logits")
        inside = self._inside_scope(p["means"])
        floor = np.where(inside, np.maximum(p["refl_logits"], logit(self.cfg.reflection.refl_floor)), p["refl_logits"])
        self._assign("refl_logits", floor)
        self.log(dict(event="opacity_reset", iteration=it))

    def normal_propagation(self, it: int):
        rc = self.cfg.reflection
        p = self._params_np()
        refl = 1.0 / (1.0 + np.exp(-p["refl_logits"].astype(np.float64)))
        inside = self._inside_scope(p["means"])  # the sphere domain: outside Gaussians are left alone ([ref])
        self._assign("opacity_logits", np.where(inside, np.maximum(p["opacity_logits"], logit(rc.propagation_opacity)),
                                                p["opacity_logits"]))  # fmt: skip
        self.opt.reset_moments("opacity_logits")
        self._assign("refl_logits", np.where(inside, np.maximum(p["refl_logits"], logit(rc.refl_floor)),
                                             p["refl_logits"]))  # fmt: skip
        ls = p["log_scales"].copy()
        enlarge = inside & (refl >= rc.enlarge_min_refl)
        keep_axis = np.argmin(ls, axis=1)
        bump = np.full(ls.shape, math.log(rc.enlarge_factor))
        bump[np.arange(len(ls)), keep_axis] = 0.0
        ls[enlarge] += bump[enlarge]
        self._assign("log_scales", ls)
        sh = p["sh"].copy()
        if rc.sabotage_mode == "paper":
            victims = inside & (refl <= rc.paper_sabotage_max_refl)
            noise = self.rng.uniform(-rc.paper_sabotage_fraction, rc.paper_sabotage_fraction, (len(sh), 3)) / SH_C0
        else:
            victims = inside & (refl <= rc.sabotage_max_refl)
            noise = self.rng.uniform(-rc.sabotage_noise, rc.sabotage_noise, (len(sh), 3))
        sh[victims, 0] += noise[victims]
        self._assign("sh", sh)
        self.opacity_frozen_until = it + self.schedule.opacity_lr0_iterations
        self.log(dict(event="propagation", iteration=it, enlarged=int(enlarge.sum()), sabotaged=int(victims.sum())))

    def densify_and_prune(self, it: int, use_screen_size: bool):
        d = self.cfg.densify
        n = self.gaussians.count
        count = self.visible_count.numpy()
        grads = np.where(count > 0, self.grad2d_sum.numpy() / np.maximum(count, 1), 0.0)
        p = self._params_np()
        scales = np.exp(p["log_scales"].astype(np.float64))
        max_scale = scales.max(1)
        big = grads >= d.grad_threshold
        dense_limit = d.percent_dense * self.extent
        clone = big & (max_scale <= dense_limit)
        split = big & (max_scale > dense_limit)
        room = max(0, d.max_gaussians - n)
        # growth cap: keep the candidates with the largest gradients
        want = clone.sum() + split.sum() * (d.split_count - 1)
        if want > room:
            order = np.argsort(-grads, kind="stable")
            budget = room
            keep_c = np.zeros(n, bool)
            keep_s = np.zeros(n, bool)
            for i in order:
                if not big[i]:
                    break
                cost = 1 if clone[i] else d.split_count - 1
                if cost > budget:
                    continue
                budget -= cost
                (keep_c if clone[i] else keep_s)[i] = True
            clone, split = keep_c, keep_s
        ci = np.nonzero(clone)[0]
        si = np.nonzero(split)[0]
        new = {k: [v[ci]] for k, v in p.items()}
        if len(si):
            R = _quat_to_rotmat_np(p["quats"][si].astype(np.float64))
            for _ in range(d.split_count):
                offs = np.einsum("nij,nj->ni", R, scales[si] * self.rng.standard_normal((len(si), 3)))
                for k, v in p.items():
                    new[k].append(v[si])
                new["means"][-1] = (p["means"][si] + offs).astype(np.float32)
                new["log_scales"][-1] = np.log(scales[si] / d.split_scale_divisor).astype(np.float32)
        new = {k: np.concatenate(v) for k, v in new.items()}
        n_new = len(new["means"])
        if n_new:
            params = self.opt.extend_all({k: wp.array(np.ascontiguousarray(v), dtype=getattr(self.gaussians, k).dtype,
                                                      device=self.device) for k, v in new.items()})  # fmt: skip
            self._rebind(params)
        # prune: split originals, transparent, oversized (screen and world)
        opac = 1.0 / (1.0 + np.exp(-p["opacity_logits"].astype(np.float64)))
        transparent = opac < d.min_opacity
        too_big_world = max_scale > d.max_world_scale * self.extent
        too_big_screen = (self.max_radius.numpy() > d.max_screen_radius) if use_screen_size else np.zeros(n, bool)
        prune_old = split | transparent | too_big_world | too_big_screen
        new_opac = 1.0 / (1.0 + np.exp(-new["opacity_logits"].astype(np.float64))) if n_new else np.zeros(0)
        keep = np.concatenate([~prune_old, new_opac >= d.min_opacity])
        if not keep.all():
            self._rebind(self.opt.compact(keep))
        self._store_in_spatial_order(p["means"])
        self._reset_stats()
        self.log(dict(event="densify", iteration=it, cloned=int(len(ci)), split=int(len(si)),
                      pruned=int((~keep).sum()), count=self.gaussians.count,
                      pruned_by=dict(transparent=int(transparent.sum()), world_size=int(too_big_world.sum()),
                                     screen_size=int(too_big_screen.sum()))))  # fmt: skip

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, views=None) -> dict:
        views = self.data.test if views is None else views
        if not views:
            return {}
        mode = self.render_mode()
        ps, ss = [], []
        for v in views:
            r = self.render_view(v.camera, mode)
            vals, _ = image_loss(r.image, v.image_on(self.device), want_grad=False)
            ss.append(vals["ssim"])
            ps.append(psnr(r.image.numpy(), v.image))
        return dict(psnr=float(np.mean(ps)), ssim=float(np.mean(ss)), views=len(views))

    # ------------------------------------------------------------------ checkpoints
    def state(self, on_device: bool = False) -> tuple[dict, dict]:
        """(meta, arrays) of everything a checkpoint holds. ``on_device``: the optimizer's arrays are device
        clones (the in-memory last-good state; ``load_state`` takes either)."""
        opt_state = self.opt.state_dict(on_device=on_device)
        arrays, groups = {}, {}
        for name, gstate in opt_state["groups"].items():
            for key in ("param", "exp_avg", "exp_avg_sq"):
                arrays[f"opt/{name}/{key}"] = gstate[key]
            groups[name] = dict(step=gstate["step"], lr=gstate["lr"], per_gaussian=gstate["per_gaussian"])
        arrays["stats/grad2d_sum"] = self.grad2d_sum.numpy()
        arrays["stats/visible_count"] = self.visible_count.numpy()
        arrays["stats/max_radius"] = self.max_radius.numpy()
        arrays["view_order"] = np.asarray(self.view_order, np.int64)
        meta = dict(
            iteration=self.iteration, phase=self.phase.value, phase_history=self.phase_history,
            reflection_active=self.reflection_active, sh_degree=self.sh_degree,
            refinement_start=self.refinement_start, best_reflective=self.best_reflective,
            best_reflective_at=self.best_reflective_at, opacity_frozen_until=self.opacity_frozen_until,
            train_seconds=self.train_seconds, view_pos=self.view_pos, rng=self.rng.bit_generator.state,
            config=self.cfg.to_dict(), dataset=self.data.fingerprint(), dataset_source=self.data.source,
            dataset_format=self.data.format, dataset_options=self.data.load_options,
            dataset_poses=self.data.fingerprint(poses_only=True), optimizer=dict(betas=opt_state["betas"], eps=opt_state["eps"],
                                                            groups=groups),
            extent=self.extent, num_gaussians=self.gaussians.count, background=self.data.background.tolist(),
            render_mode=self.render_mode(), deferred_blend=self.cfg.reflection.deferred_blend, lr_scale=self.lr_scale,
            eps2d=self.cfg.raster.eps2d, decay_end=self.decay_end,
            envmap_activation=None if self.envmap is None else self.envmap.activation,
        )  # fmt: skip
        return meta, arrays

    def save_checkpoint(self, directory: str) -> str:
        meta, arrays = self.state()
        return ckpt.save(os.path.join(directory, ckpt.checkpoint_name(self.iteration)), meta, arrays)

    def load_state(self, meta: dict, arrays: dict, source: str = "checkpoint"):
        if meta["dataset"] != self.data.fingerprint():
            raise ckpt.CheckpointError(f"{source}: it was trained on another dataset ({meta.get('dataset_source')})")
        groups = {}
        for name, g in meta["optimizer"]["groups"].items():
            groups[name] = dict(g, param=arrays[f"opt/{name}/param"], exp_avg=arrays[f"opt/{name}/exp_avg"],
                                exp_avg_sq=arrays[f"opt/{name}/exp_avg_sq"])  # fmt: skip
        self.reflection_active = bool(meta["reflection_active"])
        if not self.reflection_active and self.envmap is not None:
            self.envmap = None
            del self.opt.groups["envmap"]
        params = self.opt.load_state_dict(dict(betas=meta["optimizer"]["betas"], eps=meta["optimizer"]["eps"],
                                               groups=groups))  # fmt: skip
        self._rebind(params)
        if self.envmap is not None:
            self.envmap = EnvMap(params["envmap"], meta["envmap_activation"])
        self.grad2d_sum = wp.array(arrays["stats/grad2d_sum"], dtype=float, device=self.device)
        self.visible_count = wp.array(arrays["stats/visible_count"], dtype=wp.int32, device=self.device)
        self.max_radius = wp.array(arrays["stats/max_radius"], dtype=float, device=self.device)
        self.view_order = arrays["view_order"]
        self.iteration = int(meta["iteration"])
        self.phase = Phase(meta["phase"])
        self.phase_history = list(meta["phase_history"])
        self.sh_degree = int(meta["sh_degree"])
        self.refinement_start = meta["refinement_start"]
        self.best_reflective = int(meta["best_reflective"])
        self.best_reflective_at = int(meta["best_reflective_at"])
        self.opacity_frozen_until = int(meta["opacity_frozen_until"])
        self.train_seconds = float(meta["train_seconds"])
        self.view_pos = int(meta["view_pos"])
        self.rng.bit_generator.state = meta["rng"]
        self.lr_scale = dict(meta.get("lr_scale", {}))
        self.decay_end = meta.get("decay_end")

    # ------------------------------------------------------------------ summary
    def summary(self) -> dict:
        return dict(iterations=self.iteration, phase=self.phase.value, phase_history=self.phase_history,
                    num_gaussians=self.gaussians.count, reflection_active=self.reflection_active,
                    reflective_gaussians=self.count_reflective(), train_seconds=self.train_seconds,
                    sh_degree=self.sh_degree)  # fmt: skip

