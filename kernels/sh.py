"""Spherical-harmonics colour, forward and adjoint.

Math (the real SH basis of 3DGS, degrees 0..3)::

    d     = (mean - campos) / |mean - campos|           (view direction, world space)
    raw   = sum_{k < (deg+1)^2} sh[k] * Y_k(d) + 0.5
    color = max(raw, 0)                                  (per channel)

Only the bands up to the *active* degree are evaluated: a degree-0 scene pays for one coefficient.

Adjoint: ``v_sh[k] = Y_k(d) * v_color`` (zero where the channel was clamped: where the forward's colour is 0)
and the direction gradient ``v_d = sum_k (sh[k] . v_color) dY_k/dd``, taken through the normalisation
``v_mean = (v_d - (v_d . d) d) / |mean - campos|``. Culled Gaussians (``radii == 0``) get no gradient.

Layout: ``sh`` is an ``(N, K)`` array of ``vec3`` (K >= (deg+1)^2; unused coefficients get zero gradient).
"""

import warp as wp

SH_C0 = wp.constant(0.28209479177387814)
SH_C1 = wp.constant(0.4886025119029199)
SH_C2_0 = wp.constant(1.0925484305920792)
SH_C2_1 = wp.constant(-1.0925484305920792)
SH_C2_2 = wp.constant(0.31539156525252005)
SH_C2_3 = wp.constant(-1.0925484305920792)
SH_C2_4 = wp.constant(0.5462742152960396)
SH_C3_0 = wp.constant(-0.5900435899266435)
SH_C3_1 = wp.constant(2.890611442640554)
SH_C3_2 = wp.constant(-0.4570457994644658)
SH_C3_3 = wp.constant(0.3731763325901154)
SH_C3_4 = wp.constant(-0.4570457994644658)
SH_C3_5 = wp.constant(1.445305721320277)
SH_C3_6 = wp.constant(-0.5900435899266435)


MAX_COEFFS = 16  # degree 3


def num_sh_coeffs(degree: int) -> int:
    return (degree + 1) * (degree + 1)


@wp.func
def _sh_raw(sh: wp.array2d(dtype=wp.vec3), i: int, degree: int, d: wp.vec3):
    x = d[0]
    y = d[1]
    z = d[2]
    c = SH_C0 * sh[i, 0]
    if degree >= 1:
        c += -SH_C1 * y * sh[i, 1] + SH_C1 * z * sh[i, 2] - SH_C1 * x * sh[i, 3]
    if degree >= 2:
        xx = x * x
        yy = y * y
        zz = z * z
        c += SH_C2_0 * x * y * sh[i, 4]
        c += SH_C2_1 * y * z * sh[i, 5]
        c += SH_C2_2 * (2.0 * zz - xx - yy) * sh[i, 6]
        c += SH_C2_3 * x * z * sh[i, 7]
        c += SH_C2_4 * (xx - yy) * sh[i, 8]
        if degree >= 3:
            c += SH_C3_0 * y * (3.0 * xx - yy) * sh[i, 9]
            c += SH_C3_1 * x * y * z * sh[i, 10]
            c += SH_C3_2 * y * (4.0 * zz - xx - yy) * sh[i, 11]
            c += SH_C3_3 * z * (2.0 * zz - 3.0 * xx - 3.0 * yy) * sh[i, 12]
            c += SH_C3_4 * x * (4.0 * zz - xx - yy) * sh[i, 13]
            c += SH_C3_5 * z * (xx - yy) * sh[i, 14]
            c += SH_C3_6 * x * (xx - 3.0 * yy) * sh[i, 15]
    return c + wp.vec3(0.5)


@wp.kernel(enable_backward=False)
def sh_forward(
    means: wp.array(dtype=wp.vec3),
    sh: wp.array2d(dtype=wp.vec3),
    degree: int,
    campos: wp.vec3,
    radii: wp.array(dtype=wp.vec2i),
    colors: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    if radii[i][0] == 0:
        colors[i] = wp.vec3(0.0)
        return
    d = wp.normalize(means[i] - campos)
    c = _sh_raw(sh, i, degree, d)
    colors[i] = wp.vec3(wp.max(c[0], 0.0), wp.max(c[1], 0.0), wp.max(c[2], 0.0))


@wp.func
def _sh_basis(k: int, x: float, y: float, z: float):
    """``Y_k(d)`` for ``d = (x, y, z)``: the factor of ``sh[k]`` in :func:`_sh_raw` (the same expressions, so
    the adjoint's ``Y_k v_color`` has the bits the explicit form would)."""
    xx = x * x
    yy = y * y
    zz = z * z
    b = SH_C0
    if k == 1:
        b = -SH_C1 * y
    elif k == 2:
        b = SH_C1 * z
    elif k == 3:
        b = -SH_C1 * x
    elif k == 4:
        b = SH_C2_0 * x * y
    elif k == 5:
        b = SH_C2_1 * y * z
    elif k == 6:
        b = SH_C2_2 * (2.0 * zz - xx - yy)
    elif k == 7:
        b = SH_C2_3 * x * z
    elif k == 8:
        b = SH_C2_4 * (xx - yy)
    elif k == 9:
        b = SH_C3_0 * y * (3.0 * xx - yy)
    elif k == 10:
        b = SH_C3_1 * x * y * z
    elif k == 11:
        b = SH_C3_2 * y * (4.0 * zz - xx - yy)
    elif k == 12:
        b = SH_C3_3 * z * (2.0 * zz - 3.0 * xx - 3.0 * yy)
    elif k == 13:
        b = SH_C3_4 * x * (4.0 * zz - xx - yy)
    elif k == 14:
        b = SH_C3_5 * z * (xx - yy)
    elif k == 15:
        b = SH_C3_6 * x * (xx - 3.0 * yy)
    return b


@wp.func
def _sh_mean_grad(sh: wp.array2d(dtype=wp.vec3), i: int, degree: int, d: wp.vec3, dist: float, g: wp.vec3):
    """The mean's gradient: ``v_d = sum_k (sh[i, k] . g) dY_k/dd`` taken through the normalisation
    ``d = delta / dist``."""
    x = d[0]
    y = d[1]
    z = d[2]
    v_d = wp.vec3(0.0)
    if degree >= 1:
        v_d += SH_C1 * wp.vec3(-wp.dot(sh[i, 3], g), -wp.dot(sh[i, 1], g), wp.dot(sh[i, 2], g))
    if degree >= 2:
        xx = x * x
        yy = y * y
        zz = z * z
        s4 = SH_C2_0 * wp.dot(sh[i, 4], g)
        s5 = SH_C2_1 * wp.dot(sh[i, 5], g)
        s6 = SH_C2_2 * wp.dot(sh[i, 6], g)
        s7 = SH_C2_3 * wp.dot(sh[i, 7], g)
        s8 = SH_C2_4 * wp.dot(sh[i, 8], g)
        v_d += s4 * wp.vec3(y, x, 0.0)
        v_d += s5 * wp.vec3(0.0, z, y)
        v_d += s6 * wp.vec3(-2.0 * x, -2.0 * y, 4.0 * z)
        v_d += s7 * wp.vec3(z, 0.0, x)
        v_d += s8 * wp.vec3(2.0 * x, -2.0 * y, 0.0)
        if degree >= 3:
            t9 = SH_C3_0 * wp.dot(sh[i, 9], g)
            t10 = SH_C3_1 * wp.dot(sh[i, 10], g)
            t11 = SH_C3_2 * wp.dot(sh[i, 11], g)
            t12 = SH_C3_3 * wp.dot(sh[i, 12], g)
            t13 = SH_C3_4 * wp.dot(sh[i, 13], g)
            t14 = SH_C3_5 * wp.dot(sh[i, 14], g)
            t15 = SH_C3_6 * wp.dot(sh[i, 15], g)
            v_d += t9 * wp.vec3(6.0 * x * y, 3.0 * xx - 3.0 * yy, 0.0)
            v_d += t10 * wp.vec3(y * z, x * z, x * y)
            v_d += t11 * wp.vec3(-2.0 * x * y, 4.0 * zz - xx - 3.0 * yy, 8.0 * y * z)
            v_d += t12 * wp.vec3(-6.0 * x * z, -6.0 * y * z, 6.0 * zz - 3.0 * xx - 3.0 * yy)
            v_d += t13 * wp.vec3(4.0 * zz - 3.0 * xx - yy, -2.0 * x * y, 8.0 * x * z)
            v_d += t14 * wp.vec3(2.0 * x * z, -2.0 * y * z, xx - yy)
            v_d += t15 * wp.vec3(3.0 * xx - 3.0 * yy, -6.0 * x * y, 0.0)
    return (v_d - wp.dot(v_d, d) * d) / dist


@wp.func
def _passed_color_grad(colors: wp.array(dtype=wp.vec3), v_colors: wp.array(dtype=wp.vec3), i: int):
    """``v_color`` where the channel was not clamped: max(raw, 0) passes the gradient only where raw > 0, i.e.
    where the forward's colour is > 0 (read from it instead of evaluating the SH again)."""
    g = v_colors[i]
    c = colors[i]
    return wp.vec3(wp.where(c[0] > 0.0, g[0], 0.0), wp.where(c[1] > 0.0, g[1], 0.0), wp.where(c[2] > 0.0, g[2], 0.0))


@wp.kernel(enable_backward=False)
def sh_backward(
    means: wp.array(dtype=wp.vec3),
    sh: wp.array2d(dtype=wp.vec3),
    degree: int,
    campos: wp.vec3,
    radii: wp.array(dtype=wp.vec2i),
    colors: wp.array(dtype=wp.vec3),  # sh_forward's output: its zeros are the clamped channels
    v_colors: wp.array(dtype=wp.vec3),
    # outputs (overwritten, one writer per Gaussian; v_sh's rows whole, zeros past the degree and where culled)
    v_sh: wp.array2d(dtype=wp.vec3),
    v_means: wp.array(dtype=wp.vec3),
):
    """One thread per Gaussian (CPU). CUDA runs :func:`sh_backward_coefficients` + :func:`sh_backward_direction`
    instead: a thread's 16 coefficients are 192 contiguous bytes, so a warp's writes here touch 32 lines at
    once."""
    i = wp.tid()
    K = v_sh.shape[1]
    if radii[i][0] == 0:
        for k in range(K):
            v_sh[i, k] = wp.vec3(0.0)
        return
    delta = means[i] - campos
    dist = wp.length(delta)
    d = delta / dist
    g = _passed_color_grad(colors, v_colors, i)
    used = (degree + 1) * (degree + 1)
    for k in range(MAX_COEFFS):  # constant bounds: unrolled, so each _sh_basis(k) folds to its one expression
        if k < K:
            if k < used:
                v_sh[i, k] = _sh_basis(k, d[0], d[1], d[2]) * g
            else:
                v_sh[i, k] = wp.vec3(0.0)
    v_means[i] = v_means[i] + _sh_mean_grad(sh, i, degree, d, dist, g)


@wp.kernel(enable_backward=False)
def sh_backward_coefficients(
    means: wp.array(dtype=wp.vec3),
    degree: int,
    campos: wp.vec3,
    radii: wp.array(dtype=wp.vec2i),
    colors: wp.array(dtype=wp.vec3),
    v_colors: wp.array(dtype=wp.vec3),
    v_sh: wp.array2d(dtype=wp.vec3),  # output, every element written
):
    """dim = N * K: thread ``t`` writes ``v_sh[t // K, t % K]``, so consecutive threads write consecutive
    coefficients (CUDA; the same values as :func:`sh_backward`)."""
    t = wp.tid()
    K = v_sh.shape[1]
    i = t // K
    k = t - i * K
    if radii[i][0] == 0 or k >= (degree + 1) * (degree + 1):
        v_sh[i, k] = wp.vec3(0.0)
        return
    delta = means[i] - campos
    d = delta / wp.length(delta)
    v_sh[i, k] = _sh_basis(k, d[0], d[1], d[2]) * _passed_color_grad(colors, v_colors, i)


@wp.kernel(enable_backward=False)
def sh_backward_direction(
    means: wp.array(dtype=wp.vec3),
    sh: wp.array2d(dtype=wp.vec3),
    degree: int,
    campos: wp.vec3,
    radii: wp.array(dtype=wp.vec2i),
    colors: wp.array(dtype=wp.vec3),
    v_colors: wp.array(dtype=wp.vec3),
    v_means: wp.array(dtype=wp.vec3),  # added to
):
    """The direction part of :func:`sh_backward` alone (CUDA, after :func:`sh_backward_coefficients`)."""
    i = wp.tid()
    if radii[i][0] == 0:
        return
    delta = means[i] - campos
    dist = wp.length(delta)
    d = delta / dist
    v_means[i] = v_means[i] + _sh_mean_grad(sh, i, degree, d, dist, _passed_color_grad(colors, v_colors, i))
