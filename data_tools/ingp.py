"""instant-ngp-style scenes: one ``transforms.json`` (instant-ngp, nerfstudio and COLMAP2NeRF write it).

Layout::

    scene/
      transforms.json   {"fl_x": 1100, "fl_y": 1100, "cx": 640, "cy": 360, "w": 1280, "h": 720,
                         "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0, "aabb_scale": 16,
                         "frames": [{"file_path": "images/0001.jpg", "transform_matrix": [[...] x4]}, ...]}
      images/0001.jpg ...   paths relative to the json (RGB or RGBA)
      masks/0001.png ...    optional, 1 = foreground: a frame's "mask_path" (nerfstudio), else the image's stem
                            in ``masks/`` (``masks_N`` for an ``images_N`` folder) when that folder exists

Conventions:

* Intrinsics per frame: each of ``fl_x fl_y cx cy w h k1 k2 k3 p1 p2 camera_angle_x camera_angle_y`` is taken
  from the frame when it has it, else from the top level (``null`` counts as absent). ``w``/``h`` missing: the image's size (given: it
  must match). ``fl_x`` missing: ``0.5 w / tan(0.5 camera_angle_x)``; ``fl_y`` missing:
  ``0.5 h / tan(0.5 camera_angle_y)``, else ``fl_x``. ``cx``/``cy`` missing: ``w / 2``, ``h / 2``. ``cx, cy``
  are read as pixel coordinates with pixel centres at +0.5 (instant-ngp and nerfstudio generate rays through
  ``pixel + 0.5``), warpgs' convention: no shift.
* Distortion: OpenCV's radial-tangential model ``(k1, k2, p1, p2[, k3])`` (absent keys are 0). Cameras with a
  non-zero coefficient are undistorted with OpenCV (:func:`~warpgs.data_tools.images.opencv_undistorter`;
  the map is computed once per distinct camera, i.e. per distinct (w, h, fl_x, fl_y, cx, cy, k1, k2, p1, p2,
  k3)); the output keeps the same size and pinhole ``K`` (no zoom or crop). Output pixels whose source lies
  outside the distorted image are filled with the background colour (and are 0 in a mask). Fisheye models
  (``"is_fisheye": true``, nerfstudio's ``"camera_model": "OPENCV_FISHEYE"`` / ``"EQUIRECTANGULAR"``) are
  refused.
* ``transform_matrix`` is camera-to-world with NeRF / OpenGL camera axes (x right, y up, z back), converted
  as in the Blender loader (:func:`~warpgs.data_tools.blender.c2w_blender_to_viewmat`). The world frame is the
  file's: ``aabb_scale``, ``scale``, ``offset`` and instant-ngp's internal axis swap are not applied.
* RGBA images are composited onto ``background`` (default **black**, instant-ngp's own default for
  training is random; black is deterministic), at full resolution before undistortion, and their alpha
  is kept in :attr:`View.alpha` (a mask replaces it).
* Split: frames sorted by their file path (relative to the json); every ``test_every``-th is a test view
  (a ``transforms_test.json`` is not part of the instant-ngp format). Views are named by the image file's
  stem (by the path relative to the json, without extension, when stems collide).
* ``resolution=K`` downscales after undistortion, intrinsics scaled per axis.
* Random initial points (:mod:`.frustum_init`) in the training cameras' common view region.
"""

from __future__ import annotations

import math
import os
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from warpgs.camera import Camera
from warpgs.dataset import Dataset, DatasetError, View

from . import images as im
from .blender import _parse_background, _read_json, _resolve_image, frame_viewmat
from .frustum_init import DEFAULT_POINTS, frustum_init

TRANSFORMS = "transforms.json"
_INTRINSIC_KEYS = ("fl_x", "fl_y", "cx", "cy", "w", "h", "camera_angle_x", "camera_angle_y")
_DIST_KEYS = ("k1", "k2", "p1", "p2", "k3")  # OpenCV order
_REFUSED_MODELS = ("OPENCV_FISHEYE", "FISHEYE", "EQUIRECTANGULAR", "FISHEYE624")


def is_ingp(path) -> bool:
    return os.path.isfile(os.path.join(os.fspath(path), TRANSFORMS))


def _number(v, key: str, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise DatasetError(f"{where}: '{key}' must be a finite number, got {v!r}")
    return float(v)


def _get(fr: dict, meta: dict, key: str, where: str, jfile: str):
    if fr.get(key) is not None:
        return _number(fr[key], key, where)
    if meta.get(key) is not None:
        return _number(meta[key], key, jfile)
    return None  # absent or null


def _size(v, key, where) -> int | None:
    if v is None:
        return None
    if v != int(v) or v <= 0:
        raise DatasetError(f"{where}: '{key}' must be a positive integer, got {v!r}")
    return int(v)


def _parse_frame(i: int, fr, meta: dict, root: str, jfile: str) -> dict:
    where = f"{jfile}: frame {i}"
    if not isinstance(fr, dict) or not isinstance(fr.get("file_path"), str) or not fr["file_path"]:
        raise DatasetError(f"{where}: missing 'file_path'")
    file = _resolve_image(root, fr["file_path"])
    where = f"{file} (frame {i} of {jfile})"
    for d in (fr, meta):
        model = d.get("camera_model")
        if model is not None and (not isinstance(model, str) or model.upper() in _REFUSED_MODELS):
            raise DatasetError(f"{where}: camera_model {model!r} is not supported (pinhole with OpenCV k1, k2, "
                               f"p1, p2, k3 distortion only)")  # fmt: skip
        if d.get("is_fisheye"):
            raise DatasetError(f"{where}: fisheye cameras ('is_fisheye') are not supported")
    vals = {k: _get(fr, meta, k, where, jfile) for k in _INTRINSIC_KEYS + _DIST_KEYS}
    w, h = _size(vals["w"], "w", where), _size(vals["h"], "h", where)
    for key in ("camera_angle_x", "camera_angle_y"):
        a = vals[key]
        if a is not None and not 0.0 < a < math.pi:
            raise DatasetError(f"{where}: '{key}' must be in (0, pi) radians, got {a!r}")
    if vals["fl_x"] is None and vals["camera_angle_x"] is None:
        raise DatasetError(f"{where}: no focal length (needs 'fl_x' or 'camera_angle_x', per frame or global)")
    for key in ("fl_x", "fl_y"):
        if vals[key] is not None and vals[key] <= 0:
            raise DatasetError(f"{where}: '{key}' must be positive, got {vals[key]!r}")
    viewmat = frame_viewmat(fr, where)
    mask = None
    if fr.get("mask_path") is not None:
        if not isinstance(fr["mask_path"], str) or not fr["mask_path"]:
            raise DatasetError(f"{where}: 'mask_path' must be a non-empty string")
        mask = os.path.normpath(os.path.join(root, fr["mask_path"]))
    rel = os.path.relpath(file, root).replace(os.sep, "/")
    return dict(file=file, rel=rel, viewmat=viewmat, w=w, h=h, vals=vals, mask=mask, where=where,
                frame=f"frame {i} of {jfile}")


def _intrinsics(vals: dict, W: int, H: int) -> tuple[np.ndarray, tuple[float, ...]]:
    """(K [3, 3], distortion (k1, k2, p1, p2, k3)) for an image of W x H."""
    fx = vals["fl_x"] if vals["fl_x"] is not None else 0.5 * W / math.tan(0.5 * vals["camera_angle_x"])
    if vals["fl_y"] is not None:
        fy = vals["fl_y"]
    elif vals["camera_angle_y"] is not None:
        fy = 0.5 * H / math.tan(0.5 * vals["camera_angle_y"])
    else:
        fy = fx
    cx = vals["cx"] if vals["cx"] is not None else 0.5 * W
    cy = vals["cy"] if vals["cy"] is not None else 0.5 * H
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    dist = tuple(0.0 if vals[k] is None else vals[k] for k in _DIST_KEYS)
    return K, dist


def load_ingp(path, resolution: int = 1, test_every: int | None = 8, masks: bool = True, background=None, *,
              init_points: int = DEFAULT_POINTS, seed: int = 0, num_workers: int | None = None,
              images: str | None = None) -> Dataset:  # fmt: skip
    """Load an instant-ngp-style scene folder (``transforms.json``; layout and conventions in the module
    docstring).

    Args:
        path: the scene folder (it must hold ``transforms.json``).
        resolution: integer downscale factor K >= 1 applied on load, after undistortion.
        test_every: every ``test_every``-th frame sorted by file path is a test view (0 / None: none).
        masks: load masks (a frame's ``mask_path``, else ``masks/<stem>.*``) into :attr:`View.alpha`.
        background: ``"white"``, ``"black"`` or (r, g, b) for compositing RGBA images; default black.
        init_points, seed: the random initial points (:func:`~warpgs.data_tools.frustum_init.frustum_init`,
            in :attr:`Dataset.points`, grey colours).
        num_workers: threads decoding images (default ``min(8, cpu_count)``).
        images: not supported (each frame names its image file): anything but None is a DatasetError; it is
            accepted so that a generic ``load_dataset(path, images=...)`` fails with a clear message.

    ``Dataset.format == "ingp"``; train and test each sorted by file path.

    Raises:
        DatasetError: one line naming the file: folder or ``transforms.json`` missing, invalid JSON, no
            frames, a frame without ``file_path`` / focal length / valid ``transform_matrix`` (NaN, singular,
            non-rigid), non-numeric intrinsics or distortion, an unsupported camera model, a missing or
            unreadable image, an image whose size differs from ``w``/``h``, a missing or mis-sized mask, a
            frame listed twice, no training view after the split.
    """
    resolution = im.check_resolution(resolution)
    bg = np.zeros(3, np.float32) if background is None else _parse_background(background)
    root, jfile = im.scene_file(path, TRANSFORMS, "an instant-ngp")
    if images is not None:
        raise DatasetError(f"{jfile}: an image folder ({images!r}) cannot be chosen for an instant-ngp scene "
                           f"(each frame's file_path names its image)")  # fmt: skip
    meta = _read_json(jfile)
    frames = meta.get("frames")
    if not isinstance(frames, list):
        raise DatasetError(f"{jfile}: missing or invalid 'frames' list")
    if not frames:
        raise DatasetError(f"{jfile}: 'frames' is empty")
    items = [_parse_frame(i, fr, meta, root, jfile) for i, fr in enumerate(frames)]
    seen = {}
    for i, it in enumerate(items):
        if it["rel"] in seen:
            raise DatasetError(f"{it['file']}: listed twice in {jfile} (frames {seen[it['rel']]} and {i})")
        seen[it["rel"]] = i
    stems = [os.path.splitext(os.path.basename(it["rel"]))[0] for it in items]
    if len(set(stems)) < len(stems):
        stems = [os.path.splitext(it["rel"])[0] for it in items]
    for it, s in zip(items, stems):
        it["name"] = s
    for it in items:  # before looking for masks: a missing image is the clearer message
        if not os.path.isfile(it["file"]):
            raise DatasetError(f"{it['file']}: image not found ({it['frame']})")

    if masks:
        for it in items:
            if it["mask"] is not None:
                if not os.path.isfile(it["mask"]):
                    raise DatasetError(f"{it['mask']}: mask not found ('mask_path' of {it['where']})")
                continue
            img_parent = os.path.dirname(it["rel"])
            mdir = os.path.join(root, os.path.dirname(img_parent), im.mask_folder_name(img_parent or "images"))
            if os.path.isdir(mdir):
                it["mask"] = im.find_by_stem(mdir, os.path.splitext(os.path.basename(it["rel"]))[0])
                if it["mask"] is None:
                    raise DatasetError(f"{mdir}: no mask for image {it['rel']} (pass masks=False to ignore "
                                       f"the folder)")  # fmt: skip
    else:
        for it in items:
            it["mask"] = None

    undistorters: dict = {}
    lock = threading.Lock()

    def undistorter(K, dist, size):
        key = (size, tuple(np.round(K[:2].reshape(-1), 9)), dist)
        with lock:
            if key not in undistorters:
                undistorters[key] = im.opencv_undistorter(K, dist, size)
            return undistorters[key]

    def work(it):
        file = it["file"]
        rgb, alpha = im.read_rgb(file, bg)
        Hi, Wi = rgb.shape[:2]
        if (it["w"] is not None and it["w"] != Wi) or (it["h"] is not None and it["h"] != Hi):
            want = f"{it['w'] or '?'}x{it['h'] or '?'}"
            raise DatasetError(f"{file}: image is {Wi}x{Hi} but {jfile} says w x h = {want}")
        if it["mask"] is not None:
            m = im.read_mask(it["mask"])
            if m.shape != (Hi, Wi):
                raise DatasetError(f"{it['mask']}: mask is {m.shape[1]}x{m.shape[0]}, its image is {Wi}x{Hi}")
            alpha = m
        K, dist = _intrinsics(it["vals"], Wi, Hi)
        if any(d != 0.0 for d in dist):
            und = undistorter(K, dist, (Wi, Hi))
            rgb = und.apply(rgb, fill=bg)
            alpha = None if alpha is None else und.apply(alpha, fill=0.0)
            K = und.K.copy()
        size = im.downscaled_size(Wi, Hi, resolution)
        if size != (Wi, Hi):
            K = im.scale_intrinsics(K, (Wi, Hi), size)
            rgb = im.resize_area(rgb, size)
            alpha = None if alpha is None else im.resize_area(alpha, size)
        rgb = np.ascontiguousarray(np.clip(rgb, 0.0, None), np.float32)
        if alpha is not None:
            alpha = np.ascontiguousarray(np.clip(alpha, 0.0, 1.0), np.float32)
        try:
            cam = Camera(it["viewmat"], K, size[0], size[1], it["name"])
        except ValueError as e:
            raise DatasetError(f"{it['where']}: invalid camera: {e}") from None
        return View(camera=cam, image=rgb, name=it["name"], alpha=alpha)

    workers = int(num_workers) if num_workers is not None else min(8, os.cpu_count() or 1)
    if workers > 1 and len(items) > 1:
        with ThreadPoolExecutor(max_workers=min(workers, len(items))) as ex:
            views = list(ex.map(work, items))  # re-raises the first failing frame, in listed order
    else:
        views = [work(it) for it in items]

    by_rel = {it["rel"]: v for it, v in zip(items, views)}
    train_rel, test_rel = im.split_every(list(by_rel), test_every)
    train, test = [by_rel[r] for r in train_rel], [by_rel[r] for r in test_rel]
    if not train:
        raise DatasetError(f"{jfile}: {len(items)} frame(s), none left for training after the "
                           f"every-{test_every}th test split (pass test_every=0)")  # fmt: skip
    try:
        pts, cols = frustum_init([v.camera for v in train], init_points, seed=seed)
    except ValueError as e:
        raise DatasetError(f"{jfile}: random initial points: {e}") from None
    return Dataset(train=train, test=test, background=bg, source=root, format="ingp", points=pts,
                   point_colors=cols)  # fmt: skip
