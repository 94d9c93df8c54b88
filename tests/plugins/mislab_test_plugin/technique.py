"""The point sampler ``plugin-swapped-area`` (:data:`mislab.techniques.registry.POINT_SAMPLERS`): uniform
area sampling with the two uniforms swapped -- the same density, so every ``light`` and
``single-light`` technique can use it (``point: plugin-swapped-area``). Class, options and
registration in one module; ``mislab.testing.check_direction_technique`` checks it in one call."""

from __future__ import annotations

from pydantic import Field

from mislab.techniques.light_points import UniformAreaSampler
from mislab.techniques.registry import POINT_SAMPLERS, PointSamplerEntry, TechniqueOptions


class SwappedAreaOptions(TechniqueOptions):
    swap: bool = Field(True, description="draw the point at (u, v) = (u1, u0) instead of (u0, u1)")


class SwappedAreaSampler(UniformAreaSampler):
    """Uniform area sampling of the chosen light with the uniforms swapped (density dist^2 / (A |cos|))."""

    name = "plugin-swapped-area"

    def __init__(self, lights, swap: bool = True):
        super().__init__(lights)
        self.swap = swap

    def sample(self, points, light_index, u):
        return super().sample(points, light_index, u.flip(-1) if self.swap else u)


POINT_SAMPLERS.register(PointSamplerEntry(
    name="plugin-swapped-area", options=SwappedAreaOptions,
    summary="uniform area sampling with the uniforms swapped (a test plugin's point sampler)",
    build=lambda options, lights: SwappedAreaSampler(lights, options.swap)))
