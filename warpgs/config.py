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

from .kernels import deferred as _deferred_kernels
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


DISCOVERY_WINDOWS = ("termination_window", "diffuse_window")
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
    # [ours] auto: at least this many iterations into discovery the diffuse check runs once. At the reference's
    # refl lr the built-in reflective scene (32 px, synthetic preset, reflection on) first renders strength
    # > 0.1 on 1 % of its foreground ~2500 iterations into discovery and on 18 % at 6000, the diffuse scene on
    # <= 0.3 % up to 8000 (benchmarks/diffuse_timeline.py); 3000 called the reflective scene diffuse.
    diffuse_window: int = 6_000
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
        # windows also stay within the scaled discovery span). Scaled down, the windows called the reflective
        # scene diffuse (synthetic preset at 9000 its, 400 px, on an H100; quick at 1000 its, 64 px: 0.6 %
        # reflective pixels 133 iterations into discovery, 23-39 % at 400 in the 3000-iteration runs), and a
        # propagation every 67 iterations left no time to recover (quick at 1000 its, 64 px: 12.1 dB; every 200:
        # 24.1 dB).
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
    # before the prune reads it, so the prune never fires (the 3DGS authors confirm: graphdeco-inria/
    # gaussian-splatting#544, #643; their published results depend on it staying off). Applied as written it
    # removed ~80 % of the Gaussians at every densify on the built-in 800x800 scene (5400 of 7000 every 100
    # iterations, test PSNR 28.4 -> 18.9 by 30k; benchmarks/results/trace_cuda_h200_screen_prune.json). Off by
    # default in every preset (quick too: built-in reflective scene, 96 px, quality_builtin: auto 29.04 / off 27.79
    # dB without it, 28.70 / 27.88 with it); True applies it as the papers describe.
    screen_size_prune: bool = False
    max_screen_radius: float = 20.0  # [ref] size_thr (px) after the bootstrap, when screen_size_prune is on
    max_world_scale: float = 0.1  # [3dgs] prune if max scale > this x extent
    max_gaussians: int = 3_000_000  # [ours] growth cap so a run cannot exhaust memory
    # Which 2D-mean gradient the statistic above averages: "color" ([ref]: the base-colour channels only, so on
    # a mirror (r = 0.9) it sees a tenth of the image gradient), "color_normal" ([ours]: base colour and normal
    # channels) or "all" ([ours]: every splatted channel, the normal and strength ones included, i.e. the
    # gradient of the final deferred image).
    grad_channels: str = "color"
    # [ours] after every densification (and at the start) the Gaussians are stored in Morton (Z-curve) order of
    # their means, so the Gaussians of one tile lie near each other in memory and the blend's gathers and
    # gradient adds hit the cache (the math is unchanged: only the storage order moves). False keeps the order
    # the densification appends in.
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
    # [ours] auto: diffuse_window iterations into discovery the rendered strength decides (a few Gaussians above
    # 0.1 are not evidence: sabotage and SH degree 0 make any scene grow some). Reflective when at least this
    # share of foreground pixels (alpha > 0.5) of a fixed sample of training views renders strength above
    # diffuse_pixel_strength. Measured (benchmarks/diffuse_evidence.py on quality_builtin runs, quick preset,
    # 96 px, checkpoints at 1000-3000 its): reflective scene 19-45 % of pixels above 0.5, diffuse scene
    # (reflection kept on) 0.00-0.06 %.
    # The synthetic preset (the reference's refl lr, which needs ~1150 visible steps to carry a Gaussian from 1e-3 to
    # 0.5) uses the paper's reflective threshold 0.1; quick (25x the lr) 0.5, as measured above.
    diffuse_pixel_strength: float = 0.1
    diffuse_min_pixel_fraction: float = 0.01
    termination: str = "adaptive"  # [paper] "adaptive" (stop when the count stalls) | "fixed" ([ref] at 24k)
    envmap_resolution: int = 128  # [ref] face size during discovery
    envmap_refine_resolution: int | None = None  # [ours] resample to this face size when refinement starts (None: keep)
    envmap_activation: str = "sigmoid"  # [ref] LDR
    render_mode: str = "deferred"  # [paper] deferred | forward (the ablation)
    # how the deferred pass shades partly covered pixels (kernels/deferred.py): "reference" ([paper]/[ref]:
    # (1 - R) C + R E on the colour with the background already in it) | "coverage" ([ours]: the covered part
    # only, the background passes through). Built-in reflective scene, quick, 96 px (benchmarks/quality_builtin.py):
    # reference 29.04 dB, coverage 28.67 (silhouette band 20.2 vs 19.8 dB on the sphere): no gain, so the paper's.
    deferred_blend: str = "reference"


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
    ("reflection", "deferred_blend"): tuple(_deferred_kernels.BLENDS),
    ("densify", "grad_channels"): ("color", "color_normal", "all"),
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
    ("reflection", "diffuse_pixel_strength"): _UNIT, ("reflection", "diffuse_min_pixel_fraction"): _UNIT,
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
    not shrink below that. The diffuse window (400) is 5x the 80 discovery iterations after which the built-in
    reflective scene first has a Gaussian above r > 0.1 (96 px)."""
    return Schedule(total=3_000, bootstrap_until=300, propagation_until=2_000, propagation_every=200,
                    opacity_lr0_iterations=40, opacity_reset_every=600, opacity_reset_white_bg_at=100,
                    densify_from=100, densify_until=2_400, densify_every=50, densify_every_during_propagation=100,
                    sh_up_every=100, termination_window=800, diffuse_window=400, termination_check_every=20, eval_every=500,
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
    elif name == "real":
        # [ref] real scenes: --longer_prop_iter 36000 --use_env_scope: 97k in all, propagation to 60k,
        # densification to 66k (the scope itself comes from --scope)
        cfg = TrainConfig(preset=name, schedule=dataclasses.replace(Schedule(), total=97_000,
                                                                    propagation_until=60_000, densify_until=66_000))
    elif name == "quick":
        cfg = TrainConfig(preset=name, schedule=quick_schedule())
        cfg.init.random_points = 20_000  # [ours] fewer points for small CPU runs
        # [ours] CPU-scale discovery (benchmarks/quality_builtin.py, built-in reflective scene at 96 px, 3k its):
        # refl must cross 0.1 within a few hundred steps (Adam moves ~lr per step in logit space: 0.15 -> ~30
        # steps from 1e-3; the reference's 0.006 needs ~800), normals must turn by tens of degrees in the ~1700
        # steps of discovery (rotation lr 5x), and a 16-texel cube map (6 x 16^2 texels, still finer than what a
        # 96 px mirror sphere resolves) is learnt from far fewer samples than the reference's 128: together the
        # reflective-object normal error falls from ~38 to ~10 degrees. A higher densification threshold keeps
        # the 64-96 px scenes at ~13k instead of ~40k Gaussians (quality_builtin, 96 px, 3k its, 1x / 2.5x:
        # reflective auto 29.61 / 29.19 dB, off 28.37 / 28.09 in 1.2-1.45x the time; diffuse auto 35.81 /
        # 36.48, off 36.01 / 36.10; results/quality_builtin_s10_grad1x_protocol.json, _s9_eps02.json).
        cfg.lr.refl = 25 * LearningRates().refl
        cfg.lr.rotation = 5 * LearningRates().rotation
        cfg.reflection.envmap_resolution = 16
        # coarse-to-fine: refinement continues on the map resampled to 32^2 with a decaying rate (built-in
        # reflective scene, 96 px, 3k its: 29.07 dB test PSNR; resampled to 48^2: 28.95 with the decay, 28.57
        # without)
        cfg.reflection.envmap_refine_resolution = 32
        cfg.lr.envmap_final = 0.1 * LearningRates().envmap
        # [ours] the rotation rate decays 50x over refinement, like the env map's: with the large rate above,
        # Adam's steps keep jittering the normals once they have converged (quality_builtin, 96 px, reflective
        # auto, seeds 0 / 1 / 2: 29.19 / 28.57 / 30.03 dB constant, 29.69 / 28.94 / 30.48 with this decay;
        # 200x: 29.58 / 28.58; decaying the refl-strength rate 50x too: 29.57 / 28.82 / 30.28; 250x both: 29.35;
        # the scale and SH rates too: 29.05, off 25.42; the opacity rate: 29.47; the env map's to 0.02x instead of
        # 0.1x: 29.58 / 28.67; results/quality_builtin_s11*.json)
        cfg.lr.rotation_final = 0.02 * cfg.lr.rotation
        cfg.densify.grad_threshold = 2.5 * Densification().grad_threshold
        # [ours] densify on the gradient of the final image: the base colour's gradient alone, (1 - r) of it, is a
        # tenth on the mirror, whose few large discs (~560 on the sphere, 0.055 long axis: +-9 deg of normal across
        # one) then never split (quality_builtin, 96 px, reflective auto, seeds 0 / 1 / 2: 29.69 / 28.94 / 30.48
        # dB "color", 30.01 / 30.18 / 29.97 "all", 13k -> 30k Gaussians, off unchanged; diffuse auto 36.05 ->
        # 36.28, off 36.22; "all" at a 1.6x threshold: 29.88, 17k; the colour statistic at half the threshold: 29.59,
        # 31k; at 0.4x / 0.2x percent_dense: 29.39 / 29.18; results/quality_builtin_s12_*.json). 128 px: 29.74 ->
        # 31.00 (off 27.71). It costs time everywhere (96 px: 138 -> 178 s) and at 64 px also quality (28.83 ->
        # 28.42 dB, 13k -> 32k Gaussians; results/run_time_vs_error_cpu.json). "color_normal" (strength left out):
        # 96 px 30.13 / 29.56 / 30.23 dB, 27k Gaussians; 64 px 28.69, 30k (results/quality_builtin_s13_cn*.json)
        cfg.densify.grad_channels = "all"
        cfg.reflection.diffuse_pixel_strength = 0.5  # [ours] the quick-preset evidence above
        # [ours] less dilation at CPU sizes: a box-filtered edge (the generator's 3x3 supersampling, like any
        # camera's pixel) has variance 1/12 px^2, and 0.3 blurs every silhouette of a 64-160 px image; but the
        # dilation also averages the normal map (mirror-sphere normal error at 0.3 / 0.1: 5.5 / 9.0 deg).
        # benchmarks/quality_builtin.py, 96 px, 3000 its, eps2d 0.3 / 0.2 / 0.1: reflective auto 28.77 / 29.19 /
        # 29.01 dB, off 27.79 / 28.09 / 28.41, reflective normal error 9.4 / 9.3 / 11.4 deg; diffuse auto
        # 34.71 / 36.48 / 36.98, off 35.03 / 36.10 / 37.24 (results/quality_builtin_s9_eps0*.json)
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

