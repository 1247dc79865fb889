"""Coarse-to-fine env map (resampled at the start of refinement), the env-map learning-rate decay, the
per-stage profiler and the warp-lane helpers' CPU semantics."""

import numpy as np
import pytest
import warp as wp

import warpgs
from warpgs import checkpoint as ckpt
from warpgs import profiling
from warpgs.kernels import envmap as _k
from warpgs.runner import run_training
from warpgs.train import Phase, Trainer

from test_trainer import _dataset, _tiny_config


def _lookup(env, dirs):
    return env.lookup(dirs, activation="identity")


def test_resample_same_resolution_is_identity():
    env = warpgs.EnvMap.random(8, seed=3)
    same = env.resampled(8)
    np.testing.assert_allclose(same.raw.numpy(), env.raw.numpy(), atol=1e-6)
    assert same.activation == env.activation


@pytest.mark.parametrize("L,L2", [(4, 8), (8, 24), (16, 48)])
def test_upsampled_texels_are_the_coarse_lookup(L, L2):
    """Every new texel holds the coarse map's seamless bilinear value in its direction (edges and corners
    included), so the upsampled map renders what the coarse one did, up to the new map's own filtering."""
    env = warpgs.EnvMap.random(L, seed=1)
    fine = env.resampled(L2)
    dirs = _k.texel_directions_numpy(L2).reshape(-1, 3)
    np.testing.assert_allclose(fine.raw.numpy().reshape(-1, 3), _lookup(env, dirs), atol=1e-5)
    # a smooth map stays (almost) the same function of direction
    x = np.random.default_rng(0).normal(size=(500, 3))
    smooth = warpgs.EnvMap.from_values(0.5 + 0.4 * np.tanh(_k.texel_directions_numpy(L)[..., [2, 0, 1]]))
    a, b = _lookup(smooth, x), _lookup(smooth.resampled(L2), x)
    # re-filtering error shrinks ~ 1 / L^2 (observed max 0.057, 0.0039, 0.00029 on a 2.8 range)
    assert np.abs(a - b).max() < {4: 0.08, 8: 0.006, 16: 5e-4}[L]


def test_refinement_upsamples_the_env_map_and_resume_keeps_it(tmp_path):
    data = _dataset()
    cfg = _tiny_config(mode="on", envmap_refine_resolution=16)
    cfg.lr.envmap_final = cfg.lr.envmap * 0.1
    cfg.lr.rotation_final = cfg.lr.rotation * 0.02
    events = []
    t = Trainer(data, cfg, "cpu", log=events.append)
    while t.phase != Phase.REFINEMENT:
        t.step()
    assert t.envmap.resolution == 16 and t.opt.param("envmap") is t.envmap.raw
    assert any(e["event"] == "envmap_refined" and e["resolution"] == [8, 16] for e in events)
    lrs, rotation_lrs, refl_lrs = [], [], []
    while t.iteration < cfg.schedule.total:
        t.step()
        lrs.append(t.opt.get_lr("envmap"))
        rotation_lrs.append(t.opt.get_lr("quats"))
        refl_lrs.append(t.opt.get_lr("refl_logits"))
    assert lrs[0] > lrs[-1] and lrs[-1] == pytest.approx(cfg.lr.envmap_final, rel=0.05)
    # the same decay for the rotation; the other rates stay constant
    assert rotation_lrs[0] > rotation_lrs[-1] and rotation_lrs[-1] == pytest.approx(cfg.lr.rotation_final, rel=0.1)
    assert refl_lrs[0] == refl_lrs[-1] == cfg.lr.refl
    # checkpoint written after the refine resumes at the fine resolution
    a = run_training(data, cfg, str(tmp_path / "a"), "cpu", progress=False)
    meta, arrays = ckpt.load(a["checkpoint"])
    t2 = Trainer(data, cfg, "cpu")
    t2.load_state(meta, arrays)
    assert t2.envmap.resolution == 16


def test_profiler_collects_the_stages():
    data = _dataset(n_train=2, n_test=1)
    t = Trainer(data, _tiny_config(mode="on"), "cpu")
    for _ in range(t.schedule.bootstrap_until + 1):
        t.step()
    with profiling.collect() as stages:
        t.step()
    for name in ("projection_sh", "binning_sort", "blend_forward", "deferred_forward", "loss", "blend_backward",
                 "deferred_backward", "projection_sh_backward", "adam"):
        assert stages.get(name, 0.0) > 0.0, name
    t.step()  # outside collect(): no effect
    assert profiling._active is None


def test_profiling_gives_nested_time_to_the_outer_stage_and_counts_calls():
    calls = {}
    with profiling.collect(calls) as stages:
        with profiling.stage("densify", "cpu"):
            with profiling.stage("adam", "cpu"):  # (inside another stage: the outer one's time)
                pass
        with profiling.suspended():
            with profiling.stage("blend_forward", "cpu"):
                pass
        tok = profiling.begin("cpu")
        profiling.end(tok, "densify")
    assert set(stages) == {"densify"} and calls == {"densify": 2}
    assert profiling._depth == 0 and profiling._active is None


from warpgs.kernels.warp_lanes import lane_any, lane_leader, lane_max, lane_sum  # noqa: E402


@wp.kernel
def _lanes_probe(x: wp.array(dtype=float), i: wp.array(dtype=int), out: wp.array(dtype=float),
                 out_i: wp.array(dtype=int)):  # fmt: skip
    t = wp.tid()
    out[t] = lane_sum(x[t])
    out_i[t] = lane_max(i[t]) * 100 + lane_any(i[t]) * 10 + lane_leader()


def test_lane_helpers_are_identities_on_cpu():
    k = _lanes_probe
    x = wp.array(np.arange(40, dtype=np.float32), dtype=float)
    i = wp.array(np.arange(40) % 3, dtype=int)
    out, out_i = wp.empty(40, dtype=float), wp.empty(40, dtype=int)
    wp.launch(k, dim=40, inputs=[x, i], outputs=[out, out_i])
    np.testing.assert_array_equal(out.numpy(), np.arange(40))
    np.testing.assert_array_equal(out_i.numpy(), (np.arange(40) % 3) * 100 + (np.arange(40) % 3 > 0) * 10 + 1)


@pytest.mark.skipif(not wp.is_cuda_available(), reason="no CUDA device")
def test_lane_helpers_reduce_over_a_cuda_warp():
    k = _lanes_probe
    n = 64
    xs = np.arange(n, dtype=np.float32)
    ii = np.zeros(n, np.int64)
    ii[5] = 7  # only the first warp has a non-zero
    x, i = wp.array(xs, dtype=float, device="cuda"), wp.array(ii, dtype=int, device="cuda")
    out, out_i = wp.empty(n, dtype=float, device="cuda"), wp.empty(n, dtype=int, device="cuda")
    wp.launch(k, dim=n, inputs=[x, i], outputs=[out, out_i], device="cuda")
    o, oi = out.numpy(), out_i.numpy()
    np.testing.assert_allclose(o[:32], xs[:32].sum())
    np.testing.assert_allclose(o[32:], xs[32:].sum())
    lead = (np.arange(n) % 32 == 0).astype(int)
    np.testing.assert_array_equal(oi[:32], 700 + 10 + lead[:32])
    np.testing.assert_array_equal(oi[32:], lead[32:])
