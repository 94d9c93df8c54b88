"""Contract checks generated from the registries, public so that a plugin author runs them on a new
entry with one call. One module per concept:

* :mod:`mislab.testing.scenes` -- scene types (:func:`~mislab.testing.scenes.check_scene_type`).
"""

from mislab.testing import scenes

__all__ = ["scenes"]
