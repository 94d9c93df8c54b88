"""Plugins: your own module adds weightings, techniques or scenes to mislab without editing it.

A plugin is an ordinary Python module that registers entries when it is imported, e.g.
``SCENES.register(SceneType(...))`` (:mod:`mislab.scenes.registry`); every registry is listed by
:func:`mislab.registry.registries`. mislab imports plugins by two routes:

1. **A config names them**: a top-level ``plugins:`` key, accepted by every config kind (1-D lab,
   rendering, design)::

       plugins: [my_lab.scenes]          # imported before the rest of the config is validated
       scene: {type: my-room, width: 64}

   The modules are imported (in order) before any other key is validated, so the config may use
   what they register. A module that cannot be imported is a one-line error naming the key
   (``config: key 'plugins.0': cannot import 'my_lab.scenes': no module named 'my_lab'``). The key
   is kept in the resolved config (so a run folder's config runs again) and left out when empty
   (so configs without plugins keep their hashes).
2. **An installed distribution declares them** in the entry-point group ``mislab.plugins``::

       [project.entry-points."mislab.plugins"]
       my-lab = "my_lab.mislab_plugin"              # a module: imported
       my-other = "my_lab.setup:register"           # an object: imported, then called with no arguments

   Entry points are loaded once per process, lazily: before a config is validated, before
   ``mislab list``, and when a scene type is not found.

**A config that names plugins runs their code**, with your rights, like any Python import: run
configs you trust only. Every run records what was loaded in ``run_info.json`` (``plugins``: module,
version, file, route; see :func:`plugin_records`).
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import importlib.metadata
import sys
from collections.abc import Iterable, Sequence
from typing import Any

from pydantic import BaseModel, Field, model_serializer, model_validator

from mislab.config import ConfigError

__all__ = ["ENTRY_POINT_GROUP", "BUILTIN_ENTRY_MODULES", "Plugin", "PluginError", "PluginsKey", "import_plugin",
           "import_plugins", "load_builtin_entries", "load_entry_points", "load_entry_point_plugins", "load_all_entries",
           "plugin_records"]

ENTRY_POINT_GROUP = "mislab.plugins"
"""The entry-point group mislab loads plugins from."""

BUILTIN_ENTRY_MODULES = ("mislab.estimators", "mislab.techniques", "mislab.scenes.procedural")
"""The packages whose import registers mislab's own entries (weighting methods, techniques, scenes);
:func:`load_all_entries` imports them so that every registry is complete (``mislab list``)."""


class PluginError(ConfigError):
    """A plugin that cannot be loaded (missing module, an error while importing it); one line."""


@dataclasses.dataclass(frozen=True)
class Plugin:
    """A loaded plugin. module: its import name; version: its distribution's version (or the module's
    ``__version__``), None if neither; file: the module's file (None for a namespace package);
    route: ``"config"`` or ``"entry point NAME"``."""

    module: str
    version: str | None
    file: str | None
    route: str

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _first_line(error: BaseException) -> str:
    text = str(error).strip().splitlines()
    return f"{type(error).__name__}: {text[0]}" if text else type(error).__name__


def _version(module: Any, distribution: str | None = None) -> str | None:
    names = [distribution] if distribution else []
    top = module.__name__.partition(".")[0]
    try:
        names += importlib.metadata.packages_distributions().get(top, [])
    except Exception:  # noqa: BLE001 -- broken metadata elsewhere must not stop a run
        pass
    for name in names:
        try:
            return importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
    version = getattr(module, "__version__", None)
    return version if isinstance(version, str) else None


def _describe(module: Any, route: str, distribution: str | None = None) -> Plugin:
    file = getattr(module, "__file__", None)
    return Plugin(module.__name__, _version(module, distribution), str(file) if file else None, route)


def load_builtin_entries() -> None:
    """Import :data:`BUILTIN_ENTRY_MODULES` (mislab's own entries). Done before any plugin is imported,
    so a plugin that reuses a built-in name is the one that fails ("registered already")."""
    for name in BUILTIN_ENTRY_MODULES:
        importlib.import_module(name)


def _import(name: Any) -> Plugin:
    """Import a plugin module; ValueError with a one-line reason (no key) when that fails."""
    if not isinstance(name, str) or not name.strip() or name != name.strip():
        raise ValueError(f"expected a module name (e.g. my_lab.scenes), got {name!r}")
    load_builtin_entries()
    try:
        module = importlib.import_module(name)
    except ModuleNotFoundError as error:
        missing = error.name or name
        if name == missing or name.startswith(missing + "."):
            raise ValueError(f"cannot import {name!r}: no module named {missing!r} "
                             "(is it installed, or on PYTHONPATH?)") from None
        raise ValueError(f"importing {name!r} failed: {_first_line(error)}") from None
    except Exception as error:  # noqa: BLE001 -- any failure of a plugin's code is reported in one line
        raise ValueError(f"importing {name!r} failed: {_first_line(error)}") from None
    return _describe(module, "config")


def _module_list(modules: Any) -> Sequence[Any]:
    if isinstance(modules, (str, bytes)) or not isinstance(modules, Sequence):
        raise ValueError(f"expected a list of module names (e.g. [my_lab.scenes]), got {modules!r}")
    return modules


def import_plugin(name: Any, where: str = "plugins.0", source: str = "config") -> Plugin:
    """Import the plugin module ``name``; :class:`PluginError` naming ``where`` (``config: key
    'plugins.0': ...``; without ``where`` just ``<source>: ...``) when it is not a module name, is
    missing, or fails while importing."""
    try:
        return _import(name)
    except ValueError as error:
        raise PluginError(f"{source}: key '{where}': {error}" if where else f"{source}: {error}") from None


def import_plugins(modules: Sequence[Any], path: str = "plugins") -> tuple[Plugin, ...]:
    """Import the plugin modules of a config's ``plugins`` list, in order (errors name ``path.<i>``)."""
    try:
        modules = _module_list(modules)
    except ValueError as error:
        raise PluginError(f"config: key '{path}': {error}") from None
    return tuple(import_plugin(name, f"{path}.{index}") for index, name in enumerate(modules))


def load_entry_points(entry_points: Iterable[importlib.metadata.EntryPoint]) -> tuple[Plugin, ...]:
    """Load the given entry points (see the module docstring): import each module, call the named
    object if the entry point names one. :class:`PluginError` (one line, naming the entry point and
    its distribution) when one fails. Use :func:`load_entry_point_plugins` for the installed ones."""
    loaded, entry_points = [], list(entry_points)
    if entry_points:
        load_builtin_entries()
    for point in entry_points:
        distribution = getattr(point, "dist", None)
        label = f"entry point {point.name!r} = {point.value!r} (group {ENTRY_POINT_GROUP}" + (
            f", distribution {distribution.name} {distribution.version})" if distribution is not None else ")")
        try:
            target = point.load()
            if point.attr:
                target()
        except Exception as error:  # noqa: BLE001 -- any failure of a plugin's code is reported in one line
            raise PluginError(f"{label}: loading failed: {_first_line(error)}") from None
        module = sys.modules[point.module]
        loaded.append(_describe(module, f"entry point {point.name}", distribution.name if distribution else None))
    return tuple(loaded)


@functools.cache
def load_entry_point_plugins() -> tuple[Plugin, ...]:
    """Load the installed ``mislab.plugins`` entry points, once per process (the result is kept; a
    failure is not, so it is reported again next time). Returns what was loaded."""
    return load_entry_points(importlib.metadata.entry_points(group=ENTRY_POINT_GROUP))


def load_all_entries() -> tuple[Plugin, ...]:
    """Fill every registry: import :data:`BUILTIN_ENTRY_MODULES`, then load the installed entry-point
    plugins (returned)."""
    load_builtin_entries()
    return load_entry_point_plugins()


def plugin_records(modules: Sequence[str] = ()) -> list[dict[str, Any]]:
    """What a run records in ``run_info.json``: the entry-point plugins, then the config's ``plugins``
    (already imported by validation), each ``{module, version, file, route}``."""
    records = [plugin.as_dict() for plugin in load_entry_point_plugins()]
    known = {record["module"] for record in records}
    for index, name in enumerate(modules):
        plugin = import_plugin(name, f"plugins.{index}")
        if plugin.module not in known:
            records.append(plugin.as_dict())
            known.add(plugin.module)
    return records


class PluginsKey(BaseModel):
    """Mixin of every top-level config schema: the ``plugins`` key (module docstring, route 1).

    Its validator runs before any other key is validated: it loads the entry-point plugins and
    imports the named modules; an error names ``plugins`` / ``plugins.<i>``. An empty list is left
    out of ``model_dump``, so the dump (and hash) of a config without plugins is what it was before
    the key existed. Use as ``class MyConfig(PluginsKey, <strict base>)``."""

    plugins: list[str] = Field(default_factory=list, description="plugin modules imported before the rest of the "
                                                                 "config is validated (their code runs)")

    @model_validator(mode="before")
    @classmethod
    def _import_plugins(cls, data: Any) -> Any:
        try:
            load_entry_point_plugins()
        except PluginError as error:
            raise ValueError(f"plugins: an installed plugin failed: {error}") from None
        if isinstance(data, dict) and "plugins" in data:
            try:
                modules = _module_list(data["plugins"])
            except ValueError as error:
                raise ValueError(f"plugins: {error}") from None
            for index, name in enumerate(modules):
                try:
                    _import(name)
                except ValueError as error:
                    raise ValueError(f"plugins.{index}: {error}") from None
        return data

    @model_serializer(mode="wrap")
    def _drop_empty_plugins(self, handler: Any) -> Any:
        data = handler(self)
        if isinstance(data, dict) and not self.plugins:
            data.pop("plugins", None)
        return data
