"""Structure from motion with pycolmap: a folder of photos -> a COLMAP dataset that ``warpgs train`` reads.

``prepare(photos, out, PrepareOptions(...))`` runs five stages, each with a progress bar:

1. reading: every photo directly in the folder (:data:`PHOTO_EXTS`, any case; sub-folders and other files are
   ignored) is decoded once, so that an unreadable file is reported by name before COLMAP skips it silently;
   with one shared camera (the default) all photos must have one size.
2. features: COLMAP's SIFT (``max_image_size``, ``max_features``), all photos sharing one camera of model
   ``camera_model`` (COLMAP's default SIMPLE_RADIAL, focal length from EXIF when present) unless
   ``single_camera=False`` (one camera per photo).
3. matching: ``matcher="exhaustive"`` (every pair; sets of up to a few hundred photos) or ``"sequential"``
   (each photo with the next ``sequential_overlap`` in name order and COLMAP's quadratic overlap: video
   frames); matches verified by two-view geometry.
4. mapping: COLMAP's incremental mapper; the model with the most registered photos is kept.
5. undistortion: each camera becomes COLMAP's undistorted PINHOLE camera (``pycolmap.undistort_camera``: the
   same focal length, cropped to the region with data), and the photos, masks and the model's 2D observations
   are mapped onto it (bilinear; photos of a camera without distortion are copied byte for byte).

Output, written to ``OUT.tmp-<pid>`` beside ``OUT`` and renamed at the end (never half a dataset)::

    OUT/images/<name>       the registered photos, undistorted (same names and formats; JPEG quality 95)
    OUT/sparse/0/           cameras.bin (PINHOLE), images.bin, points3D.bin
    OUT/masks/<stem>.png    (``masks=DIR``) the registered photos' masks (``DIR/<stem>.<ext>``, 1 / white =
                            foreground, as the COLMAP loader reads them), undistorted alike
    OUT/images_K/, masks_K/ (``resolutions=(K, ...)``) copies downscaled by K with ``cv2.INTER_AREA``

Errors are one-line :class:`PrepareError` s: no such folder, fewer than :data:`MIN_PHOTOS` photos, an
unreadable photo or mask, photos of different sizes sharing a camera, a mask of the wrong size, a non-empty
``OUT``, and no model (no photo could be registered).
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass, field

import numpy as np

from warpgs.dataset import DatasetError

from . import images as imgs

PHOTO_EXTS = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp")  # what COLMAP's image reader decodes
MIN_PHOTOS = 3
MATCHERS = ("exhaustive", "sequential")
CAMERA_MODELS = ("SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV")
JPEG_QUALITY = 95
_FEATURE_BATCH = 8  # photos per feature-extraction call: the bar moves, the threads stay busy
_MATCH_BATCH = 64  # image pairs per matching call


class PrepareError(DatasetError):
    """Photos that cannot become a dataset: reported as one line naming the file or folder."""


@dataclass
class PrepareOptions:
    """Every choice of :func:`prepare` (the ``warpgs prepare`` options map onto these fields)."""

    matcher: str = "exhaustive"  # "exhaustive" | "sequential"
    camera_model: str = "SIMPLE_RADIAL"  # one of CAMERA_MODELS: the model COLMAP fits (then undistorted)
    single_camera: bool = True  # all photos share one camera (one lens, one zoom); False: one per photo
    masks: str | None = None  # folder of masks carried along (same stems as the photos)
    resolutions: tuple[int, ...] = ()  # downscaled copies images_K (and masks_K) for each K >= 2
    max_image_size: int = 3200  # SIFT runs on photos downscaled to at most this many pixels a side
    max_features: int = 8192  # SIFT features per photo
    sequential_overlap: int = 10  # sequential matcher: neighbours matched with each photo
    seed: int = 0  # COLMAP's random seed (its RANSAC and mapper); multi-threaded runs may still differ
    num_threads: int = -1  # -1: all cores
    verbose: bool = False  # COLMAP's own log on stderr (otherwise only its errors)

    def validate(self):
        if self.matcher not in MATCHERS:
            raise ValueError(f"matcher must be one of {MATCHERS}, got {self.matcher!r}")
        if self.camera_model not in CAMERA_MODELS:
            raise ValueError(f"camera model must be one of {CAMERA_MODELS}, got {self.camera_model!r}")
        bad = [k for k in self.resolutions if not isinstance(k, int) or k < 2]
        if bad:
            raise ValueError(f"resolutions must be integers >= 2 (downscale factors), got {bad[0]!r}")
        for name in ("max_image_size", "max_features", "sequential_overlap"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")


@dataclass
class PrepareSummary:
    out: str
    total: int  # photos found
    registered: int  # photos in the model
    points: int  # 3D points
    reprojection_error: float  # mean, pixels (before undistortion)
    unregistered: list[str] = field(default_factory=list)
    masks: int = 0  # masks carried
    models: int = 1  # models the mapper built (only the largest is kept)

    def line(self) -> str:
        s = (f"registered {self.registered} / {self.total} photos, {self.points} 3D points, mean reprojection "
             f"error {self.reprojection_error:.3f} px")  # fmt: skip
        if self.masks:
            s += f", {self.masks} masks"
        if self.unregistered:
            more = f" (+{len(self.unregistered) - 3} more)" if len(self.unregistered) > 3 else ""
            s += f"; not registered: {', '.join(self.unregistered[:3])}{more}"
        if self.models > 1:
            s += f"; kept the largest of {self.models} models"
        return s


def list_photos(folder: str) -> list[str]:
    """Names of the photos directly in ``folder`` (:data:`PHOTO_EXTS`, any case), sorted."""
    if not os.path.isdir(folder):
        raise PrepareError(f"{folder}: no such folder" if not os.path.exists(folder) else f"{folder}: not a folder")
    return [n for n in imgs.list_images(folder) if os.path.splitext(n)[1].lower() in PHOTO_EXTS]


def _bar(progress: bool, total: int, desc: str, unit: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=f"{desc:<12}", unit=unit, disable=not progress, dynamic_ncols=True, leave=True)


def _check_out(out: str):
    if os.path.exists(out) and (not os.path.isdir(out) or os.listdir(out)):
        raise PrepareError(f"{out}: exists and is not an empty folder (choose a new one)")
    parent = os.path.dirname(os.path.abspath(out))
    while not os.path.isdir(parent):
        parent = os.path.dirname(parent)
    if not os.access(parent, os.W_OK | os.X_OK):
        raise PrepareError(f"{out}: cannot write there")


def _read_photos(photos: str, names: list[str], single_camera: bool, progress: bool) -> dict:
    sizes = {}
    with _bar(progress, len(names), "reading", "photo") as bar:
        for n in names:
            img = imgs.read_image(os.path.join(photos, n))  # DatasetError naming the file
            sizes[n] = (int(img.shape[1]), int(img.shape[0]))
            bar.update()
    if single_camera and len(set(sizes.values())) > 1:
        (n0, s0), (n1, s1) = next(iter(sizes.items())), next((n, s) for n, s in sizes.items() if s != sizes[names[0]])
        raise PrepareError(f"{os.path.join(photos, n1)}: {s1[0]}x{s1[1]}, but {n0} is {s0[0]}x{s0[1]}: photos of "
                           "one camera have one size (use per-photo cameras for mixed sizes)")  # fmt: skip
    return sizes


def _find_masks(masks: str, names: list[str], sizes: dict) -> dict:
    if not os.path.isdir(masks):
        raise PrepareError(f"{masks}: no such mask folder")
    found = {}
    for n in names:
        f = imgs.find_by_stem(masks, os.path.splitext(n)[0]) or imgs.find_by_stem(masks, n)
        if f is None:
            continue
        m = imgs.read_mask(f)
        if (m.shape[1], m.shape[0]) != sizes[n]:
            raise PrepareError(f"{f}: mask is {m.shape[1]}x{m.shape[0]}, its photo {n} is {sizes[n][0]}x{sizes[n][1]}")
        found[n] = f
    if not found:
        raise PrepareError(f"{masks}: no mask named after any photo (e.g. {os.path.splitext(names[0])[0]}.png)")
    return found


def _extract(pycolmap, db: str, photos: str, names: list[str], o: PrepareOptions, progress: bool):
    mode = pycolmap.CameraMode.SINGLE if o.single_camera else pycolmap.CameraMode.PER_IMAGE
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = o.camera_model
    pycolmap.import_images(db, photos, mode, names, reader)  # cameras first: batches below reuse them
    ext = pycolmap.FeatureExtractionOptions()
    ext.num_threads = o.num_threads
    ext.max_image_size = o.max_image_size
    ext.sift.max_num_features = o.max_features
    with _bar(progress, len(names), "features", "photo") as bar:
        for i in range(0, len(names), _FEATURE_BATCH):
            batch = names[i : i + _FEATURE_BATCH]
            pycolmap.extract_features(db, photos, batch, mode, reader, ext)
            bar.update(len(batch))


def _pairs(pycolmap, db: str, o: PrepareOptions) -> list[tuple[str, str]]:
    with pycolmap.Database.open(db) as d:
        if o.matcher == "exhaustive":
            gen = pycolmap.ExhaustivePairGenerator(pycolmap.ExhaustivePairingOptions(), d)
        else:
            opts = pycolmap.SequentialPairingOptions()
            opts.overlap = o.sequential_overlap
            gen = pycolmap.SequentialPairGenerator(opts, d)
        name = {im.image_id: im.name for im in d.read_all_images()}
        return [(name[a], name[b]) for a, b in gen.all_pairs()]


def _match(pycolmap, db: str, work: str, pairs: list, o: PrepareOptions, progress: bool):
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = o.num_threads
    pair_file = os.path.join(work, "pairs.txt")
    with _bar(progress, len(pairs), "matching", "pair") as bar:
        for i in range(0, len(pairs), _MATCH_BATCH):
            batch = pairs[i : i + _MATCH_BATCH]
            with open(pair_file, "w", encoding="utf-8") as f:
                f.writelines(f"{a} {b}\n" for a, b in batch)
            imported = pycolmap.ImportedPairingOptions()
            imported.match_list_path = pair_file
            pycolmap.match_image_pairs(db, matching, imported)
            bar.update(len(batch))


def _map(pycolmap, db: str, photos: str, work: str, n: int, o: PrepareOptions, progress: bool):
    opts = pycolmap.IncrementalPipelineOptions()
    opts.num_threads = o.num_threads
    opts.random_seed = o.seed
    opts.min_model_size = min(opts.min_model_size, n)  # COLMAP's 10 would refuse every model of a small set
    with _bar(progress, n, "mapping", "photo") as bar:

        def registered(k=1):
            bar.update(min(k, bar.total - bar.n))

        models = pycolmap.incremental_mapping(db, photos, os.path.join(work, "models"), opts,
                                              initial_image_pair_callback=lambda: registered(2),
                                              next_image_callback=registered)  # fmt: skip
        best = max(models.values(), key=lambda r: r.num_reg_images(), default=None)
        if best is not None:
            bar.update(best.num_reg_images() - bar.n)
    return best, len(models)


def _write_image(path: str, rgb: np.ndarray, like: str):
    """Float RGB(A) in [0, 1] as ``path``, in the format of its extension (8-bit; JPEG at JPEG_QUALITY)."""
    import cv2

    q = np.round(np.clip(rgb, 0.0, 1.0) * 255.0).astype(np.uint8)
    q = q[..., [2, 1, 0, 3][: q.shape[2]]] if q.ndim == 3 else q
    params = [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY] if os.path.splitext(like)[1].lower() in (".jpg", ".jpeg") else []
    if not cv2.imwrite(path, q, params):
        raise OSError(f"{path}: could not write image")


def _move_points2D(im, old, new):
    """The image's 2D observations, from the distorted camera ``old`` to the undistorted ``new``."""
    pts = im.points2D
    if len(pts) == 0:
        return
    xy = np.array([p.xy for p in pts], np.float64).reshape(-1, 2)
    rays = np.concatenate([np.asarray(old.cam_from_img(xy), np.float64).reshape(-1, 2), np.ones((len(xy), 1))], 1)
    moved = np.asarray(new.img_from_cam(rays), np.float64).reshape(-1, 2)
    for p, q in zip(pts, moved):
        p.xy = q


def _undistort(pycolmap, rec, photos: str, out: str, masks: dict, progress: bool) -> dict:
    """Undistort ``rec`` in place (cameras -> PINHOLE, 2D observations moved) and write its photos (and
    masks) to ``out/images`` (``out/masks``). Returns {photo name: output mask path}."""
    from .colmap import camera_K, generic_undistorter

    opts = pycolmap.UndistortCameraOptions()
    maps, originals = {}, {}
    for cid, cam in list(rec.cameras.items()):
        originals[cid] = cam
        if cam.is_undistorted():
            continue
        new = pycolmap.undistort_camera(opts, cam)
        new.camera_id = cid
        maps[cid] = generic_undistorter(cam, (int(cam.width), int(cam.height)), camera_K(new),
                                        (int(new.width), int(new.height)))  # fmt: skip
        rec.cameras[cid] = new
    os.makedirs(os.path.join(out, "images"), exist_ok=True)
    if masks:
        os.makedirs(os.path.join(out, "masks"), exist_ok=True)
    written = {}
    images = sorted((im for im in rec.images.values() if im.has_pose), key=lambda im: im.name)
    with _bar(progress, len(images), "undistorting", "photo") as bar:
        for im in images:
            src, dst = os.path.join(photos, im.name), os.path.join(out, "images", im.name)
            und = maps.get(im.camera_id)
            if und is None:
                shutil.copyfile(src, dst)
            else:
                img = imgs.read_image(src)
                _write_image(dst, und.apply(img), im.name)
                _move_points2D(im, originals[im.camera_id], rec.cameras[im.camera_id])
            if im.name in masks:
                m = imgs.read_mask(masks[im.name])
                mpath = os.path.join(out, "masks", os.path.splitext(im.name)[0] + ".png")
                _write_image(mpath, und.apply(m) if und is not None else m, mpath)
                written[im.name] = mpath
            bar.update()
    return written


def _downscale(out: str, names: list[str], masks: dict, k: int):
    img_dir, mask_dir = os.path.join(out, f"images_{k}"), os.path.join(out, imgs.mask_folder_name(f"images_{k}"))
    os.makedirs(img_dir, exist_ok=True)
    for n in names:
        img = imgs.read_image(os.path.join(out, "images", n))
        size = imgs.downscaled_size(img.shape[1], img.shape[0], k)
        _write_image(os.path.join(img_dir, n), imgs.resize_area(img, size), n)
        if n in masks:
            os.makedirs(mask_dir, exist_ok=True)
            m = imgs.read_mask(masks[n])
            _write_image(os.path.join(mask_dir, os.path.basename(masks[n])), imgs.resize_area(m, size), masks[n])


def prepare(photos: str, out: str, options: PrepareOptions | None = None, progress: bool = True) -> PrepareSummary:
    """Run structure from motion on the photos in ``photos`` and write a COLMAP dataset to ``out`` (the
    module docstring). Raises :class:`PrepareError` (one line) for bad input or when nothing registers;
    on any failure or Ctrl-C nothing is left at ``out``."""
    import pycolmap

    o = options or PrepareOptions()
    o.validate()
    photos, out = os.fspath(photos), os.fspath(out)
    names = list_photos(photos)
    if len(names) < MIN_PHOTOS:
        raise PrepareError(f"{photos}: {len(names)} photo(s) found, at least {MIN_PHOTOS} needed "
                           f"({', '.join(PHOTO_EXTS)})")  # fmt: skip
    _check_out(out)
    sizes = _read_photos(photos, names, o.single_camera, progress)
    masks = _find_masks(o.masks, names, sizes) if o.masks else {}

    work = f"{os.path.abspath(out).rstrip(os.sep)}.tmp-{os.getpid()}"
    shutil.rmtree(work, ignore_errors=True)
    os.makedirs(os.path.join(work, "colmap"))
    level = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = 0 if o.verbose else 2
    try:
        pycolmap.set_random_seed(o.seed)
        db = os.path.join(work, "colmap", "database.db")
        pycolmap.Database.open(db).close()
        _extract(pycolmap, db, photos, names, o, progress)
        _match(pycolmap, db, os.path.join(work, "colmap"), _pairs(pycolmap, db, o), o, progress)
        rec, n_models = _map(pycolmap, db, photos, os.path.join(work, "colmap"), len(names), o, progress)
        if rec is None or rec.num_reg_images() == 0:
            raise PrepareError(f"{photos}: no photo could be registered (too little overlap or texture between "
                               "them? more photos, taken closer together, usually help)")  # fmt: skip
        error = float(rec.compute_mean_reprojection_error())
        mask_out = _undistort(pycolmap, rec, photos, work, masks, progress)
        model_dir = os.path.join(work, "sparse", "0")
        os.makedirs(model_dir)
        rec.write_binary(model_dir)
        registered = sorted(im.name for im in rec.images.values() if im.has_pose)
        for k in o.resolutions:
            _downscale(work, registered, mask_out, k)
        shutil.rmtree(os.path.join(work, "colmap"))
        if os.path.isdir(out):
            os.rmdir(out)  # (empty: _check_out)
        os.replace(work, out)
    finally:
        pycolmap.logging.minloglevel = level
        shutil.rmtree(work, ignore_errors=True)
    reg = set(registered)
    return PrepareSummary(out=out, total=len(names), registered=len(registered), points=int(rec.num_points3D()),
                          reprojection_error=error, unregistered=[n for n in names if n not in reg],
                          masks=len(mask_out), models=n_models)  # fmt: skip
