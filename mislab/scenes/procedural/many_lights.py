"""``staircase-many``: the staircase room (:mod:`.staircase`) lit by a grid of many small ceiling lights.

Beyond the paper (issue 13, "many techniques"): with one ``single-light`` technique per light plus a
``bsdf`` technique, a config gets N = light_count + 1 techniques (31 or 63 lights -> N = 32 or 64),
so the optimal estimators run at N = 32 / 64 end to end through the renderer. The lights sit on a
``rows x columns`` grid (row-major: light ``r * columns + c``) just below the ceiling, facing down;
their radiances are ``light_radiance`` times a per-light power factor drawn log-uniformly from
``[1 / power_spread, power_spread]`` by ``seed`` (spread 1: all equal), times a light's tint.
Two single-light techniques of different lights have disjoint supports in direction (the lights do
not overlap as seen from any point), so their entries of ``A`` (Eq. 10) vanish; only the BSDF
technique couples them -- the structure the approximations of :mod:`mislab.estimators.blockwise`
exploit or miss.
"""

from __future__ import annotations

import math
from typing import Annotated, Any

import numpy as np
from pydantic import Field, model_validator

from mislab.scenes.description import SceneDescription
from mislab.scenes.procedural.staircase import STAIRCASE_CAMERA, build_staircase_room
from mislab.scenes.registry import SCENES, ReferenceSettings, SceneOptions, SceneType

__all__ = ["StaircaseManyOptions", "build_staircase_many", "light_grid"]

_CEILING = 3.0
_X_RANGE = (-2.7, 2.7)      # the room is x in [-3, 3], z in [-3, 4] (mislab.scenes.procedural.staircase)
_Z_RANGE = (-2.6, 3.6)


class StaircaseManyOptions(SceneOptions):
    """The staircase room with a grid of light_count small square ceiling lights (1..256)."""

    light_count: Annotated[int, Field(ge=1, le=256)] = Field(31, description="number of lights (grid cells in "
                                                                             "row-major order)")
    columns: Annotated[int, Field(ge=1, le=256)] | None = Field(None, description="grid columns along x (null: "
                                                                                  "ceil(sqrt(light_count)))")
    light_size: Annotated[float, Field(gt=0, le=0.5)] = Field(0.12, description="side of each square light, metres")
    light_radiance: Annotated[float, Field(gt=0)] = Field(60.0, description="radiance scale of every light")
    power_spread: Annotated[float, Field(ge=1)] = Field(4.0, description="per-light power factors are "
                                                                         "log-uniform in [1/spread, spread]")

    def count_lights(self) -> int:
        return self.light_count

    def default_camera(self) -> dict[str, Any]:
        return dict(STAIRCASE_CAMERA)

    def grid_shape(self) -> tuple[int, int]:
        """(rows, columns) of the light grid."""
        columns = self.columns or math.ceil(math.sqrt(self.light_count))
        return math.ceil(self.light_count / columns), columns

    @model_validator(mode="after")
    def _lights_fit(self) -> "StaircaseManyOptions":
        rows, columns = self.grid_shape()
        pitch = min((_X_RANGE[1] - _X_RANGE[0]) / columns, (_Z_RANGE[1] - _Z_RANGE[0]) / rows)
        if self.light_size >= pitch:
            raise ValueError(f"light_size: {self.light_size} m lights overlap on a {rows} x {columns} grid "
                             f"(cell pitch {pitch:.3g} m); use smaller lights or fewer")
        return self


def light_grid(options: StaircaseManyOptions) -> np.ndarray:
    """Centres ``[light_count, 3]`` (metres) of the lights, row-major over the ``grid_shape()`` cells."""
    rows, columns = options.grid_shape()
    x = np.linspace(*_X_RANGE, 2 * columns + 1)[1::2]  # cell centres
    z = np.linspace(*_Z_RANGE, 2 * rows + 1)[1::2]
    cells = np.stack(np.meshgrid(x, z, indexing="xy"), -1).reshape(-1, 2)[:options.light_count]  # [L, 2] (x, z)
    return np.column_stack([cells[:, 0], np.full(len(cells), _CEILING - 0.01), cells[:, 1]])


def build_staircase_many(options: StaircaseManyOptions) -> SceneDescription:
    scene = SceneDescription()
    build_staircase_room(scene)
    rng = np.random.default_rng(options.seed)
    spread = math.log(options.power_spread)
    factors = np.exp(rng.uniform(-spread, spread, options.light_count))
    tints = 0.8 + 0.2 * rng.uniform(size=(options.light_count, 3))
    for centre, factor, tint in zip(light_grid(options), factors, tints):
        scene.add_light(centre, (0, -1, 0), options.light_size, options.light_size,
                        tint * options.light_radiance * factor)
    scene.camera = options.default_camera()
    return scene


SCENES.register(SceneType(
    name="staircase-many", options=StaircaseManyOptions, build=build_staircase_many,
    summary="the staircase room with a grid of 1..256 small ceiling lights (N = lights + 1 techniques: "
            "one single-light technique per light plus BSDF)",
    reference=ReferenceSettings(light_samples=16, batches=8),
    examples=({}, {"light_count": 4, "power_spread": 1.0}, {"light_count": 63, "columns": 9, "seed": 2}),
))
