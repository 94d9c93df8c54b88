"""Contract checks generated from the registries, public so that a plugin author runs them on a new
entry with one call (no pytest needed; an AssertionError says what is wrong). One module per concept:

* :mod:`mislab.testing.techniques` -- direction and 1-D techniques
  (:func:`~mislab.testing.techniques.check_direction_technique`,
  :func:`~mislab.testing.techniques.check_technique_1d`);
* :mod:`mislab.testing.scenes` -- scene types (:func:`~mislab.testing.scenes.check_scene_type`);
* :mod:`mislab.testing.weighting` -- weighting methods, where present.

Every public name of every present submodule is also available here
(``from mislab.testing import check_direction_technique``).
"""

from __future__ import annotations

import importlib

_SUBMODULES = ("techniques", "scenes", "weighting")

__all__: list[str] = []
for _name in _SUBMODULES:
    try:
        _module = importlib.import_module(f"{__name__}.{_name}")
    except ModuleNotFoundError as _error:  # a submodule that is not part of this version
        if _error.name != f"{__name__}.{_name}":
            raise
        continue
    __all__.append(_name)
    for _public in getattr(_module, "__all__", ()):
        if _public in globals() and globals()[_public] is not getattr(_module, _public):
            raise ImportError(f"mislab.testing.{_name} exports {_public!r}, which another submodule exports too")
        globals()[_public] = getattr(_module, _public)
        __all__.append(_public)
del _name
