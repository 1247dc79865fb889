"""Continuing trained Gaussians (``warpgs train --init-ply``): the config of a run that refines a finished
model instead of restarting it.

A trained scene has already been through the bootstrap, discovery and densification; starting them again
(SH degree 0, colour-only render, opacity resets) undoes it (from a 30.25 dB PLY, 11.6 dB after 30
iterations). A continuation runs refinement only, from the first iteration: every SH band the model carries in
use, the learning rates at the values the schedule ends with (positions at ``lr.position_final``, rotations and
the env map at their ``*_final`` rates where the preset decays them; the others are constant anyway), no
densification, no opacity reset, no normal propagation, and the model's own render settings (dilation, render
mode). With an env map it goes on rendering deferred reflection with that map; without one
(a scene trained with reflection off, or another tool's 3DGS PLY, which has no reflection strengths) it is plain
3DGS refinement.
"""

from __future__ import annotations

import copy
import dataclasses

from .config import TrainConfig, validate


def continuation_config(cfg: TrainConfig, *, sh_degree: int, reflection: bool, eps2d: float,
                        render_mode: str | None = None, fresnel: float = 0.0) -> TrainConfig:
    """``cfg`` (a preset, possibly with ``--config`` and ``--iterations``) turned into a continuation of a model of
    SH degree ``sh_degree`` trained with dilation ``eps2d`` and Fresnel gate ``fresnel``; ``reflection``: the
    model has an env map to go on with. The schedule's total, periodic evaluation and checkpoints stay ``cfg``'s."""
    c = copy.deepcopy(cfg)
    c.schedule = dataclasses.replace(c.schedule, bootstrap_until=0, propagation_until=0, densify_until=0,
                                     opacity_reset_white_bg_at=0)  # fmt: skip
    lr = c.lr
    lr.position_init = lr.position_final
    if lr.rotation_final is not None:
        lr.rotation, lr.rotation_final = lr.rotation_final, None
    if lr.envmap_final is not None:
        lr.envmap, lr.envmap_final = lr.envmap_final, None
    c.sh_degree = int(sh_degree)
    c.raster.eps2d = float(eps2d)
    c.reflection.fresnel = float(fresnel)
    c.reflection.mode = "on" if reflection else "off"
    c.reflection.envmap_refine_resolution = None
    if render_mode is not None:
        c.reflection.render_mode = render_mode
    validate(c)  # a PLY's SH degree or settings beyond what warpgs renders: ValueError naming the field
    return c
