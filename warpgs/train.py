"""The training state machine: phases and steps. The policy it follows (densification, opacity resets, normal
propagation, the stopping rule's count and the ``--reflection auto`` decision) is :class:`warpgs.strategy.Strategy`;
constants are in :mod:`warpgs.config`.

Phases and their transitions (in :meth:`Trainer._advance_phase` and the strategy's decision)::

    BOOTSTRAP  --(it > bootstrap_until; reflection on/auto)------------------> DISCOVERY
    BOOTSTRAP  --(it > bootstrap_until; reflection off)----------------------> REFINEMENT
    DISCOVERY  --(r>0.1 count stalled for termination_window, or it > propagation_until)--> REFINEMENT
    DISCOVERY  --(auto: the environment term explains less than keep_margin_db; strategy.py)--> back to the
                  state where discovery began, reflection off: REFINEMENT from there, as --reflection off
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
import os

import numpy as np
import warp as wp

from . import checkpoint as ckpt
from . import profiling
from .config import TrainConfig
from .dataset import Dataset
from .envmap import EnvMap
from .initialize import points_init, random_init
from .losses import image_loss, psnr
from .model import PARAM_NAMES, Gaussians
from .optim import Adam, expon_lr
from .rasterize import accumulate_densify_stats
from .strategy import Strategy
from .render import render
from .kernels import order as _order
from .kernels import nonfinite as _nonfinite
from .kernels import sphere_domain as _sphere_domain
from .kernels.reuse import launch
from .kernels.sh import num_sh_coeffs


class TrainingDiverged(RuntimeError):
    """Non-finite values kept coming back after rollbacks with lower learning rates."""


class Phase(str, enum.Enum):
    BOOTSTRAP = "bootstrap"
    DISCOVERY = "discovery"
    REFINEMENT = "refinement"
    DONE = "done"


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
        self.strategy = Strategy(cfg, dataset.background)
        # called with the iteration at its most settled point: after its optimiser step, before its events
        # (densification, decision, opacity reset, propagation); the runner's periodic evaluation
        self.before_events = None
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
        self.store_in_spatial_order(self.gaussians.means.numpy())
        self.reset_stats()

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

    def store_in_spatial_order(self, means: np.ndarray):
        """Move every Gaussian's rows (parameters and Adam moments) into Morton order of the means
        (``cfg.densify.spatial_order``, kernels/order.py): a storage change only, nothing renders differently.
        ``means``: a host copy giving the bounding box (rows added since clamp to its faces)."""
        n = self.gaussians.count
        rows = self._spatial_rows(means, np.arange(n, dtype=np.int32)) if n >= 2 else None
        if rows is not None:
            self._rebind(self.opt.take(rows))

    def _spatial_rows(self, box: np.ndarray, src: np.ndarray) -> wp.array | None:
        """The rows ``src`` (host int32, increasing) sorted by the Morton code of their means in the bounding box
        of the finite rows of ``box``, as a device int32 array; None when the order is off or ``box`` has no
        finite row."""
        if not self.cfg.densify.spatial_order:
            return None
        finite = box if np.isfinite(box).all() else box[np.isfinite(box).all(axis=1)]
        if len(finite) == 0:
            return None
        # per column: numpy's reductions across the rows of an [n, 3] array are 10-20x slower
        lo = np.array([finite[:, j].min() for j in range(3)], np.float64)
        hi = np.array([finite[:, j].max() for j in range(3)], np.float64)
        scale = 1.0 / np.maximum(hi - lo, 1e-12)
        k = len(src)
        codes = wp.empty(2 * k, dtype=wp.int32, device=self.device)  # radix sort: second half is scratch
        rows = wp.empty(2 * k, dtype=wp.int32, device=self.device)
        if k:
            src_dev = wp.array(src, dtype=wp.int32, device=self.device)
            launch(_order.morton_codes, dim=k, inputs=[self.gaussians.means, src_dev, wp.vec3(*lo), wp.vec3(*scale)],
                   outputs=[codes, rows], device=self.device)  # fmt: skip
            wp.utils.radix_sort_pairs(codes, rows, k)
        return rows[:k]

    def reset_stats(self):
        n = self.gaussians.count
        self.grad2d_sum = wp.zeros(n, dtype=float, device=self.device)
        self.visible_count = wp.zeros(n, dtype=wp.int32, device=self.device)
        self.max_radius = wp.zeros(n, dtype=float, device=self.device)

    # ------------------------------------------------------------------ schedule
    @property
    def schedule(self):
        return self.cfg.schedule

    @property
    def discovering(self) -> bool:
        return self.phase == Phase.DISCOVERY

    def render_mode(self) -> str:
        if self.phase == Phase.BOOTSTRAP or not self.reflection_active:
            return "color"
        return self.cfg.reflection.render_mode

    def render_view(self, camera, mode: str):
        """Render the current model from ``camera`` in ``mode`` with the run's render settings."""
        return render(self.gaussians, camera, self.envmap if mode != "color" else None, mode=mode,
                      sh_degree=self.sh_degree, background=self.data.background, eps2d=self.cfg.raster.eps2d,
                      fresnel=self.cfg.reflection.fresnel)

    def _advance_phase(self, it: int):
        """Phase transitions at the start of iteration ``it`` (1-based)."""
        s = self.schedule
        if self.phase == Phase.BOOTSTRAP and it > s.bootstrap_until:
            self._enter(Phase.DISCOVERY if self.reflection_active else Phase.REFINEMENT, it)
        elif self.phase == Phase.DISCOVERY:
            stalled = self.strategy.discovery_stalled(it)
            if stalled or it > s.propagation_until:
                # (auto decides earlier, at a settled point, unless discovery ends before it)
                if not (self.strategy.deciding() and not self.strategy.decide_reflection(self, it - 1)):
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
        if phase == Phase.DISCOVERY and self.strategy.deciding():
            self.strategy.remember_start(self.state())  # where a scene found diffuse trains on as plain 3DGS
        self.phase = phase
        if phase == Phase.REFINEMENT:
            self.refinement_start = it
            self._refine_envmap(it)
        if phase == Phase.DISCOVERY:
            self.strategy.best_reflective_at = it
        self.phase_history.append(dict(phase=phase.value, start=it, **info))
        self.log(dict(event="phase", phase=phase.value, iteration=it, **info))

    def discovery_start(self) -> int:
        return next((p["start"] for p in self.phase_history if p["phase"] == Phase.DISCOVERY.value), -1)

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

    def count_reflective(self) -> int:
        return self.strategy.count_reflective(self)

    # ------------------------------------------------------------------ one iteration
    def _next_view(self):
        held = self.strategy.held_out(len(self.data.train), self.discovering)  # the decision's validation views
        while True:
            if self.view_pos >= len(self.view_order):
                self.view_order = self.rng.permutation(len(self.data.train))
                self.view_pos = 0
            i = int(self.view_order[self.view_pos])
            self.view_pos += 1
            if i not in held:
                return self.data.train[i]

    def _base_lrs(self, it: int) -> dict:
        lr = self.cfg.lr
        return dict(
            means=expon_lr(it, lr.position_init * self.extent, lr.position_final * self.extent, lr.position_max_steps),
            quats=self._refinement_lr(it, lr.rotation, lr.rotation_final), log_scales=lr.scaling, sh=lr.sh_dc,
            refl_logits=lr.refl, envmap=self._refinement_lr(it, lr.envmap, lr.envmap_final),
            opacity_logits=0.0 if self.strategy.opacity_frozen(it) else lr.opacity,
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
                launch(_nonfinite.flag_nonfinite, dim=arr.shape[0], inputs=[arr, slot], outputs=[flags],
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
        if self.phase == Phase.DONE or self.strategy.rewind_pending:
            self._rewind_if_pending()
            return
        self._update_lrs(it)
        view = self._next_view()
        mode = self.render_mode()
        r = self.render_view(view.camera, mode)
        values, v_image = image_loss(r.image, view.image_on(self.device), lam=self.cfg.loss.ssim_weight, sync=False)
        densifying = it < self.schedule.densify_until  # (the statistic is read only while densifying)
        grads = r.backward(v_image, envmap_grad=mode != "color",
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
            with profiling.stage("densify_stats", self.device):
                accumulate_densify_stats(stat, r.raster, self.grad2d_sum, self.visible_count,
                                         self.max_radius)  # fmt: skip
        if self.before_events is not None:
            self.before_events(it)
        self.strategy.after_step(self, it)
        self.iteration = it
        self._last_values = values
        self._rewind_if_pending()

    def _rewind_if_pending(self):
        """``--reflection auto`` dropped reflection: back to the state where discovery began, with reflection
        off, so the scene trains on exactly as ``--reflection off`` would have (the decision, its log and the time
        spent are kept)."""
        if not self.strategy.rewind_pending:
            return
        with profiling.stage("rewind", self.device):
            self._rewind()

    def _rewind(self):
        meta, arrays = self.strategy.take_start()
        groups = {k: v for k, v in meta["optimizer"]["groups"].items() if k != "envmap"}
        meta = dict(meta, reflection_active=False, optimizer=dict(meta["optimizer"], groups=groups))
        arrays = {k: v for k, v in arrays.items() if not k.startswith("opt/envmap/")}
        decision, spent, at = self.strategy.reflection_decision, self.train_seconds, self.iteration
        self.load_state(meta, arrays, source="the state where discovery began")
        self.strategy.reflection_decision = decision
        self.train_seconds = spent
        self._last_values = None
        self.snapshot()  # the NaN-safety state must not be one from discovery
        self.log(dict(event="rewind", iteration=at, to=self.iteration, reason="reflection dropped: plain 3DGS from "
                      "the end of the bootstrap, as --reflection off"))  # fmt: skip

    def _scope_penalty(self, v_refl_logits):
        """[ref] 0.4 * mean(sigmoid(refl)) over Gaussians outside the sphere domain (kernels/sphere_domain.py)."""
        sc = self.cfg.scope
        n = self.gaussians.count
        if n == 0:
            return
        c = wp.vec3(*[float(x) for x in sc.center])
        count = wp.zeros(1, dtype=wp.int32, device=self.device)
        launch(_sphere_domain.count_outside, dim=n, inputs=[self.gaussians.means, c, sc.radius**2], outputs=[count],
               device=self.device)  # fmt: skip
        launch(_sphere_domain.add_outside_refl_penalty, dim=n,
               inputs=[self.gaussians.means, c, sc.radius**2, self.gaussians.refl_logits, sc.refl_penalty, count],
               outputs=[v_refl_logits], device=self.device)  # fmt: skip

    # ------------------------------------------------------------------ model edits (the strategy's tools)
    def params_np(self, names=PARAM_NAMES) -> dict:
        """The parameters ``names`` on the host (on CPU, views of the live arrays)."""
        return {k: getattr(self.gaussians, k).numpy() for k in names}

    def assign(self, name: str, value: np.ndarray):
        self._upload(getattr(self.gaussians, name), value)

    def sh_dc(self) -> np.ndarray:
        """[N, 3] host copy of the SH DC coefficients alone (a strided column: the higher bands stay put)."""
        return self.gaussians.sh[:, 0].numpy().copy()

    def assign_sh_dc(self, dc: np.ndarray):
        self._upload(self.gaussians.sh[:, 0], dc)

    def _upload(self, arr: wp.array, value: np.ndarray):
        arr.assign(wp.array(np.ascontiguousarray(value, np.float32), dtype=arr.dtype, device=self.device))

    def param_rows(self, rows: np.ndarray, names=PARAM_NAMES) -> dict:
        """Device copies of the rows ``rows`` (host ints) of the parameters ``names`` (name -> array)."""
        idx = wp.array(np.asarray(rows, np.int32), dtype=wp.int32, device=self.device)
        return {k: self.opt.param_rows(k, idx) for k in names}

    def append_gaussians(self, new: dict):
        """Add rows (per parameter: numpy rows, or device arrays such as :meth:`param_rows`; Adam moments start
        at zero)."""
        def on_device(k, v):
            if isinstance(v, wp.array):
                return v
            return wp.array(np.ascontiguousarray(v), dtype=getattr(self.gaussians, k).dtype, device=self.device)

        self._rebind(self.opt.extend_all({k: on_device(k, v) for k, v in new.items()}))

    def keep_gaussians(self, keep: np.ndarray, box: np.ndarray | None = None):
        """Keep the rows where ``keep`` (host bool) is True, parameters and moments, in one copy: in Morton order
        of the means within ``box``'s bounding box when given (:meth:`store_in_spatial_order`), else in the order
        they are stored."""
        kept = np.nonzero(keep)[0].astype(np.int32)
        rows = self._spatial_rows(box, kept) if box is not None else None
        if rows is None:
            if len(kept) == self.gaussians.count:
                return
            rows = wp.array(kept, dtype=wp.int32, device=self.device)
        self._rebind(self.opt.take(rows))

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
        # copies: on CPU .numpy() is a view of the live array, which a kept state must not follow
        arrays["stats/grad2d_sum"] = self.grad2d_sum.numpy().copy()
        arrays["stats/visible_count"] = self.visible_count.numpy().copy()
        arrays["stats/max_radius"] = self.max_radius.numpy().copy()
        arrays["view_order"] = np.array(self.view_order, np.int64)
        start = self.strategy.start_state
        if start is not None:  # (kept in checkpoints so that a resumed run can still rewind)
            arrays.update({f"discovery_start/{k}": v for k, v in start[1].items()})
        meta = dict(
            iteration=self.iteration, phase=self.phase.value, phase_history=[dict(p) for p in self.phase_history],
            reflection_active=self.reflection_active, sh_degree=self.sh_degree,
            refinement_start=self.refinement_start, **self.strategy.state(),
            train_seconds=self.train_seconds, view_pos=self.view_pos, rng=self.rng.bit_generator.state,
            config=self.cfg.to_dict(), dataset=self.data.fingerprint(), dataset_source=self.data.source,
            dataset_format=self.data.format, dataset_options=self.data.load_options,
            dataset_poses=self.data.fingerprint(poses_only=True), optimizer=dict(betas=opt_state["betas"], eps=opt_state["eps"],
                                                            groups=groups),
            extent=self.extent, num_gaussians=self.gaussians.count, background=self.data.background.tolist(),
            render_mode=self.render_mode(), lr_scale=self.lr_scale,
            eps2d=self.cfg.raster.eps2d, fresnel=self.cfg.reflection.fresnel, decay_end=self.decay_end,
            envmap_activation=None if self.envmap is None else self.envmap.activation,
            discovery_start_meta=None if start is None else start[0],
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
        self.strategy.load_state(meta)
        start_meta = meta.get("discovery_start_meta")
        self.strategy.start_state = None if start_meta is None else (start_meta, {
            k[len("discovery_start/"):]: v for k, v in arrays.items() if k.startswith("discovery_start/")})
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
                    sh_degree=self.sh_degree, reflection_decision=self.strategy.reflection_decision)  # fmt: skip

