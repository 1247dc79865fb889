"""Render the physically based benchmark scenes with Mitsuba 3 into the Blender / NeRF-synthetic layout.

These scenes are drawn by an independent path tracer (Mitsuba 3.9.1, ``llvm_ad_rgb`` on CPU or ``cuda_ad_rgb``),
not by warpgs' own shading model, so they test the method on data it did not generate. Conventions, the scene
table, samples per pixel and noise floors: ``docs/pbr_scenes.md``. Usage::

    python benchmarks/scenes/make_pbr.py --size 256 --out /work/data/pbr/256            # every scene
    python benchmarks/scenes/make_pbr.py --size 512 --scenes shiny_ball,metal_rough010,mirror_scene,diffuse_textured \\
        --out /work/data/pbr/512 --variant cuda_ad_rgb                                     # the GPU set
    python benchmarks/scenes/make_pbr.py --measure-noise --scenes shiny_ball               # noise floor only
    python benchmarks/scenes/make_pbr.py --list

Each scene is written to ``OUT/<scene>.tmp`` and renamed to ``OUT/<scene>`` once complete, so a scene folder
that exists is complete; an existing scene is skipped. An interrupted scene resumes from its ``.tmp`` folder
(views are deterministic, so a resumed scene is identical to an uninterrupted one). Per scene::

    transforms_train.json, transforms_test.json   camera_angle_x + frames (file_path, camera-to-world, OpenGL axes)
    train/r_<i>.png, test/r_<i>.png                8-bit sRGB RGBA, straight alpha (colour 0 where alpha is 0)
    test/r_<i>_normal.png                          16-bit RGB, world-space shading normal * 0.5 + 0.5, 0 off the object
    test/r_<i>_depth.exr                           float32 (one channel "Y"): camera-space z (distance along the
                                                   optical axis), mean over the pixel's object samples, 0 off it
    envmap_gt.exr                                  the exact lat-long map that lit the scene (scaled, clamped, sun)
    scene.json                                     label, objects and materials, env map, spp, seeds, noise floor

Every scene also appends one JSON row (date, commit, device, command, options, metrics) to
``benchmarks/results/pbr_scenes.jsonl``.
"""

from __future__ import annotations

import argparse
import datetime
import glob
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
import zlib

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, HERE)
import fetch_envmaps  # noqa: E402  (the sibling script)

MITSUBA_VERSION = "3.9.1"
VARIANTS = ("llvm_ad_rgb", "cuda_ad_rgb")
N_TRAIN, N_TEST = 100, 25
CAMERA_SEED = 0  # warpgs.data_tools.synthetic.camera_poses(N_TRAIN, N_TEST, CAMERA_SEED): the built-in scenes' rig
PASS_SPP = 64  # one multijitter pass (8 x 8: multijitter stratifies exactly only for square counts)
NOISE_TARGET_DB = 40.0  # PSNR between two renders of one view with different seeds, full image
NOISE_MARGIN_DB = 0.5  # aimed above the target when choosing spp from the 64-spp pilot
NOISE_VIEWS = (0, 1, 2)  # test views the noise floor is measured on
MAX_PASSES = 32
NOISE_REPLICA = 1  # seed replica of the second render in a noise pair (replica 0 is the dataset itself)
EXPOSURE_PERCENTILE, EXPOSURE_TARGET = 95.0, 0.9  # linear max-channel of object pixels after scaling the map
EXPOSURE_VIEWS, EXPOSURE_SIZE, EXPOSURE_SPP = (0, 25, 50, 75), 64, 16  # the pilot render that sets the scale
INTEGRATOR = {"type": "path", "max_depth": 16, "rr_depth": 8, "hide_emitters": True}
# Mitsuba's envmap is y-up in its own frame; this to_world gives Blender's lat-long in a z-up world:
# local x -> world y, local y -> world z, local z -> world x (docs/pbr_scenes.md, tests/test_pbr_conventions.py).
ENVMAP_TO_WORLD = np.array([[0, 0, 1, 0], [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 1]], np.float64)
# Mitsuba's perspective sensor looks along its +z with +x to the image left: c2w (OpenGL) @ this is its to_world.
OPENGL_TO_MITSUBA_CAMERA = np.diag([-1.0, 1.0, -1.0, 1.0])
RESULTS = os.path.join(REPO, "benchmarks", "results", "pbr_scenes.jsonl")
DEFAULT_ENV_CACHE = fetch_envmaps.DEFAULT_CACHE


class UsageError(Exception):
    """Bad input: reported as one ``warpgs: error:`` line, exit status 2."""


# --------------------------------------------------------------------------- scenes
def _rgb(*v):
    return [float(x) for x in v]


SCENES: dict[str, dict] = {
    "shiny_ball": dict(
        label="specular", envmap="studio",
        description="the shiny ball: a smooth clear coat (ior 1.5) over a blue diffuse base, radius 1",
        objects=[dict(shape="sphere", center=[0, 0, 0], radius=1.0,
                      bsdf=dict(type="plastic", diffuse_reflectance=_rgb(0.05, 0.15, 0.55), int_ior=1.5))]),
    "metal_rough010": dict(
        label="specular", envmap="forest",
        description="a lumpy gold blob, GGX rough conductor, alpha 0.1",
        objects=[dict(shape="mesh", mesh="blob", center=[0, 0, 0], scale=0.95,
                      bsdf=dict(type="roughconductor", material="Au", distribution="ggx", alpha=0.1))]),
    "metal_rough030": dict(
        label="specular", envmap="sunset",
        description="a tilted copper torus, GGX rough conductor, alpha 0.3",
        objects=[dict(shape="mesh", mesh="torus", center=[0, 0, 0], scale=1.0, rotate=[35, 20, 0],
                      bsdf=dict(type="roughconductor", material="Cu", distribution="ggx", alpha=0.3))]),
    "mirror_scene": dict(
        label="specular", envmap="courtyard",
        description="an ideal mirror sphere beside a textured diffuse cube and a diffuse capped cylinder, "
                    "which occlude each other and are seen in the mirror",
        objects=[dict(shape="sphere", center=[0.25, -0.3, 0.0], radius=0.55, bsdf=dict(type="conductor", material="none")),
                 dict(shape="cube", center=[-0.55, 0.5, -0.2], half=[0.38, 0.38, 0.38], rotate=[0, 0, 30],
                      bsdf=dict(type="diffuse", reflectance="texture:tiles")),
                 dict(shape="cylinder", center=[0.55, 0.6, 0.0], radius=0.22, height=1.1,
                      bsdf=dict(type="diffuse", reflectance=_rgb(0.75, 0.7, 0.6)))]),
    "glossy_plastic": dict(
        label="specular", envmap="sunrise",
        description="a red rounded box (|x|^6 + |y|^6 + |z|^6 = r^6), GGX rough plastic, alpha 0.05",
        objects=[dict(shape="mesh", mesh="rounded_box", center=[0, 0, 0], scale=0.8, rotate=[20, -15, 30],
                      bsdf=dict(type="roughplastic", distribution="ggx", alpha=0.05,
                                diffuse_reflectance=_rgb(0.6, 0.06, 0.05), int_ior=1.5))]),
    "glossy_knot": dict(
        label="specular", envmap="interior",
        description="a thin (2, 3) torus knot tube, green GGX rough plastic, alpha 0.02",
        objects=[dict(shape="mesh", mesh="torus_knot", center=[0, 0, 0], scale=1.0, rotate=[0, 0, 0],
                      bsdf=dict(type="roughplastic", distribution="ggx", alpha=0.02,
                                diffuse_reflectance=_rgb(0.08, 0.4, 0.12), int_ior=1.5))]),
    "diffuse_textured": dict(
        label="diffuse", envmap="city",
        description="a cube with a strong procedural texture and a checkered, striped sphere, Lambertian",
        objects=[dict(shape="cube", center=[-0.35, -0.25, -0.1], half=[0.5, 0.5, 0.5], rotate=[0, 0, 25],
                      bsdf=dict(type="diffuse", reflectance="texture:tiles")),
                 dict(shape="sphere", center=[0.5, 0.5, 0.05], radius=0.48,
                      bsdf=dict(type="diffuse", reflectance="texture:checker_stripes"))]),
    "diffuse_sun": dict(
        label="diffuse", envmap="forest", env_scale_rel=0.15,
        sun=dict(direction=[0.55, -0.45, 0.70], angular_radius_deg=2.0, irradiance_ratio=4.0, color=_rgb(1.0, 0.93, 0.8)),
        description="Lambertian sphere, cube and cylinder that shadow each other under a small bright sun disc "
                    "(painted into a dim forest map)",
        objects=[dict(shape="sphere", center=[0.35, 0.35, 0.1], radius=0.5, bsdf=dict(type="diffuse", reflectance=_rgb(0.7, 0.7, 0.7))),
                 dict(shape="cube", center=[-0.4, -0.3, -0.25], half=[0.35, 0.35, 0.35], rotate=[0, 0, 15],
                      bsdf=dict(type="diffuse", reflectance=_rgb(0.2, 0.45, 0.75))),
                 dict(shape="cylinder", center=[-0.45, 0.55, 0.0], radius=0.2, height=1.2,
                      bsdf=dict(type="diffuse", reflectance=_rgb(0.8, 0.5, 0.2)))]),
    "diffuse_matte": dict(
        label="diffuse", envmap="interior",
        description="a terracotta Lambertian blob inside a pale Lambertian torus, plain colours (no texture)",
        objects=[dict(shape="mesh", mesh="blob", center=[0, 0, 0], scale=0.7,
                      bsdf=dict(type="diffuse", reflectance=_rgb(0.65, 0.32, 0.2))),
                 dict(shape="mesh", mesh="torus", center=[0, 0, 0], scale=1.05, rotate=[70, 0, 20],
                      bsdf=dict(type="diffuse", reflectance=_rgb(0.75, 0.75, 0.68)))]),
    "diffuse_ball": dict(
        label="diffuse", envmap="studio",
        description="the shiny ball's sphere and light without its coat: a plain blue Lambertian sphere",
        objects=[dict(shape="sphere", center=[0, 0, 0], radius=1.0,
                      bsdf=dict(type="diffuse", reflectance=_rgb(0.05, 0.15, 0.55)))]),
    "diffuse_knot": dict(
        label="diffuse", envmap="interior",
        description="glossy_knot's torus knot and light with a plain green Lambertian material",
        objects=[dict(shape="mesh", mesh="torus_knot", center=[0, 0, 0], scale=1.0, rotate=[0, 0, 0],
                      bsdf=dict(type="diffuse", reflectance=_rgb(0.08, 0.4, 0.12)))]),
}
GPU_SET = ("shiny_ball", "metal_rough010", "mirror_scene", "diffuse_textured")  # also rendered at 512


# --------------------------------------------------------------------------- geometry (numpy)
def _rotation(deg_xyz) -> np.ndarray:
    """R = Rz @ Ry @ Rx (degrees): rotate about x first."""
    ax, ay, az = np.radians(np.asarray(deg_xyz, np.float64))
    cx, sx, cy, sy, cz, sz = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), np.cos(az), np.sin(az)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _icosphere(level: int) -> tuple[np.ndarray, np.ndarray]:
    t = (1.0 + 5.0**0.5) / 2.0
    v = [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
         [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]]  # fmt: skip
    f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6],
         [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
         [8, 6, 7], [9, 8, 1]]  # fmt: skip
    verts = np.array(v, np.float64)
    verts /= np.linalg.norm(verts, axis=1, keepdims=True)
    faces = np.array(f, np.int64)
    for _ in range(level):
        edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(edges, axis=0, return_inverse=True)
        mid = verts[uniq[:, 0]] + verts[uniq[:, 1]]
        mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        m = inv.reshape(3, -1).T + len(verts)  # midpoints of edges (01, 12, 20) per face
        a, b, c = faces.T
        faces = np.concatenate([np.stack([a, m[:, 0], m[:, 2]], 1), np.stack([b, m[:, 1], m[:, 0]], 1),
                                np.stack([c, m[:, 2], m[:, 1]], 1), m])  # fmt: skip
        verts = np.concatenate([verts, mid])
    return verts, faces


def _vertex_normals(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    fn = np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]])  # area-weighted
    n = np.zeros_like(verts)
    for k in range(3):
        np.add.at(n, faces[:, k], fn)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def _tube_mesh(curve, n_along: int, n_around: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """A closed tube of ``radius`` around the closed curve ``curve(t)`` (t in [0, 2 pi)), Frenet frame."""
    t = 2.0 * np.pi * np.arange(n_along) / n_along
    h = 1e-4
    c, dc = curve(t), (curve(t + h) - curve(t - h)) / (2 * h)
    ddc = (curve(t + h) - 2 * curve(t) + curve(t - h)) / (h * h)
    T = dc / np.linalg.norm(dc, axis=1, keepdims=True)
    N = ddc - np.einsum("ij,ij->i", ddc, T)[:, None] * T
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    B = np.cross(T, N)
    a = 2.0 * np.pi * np.arange(n_around) / n_around
    ring = np.cos(a)[None, :, None] * N[:, None] + np.sin(a)[None, :, None] * B[:, None]  # [along, around, 3]
    verts = (c[:, None] + radius * ring).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n_along), np.arange(n_around), indexing="ij")
    i1, j1 = (i + 1) % n_along, (j + 1) % n_around
    idx = lambda a_, b_: (a_ * n_around + b_).reshape(-1)  # noqa: E731
    faces = np.concatenate([np.stack([idx(i, j), idx(i1, j), idx(i1, j1)], 1),
                            np.stack([idx(i, j), idx(i1, j1), idx(i, j1)], 1)])  # fmt: skip
    # orient outward: the winding must agree with the ring direction
    fn = np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]])
    if np.einsum("ij,ij->", fn, (ring.reshape(-1, 3))[faces[:, 0]]) < 0:
        faces = faces[:, [0, 2, 1]]
    return verts, faces


def build_mesh(kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices [V, 3], faces [F, 3], unit vertex normals [V, 3]) of a named shape, about unit size."""
    if kind == "blob":  # a sphere with a few smooth lumps: varied curvature, no symmetry
        v, f = _icosphere(6)
        x, y, z = v.T
        r = 1.0 + 0.12 * np.sin(3 * x + 1.0) * np.sin(2 * y + 0.5) + 0.08 * np.cos(4 * z - 0.3 + 2 * x)
        v = v * r[:, None]
        return v, f, _vertex_normals(v, f)
    if kind == "rounded_box":  # |x|^6 + |y|^6 + |z|^6 = 1, analytic normals
        v, f = _icosphere(6)
        p = 6.0
        v = v / (np.sum(np.abs(v) ** p, axis=1, keepdims=True) ** (1.0 / p))
        n = np.sign(v) * np.abs(v) ** (p - 1)
        return v, f, n / np.linalg.norm(n, axis=1, keepdims=True)
    if kind == "torus":  # major radius 0.72, minor 0.26, axis z
        def circle(t):
            return 0.72 * np.stack([np.cos(t), np.sin(t), np.zeros_like(t)], -1)

        v, f = _tube_mesh(circle, 256, 96, 0.26)
        return v, f, _vertex_normals(v, f)
    if kind == "torus_knot":  # (2, 3) torus knot, tube radius 0.11, inside about [-1, 1]^2 x [-0.5, 0.5]
        def knot(t):
            r = 0.62 + 0.3 * np.cos(3 * t)
            return np.stack([r * np.cos(2 * t), r * np.sin(2 * t), 0.35 * np.sin(3 * t)], -1)

        v, f = _tube_mesh(knot, 1024, 48, 0.11)
        return v, f, _vertex_normals(v, f)
    raise ValueError(f"unknown mesh {kind!r}")


# --------------------------------------------------------------------------- textures (numpy, linear RGB)
def _smooth_noise(rng, size: int, cells: int) -> np.ndarray:
    import cv2

    g = rng.uniform(0.0, 1.0, (cells, cells, 3)).astype(np.float32)
    return cv2.resize(g, (size, size), interpolation=cv2.INTER_CUBIC)


def build_texture(kind: str, size: int = 512) -> np.ndarray:
    """float32 [size, size, 3] linear reflectance in [0.02, 0.9] (deterministic)."""
    rng = np.random.default_rng(zlib.crc32(kind.encode()))
    y, x = (np.mgrid[0:size, 0:size] + 0.5) / size
    if kind == "tiles":  # coloured 6 x 6 tiles with dark grout, a noise tint and a diagonal stripe
        palette = rng.uniform(0.05, 0.85, (36, 3))
        tile = (np.floor(y * 6) * 6 + np.floor(x * 6)).astype(int)
        img = palette[tile]
        grout = (np.minimum((x * 6) % 1, (y * 6) % 1) < 0.06)[..., None]
        img = np.where(grout, 0.03, img) * (0.6 + 0.8 * _smooth_noise(rng, size, 12))
        stripe = ((x + y) * 10 % 1 < 0.15)[..., None]
        img = np.where(stripe & ~grout, img * 0.35 + 0.55 * np.array([0.9, 0.85, 0.3]), img)
    elif kind == "checker_stripes":  # 8 x 8 checker of two colours, thin dark meridian stripes
        check = ((np.floor(x * 16) + np.floor(y * 8)) % 2)[..., None]
        img = check * np.array([0.85, 0.8, 0.2]) + (1 - check) * np.array([0.15, 0.3, 0.75])
        img = np.where(((x * 32) % 1 < 0.12)[..., None], 0.04, img)
    else:
        raise ValueError(f"unknown texture {kind!r}")
    return np.clip(img, 0.02, 0.9).astype(np.float32)


# --------------------------------------------------------------------------- env maps
def _latlong_dirs(H: int, W: int) -> np.ndarray:
    from warpgs.data_tools.synthetic import _latlong_dirs as dirs

    return dirs(H, W)


def _solid_angles(H: int, W: int) -> np.ndarray:
    th = np.pi * (np.arange(H) + 0.5) / H
    return np.repeat((np.sin(th) * (np.pi / H) * (2 * np.pi / W))[:, None], W, 1)


def base_envmap(spec: dict, cache: str) -> tuple[np.ndarray, dict]:
    """The scene's lat-long radiance before exposure (HDR map, optionally dimmed, plus a painted sun disc)."""
    from warpgs.data_tools.exr import read_exr

    path = fetch_envmaps.fetch(cache)[spec["envmap"]]
    env = read_exr(path).astype(np.float64)
    info = {"source": f"Blender studio light '{spec['envmap']}' (Poly Haven, CC0), bpy {fetch_envmaps.BPY_VERSION} wheel",
            "source_file": os.path.basename(path)}  # fmt: skip
    if "env_scale_rel" in spec:
        env *= spec["env_scale_rel"]
        info["source_scaled_by"] = spec["env_scale_rel"]
    sun = spec.get("sun")
    if sun:
        H, W = env.shape[:2]
        d = np.asarray(sun["direction"], np.float64)
        d /= np.linalg.norm(d)
        disc = _latlong_dirs(H, W) @ d > math.cos(math.radians(sun["angular_radius_deg"]))
        omega = _solid_angles(H, W)
        # irradiance on a plane facing the sun: the disc's against the whole map's (cosine-weighted, upper side)
        cos = np.maximum(_latlong_dirs(H, W) @ d, 0.0)
        lum = env @ np.array([0.2126, 0.7152, 0.0722])
        e_env = float(np.sum(lum * cos * omega))
        color = np.asarray(sun["color"], np.float64)
        lum_sun = sun["irradiance_ratio"] * e_env / float(np.sum(disc * cos * omega))
        env[disc] += lum_sun * color / float(color @ np.array([0.2126, 0.7152, 0.0722]))
        info["sun"] = dict(sun, direction=d.tolist(), radiance_before_exposure=(lum_sun * color).tolist(),
                           texels=int(disc.sum()))  # fmt: skip
    return env, info


# --------------------------------------------------------------------------- Mitsuba
def import_mitsuba(variant: str):
    """Mitsuba with ``variant`` set (LLVM 19+ found for the CPU variant). Raises UsageError when missing."""
    if variant not in VARIANTS:
        raise UsageError(f"--variant must be one of {', '.join(VARIANTS)}, got {variant!r}")
    if variant.startswith("llvm") and "DRJIT_LIBLLVM_PATH" not in os.environ:
        found = sorted(glob.glob("/usr/lib/x86_64-linux-gnu/libLLVM.so.1[9]*") + glob.glob("/usr/lib/*/libLLVM-19.so*")
                       + glob.glob("/usr/lib/llvm-19/lib/libLLVM*.so*"))  # fmt: skip
        if found:  # drjit 1.5 needs LLVM >= 19 on x86 (older ones cannot lower llvm.minimum / llvm.maximum)
            os.environ["DRJIT_LIBLLVM_PATH"] = found[0]
    try:
        import mitsuba as mi
    except ImportError:
        raise UsageError(f"mitsuba is not installed: pip install 'warpgs[bench]' (mitsuba=={MITSUBA_VERSION})") from None
    if mi.__version__ != MITSUBA_VERSION:
        print(f"warning: mitsuba {mi.__version__}, the scenes were defined with {MITSUBA_VERSION}", file=sys.stderr)
    try:
        mi.set_variant(variant)
    except Exception as e:  # noqa: BLE001 (drjit raises plain exceptions when a backend is unavailable)
        raise UsageError(f"mitsuba variant {variant} is unavailable here ({e}); the CPU variant needs LLVM 19 or "
                         f"later (Debian: apt-get install libllvm19) or DRJIT_LIBLLVM_PATH") from None  # fmt: skip
    return mi


def _transform(mi, m: np.ndarray):
    return mi.ScalarTransform4f(np.asarray(m, np.float64).tolist())


def _affine(center, rotate=(0, 0, 0), scale=(1, 1, 1)) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = _rotation(rotate) @ np.diag(np.broadcast_to(np.asarray(scale, np.float64), (3,)))
    m[:3, 3] = center
    return m


def _bsdf(mi, spec: dict, textures: dict) -> dict:
    out = {}
    for k, v in spec.items():
        if isinstance(v, str) and v.startswith("texture:"):
            name = v.split(":", 1)[1]
            if name not in textures:
                textures[name] = mi.Bitmap(build_texture(name))
            out[k] = {"type": "bitmap", "bitmap": textures[name], "filter_type": "bilinear", "wrap_mode": "repeat"}
        elif isinstance(v, list):
            out[k] = {"type": "rgb", "value": v}
        else:
            out[k] = v
    return out


def _mesh(mi, name: str, kind: str, to_world: np.ndarray, bsdf: dict):
    v, f, n = build_mesh(kind)
    v = v @ to_world[:3, :3].T + to_world[:3, 3]
    n = n @ np.linalg.inv(to_world[:3, :3])  # normals transform by the inverse transpose
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf)
    mesh = mi.Mesh(name, vertex_count=len(v), face_count=len(f), props=props, has_vertex_normals=True)
    params = mi.traverse(mesh)
    params["vertex_positions"] = np.ascontiguousarray(v, np.float32).reshape(-1)
    params["faces"] = np.ascontiguousarray(f, np.uint32).reshape(-1)
    params["vertex_normals"] = np.ascontiguousarray(n, np.float32).reshape(-1)
    params.update()
    return mesh


def shape_dicts(mi, objects: list[dict]) -> dict:
    """Mitsuba scene entries for the objects of a scene spec."""
    out, textures = {}, {}
    for i, o in enumerate(objects):
        bsdf = _bsdf(mi, o["bsdf"], textures)
        name = f"obj{i}_{o['shape']}"
        if o["shape"] == "sphere":
            out[name] = {"type": "sphere", "center": o["center"], "radius": o["radius"], "bsdf": bsdf}
        elif o["shape"] == "cube":
            out[name] = {"type": "cube", "to_world": _transform(mi, _affine(o["center"], o.get("rotate", (0, 0, 0)), o["half"])),
                         "bsdf": bsdf}  # fmt: skip
        elif o["shape"] == "cylinder":  # axis z, capped by two discs
            c, r, h = np.asarray(o["center"], np.float64), o["radius"], o["height"]
            out[name] = {"type": "cylinder", "p0": (c - [0, 0, h / 2]).tolist(), "p1": (c + [0, 0, h / 2]).tolist(),
                         "radius": r, "bsdf": bsdf}  # fmt: skip
            out[name + "_top"] = {"type": "disk", "to_world": _transform(mi, _affine(c + [0, 0, h / 2], (0, 0, 0), r)),
                                  "bsdf": bsdf}  # fmt: skip
            out[name + "_bottom"] = {"type": "disk", "bsdf": bsdf,
                                     "to_world": _transform(mi, _affine(c - [0, 0, h / 2], (180, 0, 0), r))}  # fmt: skip
        elif o["shape"] == "mesh":
            to_world = _affine(o["center"], o.get("rotate", (0, 0, 0)), o.get("scale", 1.0))
            out[name] = _mesh(mi, name, o["mesh"], to_world, bsdf)
        else:
            raise ValueError(f"unknown shape {o['shape']!r}")
    return out


def build_scene(mi, objects: list[dict], env: np.ndarray, size: int, camera_angle_x: float, integrator=None):
    """A Mitsuba scene with one sensor (moved per view with :func:`set_camera`), the env map and the objects.
    The integrator records the shading normal and position of the same samples as the colour (``aov``)."""
    from warpgs.data_tools.synthetic import camera_poses

    sensor = {"type": "perspective", "fov_axis": "x", "fov": math.degrees(camera_angle_x),
              "to_world": _transform(mi, camera_poses(1, 0)[0][0] @ OPENGL_TO_MITSUBA_CAMERA),
              "near_clip": 0.01, "far_clip": 100.0,
              "film": {"type": "hdrfilm", "width": size, "height": size, "rfilter": {"type": "box"},
                       "pixel_format": "rgba", "sample_border": False},
              "sampler": {"type": "multijitter", "sample_count": PASS_SPP}}  # fmt: skip
    scene = {"type": "scene", "sensor": sensor,
             "integrator": integrator or {"type": "aov", "aovs": "nn:sh_normal,pp:position", "integrator": INTEGRATOR},
             "env": {"type": "envmap", "bitmap": mi.Bitmap(np.ascontiguousarray(env, np.float32)),
                     "to_world": _transform(mi, ENVMAP_TO_WORLD)}}  # fmt: skip
    scene.update(shape_dicts(mi, objects))
    return mi.load_dict(scene)


def set_camera(mi, scene, c2w: np.ndarray) -> None:
    """Move the sensor to a Blender/OpenGL camera-to-world (no recompilation)."""
    params = mi.traverse(scene)
    params["sensor.to_world"] = _transform(mi, c2w @ OPENGL_TO_MITSUBA_CAMERA)
    params.update()


def view_seed(scene: str, split: str, index: int, pass_: int, replica: int = 0) -> int:
    """The Mitsuba sampler seed of one pass of one view (uint32, stable across runs and machines)."""
    key = [zlib.crc32(scene.encode()), {"train": 0, "test": 1}[split], index, pass_, replica]
    return int(np.random.SeedSequence(key).generate_state(1)[0])


def render_view(mi, scene, name: str, split: str, index: int, c2w: np.ndarray, passes: int, replica: int = 0):
    """Mean of ``passes`` multijitter passes of PASS_SPP each: float32 [H, W, 10] = RGBA, normal xyz,
    position xyz, all premultiplied by coverage (box filter over the pixel)."""
    set_camera(mi, scene, c2w)
    acc = None
    for p in range(passes):
        img = np.array(mi.render(scene, spp=PASS_SPP, seed=view_seed(name, split, index, p, replica)), np.float64)
        acc = img if acc is None else acc + img
    return (acc / passes).astype(np.float32)


def srgb_oetf(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def decode(raw: np.ndarray, c2w: np.ndarray) -> dict:
    """Film channels -> what the dataset stores: rgba8 (straight alpha), normal16, depth (camera z)."""
    alpha = raw[..., 3].astype(np.float64)
    on = alpha > 0
    safe = np.where(on, alpha, 1.0)[..., None]
    rgb = srgb_oetf(raw[..., :3] / safe)
    a8 = np.round(np.clip(alpha, 0, 1) * 255.0).astype(np.uint8)
    rgba8 = np.concatenate([np.round(rgb * 255.0).astype(np.uint8), a8[..., None]], -1)
    rgba8[a8 == 0] = 0
    n = raw[..., 4:7].astype(np.float64)
    nl = np.linalg.norm(n, axis=-1, keepdims=True)
    n = np.where(nl > 1e-8, n / np.maximum(nl, 1e-12), 0.0)
    n16 = np.round((n * 0.5 + 0.5) * 65535.0).astype(np.uint16)
    n16[(a8 == 0) | (nl[..., 0] <= 1e-8)] = 0
    pos = raw[..., 7:10] / safe
    forward = -c2w[:3, 2]
    depth = np.where(on, (pos - c2w[:3, 3]) @ forward, 0.0).astype(np.float32)
    depth[a8 == 0] = 0.0
    return {"rgba8": rgba8, "normal16": n16, "depth": depth}


def composite_white(rgba8: np.ndarray) -> np.ndarray:
    """What the loader trains on: sRGB straight colour over white, in [0, 1]."""
    a = rgba8[..., 3:4] / 255.0
    return rgba8[..., :3] / 255.0 * a + (1.0 - a)


def psnr(a: np.ndarray, b: np.ndarray, mask=None) -> float:
    d = (a - b) ** 2
    mse = float(d[mask].mean() if mask is not None else d.mean())
    return float("inf") if mse == 0 else -10.0 * math.log10(mse)


# --------------------------------------------------------------------------- output
def _file_mode() -> int:
    umask = os.umask(0o022)
    os.umask(umask)
    return 0o666 & ~umask


def _atomic(path: str, write) -> None:
    """``write(tmp_path)`` then rename onto ``path`` with the umask's mode."""
    fd, tmp = tempfile.mkstemp(prefix=".tmp_", suffix=os.path.splitext(path)[1], dir=os.path.dirname(path))
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, _file_mode())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_png(path: str, img: np.ndarray) -> None:
    import cv2

    bgr = img[..., [2, 1, 0, 3]] if img.shape[-1] == 4 else img[..., ::-1]

    def w(tmp):
        if not cv2.imwrite(tmp, np.ascontiguousarray(bgr)):
            raise OSError(f"could not write {path}")

    _atomic(path, w)


def write_depth_exr(path: str, depth: np.ndarray) -> None:
    import OpenEXR

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}

    def w(tmp):
        with OpenEXR.File(header, {"Y": np.ascontiguousarray(depth, np.float32)}) as f:
            f.write(tmp)

    _atomic(path, w)


def write_envmap_exr(path: str, env: np.ndarray) -> None:
    from warpgs.data_tools.exr import write_exr

    write_exr(path, env)  # atomic already
    os.chmod(path, _file_mode())


def write_json(path: str, obj) -> None:
    def w(tmp):
        with open(tmp, "w") as f:
            json.dump(obj, f, indent=2)
            f.write("\n")

    _atomic(path, w)


def write_view(folder: str, split: str, index: int, out: dict) -> None:
    stem = os.path.join(folder, split, f"r_{index}")
    if split == "test":  # the image last: an existing PNG means the view is complete
        write_png(stem + "_normal.png", out["normal16"])
        write_depth_exr(stem + "_depth.exr", out["depth"])
    write_png(stem + ".png", out["rgba8"])


# --------------------------------------------------------------------------- per scene
def _git_commit() -> str:
    try:
        return subprocess.run(["git", "-C", REPO, "rev-parse", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _device(variant: str) -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    if variant.startswith("cuda"):
        try:
            gpu = subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"], capture_output=True,
                                 text=True, check=True).stdout.strip().splitlines()[0]  # fmt: skip
            return f"{gpu} ({variant})"
        except (OSError, subprocess.CalledProcessError, IndexError):
            return f"cuda ({variant})"
    return f"{cpu}, {os.cpu_count()} threads ({variant})"


def cameras():
    from warpgs.data_tools.synthetic import CAMERA_ANGLE_X, camera_poses

    train, test = camera_poses(N_TRAIN, N_TEST, CAMERA_SEED)
    return CAMERA_ANGLE_X, {"train": train, "test": test}


def choose_exposure(mi, name: str, spec: dict, env: np.ndarray, camera_angle_x: float, cams) -> float:
    """Scale for the map such that the EXPOSURE_PERCENTILE-th percentile of the objects' linear max-channel,
    over a small pilot render of a few training views, is EXPOSURE_TARGET (rendering is linear in the map)."""
    scene = build_scene(mi, spec["objects"], env, EXPOSURE_SIZE, camera_angle_x)
    vals = []
    for i in EXPOSURE_VIEWS:
        set_camera(mi, scene, cams["train"][i])
        img = np.array(mi.render(scene, spp=EXPOSURE_SPP, seed=view_seed(name, "train", i, 0, 99)))
        a = img[..., 3]
        on = a > 0.5
        vals.append((img[..., :3][on] / a[on][:, None]).max(axis=1))
    return EXPOSURE_TARGET / float(np.percentile(np.concatenate(vals), EXPOSURE_PERCENTILE))


def measure_noise(mi, scene, name: str, cams, passes: int, cache: dict | None = None) -> list[dict]:
    """PSNR between replica 0 (the dataset's seeds) and replica NOISE_REPLICA of NOISE_VIEWS, on the white
    composite of the 8-bit data (full image) and on the pixels either render covers (object)."""
    rows = []
    for i in NOISE_VIEWS:
        c2w = cams["test"][i]
        a = decode(render_view(mi, scene, name, "test", i, c2w, passes, 0), c2w)
        b = decode(render_view(mi, scene, name, "test", i, c2w, passes, NOISE_REPLICA), c2w)
        if cache is not None:
            cache[("test", i)] = a
        ca, cb = composite_white(a["rgba8"]), composite_white(b["rgba8"])
        obj = (a["rgba8"][..., 3] > 0) | (b["rgba8"][..., 3] > 0)
        rows.append({"view": f"test/r_{i}", "psnr_full": round(psnr(ca, cb), 2),
                     "psnr_object": round(psnr(ca, cb, obj), 2), "coverage": round(float(obj.mean()), 4)})  # fmt: skip
    return rows


def choose_passes(mi, scene, name: str, cams, fixed_spp: int | None, log) -> tuple[int, list[dict], dict, list]:
    """Passes of PASS_SPP meeting NOISE_TARGET_DB on every noise view: estimated from a one-pass pilot (noise
    power falls as 1/spp), then measured at the chosen count and raised until it holds."""
    cache, history = {}, []
    if fixed_spp:
        passes = max(1, round(fixed_spp / PASS_SPP))
    else:
        pilot = measure_noise(mi, scene, name, cams, 1)
        worst = min(r["psnr_full"] for r in pilot)
        history.append({"spp": PASS_SPP, "worst_psnr_full": worst})
        passes = max(1, math.ceil(10 ** ((NOISE_TARGET_DB + NOISE_MARGIN_DB - worst) / 10.0)))
        log(f"  pilot {PASS_SPP} spp: worst noise PSNR {worst:.2f} dB -> {passes * PASS_SPP} spp")
        if passes == 1:
            return 1, pilot, {}, history
    while True:
        passes = min(passes, MAX_PASSES)
        rows = measure_noise(mi, scene, name, cams, passes, cache)
        worst = min(r["psnr_full"] for r in rows)
        history.append({"spp": passes * PASS_SPP, "worst_psnr_full": worst})
        log(f"  {passes * PASS_SPP} spp: worst noise PSNR {worst:.2f} dB")
        if fixed_spp or worst >= NOISE_TARGET_DB or passes >= MAX_PASSES:
            return passes, rows, cache, history
        passes = max(passes + 1, math.ceil(passes * 10 ** ((NOISE_TARGET_DB + NOISE_MARGIN_DB - worst) / 10.0)))
        cache.clear()


def append_result(row: dict) -> None:
    os.makedirs(os.path.dirname(RESULTS), exist_ok=True)
    with open(RESULTS, "a") as f:
        f.write(json.dumps(row) + "\n")


def make_scene(mi, name: str, args, log) -> dict | None:
    spec = SCENES[name]
    final = os.path.join(args.out, name)
    if os.path.isdir(final) and not args.measure_noise:
        log(f"{name}: exists, skipped ({final})")
        return None
    tmp = final + ".tmp"
    camera_angle_x, cams = cameras()
    t0 = time.time()
    env0, env_info = base_envmap(spec, args.envmap_cache)
    if args.smoke:
        return smoke_scene(mi, name, args, env0, camera_angle_x, cams, log)
    plan_path = os.path.join(tmp, "plan.json")
    options = {"size": args.size, "variant": args.variant, "spp": args.spp}
    plan = None
    if os.path.isfile(plan_path) and not args.measure_noise:
        with open(plan_path) as f:
            plan = json.load(f)
        if plan.get("options") != options:
            log(f"{name}: {tmp} was started with other options {plan.get('options')}; starting over")
            shutil.rmtree(tmp)
            plan = None
    if plan is None:
        scale = choose_exposure(mi, name, spec, env0, camera_angle_x, cams)
    else:
        scale = plan["exposure"]
    env = (env0 * scale).astype(np.float32)
    scene = build_scene(mi, spec["objects"], env, args.size, camera_angle_x)
    if plan is None:
        log(f"{name}: exposure x{scale:.4g}; choosing spp for a {NOISE_TARGET_DB:.0f} dB noise floor")
        passes, noise, cache, history = choose_passes(mi, scene, name, cams, args.spp, log)
        plan = {"options": options, "exposure": scale, "passes": passes, "noise": noise, "noise_history": history}
    else:
        passes, noise, cache = plan["passes"], plan["noise"], {}
        log(f"{name}: resuming {tmp} ({passes * PASS_SPP} spp)")
    worst = min(r["psnr_full"] for r in noise)
    if args.measure_noise:
        return {"scene": name, "label": spec["label"], "spp": passes * PASS_SPP, "noise": noise, "worst": worst,
                "seconds_per_view": None, "exposure": scale}  # fmt: skip
    if worst < NOISE_TARGET_DB:
        log(f"warning: {name}: noise floor {worst:.2f} dB < {NOISE_TARGET_DB} dB at {passes * PASS_SPP} spp")
    for split in ("train", "test"):
        os.makedirs(os.path.join(tmp, split), exist_ok=True)
    write_json(plan_path, plan)
    from tqdm import tqdm

    jobs = [(s, i) for s in ("test", "train") for i in range(len(cams[s]))]
    render_s, rendered = 0.0, 0
    for split, i in tqdm(jobs, desc=name, unit="view", leave=False, disable=args.quiet):
        if os.path.isfile(os.path.join(tmp, split, f"r_{i}.png")):
            continue
        out = cache.pop((split, i), None)
        if out is None:
            t = time.time()
            out = decode(render_view(mi, scene, name, split, i, cams[split][i], passes), cams[split][i])
            render_s += time.time() - t
            rendered += 1
        write_view(tmp, split, i, out)
    sec_per_view = render_s / rendered if rendered else plan.get("seconds_per_view")
    plan["seconds_per_view"] = sec_per_view
    write_json(plan_path, plan)
    for split in ("train", "test"):
        frames = [{"file_path": f"./{split}/r_{i}", "transform_matrix": c.tolist()} for i, c in enumerate(cams[split])]
        write_json(os.path.join(tmp, f"transforms_{split}.json"), {"camera_angle_x": camera_angle_x, "frames": frames})
    write_envmap_exr(os.path.join(tmp, "envmap_gt.exr"), env)
    meta = {
        "scene": name, "label": spec["label"], "description": spec["description"], "objects": spec["objects"],
        "envmap": dict(env_info, exposure=scale, file="envmap_gt.exr", size=[int(env.shape[1]), int(env.shape[0])],
                       orientation="equirectangular, world z up: u = 0.5 - atan2(y, x) / (2 pi), v = acos(z) / pi, "
                                   "(0, 0) the top-left corner; the centre column faces +x",
                       exposure_rule=f"{EXPOSURE_PERCENTILE:g}th percentile of the objects' linear max-channel = "
                                     f"{EXPOSURE_TARGET} in a {EXPOSURE_SIZE}px {EXPOSURE_SPP}-spp render of train "
                                     f"views {list(EXPOSURE_VIEWS)}"),
        "renderer": {"name": "mitsuba", "version": mi.__version__, "variant": args.variant,
                     "integrator": INTEGRATOR, "sampler": "multijitter", "pass_spp": PASS_SPP,
                     "reconstruction_filter": "box (a pixel is the mean of its samples)"},
        "resolution": [args.size, args.size], "spp": passes * PASS_SPP, "passes": passes,
        "cameras": {"generator": "warpgs.data_tools.synthetic.camera_poses", "n_train": N_TRAIN, "n_test": N_TEST,
                    "seed": CAMERA_SEED, "radius": 4.0, "camera_angle_x": camera_angle_x},
        "seeds": "Mitsuba seed of pass p of view i: numpy.random.SeedSequence([crc32(scene), split (train 0, test 1), "
                 "i, p, replica]).generate_state(1)[0]; replica 0 is the dataset, replica 1 the noise-floor twin",
        "noise_floor": {"target_db": NOISE_TARGET_DB, "views": noise, "worst_psnr_full": worst,
                        "history": plan["noise_history"],
                        "definition": "PSNR between two renders of one view with different seeds, on the 8-bit "
                                      "sRGB images composited on white; 'object': over pixels either covers"},
        "seconds_per_view": sec_per_view,
        "encodings": {"images": "8-bit sRGB RGBA, straight alpha = coverage, colour 0 where alpha 0",
                      "normals": "test/<name>_normal.png: 16-bit RGB, world-space shading normal * 0.5 + 0.5, "
                                 "0 where alpha 0",
                      "depth": "test/<name>_depth.exr: float32 channel Y, camera-space z (along the optical "
                               "axis) in world units, 0 where alpha 0"},
        "command": " ".join([os.path.basename(sys.argv[0])] + sys.argv[1:]), "commit": _git_commit(),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }  # fmt: skip
    write_json(os.path.join(tmp, "scene.json"), meta)
    os.remove(plan_path)
    os.replace(tmp, final)
    total = time.time() - t0
    row = {"date": meta["date"], "commit": meta["commit"], "device": _device(args.variant),
           "command": meta["command"], "options": {"scene": name, **options},
           "metrics": {"label": spec["label"], "spp": passes * PASS_SPP, "noise_worst_psnr_full": worst,
                       "noise": noise, "seconds_per_view": sec_per_view, "total_seconds": round(total, 1),
                       "exposure": scale}}  # fmt: skip
    append_result(row)
    log(f"{name}: done in {total:.0f} s -> {final}")
    return {"scene": name, "label": spec["label"], "spp": passes * PASS_SPP, "noise": noise, "worst": worst,
            "seconds_per_view": sec_per_view, "exposure": scale}  # fmt: skip


def smoke_scene(mi, name: str, args, env0: np.ndarray, camera_angle_x: float, cams, log) -> None:
    """The first ``args.smoke`` test and train views at ``--spp`` (default one pass), written to
    ``OUT/<scene>.smoke`` with the env map: a check that a size and variant work, not a dataset."""
    folder = os.path.join(args.out, name + ".smoke")
    for split in ("train", "test"):
        os.makedirs(os.path.join(folder, split), exist_ok=True)
    scale = choose_exposure(mi, name, SCENES[name], env0, camera_angle_x, cams)
    env = (env0 * scale).astype(np.float32)
    scene = build_scene(mi, SCENES[name]["objects"], env, args.size, camera_angle_x)
    passes = max(1, (args.spp or PASS_SPP) // PASS_SPP)
    times = []
    for split in ("test", "train"):
        for i in range(min(args.smoke, len(cams[split]))):
            t = time.time()
            out = decode(render_view(mi, scene, name, split, i, cams[split][i], passes), cams[split][i])
            times.append(time.time() - t)
            write_view(folder, split, i, out)
    write_envmap_exr(os.path.join(folder, "envmap_gt.exr"), env)
    log(f"{name}: smoke test, {len(times)} views {args.size}x{args.size} at {passes * PASS_SPP} spp, "
        f"{np.mean(times):.2f} s a view (first {times[0]:.2f} s, with compilation) -> {folder}")
    return None


def table_from_scenes(out: str, names: list[str]) -> str:
    """A markdown table of the finished scenes' metadata under ``out``."""
    lines = ["| scene | label | material | env map (exposure) | spp | noise floor PSNR, full / object (dB, worst of 3 views) | s / view |",
             "|---|---|---|---|---:|---:|---:|"]  # fmt: skip
    for name in names:
        path = os.path.join(out, name, "scene.json")
        if not os.path.isfile(path):
            continue
        with open(path) as f:
            m = json.load(f)
        mats = ", ".join(sorted({_material(o["bsdf"]) for o in m["objects"]}))
        nf = m["noise_floor"]
        obj = min(v["psnr_object"] for v in nf["views"])
        spv = f"{m['seconds_per_view']:.2f}" if m.get("seconds_per_view") else "-"
        sun = " + sun disc" if "sun" in m["envmap"] else ""
        lines.append(f"| {name} | {m['label']} | {mats} | {m['envmap']['source_file'][:-4]}{sun} "
                     f"(x{m['envmap']['exposure']:.3g}) | {m['spp']} | {nf['worst_psnr_full']:.2f} / {obj:.2f} | {spv} |")  # fmt: skip
    return "\n".join(lines)


def _material(bsdf: dict) -> str:
    t = bsdf["type"]
    if t in ("roughconductor", "roughplastic"):
        extra = f" {bsdf['material']}" if "material" in bsdf else ""
        return f"{t}{extra} a={bsdf['alpha']}"
    if t == "conductor":
        return "mirror" if bsdf.get("material") == "none" else f"conductor {bsdf.get('material')}"
    if t == "diffuse" and isinstance(bsdf.get("reflectance"), str):
        return "diffuse (texture)"
    return t


def print_table(rows: list[dict]) -> None:
    print(f"{'scene':18s} {'label':9s} {'spp':>5s} {'noise PSNR full (worst)':>24s} {'object':>8s} {'s/view':>7s}")
    for r in rows:
        obj = min(v["psnr_object"] for v in r["noise"])
        spv = f"{r['seconds_per_view']:.2f}" if r["seconds_per_view"] else "-"
        print(f"{r['scene']:18s} {r['label']:9s} {r['spp']:5d} {r['worst']:24.2f} {obj:8.2f} {spv:>7s}")


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n\n", 1)[1])  # fmt: skip
    ap.add_argument("--out", default="/work/data/pbr/256", help="folder the scene folders go to (default %(default)s)")
    ap.add_argument("--size", type=int, default=256, help="image width = height in pixels (default %(default)s)")
    ap.add_argument("--scenes", default="all", help="comma-separated scene names, 'all' or 'gpu' (the 512 set)")
    ap.add_argument("--variant", default="llvm_ad_rgb", help=f"Mitsuba variant: {' or '.join(VARIANTS)}")
    ap.add_argument("--spp", type=int, default=None, help="fixed samples per pixel (multiple of 64) instead of "
                    "choosing them for the noise target")  # fmt: skip
    ap.add_argument("--measure-noise", action="store_true", help="only choose spp and measure the noise floor; "
                    "print the table, write no scene")  # fmt: skip
    ap.add_argument("--envmap-cache", default=DEFAULT_ENV_CACHE, help="fetch_envmaps.py cache (default %(default)s)")
    ap.add_argument("--smoke", type=int, default=0, metavar="K", help="render only the first K test and train "
                    "views into OUT/<scene>.smoke (checks a size / variant; no dataset, no noise measurement)")
    ap.add_argument("--table", action="store_true", help="print a markdown table of the finished scenes in OUT")
    ap.add_argument("--list", action="store_true", help="list the scenes and exit")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    if args.scenes == "all":
        args.scene_list = list(SCENES)
    elif args.scenes == "gpu":
        args.scene_list = list(GPU_SET)
    else:
        args.scene_list = [s.strip() for s in args.scenes.split(",") if s.strip()]
        bad = [s for s in args.scene_list if s not in SCENES]
        if bad or not args.scene_list:
            raise UsageError(f"unknown scene(s) {', '.join(bad) or '(none given)'}; one of {', '.join(SCENES)}")
    if args.size < 8 or args.size > 4096:
        raise UsageError(f"--size must be in [8, 4096], got {args.size}")
    if args.smoke < 0:
        raise UsageError(f"--smoke must be >= 0, got {args.smoke}")
    if args.spp is not None and (args.spp < PASS_SPP or args.spp % PASS_SPP):
        raise UsageError(f"--spp must be a positive multiple of {PASS_SPP}, got {args.spp}")
    return args


def main(argv=None) -> int:
    try:
        args = parse_args(argv)
        if args.list:
            for n, s in SCENES.items():
                print(f"{n:18s} {s['label']:9s} {s['envmap']:10s} {s['description']}")
            return 0
        if args.table:
            print(table_from_scenes(args.out, args.scene_list))
            return 0
        mi = import_mitsuba(args.variant)
        if not args.measure_noise:
            os.makedirs(args.out, exist_ok=True)
    except UsageError as e:
        print(f"warpgs: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"warpgs: error: {e}", file=sys.stderr)
        return 2

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    rows = []
    try:
        for name in args.scene_list:
            r = make_scene(mi, name, args, log)
            if r:
                rows.append(r)
    except KeyboardInterrupt:
        log("interrupted: rerun the same command to resume (finished views are kept in <scene>.tmp)")
        return 130
    except (RuntimeError, OSError) as e:  # env maps that cannot be fetched, an unwritable output folder
        print(f"warpgs: error: {e}", file=sys.stderr)
        return 2
    if rows:
        print_table(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
