"""The on-disk cache of shared heavy inputs: one mechanism for every kind of entry.

Two kinds use it: reference images (:mod:`mislab.scenes.reference`, ``<cache root>/references``) and
trained light-selection tables (:mod:`mislab.techniques.table_cache`, ``<cache root>/tables``).

An ENTRY is one folder named by its key, holding ``meta.json`` (the parameters that determine it,
its code version and the SHA-256 of its arrays, :func:`arrays_sha256`), one ``.npz`` of arrays, and
whatever previews its kind adds. It is written as a whole (:func:`write_entry`: a staging folder of
:mod:`mislab.runs` moved into place, every file through :mod:`mislab.outputs`' atomic writer), so
concurrent writers never mix two entries (the last one wins). It is read through ONE open folder
descriptor (:func:`read_entry`), so a concurrent writer that swaps it cannot mix two versions
either. :func:`load_or_make` loads an entry and, when it cannot be used (missing, stale parameters,
truncated, garbled, edited -- the kind's loader says why), makes it again with a one-line warning
(a cache entry heals itself).

Cache folder (:func:`cache_folder`): ``$MISLAB_CACHE_DIR``, else ``$XDG_CACHE_HOME/mislab``, else
``~/.cache/mislab`` -- never the working directory. :func:`cache_root` resolves a kind's root.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from mislab import outputs

__all__ = ["CacheEntryError", "cache_folder", "cache_root", "arrays_sha256", "key_hash", "read_entry",
           "check_entry", "write_entry", "load_or_make"]

T = TypeVar("T")


class CacheEntryError(ValueError):
    """A cache entry that cannot be used (missing, stale, damaged); the message names the reason."""


def cache_folder() -> Path:
    """mislab's cache folder: ``$MISLAB_CACHE_DIR``, else ``$XDG_CACHE_HOME/mislab``, else ``~/.cache/mislab``."""
    if os.environ.get("MISLAB_CACHE_DIR"):
        return Path(os.environ["MISLAB_CACHE_DIR"]).expanduser()
    if os.environ.get("XDG_CACHE_HOME"):
        return Path(os.environ["XDG_CACHE_HOME"]).expanduser() / "mislab"
    return Path.home() / ".cache" / "mislab"


def cache_root(root: str | os.PathLike | None, default: str) -> Path:
    """A kind's folder of entries: ``root`` when absolute (``~`` expanded), ``cache_folder() / root`` when
    relative, ``cache_folder() / default`` when None (never relative to the working directory)."""
    if root is None:
        return cache_folder() / default
    path = Path(root).expanduser()
    return path if path.is_absolute() else cache_folder() / path


def arrays_sha256(arrays: Mapping[str, np.ndarray]) -> str:
    """SHA-256 over the named arrays (name, dtype, shape and C-order bytes, names sorted)."""
    digest = hashlib.sha256()
    for name in sorted(arrays):
        array = np.ascontiguousarray(arrays[name])
        digest.update(f"{name}|{array.dtype.str}|{array.shape}|".encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


def key_hash(key: Any, digits: int = 16) -> str:
    """``digits`` hex digits of the SHA-256 of ``key``'s canonical JSON (keys sorted)."""
    return hashlib.sha256(outputs.dumps_json(key, indent=None, sort_keys=True).encode()).hexdigest()[:digits]


def _parse(read: Callable[[str], bytes], array_file: str, names: tuple[str, ...]
           ) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    meta = json.loads(read("meta.json").decode())
    if not isinstance(meta, dict):
        raise ValueError("meta.json is not a JSON object")
    with np.load(io.BytesIO(read(array_file)), allow_pickle=False) as data:
        arrays = {name: np.asarray(data[name]) for name in names}
    return meta, arrays


def _replaced(directory: Path, folder: int) -> bool:
    """Whether ``directory`` now names another folder than the open descriptor ``folder``."""
    try:
        return os.stat(directory).st_ino != os.fstat(folder).st_ino
    except OSError:
        return False


def read_entry(directory: str | os.PathLike, array_file: str, names: tuple[str, ...], attempts: int = 3,
               error: type[CacheEntryError] = CacheEntryError) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """(meta.json, the arrays ``names`` of ``array_file``), both read through ONE open folder
    descriptor; if a concurrent writer deleted the old copy mid-read, the new one is read (up to
    ``attempts`` times). Raises ``error`` (a :class:`CacheEntryError`) on a missing file or any read
    or parse error (truncated, emptied, garbled)."""
    directory = Path(directory)
    if not (directory / "meta.json").is_file() or not (directory / array_file).is_file():
        raise error(f"directory: {str(directory)!r} holds no entry (meta.json / {array_file} missing)")
    for attempt in range(attempts):
        folder = None
        try:
            if os.open not in os.supports_dir_fd or not hasattr(os, "O_DIRECTORY"):
                return _parse(lambda name: (directory / name).read_bytes(), array_file, names)
            folder = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)

            def read(name: str) -> bytes:
                with open(name, "rb", opener=lambda path, flags: os.open(path, flags, dir_fd=folder)) as handle:
                    return handle.read()

            return _parse(read, array_file, names)
        except Exception as failure:   # noqa: BLE001 -- any failure to parse the files means a damaged entry
            if isinstance(failure, FileNotFoundError) and folder is not None and attempt + 1 < attempts \
                    and _replaced(directory, folder):
                continue
            reason = f"{type(failure).__name__}: {failure}".splitlines()[0]
            raise error(f"unreadable ({reason})") from failure
        finally:
            if folder is not None:
                os.close(folder)
    raise AssertionError("unreachable")


def check_entry(directory: str | os.PathLike, meta: Mapping[str, Any], arrays: Mapping[str, np.ndarray],
                expected: Mapping[str, Any] | None = None, error: type[CacheEntryError] = CacheEntryError) -> None:
    """Raise ``error`` when a parameter of ``expected`` differs from ``meta``'s (naming each), when
    meta holds no checksum, or when the checksum does not match the arrays (edited or damaged)."""
    problems = [f"{key}: cached {meta.get(key)!r} != wanted {value!r}" for key, value in (expected or {}).items()
                if meta.get(key) != value]
    if problems:
        raise error(f"entry {str(directory)!r} does not match: " + "; ".join(problems))
    if "arrays_sha256" not in meta:
        raise error("meta.json has no checksum of the arrays (written by an older mislab)")
    if meta["arrays_sha256"] != arrays_sha256(arrays):
        raise error("checksum of the arrays does not match meta.json (edited or damaged)")


def write_entry(directory: str | os.PathLike, meta: Mapping[str, Any], array_file: str,
                arrays: Mapping[str, np.ndarray], extra: Callable[[Path], Any] | None = None) -> dict[str, Any]:
    """Write ``array_file`` (uncompressed npz of ``arrays``), ``meta.json`` (``meta`` plus
    ``arrays_sha256``) and what ``extra(folder)`` adds as ONE entry: a staging folder moved onto
    ``directory`` when complete (the last of concurrent writers wins). Returns the meta written."""
    from mislab.runs import staged_folder

    written = dict(meta, arrays_sha256=arrays_sha256(arrays))
    with staged_folder(Path(directory), replace=True) as folder:
        if extra is not None:
            extra(folder)
        outputs.write_npz(folder / array_file, compressed=False, **arrays)
        outputs.write_json(folder / "meta.json", written, sort_keys=True)
    return written


def load_or_make(directory: str | os.PathLike, load: Callable[[Path], T], make: Callable[[], T],
                 what: str, action: str, logger: logging.Logger, force: bool = False) -> T:
    """``load(directory)`` when the entry exists and loads (its loader raises :class:`CacheEntryError`
    naming why it cannot be used); else -- with a one-line warning ``"<what> <directory>: <reason>;
    <action>"`` when it existed -- ``make()``, which makes and writes it. ``force``: always make."""
    directory = Path(directory)
    if not force and directory.exists():
        try:
            return load(directory)
        except CacheEntryError as failure:
            logger.warning("%s %s: %s; %s", what, directory, str(failure).splitlines()[0], action)
    return make()
