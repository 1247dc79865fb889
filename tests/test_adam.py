"""Adam over parameter groups (warpgs.optim / kernels/adam.py) against torch.optim.Adam(eps=1e-15) in float64.

Tolerances (float32 state vs float64 torch from the same float32 start and gradients):
- params: rtol 1e-5, atol 1e-8; the displacement ``p_t - p_0`` (the part Adam computes): rtol 1e-4 plus
  1e-6 of its max plus ``t 2^-24 |p|`` (the float32 rounding of ``p`` at each of the t steps, which is all the
  error a small-lr displacement has);
- moments m, v: rtol 1e-5 plus 1e-7 of their max (a component can cancel to ~0 by chance).
Row surgery, lr = 0 and the no-gradient path are exact (bitwise) where no arithmetic is involved.
"""

import math

import numpy as np
import pytest
import torch
import warp as wp

from warpgs._warp import init_warp
from warpgs.optim import Adam, expon_lr, flat_f32

init_warp()

DEVICES = [
    "cpu",
    pytest.param("cuda", marks=[pytest.mark.cuda,
                                pytest.mark.skipif(not wp.is_cuda_available(), reason="no CUDA device")]),
]  # fmt: skip

EPS = 1e-15
N = 40

# name -> (warp dtype, trailing shape of the Warp array, floats per row, lr)
SPECS = {
    "means": (wp.vec3, (), 3, 1.6e-4),
    "opacities": (wp.float32, (), 1, 0.05),
    "quats": (wp.vec4, (), 4, 1e-3),
    "sh": (wp.vec3, (16,), 48, 2.5e-3),
    "extra": (wp.float32, (5,), 5, 1e-2),
}


def _make(name, n, device, rng, spec=None):
    dtype, trail, row, _ = spec or SPECS[name]
    a = rng.standard_normal((n, row)).astype(np.float32)
    if dtype in (wp.vec3, wp.vec4):
        a = a.reshape((n,) + trail + (row // int(np.prod(trail, dtype=int)),))
    else:
        a = a.reshape((n,) + trail)
    return wp.array(a, dtype=dtype, device=device)


def _flat_np(a):
    return flat_f32(a).numpy().astype(np.float64)


class TorchAdam:
    """float64 torch.optim.Adam over flat copies of the groups."""

    def __init__(self, opt: Adam, names=None):
        names = names or list(opt.groups)
        self.p = {k: torch.tensor(_flat_np(opt.param(k)), dtype=torch.float64) for k in names}
        self.opt = torch.optim.Adam([{"params": [self.p[k]], "lr": opt.get_lr(k)} for k in names],
                                    betas=(0.9, 0.999), eps=EPS)  # fmt: skip
        self.names = names

    def set_lr(self, name, lr):
        self.opt.param_groups[self.names.index(name)]["lr"] = lr

    def step(self, grads):
        for k, p in self.p.items():
            g = grads.get(k)
            p.grad = None if g is None else torch.tensor(g, dtype=torch.float64)
        self.opt.step()

    def state(self, k):
        st = self.opt.state[self.p[k]]
        return st["exp_avg"].numpy(), st["exp_avg_sq"].numpy(), int(st["step"])


def _grads(opt, rng, names=None, device=None):
    """Random float32 gradients as numpy (flat) and as Warp arrays shaped like the params."""
    g_np, g_wp = {}, {}
    for k in names or opt.groups:
        p = opt.param(k)
        n = flat_f32(p).shape[0]
        g = rng.standard_normal(n).astype(np.float32) * rng.choice([1e-3, 1.0, 30.0])
        g_np[k] = g.astype(np.float64)
        g_wp[k] = wp.array(g, dtype=float, device=p.device)  # a flat gradient is accepted for any param shape
    return g_np, g_wp


def _close(a, e, name, rtol=1e-5, atol=0.0, atol_frac=0.0):
    a, e = np.asarray(a, np.float64), np.asarray(e, np.float64)
    lim = rtol * np.abs(e) + atol + atol_frac * (np.abs(e).max() if e.size else 0.0)  # atol may be an array
    err = np.abs(a - e)
    assert (err <= lim).all(), f"{name}: max|diff|={err.max():.3g}, worst ratio {(err / lim).max():.3g}"


def _check_against(opt, tref, p0=None):
    for k in tref.names:
        p = _flat_np(opt.param(k))
        e = tref.p[k].detach().numpy()
        _close(p, e, f"{k}.param", atol=1e-8)
        m_e, v_e, step_e = tref.state(k)
        if p0 is not None:  # plus one float32 rounding of p per step (2^-24 |p| each)
            _close(p - p0[k], e - p0[k], f"{k}.displacement", rtol=1e-4, atol_frac=1e-6,
                   atol=step_e * 2.0**-24 * np.abs(e))
        m, v = opt.moments(k)
        _close(m.numpy(), m_e, f"{k}.m", atol_frac=1e-7)
        _close(v.numpy(), v_e, f"{k}.v", atol_frac=1e-7)
        assert opt.step_count(k) == step_e


def _new_opt(device, seed=0, names=None):
    rng = np.random.default_rng(seed)
    opt = Adam(eps=EPS)
    arrays = {}
    for k in names or SPECS:
        arrays[k] = _make(k, N, device, rng)
        opt.add_group(k, arrays[k], SPECS[k][3])
    return opt, arrays, rng


@pytest.mark.parametrize("device", DEVICES)
def test_steps_match_torch(device):
    opt, arrays, rng = _new_opt(device)
    tref = TorchAdam(opt)
    p0 = {k: _flat_np(a) for k, a in arrays.items()}
    for it in range(6):
        g_np, g_wp = _grads(opt, rng)
        if it == 2:  # gradients shaped like the parameters work too
            g_wp = {k: wp.array(g.astype(np.float32).reshape(arrays[k].numpy().shape), dtype=arrays[k].dtype,
                                device=device) for k, g in g_np.items()}  # fmt: skip
        opt.step(g_wp)
        tref.step(g_np)
        _check_against(opt, tref, p0)
        if it == 0:
            _check_against(opt, tref, p0)  # one step
    for k, a in arrays.items():  # updated in place: the caller's arrays are the optimizer's
        assert opt.param(k) is a
        np.testing.assert_array_equal(_flat_np(a), _flat_np(opt.param(k)))


@pytest.mark.parametrize("device", DEVICES)
def test_lr_zero_advances_moments_only(device):
    opt, arrays, rng = _new_opt(device, seed=1, names=["means", "opacities"])
    tref = TorchAdam(opt)
    p0 = {k: _flat_np(a) for k, a in arrays.items()}
    opt.set_lr("opacities", 0.0)
    tref.set_lr("opacities", 0.0)
    for _ in range(3):
        g_np, g_wp = _grads(opt, rng)
        opt.step(g_wp)
        tref.step(g_np)
    np.testing.assert_array_equal(_flat_np(arrays["opacities"]), p0["opacities"])  # exactly unchanged
    assert opt.step_count("opacities") == 3
    assert np.abs(opt.moments("opacities")[0].numpy()).max() > 0
    _check_against(opt, tref)
    opt.set_lr("opacities", 0.05)
    tref.set_lr("opacities", 0.05)
    for _ in range(3):
        g_np, g_wp = _grads(opt, rng)
        opt.step(g_wp)
        tref.step(g_np)
    _check_against(opt, tref, p0)
    assert opt.get_lr("opacities") == 0.05


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("fused", [None, True])  # None: the device's default (fused on CUDA)
def test_group_without_grad(device, fused):
    opt, arrays, rng = _new_opt(device, seed=2, names=["means", "sh", "extra"])
    opt.fused = fused
    tref = TorchAdam(opt)
    before = _flat_np(arrays["sh"])
    for it in range(4):
        g_np, g_wp = _grads(opt, rng)
        g_np.pop("sh")
        g_wp["sh"] = None  # None ...
        if it % 2:
            g_np.pop("extra")
            g_wp.pop("extra")  # ... or missing
        n0 = opt.launches
        opt.step(g_wp)
        # no work for the skipped groups (one launch for all groups where the step is fused)
        assert opt.launches - n0 == (1 if opt.fuses(wp.get_device(device)) else len(g_np))
        tref.step(g_np)
    assert opt.step_count("sh") == 0 and opt.step_count("extra") == 2 and opt.step_count("means") == 4
    np.testing.assert_array_equal(_flat_np(arrays["sh"]), before)
    assert not opt.moments("sh")[0].numpy().any() and not opt.moments("sh")[1].numpy().any()
    # the first gradient starts the group's state, with its own bias correction (t = 1)
    g_np, g_wp = _grads(opt, rng)
    opt.step(g_wp)
    tref.step(g_np)
    assert opt.step_count("sh") == 1
    _check_against(opt, tref)
    with pytest.raises(KeyError):
        opt.step({"nope": g_wp["sh"]})


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("kind", ["np_mask", "wp_mask", "np_idx", "wp_idx", "all"])
def test_reset_moments(device, kind):
    opt, arrays, rng = _new_opt(device, seed=3, names=["opacities", "sh"])
    tref = TorchAdam(opt)
    for _ in range(3):
        g_np, g_wp = _grads(opt, rng)
        opt.step(g_wp)
        tref.step(g_np)
    mask = rng.random(N) < 0.4
    idx = np.flatnonzero(mask).astype(np.int32)
    rows = {"np_mask": mask, "wp_mask": wp.array(mask, dtype=wp.bool, device=device), "np_idx": idx,
            "wp_idx": wp.array(idx, dtype=wp.int32, device=device), "all": None}[kind]  # fmt: skip
    if kind == "all":
        mask[:] = True
    m_before = {k: opt.moments(k)[0].numpy().copy() for k in ("opacities", "sh")}
    opt.reset_moments("sh", rows)
    assert opt.step_count("sh") == 3
    m, v = (a.numpy().reshape(N, 48) for a in opt.moments("sh"))
    assert not m[mask].any() and not v[mask].any()
    np.testing.assert_array_equal(m[~mask], m_before["sh"].reshape(N, 48)[~mask])
    np.testing.assert_array_equal(opt.moments("opacities")[0].numpy(), m_before["opacities"])
    # torch: zero the same rows of the state (what 3DGS's replace_tensor_to_optimizer does)
    st = tref.opt.state[tref.p["sh"]]
    rmask = torch.from_numpy(np.repeat(mask, 48))
    st["exp_avg"][rmask] = 0.0
    st["exp_avg_sq"][rmask] = 0.0
    g_np, g_wp = _grads(opt, rng)
    opt.step(g_wp)
    tref.step(g_np)
    _check_against(opt, tref)


def _stepped_opt_with_env(device, seed):
    """Three per-Gaussian groups and a global one ("env"), stepped twice; with a copy of every group's state."""
    names = ["means", "opacities", "sh"]
    opt, arrays, rng = _new_opt(device, seed=seed, names=names)
    env = wp.array(rng.standard_normal((6, 8)).astype(np.float32), dtype=float, device=device)
    opt.add_group("env", env, 0.01, per_gaussian=False)
    for _ in range(2):
        _, g_wp = _grads(opt, rng)
        opt.step(g_wp)
    state = {k: (opt.param(k).numpy().copy(), *(a.numpy().copy() for a in opt.moments(k))) for k in opt.groups}
    return opt, arrays, rng, names, env, state


@pytest.mark.parametrize("device", DEVICES)
def test_compact_and_extend(device):
    opt, arrays, rng, names, env, state = _stepped_opt_with_env(device, seed=4)
    keep = rng.random(N) < 0.6
    k_n = int(keep.sum())
    new = opt.compact(wp.array(keep, dtype=wp.bool, device=device))
    assert set(new) == set(names)
    assert opt.param("env") is env and env.shape == (6, 8)
    for k in names:
        p = new[k]
        assert opt.param(k) is p and p.dtype == arrays[k].dtype and p.shape == (k_n,) + arrays[k].shape[1:]
        p_old, m_old, v_old = state[k]
        np.testing.assert_array_equal(p.numpy(), p_old[keep])
        row = SPECS[k][2]
        np.testing.assert_array_equal(opt.moments(k)[0].numpy(), m_old.reshape(N, row)[keep].reshape(-1))
        np.testing.assert_array_equal(opt.moments(k)[1].numpy(), v_old.reshape(N, row)[keep].reshape(-1))
        assert opt.step_count(k) == 2
    np.testing.assert_array_equal(opt.moments("env")[0].numpy(), state["env"][1])

    # extend (clone/split): appended rows, zero moments
    n_add = 7
    add = {k: _make(k, n_add, device, rng) for k in names}
    before = {k: (opt.param(k).numpy().copy(), *(a.numpy().copy() for a in opt.moments(k))) for k in names}
    with pytest.raises(ValueError):
        opt.extend_all({k: add[k] for k in names[:2]})  # every per-Gaussian group needed
    new = opt.extend_all(add)
    for k in names:
        row = SPECS[k][2]
        p = new[k]
        assert p.shape[0] == k_n + n_add and opt.param(k) is p
        np.testing.assert_array_equal(p.numpy(), np.concatenate([before[k][0], add[k].numpy()]))
        m, v = opt.moments(k)
        np.testing.assert_array_equal(m.numpy()[: k_n * row], before[k][1])
        assert not m.numpy()[k_n * row:].any() and not v.numpy()[k_n * row:].any()
        assert opt.step_count(k) == 2

    # the next step matches torch started from this state (3DGS's cat_tensors_to_optimizer)
    tref = TorchAdam(opt, names)
    for k in names:
        st = tref.opt.state[tref.p[k]]
        m, v = opt.moments(k)
        st["step"] = torch.tensor(float(opt.step_count(k)))
        st["exp_avg"] = torch.tensor(m.numpy(), dtype=torch.float64)
        st["exp_avg_sq"] = torch.tensor(v.numpy(), dtype=torch.float64)
    g_np, g_wp = _grads(opt, rng, names)
    opt.step(g_wp)
    tref.step(g_np)
    _check_against(opt, tref)

    # prune everything, then nothing
    new = opt.compact(np.zeros(k_n + n_add, bool))
    assert all(a.shape[0] == 0 for a in new.values())
    new = opt.extend_all({k: _make(k, 3, device, rng) for k in names})
    assert all(a.shape[0] == 3 for a in new.values())
    new = opt.compact(np.ones(3, bool))
    assert all(a.shape[0] == 3 for a in new.values())


def _assert_rows_moved(opt, new, state, names, rows):
    """Every group's params and both moments are the rows ``rows`` of ``state`` (step counts kept)."""
    for k in names:
        row = SPECS[k][2]
        p_old, m_old, v_old = state[k]
        np.testing.assert_array_equal(new[k].numpy(), p_old[rows])
        np.testing.assert_array_equal(opt.moments(k)[0].numpy(), m_old.reshape(N, row)[rows].reshape(-1))
        np.testing.assert_array_equal(opt.moments(k)[1].numpy(), v_old.reshape(N, row)[rows].reshape(-1))
        assert opt.step_count(k) == 2


@pytest.mark.parametrize("device", DEVICES)
def test_reorder_moves_params_and_moments_together(device):
    opt, arrays, rng, names, env, state = _stepped_opt_with_env(device, seed=5)
    order = rng.permutation(N)
    new = opt.reorder(order)
    assert set(new) == set(names) and opt.param("env") is env
    _assert_rows_moved(opt, new, state, names, order)
    back = np.argsort(order)  # a device permutation (a sort's output) restores the first order exactly
    new = opt.reorder(wp.array(back.astype(np.int32), dtype=wp.int32, device=device))
    for k in names:
        np.testing.assert_array_equal(new[k].numpy(), state[k][0])
    with pytest.raises(ValueError, match="permutation"):
        opt.reorder(np.zeros(N, np.int64))  # not a permutation
    with pytest.raises(ValueError, match="int32"):
        opt.reorder(wp.zeros(N - 1, dtype=wp.int32, device=device))


@pytest.mark.parametrize("device", DEVICES)
def test_take_keeps_named_rows_in_order_and_param_rows_copies(device):
    """take: a prune and a reorder in one copy (params and moments together); param_rows: the rows' parameters
    only, moments untouched (what densification copies)."""
    opt, arrays, rng, names, env, state = _stepped_opt_with_env(device, seed=6)
    rows = rng.permutation(N)[: N // 2 + 1].astype(np.int32)
    copies = {k: opt.param_rows(k, wp.array(np.r_[rows, rows[:3]].astype(np.int32), dtype=wp.int32, device=device))
              for k in names}  # fmt: skip
    for k in names:  # repeats allowed, nothing moved
        np.testing.assert_array_equal(copies[k].numpy(), state[k][0][np.r_[rows, rows[:3]]])
        np.testing.assert_array_equal(opt.param(k).numpy(), state[k][0])
    assert opt.param_rows(names[0], wp.zeros(0, dtype=wp.int32, device=device)).shape[0] == 0
    new = opt.take(wp.array(rows, dtype=wp.int32, device=device))
    assert set(new) == set(names) and opt.param("env") is env
    _assert_rows_moved(opt, new, state, names, rows)
    with pytest.raises(ValueError, match="int32"):
        opt.take(wp.zeros(len(rows) + 1, dtype=wp.int32, device=device))  # more rows than there are


@pytest.mark.parametrize("device", DEVICES)
def test_state_dict_round_trip(device):
    opt, arrays, rng = _new_opt(device, seed=5, names=["means", "sh"])
    opt.add_group("env", wp.array(rng.standard_normal(10).astype(np.float32), dtype=float, device=device), 0.01,
                  per_gaussian=False)  # fmt: skip
    for _ in range(3):
        _, g_wp = _grads(opt, rng, ["means", "sh"])
        opt.step(g_wp)
    opt.set_lr("means", 1.23e-4)
    sd = opt.state_dict()
    assert sd["groups"]["means"]["param"].shape == (N, 3) and sd["groups"]["sh"]["exp_avg"].shape == (N, 16, 3)
    assert sd["groups"]["env"]["step"] == 0 and sd["groups"]["means"]["step"] == 3

    # a fresh optimizer: same-shape groups are restored in place, a different size is reallocated
    other = Adam(eps=EPS)
    means2 = wp.zeros(N, dtype=wp.vec3, device=device)
    other.add_group("means", means2, 1.0)
    other.add_group("sh", wp.zeros((5, 16), dtype=wp.vec3, device=device), 1.0)
    other.add_group("env", wp.zeros(10, dtype=float, device=device), 1.0, per_gaussian=True)
    params = other.load_state_dict(sd)
    assert params["means"] is means2 and params["sh"].shape == (N, 16)
    assert other.groups["env"].per_gaussian is False and other.get_lr("means") == 1.23e-4
    for k in ("means", "sh", "env"):
        np.testing.assert_array_equal(other.param(k).numpy(), opt.param(k).numpy())
        for a, b in zip(other.moments(k), opt.moments(k)):
            np.testing.assert_array_equal(a.numpy(), b.numpy())
        assert other.step_count(k) == opt.step_count(k)
    # and both continue identically
    _, g_wp = _grads(opt, rng, ["means", "sh", "env"])
    opt.step(g_wp)
    other.step(g_wp)
    for k in ("means", "sh", "env"):
        np.testing.assert_array_equal(other.param(k).numpy(), opt.param(k).numpy())
    with pytest.raises(KeyError):
        Adam().load_state_dict(sd)


def test_expon_lr():
    init, final, steps = 1.6e-4 * 3.0, 1.6e-6 * 3.0, 30000
    assert expon_lr(0, init, final, steps) == pytest.approx(init, rel=1e-12)
    assert expon_lr(steps // 2, init, final, steps) == pytest.approx(math.sqrt(init * final), rel=1e-12)
    assert expon_lr(7500, init, final, steps) == pytest.approx(init * (final / init) ** 0.25, rel=1e-12)
    assert expon_lr(steps, init, final, steps) == pytest.approx(final, rel=1e-12)
    assert expon_lr(45000, init, final, steps) == pytest.approx(final, rel=1e-12)
    assert expon_lr(-1, init, final, steps) == 0.0
    assert expon_lr(10, 0.0, 0.0, steps) == 0.0
    # delayed warm-up (3DGS: delay_mult + (1 - delay_mult) sin(pi/2 * step/delay))
    assert expon_lr(0, init, final, steps, delay_steps=100, delay_mult=0.01) == pytest.approx(0.01 * init)
    mid = expon_lr(50, init, final, steps, delay_steps=100, delay_mult=0.01)
    assert mid == pytest.approx((0.01 + 0.99 * math.sin(math.pi / 4)) * expon_lr(50, init, final, steps))
    assert expon_lr(200, init, final, steps, 100, 0.01) == pytest.approx(expon_lr(200, init, final, steps))


@pytest.mark.parametrize("device", DEVICES)
def test_one_launch_for_all_groups_matches_a_launch_per_group(device):
    """``Adam.fused`` (kernels/adam.py ``adam_step_groups``, the CUDA default) against one launch per group,
    every bit of params and moments: 11 groups (two launches of at most 8), one with a per-position learning
    rate and a row prefix (the trainer's SH group), one with lr 0, one empty, one without a gradient, and a
    gradient shape change of the prefix between steps. A wrong group boundary or a misplaced prefix index
    changes bits of some group; a missing update leaves a group's params unchanged while the reference moves."""
    rng = np.random.default_rng(7)
    k = 16
    scale = np.full(k * 3, 0.05, np.float32)
    scale[:3] = 1.0
    specs = [(wp.vec3, (N,), 1e-2), (wp.float32, (N,), 5e-2), (wp.vec4, (N,), 1e-3), (wp.vec3, (N, k), 2.5e-3),
             (wp.float32, (N, 5), 0.0), (wp.vec3, (0,), 1e-2), (wp.float32, (7, 3), 1e-2), (wp.vec3, (3,), 1e-1),
             (wp.float32, (N,), 2e-2), (wp.vec2, (N,), 1e-2), (wp.float32, (11,), 3e-3)]  # fmt: skip
    inits = [rng.standard_normal(shape + ((d._length_,) if d is not wp.float32 else ())).astype(np.float32)
             for d, shape, _ in specs]  # fmt: skip

    def run(fused):
        opt = Adam(eps=EPS)
        opt.fused = fused
        arrays = []
        for i, ((dtype, _, lr), init) in enumerate(zip(specs, inits)):
            arrays.append(wp.array(init, dtype=dtype, device=device))
            opt.add_group(f"g{i}", arrays[-1], lr, row_lr_scale=scale if i == 3 else None)
        g_rng = np.random.default_rng(3)
        for it, bands in enumerate([1, 1, 4, 16]):
            opt.set_row_prefix("g3", 3 * bands)
            _, grads = _grads(opt, g_rng)
            grads["g6"] = None if it == 1 else grads["g6"]  # a group without a gradient this step
            opt.step(grads)
        return opt, [(_flat_np(a), *(m.numpy() for m in opt.moments(f"g{i}"))) for i, a in enumerate(arrays)]

    fused_opt, fused = run(True)
    plain_opt, plain = run(False)
    for i, (a, b) in enumerate(zip(fused, plain)):
        for what, x, y in zip(("param", "m", "v"), a, b):
            np.testing.assert_array_equal(x, y, err_msg=f"group {i} {what}")
    assert fused_opt.launches == 4 * 2  # 10 groups with floats -> 8 + 2 (or 8 + 1 without g6's gradient)
    assert [fused_opt.step_count(f"g{i}") for i in range(len(specs))] == [plain_opt.step_count(f"g{i}")
                                                                         for i in range(len(specs))]
    assert np.abs(fused[0][0] - inits[0].reshape(-1)).min() > 0  # the steps moved the params
