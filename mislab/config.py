"""YAML loading, ``--set key.path=value`` overrides and the shared config error type.

Each experiment kind validates its own schema with pydantic; :func:`validation_error`
turns a pydantic error into a :class:`ConfigError` whose message names the key path.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml


class ConfigError(ValueError):
    """An invalid experiment config; the message names the offending key."""


def load_config(path: Path | str, overrides: list[str] | tuple[str, ...] = ()) -> dict[str, Any]:
    """Read a YAML mapping from ``path`` and apply ``key.path=value`` overrides (values YAML-parsed)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file {str(path)!r} does not exist")
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise ConfigError(f"{path}: not valid YAML: {error}") from error
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: the top level must be a mapping, got {type(raw).__name__}")
    for override in overrides:
        apply_override(raw, override)
    return raw


def apply_override(raw: dict[str, Any], override: str) -> None:
    """Set ``raw[a][b][c] = value`` from the string ``"a.b.c=value"`` (in place)."""
    if "=" not in override:
        raise ConfigError(f"--set {override!r}: expected KEY.PATH=VALUE")
    key_path, value_text = override.split("=", 1)
    keys = key_path.strip().split(".")
    if not all(keys):
        raise ConfigError(f"--set {override!r}: empty key in {key_path!r}")
    node = raw
    for depth, key in enumerate(keys[:-1]):
        child = node.get(key)
        if child is None:
            child = node[key] = {}
        if not isinstance(child, dict):
            raise ConfigError(f"--set {override!r}: {'.'.join(keys[:depth + 1])!r} is not a mapping")
        node = child
    node[keys[-1]] = yaml.safe_load(value_text)


def validation_error(error: Any, source: str = "config") -> ConfigError:
    """Turn a ``pydantic.ValidationError`` into a ConfigError naming each failing key path."""
    lines = []
    for item in error.errors():
        where = ".".join(str(part) for part in item.get("loc", ())) or "(top level)"
        lines.append(f"{source}: key '{where}': {item.get('msg')}")
    return ConfigError("; ".join(lines))
