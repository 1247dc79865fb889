"""Cube environment map: seamless bilinear lookup (forward and adjoint) and lat-long conversions.

Storage: raw (pre-activation) texels ``tex`` of shape ``(6, L, L)`` vec3; the looked-up value is
``act(bilinear(tex, dir))`` with ``act`` one of :data:`ACTIVATIONS` (sigmoid by default, LDR as the
reference implementation; ``exp`` / ``softplus`` give HDR variants; ``identity`` for stored radiance).

Face layout (OpenGL cube-map convention). For a direction ``d`` the face is its major axis (ties go to x,
then y); with ``ma = |d[major]|``::

    face 0 (+x): sc = -z, tc = -y        face 1 (-x): sc = +z, tc = -y
    face 2 (+y): sc = +x, tc = +z        face 3 (-y): sc = +x, tc = -z
    face 4 (+z): sc = +x, tc = -y        face 5 (-z): sc = -x, tc = -y
    u = (sc / ma + 1) / 2,  v = (tc / ma + 1) / 2,  texel (row, col) centre at ((row + 0.5) / L, (col + 0.5) / L) = (v, u)

Bilinear filtering uses the four texel centres around ``(v L - 0.5, u L - 0.5)``. A tap one texel outside the
face is fetched from the adjacent face through an edge table (the texel of the neighbour face that contains
the tap's centre extended over the edge), so the lookup is continuous across edges. At a cube corner the
fourth tap does not exist (three faces meet); it is the **mean of the other three taps**, as the reference
implementation does. The adjoint spreads a corner tap's gradient equally over those three texels.

Adjoint: texel gradients ``w_tap * act'(raw) * dL/dvalue`` (atomics), and the direction gradient through the
bilinear weights and the face projection ``(sc/ma, tc/ma)``; it is what trains the normals, so it is exact
at seams too (the face choice itself is discrete).
"""

import numpy as np
import warp as wp

ACTIVATIONS = {"sigmoid": 0, "exp": 1, "softplus": 2, "identity": 3}

# face basis: dir = axis + sc * S + tc * T for sc, tc in [-1, 1]
_FACE_AXIS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], np.float64)
_FACE_S = np.array([[0, 0, -1], [0, 0, 1], [1, 0, 0], [1, 0, 0], [1, 0, 0], [-1, 0, 0]], np.float64)
_FACE_T = np.array([[0, -1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1], [0, -1, 0], [0, -1, 0]], np.float64)


def face_uv_numpy(d: np.ndarray):
    """Reference (float64) face selection and (u, v) for directions [..., 3]; used to build the edge table."""
    d = np.asarray(d, np.float64)
    ax, ay, az = np.abs(d[..., 0]), np.abs(d[..., 1]), np.abs(d[..., 2])
    use_x = (ax >= ay) & (ax >= az)
    use_y = ~use_x & (ay >= az)
    face = np.where(use_x, np.where(d[..., 0] >= 0, 0, 1), np.where(use_y, np.where(d[..., 1] >= 0, 2, 3),
                                                                     np.where(d[..., 2] >= 0, 4, 5)))  # fmt: skip
    ma = np.abs(np.take_along_axis(d, (face // 2)[..., None], -1)[..., 0])
    sc = np.einsum("...i,...i->...", d, _FACE_S[face])
    tc = np.einsum("...i,...i->...", d, _FACE_T[face])
    return face, 0.5 * (sc / ma + 1.0), 0.5 * (tc / ma + 1.0)


def texel_directions_numpy(L: int) -> np.ndarray:
    """Unnormalised direction of every texel centre, shape (6, L, L, 3)."""
    c = (np.arange(L) + 0.5) / L * 2.0 - 1.0
    tc, sc = np.meshgrid(c, c, indexing="ij")
    return _FACE_AXIS[:, None, None] + sc[None, ..., None] * _FACE_S[:, None, None] + tc[None, ..., None] * _FACE_T[:, None, None]


def build_edge_table(L: int) -> np.ndarray:
    """(6, 4, L) int32 x3: for face f, side s (0: col -1, 1: col L, 2: row -1, 3: row L) and position t along
    the edge, the (face, row, col) of the neighbour texel."""
    table = np.zeros((6, 4, L, 3), np.int32)
    t = np.arange(L)
    for f in range(6):
        for side in range(4):
            if side < 2:
                row, col = t, np.full(L, -1 if side == 0 else L)
            else:
                row, col = np.full(L, -1 if side == 2 else L), t
            sc = (col + 0.5) / L * 2.0 - 1.0
            tc = (row + 0.5) / L * 2.0 - 1.0
            d = _FACE_AXIS[f] + sc[:, None] * _FACE_S[f] + tc[:, None] * _FACE_T[f]
            face, u, v = face_uv_numpy(d)
            assert np.all(face != f)
            table[f, side, :, 0] = face
            table[f, side, :, 1] = np.clip(np.floor(v * L), 0, L - 1)
            table[f, side, :, 2] = np.clip(np.floor(u * L), 0, L - 1)
    return table


@wp.func
def activate(x: wp.vec3, act: int):
    if act == 0:
        return wp.vec3(1.0 / (1.0 + wp.exp(-x[0])), 1.0 / (1.0 + wp.exp(-x[1])), 1.0 / (1.0 + wp.exp(-x[2])))
    if act == 1:
        return wp.vec3(wp.exp(x[0]), wp.exp(x[1]), wp.exp(x[2]))
    if act == 2:
        return wp.vec3(_softplus(x[0]), _softplus(x[1]), _softplus(x[2]))
    return x


@wp.func
def _softplus(x: float):
    return wp.where(x > 20.0, x, wp.log(1.0 + wp.exp(x)))


@wp.func
def activate_grad(x: wp.vec3, act: int):
    """d act / d x, per channel."""
    if act == 0:
        s = activate(x, 0)
        return wp.vec3(s[0] * (1.0 - s[0]), s[1] * (1.0 - s[1]), s[2] * (1.0 - s[2]))
    if act == 1:
        return activate(x, 1)
    if act == 2:
        return wp.vec3(1.0 / (1.0 + wp.exp(-x[0])), 1.0 / (1.0 + wp.exp(-x[1])), 1.0 / (1.0 + wp.exp(-x[2])))
    return wp.vec3(1.0)


@wp.func
def face_coords(d: wp.vec3):
    """(face, sc/ma, tc/ma) of a direction, plus the major-axis index and its sign, for the adjoint."""
    ax = wp.abs(d[0])
    ay = wp.abs(d[1])
    az = wp.abs(d[2])
    face = int(0)
    if ax >= ay and ax >= az:
        face = wp.where(d[0] >= 0.0, 0, 1)
    elif ay >= az:
        face = wp.where(d[1] >= 0.0, 2, 3)
    else:
        face = wp.where(d[2] >= 0.0, 4, 5)
    return face


@wp.func
def face_s(face: int):
    if face == 0:
        return wp.vec3(0.0, 0.0, -1.0)
    if face == 1:
        return wp.vec3(0.0, 0.0, 1.0)
    if face == 5:
        return wp.vec3(-1.0, 0.0, 0.0)
    return wp.vec3(1.0, 0.0, 0.0)


@wp.func
def face_t(face: int):
    if face == 2:
        return wp.vec3(0.0, 0.0, 1.0)
    if face == 3:
        return wp.vec3(0.0, 0.0, -1.0)
    return wp.vec3(0.0, -1.0, 0.0)


@wp.func
def face_axis(face: int):
    a = wp.vec3(0.0)
    sign = wp.where(face % 2 == 0, 1.0, -1.0)
    a[face // 2] = sign
    return a


@wp.func
def texel_ref(table: wp.array3d(dtype=wp.vec3i), face: int, row: int, col: int, L: int):
    """(face, row, col) of a tap that may lie one texel outside the face; face -1 marks a missing corner."""
    row_out = row < 0 or row >= L
    col_out = col < 0 or col >= L
    if row_out and col_out:
        return wp.vec3i(-1, 0, 0)
    if col_out:
        return table[face, wp.where(col < 0, 0, 1), row]
    if row_out:
        return table[face, wp.where(row < 0, 2, 3), col]
    return wp.vec3i(face, row, col)


@wp.func
def _fetch(tex: wp.array3d(dtype=wp.vec3), r: wp.vec3i):
    if r[0] < 0:
        return wp.vec3(0.0)
    return tex[r[0], r[1], r[2]]


@wp.func
def _footprint(table: wp.array3d(dtype=wp.vec3i), d: wp.vec3, face: int, ma: float, L: int):
    """The four bilinear taps (face, row, col) of direction d on ``face`` and the weights' fractions (fx, fy)."""
    x = 0.5 * (wp.dot(d, face_s(face)) / ma + 1.0) * float(L) - 0.5
    y = 0.5 * (wp.dot(d, face_t(face)) / ma + 1.0) * float(L) - 0.5
    j0 = int(wp.floor(x))
    i0 = int(wp.floor(y))
    r00 = texel_ref(table, face, i0, j0, L)
    r01 = texel_ref(table, face, i0, j0 + 1, L)
    r10 = texel_ref(table, face, i0 + 1, j0, L)
    r11 = texel_ref(table, face, i0 + 1, j0 + 1, L)
    return r00, r01, r10, r11, wp.vec2(x - float(j0), y - float(i0))


@wp.func
def _tap_values(tex: wp.array3d(dtype=wp.vec3), r00: wp.vec3i, r01: wp.vec3i, r10: wp.vec3i, r11: wp.vec3i):
    """Raw texels of the four taps; a missing corner tap is the mean of the other three."""
    t00 = _fetch(tex, r00)
    t01 = _fetch(tex, r01)
    t10 = _fetch(tex, r10)
    t11 = _fetch(tex, r11)
    if r00[0] < 0:
        t00 = (t01 + t10 + t11) / 3.0
    if r01[0] < 0:
        t01 = (t00 + t10 + t11) / 3.0
    if r10[0] < 0:
        t10 = (t00 + t01 + t11) / 3.0
    if r11[0] < 0:
        t11 = (t00 + t01 + t10) / 3.0
    return t00, t01, t10, t11


@wp.func
def _bilerp(t00: wp.vec3, t01: wp.vec3, t10: wp.vec3, t11: wp.vec3, f: wp.vec2):
    return (1.0 - f[1]) * ((1.0 - f[0]) * t00 + f[0] * t01) + f[1] * ((1.0 - f[0]) * t10 + f[0] * t11)


@wp.func
def cube_lookup(tex: wp.array3d(dtype=wp.vec3), table: wp.array3d(dtype=wp.vec3i), d: wp.vec3, L: int, act: int):
    """Activated, seamlessly bilinear-filtered value in direction d (need not be unit; zero gives face 0's centre)."""
    face = face_coords(d)
    ma = wp.abs(d[face // 2])
    if not (ma > 0.0):  # zero (or NaN) direction: face 0's centre
        d = wp.vec3(1.0, 0.0, 0.0)
        ma = 1.0
    r00, r01, r10, r11, f = _footprint(table, d, face, ma, L)
    t00, t01, t10, t11 = _tap_values(tex, r00, r01, r10, r11)
    return activate(_bilerp(t00, t01, t10, t11, f), act)


@wp.func
def _scatter(v_tex: wp.array3d(dtype=wp.vec3), r: wp.vec3i, w: float, g: wp.vec3):
    if w != 0.0:
        wp.atomic_add(v_tex, r[0], r[1], r[2], w * g)


@wp.func
def cube_lookup_adjoint(
    tex: wp.array3d(dtype=wp.vec3),
    table: wp.array3d(dtype=wp.vec3i),
    d: wp.vec3,
    L: int,
    act: int,
    v_value: wp.vec3,
    v_tex: wp.array3d(dtype=wp.vec3),
    want_tex_grad: int,
):
    """Accumulates dL/dtex into v_tex (when want_tex_grad) and returns dL/dd. A zero direction (face 0's
    centre, as the forward) trains its texels but gets no direction gradient."""
    face = face_coords(d)
    m = face // 2
    ma_signed = d[m]
    ma = wp.abs(ma_signed)
    zero = not (ma > 0.0)
    if zero:  # as the forward: face 0's centre
        d = wp.vec3(1.0, 0.0, 0.0)
        ma = 1.0
    r00, r01, r10, r11, f = _footprint(table, d, face, ma, L)
    t00, t01, t10, t11 = _tap_values(tex, r00, r01, r10, r11)
    fx = f[0]
    fy = f[1]
    g = wp.cw_mul(activate_grad(_bilerp(t00, t01, t10, t11, f), act), v_value)  # dL/draw
    if want_tex_grad != 0:
        # bilinear weights; a missing corner tap's weight is spread over the three taps it averages
        e00 = (1.0 - fy) * (1.0 - fx)
        e01 = (1.0 - fy) * fx
        e10 = fy * (1.0 - fx)
        e11 = fy * fx
        if r00[0] < 0:
            s = e00 / 3.0
            e00 = 0.0
            e01 += s
            e10 += s
            e11 += s
        if r01[0] < 0:
            s = e01 / 3.0
            e01 = 0.0
            e00 += s
            e10 += s
            e11 += s
        if r10[0] < 0:
            s = e10 / 3.0
            e10 = 0.0
            e00 += s
            e01 += s
            e11 += s
        if r11[0] < 0:
            s = e11 / 3.0
            e11 = 0.0
            e00 += s
            e01 += s
            e10 += s
        _scatter(v_tex, r00, e00, g)
        _scatter(v_tex, r01, e01, g)
        _scatter(v_tex, r10, e10, g)
        _scatter(v_tex, r11, e11, g)
    if zero or not (ma > 1.0e-20):  # zero, NaN or so short that 1/|d| would overflow: no direction gradient
        return wp.vec3(0.0)
    # d raw / d(fx, fy) with the (possibly corner-averaged) tap values
    d_fx = (1.0 - fy) * (t01 - t00) + fy * (t11 - t10)
    d_fy = (1.0 - fx) * (t10 - t00) + fx * (t11 - t01)
    v_a = wp.dot(d_fx, g) * 0.5 * float(L)
    v_b = wp.dot(d_fy, g) * 0.5 * float(L)
    # a = d.S / ma, b = d.T / ma, ma = |d[m]|
    S = face_s(face)
    Tt = face_t(face)
    a = wp.dot(d, S) / ma
    b = wp.dot(d, Tt) / ma
    v_d = (v_a * S + v_b * Tt) / ma
    sgn = wp.where(ma_signed >= 0.0, 1.0, -1.0)
    v_d[m] = v_d[m] - (v_a * a + v_b * b) / ma * sgn
    return v_d


# --- lat-long (equirectangular) conversions -------------------------------------------------------------
# Local frame z-up: d = (sin(th) cos(ph), sin(th) sin(ph), cos(th)), th = pi (row + 0.5) / H (0 at the top),
# ph = pi - 2 pi (col + 0.5) / W (the centre column looks along +x; columns to the right turn towards -y, as
# seen from inside). ``frame`` maps local to world (identity for z-up worlds such as Blender's).


@wp.func
def latlong_direction(row: int, col: int, H: int, W: int):
    th = wp.pi * (float(row) + 0.5) / float(H)
    ph = wp.pi - 2.0 * wp.pi * (float(col) + 0.5) / float(W)
    return wp.vec3(wp.sin(th) * wp.cos(ph), wp.sin(th) * wp.sin(ph), wp.cos(th))


@wp.kernel(enable_backward=False)
def cube_to_latlong(
    tex: wp.array3d(dtype=wp.vec3),
    table: wp.array3d(dtype=wp.vec3i),
    L: int,
    act: int,
    frame: wp.mat33,
    out: wp.array2d(dtype=wp.vec3),
):
    row, col = wp.tid()
    d = frame * latlong_direction(row, col, out.shape[0], out.shape[1])
    out[row, col] = cube_lookup(tex, table, d, L, act)


@wp.kernel(enable_backward=False)
def latlong_to_cube(
    img: wp.array2d(dtype=wp.vec3),
    frame: wp.mat33,
    L: int,
    out: wp.array3d(dtype=wp.vec3),
):
    """Bilinear resampling of a lat-long image at every texel centre (wrap in longitude, clamp in latitude)."""
    f, row, col = wp.tid()
    sc = (float(col) + 0.5) / float(L) * 2.0 - 1.0
    tc = (float(row) + 0.5) / float(L) * 2.0 - 1.0
    d = wp.normalize(face_axis(f) + sc * face_s(f) + tc * face_t(f))
    loc = wp.transpose(frame) * d
    H = img.shape[0]
    W = img.shape[1]
    th = wp.acos(wp.clamp(loc[2], -1.0, 1.0))
    ph = wp.atan2(loc[1], loc[0])
    x = (wp.pi - ph) / (2.0 * wp.pi) * float(W) - 0.5
    y = th / wp.pi * float(H) - 0.5
    x0 = int(wp.floor(x))
    y0 = int(wp.floor(y))
    fx = x - float(x0)
    fy = y - float(y0)
    ya = wp.clamp(y0, 0, H - 1)
    yb = wp.clamp(y0 + 1, 0, H - 1)
    xa = ((x0 % W) + W) % W
    xb = ((x0 + 1) % W + W) % W
    out[f, row, col] = (1.0 - fy) * ((1.0 - fx) * img[ya, xa] + fx * img[ya, xb]) + fy * (
        (1.0 - fx) * img[yb, xa] + fx * img[yb, xb]
    )


@wp.kernel(enable_backward=False)
def lookup_forward(
    tex: wp.array3d(dtype=wp.vec3),
    table: wp.array3d(dtype=wp.vec3i),
    dirs: wp.array(dtype=wp.vec3),
    L: int,
    act: int,
    out: wp.array(dtype=wp.vec3),
):
    """Batch lookup (for tests, tools and the export path)."""
    i = wp.tid()
    out[i] = cube_lookup(tex, table, dirs[i], L, act)


@wp.kernel(enable_backward=False)
def lookup_backward(
    tex: wp.array3d(dtype=wp.vec3),
    table: wp.array3d(dtype=wp.vec3i),
    dirs: wp.array(dtype=wp.vec3),
    L: int,
    act: int,
    v_out: wp.array(dtype=wp.vec3),
    v_tex: wp.array3d(dtype=wp.vec3),
    v_dirs: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    v_dirs[i] = cube_lookup_adjoint(tex, table, dirs[i], L, act, v_out[i], v_tex, 1)
