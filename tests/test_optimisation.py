"""Tiny optimisations through the whole deferred pipeline (render -> fused loss -> backward -> Adam):

* with the geometry fixed at the truth, a random env map is recovered from images rendered with a known one;
* a perturbed normal is pulled back toward the true one when the env map is known.

A mirror sphere of flat Gaussians (shortest axis = the sphere normal) seen from a few cameras."""

import numpy as np
import warp as wp

import warpgs
from warpgs.losses import image_loss
from warpgs.model import logit, rgb_to_sh_dc
from warpgs.optim import Adam

L_ENV = 8
SIZE = 32


def _quat_z_to(n):
    """wxyz quaternions rotating +z onto the unit vectors n [N, 3]."""
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, n)
    s = np.linalg.norm(axis, axis=1, keepdims=True)
    c = n @ z
    ang = np.arctan2(s[:, 0], c)
    axis = np.where(s > 1e-9, axis / np.maximum(s, 1e-12), np.array([1.0, 0.0, 0.0]))
    return np.concatenate([np.cos(ang / 2)[:, None], np.sin(ang / 2)[:, None] * axis], axis=1)


def _mirror_sphere(n=300, refl=0.95):
    k = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * k / n)
    theta = np.pi * (1 + 5**0.5) * k
    normals = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)
    sh = np.zeros((n, 1, 3), np.float32)
    sh[:, 0] = rgb_to_sh_dc(np.full((n, 3), 0.3))
    params = dict(means=normals, quats=_quat_z_to(normals), log_scales=np.log(np.tile([0.16, 0.16, 0.01], (n, 1))),
                  opacity_logits=np.full(n, logit(0.95)), sh=sh, refl_logits=np.full(n, logit(refl)))  # fmt: skip
    return params, normals


def _cameras():
    eyes = [(3.5, 0.5, 0.8), (-2.0, 2.8, 0.3), (0.3, -3.2, 1.5), (-1.5, -1.5, -2.8)]
    return [warpgs.Camera.look_at(e, (0, 0, 0), (0, 0, 1), 0.75, SIZE, SIZE) for e in eyes]


def _smooth_env_values():
    from warpgs.kernels.envmap import texel_directions_numpy

    d = texel_directions_numpy(L_ENV)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return np.stack([0.5 + 0.4 * d[..., 0], 0.5 + 0.35 * d[..., 1] * d[..., 2] + 0.1, 0.5 - 0.4 * d[..., 2]], -1)


def _targets(g, cams, env):
    return [wp.array(warpgs.render(g, c, env).image.numpy(), dtype=wp.vec3) for c in cams]


def _shortest_axes(quats, log_scales):

    q = quats / np.linalg.norm(quats, axis=1, keepdims=True)
    w, x, y, z = q.T
    R = np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], 1)  # fmt: skip
    k = np.argmin(log_scales, axis=1)
    return R[np.arange(len(q)), :, k]


def test_env_map_is_recovered():
    params, _ = _mirror_sphere()
    g = warpgs.Gaussians.from_numpy(params)
    cams = _cameras()
    true_env = warpgs.EnvMap.from_values(_smooth_env_values())
    targets = _targets(g, cams, true_env)
    env = warpgs.EnvMap.random(L_ENV, seed=3)
    opt = Adam()
    opt.add_group("envmap", env.raw, lr=0.05, per_gaussian=False)  # reference env-map learning rate

    def image_error():
        return np.mean([np.abs(warpgs.render(g, c, env).image.numpy() - t.numpy()).mean() for c, t in zip(cams, targets)])

    # texels the reflected rays actually reach (others get no gradient and cannot be recovered)
    seen = np.zeros(true_env.raw.shape, bool)
    for c, t in zip(cams, targets):
        v_tex = warpgs.render(g, c, env).backward(wp.ones((SIZE, SIZE), dtype=wp.vec3)).envmap.numpy()
        seen |= np.abs(v_tex).sum(-1) > 0
    assert seen.mean() > 0.3, "the views should see a good part of the env map"

    def texel_error():
        return np.abs(env.values() - true_env.values())[seen].mean()

    img0, tex0 = image_error(), texel_error()
    for it in range(150):
        c, t = cams[it % len(cams)], targets[it % len(cams)]
        r = warpgs.render(g, c, env)
        _, v_image = image_loss(r.image, t)
        opt.step({"envmap": r.backward(v_image).envmap})
    img1, tex1 = image_error(), texel_error()
    assert img1 < img0 / 10, f"image error {img0:.4f} -> {img1:.4f}: expected a 10x drop"  # measured ~50x
    assert tex1 < tex0 / 10, f"env-map error on seen texels {tex0:.4f} -> {tex1:.4f}: expected a 10x drop"  # ~40x


def test_perturbed_normals_are_pulled_back():
    params, normals = _mirror_sphere()
    g_true = warpgs.Gaussians.from_numpy(params)
    cams = _cameras()
    env = warpgs.EnvMap.from_values(_smooth_env_values())
    targets = _targets(g_true, cams, env)

    rng = np.random.default_rng(0)
    tilt = np.deg2rad(12.0)
    axis = np.cross(normals, rng.normal(size=normals.shape))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    half = tilt / 2
    dq = np.concatenate([np.full((len(axis), 1), np.cos(half)), np.sin(half) * axis], 1)  # rotation about `axis`
    q = params["quats"]
    # Hamilton product dq * q: the shortest axis tilts by `tilt` about `axis`
    w1, x1, y1, z1 = dq.T
    w2, x2, y2, z2 = q.T
    perturbed = np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                          w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], 1)  # fmt: skip
    g = warpgs.Gaussians.from_numpy(dict(params, quats=perturbed))

    def angle_error():
        n = _shortest_axes(g.quats.numpy(), params["log_scales"])
        return np.degrees(np.arccos(np.clip(np.abs((n * normals).sum(1)), -1, 1))).mean()

    err0 = angle_error()
    assert 10.0 < err0 < 14.0
    opt = Adam()
    opt.add_group("quats", g.quats, lr=0.002)
    for it in range(160):
        c, t = cams[it % len(cams)], targets[it % len(cams)]
        r = warpgs.render(g, c, env)
        _, v_image = image_loss(r.image, t)
        opt.step({"quats": r.backward(v_image, envmap_grad=False).quats})
    err1 = angle_error()
    assert err1 < err0 / 4, f"mean normal error {err0:.2f} deg -> {err1:.2f} deg: expected a 4x drop"  # 12 -> 1.1
