"""Image files: float32 OpenEXR (official ``OpenEXR`` bindings) and tone-mapped sRGB PNG previews.

All writes are atomic: the file is written next to the target under a temporary name and moved
into place with ``os.replace``, so a reader never sees a half-written image.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path
from typing import Any, Callable

import numpy as np

__all__ = ["atomic_write", "write_exr", "read_exr", "write_png", "tonemap_srgb"]


def _as_image(image, name: str = "image") -> np.ndarray:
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


def atomic_write(path: str | os.PathLike, writer: Callable[[Path], Any]) -> Path:
    """Call ``writer(temporary_path)``, then move the file onto ``path`` with ``os.replace``.

    The one atomic writer of the package (run outputs, charts, references, images): a reader never
    sees a half-written file. The temporary file is unique (random name, created exclusively, so
    concurrent writers of the same path do not collide; the last one to finish wins), lies next to
    ``path`` and keeps its suffix (writers that pick the format from the suffix work). It is created
    with mode 0666 minus the umask (0644 with umask 022), like any ordinary file; it is deleted if
    ``writer`` fails. Parent directories are created. Returns ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        temporary = path.parent / f".{path.name}.{secrets.token_hex(6)}.tmp{path.suffix}"
        try:
            os.close(os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))  # umask applies
            break
        except FileExistsError:
            continue
    try:
        writer(temporary)
        os.replace(temporary, path)
    finally:
        if temporary.exists():
            temporary.unlink()
    return path


def write_exr(path: str | os.PathLike, image, comment: str | None = None) -> Path:
    """Write an [H, W, 3] (RGB) or [H, W] / [H, W, 1] (Y) image as float32 OpenEXR (ZIP compressed).

    Non-finite values are written as they are (EXR stores inf/NaN). Returns the path.
    """
    import OpenEXR

    path = Path(path)
    array = np.ascontiguousarray(_as_image(image), dtype=np.float32)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    if comment:
        header["comment"] = comment
    channels = {"RGB": array} if array.shape[2] == 3 else {"Y": np.ascontiguousarray(array[..., 0])}
    def writer(temporary: Path) -> None:
        with OpenEXR.File(header, channels) as output:
            output.write(str(temporary))

    return atomic_write(path, writer)


def read_exr(path: str | os.PathLike) -> np.ndarray:
    """Read an EXR written by :func:`write_exr` (or any RGB / Y scanline EXR): float32 [H, W, 3] or [H, W]."""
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
    array = _as_image(image).astype(np.float64)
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


def write_png(path: str | os.PathLike, image, exposure: float | None = None, tonemap: bool = True) -> Path:
    """Write a PNG preview: linear radiance tone-mapped by :func:`tonemap_srgb` (or, with
    ``tonemap=False``, an already display-ready uint8 / [0,1] float [H, W, 3|4] image). Atomic."""
    from PIL import Image

    path = Path(path)
    if tonemap:
        pixels = tonemap_srgb(image, exposure)
    else:
        pixels = np.asarray(image.detach().cpu().numpy() if hasattr(image, "detach") else image)
        if pixels.dtype != np.uint8:
            pixels = np.round(np.clip(pixels, 0, 1) * 255).astype(np.uint8)
    return atomic_write(path, lambda temporary: Image.fromarray(pixels).save(temporary, format="PNG"))
