"""Shared fixtures and helpers for the warpgs test-suite.

* ``make_scene``: seeded random scene builder (float32 tensors on a device).
* ``DEVICES`` / ``device`` fixture: "cpu" always, "cuda" skipped without CUDA.
* ``assert_field_close`` / ``assert_grad_close``: per-quantity tolerance
  asserts with an explanatory failure message.
* ``run_impl`` / ``run_ref``: call the implementation / the float64 reference
  on the same scene, ``weighted_loss``: loss = sum(out * W) with W zeroed on
  pixels the reference flags as ambiguous.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass, field

import numpy as np
import pytest
import torch

sys.path.insert(0, os.path.dirname(__file__))  # `import reference` from the test files

import reference as ref  # noqa: E402

# --------------------------------------------------------------------------- devices
DEVICES = [
    "cpu",
    pytest.param(
        "cuda",
        marks=[
            pytest.mark.cuda,
            pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device"),
        ],
    ),
]


@pytest.fixture(params=DEVICES)
def device(request):
    return request.param


# --------------------------------------------------------------------------- scenes
def random_rotation(gen: torch.Generator, max_angle: float) -> torch.Tensor:
    """Rotation matrix (float64) about a random axis by an angle in [0.5, 1] * max_angle."""
    axis = torch.randn(3, generator=gen, dtype=torch.float64)
    axis = axis / axis.norm()
    ang = max_angle * (0.5 + 0.5 * torch.rand((), generator=gen, dtype=torch.float64))
    kx = torch.tensor(
        [[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]], dtype=torch.float64
    )
    return torch.eye(3, dtype=torch.float64) + torch.sin(ang) * kx + (1 - torch.cos(ang)) * (kx @ kx)


def make_camera(width, height, gen, rot_angle=0.6, focal=None):
    """Rotated, translated camera with fx != fy and an off-centre principal point.
    Returns (viewmat [4,4] float64, K [3,3] float64)."""
    f = focal if focal is not None else 1.1 * max(width, height)
    fx = f * (1.0 + 0.05 * float(torch.rand((), generator=gen)))
    fy = f * (0.92 + 0.05 * float(torch.rand((), generator=gen)))
    cx = width * (0.42 + 0.1 * float(torch.rand((), generator=gen)))
    cy = height * (0.55 + 0.1 * float(torch.rand((), generator=gen)))
    Rv = random_rotation(gen, rot_angle)
    tv = torch.randn(3, generator=gen, dtype=torch.float64) * 2.0
    viewmat = torch.eye(4, dtype=torch.float64)
    viewmat[:3, :3] = Rv
    viewmat[:3, 3] = tv
    K = torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=torch.float64)
    return viewmat, K


@dataclass
class Scene:
    means: torch.Tensor
    quats: torch.Tensor
    scales: torch.Tensor
    opacities: torch.Tensor
    colors_or_sh: torch.Tensor
    viewmat: torch.Tensor
    K: torch.Tensor
    width: int
    height: int
    sh_degree: int | None = None
    extra: torch.Tensor | None = None
    background: torch.Tensor | None = None
    kwargs: dict = field(default_factory=dict)  # near_plane, far_plane, eps2d, antialiased, normals

    def to(self, device) -> "Scene":
        mv = lambda t: None if t is None else t.detach().to(device)  # noqa: E731
        return Scene(
            mv(self.means), mv(self.quats), mv(self.scales), mv(self.opacities), mv(self.colors_or_sh),
            mv(self.viewmat), mv(self.K), self.width, self.height, self.sh_degree, mv(self.extra),
            mv(self.background), dict(self.kwargs),
        )

    @property
    def n(self):
        return self.means.shape[0]

    def grad_inputs(self):
        """Names of the differentiable inputs present in this scene."""
        names = ["means", "quats", "scales", "opacities", "colors_or_sh"]
        if self.extra is not None:
            names.append("extra")
        if self.background is not None:
            names.append("background")
        return names


# make_scene kwargs for a crowded scene in which most pixels of a 37x23 image
# hit the T < 1e-4 termination (opaque, large splats)
DENSE = dict(
    opacity_range=(0.6, 0.95), log_scale_range=(math.log(0.05), math.log(0.4)), depth_range=(2.0, 6.0), margin=0.05
)


def make_scene(
    seed=0,
    n=300,
    width=64,
    height=48,
    *,
    sh_degree=None,  # None: colours [N,3]; d: SH [N,16,3] with active degree d
    sh_coeffs=16,
    n_extra=0,
    background=None,  # None | "rgb" | "pixel"
    normals=None,
    antialiased=False,
    depth_range=(2.0, 8.0),
    log_scale_range=(math.log(0.005), math.log(0.25)),
    opacity_range=(0.05, 0.95),
    margin=0.25,
    focal=None,
    rot_angle=0.6,
) -> Scene:
    """Seeded random scene: Gaussians placed in camera space (so they are in
    front of the camera), then moved to world space through a rotated camera.

    quats are random with norm in [0.5, 1.5] (not normalised on purpose);
    scales are log-uniform per axis (anisotropic, 2D extent ~1..30 px at
    64x48); opacities uniform in opacity_range."""
    gen = torch.Generator().manual_seed(seed)
    f64 = torch.float64
    viewmat, K = make_camera(width, height, gen, rot_angle=rot_angle, focal=focal)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    # stratified depths: random, but never closer than 0.2 * range / n, so
    # that float32 depth-order ties (an ambiguity) do not occur by chance
    strata = torch.randperm(n, generator=gen).to(f64)
    z = depth_range[0] + (depth_range[1] - depth_range[0]) * (
        strata + 0.1 + 0.8 * torch.rand(n, generator=gen, dtype=f64)
    ) / n
    u = (-margin + (1 + 2 * margin) * torch.rand(n, generator=gen, dtype=f64)) * width
    v = (-margin + (1 + 2 * margin) * torch.rand(n, generator=gen, dtype=f64)) * height
    x = (u - cx) / fx * z
    y = (v - cy) / fy * z
    t = torch.stack([x, y, z], -1)
    Rv, tv = viewmat[:3, :3], viewmat[:3, 3]
    means = (t - tv) @ Rv  # Rv^T (t - tv), row vectors
    q = torch.randn(n, 4, generator=gen, dtype=f64)
    q = q / q.norm(dim=-1, keepdim=True) * (0.5 + torch.rand(n, 1, generator=gen, dtype=f64))
    lo, hi = log_scale_range
    scales = torch.exp(lo + (hi - lo) * torch.rand(n, 3, generator=gen, dtype=f64))
    o0, o1 = opacity_range
    opac = o0 + (o1 - o0) * torch.rand(n, generator=gen, dtype=f64)
    if sh_degree is None:
        cos = torch.rand(n, 3, generator=gen, dtype=f64)
    else:
        cos = 0.35 * torch.randn(n, sh_coeffs, 3, generator=gen, dtype=f64)
        cos[:, 0] = torch.rand(n, 3, generator=gen, dtype=f64) * 2.0 - 0.4  # mostly positive, some clamped
    extra = torch.randn(n, n_extra, generator=gen, dtype=f64) if n_extra else None
    if background is None:
        bg = None
    elif background == "rgb":
        bg = torch.rand(3, generator=gen, dtype=f64)
    elif background == "pixel":
        bg = torch.rand(height, width, 3, generator=gen, dtype=f64)
    else:
        raise ValueError(background)
    f32 = torch.float32
    kw = dict(antialiased=antialiased)
    if normals is not None:
        kw["normals"] = normals
    return Scene(
        means.to(f32), q.to(f32), scales.to(f32), opac.to(f32), cos.to(f32), viewmat.to(f32), K.to(f32),
        width, height, sh_degree, None if extra is None else extra.to(f32), None if bg is None else bg.to(f32), kw,
    )


@pytest.fixture
def scene_builder():
    """Fixture form of make_scene (seeded builder: call it with make_scene's kwargs)."""
    return make_scene


# --------------------------------------------------------------------------- running both implementations
def _leaf(t, device, dtype, grad=True):
    if t is None:
        return None
    x = t.detach().to(device=device, dtype=dtype).clone()
    x.requires_grad_(grad)
    return x


def scene_leaves(scene: Scene, device, dtype, grad=True):
    """Fresh leaf tensors for the differentiable inputs (dict name -> tensor)."""
    return {name: _leaf(getattr(scene, name), device, dtype, grad) for name in scene.grad_inputs()}


def run_impl(scene: Scene, device, grad=True, **extra_kw):
    """Call warpgs.torch.rasterize on float32 leaves on `device`.
    Returns (out, leaves)."""
    import warpgs.torch as wgt  # ImportError must fail the test, on purpose

    lv = scene_leaves(scene, device, torch.float32, grad)
    kw = dict(scene.kwargs)
    kw.update(extra_kw)
    out = wgt.rasterize(
        lv["means"], lv["quats"], lv["scales"], lv["opacities"], lv["colors_or_sh"],
        scene.viewmat.to(device), scene.K.to(device), scene.width, scene.height,
        sh_degree=scene.sh_degree, extra=lv.get("extra"), background=lv.get("background"), **kw,
    )
    return out, lv


def run_ref(scene: Scene, grad=True, dtype=torch.float64, **extra_kw):
    """Dense reference on CPU in `dtype` (float64).  Returns (out, leaves)."""
    lv = scene_leaves(scene, "cpu", dtype, grad)
    kw = dict(scene.kwargs)
    kw.update(extra_kw)
    kw.pop("return_meta", None)
    out = ref.rasterize_dense(
        lv["means"], lv["quats"], lv["scales"], lv["opacities"], lv["colors_or_sh"],
        scene.viewmat.to(dtype), scene.K.to(dtype), scene.width, scene.height,
        sh_degree=scene.sh_degree, extra=lv.get("extra"), background=lv.get("background"), dtype=dtype, **kw,
    )
    return out, lv


IMAGE_KEYS = ("color", "alpha", "depth", "extra", "normal")


def loss_weights(ref_out, seed=1234, keys=IMAGE_KEYS):
    """Fixed random cotangents for every image output, zeroed on ambiguous pixels."""
    gen = torch.Generator().manual_seed(seed)
    amb = ref_out["ambiguous"]
    W = {}
    for k in keys:
        if k not in ref_out:
            continue
        w = torch.randn(ref_out[k].shape, generator=gen, dtype=torch.float64)
        m = ~amb if w.dim() == 2 else (~amb)[..., None]
        W[k] = w * m
    return W


def weighted_loss(out, W):
    tot = 0.0
    for k, w in W.items():
        assert k in out and out[k] is not None, f"output {k!r} missing from {sorted(out)}"
        tot = tot + (out[k].to(torch.float64) * w.to(out[k].device)).sum()
    return tot


def grads_of(leaves):
    return {
        k: (torch.zeros_like(v) if v.grad is None else v.grad).detach().cpu().to(torch.float64)
        for k, v in leaves.items()
    }


def ambiguous_fraction_ok(ref_out, limit=0.05):
    frac = ref_out["ambiguous"].double().mean().item()
    assert frac < limit, (
        f"{100 * frac:.2f}% of pixels are flagged ambiguous (limit {100 * limit:.0f}%): "
        "the scene sits too close to a discrete threshold to be a meaningful test"
    )
    return frac


# --------------------------------------------------------------------------- asserts
def _to64(x):
    return x.detach().cpu().to(torch.float64)


def assert_field_close(actual, expected, name, *, atol, rtol=0.0, mask=None, max_bad=0, note=""):
    """|actual - expected| <= atol + rtol*|expected| elementwise on `mask`
    (mask broadcast over trailing channel dims).  `max_bad` elements may fail."""
    a, e = _to64(actual), _to64(expected)
    assert a.shape == e.shape, f"{name}: shape {tuple(a.shape)} != reference {tuple(e.shape)}"
    bad_nan = ~torch.isfinite(a)
    if mask is not None:
        m = mask.detach().cpu()
        while m.dim() < a.dim():
            m = m[..., None]
        m = m.expand_as(a)
    else:
        m = torch.ones_like(a, dtype=torch.bool)
    assert not bool((bad_nan & m).any()), f"{name}: {int((bad_nan & m).sum())} non-finite values {note}"
    err = (a - e).abs()
    lim = atol + rtol * e.abs()
    bad = (err > lim) & m
    nbad = int(bad.sum())
    if nbad > max_bad:
        rel = err / lim
        rel = torch.where(m, rel, torch.zeros_like(rel))
        flat = int(torch.argmax(rel))
        loc = np.unravel_index(flat, tuple(a.shape))
        raise AssertionError(
            f"{name}: {nbad}/{int(m.sum())} elements outside atol={atol:g} rtol={rtol:g} "
            f"(allowed {max_bad}); worst at {tuple(int(i) for i in loc)}: impl={a[loc].item():.9g} "
            f"ref={e[loc].item():.9g} |diff|={err[loc].item():.3g}; max|diff| on mask={err[m].max().item():.3g} "
            f"{note}"
        )
    return err[m].max().item() if bool(m.any()) else 0.0


def assert_grad_close(actual, expected, name, *, rtol, atol_frac, max_bad_frac=0.0, note=""):
    """Gradient check: |a - e| <= rtol*|e| + atol_frac * max|e| elementwise.
    The absolute floor scales with the gradient's own magnitude, so it is a
    relative statement about the tensor as a whole.  max_bad_frac of the
    elements may fail (0 by default)."""
    e = _to64(expected)
    scale = e.abs().max().item()
    atol = atol_frac * scale if scale > 0 else 1e-12
    max_bad = int(max_bad_frac * e.numel())
    return assert_field_close(
        actual, expected, f"grad[{name}]", atol=atol, rtol=rtol, max_bad=max_bad,
        note=f"(max|ref grad|={scale:.3g}) {note}",
    )


def assert_all_finite(d, prefix=""):
    for k, v in d.items():
        if isinstance(v, torch.Tensor) and v.is_floating_point():
            assert bool(torch.isfinite(v).all()), f"{prefix}{k} has non-finite values"


# --------------------------------------------------------------------------- composite comparisons
def compare_images(out, ref_out, keys=IMAGE_KEYS, note=""):
    """Forward image comparison on unambiguous pixels with the per-quantity
    tolerances of tests/tolerances.py."""
    import tolerances as tol

    amb = ref_out["ambiguous"]
    ok = ~amb
    spec = {
        "color": (tol.COLOR_ATOL, 0.0),
        "alpha": (tol.ALPHA_ATOL, 0.0),
        "depth": (tol.DEPTH_ATOL, tol.DEPTH_RTOL),
        "extra": (tol.EXTRA_ATOL, tol.EXTRA_RTOL),
        "normal": (tol.NORMAL_ATOL, 0.0),
    }
    errs = {}
    for k in keys:
        if k not in ref_out:
            assert k not in out or out[k] is None, f"implementation returned unexpected output {k!r}"
            continue
        assert k in out, f"implementation did not return {k!r}"
        atol, rtol = spec[k]
        assert tuple(out[k].shape) == tuple(ref_out[k].shape), f"{k}: shape {tuple(out[k].shape)} != {tuple(ref_out[k].shape)}"
        assert out[k].dtype == torch.float32, f"{k}: dtype {out[k].dtype}, expected float32"
        errs[k] = assert_field_close(
            out[k], ref_out[k], k, atol=atol, rtol=rtol, mask=ok,
            note=f"[unambiguous pixels, {int(amb.sum())} ambiguous excluded] {note}",
        )
    return errs


def compare_grads(g_impl, g_ref, names=None, note=""):
    import tolerances as tol

    errs = {}
    for k in names or g_ref.keys():
        errs[k] = assert_grad_close(
            g_impl[k], g_ref[k], k, rtol=tol.GRAD_RTOL, atol_frac=tol.GRAD_ATOL_FRAC[k], note=note
        )
    return errs


def impl_and_ref_with_grads(scene: Scene, device, keys=IMAGE_KEYS, seed=1234, **extra_kw):
    """Forward both, build the masked random cotangents from the reference's
    ambiguity mask, backprop both.  Returns (out, ref_out, g_impl, g_ref)."""
    r, rl = run_ref(scene, **extra_kw)
    ambiguous_fraction_ok(r)
    W = loss_weights(r, seed=seed, keys=keys)
    out, lv = run_impl(scene, device, **extra_kw)
    weighted_loss(out, W).backward()
    weighted_loss(r, W).backward()
    return out, r, grads_of(lv), grads_of(rl)
