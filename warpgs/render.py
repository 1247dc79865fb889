"""``warpgs.render``: Gaussians + camera (+ env map) -> final image and its maps, and the adjoint.

Modes:

* ``"deferred"`` (the paper): splat base colour, normal (3) and reflection strength (1), then the per-pixel
  deferred pass ``C' = (1 - R) C + R E(reflect(d, N/|N|))``.
* ``"forward"`` (the paper's ablation): shade every Gaussian with its own normal, then splat the shaded colour
  (the normal and strength maps are still splatted, for inspection).
* ``"color"``: plain 3DGS: colour only, a 3-channel blend and no env-map work (the bootstrap phase, diffuse
  scenes, ``--reflection off``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from .camera import Camera
from .cpu_parallel import Rows, launch_rows, row_bands, run_bands
from .envmap import EnvMap
from .kernels import activations as _act
from . import profiling
from .kernels import deferred as _deferred
from .kernels.projection import EPS2D_3DGS
from .kernels.options import KernelOptions
from .model import Gaussians
from .rasterize import add_into, rasterize
from .kernels.reuse import buffer, launch, placeholder

MODES = ("deferred", "forward", "color")
NORMAL_CH = 0  # extra-channel layout of the reflection modes: normal (3), then strength (1)
REFL_CH = 3


@dataclass
class RenderGradients:
    """Gradients w.r.t. the raw parameters (same names as :class:`Gaussians`) and the env-map texels."""

    means: wp.array
    quats: wp.array
    log_scales: wp.array
    opacity_logits: wp.array
    sh: wp.array
    refl_logits: wp.array | None  # None in "color" mode
    envmap: wp.array | None  # None without an env map (or when not requested)
    means2d_color: wp.array | None  # 2D-mean gradient of the base colour, pixels
    # (the statistic; None when backward(statistic=False) had extra channels)
    means2d: wp.array  # the same over every splatted channel (the other densification statistic)

    def as_dict(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in ("means2d_color", "means2d")}


class Render:
    """One rendered view. Images are Warp arrays [H, W] (vec3 or float); :meth:`maps` gives numpy copies."""

    def __init__(self, gaussians: Gaussians, camera: Camera, envmap: EnvMap | None, mode: str, raster, act,
                 fresnel: float = 0.0):  # fmt: skip
        self.gaussians = gaussians
        self.camera = camera
        self.envmap = envmap
        self.mode = mode
        self.raster = raster
        self.scales, self.opacities, self.refl = act
        self.image = raster.color
        self.refl_color = None
        self.refl_weight = None
        self._want_envmap_grad = True
        self.fresnel = float(fresnel)

    @property
    def base_color(self):
        return self.raster.color

    @property
    def alpha(self):
        return self.raster.alpha

    @property
    def depth(self):
        return self.raster.depth

    @property
    def radii(self):
        return self.raster.radii

    def maps(self) -> dict:
        """numpy copies of every map: final, base, normal, strength, reflection, alpha, depth; in the deferred
        mode also ``weight``, the reflection's weight R' in the image (the strength after Fresnel)."""
        out = dict(final=self.image.numpy(), base=self.raster.color.numpy(), alpha=self.raster.alpha.numpy(),
                   depth=self.raster.depth.numpy())  # fmt: skip
        if self.mode != "color":
            extra = self.raster.extra.numpy()
            out["normal"] = extra[..., NORMAL_CH : NORMAL_CH + 3]
            out["strength"] = extra[..., REFL_CH]
        if self.refl_color is not None:
            out["reflection"] = self.refl_color.numpy()
        if self.refl_weight is not None:
            out["weight"] = self.refl_weight.numpy()
        return out

    def backward(self, v_image: wp.array, envmap_grad: bool = True, statistic: bool = True) -> RenderGradients:
        """Adjoint of the render for ``dL/dimage`` [H, W] vec3. ``envmap_grad=False`` skips the texel
        gradient (e.g. while the env map is frozen) but still trains normals and strengths.
        ``statistic=False``: the base-colour statistic ``means2d_color`` is not needed (densification is over,
        or it reads ``means2d``): the adjoint skips it and ``means2d_color`` is None in the deferred and forward
        modes."""
        g = self.gaussians
        r = self.raster
        dev = g.device
        n = g.count
        cam = self.camera
        env = self.envmap
        v_tex = None
        want_tex = env is not None and envmap_grad and self.mode != "color"
        if want_tex:
            v_tex = buffer("v_envmap", env.raw.shape, env.raw.dtype, dev, zero=True)
        dummy_tex = v_tex if v_tex is not None else placeholder("no_v_envmap", (1, 1, 1), wp.vec3, dev)  # never written
        v_extra = None
        shade_adjoint = None
        v_refl = buffer("v_refl", n, float, dev, zero=True) if self.mode != "color" else None
        if self.mode == "deferred":
            v_color, v_extra = deferred_shade_backward(r.color, r.extra, r.alpha, cam, env, v_image, dummy_tex,
                                                       want_tex, fresnel=self.fresnel)  # fmt: skip
        else:
            v_color = v_image
        if self.mode == "forward":

            def forward_shade_adjoint(raster, v_shaded, v_means, v_normals):
                v_base = buffer("v_base", n, wp.vec3, dev)
                launch(
                    _deferred.forward_shading_backward, dim=n,
                    inputs=[g.means, raster.base_colors, raster.normals, self.refl, raster.radii,
                         wp.vec3(*cam.center.tolist()), env.raw, env.table, env.resolution, env.activation_id,
                         v_shaded, int(want_tex)],
                    outputs=[v_base, v_normals, v_refl, v_means, dummy_tex], device=dev,
                )  # fmt: skip
                return v_base

            shade_adjoint = forward_shade_adjoint

        grads = r.backward(v_color=v_color, v_extra=v_extra, shade_adjoint=shade_adjoint, background_grad=False,
                           color_stat=statistic)  # fmt: skip
        if self.mode == "deferred" and grads.extra is not None:
            v_refl = grads.extra.flatten()
        elif self.mode == "forward" and grads.extra is not None:
            add_into(v_refl, grads.extra)

        v_log_scales = buffer("v_log_scales", n, wp.vec3, dev)
        v_opacity_logits = buffer("v_opacity_logits", n, float, dev)
        v_refl_logits = buffer("v_refl_logits", n, float, dev) if v_refl is not None else None
        launch_rows(
            _act.activate_backward, n,
            inputs=[Rows(self.scales), Rows(self.opacities), Rows(self.refl), Rows(grads.scales), Rows(grads.opacities),
                    Rows(v_refl if v_refl is not None else self.refl), int(v_refl is not None)],
            outputs=[Rows(v_log_scales), Rows(v_opacity_logits),
                     Rows(v_refl_logits if v_refl_logits is not None else self.refl)],
            device=dev, memory_bound=True,
        )  # fmt: skip
        return RenderGradients(
            means=grads.means, quats=grads.quats, log_scales=v_log_scales, opacity_logits=v_opacity_logits,
            sh=grads.colors_or_sh, refl_logits=v_refl_logits, envmap=v_tex, means2d_color=grads.means2d_color,
            means2d=grads.means2d,
        )  # fmt: skip


_BACKGROUNDS: dict = {}


def _uniform_background(rgb: np.ndarray, device) -> wp.array:
    """The [1] vec3 array of an RGB background, uploaded once per colour and device: a host-to-device copy
    from pageable memory in every training step would be a hidden synchronisation point on CUDA."""
    key = (str(device), rgb.tobytes())
    if key not in _BACKGROUNDS:
        _BACKGROUNDS[key] = wp.array(rgb.reshape(1, 3), dtype=wp.vec3, device=device)
    return _BACKGROUNDS[key]


def render(
    gaussians: Gaussians,
    camera: Camera,
    envmap: EnvMap | None = None,
    *,
    mode: str = "deferred",
    sh_degree: int | None = None,
    background=(0.0, 0.0, 0.0),
    antialiased: bool = False,
    near_plane: float = 0.01,
    far_plane: float = 1e10,
    tile_size: int | None = None,
    eps2d: float = EPS2D_3DGS,
    options: KernelOptions | None = None,
    fresnel: float = 0.0,
) -> Render:
    """Render ``gaussians`` from ``camera``. ``background`` is an RGB triple or an [H, W, 3] array; ``sh_degree``
    the active SH degree (default: all the model has); ``tile_size`` None: 16 on CUDA, 8 on CPU;
    ``eps2d`` the dilation (px^2) added to each projected covariance (render with the value the scene was
    trained with: ``TrainConfig.raster.eps2d``); ``options`` the kernels' :class:`KernelOptions` (None: the
    defaults); ``fresnel`` the deferred pass's Fresnel gate (``TrainConfig.reflection.fresnel``, the scene's
    ``TrainedScene.fresnel``; 0: the paper's constant strength; the forward mode ignores it).
    Returns a :class:`Render` (``.image`` is the final image; ``.backward(v_image)`` the adjoint)."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if mode != "color" and envmap is None:
        raise ValueError(f"mode {mode!r} needs an env map")
    dev = gaussians.device
    n = gaussians.count
    scales = buffer("scales", n, wp.vec3, dev)  # (pooled: kernels/reuse.py)
    opacities = buffer("opacities", n, float, dev)
    refl = buffer("refl", n, float, dev)
    launch_rows(_act.activate_forward, n,
                inputs=[Rows(gaussians.log_scales), Rows(gaussians.opacity_logits), Rows(gaussians.refl_logits)],
                outputs=[Rows(scales), Rows(opacities), Rows(refl)], device=dev,
                memory_bound=True)  # fmt: skip
    bg = np.asarray(background, np.float32)
    if bg.shape == (3,):
        bg_arr = _uniform_background(bg, dev)
    elif bg.shape == (camera.height, camera.width, 3):
        bg_arr = wp.array(bg, dtype=wp.vec3, device=dev)
    else:
        raise ValueError(f"background must be RGB or [{camera.height}, {camera.width}, 3], got {bg.shape}")
    degree = gaussians.max_sh_degree if sh_degree is None else int(sh_degree)
    shade = None
    if mode == "forward":

        def forward_shade(raster):
            shaded = buffer("shaded", n, wp.vec3, dev)
            launch(
                _deferred.forward_shading_forward, dim=n,
                inputs=[gaussians.means, raster.colors, raster.normals, refl, raster.radii,
                     wp.vec3(*camera.center.tolist()), envmap.raw, envmap.table, envmap.resolution,
                     envmap.activation_id],
                outputs=[shaded], device=dev,
            )  # fmt: skip
            return shaded

        shade = forward_shade

    raster = rasterize(
        gaussians.means, gaussians.quats, scales, opacities, gaussians.sh, camera.viewmat, camera.K, camera.width,
        camera.height, sh_degree=degree, extra=refl.reshape((n, 1)) if mode != "color" else None,
        background=bg_arr, normals=mode != "color", near_plane=near_plane, far_plane=far_plane,
        antialiased=antialiased, shade=shade, tile_size=tile_size, eps2d=eps2d, options=options,
    )  # fmt: skip
    out = Render(gaussians, camera, envmap, mode, raster, (scales, opacities, refl), fresnel)
    if mode == "deferred":
        out.image, out.refl_color, out.refl_weight = deferred_shade(raster.color, raster.extra, raster.alpha, camera,
                                                                    envmap, fresnel=out.fresnel)  # fmt: skip
    return out


def _shade_inputs(color, extra, alpha, camera: Camera, envmap: EnvMap, normal_ch: int, refl_ch: int,
                  fresnel: float) -> list:
    return [color, extra, alpha, normal_ch, refl_ch, camera.cam_to_world_rotation, camera.intrinsics, envmap.raw,
            envmap.table, envmap.resolution, envmap.activation_id, float(fresnel)]


def deferred_shade(color, extra, alpha, camera: Camera, envmap: EnvMap, normal_ch: int = NORMAL_CH,
                   refl_ch: int = REFL_CH, fresnel: float = 0.0):  # fmt: skip
    """The deferred pass on splatted maps: color [H,W] vec3 (background included), extra [H,W,E] (normal at
    ``normal_ch``..+2, strength at ``refl_ch``), alpha [H,W] (only where it is 0 does it matter: the pixel
    passes through); ``fresnel`` the gate k of ``kernels/deferred.py`` (0: R' = R). Returns (final image,
    reflected env colour E, its weight R' in the image)."""
    H, W = camera.height, camera.width
    dev = color.device
    image = buffer("deferred_image", (H, W), wp.vec3, dev)
    refl_color = buffer("deferred_refl_color", (H, W), wp.vec3, dev)
    weight = buffer("deferred_weight", (H, W), float, dev)
    inputs = _shade_inputs(color, extra, alpha, camera, envmap, normal_ch, refl_ch, fresnel)
    tok = profiling.begin(dev)
    run_bands(lambda t, row0, rows: launch(_deferred.deferred_forward, dim=(rows, W), inputs=[*inputs, row0],
                                           outputs=[image, refl_color, weight], device=dev),
              row_bands(H, W, dev))  # fmt: skip
    profiling.end(tok, "deferred_forward")
    return image, refl_color, weight


def deferred_shade_backward(color, extra, alpha, camera: Camera, envmap: EnvMap, v_image, v_tex, want_tex: bool,
                            normal_ch: int = NORMAL_CH, refl_ch: int = REFL_CH, fresnel: float = 0.0):  # fmt: skip
    """Adjoint of :func:`deferred_shade`: returns (dL/dcolor, dL/dextra) and adds dL/dtexels into ``v_tex`` when
    ``want_tex`` (the pass has no alpha gradient). Channels of ``extra`` other than the normal and strength get
    zero. On CPU each band of rows adds its texel gradient into a buffer of its own (the first band straight
    into ``v_tex``), summed into ``v_tex`` in band order: deterministic for a thread count."""
    H, W = camera.height, camera.width
    dev = color.device
    v_color = buffer("deferred_v_color", (H, W), wp.vec3, dev)
    v_extra = buffer("deferred_v_extra", extra.shape, float, dev, zero=True)
    inputs = _shade_inputs(color, extra, alpha, camera, envmap, normal_ch, refl_ch, fresnel)
    bands = row_bands(H, W, dev)
    band_tex = [v_tex] + [buffer(("deferred_band_v_tex", t), v_tex.shape, v_tex.dtype, dev, zero=True) if want_tex
                          else v_tex for t in range(1, len(bands))]  # fmt: skip
    tok = profiling.begin(dev)
    run_bands(lambda t, row0, rows: launch(_deferred.deferred_backward, dim=(rows, W),
                                           inputs=[*inputs, v_image, int(want_tex), row0],
                                           outputs=[v_color, v_extra, band_tex[t]], device=dev),
              bands)  # fmt: skip
    if want_tex:
        for t in range(1, len(bands)):
            add_into(v_tex, band_tex[t])
    profiling.end(tok, "deferred_backward")
    return v_color, v_extra
