"""The run kinds and the one dispatch from a config mapping to its runner.

A config with a top-level ``design`` key is a technique-design run (:mod:`mislab.design`), one with
``problem`` a 1-D lab run (:mod:`mislab.lab1d`), one with ``scene`` a rendering run
(:mod:`mislab.experiments`). ``mislab run``, ``mislab design`` and ``mislab sweep`` all go through
:func:`config_kind` and :func:`run_kind_config`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mislab.config import ConfigError

__all__ = ["config_kind", "run_kind_config", "validate_kind_config", "KINDS"]

KINDS = ("lab1d", "rendering", "design")


def config_kind(raw: dict[str, Any]) -> str:
    """``"design"``, ``"lab1d"`` or ``"rendering"`` for a config mapping; ConfigError otherwise."""
    if not isinstance(raw, dict):
        raise ConfigError("config: the top level must be a mapping")
    if "design" in raw:
        return "design"
    if "problem" in raw:
        return "lab1d"
    if "scene" in raw:
        return "rendering"
    hint = " (this looks like a scene block: put it under 'scene:')" if "type" in raw else ""
    raise ConfigError(f"config: needs a top-level 'problem' (1-D lab), 'scene' (rendering) or 'design' key{hint}")


def validate_kind_config(raw: dict[str, Any]) -> str:
    """Validate ``raw`` by its kind's schema without any work (ConfigError naming the key); its kind.
    A design config is checked in full (:func:`mislab.design.config.parse_design_config`: its
    rendering part, ``learned``, ``training``, the techniques against the scene's light count)
    without building its scene or rendering its reference."""
    kind = config_kind(raw)
    if kind == "design":
        from mislab.design.config import parse_design_config

        parse_design_config(raw)
    elif kind == "lab1d":
        from mislab.lab1d.config import parse_config

        parse_config(raw)
    elif kind == "rendering":
        from mislab.experiments.runner import parse_config

        parse_config(raw)
    return kind


def run_kind_config(raw: dict[str, Any], out: Path | str, overwrite: bool = False, resume: bool = False,
                    show_progress: bool | None = None, announce_kept: bool = True) -> Any:
    """Run the config by its kind into the run folder ``out`` (all or nothing, :mod:`mislab.runs`);
    returns what the kind's ``run_config`` returns (a summary, the metrics path, the metrics).
    show_progress: the run's progress bars (None: the kind's default; False: none, as in a sweep's
    workers); announce_kept: log a run kept by ``resume`` (a sweep counts them in its summary)."""
    kind = config_kind(raw)
    if kind == "lab1d":
        from mislab.lab1d import run_config
    elif kind == "rendering":
        from mislab.experiments import run_config
    else:
        from mislab.design.run import run_config
    return run_config(raw, Path(out), overwrite=overwrite, resume=resume, show_progress=show_progress,
                      announce_kept=announce_kept)
