"""Environment maps from and to files: HDR/EXR panoramas -> cube maps (initialise or replace a learned env map,
relighting) and learned cube maps -> lat-long EXR (linear) and PNG for viewing."""

from __future__ import annotations

import numpy as np

from warpgs.atomic import atomic_path
from warpgs.envmap import DEFAULT_RESOLUTION, EnvMap

from .exr import read_panorama, write_exr


def envmap_from_panorama(path: str, resolution: int = DEFAULT_RESOLUTION, *, exposure: float = 1.0, up: str = "z",
                         activation: str = "sigmoid", device=None) -> EnvMap:  # fmt: skip
    """Cube map from an equirectangular panorama, values scaled by ``exposure``. An LDR activation (sigmoid)
    can only hold [0, 1]: values are clipped there (scale HDR maps down with ``exposure`` first)."""
    img = read_panorama(path) * float(exposure)
    if activation == "sigmoid":
        img = np.clip(img, 0.0, 1.0)
    return EnvMap.from_latlong(img, resolution, up=up, device=device, activation=activation)


def save_envmap(env: EnvMap, path_prefix: str, height: int = 256, up: str = "z") -> tuple[str, str]:
    """Write ``<prefix>.exr`` (linear lat-long) and ``<prefix>.png`` (clipped to [0, 1], 8-bit). Returns both paths."""
    import cv2

    img = env.to_latlong(height, up=up)
    exr_path, png_path = path_prefix + ".exr", path_prefix + ".png"
    write_exr(exr_path, img)
    png = (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)[..., ::-1]
    with atomic_path(png_path, ".png") as tmp:
        if not cv2.imwrite(tmp, png):
            raise OSError(f"could not write {png_path}")
    return exr_path, png_path
