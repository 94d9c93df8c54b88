"""numba's on-disk cache, kept fresh across source files.

numba (0.68) reuses a cached compiled function while the content of the function's OWN source file is
unchanged (sha256 of that file, in the cache index). A kernel that calls (and inlines) compiled functions or
reads constants of ANOTHER module -- :mod:`mislab.scenes.kernel` uses :mod:`mislab.techniques.kernels`, which
reads :mod:`mislab.techniques.geometry` and :mod:`mislab.techniques.kernel_forms` -- would then run stale code
after an edit of that other module alone (seen: an edit of ``techniques/kernels.py`` had no effect until the
cache of ``scenes/kernel.py`` was deleted by hand).

:func:`refresh_dependent_cache` closes that gap: called at the import of the dependent module, before any of its
kernels is called, it compares a sha256 of the dependencies' contents with the one recorded beside the cache and,
when they differ, removes the module's cache index files (``<module>.*.nbi``): numba then recompiles and writes
them anew (the cache heals itself). Only the caches numba writes beside the sources (``__pycache__``, the
default for a writable tree) or under ``NUMBA_CACHE_DIR`` are handled.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Sequence
from pathlib import Path

from mislab.outputs import write_text

__all__ = ["dependency_stamp", "refresh_dependent_cache"]

STAMP_SUFFIX = ".dependencies.sha256"
"""The file beside a module's cache that records its dependencies' stamp: ``<module stem>.dependencies.sha256``."""


def dependency_stamp(dependencies: Sequence[str | os.PathLike]) -> str:
    """sha256 (hex) of the dependencies' names and contents, in the given order."""
    digest = hashlib.sha256()
    for dependency in dependencies:
        path = Path(dependency)
        digest.update(path.name.encode() + b"\0")
        digest.update(path.read_bytes())
        digest.update(b"\0")
    return digest.hexdigest()


def _cache_directories(module_file: Path) -> list[Path]:
    directories = [module_file.parent / "__pycache__"]
    user_directory = os.environ.get("NUMBA_CACHE_DIR")
    if user_directory:  # numba's user-provided locator: <NUMBA_CACHE_DIR>/<parent dir name>_<sha1 of the dir>
        directories += sorted(Path(user_directory).glob(f"{module_file.parent.name}_*"))
    return directories


def refresh_dependent_cache(module_file: str | os.PathLike, dependencies: Sequence[str | os.PathLike]) -> bool:
    """Remove ``module_file``'s numba cache index when the dependencies' contents changed since the stamp beside it
    was written (or there is no stamp yet but an index exists); record the new stamp. Returns True when an index was
    removed. A cache directory that cannot be written is left alone (numba then recompiles or falls back as usual)."""
    module_file = Path(module_file).resolve()
    stamp = dependency_stamp(dependencies)
    removed = False
    for directory in _cache_directories(module_file):
        if not directory.is_dir():
            continue
        stamp_file = directory / (module_file.stem + STAMP_SUFFIX)
        try:
            recorded = stamp_file.read_text().strip() if stamp_file.exists() else None
            if recorded == stamp:
                continue
            for index in directory.glob(f"{module_file.stem}.*.nbi"):
                index.unlink(missing_ok=True)
                removed = True
            write_text(stamp_file, stamp + "\n")  # atomic: concurrent processes may refresh at once
        except OSError:
            continue
    return removed
