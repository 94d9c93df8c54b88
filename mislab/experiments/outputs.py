"""Atomic output writers of a run directory (tmp file + ``os.replace``)."""

from __future__ import annotations

import json
import math
import os
import subprocess
from pathlib import Path
from typing import Any, Callable

import numpy as np
import yaml


def atomic_write(path: Path, writer: Callable[[Path], None]) -> Path:
    """Call ``writer(tmp_path)`` then move the file into ``path`` atomically; returns ``path``.

    The temporary file keeps the final suffix (image writers choose the format by it).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")
    try:
        writer(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def _clean(value: Any) -> Any:
    """JSON-safe copy: non-finite floats -> None, numpy scalars -> Python numbers, Paths -> str."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(float(value)) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.bool_,)):
        return bool(value)
    if isinstance(value, Path):
        return str(value)
    return value


def write_json(path: Path, data: Any) -> Path:
    text = json.dumps(_clean(data), indent=2, allow_nan=False)
    return atomic_write(path, lambda tmp: tmp.write_text(text + "\n"))


def write_yaml(path: Path, data: Any) -> Path:
    text = yaml.safe_dump(_clean(data), sort_keys=False)
    return atomic_write(path, lambda tmp: tmp.write_text(text))


def write_npz(path: Path, **arrays: np.ndarray) -> Path:
    def writer(tmp: Path) -> None:
        with open(tmp, "wb") as handle:
            np.savez_compressed(handle, **arrays)

    return atomic_write(path, writer)


def git_commit(directory: Path | None = None) -> str:
    """``git rev-parse HEAD`` of the source tree, or 'unknown'."""
    try:
        result = subprocess.run(["git", "rev-parse", "HEAD"], cwd=directory or Path(__file__).resolve().parent,
                                capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return result.stdout.strip() if result.returncode == 0 and result.stdout.strip() else "unknown"


def slug(label: str) -> str:
    """A file-name-safe form of a method label."""
    keep = [c if c.isalnum() else "-" for c in label.lower()]
    text = "".join(keep)
    while "--" in text:
        text = text.replace("--", "-")
    return text.strip("-") or "method"
