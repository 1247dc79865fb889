"""Image losses on Warp arrays (no torch): the fused ``(1 - lam) L1 + lam (1 - SSIM)`` of the 3DGS reference
and PSNR. The math and the kernels are in :mod:`warpgs.kernels.loss`.

``image_loss(x, y)`` keeps one :class:`ImageLoss` (its scratch buffers) per ``(H, W, device)``, so a training
loop allocates nothing after the first call of each image size. The returned gradient (and, with
``sync=False``, the values array) *is* such a buffer: it is overwritten by the next call of the same size
unless ``grad_out`` is given.
"""

from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np
import warp as wp

from ._warp import init_warp
from . import profiling
from .cpu_parallel import cpu_threads, run_bands
from .kernels import loss as _loss
from .kernels.reuse import empty, launch

DEFAULT_LAMBDA = 0.2
# [ours] CPU: the passes split into bands of rows from this many pixels per thread (a pass costs ~0.4 us per
# pixel, a thread hand-off tens of us)
MIN_PIXELS_PER_THREAD = 1024

VALUE_NAMES = ("loss", "l1", "ssim")


def forward_v_layout(width: int, cuda: bool) -> tuple[int, int, int]:
    """``ssim_forward_v``'s launch layout (kernels/loss.py): (rows per thread, launch columns, rows of ``sums``
    per launch)."""
    if cuda:
        return _loss.CUDA_ROWS_PER_THREAD, -(-width // 32) * 32, _loss.CUDA_SUM_SLOTS
    return _loss.ROWS_PER_THREAD, width, 1


class ImageLoss:
    """Fused L1 + SSIM loss (forward and gradient) for ``height x width`` vec3 images on one device.

    Scratch (allocated once): ``hbuf`` [5, H, W] vec3 (row-filtered moments, reused by the backward's row
    pass), ``coef`` [3, H, W] vec3 (per-pixel SSIM partials), ``sums`` [bands * spread, 2] float64 (CUDA: one
    band, its warps' sums spread over ``CUDA_SUM_SLOTS`` rows), ``values`` [3]
    float32, ``grad`` [H, W] vec3. On CPU every pass runs as bands of whole ``ROWS_PER_THREAD``-row strips on
    ``cpu_threads()`` threads (one launch each; the next pass starts when all are done); the values' float64
    sums are added band by band, so they depend on the thread count only in their last bits, the gradient not at
    all.
    """

    def __init__(self, height: int, width: int, device=None, window_size: int = _loss.WINDOW_SIZE,
                 sigma: float = _loss.WINDOW_SIGMA):  # fmt: skip
        init_warp()
        if height <= 0 or width <= 0:
            raise ValueError(f"image size must be positive, got {width}x{height}")
        if window_size % 2 != 1:
            raise ValueError("window_size must be odd")
        self.height, self.width = int(height), int(width)
        self.device = wp.get_device(device)
        self.radius = window_size // 2
        self.taps = wp.array(_loss.gaussian_taps(window_size, sigma).astype(np.float32), dtype=float,
                             device=self.device)  # fmt: skip
        H, W = self.height, self.width
        self.hbuf = empty((5, H, W), wp.vec3, self.device)
        self.coef = empty((3, H, W), wp.vec3, self.device)
        cuda = self.device.is_cuda
        self.rows_per_thread, self.launch_width, self.spread = forward_v_layout(W, cuda)
        strip = self.rows_per_thread
        strips = (H + strip - 1) // strip
        bands = 1 if cuda else max(1, min(cpu_threads(), strips, H * W // MIN_PIXELS_PER_THREAD))
        cuts = [strips * t // bands for t in range(bands + 1)]
        # (first row, rows, first strip, strips) of each band
        self.bands = [(a * strip, min(b * strip, H) - a * strip, a, b - a) for a, b in zip(cuts, cuts[1:])]
        self.sums = wp.zeros((bands * self.spread, 2), dtype=wp.float64, device=self.device)
        self.values = wp.zeros(3, dtype=float, device=self.device)
        self.grad = empty((H, W), wp.vec3, self.device)

    def _check(self, a, name):
        if a.dtype != wp.vec3 or a.ndim != 2 or tuple(a.shape) != (self.height, self.width):
            raise ValueError(f"{name} must be a [{self.height}, {self.width}] vec3 array, got "
                             f"{a.ndim}D {a.dtype.__name__} {tuple(a.shape)}")  # fmt: skip
        if a.device != self.device:
            raise ValueError(f"{name} is on {a.device}, the loss on {self.device}")

    def __call__(self, x: wp.array, y: wp.array, lam: float = DEFAULT_LAMBDA, want_grad: bool = True,
                 grad_out: wp.array | None = None):  # fmt: skip
        """Launch the loss (and gradient). Returns ``(values, grad)``: ``values`` the [3] float32 device array
        ``(L, L1, SSIM)``, ``grad`` dL/dx [H, W] vec3 (``grad_out`` if given, else this object's buffer), or
        None when ``want_grad`` is false. Nothing is synchronised."""
        self._check(x, "x")
        self._check(y, "y")
        H, W, r, dev = self.height, self.width, self.radius, self.device
        n = 3 * H * W
        lam = float(lam)
        self.sums.zero_()
        rows, spread = self.rows_per_thread, self.spread
        self._bands(lambda t, row0, n_rows, strip0, n_strips: launch(
            _loss.ssim_forward_h, dim=(n_rows, W), inputs=[x, y, self.taps, r, W, row0], outputs=[self.hbuf],
            device=dev))  # fmt: skip
        self._bands(lambda t, row0, n_rows, strip0, n_strips: launch(
            _loss.ssim_forward_v, dim=(n_strips, self.launch_width),
            inputs=[self.hbuf, x, y, self.taps, r, H, rows, _loss.SSIM_C1, _loss.SSIM_C2, int(want_grad), W, strip0,
                    t * spread, spread],
            outputs=[self.coef, self.sums], device=dev))  # fmt: skip
        launch(_loss.loss_finalize, dim=1, inputs=[self.sums, 1.0 / n, lam], outputs=[self.values],
               device=dev)  # fmt: skip
        if not want_grad:
            return self.values, None
        if grad_out is not None:
            self._check(grad_out, "grad_out")
        grad = self.grad if grad_out is None else grad_out
        self._bands(lambda t, row0, n_rows, strip0, n_strips: launch(
            _loss.filter_h, dim=(n_rows, W), inputs=[self.coef, self.taps, r, W, 3, row0], outputs=[self.hbuf],
            device=dev))  # fmt: skip
        self._bands(lambda t, row0, n_rows, strip0, n_strips: launch(
            _loss.ssim_backward_v, dim=(n_rows, W),
            inputs=[self.hbuf, x, y, self.taps, r, H, (1.0 - lam) / n, -lam / n, row0], outputs=[grad],
            device=dev))  # fmt: skip
        return self.values, grad

    def _bands(self, launch_band):
        """``launch_band(t, first row, rows, first strip, strips)`` for every band ``t``, on one CPU thread each;
        returns when all are done (the next pass reads their rows)."""
        run_bands(launch_band, self.bands)


_CACHE: OrderedDict = OrderedDict()
_CACHE_SIZE = 8


def get_image_loss(height: int, width: int, device) -> ImageLoss:
    """The cached :class:`ImageLoss` for ``(height, width, device)`` (least recently used of 8 evicted)."""
    key = (int(height), int(width), str(wp.get_device(device)))
    obj = _CACHE.get(key)
    if obj is None:
        obj = ImageLoss(height, width, device)
        _CACHE[key] = obj
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    else:
        _CACHE.move_to_end(key)
    return obj


def image_loss(x: wp.array, y: wp.array, lam: float = DEFAULT_LAMBDA, want_grad: bool = True, sync: bool = True,
               grad_out: wp.array | None = None):  # fmt: skip
    """``L = (1 - lam) L1 + lam (1 - SSIM)`` of render ``x`` against target ``y`` ([H, W] vec3, same device).

    Returns ``(values, grad)``. ``values``: with ``sync`` a dict ``{"loss", "l1", "ssim"}`` of floats (a device
    readback), else the [3] float32 device array ``(L, L1, SSIM)`` (a reused buffer). ``grad``: dL/dx [H, W]
    vec3 (a reused buffer unless ``grad_out``), None when ``want_grad`` is false."""
    if x.ndim != 2:
        raise ValueError("images must be [H, W] vec3 arrays")
    obj = get_image_loss(x.shape[0], x.shape[1], x.device)
    tok = profiling.begin(x.device)
    values, grad = obj(x, y, lam=lam, want_grad=want_grad, grad_out=grad_out)
    profiling.end(tok, "loss")
    if sync:
        v = values.numpy()
        values = {k: float(v[i]) for i, k in enumerate(VALUE_NAMES)}
    return values, grad


def _as_numpy(a) -> np.ndarray:
    if isinstance(a, wp.array):
        a = a.numpy()
    return np.asarray(a, dtype=np.float64)


def mse(x, y) -> float:
    """Mean squared error over all pixels and channels (Warp arrays or numpy, computed in float64)."""
    a, b = _as_numpy(x), _as_numpy(y)
    if a.shape != b.shape:
        raise ValueError(f"shape mismatch {a.shape} vs {b.shape}")
    return float(np.mean((a - b) ** 2))


def psnr(x, y) -> float:
    """PSNR of images in [0, 1]: ``20 log10(1 / sqrt(mse)) = -10 log10(mse)``; ``inf`` for identical images."""
    m = mse(x, y)
    return math.inf if m == 0.0 else -10.0 * math.log10(m)
