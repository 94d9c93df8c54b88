"""Sampling techniques for direct illumination (paper Sec. 8): light selection, light point
sampling, BSDF sampling; and the 1-D lab's techniques (:mod:`mislab.techniques.oned`).

Every direction technique follows one protocol and ONE measure -- solid angle at the shading point
(:class:`~mislab.techniques.protocols.DirectionTechnique`)::

    name: str
    sample(points: ShadingPoints, count: int, generator) -> Tensor   # [P, count, 3] unit directions
    pdf(points: ShadingPoints, directions [P, S, 3]) -> Tensor        # [P, S] density in 1/sr, ANY direction

A technique that cannot sample at some point (e.g. Parallel with the light entirely below the
horizon, a selection with probability 0 for every light, every light behind the point) returns
some unit direction there and its pdf is 0 at every direction of that point. The integrand
assembly treats such samples as f = 0; the estimators give samples whose pdfs are all 0 zero
contribution. Light techniques' pdfs count every light whose front is hit by the ray (exact when
lights overlap in direction); a BSDF sample that misses every light is a legal sample with f = 0.
Light-mixture techniques declare :class:`~mislab.techniques.protocols.LightMixtureTechnique`
(the fast path of the integrand assembly).

Modules: :mod:`.geometry` (ShadingPoints, QuadLights, ray/light intersection),
:mod:`.light_selection` (Uniform, Power, Trained, NoMax; LightTechnique, SingleLightTechnique),
:mod:`.light_points` (Uniform area, Spherical, Parallel; general plane projection),
:mod:`.bsdf` (Lambertian, normalized Phong; BSDFTechnique), :mod:`.learned` (the techniques
``mislab design`` learns: the ``learned`` light selection, the ``learned-plane`` technique),
:mod:`.oned` (1-D techniques),
:mod:`.protocols`, :mod:`.registry` (``TECHNIQUES``, ``LIGHT_SELECTIONS``, ``POINT_SAMPLERS``,
``TECHNIQUES_1D``; specs, :func:`make_technique`). Importing this package registers every
built-in entry (each is declared beside its code).
"""

from __future__ import annotations

from mislab.techniques import oned  # noqa: F401  (registers the 1-D techniques)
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
from mislab.techniques.learned import LearnedGridSelection, LearnedPlaneSampler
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
from mislab.techniques.protocols import DirectionTechnique, LightMixtureTechnique
from mislab.techniques.registry import (
    LIGHT_SELECTIONS,
    POINT_SAMPLERS,
    TECHNIQUES,
    TECHNIQUES_1D,
    make_technique,
    parse_technique_spec,
)

__all__ = [
    "DirectionTechnique", "LightMixtureTechnique", "ShadingPoints", "QuadLights", "LightHits", "intersect_lights",
    "BSDFTechnique", "evaluate_brdf", "bsdf_pdf", "sample_bsdf", "reflect",
    "UniformAreaSampler", "SphericalSampler", "ParallelSampler", "make_point_sampler",
    "projected_light_polygon", "sample_plane_projection", "plane_projection_pdf",
    "UniformSelection", "PowerSelection", "GridLightSelection", "train_light_table", "nomax_table",
    "trained_selection", "nomax_selection", "LightTechnique", "SingleLightTechnique",
    "LearnedGridSelection", "LearnedPlaneSampler",
    "make_technique", "parse_technique_spec", "TECHNIQUES", "LIGHT_SELECTIONS", "POINT_SAMPLERS", "TECHNIQUES_1D",
]
