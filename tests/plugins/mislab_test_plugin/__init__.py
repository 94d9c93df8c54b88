"""A tiny mislab plugin: the test suite loads it by both plugin routes, and it shows a plugin
author the layout.

Importing the package registers its entries, one module per concept, each declaring its entry next
to its code:

* :mod:`.scene` -- the scene type ``plugin-box`` (:data:`mislab.scenes.registry.SCENES`);
* :mod:`.technique` -- the point sampler ``plugin-swapped-area``
  (:data:`mislab.techniques.registry.POINT_SAMPLERS`).

A weighting method is one more module beside ``scene.py`` (registering in the weighting-method
registry), imported below and named in :data:`REGISTERED`; the tests (``tests/test_plugins.py``)
then check that ``mislab list`` shows it, with no other change.
"""

__version__ = "0.1.0"

from mislab_test_plugin import scene  # noqa: E402,F401  (registers plugin-box)
from mislab_test_plugin import technique  # noqa: E402,F401  (registers plugin-swapped-area)

REGISTERED = {
    "scene": "plugin-box",
    "point sampler": "plugin-swapped-area",
}
"""What this plugin registers: concept (a key of :func:`mislab.registry.registries`) -> entry name."""
