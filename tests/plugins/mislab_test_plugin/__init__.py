"""A tiny mislab plugin: the test suite loads it by both plugin routes, and it shows a plugin
author the layout.

Importing the package registers its entries, one module per concept, each declaring its entry next
to its code:

* :mod:`.scene` -- the scene type ``plugin-box`` (:data:`mislab.scenes.registry.SCENES`).

A technique or a weighting method is one more module beside ``scene.py`` (registering in the
technique or weighting-method registry), imported below and named in :data:`REGISTERED`; the tests
(``tests/test_plugins.py``) then check that ``mislab list`` shows it, with no other change.
"""

__version__ = "0.1.0"

from mislab_test_plugin import scene  # noqa: E402,F401  (registers plugin-box)

REGISTERED = {
    "scene": "plugin-box",
}
"""What this plugin registers: concept (a key of :func:`mislab.registry.registries`) -> entry name."""
