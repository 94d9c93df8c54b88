"""Sampling techniques for direct illumination (paper Sec. 8): light selection, light point
sampling, BSDF sampling. (1-D lab techniques live in :mod:`mislab.techniques.oned`.)

Every technique follows one protocol and ONE measure -- solid angle at the shading point::

    class DirectionTechnique(Protocol):
        name: str
        def sample(self, points: ShadingPoints, count: int, generator: torch.Generator) -> Tensor
            # [P, count, 3] unit directions
        def pdf(self, points: ShadingPoints, directions: Tensor) -> Tensor
            # directions [P, S, 3] -> [P, S] density in 1/sr, at ANY direction

A technique that cannot sample at some point (e.g. Parallel with the light entirely below the
horizon, a selection with probability 0 for every light, every light behind the point) returns
some unit direction there and its pdf is 0 at every direction of that point. The integrand
assembly treats such samples as f = 0; the estimators give samples whose pdfs are all 0 zero
contribution. Light techniques' pdfs count every light whose front is hit by the ray (exact when
lights overlap in direction); a BSDF sample that misses every light is a legal sample with f = 0.

Modules: :mod:`.geometry` (ShadingPoints, QuadLights, ray/light intersection),
:mod:`.light_selection` (Uniform, Power, Trained, NoMax; LightTechnique, SingleLightTechnique),
:mod:`.light_points` (Uniform area, Spherical, Parallel; general plane projection),
:mod:`.bsdf` (Lambertian, normalized Phong; BSDFTechnique), :mod:`.registry` (make_technique).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch
from torch import Tensor

from mislab.techniques.bsdf import BSDFTechnique, bsdf_pdf, evaluate_brdf, reflect, sample_bsdf
from mislab.techniques.geometry import LightHits, QuadLights, ShadingPoints, intersect_lights
from mislab.techniques.light_points import (
    ParallelSampler,
    SphericalSampler,
    UniformAreaSampler,
    make_point_sampler,
    plane_projection_pdf,
    projected_light_polygon,
    sample_plane_projection,
)
from mislab.techniques.light_selection import (
    GridLightSelection,
    LightTechnique,
    PowerSelection,
    SingleLightTechnique,
    UniformSelection,
    nomax_selection,
    nomax_table,
    train_light_table,
    trained_selection,
)
from mislab.techniques.registry import make_technique, parse_technique_spec


@runtime_checkable
class DirectionTechnique(Protocol):
    """A sampling technique over directions at shading points; densities in solid angle [1/sr]."""

    name: str

    def sample(self, points: ShadingPoints, count: int, generator: torch.Generator) -> Tensor:
        """[P, count, 3] unit directions."""

    def pdf(self, points: ShadingPoints, directions: Tensor) -> Tensor:
        """directions [P, S, 3] -> [P, S] solid-angle density."""


__all__ = [
    "DirectionTechnique", "ShadingPoints", "QuadLights", "LightHits", "intersect_lights",
    "BSDFTechnique", "evaluate_brdf", "bsdf_pdf", "sample_bsdf", "reflect",
    "UniformAreaSampler", "SphericalSampler", "ParallelSampler", "make_point_sampler",
    "projected_light_polygon", "sample_plane_projection", "plane_projection_pdf",
    "UniformSelection", "PowerSelection", "GridLightSelection", "train_light_table", "nomax_table",
    "trained_selection", "nomax_selection", "LightTechnique", "SingleLightTechnique",
    "make_technique", "parse_technique_spec",
]
