"""Random initial points for formats without a point cloud (LLFF, instant-ngp): points sampled inside the
region the cameras' view frustums share.

The rule (:func:`frustum_init`):

1. **Depth range per camera** ``[near_i, far_i]`` (camera z, OpenCV axes):

   * ``bounds`` given (LLFF's per-image near/far): used as they are;
   * else from the **focus point** ``p*``, the least-squares point closest to all optical axes
     (``argmin_p sum_i |(I - d_i d_i^T)(p - c_i)|^2``, ``c_i`` centre, ``d_i`` viewing direction). It is used
     when the axes are not (nearly) parallel (smallest eigenvalue of ``mean_i (I - d_i d_i^T)`` >= 0.01, view
     directions spread by more than ~6 deg) and it lies in front of at least half the cameras. With ``D_i`` the
     depth of ``p*`` in camera ``i`` and ``r = median_i(D_i tan(half the smaller FOV of camera i))`` (the
     radius of the ball around ``p*`` that fills a typical camera's narrower field of view),
     ``near_i = max(D_i - r, 0.05 D_i)`` and ``far_i = D_i + r``;
   * else (forward-facing cameras without bounds, or a single camera): a guess from the camera layout,
     ``near_i = 0.5 s``, ``far_i = 4 s`` with ``s = max(4 x the camera spread, 1)`` (spread: the largest
     distance of a centre from the mean centre).

2. **Candidates**: uniform in the axis-aligned bounding box of the truncated frustums (the 8 corners of
   every camera's frustum between ``near_i`` and ``far_i``), intersected with the box ``p* +- 1.5 r`` whenever
   the focus point exists (with ``bounds`` too: loose LLFF bounds of a 360-degree capture then do not spread
   the points far beyond what the cameras look at).

3. **Kept** when at least ``ceil(min_fraction x N)`` cameras (default: half, at least one) see it: it
   projects inside the image (``0 <= u < W``, ``0 <= v < H``, pixel centres at +0.5) at a depth in
   ``[near_i, far_i]``. With more than 64 cameras the vote is taken among 64 of them, evenly spaced in the
   given order. Candidates are drawn in rounds (sized from the acceptance rate so far) until ``n_points`` are
   kept; when fewer than 5% of ``n_points`` are found after 64 rounds, ``min_fraction`` is halved (down to one
   camera) and sampling goes on. Points come back in the order they were accepted, deterministic for a given
   ``seed``.

Colours are grey, 0.5 (the reference's random init: ``SH2RGB(rand / 255)``, ~0.5).
"""

from __future__ import annotations

import math

import numpy as np

from warpgs.camera import Camera

DEFAULT_POINTS = 100_000
MIN_AXIS_SPREAD = 0.01  # smallest eigenvalue of mean(I - d d^T) for the focus point to be trusted
NEAR_FLOOR = 0.05  # near_i >= NEAR_FLOOR * D_i around the focus point
BOX_MARGIN = 1.5  # the candidate box around the focus point is p* +- BOX_MARGIN * r
MAX_ROUNDS = 64
MAX_CAMERAS = 64  # the visibility vote uses at most this many cameras, evenly spaced in the given order


def _centers_dirs(cameras: list[Camera]) -> tuple[np.ndarray, np.ndarray]:
    c = np.stack([cam.center for cam in cameras])
    d = np.stack([cam.viewmat[2, :3] for cam in cameras])  # camera +z (forward) in world coordinates
    return c, d / np.linalg.norm(d, axis=1, keepdims=True)


def focus_point(cameras: list[Camera]) -> np.ndarray | None:
    """The least-squares point closest to all optical axes, or None when the axes are (nearly) parallel or
    the point is behind more than half of the cameras (see the module docstring)."""
    if len(cameras) < 2:
        return None
    c, d = _centers_dirs(cameras)
    P = np.eye(3)[None] - d[:, :, None] * d[:, None, :]  # projectors orthogonal to each axis
    A = P.mean(0)
    if np.linalg.eigvalsh(A).min() < MIN_AXIS_SPREAD:
        return None
    p = np.linalg.solve(A, np.einsum("nij,nj->i", P, c) / len(cameras))
    depth = np.einsum("ni,ni->n", p[None] - c, d)
    if np.count_nonzero(depth > 0) * 2 < len(cameras):
        return None
    return p


def _half_fov_tan(cam: Camera) -> float:
    """tan of half the narrower field of view (through the principal point's nearer edge)."""
    K = cam.K
    tx = min(K[0, 2], cam.width - K[0, 2]) / K[0, 0]
    ty = min(K[1, 2], cam.height - K[1, 2]) / K[1, 1]
    return max(min(tx, ty), 1e-3)


def depth_ranges(cameras: list[Camera], bounds=None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, float]:
    """``(near [N], far [N], focus point or None, focus radius r)`` per step 1 of the module docstring."""
    n = len(cameras)
    p = focus_point(cameras)
    r = 0.0
    if p is not None:
        c, d = _centers_dirs(cameras)
        D = np.einsum("ni,ni->n", p[None] - c, d)
        r = float(np.median(np.maximum(D, 0.0) * np.array([_half_fov_tan(cam) for cam in cameras])))
        if not r > 0.0:
            p = None
    if bounds is not None:
        b = np.asarray(bounds, np.float64).reshape(n, 2)
        return b[:, 0].copy(), b[:, 1].copy(), p, r
    if p is not None:
        return np.maximum(D - r, NEAR_FLOOR * np.maximum(D, 1e-6)), D + r, p, r
    c, _ = _centers_dirs(cameras)
    s = max(4.0 * float(np.linalg.norm(c - c.mean(0), axis=1).max()), 1.0)
    return np.full(n, 0.5 * s), np.full(n, 4.0 * s), None, 0.0


def _frustum_corners(cam: Camera, near: float, far: float) -> np.ndarray:
    K = cam.K
    uv = np.array([[0, 0], [cam.width, 0], [0, cam.height], [cam.width, cam.height]], np.float64)
    rays = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1], np.ones(4)], -1)
    pc = np.concatenate([rays * near, rays * far])  # camera-space corners (z = depth)
    R, t = cam.viewmat[:3, :3], cam.viewmat[:3, 3]
    return (pc - t) @ R  # R^T (x - t)


def visible_counts(points: np.ndarray, cameras: list[Camera], near: np.ndarray, far: np.ndarray) -> np.ndarray:
    """How many cameras see each point: inside the image at a depth in ``[near_i, far_i]``. [P] int."""
    pts = np.asarray(points)
    counts = np.zeros(len(pts), np.int32)
    for cam, lo, hi in zip(cameras, near, far):
        R = cam.viewmat[:3, :3].astype(pts.dtype)
        pc = pts @ R.T + cam.viewmat[:3, 3].astype(pts.dtype)
        z = pc[:, 2]
        ok = (z >= lo) & (z <= hi)
        zs = np.where(ok, z, 1.0)
        u = pc[:, 0] / zs * cam.K[0, 0] + cam.K[0, 2]
        ok &= (u >= 0) & (u < cam.width)
        v = pc[:, 1] / zs * cam.K[1, 1] + cam.K[1, 2]
        ok &= (v >= 0) & (v < cam.height)
        counts += ok
    return counts


def frustum_init(cameras, n_points: int = DEFAULT_POINTS, bounds=None, min_fraction: float = 0.5,
                 seed: int = 0) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Random points in the cameras' common view region (rule in the module docstring).

    Args:
        cameras: :class:`~warpgs.camera.Camera` s (or :class:`~warpgs.dataset.View` s), the training views.
        n_points: how many points to return (fewer only when the region is tiny; never zero).
        bounds: optional per-camera ``[N, 2]`` (near, far) depths (LLFF's ``poses_bounds.npy`` bounds).
        min_fraction: a point is kept when at least ``ceil(min_fraction N)`` cameras see it.
        seed: of ``numpy.random.default_rng``.

    Returns:
        ``(points [P, 3] float32, colors [P, 3] float32 = 0.5)``.

    Raises:
        ValueError: no cameras, invalid ``bounds``, or no candidate point is seen by any camera.
    """
    cams = [getattr(c, "camera", c) for c in cameras]
    if not cams:
        raise ValueError("frustum_init: no cameras")
    n_points = int(n_points)
    if n_points < 1:
        raise ValueError(f"frustum_init: n_points must be >= 1, got {n_points}")
    if bounds is not None:
        b = np.asarray(bounds, np.float64)
        ok = b.shape == (len(cams), 2) and np.all(np.isfinite(b))
        if not ok or np.any(b[:, 0] <= 0) or np.any(b[:, 1] <= b[:, 0]):
            raise ValueError(f"frustum_init: bounds must be [N, 2] finite with 0 < near < far, got shape {b.shape}")
    near, far, p, r = depth_ranges(cams, bounds)
    corners = np.concatenate([_frustum_corners(cam, lo, hi) for cam, lo, hi in zip(cams, near, far)])
    lo_box, hi_box = corners.min(0), corners.max(0)
    if p is not None:
        lo_f, hi_f = p - BOX_MARGIN * r, p + BOX_MARGIN * r
        if np.all(np.maximum(lo_box, lo_f) < np.minimum(hi_box, hi_f)):
            lo_box, hi_box = np.maximum(lo_box, lo_f), np.minimum(hi_box, hi_f)
    if len(cams) > MAX_CAMERAS:  # the visibility vote on an evenly spaced subset (speed)
        sel = np.linspace(0, len(cams) - 1, MAX_CAMERAS).round().astype(int)
        cams, near, far = [cams[i] for i in sel], near[sel], far[sel]
    rng = np.random.default_rng(seed)
    need = max(1, math.ceil(min_fraction * len(cams)))
    kept: list[np.ndarray] = []
    total = drawn = accepted = 0
    rounds = 0
    while total < n_points:
        rate = max(accepted / drawn, 0.01) if drawn else 0.25  # acceptance so far: size the next batch
        batch = int(np.clip(1.2 * (n_points - total) / rate, 4096, 2_000_000))
        cand = rng.uniform(lo_box, hi_box, (batch, 3)).astype(np.float32)
        ok = visible_counts(cand, cams, near, far) >= need
        drawn += batch
        accepted += int(ok.sum())
        if ok.any():
            kept.append(cand[ok])
            total += int(ok.sum())
        rounds += 1
        if rounds >= MAX_ROUNDS:
            if total >= max(1, n_points // 20) or need == 1:
                break
            need, rounds, drawn, accepted = max(1, need // 2), 0, 0, 0  # relax: fewer cameras must agree
    if total == 0:
        raise ValueError("frustum_init: no point of the cameras' frusta is seen by any camera")
    pts = np.concatenate(kept)[:n_points].astype(np.float32)
    return pts, np.full_like(pts, 0.5)
