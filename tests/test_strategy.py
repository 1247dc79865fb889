"""The training policy (warpgs/strategy.py): the ``--reflection auto`` decision's evidence, when it is taken, what
dropping reflection does to the model, and the periodic eval's place in the cycle."""

import dataclasses
import json
import os

import numpy as np
import pytest

import warpgs
from warpgs import checkpoint as ckpt
from warpgs.dataset import Dataset, View
from warpgs.kernels.envmap import texel_directions_numpy
from warpgs.runner import run_training
from warpgs.train import Phase, Trainer

from test_optimisation import _mirror_sphere
from test_trainer import SIZE, _dataset, _tiny_config


def _env_values(L: int, constant: bool) -> np.ndarray:
    if constant:  # a uniform sky: the reflection is the same from every view
        return np.full((6, L, L, 3), (0.8, 0.6, 0.3))
    d = texel_directions_numpy(L)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return np.clip(np.stack([0.5 + 0.45 * d[..., 0], 0.5 + 0.45 * d[..., 1], 0.5 + 0.45 * d[..., 2]], -1), 0, 1)


def _trained(constant_env: bool, refl: float, n_views: int = 8, seed: int = 0):
    """A trainer in discovery holding the exact model of its own dataset (a sphere of 200 discs with strength
    ``refl`` under a varying or a uniform env map), images with a little noise so PSNRs stay finite."""
    params, _ = _mirror_sphere(200, refl=refl)
    cfg = _tiny_config(mode="auto")
    L = cfg.reflection.envmap_resolution
    env = warpgs.EnvMap.from_values(_env_values(L, constant_env))
    g = warpgs.Gaussians.from_numpy(params)
    rng = np.random.default_rng(seed)
    views = []
    for i in range(n_views):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        cam = warpgs.Camera.look_at(d * 4.0, (0, 0, 0), (0, 0, 1), 0.7, SIZE, SIZE, name=f"v{i}")
        img = warpgs.render(g, cam, env, background=(1, 1, 1)).image.numpy()
        views.append(View(cam, (img + rng.normal(0, 0.005, img.shape)).astype(np.float32), cam.name))
    ds = Dataset(views, views[:2], (1.0, 1.0, 1.0), source=f"mem-env{int(constant_env)}-{refl}", format="memory")
    events = []
    t = Trainer(ds, cfg, "cpu", log=events.append, init_params=params)
    t.envmap.raw.assign(env.raw)
    t.phase = Phase.DISCOVERY
    t.phase_history.append(dict(phase="discovery", start=1))
    return t, events


def test_evidence_tells_a_mirror_from_a_borrowed_texture():
    """A mirror's reflections move with the view: no view-independent colour explains them. A sphere of the same
    strength under a uniform sky only borrows the env map as a colour: folded into the colours it renders the
    same. Forcing R = 0 instead would call both reflective (the colours were fitted next to R E)."""
    mirror, _ = _trained(constant_env=False, refl=0.9)
    ev = mirror.strategy.reflection_evidence(mirror)
    assert ev.gain_db > 5.0, ev
    borrowed, _ = _trained(constant_env=True, refl=0.5)
    ev = borrowed.strategy.reflection_evidence(borrowed)
    assert abs(ev.gain_db) < 0.25, ev
    assert ev.psnr_deferred - ev.psnr_no_env > 3.0, "R = 0 is no counterfactual: the colours were fitted with R E"


def test_evidence_removes_the_reflected_term_the_image_holds():
    """With the Fresnel strength the image weighs E by R', not by the splatted R: ``maps()["weight"]`` is that
    weight (final = (1 - R') base + R' E where covered), and the evidence subtracts R' E."""
    mirror, _ = _trained(constant_env=False, refl=0.3)
    mirror.cfg.reflection.fresnel = 0.02
    m = mirror.render_view(mirror.data.train[0].camera, "deferred").maps()
    cov = m["alpha"] > 0
    w = m["weight"][..., None]
    np.testing.assert_allclose((m["final"] - w * m["reflection"])[cov], ((1 - w) * m["base"])[cov], atol=2e-6)
    assert np.abs(m["weight"] - m["strength"])[cov].max() > 0.05, "no grazing pixels: this test shows nothing"
    np.testing.assert_array_equal(m["weight"][~cov], 0.0)
    assert mirror.strategy.reflection_evidence(mirror).gain_db > 5.0


def test_a_dropped_reflection_trains_exactly_as_reflection_off(tmp_path):
    """auto that drops reflection goes back to where discovery began and trains on as --reflection off: the
    final model is the off run's bit for bit, also when the run was interrupted and resumed in discovery (the
    start state travels in the checkpoint). The decision, the rewind and the time spent stay in the record."""
    data = _dataset(refl=0.0, n_train=16, n_test=1)
    runs = {}
    for name, mode, stop in (("off", "off", None), ("auto", "auto", None), ("resumed", "auto", 25)):
        cfg = _tiny_config(mode=mode, keep_margin_db=1e9, decision_views=4)
        cfg.schedule = dataclasses.replace(cfg.schedule, decision_window=10, eval_every=0)
        out = str(tmp_path / name)
        if stop:
            run_training(data, cfg, out, "cpu", progress=False, stop_after=stop)
        runs[name] = run_training(data, cfg, out, "cpu", progress=False, resume=out if stop else None)
        runs[name]["params"] = warpgs.load_run(out, "cpu").gaussians.to_numpy()
        runs[name]["events"] = [json.loads(x)["event"] for x in open(os.path.join(out, "metrics.jsonl"))]
    off, auto = runs["off"], runs["auto"]
    assert auto["reflection_decision"]["keep"] is False and auto["reflection_decision"]["iteration"] == 30
    assert not auto["reflection_active"] and auto["phase_history"] == off["phase_history"]
    assert auto["events"].index("rewind") == auto["events"].index("reflection_decision") + 1
    for other in (auto, runs["resumed"]):
        for k in off["params"]:
            np.testing.assert_array_equal(other["params"][k], off["params"][k], err_msg=k)
    assert auto["iterations"] == off["iterations"] == 80 and auto["train_seconds"] > 0


def test_a_mirror_keeps_reflection():
    t, _ = _trained(constant_env=False, refl=0.9)
    assert t.strategy.decide_reflection(t, 40)
    assert t.reflection_active and t.envmap is not None and t.phase == Phase.DISCOVERY
    assert t.strategy.reflection_decision["keep"] is True and "kept" in t.strategy.reflection_decision["reason"]
    assert not t.strategy.deciding(), "decided once"


def test_the_decision_sees_the_state_before_an_opacity_reset():
    """The decision must not look right after an opacity reset (every opacity <= 0.01) or a propagation (all
    >= 0.9, colours sabotaged): it runs at the end of the first such iteration after its window, before the
    events. Here discovery starts at 21, the window is 10, the reset at 30."""
    cfg = _tiny_config(mode="auto")
    cfg.schedule = dataclasses.replace(cfg.schedule, decision_window=10)
    t = Trainer(_dataset(refl=0.0, n_train=4, n_test=1), cfg, "cpu")
    seen = []
    decide = t.strategy.decide_reflection

    def spy(trainer, it):
        opac = 1.0 / (1.0 + np.exp(-trainer.gaussians.opacity_logits.numpy()))
        seen.append((it, trainer.iteration, float(opac.max())))
        return decide(trainer, it)

    t.strategy.decide_reflection = spy
    while t.iteration < 40:
        t.step()
    assert t.strategy.decision_iteration(21) == 30 and t.strategy.is_opacity_reset(30)
    assert [s[0] for s in seen] == [30]
    assert seen[0][2] > 0.011, "the decision saw the opacities of a fresh reset"
    # the full synthetic schedule: discovery from 3001, the window 6000: the decision at the end of 9000, before
    # its opacity reset
    syn = warpgs.config.preset("synthetic")
    t.cfg.schedule = syn.schedule
    t.strategy._decision_cache = None
    assert t.strategy.decision_iteration(3001) == 9000 and t.strategy.is_opacity_reset(9000)


@pytest.mark.parametrize("stall", [False, True])
def test_auto_decides_at_the_last_settled_point_when_discovery_ends_first(stall):
    """A window longer than discovery: the decision is taken once, at the last settled point before discovery
    ends (propagation_until, or the stall of the reflective count), and the run goes on with what it decided.
    Here discovery runs from 21; settled points (reset or propagation) at 30, 40, 50, 60 (a reset); it ends
    after 60, or with a stall window of 25 after 46 (the count never grows)."""
    cfg = _tiny_config(mode="auto")
    cfg.schedule = dataclasses.replace(cfg.schedule, decision_window=500, termination_check_every=5,
                                       termination_window=25 if stall else 200)  # fmt: skip
    events = []
    t = Trainer(_dataset(refl=0.0, n_train=4, n_test=1), cfg, "cpu", log=events.append)
    t.strategy.count_reflective = lambda trainer: 0
    while t.iteration < cfg.schedule.propagation_until + 5:
        t.step()
    decisions = [e for e in events if e["event"] == "reflection_decision"]
    assert len(decisions) == 1 and decisions[0]["iteration"] == (40 if stall else 60)
    assert t.phase == Phase.REFINEMENT and t.reflection_active == decisions[0]["keep"]


def test_reflection_on_and_off_never_decide(mirror_data):
    for mode in ("on", "off"):
        events = []
        t = Trainer(mirror_data, _tiny_config(mode=mode, decision_views=2), "cpu", log=events.append)
        while t.iteration < 70:
            t.step()
        assert not [e for e in events if e["event"] == "reflection_decision"]
        assert t.reflection_active == (mode == "on")


@pytest.fixture(scope="module")
def mirror_data():
    return _dataset()


def test_periodic_eval_sees_the_model_before_an_opacity_reset(tmp_path, mirror_data):
    """The eval of a reset iteration is taken before the reset: the checkpoint of that iteration (after its
    events) renders far worse, and the logged PSNR is not that."""
    cfg = _tiny_config(mode="on")
    cfg.schedule = dataclasses.replace(cfg.schedule, eval_every=30, checkpoint_every=30)
    out = str(tmp_path / "run")
    run_training(mirror_data, cfg, out, "cpu", progress=False, stop_after=31)
    recs = [json.loads(x) for x in open(os.path.join(out, "metrics.jsonl"))]
    logged = [r for r in recs if r["event"] == "eval" and r["iteration"] == 30]
    assert len(logged) == 1
    resets = [r["iteration"] for r in recs if r["event"] == "opacity_reset"]
    assert 30 in resets
    meta, arrays = ckpt.load(os.path.join(out, "checkpoints", ckpt.checkpoint_name(30)))
    t = Trainer(mirror_data, cfg, "cpu")
    t.load_state(meta, arrays)
    after_reset = t.evaluate(mirror_data.test[: cfg.eval_views])["psnr"]
    assert logged[0]["psnr"] > after_reset + 3.0, (logged[0]["psnr"], after_reset)


def test_held_out_views_train_only_after_the_decision():
    """From the start of discovery to the decision every 8th training view is kept out of training and judges
    the evidence; the bootstrap and everything after the decision train on every view."""
    data = _dataset(refl=0.9, n_train=16, n_test=1)
    cfg = _tiny_config(mode="auto", keep_margin_db=-1e9, decision_views=4)
    cfg.schedule = dataclasses.replace(cfg.schedule, decision_window=10)
    t = Trainer(data, cfg, "cpu")
    fit, judge = t.strategy.evidence_views(t)
    assert [v.name for v in judge] == ["train_0", "train_8"] and not {v.name for v in fit} & {"train_0", "train_8"}
    seen = {True: [], False: []}
    next_view = t._next_view

    def spy():
        v = next_view()
        seen[t.strategy.deciding() and t.discovering].append(v.name)
        return v

    t._next_view = spy
    while t.iteration < 70:
        t.step()
    assert t.strategy.reflection_decision["iteration"] == 30 and t.strategy.reflection_decision["views"] == 2
    assert not {"train_0", "train_8"} & set(seen[True]) and len(seen[True]) == 10  # iterations 21-30
    assert {"train_0", "train_8"} <= set(seen[False])
    assert t.strategy.held_out(16) == frozenset()
    on = Trainer(data, _tiny_config(mode="on"), "cpu")
    assert on.strategy.held_out(16) == frozenset(), "on and off never hold views out"
