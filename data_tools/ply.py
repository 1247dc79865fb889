"""Gaussians to and from PLY files: the standard 3DGS layout (what common Gaussian-splat viewers read) plus our
reflection strength, and the learned env map as a sidecar EXR.

Layout written by :func:`write_ply`
-----------------------------------
``path`` (binary little-endian PLY 1.0), one ``vertex`` element of N rows, every property ``float`` (float32),
in this order (the 3DGS reference's ``save_ply``; all values raw, i.e. pre-activation, exactly the
:class:`warpgs.Gaussians` parameters)::

    x y z                       means
    nx ny nz                    zeros (written by 3DGS, ignored on reading)
    f_dc_0 f_dc_1 f_dc_2        sh[:, 0, c]                    (SH band 0 of channel c = R, G, B)
    f_rest_0 .. f_rest_{3(K-1)-1}
                                f_rest_{c (K-1) + (k-1)} = sh[:, k, c], k = 1..K-1: channel-major, as 3DGS
                                (K = (degree + 1)^2; degree 0 has no f_rest at all)
    opacity                     opacity_logits                 (sigmoid -> opacity)
    scale_0 scale_1 scale_2     log_scales                     (exp -> scales)
    rot_0 rot_1 rot_2 rot_3     quats, w x y z, unnormalised
    refl                        refl_logits                    (ours; sigmoid -> reflection strength)

Header comments (``comment warpgs KEY VALUE``, one per line, before the element): ``version``, ``sh_degree``,
``eps2d`` (the low-pass dilation, px^2, added to every projected 2D covariance when the scene was trained; a
viewer should use it instead of its own, usually 3DGS's 0.3), ``render_mode`` (``deferred`` / ``forward`` /
``color``), ``fresnel`` (the gate of the deferred pass's Fresnel strength, :mod:`warpgs.kernels.deferred`; 0 or
absent: the paper's constant strength), ``background`` (three floats: what the images were composited onto),
``preset`` (the training preset, whose final learning rates a continuation uses), and with an env map
``envmap`` (the sidecar's file name), ``envmap_resolution`` (L) and ``envmap_activation`` (``sigmoid``, ``exp``,
``softplus`` or ``identity``; see :mod:`warpgs.envmap`).

With an env map, two sidecars beside the PLY (``<path without .ply>`` = ``BASE``):

* ``BASE.envmap.exr``: the *raw* cube-map texels, the 6 faces (in :mod:`warpgs.kernels.envmap` face order)
  stacked vertically into one (6L, L) float32 RGB EXR (ZIP, lossless): a round trip is bit-exact.
* ``BASE.envmap_latlong.exr`` and ``.png``: the activated, filtered map as an equirectangular image, for
  viewing only (never read back); ``latlong_height=None`` skips them.

Sidecars are written before the PLY, and every file atomically (temp file + rename).

Reading (:func:`read_ply`)
--------------------------
Our files and other tools' 3DGS PLYs: ``ascii``, ``binary_little_endian`` or ``binary_big_endian``; properties
in any order, unknown extra properties (and other elements) ignored; the properties used must be ``float`` or
``double`` (returned as float32). Without ``refl`` the strength is ``logit(1e-3)`` (the reference's
initialisation); the SH degree follows from the number of ``f_rest_*`` (0, 9, 24, 45, ... -> degree 0, 1, 2,
3, ...). ``nx ny nz`` are optional. Anything else raises :class:`PlyError` with one line naming the file and
the problem.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field

import numpy as np

from warpgs.atomic import atomic_open
from warpgs.kernels.envmap import ACTIVATIONS as _ENV_ACTIVATIONS
from warpgs.model import INIT_REFL, PARAM_NAMES

__all__ = ["PlyError", "PlyHeader", "write_ply", "read_ply", "read_header", "load_ply", "load_scene", "ply_settings",
           "sidecar_paths"]

FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
SCALAR_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2", "ushort": "u2",
    "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4",
    "double": "f8", "float64": "f8",
}  # fmt: skip
FLOAT_TYPES = ("f4", "f8")
MAX_HEADER_BYTES = 1 << 20
ENVMAP_ACTIVATIONS = tuple(_ENV_ACTIVATIONS)  # sigmoid, exp, softplus, identity


class PlyError(ValueError):
    """A file that cannot be read as a Gaussian-splat PLY (one line: the file and the problem)."""


@dataclass
class PlyElement:
    name: str
    count: int
    properties: list = field(default_factory=list)  # (name, numpy type code) or (name, ("list", count, item))


@dataclass
class PlyHeader:
    format: str  # ascii | binary_little_endian | binary_big_endian
    elements: list  # [PlyElement]
    comments: list  # every comment line's text, in order
    warpgs: dict  # `comment warpgs KEY VALUE` lines: KEY -> VALUE (str)
    data_offset: int  # bytes from the start of the file to the data

    def element(self, name: str) -> PlyElement | None:
        return next((e for e in self.elements if e.name == name), None)


# --------------------------------------------------------------------------- paths


def _base(path: str) -> str:
    root, ext = os.path.splitext(path)
    return root if ext.lower() == ".ply" else path


def sidecar_paths(path: str) -> dict:
    """The sidecar files of a PLY at ``path``: ``envmap`` (raw texels) and ``latlong`` (viewing image)."""
    base = _base(path)
    return {"envmap": base + ".envmap.exr", "latlong": base + ".envmap_latlong.exr",
            "latlong_png": base + ".envmap_latlong.png"}  # fmt: skip


# --------------------------------------------------------------------------- writing


def _as_numpy_params(gaussians) -> dict:
    if hasattr(gaussians, "to_numpy"):
        gaussians = gaussians.to_numpy()
    missing = [k for k in PARAM_NAMES if k not in gaussians]
    if missing:
        raise ValueError(f"write_ply: Gaussian parameters lack {missing}")
    p = {k: np.asarray(gaussians[k], dtype=np.float32) for k in PARAM_NAMES}
    n = len(p["means"])
    shapes = dict(means=(n, 3), quats=(n, 4), log_scales=(n, 3), opacity_logits=(n,), refl_logits=(n,))
    for k, s in shapes.items():
        if p[k].shape != s:
            raise ValueError(f"write_ply: {k} has shape {p[k].shape}, expected {s}")
    sh = p["sh"]
    if sh.ndim != 3 or sh.shape[0] != n or sh.shape[2] != 3:
        raise ValueError(f"write_ply: sh has shape {sh.shape}, expected ({n}, K, 3)")
    degree = int(round(sh.shape[1] ** 0.5)) - 1
    if sh.shape[1] < 1 or (degree + 1) ** 2 != sh.shape[1]:
        raise ValueError(f"write_ply: sh has {sh.shape[1]} coefficients per channel, not a square (degree+1)^2")
    return p


def write_ply(path: str, gaussians_numpy, envmap=None, *, latlong_height: int | None = 256,
              eps2d: float | None = None, render_mode: str | None = None, fresnel: float | None = None,
              background=None, preset: str | None = None) -> dict:  # fmt: skip
    """Write Gaussians (a dict of numpy arrays with the :class:`warpgs.Gaussians` field names, or a
    ``Gaussians``) as a 3DGS PLY (layout: module docstring) and, with ``envmap`` (a :class:`warpgs.EnvMap`),
    its raw-texel sidecar ``<base>.envmap.exr`` and, unless ``latlong_height`` is None, a viewable lat-long
    ``<base>.envmap_latlong.exr``/``.png``. ``eps2d`` (the 2D dilation the scene was trained with),
    ``render_mode``, ``fresnel``, ``background`` (RGB) and ``preset`` (the training preset) are recorded as
    header comments when given, so that rendering or continuing the PLY later matches the run. Returns the paths written
    (``ply``, ``envmap``, ``latlong``, ``latlong_png``)."""
    from warpgs import __version__

    p = _as_numpy_params(gaussians_numpy)
    n, k = p["sh"].shape[:2]
    degree = int(round(k**0.5)) - 1
    names = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    names += [f"f_rest_{j}" for j in range(3 * (k - 1))]
    names += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3", "refl"]
    f_rest = np.transpose(p["sh"][:, 1:, :], (0, 2, 1)).reshape(n, 3 * (k - 1))  # [i, c*(K-1) + (k-1)]
    cols = np.concatenate(
        [p["means"], np.zeros((n, 3), np.float32), p["sh"][:, 0, :], f_rest, p["opacity_logits"][:, None],
         p["log_scales"], p["quats"], p["refl_logits"][:, None]], axis=1,
    ).astype("<f4")  # fmt: skip
    assert cols.shape[1] == len(names)

    comments = [f"warpgs version {__version__}", f"warpgs sh_degree {degree}"]
    if eps2d is not None:
        comments.append(f"warpgs eps2d {float(eps2d)!r}")
    if render_mode is not None:
        comments.append(f"warpgs render_mode {render_mode}")
    if fresnel is not None:
        comments.append(f"warpgs fresnel {float(fresnel)!r}")
    if background is not None:
        comments.append("warpgs background " + " ".join(repr(float(c)) for c in np.asarray(background).reshape(3)))
    if preset is not None:
        comments.append(f"warpgs preset {preset}")
    written = {"ply": path}
    if envmap is not None:
        from .envmaps import save_envmap
        from .exr import write_exr

        raw = np.asarray(envmap.raw.numpy(), dtype=np.float32)
        res = raw.shape[1]
        if raw.shape != (6, res, res, 3):
            raise ValueError(f"write_ply: env-map texels must be (6, L, L, 3), got {raw.shape}")
        if envmap.activation not in ENVMAP_ACTIVATIONS:
            raise ValueError(f"write_ply: unknown env-map activation {envmap.activation!r}")
        side = sidecar_paths(path)
        write_exr(side["envmap"], raw.reshape(6 * res, res, 3))
        written["envmap"] = side["envmap"]
        if latlong_height is not None:
            written["latlong"], written["latlong_png"] = save_envmap(envmap, _base(path) + ".envmap_latlong",
                                                                     height=int(latlong_height))  # fmt: skip
        comments += [f"warpgs envmap {os.path.basename(side['envmap'])}", f"warpgs envmap_resolution {res}",
                     f"warpgs envmap_activation {envmap.activation}"]  # fmt: skip

    header = ["ply", "format binary_little_endian 1.0"]
    header += [f"comment {c}" for c in comments]
    header += [f"element vertex {n}"] + [f"property float {name}" for name in names] + ["end_header"]
    with atomic_open(path, binary=True, prefix="." + os.path.basename(path) + ".") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(cols.tobytes())
    return written


# --------------------------------------------------------------------------- reading


def read_header(path: str) -> PlyHeader:
    """Parse the header of a PLY file (raises :class:`PlyError`)."""
    if not os.path.isfile(path):
        raise PlyError(f"{path}: no such file")
    with open(path, "rb") as f:
        return _parse_header(path, f)


def _parse_header(path: str, f) -> PlyHeader:
    magic = f.readline(8)
    if magic.rstrip(b"\r\n") != b"ply":
        raise PlyError(f"{path}: not a PLY file (does not start with 'ply')")
    fmt = None
    elements: list = []
    comments: list = []
    tags: dict = {}
    total = len(magic)
    while True:
        raw = f.readline(MAX_HEADER_BYTES)
        total += len(raw)
        if not raw or not raw.endswith(b"\n"):
            raise PlyError(f"{path}: truncated header (no 'end_header' line)")
        if total > MAX_HEADER_BYTES:
            raise PlyError(f"{path}: header longer than {MAX_HEADER_BYTES} bytes (no 'end_header' line)")
        try:
            line = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            raise PlyError(f"{path}: header contains non-ASCII bytes") from None
        words = line.split()
        if not words:
            continue
        key = words[0]
        if key == "end_header":
            break
        if key == "comment":
            text = line[len("comment") :].strip()
            comments.append(text)
            m = re.match(r"warpgs\s+(\S+)\s*(.*)$", text)
            if m:
                tags[m.group(1)] = m.group(2).strip()
        elif key == "obj_info":
            continue
        elif key == "format":
            if len(words) != 3 or words[1] not in FORMATS:
                raise PlyError(f"{path}: unsupported PLY format line {line!r}")
            fmt = words[1]
        elif key == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise PlyError(f"{path}: malformed element line {line!r}")
            elements.append(PlyElement(words[1], int(words[2])))
        elif key == "property":
            if not elements:
                raise PlyError(f"{path}: property line before any element: {line!r}")
            if len(words) == 5 and words[1] == "list":
                if words[2] not in SCALAR_TYPES or words[3] not in SCALAR_TYPES:
                    raise PlyError(f"{path}: unknown property type in {line!r}")
                ptype = ("list", SCALAR_TYPES[words[2]], SCALAR_TYPES[words[3]])
            elif len(words) == 3:
                if words[1] not in SCALAR_TYPES:
                    raise PlyError(f"{path}: unknown property type {words[1]!r} in {line!r}")
                ptype = SCALAR_TYPES[words[1]]
            else:
                raise PlyError(f"{path}: malformed property line {line!r}")
            el = elements[-1]
            if any(name == words[-1] for name, _ in el.properties):
                raise PlyError(f"{path}: property {words[-1]!r} of element {el.name!r} is declared twice")
            el.properties.append((words[-1], ptype))
        else:
            raise PlyError(f"{path}: unknown header line {line!r}")
    if fmt is None:
        raise PlyError(f"{path}: header has no 'format' line")
    return PlyHeader(fmt, elements, comments, tags, total)


def _struct_dtype(path: str, el: PlyElement, endian: str) -> np.dtype:
    fields = []
    for name, ptype in el.properties:
        if isinstance(ptype, tuple):
            raise PlyError(f"{path}: element {el.name!r} has a list property {name!r}, which a binary vertex "
                           f"element cannot have here")  # fmt: skip
        fields.append((name, endian + ptype))
    return np.dtype(fields)


def _read_vertices(path: str, f, header: PlyHeader) -> dict:
    """The vertex element's properties as a dict name -> 1-D numpy array (file's types)."""
    idx = next((i for i, e in enumerate(header.elements) if e.name == "vertex"), None)
    if idx is None:
        raise PlyError(f"{path}: no 'vertex' element")
    vert = header.elements[idx]
    if header.format == "ascii":
        return _read_vertices_ascii(path, f.read(), header, idx)
    endian = FORMATS[header.format]
    skip = 0
    for e in header.elements[:idx]:
        if any(isinstance(t, tuple) for _, t in e.properties):
            raise PlyError(f"{path}: element {e.name!r} (with list properties) precedes 'vertex'; unsupported in "
                           f"binary PLYs")  # fmt: skip
        skip += e.count * _struct_dtype(path, e, endian).itemsize
    dtype = _struct_dtype(path, vert, endian)
    if skip:
        got = len(f.read(skip))
        if got < skip:
            raise PlyError(f"{path}: truncated data (ends before the 'vertex' element)")
    want = vert.count * dtype.itemsize
    buf = f.read(want)
    if len(buf) < want:
        raise PlyError(f"{path}: truncated data: {vert.count} vertices need {want} bytes, the file has "
                       f"{len(buf)}")  # fmt: skip
    data = np.frombuffer(buf, dtype=dtype, count=vert.count)
    return {name: data[name] for name, _ in vert.properties}


def _read_vertices_ascii(path: str, body: bytes, header: PlyHeader, idx: int) -> dict:
    vert = header.elements[idx]
    lines = [ln for ln in body.decode("ascii", errors="replace").splitlines() if ln.strip()]
    start = sum(e.count for e in header.elements[:idx])
    rows = lines[start : start + vert.count]
    if len(rows) < vert.count:
        raise PlyError(f"{path}: truncated data: {vert.count} vertices declared, {len(rows)} lines found")
    if any(isinstance(t, tuple) for _, t in vert.properties):
        raise PlyError(f"{path}: the 'vertex' element has list properties (unsupported)")
    nprop = len(vert.properties)
    tokens = []
    for i, row in enumerate(rows):
        words = row.split()
        if len(words) != nprop:
            raise PlyError(f"{path}: vertex {i} has {len(words)} values, the header declares {nprop}")
        tokens.extend(words)
    try:
        values = np.array(tokens, dtype=np.float64).reshape(vert.count, nprop)
    except ValueError:
        raise PlyError(f"{path}: non-numeric value in the ASCII vertex data") from None
    return {name: values[:, j].astype(t) for j, (name, t) in enumerate(vert.properties)}


def _sh_degree_from_rest(path: str, rest: int) -> int:
    if rest % 3 == 0:
        degree = int(round((rest // 3 + 1) ** 0.5)) - 1
        if (degree + 1) ** 2 - 1 == rest // 3:
            return degree
    raise PlyError(f"{path}: inconsistent f_rest count {rest}: expected 3 * ((degree + 1)^2 - 1) "
                   f"(0, 9, 24, 45, ...)")  # fmt: skip


def read_ply(path: str, *, load_envmap: bool = True):
    """Read a 3DGS PLY (ours or another tool's; see the module docstring). Returns ``(params, envmap_raw,
    activation)``: ``params`` a dict of float32 numpy arrays with the :class:`warpgs.Gaussians` field names
    (means [N, 3], quats [N, 4] wxyz, log_scales [N, 3], opacity_logits [N], sh [N, K, 3], refl_logits [N]);
    ``envmap_raw`` the raw cube-map texels (6, L, L, 3) float32 from the sidecar and ``activation`` its name, or
    ``(None, None)`` when the PLY records no env map (or ``load_envmap`` is False)."""
    if not os.path.isfile(path):
        raise PlyError(f"{path}: no such file")
    with open(path, "rb") as f:
        header = _parse_header(path, f)
        props = _read_vertices(path, f, header)
    vert = header.element("vertex")
    ptypes = dict(vert.properties)
    if "packed_position" in ptypes:
        raise PlyError(f"{path}: a compressed splat PLY (packed_* properties); decompress it to the standard "
                       f"3DGS layout first")  # fmt: skip
    missing_xyz = [c for c in "xyz" if c not in ptypes]
    if missing_xyz:
        raise PlyError(f"{path}: vertex element lacks {'/'.join(missing_xyz)} (has {', '.join(ptypes)})")
    rest_names = sorted((n for n in ptypes if n.startswith("f_rest_")), key=lambda s: (len(s), s))
    rest = len(rest_names)
    expected_rest = [f"f_rest_{j}" for j in range(rest)]
    if rest_names != expected_rest:
        raise PlyError(f"{path}: inconsistent f_rest properties: {rest} of them but not f_rest_0..f_rest_{rest - 1}")
    degree = _sh_degree_from_rest(path, rest)
    required = ["f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
                "rot_0", "rot_1", "rot_2", "rot_3"]  # fmt: skip
    missing = [r for r in required if r not in ptypes]
    if missing:
        raise PlyError(f"{path}: not a 3DGS PLY: vertex element lacks {', '.join(missing)}")
    used = ["x", "y", "z"] + required + expected_rest + (["refl"] if "refl" in ptypes else [])
    for name in used:
        if ptypes[name] not in FLOAT_TYPES:
            raise PlyError(f"{path}: property {name!r} has an integer type ({ptypes[name]}); expected float or "
                           f"double")  # fmt: skip

    def col(*names):
        return np.stack([np.asarray(props[nm], dtype=np.float32) for nm in names], axis=1)

    n = vert.count
    k = (degree + 1) ** 2
    sh = np.empty((n, k, 3), np.float32)
    sh[:, 0, :] = col("f_dc_0", "f_dc_1", "f_dc_2")
    if k > 1:
        sh[:, 1:, :] = np.transpose(col(*expected_rest).reshape(n, 3, k - 1), (0, 2, 1))
    if "refl" in ptypes:
        refl = np.asarray(props["refl"], dtype=np.float32)
    else:
        refl = np.full(n, np.log(INIT_REFL / (1.0 - INIT_REFL)), dtype=np.float32)
    params = dict(means=col("x", "y", "z"), quats=col("rot_0", "rot_1", "rot_2", "rot_3"),
                  log_scales=col("scale_0", "scale_1", "scale_2"),
                  opacity_logits=np.asarray(props["opacity"], dtype=np.float32), sh=sh, refl_logits=refl)  # fmt: skip
    params = {name: np.ascontiguousarray(params[name]) for name in PARAM_NAMES}
    for name, a in params.items():
        if not np.all(np.isfinite(a)):
            raise PlyError(f"{path}: {name} contains NaN or Inf values")

    if not load_envmap or "envmap" not in header.warpgs:
        return params, None, None
    raw, activation = _read_envmap_sidecar(path, header)
    return params, raw, activation


def _read_envmap_sidecar(path: str, header: PlyHeader):
    from .exr import ImageReadError, read_exr

    tags = header.warpgs
    activation = tags.get("envmap_activation", "sigmoid")
    if activation not in ENVMAP_ACTIVATIONS:
        raise PlyError(f"{path}: unknown env-map activation {activation!r} in the header "
                       f"(one of {', '.join(ENVMAP_ACTIVATIONS)})")  # fmt: skip
    try:
        res = int(tags.get("envmap_resolution", ""))
    except ValueError:
        raise PlyError(f"{path}: header has no valid 'warpgs envmap_resolution' comment") from None
    candidates = [sidecar_paths(path)["envmap"], os.path.join(os.path.dirname(path), os.path.basename(tags["envmap"]))]
    side = next((c for c in candidates if os.path.isfile(c)), None)
    if side is None:
        raise PlyError(f"{path}: the header records an env map but its sidecar {candidates[0]} is missing "
                       f"(pass load_envmap=False to read the Gaussians only)")  # fmt: skip
    try:
        img = read_exr(side)
    except ImageReadError as e:
        raise PlyError(f"{path}: env-map sidecar: {e}") from None
    if img.shape != (6 * res, res, 3):
        raise PlyError(f"{path}: env-map sidecar {side} is {img.shape[1]}x{img.shape[0]}, expected "
                       f"{res}x{6 * res} (6 stacked {res}x{res} faces)")  # fmt: skip
    return np.ascontiguousarray(img.reshape(6, res, res, 3)), activation


def ply_settings(header: PlyHeader) -> dict:
    """The settings a PLY records in its ``warpgs`` comments: ``eps2d`` (3DGS's 0.3 when absent, as for another
    tool's PLY), ``render_mode``, ``fresnel`` (0 when absent), ``background`` and ``preset`` (None when absent).
    A ``deferred_blend`` comment (older files) is accepted when it names the paper's blend, ``reference``, and
    refused otherwise."""
    from warpgs.config import RANGES
    from warpgs.kernels.projection import EPS2D_3DGS

    tags = header.warpgs
    try:
        eps2d = float(tags.get("eps2d", EPS2D_3DGS))
        fresnel = float(tags.get("fresnel", 0.0))
        background = [float(x) for x in tags["background"].split()] if "background" in tags else None
    except ValueError:
        raise PlyError("a warpgs header comment (eps2d, fresnel or background) is not a number") from None
    if background is not None and len(background) != 3:
        raise PlyError(f"the warpgs background comment has {len(background)} values, not 3")
    if tags.get("deferred_blend", "reference") != "reference":
        raise PlyError(f"the header records the deferred blend {tags['deferred_blend']!r}; warpgs renders the "
                       f"paper's blend ('reference') only")  # fmt: skip
    lo, hi, desc = RANGES["reflection", "fresnel"]
    if not lo <= fresnel <= hi:
        raise PlyError(f"the warpgs fresnel comment is {fresnel}, not {desc}")
    return dict(eps2d=eps2d, render_mode=tags.get("render_mode"), fresnel=fresnel, background=background,
                preset=tags.get("preset"))  # fmt: skip


def load_scene(path: str, device=None):
    """A PLY as a :class:`warpgs.scene_io.TrainedScene` for ``eval`` / ``render``: with its env map (ours) it
    renders deferred reflection, without one (another tool's 3DGS PLY) colour only; the render settings come from
    :func:`ply_settings`. A PLY records no dataset: its ``dataset_source`` is empty, and ``background`` is absent
    unless our export recorded it."""
    from warpgs.scene_io import TrainedScene

    header = read_header(path)
    try:
        st = ply_settings(header)
    except PlyError as e:
        raise PlyError(f"{path}: {e}") from None
    g, env = load_ply(path, device)
    meta = dict(sh_degree=int(round(g.sh.shape[1] ** 0.5)) - 1, eps2d=st["eps2d"], fresnel=st["fresnel"],
                render_mode=st["render_mode"] or ("deferred" if env is not None else "color"), train_seconds=0.0,
                source_format="ply")  # fmt: skip
    if st["background"] is not None:
        meta["background"] = st["background"]
    return TrainedScene(g, env, meta, path)


def load_ply(path: str, device=None, *, load_envmap: bool = True):
    """:func:`read_ply` into warpgs objects: ``(Gaussians, EnvMap or None)`` on ``device``."""
    import warp as wp

    from warpgs.envmap import EnvMap
    from warpgs.model import Gaussians

    params, raw, activation = read_ply(path, load_envmap=load_envmap)
    g = Gaussians.from_numpy(params, device=device)
    env = None
    if raw is not None:
        env = EnvMap(wp.array(raw, dtype=wp.vec3, device=g.device), activation)
    return g, env
