"""The ``--reflection auto`` decision's evidence on the device (forward only: it is measured, never trained
through). The decision (``warpgs/strategy.py``) compares a deferred render with the same render whose reflected
term ``R' E`` is replaced by view-independent explanations; these kernels reduce the full-size maps to the few
numbers it needs, so no map leaves the device. Sums are float64.

**DC adjoint sum** (:func:`add_dc`): ``acc[i] += g[i, 0]``, the SH DC gradient of Gaussian ``i`` of one plain
render's adjoint; over the fitting views these give each Gaussian's blend-weighted mean reflected colour.

**Normal-indexed fit** (:func:`normal_fit`): a coarse cube map ``G`` (``L`` texels a face) indexed by the
rendered normal ``N``, fitted to the reflected colour ``E`` by least squares weighted by ``w = R^2`` (``R`` the
strength map): where ``w > 1e-10``, ``num[t] += w E`` and ``den[t] += w`` at the texel ``t = (face L + row) L +
col`` of ``N`` (the face of its major axis, ties to x then y; ``col = floor(u L)``, ``row = floor(v L)``
clamped to the face, ``u, v`` as in :mod:`.envmap`; all in float64; a zero normal takes its face's first
texel). Atomic adds: the order of the sum is not fixed.

**Residuals** (:func:`residual_rows`): per image row ``y`` the sums over its pixels and channels of the squared
errors against the target ``T`` of

    0: F                      the deferred render
    1: F - R' E + B           its reflected term replaced by the blend of the Gaussians' mean reflected colours B
    2: F - R' E + R G(N)      ... by the normal-indexed map (G = 0 where |N| <= 1e-12)
    3: C                      the plain render (R = 0)

One thread a row, a fixed order: the sums are the same on every run.
"""

import warp as wp

from . import envmap as _envmap

_TINY_WEIGHT = wp.constant(wp.float64(1e-10))
_TINY_NORMAL_SQ = wp.constant(wp.float64(1e-24))  # |N| <= 1e-12


@wp.kernel(enable_backward=False)
def add_dc(g: wp.array2d(dtype=wp.vec3), acc: wp.array(dtype=wp.vec3d)):
    i = wp.tid()
    v = g[i, 0]
    acc[i] = acc[i] + wp.vec3d(wp.float64(v[0]), wp.float64(v[1]), wp.float64(v[2]))


@wp.func
def _d(v: wp.vec3):
    return wp.vec3d(wp.float64(v[0]), wp.float64(v[1]), wp.float64(v[2]))


@wp.func
def _texel(n: wp.vec3, L: int):
    """The texel index of direction ``n`` in a cube map of ``L`` texels a face (float64 face coordinates). The face
    and its axes are :mod:`.envmap`'s: float32 to float64 is exact, so its comparisons choose the same face, and
    the axes are 0 / +-1, so the dot products are the coordinates themselves."""
    d = _d(n)
    face = _envmap.face_coords(n)
    # the major axis's coordinate (indexing d by face // 2 would put the kernels in local memory)
    ma = wp.abs(wp.where(face < 2, d[0], wp.where(face < 4, d[1], d[2])))
    if not (ma > wp.float64(0.0)):  # a zero (or NaN) normal: the face's first texel
        return face * L * L
    u = wp.float64(0.5) * (wp.dot(d, _d(_envmap.face_s(face))) / ma + wp.float64(1.0))
    v = wp.float64(0.5) * (wp.dot(d, _d(_envmap.face_t(face))) / ma + wp.float64(1.0))
    col = wp.clamp(int(u * wp.float64(L)), 0, L - 1)
    row = wp.clamp(int(v * wp.float64(L)), 0, L - 1)
    return (face * L + row) * L + col


@wp.func
def _has_normal(n: wp.vec3):
    return wp.length_sq(_d(n)) > _TINY_NORMAL_SQ


@wp.kernel(enable_backward=False)
def normal_fit(
    reflection: wp.array2d(dtype=wp.vec3),  # [H, W] E
    extra: wp.array3d(dtype=float),  # [H, W, C] the splatted extra channels
    normal_ch: int,
    refl_ch: int,
    L: int,
    num: wp.array(dtype=wp.vec3d),  # [6 L L]
    den: wp.array(dtype=wp.float64),  # [6 L L]
):
    y, x = wp.tid()
    r = wp.float64(extra[y, x, refl_ch])
    w = r * r
    if not (w > _TINY_WEIGHT):
        return
    n = wp.vec3(extra[y, x, normal_ch], extra[y, x, normal_ch + 1], extra[y, x, normal_ch + 2])
    t = _texel(n, L)
    e = reflection[y, x]
    wp.atomic_add(num, t, wp.vec3d(w * wp.float64(e[0]), w * wp.float64(e[1]), w * wp.float64(e[2])))
    wp.atomic_add(den, t, w)


@wp.kernel(enable_backward=False)
def residual_rows(
    final: wp.array2d(dtype=wp.vec3),  # F
    reflection: wp.array2d(dtype=wp.vec3),  # E
    weight: wp.array2d(dtype=float),  # R'
    extra: wp.array3d(dtype=float),  # normal and strength R
    normal_ch: int,
    refl_ch: int,
    blended: wp.array2d(dtype=wp.vec3),  # B
    plain: wp.array2d(dtype=wp.vec3),  # C
    target: wp.array2d(dtype=wp.vec3),  # T
    by_normal: wp.array(dtype=wp.vec3d),  # G, [6 L L]
    L: int,
    out: wp.array2d(dtype=wp.float64),  # [H, 4]
):
    y = wp.tid()
    s0 = wp.float64(0.0)
    s1 = wp.float64(0.0)
    s2 = wp.float64(0.0)
    s3 = wp.float64(0.0)
    for x in range(final.shape[1]):
        t = _d(target[y, x])
        f = _d(final[y, x])
        reflected = wp.float64(weight[y, x]) * _d(reflection[y, x])
        n = wp.vec3(extra[y, x, normal_ch], extra[y, x, normal_ch + 1], extra[y, x, normal_ch + 2])
        g = wp.vec3d(wp.float64(0.0), wp.float64(0.0), wp.float64(0.0))
        if _has_normal(n):
            g = by_normal[_texel(n, L)]
        s0 += wp.length_sq(f - t)
        s1 += wp.length_sq(f - reflected + _d(blended[y, x]) - t)
        s2 += wp.length_sq(f - reflected + wp.float64(extra[y, x, refl_ch]) * g - t)
        s3 += wp.length_sq(_d(plain[y, x]) - t)
    out[y, 0] = s0
    out[y, 1] = s1
    out[y, 2] = s2
    out[y, 3] = s3
