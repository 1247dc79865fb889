"""Deferred reflection pass (per pixel) and its forward-shading variant (per Gaussian), forward and adjoint.

Per pixel (row i, col j), with the splatted base colour C, normal N and reflection strength R::

    d  = normalize(Rv^T ((j + 0.5 - cx) / fx, (i + 0.5 - cy) / fy, 1))     view ray, world space
    n  = N / sqrt(|N|^2 + eps^2)                                            (eps = 1e-6: smooth at N = 0)
    r  = d - 2 (d . n) n                                                    reflected ray
    R' = R + (1 - R) (1 - c)^5 clamp(R / k, 0, 1),   c = min(|d . n|, 1)     Fresnel (k > 0; k = 0: R' = R)
    C' = (1 - R') C + R' E(r)                                               E: the cube map (envmap.py)

R' is Schlick's approximation with the splatted strength as the reflectance at normal incidence: a dielectric
coat reflects a few per cent head-on and most of the light at grazing angles, which one strength per Gaussian
cannot show. The gate ``clamp(R / k)`` keeps surfaces without a reflection (R = 0) free of the grazing term;
k = ``ReflectionConfig.fresnel`` (docs/performance.md has its measurement).

Pixels no Gaussian covers (alpha == 0) are skipped exactly: C' = C (the background) and no gradient flows to
R, N or the env map there. Pixels with small R are *not* skipped: dC'/dR = E - C is what lets R grow.

C is the splatted colour with the background already composited in (``sum_i w_i c_i + T bg``, T the pixel's
transmittance), as the paper and the reference code have it: a partly covered pixel's background share is shaded
with the rest.

Adjoint (alpha only decides the skip: no gradient flows to it)::

    dL/dC = (1 - R') g,   dL/dR' = (E - C) . g,   dL/dE = R' g  (-> texels and dL/dr)
    dL/dR = dL/dR' (1 - f h + (1 - R) f h'),   f = (1 - c)^5, h = clamp(R / k, 0, 1), h' = 1/k on 0 <= R <= k
    dL/dn = -2 ((d . n) dL/dr + (dL/dr . n) d) - 5 dL/dR' (1 - R) h (1 - c)^4 sign(d . n) d   (0 where c >= 1)
    dL/dN = dL/dn / s - N (N . dL/dn) / s^3,  s = sqrt(|N|^2 + eps^2)

Launch layout: one thread per pixel, ``dim = (rows, W)`` from row ``row0``; on CPU the rows are cut into one band
per thread (``warpgs.cpu_parallel.row_bands``), each adjoint band adding its texel gradient into its own buffer,
summed in band order afterwards (CPU atomics are plain adds).

The forward-shading variant (the paper's "Ours, forward" ablation) evaluates the paper's formula (R' = R) once
per Gaussian, with d the direction from the camera to the Gaussian's centre and n, R its own normal and strength;
the result is then splatted as colour.
"""

import warp as wp

from .envmap import cube_lookup, cube_lookup_adjoint

NORMAL_EPS = wp.constant(1.0e-6)


@wp.func
def pixel_ray(px: int, py: int, cam_to_world: wp.mat33, intr: wp.vec4):
    dc = wp.vec3((float(px) + 0.5 - intr[2]) / intr[0], (float(py) + 0.5 - intr[3]) / intr[1], 1.0)
    return wp.normalize(cam_to_world * dc)


@wp.func
def safe_normalize(N: wp.vec3):
    return N / wp.sqrt(wp.dot(N, N) + NORMAL_EPS * NORMAL_EPS)


@wp.func
def safe_normalize_adjoint(N: wp.vec3, v_n: wp.vec3):
    s2 = wp.dot(N, N) + NORMAL_EPS * NORMAL_EPS
    s = wp.sqrt(s2)
    return v_n / s - N * (wp.dot(N, v_n) / (s2 * s))


@wp.func
def reflect(d: wp.vec3, n: wp.vec3):
    return d - 2.0 * wp.dot(d, n) * n


@wp.func
def reflect_adjoint_n(d: wp.vec3, n: wp.vec3, v_r: wp.vec3):
    return -2.0 * (wp.dot(d, n) * v_r + wp.dot(v_r, n) * d)


@wp.func
def fresnel_strength(R: float, d: wp.vec3, n: wp.vec3, kappa: float):
    """R' of the module docstring (kappa = k)."""
    if kappa <= 0.0:
        return R
    c = wp.min(wp.abs(wp.dot(d, n)), 1.0)
    m = 1.0 - c
    f = m * m * m * m * m
    s = wp.clamp(R / kappa, 0.0, 1.0)
    return R + (1.0 - R) * f * s


@wp.func
def fresnel_strength_adjoint(R: float, d: wp.vec3, n: wp.vec3, kappa: float, v_Rp: float):
    """(dL/dR, dL/dn) of fresnel_strength for dL/dR' = v_Rp, packed as (dL/dR, dL/dn.x, .y, .z)."""
    if kappa <= 0.0:
        return wp.vec4(v_Rp, 0.0, 0.0, 0.0)
    dn = wp.dot(d, n)
    c = wp.min(wp.abs(dn), 1.0)
    m = 1.0 - c
    m4 = m * m * m * m
    f = m4 * m
    q = R / kappa
    s = wp.clamp(q, 0.0, 1.0)
    ds = 0.0
    if q >= 0.0 and q <= 1.0:  # the right-hand slope at R = 0: the grazing term helps R grow
        ds = 1.0 / kappa
    v_R = v_Rp * (1.0 - f * s + (1.0 - R) * f * ds)
    v_c = v_Rp * (-5.0 * m4 * (1.0 - R) * s)
    sg = wp.sign(dn)
    if dn == 0.0:
        sg = 0.0
    if wp.abs(dn) >= 1.0:
        v_c = 0.0
    v_n = (v_c * sg) * d
    return wp.vec4(v_R, v_n[0], v_n[1], v_n[2])


@wp.kernel(enable_backward=False)
def deferred_forward(
    color: wp.array2d(dtype=wp.vec3),
    extra: wp.array3d(dtype=float),  # splatted channels [H, W, E]
    alpha: wp.array2d(dtype=float),
    normal_ch: int,  # first of the three normal channels in `extra`
    refl_ch: int,  # the reflection-strength channel in `extra`
    cam_to_world: wp.mat33,
    intr: wp.vec4,
    tex: wp.array3d(dtype=wp.vec3),
    table: wp.array3d(dtype=wp.vec3i),
    L: int,
    act: int,
    kappa: float,
    row0: int,  # the launch covers rows row0 .. row0 + its rows (a CPU thread's band; 0 for the whole image)
    out: wp.array2d(dtype=wp.vec3),
    out_refl_color: wp.array2d(dtype=wp.vec3),
    out_strength: wp.array2d(dtype=float),  # R', the weight of E in the image
):
    band_row, px = wp.tid()
    py = row0 + band_row
    C = color[py, px]
    a = alpha[py, px]
    if a <= 0.0:
        out[py, px] = C
        out_refl_color[py, px] = wp.vec3(0.0)
        out_strength[py, px] = 0.0
        return
    N = wp.vec3(extra[py, px, normal_ch], extra[py, px, normal_ch + 1], extra[py, px, normal_ch + 2])
    R = extra[py, px, refl_ch]
    d = pixel_ray(px, py, cam_to_world, intr)
    n = safe_normalize(N)
    E = cube_lookup(tex, table, reflect(d, n), L, act)
    Rp = fresnel_strength(R, d, n, kappa)
    out[py, px] = (1.0 - Rp) * C + Rp * E
    out_refl_color[py, px] = E
    out_strength[py, px] = Rp


@wp.kernel(enable_backward=False)
def deferred_backward(
    color: wp.array2d(dtype=wp.vec3),
    extra: wp.array3d(dtype=float),
    alpha: wp.array2d(dtype=float),
    normal_ch: int,
    refl_ch: int,
    cam_to_world: wp.mat33,
    intr: wp.vec4,
    tex: wp.array3d(dtype=wp.vec3),
    table: wp.array3d(dtype=wp.vec3i),
    L: int,
    act: int,
    kappa: float,
    v_out: wp.array2d(dtype=wp.vec3),
    want_tex_grad: int,
    row0: int,  # as in deferred_forward
    # outputs: v_color overwritten; the normal/refl channels of v_extra overwritten; v_tex accumulated
    v_color: wp.array2d(dtype=wp.vec3),
    v_extra: wp.array3d(dtype=float),
    v_tex: wp.array3d(dtype=wp.vec3),
):
    band_row, px = wp.tid()
    py = row0 + band_row
    g = v_out[py, px]
    a = alpha[py, px]
    if a <= 0.0:
        v_color[py, px] = g
        v_extra[py, px, refl_ch] = 0.0
        for c in range(3):
            v_extra[py, px, normal_ch + c] = 0.0
        return
    C = color[py, px]
    N = wp.vec3(extra[py, px, normal_ch], extra[py, px, normal_ch + 1], extra[py, px, normal_ch + 2])
    R = extra[py, px, refl_ch]
    d = pixel_ray(px, py, cam_to_world, intr)
    n = safe_normalize(N)
    r = reflect(d, n)
    E = cube_lookup(tex, table, r, L, act)
    Rp = fresnel_strength(R, d, n, kappa)
    v_color[py, px] = (1.0 - Rp) * g
    vf = fresnel_strength_adjoint(R, d, n, kappa, wp.dot(E - C, g))
    v_extra[py, px, refl_ch] = vf[0]
    v_r = cube_lookup_adjoint(tex, table, r, L, act, Rp * g, v_tex, want_tex_grad)
    v_N = safe_normalize_adjoint(N, reflect_adjoint_n(d, n, v_r) + wp.vec3(vf[1], vf[2], vf[3]))
    for c in range(3):
        v_extra[py, px, normal_ch + c] = v_N[c]


@wp.kernel(enable_backward=False)
def forward_shading_forward(
    means: wp.array(dtype=wp.vec3),
    colors: wp.array(dtype=wp.vec3),
    normals: wp.array(dtype=wp.vec3),
    refl: wp.array(dtype=float),
    radii: wp.array(dtype=wp.vec2i),
    campos: wp.vec3,
    tex: wp.array3d(dtype=wp.vec3),
    table: wp.array3d(dtype=wp.vec3i),
    L: int,
    act: int,
    out: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    if radii[i][0] == 0:
        out[i] = wp.vec3(0.0)
        return
    d = wp.normalize(means[i] - campos)
    E = cube_lookup(tex, table, reflect(d, safe_normalize(normals[i])), L, act)
    R = refl[i]
    out[i] = (1.0 - R) * colors[i] + R * E


@wp.kernel(enable_backward=False)
def forward_shading_backward(
    means: wp.array(dtype=wp.vec3),
    colors: wp.array(dtype=wp.vec3),
    normals: wp.array(dtype=wp.vec3),
    refl: wp.array(dtype=float),
    radii: wp.array(dtype=wp.vec2i),
    campos: wp.vec3,
    tex: wp.array3d(dtype=wp.vec3),
    table: wp.array3d(dtype=wp.vec3i),
    L: int,
    act: int,
    v_out: wp.array(dtype=wp.vec3),
    want_tex_grad: int,
    # outputs: v_colors, v_refl overwritten; v_normals, v_means and v_tex accumulated
    v_colors: wp.array(dtype=wp.vec3),
    v_normals: wp.array(dtype=wp.vec3),
    v_refl: wp.array(dtype=float),
    v_means: wp.array(dtype=wp.vec3),
    v_tex: wp.array3d(dtype=wp.vec3),
):
    i = wp.tid()
    if radii[i][0] == 0:
        v_colors[i] = wp.vec3(0.0)
        v_refl[i] = 0.0
        return
    g = v_out[i]
    delta = means[i] - campos
    dist = wp.max(wp.length(delta), 1.0e-20)  # a Gaussian at the camera centre: no NaN
    d = delta / dist
    N = normals[i]
    n = safe_normalize(N)
    r = reflect(d, n)
    E = cube_lookup(tex, table, r, L, act)
    R = refl[i]
    C = colors[i]
    v_colors[i] = (1.0 - R) * g
    v_refl[i] = wp.dot(E - C, g)
    v_r = cube_lookup_adjoint(tex, table, r, L, act, R * g, v_tex, want_tex_grad)
    v_normals[i] = v_normals[i] + safe_normalize_adjoint(N, reflect_adjoint_n(d, n, v_r))
    # r = d - 2 (d.n) n  ->  dL/dd = v_r - 2 (v_r . n) n, then through d = delta / |delta|
    v_d = v_r - 2.0 * wp.dot(v_r, n) * n
    v_means[i] = v_means[i] + (v_d - wp.dot(v_d, d) * d) / dist
