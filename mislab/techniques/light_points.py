"""Sampling a point on ONE light, expressed as a direction at the shading point (paper Sec. 8.3).

Every sampler here draws DIRECTIONS and reports densities in SOLID ANGLE at the shading point x
(the one measure of mislab's direct-illumination integrands, see :mod:`mislab.techniques.geometry`).
An area density on light l converts as ``p_solid_angle = p_area * dist**2 / |cos theta_l|``.

Samplers (all take ``lights`` at construction, then are called for a batch of shading points):

* :class:`UniformAreaSampler` (*Uniform area*): y uniform on the parallelogram,
  ``p(w) = dist**2 / (area * |cos theta_l|)``.
* :class:`SphericalSampler` (*Spherical*): w uniform over the solid angle subtended by the light,
  ``p(w) = 1 / Omega_l(x)``; Urena et al. 2013 spherical-rectangle sampling (lights must be
  rectangles). Where ``Omega_l(x) < min_solid_angle`` (default 1e-5 sr) it falls back to uniform
  area sampling AND reports the uniform-area pdf there, so sampler and pdf always agree.
  The spherical-rectangle arithmetic runs in float64 internally (the solid angle is a difference
  of angles summing to ~2 pi, which loses all digits in float32 for small lights).
* :class:`ParallelSampler` (*Parallel*, new in Sec. 8.3): w uniform on the projection of the light
  onto a plane parallel to the shading surface, see :func:`sample_plane_projection`.

Interface of a sampler (``P`` points, ``S`` samples, ``L`` lights)::

    can_sample(points)                    -> [P, L] bool   light l can be sampled from x
    sample(points, light_index, u)        -> [P, S, 3]     unit directions; light_index [P, S] long,
                                                             u [P, S, 2] uniforms in [0, 1)
    pdf_per_light(points, directions, hits=None)
                                          -> [P, S, L]     solid-angle density of sampling light l
                                                             in direction w (0 where w misses l)
    group_key                             hashable: samplers with equal keys over equal lights give
                                                             identical pdf_per_light values

Registered point samplers (``POINT_SAMPLERS``, :mod:`mislab.techniques.registry`) are declared at the
end of this module; :func:`make_point_sampler` builds one from a spec (``spherical`` or
``{type: parallel, clip_epsilon: 0.05}``) and gives it the group key of its spec.

``can_sample`` is False where x is not strictly in front of the light (a one-sided emitter gives
no light there, and every pdf of this module counts front-side hits only), or where the Parallel
projection of the light is empty (entirely below the tangent plane). Where a light cannot be sampled,
``sample`` still returns unit directions (the shading normal for Parallel, a direction towards the
light otherwise) and ``pdf`` is 0 for every direction at that point: such a sampler integrates to 0,
not 1, there. :class:`~mislab.techniques.light_selection.LightTechnique` excludes such lights from
the selection, so its pdf integrates to one wherever at least one light can be sampled.

Precision: the spherical-rectangle arithmetic is float64 internally; the ray tests of the pdfs run
in the input dtype. Without care, in float32 a sample within rounding distance of a light's edge
missed that light in the pdf's ray test and got pdf 0 (3 in ~94,000 samples of a random stress
test). The ray tests (:func:`~mislab.techniques.geometry.intersect_lights`) therefore accept a band of
16 eps x (distance to the light's far end) around the light's edges (``parallelogram_tolerance``):
light samples always hit their own light (tests/test_render_performance_paths.py), at the price of
pdfs > 0 on a band of relative width ~1e-5 (float32) / ~1e-14 (float64) just outside the light.

Plane projection (general form of Parallel, differentiable w.r.t. the plane normal, reused by the
design module): :func:`projected_light_polygon`, :func:`sample_plane_projection`,
:func:`plane_projection_pdf`.
"""

from __future__ import annotations

import math
import threading
import weakref

import torch
from torch import Tensor

import json

from pydantic import Field

from mislab.techniques.geometry import (
    EmitterCrossings,
    Emitters,
    LightHits,
    QuadLights,
    ShadingPoints,
    TriangleLights,
    in_front_of_lights,
    intersect_lights,
    intersect_parallelogram,
    intersect_triangle_lights,
    safe_normalize,
)
from mislab.techniques.kernel_forms import TECHNIQUE_PARALLEL, TECHNIQUE_SPHERICAL, TECHNIQUE_UNIFORM_AREA, KernelForm
from mislab.techniques.registry import POINT_SAMPLERS, PointSamplerEntry, TechniqueOptions

__all__ = [
    "LightPointSampler",
    "UniformAreaSampler",
    "SphericalSampler",
    "ParallelSampler",
    "POINT_SAMPLERS",
    "make_point_sampler",
    "projected_light_polygon",
    "sample_plane_projection",
    "sample_projected_polygon",
    "projected_polygon",
    "spherical_triangle_solid_angle",
    "plane_projection_pdf",
    "spherical_rectangle_solid_angle",
]


TRIANGLE_CHUNK_NUMBERS = 1 << 18
"""Numbers per temporary when a per (point, triangle emitter) table is built in chunks of emitters."""

_AREA_CACHE = threading.local()  # the last Parallel [P, L] projected-area table of triangle emitters, per thread


def _gather_lights(lights: QuadLights, light_index: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """corner, edge_u, edge_v of the light chosen per sample: light_index [P, S] -> 3 x [P, S, 3]."""
    return lights.corner[light_index], lights.edge_u[light_index], lights.edge_v[light_index]


def _check_sample_args(points: ShadingPoints, light_index: Tensor, u: Tensor, light_count: int) -> None:
    if light_index.ndim != 2 or light_index.shape[0] != points.count:
        raise ValueError(f"light_index must be [P, S] with P = {points.count}, got {tuple(light_index.shape)}")
    if u.shape != (*light_index.shape, 2):
        raise ValueError(f"u must be [P, S, 2] = {(*light_index.shape, 2)}, got {tuple(u.shape)}")
    if light_index.numel() and (int(light_index.min()) < 0 or int(light_index.max()) >= light_count):
        raise ValueError(f"light_index must lie in [0, {light_count}), got range "
                         f"[{int(light_index.min())}, {int(light_index.max())}]")


class LightPointSampler:
    """Base class: one point-sampling strategy applied to each of ``lights`` (see the module docstring).

    ``group_key``: samplers with equal group keys over equal lights are taken to give identical
    ``pdf_per_light`` values (the integrand assembly then evaluates one of them for all). A sampler
    built from a spec by :func:`make_point_sampler` has the key of its spec; any other instance
    only equals itself (e.g. a subclass with learned parameters).
    """

    name: str = "abstract"

    def __init__(self, lights: Emitters):
        if not isinstance(lights, (QuadLights, TriangleLights)):
            raise ValueError(f"lights must be a QuadLights or a TriangleLights, got {type(lights).__name__}")
        if lights.count == 0:
            raise ValueError("lights must contain at least one light, got 0")
        if not bool((lights.area > 0).all()):
            raise ValueError("lights: every light must have a positive area (edge_u x edge_v != 0)")
        self.lights = lights
        self.group_key: tuple = ("instance", id(self))

    @property
    def triangles(self) -> bool:
        """True for triangle emitters (:class:`TriangleLights`): pdfs through :meth:`pdf_per_crossing`; of the
        compiled forms only uniform-area sampling has a triangle branch."""
        return isinstance(self.lights, TriangleLights)

    def dense_hits(self, points: ShadingPoints, directions: Tensor) -> LightHits:
        """[P, S, L] :class:`LightHits` of every ray with every emitter (quads or triangles; few emitters)."""
        lights = self.lights_for(points)
        if isinstance(lights, TriangleLights):
            return intersect_triangle_lights(points.position, directions, lights)
        return intersect_lights(points.position, directions, lights)

    def pdf_per_crossing(self, points: ShadingPoints, directions: Tensor, crossings: EmitterCrossings) -> Tensor:
        """[P, S, H] solid-angle density of sampling the emitter of each crossing (triangle emitters;
        0 in empty slots). The technique's pdf is sum_h w_{emitter_h}(x) p_h(w)."""
        raise NotImplementedError(f"{type(self).__name__}.pdf_per_crossing")  # pragma: no cover

    def lights_for(self, points: ShadingPoints) -> QuadLights:
        """The sampler's lights in the dtype of ``points``."""
        return self.lights.to(points.position.dtype)

    def can_sample(self, points: ShadingPoints) -> Tensor:
        """[P, L] bool: x is strictly on the emitting side of light l."""
        return in_front_of_lights(points.position, self.lights_for(points))

    def sample(self, points: ShadingPoints, light_index: Tensor, u: Tensor) -> Tensor:  # pragma: no cover
        raise NotImplementedError

    def pdf_per_light(self, points: ShadingPoints, directions: Tensor, hits: LightHits | None = None) -> Tensor:
        """[P, S, L] solid-angle density of sampling light l in direction w; ``hits``: optional
        precomputed ``intersect_lights(points.position, directions, self.lights_for(points))``."""
        raise NotImplementedError  # pragma: no cover

    def pdf(self, points: ShadingPoints, directions: Tensor, hits: LightHits | None = None) -> Tensor:
        """(Older name of :meth:`pdf_per_light`.)"""
        return self.pdf_per_light(points, directions, hits)

    def kernel_form(self) -> KernelForm | None:
        """The compiled implementation of this sampler (:mod:`mislab.techniques.protocols`); None: none."""
        return None

    def kernel_plane_normal(self, points: ShadingPoints) -> Tensor:
        """[P, 3] projection-plane normals for a compiled Parallel-type sampler (zeros: not one)."""
        return torch.zeros(points.count, 3, dtype=points.position.dtype)


def _own_methods(sampler: LightPointSampler, base: type, names: tuple[str, ...]) -> bool:
    """True when ``sampler``'s class inherits ``names`` from ``base`` unchanged (its compiled form holds)."""
    return isinstance(sampler, base) and all(getattr(type(sampler), name) is getattr(base, name) for name in names)


_SAMPLER_METHODS = ("sample", "pdf_per_light", "pdf", "can_sample", "lights_for")


# ------------------------------------------------------------------------------------ uniform area


def _uniform_area_directions(position: Tensor, corner: Tensor, edge_u: Tensor, edge_v: Tensor, u: Tensor,
                             fallback: Tensor) -> Tensor:
    """Direction towards y = corner + u0 edge_u + u1 edge_v (uniform on the parallelogram); [..., 3]."""
    target = corner + u[..., 0:1] * edge_u + u[..., 1:2] * edge_v
    return safe_normalize(target - position, fallback)


def _uniform_triangle_directions(position: Tensor, lights: TriangleLights, light_index: Tensor, u: Tensor,
                                 fallback: Tensor) -> Tensor:
    """Directions [..., 3] towards y uniform on triangle ``light_index`` [...]: y = v0 + sqrt(u0) ((1 - u1) e1
    + u1 e2) (uniform in area; u [..., 2])."""
    root = u[..., 0:1].sqrt()
    target = lights.vertex0[light_index] + root * ((1 - u[..., 1:2]) * lights.edge1[light_index]
                                                   + u[..., 1:2] * lights.edge2[light_index])
    return safe_normalize(target - position, fallback)


class UniformAreaSampler(LightPointSampler):
    """*Uniform area*: y uniform on the light, ``p(w) = dist**2 / (area * |cos theta_l|)`` [1/sr]."""

    name = "uniform-area"

    def sample(self, points: ShadingPoints, light_index: Tensor, u: Tensor) -> Tensor:
        """Unit directions [P, S, 3] towards uniform points of light ``light_index`` [P, S]; u [P, S, 2]."""
        lights = self.lights_for(points)
        _check_sample_args(points, light_index, u, lights.count)
        if isinstance(lights, TriangleLights):
            return _uniform_triangle_directions(points.position[:, None], lights, light_index, u, points.normal[:, None])
        corner, edge_u, edge_v = _gather_lights(lights, light_index)
        return _uniform_area_directions(points.position[:, None], corner, edge_u, edge_v, u, points.normal[:, None])

    def kernel_form(self) -> KernelForm | None:
        """TECHNIQUE_UNIFORM_AREA for this class and subclasses that change none of its maths (quad and
        triangle emitters)."""
        return KernelForm(TECHNIQUE_UNIFORM_AREA) if _own_methods(self, UniformAreaSampler, _SAMPLER_METHODS) else None

    def pdf_per_light(self, points: ShadingPoints, directions: Tensor, hits: LightHits | None = None) -> Tensor:
        """[P, S, L] solid-angle density dist^2 / (area |cos_l|) where w hits light l's front, else 0."""
        lights = self.lights_for(points)
        if hits is None:
            hits = self.dense_hits(points, directions)
        density = hits.distance**2 / (lights.area * hits.cos_light)
        return torch.where(hits.hit, density, torch.zeros_like(density))

    def pdf_per_crossing(self, points: ShadingPoints, directions: Tensor, crossings: EmitterCrossings) -> Tensor:
        """[P, S, H] dist^2 / (area |cos_l|) at each crossing (Eq.: p_area = 1 / area, converted to solid angle)."""
        area = self.lights_for(points).area[crossings.emitter.clamp(min=0)]
        density = crossings.distance**2 / (area * crossings.cos_light)
        return torch.where(crossings.hit, density, torch.zeros_like(density))


# ------------------------------------------------------------------------------------ spherical


def _angle_between(a: Tensor, b: Tensor) -> Tensor:
    """Angle between unit vectors [..., 3] -> [...], accurate near 0 and pi (pbrt-v4 AngleBetween)."""
    dot = (a * b).sum(-1)
    small = 2.0 * torch.asin(((b - a).norm(dim=-1) / 2).clamp(max=1.0))
    large = math.pi - 2.0 * torch.asin(((a + b).norm(dim=-1) / 2).clamp(max=1.0))
    return torch.where(dot < 0, large, small)


def _spherical_rectangle_setup(position: Tensor, corner: Tensor, edge_u: Tensor, edge_v: Tensor) -> dict:
    """Urena et al. 2013 local frame and interior angles, float64, broadcast over [...]."""
    position, corner, edge_u, edge_v = (t.to(torch.float64) for t in torch.broadcast_tensors(
        position, corner, edge_u, edge_v))
    length_u = edge_u.norm(dim=-1)
    length_v = edge_v.norm(dim=-1)
    axis_x = edge_u / length_u[..., None]
    axis_y = edge_v / length_v[..., None]
    axis_z = torch.linalg.cross(axis_x, axis_y)
    offset = corner - position
    x0 = (offset * axis_x).sum(-1)
    y0 = (offset * axis_y).sum(-1)
    z0 = (offset * axis_z).sum(-1)
    front = z0 < 0  # x is on the emitting side (normal = axis_z)
    flip = z0 > 0  # make z point away from the rectangle, as in Urena et al.
    axis_z = torch.where(flip[..., None], -axis_z, axis_z)
    z0 = torch.where(flip, -z0, z0)
    x1 = x0 + length_u
    y1 = y0 + length_v
    def corner_vector(a, b):
        return torch.stack([a, b, z0], dim=-1)
    v00, v01, v10, v11 = corner_vector(x0, y0), corner_vector(x0, y1), corner_vector(x1, y0), corner_vector(x1, y1)
    normalize = torch.nn.functional.normalize
    n0 = normalize(torch.linalg.cross(v00, v10), dim=-1)
    n1 = normalize(torch.linalg.cross(v10, v11), dim=-1)
    n2 = normalize(torch.linalg.cross(v11, v01), dim=-1)
    n3 = normalize(torch.linalg.cross(v01, v00), dim=-1)
    g0 = _angle_between(-n0, n1)
    g1 = _angle_between(-n1, n2)
    g2 = _angle_between(-n2, n3)
    g3 = _angle_between(-n3, n0)
    solid_angle = (g0 + g1 + g2 + g3 - 2 * math.pi).clamp(min=0.0)
    solid_angle = torch.where(front & (z0 < 0), solid_angle, torch.zeros_like(solid_angle))
    return dict(position=position, axis_x=axis_x, axis_y=axis_y, axis_z=axis_z, x0=x0, x1=x1, y0=y0, y1=y1,
                z0=z0, n0=n0, n2=n2, g0=g0, g1=g1, g2=g2, g3=g3, solid_angle=solid_angle)


def spherical_rectangle_solid_angle(position: Tensor, corner: Tensor, edge_u: Tensor, edge_v: Tensor) -> Tensor:
    """Solid angle [sr] of the rectangle seen from ``position``, all [..., 3] broadcast -> [...] (float64).

    Sum of the spherical rectangle's interior angles minus 2 pi (Urena et al. 2013, Eq. 2);
    0 where the position is not strictly in front of the emitting side. Edges must be perpendicular.
    """
    return _spherical_rectangle_setup(position, corner, edge_u, edge_v)["solid_angle"]


def _sample_spherical_rectangle(setup: dict, u: Tensor) -> Tensor:
    """Urena et al. 2013, Algorithm 1 (as in pbrt-v4 SampleSphericalRectangle): points [..., 3] float64."""
    u = u.to(torch.float64)
    u0, u1 = u[..., 0], u[..., 1]
    x0, x1, y0, y1, z0 = setup["x0"], setup["x1"], setup["y0"], setup["y1"], setup["z0"]
    b0 = setup["n0"][..., 2]
    b1 = setup["n2"][..., 2]
    g0, g1, g2, g3 = setup["g0"], setup["g1"], setup["g2"], setup["g3"]
    # azimuth of the sample: the sub-rectangle [x0, xu] has solid angle u0 * Omega
    au = u0 * (g0 + g1 - 2 * math.pi) + (u0 - 1) * (g2 + g3)
    fu = (torch.cos(au) * b0 - b1) / torch.sin(au)
    cu = torch.copysign(1 / torch.sqrt(fu * fu + b0 * b0), fu).clamp(-1 + 1e-15, 1 - 1e-15)
    xu = -(cu * z0) / torch.sqrt((1 - cu * cu).clamp(min=0.0))
    xu = torch.minimum(torch.maximum(xu, x0), x1)
    # elevation: uniform in h = cos of the angle to the y axis between the two edge heights
    dd = torch.sqrt(xu * xu + z0 * z0)
    h0 = y0 / torch.sqrt(dd * dd + y0 * y0)
    h1 = y1 / torch.sqrt(dd * dd + y1 * y1)
    hv = h0 + u1 * (h1 - h0)
    hv2 = hv * hv
    yv = torch.where(hv2 < 1 - 1e-14, hv * dd / torch.sqrt((1 - hv2).clamp(min=1e-300)), y1)
    yv = torch.minimum(torch.maximum(yv, y0), y1)
    return (setup["position"] + xu[..., None] * setup["axis_x"] + yv[..., None] * setup["axis_y"]
            + z0[..., None] * setup["axis_z"])


def _sample_spherical_rectangle_local(x0: Tensor, x1: Tensor, y0: Tensor, y1: Tensor, z0: Tensor, b0: Tensor,
                                      b1: Tensor, angle_low: Tensor, angle_high: Tensor, u: Tensor) -> Tensor:
    """:func:`_sample_spherical_rectangle` in the rectangle's local frame, from per-sample set-up scalars
    [...] (float64; angle_low = g0 + g1 - 2 pi, angle_high = g2 + g3): local coordinates (xu, yv) of the
    sampled point y - x = (xu, yv, z0)."""
    u = u.to(torch.float64)
    u0, u1 = u[..., 0], u[..., 1]
    au = u0 * angle_low + (u0 - 1) * angle_high
    fu = (torch.cos(au) * b0 - b1) / torch.sin(au)
    cu = torch.copysign(torch.rsqrt(fu * fu + b0 * b0), fu).clamp(-1 + 1e-15, 1 - 1e-15)
    xu = -(cu * z0) * torch.rsqrt((1 - cu * cu).clamp(min=1e-300))
    xu = torch.minimum(torch.maximum(xu, x0), x1)
    dd_sq = xu * xu + z0 * z0
    dd = torch.sqrt(dd_sq)
    h0 = y0 * torch.rsqrt(dd_sq + y0 * y0)
    h1 = y1 * torch.rsqrt(dd_sq + y1 * y1)
    hv = h0 + u1 * (h1 - h0)
    hv2 = hv * hv
    yv = torch.where(hv2 < 1 - 1e-14, hv * dd * torch.rsqrt((1 - hv2).clamp(min=1e-300)), y1)
    yv = torch.minimum(torch.maximum(yv, y0), y1)
    return xu, yv


_SETUP_CACHE = threading.local()
_SETUP_CACHE_SIZE = 4


def _per_light_setup(position: Tensor, lights: QuadLights) -> dict:
    """:func:`_spherical_rectangle_setup` of every (point, light) pair ([P, L] fields), memoized.

    position [P, 3]. Sampling and the pdf of every Spherical technique over the same lights need the
    same set-up for the same points (3x per block of the direct-illumination assembly, ~90 ns per
    sample each): the last few results are kept per thread, keyed by the IDENTITY and version
    counter of the tensors (an in-place change or a new tensor recomputes), never when a tensor
    requires grad."""
    tensors = (position, lights.corner, lights.edge_u, lights.edge_v)
    if any(t.requires_grad for t in tensors):
        return _spherical_rectangle_setup(position[:, None], lights.corner[None], lights.edge_u[None],
                                          lights.edge_v[None])
    entries = getattr(_SETUP_CACHE, "entries", None)
    if entries is None:
        entries = _SETUP_CACHE.entries = []
    key = tuple((id(t), t._version) for t in tensors)  # noqa: SLF001
    for entry_key, references, setup in entries:
        if entry_key == key and all(reference() is t for reference, t in zip(references, tensors)):
            return setup
    setup = _spherical_rectangle_setup(position[:, None], lights.corner[None], lights.edge_u[None],
                                       lights.edge_v[None])
    entries.insert(0, (key, tuple(weakref.ref(t) for t in tensors), setup))
    del entries[_SETUP_CACHE_SIZE:]
    return setup


def spherical_triangle_solid_angle(a: Tensor, b: Tensor, c: Tensor) -> Tensor:
    """Solid angle [sr] of the spherical triangle of unit vectors a, b, c [..., 3] -> [...]:
    tan(Omega / 2) = |a . (b x c)| / (1 + a . b + b . c + c . a) (Van Oosterom and Strackee 1983)."""
    triple = (a * torch.linalg.cross(b, c)).sum(-1).abs()
    denominator = 1 + (a * b).sum(-1) + (b * c).sum(-1) + (c * a).sum(-1)
    return 2 * torch.atan2(triple, denominator)


def _triangle_frame(position: Tensor, vertex0: Tensor, edge1: Tensor, edge2: Tensor
                    ) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """(a, b, c unit directions x -> the vertices, solid angle [...], front [...] bool) in float64."""
    position, vertex0, edge1, edge2 = (t.to(torch.float64) for t in (position, vertex0, edge1, edge2))
    normalize = torch.nn.functional.normalize
    offset = vertex0 - position
    a, b, c = normalize(offset, dim=-1), normalize(offset + edge1, dim=-1), normalize(offset + edge2, dim=-1)
    front = (offset * torch.linalg.cross(edge1, edge2)).sum(-1) < 0  # x on the emitting side
    solid_angle = torch.where(front, spherical_triangle_solid_angle(a, b, c), torch.zeros_like(offset[..., 0]))
    return a, b, c, solid_angle, front


def _sample_spherical_triangle(a: Tensor, b: Tensor, c: Tensor, u: Tensor) -> Tensor:
    """Arvo 1995: a direction [..., 3] uniform in the solid angle of the spherical triangle (a, b, c)
    (unit [..., 3], float64; the maths as in pbrt-v4's SampleSphericalTriangle). u [..., 2] uniforms:
    u0 picks the sub-triangle (a, b, c') of area u0 * Omega, u1 the point on the arc b -> c'."""
    u = u.to(torch.float64)
    normalize = torch.nn.functional.normalize
    n_ab = normalize(torch.linalg.cross(a, b), dim=-1)
    n_bc = normalize(torch.linalg.cross(b, c), dim=-1)
    n_ca = normalize(torch.linalg.cross(c, a), dim=-1)
    alpha = _angle_between(n_ab, -n_ca)  # interior angles at a, b, c
    beta = _angle_between(n_bc, -n_ab)
    gamma = _angle_between(n_ca, -n_bc)
    # area of the sub-triangle plus pi: A' + pi = pi + u0 (alpha + beta + gamma - pi)
    area_pi = math.pi + u[..., 0] * (alpha + beta + gamma - math.pi)
    cos_alpha, sin_alpha = torch.cos(alpha), torch.sin(alpha)
    sin_phi = torch.sin(area_pi) * cos_alpha - torch.cos(area_pi) * sin_alpha
    cos_phi = torch.cos(area_pi) * cos_alpha + torch.sin(area_pi) * sin_alpha
    k1 = cos_phi + cos_alpha
    k2 = sin_phi - sin_alpha * (a * b).sum(-1)
    denominator = (k2 * sin_phi + k1 * cos_phi) * sin_alpha
    safe = torch.where(denominator.abs() > 0, denominator, torch.ones_like(denominator))
    cos_b = ((k2 + (k2 * cos_phi - k1 * sin_phi) * cos_alpha) / safe).clamp(-1.0, 1.0)
    cos_b = torch.where(denominator.abs() > 0, cos_b, torch.ones_like(cos_b))
    sin_b = (1 - cos_b * cos_b).clamp(min=0.0).sqrt()
    # c' on the great arc from a towards c at angle arccos(cos_b) from a
    c_perp = normalize(c - (c * a).sum(-1, keepdim=True) * a, dim=-1)
    c_prime = cos_b[..., None] * a + sin_b[..., None] * c_perp
    # the direction on the arc b -> c', cos theta uniform between 1 and b . c'
    cos_theta = 1 - u[..., 1] * (1 - (c_prime * b).sum(-1))
    sin_theta = (1 - cos_theta * cos_theta).clamp(min=0.0).sqrt()
    towards = normalize(c_prime - (c_prime * b).sum(-1, keepdim=True) * b, dim=-1)
    return normalize(cos_theta[..., None] * b + sin_theta[..., None] * towards, dim=-1)


class SphericalSampler(LightPointSampler):
    """*Spherical*: w uniform in the solid angle of a rectangular light, ``p(w) = 1 / Omega_l(x)``.

    Urena et al. 2013 spherical-rectangle sampling. Lights must be rectangles (edge_u perpendicular
    to edge_v, |cos| <= 1e-6): ValueError otherwise. Where ``Omega_l(x) < min_solid_angle`` [sr]
    the sampler uses uniform area sampling and its pdf is the uniform-area pdf (consistent with
    the sampler; for such tiny lights the two densities differ by < 1e-3 relative anyway).
    """

    name = "spherical"

    def __init__(self, lights: QuadLights, min_solid_angle: float = 1e-5):
        super().__init__(lights)
        cosine = (lights.edge_u * lights.edge_v).sum(-1) / (lights.edge_u.norm(dim=-1) * lights.edge_v.norm(dim=-1))
        if isinstance(lights, TriangleLights):  # any triangle (Arvo 1995)
            cosine = torch.zeros_like(cosine)
        bad = (cosine.abs() > 1e-6).nonzero().flatten().tolist()
        if bad:
            raise ValueError(f"lights: spherical sampling needs rectangular lights (edge_u perpendicular to "
                             f"edge_v); lights {bad} are not (cos = {cosine[bad].tolist()})")
        if not (min_solid_angle >= 0 and math.isfinite(min_solid_angle)):
            raise ValueError(f"min_solid_angle must be a finite number >= 0, got {min_solid_angle}")
        self.min_solid_angle = float(min_solid_angle)

    def kernel_form(self) -> KernelForm | None:
        """TECHNIQUE_SPHERICAL (parameter min_solid_angle) for this class and subclasses that change none of
        its maths."""
        if self.triangles or not _own_methods(self, SphericalSampler, _SAMPLER_METHODS + ("solid_angle",)):
            return None
        return KernelForm(TECHNIQUE_SPHERICAL, self.min_solid_angle)

    def solid_angle(self, points: ShadingPoints) -> Tensor:
        """[P, L] solid angle [sr] of every light seen from every point (0 behind the light), float64."""
        if self.triangles:
            lights = self.lights
            return _triangle_frame(points.position[:, None], lights.vertex0[None], lights.edge1[None],
                                   lights.edge2[None])[3]
        return _per_light_setup(points.position, self.lights)["solid_angle"]

    def _sample_triangles(self, points: ShadingPoints, light_index: Tensor, u: Tensor) -> Tensor:
        """Arvo's spherical triangle sampling per sample (float64); uniform area where Omega < min_solid_angle."""
        lights = self.lights
        position = points.position[:, None]
        a, b, c, solid_angle, front = _triangle_frame(position, lights.vertex0[light_index],
                                                      lights.edge1[light_index], lights.edge2[light_index])
        spherical = _sample_spherical_triangle(a, b, c, u).to(points.position.dtype)
        spherical = safe_normalize(spherical, points.normal[:, None])
        use = front & (solid_angle >= self.min_solid_angle) & (solid_angle > 0) & torch.isfinite(spherical).all(-1)
        if bool(use.all()):
            return spherical
        area = _uniform_triangle_directions(position, self.lights_for(points), light_index, u, points.normal[:, None])
        return torch.where(use[..., None], spherical, area)

    def sample(self, points: ShadingPoints, light_index: Tensor, u: Tensor) -> Tensor:
        """Unit directions [P, S, 3] uniform in the solid angle of light ``light_index`` [P, S]; u [P, S, 2]."""
        lights = self.lights_for(points)
        _check_sample_args(points, light_index, u, lights.count)
        if self.triangles:
            return self._sample_triangles(points, light_index, u)
        position = points.position[:, None]
        # frame and angles once per (point, light) [P, L] in float64, packed into one [P, L, 18] table
        # and gathered per sample with ONE gather; the per-sample arithmetic stays float64 (the
        # azimuth is a difference of angles ~ pi: float32 would lose small lights entirely).
        setup = _per_light_setup(points.position, self.lights)
        use = (setup["solid_angle"] >= self.min_solid_angle) & (setup["solid_angle"] > 0)  # [P, L]
        columns = setup.get(("columns", self.min_solid_angle))
        if columns is None:  # [19, P * L] per-light fields, rows contiguous (memoized with the set-up)
            columns = torch.cat([
                torch.stack([setup["x0"], setup["x1"], setup["y0"], setup["y1"], setup["z0"],
                             setup["n0"][..., 2], setup["n2"][..., 2], setup["g0"] + setup["g1"] - 2 * math.pi,
                             setup["g2"] + setup["g3"], use.to(torch.float64)]),
                setup["axis_x"].movedim(-1, 0), setup["axis_y"].movedim(-1, 0), setup["axis_z"].movedim(-1, 0)],
            ).reshape(19, -1)
            setup[("columns", self.min_solid_angle)] = columns
        flat_index = (light_index + lights.count * torch.arange(points.count)[:, None]).reshape(-1)
        picked = [column.index_select(0, flat_index).view(light_index.shape) for column in columns]
        x0, x1, y0, y1, z0, b0, b1, angle_low, angle_high, use_sample = picked[:10]
        xu, yv = _sample_spherical_rectangle_local(x0, x1, y0, y1, z0, b0, b1, angle_low, angle_high, u)
        frame = picked[10:]  # axis_x (3 rows), axis_y, axis_z
        offset = torch.stack([xu * frame[c] + yv * frame[3 + c] + z0 * frame[6 + c] for c in range(3)], dim=-1)
        spherical_dirs = safe_normalize(offset.to(position.dtype), points.normal[:, None])
        fallback = (use_sample <= 0) | ~torch.isfinite(spherical_dirs).all(-1)
        if not bool(fallback.any()):
            return spherical_dirs
        # uniform-area fallback only for the samples that need it (Omega < min_solid_angle: tiny lights)
        rows, cols = fallback.nonzero(as_tuple=True)
        chosen = light_index[rows, cols]
        area_dirs = _uniform_area_directions(points.position[rows], lights.corner[chosen], lights.edge_u[chosen],
                                             lights.edge_v[chosen], u[rows, cols], points.normal[rows])
        directions = spherical_dirs.clone()
        directions[rows, cols] = area_dirs
        return directions

    def pdf_per_light(self, points: ShadingPoints, directions: Tensor, hits: LightHits | None = None) -> Tensor:
        """[P, S, L] solid-angle density 1/Omega_l(x) where w hits light l's front (fallback: uniform area)."""
        lights = self.lights_for(points)
        if hits is None:
            hits = self.dense_hits(points, directions)
        solid_angle = self.solid_angle(points)  # [P, L] float64
        use_spherical = ((solid_angle >= self.min_solid_angle) & (solid_angle > 0))[:, None, :]
        inverse = torch.where(solid_angle > 0, 1 / solid_angle.clamp(min=1e-300), torch.zeros_like(solid_angle))
        # no uniform-area fallback at any (point, light) that can be hit from the front: 1/Omega on the hits
        if bool((use_spherical[:, 0] | ~in_front_of_lights(points.position, lights)).all()):
            return hits.hit.to(directions.dtype) * inverse.to(directions.dtype)[:, None, :]
        spherical_density = inverse.to(directions.dtype)[:, None, :].expand_as(hits.distance)
        area_density = hits.distance**2 / (lights.area * hits.cos_light)
        density = torch.where(use_spherical, spherical_density, area_density)
        return torch.where(hits.hit, density, torch.zeros_like(density))

    def pdf_per_crossing(self, points: ShadingPoints, directions: Tensor, crossings: EmitterCrossings) -> Tensor:
        """[P, S, H] 1 / Omega_l(x) at each crossing (uniform-area density where Omega < min_solid_angle)."""
        lights = self.lights
        emitter = crossings.emitter.clamp(min=0)
        _, _, _, solid_angle, _ = _triangle_frame(points.position[:, None, None], lights.vertex0[emitter],
                                                  lights.edge1[emitter], lights.edge2[emitter])
        use_spherical = (solid_angle >= self.min_solid_angle) & (solid_angle > 0)
        inverse = torch.where(solid_angle > 0, 1 / solid_angle.clamp(min=1e-300), torch.zeros_like(solid_angle))
        area = self.lights_for(points).area[emitter]
        area_density = crossings.distance**2 / (area * crossings.cos_light)
        density = torch.where(use_spherical, inverse.to(directions.dtype), area_density)
        return torch.where(crossings.hit, density, torch.zeros_like(density))


# ------------------------------------------------------------------------------------ plane projection


def projected_light_polygon(position: Tensor, plane_normal: Tensor, corner: Tensor, edge_u: Tensor, edge_v: Tensor,
                            clip_epsilon: float = 1e-3) -> tuple[Tensor, Tensor, Tensor]:
    """Central projection of a parallelogram light from x onto the plane {z : (z - x) . m = 1}.

    All inputs [..., 3] broadcast together to a batch shape B; ``plane_normal`` (m) need not be unit
    (it is normalized; gradients flow through the normalization). The part of the light with
    ``(y - x) . m < clip_epsilon`` (below / too close to the plane through x) is clipped first
    (Sutherland-Hodgman against one plane: the quad becomes a convex polygon of at most 5 vertices,
    stored in 8 padded slots). Then z = x + (y - x) / ((y - x) . m).

    Returns
      vertices:       [*B, 8, 3] projected vertices RELATIVE to x (z - x), valid ones first, padding
                      slots repeat vertex 0 (so their fan triangles have zero area);
      vertex_count:   [*B] long, number of valid vertices (0 or 3..5);
      triangle_areas: [*B, 6] areas of the fan triangles (v0, v_k, v_{k+1}), k = 1..6, on the plane.
    Differentiable w.r.t. ``plane_normal`` and the light (piecewise: the clip topology is constant).
    """
    position, plane_normal, corner, edge_u, edge_v = torch.broadcast_tensors(
        position, plane_normal, corner, edge_u, edge_v)
    polygon = torch.stack([corner, corner + edge_u, corner + edge_u + edge_v, corner + edge_v], dim=-2)
    return projected_polygon(position, plane_normal, polygon, clip_epsilon)


def projected_polygon(position: Tensor, plane_normal: Tensor, polygon: Tensor, clip_epsilon: float = 1e-3
                      ) -> tuple[Tensor, Tensor, Tensor]:
    """:func:`projected_light_polygon` for any convex planar polygon (a quad light's 4 corners, a triangle
    light's 3 vertices): position, plane_normal [*B, 3]; polygon [*B, V, 3] absolute vertices in order
    (broadcastable). Returns vertices [*B, 2V, 3] (z - x, valid first, padding repeats vertex 0),
    vertex_count [*B] (0 or 3..V+1) and the fan triangle areas [*B, 2V - 2]."""
    corners = polygon.shape[-2]
    batch = torch.broadcast_shapes(position.shape[:-1], plane_normal.shape[:-1], polygon.shape[:-2])
    position = position.expand(*batch, 3)
    plane_normal = plane_normal.expand(*batch, 3)
    polygon = polygon.expand(*batch, corners, 3)
    normal = torch.nn.functional.normalize(plane_normal, dim=-1)
    relative = polygon - position[..., None, :]  # [*B, V, 3], in polygon order
    height = (relative * normal[..., None, :]).sum(-1) - clip_epsilon  # [*B, V]
    inside = height >= 0
    next_relative = relative.roll(-1, dims=-2)
    next_height = height.roll(-1, dims=-1)
    crossing = inside != (next_height >= 0)
    safe_gap = torch.where(crossing, height - next_height, torch.ones_like(height))
    fraction = torch.where(crossing, height / safe_gap, torch.zeros_like(height))
    intersection = relative + fraction[..., None] * (next_relative - relative)
    # slots: v0, (v0,v1)-crossing, v1, (v1,v2)-crossing, ... in polygon order
    slots = torch.stack([relative, intersection], dim=-2).flatten(-3, -2)  # [*B, 2V, 3]
    valid = torch.stack([inside, crossing], dim=-1).flatten(-2, -1)  # [*B, 2V]
    order = torch.argsort((~valid).to(torch.int8), dim=-1, stable=True)
    slots = torch.gather(slots, -2, order[..., None].expand_as(slots))
    vertex_count = valid.sum(-1)
    is_valid = torch.arange(2 * corners, device=slots.device) < vertex_count[..., None]
    slots = torch.where(is_valid[..., None], slots, slots[..., :1, :])
    usable = vertex_count >= 3
    slots = torch.where(usable[..., None, None], slots, normal[..., None, :].expand_as(slots))
    # project onto the plane at unit distance: z - x = r / (r . m); r . m >= clip_epsilon > 0 on valid slots
    depth = (slots * normal[..., None, :]).sum(-1, keepdim=True)
    safe_depth = torch.where(depth > 0, depth, torch.ones_like(depth))
    vertices = slots / safe_depth
    first = vertices[..., :1, :]
    edges = vertices[..., 1:, :] - first  # [*B, 2V - 1, 3]
    cross = torch.linalg.cross(edges[..., :-1, :], edges[..., 1:, :])  # [*B, 2V - 2, 3], parallel to m
    triangle_areas = 0.5 * (cross * normal[..., None, :]).sum(-1).abs()
    triangle_areas = torch.where(usable[..., None], triangle_areas, torch.zeros_like(triangle_areas))
    return vertices, torch.where(usable, vertex_count, torch.zeros_like(vertex_count)), triangle_areas


def sample_projected_polygon(vertices: Tensor, triangle_areas: Tensor, plane_normal: Tensor, u: Tensor
                             ) -> tuple[Tensor, Tensor]:
    """Uniform directions on a polygon from :func:`projected_light_polygon` (the sampling half of
    :func:`sample_plane_projection`, for callers that build the polygon once per point and light).

    vertices [*B, 2V, 3], triangle_areas [*B, 2V - 2] (V = 4 for a quad light, 3 for a triangle),
    plane_normal [*B, 3] (any length), u [*B, 2]; batch shapes broadcast. Returns (directions [*B, 3]
    unit, valid [*B] bool) as sample_plane_projection.
    """
    batch_shape = torch.broadcast_shapes(triangle_areas.shape[:-1], vertices.shape[:-2], plane_normal.shape[:-1],
                                         u.shape[:-1])
    slots, fans = vertices.shape[-2], triangle_areas.shape[-1]
    u = u.expand(*batch_shape, 2)
    vertices = vertices.expand(*batch_shape, slots, 3)
    triangle_areas = triangle_areas.expand(*batch_shape, fans)
    total = triangle_areas.sum(-1)
    valid = total > 0
    cdf = triangle_areas.cumsum(-1)
    target = u[..., 0] * total
    triangle = torch.searchsorted(cdf.detach().contiguous(), target.detach()[..., None].contiguous(),
                                  right=True).squeeze(-1)
    # never pick a zero-area triangle: clamp to the last triangle of positive area
    last_positive = fans - 1 - torch.argmax((triangle_areas.flip(-1) > 0).to(torch.int8), dim=-1)
    triangle = torch.minimum(triangle, last_positive)
    chosen_area = torch.gather(triangle_areas, -1, triangle[..., None]).squeeze(-1)
    before = torch.gather(cdf - triangle_areas, -1, triangle[..., None]).squeeze(-1)
    safe_area = torch.where(chosen_area > 0, chosen_area, torch.ones_like(chosen_area))
    rescaled = ((target - before) / safe_area).clamp(0.0, 1.0)
    first = vertices[..., 0, :]
    second = torch.gather(vertices, -2, (triangle + 1)[..., None, None].expand(*batch_shape, 1, 3)).squeeze(-2)
    third = torch.gather(vertices, -2, (triangle + 2)[..., None, None].expand(*batch_shape, 1, 3)).squeeze(-2)
    root = torch.sqrt(rescaled)[..., None]
    weight = u[..., 1:2]
    point = first + root * ((1 - weight) * (second - first) + weight * (third - first))
    normal = torch.nn.functional.normalize(plane_normal, dim=-1).expand(*batch_shape, 3)
    directions = safe_normalize(point, normal)
    directions = torch.where(valid[..., None], directions, normal)
    return directions, valid


def sample_plane_projection(position: Tensor, plane_normal: Tensor, corner: Tensor, edge_u: Tensor, edge_v: Tensor,
                            u: Tensor, clip_epsilon: float = 1e-3) -> tuple[Tensor, Tensor]:
    """Directions uniform on the light's projection onto the plane {(z - x) . m = 1}.

    position, plane_normal (m, any length), corner, edge_u, edge_v: [..., 3]; u: [..., 2] uniforms;
    all broadcast to a batch shape B. Builds :func:`projected_light_polygon`, picks a fan triangle
    with probability proportional to its area (u0, then u0 is rescaled within the chosen triangle's
    CDF interval), samples it uniformly (sqrt parameterization) and returns
      directions: [*B, 3] unit w = normalize(z - x);
      valid:      [*B] bool, False where the clipped projection is empty (the light lies entirely
                  below the clip plane); there ``directions`` = m and every pdf of this sampler is 0.
    The density of w is :func:`plane_projection_pdf`. Differentiable w.r.t. ``plane_normal``
    (reparameterization gradient, piecewise constant triangle choice).
    """
    vertices, _, triangle_areas = projected_light_polygon(position, plane_normal, corner, edge_u, edge_v,
                                                          clip_epsilon)
    return sample_projected_polygon(vertices, triangle_areas, plane_normal, u)


def plane_projection_pdf(position: Tensor, plane_normal: Tensor, corner: Tensor, edge_u: Tensor, edge_v: Tensor,
                         directions: Tensor, clip_epsilon: float = 1e-3) -> Tensor:
    """Solid-angle density [1/sr] of :func:`sample_plane_projection` at ``directions``.

    position, plane_normal, corner, edge_u, edge_v: [*B, 3] (broadcastable); directions: [*B, S, 3] unit.
    Returns [*B, S].

    Derivation (m unit): the sampler picks z uniformly on the projected polygon of area A_proj in the
    plane (z - x) . m = 1, so p_area(z) = 1 / A_proj. The direction is w = (z - x)/|z - x|, with
    |z - x| = 1 / (m . w) and the plane's normal making angle theta (cos theta = m . w) with w; the
    area <-> solid angle Jacobian is d omega = cos(theta) dA / |z - x|^2 = (m . w)^3 dA. Hence

        p(w) = p_area / (m . w)^3 = 1 / (A_proj (m . w)^3)

    for w that hits the FRONT of the light at a point y with (y - x) . m >= clip_epsilon, else 0.
    (Parallel: m = shading normal, cos theta = n . w.) Differentiable w.r.t. ``plane_normal``;
    finite everywhere (0 where the projection is empty).
    """
    _, _, triangle_areas = projected_light_polygon(position, plane_normal, corner, edge_u, edge_v, clip_epsilon)
    area = triangle_areas.sum(-1)[..., None]  # [*B, 1]
    normal = torch.nn.functional.normalize(plane_normal, dim=-1)[..., None, :]
    hit, distance, _ = intersect_parallelogram(position[..., None, :], directions, corner[..., None, :],
                                               edge_u[..., None, :], edge_v[..., None, :])
    cosine = (directions * normal).sum(-1)
    valid = hit & (distance * cosine >= clip_epsilon) & (area > 0) & (cosine > 0)
    denominator = torch.where(valid, area * cosine**3, torch.ones_like(cosine))
    return torch.where(valid, 1 / denominator, torch.zeros_like(cosine))


class ParallelSampler(LightPointSampler):
    """*Parallel* (Sec. 8.3): uniform on the light's projection onto a plane parallel to the surface.

    Uses :func:`sample_plane_projection` / :func:`plane_projection_pdf` with m = :meth:`plane_normal`
    (the shading normal; a subclass may override it, e.g. the design module's learned orientations).
    ``p(w) = 1 / (A_proj (n . w)^3)``. ``clip_epsilon`` [scene units]: the light is clipped to
    ``(y - x) . n >= clip_epsilon``. For a light CROSSING the tangent plane the projection of its
    points near the horizon recedes to infinity: A_proj grows like 1 / clip_epsilon^2 and almost all
    samples land next to the clip line (measured: light 1 x 0.8 at height 2 cut in half by the
    tangent plane, clip_epsilon = 1e-3: A_proj = 8.0e5, 99% of the samples have n . w < 5e-3), where
    the integrand's cosine factor is ~0. Parallel is meant for lights above the horizon.
    """

    name = "parallel"

    def __init__(self, lights: QuadLights, clip_epsilon: float = 1e-3):
        super().__init__(lights)
        if not (clip_epsilon > 0 and math.isfinite(clip_epsilon)):
            raise ValueError(f"clip_epsilon must be a finite number > 0, got {clip_epsilon}")
        self.clip_epsilon = float(clip_epsilon)

    def plane_normal(self, points: ShadingPoints) -> Tensor:
        """[P, 3] normal m of the projection plane at each point (here: the shading normal)."""
        return points.normal

    def kernel_form(self) -> KernelForm | None:
        """TECHNIQUE_PARALLEL (parameter clip_epsilon) for this class and subclasses that change at most
        :meth:`plane_normal` (the compiled path reads it through :meth:`kernel_plane_normal`)."""
        if self.triangles or not _own_methods(self, ParallelSampler, _SAMPLER_METHODS + ("projected_area",)):
            return None
        return KernelForm(TECHNIQUE_PARALLEL, self.clip_epsilon)

    def kernel_plane_normal(self, points: ShadingPoints) -> Tensor:
        """[P, 3] :meth:`plane_normal` (detached: the compiled path computes no gradients)."""
        return self.plane_normal(points).detach()

    def projected_area(self, points: ShadingPoints) -> Tensor:
        """[P, L] area A_proj of each light's clipped projection (0: cannot sample)."""
        lights = self.lights_for(points)
        if isinstance(lights, TriangleLights):  # in chunks of emitters: [P, chunk, 6, 3] temporaries
            plane_normal = self.plane_normal(points)
            memo = getattr(_AREA_CACHE, "entry", None)
            key = (id(self), id(points.position), points.position._version, id(plane_normal),  # noqa: SLF001
                   plane_normal._version, points.position.dtype)  # noqa: SLF001
            # only the plain Parallel plane (the points' own normals): a subclass's computed normals may change
            cacheable = plane_normal is points.normal and not (plane_normal.requires_grad
                                                               or points.position.requires_grad)
            if cacheable and memo is not None and memo[0] == key and memo[1]() is points.position:
                return memo[2]
            chunk = max(1, TRIANGLE_CHUNK_NUMBERS // max(1, 18 * points.count))
            areas = torch.cat([projected_polygon(points.position[:, None], plane_normal[:, None],
                                                 lights.vertices[None, start:start + chunk], self.clip_epsilon)[2].sum(-1)
                               for start in range(0, lights.count, chunk)], dim=1)
            if cacheable:  # sample, light weights and pdf of a block need the same [P, L] table
                _AREA_CACHE.entry = (key, weakref.ref(points.position), areas)
            return areas
        _, _, areas = projected_light_polygon(points.position[:, None], self.plane_normal(points)[:, None],
                                              lights.corner[None], lights.edge_u[None], lights.edge_v[None],
                                              self.clip_epsilon)
        return areas.sum(-1)

    def can_sample(self, points: ShadingPoints) -> Tensor:
        """[P, L] bool: x in front of light l and the clipped projection is non-empty."""
        return super().can_sample(points) & (self.projected_area(points) > 0)

    def sample(self, points: ShadingPoints, light_index: Tensor, u: Tensor) -> Tensor:
        """Unit directions [P, S, 3] uniform on the projection of light ``light_index`` [P, S]; u [P, S, 2]."""
        lights = self.lights_for(points)
        _check_sample_args(points, light_index, u, lights.count)
        plane_normal = self.plane_normal(points)
        if isinstance(lights, TriangleLights):  # one polygon per sample: [P, S, 6, 3], no [P, L] polygons
            vertices, _, triangle_areas = projected_polygon(points.position[:, None], plane_normal[:, None],
                                                            lights.vertices[light_index], self.clip_epsilon)
            return sample_projected_polygon(vertices, triangle_areas, plane_normal[:, None], u)[0]
        # one polygon per (point, light), gathered per sample: [P, L, 8, 3] -> [P, S, 8, 3]
        vertices, _, triangle_areas = projected_light_polygon(
            points.position[:, None], plane_normal[:, None], lights.corner[None], lights.edge_u[None],
            lights.edge_v[None], self.clip_epsilon)
        vertices = torch.gather(vertices, 1, light_index[..., None, None].expand(*light_index.shape, 8, 3))
        triangle_areas = torch.gather(triangle_areas, 1, light_index[..., None].expand(*light_index.shape, 6))
        directions, _ = sample_projected_polygon(vertices, triangle_areas, plane_normal[:, None], u)
        return directions

    def pdf_per_light(self, points: ShadingPoints, directions: Tensor, hits: LightHits | None = None) -> Tensor:
        """[P, S, L] solid-angle density 1 / (A_proj (n . w)^3) where w hits the clipped light's front."""
        if hits is None:
            hits = self.dense_hits(points, directions)
        area = self.projected_area(points)[:, None, :]  # [P, 1, L]
        cosine = (directions * torch.nn.functional.normalize(self.plane_normal(points), dim=-1)[:, None]).sum(-1)
        cosine = cosine[..., None]  # [P, S, 1]
        valid = hits.hit & (hits.distance * cosine >= self.clip_epsilon) & (area > 0) & (cosine > 0)
        denominator = torch.where(valid, area * cosine**3, torch.ones_like(hits.distance))
        return torch.where(valid, 1 / denominator, torch.zeros_like(hits.distance))

    def pdf_per_crossing(self, points: ShadingPoints, directions: Tensor, crossings: EmitterCrossings) -> Tensor:
        """[P, S, H] 1 / (A_proj (n . w)^3) at each crossing of the clipped triangle's front (A_proj of the
        crossed triangle's clipped projection, from the [P, L] table of :meth:`projected_area`)."""
        plane_normal = self.plane_normal(points)
        area = crossings.gather(self.projected_area(points))  # [P, S, H] from the [P, L] table
        cosine = (directions * torch.nn.functional.normalize(plane_normal, dim=-1)[:, None]).sum(-1)[..., None]
        valid = crossings.hit & (crossings.distance * cosine >= self.clip_epsilon) & (area > 0) & (cosine > 0)
        denominator = torch.where(valid, area * cosine**3, torch.ones_like(crossings.distance))
        return torch.where(valid, 1 / denominator, torch.zeros_like(crossings.distance))


# ------------------------------------------------------------------------------------ registry


class UniformAreaOptions(TechniqueOptions):
    """*Uniform area* has no options."""


class SphericalOptions(TechniqueOptions):
    min_solid_angle: float = Field(1e-5, ge=0, description="[sr] below this solid angle of a light, sample its "
                                   "area uniformly instead (and report that pdf)")


class ParallelOptions(TechniqueOptions):
    clip_epsilon: float = Field(1e-3, gt=0, description="[scene units] the light is clipped to (y - x) . n >= "
                                "clip_epsilon before it is projected")


POINT_SAMPLERS.register(PointSamplerEntry(
    name="uniform-area", options=UniformAreaOptions, summary="a point uniform on the light's area (Uniform area)",
    build=lambda options, lights: UniformAreaSampler(lights)))
POINT_SAMPLERS.register(PointSamplerEntry(
    name="spherical", options=SphericalOptions,
    summary="a direction uniform in the light's solid angle (Spherical; Urena et al. 2013)",
    build=lambda options, lights: SphericalSampler(lights, min_solid_angle=options.min_solid_angle)))
POINT_SAMPLERS.register(PointSamplerEntry(
    name="parallel", options=ParallelOptions,
    summary="uniform on the light's projection onto the plane parallel to the surface (Parallel, Sec. 8.3)",
    build=lambda options, lights: ParallelSampler(lights, clip_epsilon=options.clip_epsilon)))


def make_point_sampler(spec, lights: QuadLights, path: str = "", **options) -> LightPointSampler:
    """Point sampler from a spec of ``POINT_SAMPLERS`` (a name, ``{type: parallel, clip_epsilon: 0.05}``
    or a validated Spec; ``options`` add to a name: ``make_point_sampler("parallel", lights,
    clip_epsilon=0.05)``). ConfigError naming ``path.<key>`` on a bad spec.

    The sampler's ``group_key`` is its spec (type and every option): an entry's build must give
    identical ``pdf_per_light`` values for equal specs over equal lights.
    """
    if isinstance(spec, str) and options:
        spec = {POINT_SAMPLERS.key: spec, **options}
    elif options:
        raise TypeError("make_point_sampler: extra options only with a sampler name")
    parsed = POINT_SAMPLERS.parse(spec, path)
    sampler = parsed.entry.build(parsed.options, lights)
    sampler.group_key = ("point sampler", json.dumps(parsed.dump(), sort_keys=True))
    return sampler
