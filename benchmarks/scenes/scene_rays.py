"""Rays against the analytic objects of a physically based scene's ``scene.json`` (make_pbr.py's spheres, cubes and
capped z-axis cylinders), in float64 numpy: which object a pixel sees, its normal, and whether an ideal mirror
there reflects another object of the scene (an inter-reflection, which a distant environment map cannot show).

A scene with a mesh object has no analytic answer here: :func:`supported` says so.
"""

from __future__ import annotations

import numpy as np

from make_pbr import _rotation

ANALYTIC = ("sphere", "cube", "cylinder")
EPS = 1e-6


def supported(objects: list[dict]) -> bool:
    return bool(objects) and all(isinstance(o, dict) and o.get("shape") in ANALYTIC for o in objects)


def _sphere(o, org, d):
    c, r = np.asarray(o["center"], np.float64), float(o["radius"])
    oc = org - c
    b = (oc * d).sum(-1)
    disc = b * b - ((oc * oc).sum(-1) - r * r)
    s = np.sqrt(np.maximum(disc, 0.0))
    t = np.where(-b - s > EPS, -b - s, -b + s)
    t = np.where((disc >= 0.0) & (t > EPS), t, np.inf)
    n = (org + np.where(np.isfinite(t), t, 0.0)[:, None] * d - c) / r
    return t, n


def _cube(o, org, d):
    """The slab test in the cube's frame (make_pbr's ``_affine``: rotation about x, then y, then z)."""
    R = _rotation(o.get("rotate", (0, 0, 0)))
    h = np.asarray(o["half"], np.float64)
    lo_ = (org - np.asarray(o["center"], np.float64)) @ R  # R^T (p - c), row vectors
    ld = d @ R
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / np.where(ld == 0.0, 1e-300, ld)
        t0, t1 = (-h - lo_) * inv, (h - lo_) * inv
    tmin, tmax = np.minimum(t0, t1), np.maximum(t0, t1)
    near, far = tmin.max(-1), tmax.min(-1)
    t = np.where(near > EPS, near, far)
    hit = (near <= far) & (t > EPS)
    t = np.where(hit, t, np.inf)
    p = lo_ + np.where(hit, t, 0.0)[:, None] * ld
    axis = np.abs(p / h).argmax(-1)
    nl = np.zeros_like(p)
    nl[np.arange(len(p)), axis] = np.sign(p[np.arange(len(p)), axis])
    return t, nl @ R.T


def _cylinder(o, org, d):
    c, r, hh = np.asarray(o["center"], np.float64), float(o["radius"]), float(o["height"]) / 2.0
    q = org - c
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = q[:, 0] * d[:, 0] + q[:, 1] * d[:, 1]
    cc = q[:, 0] ** 2 + q[:, 1] ** 2 - r * r
    disc = b * b - a * cc
    s = np.sqrt(np.maximum(disc, 0.0))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        cands = [np.where(a > 0, (-b - s) / a, np.inf), np.where(a > 0, (-b + s) / a, np.inf)]
        side_ok = [(disc >= 0) & (t > EPS) & (np.abs(q[:, 2] + t * d[:, 2]) <= hh) for t in cands]
        caps = [(z - q[:, 2]) / np.where(d[:, 2] == 0.0, 1e-300, d[:, 2]) for z in (-hh, hh)]
        cap_ok = [(t > EPS) & ((q[:, 0] + t * d[:, 0]) ** 2 + (q[:, 1] + t * d[:, 1]) ** 2 <= r * r) for t in caps]
    ts = np.stack([np.where(ok, t, np.inf) for t, ok in zip(cands + caps, side_ok + cap_ok)], -1)
    k = ts.argmin(-1)
    t = ts[np.arange(len(ts)), k]
    p = q + np.where(np.isfinite(t), t, 0.0)[:, None] * d
    n = np.stack([p[:, 0] / r, p[:, 1] / r, np.zeros(len(p))], -1)
    n[k == 2] = (0.0, 0.0, -1.0)
    n[k == 3] = (0.0, 0.0, 1.0)
    return t, n


_SHAPES = dict(sphere=_sphere, cube=_cube, cylinder=_cylinder)


def first_hit(objects: list[dict], org: np.ndarray, d: np.ndarray):
    """The nearest object along unit rays ``org + t d`` ([N, 3] each): (index [N], -1 for none; t; normal [N, 3])."""
    org, d = np.asarray(org, np.float64), np.asarray(d, np.float64)
    best_t = np.full(len(d), np.inf)
    idx = np.full(len(d), -1)
    nrm = np.zeros((len(d), 3))
    for i, o in enumerate(objects):
        t, n = _SHAPES[o["shape"]](o, org, d)
        closer = t < best_t
        best_t, idx, nrm = np.where(closer, t, best_t), np.where(closer, i, idx), np.where(closer[:, None], n, nrm)
    return idx, best_t, nrm


def pixel_rays(camera) -> np.ndarray:
    """[H, W, 3] unit world directions through the pixel centres of a warpgs Camera (OpenCV axes: x right, y down,
    z forward)."""
    ys, xs = np.mgrid[0 : camera.height, 0 : camera.width].astype(np.float64)
    K = camera.K
    d = np.stack([(xs + 0.5 - K[0, 2]) / K[0, 0], (ys + 0.5 - K[1, 2]) / K[1, 1], np.ones_like(xs)], -1)
    d = d @ camera.viewmat[:3, :3]  # R^T d, row vectors
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def mirror(d: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Directions ``d`` reflected about unit normals ``n`` (``[..., 3]`` each)."""
    return d - 2.0 * (d * n).sum(-1, keepdims=True) * n


def glossy_masks(objects: list[dict], camera) -> tuple[np.ndarray, np.ndarray]:
    """[H, W] bool masks of the pixel centres that see a non-diffuse object, and of those whose ideal mirror
    reflection there hits an object of the scene (``camera``: as in :func:`pixel_rays`)."""
    d = pixel_rays(camera).reshape(-1, 3)
    org = np.broadcast_to(camera.center, d.shape)
    idx, t, n = first_hit(objects, org, d)
    glossy = np.array([o["bsdf"].get("type") != "diffuse" for o in objects] + [False])  # [-1] is "no object"
    seen = glossy[idx]
    p = org + np.where(np.isfinite(t), t, 0.0)[:, None] * d
    hit2, _, _ = first_hit(objects, p + 1e-5 * n, mirror(d, n))
    shape = (camera.height, camera.width)
    return seen.reshape(shape), (seen & (hit2 >= 0)).reshape(shape)
