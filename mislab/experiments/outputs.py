"""Atomic output writers of a run directory (via :func:`mislab.imageio.atomic_write`)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from mislab.imageio import atomic_write
from mislab.runs import git_commit  # noqa: F401  (moved to mislab.runs; kept importable here)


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


def slug(label: str) -> str:
    """A file-name-safe form of a method label."""
    keep = [c if c.isalnum() else "-" for c in label.lower()]
    text = "".join(keep)
    while "--" in text:
        text = text.replace("--", "-")
    return text.strip("-") or "method"
