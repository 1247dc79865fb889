"""Normal propagation against a reference of the same step on whole host copies of every parameter: the step
downloads only what it reads (the SH's DC column alone), and must leave the same parameters, bit for bit."""

import copy
import math

import numpy as np
import pytest

import warpgs
from warpgs.model import SH_C0, logit
from warpgs.train import Trainer

from test_trainer import _dataset, _tiny_config


@pytest.fixture(scope="module")
def data():
    return _dataset(n_train=4, n_test=1)


def reference_propagation(p: dict, rc, rng, inside: np.ndarray) -> dict:
    """The step of ``Strategy.normal_propagation`` on full numpy copies (float32 parameters, float64 arithmetic
    where numpy promotes, as the step does)."""
    out = {k: v.copy() for k, v in p.items()}
    refl = 1.0 / (1.0 + np.exp(-p["refl_logits"].astype(np.float64)))
    out["opacity_logits"] = np.where(inside, np.maximum(p["opacity_logits"], logit(rc.propagation_opacity)),
                                     p["opacity_logits"]).astype(np.float32)  # fmt: skip
    out["refl_logits"] = np.where(inside, np.maximum(p["refl_logits"], logit(rc.refl_floor)),
                                  p["refl_logits"]).astype(np.float32)  # fmt: skip
    ls = p["log_scales"].copy()
    enlarge = inside & (refl >= rc.enlarge_min_refl)
    bump = np.full(ls.shape, math.log(rc.enlarge_factor))
    bump[np.arange(len(ls)), np.argmin(ls, axis=1)] = 0.0
    ls[enlarge] += bump[enlarge]
    out["log_scales"] = ls
    if rc.sabotage_mode == "paper":
        victims = inside & (refl <= rc.paper_sabotage_max_refl)
        noise = rng.uniform(-rc.paper_sabotage_fraction, rc.paper_sabotage_fraction, (len(ls), 3)) / SH_C0
    else:
        victims = inside & (refl <= rc.sabotage_max_refl)
        noise = rng.uniform(-rc.sabotage_noise, rc.sabotage_noise, (len(ls), 3))
    out["sh"][victims, 0] += noise[victims]
    return out


@pytest.mark.parametrize("sabotage", ["reference", "paper"])
def test_propagation_matches_reference(data, device, sabotage):
    cfg = _tiny_config(mode="on", sabotage_mode=sabotage)
    cfg.scope.center, cfg.scope.radius = [0.0, 0.0, 0.0], 0.6
    t = Trainer(data, cfg, device)
    p = t.gaussians.to_numpy()
    rng = np.random.default_rng(3)  # strengths on both sides of every threshold, SH in every band
    p["refl_logits"] = rng.normal(-2.0, 2.5, p["refl_logits"].shape).astype(np.float32)
    p["sh"] = rng.normal(0.0, 0.5, p["sh"].shape).astype(np.float32)
    p["opacity_logits"] = rng.normal(0.0, 3.0, p["opacity_logits"].shape).astype(np.float32)
    for k in ("refl_logits", "sh", "opacity_logits"):
        t.assign(k, p[k])
    p = {k: v.copy() for k, v in t.gaussians.to_numpy().items()}
    inside = (p["means"].astype(np.float64) ** 2).sum(1) <= 0.36
    refl = 1.0 / (1.0 + np.exp(-p["refl_logits"].astype(np.float64)))
    assert 0 < inside.sum() < len(inside)
    assert (inside & (refl >= cfg.reflection.enlarge_min_refl)).any() and (inside & (refl <= 0.05)).any()
    want = reference_propagation(p, cfg.reflection, copy.deepcopy(t.rng), inside)
    t.strategy.normal_propagation(t, 1000)
    got = t.gaussians.to_numpy()
    for k in warpgs.model.PARAM_NAMES:
        np.testing.assert_array_equal(got[k], want[k], err_msg=k)
    assert not np.array_equal(got["sh"][:, 0], p["sh"][:, 0])  # (the noise landed)
    np.testing.assert_array_equal(got["sh"][:, 1:], p["sh"][:, 1:])
