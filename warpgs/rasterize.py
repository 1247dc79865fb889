"""The splatting pipeline on Warp arrays: SH -> projection -> binning -> blend, and its adjoint.

``rasterize(...)`` runs the forward pass and returns a :class:`Rasterization` that keeps what the adjoint
needs; ``Rasterization.backward(...)`` returns :class:`RasterGradients`. No torch needed (``warpgs.torch``
wraps this in an autograd function). Conventions: ``docs/conventions.md`` and the ``warpgs.kernels`` docstrings.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
import warp as wp

from ._warp import init_warp
from .cpu_parallel import Rows, cpu_threads, launch_rows, run_threads
from .kernels import binning as _binning
from .kernels import blend as _blend
from .kernels import projection as _projection
from .kernels import sh as _sh
from .kernels.options import DEFAULT_OPTIONS, KernelOptions
from .camera import intrinsics_vec4
from .optim import flat_f32
from . import profiling
from .kernels.reuse import buffer, capacity_buffer, kept, launch, placeholder, reshaped_view

TILE_SIZE = 16  # CUDA: one 16x16 tile per thread block (gsplat, Inria)
# [ours] CPU: a pixel walks its whole tile's list, so smaller tiles waste fewer iterations; 4 would double the
# pairs to sort for little more (docs/performance.md, tile size)
CPU_TILE_SIZE = 8


def default_tile_size(device) -> int:
    return TILE_SIZE if wp.get_device(device).is_cuda else CPU_TILE_SIZE


@dataclass(frozen=True)
class RasterSettings:
    width: int
    height: int
    near_plane: float = 0.01  # gsplat default
    far_plane: float = 1e10
    eps2d: float = _projection.EPS2D_3DGS  # low-pass dilation
    antialiased: bool = False
    tile_size: int = TILE_SIZE

    @property
    def tiles_x(self) -> int:
        return (self.width + self.tile_size - 1) // self.tile_size

    @property
    def tiles_y(self) -> int:
        return (self.height + self.tile_size - 1) // self.tile_size


@dataclass
class RasterGradients:
    means: wp.array
    quats: wp.array
    scales: wp.array
    opacities: wp.array
    colors_or_sh: wp.array  # same shape as the input colours ([N] vec3) or SH ([N, K] vec3)
    extra: wp.array | None  # [N, C] user extra channels
    background: wp.array | None  # [1] vec3 (summed) or [H, W] vec3, matching the input; None if not requested
    means2d: wp.array  # pixel units, all channels
    means2d_color: wp.array | None  # pixels, colour channels only: the densification statistic


def fixed_order_adjoint(device, options: KernelOptions = DEFAULT_OPTIONS) -> bool:
    """The blend adjoint sums per-warp partials in a fixed order (no float atomics): in Warp's deterministic
    mode on CUDA, or where ``options.fixed_order_adjoint`` asks for it. CPU launches are deterministic anyway."""
    if options.fixed_order_adjoint:
        return True
    return device.is_cuda and wp.config.deterministic != wp.config.DeterministicMode.NOT_GUARANTEED


# [ours] tile chunks per CPU thread, dealt round-robin so empty image regions balance out (fewer were too coarse
# for 8x8 tiles, docs/performance.md). Each thread runs all its chunks in one launch (the kernel maps its tiles,
# see kernels/blend.py _pixel_of), so more chunks cost no extra launches. The forward's threads claim runs of
# chunks as they go instead (_guided_claims), so a slower core takes fewer; the adjoint keeps the fixed deal, as
# its per-thread gradient buffers must receive fixed tiles for a fixed sum order.
CHUNKS_PER_THREAD = 16
ALL_TILES = wp.vec3i(0, 1, 0)  # the launch covers every tile in order


def tile_threads(settings: "RasterSettings", device) -> int:
    """Threads :func:`_launch_tiles` uses: 1 on CUDA, else ``cpu_threads()`` capped at the tile count."""
    return 1 if device.is_cuda else min(cpu_threads(), settings.tiles_x * settings.tiles_y)


def _binning_rows(kernel, n, inputs, outputs, per_row, device):
    """The binning's per-Gaussian tile tests over all CPU cores (see ``kernels.binning.bin_gaussians``)."""
    args = [Rows(a) if i in per_row else a for i, a in enumerate([*inputs, *outputs])]
    launch_rows(kernel, n, args[: len(inputs)], args[len(inputs):], device=device)


def _launch_tiles(kernel, settings: "RasterSettings", device, inputs_for_thread, outputs_for_thread,
                  dynamic: bool = False) -> int:  # fmt: skip
    """Launch a per-pixel kernel over all tiles. On CUDA one launch; on CPU the tiles are cut into chunks of
    ``C`` tiles dealt round-robin to ``cpu_threads()`` threads, each running its chunks in one launch (a Warp
    CPU launch releases the GIL and runs on one core); with ``dynamic`` (a kernel whose pixels do not share
    outputs: the forward) the threads claim runs of consecutive chunks as they go instead, a launch per run.
    ``inputs_for_thread(t)`` / ``outputs_for_thread(t)``
    give the argument lists of thread ``t``, the first input list ending just before the kernel's ``schedule``
    argument. Returns the number of threads used."""
    px_per_tile = settings.tile_size * settings.tile_size
    n_tiles = settings.tiles_x * settings.tiles_y
    threads = tile_threads(settings, device)
    if threads <= 1:
        # CUDA: one block per tile (the shared-memory batches and the adjoint's warp sums rely on it)
        launch(kernel, dim=n_tiles * px_per_tile, inputs=[*inputs_for_thread(0), ALL_TILES],
               outputs=outputs_for_thread(0), device=device,
               block_dim=px_per_tile if device.is_cuda else None)  # fmt: skip
        return 1
    chunk = -(-n_tiles // (threads * CHUNKS_PER_THREAD))  # tiles per chunk (at least one chunk per thread)
    n_chunks = -(-n_tiles // chunk)

    claim = _guided_claims(n_chunks, threads) if dynamic else None

    def work(t):
        if claim is None:  # chunks t, t + threads, t + 2 threads, ...
            tiles = sum(min(chunk, n_tiles - c * chunk) for c in range(t, n_chunks, threads))
            launch(kernel, dim=tiles * px_per_tile, inputs=[*inputs_for_thread(t), wp.vec3i(chunk, threads, t)],
                   outputs=outputs_for_thread(t), device=device)  # fmt: skip
            return
        while (run := claim()) is not None:  # chunks c0 .. c0 + m - 1: the consecutive tiles from c0 * chunk
            c0, m = run
            tiles = min((c0 + m) * chunk, n_tiles) - c0 * chunk
            launch(kernel, dim=tiles * px_per_tile, inputs=[*inputs_for_thread(t), wp.vec3i(chunk, 1, c0)],
                   outputs=outputs_for_thread(t), device=device)  # fmt: skip

    run_threads(work, threads)
    return threads


def add_into(dst: wp.array, src: wp.array) -> None:
    """``dst += src`` element for element (float32-based arrays of one size): the fixed-order sum of per-thread
    CPU buffers."""
    flat_dst, flat_src = flat_f32(dst), flat_f32(src)
    launch(_blend.add_into, dim=flat_dst.shape[0], inputs=[flat_dst, flat_src], device=dst.device)


def _guided_claims(n_chunks: int, threads: int):
    """A thread-safe ``claim()`` handing out runs ``(first chunk, count)`` of the remaining chunks, each a
    ``1 / (2 threads)`` share of what is left (guided self-scheduling: big runs first, small ones to even out the
    end), then None."""
    lock = threading.Lock()
    state = [0]

    def claim():
        with lock:
            c0 = state[0]
            if c0 >= n_chunks:
                return None
            m = max(1, (n_chunks - c0) // (2 * threads))
            state[0] = c0 + m
            return c0, m

    return claim


_CAMERA_CONSTANTS: dict = {}


def _camera_constants(viewmat: np.ndarray, K) -> tuple:
    """(world-to-camera ``wp.mat44``, intrinsics ``wp.vec4(fx, fy, cx, cy)``, camera centre ``wp.vec3`` =
    -R^T t) of a float32 4x4 ``viewmat`` and a 3x3 ``K``, kept per camera by value: building the three Warp
    values costs far more Python time a render (before the first launch) than the lookup."""
    K = np.asarray(K, dtype=np.float64)

    def make():
        R, t = viewmat[:3, :3].astype(np.float64), viewmat[:3, 3].astype(np.float64)
        return (wp.mat44(*viewmat.flatten().tolist()),
                intrinsics_vec4(K),
                wp.vec3(*(-(R.T @ t)).tolist()))  # fmt: skip

    return kept(_CAMERA_CONSTANTS, (viewmat.tobytes(), K.shape, K.tobytes()), make)


@dataclass
class _BlendGrads:
    """What the blend adjoint hands to the stages before it: per-Gaussian sums and the per-pixel background
    gradient (``T_final dL/dcolor``)."""

    means2d: wp.array
    conics: wp.array
    opac_eff: wp.array
    colors: wp.array
    packed_extra: wp.array  # [N, E] (all extra channels, normals first)
    depths: wp.array
    means2d_color: wp.array | None  # the separate statistic, or None
    bg_image: wp.array


class Rasterization:
    """Forward outputs of one render and the state its adjoint needs.

    Outputs, as Warp arrays: color [H, W] vec3, extra [H, W, E] (E = 3 normal channels first, when requested,
    then the user's), alpha [H, W], depth [H, W]; per Gaussian: radii, means2d, conics, depths. The forward
    stages run in :func:`rasterize`, the adjoint's in :meth:`backward`, one method per stage."""

    def __init__(self, inputs: dict, settings: RasterSettings, device, options: KernelOptions):
        self.inputs = inputs
        self.settings = settings
        self.device = device
        self.options = options

    # ---------------------------------------------------------------------------------------- forward
    def _project(self) -> tuple[wp.array, wp.array]:
        """EWA projection of every Gaussian: its 2D mean, conic, depth, radii, effective opacity, normal and
        sigma cut, and the tile rectangle the binning starts from. Returns (tile rectangles, tiles touched)."""
        s, dev, inp = self.settings, self.device, self.inputs
        n = inp["means"].shape[0]
        # (pooled buffers, kernels/reuse.py: an array comes back once nothing references it)
        self.means2d = buffer("means2d", n, wp.vec2, dev)
        self.conics = buffer("conics", n, wp.vec3, dev)
        self.depths = buffer("depths", n, float, dev)
        self.radii = buffer("radii", n, wp.vec2i, dev)
        self.opac_eff = buffer("opac_eff", n, float, dev)
        self.normals = buffer("normals", n, wp.vec3, dev)
        tile_rect = buffer("tile_rect", n, wp.vec4i, dev)
        tiles_touched = buffer("tiles_touched", n, wp.int64, dev)
        self.sigma_cuts = buffer("sigma_cuts", n, float, dev)
        launch_rows(
            _projection.project_forward, n,
            inputs=[Rows(inp["means"]), Rows(inp["quats"]), Rows(inp["scales"]), Rows(inp["opacities"]), self.viewmat,
                    self.intr, s.width, s.height, s.near_plane, s.far_plane, s.eps2d, int(s.antialiased),
                    s.tile_size, s.tiles_x, s.tiles_y],
            outputs=[Rows(self.means2d), Rows(self.conics), Rows(self.depths), Rows(self.radii), Rows(self.opac_eff),
                     Rows(self.normals), Rows(tile_rect), Rows(tiles_touched), Rows(self.sigma_cuts)],
            device=dev,
        )  # fmt: skip
        return tile_rect, tiles_touched

    def _evaluate_colors(self, shade) -> None:
        """Each Gaussian's colour: its SH evaluated towards the camera (or the colours given), then ``shade``."""
        inp, dev = self.inputs, self.device
        n = inp["means"].shape[0]
        if self.sh_degree is not None:
            self.colors = buffer("colors", n, wp.vec3, dev)
            launch_rows(_sh.sh_forward, n,
                        inputs=[Rows(inp["means"]), Rows(inp["colors_or_sh"]), self.sh_degree, self.campos,
                                Rows(self.radii)],
                        outputs=[Rows(self.colors)], device=dev)  # fmt: skip
        else:
            self.colors = inp["colors_or_sh"]
        self.base_colors = self.colors  # the evaluated colours (the SH adjoint reads its clamp mask from them)
        if shade is not None:  # per-Gaussian shading between colour evaluation and blending (forward shading)
            self.colors = shade(self)

    def _pack_extras(self, normals: bool) -> None:
        """The blend's extra channels per Gaussian: [normal (3)] + the user's."""
        extra, dev = self.inputs["extra"], self.device
        n = self.inputs["means"].shape[0]
        self.with_normals = bool(normals)
        self.num_user_extra = 0 if extra is None else int(extra.shape[1])
        self.num_extra = 3 * int(self.with_normals) + self.num_user_extra
        if self.num_extra > 0:
            self.packed_extra = buffer("packed_extra", (n, self.num_extra), float, dev)
            user = extra if extra is not None else placeholder("user_extra", (1, 1), float, dev)
            if n > 0:
                launch(_blend.pack_extras, dim=n, inputs=[self.normals, int(self.with_normals), user,
                                                          self.num_user_extra],
                       outputs=[self.packed_extra], device=dev)  # fmt: skip
        else:
            self.packed_extra = placeholder("packed_extra", (1, 1), float, dev)

    def _set_background(self) -> None:
        """The background as the blend reads it: [H, W] per pixel, else one colour read as [1, 1]."""
        background, s = self.inputs["background"], self.settings
        self.bg_per_pixel = background is not None and background.ndim == 2
        if self.bg_per_pixel and tuple(background.shape) != (s.height, s.width):
            raise ValueError(f"per-pixel background must be [{s.height}, {s.width}] vec3")
        if background is None:
            self.background = placeholder("black", (1, 1), wp.vec3, self.device)  # only read
        elif self.bg_per_pixel:
            self.background = background
        else:  # (a cached view holding no reference: self.inputs keeps the colour alive)
            self.background = reshaped_view(background, (1, 1))

    def _bin(self, tile_rect: wp.array, tiles_touched: wp.array) -> None:
        """Each tile's depth-sorted list of the Gaussians that reach it (``kernels.binning.bin_gaussians``)."""
        s, dev = self.settings, self.device
        footprint = (self.means2d, self.conics, self.opac_eff, s.tile_size, s.width, s.height)
        self.binning = _binning.bin_gaussians(tile_rect, tiles_touched, self.depths, s.tiles_x, s.tiles_y, dev,
                                              footprint=footprint,
                                              launch_rows=_binning.one_launch if dev.is_cuda else _binning_rows)

    def _blend_forward(self) -> None:
        """Front-to-back blending of every pixel over its tile's list (``kernels/blend.py``)."""
        s, dev = self.settings, self.device
        H, W = s.height, s.width
        self.color = buffer("color", (H, W), wp.vec3, dev)
        self.extra = buffer("extra", (H, W, max(self.num_extra, 1)), float, dev)
        self.alpha = buffer("alpha", (H, W), float, dev)
        self.depth = buffer("depth", (H, W), float, dev)
        self.final_T = buffer("final_T", (H, W), float, dev)
        self.last_contributor = buffer("last_contributor", (H, W), wp.int32, dev)
        self.batch = _blend.batch_size(dev, s.tile_size, self.num_extra)
        blend_fwd = _blend.blend_kernels(self.num_extra, batch=self.batch, options=self.options)[0]
        self.geometry = pack_blend_geometry(self)
        fwd_inputs = [self.means2d, self.conics, self.opac_eff, self.sigma_cuts, self.geometry, self.colors,
                      self.packed_extra, self.depths, self.binning.ranges, self.binning.id_storage, self.background,
                      int(self.bg_per_pixel), W, H, s.tile_size, s.tiles_x]  # fmt: skip
        fwd_outputs = [self.color, self.extra, self.alpha, self.depth, self.final_T, self.last_contributor]
        self.blend_forward_args = (fwd_inputs, fwd_outputs)  # (benchmarks relaunch the blend alone)
        # (the chunks' pixels are disjoint, so the threads claim them as they go)
        _launch_tiles(blend_fwd, s, dev, lambda t: fwd_inputs, lambda t: fwd_outputs, dynamic=True)

    # ---------------------------------------------------------------------------------------- adjoint
    def backward(self, v_color=None, v_extra=None, v_alpha=None, v_depth=None, shade_adjoint=None,
                 background_grad: bool = True, color_stat: bool = True) -> RasterGradients:
        """Adjoint of the render. Each image gradient may be None (treated as zero). ``v_extra`` covers all
        ``E`` extra channels in output order (normal channels first). ``shade_adjoint(r, v_shaded, v_means,
        v_normals)`` is the adjoint of ``rasterize``'s ``shade``: it returns the gradient of the evaluated
        colours and may add to ``v_means`` and ``v_normals``. ``background_grad=False``: the background is a
        constant (the trainer's case), its gradient is not reduced and ``RasterGradients.background`` is None
        for a uniform background. ``color_stat=False``: no separate densification statistic
        (``RasterGradients.means2d_color`` is None when there are extra channels; with none it is ``means2d``)."""
        dev = self.device
        n = self.inputs["means"].shape[0]
        depth_grad = v_depth is not None  # no depth gradient: the adjoint compiled without the depth terms
        images = self._image_grads(v_color, v_extra, v_alpha, v_depth)
        color_stat = bool(color_stat) and self.num_extra > 0  # (with no extra channel the statistic is v_means2d)
        blended = self._blend_backward(images, depth_grad, color_stat)
        v_background = self._background_grad(blended.bg_image, background_grad)
        v_normals, v_user_extra = self._extra_grads(blended.packed_extra, shade_adjoint is not None)

        tok = profiling.begin(dev)
        v_means = buffer("v_means", n, wp.vec3, dev, zero=True)
        v_colors = blended.colors
        if shade_adjoint is not None:
            v_colors = shade_adjoint(self, v_colors, v_means, v_normals)
        v_colors_or_sh = self._color_backward(v_colors, v_means)
        v_quats, v_scales, v_opacities = self._project_backward(blended, v_normals, v_means, shade_adjoint is not None)
        profiling.end(tok, "projection_sh_backward")
        return RasterGradients(
            means=v_means, quats=v_quats, scales=v_scales, opacities=v_opacities, colors_or_sh=v_colors_or_sh,
            extra=v_user_extra, background=v_background, means2d=blended.means2d,
            means2d_color=blended.means2d if self.num_extra == 0 else blended.means2d_color,
        )  # fmt: skip

    def _image_grads(self, v_color, v_extra, v_alpha, v_depth) -> list:
        """The four image gradients, a zero stand-in for each one not given (only read)."""
        s, dev = self.settings, self.device
        H, W = s.height, s.width
        given = ((v_color, "v_color", (H, W), wp.vec3), (v_extra, "v_extra", (H, W, max(self.num_extra, 1)), float),
                 (v_alpha, "v_alpha", (H, W), float), (v_depth, "v_depth", (H, W), float))  # fmt: skip
        return [g if g is not None else placeholder("zero_" + role, shape, dtype, dev) for g, role, shape, dtype in given]

    def _blend_backward(self, images: list, depth_grad: bool, color_stat: bool) -> _BlendGrads:
        """The blend adjoint over every tile: per-Gaussian sums of the 2D mean, conic, opacity, colour, extra
        channels and depth gradients (and the separate statistic), and the per-pixel background gradient."""
        s, dev = self.settings, self.device
        H, W = s.height, s.width
        n = self.inputs["means"].shape[0]
        num_e = self.num_extra
        # deterministic CUDA mode: per-warp partial rows + a fixed-order sum instead of atomics (Warp's
        # deterministic atomics cannot bound this kernel's data-dependent atomic count)
        fixed_order = fixed_order_adjoint(dev, self.options) and self.binning.count > 0
        lane_width = _blend.lane_row_width(num_e)
        # shared batches sum each Gaussian's gradients across a warp with one reduce-scatter (kernels/blend.py)
        scatter = self.batch > 0 and not fixed_order and lane_width > 0
        # (pooled buffers: kernels/reuse.py; the atomically accumulated ones zeroed, unless the reduce-scatter's
        # rows are: then unpack_lanes overwrites every field)
        zero_sums = not scatter
        g = _BlendGrads(
            means2d=buffer("v_means2d", n, wp.vec2, dev, zero=zero_sums),
            conics=buffer("v_conics", n, wp.vec3, dev, zero=zero_sums),
            opac_eff=buffer("v_opac_eff", n, float, dev, zero=zero_sums),
            colors=buffer("v_colors", n, wp.vec3, dev, zero=zero_sums),
            packed_extra=buffer("v_packed", (n, max(num_e, 1)), float, dev, zero=zero_sums or num_e == 0),
            depths=buffer("v_depths", n, float, dev, zero=zero_sums),
            means2d_color=buffer("v_means2d_color", n, wp.vec2, dev, zero=zero_sums) if color_stat else None,
            bg_image=buffer("v_bg_image", (H, W), wp.vec3, dev),
        )  # fmt: skip
        v_lanes = (buffer("v_lanes", (n, lane_width), float, dev, zero=True) if scatter
                   else placeholder("v_lanes", (1, 1), float, dev))  # fmt: skip

        tok = profiling.begin(dev)
        _, blend_bwd, reduce_partials, unpack_lanes = _blend.blend_kernels(num_e, depth_grad, self.batch, color_stat,
                                                                           scatter, self.options)
        bwd_head = [self.means2d, self.conics, self.opac_eff, self.sigma_cuts, self.geometry, self.colors,
                    self.packed_extra, self.depths, self.binning.ranges, self.binning.id_storage, self.background,
                    int(self.bg_per_pixel), W, H, s.tile_size, s.tiles_x]  # fmt: skip
        bwd_tail = [self.alpha, self.depth, self.final_T, self.last_contributor, *images]
        # gradients accumulate per thread (CPU atomics are plain adds), then reduce in thread order
        sums = [g.means2d, g.conics, g.opac_eff, g.colors, g.packed_extra, g.depths]
        if color_stat:
            sums.append(g.means2d_color)
        per_thread = {0: sums}
        # without the separate statistic the kernel never writes it (with no extra channel it equals v_means2d):
        # a 1-element stand-in keeps the arguments from aliasing (Warp's deterministic mode refuses that)
        no_stat = placeholder("colour_stat", 1, wp.vec2, dev)
        lanes = 32 if dev.is_cuda else 1
        slots = (s.tile_size * s.tile_size) // lanes if fixed_order else 0
        partials = (wp.zeros((self.binning.count * slots, _blend.PARTIAL_WIDTH + num_e), dtype=float, device=dev)
                    if fixed_order else placeholder("partials", (1, 1), float, dev))  # fmt: skip

        def outputs_for(t):
            if t not in per_thread:
                per_thread[t] = [buffer(("blend_sums", t, i), a.shape, a.dtype, dev, zero=True)
                                 for i, a in enumerate(sums)]
            bufs = per_thread[t]
            stat = bufs[6] if color_stat else no_stat
            return [*bwd_tail, *bufs[:6], stat, g.bg_image, slots, lanes, partials, v_lanes]  # the schedule next

        for t in range(tile_threads(s, dev)):
            outputs_for(t)  # allocate before the threads start
        threads = _launch_tiles(blend_bwd, s, dev, lambda t: bwd_head, outputs_for)
        for t in range(1, threads):
            for dst, src in zip(sums, per_thread[t]):
                add_into(dst, src)
        stat = g.means2d_color if color_stat else no_stat
        if scatter and n > 0:
            launch(unpack_lanes, dim=n, inputs=[v_lanes], outputs=[*sums[:6], stat], device=dev)
        if fixed_order:
            self._reduce_partials(reduce_partials, partials, slots, sums, stat)
        profiling.end(tok, "blend_backward")
        return g

    def _reduce_partials(self, kernel, partials, slots, sums, color_stat):
        """Deterministic mode: sum each Gaussian's partial rows in (sorted intersection, slot) order."""
        dev, count = self.device, self.binning.count
        n = self.inputs["means"].shape[0]
        keys = wp.empty(2 * count, dtype=wp.int32, device=dev)  # radix sort: second half is scratch
        wp.copy(keys, self.binning.id_storage, count=count)
        order = wp.empty(2 * count, dtype=wp.int32, device=dev)
        launch(_blend.iota, dim=count, outputs=[order], device=dev)  # filled on the device, not uploaded
        wp.utils.radix_sort_pairs(keys, order, count)  # stable: ties keep (tile, depth) order
        seg_start = wp.zeros(n, dtype=wp.int32, device=dev)
        seg_end = wp.zeros(n, dtype=wp.int32, device=dev)
        launch(_blend.gaussian_segments, dim=count, inputs=[keys, count], outputs=[seg_start, seg_end], device=dev)
        launch(kernel, dim=n, inputs=[seg_start, seg_end, order, partials, slots],
               outputs=[*sums[:6], color_stat], device=dev)  # fmt: skip

    def _background_grad(self, v_bg_image: wp.array, background_grad: bool) -> wp.array | None:
        """The background's gradient: per pixel as the blend wrote it, summed for a uniform colour, or None."""
        s, dev = self.settings, self.device
        if self.bg_per_pixel:
            return v_bg_image
        if not background_grad:
            return None
        v_background = buffer("v_background", 1, wp.vec3, dev, zero=True)
        launch(_blend.sum_background_grad, dim=s.height, inputs=[v_bg_image, s.width], outputs=[v_background],
               device=dev)  # fmt: skip
        return v_background

    def _extra_grads(self, v_packed: wp.array, shaded: bool) -> tuple[wp.array, wp.array | None]:
        """(v_normals [N] vec3, the user's extra-channel gradient [N, C] or None) from the blended channels'."""
        dev = self.device
        n = self.inputs["means"].shape[0]
        # (unpack_extras_grad writes every row of v_normals when the normals are blended, and every user column;
        # otherwise only a shade adjoint adds to it, and project_backward reads it only then)
        v_normals = buffer("v_normals", n, wp.vec3, dev, zero=not self.with_normals and shaded)
        if self.num_extra == 0:
            return v_normals, None
        num_user = self.num_user_extra
        v_user_extra = buffer("v_user_extra", (n, max(num_user, 1)), float, dev)
        launch(_blend.unpack_extras_grad, dim=n, inputs=[v_packed, int(self.with_normals), num_user],
               outputs=[v_normals, v_user_extra], device=dev)  # fmt: skip
        return v_normals, (v_user_extra if num_user > 0 else None)

    def _color_backward(self, v_colors: wp.array, v_means: wp.array) -> wp.array:
        """The colour gradient back through the SH evaluation (adding the view-direction term to ``v_means``):
        the SH coefficients' gradient, or ``v_colors`` itself for colours given directly."""
        inp, dev = self.inputs, self.device
        n = inp["means"].shape[0]
        if self.sh_degree is None:
            return v_colors
        sh_shape = inp["colors_or_sh"].shape  # (the kernels write every coefficient up to MAX_COEFFS)
        v_sh = buffer("v_sh", sh_shape, wp.vec3, dev, zero=sh_shape[1] > _sh.MAX_COEFFS)
        sh_inputs = [inp["means"], inp["colors_or_sh"], self.sh_degree, self.campos, self.radii, self.base_colors,
                     v_colors]  # fmt: skip
        if dev.is_cuda and n > 0:  # coalesced coefficient writes, then the direction term
            launch(_sh.sh_backward_coefficients, dim=n * sh_shape[1], inputs=[sh_inputs[0], *sh_inputs[2:]],
                   outputs=[v_sh], device=dev)  # fmt: skip
            launch(_sh.sh_backward_direction, dim=n, inputs=sh_inputs, outputs=[v_means], device=dev)
        else:
            launch_rows(_sh.sh_backward, n, inputs=[Rows(a) if isinstance(a, wp.array) else a for a in sh_inputs],
                        outputs=[Rows(v_sh), Rows(v_means)], device=dev)  # fmt: skip
        return v_sh

    def _project_backward(self, g: _BlendGrads, v_normals: wp.array, v_means: wp.array, shaded: bool) -> tuple:
        """The projection's adjoint: (v_quats, v_scales, v_opacities), adding to ``v_means``."""
        s, inp, dev = self.settings, self.inputs, self.device
        n = inp["means"].shape[0]
        v_quats = buffer("v_quats", n, wp.vec4, dev)
        v_scales = buffer("v_scales", n, wp.vec3, dev)
        v_opacities = buffer("v_opacities", n, float, dev)
        launch_rows(
            _projection.project_backward, n,
            inputs=[
                Rows(inp["means"]), Rows(inp["quats"]), Rows(inp["scales"]), Rows(inp["opacities"]), self.viewmat,
                self.intr, s.width, s.height, s.eps2d, int(s.antialiased), Rows(self.radii), Rows(self.normals),
                Rows(g.means2d), Rows(g.conics), Rows(g.depths), Rows(g.opac_eff), Rows(v_normals),
                int(self.with_normals or shaded),
            ],
            outputs=[Rows(v_means), Rows(v_quats), Rows(v_scales), Rows(v_opacities)], device=dev,
        )  # fmt: skip
        return v_quats, v_scales, v_opacities


def rasterize(
    means: wp.array,
    quats: wp.array,
    scales: wp.array,
    opacities: wp.array,
    colors_or_sh: wp.array,
    viewmat,
    K,
    width: int,
    height: int,
    *,
    sh_degree: int | None = None,
    extra: wp.array | None = None,
    background: wp.array | None = None,
    normals: bool = False,
    near_plane: float = 0.01,
    far_plane: float = 1e10,
    eps2d: float = _projection.EPS2D_3DGS,
    antialiased: bool = False,
    tile_size: int | None = None,
    shade=None,
    options: KernelOptions | None = None,
) -> Rasterization:
    """Render N Gaussians into a ``height x width`` image.

    Arrays (all on one Warp device): means [N] vec3, quats [N] vec4 (wxyz), scales [N] vec3 (activated),
    opacities [N] float (activated), colors_or_sh: [N] vec3 colours, or [N, K] vec3 SH coefficients with
    ``sh_degree`` the active degree. ``extra`` [N, C] float channels blended like colour (no background).
    ``background``: None (black), [1] vec3, or [H, W] vec3. ``normals=True`` also blends the shortest-axis
    normal (3 channels, before the user's extras). ``viewmat`` 4x4 world-to-camera (OpenCV), ``K`` 3x3.
    ``shade(r)``, if given, maps the evaluated colours to the colours that get blended (see
    ``Rasterization.backward``'s ``shade_adjoint``). ``tile_size``: None = :func:`default_tile_size`; on
    CUDA its square must be a multiple of 32 (the adjoint is warp-uniform per tile). ``options``: the kernels'
    :class:`~warpgs.kernels.options.KernelOptions` (None: the defaults), kept for the adjoint.
    """
    init_warp()
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    device = means.device
    tile_size = default_tile_size(device) if tile_size is None else int(tile_size)
    if tile_size <= 0 or (device.is_cuda and (tile_size * tile_size) % 32 != 0):
        raise ValueError(f"tile_size {tile_size}: must be positive, and on CUDA its square a multiple of 32")
    options = DEFAULT_OPTIONS if options is None else options
    if not isinstance(options, KernelOptions):
        raise TypeError(f"options must be a KernelOptions, got {type(options).__name__}")
    settings = RasterSettings(int(width), int(height), float(near_plane), float(far_plane), float(eps2d),
                              bool(antialiased), int(tile_size))  # fmt: skip
    r = Rasterization(
        dict(means=means, quats=quats, scales=scales, opacities=opacities, colors_or_sh=colors_or_sh, extra=extra,
             background=background),
        settings, device, options,
    )  # fmt: skip
    r.viewmat, r.intr, r.campos = _camera_constants(np.asarray(viewmat, dtype=np.float32).reshape(4, 4), K)
    r.sh_degree = None if sh_degree is None and colors_or_sh.ndim == 1 else int(sh_degree or 0)
    if r.sh_degree is not None and colors_or_sh.ndim != 2:
        raise ValueError("SH coefficients must be an [N, K] array of vec3 when sh_degree is given")
    if r.sh_degree is not None and _sh.num_sh_coeffs(r.sh_degree) > colors_or_sh.shape[1]:
        raise ValueError(f"sh_degree {r.sh_degree} needs {_sh.num_sh_coeffs(r.sh_degree)} coefficients, "
                         f"got {colors_or_sh.shape[1]}")  # fmt: skip

    tok = profiling.begin(device)
    tile_rect, tiles_touched = r._project()
    r._evaluate_colors(shade)
    r._pack_extras(normals)
    r._set_background()
    profiling.end(tok, "projection_sh")
    tok = profiling.begin(device)
    r._bin(tile_rect, tiles_touched)
    profiling.end(tok, "binning_sort")
    tok = profiling.begin(device)
    r._blend_forward()
    profiling.end(tok, "blend_forward")
    return r


def pack_blend_geometry(r: "Rasterization", sigma_cuts: wp.array | None = None) -> wp.array:
    """The blend's per-entry geometry rows in list order (``kernels.blend.pack_geometry``), read when no
    shared-memory batch stages the entries (``r.batch == 0``: CPU); else a stand-in the kernels do not read.
    ``sigma_cuts`` replaces ``r.sigma_cuts`` (tests)."""
    if r.batch > 0:
        return placeholder("blend_geometry", 1, _blend.geometry_row, r.device)
    count = r.binning.count
    geometry = capacity_buffer("blend_geometry", max(count, 1), _blend.geometry_row, r.device)
    launch_rows(_blend.pack_geometry, count,
                inputs=[Rows(r.binning.id_storage), r.means2d, r.conics, r.opac_eff,
                        r.sigma_cuts if sigma_cuts is None else sigma_cuts],
                outputs=[Rows(geometry)], device=r.device, memory_bound=True)  # fmt: skip
    return geometry


def accumulate_densify_stats(means2d_color: wp.array, r: Rasterization, grad2d_sum: wp.array,
                             visible_count: wp.array, max_radius: wp.array, ndc_units: bool = True):  # fmt: skip
    """For every Gaussian visible in this view: add the norm of its colour-only 2D-mean gradient
    (``RasterGradients.means2d_color``) to ``grad2d_sum``, count the view in ``visible_count`` and keep the
    largest screen radius in ``max_radius``. With ``ndc_units`` the pixel gradient is scaled by (W/2, H/2), the
    units of the reference implementation's 0.0002 threshold."""
    s = r.settings
    scale = wp.vec2(0.5 * s.width, 0.5 * s.height) if ndc_units else wp.vec2(1.0, 1.0)
    n = r.radii.shape[0]
    if n > 0:
        launch(_blend.accumulate_grad2d_stats, dim=n, inputs=[means2d_color, r.radii, scale],
               outputs=[grad2d_sum, visible_count, max_radius], device=r.device)  # fmt: skip
