"""Contract checks for extension authors: the checks mislab's own generated tests run on every entry
of its registries, callable on a new technique, weighting or scene in one line (no pytest needed)::

    from mislab.testing import check_direction_technique
    check_direction_technique({"type": "light", "selection": "my-selection"})   # AssertionError on failure

Submodules: :mod:`mislab.testing.techniques` (direction and 1-D techniques); the weighting and scene
checks live in :mod:`mislab.testing.weighting` and :mod:`mislab.testing.scenes` when present. Every
public name of every present submodule is re-exported here.
"""

from __future__ import annotations

import importlib

_SUBMODULES = ("techniques", "weighting", "scenes")

__all__: list[str] = []
for _name in _SUBMODULES:
    try:
        _module = importlib.import_module(f"{__name__}.{_name}")
    except ModuleNotFoundError as _error:  # a submodule that is not part of this version
        if _error.name != f"{__name__}.{_name}":
            raise
        continue
    for _public in getattr(_module, "__all__", ()):
        globals()[_public] = getattr(_module, _public)
        __all__.append(_public)
del _name
