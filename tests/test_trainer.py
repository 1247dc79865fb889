"""The training state machine, checkpoints and resume (CPU, tiny in-memory scenes)."""

import dataclasses
import json
import os
import re

import numpy as np
import pytest
import warp as wp

import warpgs
from warpgs import checkpoint as ckpt
from warpgs.config import Schedule, TrainConfig, preset
from warpgs.dataset import Dataset, View
from warpgs.runner import run_training
from warpgs.model import logit
from warpgs.train import Phase, Trainer

from test_optimisation import _mirror_sphere, _smooth_env_values

SIZE = 24


def _dataset(refl=0.95, n_train=8, n_test=2, seed=0):
    params, _ = _mirror_sphere(200, refl=refl)
    g = warpgs.Gaussians.from_numpy(params)
    env = warpgs.EnvMap.from_values(_smooth_env_values())
    rng = np.random.default_rng(seed)

    def views(n, prefix):
        out = []
        for i in range(n):
            d = rng.normal(size=3)
            d /= np.linalg.norm(d)
            cam = warpgs.Camera.look_at(d * 4.0, (0, 0, 0), (0, 0, 1), 0.7, SIZE, SIZE, name=f"{prefix}{i}")
            out.append(View(cam, warpgs.render(g, cam, env, background=(1, 1, 1)).image.numpy(), cam.name))
        return out

    return Dataset(views(n_train, "train_"), views(n_test, "test_"), (1.0, 1.0, 1.0), source=f"mem-{refl}-{seed}",
                   format="memory")  # fmt: skip


def _tiny_config(**reflection):
    cfg = TrainConfig(preset="test")
    cfg.schedule = Schedule(total=80, bootstrap_until=20, propagation_until=60, propagation_every=10,
                            opacity_lr0_iterations=5, opacity_reset_every=30, opacity_reset_white_bg_at=0,
                            densify_from=5, densify_until=70, densify_every=10, densify_every_during_propagation=20,
                            sh_up_every=5, termination_window=200, termination_check_every=5, eval_every=40,
                            checkpoint_every=25)  # fmt: skip
    cfg.init.random_points = 400
    cfg.reflection.envmap_resolution = 8
    cfg.lr.position_max_steps = 70
    for k, v in reflection.items():
        setattr(cfg.reflection, k, v)
    return cfg


@pytest.fixture(scope="module")
def mirror_data():
    return _dataset()


def test_phases_and_their_work(mirror_data):
    cfg = _tiny_config(mode="on")
    events = []
    t = Trainer(mirror_data, cfg, "cpu", log=events.append)
    for _ in range(cfg.schedule.bootstrap_until):
        t.step()
        assert t.render_mode() == "color" and t.sh_degree == 0
    assert t.opt.step_count("refl_logits") == 0, "refl must not train during the bootstrap"
    assert t.opt.step_count("envmap") == 0, "no env-map work during the bootstrap"
    t.step()
    assert t.phase == Phase.DISCOVERY and t.render_mode() == "deferred"
    while t.iteration < cfg.schedule.total:
        t.step()
    kinds = [e["event"] for e in events]
    assert "propagation" in kinds and "densify" in kinds and "opacity_reset" in kinds
    prop = [e["iteration"] for e in events if e["event"] == "propagation"]
    resets = [e["iteration"] for e in events if e["event"] == "opacity_reset"]
    assert not set(prop) & set(resets), "propagation and opacity reset never on the same iteration"
    assert all(cfg.schedule.bootstrap_until < i < cfg.schedule.propagation_until for i in prop)
    phases = [p["phase"] for p in t.phase_history]
    assert phases == ["bootstrap", "discovery", "refinement"]
    assert t.sh_degree == 3, "SH bands switched on one per sh_up_every in the refinement"
    assert t.opt.step_count("refl_logits") > 0 and t.opt.step_count("envmap") > 0
    n = t.gaussians.count
    for name in warpgs.model.PARAM_NAMES:
        assert getattr(t.gaussians, name).shape[0] == n
        assert t.opt.param(name) is getattr(t.gaussians, name)


def test_reflection_off_is_plain_3dgs(mirror_data):
    cfg = _tiny_config(mode="off")
    t = Trainer(mirror_data, cfg, "cpu")
    assert t.envmap is None and "envmap" not in t.opt.groups
    while t.iteration < 40:
        t.step()
        assert t.render_mode() == "color"
    assert t.opt.step_count("refl_logits") == 0
    assert [p["phase"] for p in t.phase_history] == ["bootstrap", "refinement"]


def test_resumed_run_equals_uninterrupted(tmp_path, mirror_data):
    cfg = _tiny_config(mode="on")
    a = run_training(mirror_data, cfg, str(tmp_path / "a"), "cpu", progress=False)
    run_training(mirror_data, cfg, str(tmp_path / "b"), "cpu", progress=False, stop_after=37)
    b = run_training(mirror_data, cfg, str(tmp_path / "b"), "cpu", progress=False, resume=str(tmp_path / "b"))
    ma, xa = ckpt.load(a["checkpoint"])
    mb, xb = ckpt.load(b["checkpoint"])
    assert ma["iteration"] == mb["iteration"] == cfg.schedule.total
    assert set(xa) == set(xb)
    for k in xa:
        np.testing.assert_array_equal(xa[k], xb[k], err_msg=f"{k} differs after resume")
    for k in ("phase", "phase_history", "sh_degree", "best_reflective", "rng", "view_pos", "num_gaussians"):
        assert ma[k] == mb[k], k
    assert a["test"]["psnr"] == b["test"]["psnr"]


def test_no_training_step_reads_a_buffer_it_did_not_write(tmp_path, mirror_data):
    # every unzeroed buffer handed out poisoned (kernels/reuse.py: NaN, integers all bits set): the run
    # must not change, so no kernel of any phase (colour-only, deferred, densification) reads an element that no
    # one wrote
    from warpgs.kernels import reuse

    cfg = _tiny_config(mode="on")
    cfg.schedule.total = 45
    want = run_training(mirror_data, cfg, str(tmp_path / "a"), "cpu", progress=False)
    reuse.clear()
    with reuse.poisoned_buffers():
        got = run_training(mirror_data, cfg, str(tmp_path / "b"), "cpu", progress=False)
    (_, xa), (_, xb) = ckpt.load(want["checkpoint"]), ckpt.load(got["checkpoint"])
    assert set(xa) == set(xb)
    for k in xa:
        np.testing.assert_array_equal(xb[k], xa[k], err_msg=f"{k} differs with poisoned buffers")


def test_checkpoints_newest_corrupt_and_foreign(tmp_path, mirror_data):
    cfg = _tiny_config(mode="on")
    out = tmp_path / "run"
    run_training(mirror_data, cfg, str(out), "cpu", progress=False, stop_after=52)
    names = sorted(os.listdir(out / "checkpoints"))
    assert names == ["ckpt_00000025.npz", "ckpt_00000050.npz", "ckpt_00000052.npz"], names
    assert ckpt.resolve(str(out)).endswith("ckpt_00000052.npz")
    assert ckpt.resolve(str(out / "checkpoints" / names[0])).endswith(names[0])
    bad = out / "checkpoints" / "ckpt_00000099.npz"
    bad.write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(ckpt.CheckpointError, match="not a readable"):
        ckpt.load(str(bad))
    bad.unlink()
    other = _dataset(seed=1)
    with pytest.raises(ckpt.CheckpointError, match="another dataset"):
        run_training(other, cfg, str(tmp_path / "other"), "cpu", progress=False, resume=str(out))
    # a checkpoint of another format version is refused
    with np.load(ckpt.resolve(str(out))) as z:
        payload = {k: z[k] for k in z.files}
    meta = json.loads(payload["meta"].tobytes())
    meta["format_version"] = 999
    payload["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    np.savez(str(tmp_path / "v.npz"), **payload)
    with pytest.raises(ckpt.CheckpointError, match="format 999 is not supported"):
        ckpt.load(str(tmp_path / "v.npz"))


def _with_meta(src: str, dst: str, change) -> str:
    """A copy of checkpoint ``src`` at ``dst`` with ``change(meta)`` applied to its metadata."""
    with np.load(src) as z:
        payload = {k: z[k] for k in z.files}
    meta = json.loads(payload["meta"].tobytes())
    change(meta)
    payload["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    np.savez(dst, **payload)
    return dst


def test_older_checkpoints_with_retired_options(tmp_path, mirror_data):
    """Older checkpoints record ``deferred_blend`` (top level and ``config.reflection``): ``reference``, the only
    blend, loads and resumes as before; ``coverage`` is refused in one line, and so is resuming a run whose
    ``densify.grad_channels`` is no longer a choice (``color_normal``); the model itself still renders."""
    from warpgs.scene_io import load_run

    cfg = _tiny_config(mode="on")
    run_training(mirror_data, cfg, str(tmp_path / "run"), "cpu", progress=False, stop_after=3)
    src = ckpt.resolve(str(tmp_path / "run"))

    def blend(value):
        def change(meta):
            meta["deferred_blend"] = value
            meta["config"]["reflection"]["deferred_blend"] = value

        return change

    old = _with_meta(src, str(tmp_path / "old.npz"), blend("reference"))
    meta, _ = ckpt.load(old)
    assert "deferred_blend" not in meta and "deferred_blend" not in meta["config"]["reflection"]
    assert load_run(old).render_mode == load_run(src).render_mode
    resumed = run_training(mirror_data, cfg, str(tmp_path / "resumed"), "cpu", progress=False, resume=old,
                           stop_after=4)  # fmt: skip
    assert resumed["iterations"] == 4
    coverage = _with_meta(src, str(tmp_path / "coverage.npz"), blend("coverage"))
    with pytest.raises(ckpt.CheckpointError, match="deferred blend 'coverage'") as e:
        load_run(coverage)
    assert "\n" not in str(e.value)

    def colour_normal(meta):
        meta["config"]["densify"]["grad_channels"] = "color_normal"

    cn = _with_meta(src, str(tmp_path / "cn.npz"), colour_normal)
    assert load_run(cn).gaussians.count > 0
    with pytest.raises(ckpt.CheckpointError, match="grad_channels must be one of color, all, got 'color_normal'"):
        run_training(mirror_data, cfg, str(tmp_path / "cn_run"), "cpu", progress=False, resume=cn)
    assert not os.path.exists(tmp_path / "cn_run")  # refused before anything is written


def test_presets_scale_every_boundary():
    full = preset("synthetic").schedule
    assert full.total == 61000 and preset("quick").schedule.total == 3000
    n = preset("synthetic", iterations=6100).schedule
    assert n.total == 6100 and n.propagation_until == 2400 and n.opacity_reset_every == 300
    assert n.bootstrap_until == 300 and n.densify_until == 3000
    q = preset("quick", iterations=1500).schedule
    assert q.total == 1500 and q.bootstrap_until == 150 and q.propagation_until == 1000
    assert preset("synthetic", iterations=6100).lr.position_max_steps == 3000
    with pytest.raises(ValueError):
        preset("nope")


def test_scaled_schedules_keep_the_discovery_windows():
    """Scaling shortens phases, not the optimiser steps reflection needs to grow and show or colour needs to
    recover: windows, propagation period and opacity freeze never shrink (windows capped at the span)."""
    cfg = preset("synthetic", iterations=9000).schedule
    assert cfg.termination_window == 3000 and cfg.decision_window == 3541 - 443  # span 443..3541 caps 6000
    assert cfg.propagation_every == 1000 and cfg.opacity_lr0_iterations == 200
    q = preset("quick", iterations=1000).schedule  # span 100..667
    assert q.decision_window == 400 and q.termination_window == q.propagation_until - q.bootstrap_until == 567
    assert q.propagation_every == 200 and q.opacity_lr0_iterations == 40
    full = preset("synthetic").schedule
    assert full.termination_window == 3000 and full.decision_window == 6000
    longer = preset("quick", iterations=6000).schedule  # a longer run may grow them
    assert longer.propagation_every == 400 and longer.decision_window == 800
    short = preset("synthetic", iterations=4000).schedule  # span 197..1574 caps 6000
    assert short.decision_window == 1574 - 197


class _PoisonOnce:
    """Writes NaN into one mean right after iteration ``at`` (``times`` times), as a diverging update would."""

    def __init__(self, trainer, at, times=1):
        self.trainer, self.at, self.left = trainer, at, times
        self._step = trainer.step
        trainer.step = self

    def __call__(self):
        self._step()
        t = self.trainer
        if t.iteration == self.at and self.left > 0:
            self.left -= 1
            m = t.gaussians.means.numpy()
            m[0] = np.nan
            t.gaussians.means.assign(wp.array(m, dtype=wp.vec3, device=t.device))


def test_nan_rolls_back_lowers_lr_and_finishes(tmp_path, mirror_data, monkeypatch):
    import warpgs.runner as runner

    cfg = _tiny_config(mode="on")
    cfg.robustness.snapshot_every = 20
    made = []
    real = runner.Trainer

    def make(*a, **k):
        t = real(*a, **k)
        made.append(_PoisonOnce(t, at=33))
        return t

    monkeypatch.setattr(runner, "Trainer", make)
    s = run_training(mirror_data, cfg, str(tmp_path / "nan"), "cpu", progress=False)
    events = [json.loads(x) for x in (tmp_path / "nan" / "metrics.jsonl").read_text().splitlines()]
    rb = [e for e in events if e["event"] == "rollback"]
    assert len(rb) == 1 and rb[0]["to"] == 20 and rb[0]["nonfinite"] == ["means"]
    assert rb[0]["lowered"] == {"means": 0.5}
    assert s["iterations"] == cfg.schedule.total
    meta, arrays = ckpt.load(s["checkpoint"])
    assert all(np.all(np.isfinite(a)) for k, a in arrays.items() if a.dtype.kind == "f")
    assert meta["lr_scale"] == {"means": 0.5}


def test_repeated_nan_gives_up_with_a_clear_message(tmp_path, mirror_data, monkeypatch):
    import warpgs.runner as runner
    from warpgs.train import TrainingDiverged

    cfg = _tiny_config(mode="on")
    cfg.robustness.snapshot_every = 20
    real = runner.Trainer

    def make(*a, **k):
        t = real(*a, **k)
        _PoisonOnce(t, at=33, times=100)
        return t

    monkeypatch.setattr(runner, "Trainer", make)
    with pytest.raises(TrainingDiverged, match="non-finite means at iteration 40 after 5 rollbacks to iteration 20"):
        run_training(mirror_data, cfg, str(tmp_path / "nan"), "cpu", progress=False)


def test_disk_full_is_reported_and_the_last_checkpoint_kept(tmp_path, mirror_data, monkeypatch, capsys):
    import errno

    from warpgs import runner

    cfg = _tiny_config(mode="on")
    real_save = ckpt.save
    calls = []

    def flaky(path, meta, arrays):
        calls.append(path)
        if len(calls) == 2:  # the second periodic checkpoint hits a full disk
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_save(path, meta, arrays)

    monkeypatch.setattr(ckpt, "save", flaky)
    s = runner.run_training(mirror_data, cfg, str(tmp_path / "full"), "cpu", progress=False)
    err = capsys.readouterr().err
    assert "checkpoint at iteration 50 not written: No space left on device" in err
    names = sorted(os.listdir(tmp_path / "full" / "checkpoints"))
    assert names == ["ckpt_00000025.npz", "ckpt_00000075.npz", "ckpt_00000080.npz"], names
    assert s["iterations"] == 80


@pytest.mark.parametrize("screen_size_prune", [False, True])
def test_screen_size_prune_is_off_unless_asked_for(mirror_data, screen_size_prune):
    """The reference's screen-size prune never fires (3DGS zeroes max_radii2D before reading it), so by default
    a Gaussian that covered more than ``max_screen_radius`` pixels survives a densify after the bootstrap; with
    ``screen_size_prune`` it is removed. Nothing else is pruned, cloned or split (small, half-opaque Gaussians,
    zero gradient statistics)."""
    cfg = _tiny_config(mode="on")
    cfg.densify.screen_size_prune = screen_size_prune
    t = Trainer(mirror_data, cfg, "cpu")
    it = 2 * cfg.schedule.densify_every_during_propagation  # a discovery densify iteration
    assert cfg.schedule.bootstrap_until < it < cfg.schedule.propagation_until
    t.phase = Phase.DISCOVERY
    n = t.gaussians.count
    radius = np.zeros(n, np.float32)
    radius[:7] = cfg.densify.max_screen_radius + 1.0
    t.max_radius = wp.array(radius, dtype=float, device="cpu")
    t.gaussians.opacity_logits.assign(np.full(n, logit(0.5), np.float32))
    t.gaussians.log_scales.assign(np.full((n, 3), np.log(1e-3 * t.extent), np.float32))
    t.strategy.after_step(t, it)
    assert t.gaussians.count == (n - 7 if screen_size_prune else n)


def test_discovery_densify_interval_follows_the_reference_launch_lines():
    """[ref] NeRF-synthetic scenes run with --densification_interval_when_prop 100, real ones with the 500
    default."""
    assert preset("synthetic").schedule.densify_every_during_propagation == 100
    assert preset("real").schedule.densify_every_during_propagation == 500
    assert Schedule().densify_every_during_propagation == 500


def test_synthetic_preset_refines_a_coarse_env_map_and_judges_it_at_its_margin():
    """[ours] The synthetic preset learns a 32^2 map through discovery and refines it at 128^2, and keeps the
    reflection at 0.15 dB of held-out gain (docs/performance.md); the other presets keep their maps."""
    syn = preset("synthetic").reflection
    assert (syn.envmap_resolution, syn.envmap_refine_resolution, syn.keep_margin_db) == (32, 128, 0.15)
    real = preset("real").reflection
    assert (real.envmap_resolution, real.envmap_refine_resolution, real.keep_margin_db) == (128, None, 0.08)
    quick = preset("quick").reflection
    assert (quick.envmap_resolution, quick.envmap_refine_resolution, quick.keep_margin_db) == (16, 32, 0.08)


def test_overrides_merge_field_by_field_and_name_a_bad_key():
    from warpgs.config import with_overrides

    base = preset("quick")
    cfg = with_overrides(base, {"reflection": {"fresnel": 0.1}, "sh_degree": 1})
    assert cfg.reflection.fresnel == 0.1 and cfg.sh_degree == 1
    assert cfg.reflection.envmap_resolution == base.reflection.envmap_resolution and cfg.schedule == base.schedule
    for override, says in [({"schedule": {"totl": 5}}, "unknown config key schedule.totl (did you mean schedule.total?)"),
                           ({"reflection": 0.1}, "reflection must be an object"),
                           ({"sh_degree": {"x": 1}}, "sh_degree is a config field"),
                           ([1], "the config must be a JSON object"),
                           ({"sh_degree": 9}, "sh_degree")]:
        with pytest.raises(ValueError, match=re.escape(says)):
            with_overrides(base, override)


def test_no_preset_prunes_by_screen_size():
    assert not preset("quick").densify.screen_size_prune
    assert not preset("synthetic").densify.screen_size_prune
    assert not preset("real").densify.screen_size_prune
    assert not TrainConfig().densify.screen_size_prune


def test_config_choices_are_checked_on_read():
    for name in ("quick", "synthetic", "real"):  # every preset round-trips
        assert TrainConfig.from_dict(preset(name).to_dict()) == preset(name)
    d = preset("quick").to_dict()
    d["reflection"]["termination"] = "never"
    with pytest.raises(ValueError, match="reflection.termination must be one of adaptive, fixed"):
        TrainConfig.from_dict(d)
    for bad in (-0.1, float("nan"), "wide", True):
        d = preset("quick").to_dict()
        d["raster"]["eps2d"] = bad
        with pytest.raises(ValueError, match="raster.eps2d must be"):
            TrainConfig.from_dict(d)


def test_every_config_field_is_type_and_range_checked():
    from warpgs.config import RANGES

    cfg = TrainConfig()
    for group, obj in [(None, cfg)] + [(f.name, getattr(cfg, f.name)) for f in dataclasses.fields(cfg)]:
        if not dataclasses.is_dataclass(obj):
            continue
        for f in dataclasses.fields(obj):
            if {"int", "float"} & {t.strip() for t in str(f.type).split("|")}:
                assert (group, f.name) in RANGES, f"{group}.{f.name}: numeric field without a range in config.RANGES"
    cases = [("schedule", "eval_every", -1, "schedule.eval_every must be >= 0"),
             ("schedule", "eval_every", "abc", "schedule.eval_every must be an integer"),
             ("schedule", "total", 0, "schedule.total must be >= 1"),
             ("schedule", "total", 10.5, "schedule.total must be an integer"),
             ("densify", "min_opacity", 2.0, r"densify.min_opacity must be in \[0, 1\]"),
             ("lr", "envmap_final", 0.0, "lr.envmap_final must be > 0"),
             ("lr", "opacity", float("inf"), "lr.opacity must be >= 0"),
             ("reflection", "envmap_refine_resolution", "big", "must be an integer or null"),
             ("densify", "spatial_order", 1, "densify.spatial_order must be true or false"),
             ("scope", "center", [0, 0], "scope.center must be null or three numbers"),
             (None, "sh_degree", 4, "sh_degree must be in 0..3"),
             (None, "eval_views", 0, "eval_views must be >= 1")]  # fmt: skip
    for group, name, value, message in cases:
        d = preset("quick").to_dict()
        if group is None:
            d[name] = value
        else:
            d[group][name] = value
        with pytest.raises(ValueError, match=message):
            TrainConfig.from_dict(d)
    d = preset("quick").to_dict()
    d["lr"]["envmap_final"] = None  # None where the field allows it
    assert TrainConfig.from_dict(d).lr.envmap_final is None


def test_the_run_renders_with_its_dilation_and_fresnel_gate_everywhere(tmp_path, mirror_data):
    """``raster.eps2d`` and ``reflection.fresnel`` reach the training renders, the checkpoint and what
    ``eval``/``render`` draw later."""
    from warpgs.evaluate import render_scene
    from warpgs.scene_io import load_run

    cfg = _tiny_config(mode="on")
    cfg.raster.eps2d = 0.05
    cfg.reflection.fresnel = 0.002
    summary = run_training(mirror_data, cfg, str(tmp_path / "run"), "cpu", progress=False)
    scene = load_run(summary["checkpoint"])
    assert scene.eps2d == 0.05 and scene.config.raster.eps2d == 0.05 and scene.fresnel == 0.002
    cam = mirror_data.test[0].camera
    kw = dict(mode=scene.render_mode, sh_degree=scene.sh_degree, background=scene.background)
    env = scene.envmap if scene.render_mode != "color" else None
    want = warpgs.render(scene.gaussians, cam, env, eps2d=0.05, fresnel=0.002, **kw).image.numpy()
    for other in (dict(fresnel=0.002), dict(eps2d=0.05)):  # each setting must change the image, or this shows nothing
        assert np.abs(want - warpgs.render(scene.gaussians, cam, env, **other, **kw).image.numpy()).max() > 1e-3
    np.testing.assert_array_equal(render_scene(scene, mirror_data.test[0]).image.numpy(), want)
    tr = Trainer(mirror_data, cfg, "cpu")
    tr.load_state(*ckpt.load(summary["checkpoint"]))
    np.testing.assert_array_equal(tr.render_view(cam, scene.render_mode).image.numpy(), want)
    # checkpoints written before the option render with 3DGS's 0.3
    old = dict(scene.meta)
    old.pop("eps2d")
    old.pop("fresnel")
    assert type(scene)(scene.gaussians, scene.envmap, old, scene.path).eps2d == 0.3
    assert type(scene)(scene.gaussians, scene.envmap, old, scene.path).fresnel == 0.0


def test_densify_statistic_channels(mirror_data):
    """``densify.grad_channels``: "color" (the reference) accumulates the base-colour-only 2D-mean gradient,
    "all" the gradient of every splatted channel;
    identical while the render is colour only (bootstrap), and different in the deferred phases, where the
    normal and strength channels carry the mirror's gradient."""
    stats = {}
    for channels in ("color", "all"):
        cfg = _tiny_config(mode="on")
        cfg.densify.grad_channels = channels
        t = Trainer(mirror_data, cfg, "cpu")
        t.step()
        assert t.render_mode() == "color"
        boot = t.grad2d_sum.numpy().copy()
        t.phase = Phase.DISCOVERY  # the same state as a mirror, one deferred step
        t.gaussians.refl_logits.assign(np.full(t.gaussians.count, logit(0.9), np.float32))
        t.grad2d_sum.zero_()
        t.step()
        assert t.render_mode() == "deferred"
        stats[channels] = boot, t.grad2d_sum.numpy().copy()
    np.testing.assert_array_equal(stats["color"][0], stats["all"][0])
    deferred_c, deferred_a = stats["color"][1], stats["all"][1]
    assert deferred_c.max() > 0
    assert np.abs(deferred_a - deferred_c).max() > 0.5 * deferred_c.max()


def test_spatial_order_only_moves_storage(mirror_data):
    # cfg.densify.spatial_order stores the rows in Morton order of the means (kernels/order.py): the same
    # Gaussians, rendered the same, only their rows move
    from test_order import _reference_codes

    trainers = {}
    for on in (False, True):
        cfg = _tiny_config()
        cfg.densify.spatial_order = on
        trainers[on] = Trainer(mirror_data, cfg, "cpu")
    plain, ordered = (trainers[k].params_np() for k in (False, True))
    means = ordered["means"]
    lo = means.min(axis=0).astype(np.float64)
    codes = _reference_codes(means, lo, 1.0 / np.maximum(means.max(axis=0) - lo, 1e-12))
    assert np.all(np.diff(codes) >= 0)
    assert not np.array_equal(plain["means"], ordered["means"])  # the random init was not already in order
    order = np.lexsort(plain["means"].T)
    again = np.lexsort(ordered["means"].T)
    for name in plain:
        np.testing.assert_array_equal(plain[name][order], ordered[name][again])
    cam = mirror_data.test[0].camera
    images = [trainers[k].render_view(cam, "deferred").image.numpy() for k in (False, True)]
    np.testing.assert_allclose(images[0], images[1], rtol=0, atol=1e-6)


def test_a_continuation_refines_only(tmp_path, mirror_data):
    """Trained parameters go on in refinement from iteration 1: every SH band of the model in use, its env map,
    the schedule's final learning rates, no densification, opacity reset or propagation."""
    from warpgs.continuation import continuation_config

    base = _tiny_config(mode="on")
    base.lr.rotation_final = 0.1 * base.lr.rotation
    base.lr.envmap_final = 0.1 * base.lr.envmap
    done = run_training(mirror_data, base, str(tmp_path / "a"), "cpu", progress=False, curves=False)
    meta, arrays = ckpt.load(done["checkpoint"])
    params = {n: arrays[f"opt/{n}/param"] for n in warpgs.model.PARAM_NAMES}
    env = warpgs.EnvMap(wp.array(arrays["opt/envmap/param"], dtype=wp.vec3), meta["envmap_activation"])
    cfg = continuation_config(base, sh_degree=3, reflection=True, eps2d=base.raster.eps2d)
    cfg.schedule.total = 25
    events = []
    t = Trainer(mirror_data, cfg, "cpu", log=events.append, init_params=params, init_envmap=env)
    t.continue_refinement()
    before = t.evaluate()["psnr"]
    np.testing.assert_array_equal(t.envmap.raw.numpy(), arrays["opt/envmap/param"])
    while t.iteration < cfg.schedule.total:
        t.step()
        assert t.phase == Phase.REFINEMENT and t.sh_degree == 3 and t.render_mode() == "deferred"
    kinds = {e["event"] for e in events}
    assert not kinds & {"densify", "opacity_reset", "propagation", "envmap_refined"}, kinds
    assert t.gaussians.count == len(params["means"])
    lrs = t._base_lrs(t.iteration)
    assert lrs["means"] == pytest.approx(base.lr.position_final * t.extent)
    assert lrs["quats"] == pytest.approx(base.lr.rotation_final) and lrs["envmap"] == pytest.approx(base.lr.envmap_final)
    assert [p["phase"] for p in t.phase_history] == ["refinement"]
    assert t.evaluate()["psnr"] > before - 0.5, "a short continuation must not undo the model"


def test_an_extended_run_refines_on_at_the_final_rates(tmp_path, mirror_data):
    """``extend_to`` on a resumed run: the phases stay, the refinement goes on to the new total with the decays
    ended where the schedule ended them; a checkpoint of it resumes the same way."""
    cfg = _tiny_config(mode="on")
    cfg.lr.envmap_final = 0.1 * cfg.lr.envmap
    out = str(tmp_path / "run")
    first = run_training(mirror_data, cfg, out, "cpu", progress=False, curves=False)
    with pytest.raises(ckpt.CheckpointError, match="extended, not shortened"):
        run_training(mirror_data, cfg, out, "cpu", progress=False, resume=out, extend_to=50, curves=False)
    more = run_training(mirror_data, cfg, out, "cpu", progress=False, resume=out, extend_to=100, stop_after=90, curves=False)
    assert more["iterations"] == 90 and more["phase_history"] == first["phase_history"]
    meta, _ = ckpt.load(more["checkpoint"])
    assert meta["config"]["schedule"]["total"] == 100 and meta["decay_end"] == 80
    t = Trainer(mirror_data, TrainConfig.from_dict(meta["config"]), "cpu")
    t.load_state(meta, ckpt.load(more["checkpoint"])[1])
    assert t._base_lrs(95)["envmap"] == pytest.approx(cfg.lr.envmap_final)
    last = run_training(mirror_data, cfg, out, "cpu", progress=False, resume=out, curves=False)
    assert last["iterations"] == 100 and last["phase"] == "refinement"
