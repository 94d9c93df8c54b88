"""Run folders that are all or nothing, and staged folders in general (run folders, cache entries).

Every output folder of the lab (a ``mislab run`` / ``mislab design`` run, a report, a cached
reference) is written the same way:

1. a fresh *staging folder* is made next to the target, in the same parent (so the same
   filesystem), named ``.<target name>.staging.<host>.<pid>.<token>``;
2. everything is written into it; a run ends with the completion marker ``run.complete.json``
   (:data:`MARKER`, written last: kind, config hash, version, times, the list of files);
3. the staging folder is moved onto the target in one ``rename`` -- into an absent or empty
   target, or, when replacing, by an atomic exchange of the two folders (Linux ``renameat2``
   ``RENAME_EXCHANGE``; elsewhere two renames) after which the old folder is deleted.

So a target is either what it was before or the complete new folder; a reader never sees a mix.
On an exception (including ``KeyboardInterrupt`` and the ``SystemExit`` the CLI raises on SIGTERM)
the staging folder is deleted. A SIGKILL can leave one behind: its name is never taken for a run
(:func:`is_complete` is false for it), and the next staging of the same target deletes it once
its owner process (host and pid in its name) is gone -- a folder of a live process, or of another
host, is never touched.

Reusable pieces: :func:`staged_run` (a run folder with marker, ``overwrite`` / ``resume``),
:func:`staged_folder` (any folder, replaced as a whole), :func:`is_complete`, :func:`read_marker`,
:func:`run_info` (what every run kind writes to ``run_info.json``: versions, commit, dirty flag,
overrides, sweep id, plugins) and :func:`provenance` (sets the overrides and sweep id it records).
"""

from __future__ import annotations

import ctypes
import errno
import hashlib
import json
import logging
import os
import re
import secrets
import shutil
import platform
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

from mislab.outputs import write_json
from mislab.plugins import plugin_records

__all__ = ["MARKER", "RunFolderError", "StagedRun", "staged_run", "staged_folder", "is_complete", "read_marker",
           "config_sha256", "is_staging_folder", "remove_stale_staging", "run_info", "git_commit"]

MARKER = "run.complete.json"
"""Completion marker of a run folder, written last (``marker_version``, ``kind``, ``config_sha256``,
``mislab_version``, ``run_id``, ``started_utc``, ``completed_utc``, ``host``, ``pid``, ``files``)."""

MARKER_VERSION = 1

_log = logging.getLogger(__name__)

# Top-level names a mislab run folder may hold (all run kinds, plus a report written into it).
_RUN_FILES = {MARKER, "metrics.json", "config.resolved.yaml", "config.yaml", "run_info.json"}
_RUN_ENTRY_SUFFIXES = {".json", ".yaml", ".png", ".exr", ".npz", ".pt", ".md", ".txt"}
_RUN_SUBFOLDERS = {"images", "errors", "weights", "charts", "report"}
_STAGING = re.compile(r"^\.(?P<name>.+)\.staging\.(?P<host>[A-Za-z0-9-]+)\.(?P<pid>\d+)\.(?P<token>[0-9a-f]+)$")


class RunFolderError(ValueError):
    """A run folder (or report / cache folder) that cannot be used as asked; one line naming it."""


def _host() -> str:
    return re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname()) or "host"


def _utc(seconds: float | None = None) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(seconds))


def config_sha256(config: Any) -> str:
    """SHA-256 of a JSON-serialisable config (keys sorted): the identity of a run for ``resume``."""
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()


# ------------------------------------------------------------------------------------ staging names
def is_staging_folder(path: str | os.PathLike) -> bool:
    """Whether ``path`` is named like a staging folder (``.<name>.staging.<host>.<pid>.<token>``)."""
    return _STAGING.match(Path(path).name) is not None


def _staging_path(target: Path) -> Path:
    return target.parent / f".{target.name}.staging.{_host()}.{os.getpid()}.{secrets.token_hex(6)}"


def _process_gone(pid: int) -> bool:
    """True when no live process has this pid (a zombie counts as gone). Unsure -> False (keep)."""
    if pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except (PermissionError, OSError):
        return False
    try:   # Linux: a zombie (killed, not yet reaped) still answers kill(pid, 0)
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        return state in ("Z", "X")
    except (OSError, IndexError):
        return False


def remove_stale_staging(target: str | os.PathLike) -> list[Path]:
    """Delete the staging folders of ``target`` left by processes of this host that are gone
    (e.g. SIGKILLed); returns the deleted paths. Folders of live processes or other hosts stay."""
    target = Path(target)
    removed = []
    try:
        entries = list(target.parent.iterdir())
    except OSError:
        return removed
    for entry in entries:
        match = _STAGING.match(entry.name)
        if (match is None or match["name"] != target.name or match["host"] != _host()
                or not _process_gone(int(match["pid"]))):
            continue
        _remove_folder(entry)
        removed.append(entry)
    return removed


def _remove_folder(path: Path) -> None:
    """Delete a folder; its marker first, so a half-deleted run never looks complete."""
    try:
        (path / MARKER).unlink(missing_ok=True)
    except OSError:
        pass
    shutil.rmtree(path, ignore_errors=True)


# ------------------------------------------------------------------------------------ moving into place
_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(first: Path, second: Path) -> bool:
    """Atomically swap two paths (Linux renameat2 RENAME_EXCHANGE); False where unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    result = renameat2(_AT_FDCWD, os.fsencode(first), _AT_FDCWD, os.fsencode(second), _RENAME_EXCHANGE)
    if result == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.ENOSYS, errno.EINVAL, errno.EOPNOTSUPP):
        return False
    raise OSError(code, os.strerror(code), str(second))


def _move_into_place(staging: Path, target: Path, replace: bool) -> None:
    """Move ``staging`` onto ``target``: into an absent or empty target always; onto a non-empty
    one only with ``replace`` (the old folder is swapped out whole, then deleted)."""
    try:
        os.rename(staging, target)          # atomic; fails on a non-empty target folder
        return
    except OSError as error:
        if error.errno not in (errno.ENOTEMPTY, errno.EEXIST) or not replace:
            if error.errno in (errno.ENOTEMPTY, errno.EEXIST):
                raise RunFolderError(f"{target}: filled by another process while this one was writing; "
                                     "its contents are kept and the new output was discarded") from error
            raise
    if _exchange(staging, target):
        _remove_folder(staging)             # now holds the old folder
        return
    old = _staging_path(target)             # fallback: two renames (a short window without target)
    os.rename(target, old)
    os.rename(staging, target)
    _remove_folder(old)


@contextmanager
def staged_folder(target: str | os.PathLike, replace: bool = True) -> Iterator[Path]:
    """Yield a fresh, empty staging folder next to ``target``; on success move it onto ``target``
    (replacing an existing folder as a whole when ``replace``), on any exception delete it.

    The staging folder has the umask's ordinary permissions (0755 with umask 022). Stale staging
    folders of ``target`` (owner process gone) are deleted first. A ``target`` that is an existing
    file, or whose parent cannot be made, raises :class:`RunFolderError`.
    """
    target = Path(target)
    if target.exists() and not target.is_dir():
        raise RunFolderError(f"{target}: is an existing file, not a folder")
    location = Path(os.path.realpath(target))   # '.', '..' and symlinks resolved: the staging folder is a sibling
    try:
        location.parent.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        reason = "a file is in the way" if isinstance(error, (FileExistsError, NotADirectoryError)) \
            else error.strerror or str(error)
        raise RunFolderError(f"{target}: cannot make its parent folder {str(target.parent)!r} ({reason})") from error
    remove_stale_staging(location)
    staging = _staging_path(location)
    try:
        os.mkdir(staging, 0o777)            # the umask applies (unlike tempfile.mkdtemp: 0700)
    except OSError as error:
        raise RunFolderError(f"{target}: cannot write next to it ({error.strerror or error})") from error
    try:
        yield staging
        _move_into_place(staging, location, replace)
    finally:
        if staging.exists():
            _remove_folder(staging)


# ------------------------------------------------------------------------------------ run folders
def read_marker(path: str | os.PathLike) -> dict[str, Any] | None:
    """The completion marker of a run folder, or None (no marker, unreadable, or a staging folder)."""
    path = Path(path)
    if is_staging_folder(path):
        return None
    try:
        marker = json.loads((path / MARKER).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(marker, dict) or not isinstance(marker.get("kind"), str):
        return None
    return marker


def is_complete(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a finished run folder: a folder (not a staging folder) with a valid marker."""
    return Path(path).is_dir() and read_marker(path) is not None


def _looks_like_run(path: Path) -> bool:
    """A folder mislab may replace with ``overwrite``: a run, complete or not (only run files)."""
    entries = list(path.iterdir())
    if not any(entry.name in _RUN_FILES for entry in entries):
        return False
    if (path / MARKER).is_file():
        return True
    return all(entry.name in _RUN_SUBFOLDERS if entry.is_dir() else entry.suffix in _RUN_ENTRY_SUFFIXES
               for entry in entries)


@dataclass
class StagedRun:
    """A run being written. ``path``: the folder to write into (the staging folder; with ``kept``
    the finished run itself, not to be written); ``target``: the run folder; ``run_id``: unique
    id of this run (also in the marker); ``kept``: a complete run of the same config was found and
    kept (``resume``); ``marker``: the kept run's marker."""

    target: Path
    path: Path
    run_id: str
    kept: bool = False
    marker: dict[str, Any] | None = None


def _check_target(target: Path, kind: str, sha: str | None, overwrite: bool, resume: bool) -> dict | None:
    """Decide before any work what to do with ``target``; returns the marker of a run to keep
    (resume), None to write; raises RunFolderError (one line) when the target must not be touched."""
    if not target.exists():
        return None
    if not target.is_dir():
        raise RunFolderError(f"{target}: is an existing file, not a run folder (choose another --out)")
    if is_staging_folder(target):
        raise RunFolderError(f"{target}: is a staging folder of an unfinished run, not a run folder")
    if not any(target.iterdir()):
        return None
    marker = read_marker(target)
    if marker is not None:
        same = sha is None or marker.get("config_sha256") == sha
        if resume:
            if same and marker.get("kind") == kind:
                return marker
            raise RunFolderError(f"{target}: holds a complete {marker.get('kind')} run of another config; "
                                 "pass --overwrite to replace it or choose another --out")
        if overwrite:
            return None
        raise RunFolderError(f"{target}: holds a complete {marker.get('kind')} run (completed "
                             f"{marker.get('completed_utc')}); pass --overwrite to replace it, --resume to keep it")
    if not _looks_like_run(target):
        raise RunFolderError(f"{target}: is not empty and holds files that are not a mislab run; "
                             "not replaced even with --overwrite (choose another --out)")
    if overwrite or resume:
        return None
    raise RunFolderError(f"{target}: holds an incomplete run (interrupted, or from before run markers); "
                         "pass --overwrite (or --resume) to redo it")


@contextmanager
def staged_run(out: str | os.PathLike, kind: str, config: Any = None, overwrite: bool = False,
               resume: bool = False, announce_kept: bool = True) -> Iterator[StagedRun]:
    """Write a run folder all or nothing (module docstring). Call after validating the config and
    before any expensive work: the target is checked first.

    kind: the run kind recorded in the marker (e.g. ``rendering``, ``lab1d``, ``design/oned``).
    config: the validated config (JSON-serialisable); its :func:`config_sha256` goes into the marker.
    An absent or empty ``out`` is written. A non-empty ``out`` raises :class:`RunFolderError`
    unless ``overwrite`` (a run, complete or not, is replaced once the new one is complete) or
    ``resume`` (a complete run of the same kind and config is kept: ``kept`` is set and nothing is
    written; an incomplete one is redone). A folder holding anything but run files is never replaced.
    announce_kept: log a warning naming a kept run (``mislab run --resume``); a sweep passes False
    and counts its kept runs in its own summary instead.
    """
    target = Path(out)
    sha = None if config is None else config_sha256(config)
    kept = _check_target(target, kind, sha, overwrite, resume)
    if kept is not None:
        if announce_kept:
            _log.warning("%s: holds a complete %s run of this config (completed %s); kept (--resume)",
                         target, kind, kept.get("completed_utc"))
        yield StagedRun(target, target, str(kept.get("run_id")), kept=True, marker=kept)
        return
    started = time.time()
    run_id = f"{_utc(started)}-{secrets.token_hex(4)}"
    with staged_folder(target, replace=overwrite or resume) as staging:
        run = StagedRun(target, staging, run_id)
        yield run
        files = sorted(str(p.relative_to(staging)) for p in staging.rglob("*") if p.is_file())
        marker = {"marker_version": MARKER_VERSION, "kind": kind, "config_sha256": sha,
                  "mislab_version": _version(), "run_id": run_id, "started_utc": _utc(started),
                  "completed_utc": _utc(), "host": socket.gethostname(), "pid": os.getpid(), "files": files}
        write_json(staging / MARKER, marker)   # last file of the run
        run.marker = marker


def _git(arguments: list[str], directory: Path | None) -> str | None:
    try:
        result = subprocess.run(["git", *arguments], cwd=directory or Path(__file__).resolve().parent,
                                capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return result.stdout if result.returncode == 0 else None


def git_commit(directory: Path | None = None) -> str:
    """``git rev-parse HEAD`` of the source tree, or 'unknown'."""
    output = _git(["rev-parse", "HEAD"], directory)
    return output.strip() if output and output.strip() else "unknown"


def git_dirty(directory: Path | None = None) -> bool | None:
    """Whether the source tree has uncommitted changes to tracked files (``git status --porcelain``);
    None when it is not a git checkout (an installed package)."""
    output = _git(["status", "--porcelain", "--untracked-files=no"], directory)
    return None if output is None else bool(output.strip())


_PROVENANCE: ContextVar[dict[str, Any]] = ContextVar("mislab_run_provenance", default={})


@contextmanager
def provenance(overrides: list[str] | tuple[str, ...] = (), sweep_id: str | None = None,
               sweep_run: str | None = None) -> Iterator[None]:
    """Within the block, :func:`run_info` records these: the ``--set`` overrides (in order), and for a
    run of a sweep the sweep's id and the run's name in it. A context variable: each thread (a Dask
    worker's task) and each process sets its own."""
    token = _PROVENANCE.set({"overrides": list(overrides), "sweep_id": sweep_id, "sweep_run": sweep_run})
    try:
        yield
    finally:
        _PROVENANCE.reset(token)


def run_info(run_id: str | None, plugins: list[str] | tuple[str, ...] = ()) -> dict[str, Any]:
    """Provenance every run kind writes to ``run_info.json``: ``mislab_version``, ``git_commit``,
    ``git_dirty`` (uncommitted changes to tracked files; None outside a git checkout), ``torch_version``,
    ``python``, ``host``, ``started_utc``, ``run_id``, ``overrides`` (the ``--set`` / sweep overrides that
    made this run's config), ``sweep_id`` and ``sweep_run`` (None outside a sweep; see :func:`provenance`)
    and ``plugins`` -- the plugins loaded (:func:`mislab.plugins.plugin_records`: the installed entry
    points and the config's ``plugins``, each with module, version, file and route)."""
    import torch  # every run has it loaded; kept out of this module's import (reports do not need it)

    context = _PROVENANCE.get()
    return {"mislab_version": _version(), "git_commit": git_commit(), "git_dirty": git_dirty(),
            "torch_version": torch.__version__, "python": platform.python_version(), "host": socket.gethostname(),
            "started_utc": _utc(), "run_id": run_id, "overrides": list(context.get("overrides", [])),
            "sweep_id": context.get("sweep_id"), "sweep_run": context.get("sweep_run"),
            "plugins": plugin_records(plugins)}


def _version() -> str:
    import mislab

    return mislab.__version__
