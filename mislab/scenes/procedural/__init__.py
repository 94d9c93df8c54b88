"""mislab's built-in procedural scenes, one module per scene (two staircases share one).

Importing this package registers them in :data:`mislab.scenes.registry.SCENES`, in this order:
staircase-1, staircase-2 (:mod:`.staircase`), dining-room (:mod:`.dining_room`), veach-mis
(:mod:`.veach_mis`), quad-over-floor (:mod:`.quad_over_floor`). A new scene is one more module here
(and one import line below), or a plugin module of your own (:mod:`mislab.plugins`).
"""

# Registration order = listing order (mislab list, error messages): the paper's scenes, then the test scene.
from mislab.scenes.procedural import staircase  # noqa: F401  (registers staircase-1, staircase-2)
from mislab.scenes.procedural import dining_room  # noqa: F401,I001
from mislab.scenes.procedural import veach_mis  # noqa: F401,I001
from mislab.scenes.procedural import quad_over_floor  # noqa: F401,I001

__all__ = ["staircase", "dining_room", "veach_mis", "quad_over_floor"]
