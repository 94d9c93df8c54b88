"""mislab's built-in procedural scenes, one module per scene (the two staircases share one).

Importing this package imports every module in it, and each registers its scene types in
:data:`mislab.scenes.registry.SCENES` (modules in alphabetical order): dining-room
(:mod:`.dining_room`), quad-over-floor (:mod:`.quad_over_floor`), staircase-1 and staircase-2
(:mod:`.staircase`), veach-mis (:mod:`.veach_mis`). A new built-in scene is one more module here and
nothing else; a scene of your own can also live in a plugin module (:mod:`mislab.plugins`).
"""

import importlib
import pkgutil

__all__ = sorted(module.name for module in pkgutil.iter_modules(__path__) if not module.name.startswith("_"))

for _name in __all__:
    importlib.import_module(f"{__name__}.{_name}")
del _name
