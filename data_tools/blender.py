"""Blender / NeRF-synthetic / Shiny-Blender scenes: ``transforms_{train,val,test}.json`` + RGBA PNGs.

Layout (the NeRF-synthetic format, also Ref-NeRF's Shiny Blender and our built-in scenes)::

    scene/
      transforms_train.json   {"camera_angle_x": 0.69, ["w": 800, "h": 800,]
                               "frames": [{"file_path": "./train/r_0", "transform_matrix": [[...] x4]}, ...]}
      transforms_val.json     (optional)
      transforms_test.json    (optional; missing: the test split is the val split, else empty)
      train/r_0.png ...       8- or 16-bit RGBA (RGB accepted: then no alpha)
      test/r_0_normal.png     (optional) world-space normals, n * 0.5 + 0.5, 8- or 16-bit (Shiny Blender)
      envmap_gt.exr           (optional) ground-truth environment map (our built-in scenes write one)

Conventions (the same as the reference 3DGS loader, ``readCamerasFromTransforms``):

* ``transform_matrix`` is camera-to-world with Blender/OpenGL camera axes (x right, y up, z back). It becomes
  our world-to-camera OpenCV ``viewmat`` (x right, y down, z forward) by negating the camera's y and z axes
  (``c2w[:3, 1:3] *= -1``) and inverting.
* ``fx = fy = 0.5 W / tan(0.5 camera_angle_x)`` (a per-frame ``camera_angle_x`` overrides the global one),
  ``cx = W / 2``, ``cy = H / 2``. warpgs puts pixel centres at +0.5 (pixel column i covers [i, i + 1)), so
  ``cx = W / 2`` is exactly the geometric image centre, where Blender puts the principal point.
* ``resolution=K`` downscales every image by K on load (``cv2.INTER_AREA``) to ``round(W / K) x round(H / K)``
  (K need not divide the size); ``fx, cx`` are scaled by ``W' / W`` and ``fy, cy`` by ``H' / H``.
* RGBA images are composited onto the background once, at full resolution, ``rgb * a + bg * (1 - a)`` (then
  resized: area averaging commutes with compositing), and ``alpha`` is kept in :attr:`View.alpha`.
* ``<name>_normal.png`` next to an image (any split) is loaded into :attr:`View.normal` as unit vectors,
  zero where alpha == 0 (and where the decoded vector is zero).
"""

from __future__ import annotations

import json
import math
import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from warpgs.camera import Camera
from warpgs.dataset import Dataset, DatasetError, View

SPLITS = ("train", "val", "test")
_IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".exr", ".tif", ".tiff", ".bmp", ".webp")
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def transforms_path(path: str, split: str) -> str:
    return os.path.join(path, f"transforms_{split}.json")


def is_blender(path: str) -> bool:
    return os.path.isfile(transforms_path(path, "train"))


def _parse_background(background) -> np.ndarray:
    if isinstance(background, str):
        named = {"white": (1.0, 1.0, 1.0), "black": (0.0, 0.0, 0.0)}
        if background not in named:
            raise ValueError(f"background must be 'white', 'black' or an (r, g, b) triple, got {background!r}")
        return np.asarray(named[background], np.float32)
    bg = np.asarray(background, np.float64).reshape(-1)
    if bg.shape != (3,) or not np.all(np.isfinite(bg)):
        raise ValueError(f"background must be 'white', 'black' or a finite (r, g, b) triple, got {background!r}")
    return bg.astype(np.float32)


def c2w_blender_to_viewmat(c2w) -> np.ndarray:
    """Blender/OpenGL camera-to-world (x right, y up, z back) -> OpenCV world-to-camera 4x4 (float64).
    Raises ``numpy.linalg.LinAlgError`` for a singular matrix."""
    m = np.array(c2w, np.float64)
    m[:3, 1:3] *= -1.0
    return np.linalg.inv(m)


def frame_viewmat(fr: dict, where: str) -> np.ndarray:
    """World-to-camera (OpenCV) viewmat of a NeRF-style frame's ``transform_matrix`` (camera-to-world, OpenGL
    axes; 3x4 or 4x4), validated: numeric, finite, invertible, rigid. ``where`` names the frame in errors."""
    try:
        c2w = np.array(fr["transform_matrix"], np.float64)
    except KeyError:
        raise DatasetError(f"{where}: missing 'transform_matrix'") from None
    except (TypeError, ValueError):
        raise DatasetError(f"{where}: 'transform_matrix' is not a numeric matrix") from None
    if c2w.shape == (3, 4):
        c2w = np.vstack([c2w, [0.0, 0.0, 0.0, 1.0]])
    if c2w.shape != (4, 4):
        raise DatasetError(f"{where}: 'transform_matrix' must be 4x4, got shape {c2w.shape}")
    if not np.all(np.isfinite(c2w)):
        raise DatasetError(f"{where}: 'transform_matrix' contains NaN or Inf")
    if np.abs(c2w[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-4:
        raise DatasetError(f"{where}: 'transform_matrix' last row is {c2w[3].tolist()}, expected [0, 0, 0, 1]")
    try:
        viewmat = c2w_blender_to_viewmat(c2w)
    except np.linalg.LinAlgError:
        raise DatasetError(f"{where}: 'transform_matrix' is singular") from None
    R = viewmat[:3, :3]  # the test Camera applies, before any image is decoded
    if abs(np.linalg.det(R) - 1.0) > 1e-3 or np.abs(R @ R.T - np.eye(3)).max() > 1e-3:
        raise DatasetError(f"{where}: 'transform_matrix' is not a rigid transform (its 3x3 part is scaled, "
                           f"sheared or mirrored: det {np.linalg.det(c2w[:3, :3]):.4g})")  # fmt: skip
    return viewmat


def read_image(file: str) -> np.ndarray:
    """Decode an 8/16-bit (or float) image once with OpenCV: float32 [H, W, 3] RGB or [H, W, 4] RGBA in [0, 1].
    Raises :class:`DatasetError` naming the file when it is missing, empty, truncated or not an image."""
    import cv2

    try:
        with open(file, "rb") as f:
            data = f.read()
    except FileNotFoundError:
        raise DatasetError(f"{file}: image not found") from None
    except OSError as e:
        raise DatasetError(f"{file}: cannot read image ({e.strerror or e})") from None
    if not data:
        raise DatasetError(f"{file}: empty image file")
    raw = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.size == 0:
        if data.startswith(_PNG_SIGNATURE) and b"IEND" not in data:
            raise DatasetError(f"{file}: truncated PNG ({len(data)} bytes, no IEND chunk)")
        raise DatasetError(f"{file}: not a readable image (corrupt, truncated or unsupported format)")
    if raw.ndim == 2:
        raw = raw[..., None]
    if raw.shape[2] == 1:
        raw = np.repeat(raw, 3, axis=2)
    elif raw.shape[2] == 2:  # grey + alpha
        raw = np.concatenate([np.repeat(raw[..., :1], 3, axis=2), raw[..., 1:]], axis=2)
    elif raw.shape[2] == 3:
        raw = raw[..., ::-1]  # BGR -> RGB
    elif raw.shape[2] == 4:
        raw = raw[..., [2, 1, 0, 3]]  # BGRA -> RGBA
    else:
        raise DatasetError(f"{file}: unsupported channel count {raw.shape[2]}")
    if raw.dtype == np.uint8:
        img = raw.astype(np.float32) * np.float32(1.0 / 255.0)
    elif raw.dtype == np.uint16:
        img = raw.astype(np.float32) * np.float32(1.0 / 65535.0)
    elif raw.dtype in (np.float32, np.float64):
        img = raw.astype(np.float32)
        if not np.all(np.isfinite(img)):
            raise DatasetError(f"{file}: image contains NaN or Inf values")
    else:
        raise DatasetError(f"{file}: unsupported pixel type {raw.dtype}")
    return np.ascontiguousarray(img)


def _resolve_image(root: str, file_path: str) -> str:
    """``file_path`` as written if that file exists, else with ``.png`` appended when it has no image
    extension (the reference loader always appends ``.png``: ``"./train/r_0"`` -> ``train/r_0.png``). A file
    that exists under neither name is reported under the name it was expected to have."""
    p = os.path.normpath(os.path.join(root, file_path))
    if os.path.isfile(p) or os.path.splitext(p)[1].lower() in _IMAGE_EXTS:
        return p
    return p + ".png"


def _normal_path(image_file: str) -> str:
    stem, _ = os.path.splitext(image_file)
    return stem + "_normal.png"


def _resize(a: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    import cv2

    out = cv2.resize(a, size, interpolation=cv2.INTER_AREA)
    if a.ndim == 3 and out.ndim == 2:
        out = out[..., None]
    return out


def _unit(n: np.ndarray, valid: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    ok = valid[..., None] & (norm > 1e-6)
    return np.where(ok, n / np.maximum(norm, 1e-12), 0.0).astype(np.float32)


def _load_frame(file: str, bg: np.ndarray, resolution: int, expected_size):
    """Decode + composite + normals + resize one frame. Returns (original (W, H), image, alpha, normal)."""
    img = read_image(file)
    H, W = img.shape[:2]
    if expected_size is not None and any(e is not None and e != a for e, a in zip(expected_size, (W, H))):
        want = "x".join("?" if e is None else str(e) for e in expected_size)
        raise DatasetError(f"{file}: image is {W}x{H} but the json's w/h say {want}")
    alpha = None
    if img.shape[2] == 4:
        alpha = np.clip(img[..., 3], 0.0, 1.0)
        rgb = img[..., :3] * alpha[..., None] + bg * (1.0 - alpha[..., None])
    else:
        rgb = img
    normal = None
    npath = _normal_path(file)
    if os.path.isfile(npath):
        nimg = read_image(npath)
        if nimg.shape[:2] != (H, W):
            raise DatasetError(f"{npath}: normal map is {nimg.shape[1]}x{nimg.shape[0]}, its image is {W}x{H}")
        valid = np.ones((H, W), bool) if alpha is None else alpha > 0
        normal = _unit(nimg[..., :3] * 2.0 - 1.0, valid)
    size = (max(1, round(W / resolution)), max(1, round(H / resolution)))
    if size != (W, H):
        rgb = _resize(rgb, size)
        if alpha is not None:
            alpha = _resize(alpha, size)
        if normal is not None:  # averaged with zeros outside the mask only: directions are not biased
            valid = np.ones(normal.shape[:2], bool) if alpha is None else alpha > 0
            normal = _unit(_resize(normal, size).reshape(size[1], size[0], 3), valid)
    rgb = np.ascontiguousarray(np.clip(rgb, 0.0, None).reshape(size[1], size[0], 3), np.float32)
    if alpha is not None:
        alpha = np.ascontiguousarray(alpha.reshape(size[1], size[0]), np.float32)
    return (W, H), rgb, alpha, normal


def _read_json(file: str) -> dict:
    try:
        with open(file, encoding="utf-8") as f:
            meta = json.load(f)
    except FileNotFoundError:
        raise DatasetError(f"{file}: not found") from None
    except json.JSONDecodeError as e:
        raise DatasetError(f"{file}: invalid JSON ({e})") from None
    except (OSError, UnicodeDecodeError) as e:
        raise DatasetError(f"{file}: cannot read ({e})") from None
    if not isinstance(meta, dict):
        raise DatasetError(f"{file}: expected a JSON object at the top level, got {type(meta).__name__}")
    return meta


def _angle(value, where: str) -> float:
    try:
        a = float(value)
    except (TypeError, ValueError):
        raise DatasetError(f"{where}: camera_angle_x must be a number, got {value!r}") from None
    if not (math.isfinite(a) and 0.0 < a < math.pi):
        raise DatasetError(f"{where}: camera_angle_x must be in (0, pi) radians, got {value!r}")
    return a


def _size_from_json(meta: dict, jfile: str):
    def get(key):
        if key not in meta:
            return None
        v = meta[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or v != int(v) or v <= 0:
            raise DatasetError(f"{jfile}: '{key}' must be a positive integer, got {v!r}")
        return int(v)

    return get("w"), get("h")


def _load_split(root: str, split: str, bg: np.ndarray, resolution: int, workers: int) -> list[View]:
    jfile = transforms_path(root, split)
    meta = _read_json(jfile)
    frames = meta.get("frames")
    if not isinstance(frames, list):
        raise DatasetError(f"{jfile}: missing or invalid 'frames' list")
    jw, jh = _size_from_json(meta, jfile)
    expected = (jw, jh) if jw is not None or jh is not None else None

    items = []  # (file, viewmat, angle)
    for i, fr in enumerate(frames):
        where = f"{jfile}: frame {i}"
        if not isinstance(fr, dict) or not isinstance(fr.get("file_path"), str) or not fr["file_path"]:
            raise DatasetError(f"{where}: missing 'file_path'")
        file = _resolve_image(root, fr["file_path"])
        where = f"{file} (frame {i} of {jfile})"
        if "camera_angle_x" in fr:
            angle = _angle(fr["camera_angle_x"], where)
        elif "camera_angle_x" in meta:
            angle = _angle(meta["camera_angle_x"], jfile)
        else:
            raise DatasetError(f"{jfile}: missing 'camera_angle_x' (needed by frame {i}, {file})")
        viewmat = frame_viewmat(fr, where)
        items.append((file, viewmat, angle))

    def work(item):
        return _load_frame(item[0], bg, resolution, expected)

    if workers > 1 and len(items) > 1:
        with ThreadPoolExecutor(max_workers=min(workers, len(items))) as ex:
            loaded = list(ex.map(work, items))  # re-raises the first failing frame, in listed order
    else:
        loaded = [work(it) for it in items]

    views = []
    ref_size = ref_file = None
    for (file, viewmat, angle), ((W, H), rgb, alpha, normal) in zip(items, loaded):
        if ref_size is None:
            ref_size, ref_file = (W, H), file
        elif (W, H) != ref_size:
            raise DatasetError(f"{file}: image is {W}x{H} but the other images of the '{split}' split are "
                               f"{ref_size[0]}x{ref_size[1]} (e.g. {os.path.basename(ref_file)})")  # fmt: skip
        h2, w2 = rgb.shape[:2]
        f = 0.5 * W / math.tan(0.5 * angle)
        sx, sy = w2 / W, h2 / H
        K = np.array([[f * sx, 0.0, 0.5 * W * sx], [0.0, f * sy, 0.5 * H * sy], [0.0, 0.0, 1.0]])
        name = os.path.splitext(os.path.basename(file))[0]
        try:
            cam = Camera(viewmat, K, int(w2), int(h2), name)
        except ValueError as e:
            raise DatasetError(f"{file} (in {jfile}): invalid camera pose: {e}") from None
        views.append(View(camera=cam, image=rgb, name=name, alpha=alpha, normal=normal))
    return views


def _split_names(spec) -> tuple[str, ...]:
    if spec is None:
        return ()
    names = (spec,) if isinstance(spec, str) else tuple(spec)
    for s in names:
        if not isinstance(s, str) or not s:
            raise ValueError(f"split names must be non-empty strings, got {s!r}")
    return names


def load_blender(path, background="white", resolution: int = 1, splits=("train", "test"), *,
                 num_workers: int | None = None) -> Dataset:  # fmt: skip
    """Load a Blender / NeRF-synthetic / Shiny-Blender scene folder (see the module docstring for the layout
    and the camera conventions).

    Args:
        path: the scene folder (it must hold ``transforms_train.json``).
        background: ``"white"``, ``"black"`` or an (r, g, b) triple in [0, 1]: what RGBA images are
            composited onto (RGB-only images are used as they are, with ``alpha=None``).
        resolution: integer downscale factor K >= 1 (images ``round(W / K) x round(H / K)``, INTER_AREA).
        splits: ``(train, test)``: which ``transforms_<split>.json`` make :attr:`Dataset.train` and
            :attr:`Dataset.test`; each a split name or a tuple of names (concatenated in that order, e.g.
            ``(("train", "val"), "test")``), the test entry may be ``None`` / left out for no test views.
            The default test split ``"test"`` falls back to ``"val"`` when ``transforms_test.json`` does not
            exist, and to no test views when neither exists; any other missing split is an error.
        num_workers: threads decoding images (default ``min(8, cpu_count)``; OpenCV releases the GIL).

    Views are named by the image file's stem (``"r_0"``) and kept in the order the json lists them.
    ``Dataset.format == "blender"``, ``source == path``, ``envmap_gt`` is ``<path>/envmap_gt.exr`` when that
    file exists, ``points`` is None (initialise from random points).

    Raises:
        DatasetError: one line naming the offending file: folder or ``transforms_train.json`` missing, invalid
            JSON, missing ``camera_angle_x``, a missing / unreadable / truncated image, an image whose size
            differs from the others of its split or from the json's ``w``/``h``, a pose with NaN/Inf, a
            singular or non-rigid (scaled, sheared, mirrored) ``transform_matrix``.
    """
    root = os.fspath(path)
    if not isinstance(resolution, (int, np.integer)) or isinstance(resolution, bool) or resolution < 1:
        raise ValueError(f"resolution must be an integer >= 1 (downscale factor), got {resolution!r}")
    bg = _parse_background(background)
    if not os.path.isdir(root):
        raise DatasetError(f"{root}: no such folder" if not os.path.exists(root) else f"{root}: not a folder")
    if not is_blender(root):
        present = sorted(f for f in os.listdir(root) if f.startswith("transforms") and f.endswith(".json"))
        extra = f" (found {', '.join(present)})" if present else ""
        raise DatasetError(f"{transforms_path(root, 'train')}: not found, not a Blender scene folder{extra}")
    if isinstance(splits, str):
        splits = (splits,)
    splits = tuple(splits)
    if not 1 <= len(splits) <= 2:
        raise ValueError(f"splits must be (train, test), got {splits!r}")
    train_names = _split_names(splits[0])
    test_names = _split_names(splits[1]) if len(splits) > 1 else ()
    if not train_names:
        raise ValueError("splits: the train entry names no split")
    if test_names == ("test",) and not os.path.isfile(transforms_path(root, "test")):
        test_names = ("val",) if os.path.isfile(transforms_path(root, "val")) else ()
    workers = int(num_workers) if num_workers is not None else min(8, os.cpu_count() or 1)

    def load(names):
        return [v for s in names for v in _load_split(root, s, bg, int(resolution), workers)]

    train, test = load(train_names), load(test_names)
    if not train:
        raise DatasetError(f"{transforms_path(root, train_names[0])}: no frames (no training views)")
    env = os.path.join(root, "envmap_gt.exr")
    return Dataset(train=train, test=test, background=bg, source=root, format="blender", points=None,
                   envmap_gt=env if os.path.isfile(env) else None)  # fmt: skip
