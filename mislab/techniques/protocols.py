"""The protocols of direction techniques: what the direct-illumination assembly relies on.

Every technique is a :class:`DirectionTechnique` (one measure: solid angle at the shading point).
A technique that is a mixture over the scene's lights of ONE point sampler,

    pdf(w) = sum_l light_weights(x)[l] * point_sampler.pdf_per_light(x, w)[l],        (*)

may declare it by subclassing :class:`LightMixtureTechnique`. The assembly
(:mod:`mislab.scenes.integrand`) then evaluates the ray/light intersections once per set of lights,
``pdf_per_light`` once per group of equivalent point samplers (equal ``group_key`` and equal
lights) and the pdfs of all techniques of the group as one batched matmul, instead of calling each
technique's ``pdf``. Any other technique is called through its own ``pdf``. A faster render path or a
new kind of emitter implements these two classes' members; nothing else is looked up by name.

Point samplers (:class:`mislab.techniques.light_points.LightPointSampler`, the base class every point
sampler derives from) declare::

    lights: QuadLights
    group_key: Hashable                      equal keys + equal lights => identical pdf_per_light values
    lights_for(points) -> QuadLights         the lights in the points' dtype
    can_sample(points) -> [P, L] bool
    sample(points, light_index [P, S], u [P, S, 2]) -> [P, S, 3]
    pdf_per_light(points, directions [P, S, 3], hits: LightHits | None) -> [P, S, L]
    kernel_form() -> KernelForm | None       the compiled implementation of this sampler, if any
    kernel_plane_normal(points) -> [P, 3]    (Parallel-type samplers) the projection-plane normals

The compiled render path (:mod:`mislab.scenes.kernel`, maths in :mod:`mislab.techniques.kernels`) is
a second implementation of the built-in techniques. A technique takes it when it declares
:class:`CompiledTechnique`: ``kernel_form()`` says which compiled technique it is (None: use the torch
path), ``kernel_uniforms(points, count, generator)`` draws the uniforms its ``sample`` draws, in the
same order from the same generator, so both paths give the same samples for the same seed. A
light-mixture technique's light choice is the inverse CDF of its ``light_weights`` (computed in
torch, so a selection needs no compiled code). Built-in classes return a form only for their own
class: a subclass that changes ``sample`` or ``pdf`` is evaluated by its own torch code unless it
overrides ``kernel_form`` too.
"""

from __future__ import annotations

import abc
from typing import Protocol, runtime_checkable

import torch
from torch import Tensor

from mislab.techniques.geometry import LightHits, ShadingPoints, intersect_lights
from mislab.techniques.kernel_forms import KernelForm
from mislab.techniques.light_points import LightPointSampler

__all__ = ["DirectionTechnique", "LightMixtureTechnique", "CompiledTechnique", "KernelForm", "check_points_directions"]


@runtime_checkable
class DirectionTechnique(Protocol):
    """A sampling technique over directions at shading points; densities in solid angle [1/sr].

    A technique that cannot sample at some point returns some unit direction there and its pdf is 0
    at every direction of that point (see :mod:`mislab.techniques`).
    """

    name: str

    def sample(self, points: ShadingPoints, count: int, generator: torch.Generator) -> Tensor:
        """[P, count, 3] unit directions."""

    def pdf(self, points: ShadingPoints, directions: Tensor) -> Tensor:
        """directions [P, S, 3] -> [P, S] solid-angle density."""


@runtime_checkable
class CompiledTechnique(Protocol):
    """A direction technique with a compiled implementation (see the module docstring)."""

    def kernel_form(self) -> KernelForm | None:
        """The compiled technique that implements this one exactly, or None (the torch path)."""

    def kernel_uniforms(self, points: ShadingPoints, count: int, generator: torch.Generator) -> Tensor:
        """[P, count, 3] the uniforms ``sample(points, count, generator)`` draws (word 0: the light-choice
        uniform of a light-mixture technique, 0 if it draws none; words 1, 2: the point's or lobe's)."""


def check_points_directions(points: ShadingPoints, directions: Tensor) -> None:
    """ValueError naming ``directions`` unless it is [P, S, 3] for the P points."""
    if directions.ndim != 3 or directions.shape[0] != points.count or directions.shape[-1] != 3:
        raise ValueError(f"directions must be [P, S, 3] with P = {points.count}, got {tuple(directions.shape)}")


class LightMixtureTechnique(abc.ABC):
    """A direction technique of the form (*) of the module docstring.

    Subclasses set ``name`` and ``point_sampler`` and implement :meth:`light_weights` and
    :meth:`sample`; :meth:`pdf` defaults to (*) (subclasses may compute the same value their own way).
    """

    name: str
    point_sampler: LightPointSampler

    @abc.abstractmethod
    def light_weights(self, points: ShadingPoints) -> Tensor:
        """[P, L] weights w_l(x) >= 0 of (*) (rows sum to 1 where the technique can sample, else 0)."""

    @abc.abstractmethod
    def sample(self, points: ShadingPoints, count: int, generator: torch.Generator) -> Tensor:
        """[P, count, 3] unit directions."""

    def kernel_form(self) -> KernelForm | None:
        """The compiled form (:class:`CompiledTechnique`); None here: the torch path."""
        return None

    def pdf(self, points: ShadingPoints, directions: Tensor, hits: LightHits | None = None) -> Tensor:
        """[P, S] solid-angle density (*) at directions [P, S, 3]; ``hits``: an optional precomputed
        ``intersect_lights(points.position, directions, point_sampler.lights_for(points))``."""
        check_points_directions(points, directions)
        if hits is None:
            hits = intersect_lights(points.position, directions, self.point_sampler.lights_for(points))
        per_light = self.point_sampler.pdf_per_light(points, directions, hits)  # [P, S, L]
        return torch.bmm(per_light, self.light_weights(points)[:, :, None].to(per_light.dtype)).squeeze(-1)
