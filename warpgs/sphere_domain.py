"""The sphere domain (scope) of real scenes: parsing, the ``auto`` estimate and its validation.

``--scope auto`` rule (a heuristic; pass ``--scope cx,cy,cz,r`` for the object you care about):

* centre: the point closest, in the least-squares sense, to every training camera's optical axis (where the
  cameras look);
* radius: half the median camera distance to that centre, and no more than the median distance of the
  dataset's points (if it has any) from it.

A scope must contain a camera target: at least one training camera's optical axis must pass through the
sphere in front of the camera, otherwise the scope is refused (it would exclude everything the cameras see).
"""

from __future__ import annotations

import numpy as np

from .dataset import Dataset, DatasetError


def _axes(dataset: Dataset):
    centers = np.stack([v.camera.center for v in dataset.train])
    dirs = np.stack([v.camera.viewmat[2, :3] for v in dataset.train])  # camera +z (forward) in world
    return centers, dirs / np.linalg.norm(dirs, axis=1, keepdims=True)


def estimate_scope(dataset: Dataset) -> tuple[np.ndarray, float]:
    centers, dirs = _axes(dataset)
    # minimise sum_i |(I - d d^T)(x - c_i)|^2
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for c, d in zip(centers, dirs):
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ c
    if np.linalg.matrix_rank(A) < 3:  # all axes parallel: fall back to the mean camera centre plus one unit ahead
        center = centers.mean(0) + dirs.mean(0)
    else:
        center = np.linalg.solve(A, b)
    radius = 0.5 * float(np.median(np.linalg.norm(centers - center, axis=1)))
    if dataset.points is not None and len(dataset.points) > 0:
        radius = min(radius, float(np.median(np.linalg.norm(dataset.points - center, axis=1))))
    return center, max(radius, 1e-6)


def parse_scope(text: str) -> tuple[np.ndarray, float] | None:
    """``"cx,cy,cz,r"`` -> (centre, radius); ``"auto"`` -> None (estimate later)."""
    if text == "auto":
        return None
    try:
        vals = [float(x) for x in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != 4 or not np.all(np.isfinite(vals)) or vals[3] <= 0:
        raise ValueError(f"--scope must be 'auto' or 'cx,cy,cz,r' with r > 0, got {text!r}")
    return np.array(vals[:3]), vals[3]


def validate_scope(dataset: Dataset, center, radius: float) -> None:
    centers, dirs = _axes(dataset)
    rel = np.asarray(center, np.float64) - centers
    t = (rel * dirs).sum(1)  # distance along the axis to the closest approach
    closest = np.linalg.norm(rel - t[:, None] * dirs, axis=1)
    if not np.any((closest <= radius) & (t + radius > 0)):
        raise DatasetError(f"scope centre {np.round(center, 4).tolist()} radius {radius:g} contains no camera target: "
                           "no training camera looks into the sphere")  # fmt: skip
