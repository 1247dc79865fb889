"""The training policy, apart from the training loop (in the manner of gsplat's ``DefaultStrategy``): when to
densify and prune, when to reset opacities, the normal-propagation step with its colour sabotage, the stopping
rule's count of reflective Gaussians, and the ``--reflection auto`` decision. :class:`warpgs.train.Trainer` owns the
model, the optimiser and the phases; it calls :meth:`Strategy.after_step` at the end of every iteration.

The reflection decision (``reflection.mode = "auto"``) is taken once, at the most settled state of a discovery
cycle at least ``schedule.decision_window`` iterations into discovery (the end of the first iteration that an
opacity reset or a propagation ends, before those events), or at the last such state before discovery ends,
if that comes first. From the start of discovery to the decision every ``reflection.decision_holdout``-th
training view is held out of training. The evidence is what the environment term predicts on those unseen views
that no view-independent explanation of it can:

* the deferred render, ``final = (1 - R) C + R E(reflect(d, N))``, against
* the same render with ``R E`` replaced by the better of two view-independent fits taken on
  ``reflection.decision_views`` other training views: ``sum_i w_i r_i E_i``, where ``E_i`` is the reflected env
  colour averaged over every pixel Gaussian ``i`` contributes to, weighted by its blend weight there (for one
  Gaussian per pixel, the least-squares view-independent value), or ``R G(N)``, a coarse cube map indexed by the
  normal alone (diffuse shading under a small light, carried by a strength map).

The difference of the PSNRs (``gain``) is the quality the environment term buys over a plain-colour model of the
same geometry: a mirror's moving reflections cannot be explained away and lose many dB; a diffuse surface that
borrowed the env map as a colour or as shading, or fitted the training views' detail with it, gains nothing on
views it has not seen. It does not depend on how large the strengths are, only on how much of the unseen images
their view dependence explains. Reflection is kept when ``gain >= reflection.keep_margin_db``; otherwise the
trainer goes back to the state where discovery began (kept in memory and in checkpoints until the decision) and
trains on with reflection off, exactly as ``--reflection off`` would have: a diffuse scene pays for the
discovery iterations before the decision and loses nothing. The margin and the data it was chosen on:
``docs/performance.md``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from . import profiling
from .config import TrainConfig
from .model import PARAM_NAMES, SH_C0, logit, quat_to_rotmat, rgb_to_sh_dc
from .kernels import evidence as _evidence
from .kernels.reuse import launch
from .render import NORMAL_CH, REFL_CH, render


@dataclass
class ReflectionEvidence:
    """What the decision saw: PSNRs (dB) over the sampled training views of the deferred render, of the
    folded plain-colour render, and of the plain-colour render with the strengths ignored (R = 0)."""

    psnr_deferred: float
    psnr_folded: float
    psnr_normal_indexed: float
    psnr_no_env: float
    views: int
    reflective_gaussians: int

    @property
    def gain_db(self) -> float:
        """What the reflections buy over the better view-independent explanation of the same term."""
        return self.psnr_deferred - max(self.psnr_folded, self.psnr_normal_indexed)

    def as_dict(self) -> dict:
        return dict(psnr_deferred=self.psnr_deferred, psnr_folded=self.psnr_folded,
                    psnr_normal_indexed=self.psnr_normal_indexed, psnr_no_env=self.psnr_no_env, gain_db=self.gain_db,
                    views=self.views, reflective_gaussians=self.reflective_gaussians)  # fmt: skip


@dataclass
class ViewIndependentFit:
    """The view-independent explanations of the reflected term, taken on some training views
    (:meth:`Strategy.fit_view_independent`)."""

    mean: np.ndarray  # [N, 3] each Gaussian's blend-weighted mean reflected colour E_i
    covered: np.ndarray  # [N, 3] bool: the Gaussian covers a pixel of those views (unclamped colour)
    by_normal: "_NormalIndexed"  # G(N): the reflected colour as a function of the normal alone


def _aggregate_psnr(mses: list[float]) -> float:
    """PSNR of the mean squared error over several views (a PSNR of all their pixels together)."""
    m = float(np.mean(mses)) if mses else float("nan")
    return float("inf") if m <= 0 else -10.0 * math.log10(m)


class Strategy:
    """Densification, opacity resets, normal propagation and the reflection decision for one run. Its state
    (the reflective-count record, the opacity freeze, the decision) goes into checkpoints with the trainer's."""

    STATE_KEYS = ("best_reflective", "best_reflective_at", "opacity_frozen_until", "reflection_decision")

    def __init__(self, cfg: TrainConfig, background: np.ndarray):
        self.cfg = cfg
        self.white_background = bool(np.all(np.asarray(background) >= 0.999))
        self.best_reflective = 0
        self.best_reflective_at = 0
        self.opacity_frozen_until = 0
        self.reflection_decision: dict | None = None
        self.start_state: tuple[dict, dict] | None = None  # the trainer's (meta, arrays) where discovery began
        self.rewind_pending = False
        self._decision_cache = None

    @property
    def schedule(self):
        return self.cfg.schedule

    # ------------------------------------------------------------------ state
    def state(self) -> dict:
        return {k: getattr(self, k) for k in self.STATE_KEYS}

    def load_state(self, meta: dict):
        self.best_reflective = int(meta["best_reflective"])
        self.best_reflective_at = int(meta["best_reflective_at"])
        self.opacity_frozen_until = int(meta["opacity_frozen_until"])
        self.reflection_decision = meta.get("reflection_decision")

    def remember_start(self, state: tuple[dict, dict]):
        """The trainer's state where discovery begins, while auto has not decided: a dropped reflection goes
        back to it."""
        self.start_state = state

    def take_start(self) -> tuple[dict, dict]:
        state, self.start_state, self.rewind_pending = self.start_state, None, False
        return state

    # ------------------------------------------------------------------ when
    def densify_interval(self, discovering: bool) -> int:
        s = self.schedule
        return s.densify_every_during_propagation if discovering else s.densify_every

    def is_opacity_reset(self, it: int) -> bool:
        s = self.schedule
        if it >= s.densify_until:
            return False
        return it % s.opacity_reset_every == 0 or (self.white_background and s.opacity_reset_white_bg_at > 0
                                                    and it == s.opacity_reset_white_bg_at)  # fmt: skip

    def is_propagation(self, it: int) -> bool:
        """A normal-propagation step ends discovery iteration ``it`` (never on an opacity reset's iteration)."""
        s = self.schedule
        return it % s.propagation_every == 0 and it < s.propagation_until and not self.is_opacity_reset(it)

    def disturbs(self, it: int) -> bool:
        """An opacity reset or a normal propagation ends iteration ``it`` (both rewrite opacities): the end of
        ``it`` before those events is the most settled state of its cycle."""
        return self.is_opacity_reset(it) or self.is_propagation(it)

    def decision_iteration(self, discovery_start: int) -> int:
        """auto: the iteration whose end (before its own events) the reflection decision sees: the first one at
        least ``decision_window`` into discovery that an opacity reset or propagation ends. Right after a reset
        every opacity is <= 0.01 and right after a propagation every one is >= 0.9 with sabotaged colours: no
        state to judge a model by."""
        s = self.schedule
        base = discovery_start + s.decision_window - 1
        if self._decision_cache is None or self._decision_cache[0] != base:
            at = next((c for c in range(base, s.propagation_until + 1) if self.disturbs(c)), base)
            self._decision_cache = (base, at)
        return self._decision_cache[1]

    def last_settled_point(self, it: int) -> bool:
        """Iteration ``it`` is a settled point (an opacity reset or propagation ends it) and discovery ends before
        the next one, unless the reflective count grows: a decision the window would bring later is taken here,
        so that it never sees a model just disturbed."""
        s = self.schedule
        if not self.disturbs(it):
            return False
        nxt = next((c for c in range(it + 1, s.propagation_until + 2) if self.disturbs(c)), s.propagation_until + 2)
        return nxt > s.propagation_until + 1 or self.discovery_stalled(nxt - 1)

    def discovery_stalled(self, it: int) -> bool:
        """[paper] the count of reflective Gaussians has not grown for ``termination_window`` iterations."""
        rc, s = self.cfg.reflection, self.schedule
        return rc.termination == "adaptive" and it - self.best_reflective_at > s.termination_window

    def opacity_frozen(self, it: int) -> bool:
        return it <= self.opacity_frozen_until

    # ------------------------------------------------------------------ after every optimiser step
    def after_step(self, trainer, it: int):
        """The events that end iteration ``it``: densification, the reflection decision (before any reset or
        propagation of that iteration), the opacity reset, the normal propagation and the reflective count."""
        s = self.schedule
        discovering = trainer.discovering
        dev = trainer.device
        if it < s.densify_until and it > s.densify_from and it % self.densify_interval(discovering) == 0:
            with profiling.stage("densify", dev):
                self.densify_and_prune(trainer, it, use_screen_size=self.cfg.densify.screen_size_prune
                                       and it > s.bootstrap_until)  # fmt: skip
        if discovering and self.deciding() and (it == self.decision_iteration(trainer.discovery_start())
                                                or self.last_settled_point(it)):  # fmt: skip
            with profiling.stage("reflection_decision", dev):
                keep = self.decide_reflection(trainer, it)
            if not keep:
                return  # the trainer rewinds to where discovery began: this iteration's events are moot
        if self.is_opacity_reset(it):  # (none from densify_until on)
            with profiling.stage("opacity_reset", dev):
                self.opacity_reset(trainer, it)
        if discovering:
            if self.is_propagation(it):
                with profiling.stage("propagation", dev):
                    self.normal_propagation(trainer, it)
            if it % s.termination_check_every == 0:
                with profiling.stage("reflective_count", dev):
                    count = self.count_reflective(trainer)
                if count > self.best_reflective:
                    if self.best_reflective == 0:
                        trainer.log(dict(event="first_reflective", iteration=it, count=count))
                    self.best_reflective, self.best_reflective_at = count, it

    # ------------------------------------------------------------------ the reflection decision
    def deciding(self) -> bool:
        """auto and not yet decided."""
        return self.cfg.reflection.mode == "auto" and self.reflection_decision is None

    def held_out(self, n_train: int, discovering: bool = True) -> frozenset:
        """Indices of the training views kept out of discovery until the reflection decision, which judges its
        evidence on them: every ``decision_holdout``-th view (none when not deciding or not discovering, or with
        too few views)."""
        k = self.cfg.reflection.decision_holdout
        if not discovering or not self.deciding() or not k or n_train < 2 * k:
            return frozenset()
        return frozenset(range(0, n_train, k))

    def evidence_views(self, trainer) -> tuple[list, list]:
        """(fit, judge): a fixed sample of ``decision_views`` training views that the environment means are
        taken on, and the held-out views the two renders are compared on (the sample itself without a
        holdout)."""
        train = trainer.data.train
        held = self.held_out(len(train))
        fit_pool = [v for i, v in enumerate(train) if i not in held]
        k = self.cfg.reflection.decision_views
        fit = fit_pool[:: max(1, len(fit_pool) // k)][:k]
        return fit, ([train[i] for i in sorted(held)] or fit)

    def count_reflective(self, trainer) -> int:
        thr = logit(self.cfg.reflection.reflective_threshold)
        return int((trainer.gaussians.refl_logits.numpy() > thr).sum())

    def fit_view_independent(self, trainer, views) -> "ViewIndependentFit":
        """The view-independent explanations of the reflected term ``R E`` on the deferred renders of ``views``:
        each Gaussian's reflected colour ``E_i`` averaged over the pixels it contributes to, weighted by its blend
        weights there (the colour adjoint of the plain render returns them: dL/dDC = C0 sum_px w E for
        dL/dimage = E; a Gaussian that covers no pixel, or whose colour is clamped at 0, is not covered), and a
        coarse cube map indexed by the normal (:class:`_NormalIndexed`). The maps stay on the device
        (kernels/evidence.py)."""
        dev = trainer.device
        n = trainer.gaussians.count
        L = _NormalIndexed.RESOLUTION
        num, den = (wp.zeros(n, dtype=wp.vec3d, device=dev) for _ in range(2))
        t_num = wp.zeros(6 * L * L, dtype=wp.vec3d, device=dev)  # the normal-indexed map's texel sums
        t_den = wp.zeros(6 * L * L, dtype=wp.float64, device=dev)
        ones = None
        for v in views:
            r = trainer.render_view(v.camera, "deferred")
            H, W = r.image.shape
            launch(_evidence.normal_fit, dim=(H, W), inputs=[r.refl_color, r.raster.extra, NORMAL_CH, REFL_CH, L],
                   outputs=[t_num, t_den], device=dev)  # fmt: skip
            reflection = wp.clone(r.refl_color)  # the render's buffers are pooled: the next render reuses them
            if ones is None or ones.shape != (H, W):
                ones = wp.full((H, W), wp.vec3(1.0, 1.0, 1.0), dtype=wp.vec3, device=dev)
            plain = trainer.render_view(v.camera, "color")
            for acc, v_img in ((num, reflection), (den, ones)):
                sh = plain.backward(v_img, envmap_grad=False, statistic=False).sh
                launch(_evidence.add_dc, dim=n, inputs=[sh], outputs=[acc], device=dev)
        num, den = num.numpy(), den.numpy()
        covered = den > 1e-8 * SH_C0
        by_normal = _NormalIndexed(t_num.numpy(), t_den.numpy())
        return ViewIndependentFit(num / np.where(covered, den, 1.0), covered, by_normal)

    def reflection_evidence(self, trainer, views=None, fit=None) -> ReflectionEvidence:
        """PSNRs on ``views`` of the deferred render ``final = ... + R' E(reflect(d, N))`` (R' the strength after
        Fresnel), of the same render with the reflected term replaced by a view-independent explanation (the
        deferred formula is linear in ``R' E``): the blend of the Gaussians' means ``final - R' E + sum_i w_i r_i
        E_i``, or ``final - R' E + R G(N)``, and of the plain render with R = 0 (the squared errors summed on the
        device, kernels/evidence.py). ``fit``: :meth:`fit_view_independent` (default: on the decision's sample of
        training views); default views: the held-out ones (:meth:`evidence_views`)."""
        if views is None or fit is None:
            fit_views, judge = self.evidence_views(trainer)
            views = judge if views is None else views
            fit = self.fit_view_independent(trainer, fit_views) if fit is None else fit
        dev = trainer.device
        g = trainer.gaussians
        refl = 1.0 / (1.0 + np.exp(-g.refl_logits.numpy().astype(np.float64)))[:, None]
        sh = np.zeros((g.count, 1, 3), np.float32)  # colours r_i E_i, rendered on black
        sh[:, 0] = rgb_to_sh_dc(np.where(fit.covered, refl * fit.mean, 0.0))
        means = dataclasses.replace(g, sh=wp.array(sh, dtype=wp.vec3, device=dev))
        by_normal = wp.array(fit.by_normal.values, dtype=wp.vec3d, device=dev)
        mse = dict(deferred=[], folded=[], normal_indexed=[], no_env=[])
        for v in views:
            r = trainer.render_view(v.camera, "deferred")
            H, W = r.image.shape
            deferred = [wp.clone(a) for a in (r.image, r.refl_color, r.refl_weight, r.raster.extra)]  # pooled buffers
            blended = wp.clone(render(means, v.camera, None, mode="color", sh_degree=0, background=(0.0, 0.0, 0.0),
                                      eps2d=self.cfg.raster.eps2d).image)  # fmt: skip
            plain = trainer.render_view(v.camera, "color").image
            rows = wp.empty((H, 4), dtype=wp.float64, device=dev)
            launch(_evidence.residual_rows, dim=H, inputs=[*deferred, NORMAL_CH, REFL_CH, blended, plain,
                                                           v.image_on(dev), by_normal, _NormalIndexed.RESOLUTION],
                   outputs=[rows], device=dev)  # fmt: skip
            for k, total in zip(mse, rows.numpy().sum(axis=0)):
                mse[k].append(float(total) / (H * W * 3))
        return ReflectionEvidence(**{f"psnr_{k}": _aggregate_psnr(v) for k, v in mse.items()}, views=len(views),
                                  reflective_gaussians=self.count_reflective(trainer))  # fmt: skip

    def decide_reflection(self, trainer, it: int) -> bool:
        """Take the auto decision at the end of iteration ``it``: returns True to keep reflection. Dropping it
        asks the trainer to go back to where discovery began and train on without reflection, as ``--reflection
        off`` would have."""
        rc = self.cfg.reflection
        fit_views, judge = self.evidence_views(trainer)
        fit = self.fit_view_independent(trainer, fit_views)
        ev = self.reflection_evidence(trainer, judge, fit)
        keep = ev.gain_db >= rc.keep_margin_db
        where = f"{ev.views} {'held-out ' if self.held_out(len(trainer.data.train)) else ''}training views"
        if keep:
            reason = (f"reflection kept: the environment term explains {ev.gain_db:.2f} dB on {where} that no "
                      f"view-independent colour does (margin {rc.keep_margin_db:.2f} dB)")
        else:
            reason = (f"reflection dropped: the environment term explains only {ev.gain_db:.2f} dB on {where} "
                      f"beyond view-independent colours (margin {rc.keep_margin_db:.2f} dB); the scene trains as plain "
                      f"3DGS from the end of the bootstrap")
        self.reflection_decision = dict(iteration=it, keep=keep, margin_db=rc.keep_margin_db, reason=reason,
                                        **ev.as_dict())  # fmt: skip
        trainer.log(dict(event="reflection_decision", **self.reflection_decision))
        self.rewind_pending = not keep
        if keep:
            self.start_state = None
        return keep

    # ------------------------------------------------------------------ periodic operations
    def _inside_scope(self, means: np.ndarray) -> np.ndarray:
        """Gaussians the propagation steps may touch: all, or those inside the sphere domain."""
        sc = self.cfg.scope
        if sc.center is None:
            return np.ones(len(means), bool)
        return ((means - np.asarray(sc.center, np.float64)) ** 2).sum(1) <= sc.radius**2

    def opacity_reset(self, trainer, it: int):
        """[3dgs]/[ref] opacity <= 0.01 for all (moments zeroed), refl floored at 1e-3."""
        p = trainer.params_np(("means", "opacity_logits", "refl_logits"))
        trainer.assign("opacity_logits", np.minimum(p["opacity_logits"], logit(0.01)))
        trainer.opt.reset_moments("opacity_logits")
        inside = self._inside_scope(p["means"])
        floor = np.where(inside, np.maximum(p["refl_logits"], logit(self.cfg.reflection.refl_floor)), p["refl_logits"])
        trainer.assign("refl_logits", floor)
        trainer.log(dict(event="opacity_reset", iteration=it))

    def normal_propagation(self, trainer, it: int):
        """[paper]/[ref] opacity >= 0.9, refl floored, the two longest axes of reflective Gaussians enlarged,
        colour noise on the others, opacity frozen for ``opacity_lr0_iterations``."""
        rc = self.cfg.reflection
        # only what the step reads comes to the host; of the SH, the DC column it perturbs
        p = trainer.params_np(("means", "opacity_logits", "refl_logits", "log_scales"))
        refl = 1.0 / (1.0 + np.exp(-p["refl_logits"].astype(np.float64)))
        inside = self._inside_scope(p["means"])  # the sphere domain: outside Gaussians are left alone ([ref])
        trainer.assign("opacity_logits", np.where(inside, np.maximum(p["opacity_logits"], logit(rc.propagation_opacity)),
                                                  p["opacity_logits"]))  # fmt: skip
        trainer.opt.reset_moments("opacity_logits")
        trainer.assign("refl_logits", np.where(inside, np.maximum(p["refl_logits"], logit(rc.refl_floor)),
                                               p["refl_logits"]))  # fmt: skip
        ls = p["log_scales"].copy()
        enlarge = inside & (refl >= rc.enlarge_min_refl)
        keep_axis = np.argmin(ls, axis=1)
        bump = np.full(ls.shape, math.log(rc.enlarge_factor))
        bump[np.arange(len(ls)), keep_axis] = 0.0
        ls[enlarge] += bump[enlarge]
        trainer.assign("log_scales", ls)
        dc = trainer.sh_dc()
        if rc.sabotage_mode == "paper":
            victims = inside & (refl <= rc.paper_sabotage_max_refl)
            noise = trainer.rng.uniform(-rc.paper_sabotage_fraction, rc.paper_sabotage_fraction, (len(dc), 3)) / SH_C0
        else:
            victims = inside & (refl <= rc.sabotage_max_refl)
            noise = trainer.rng.uniform(-rc.sabotage_noise, rc.sabotage_noise, (len(dc), 3))
        dc[victims] += noise[victims]
        trainer.assign_sh_dc(dc)
        self.opacity_frozen_until = it + self.schedule.opacity_lr0_iterations
        trainer.log(dict(event="propagation", iteration=it, enlarged=int(enlarge.sum()), sabotaged=int(victims.sum())))

    def densify_and_prune(self, trainer, it: int, use_screen_size: bool):
        """[3dgs] clone small and split large Gaussians whose mean 2D-gradient statistic passes the threshold
        (the largest first when the growth cap binds), then prune the split originals, the transparent and the
        oversized ones."""
        d = self.cfg.densify
        g = trainer.gaussians
        n = g.count
        count = trainer.visible_count.numpy()
        grads = np.where(count > 0, trainer.grad2d_sum.numpy() / np.maximum(count, 1), 0.0)
        # only what the decisions read comes to the host; the copied rows' other parameters are gathered on the
        # device
        p = trainer.params_np(("means", "quats", "log_scales", "opacity_logits"))
        ls = p["log_scales"]
        # per column: numpy's reductions across the rows of an [n, 3] array are 10-20x slower
        max_scale = np.exp(np.maximum(np.maximum(ls[:, 0], ls[:, 1]), ls[:, 2]).astype(np.float64))
        big = grads >= d.grad_threshold
        dense_limit = d.percent_dense * trainer.extent
        clone = big & (max_scale <= dense_limit)
        split = big & (max_scale > dense_limit)
        room = max(0, d.max_gaussians - n)
        want = clone.sum() + split.sum() * (d.split_count - 1)
        if want > room:  # growth cap: keep the candidates with the largest gradients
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
        src = np.concatenate([ci] + [si] * d.split_count)  # the new rows: clones, then each split copy
        n_new = len(src)
        if n_new:
            # means and log-scales are written on the host (the split copies move and shrink)
            new = trainer.param_rows(src, [k for k in PARAM_NAMES if k not in ("means", "log_scales")])
            means, log_scales = p["means"][src], p["log_scales"][src]
            if len(si):
                R = quat_to_rotmat(p["quats"][si])
                scales = np.exp(ls[si].astype(np.float64))
                for j in range(d.split_count):
                    offs = np.einsum("nij,nj->ni", R, scales * trainer.rng.standard_normal((len(si), 3)))
                    rows = slice(len(ci) + j * len(si), len(ci) + (j + 1) * len(si))
                    means[rows] = (p["means"][si] + offs).astype(np.float32)
                    log_scales[rows] = np.log(scales / d.split_scale_divisor).astype(np.float32)
            new.update(means=means, log_scales=log_scales)
            trainer.append_gaussians(new)
        opac = 1.0 / (1.0 + np.exp(-p["opacity_logits"].astype(np.float64)))
        transparent = opac < d.min_opacity
        too_big_world = max_scale > d.max_world_scale * trainer.extent
        too_big_screen = (trainer.max_radius.numpy() > d.max_screen_radius) if use_screen_size else np.zeros(n, bool)
        prune_old = split | transparent | too_big_world | too_big_screen
        keep = np.concatenate([~prune_old, opac[src] >= d.min_opacity])
        trainer.keep_gaussians(keep, box=p["means"])
        trainer.reset_stats()
        trainer.log(dict(event="densify", iteration=it, cloned=int(len(ci)), split=int(len(si)),
                         pruned=int((~keep).sum()), count=trainer.gaussians.count,
                         pruned_by=dict(transparent=int(transparent.sum()), world_size=int(too_big_world.sum()),
                                        screen_size=int(too_big_screen.sum()))))  # fmt: skip


class _NormalIndexed:
    """The reflected term explained by the surface normal alone: a coarse cube map ``G`` indexed by the
    rendered normal, fitted to the deferred renders' ``E`` by least squares weighted by ``R^2`` (``R G(N)``
    against ``R E``). Diffuse shading under a small light is such a function of the normal, and a
    reflection-strength map can carry it through ``E``; a reflection moves with the view and cannot. Built from
    the texel sums of ``kernels/evidence.py``'s ``normal_fit``; a texel no pixel reached takes the mean."""

    RESOLUTION = 8  # texels per face: smooth like diffuse shading, far coarser than a reflection

    def __init__(self, num: np.ndarray, den: np.ndarray):
        mean = num.sum(0) / max(den.sum(), 1e-12)
        self.values = np.where(den[:, None] > 0, num / np.maximum(den, 1e-12)[:, None], mean)
