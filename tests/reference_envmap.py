"""Float64 PyTorch references for the cube environment map and the deferred-reflection pass (no warp here).

Written from the documented conventions (``kernels/envmap.py`` and ``kernels/deferred.py`` docstrings), not
ported from the kernels:

* the face of a direction is its major axis (ties to x, then y), ``(sc, tc)`` from the docstring's table;
* bilinear filtering over the four texel centres around ``(v L - 0.5, u L - 0.5)``;
* a tap one texel outside its face is resolved *geometrically*: the 3D direction of the tap's centre,
  extended over the edge in the face's own plane, is re-projected onto the cube and the texel containing it is
  used (no edge table);
* a tap outside in both row and column (a cube corner, where only three faces meet) is the mean of the other
  three taps;
* ``act(bilinear)`` with the activations sigmoid / exp / softplus (threshold 20) / identity.

Everything is differentiable with torch autograd w.r.t. the texels and the directions; the face choice, the
floors and the neighbour resolution are discrete (constants).
"""

from __future__ import annotations

import torch

f64 = torch.float64

# id order documented in kernels/envmap.py (ACTIVATIONS)
ACTIVATION_NAMES = ("sigmoid", "exp", "softplus", "identity")

# The docstring's face table, as (major axis, its sign, (axis, sign) of sc, (axis, sign) of tc):
#   face 0 (+x): sc = -z, tc = -y        face 1 (-x): sc = +z, tc = -y
#   face 2 (+y): sc = +x, tc = +z        face 3 (-y): sc = +x, tc = -z
#   face 4 (+z): sc = +x, tc = -y        face 5 (-z): sc = -x, tc = -y
_FACE_TABLE = [
    (0, +1, (2, -1), (1, -1)),
    (0, -1, (2, +1), (1, -1)),
    (1, +1, (0, +1), (2, +1)),
    (1, -1, (0, +1), (2, -1)),
    (2, +1, (0, +1), (1, -1)),
    (2, -1, (0, -1), (1, -1)),
]
MAJOR = torch.tensor([f[0] for f in _FACE_TABLE])
MSIGN = torch.tensor([float(f[1]) for f in _FACE_TABLE], dtype=f64)
S_AX = torch.tensor([f[2][0] for f in _FACE_TABLE])
S_SG = torch.tensor([float(f[2][1]) for f in _FACE_TABLE], dtype=f64)
T_AX = torch.tensor([f[3][0] for f in _FACE_TABLE])
T_SG = torch.tensor([float(f[3][1]) for f in _FACE_TABLE], dtype=f64)

# tap order of the bilinear footprint: (drow, dcol)
TAPS = ((0, 0), (0, 1), (1, 0), (1, 1))


def activation_name(activation) -> str:
    return ACTIVATION_NAMES[activation] if isinstance(activation, int) else str(activation)


def activate(x: torch.Tensor, activation) -> torch.Tensor:
    a = activation_name(activation)
    if a == "sigmoid":
        return torch.sigmoid(x)
    if a == "exp":
        return torch.exp(x)
    if a == "softplus":
        return torch.nn.functional.softplus(x, beta=1.0, threshold=20.0)  # x itself above 20
    if a == "identity":
        return x
    raise ValueError(a)


def select_face(d: torch.Tensor) -> torch.Tensor:
    """Face index [...] of directions [..., 3]: major axis, ties to x then y, sign >= 0 -> positive face."""
    d = d.detach()
    ax, ay, az = d[..., 0].abs(), d[..., 1].abs(), d[..., 2].abs()
    use_x = (ax >= ay) & (ax >= az)
    use_y = ~use_x & (ay >= az)
    major = torch.where(use_x, 0, torch.where(use_y, 1, 2))
    comp = torch.gather(d, -1, major[..., None])[..., 0]
    return 2 * major + (comp < 0).long()


def face_ab(d: torch.Tensor, face: torch.Tensor):
    """(sc/ma, tc/ma) on the given face (differentiable in d). A zero major component gives (0, 0)."""
    g = lambda ax: torch.gather(d, -1, ax[face][..., None])[..., 0]  # noqa: E731
    ma = g(MAJOR) * MSIGN[face]  # = |d[major]|
    sc = g(S_AX) * S_SG[face]
    tc = g(T_AX) * T_SG[face]
    ok = ma > 0
    ma_safe = torch.where(ok, ma, torch.ones_like(ma))
    a = torch.where(ok, sc / ma_safe, torch.zeros_like(sc))
    b = torch.where(ok, tc / ma_safe, torch.zeros_like(tc))
    return a, b


def face_direction(face: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Direction (unnormalised, major component +-1) of face-plane point (sc, tc) = (a, b): the inverse of
    face_ab; |a|, |b| may exceed 1 (a point of the face's plane beyond its edge)."""
    face = torch.as_tensor(face).expand(torch.broadcast_shapes(torch.as_tensor(face).shape, a.shape, b.shape))
    a = a.expand(face.shape).to(f64)
    b = b.expand(face.shape).to(f64)
    p = torch.zeros(face.shape + (3,), dtype=f64)
    p.scatter_(-1, MAJOR[face][..., None], MSIGN[face][..., None])
    p.scatter_(-1, S_AX[face][..., None], (S_SG[face] * a)[..., None])
    p.scatter_(-1, T_AX[face][..., None], (T_SG[face] * b)[..., None])
    return p


def texel_directions(L: int) -> torch.Tensor:
    """Unnormalised direction of every texel centre, [6, L, L, 3] (row = tc, col = sc)."""
    c = (torch.arange(L, dtype=f64) + 0.5) / L * 2.0 - 1.0
    face = torch.arange(6)[:, None, None]
    return face_direction(face, c[None, None, :], c[None, :, None])


def resolve_texel(face: torch.Tensor, row: torch.Tensor, col: torch.Tensor, L: int):
    """(face, row, col, missing) of taps that may lie one texel outside their face. An out-of-face tap is the
    texel containing its centre's direction extended over the edge (re-projected onto the cube)."""
    row_out = (row < 0) | (row >= L)
    col_out = (col < 0) | (col >= L)
    missing = row_out & col_out
    outside = (row_out | col_out) & ~missing
    a = (2.0 * col.to(f64) + 1.0) / L - 1.0  # tap centre in the face plane (beyond +-1 when outside)
    b = (2.0 * row.to(f64) + 1.0) / L - 1.0
    p = face_direction(face, a, b)
    f2 = select_face(p)
    a2, b2 = face_ab(p, f2)
    col2 = torch.floor(0.5 * (a2 + 1.0) * L).long().clamp(0, L - 1)
    row2 = torch.floor(0.5 * (b2 + 1.0) * L).long().clamp(0, L - 1)
    rf = torch.where(outside, f2, face)
    rr = torch.where(outside, row2, row)
    rc = torch.where(outside, col2, col)
    # missing taps: any valid index (their value is replaced by the mean of the other taps)
    zero = torch.zeros_like(rf)
    rf, rr, rc = torch.where(missing, zero, rf), torch.where(missing, zero, rr), torch.where(missing, zero, rc)
    assert bool(((rf != face) | ~outside).all()), "re-projected tap landed on its own face"
    return rf, rr, rc, missing


def cube_footprint(dirs: torch.Tensor, L: int, line_margin: float = 1e-4, face_margin: float = 1e-5):
    """Bilinear footprint of directions [M, 3] (float64): a dict with face [M], continuous texel coordinates
    x (col), y (row) [M] (differentiable), i0, j0 [M], the four taps' face/row/col/missing [M, 4], out (the tap
    is outside its face) [M, 4], weights [M, 4] (differentiable) and two ambiguity flags: ``near_line`` (x or y
    within line_margin of, but not exactly on, an integer: a float32 evaluation may floor differently) and
    ``near_edge`` (the two largest |components| within a relative face_margin, but not equal)."""
    dirs = dirs.to(f64)
    face = select_face(dirs)
    a, b = face_ab(dirs, face)
    x = 0.5 * (a + 1.0) * L - 0.5
    y = 0.5 * (b + 1.0) * L - 0.5
    j0 = torch.floor(x.detach()).long()
    i0 = torch.floor(y.detach()).long()
    fx = x - j0.to(f64)
    fy = y - i0.to(f64)
    rows = torch.stack([i0 + dr for dr, _ in TAPS], -1)
    cols = torch.stack([j0 + dc for _, dc in TAPS], -1)
    faces = face[:, None].expand_as(rows)
    tf, tr, tcl, miss = resolve_texel(faces, rows, cols, L)
    out = (rows < 0) | (rows >= L) | (cols < 0) | (cols >= L)
    w = torch.stack([(1 - fy) * (1 - fx), (1 - fy) * fx, fy * (1 - fx), fy * fx], -1)

    def near_int(z):
        dist = (z.detach() - torch.round(z.detach())).abs()
        return (dist > 0) & (dist < line_margin)

    s = dirs.detach().abs().sort(-1, descending=True).values
    gap = (s[:, 0] - s[:, 1]) / s[:, 0].clamp_min(1e-300)
    near_edge = (gap > 0) & (gap < face_margin)
    return dict(face=face, x=x, y=y, i0=i0, j0=j0, tap_face=tf, tap_row=tr, tap_col=tcl, missing=miss, out=out,
                weights=w, near_line=near_int(x) | near_int(y), near_edge=near_edge)


def cube_lookup_ref(tex: torch.Tensor, dirs: torch.Tensor, activation="sigmoid", return_footprint=False):
    """act(seamless bilinear(tex, dir)) for raw texels tex [6, L, L, 3] and directions dirs [M, 3] (need not be
    unit). Differentiable w.r.t. tex and dirs."""
    L = tex.shape[1]
    assert tex.shape == (6, L, L, 3), tex.shape
    fp = cube_footprint(dirs, L)
    t = tex[fp["tap_face"], fp["tap_row"], fp["tap_col"]]  # [M, 4, 3]
    miss = fp["missing"][..., None]
    mean_others = (t * (~miss)).sum(1, keepdim=True) / 3.0  # at most one tap is missing
    t = torch.where(miss, mean_others.expand_as(t), t)
    raw = (fp["weights"][..., None] * t).sum(1)
    val = activate(raw, activation)
    return (val, fp) if return_footprint else val


# --------------------------------------------------------------------------- deferred pass
NORMAL_EPS2 = 1e-12  # eps = 1e-6


def safe_normalize(N: torch.Tensor) -> torch.Tensor:
    return N / torch.sqrt((N * N).sum(-1, keepdim=True) + NORMAL_EPS2)


def reflect(d: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
    return d - 2.0 * (d * n).sum(-1, keepdim=True) * n


def pixel_rays(height: int, width: int, viewmat: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """World-space unit view rays [H, W, 3] through the pixel centres: normalize(Rv^T K^-1 [j+.5, i+.5, 1])."""
    jj, ii = torch.meshgrid(torch.arange(width, dtype=f64) + 0.5, torch.arange(height, dtype=f64) + 0.5,
                            indexing="xy")  # fmt: skip
    pix = torch.stack([jj, ii, torch.ones_like(jj)], -1)  # [H, W, 3]
    cam = torch.linalg.solve(K.to(f64), pix.reshape(-1, 3).T).T  # K^-1 [x, y, 1]
    Rv = viewmat[:3, :3].to(f64)
    world = cam @ Rv  # rows: Rv^T cam
    return (world / world.norm(dim=-1, keepdim=True)).reshape(height, width, 3)


def _ambiguous(r: torch.Tensor, L: int) -> torch.Tensor:
    fp = cube_footprint(r.reshape(-1, 3), L, line_margin=2e-4, face_margin=2e-5)
    return (fp["near_line"] | fp["near_edge"]).reshape(r.shape[:-1])


def fresnel_ref(R, d, n, kappa):
    """Schlick's curve with R as F0, its grazing term (1 - |d.n|)^5 gated by clamp(R / kappa, 0, 1)."""
    if kappa <= 0:
        return R
    c = (d * n).sum(-1, keepdim=True).abs().clamp(max=1.0)
    return R + (1.0 - R) * (1.0 - c) ** 5 * (R / kappa).clamp(0.0, 1.0)


def deferred_ref(color, normal, refl, alpha, viewmat, K, tex, activation="sigmoid", return_aux=False, fresnel=0.0):
    """Deferred reflection pass: out = (1 - R) C + R E(reflect(d, N/sqrt(|N|^2 + 1e-12))) where alpha > 0, else C.

    color [H, W, 3], normal [H, W, 3], refl [H, W], alpha [H, W], viewmat [4, 4] (world-to-camera), K [3, 3],
    tex [6, L, L, 3] raw texels; ``fresnel`` the gate k of the Fresnel strength R' (0: R' = R). Returns out
    [H, W, 3]; with return_aux also a dict with ``refl_color`` (E where alpha > 0, else 0), ``weight`` (R' there),
    ``rays`` d, ``refl_dirs`` r and ``ambiguous`` (covered pixels whose r is so close to a
    texel line or face edge that a float32 evaluation may take the other side of a discontinuity of the
    direction gradient)."""
    H, W = color.shape[:2]
    d = pixel_rays(H, W, viewmat, K)
    n = safe_normalize(normal)
    r = reflect(d, n)
    E = cube_lookup_ref(tex, r.reshape(-1, 3), activation).reshape(H, W, 3)
    R = fresnel_ref(refl[..., None], d, n, fresnel)
    shaded = (1.0 - R) * color + R * E
    cov = (alpha > 0)[..., None]
    out = torch.where(cov, shaded, color)
    if not return_aux:
        return out
    aux = dict(refl_color=torch.where(cov, E, torch.zeros_like(E)), weight=torch.where(cov, R, 0.0)[..., 0], rays=d,
               refl_dirs=r,
               ambiguous=_ambiguous(r.detach(), tex.shape[1]) & cov[..., 0])  # fmt: skip
    return out, aux


def forward_shading_ref(means, colors, normals, refl, campos, tex, activation="sigmoid", visible=None,
                        return_aux=False):  # fmt: skip
    """Per-Gaussian shading: (1 - R) c + R E(reflect(normalize(mean - campos), N/sqrt(|N|^2 + 1e-12))); Gaussians
    with visible == False (radii == 0) give 0."""
    delta = means - campos.to(means.dtype)
    d = delta / delta.norm(dim=-1, keepdim=True)
    r = reflect(d, safe_normalize(normals))
    E = cube_lookup_ref(tex, r, activation)
    R = refl[..., None]
    out = (1.0 - R) * colors + R * E
    if visible is not None:
        out = torch.where(visible[..., None], out, torch.zeros_like(out))
    if not return_aux:
        return out
    amb = _ambiguous(r.detach(), tex.shape[1])
    if visible is not None:
        amb = amb & visible
    return out, dict(refl_color=E, refl_dirs=r, ambiguous=amb)
