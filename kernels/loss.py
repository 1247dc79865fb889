"""Fused image loss ``L = (1 - lam) L1 + lam (1 - SSIM)``, forward and adjoint, on [H, W] vec3 images.

Conventions (those of the 3DGS reference ``utils/loss_utils.py``): ``x`` is the render, ``y`` the constant
target, both float32 ``wp.array2d(dtype=wp.vec3)`` indexed ``[row i, col j]``; the three channels are
independent (``groups=3``). ``N = 3 H W``.

    L1   = (1/N) sum_{p,c} |x - y|
    SSIM = (1/N) sum_{p,c} S(p, c)

**Window.** ``g_k = exp(-k^2 / (2 sigma^2)) / sum_k' exp(-k'^2 / (2 sigma^2))``, ``k = -r..r`` (r = 5,
sigma = 1.5), ``G = g g^T``, applied as a *correlation with zero padding*:
``(G*f)(i, j) = sum_{|a|,|b| <= r} g_a g_b f(i+a, j+b)`` where samples outside the image are 0 and the sum is
**not** renormalised (exactly ``F.conv2d(f, G, padding=r, groups=3)``). It is separable: a horizontal pass then
a vertical pass, each zero-padded (rows outside the image filter to 0, so the two passes equal the 2D sum).

**Forward**, per pixel and channel, with the five filtered moments::

    mx = G*x,  my = G*y,  exx = G*(x^2),  eyy = G*(y^2),  exy = G*(x y)
    sxx = exx - mx^2,  syy = eyy - my^2,  sxy = exy - mx my
    A1 = 2 mx my + C1,  A2 = 2 sxy + C2,  B1 = mx^2 + my^2 + C1,  B2 = sxx + syy + C2,  D = B1 B2
    S  = A1 A2 / D                                           C1 = 0.01^2, C2 = 0.03^2

**Adjoint.** Take ``(mx, exx, exy)`` as the independent per-pixel variables (``my``, ``eyy`` are constants of
the target). From ``dA1/dmx = 2 my``, ``dA2/dmx = -2 my``, ``dB1/dmx = 2 mx``, ``dB2/dmx = -2 mx``,
``dB2/dexx = 1``, ``dA2/dexy = 2``::

    dS/dmx  = 2 [my (A2 - A1) - mx S (B2 - B1)] / D
    dS/dexx = -S / B2
    dS/dexy = 2 A1 / D

Each filtered moment is linear in the image: ``mx(p) = sum_q G(p - q) x(q)`` over in-image ``p, q``. Its
adjoint is ``sum_p G(p - q) u(p)`` over in-image ``p`` = the *same* zero-padded correlation of ``u`` (``G`` is
symmetric), so with ``U = G*(dS/dmx)``, ``V = G*(dS/dexx)``, ``W = G*(dS/dexy)`` (same separable passes) and
``d(x^2)/dx = 2x``, ``d(xy)/dx = y``::

    dL/dx = (1 - lam)/N sgn(x - y)  -  lam/N [U + 2 x V + y W]          (sgn(0) = 0, as autograd of |.|)

**Kernels** (launch order; ``hbuf`` [5, H, W] vec3 is reused for the backward's horizontal pass):

1. :func:`ssim_forward_h` ``dim=(H, W)``: horizontal pass of x, y, x^2, y^2, xy -> ``hbuf[0..4]``.
2. :func:`ssim_forward_v` ``dim=(ceil(H/R), Wp)``: vertical pass, the SSIM map and, if ``want_grad``, the
   three per-pixel partials -> ``coef[0..2]``; each thread owns ``R`` rows of one column, sums its ``|x - y|``
   and ``S`` (float32), the sums are added across the warp's lanes (``warp_lanes``), and the lane leader adds
   them to row ``slot + (strip + column // 32) % spread`` of ``sums`` (float64) with one ``atomic_add`` each. CPU:
   ``R = ROWS_PER_THREAD``, ``Wp = W``, ``spread = 1`` (lane sums are the identity, every thread a leader;
   ``atomic_add`` is a plain add, correct because a CPU launch runs serially on one thread and concurrent
   launches add to different slots). CUDA: ``R = CUDA_ROWS_PER_THREAD`` (enough threads to hide the loads'
   latency; 16 rows per thread leave too few threads for an 800x800 image), ``Wp`` = W rounded up to 32 (a warp
   never spans two strips, and every lane exists for the shuffles; the padding lanes add zeros),
   ``spread = CUDA_SUM_SLOTS`` rows of ``sums``, so the leaders' atomics do not queue on two addresses.
3. :func:`loss_finalize` ``dim=1``: ``values = (L, L1, SSIM)`` (float32) from ``sums`` (slots added in order).
4. :func:`filter_h` ``dim=(H, W)``: horizontal pass of ``coef``'s 3 planes -> ``hbuf[0..2]``.
5. :func:`ssim_backward_v` ``dim=(H, W)``: vertical pass and the combination above -> ``grad`` [H, W] vec3.

``sums`` must be zeroed before step 2. Every pass writes only the rows its threads own and reads the previous
pass's output anywhere, so on CPU each pass may run as bands of rows on several threads (``row0`` /
``strip0`` offset a launch's rows; one ``slot`` per band), the passes one after another. Host-side
orchestration and buffer reuse: ``warpgs.losses``.
"""

import numpy as np
import warp as wp

from .warp_lanes import lane_leader, lane_sum

SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2
WINDOW_SIZE = 11
WINDOW_SIGMA = 1.5
ROWS_PER_THREAD = 16  # CPU (and the CPU bands' unit)
CUDA_ROWS_PER_THREAD = 1
CUDA_SUM_SLOTS = 32


def gaussian_taps(window_size: int = WINDOW_SIZE, sigma: float = WINDOW_SIGMA) -> np.ndarray:
    """Normalised 1D Gaussian taps ``g_k``, ``k = -r..r`` (float64; the 2D window is ``outer(g, g)``)."""
    r = window_size // 2
    k = np.arange(window_size, dtype=np.float64) - r
    g = np.exp(-(k**2) / (2.0 * sigma**2))
    return g / g.sum()


@wp.func
def _sgn(d: float):
    if d > 0.0:
        return 1.0
    if d < 0.0:
        return -1.0
    return 0.0


@wp.func
def _ssim_terms(mx: float, my: float, exx: float, eyy: float, exy: float, C1: float, C2: float):
    """(S, dS/dmx, dS/dexx, dS/dexy) for one pixel and channel."""
    sxx = exx - mx * mx
    syy = eyy - my * my
    sxy = exy - mx * my
    a1 = 2.0 * mx * my + C1
    a2 = 2.0 * sxy + C2
    b1 = mx * mx + my * my + C1
    b2 = sxx + syy + C2
    d = b1 * b2
    s = a1 * a2 / d
    ds_dmx = 2.0 * (my * (a2 - a1) - mx * s * (b2 - b1)) / d
    ds_dexx = -s / b2
    ds_dexy = 2.0 * a1 / d
    return wp.vec4(s, ds_dmx, ds_dexx, ds_dexy)


@wp.kernel(enable_backward=False)
def ssim_forward_h(
    x: wp.array2d(dtype=wp.vec3),
    y: wp.array2d(dtype=wp.vec3),
    taps: wp.array(dtype=float),  # [2r + 1]
    radius: int,
    width: int,
    row0: int,  # first image row of this launch (CPU threads take bands of rows)
    hbuf: wp.array3d(dtype=wp.vec3),  # out [5, H, W]: x, y, x^2, y^2, xy filtered along rows
):
    i, j = wp.tid()
    i += row0
    mx = wp.vec3(0.0)
    my = wp.vec3(0.0)
    mxx = wp.vec3(0.0)
    myy = wp.vec3(0.0)
    mxy = wp.vec3(0.0)
    for k in range(-radius, radius + 1):
        jj = j + k
        if jj >= 0 and jj < width:
            w = taps[k + radius]
            a = x[i, jj]
            b = y[i, jj]
            mx += w * a
            my += w * b
            mxx += w * wp.cw_mul(a, a)
            myy += w * wp.cw_mul(b, b)
            mxy += w * wp.cw_mul(a, b)
    hbuf[0, i, j] = mx
    hbuf[1, i, j] = my
    hbuf[2, i, j] = mxx
    hbuf[3, i, j] = myy
    hbuf[4, i, j] = mxy


@wp.kernel(enable_backward=False)
def ssim_forward_v(
    hbuf: wp.array3d(dtype=wp.vec3),  # [5, H, W] from ssim_forward_h
    x: wp.array2d(dtype=wp.vec3),
    y: wp.array2d(dtype=wp.vec3),
    taps: wp.array(dtype=float),
    radius: int,
    height: int,
    rows_per_thread: int,
    C1: float,
    C2: float,
    want_grad: int,
    width: int,  # columns of the image (the launch may have more: padding lanes)
    strip0: int,  # first strip (of rows_per_thread rows) of this launch
    slot: int,  # the first row of ``sums`` this launch adds to
    spread: int,  # ... and how many rows from there its warps take turns on
    coef: wp.array3d(dtype=wp.vec3),  # out [3, H, W]: dS/dmx, dS/dexx, dS/dexy (written if want_grad)
    sums: wp.array2d(dtype=wp.float64),  # in/out [slots, 2]: += sum |x - y|, += sum S
):
    s, j = wp.tid()
    s += strip0
    i0 = s * rows_per_thread
    i1 = wp.min(i0 + rows_per_thread, height)
    if j >= width:
        i1 = i0  # a padding lane: no pixels, zeros into the lane sums
    l1_sum = float(0.0)
    s_sum = float(0.0)
    for i in range(i0, i1):
        mx = wp.vec3(0.0)
        my = wp.vec3(0.0)
        exx = wp.vec3(0.0)
        eyy = wp.vec3(0.0)
        exy = wp.vec3(0.0)
        for k in range(-radius, radius + 1):
            ii = i + k
            if ii >= 0 and ii < height:
                w = taps[k + radius]
                mx += w * hbuf[0, ii, j]
                my += w * hbuf[1, ii, j]
                exx += w * hbuf[2, ii, j]
                eyy += w * hbuf[3, ii, j]
                exy += w * hbuf[4, ii, j]
        d_mx = wp.vec3(0.0)
        d_exx = wp.vec3(0.0)
        d_exy = wp.vec3(0.0)
        for c in range(3):
            t = _ssim_terms(mx[c], my[c], exx[c], eyy[c], exy[c], C1, C2)
            s_sum += t[0]
            d_mx[c] = t[1]
            d_exx[c] = t[2]
            d_exy[c] = t[3]
        if want_grad != 0:
            coef[0, i, j] = d_mx
            coef[1, i, j] = d_exx
            coef[2, i, j] = d_exy
        diff = x[i, j] - y[i, j]
        l1_sum += wp.abs(diff[0]) + wp.abs(diff[1]) + wp.abs(diff[2])
    l1_sum = lane_sum(l1_sum)  # (every lane reaches this: no early return above)
    s_sum = lane_sum(s_sum)
    if lane_leader() != 0:
        row = slot + (s + j // 32) % spread  # warp-uniform on CUDA (a warp is 32 columns of one strip)
        wp.atomic_add(sums, row, 0, wp.float64(l1_sum))
        wp.atomic_add(sums, row, 1, wp.float64(s_sum))


@wp.kernel(enable_backward=False)
def loss_finalize(
    sums: wp.array2d(dtype=wp.float64),  # [slots, 2]: sum |x - y|, sum S (added up in slot order)
    inv_n: wp.float64,  # 1 / (3 H W)
    lam: wp.float64,
    values: wp.array(dtype=float),  # out [3]: L, L1, SSIM
):
    l1_sum = wp.float64(0.0)
    s_sum = wp.float64(0.0)
    for t in range(sums.shape[0]):
        l1_sum += sums[t, 0]
        s_sum += sums[t, 1]
    l1 = l1_sum * inv_n
    ssim = s_sum * inv_n
    values[0] = float((wp.float64(1.0) - lam) * l1 + lam * (wp.float64(1.0) - ssim))
    values[1] = float(l1)
    values[2] = float(ssim)


@wp.kernel(enable_backward=False)
def filter_h(
    src: wp.array3d(dtype=wp.vec3),  # [K, H, W] (planes 0..K-1 of a possibly larger array)
    taps: wp.array(dtype=float),
    radius: int,
    width: int,
    planes: int,  # K
    row0: int,
    dst: wp.array3d(dtype=wp.vec3),  # out [>= K, H, W]
):
    i, j = wp.tid()
    i += row0
    for q in range(planes):
        acc = wp.vec3(0.0)
        for k in range(-radius, radius + 1):
            jj = j + k
            if jj >= 0 and jj < width:
                acc += taps[k + radius] * src[q, i, jj]
        dst[q, i, j] = acc


@wp.kernel(enable_backward=False)
def ssim_backward_v(
    hb: wp.array3d(dtype=wp.vec3),  # [>= 3, H, W]: coef filtered along rows (filter_h)
    x: wp.array2d(dtype=wp.vec3),
    y: wp.array2d(dtype=wp.vec3),
    taps: wp.array(dtype=float),
    radius: int,
    height: int,
    l1_scale: float,  # (1 - lam) / N
    ssim_scale: float,  # -lam / N
    row0: int,
    grad: wp.array2d(dtype=wp.vec3),  # out [H, W]: dL/dx
):
    i, j = wp.tid()
    i += row0
    u = wp.vec3(0.0)
    v = wp.vec3(0.0)
    w_ = wp.vec3(0.0)
    for k in range(-radius, radius + 1):
        ii = i + k
        if ii >= 0 and ii < height:
            w = taps[k + radius]
            u += w * hb[0, ii, j]
            v += w * hb[1, ii, j]
            w_ += w * hb[2, ii, j]
    xv = x[i, j]
    yv = y[i, j]
    d = xv - yv
    sg = wp.vec3(_sgn(d[0]), _sgn(d[1]), _sgn(d[2]))
    grad[i, j] = l1_scale * sg + ssim_scale * (u + 2.0 * wp.cw_mul(xv, v) + wp.cw_mul(yv, w_))
