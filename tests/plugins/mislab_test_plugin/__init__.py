"""A tiny mislab plugin: the test suite loads it by both plugin routes, and it shows a plugin
author the layout.

Importing the package registers its entries, one module per concept, each declaring its entry next
to its code:

* :mod:`.scene` -- the scene type ``plugin-box`` (:data:`mislab.scenes.registry.SCENES`);
* :mod:`.technique` -- the point sampler ``plugin-swapped-area``
  (:data:`mislab.techniques.registry.POINT_SAMPLERS`);
* :mod:`.weighting` -- the weighting method ``plugin-blend``
  (:data:`mislab.estimators.registry.WEIGHTINGS`).

The tests (``tests/test_plugins.py``) check that ``mislab list`` shows each entry named in
:data:`REGISTERED`, run the contract checks of :mod:`mislab.testing` on them, and run
``plugin-render.yaml`` and ``plugin-1d.yaml`` end to end.
"""

__version__ = "0.1.0"

from mislab_test_plugin import scene  # noqa: E402,F401  (registers plugin-box)
from mislab_test_plugin import technique  # noqa: E402,F401  (registers plugin-swapped-area)
from mislab_test_plugin import weighting  # noqa: E402,F401  (registers plugin-blend)

REGISTERED = {
    "scene": "plugin-box",
    "point sampler": "plugin-swapped-area",
    "weighting method": "plugin-blend",
}
"""What this plugin registers: concept (a key of :func:`mislab.registry.registries`) -> entry name."""
