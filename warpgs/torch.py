"""PyTorch API: ``warpgs.torch.rasterize`` as a differentiable ``torch.autograd.Function``.

Tensors stay where they are (CPU or CUDA): they are shared with Warp zero-copy through ``wp.from_torch``
and the kernels run on torch's current CUDA stream.
"""

from __future__ import annotations

import contextlib
import weakref

import torch
import warp as wp

from ._warp import init_warp
from .camera import Camera
from .envmap import EnvMap
from .kernels.options import KernelOptions
from .rasterize import rasterize as _rasterize
from .render import deferred_shade, deferred_shade_backward


_WRAPPERS: dict = {}
_WRAPPERS_MAX = 256


def _wp(t: torch.Tensor | None, dtype=None):
    """A Warp view of ``t`` (float32, contiguous; converted if not). Views of tensors that need no conversion
    are cached by (address, shape, strides, dtypes, device) and hold no reference to the tensor: the caller
    keeps it alive while Warp uses it (``Rasterization.torch_inputs``, ``ctx.keep``), and a later tensor at the same
    address with the same layout is the same view. ``wp.from_torch`` costs ~10 us of host time a call."""
    if t is None:
        return None
    t = t.detach()
    converted = t.dtype != torch.float32 and t.is_floating_point()
    if converted:
        t = t.float()
    if not t.is_contiguous():
        t, converted = t.contiguous(), True
    if converted:  # a temporary: the view must keep it alive
        return wp.from_torch(t, dtype=dtype, requires_grad=False)
    key = (t.data_ptr(), t.shape, t.stride(), t.dtype, t.device, dtype)
    a = _WRAPPERS.get(key)
    if a is None:
        a = wp.from_torch(t, dtype=dtype, requires_grad=False)
        a._tensor = None  # (from_torch's reference to the tensor; see above)
        if len(_WRAPPERS) >= _WRAPPERS_MAX:
            _WRAPPERS.clear()
        _WRAPPERS[key] = a
    return a


def _torch(a: wp.array) -> torch.Tensor:
    return wp.to_torch(a, requires_grad=False)


_HOST_COPIES: dict = {}
_HOST_COPIES_MAX = 64


def _host(t: torch.Tensor):
    """``t`` as a numpy array on the host (a camera matrix). On CUDA each copy waits for the stream (everything
    queued before it), so the copy is kept per tensor object and reused while that object is alive and
    unmodified (torch's version counter); a weak reference tells the object from a later one with its id."""
    return t.detach().numpy() if t.device.type != "cuda" else _cached_host_copy(t)


def _cached_host_copy(t: torch.Tensor):
    try:
        version = t._version
    except RuntimeError:  # an inference-mode tensor has no version counter: copy every time
        return t.detach().cpu().numpy()
    hit = _HOST_COPIES.get(id(t))
    if hit is not None and hit[0]() is t and hit[1] == version:
        return hit[2]
    a = t.detach().cpu().numpy()
    a.flags.writeable = False  # shared by later calls
    if len(_HOST_COPIES) >= _HOST_COPIES_MAX:
        _HOST_COPIES.clear()
    _HOST_COPIES[id(t)] = (weakref.ref(t), version, a)
    return a


def _isect_keys(binning, r) -> torch.Tensor:
    """The sorted intersections as gsplat's / Inria's 64-bit keys ``tile << 32 | float32 bits of depth``
    (the binning sorts 32-bit tile ids of depth-ordered entries, the same order)."""
    if binning.count == 0:
        return torch.zeros(0, dtype=torch.int64, device=_torch(r.depths).device)
    ids = _torch(binning.gaussian_ids).long()
    depth_bits = _torch(r.depths)[ids].view(torch.int32).long() & 0xFFFFFFFF
    return (_torch(binning.tile_ids).long() << 32) | depth_bits


_STREAMS: dict = {}


def _stream_scope(device: torch.device):
    """Run Warp on torch's current stream. The Warp wrapper of each torch stream is made once (a new one per
    call registers the stream and creates an event every time)."""
    if device.type != "cuda":
        return contextlib.nullcontext()
    ts = torch.cuda.current_stream(device)
    key = (device.index, ts.cuda_stream)
    stream = _STREAMS.get(key)
    if stream is None:  # (the Warp stream holds its torch stream, so the handle is not reused meanwhile)
        stream = _STREAMS[key] = wp.stream_from_torch(ts)
    return wp.ScopedStream(stream)


class _Rasterize(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means, quats, scales, opacities, colors_or_sh, extra, background, viewmat, K, settings):
        init_warp()
        device = means.device
        sh = colors_or_sh.dim() == 3
        bg = None
        if background is not None:
            bg = _wp(background.reshape(-1, 3) if background.dim() == 1 else background, wp.vec3)
        with _stream_scope(device):
            r = _rasterize(
                _wp(means, wp.vec3), _wp(quats, wp.vec4), _wp(scales, wp.vec3), _wp(opacities, wp.float32),
                _wp(colors_or_sh, wp.vec3), _host(viewmat), _host(K),
                settings["width"], settings["height"],
                sh_degree=settings["sh_degree"] if sh else None, extra=_wp(extra), background=bg,
                normals=settings["normals"], near_plane=settings["near_plane"], far_plane=settings["far_plane"],
                eps2d=settings["eps2d"], antialiased=settings["antialiased"], tile_size=settings["tile_size"],
                options=settings["options"],
            )  # fmt: skip
        # the cached Warp views of the inputs hold no reference (see _wp): whoever holds ``r`` (this node, or
        # ``meta["rasterization"]``) keeps the tensors alive with it
        r.torch_inputs = (means, quats, scales, opacities, colors_or_sh, extra, background)
        ctx.r = r
        ctx.set_materialize_grads(False)  # an unused output's gradient stays None: its adjoint terms are skipped
        if settings["meta"] is not None:
            b = r.binning
            settings["meta"].update(
                isect_keys=_isect_keys(b, r), isect_ids=_torch(b.gaussian_ids), tile_ranges=_torch(b.ranges),
                tiles_x=r.settings.tiles_x, tiles_y=r.settings.tiles_y, tile_size=r.settings.tile_size,
                rasterization=r,
            )
        ctx.bg_shape = None if background is None else background.shape
        extra_img = _torch(r.extra)[..., : r.num_extra] if r.num_extra > 0 else None  # (None: ~17 us less)
        outs = (_torch(r.color), extra_img, _torch(r.alpha), _torch(r.depth), _torch(r.radii), _torch(r.means2d),
                _torch(r.conics), _torch(r.depths))  # fmt: skip
        ctx.mark_non_differentiable(*outs[4:])
        return outs

    @staticmethod
    def backward(ctx, v_color, v_extra, v_alpha, v_depth, *_):
        r = ctx.r
        device = r.torch_inputs[0].device
        num_e = r.num_extra
        if v_extra is not None and num_e > 0:
            v_extra = v_extra.contiguous()
        else:
            v_extra = None
        with _stream_scope(device):
            g = r.backward(
                v_color=_wp(v_color, wp.vec3) if v_color is not None else None,
                v_extra=_wp(v_extra) if v_extra is not None else None,
                v_alpha=_wp(v_alpha) if v_alpha is not None else None,
                v_depth=_wp(v_depth) if v_depth is not None else None,
                background_grad=ctx.bg_shape is not None,
            )
        grads = [_torch(g.means), _torch(g.quats), _torch(g.scales), _torch(g.opacities), _torch(g.colors_or_sh)]
        grads.append(_torch(g.extra)[:, : r.num_user_extra] if g.extra is not None else None)
        if ctx.bg_shape is None:
            grads.append(None)
        else:
            grads.append(_torch(g.background).reshape(ctx.bg_shape))
        return (*grads, None, None, None)


def rasterize(
    means: torch.Tensor,
    quats: torch.Tensor,
    scales: torch.Tensor,
    opacities: torch.Tensor,
    colors_or_sh: torch.Tensor,
    viewmat: torch.Tensor,
    K: torch.Tensor,
    width: int,
    height: int,
    *,
    sh_degree: int | None = None,
    extra: torch.Tensor | None = None,
    background: torch.Tensor | None = None,
    normals: str | None = None,
    near_plane: float = 0.01,
    far_plane: float = 1e10,
    eps2d: float = 0.3,
    antialiased: bool = False,
    tile_size: int | None = None,  # None: 16 on CUDA, 8 on CPU (warpgs.rasterize.default_tile_size)
    return_meta: bool = False,
    options: KernelOptions | None = None,
) -> dict:
    """Differentiable render of N Gaussians (see ``docs/conventions.md``).

    means [N,3], quats [N,4] wxyz (any length), scales [N,3] > 0, opacities [N] in (0,1);
    colors_or_sh [N,3] colours or [N,K,3] SH coefficients (``sh_degree`` = active degree, default the
    highest K allows); extra [N,C]; background [3] or [H,W,3]; normals "shortest_axis" or None;
    viewmat [4,4] world-to-camera (OpenCV), K [3,3].

    Returns a dict: ``color`` [H,W,3], ``alpha`` [H,W], ``depth`` [H,W] (expected depth), ``radii`` [N,2],
    ``means2d`` [N,2], ``conics`` [N,3], ``depths`` [N], plus ``normal`` [H,W,3] and ``extra`` [H,W,C] when
    asked for. Gradients flow to every Gaussian input, ``extra`` and ``background``. ``options``: the kernels'
    :class:`~warpgs.kernels.options.KernelOptions` (None: the defaults).
    """
    if normals not in (None, "shortest_axis"):
        raise ValueError(f"normals must be None or 'shortest_axis', got {normals!r}")
    n = means.shape[0]
    for name, t, shape in (("means", means, (n, 3)), ("quats", quats, (n, 4)), ("scales", scales, (n, 3)),
                           ("opacities", opacities, (n,))):  # fmt: skip
        if tuple(t.shape) != shape:
            raise ValueError(f"{name} must have shape {list(shape)}, got {list(t.shape)}")
    if colors_or_sh.dim() == 3:
        k = colors_or_sh.shape[1]
        degree_max = int(round(k**0.5)) - 1
        if (degree_max + 1) ** 2 != k or colors_or_sh.shape[2] != 3:
            raise ValueError(f"SH coefficients must be [N, (d+1)^2, 3], got {list(colors_or_sh.shape)}")
        sh_degree = degree_max if sh_degree is None else int(sh_degree)
        if not 0 <= sh_degree <= min(degree_max, 3):
            raise ValueError(f"sh_degree {sh_degree} not in [0, {min(degree_max, 3)}]")
    elif tuple(colors_or_sh.shape) != (n, 3):
        raise ValueError(f"colors_or_sh must be [N,3] or [N,K,3], got {list(colors_or_sh.shape)}")
    settings = dict(width=int(width), height=int(height), sh_degree=sh_degree, normals=normals == "shortest_axis",
                    near_plane=near_plane, far_plane=far_plane, eps2d=eps2d, antialiased=antialiased,
                    tile_size=tile_size, meta={} if return_meta else None, options=options)  # fmt: skip
    color, extra_img, alpha, depth, radii, means2d, conics, depths = _Rasterize.apply(
        means, quats, scales, opacities, colors_or_sh, extra, background, viewmat, K, settings
    )
    out = dict(color=color, alpha=alpha, depth=depth, radii=radii, means2d=means2d, conics=conics, depths=depths)
    offset = 0
    if settings["normals"]:
        out["normal"] = extra_img[..., :3]
        offset = 3
    if extra is not None:
        out["extra"] = extra_img[..., offset:]
    if return_meta:
        out["meta"] = settings["meta"]
    return out


class _DeferredShade(torch.autograd.Function):
    @staticmethod
    def forward(ctx, color, extra, alpha, envmap_raw, camera, activation, fresnel):
        init_warp()
        env = EnvMap(_wp(envmap_raw, wp.vec3), activation)
        args = (_wp(color, wp.vec3), _wp(extra), _wp(alpha), camera, env)
        with _stream_scope(color.device):
            image, refl_color, _weight = deferred_shade(*args, fresnel=fresnel)
        ctx.args = args
        ctx.fresnel = fresnel
        ctx.keep = (color, extra, alpha, envmap_raw)
        ctx.want_tex = envmap_raw.requires_grad
        return _torch(image), _torch(refl_color)

    @staticmethod
    def backward(ctx, v_image, _v_refl_color):
        color, extra, alpha, env_raw = ctx.keep
        v_tex = torch.zeros_like(env_raw, dtype=torch.float32)
        with _stream_scope(color.device):
            v_color, v_extra = deferred_shade_backward(*ctx.args, _wp(v_image.contiguous(), wp.vec3),
                                                       wp.from_torch(v_tex, dtype=wp.vec3), ctx.want_tex,
                                                       fresnel=ctx.fresnel)  # fmt: skip
        return _torch(v_color), _torch(v_extra), None, (v_tex if ctx.want_tex else None), None, None, None


def deferred_shading(color, normal, strength, alpha, envmap_raw, viewmat, K, *, activation: str = "sigmoid",
                     fresnel: float = 0.0) -> dict:
    """The paper's deferred pass on splatted maps, differentiable w.r.t. color [H,W,3] (the splatted colour, the
    background composited in), normal [H,W,3], strength [H,W] and the raw cube-map texels ``envmap_raw``
    [6,L,L,3] (see ``warpgs.kernels.envmap``). ``alpha`` [H,W] only marks the pixels no Gaussian covers
    (alpha == 0), which pass ``color`` through: no gradient flows to it. ``fresnel``: the Fresnel gate k
    (``warpgs.kernels.deferred``; 0: the paper's constant strength). Returns ``image`` and ``reflection``
    [H,W,3]."""
    H, W = color.shape[0], color.shape[1]
    camera = Camera(_host(viewmat), _host(K), W, H)
    extra = torch.cat([normal, strength[..., None]], dim=-1)
    image, refl_color = _DeferredShade.apply(color, extra, alpha.detach(), envmap_raw, camera, activation,
                                             float(fresnel))  # fmt: skip
    return dict(image=image, reflection=refl_color)


def render_deferred(means, quats, scales, opacities, sh, refl, envmap_raw, viewmat, K, width, height, *,
                    sh_degree=None, background=None, activation: str = "sigmoid", fresnel: float = 0.0,
                    **raster_kwargs) -> dict:
    """Full deferred-reflection render with autograd: splat colour, shortest-axis normal and reflection
    strength ``refl`` [N] (activated), then :func:`deferred_shading`. Returns the rasterizer's dict plus
    ``image`` (final), ``reflection`` and ``strength``."""
    out = rasterize(means, quats, scales, opacities, sh, viewmat, K, width, height, sh_degree=sh_degree,
                    extra=refl[:, None], background=background, normals="shortest_axis", **raster_kwargs)  # fmt: skip
    out["strength"] = out.pop("extra")[..., 0]
    out.update(deferred_shading(out["color"], out["normal"], out["strength"], out["alpha"], envmap_raw, viewmat, K,
                                activation=activation, fresnel=fresnel))
    return out
