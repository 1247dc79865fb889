"""PLY exchange (data_tools/ply.py): bit-exact round trip with the env-map sidecar, render identity after a
round trip, the 3DGS property layout and f_rest order (checked against hand-built files), other tools' PLYs
(no refl, lower SH degree, ASCII, big-endian, double, extra properties), header comments, and bad files."""

import os
import struct

import numpy as np
import pytest
import warp as wp

import warpgs
from warpgs.data_tools.ply import PlyError, load_ply, read_header, read_ply, sidecar_paths, write_ply
from warpgs.model import PARAM_NAMES

N = 50


def random_params(n=N, degree=3, seed=0):
    """Random raw parameters: Gaussians within a unit ball around the origin, visible from the test camera."""
    rng = np.random.default_rng(seed)
    k = (degree + 1) ** 2
    sh = (0.3 * rng.standard_normal((n, k, 3))).astype(np.float32)
    sh[:, 0] = rng.uniform(-1.0, 1.5, (n, 3))
    return dict(
        means=rng.uniform(-0.6, 0.6, (n, 3)).astype(np.float32),
        quats=(rng.standard_normal((n, 4)) * rng.uniform(0.5, 1.5, (n, 1))).astype(np.float32),
        log_scales=rng.uniform(np.log(0.03), np.log(0.25), (n, 3)).astype(np.float32),
        opacity_logits=rng.uniform(-2.0, 3.0, n).astype(np.float32),
        sh=sh,
        refl_logits=rng.uniform(-4.0, 2.0, n).astype(np.float32),
    )


def camera():
    return warpgs.Camera.look_at(eye=(0.3, -3.0, 0.8), target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0), fov_x=0.7,
                                 width=40, height=30)  # fmt: skip


def envmap_raw(res=8, seed=1):
    return np.random.default_rng(seed).uniform(-5.0, 5.0, (6, res, res, 3)).astype(np.float32)


def make_env(raw, activation="sigmoid"):
    return warpgs.EnvMap(wp.array(raw, dtype=wp.vec3, device="cpu"), activation)


# --------------------------------------------------------------------------- hand-built PLYs (independent writer)
def hand_ply(path, columns: dict, fmt="binary_little_endian", types=None, comments=(), before=None):
    """Write a PLY by hand: ``columns`` name -> 1-D values, in order; ``types`` name -> PLY type (default float);
    ``before``: (name, count) of a scalar-float element written before the vertices (e.g. a camera)."""
    names = list(columns)
    n = len(columns[names[0]])
    types = types or {}
    codes = {"float": "f", "double": "d", "uchar": "B", "int": "i"}
    lines = ["ply", f"format {fmt} 1.0"] + [f"comment {c}" for c in comments]
    if before:
        lines += [f"element {before[0]} {before[1]}", "property float a", "property float b"]
    lines += [f"element vertex {n}"] + [f"property {types.get(nm, 'float')} {nm}" for nm in names]
    lines += ["element face 1", "property list uchar int vertex_indices", "end_header"]
    body = b""
    if fmt == "ascii":
        if before:
            body += b"".join(b"1.5 2.5\n" for _ in range(before[1]))
        for i in range(n):
            body += (" ".join(repr(float(columns[nm][i])) if types.get(nm, "float") in ("float", "double")
                              else str(int(columns[nm][i])) for nm in names) + "\n").encode()  # fmt: skip
        body += b"3 0 1 2\n"
    else:
        e = "<" if fmt == "binary_little_endian" else ">"
        if before:
            body += struct.pack(e + "ff", 1.5, 2.5) * before[1]
        for i in range(n):
            for nm in names:
                c = codes[types.get(nm, "float")]
                v = columns[nm][i]
                body += struct.pack(e + c, int(v) if c in "Bi" else float(v))
        body += struct.pack(e + "Biii", 3, 0, 1, 2)
    with open(path, "wb") as f:
        f.write(("\n".join(lines) + "\n").encode() + body)


def tdgs_columns(n, degree, seed=0, refl=False):
    """Columns of a 3DGS-reference PLY with distinct, recognisable values: f_dc_c = 10 c + i/100,
    f_rest_j = 1000 + j + i/100."""
    rng = np.random.default_rng(seed)
    i = np.arange(n, dtype=np.float64) / 100.0
    cols = {nm: rng.standard_normal(n) for nm in ("x", "y", "z")}
    cols.update(nx=np.zeros(n), ny=np.zeros(n), nz=np.zeros(n))
    cols.update({f"f_dc_{c}": 10.0 * c + i for c in range(3)})
    cols.update({f"f_rest_{j}": 1000.0 + j + i for j in range(3 * ((degree + 1) ** 2 - 1))})
    cols["opacity"] = rng.standard_normal(n)
    cols.update({f"scale_{a}": rng.uniform(-4, -1, n) for a in range(3)})
    cols.update({f"rot_{a}": rng.standard_normal(n) for a in range(4)})
    if refl:
        cols["refl"] = rng.standard_normal(n)
    return cols


# --------------------------------------------------------------------------- round trip
@pytest.mark.parametrize("degree", [3, 0])
def test_round_trip_bit_identical(tmp_path, degree):
    params = random_params(degree=degree)
    raw = envmap_raw()
    path = str(tmp_path / "scene.ply")
    written = write_ply(path, params, make_env(raw))
    side = sidecar_paths(path)
    assert written["envmap"] == side["envmap"] and os.path.isfile(side["envmap"])
    assert os.path.isfile(side["latlong"]) and os.path.isfile(side["latlong_png"])
    assert sorted(os.listdir(tmp_path)) == sorted(["scene.ply", "scene.envmap.exr", "scene.envmap_latlong.exr",
                                                   "scene.envmap_latlong.png"]), "temp files left behind"  # fmt: skip
    back, raw_back, activation = read_ply(path)
    assert sorted(back) == sorted(PARAM_NAMES)
    for name in PARAM_NAMES:
        assert back[name].dtype == np.float32 and back[name].shape == params[name].shape, name
        assert np.array_equal(back[name].view(np.uint32), params[name].view(np.uint32)), name
    assert activation == "sigmoid"
    assert raw_back.dtype == np.float32 and np.array_equal(raw_back.view(np.uint32), raw.view(np.uint32))


def test_write_accepts_gaussians_and_no_envmap(tmp_path):
    params = random_params(degree=1)
    path = str(tmp_path / "g.ply")
    write_ply(path, warpgs.Gaussians.from_numpy(params, device="cpu"))
    assert os.listdir(tmp_path) == ["g.ply"]
    back, raw, activation = read_ply(path)
    assert raw is None and activation is None
    for name in PARAM_NAMES:
        assert np.array_equal(back[name], params[name]), name


@pytest.mark.parametrize("degree", [3, 0])
def test_render_identity_after_round_trip(tmp_path, degree):
    params = random_params(degree=degree, seed=3)
    env = make_env(envmap_raw(seed=4))
    cam = camera()
    ref = warpgs.render(warpgs.Gaussians.from_numpy(params, device="cpu"), cam, env, mode="deferred")
    ref_img = ref.image.numpy()
    ref_strength = ref.maps()["strength"]
    assert (ref.alpha.numpy() > 0.5).mean() > 0.2, "test scene should cover the image"
    assert ref_strength.max() > 0.1, "test scene should reflect"

    path = str(tmp_path / "scene.ply")
    write_ply(path, params, env, latlong_height=None)
    back, raw, activation = read_ply(path)
    out = warpgs.render(warpgs.Gaussians.from_numpy(back, device="cpu"), cam, make_env(raw, activation),
                        mode="deferred")  # fmt: skip
    assert np.array_equal(out.image.numpy(), ref_img)
    g, env2 = load_ply(path, device="cpu")
    out2 = warpgs.render(g, cam, env2, mode="deferred")
    assert np.array_equal(out2.image.numpy(), ref_img)


def test_other_activation_recorded(tmp_path):
    raw = envmap_raw(res=4, seed=7)
    path = str(tmp_path / "hdr.ply")
    write_ply(path, random_params(n=5, degree=0), make_env(raw, "exp"), latlong_height=16)
    hdr = read_header(path)
    assert hdr.warpgs["envmap_activation"] == "exp" and hdr.warpgs["envmap_resolution"] == "4"
    _, raw_back, activation = read_ply(path)
    assert activation == "exp" and np.array_equal(raw_back, raw)


# --------------------------------------------------------------------------- layout
def test_written_layout_is_3dgs(tmp_path):
    """The header is the 3DGS one (+ refl); data decoded independently by numpy from the byte layout."""
    params = random_params(n=7, degree=2)
    path = str(tmp_path / "l.ply")
    write_ply(path, params, make_env(envmap_raw(res=4)), latlong_height=None)
    data = open(path, "rb").read()
    head, body = data.split(b"end_header\n", 1)
    lines = head.decode().splitlines()
    assert lines[:2] == ["ply", "format binary_little_endian 1.0"]
    assert "element vertex 7" in lines
    props = [ln.split()[2] for ln in lines if ln.startswith("property")]
    assert all(ln.split()[1] == "float" for ln in lines if ln.startswith("property"))
    expected = (["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"] + [f"f_rest_{j}" for j in range(24)]
                + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3", "refl"])  # fmt: skip
    assert props == expected
    assert "comment warpgs envmap_activation sigmoid" in lines
    assert "comment warpgs envmap_resolution 4" in lines
    assert "comment warpgs envmap l.envmap.exr" in lines
    assert "comment warpgs sh_degree 2" in lines
    rows = np.frombuffer(body, "<f4").reshape(7, len(expected))
    col = {nm: rows[:, j] for j, nm in enumerate(expected)}
    np.testing.assert_array_equal(np.stack([col["x"], col["y"], col["z"]], 1), params["means"])
    np.testing.assert_array_equal(np.stack([col[f"rot_{a}"] for a in range(4)], 1), params["quats"])  # wxyz
    np.testing.assert_array_equal(np.stack([col[f"scale_{a}"] for a in range(3)], 1), params["log_scales"])
    np.testing.assert_array_equal(col["opacity"], params["opacity_logits"])
    np.testing.assert_array_equal(col["refl"], params["refl_logits"])
    assert not np.any(col["nx"]) and not np.any(col["ny"]) and not np.any(col["nz"])
    for c in range(3):
        np.testing.assert_array_equal(col[f"f_dc_{c}"], params["sh"][:, 0, c])
        for k in range(1, 9):
            np.testing.assert_array_equal(col[f"f_rest_{c * 8 + k - 1}"], params["sh"][:, k, c])


@pytest.mark.parametrize("degree", [1, 2, 3])
def test_f_rest_order_matches_3dgs(tmp_path, degree):
    """A 3DGS-reference PLY built by hand: f_rest index c*(K-1) + (k-1) holds sh[i, k][c]; no refl ->
    refl 1e-3; the SH degree follows from the f_rest count."""
    n = 4
    k_count = (degree + 1) ** 2
    cols = tdgs_columns(n, degree)
    path = str(tmp_path / "ref.ply")
    hand_ply(path, cols)
    p, raw, activation = read_ply(path)
    assert raw is None and activation is None
    assert p["sh"].shape == (n, k_count, 3)
    g = warpgs.Gaussians.from_numpy(p, device="cpu")
    assert g.max_sh_degree == degree
    sh = g.sh.numpy()
    for i in range(n):
        for c in range(3):
            assert sh[i, 0][c] == np.float32(10.0 * c + i / 100.0)
            for k in range(1, k_count):
                assert sh[i, k][c] == np.float32(1000.0 + c * (k_count - 1) + (k - 1) + i / 100.0), (i, k, c)
    np.testing.assert_allclose(1.0 / (1.0 + np.exp(-p["refl_logits"].astype(np.float64))), 1e-3, rtol=1e-5)
    np.testing.assert_array_equal(p["quats"][:, 0], cols["rot_0"].astype(np.float32))  # rot_0 is w


@pytest.mark.parametrize("fmt", ["ascii", "binary_big_endian", "binary_little_endian"])
def test_other_tools_formats_types_and_extra_properties(tmp_path, fmt):
    """ASCII/big-endian, double properties, unknown extra properties (uchar colours), an element before the
    vertices and a face element after them, properties in another order, no nx/ny/nz."""
    n = 6
    cols = tdgs_columns(n, 1, refl=True)
    for nm in ("nx", "ny", "nz"):
        del cols[nm]
    extra = {"red": np.arange(n) % 256, "confidence": np.linspace(0, 1, n)}
    order = ["red"] + list(cols)[::-1] + ["confidence"]
    allcols = {**cols, **extra}
    allcols = {nm: allcols[nm] for nm in order}
    types = {"red": "uchar", "x": "double", "y": "double", "z": "double", "opacity": "double"}
    path = str(tmp_path / f"{fmt}.ply")
    hand_ply(path, allcols, fmt=fmt, types=types, comments=["Generated by another tool"], before=("camera", 2))
    p, _, _ = read_ply(path)
    np.testing.assert_array_equal(p["means"], np.stack([cols[c] for c in "xyz"], 1).astype(np.float32))
    np.testing.assert_array_equal(p["opacity_logits"], cols["opacity"].astype(np.float32))
    np.testing.assert_array_equal(p["refl_logits"], cols["refl"].astype(np.float32))
    np.testing.assert_array_equal(p["sh"][:, 2, 1], cols["f_rest_4"].astype(np.float32))  # c=1, k=2: 1*3 + 1
    assert p["sh"].shape == (n, 4, 3) and all(p[nm].dtype == np.float32 for nm in PARAM_NAMES)


# --------------------------------------------------------------------------- header comments
def test_header_comment_parsing(tmp_path):
    path = str(tmp_path / "c.ply")
    cols = tdgs_columns(2, 0)
    hand_ply(path, cols, comments=["Generated by gsplat", "warpgs version 9.9", "warpgs  note  two words  here",
                                   "warpgsx ignored 1"])  # fmt: skip
    hdr = read_header(path)
    assert hdr.format == "binary_little_endian"
    assert hdr.comments[0] == "Generated by gsplat"
    assert hdr.warpgs == {"version": "9.9", "note": "two words  here"}
    assert [e.name for e in hdr.elements] == ["vertex", "face"] and hdr.element("vertex").count == 2
    # a header that names an env map: it must be loaded from the sidecar, with the recorded activation
    env_path = str(tmp_path / "e.ply")
    hand_ply(env_path, cols, comments=["warpgs envmap e.envmap.exr", "warpgs envmap_resolution 4",
                                       "warpgs envmap_activation softplus"])  # fmt: skip
    with pytest.raises(PlyError, match="sidecar .* is missing"):
        read_ply(env_path)
    _, raw, act = read_ply(env_path, load_envmap=False)
    assert raw is None and act is None
    from warpgs.data_tools.exr import write_exr

    raw4 = envmap_raw(res=4)
    write_exr(sidecar_paths(env_path)["envmap"], raw4.reshape(24, 4, 3))
    _, raw, act = read_ply(env_path)
    assert act == "softplus" and np.array_equal(raw, raw4)
    bad_act = str(tmp_path / "bad_act.ply")
    hand_ply(bad_act, cols, comments=["warpgs envmap e.envmap.exr", "warpgs envmap_resolution 4",
                                      "warpgs envmap_activation relu"])  # fmt: skip
    with pytest.raises(PlyError, match="activation 'relu'"):
        read_ply(bad_act)
    bad_res = str(tmp_path / "bad_res.ply")
    hand_ply(bad_res, cols, comments=["warpgs envmap e.envmap.exr", "warpgs envmap_resolution 8",
                                      "warpgs envmap_activation sigmoid"])  # fmt: skip
    with pytest.raises(PlyError, match="expected 8x48"):
        read_ply(bad_res)  # falls back to the recorded sidecar name e.envmap.exr, whose size does not match
    # older files record the deferred blend: the paper's (the only one) reads as before, another is refused
    from warpgs.data_tools.ply import load_scene

    old = str(tmp_path / "old.ply")
    hand_ply(old, cols, comments=["warpgs deferred_blend reference", "warpgs eps2d 0.1"])
    assert load_scene(old).eps2d == 0.1
    assert load_scene(old).fresnel == 0.0  # a PLY from before the option: the paper's constant strength
    fresnel = str(tmp_path / "fresnel.ply")
    hand_ply(fresnel, cols, comments=["warpgs fresnel 0.02"])
    assert load_scene(fresnel).fresnel == 0.02
    for bad, msg in (("x", "not a number"), ("1.5", "not in")):
        hand_ply(fresnel, cols, comments=[f"warpgs fresnel {bad}"])
        with pytest.raises(PlyError, match=msg):
            load_scene(fresnel)
    coverage = str(tmp_path / "coverage.ply")
    hand_ply(coverage, cols, comments=["warpgs deferred_blend coverage"])
    with pytest.raises(PlyError, match="deferred blend 'coverage'") as e:
        load_scene(coverage)
    assert "\n" not in str(e.value) and coverage in str(e.value)


# --------------------------------------------------------------------------- errors
def _one_line_error(path, match, **kw):
    with pytest.raises(PlyError, match=match) as e:
        read_ply(str(path), **kw)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg, msg
    assert isinstance(e.value, ValueError)
    return msg


def test_errors(tmp_path):
    good = tmp_path / "good.ply"
    write_ply(str(good), random_params(n=10, degree=1))
    data = good.read_bytes()

    _one_line_error(tmp_path / "missing.ply", "no such file")
    (tmp_path / "empty.ply").write_bytes(b"")
    _one_line_error(tmp_path / "empty.ply", "not a PLY file")
    (tmp_path / "text.ply").write_bytes(b"hello world\n" * 10)
    _one_line_error(tmp_path / "text.ply", "not a PLY file")
    (tmp_path / "trunc.ply").write_bytes(data[:-5])
    _one_line_error(tmp_path / "trunc.ply", "truncated data")
    head_only = data.split(b"end_header")[0]
    (tmp_path / "head.ply").write_bytes(head_only)
    _one_line_error(tmp_path / "head.ply", "truncated header")
    (tmp_path / "fmt.ply").write_bytes(data.replace(b"binary_little_endian", b"binary_middle_endian"))
    _one_line_error(tmp_path / "fmt.ply", "unsupported PLY format")

    cols = tdgs_columns(3, 1)
    no_x = {k: v for k, v in cols.items() if k != "x"}
    hand_ply(str(tmp_path / "nox.ply"), no_x)
    _one_line_error(tmp_path / "nox.ply", "lacks x")
    no_op = {k: v for k, v in cols.items() if k != "opacity"}
    hand_ply(str(tmp_path / "noop.ply"), no_op)
    _one_line_error(tmp_path / "noop.ply", "lacks opacity")
    ten = {k: v for k, v in cols.items()}
    ten["f_rest_9"] = np.zeros(3)
    hand_ply(str(tmp_path / "rest10.ply"), ten)
    _one_line_error(tmp_path / "rest10.ply", "inconsistent f_rest count 10")
    gap = {k: v for k, v in cols.items() if k != "f_rest_3"}
    gap["f_rest_9"] = np.zeros(3)
    hand_ply(str(tmp_path / "gap.ply"), gap)
    _one_line_error(tmp_path / "gap.ply", "inconsistent f_rest")
    hand_ply(str(tmp_path / "int.ply"), {**cols, "opacity": np.array([0, 128, 255])}, types={"opacity": "uchar"})
    _one_line_error(tmp_path / "int.ply", "'opacity' has an integer type")
    nan = dict(cols)
    nan["scale_1"] = np.array([0.0, np.nan, 0.0])
    hand_ply(str(tmp_path / "nan.ply"), nan)
    _one_line_error(tmp_path / "nan.ply", "log_scales contains NaN")
    hand_ply(str(tmp_path / "ascii_short.ply"), cols, fmt="ascii")
    text = (tmp_path / "ascii_short.ply").read_bytes()
    (tmp_path / "ascii_short.ply").write_bytes(text[: text.index(b"end_header\n") + 11] + text.splitlines(True)[-4])
    _one_line_error(tmp_path / "ascii_short.ply", "truncated data")


def test_write_rejects_bad_input(tmp_path):
    p = random_params(n=4, degree=1)
    with pytest.raises(ValueError, match="sh has 5 coefficients"):
        write_ply(str(tmp_path / "a.ply"), {**p, "sh": np.zeros((4, 5, 3), np.float32)})
    with pytest.raises(ValueError, match="lack"):
        write_ply(str(tmp_path / "a.ply"), {k: v for k, v in p.items() if k != "refl_logits"})
    with pytest.raises(ValueError, match="quats has shape"):
        write_ply(str(tmp_path / "a.ply"), {**p, "quats": np.zeros((4, 3), np.float32)})
    assert os.listdir(tmp_path) == []
