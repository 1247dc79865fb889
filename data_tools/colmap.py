"""COLMAP scenes: a sparse model (``sparse/0`` or ``sparse/``, binary or text, read with pycolmap) + images.

Layout (what COLMAP's mapper, 3DGS' ``convert.py`` and Mip-NeRF 360 produce)::

    scene/
      sparse/0/cameras.bin images.bin points3D.bin   (or .txt; or directly in sparse/; rigs/frames optional)
      images/<name>          the image names of images.bin (may contain sub-folders)
      images_4/<name>        (optional) downscaled copies, picked with ``images="images_4"``
      masks/<stem>.<ext>     (optional) one mask per image, same stem, any image extension (``masks_N`` for
                             ``images_N``); 1 / white = foreground
      test_list.txt          (optional) the test split: one image name per line (with or without extension)

Conventions:

* Poses: pycolmap's ``image.cam_from_world()`` (a :class:`pycolmap.Rigid3d`; a method in pycolmap 4.x, a
  property in some older versions: both are accepted) is world-to-camera with OpenCV camera axes (x right,
  y down, z forward): it *is* our ``viewmat`` (``[R | t]`` plus the row ``0 0 0 1``), no axis flip. Rigs are
  handled by pycolmap (``cam_from_world`` includes the sensor-from-rig transform). Images of the model without
  a pose (not registered) are skipped.
* Pixel coordinates: COLMAP puts pixel centres at +0.5, like warpgs: ``cx, cy`` are used as they are.
* Camera models: every model pycolmap knows.

  - ``SIMPLE_PINHOLE`` (f, cx, cy), ``PINHOLE`` (fx, fy, cx, cy): loaded directly.
  - ``SIMPLE_RADIAL`` (k), ``RADIAL`` (k1, k2), ``OPENCV`` (k1, k2, p1, p2), ``FULL_OPENCV`` (k1, k2, p1, p2,
    k3, k4, k5, k6: OpenCV's rational model) are undistorted with ``cv2.initUndistortRectifyMap`` with the
    OpenCV coefficients ``(k, 0, 0, 0)``, ``(k1, k2, 0, 0)``, ``(k1, k2, p1, p2)``,
    ``(k1, k2, p1, p2, k3, k4, k5, k6)`` (COLMAP's distortion functions are OpenCV's, term by term).
  - ``SIMPLE_RADIAL_FISHEYE`` (k), ``RADIAL_FISHEYE`` (k1, k2), ``OPENCV_FISHEYE`` (k1..k4): the equidistant
    model ``theta_d = theta (1 + k1 theta^2 + ...)``, undistorted with ``cv2.fisheye`` and coefficients
    ``(k, 0, 0, 0)``, ``(k1, k2, 0, 0)``, ``(k1, k2, k3, k4)``.
  - any other perspective model (``FOV``, ``THIN_PRISM_FISHEYE``, ``RAD_TAN_THIN_PRISM_FISHEYE``,
    ``SIMPLE_DIVISION``, ``DIVISION``, ``SIMPLE_FISHEYE``, ``FISHEYE``, ``EUCM``, ...): a generic map, the
    ray of every output pixel projected with pycolmap's ``camera.img_from_cam`` (rays it cannot project are
    not valid). Non-perspective models (``EQUIRECTANGULAR``) are refused.

  The undistorted (pinhole) camera keeps the image size and the model's own ``fx, fy, cx, cy`` (single-focal
  models: ``fx = fy = f``): nothing is zoomed, the recorded K is the model's. Output pixels whose source lies
  outside the captured image (pincushion-like distortion near the border, fisheye periphery) have no data:
  they are set to the background colour and, when the view has an alpha / mask, to alpha 0. Maps are computed
  once per (camera, image size) and shared by its images and masks (bilinear remap).
* Image folders: ``images="images_4"`` picks another folder of the same names; when its images are smaller
  than the COLMAP camera (same aspect ratio within a pixel), the intrinsics are scaled by the size ratio
  (``fx, cx`` by ``w / W``, ``fy, cy`` by ``h / H``) before undistortion, as the reference does implicitly.
  A larger image, or another aspect ratio, is an error.
* ``resolution=K`` then downscales every (undistorted) image by K with ``cv2.INTER_AREA`` to
  ``round(w / K) x round(h / K)``, intrinsics scaled by new / old size (exact; the reference only rescales
  the image size). Masks get the same undistortion and resize.
* Split: names sorted; ``test_list.txt`` in the scene folder when present, else every ``test_every``-th
  (sorted index % test_every == 0; ``test_every=0``: no test views), the reference's ``llffhold = 8``.
* Points: ``points3D`` (sorted by id) xyz (float32) and RGB / 255 into :attr:`Dataset.points` /
  ``point_colors``; a model without points gets :func:`~warpgs.data_tools.frustum_init.frustum_init` points.
* Background: default black (real photos have no alpha). It is used where something is composited: RGBA
  image files (``rgb * a + bg * (1 - a)``, as for Blender scenes), ``mask_background=True`` (images
  composited onto it through their masks), the no-data border of undistorted images, and the renderer's
  background while training. Masks are otherwise only stored in :attr:`View.alpha` (the image is untouched).
"""

from __future__ import annotations

import os
import struct
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from warpgs.camera import Camera
from warpgs.dataset import Dataset, DatasetError, View

from . import images as imgs
from .blender import _parse_background

PINHOLE_MODELS = ("SIMPLE_PINHOLE", "PINHOLE")
OPENCV_MODELS = ("SIMPLE_RADIAL", "RADIAL", "OPENCV", "FULL_OPENCV")
FISHEYE_MODELS = ("SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE", "OPENCV_FISHEYE")
SPLIT_FILE = "test_list.txt"
_MODEL_FILES = ("cameras", "images", "points3D")


# ---------------------------------------------------------------------------------------------- model files


def find_sparse(root: str) -> str:
    """The model folder: ``root/sparse/0`` when it holds ``cameras.bin``/``cameras.txt``, else ``root/sparse``
    when it does; else :class:`DatasetError`."""
    for d in (os.path.join(root, "sparse", "0"), os.path.join(root, "sparse")):
        if any(os.path.isfile(os.path.join(d, f"cameras.{e}")) for e in ("bin", "txt")):
            return d
    raise DatasetError(f"{os.path.join(root, 'sparse')}: no COLMAP model (looked for sparse/0/cameras.bin|txt "
                       "and sparse/cameras.bin|txt)")  # fmt: skip


def _model_ext(sparse: str) -> str:
    return "bin" if os.path.isfile(os.path.join(sparse, "cameras.bin")) else "txt"


def _model_names() -> set[str]:
    import pycolmap

    return {m for m in dir(pycolmap.CameraModelId) if m.isupper() and m != "INVALID"}


def _diagnose_cameras(file: str) -> str | None:
    """A precise reason for an unreadable cameras file (unknown model name / id), or None."""
    import pycolmap

    known = _model_names()
    try:
        if file.endswith(".txt"):
            with open(file, encoding="utf-8", errors="replace") as f:
                for n, line in enumerate(f, 1):
                    tok = line.split()
                    if not tok or tok[0].startswith("#"):
                        continue
                    if len(tok) < 4:
                        return f"line {n}: expected 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS...', got {line.strip()!r}"
                    if tok[1] not in known:
                        return (f"line {n}: camera {tok[0]} has unknown camera model {tok[1]!r} "
                                f"(pycolmap knows {', '.join(sorted(known))})")  # fmt: skip
            return None
        with open(file, "rb") as f:
            data = f.read()
        (n,) = struct.unpack_from("<Q", data, 0)
        off = 8
        ids = {getattr(pycolmap.CameraModelId, m).value: m for m in known}
        for _ in range(n):
            cid, mid = struct.unpack_from("<iiQQ", data, off)[:2]
            if mid not in ids:
                return f"camera {cid} has unknown camera model id {mid}"
            nparams = len(pycolmap.Camera.create_from_model_id(cid, getattr(pycolmap.CameraModelId, ids[mid]),
                                                               1.0, 1, 1).params)  # fmt: skip
            off += 24 + 8 * nparams
        return None
    except (OSError, struct.error, ValueError):
        return None


def read_model(sparse: str):
    """``pycolmap.Reconstruction(sparse)``; any failure becomes a one-line :class:`DatasetError` naming the
    model file (for an unknown camera model: the camera and the model name / id)."""
    try:
        import pycolmap
    except ImportError:
        raise DatasetError(f"{sparse}: reading a COLMAP model needs pycolmap (pip install pycolmap)") from None

    ext = _model_ext(sparse)
    missing = [f"{b}.{ext}" for b in _MODEL_FILES if not os.path.isfile(os.path.join(sparse, f"{b}.{ext}"))]
    if missing:
        raise DatasetError(f"{sparse}: incomplete COLMAP model, missing {', '.join(missing)}")
    try:
        rec = pycolmap.Reconstruction(sparse)
    except Exception as e:  # noqa: BLE001 - pycolmap raises ValueError, RuntimeError, IndexError (truncated .bin)
        msg = " ".join(str(e).split()) or type(e).__name__
        cams = os.path.join(sparse, f"cameras.{ext}")
        if "camera model" in msg.lower():
            why = _diagnose_cameras(cams)
            raise DatasetError(f"{cams}: {why or 'unknown camera model'} (pycolmap: {msg})") from None
        if "verifyparams" in msg.lower():
            raise DatasetError(f"{cams}: a camera has the wrong number of parameters for its model "
                               f"(pycolmap: {msg})") from None  # fmt: skip
        raise DatasetError(f"{sparse}: cannot read the COLMAP model ({ext} files corrupt, truncated or "
                           f"inconsistent; pycolmap: {msg})") from None  # fmt: skip
    return rec


# ---------------------------------------------------------------------------------------------- cameras


def _params(cam) -> np.ndarray:
    return np.asarray(cam.params, np.float64).reshape(-1)


def camera_K(cam) -> np.ndarray:
    """The pinhole part of a perspective pycolmap camera: ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` from its
    focal-length and principal-point parameters (single-focal models: fx = fy = f). DatasetError for models
    without them (EQUIRECTANGULAR)."""
    name = cam.model.name
    fi, pi = list(cam.focal_length_idxs()), list(cam.principal_point_idxs())
    if not cam.is_perspective() or not fi or len(pi) != 2:
        raise DatasetError(f"camera {cam.camera_id}: model {name} is not a perspective camera, it cannot be "
                           "undistorted to a pinhole image")  # fmt: skip
    p = _params(cam)
    fx = p[fi[0]]
    fy = p[fi[1]] if len(fi) > 1 else fx
    return np.array([[fx, 0.0, p[pi[0]]], [0.0, fy, p[pi[1]]], [0.0, 0.0, 1.0]])


def opencv_distortion(cam) -> tuple[np.ndarray, bool] | None:
    """``(OpenCV coefficients, fisheye)`` for the models OpenCV handles (see the module docstring), else None
    (pinhole and generic models)."""
    name, p = cam.model.name, _params(cam)
    if name == "SIMPLE_RADIAL":
        return np.array([p[3], 0.0, 0.0, 0.0]), False
    if name == "RADIAL":
        return np.array([p[3], p[4], 0.0, 0.0]), False
    if name == "OPENCV":
        return p[4:8].copy(), False
    if name == "FULL_OPENCV":
        return p[4:12].copy(), False
    if name == "SIMPLE_RADIAL_FISHEYE":
        return np.array([p[3], 0.0, 0.0, 0.0]), True
    if name == "RADIAL_FISHEYE":
        return np.array([p[3], p[4], 0.0, 0.0]), True
    if name == "OPENCV_FISHEYE":
        return p[4:8].copy(), True
    return None


def generic_undistorter(cam, size: tuple[int, int], out_K=None, out_size=None) -> imgs.Undistorter:
    """The undistortion map of any perspective pycolmap camera at image size ``size = (w, h)`` (the camera's
    size or a smaller copy): output K = ``out_K`` (default :func:`camera_K` scaled to ``size``) and size
    ``out_size`` (default ``size``); each output pixel's ray ``K^-1 (u + 0.5, v + 0.5, 1)`` projected with
    ``cam.img_from_cam`` (at the camera's size, then scaled to ``size``)."""
    W, H = int(cam.width), int(cam.height)
    w, h = int(size[0]), int(size[1])
    K = imgs.scale_intrinsics(camera_K(cam), (W, H), (w, h)) if out_K is None else np.asarray(out_K, np.float64)
    ow, oh = (w, h) if out_size is None else (int(out_size[0]), int(out_size[1]))
    u, v = np.meshgrid(np.arange(ow, dtype=np.float64) + 0.5, np.arange(oh, dtype=np.float64) + 0.5)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1).reshape(-1, 3)
    px = np.asarray(cam.img_from_cam(rays), np.float64).reshape(-1, 2)  # +0.5 convention, camera size
    mx = px[:, 0] * (w / W) - 0.5
    my = px[:, 1] * (h / H) - 0.5
    return imgs.Undistorter(mx.reshape(oh, ow), my.reshape(oh, ow), K, (w, h))


def undistorter_for(cam, size: tuple[int, int]) -> imgs.Undistorter | None:
    """None for pinhole models, else the :class:`~data_tools.images.Undistorter` of ``cam`` for images of
    ``size = (w, h)`` (OpenCV for the OpenCV / fisheye models, :func:`generic_undistorter` otherwise)."""
    if cam.model.name in PINHOLE_MODELS:
        return None
    K = imgs.scale_intrinsics(camera_K(cam), (int(cam.width), int(cam.height)), size)
    cv = opencv_distortion(cam)
    if cv is not None:
        dist, fisheye = cv
        if not np.any(dist):
            return None
        return imgs.opencv_undistorter(K, dist, size, fisheye=fisheye)
    return generic_undistorter(cam, size)


def _check_camera(cam, model_file: str):
    name = cam.model.name
    if name not in _model_names():
        raise DatasetError(f"{model_file}: camera {cam.camera_id} has unknown camera model {name!r}")
    if int(cam.width) <= 0 or int(cam.height) <= 0:
        raise DatasetError(f"{model_file}: camera {cam.camera_id} has invalid size {cam.width}x{cam.height}")
    p = _params(cam)
    if not np.all(np.isfinite(p)):
        raise DatasetError(f"{model_file}: camera {cam.camera_id} ({name}) has NaN/Inf parameters")
    K = camera_K(cam) if cam.is_perspective() else None
    if K is None:
        raise DatasetError(f"{model_file}: camera {cam.camera_id}: model {name} is not a perspective camera, "
                           "it cannot be undistorted to a pinhole image")  # fmt: skip
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DatasetError(f"{model_file}: camera {cam.camera_id} ({name}) has a non-positive focal length")


def _pose(image) -> np.ndarray:
    cw = image.cam_from_world
    cw = cw() if callable(cw) else cw
    M = np.eye(4)
    M[:3, :4] = np.asarray(cw.matrix(), np.float64).reshape(3, 4)
    return M


def _has_pose(image) -> bool:
    hp = getattr(image, "has_pose", True)
    return bool(hp() if callable(hp) else hp)


def _read_split_file(file: str) -> list[str]:
    try:
        with open(file, encoding="utf-8") as f:
            return [ln.strip() for ln in f if ln.strip() and not ln.lstrip().startswith("#")]
    except (OSError, UnicodeDecodeError) as e:
        raise DatasetError(f"{file}: cannot read ({e})") from None


# ---------------------------------------------------------------------------------------------- loading


def load_colmap(path, images: str = "images", resolution: int = 1, background=None, test_every: int = 8,
                masks: bool = True, *, mask_background: bool = False,
                num_workers: int | None = None) -> Dataset:  # fmt: skip
    """Load a COLMAP scene folder (layout and conventions: the module docstring).

    Args:
        path: the scene folder (holding ``sparse/``).
        images: the image folder under ``path`` (``"images"``, ``"images_4"``, ...).
        resolution: integer downscale factor K >= 1 applied on load (INTER_AREA, intrinsics scaled).
        background: ``None`` / ``"black"`` (default: black), ``"white"`` or an (r, g, b) triple. Used only where
            something is composited (see the module docstring).
        test_every: every n-th image (sorted by name, index % n == 0) is a test view when there is no
            ``test_list.txt``; 0 / None: no test views.
        masks: load ``masks/`` (``masks_N`` for ``images_N``) into :attr:`View.alpha` when the folder exists
            (images without a mask get none).
        mask_background: composite each image onto ``background`` through its mask (``rgb * m + bg (1 - m)``).
        num_workers: threads decoding images (default ``min(8, cpu_count)``).

    ``Dataset.format == "colmap"``, views named by the image name without extension.

    Raises:
        DatasetError: one line naming the file: no / incomplete / unreadable model, an unknown or
            non-perspective camera model, a camera with the wrong number of parameters, an empty model (no
            registered images), an image listed in the model missing on disk or unreadable, an image larger
            than its camera or of another aspect ratio, images of one camera with different sizes, a mask of
            the wrong size, names in ``test_list.txt`` that are not in the model, a pose that is not rigid.
    """
    root = os.fspath(path)
    resolution = imgs.check_resolution(resolution)
    bg = _parse_background("black" if background is None else background)
    if not os.path.isdir(root):
        raise DatasetError(f"{root}: no such folder" if not os.path.exists(root) else f"{root}: not a folder")
    sparse = find_sparse(root)
    model_file = os.path.join(sparse, f"cameras.{_model_ext(sparse)}")
    images_file = os.path.join(sparse, f"images.{_model_ext(sparse)}")
    rec = read_model(sparse)

    cams = dict(rec.cameras.items())
    for cam in cams.values():
        _check_camera(cam, model_file)
    entries = []  # (name, image)
    for _, im in rec.images.items():
        if not _has_pose(im):
            continue
        if im.camera_id not in cams:
            raise DatasetError(f"{images_file}: image {im.name!r} refers to camera {im.camera_id}, not in the model")
        entries.append((im.name, im))
    if not entries:
        raise DatasetError(f"{sparse}: the COLMAP model has no registered images (empty model)")
    entries.sort(key=lambda e: e[0])
    names = [n for n, _ in entries]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise DatasetError(f"{images_file}: image name {dup!r} appears more than once")

    img_dir = os.path.join(root, images)
    if not os.path.isdir(img_dir):
        raise DatasetError(f"{img_dir}: image folder not found")
    for name, im in entries:
        f = os.path.join(img_dir, name)
        if not os.path.isfile(f):
            raise DatasetError(f"{f}: image {name!r} (image_id {im.image_id} of {images_file}) not found")
    mask_dir = os.path.join(root, imgs.mask_folder_name(images))
    use_masks = bool(masks) and os.path.isdir(mask_dir)

    split_file = os.path.join(root, SPLIT_FILE)
    if os.path.isfile(split_file):
        listed = _read_split_file(split_file)
        by_name = {n: n for n in names}
        by_name.update({os.path.splitext(n)[0]: n for n in names})
        unknown = [t for t in listed if t not in by_name]
        if unknown:
            raise DatasetError(f"{split_file}: {len(unknown)} name(s) not in the COLMAP model, e.g. {unknown[0]!r}")
        test_names = {by_name[t] for t in listed}
    else:
        test_names = set(imgs.split_every(names, test_every)[1])

    cache: dict = {}
    lock = threading.Lock()

    def get_undistorter(cam, size):
        key = (cam.camera_id, size)
        with lock:
            if key not in cache:
                cache[key] = undistorter_for(cam, size)
            return cache[key]

    def work(entry):
        name, im = entry
        file = os.path.join(img_dir, name)
        cam = cams[im.camera_id]
        rgb, alpha = imgs.read_rgb(file, bg)
        h, w = rgb.shape[:2]
        W, H = int(cam.width), int(cam.height)
        aspect_off = abs(W * h / H - w) > 1.0 and abs(H * w / W - h) > 1.0
        if (w, h) != (W, H) and (w > W or h > H or aspect_off):
            raise DatasetError(f"{file}: image is {w}x{h} but its camera {cam.camera_id} ({cam.model.name}) is "
                               f"{W}x{H} (not a downscaled copy of the same aspect ratio)")  # fmt: skip
        mask = None
        if use_masks:
            mfile = imgs.find_by_stem(mask_dir, os.path.splitext(name)[0]) or imgs.find_by_stem(mask_dir, name)
            if mfile is not None:
                mask = imgs.read_mask(mfile)
                if mask.shape != (h, w):
                    raise DatasetError(f"{mfile}: mask is {mask.shape[1]}x{mask.shape[0]}, its image is {w}x{h}")
        if mask is not None:
            alpha = mask
        K = imgs.scale_intrinsics(camera_K(cam), (W, H), (w, h))
        und = get_undistorter(cam, (w, h))
        if und is not None:
            K = und.K
            rgb = und.apply(rgb, fill=bg)
            if alpha is not None:
                alpha = und.apply(alpha, fill=0.0)
        if mask_background and alpha is not None and mask is not None:
            rgb = imgs.composite(rgb, alpha, bg)
        size = imgs.downscaled_size(w, h, resolution)
        if size != (w, h):
            K = imgs.scale_intrinsics(K, (w, h), size)
            rgb = imgs.resize_area(rgb, size)
            if alpha is not None:
                alpha = imgs.resize_area(alpha, size)
        rgb = np.ascontiguousarray(np.clip(rgb.reshape(size[1], size[0], 3), 0.0, None), np.float32)
        if alpha is not None:
            alpha = np.ascontiguousarray(np.clip(alpha.reshape(size[1], size[0]), 0.0, 1.0), np.float32)
        stem = os.path.splitext(name)[0]
        try:
            camera = Camera(_pose(im), K, int(size[0]), int(size[1]), stem)
        except ValueError as e:
            raise DatasetError(f"{images_file}: image {name!r}: invalid camera: {e}") from None
        return (w, h), View(camera=camera, image=rgb, name=stem, alpha=alpha)

    workers = int(num_workers) if num_workers is not None else min(8, os.cpu_count() or 1)
    if workers > 1 and len(entries) > 1:
        with ThreadPoolExecutor(max_workers=min(workers, len(entries))) as ex:
            loaded = list(ex.map(work, entries))  # re-raises the first failure, in name order
    else:
        loaded = [work(e) for e in entries]

    first = {}
    for (name, im), (size, _) in zip(entries, loaded):
        if im.camera_id not in first:
            first[im.camera_id] = (size, name)
        elif first[im.camera_id][0] != size:
            (w0, h0), n0 = first[im.camera_id]
            raise DatasetError(f"{os.path.join(img_dir, name)}: image is {size[0]}x{size[1]} but {n0} of the same "
                               f"camera {im.camera_id} is {w0}x{h0}")  # fmt: skip

    train = [v for (name, _), (_, v) in zip(entries, loaded) if name not in test_names]
    test = [v for (name, _), (_, v) in zip(entries, loaded) if name in test_names]
    if not train:
        raise DatasetError(f"{root}: no training views (all {len(test)} images are in the test split)")

    points = colors = None
    if rec.num_points3D() > 0:
        pts = [p for _, p in sorted(rec.points3D.items())]  # by point3D_id: deterministic
        points = np.array([p.xyz for p in pts], np.float64).reshape(-1, 3).astype(np.float32)
        colors = (np.array([p.color for p in pts], np.float64).reshape(-1, 3) / 255.0).astype(np.float32)
        ok = np.all(np.isfinite(points), axis=1)
        points, colors = points[ok], colors[ok]
    if points is None or len(points) == 0:  # a model without points: sample the cameras' common view region
        from .frustum_init import frustum_init

        points, colors = frustum_init([v.camera for v in train])
    return Dataset(train=train, test=test, background=bg, source=root, format="colmap", points=points,
                   point_colors=colors)  # fmt: skip
