"""Every training constant in one place. Each default names its source:

* [ref] the authors' released code (``../shared/notes/reference-implementation.md``),
* [paper] the paper,
* [3dgs] vanilla 3D Gaussian Splatting (which the reference inherits),
* [ours] a warpgs choice (documented where it is used).

Iteration counts are for the full ``synthetic`` schedule (61k iterations). ``TrainConfig.scaled(total)``
rescales every phase boundary and period proportionally (periods never below ``min_period``).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field

from .kernels import envmap as _envmap_kernels
from .kernels.projection import EPS2D_3DGS

FULL_SCHEDULE_ITERATIONS = 61_000  # [ref] train.sh: --iterations 61000


@dataclass
class LearningRates:
    position_init: float = 1.6e-4  # [ref] x scene extent
    position_final: float = 1.6e-6  # [ref] x scene extent
    position_max_steps: int = 30_000  # [ref] log-linear decay length, then constant
    sh_dc: float = 0.0025  # [ref] f_dc
    sh_rest: float = 0.0025 / 20  # [ref] f_rest
    opacity: float = 0.05  # [ref]
    scaling: float = 0.005  # [ref]
    rotation: float = 0.001  # [ref]
    refl: float = 0.006  # [ref] refl-strength logit
    envmap: float = 0.05  # [ref] cube-map texels
    envmap_final: float | None = None  # [ours] log-linear decay to this over the refinement phase (None: constant, [ref])
    rotation_final: float | None = None  # [ours] the same decay for the rotation (None: constant, [ref])


DISCOVERY_WINDOWS = ("termination_window", "decision_window")
STEP_COUNTS = DISCOVERY_WINDOWS + ("propagation_every", "opacity_lr0_iterations")  # see Schedule.scaled


@dataclass
class Schedule:
    """Phase boundaries and periods, in iterations of the full schedule."""

    total: int = FULL_SCHEDULE_ITERATIONS  # [ref] 61k
    bootstrap_until: int = 3_000  # [ref] init_until_iter: view-independent stage
    propagation_until: int = 24_000  # [ref] NORMAL_PROP_UNTIL: upper bound of discovery
    propagation_every: int = 1_000  # [ref] normal-propagation step period
    opacity_lr0_iterations: int = 200  # [ref] opac_lr0_interval: opacity frozen after a propagation step
    opacity_reset_every: int = 3_000  # [ref] reset_opacity0 period
    opacity_reset_white_bg_at: int = 500  # [ref] extra reset at 500 with a white background (0 = off)
    densify_from: int = 500  # [3dgs] densification starts after this iteration
    densify_until: int = 30_000  # [ref] DENSIFY_UNTIL
    densify_every: int = 100  # [3dgs] bootstrap and refinement
    densify_every_during_propagation: int = 500  # [ref] densification_interval_when_prop
    sh_up_every: int = 1_000  # [paper]/[ref] one SH band per 1000 iterations, after termination
    termination_window: int = 3_000  # [paper] r>0.1 count not increased for this long -> stop discovery
    # [ours] auto: the reflection decision runs at the first settled point (strategy.py) at least this many
    # iterations into discovery (or at the last one before discovery ends): long enough for the reference's refl
    # lr to make reflections show (2000 dropped a mirror at 512 px; docs/performance.md)
    decision_window: int = 6_000
    termination_check_every: int = 100  # [ours] how often the r>0.1 count is taken
    eval_every: int = 5_000  # [ours] periodic test PSNR
    checkpoint_every: int = 5_000  # [ours]
    min_period: int = 10  # [ours] scaled periods never go below this

    def scaled(self, total: int) -> "Schedule":
        """The same phases scaled to ``total`` iterations (boundaries and periods proportional)."""
        f = total / self.total
        out = {}
        for fl in dataclasses.fields(self):
            v = getattr(self, fl.name)
            if fl.name in ("total", "min_period"):
                continue
            if "_every" in fl.name or fl.name in STEP_COUNTS:
                out[fl.name] = max(self.min_period, int(round(v * f)))
            else:
                out[fl.name] = int(round(v * f))
        # These count the optimiser steps reflection needs to grow and show, or colour needs to recover from a
        # sabotage, which a shorter run does not make fewer: they never shrink below the preset's value (the
        # windows also stay within the scaled discovery span; docs/performance.md has the measurements).
        span = max(self.min_period, out["propagation_until"] - out["bootstrap_until"])
        for name in STEP_COUNTS:
            out[name] = max(out[name], getattr(self, name))
        for name in DISCOVERY_WINDOWS:
            out[name] = min(out[name], span)
        return dataclasses.replace(self, total=int(total), **out)


@dataclass
class Densification:
    grad_threshold: float = 0.0002  # [3dgs] mean |dL/dmean2d| in NDC units (pixel gradient x W/2, H/2)
    min_opacity: float = 0.005  # [3dgs] prune below
    percent_dense: float = 0.01  # [3dgs] clone if max scale <= this x extent, else split
    split_count: int = 2  # [3dgs]
    split_scale_divisor: float = 1.6  # [3dgs] (0.8 * N)
    # Screen-size prune (Gaussians whose projected radius exceeded this many pixels since the last densify).
    # [ref]/[3dgs] pass size_thr = 20 px after the bootstrap, but their densification_postfix zeroes max_radii2D
    # before the prune reads it, so the prune never fires (graphdeco-inria/gaussian-splatting#544, #643); applied
    # as written it removes most Gaussians at every densify (docs/performance.md), so it is off in every preset.
    screen_size_prune: bool = False
    max_screen_radius: float = 20.0  # [ref] size_thr (px) after the bootstrap, when screen_size_prune is on
    max_world_scale: float = 0.1  # [3dgs] prune if max scale > this x extent
    max_gaussians: int = 3_000_000  # [ours] growth cap so a run cannot exhaust memory
    # Which 2D-mean gradient the statistic above averages: "color" ([ref]: the base-colour channels only, so on
    # a mirror (r = 0.9) it sees a tenth of the image gradient) or "all" ([ours]: every splatted channel, the
    # normal and strength ones included, i.e. the gradient of the final deferred image).
    grad_channels: str = "color"
    # [ours] after every densification (and at the start) the Gaussians are stored in Morton (Z-curve) order of
    # their means, so the Gaussians of one tile lie near each other in memory and the blend's gathers and
    # gradient adds share cache lines (only the storage order moves). False keeps the order they are appended in.
    spatial_order: bool = True


@dataclass
class Reflection:
    mode: str = "auto"  # [ours] auto | on | off
    init_refl: float = 1e-3  # [ref] refl initialised to 1e-3 (logit)
    refl_floor: float = 1e-3  # [paper]/[ref] floor at propagation and opacity reset
    propagation_opacity: float = 0.9  # [paper]/[ref] opacity raised to at least this
    enlarge_min_refl: float = 0.02  # [ref] scale up the two longest axes of Gaussians with refl >= this
    enlarge_factor: float = 1.5  # [paper]/[ref]
    sabotage_max_refl: float = 0.05  # [ref] (paper: 0.1)
    sabotage_noise: float = 0.4  # [ref] U(-0.4, 0.4) added to the SH DC term
    sabotage_mode: str = "reference"  # [ours] "reference" (DC noise) | "paper" (+-10% colour noise, r <= 0.1)
    paper_sabotage_max_refl: float = 0.1  # [paper]
    paper_sabotage_fraction: float = 0.1  # [paper] +-10% colour noise
    reflective_threshold: float = 0.1  # [paper] a Gaussian counts as reflective above this
    # [ours] auto: reflection is kept when the deferred render beats the same render with a view-independent
    # reflected colour by at least this many dB on the held-out views (strategy.py; the margin and the data it
    # was chosen on: docs/performance.md)
    keep_margin_db: float = 0.08
    decision_views: int = 16
    # [ours] until the decision every k-th training view is held out of training, and the evidence is judged on
    # those views (the environment means are taken on decision_views of the others): a reflection that only
    # fits the training views is no evidence. The final model trains on every view. 0: judge on the fitted views.
    decision_holdout: int = 8
    termination: str = "adaptive"  # [paper] "adaptive" (stop when the count stalls) | "fixed" ([ref] at 24k)
    envmap_resolution: int = 128  # [ref] face size during discovery
    envmap_refine_resolution: int | None = None  # [ours] resample to this face size when refinement starts (None: keep)
    envmap_activation: str = "sigmoid"  # [ref] LDR
    render_mode: str = "deferred"  # [paper] deferred | forward (the ablation)
    # [ours] the deferred pass's Fresnel strength (Schlick's curve, in full where R >= fresnel; kernels/deferred.py);
    # 0: the paper's constant strength. An option for glossy dielectrics: it loses on rough metal (docs/performance.md)
    fresnel: float = 0.0


@dataclass
class Raster:
    # low-pass dilation added to every projected 2D covariance (px^2) in training and in every later render of
    # the scene. [3dgs] 0.3 (EPS2D_3DGS); the quick preset uses less (see preset()).
    eps2d: float = EPS2D_3DGS


@dataclass
class Scope:
    """The sphere domain of real scenes (paper section 4; [ref] --use_env_scope): Gaussians whose centres lie
    outside the sphere are left out of the propagation steps and pay a refl penalty."""

    center: list | None = None  # [x, y, z]; None = no scope
    radius: float = 0.0
    refl_penalty: float = 0.4  # [ref] REFL_MSK_LOSS_W: weight of mean(sigmoid(refl)) over outside Gaussians


@dataclass
class Loss:
    ssim_weight: float = 0.2  # [paper]/[ref] lambda


@dataclass
class Robustness:
    check_every: int = 10  # [ours] iterations between non-finite checks (loss and parameters; one tiny readback)
    snapshot_every: int = 100  # [ours] iterations between in-memory last-good states
    lr_backoff: float = 0.5  # [ours] learning-rate factor for the offending group after a rollback
    max_rollbacks: int = 5  # [ours] consecutive rollbacks without passing the failure point before giving up


@dataclass
class Init:
    random_points: int = 100_000  # [ref] synthetic scenes without points
    random_extent: float = 1.3  # [ref] uniform in [-1.3, 1.3]^3 for NeRF-synthetic scenes, whose camera extent is
    reference_scene_extent: float = 4.4  # [ours] ~1.1 x their 4.0 camera radius: the cube scales with extent / this
    opacity: float = 0.1  # [ref]
    knn: int = 3  # [ref] scale = sqrt(mean squared distance to the 3 nearest neighbours)
    min_scale: float = 1e-7  # [ref] clamp


@dataclass
class TrainConfig:
    preset: str = "synthetic"
    schedule: Schedule = field(default_factory=Schedule)
    lr: LearningRates = field(default_factory=LearningRates)
    densify: Densification = field(default_factory=Densification)
    reflection: Reflection = field(default_factory=Reflection)
    loss: Loss = field(default_factory=Loss)
    init: Init = field(default_factory=Init)
    scope: Scope = field(default_factory=Scope)
    robustness: Robustness = field(default_factory=Robustness)
    raster: Raster = field(default_factory=Raster)
    sh_degree: int = 3  # [ref] max SH degree
    seed: int = 0  # [ref] safe_state seeds with 0
    eval_views: int = 8  # [ours] test views used by the periodic evaluation

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @staticmethod
    def from_dict(d: dict) -> "TrainConfig":
        """A config from its dict form (a checkpoint's, or a preset merged with ``--config``): unknown keys, a wrong
        type or a value out of range (:data:`RANGES`) raise ValueError naming the field."""
        if not isinstance(d, dict):
            raise ValueError(f"the config must be a JSON object, got {type(d).__name__}")
        kinds = dict(schedule=Schedule, lr=LearningRates, densify=Densification, reflection=Reflection, loss=Loss,
                     init=Init, scope=Scope, robustness=Robustness, raster=Raster)  # fmt: skip
        known = {f.name for f in dataclasses.fields(TrainConfig)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown config keys: {sorted(unknown)}")
        kw = {}
        for k, v in d.items():
            if k in kinds:
                if not isinstance(v, dict):
                    raise ValueError(f"{k} must be an object of {kinds[k].__name__} fields, got {v!r}")
                sub_known = {f.name for f in dataclasses.fields(kinds[k])}
                bad = set(v) - sub_known
                if bad:
                    raise ValueError(f"unknown config keys in {k}: {sorted(bad)}")
                kw[k] = kinds[k](**v)
            else:
                kw[k] = v
        cfg = TrainConfig(**kw)
        validate(cfg)
        return cfg


# the string-valued settings and their values (checked when a config is read, not hours into a run)
CHOICES = {
    ("reflection", "mode"): ("auto", "on", "off"),
    ("reflection", "sabotage_mode"): ("reference", "paper"),
    ("reflection", "termination"): ("adaptive", "fixed"),
    ("reflection", "envmap_activation"): tuple(_envmap_kernels.ACTIVATIONS),
    ("reflection", "render_mode"): ("deferred", "forward"),
    ("densify", "grad_channels"): ("color", "all"),
}

# the range of every numeric setting: (lowest, highest, description); None = unbounded. A value of the wrong type
# or outside its range is refused when the config is read (a periodic task every -1 iterations, a probability of
# 2), before anything is written.
_GE0, _GT0, _GE1 = (0, None, ">= 0"), (1e-300, None, "> 0"), (1, None, ">= 1")
_UNIT, _OPEN_UNIT = (0, 1, "in [0, 1]"), (1e-300, 1 - 1e-16, "in (0, 1)")
RANGES = {
    **{("schedule", f.name): _GE0 for f in dataclasses.fields(Schedule)},
    ("schedule", "total"): _GE1, ("schedule", "min_period"): _GE1, ("schedule", "propagation_every"): _GE1,
    ("schedule", "opacity_reset_every"): _GE1, ("schedule", "densify_every"): _GE1,
    ("schedule", "densify_every_during_propagation"): _GE1, ("schedule", "sh_up_every"): _GE1,
    ("schedule", "termination_check_every"): _GE1,
    **{("lr", f.name): _GE0 for f in dataclasses.fields(LearningRates)},
    ("lr", "position_init"): _GT0, ("lr", "position_final"): _GT0, ("lr", "envmap_final"): _GT0,
    ("lr", "rotation_final"): _GT0,
    ("densify", "grad_threshold"): _GE0, ("densify", "min_opacity"): _UNIT, ("densify", "percent_dense"): _GE0,
    ("densify", "split_count"): _GE1, ("densify", "split_scale_divisor"): _GT0, ("densify", "max_screen_radius"): _GE0,
    ("densify", "max_world_scale"): _GT0, ("densify", "max_gaussians"): _GE1,
    ("reflection", "init_refl"): _OPEN_UNIT, ("reflection", "refl_floor"): (0, 1 - 1e-16, "in [0, 1)"),
    ("reflection", "propagation_opacity"): (0, 1 - 1e-16, "in [0, 1)"), ("reflection", "enlarge_min_refl"): _UNIT,
    ("reflection", "enlarge_factor"): _GT0, ("reflection", "sabotage_max_refl"): _UNIT,
    ("reflection", "sabotage_noise"): _GE0, ("reflection", "paper_sabotage_max_refl"): _UNIT,
    ("reflection", "paper_sabotage_fraction"): _GE0, ("reflection", "reflective_threshold"): _OPEN_UNIT,
    ("reflection", "keep_margin_db"): (-1e300, 1e300, "a finite number of dB"), ("reflection", "decision_views"): _GE1,
    ("reflection", "decision_holdout"): _GE0, ("reflection", "fresnel"): _UNIT,
    ("reflection", "envmap_resolution"): _GE1, ("reflection", "envmap_refine_resolution"): _GE1,
    ("raster", "eps2d"): _GE0,
    ("scope", "radius"): _GE0, ("scope", "refl_penalty"): _GE0,
    ("loss", "ssim_weight"): _UNIT,
    ("robustness", "check_every"): _GE1, ("robustness", "snapshot_every"): _GE1,
    ("robustness", "lr_backoff"): (1e-300, 1, "in (0, 1]"), ("robustness", "max_rollbacks"): _GE0,
    ("init", "random_points"): _GE1, ("init", "random_extent"): _GT0, ("init", "reference_scene_extent"): _GT0,
    ("init", "opacity"): _OPEN_UNIT, ("init", "knn"): _GE1, ("init", "min_scale"): _GT0,
    (None, "sh_degree"): (0, 3, "in 0..3"), (None, "seed"): _GE0, (None, "eval_views"): _GE1,
}  # fmt: skip


def _type_ok(value, annotation: str) -> tuple[bool, str]:
    """Whether ``value`` fits a field annotated ``annotation`` (the dataclasses' string annotations), and the
    type's name for the message."""
    kinds = [a.strip() for a in annotation.split("|")]
    if value is None:
        return "None" in kinds, " or ".join(kinds)
    checks = {"int": lambda v: isinstance(v, int) and not isinstance(v, bool),
              "float": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
              "bool": lambda v: isinstance(v, bool), "str": lambda v: isinstance(v, str),
              "list": lambda v: isinstance(v, list)}  # fmt: skip
    names = {"int": "an integer", "float": "a number", "bool": "true or false", "str": "a string", "list": "a list"}
    wanted = [k for k in kinds if k != "None"]
    ok = any(checks[k](value) for k in wanted if k in checks)
    return ok, " or ".join(names.get(k, k) for k in wanted) + (" or null" if "None" in kinds else "")


def with_overrides(cfg: TrainConfig, override: dict) -> TrainConfig:
    """``cfg`` with ``override``'s values: a JSON object of groups and fields as ``--config`` takes
    (``{"reflection": {"fresnel": 0.1}, "sh_degree": 1}``), validated. An unknown key, or a group given as a field or
    the reverse, raises ValueError naming its dotted path (and the closest known key)."""
    if not isinstance(override, dict):
        raise ValueError("the config must be a JSON object")
    return TrainConfig.from_dict(_merged(cfg.to_dict(), override, ""))


def _merged(base: dict, override: dict, prefix: str) -> dict:
    import difflib

    out = dict(base)
    for k, v in override.items():
        path = prefix + str(k)
        if k not in base:
            close = difflib.get_close_matches(str(k), [str(b) for b in base], n=1, cutoff=0.6)
            hint = f" (did you mean {prefix + close[0]}?)" if close else f" (known: {', '.join(map(str, base))})"
            raise ValueError(f"unknown config key {path}{hint}")
        if isinstance(v, dict) and not isinstance(base[k], dict):
            raise ValueError(f"{path} is a config field, not a group, got {v!r}")
        out[k] = _merged(base[k], v, path + ".") if isinstance(v, dict) else v  # a group's scalar: from_dict says
    return out


def validate(cfg: "TrainConfig") -> None:
    """Raise ValueError naming the first field of ``cfg`` with a wrong type or a value outside its range."""
    groups = [(None, cfg)] + [(f.name, getattr(cfg, f.name)) for f in dataclasses.fields(cfg)
                              if dataclasses.is_dataclass(getattr(cfg, f.name))]  # fmt: skip
    for group, obj in groups:
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if dataclasses.is_dataclass(value):
                continue
            where = f.name if group is None else f"{group}.{f.name}"
            ok, kind = _type_ok(value, str(f.type))
            if not ok:
                raise ValueError(f"{where} must be {kind}, got {value!r}")
            if (group, f.name) in CHOICES and value not in CHOICES[group, f.name]:
                raise ValueError(f"{where} must be one of {', '.join(CHOICES[group, f.name])}, got {value!r}")
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                lo, hi, desc = RANGES[group, f.name]
                if not (math.isfinite(value) and value >= lo and (hi is None or value <= hi)):
                    raise ValueError(f"{where} must be {desc}, got {value!r}")
    center = cfg.scope.center
    if center is not None and (len(center) != 3 or not all(
            isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in center)):  # fmt: skip
        raise ValueError(f"scope.center must be null or three numbers [x, y, z], got {center!r}")
    for start, final in (("rotation", "rotation_final"), ("envmap", "envmap_final")):
        if getattr(cfg.lr, final) is not None and not getattr(cfg.lr, start) > 0:
            raise ValueError(f"lr.{start} must be > 0 when lr.{final} decays it, got {getattr(cfg.lr, start)!r}")


def quick_schedule() -> Schedule:
    """[ours] The quick preset: the same phases in 3k iterations for CPU runs and tests. Not a pure scaling of
    the full schedule: reflection strength needs a minimum number of optimiser steps to grow from 1e-3 past
    0.1 (about 800 at the reference's refl lr), so discovery keeps more of the run and its stall window does
    not shrink below that. The reflection decision comes 400 discovery iterations in (docs/performance.md)."""
    return Schedule(total=3_000, bootstrap_until=300, propagation_until=2_000, propagation_every=200,
                    opacity_lr0_iterations=40, opacity_reset_every=600, opacity_reset_white_bg_at=100,
                    densify_from=100, densify_until=2_400, densify_every=50, densify_every_during_propagation=100,
                    sh_up_every=100, termination_window=800, decision_window=400, termination_check_every=20,
                    eval_every=500,
                    checkpoint_every=1_000)  # fmt: skip


PRESETS = ("synthetic", "real", "quick")


def preset(name: str, iterations: int | None = None) -> TrainConfig:
    """``synthetic`` (the full 61k schedule) or ``quick`` (:func:`quick_schedule`, for CPU runs and tests).
    ``iterations`` rescales the preset's schedule to that total (every boundary and period proportionally,
    except that the discovery windows, the propagation period and the opacity freeze never shrink below the
    preset's values, and the windows stay within the discovery span)."""
    if name == "synthetic":
        # [ref] their NeRF-synthetic launch line passes --densification_interval_when_prop 100 (the 500 default
        # is what the real scenes run with)
        cfg = TrainConfig(preset=name, schedule=dataclasses.replace(Schedule(), densify_every_during_propagation=100))
        # [ours] coarse to fine: a 32^2 map through discovery, resampled to 128^2 when refinement starts; it won on
        # the 512 px validation split of every specular scene (docs/performance.md, "the coarse-to-fine map")
        cfg.reflection.envmap_resolution = 32
        cfg.reflection.envmap_refine_resolution = 128
        # [ours] with that map the held-out gains at the decision are >= 0.58 dB on every specular timeline at 512 px
        # and on lego and <= 0.10 on every diffuse one; at 256 px they overlap (0.11 against 0.14), and the margin
        # sits between the 256 px values it was chosen on (0.17 against 0.13; docs/performance.md)
        cfg.reflection.keep_margin_db = 0.15
    elif name == "real":
        # [ref] real scenes: --longer_prop_iter 36000 --use_env_scope: 97k in all, propagation to 60k,
        # densification to 66k (the scope itself comes from --scope)
        cfg = TrainConfig(preset=name, schedule=dataclasses.replace(Schedule(), total=97_000,
                                                                    propagation_until=60_000, densify_until=66_000))
    elif name == "quick":
        # [ours] CPU-scale runs (64-256 px, 3k iterations); each choice below is measured in docs/performance.md
        cfg = TrainConfig(preset=name, schedule=quick_schedule())
        cfg.init.random_points = 20_000  # fewer points for small images
        # discovery in ~1700 steps: refl must cross 0.1 within a few hundred (Adam moves ~lr per step in logit
        # space; the reference's 0.006 needs ~800), normals must turn by tens of degrees, and a 16^2 cube map
        # (still finer than what a small mirror resolves) is learnt from far fewer samples than a 128^2 one
        cfg.lr.refl = 25 * LearningRates().refl
        cfg.lr.rotation = 5 * LearningRates().rotation
        cfg.reflection.envmap_resolution = 16
        # coarse-to-fine: refinement continues on the map resampled to 32^2 with a decaying rate
        cfg.reflection.envmap_refine_resolution = 32
        cfg.lr.envmap_final = 0.1 * LearningRates().envmap
        # the rotation rate decays 50x over refinement: at the large rate above Adam's steps keep jittering
        # converged normals
        cfg.lr.rotation_final = 0.02 * cfg.lr.rotation
        cfg.densify.grad_threshold = 2.5 * Densification().grad_threshold  # ~13k instead of ~40k Gaussians
        # densify on the gradient of the final image: the base colour's, (1 - r) of it, is a tenth on a mirror,
        # whose few large discs then never split
        cfg.densify.grad_channels = "all"
        # less dilation at CPU sizes: 0.3 px^2 blurs every silhouette of a small image (a box-filtered edge has
        # variance 1/12 px^2), while the dilation also averages the normal map
        cfg.raster.eps2d = 0.2
    else:
        raise ValueError(f"unknown preset {name!r}: synthetic, real or quick")
    if name == "quick":  # the decay spans the same share of the run as in the full schedule
        cfg.lr.position_max_steps = round(cfg.lr.position_max_steps * cfg.schedule.total / FULL_SCHEDULE_ITERATIONS)
    if iterations is not None:
        if iterations <= 0:
            raise ValueError("--iterations must be positive")
        base_total = cfg.schedule.total
        cfg.schedule = cfg.schedule.scaled(iterations)
        cfg.lr.position_max_steps = max(1, round(cfg.lr.position_max_steps * iterations / base_total))
    return cfg

