"""LLFF scenes (NeRF's forward-facing captures, and anything written by LLFF's ``imgs2poses.py``).

Layout::

    scene/
      poses_bounds.npy     float [N, 17]: per image (sorted by file name) a 3x5 matrix, row-major, then near, far
      images/              the N images (any of .png .jpg .jpeg .exr .tif .tiff .bmp .webp), sorted by name
      images_4/ ...        optional pre-downscaled copies (pick one with ``images="images_4"``)
      masks/ masks_4/ ...  optional masks, one per image with the same stem (``masks/IMG_01.png`` for
                           ``images/IMG_01.JPG``; 1 = foreground), the folder going with the image folder

Conventions (``poses_bounds.npy`` as LLFF writes it and NeRF's ``load_llff.py`` reads it):

* Each row is ``[3x5 matrix (15 values, row-major), near, far]``. The 3x5 matrix's first three columns are the
  camera-to-world rotation with LLFF's camera axes (down, right, back), the fourth the camera centre, the
  fifth ``[H, W, focal]`` in pixels of the images the poses were computed on.
* Axes are converted exactly as NeRF's loader does,
  ``poses = concatenate([poses[:, 1:2], -poses[:, 0:1], poses[:, 2:]], 1)``: the columns become (right, up,
  back), an OpenGL / Blender camera-to-world, which then becomes our world-to-camera OpenCV ``viewmat`` as in
  the Blender loader (:func:`~warpgs.data_tools.blender.c2w_blender_to_viewmat`). The world frame is kept as
  it is in the file: no recentring, no rescaling by the bounds, no spherify (NeRF's loader does those; the
  cameras here are exactly the file's).
* Intrinsics: ``fx = fy = focal``, ``cx = W / 2``, ``cy = H / 2`` for the file's ``W x H`` (+0.5 pixel
  centres, so that is the image centre). When the folder's images have another size (``images_N``), ``fx, cx``
  scale by ``W_img / W`` and ``fy, cy`` by ``H_img / H`` (exact for area-averaged downscales; NeRF divides by
  the factor instead); the aspect ratio must agree within a pixel of rounding. ``resolution=K`` then
  downscales on load (:func:`~warpgs.data_tools.images.scale_intrinsics`).
* The i-th row of ``poses_bounds.npy`` belongs to the i-th image of the folder sorted by file name; the
  counts must match. Every ``test_every``-th image (sorted by name, the first included) is a test view.
* RGBA images are composited onto ``background`` (default black) and their alpha kept in :attr:`View.alpha`;
  a mask, when present, replaces that alpha. Masks must match their image's size.
* ``near, far`` bounds set the depth range of the random initial points (:mod:`.frustum_init`); bounds that
  are not ``0 < near < far`` are ignored for that (the depth range is then derived from the cameras).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from warpgs.camera import Camera
from warpgs.dataset import Dataset, DatasetError, View

from . import images as im
from .blender import _parse_background, c2w_blender_to_viewmat
from .frustum_init import DEFAULT_POINTS, frustum_init

POSES_FILE = "poses_bounds.npy"


def is_llff(path) -> bool:
    return os.path.isfile(os.path.join(os.fspath(path), POSES_FILE))


def llff_to_c2w(pose35) -> np.ndarray:
    """One 3x5 LLFF matrix (columns down, right, back, centre, hwf) -> 4x4 OpenGL camera-to-world (right, up,
    back), NeRF's ``[1, -0, 2, 3]`` column shuffle."""
    p = np.asarray(pose35, np.float64).reshape(3, 5)
    c2w = np.eye(4)
    c2w[:3, :4] = np.concatenate([p[:, 1:2], -p[:, 0:1], p[:, 2:4]], axis=1)
    return c2w


def viewmat_to_llff(viewmat, height: int, width: int, focal: float) -> np.ndarray:
    """The inverse of the loader's conversion: our world-to-camera OpenCV ``viewmat`` -> LLFF's 3x5 (down,
    right, back, centre, [H, W, focal]). For writing fixtures / exporting."""
    c2w = np.linalg.inv(np.asarray(viewmat, np.float64))
    c2w[:3, 1:3] *= -1.0  # OpenCV -> OpenGL camera axes (right, up, back)
    right, up, back, t = c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3]
    return np.stack([-up, right, back, t, np.array([height, width, focal], np.float64)], axis=1)


def _rigid(viewmat: np.ndarray) -> bool:
    R = viewmat[:3, :3]
    return abs(np.linalg.det(R) - 1.0) <= 1e-3 and np.abs(R @ R.T - np.eye(3)).max() <= 1e-3


def read_poses_bounds(file: str) -> tuple[np.ndarray, np.ndarray]:
    """``(poses [N, 3, 5], bounds [N, 2])`` from ``poses_bounds.npy``; :class:`DatasetError` (naming the file)
    for an unreadable file, a shape other than [N, 17] (N >= 1) or NaN/Inf values."""
    try:
        with open(file, "rb") as f:
            magic = f.read(6)
        arr = np.load(file, allow_pickle=False) if magic == b"\x93NUMPY" else None
    except FileNotFoundError:
        raise DatasetError(f"{file}: not found") from None
    except (ValueError, OSError, EOFError) as e:
        raise DatasetError(f"{file}: not a readable .npy array ({str(e).splitlines()[0] if str(e) else e})") from None
    if arr is None:
        raise DatasetError(f"{file}: not a .npy file (no NUMPY header)")
    if not isinstance(arr, np.ndarray) or arr.dtype.kind not in "fiu":
        raise DatasetError(f"{file}: expected a numeric [N, 17] array, got dtype {getattr(arr, 'dtype', '?')}")
    if arr.ndim != 2 or arr.shape[1] != 17 or arr.shape[0] < 1:
        raise DatasetError(f"{file}: expected shape [N, 17] (a 3x5 pose and near/far bounds per image), "
                           f"got {list(arr.shape)}")  # fmt: skip
    arr = arr.astype(np.float64)
    bad = ~np.all(np.isfinite(arr[:, :15]), axis=1)
    if bad.any():
        raise DatasetError(f"{file}: pose of row {int(np.argmax(bad))} contains NaN or Inf "
                           f"({int(bad.sum())} bad row(s))")  # fmt: skip
    return arr[:, :15].reshape(-1, 3, 5), arr[:, 15:17].copy()


def load_llff(path, images: str = "images", resolution: int = 1, test_every: int | None = 8, masks: bool = True,
              background=None, *, init_points: int = DEFAULT_POINTS, seed: int = 0,
              num_workers: int | None = None) -> Dataset:  # fmt: skip
    """Load an LLFF scene folder (layout and conventions in the module docstring).

    Args:
        path: the scene folder (it must hold ``poses_bounds.npy``).
        images: the image folder inside it (``"images"``, ``"images_4"``, ...).
        resolution: integer downscale factor K >= 1 applied on load (``round(W / K) x round(H / K)``,
            INTER_AREA, intrinsics scaled per axis).
        test_every: every ``test_every``-th image sorted by name is a test view (0 / None: none).
        masks: load ``masks/`` (or ``masks_N`` for ``images_N``) into :attr:`View.alpha` when the folder exists.
        background: what RGBA images are composited onto: ``"white"``, ``"black"`` or (r, g, b); default black.
        init_points, seed: the random initial points (:func:`~warpgs.data_tools.frustum_init.frustum_init`,
            in :attr:`Dataset.points`, grey colours), sampled in the training cameras' common view region with
            the file's near/far bounds as depth range.
        num_workers: threads decoding images (default ``min(8, cpu_count)``).

    Views are named by the image file's stem; train and test are each in file-name order.
    ``Dataset.format == "llff"``.

    Raises:
        DatasetError: one line naming the file or folder: folder, ``poses_bounds.npy`` or image folder
            missing; ``poses_bounds.npy`` unreadable, not [N, 17], N different from the number of images, or
            with NaN/Inf poses; a non-rigid pose; an unreadable image, an image whose size disagrees with the
            file's H, W; a missing or mis-sized mask; no training view left after the split.
    """
    resolution = im.check_resolution(resolution)
    bg = np.zeros(3, np.float32) if background is None else _parse_background(background)
    root, pfile = im.scene_file(path, POSES_FILE, "an LLFF")
    poses, bounds = read_poses_bounds(pfile)
    n = len(poses)

    img_dir = os.path.join(root, images)
    names = im.list_images(img_dir)
    if len(names) != n:
        raise DatasetError(f"{img_dir}: {len(names)} images but {pfile} has {n} poses (one row per image, "
                           f"images sorted by name)")  # fmt: skip
    stems = [os.path.splitext(f)[0] for f in names]
    dup = sorted({s for s in stems if stems.count(s) > 1})
    if dup:
        raise DatasetError(f"{img_dir}: several images named {dup[0]!r} (with different extensions)")

    viewmats = []
    for i, (p, name) in enumerate(zip(poses, names)):
        where = f"{pfile}: row {i} ({name})"
        hwf = p[:, 4]
        if not (hwf[0] >= 1 and hwf[1] >= 1 and hwf[2] > 0):
            raise DatasetError(f"{where}: [H, W, focal] must be positive, got {hwf.tolist()}")
        try:
            vm = c2w_blender_to_viewmat(llff_to_c2w(p))
        except np.linalg.LinAlgError:
            vm = None
        if vm is None or not _rigid(vm):
            raise DatasetError(f"{where}: the 3x3 rotation is not a rigid rotation (scaled, sheared, mirrored "
                               f"or singular: det {np.linalg.det(p[:, :3]):.4g})")  # fmt: skip
        viewmats.append(vm)

    mask_dir = os.path.join(root, im.mask_folder_name(images))
    use_masks = bool(masks) and os.path.isdir(mask_dir)
    mask_files = [None] * n
    if use_masks:
        for i, s in enumerate(stems):
            mask_files[i] = im.find_by_stem(mask_dir, s)
            if mask_files[i] is None:
                raise DatasetError(f"{mask_dir}: no mask for image {names[i]} (expected {s}.png; "
                                   f"pass masks=False to ignore the folder)")  # fmt: skip

    def work(i):
        file = os.path.join(img_dir, names[i])
        rgb, alpha = im.read_rgb(file, bg)
        Hi, Wi = rgb.shape[:2]
        Hf, Wf, f = (float(v) for v in poses[i][:, 4])
        sx, sy = Wi / Wf, Hi / Hf
        if abs(Hf * sx - Hi) > max(1.0, 0.01 * Hi) or abs(Wf * sy - Wi) > max(1.0, 0.01 * Wi):
            raise DatasetError(f"{file}: image is {Wi}x{Hi}, not a scaled copy of the {Wf:g}x{Hf:g} in {pfile} "
                               f"(row {i})")  # fmt: skip
        if mask_files[i] is not None:
            m = im.read_mask(mask_files[i])
            if m.shape != (Hi, Wi):
                raise DatasetError(f"{mask_files[i]}: mask is {m.shape[1]}x{m.shape[0]}, its image is {Wi}x{Hi}")
            alpha = m
        K = np.array([[f, 0.0, 0.5 * Wf], [0.0, f, 0.5 * Hf], [0.0, 0.0, 1.0]])
        K = im.scale_intrinsics(K, (Wf, Hf), (Wi, Hi))
        size = im.downscaled_size(Wi, Hi, resolution)
        if size != (Wi, Hi):
            K = im.scale_intrinsics(K, (Wi, Hi), size)
            rgb = im.resize_area(rgb, size)
            alpha = None if alpha is None else im.resize_area(alpha, size)
        rgb = np.ascontiguousarray(np.clip(rgb, 0.0, None), np.float32)
        try:
            cam = Camera(viewmats[i], K, size[0], size[1], stems[i])
        except ValueError as e:
            raise DatasetError(f"{file} (row {i} of {pfile}): invalid camera: {e}") from None
        return View(camera=cam, image=rgb, name=stems[i], alpha=alpha)

    workers = int(num_workers) if num_workers is not None else min(8, os.cpu_count() or 1)
    if workers > 1 and n > 1:
        with ThreadPoolExecutor(max_workers=min(workers, n)) as ex:
            views = list(ex.map(work, range(n)))  # re-raises the first failing image, in name order
    else:
        views = [work(i) for i in range(n)]

    train_names, test_names = im.split_every(names, test_every)
    index = {name: i for i, name in enumerate(names)}
    train = [views[index[x]] for x in train_names]
    test = [views[index[x]] for x in test_names]
    if not train:
        raise DatasetError(f"{img_dir}: {n} image(s), none left for training after the every-{test_every}th "
                           f"test split (pass test_every=0)")  # fmt: skip
    tb = bounds[[index[x] for x in train_names]]
    ok = np.all(np.isfinite(tb)) and np.all(tb[:, 0] > 0) and np.all(tb[:, 1] > tb[:, 0])
    try:
        pts, cols = frustum_init([v.camera for v in train], init_points, bounds=tb if ok else None, seed=seed)
    except ValueError as e:
        raise DatasetError(f"{pfile}: random initial points: {e}") from None
    return Dataset(train=train, test=test, background=bg, source=root, format="llff", points=pts,
                   point_colors=cols)  # fmt: skip
