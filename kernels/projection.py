"""EWA projection of 3D Gaussians to screen-space ellipses, forward and adjoint (one thread per Gaussian).

Conventions (see also ``docs/conventions.md``):

* ``viewmat`` is world-to-camera in the OpenCV convention (x right, y down, z forward); intrinsics
  ``(fx, fy, cx, cy)``; pixel (row i, col j) has its centre at ``(j + 0.5, i + 0.5)``.
* quaternions are ``wxyz`` and need not be unit: ``q_hat = q / |q|`` inside (length taken after scaling by
  ``max |q_i|``, so any magnitude works), gradient through the normalisation; a zero quaternion is the identity
  rotation with zero gradient.
* scales and opacities enter activated (positive, (0, 1)).

Forward math::

    R = R(q_hat), M = R diag(s), Sigma = M M^T                     (world covariance)
    t = Rv mean + tv,  Sigma_c = Rv Sigma Rv^T                       (camera space)
    tx = z clamp(x/z, -lim_x_neg, lim_x_pos)                         (FOV clamp, 30% beyond the image)
    J  = [[fx/z, 0, -fx tx/z^2], [0, fy/z, -fy ty/z^2]]
    Sigma2d = J Sigma_c J^T + eps2d I                                (0.3 px low-pass dilation)
    conic (a, b, c) = (S11, -S01, S00) / det(Sigma2d);  sigma(d) = 0.5 (a dx^2 + c dy^2) + b dx dy
    mean2d = (fx x/z + cx, fy y/z + cy),  depth = z
    antialiased: rho = max(0.005, sqrt(det_orig / det)), o_eff = o rho       (gsplat's compensation)
    extend = min(3.33, sqrt(2 ln(255 o_eff))),  radius = ceil(extend sqrt(diag Sigma2d))   (opacity-aware box)
    normal = +-R[:, argmin(s)], flipped to face the camera

Culled (``radii == (0, 0)``, every output zero): z < near or z > far, det <= 0, o_eff < 1/255, box outside the
image. Outside the box every pixel's alpha is below 1/255, so the box is exact, not an approximation.

Adjoint: the conic gradient ``(v_a, v_b, v_c)`` is w.r.t. the three scalars as they appear in sigma above
(so the symmetric-matrix gradient has ``v_b / 2`` off the diagonal); mean2d gradients are in pixels. Where
the FOV clamp is active the x (or y) gradient of J is rerouted into z, exactly as autograd of the clamp does.
"""

import warp as wp

ALPHA_THRESHOLD = wp.constant(1.0 / 255.0)
MAX_EXTEND = wp.constant(3.33)  # opacity-aware extent cap (StopThePop / gsplat)
MIN_COMPENSATION = wp.constant(0.005)
EPS2D_3DGS = 0.3  # [3dgs] default low-pass dilation (px^2) added to each projected 2D covariance (gsplat too)
MAX_RADIUS = wp.constant(1.0e9)  # px; a larger radius covers any image the same way
# [ours] the blend's pre-test skips sigma > ln(255 o) + margin without the exp; the margin (far above float32
# rounding of ln and exp at sigma <= ~6) leaves every boundary case to the exact alpha test, so the pre-test
# changes no decision (renders and gradients are bit-identical with and without it)
SIGMA_CUT_MARGIN = wp.constant(1.0e-3)


@wp.func
def opacity_extend(o: float):
    """Mahalanobis extent of the opacity-aware box: alpha = o exp(-extend^2 / 2) reaches 1/255 there."""
    return wp.min(MAX_EXTEND, wp.sqrt(2.0 * wp.log(o / ALPHA_THRESHOLD)))


QUAT_MIN_SCALE = wp.constant(1.0e-35)  # max |q_i| below this counts as zero (1/|q| stays finite in float32)


@wp.func
def quat_unit(q: wp.vec4):
    """q / |q|, computed after dividing by max |q_i| so the length neither underflows nor overflows in float32;
    a zero (or NaN) quaternion gives the identity rotation (1, 0, 0, 0)."""
    m = wp.max(wp.max(wp.abs(q[0]), wp.abs(q[1])), wp.max(wp.abs(q[2]), wp.abs(q[3])))
    if not (m >= QUAT_MIN_SCALE and m < 1.0e38):
        return wp.vec4(1.0, 0.0, 0.0, 0.0)
    return wp.normalize(q / m)


@wp.func
def quat_to_rotmat(q: wp.vec4):
    """Rotation matrix of the *normalised* wxyz quaternion."""
    qn = quat_unit(q)
    w = qn[0]
    x = qn[1]
    y = qn[2]
    z = qn[3]
    return wp.mat33(
        1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
        2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
        2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y),
    )  # fmt: skip


@wp.func
def quat_to_rotmat_vjp(q: wp.vec4, G: wp.mat33):
    """Gradient w.r.t. the *unnormalised* quaternion q of <G, R(q/|q|)>; zero for a zero quaternion (its
    direction is undefined, and zero is the only gradient that does not pick one)."""
    m = wp.max(wp.max(wp.abs(q[0]), wp.abs(q[1])), wp.max(wp.abs(q[2]), wp.abs(q[3])))
    if not (m >= QUAT_MIN_SCALE and m < 1.0e38):
        return wp.vec4(0.0)
    qs = q / m
    inv_norm_s = 1.0 / wp.length(qs)  # 1 / |q / m|, in [1/2, 1]
    qn = qs * inv_norm_s
    w = qn[0]
    x = qn[1]
    y = qn[2]
    z = qn[3]
    vw = 2.0 * (-z * G[0, 1] + y * G[0, 2] + z * G[1, 0] - x * G[1, 2] - y * G[2, 0] + x * G[2, 1])
    vx = 2.0 * (
        y * G[0, 1] + z * G[0, 2] + y * G[1, 0] - 2.0 * x * G[1, 1] - w * G[1, 2] + z * G[2, 0] + w * G[2, 1]
        - 2.0 * x * G[2, 2]
    )  # fmt: skip
    vy = 2.0 * (
        -2.0 * y * G[0, 0] + x * G[0, 1] + w * G[0, 2] + x * G[1, 0] + z * G[1, 2] - w * G[2, 0] + z * G[2, 1]
        - 2.0 * y * G[2, 2]
    )  # fmt: skip
    vz = 2.0 * (
        -2.0 * z * G[0, 0] - w * G[0, 1] + x * G[0, 2] + w * G[1, 0] - 2.0 * z * G[1, 1] + y * G[1, 2]
        + x * G[2, 0] + y * G[2, 1]
    )  # fmt: skip
    vq = wp.vec4(vw, vx, vy, vz)
    return (vq - wp.dot(vq, qn) * qn) * inv_norm_s / m  # 1/|q| = (1/|q/m|) / m


@wp.func
def split_viewmat(viewmat: wp.mat44):
    """(rotation Rv, translation tv) of a world-to-camera matrix."""
    Rv = wp.mat33(
        viewmat[0, 0], viewmat[0, 1], viewmat[0, 2],
        viewmat[1, 0], viewmat[1, 1], viewmat[1, 2],
        viewmat[2, 0], viewmat[2, 1], viewmat[2, 2],
    )  # fmt: skip
    return Rv, wp.vec3(viewmat[0, 3], viewmat[1, 3], viewmat[2, 3])


@wp.func
def shortest_axis(s: wp.vec3):
    """Index of the smallest scale (first minimum on ties)."""
    k = int(0)
    if s[1] < s[k]:
        k = 1
    if s[2] < s[k]:
        k = 2
    return k


@wp.func
def _fov_limits(fx: float, cx: float, width: int):
    tan_fov = 0.5 * float(width) / fx
    return wp.vec2(cx / fx + 0.3 * tan_fov, (float(width) - cx) / fx + 0.3 * tan_fov)


@wp.func
def _jacobian(t: wp.vec3, intr: wp.vec4, width: int, height: int):
    """EWA Jacobian with the FOV clamp. Returns J (as the top 2 rows of a 3x3) and the clamped (tx, ty)."""
    fx = intr[0]
    fy = intr[1]
    z = t[2]
    lim_x = _fov_limits(fx, intr[2], width)
    lim_y = _fov_limits(fy, intr[3], height)
    tx = z * wp.clamp(t[0] / z, -lim_x[0], lim_x[1])
    ty = z * wp.clamp(t[1] / z, -lim_y[0], lim_y[1])
    J = wp.mat33(fx / z, 0.0, -fx * tx / (z * z), 0.0, fy / z, -fy * ty / (z * z), 0.0, 0.0, 0.0)
    return J, wp.vec2(tx, ty)


@wp.func
def _cov2d(J: wp.mat33, cov_c: wp.mat33):
    S = J * cov_c * wp.transpose(J)
    return wp.mat22(S[0, 0], S[0, 1], S[1, 0], S[1, 1])


@wp.kernel(enable_backward=False)
def project_forward(
    means: wp.array(dtype=wp.vec3),
    quats: wp.array(dtype=wp.vec4),
    scales: wp.array(dtype=wp.vec3),
    opacities: wp.array(dtype=float),
    viewmat: wp.mat44,
    intr: wp.vec4,  # fx, fy, cx, cy
    width: int,
    height: int,
    near_plane: float,
    far_plane: float,
    eps2d: float,
    antialiased: int,
    tile_size: int,
    tiles_x: int,
    tiles_y: int,
    # outputs
    means2d: wp.array(dtype=wp.vec2),
    conics: wp.array(dtype=wp.vec3),
    depths: wp.array(dtype=float),
    radii: wp.array(dtype=wp.vec2i),
    opac_eff: wp.array(dtype=float),
    normals: wp.array(dtype=wp.vec3),
    tile_rect: wp.array(dtype=wp.vec4i),  # x0, y0, x1, y1 (exclusive)
    tiles_touched: wp.array(dtype=wp.int64),
    sigma_cuts: wp.array(dtype=float),  # ln(255 o_eff) + margin: the blend skips sigma beyond it (no exp)
):
    i = wp.tid()
    radii[i] = wp.vec2i(0, 0)
    sigma_cuts[i] = -1.0
    tiles_touched[i] = wp.int64(0)
    means2d[i] = wp.vec2(0.0)
    conics[i] = wp.vec3(0.0)
    depths[i] = 0.0
    opac_eff[i] = 0.0
    normals[i] = wp.vec3(0.0)
    tile_rect[i] = wp.vec4i(0, 0, 0, 0)

    Rv, tv = split_viewmat(viewmat)
    mean = means[i]
    t = Rv * mean + tv
    z = t[2]
    if not (z >= near_plane and z <= far_plane):  # also rejects NaN
        return

    R = quat_to_rotmat(quats[i])
    s = scales[i]
    M = R * wp.diag(s)
    cov_c = Rv * (M * wp.transpose(M)) * wp.transpose(Rv)
    J, txy = _jacobian(t, intr, width, height)
    S = _cov2d(J, cov_c)
    det_orig = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    S = S + wp.mat22(eps2d, 0.0, 0.0, eps2d)
    det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    if not (det > 0.0):
        return
    o = opacities[i]
    if antialiased != 0:
        o = o * wp.max(MIN_COMPENSATION, wp.sqrt(wp.max(det_orig / det, 0.0)))
    if not (o >= ALPHA_THRESHOLD):
        return
    extend = opacity_extend(o)
    rx = wp.ceil(extend * wp.sqrt(S[0, 0]))
    ry = wp.ceil(extend * wp.sqrt(S[1, 1]))
    m2 = wp.vec2(intr[0] * t[0] / z + intr[2], intr[1] * t[1] / z + intr[3])
    if m2[0] + rx <= 0.0 or m2[0] - rx >= float(width) or m2[1] + ry <= 0.0 or m2[1] - ry >= float(height):
        return
    if not (wp.isfinite(rx) and wp.isfinite(ry) and wp.isfinite(m2[0]) and wp.isfinite(m2[1])):
        return
    # huge footprints (the camera inside a Gaussian) stay: clamp the radius to what int32 and the tile grid need
    rx = wp.min(rx, MAX_RADIUS)
    ry = wp.min(ry, MAX_RADIUS)

    inv_det = 1.0 / det
    ts = float(tile_size)
    x0 = wp.clamp(int(wp.floor((m2[0] - rx) / ts)), 0, tiles_x)
    x1 = wp.clamp(int(wp.ceil((m2[0] + rx) / ts)), 0, tiles_x)
    y0 = wp.clamp(int(wp.floor((m2[1] - ry) / ts)), 0, tiles_y)
    y1 = wp.clamp(int(wp.ceil((m2[1] + ry) / ts)), 0, tiles_y)

    k = shortest_axis(s)
    n = wp.vec3(R[0, k], R[1, k], R[2, k])
    campos = -(wp.transpose(Rv) * tv)
    if wp.dot(campos - mean, n) < 0.0:
        n = -n

    radii[i] = wp.vec2i(int(rx), int(ry))
    means2d[i] = m2
    conics[i] = wp.vec3(S[1, 1] * inv_det, -S[0, 1] * inv_det, S[0, 0] * inv_det)
    depths[i] = z
    opac_eff[i] = o
    sigma_cuts[i] = wp.log(o / ALPHA_THRESHOLD) + SIGMA_CUT_MARGIN
    normals[i] = n
    tile_rect[i] = wp.vec4i(x0, y0, x1, y1)
    tiles_touched[i] = wp.int64((x1 - x0) * (y1 - y0))


@wp.kernel(enable_backward=False)
def project_backward(
    means: wp.array(dtype=wp.vec3),
    quats: wp.array(dtype=wp.vec4),
    scales: wp.array(dtype=wp.vec3),
    opacities: wp.array(dtype=float),
    viewmat: wp.mat44,
    intr: wp.vec4,
    width: int,
    height: int,
    eps2d: float,
    antialiased: int,
    radii: wp.array(dtype=wp.vec2i),
    normals: wp.array(dtype=wp.vec3),
    # incoming gradients
    v_means2d: wp.array(dtype=wp.vec2),
    v_conics: wp.array(dtype=wp.vec3),
    v_depths: wp.array(dtype=float),
    v_opac_eff: wp.array(dtype=float),
    v_normals: wp.array(dtype=wp.vec3),
    has_v_normals: int,
    # outputs: v_means is accumulated (the SH pass may have written it), the rest overwritten
    v_means: wp.array(dtype=wp.vec3),
    v_quats: wp.array(dtype=wp.vec4),
    v_scales: wp.array(dtype=wp.vec3),
    v_opacities: wp.array(dtype=float),
):
    i = wp.tid()
    if radii[i][0] == 0:
        v_quats[i] = wp.vec4(0.0)
        v_scales[i] = wp.vec3(0.0)
        v_opacities[i] = 0.0
        return
    fx = intr[0]
    fy = intr[1]
    Rv, tv = split_viewmat(viewmat)
    t = Rv * means[i] + tv
    z = t[2]
    q = quats[i]
    R = quat_to_rotmat(q)
    s = scales[i]
    M = R * wp.diag(s)
    cov_c = Rv * (M * wp.transpose(M)) * wp.transpose(Rv)
    J, txy = _jacobian(t, intr, width, height)
    S = _cov2d(J, cov_c) + wp.mat22(eps2d, 0.0, 0.0, eps2d)
    det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    inv_det = 1.0 / det
    P = wp.mat22(S[1, 1] * inv_det, -S[0, 1] * inv_det, -S[1, 0] * inv_det, S[0, 0] * inv_det)  # conic matrix

    # opacity (and antialiasing compensation)
    v_oe = v_opac_eff[i]
    o = opacities[i]
    v_S = wp.mat22(0.0)
    if antialiased != 0:
        det_orig = (S[0, 0] - eps2d) * (S[1, 1] - eps2d) - S[0, 1] * S[1, 0]
        ratio = det_orig / det
        rho_raw = wp.sqrt(wp.max(ratio, 0.0))
        rho = wp.max(MIN_COMPENSATION, rho_raw)
        v_opacities[i] = v_oe * rho
        if rho_raw > MIN_COMPENSATION:
            v_ratio = v_oe * o * 0.5 / rho_raw
            # d det(A)/dA = adj(A)^T for 2x2; d ratio = (adj(A_orig)^T det - det_orig adj(S)^T) / det^2
            adj_orig = wp.mat22(S[1, 1] - eps2d, -S[1, 0], -S[0, 1], S[0, 0] - eps2d)
            adj_blur = wp.mat22(S[1, 1], -S[1, 0], -S[0, 1], S[0, 0])
            v_S += v_ratio * (adj_orig * inv_det - ratio * inv_det * adj_blur)
    else:
        v_opacities[i] = v_oe

    # conic = S^-1  ->  v_S = -P G P, G the symmetric gradient of P
    vc = v_conics[i]
    G = wp.mat22(vc[0], 0.5 * vc[1], 0.5 * vc[1], vc[2])
    v_S += -(P * G * P)

    # Sigma2d = J Sigma_c J^T
    v_S3 = wp.mat33(v_S[0, 0], v_S[0, 1], 0.0, v_S[1, 0], v_S[1, 1], 0.0, 0.0, 0.0, 0.0)
    v_cov_c = wp.transpose(J) * v_S3 * J
    v_J = v_S3 * J * wp.transpose(cov_c) + wp.transpose(v_S3) * J * cov_c

    # J -> t (with the FOV clamp rerouting x/y into z)
    tx = txy[0]
    ty = txy[1]
    lim_x = _fov_limits(fx, intr[2], width)
    lim_y = _fov_limits(fy, intr[3], height)
    clamped_x = t[0] / z < -lim_x[0] or t[0] / z > lim_x[1]
    clamped_y = t[1] / z < -lim_y[0] or t[1] / z > lim_y[1]
    z2 = z * z
    z3 = z2 * z
    v_t = wp.vec3(0.0)
    v_t[2] += -fx / z2 * v_J[0, 0] - fy / z2 * v_J[1, 1]
    v_t[2] += 2.0 * fx * tx / z3 * v_J[0, 2] + 2.0 * fy * ty / z3 * v_J[1, 2]
    v_tx = -fx / z2 * v_J[0, 2]
    v_ty = -fy / z2 * v_J[1, 2]
    if clamped_x:
        v_t[2] += v_tx * tx / z
    else:
        v_t[0] += v_tx
    if clamped_y:
        v_t[2] += v_ty * ty / z
    else:
        v_t[1] += v_ty

    # mean2d and depth
    vm2 = v_means2d[i]
    v_t[0] += vm2[0] * fx / z
    v_t[1] += vm2[1] * fy / z
    v_t[2] += -(vm2[0] * fx * t[0] + vm2[1] * fy * t[1]) / z2 + v_depths[i]
    v_means[i] = v_means[i] + wp.transpose(Rv) * v_t

    # Sigma_c = Rv Sigma Rv^T, Sigma = M M^T, M = R diag(s)
    v_cov = wp.transpose(Rv) * v_cov_c * Rv
    v_M = (v_cov + wp.transpose(v_cov)) * M
    v_R = v_M * wp.diag(s)
    v_scales[i] = wp.vec3(
        R[0, 0] * v_M[0, 0] + R[1, 0] * v_M[1, 0] + R[2, 0] * v_M[2, 0],
        R[0, 1] * v_M[0, 1] + R[1, 1] * v_M[1, 1] + R[2, 1] * v_M[2, 1],
        R[0, 2] * v_M[0, 2] + R[1, 2] * v_M[1, 2] + R[2, 2] * v_M[2, 2],
    )

    # normal = sign * R[:, k]; the sign is recovered from the stored normal
    if has_v_normals != 0:
        k = shortest_axis(s)
        n = normals[i]
        sign = wp.where(n[0] * R[0, k] + n[1] * R[1, k] + n[2] * R[2, k] < 0.0, -1.0, 1.0)
        vn = v_normals[i] * sign
        for r in range(3):
            v_R[r, k] = v_R[r, k] + vn[r]

    v_quats[i] = quat_to_rotmat_vjp(q, v_R)
