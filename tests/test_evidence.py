"""kernels/evidence.py (the reflection decision's evidence on the device) against float64 numpy references of the
same sums, and Strategy.reflection_evidence against the whole evidence computed on the host from the maps."""

import dataclasses

import numpy as np
import pytest
import warp as wp

from warpgs.kernels import evidence
from warpgs.kernels.envmap import face_uv_numpy
from warpgs.losses import mse
from warpgs.model import SH_C0, rgb_to_sh_dc
from warpgs.render import NORMAL_CH, REFL_CH, render

from conftest import DEVICES
from test_strategy import _trained

L = 8


def _texels_numpy(normals: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        face, u, v = face_uv_numpy(normals)
    col = np.clip(np.nan_to_num(u * L, nan=0.0).astype(np.int64), 0, L - 1)  # a zero normal: texel 0 of its face
    row = np.clip(np.nan_to_num(v * L, nan=0.0).astype(np.int64), 0, L - 1)
    return (face * L + row) * L + col


def _hard_directions(rng, n: int) -> np.ndarray:
    """Random directions, the six axes, ties between axes (edges, corners), texel boundaries within a face, and
    tiny and huge lengths."""
    d = [rng.normal(size=(n, 3))]
    d.append(np.vstack([np.eye(3), -np.eye(3)]))
    d.append(np.array([[1, 1, 0], [1, -1, 0], [0, 1, 1], [0, 1, -1], [1, 0, 1], [-1, 0, -1], [1, 1, 1],
                       [-1, -1, -1], [1, -1, 1], [-1, 1, -1]], np.float64))  # fmt: skip
    k = np.arange(1, L)  # u exactly at texel boundaries (sc / ma = 2 k / L - 1) on +z
    d.append(np.stack([2.0 * k / L - 1.0, np.zeros_like(k, float), np.ones_like(k, float)], 1))
    d.append(rng.normal(size=(20, 3)) * 1e-20)
    d.append(rng.normal(size=(20, 3)) * 1e20)
    d.append(np.zeros((2, 3)))
    return np.vstack(d).astype(np.float32)


@wp.kernel
def _texel_of(n: wp.array(dtype=wp.vec3), out: wp.array(dtype=int)):
    i = wp.tid()
    out[i] = evidence._texel(n[i], 8)


@pytest.mark.parametrize("device", DEVICES)
def test_texel_matches_the_cube_map_face_layout(device):
    d = _hard_directions(np.random.default_rng(0), 2000)
    out = wp.zeros(len(d), dtype=int, device=device)
    wp.launch(_texel_of, dim=len(d), inputs=[wp.array(d, dtype=wp.vec3, device=device)], outputs=[out], device=device)
    np.testing.assert_array_equal(out.numpy(), _texels_numpy(d))


def _maps(rng, H=23, W=17, C=5):
    extra = rng.normal(size=(H, W, C)).astype(np.float32)
    extra[..., REFL_CH] = rng.random((H, W))
    extra[:3, :, REFL_CH] = 0.0  # no weight: skipped by the fit
    extra[3, :4, REFL_CH] = 1e-6  # w = 1e-12 <= 1e-10: skipped
    extra[4, :5, NORMAL_CH : NORMAL_CH + 3] = 0.0  # no normal: G = 0 in the residual
    img = lambda: rng.random((H, W, 3)).astype(np.float32)  # noqa: E731
    return dict(extra=extra, reflection=img(), final=img(), blended=img(), plain=img(), target=img(),
                weight=rng.random((H, W)).astype(np.float32))  # fmt: skip


@pytest.mark.parametrize("device", DEVICES)
def test_normal_fit_sums_weighted_reflections_per_texel(device):
    rng = np.random.default_rng(1)
    m = _maps(rng)
    H, W = m["final"].shape[:2]
    num = wp.zeros(6 * L * L, dtype=wp.vec3d, device=device)
    den = wp.zeros(6 * L * L, dtype=wp.float64, device=device)
    for _ in range(2):  # sums over views
        wp.launch(evidence.normal_fit, dim=(H, W), inputs=[wp.array(m["reflection"], dtype=wp.vec3, device=device),
                                                           wp.array(m["extra"], dtype=float, device=device), NORMAL_CH,
                                                           REFL_CH, L], outputs=[num, den], device=device)  # fmt: skip
    w = m["extra"][..., REFL_CH].astype(np.float64) ** 2
    keep = w > 1e-10
    idx = _texels_numpy(m["extra"][..., NORMAL_CH : NORMAL_CH + 3][keep])
    ref_num = np.zeros((6 * L * L, 3))
    ref_den = np.zeros(6 * L * L)
    np.add.at(ref_num, idx, w[keep][:, None] * m["reflection"][keep])
    np.add.at(ref_den, idx, w[keep])
    np.testing.assert_allclose(num.numpy(), 2 * ref_num, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(den.numpy(), 2 * ref_den, rtol=1e-12, atol=1e-12)
    assert (ref_den > 0).sum() > 20, "the test must reach many texels"


@pytest.mark.parametrize("device", DEVICES)
def test_residual_rows_sum_the_four_squared_errors(device):
    rng = np.random.default_rng(2)
    m = _maps(rng)
    H, W = m["final"].shape[:2]
    G = rng.random((6 * L * L, 3))
    rows = wp.empty((H, 4), dtype=wp.float64, device=device)
    a = lambda k: wp.array(m[k], dtype=wp.vec3, device=device)  # noqa: E731
    wp.launch(evidence.residual_rows, dim=H, inputs=[a("final"), a("reflection"), wp.array(m["weight"], device=device),
                                                     wp.array(m["extra"], dtype=float, device=device), NORMAL_CH,
                                                     REFL_CH, a("blended"), a("plain"), a("target"),
                                                     wp.array(G, dtype=wp.vec3d, device=device), L],
              outputs=[rows], device=device)  # fmt: skip
    f64 = {k: v.astype(np.float64) for k, v in m.items()}
    n = f64["extra"][..., NORMAL_CH : NORMAL_CH + 3]
    has_n = (n**2).sum(-1) > 1e-24
    g = np.where(has_n[..., None], G[_texels_numpy(m["extra"][..., NORMAL_CH : NORMAL_CH + 3])], 0.0)
    reflected = f64["weight"][..., None] * f64["reflection"]
    t = f64["target"]
    ref = np.stack([((f64["final"] - t) ** 2).sum((1, 2)),
                    ((f64["final"] - reflected + f64["blended"] - t) ** 2).sum((1, 2)),
                    ((f64["final"] - reflected + f64["extra"][..., REFL_CH, None] * g - t) ** 2).sum((1, 2)),
                    ((f64["plain"] - t) ** 2).sum((1, 2))], 1)  # fmt: skip
    np.testing.assert_allclose(rows.numpy(), ref, rtol=1e-12)
    assert not has_n[4, :5].any() and has_n.sum() > H * W - 10


@pytest.mark.parametrize("device", DEVICES)
def test_add_dc_accumulates_the_dc_gradient(device):
    rng = np.random.default_rng(3)
    g = rng.normal(size=(50, 16, 3)).astype(np.float32)
    acc = wp.zeros(50, dtype=wp.vec3d, device=device)
    for _ in range(3):
        wp.launch(evidence.add_dc, dim=50, inputs=[wp.array(g, dtype=wp.vec3, device=device)], outputs=[acc],
                  device=device)  # fmt: skip
    np.testing.assert_allclose(acc.numpy(), 3 * g[:, 0].astype(np.float64), rtol=1e-12)


def _host_evidence(t, fit_views, judge):
    """The decision's evidence from downloaded maps, in numpy: the same definitions as Strategy's."""
    n = t.gaussians.count
    num = np.zeros((n, 3))
    den = np.zeros((n, 3))
    tn = np.zeros((6 * L * L, 3))
    td = np.zeros(6 * L * L)
    for v in fit_views:
        maps = t.render_view(v.camera, "deferred").maps()
        w = maps["strength"].astype(np.float64) ** 2
        keep = w > 1e-10
        idx = _texels_numpy(maps["normal"][keep])
        np.add.at(tn, idx, w[keep][:, None] * maps["reflection"][keep])
        np.add.at(td, idx, w[keep])
        plain = t.render_view(v.camera, "color")
        for acc, target in ((num, maps["reflection"]), (den, np.ones_like(maps["reflection"]))):
            v_img = wp.array(np.ascontiguousarray(target), dtype=wp.vec3, device=t.device)
            acc += plain.backward(v_img, envmap_grad=False, statistic=False).sh.numpy()[:, 0].astype(np.float64)
    covered = den > 1e-8 * SH_C0
    mean = num / np.where(covered, den, 1.0)
    G = np.where(td[:, None] > 0, tn / np.maximum(td, 1e-12)[:, None], tn.sum(0) / max(td.sum(), 1e-12))
    refl = 1.0 / (1.0 + np.exp(-t.gaussians.refl_logits.numpy().astype(np.float64)))[:, None]
    sh = np.zeros((n, 1, 3), np.float32)
    sh[:, 0] = rgb_to_sh_dc(np.where(covered, refl * mean, 0.0))
    means = dataclasses.replace(t.gaussians, sh=wp.array(sh, dtype=wp.vec3, device=t.device))
    out = {k: [] for k in ("deferred", "folded", "normal_indexed", "no_env")}
    for v in judge:
        m = t.render_view(v.camera, "deferred").maps()
        reflected = m["weight"][..., None].astype(np.float64) * m["reflection"]
        blended = render(means, v.camera, None, mode="color", sh_degree=0, background=(0.0, 0.0, 0.0),
                         eps2d=t.cfg.raster.eps2d).image.numpy()  # fmt: skip
        nrm = m["normal"].astype(np.float64)
        has_n = (nrm**2).sum(-1) > 1e-24
        g = np.where(has_n[..., None], G[_texels_numpy(m["normal"])], 0.0)
        final = m["final"].astype(np.float64)
        out["deferred"].append(mse(final, v.image))
        out["folded"].append(mse(final - reflected + blended, v.image))
        out["normal_indexed"].append(mse(final - reflected + m["strength"][..., None] * g, v.image))
        out["no_env"].append(mse(t.render_view(v.camera, "color").image.numpy().astype(np.float64), v.image))
    return {k: -10.0 * np.log10(np.mean(v)) for k, v in out.items()}


@pytest.mark.parametrize("constant_env", [False, True])
def test_the_strategy_evidence_matches_the_host_computation(constant_env):
    t, _ = _trained(constant_env=constant_env, refl=0.9)
    fit_views, judge = t.strategy.evidence_views(t)
    fit = t.strategy.fit_view_independent(t, fit_views)
    ev = t.strategy.reflection_evidence(t, judge, fit)
    ref = _host_evidence(t, fit_views, judge)
    for k, v in ref.items():
        assert abs(getattr(ev, f"psnr_{k}") - v) < 1e-6, (k, getattr(ev, f"psnr_{k}"), v)
