"""The one output module: every file mislab writes (runs, reports, the reference cache) goes through it.

All writers are atomic (:func:`atomic_write`): the file is written next to its target under a
unique temporary name and moved into place with ``os.replace``, so a reader never sees a
half-written file, and a failed writer leaves no temporary file. Files get the umask's ordinary
permissions (0644 with umask 022: colleagues on a shared machine can read them; ``mkstemp`` would
give 0600). Parent folders are created.

==================  ==========================================================================
writer              what
==================  ==========================================================================
:func:`write_json`  strict JSON (RFC 8259): the non-finite policy below, ``allow_nan=False``
:func:`write_yaml`  YAML (safe dump, keys in insertion order), values as for JSON
:func:`write_text`  UTF-8 text; :func:`write_bytes` raw bytes
:func:`write_npz`   NumPy arrays (``np.savez_compressed``, or ``np.savez`` with ``compressed=False``)
:func:`write_exr`   float32 OpenEXR (official ``OpenEXR`` bindings, ZIP compressed)
:func:`write_png`   sRGB PNG preview (tone mapped by :func:`mislab.imageio.tonemap_srgb`)
==================  ==========================================================================

Non-finite numbers. JSON has no NaN or infinity, so every JSON (and YAML) file mislab writes
encodes a non-finite float -- NaN, +inf, -inf, in any float, NumPy or tensor scalar -- as
``null`` (:func:`json_value`); ``null`` also stands for "not available" (a ratio with a zero
denominator, a figure that was not measured). The files therefore parse with any strict JSON
parser (:func:`read_json` is one: it rejects ``NaN`` / ``Infinity`` tokens). The policy is
documented for readers in ``docs/metrics-schema.md``. EXR images keep non-finite pixels as they
are (EXR stores them); PNG previews show NaN as black and +inf as white.

Charts are written by :mod:`mislab.plots` through :func:`atomic_write`.
"""

from __future__ import annotations

import json
import math
import os
import secrets
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from mislab.imageio import as_image, tonemap_srgb

__all__ = ["atomic_write", "json_value", "dumps_json", "write_json", "read_json", "write_yaml", "write_text",
           "write_bytes", "write_npz", "write_exr", "write_png", "slug"]


def atomic_write(path: str | os.PathLike, writer: Callable[[Path], Any]) -> Path:
    """Call ``writer(temporary_path)``, then move the file onto ``path`` with ``os.replace``.

    The one atomic writer of the package. The temporary file is unique (random name, created
    exclusively, so concurrent writers of the same path do not collide; the last one to finish
    wins), lies next to ``path`` and keeps its suffix (writers that pick the format from the suffix
    work). It is created with mode 0666 minus the umask (0644 with umask 022), like any ordinary
    file; it is deleted if ``writer`` fails. Parent directories are created. Returns ``path``.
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


# ------------------------------------------------------------------------------------------ JSON, YAML
def json_value(value: Any) -> Any:
    """A JSON-ready copy of ``value`` under the module's non-finite policy.

    Mappings -> dicts with string keys; lists, tuples -> lists; non-finite floats (Python, NumPy or
    0-d tensors) -> None; NumPy / torch scalars -> Python numbers; NumPy arrays and tensors -> nested
    lists (same policy per element); Paths -> str; anything else unchanged (``json.dumps`` then
    refuses what it cannot encode).
    """
    if isinstance(value, Mapping):
        return {str(key): json_value(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_value(item) for item in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(float(value)) else None
    if isinstance(value, np.ndarray):
        return json_value(value.tolist())
    if hasattr(value, "detach") and hasattr(value, "tolist"):   # a torch tensor (torch is not imported here)
        return json_value(value.detach().cpu().tolist())
    if isinstance(value, Path):
        return str(value)
    return value


def dumps_json(data: Any, indent: int | None = 2, sort_keys: bool = False) -> str:
    """Strict JSON text of ``data`` (:func:`json_value`, then ``json.dumps(..., allow_nan=False)``)."""
    return json.dumps(json_value(data), indent=indent, allow_nan=False, sort_keys=sort_keys)


def write_json(path: str | os.PathLike, data: Any, indent: int | None = 2, sort_keys: bool = False) -> Path:
    """Write ``data`` as strict JSON (non-finite numbers -> null, module docstring), newline-terminated."""
    text = dumps_json(data, indent, sort_keys) + "\n"
    return atomic_write(path, lambda temporary: temporary.write_text(text))


def _reject_constant(token: str) -> Any:
    raise ValueError(f"not strict JSON: the token {token!r} (NaN / Infinity are not JSON numbers)")


def read_json(path: str | os.PathLike) -> Any:
    """Parse a JSON file strictly: ``NaN``, ``Infinity`` and ``-Infinity`` tokens are a ValueError."""
    return json.loads(Path(path).read_text(), parse_constant=_reject_constant)


def write_yaml(path: str | os.PathLike, data: Any) -> Path:
    """Write ``data`` as YAML (``yaml.safe_dump``, keys in insertion order), values as :func:`json_value`."""
    text = yaml.safe_dump(json_value(data), sort_keys=False)
    return atomic_write(path, lambda temporary: temporary.write_text(text))


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write UTF-8 ``text`` as it is."""
    return atomic_write(path, lambda temporary: temporary.write_text(text, encoding="utf-8"))


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` as it is."""
    return atomic_write(path, lambda temporary: temporary.write_bytes(data))


# ------------------------------------------------------------------------------------------ arrays, images
def write_npz(path: str | os.PathLike, compressed: bool = True, **arrays: Any) -> Path:
    """Write NumPy arrays by name into an ``.npz`` (``np.savez_compressed``; ``np.savez`` when not
    ``compressed``)."""
    save = np.savez_compressed if compressed else np.savez

    def writer(temporary: Path) -> None:
        with open(temporary, "wb") as handle:
            save(handle, **arrays)

    return atomic_write(path, writer)


def write_exr(path: str | os.PathLike, image: Any, comment: str | None = None) -> Path:
    """Write an [H, W, 3] (RGB) or [H, W] / [H, W, 1] (Y) image as float32 OpenEXR (ZIP compressed).

    Non-finite values are written as they are (EXR stores inf/NaN). Returns the path.
    """
    import OpenEXR  # the EXR bindings load only where an EXR is written

    array = np.ascontiguousarray(as_image(image), dtype=np.float32)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    if comment:
        header["comment"] = comment
    channels = {"RGB": array} if array.shape[2] == 3 else {"Y": np.ascontiguousarray(array[..., 0])}

    def writer(temporary: Path) -> None:
        with OpenEXR.File(header, channels) as output:
            output.write(str(temporary))

    return atomic_write(path, writer)


def write_png(path: str | os.PathLike, image: Any, exposure: float | None = None, tonemap: bool = True) -> Path:
    """Write a PNG preview: linear radiance tone-mapped by :func:`mislab.imageio.tonemap_srgb` (or,
    with ``tonemap=False``, an already display-ready uint8 / [0,1] float [H, W, 3|4] image)."""
    from PIL import Image  # Pillow loads only where a PNG is written

    if tonemap:
        pixels = tonemap_srgb(image, exposure)
    else:
        pixels = np.asarray(image.detach().cpu().numpy() if hasattr(image, "detach") else image)
        if pixels.dtype != np.uint8:
            pixels = np.round(np.clip(pixels, 0, 1) * 255).astype(np.uint8)
    return atomic_write(path, lambda temporary: Image.fromarray(pixels).save(temporary, format="PNG"))


def slug(label: str) -> str:
    """A file-name-safe form of a method label (lower case, runs of other characters -> '-')."""
    keep = [c if c.isalnum() else "-" for c in label.lower()]
    text = "".join(keep)
    while "--" in text:
        text = text.replace("--", "-")
    return text.strip("-") or "method"
