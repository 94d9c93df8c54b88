"""Images: reading float32 OpenEXR (official ``OpenEXR`` bindings) and the sRGB tone mapping of PNG previews.

Writing is :mod:`mislab.outputs` (``write_exr``, ``write_png``: atomic, like every file mislab writes).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

__all__ = ["as_image", "read_exr", "tonemap_srgb"]


def as_image(image, name: str = "image") -> np.ndarray:
    """``image`` (array or tensor) as a NumPy [H, W, 1|3] array; ValueError naming ``name`` otherwise."""
    if hasattr(image, "detach"):
        image = image.detach().cpu().numpy()
    array = np.asarray(image)
    if array.ndim == 2:
        array = array[..., None]
    if array.ndim != 3 or array.shape[2] not in (1, 3):
        raise ValueError(f"{name}: expected [H, W], [H, W, 1] or [H, W, 3], got shape {array.shape}")
    if array.shape[0] < 1 or array.shape[1] < 1:
        raise ValueError(f"{name}: empty image of shape {array.shape}")
    return array


def read_exr(path: str | os.PathLike) -> np.ndarray:
    """Read an EXR written by :func:`mislab.outputs.write_exr` (or any RGB / Y scanline EXR): float32 [H, W, 3] or [H, W]."""
    import OpenEXR

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"path: {str(path)!r} does not exist")
    with OpenEXR.File(str(path)) as exr:
        channels = exr.channels()
        if "RGB" in channels:
            return np.asarray(channels["RGB"].pixels, dtype=np.float32)
        if all(name in channels for name in "RGB"):
            return np.stack([np.asarray(channels[c].pixels, dtype=np.float32) for c in "RGB"], axis=-1)
        if "Y" in channels:
            return np.asarray(channels["Y"].pixels, dtype=np.float32)
        raise ValueError(f"path: {str(path)!r} has no RGB or Y channels (found {sorted(channels)})")


def tonemap_srgb(image, exposure: float | None = None) -> np.ndarray:
    """Linear radiance [H, W, 3|1] -> uint8 sRGB [H, W, 3]: scale by ``exposure`` (default: so the
    99th percentile maps to 1), clip to [0, 1], sRGB transfer curve. NaN/inf become black/white."""
    array = as_image(image).astype(np.float64)
    if array.shape[2] == 1:
        array = np.repeat(array, 3, axis=2)
    array = np.nan_to_num(array, nan=0.0, posinf=np.finfo(np.float64).max, neginf=0.0)
    if exposure is None:
        positive = array[array > 0]
        level = float(np.percentile(positive, 99)) if positive.size else 1.0
        exposure = 1.0 / level if level > 0 else 1.0
    linear = np.clip(array * exposure, 0.0, 1.0)
    srgb = np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * np.power(linear, 1 / 2.4) - 0.055)
    return np.round(srgb * 255).astype(np.uint8)
