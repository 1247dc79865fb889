"""The sphere domain: auto estimate, validation, the outside refl penalty and the propagation exclusion."""

import numpy as np
import pytest
import warp as wp

import warpgs
from warpgs.dataset import DatasetError
from warpgs.kernels import sphere_domain as ks
from warpgs.sphere_domain import estimate_scope, parse_scope, validate_scope
from warpgs.train import Trainer

from test_trainer import _dataset, _tiny_config


@pytest.fixture(scope="module")
def data():
    return _dataset(n_train=6, n_test=1)


def test_auto_scope_finds_where_the_cameras_look(data):
    center, radius = estimate_scope(data)
    assert np.linalg.norm(center) < 0.05  # the tiny scenes' cameras all look at the origin
    assert 1.5 < radius < 2.5  # half the camera distance (4)
    validate_scope(data, center, radius)
    assert parse_scope("auto") is None
    c, r = parse_scope("1,2,3,0.5")
    assert c.tolist() == [1, 2, 3] and r == 0.5
    for bad in ("1,2,3", "1,2,3,-1", "a,b,c,d", "1,2,3,nan"):
        with pytest.raises(ValueError, match="--scope"):
            parse_scope(bad)


def test_scope_without_camera_target_is_refused(data):
    with pytest.raises(DatasetError, match="contains no camera target"):
        validate_scope(data, np.array([40.0, 0.0, 0.0]), 0.5)


def test_outside_refl_penalty_gradient():
    rng = np.random.default_rng(0)
    means = rng.uniform(-2, 2, (300, 3)).astype(np.float32)
    logits = rng.normal(size=300).astype(np.float32)
    c, r, w = np.array([0.2, -0.1, 0.3]), 1.2, 0.4
    outside = ((means - c) ** 2).sum(1) > r * r
    count = wp.zeros(1, dtype=wp.int32)
    m = wp.array(means, dtype=wp.vec3)
    wp.launch(ks.count_outside, dim=300, inputs=[m, wp.vec3(*c), r * r], outputs=[count])
    grad = wp.array(np.ones(300, np.float32), dtype=float)
    wp.launch(ks.add_outside_refl_penalty, dim=300, inputs=[m, wp.vec3(*c), r * r, wp.array(logits, dtype=float), w,
              count], outputs=[grad])  # fmt: skip
    s = 1 / (1 + np.exp(-logits.astype(np.float64)))
    expect = 1.0 + np.where(outside, w / outside.sum() * s * (1 - s), 0.0)  # d/dlogit of w * mean_outside sigmoid
    assert count.numpy()[0] == outside.sum()
    np.testing.assert_allclose(grad.numpy(), expect, rtol=1e-5)


def test_propagation_leaves_outside_gaussians_alone(data):
    cfg = _tiny_config(mode="on")
    cfg.scope.center, cfg.scope.radius = [0.0, 0.0, 0.0], 0.6
    t = Trainer(data, cfg, "cpu")
    before = t.gaussians.to_numpy()
    inside = (before["means"] ** 2).sum(1) <= 0.36
    assert 0 < inside.sum() < len(inside)
    t.strategy.normal_propagation(t, 1000)
    after = t.gaussians.to_numpy()
    for k in ("opacity_logits", "refl_logits", "log_scales", "sh"):
        np.testing.assert_array_equal(after[k][~inside], before[k][~inside], err_msg=k)
    assert np.all(after["opacity_logits"][inside] >= warpgs.model.logit(0.9) - 1e-5)
