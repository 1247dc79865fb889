"""Built-in synthetic scenes, generated analytically and written in the Blender / NeRF-synthetic format.

:func:`generate` ray-traces a few analytic objects (numpy, float64) and writes::

    out_dir/
      transforms_train.json  transforms_val.json (= test)  transforms_test.json
      train/r_<i>.png                 RGBA 8-bit; RGB straight (not premultiplied), alpha = coverage
      test/r_<i>.png, test/r_<i>_normal.png   + 16-bit RGB world-space normals n * 0.5 + 0.5 (background 0)
      envmap_gt.exr, envmap_gt.png    the ground-truth environment map, equirectangular (z up), linear
      scene.json                      objects, materials, lighting, cameras, env map (for humans and tests)

Cameras: ``camera_angle_x`` = 0.6911112070083618 (NeRF-synthetic's), on a sphere of radius 4 around the
origin, looking at it with world z up; elevations with sin(elev) in [-0.35, 0.95] (upper hemisphere plus a
band below the equator). Train cameras are a jittered Fibonacci spiral over that band, test cameras are
uniform random on it; both from ``numpy.random.default_rng(seed)``. ``cameras="orbit"`` instead walks once
around the objects (azimuths evenly spaced from a random start, elevation 20 + 12 sin(2 azimuth) degrees),
with the test views half-way between train views: the overlap between neighbours that photos taken for
structure from motion have. ``transform_matrix`` is camera-to-world in
the Blender/OpenGL convention (x right, y up, z backward); K = [[f, 0, W/2], [0, f, H/2]] with
f = W / (2 tan(camera_angle_x / 2)), pixel centres at +0.5 (warpgs' convention).

Objects (all inside [-1.2, 1.2]^3, floating: no ground plane, the background is visible all around):

* ``sphere``: centre (0, 0, 0.25), radius 0.72, base albedo dark grey, reflection strength 0.9 (mirror-like;
  large, as the shiny-object benchmarks' ball, so reflections dominate the image);
* ``torus``: a ring around the sphere (major radius 1.02, minor 0.12, axis tilted 25 deg), orange, strength 0.5;
* ``box``: below the sphere, half extents (0.35, 0.35, 0.2), rotated 30 deg about z, blue, strength 0.

``scene="diffuse"`` is the same geometry with every strength 0 and a light-grey matte sphere (a black matte
sphere would be indistinguishable from a mirror in a black world, so "diffuse" would be ambiguous).

``textured=True`` gives a structure-from-motion feature detector something to match (the plain objects are
nearly uniform colours, while photos of a real object show its surface, the table and the room): each object's
albedo is mixed half and half with :func:`texture_color` at the hit point (a "dead leaves" colour texture fixed
in world space), and the scene stands on a floor (z = -1.2, just under the box) inside a sphere (radius 8, twice
the cameras'), both unshaded :func:`texture_color` (alpha 1 everywhere, their normals facing into the room; the
floor's nearby points give the wide triangulation angles that the far wall cannot). Reflections still see only
the env map.

Shading is exactly the paper's model (and warpgs' deferred pass), per ray::

    colour = (1 - r) * base + r * E(reflect(d, n)),     reflect(d, n) = d - 2 (d . n) n
    base   = albedo * (0.35 + 0.65 * max(n . l, 0)),     l = normalize(0.35, 0.25, 0.9)   (view-independent)

with d the unit view ray, n the true outward surface normal, r the material's strength. No shadows and no
inter-reflections: the reflected ray only looks up the env map. E is looked up through warpgs' own cube map
(:class:`warpgs.EnvMap`, resolution 64, ``identity`` activation, built with ``EnvMap.from_latlong`` from the
LDR lat-long source) with :func:`warpgs.kernels.envmap.lookup_forward`, so a learned cube map can match it
exactly; ``envmap_gt.exr`` is ``env.to_latlong(256)`` of that same cube map (512 x 256).

Antialiasing: 3 x 3 rays per pixel at offsets ((a + 0.5) / 3, (b + 0.5) / 3); alpha = covered fraction, RGB =
mean colour of the covered rays, normal = normalised mean normal of the covered rays. Views are rendered on up
to 4 threads (numpy and OpenCV release the GIL; env lookups are serialised); the output does not depend on it.
Speed: the default (96 x 96, 60 + 10 views) takes ~1.5-2.5 s on 2 CPU cores once Warp's kernel cache is warm.

Env-map sources (``envmap=``):

* ``None`` / ``"sunrise"``: ``assets/sunrise_ldr_256x128.png``, from the CC0 HDR ``sunrise.exr`` (Greg Zaal /
  Poly Haven "spruit_sunrise", via Blender's studio lights). **LDR rule** (see :func:`hdr_to_ldr` and
  ``assets/README.md``): downscale the linear HDR lat-long to 256 x 128 with area averaging (cv2.INTER_AREA),
  scale it so that the 90th percentile (over pixels, unweighted) of the Rec. 709 luminance
  0.2126 R + 0.7152 G + 0.0722 B is 0.5, clip to [0, 1]; stored as a linear (not sRGB) 16-bit PNG.
  :func:`build_sunrise_asset` regenerates it.
* ``"procedural"``: :func:`procedural_envmap`, an analytic sky/ground gradient with a few bright blobs (no asset).
* a path: ``.exr`` / ``.hdr`` get the LDR rule above, other images (PNG...) are used as [0, 1] values.
* an array [H, 2H, 3]: used as given, clipped to [0, 1].
"""

from __future__ import annotations

import json
import math
import os
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from warpgs.atomic import atomic_path, file_mode

CAMERA_ANGLE_X = 0.6911112070083618
CAMERA_RADIUS = 4.0
ELEVATION_SIN_RANGE = (-0.35, 0.95)
SUPERSAMPLE = 3
ENV_RESOLUTION = 64
ENV_GT_HEIGHT = 256
LIGHT_DIR = (0.35, 0.25, 0.9)  # normalised in use
AMBIENT, DIFFUSE = 0.35, 0.65
LDR_SIZE = (256, 128)  # (width, height)
LDR_PERCENTILE, LDR_TARGET = 90.0, 0.5
ASSET_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "assets")
SUNRISE_ASSET = "sunrise_ldr_256x128.png"
SCENES = ("reflective", "diffuse")
ROOM_RADIUS = 8.0  # textured scenes: twice the camera radius (parallax against the objects, overlap between views)
FLOOR_Z = -1.2  # textured scenes: the floor under the objects (the box's bottom is at z = -1.1)
TEXTURE_LAYERS = 4
LAYOUTS = ("spiral", "orbit")
ORBIT_ELEVATION_DEG = (30.0, 10.0)  # elevation = a + b sin(2 azimuth): up and down twice per round

_TORUS_TRACE_STEPS = 48
_TORUS_EPS = 1e-6


# --------------------------------------------------------------------------- env maps
def hdr_to_ldr(hdr: np.ndarray, size=LDR_SIZE, percentile: float = LDR_PERCENTILE,
               target: float = LDR_TARGET) -> np.ndarray:  # fmt: skip
    """The documented exposure-and-clip rule: area-downscale to ``size`` (W, H), scale so that the
    ``percentile``-th percentile of Rec. 709 luminance is ``target``, clip to [0, 1]. float32 [H, W, 3]."""
    import cv2

    img = np.ascontiguousarray(hdr[..., :3], np.float32)
    if size is not None and (img.shape[1], img.shape[0]) != tuple(size):
        img = cv2.resize(img, tuple(int(s) for s in size), interpolation=cv2.INTER_AREA)
    lum = img.astype(np.float64) @ np.array([0.2126, 0.7152, 0.0722])
    p = float(np.percentile(lum, percentile))
    scale = target / p if p > 0 else 1.0
    return np.clip(img.astype(np.float64) * scale, 0.0, 1.0).astype(np.float32)


def build_sunrise_asset(src_exr: str, dst_png: str | None = None) -> str:
    """Regenerate the packaged LDR asset from the HDR ``sunrise.exr`` (offline tool; not used at run time)."""
    from .exr import read_exr

    dst_png = dst_png or os.path.join(ASSET_DIR, SUNRISE_ASSET)
    ldr = hdr_to_ldr(read_exr(src_exr))
    _write_png(dst_png, np.round(ldr * 65535.0).astype(np.uint16)[..., ::-1])
    return dst_png


def _latlong_dirs(H: int, W: int) -> np.ndarray:
    """Directions of lat-long pixel centres (Blender convention: z up, centre column +x). [H, W, 3]."""
    th = np.pi * (np.arange(H) + 0.5) / H
    ph = np.pi - 2.0 * np.pi * (np.arange(W) + 0.5) / W
    th, ph = np.meshgrid(th, ph, indexing="ij")
    return np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1)


def procedural_envmap(height: int = 128) -> np.ndarray:
    """Analytic LDR sky: zenith blue -> pale horizon, dark brown-grey ground, a warm sun-like blob and two
    coloured blobs. float32 [height, 2 height, 3] in [0, 1], z up."""
    d = _latlong_dirs(height, 2 * height)
    z = d[..., 2:3]
    zenith, horizon, ground_h, nadir = (np.array(c) for c in ((0.15, 0.3, 0.75), (0.85, 0.8, 0.7),
                                                               (0.35, 0.3, 0.25), (0.1, 0.09, 0.08)))  # fmt: skip
    up = np.clip(z, 0.0, 1.0) ** 0.6
    down = np.clip(-z, 0.0, 1.0) ** 0.5
    img = np.where(z >= 0, horizon + (zenith - horizon) * up, ground_h + (nadir - ground_h) * down)
    blobs = [((0.6, -0.3, 0.35), 0.12, (1.0, 0.9, 0.6), 1.2),
             ((-0.5, 0.6, 0.5), 0.25, (0.3, 0.9, 0.4), 0.6),
             ((-0.3, -0.8, 0.1), 0.2, (0.9, 0.2, 0.6), 0.6)]  # fmt: skip
    for c, width, col, amp in blobs:
        c = np.asarray(c) / np.linalg.norm(c)
        ang = np.arccos(np.clip(d @ c, -1.0, 1.0))
        img = img + amp * np.exp(-0.5 * (ang / width) ** 2)[..., None] * np.asarray(col)
    return np.clip(img, 0.0, 1.0).astype(np.float32)


def load_envmap_source(envmap=None) -> tuple[np.ndarray, str]:
    """The LDR lat-long env map [H, 2H, 3] in [0, 1] and a description of where it came from."""
    import cv2

    if envmap is None or (isinstance(envmap, str) and envmap == "sunrise"):
        path = os.path.join(ASSET_DIR, SUNRISE_ASSET)
        raw = cv2.imread(path, cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise FileNotFoundError(f"packaged env map {path} is missing (package data not installed?)")
        return raw[..., ::-1].astype(np.float32) / 65535.0, f"sunrise (assets/{SUNRISE_ASSET})"
    if isinstance(envmap, str) and envmap == "procedural":
        return procedural_envmap(), "procedural"
    if isinstance(envmap, (str, os.PathLike)):
        from .exr import read_panorama

        path = os.fspath(envmap)
        img = read_panorama(path)
        if os.path.splitext(path)[1].lower() in (".exr", ".hdr"):
            return hdr_to_ldr(img), f"{path} (LDR rule: p{LDR_PERCENTILE:g} luminance -> {LDR_TARGET}, clip)"
        return np.clip(img, 0.0, 1.0), path
    img = np.asarray(envmap, np.float32)
    if img.ndim != 3 or img.shape[2] < 3 or img.shape[1] != 2 * img.shape[0]:
        raise ValueError(f"env map array must be [H, 2H, 3], got {img.shape}")
    return np.clip(img[..., :3], 0.0, 1.0), "array"


class _EnvLookup:
    """warpgs' cube map (identity activation) and its batch lookup kernel, on the CPU."""

    def __init__(self, latlong: np.ndarray):
        from warpgs import EnvMap
        from warpgs._warp import init_warp

        init_warp()
        self.lock = threading.Lock()
        self.env = EnvMap.from_latlong(latlong, resolution=ENV_RESOLUTION, activation="identity", device="cpu")

    def __call__(self, dirs: np.ndarray) -> np.ndarray:
        if dirs.shape[0] == 0:
            return np.zeros((0, 3))
        with self.lock:
            return self.env.lookup(dirs).astype(np.float64)


# --------------------------------------------------------------------------- scene description
def _rot(axis, deg) -> np.ndarray:
    a = np.asarray(axis, np.float64)
    a = a / np.linalg.norm(a)
    t = math.radians(deg)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(t) * K + (1 - math.cos(t)) * (K @ K)


def scene_objects(scene: str = "reflective") -> list[dict]:
    """The objects (geometry + material) of a built-in scene; ``rotation`` maps object-local to world."""
    if scene not in SCENES:
        raise ValueError(f"unknown synthetic scene {scene!r}; one of {SCENES}")
    refl = scene == "reflective"
    objs = [
        dict(name="mirror_sphere", type="sphere", center=[0.0, 0.0, 0.25], radius=0.72,
             albedo=[0.12, 0.12, 0.12] if refl else [0.75, 0.75, 0.75], strength=0.9 if refl else 0.0),
        dict(name="ring", type="torus", center=[0.0, 0.0, 0.25], major_radius=1.02, minor_radius=0.12,
             rotation=_rot([1, 0.3, 0], 25.0).tolist(), albedo=[0.9, 0.45, 0.1], strength=0.5 if refl else 0.0),
        dict(name="box", type="box", center=[0.0, 0.0, -0.9], half_extents=[0.35, 0.35, 0.2],
             rotation=_rot([0, 0, 1], 30.0).tolist(), albedo=[0.2, 0.45, 0.85], strength=0.0),
    ]  # fmt: skip
    return objs


# --------------------------------------------------------------------------- ray casting (float64 numpy)
# Each _hit_* takes origins o [N, 3] (or one shared origin [3]) and unit directions d [N, 3] and returns
# (t [N], inf on a miss; world normal [N, 3], arbitrary on a miss). Rays are first culled against the object's
# bounding sphere, so the exact test runs only on candidates.
def _sphere_interval(o, d, c, radius):
    """Entry/exit distances of the rays through a sphere (nan where they miss)."""
    oc = o - c
    b = d @ oc if oc.ndim == 1 else np.einsum("ij,ij->i", d, oc)
    cc = (oc @ oc if oc.ndim == 1 else np.einsum("ij,ij->i", oc, oc)) - radius * radius
    disc = b * b - cc
    with np.errstate(invalid="ignore"):
        sq = np.sqrt(disc)
    return -b - sq, -b + sq


def _rows(a, idx):
    return np.take(a, idx, axis=0)  # (much faster than a[idx] for [N, 3] arrays)


def _candidates(o, d, c, radius):
    """Indices of the rays that meet the bounding sphere in front of their origin, and their sub-arrays."""
    _, t1 = _sphere_interval(o, d, c, radius)
    idx = np.nonzero(t1 > 0)[0]  # nan (miss) compares False
    return idx, (o if o.ndim == 1 else _rows(o, idx)), _rows(d, idx)


def _hit_sphere(o, d, obj, tmax=None):
    c = np.asarray(obj["center"], np.float64)
    t0, t1 = _sphere_interval(o, d, c, obj["radius"])
    t = np.where(t0 > 1e-9, t0, t1)  # (origin inside: far root; never happens for our cameras)
    t = np.where(t > 1e-9, t, np.inf)  # nan -> inf
    p = o + np.where(np.isfinite(t), t, 0.0)[:, None] * d
    return t, (p - c) / obj["radius"]


def _hit_box(o, d, obj, tmax=None):
    R = np.asarray(obj["rotation"], np.float64)
    c = np.asarray(obj["center"], np.float64)
    h = np.asarray(obj["half_extents"], np.float64)
    N = d.shape[0]
    t = np.full(N, np.inf)
    n = np.zeros((N, 3))
    idx, oc, dc = _candidates(o, d, c, float(np.linalg.norm(h)) * 1.0001)
    ol = (oc - c) @ R  # R^T (o - c), row vectors
    dl = dc @ R
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dl
        t1 = (-h - ol) * inv
        t2 = (h - ol) * inv
    tmin = np.fmin(t1, t2)
    tmax = np.fmax(t1, t2)
    tnear = np.nanmax(tmin, axis=1)
    tfar = np.nanmin(tmax, axis=1)
    ok = (tnear <= tfar) & (tnear > 1e-9)
    ax = np.argmax(np.nan_to_num(tmin, nan=-np.inf), axis=1)
    rows = np.arange(len(ax))
    nl = np.zeros_like(dl)
    nl[rows, ax] = -np.sign(dl[rows, ax])
    t[idx] = np.where(ok, tnear, np.inf)
    n[idx] = nl @ R.T
    return t, n


def _torus_sdf(p, Rm, rm):
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    q = np.sqrt(x * x + y * y) - Rm
    return np.sqrt(q * q + z * z) - rm


def _torus_first_root(o, d, Rm, rm, smax):
    """Smallest real root s in [0, smax] (inf if none) of the quartic along unit rays o + s d (torus-local)."""
    b = np.einsum("ij,ij->i", o, d)
    c0 = np.einsum("ij,ij->i", o, o) + Rm * Rm - rm * rm
    a2 = d[:, 0] ** 2 + d[:, 1] ** 2
    a1 = o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1]
    a0 = o[:, 0] ** 2 + o[:, 1] ** 2
    coef = np.stack([4 * b, 4 * b * b + 2 * c0 - 4 * Rm * Rm * a2, 4 * b * c0 - 8 * Rm * Rm * a1,
                     c0 * c0 - 4 * Rm * Rm * a0], -1)  # fmt: skip
    M = np.zeros((o.shape[0], 4, 4))
    M[:, 0, :] = -coef
    M[:, 1, 0] = M[:, 2, 1] = M[:, 3, 2] = 1.0
    ev = np.linalg.eigvals(M)
    ok = (np.abs(ev.imag) <= 1e-7) & (ev.real >= -1e-9) & (ev.real <= smax[:, None])
    return np.where(ok, np.maximum(ev.real, 0.0), np.inf).min(axis=1)


def _hit_torus(o, d, obj, tmax=None):
    """First root of the ray-torus quartic (|p|^2 + R^2 - r^2)^2 - 4 R^2 (x^2 + y^2) (torus-local p), on the
    part of the ray inside the bounding sphere and the slab |z| <= r (and before ``tmax``): sphere tracing with
    the exact torus SDF (it never steps past the first hit) for 48 steps; the rays still marching (near-grazing
    ones, a few percent) solve the quartic in the remaining interval as companion-matrix eigenvalues (real: imag
    <= 1e-7); then two guarded Newton steps on the quartic."""
    Rot = np.asarray(obj["rotation"], np.float64)
    c = np.asarray(obj["center"], np.float64)
    Rm, rm = float(obj["major_radius"]), float(obj["minor_radius"])
    N = d.shape[0]
    t = np.full(N, np.inf)
    n = np.zeros((N, 3))
    bt0, bt1 = _sphere_interval(o, d, c, Rm + rm)
    if tmax is not None:
        bt1 = np.minimum(bt1, tmax)  # stop at an already found nearer hit (nan stays nan)
    idx = np.nonzero(bt1 > 0)[0]
    ol = np.broadcast_to((o - c) @ Rot, (idx.size, 3)) if o.ndim == 1 else _rows((o - c) @ Rot, idx)
    dl = _rows(d, idx) @ Rot
    with np.errstate(divide="ignore", invalid="ignore"):
        za = (-rm - ol[:, 2]) / dl[:, 2]
        zb = (rm - ol[:, 2]) / dl[:, 2]
    inside = np.abs(ol[:, 2]) <= rm
    par = np.abs(dl[:, 2]) < 1e-12
    z0 = np.where(par, np.where(inside, -np.inf, np.inf), np.fmin(za, zb))
    z1 = np.where(par, np.where(inside, np.inf, -np.inf), np.fmax(za, zb))
    t0 = np.maximum(np.maximum(z0, bt0[idx]), 0.0)
    t1 = np.minimum(z1, bt1[idx])
    sel = np.nonzero(t0 < t1)[0]
    ti = np.full(idx.size, np.inf)
    act, tt, tend = sel, t0[sel], t1[sel]
    # sphere tracing (never steps past the first hit), on compacted component arrays
    x, y, z = (_rows(ol, act) + tt[:, None] * _rows(dl, act)).T.copy()
    dx, dy, dz = _rows(dl, act).T.copy()
    for _ in range(_TORUS_TRACE_STEPS):
        if act.size == 0:
            break
        q = np.sqrt(x * x + y * y) - Rm
        s = np.sqrt(q * q + z * z) - rm
        hit = s < _TORUS_EPS
        ti[act[hit]] = tt[hit]
        tt += s
        x += s * dx
        y += s * dy
        z += s * dz
        keep = ~hit & (tt <= tend)
        if not keep.all():
            act, tt, tend, x, y, z, dx, dy, dz = (v[keep] for v in (act, tt, tend, x, y, z, dx, dy, dz))
    if act.size:  # slow (near-grazing) rays: the quartic's roots, in s = t - tt, as companion-matrix eigenvalues
        da = _rows(dl, act)
        ti[act] = _torus_first_root(_rows(ol, act) + tt[:, None] * da, da, Rm, rm, tend - tt) + tt
    h = np.nonzero(np.isfinite(ti))[0]
    oh, dh, th = _rows(ol, h), _rows(dl, h), ti[h]
    k = Rm * Rm - rm * rm
    for _ in range(2):
        p = oh + th[:, None] * dh
        s2 = np.einsum("ij,ij->i", p, p) + k
        f = s2 * s2 - 4 * Rm * Rm * (p[:, 0] ** 2 + p[:, 1] ** 2)
        fp = 4 * s2 * np.einsum("ij,ij->i", p, dh) - 8 * Rm * Rm * (p[:, 0] * dh[:, 0] + p[:, 1] * dh[:, 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            step = f / fp
        th = np.where(np.isfinite(step) & (np.abs(step) < 1e-4), th - step, th)
    p = oh + th[:, None] * dh
    rho = np.maximum(np.sqrt(p[:, 0] ** 2 + p[:, 1] ** 2), 1e-12)
    q = p.copy()
    q[:, 0] -= Rm * p[:, 0] / rho
    q[:, 1] -= Rm * p[:, 1] / rho
    q /= np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-12)
    t[idx[h]] = th
    n[idx[h]] = q @ Rot.T  # (scatter: fine)
    return t, n


_HIT = {"sphere": _hit_sphere, "box": _hit_box, "torus": _hit_torus}


def trace(origins: np.ndarray, dirs: np.ndarray, objects: list[dict]):
    """First hit of unit rays ``dirs`` [N, 3] from ``origins`` ([3] shared, or [N, 3]): (t [N] (inf: miss),
    object index [N] (-1: miss), world outward normal [N, 3] (0 on a miss))."""
    o = np.asarray(origins, np.float64)
    d = np.asarray(dirs, np.float64)
    N = d.shape[0]
    best_t = np.full(N, np.inf)
    best_k = np.full(N, -1, np.int64)
    best_n = np.zeros((N, 3))
    for k, obj in enumerate(objects):
        t, n = _HIT[obj["type"]](o, d, obj, best_t)
        closer = t < best_t
        np.copyto(best_t, t, where=closer)
        best_k[closer] = k
        np.copyto(best_n, n, where=closer[:, None])
    return best_t, best_k, best_n


# --------------------------------------------------------------------------- cameras
def _look_at_c2w(eye: np.ndarray) -> np.ndarray:
    """Blender/OpenGL camera-to-world (x right, y up, z backward) at ``eye`` looking at the origin, z up."""
    back = eye / np.linalg.norm(eye)
    right = np.cross(-back, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    M = np.eye(4)
    M[:3, 0], M[:3, 1], M[:3, 2], M[:3, 3] = right, up, back, eye
    return M


def _eye(z: np.ndarray, az: np.ndarray) -> np.ndarray:
    s = np.sqrt(1.0 - z * z)
    return CAMERA_RADIUS * np.stack([s * np.cos(az), s * np.sin(az), z], -1)


def _orbit_eyes(az: np.ndarray) -> np.ndarray:
    elev = np.radians(ORBIT_ELEVATION_DEG[0] + ORBIT_ELEVATION_DEG[1] * np.sin(2.0 * az))
    return _eye(np.sin(elev), az)


def camera_poses(n_train: int, n_test: int, seed: int = 0,
                 layout: str = "spiral") -> tuple[list[np.ndarray], list[np.ndarray]]:  # fmt: skip
    """(train, test) camera-to-world 4x4 (Blender convention), deterministic from ``seed``. ``layout``:
    ``"spiral"`` (the module docstring) or ``"orbit"``: a walk around the objects, as a person films them."""
    if layout not in LAYOUTS:
        raise ValueError(f"unknown camera layout {layout!r}; one of {LAYOUTS}")
    rng = np.random.default_rng(seed)
    if layout == "orbit":
        az0 = rng.uniform(0, 2 * np.pi)
        step = 2 * np.pi / n_train
        az_te = az0 + step * (np.arange(n_test) * n_train / max(n_test, 1) + 0.5)  # between two train views
        return ([_look_at_c2w(e) for e in _orbit_eyes(az0 + step * np.arange(n_train))],
                [_look_at_c2w(e) for e in _orbit_eyes(az_te)])  # fmt: skip
    z_lo, z_hi = ELEVATION_SIN_RANGE
    i = np.arange(n_train)
    z_tr = z_lo + (z_hi - z_lo) * (i + rng.uniform(0.1, 0.9, n_train)) / max(n_train, 1)
    az_tr = rng.uniform(0, 2 * np.pi) + i * np.pi * (3.0 - np.sqrt(5.0))  # golden angle
    z_te = rng.uniform(z_lo, z_hi, n_test)
    az_te = rng.uniform(0, 2 * np.pi, n_test)
    train = [_look_at_c2w(e) for e in _eye(z_tr, az_tr)]
    test = [_look_at_c2w(e) for e in _eye(z_te, az_te)]
    return train, test


def focal_from_angle(width: int, camera_angle_x: float = CAMERA_ANGLE_X) -> float:
    return 0.5 * width / math.tan(0.5 * camera_angle_x)


def pixel_rays(c2w: np.ndarray, width: int, height: int, ss: int = SUPERSAMPLE) -> np.ndarray:
    """Unit world rays of the ss x ss sub-samples, [height * ss, width * ss, 3] (sub-row-major per pixel)."""
    f = focal_from_angle(width)
    off = (np.arange(ss) + 0.5) / ss
    u = (np.arange(width)[:, None] + off[None]).reshape(-1)  # x in pixels
    v = (np.arange(height)[:, None] + off[None]).reshape(-1)
    x = (u - 0.5 * width) / f
    y = (v - 0.5 * height) / f
    X, Y = np.meshgrid(x, y)  # OpenCV camera: x right, y down, z forward
    R = c2w[:3, :3]
    d = X[..., None] * R[:, 0] - Y[..., None] * R[:, 1] - R[:, 2]
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


# --------------------------------------------------------------------------- rendering
def reflect_dirs(d: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Rays ``d`` [N, 3] mirrored about unit normals ``n`` [N, 3]: d - 2 (d . n) n."""
    return d - 2.0 * np.einsum("ij,ij->i", d, n)[:, None] * n


def shade(dirs, k, n, objects, env_lookup, points=None) -> np.ndarray:
    """The paper's colour for rays ``dirs`` hitting object ``k`` (>= 0) with normal ``n``. [N, 3]. With the hit
    ``points``, the albedo is textured (half :func:`texture_color`)."""
    albedo = np.array([o["albedo"] for o in objects], np.float64)[k]
    if points is not None:
        albedo = 0.5 * (albedo + texture_color(points))
    strength = np.array([o["strength"] for o in objects], np.float64)[k]
    light = np.asarray(LIGHT_DIR) / np.linalg.norm(LIGHT_DIR)
    base = albedo * (AMBIENT + DIFFUSE * np.maximum(n @ light, 0.0))[:, None]
    col = base.copy()
    refl = strength > 0
    if np.any(refl):
        d, nn, r = dirs[refl], n[refl], strength[refl][:, None]
        col[refl] = (1.0 - r) * base[refl] + r * env_lookup(reflect_dirs(d, nn))
    return col


def _value_noise(p: np.ndarray, freq: float, seed: int) -> np.ndarray:
    """Smooth RGB value noise at points ``p`` [N, 3]: random lattice colours (spacing 1 / ``freq``), blended
    with the smoothstep of the position inside each cell. [N, 3] in [0, 1]."""
    table = np.random.default_rng(seed).uniform(0.0, 1.0, (4096, 3))
    q = p * freq
    i = np.floor(q).astype(np.int64)
    f = q - i
    w = f * f * (3.0 - 2.0 * f)
    out = np.zeros_like(p)
    for c in np.ndindex(2, 2, 2):
        j = i + np.asarray(c)
        h = _lattice_hash(j, table.shape[0])
        wc = np.prod(np.where(np.asarray(c, bool), w, 1.0 - w), axis=1)
        out += wc[:, None] * table[h]
    return out


def _lattice_hash(j: np.ndarray, size: int) -> np.ndarray:
    """Deterministic table indices of integer lattice points ``j`` [N, 3]."""
    return ((j[:, 0] * 73856093) ^ (j[:, 1] * 19349663) ^ (j[:, 2] * 83492791)) % size


def _ball_layer(p: np.ndarray, cell: float, seed: int):
    """One layer of random balls, one per lattice cell of size ``cell`` (centre anywhere in the cell, radius
    0.2-0.5 cells, a random colour): (covered [N] bool, colour [N, 3]) at points ``p`` [N, 3]. A ball never
    leaves its cell by more than half a cell, so only the 2 x 2 x 2 cells nearest a point can cover it."""
    rng = np.random.default_rng(seed)
    centre, radius, colour = rng.uniform(0, 1, (4096, 3)), rng.uniform(0.2, 0.5, 4096), rng.uniform(0, 1, (4096, 3))
    q = p / cell
    base = np.floor(q - 0.5).astype(np.int64)
    covered = np.zeros(len(p), bool)
    out = np.zeros_like(p)
    for c in np.ndindex(2, 2, 2):
        j = base + np.asarray(c)
        h = _lattice_hash(j, 4096)
        inside = np.sum((q - j - centre[h]) ** 2, axis=1) < radius[h] ** 2
        out[inside] = colour[h[inside]]
        covered |= inside
    return covered, out


def texture_color(p: np.ndarray) -> np.ndarray:
    """The textured scenes' colour at points ``p`` [N, 3]: smooth colour noise under three layers of
    sharp-edged random balls (cells of 1, 0.5 and 0.25 units, finer ones on top), a "dead leaves" texture, whose
    edges and blobs at every scale are what a feature detector such as SIFT finds again from another
    viewpoint. [N, 3] in [0, 1]."""
    acc = 0.5 * (_value_noise(p, 0.6, 0) - 0.5) + 0.25 * (_value_noise(p, 1.2, 1) - 0.5)
    col = np.clip(0.5 + 1.6 * acc, 0.0, 1.0)
    for level in range(TEXTURE_LAYERS):
        covered, layer = _ball_layer(p, 0.5**level, 10 + level)
        col[covered] = layer[covered]
    return col


def render_view(c2w, width, height, objects, env_lookup, ss: int = SUPERSAMPLE, textured: bool = False):
    """(rgb [H, W, 3] straight colour, alpha [H, W], normal [H, W, 3] (0 on background)), float64.
    ``textured``: textured albedos, and rays that miss every object hit the floor at ``z = FLOOR_Z`` or the
    inside of the sphere of radius ``ROOM_RADIUS`` around the origin (unshaded :func:`texture_color`, alpha 1,
    normals facing into the room)."""
    o = c2w[:3, 3]
    d = pixel_rays(c2w, width, height, ss).reshape(-1, 3)
    t, k, n = trace(o, d, objects)
    hit = k >= 0
    col = np.zeros_like(d)
    points = o + t[hit, None] * d[hit] if textured else None
    col[hit] = shade(d[hit], k[hit], n[hit], objects, env_lookup, points)
    n = np.where(hit[:, None], n, 0.0)
    if textured:
        miss = ~hit
        dm = d[miss]
        _, t_far = _sphere_interval(o, dm, np.zeros(3), ROOM_RADIUS)  # cameras are inside the sphere
        nb = -(o + t_far[:, None] * dm) / ROOM_RADIUS
        with np.errstate(divide="ignore", invalid="ignore"):
            t_floor = (FLOOR_Z - o[2]) / dm[:, 2]
        floor = (t_floor > 0) & (t_floor < t_far)  # (nan: parallel rays miss)
        t_far = np.where(floor, t_floor, t_far)
        nb[floor] = (0.0, 0.0, 1.0)
        col[miss] = texture_color(o + t_far[:, None] * dm)
        n[miss] = nb
        hit = np.ones_like(hit)

    def box(a):  # [H*ss*W*ss, C] -> per-pixel sums [H, W, C]
        return a.reshape(height, ss, width, ss, -1).sum((1, 3))

    cnt = box(hit[:, None].astype(np.float64))
    alpha = cnt[..., 0] / (ss * ss)
    rgb = box(col) / np.maximum(cnt, 1.0)
    nsum = box(n)
    nrm = nsum / np.maximum(np.linalg.norm(nsum, axis=-1, keepdims=True), 1e-12)
    nrm = np.where(cnt > 0, nrm, 0.0)
    return rgb, alpha, nrm


# --------------------------------------------------------------------------- output
def _write_png(path: str, img: np.ndarray, mode: int | None = None) -> None:
    import cv2

    with atomic_path(path, ".png", mode=mode) as tmp:
        if not cv2.imwrite(tmp, img):
            raise OSError(f"could not write {path}")


def _write_json(path: str, obj) -> None:
    with open(path, "w") as f:
        json.dump(obj, f, indent=2)
        f.write("\n")


def generate(out_dir: str, scene: str = "reflective", width: int = 96, height: int = 96, n_train: int = 60,
             n_test: int = 10, seed: int = 0, envmap=None, textured: bool = False,
             cameras: str = "spiral", supersample: int = SUPERSAMPLE) -> str:  # fmt: skip
    """Write a built-in synthetic scene in the Blender / NeRF-synthetic format to ``out_dir``; returns it.
    See the module docstring for the layout, the cameras, the objects and the shading model; ``supersample``
    rays per pixel and axis (1: one ray through each pixel centre, 9x faster, aliased edges)."""
    from .envmaps import save_envmap

    if scene not in SCENES:
        raise ValueError(f"unknown synthetic scene {scene!r}; one of {SCENES}")
    if width <= 0 or height <= 0 or n_train <= 0 or n_test < 0:
        raise ValueError("width, height and n_train must be positive, n_test non-negative")
    if supersample < 1:
        raise ValueError("supersample must be positive")
    objects = scene_objects(scene)
    latlong, env_source = load_envmap_source(envmap)
    lookup = _EnvLookup(latlong)
    os.makedirs(os.path.join(out_dir, "train"), exist_ok=True)
    os.makedirs(os.path.join(out_dir, "test"), exist_ok=True)
    train, test = camera_poses(n_train, n_test, seed, cameras)

    mode = file_mode()

    def one(job):
        split, i, c2w = job
        rgb, alpha, nrm = render_view(c2w, width, height, objects, lookup, supersample, textured)
        stem = os.path.join(out_dir, split, f"r_{i}")
        rgba = np.concatenate([np.clip(rgb, 0.0, 1.0), alpha[..., None]], -1)
        rgba8 = np.round(rgba * 255.0).astype(np.uint8)
        rgba8[alpha == 0, :3] = 0
        _write_png(stem + ".png", rgba8[..., [2, 1, 0, 3]], mode)
        if split == "test":
            n16 = np.round((nrm * 0.5 + 0.5) * 65535.0).astype(np.uint16)
            n16[alpha == 0] = 0
            _write_png(stem + "_normal.png", n16[..., ::-1], mode)
        return {"file_path": f"./{split}/r_{i}", "transform_matrix": c2w.tolist()}

    jobs = [("train", i, c) for i, c in enumerate(train)] + [("test", i, c) for i, c in enumerate(test)]
    workers = max(1, min(16, os.cpu_count() or 1))  # 800x800 views take ~5 s each on one core
    with ThreadPoolExecutor(workers) as ex:  # numpy and cv2 release the GIL; views are independent
        results = list(ex.map(one, jobs))
    frames = {"train": results[: len(train)], "test": results[len(train):]}

    for name, fr in (("train", frames["train"]), ("val", frames["test"]), ("test", frames["test"])):
        _write_json(os.path.join(out_dir, f"transforms_{name}.json"), {"camera_angle_x": CAMERA_ANGLE_X, "frames": fr})

    save_envmap(lookup.env, os.path.join(out_dir, "envmap_gt"), height=ENV_GT_HEIGHT, up="z")
    light = (np.asarray(LIGHT_DIR) / np.linalg.norm(LIGHT_DIR)).tolist()
    _write_json(os.path.join(out_dir, "scene.json"), {
        "generator": "warpgs.data_tools.synthetic", "scene": scene, "seed": seed, "width": width, "height": height,
        "n_train": n_train, "n_test": n_test,
        "shading": "colour = (1 - strength) * base + strength * E(d - 2 (d.n) n); "
                   "base = albedo * (ambient + diffuse * max(n.light_dir, 0)); no shadows, no inter-reflections",
        "ambient": AMBIENT, "diffuse": DIFFUSE, "light_dir": light,
        "supersample": supersample, "supersample_offsets": ((np.arange(supersample) + 0.5) / supersample).tolist(),
        "background": "transparent (alpha 0); Blender convention: loaders composite onto white"
                      if not textured else f"textured floor (z = {FLOOR_Z}) and sphere (radius {ROOM_RADIUS}), alpha 1",
        "textured": bool(textured),
        "camera": {"camera_angle_x": CAMERA_ANGLE_X, "radius": CAMERA_RADIUS, "target": [0.0, 0.0, 0.0],
                   "up": [0.0, 0.0, 1.0], "elevation_sin_range": list(ELEVATION_SIN_RANGE),
                   "intrinsics": "fx = fy = W / (2 tan(camera_angle_x / 2)), cx = W / 2, cy = H / 2, "
                                 "pixel centres at +0.5"},
        "envmap": {"source": env_source, "gt_file": "envmap_gt.exr", "gt_size": [2 * ENV_GT_HEIGHT, ENV_GT_HEIGHT],
                   "cube_resolution": ENV_RESOLUTION, "activation": "identity", "up": "z",
                   "ldr_rule": f"area-downscale to {LDR_SIZE[0]}x{LDR_SIZE[1]}, scale so the {LDR_PERCENTILE:g}th "
                               f"percentile of Rec.709 luminance is {LDR_TARGET}, clip to [0, 1] (HDR sources)"},
        "objects": objects,
    })  # fmt: skip
    return out_dir
