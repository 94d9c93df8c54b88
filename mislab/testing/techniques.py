"""Contract checks of sampling techniques -- the ones mislab's own tests run on every registered entry.

One call checks a technique (an instance, or a spec of the registries)::

    from mislab.testing import check_direction_technique, check_technique_1d

    check_direction_technique({"type": "light", "selection": "my-selection", "point": "spherical"})
    check_direction_technique(MyTechnique(...), dtype=torch.float32)
    check_technique_1d({"type": "my-density", "width": 0.2})

Each returns a report and raises ``AssertionError`` listing every failed check. No pytest needed.

Direction techniques (solid angle at the shading point), on a small fixed set of quad lights and
shading points (:func:`contract_lights`, :func:`contract_points`; pass your own with ``lights=`` /
``points=``), in the dtype asked for:

1. ``sample`` returns [P, S, 3] finite unit vectors; ``pdf`` returns [P, S] finite values >= 0.
2. The pdf integrates to 1 over the sphere at every point where the technique can sample, and to 0
   where it cannot (then ``pdf`` is 0 everywhere there); at least one point must be samplable.
   Two deterministic quadratures are computed and the one with the smaller error estimate is used
   (error estimate: the difference between a rule and the rule of half its order; tolerance 10x
   that plus a floor of 1e-9 in float64, 3e-5 in float32): **lights** -- a Gauss rule in (u, v)
   over each light the point is in front of (Jacobian A cos_l / d^2) plus a sphere rule of the
   pdf on the directions that hit no light (exact for techniques that live on the lights) --
   and **sphere** -- a composite Gauss rule in (cos theta, phi) about the normal (for smooth pdfs
   such as BSDF lobes).
3. The samples follow the pdf: a chi-square test (p > ``significance``) on bins of that
   decomposition -- (light, u, v) cells plus "no light hit", or (cos theta, phi) cells -- with the
   expected mass of each bin from the same quadrature; bins with expected count < 5 are pooled and
   a sample in a region of zero probability is a failure.
4. The pdf is > 0 at every own sample where the technique can sample, and 0 where it cannot.

The quadratures need pdfs that are smooth inside each light (or on the sphere) seen from the
points: the default points avoid a tangent plane that cuts a light (where Parallel's 1 / cos^3 and
its clip line make any fixed rule inaccurate; tests/test_techniques_light.py covers that case with
rules split at the clip line). The lights must not overlap in direction from the points.

1-D techniques (Lebesgue measure on the real line), :func:`check_technique_1d`: the pdf integrates
to 1 over the support and is 0 outside it, ``cdf`` is the integral of ``pdf``, samples lie in the
support and follow the cdf (chi-square, 40 equal bins), and the pdf is > 0 at every own sample.

:func:`direction_technique_examples` / :func:`technique_1d_examples` enumerate every example of every
registered entry (a ``light`` technique for every light selection x point sampler example): the
generated contract tests (tests/test_technique_contracts.py) are parametrized over them, so an entry
added to a registry (or by a plugin) is tested without editing a test file.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.stats
import torch

from mislab.registry import Registry, Spec, registries
from mislab.techniques.geometry import (QuadLights, ShadingPoints, TriangleLights, in_front_of_lights, intersect_lights,
                                        intersect_triangle_lights)
from mislab.techniques.oned import Technique1D
from mislab.techniques.oned import make_technique as make_technique_1d
from mislab.techniques.registry import TECHNIQUES, TECHNIQUES_1D, make_technique
from mislab.theory import gauss_legendre_rule

__all__ = [
    "contract_lights", "contract_triangle_lights", "CONTRACT_EMITTERS", "fixture_points", "contract_points", "CONTRACT_BOUNDS", "CONTRACT_POINTS",
    "rectangle", "clip_square", "triangle_rule", "light_directions", "integrate_boxes", "integrate_over_light",
    "light_arrays", "point_pdf_fn", "quadrature_tolerance", "sphere_rule", "SphereIntegral",
    "integrate_over_sphere", "light_chi_square_pvalue", "check_direction_technique", "DirectionTechniqueReport",
    "check_technique_1d", "Technique1DReport", "direction_technique_examples", "technique_1d_examples",
]


# ------------------------------------------------------------------------------------------ fixture


def rectangle(center, normal, size_u, size_v, spin=0.0):
    """Corner, edge_u, edge_v (numpy) of a rectangle with emitting normal ``normal``."""
    normal = np.asarray(normal, float)
    normal = normal / np.linalg.norm(normal)
    helper = np.array([0.0, 0.0, 1.0]) if abs(normal[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    axis_u = np.cross(helper, normal)
    axis_u /= np.linalg.norm(axis_u)
    axis_v = np.cross(normal, axis_u)  # axis_u x axis_v = normal
    axis_u, axis_v = (math.cos(spin) * axis_u + math.sin(spin) * axis_v,
                      -math.sin(spin) * axis_u + math.cos(spin) * axis_v)
    edge_u, edge_v = size_u * axis_u, size_v * axis_v
    corner = np.asarray(center, float) - 0.5 * edge_u - 0.5 * edge_v
    return corner, edge_u, edge_v


def contract_lights(dtype: torch.dtype = torch.float64) -> QuadLights:
    """0: ceiling light facing down; 1: tilted light; 2: tiny light (solid angle ~1e-6 sr: Spherical
    falls back to uniform area sampling there)."""
    specs = [
        (rectangle([0.0, 0.0, 2.0], [0, 0, -1], 1.0, 0.8), [4.0, 4.0, 4.0]),
        (rectangle([1.5, 0.0, 1.2], [-1.0, 0.2, -0.7], 0.7, 0.5, spin=0.4), [2.0, 3.0, 1.0]),
        (rectangle([0.9, 0.9, 2.5], [0, 0, -1], 0.003, 0.003), [50.0, 50.0, 50.0]),
    ]
    corner = torch.tensor(np.stack([s[0][0] for s in specs]), dtype=dtype)
    edge_u = torch.tensor(np.stack([s[0][1] for s in specs]), dtype=dtype)
    edge_v = torch.tensor(np.stack([s[0][2] for s in specs]), dtype=dtype)
    radiance = torch.tensor([s[1] for s in specs], dtype=dtype)
    return QuadLights(corner, edge_u, edge_v, radiance)


def contract_triangle_lights(dtype: torch.dtype = torch.float64) -> TriangleLights:
    """Triangle emitters: 0, 1: the ceiling rectangle of :func:`contract_lights` split along its diagonal
    (two triangles sharing an edge, as in an emissive mesh); 2: a tilted triangle; 3: a tiny triangle
    (solid angle ~1e-6 sr: Spherical falls back to uniform area sampling there)."""
    quads = contract_lights(torch.float64)
    c, u, v = quads.corner[0], quads.edge_u[0], quads.edge_v[0]
    tilted_c, tilted_u, tilted_v = quads.corner[1], quads.edge_u[1], quads.edge_v[1]
    tiny_c, tiny_u, tiny_v = quads.corner[2], quads.edge_u[2], quads.edge_v[2]
    vertex0 = torch.stack([c, c, tilted_c, tiny_c])
    edge1 = torch.stack([u, u + v, tilted_u, tiny_u])
    edge2 = torch.stack([u + v, v, 0.4 * tilted_u + tilted_v, tiny_v])  # counter-clockwise: edge1 x edge2 ~ normal
    radiance = torch.stack([quads.radiance[0], quads.radiance[0], quads.radiance[1], quads.radiance[2]])
    return TriangleLights(vertex0.to(dtype), edge1.to(dtype), edge2.to(dtype), radiance.to(dtype))


CONTRACT_EMITTERS = {"quads": contract_lights, "triangles": contract_triangle_lights}
"""The emitter sets every direction technique's contract runs on (name -> builder(dtype))."""


def _dense_hits(position, directions, lights):
    if isinstance(lights, TriangleLights):
        return intersect_triangle_lights(position, directions, lights)
    return intersect_lights(position, directions, lights)


def fixture_points(dtype: torch.dtype = torch.float64) -> ShadingPoints:
    """0: floor point; 1: tilted glossy point (Phong exponent 30); 2: wall point whose tangent plane
    cuts light 0 in two; 3: glossy point facing down (every light behind its tangent plane)."""
    position = torch.tensor([[0.1, -0.2, 0.0], [0.3, 0.2, 0.4], [0.0, 0.1, 0.0], [0.2, 0.1, 0.5]], dtype=dtype)
    normal = torch.nn.functional.normalize(
        torch.tensor([[0.0, 0.0, 1.0], [0.4, 0.1, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]], dtype=dtype), dim=-1)
    wo = torch.nn.functional.normalize(
        torch.tensor([[0.3, 0.0, 1.0], [-0.5, 0.2, 1.0], [1.0, 0.3, 0.2], [0.1, 0.0, -1.0]], dtype=dtype), dim=-1)
    albedo = torch.tensor([[0.8, 0.5, 0.2]] * 4, dtype=dtype)
    exponent = torch.tensor([0.0, 30.0, 0.0, 5.0], dtype=dtype)
    return ShadingPoints(position, normal, wo, albedo, exponent)


CONTRACT_POINTS = (0, 1, 3)
"""The :func:`fixture_points` the contract checks use (point 2 is left to the dedicated tests, see
the module docstring)."""

CONTRACT_BOUNDS = torch.tensor([[-1.0, -1.0, -0.5], [2.0, 1.5, 2.6]], dtype=torch.float64)
"""[2, 3] scene box around the fixture (trained light selections are built over it)."""


def contract_points(dtype: torch.dtype = torch.float64) -> ShadingPoints:
    """The shading points of the contract checks: :data:`CONTRACT_POINTS` of :func:`fixture_points`."""
    return fixture_points(dtype).index(torch.tensor(CONTRACT_POINTS))


# ------------------------------------------------------------------------------------------ quadrature


def clip_square(height00: float, grad_u: float, grad_v: float, box=(0.0, 1.0, 0.0, 1.0), polygon=None):
    """Polygon (list of (u, v)) of the box (or of ``polygon``, a convex list of (u, v)) where
    h(u, v) = height00 + grad_u u + grad_v v >= 0."""
    u0, u1, v0, v1 = box
    square = [(u0, v0), (u1, v0), (u1, v1), (u0, v1)] if polygon is None else list(polygon)

    def height(p):
        return height00 + grad_u * p[0] + grad_v * p[1]

    out = []
    for i, p in enumerate(square):
        q = square[(i + 1) % len(square)]
        hp, hq = height(p), height(q)
        if hp >= 0:
            out.append(p)
        if (hp >= 0) != (hq >= 0):
            t = hp / (hp - hq)
            out.append((p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])))
    return out


@functools.lru_cache(maxsize=None)
def _gauss_square(order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gauss-Legendre product rule on [0, 1]^2: S, T, W [order, order] (cached, read-only)."""
    x, w = np.polynomial.legendre.leggauss(order)
    s, ws = 0.5 * (x + 1), 0.5 * w
    S, T = np.meshgrid(s, s, indexing="ij")
    W = np.outer(ws, ws)
    for array in (S, T, W):
        array.setflags(write=False)
    return S, T, W


def triangle_rule(polygon, order: int):
    """Gauss nodes (u, v) [n, 2] and weights [n] integrating over a convex (u, v) polygon."""
    if len(polygon) < 3:
        return np.zeros((0, 2)), np.zeros(0)
    S, T, W = _gauss_square(order)
    nodes, weights = [], []
    a = np.asarray(polygon[0])
    for k in range(1, len(polygon) - 1):
        b, c = np.asarray(polygon[k]), np.asarray(polygon[k + 1])
        B, C = b - a, c - a
        twice_area = abs(B[0] * C[1] - B[1] * C[0])
        # Duffy map: a + s((1 - t) B + t C), dA = s * twice_area ds dt
        pts = a + S[..., None] * ((1 - T)[..., None] * B + T[..., None] * C)
        nodes.append(pts.reshape(-1, 2))
        weights.append((W * S * twice_area).reshape(-1))
    return np.concatenate(nodes), np.concatenate(weights)


def light_directions(position, corner, edge_u, edge_v, uv):
    """Directions [n, 3] from x to y(u, v) and the Jacobian d omega / du dv = A cos_l / d^2 [n] (numpy)."""
    y = corner + uv[:, :1] * edge_u + uv[:, 1:] * edge_v
    offset = y - position
    dist = np.linalg.norm(offset, axis=-1)
    direction = offset / dist[:, None]
    cross = np.cross(edge_u, edge_v)
    area = np.linalg.norm(cross)
    cos_light = np.abs(direction @ (cross / area))
    return direction, area * cos_light / dist**2


def integrate_boxes(pdf_fn, position, light, boxes, clip=None, order=24, triangle=False):
    """Integrals [len(boxes)] of the solid-angle density pdf_fn(directions [n, 3]) -> [n] over the parts of
    light ``light`` (corner, edge_u, edge_v numpy) inside each (u0, u1, v0, v1) box and inside the
    half-space clip = (normal, eps): (y - x) . normal >= eps; ``triangle``: only the triangle u + v <= 1
    of the parallelogram (a triangle light); Gauss rule of ``order`` per triangle, one pdf call for all boxes."""
    corner, edge_u, edge_v = light
    nodes, weights, owner = [], [], []
    for number, box in enumerate(boxes):
        polygon = [(box[0], box[2]), (box[1], box[2]), (box[1], box[3]), (box[0], box[3])]
        if triangle:
            polygon = clip_square(1.0, -1.0, -1.0, polygon=polygon)
        if clip is not None and len(polygon) >= 3:
            normal, eps = clip
            polygon = clip_square(float((corner - position) @ normal - eps), float(edge_u @ normal),
                                  float(edge_v @ normal), polygon=polygon)
        box_nodes, box_weights = triangle_rule(polygon, order)
        nodes.append(box_nodes)
        weights.append(box_weights)
        owner.append(np.full(len(box_weights), number))
    nodes, weights, owner = np.concatenate(nodes), np.concatenate(weights), np.concatenate(owner)
    if len(weights) == 0:
        return np.zeros(len(boxes))
    direction, jacobian = light_directions(position, corner, edge_u, edge_v, nodes)
    return np.bincount(owner, weights=pdf_fn(direction) * jacobian * weights, minlength=len(boxes))


def integrate_over_light(pdf_fn, position, light, clip=None, box=(0.0, 1.0, 0.0, 1.0), order=48, triangle=False):
    """Integral of pdf_fn over (the clipped part of) the light (``triangle``: a triangle light), at Gauss
    orders ``order`` and ``order // 2`` (the difference estimates the error). Returns (high, low)."""
    return tuple(float(integrate_boxes(pdf_fn, position, light, [box], clip, n, triangle)[0])
                 for n in (order, order // 2))


def light_arrays(lights: QuadLights, index: int):
    """(corner, edge_u, edge_v) of light ``index`` as float64 numpy arrays."""
    return tuple(t[index].double().numpy() for t in (lights.corner, lights.edge_u, lights.edge_v))


def point_pdf_fn(technique, points: ShadingPoints, index: int):
    """pdf at point ``index`` as a numpy function of directions [n, 3] (float64 numpy out)."""
    one = points.index(slice(index, index + 1))

    def pdf(direction):
        d = torch.tensor(direction, dtype=points.position.dtype)[None]
        return technique.pdf(one, d)[0].double().numpy()
    return pdf


def quadrature_tolerance(high: float, low: float) -> float:
    """|error of the high-order value| <= 10 x the difference to the half-order rule (plus roundoff)."""
    return 10 * abs(high - low) + 1e-9


def _frame(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    tangent = np.cross(normal, helper)
    tangent /= np.linalg.norm(tangent)
    return tangent, np.cross(normal, tangent)


def sphere_rule(normal, order: int = 8, z_panels: int = 16, phi_panels: int = 32):
    """Composite Gauss rule over the unit sphere in (z = cos theta, phi) about ``normal`` (dw = dz dphi).

    Returns nodes [Q, 3] unit directions, weights [Q] (sum 4 pi) and the panel of each node
    (z panel, phi panel) as two [Q] int arrays (for binning: cells are unions of panels). Cached
    per normal (the arrays are read-only).
    """
    return _sphere_rule(tuple(float(c) for c in np.asarray(normal, float)), order, z_panels, phi_panels)


@functools.lru_cache(maxsize=64)
def _sphere_rule(normal: tuple[float, float, float], order: int, z_panels: int, phi_panels: int):
    normal = np.asarray(normal, float) / np.linalg.norm(normal)
    tangent, bitangent = _frame(normal)
    x, w = np.polynomial.legendre.leggauss(order)
    z_edges = np.linspace(-1.0, 1.0, z_panels + 1)
    phi_edges = np.linspace(0.0, 2 * math.pi, phi_panels + 1)
    z = (0.5 * (x[None] + 1) * np.diff(z_edges)[:, None] + z_edges[:-1, None]).reshape(-1)
    wz = (0.5 * w[None] * np.diff(z_edges)[:, None]).reshape(-1)
    phi = (0.5 * (x[None] + 1) * np.diff(phi_edges)[:, None] + phi_edges[:-1, None]).reshape(-1)
    wphi = (0.5 * w[None] * np.diff(phi_edges)[:, None]).reshape(-1)
    Z, PHI = np.meshgrid(z, phi, indexing="ij")
    sine = np.sqrt(np.clip(1 - Z * Z, 0, None))
    nodes = (Z[..., None] * normal + (sine * np.cos(PHI))[..., None] * tangent
             + (sine * np.sin(PHI))[..., None] * bitangent).reshape(-1, 3)
    weights = np.outer(wz, wphi).reshape(-1)
    z_panel = np.repeat(np.arange(z_panels), order)[:, None].repeat(phi_panels * order, 1).reshape(-1)
    phi_panel = np.repeat(np.arange(phi_panels), order)[None, :].repeat(z_panels * order, 0).reshape(-1)
    for array in (nodes, weights, z_panel, phi_panel):
        array.setflags(write=False)
    return nodes, weights, z_panel, phi_panel


def _sphere_cell(directions: np.ndarray, normal: np.ndarray, bands: int, sectors: int) -> np.ndarray:
    tangent, bitangent = _frame(np.asarray(normal, float) / np.linalg.norm(normal))
    z = np.clip(directions @ (normal / np.linalg.norm(normal)), -1.0, 1.0)
    phi = np.mod(np.arctan2(directions @ bitangent, directions @ tangent), 2 * math.pi)
    band = np.minimum(((z + 1) / 2 * bands).astype(int), bands - 1)
    sector = np.minimum((phi / (2 * math.pi) * sectors).astype(int), sectors - 1)
    return band * sectors + sector


# ------------------------------------------------------------------------------------------ sphere integral


@dataclass
class SphereIntegral:
    """The integral of a pdf over the sphere at one point: ``value``, its ``error`` estimate and the
    ``decomposition`` used ("lights" or "sphere", see the module docstring); ``off_lights``: the
    integral over the directions that hit no light the point is in front of."""

    value: float
    error: float
    decomposition: str
    off_lights: float = 0.0


_SPHERE_ORDER = 8


def _float_floor(dtype: torch.dtype) -> float:
    return 1e-9 if dtype == torch.float64 else 3e-5


def _front_lights(points: ShadingPoints, index: int, lights: QuadLights) -> list[int]:
    front = in_front_of_lights(points.position[index:index + 1], lights.to(points.position.dtype))[0]
    return [light for light in range(lights.count) if bool(front[light])]


def _no_light_hit(points: ShadingPoints, index: int, lights: QuadLights, directions: np.ndarray,
                  front: list[int]) -> np.ndarray:
    """[n] bool: the direction hits the front of none of the ``front`` lights (in the points' dtype,
    the ray test the pdfs use)."""
    dtype = points.position.dtype
    if not front:
        return np.ones(len(directions), dtype=bool)
    hits = _dense_hits(points.position[index:index + 1], torch.tensor(directions, dtype=dtype)[None],
                       lights.select(front).to(dtype))
    return ~hits.hit[0].any(-1).numpy()


def integrate_over_sphere(technique, points: ShadingPoints, index: int, lights: QuadLights) -> SphereIntegral:
    """Integral of ``technique.pdf`` over the sphere at point ``index``.

    Both decompositions of the module docstring are computed. The "lights" one never misses a light
    (each light's region has its own rule); the "sphere" rule may miss a small light at both orders
    and then reports a confident 0. So "sphere" is used only where the two agree (within 10 x their
    error estimates plus the dtype's floor) and its error estimate is at most "lights"' or 1e-7
    (its cells then also bin the chi-square test, finer than "no light hit"); else "lights".
    """
    pdf_fn = point_pdf_fn(technique, points, index)
    position = points.position[index].double().numpy()
    normal = points.normal[index].double().numpy()
    front = _front_lights(points, index, lights)
    sphere = []
    masked = []
    for order in (_SPHERE_ORDER, _SPHERE_ORDER // 2):
        nodes, weights, _, _ = sphere_rule(normal, order)
        values = pdf_fn(nodes) * weights
        sphere.append(float(values.sum()))
        masked.append(float((values * _no_light_hit(points, index, lights, nodes, front)).sum()))
    on_lights = [0.0, 0.0]
    for light in front:
        high, low = integrate_over_light(pdf_fn, position, light_arrays(lights, light),
                                         triangle=isinstance(lights, TriangleLights))
        on_lights[0] += high
        on_lights[1] += low
    by_lights = SphereIntegral(on_lights[0] + masked[0], abs(on_lights[0] - on_lights[1]) + abs(masked[0] - masked[1]),
                               "lights", masked[0])
    by_sphere = SphereIntegral(sphere[0], abs(sphere[0] - sphere[1]), "sphere", masked[0])
    agree = abs(by_lights.value - by_sphere.value) <= 10 * (by_lights.error + by_sphere.error) \
        + _float_floor(points.position.dtype)
    return by_sphere if agree and by_sphere.error <= max(by_lights.error, 1e-7) else by_lights


def light_chi_square_pvalue(technique, points: ShadingPoints, index: int, lights: QuadLights,
                            integral: SphereIntegral | None = None, count: int = 20000, seed: int = 0, bins: int = 5,
                            clip=None) -> float:
    """p-value of a chi-square test of ``count`` samples at point ``index`` against the pdf.

    integral: the point's :func:`integrate_over_sphere` result; its decomposition "lights": bins
    (light, u-bin, v-bin) of the hit point on each light the point is in front of (``bins`` x
    ``bins`` per light) plus one bin "no such light hit" (expected mass ``integral.off_lights``);
    "sphere": 8 x 16 cells in (cos theta, phi) about the normal. Without ``integral``: the "lights"
    bins, the pdf taken as normalized (the last bin gets the rest of the mass) and each light's part
    restricted to ``clip = (normal, eps)``: (y - x) . normal >= eps when given (a pdf that is 0 or
    discontinuous at a clip line, e.g. Parallel's, is then integrated accurately). Expected counts by quadrature of the
    pdf over each bin; bins with expected count < 5 are pooled. AssertionError when samples land
    where the pdf integrates to 0.
    """
    one = points.index(slice(index, index + 1))
    dtype = points.position.dtype
    directions = technique.sample(one, count, torch.Generator().manual_seed(seed))
    pdf_fn = point_pdf_fn(technique, points, index)
    normal = points.normal[index].double().numpy()
    observed, expected = [], []
    if integral is None or integral.decomposition == "lights":
        front = _front_lights(points, index, lights)
        hits = _dense_hits(one.position, directions, lights.to(dtype))
        position = points.position[index].double().numpy()
        boxes = [(a / bins, (a + 1) / bins, b / bins, (b + 1) / bins) for a in range(bins) for b in range(bins)]
        # a direction in the edge band of two adjacent emitters (a mesh's shared edge) is binned once
        first_hit = hits.hit[0] & (hits.hit[0].cumsum(-1) == 1)
        for light in front:
            hit = first_hit[:, light]
            u = hits.u[0, :, light][hit].clamp(0, 1 - 1e-12).double().numpy()
            v = hits.v[0, :, light][hit].clamp(0, 1 - 1e-12).double().numpy()
            counts, _, _ = np.histogram2d(u, v, bins=bins, range=[[0, 1], [0, 1]])
            mass = integrate_boxes(pdf_fn, position, light_arrays(lights, light), boxes, clip=clip,
                                   order=12 if integral is not None else 24,
                                   triangle=isinstance(lights, TriangleLights))
            observed.extend(counts.reshape(-1).tolist())
            expected.extend((mass * count).tolist())
        observed.append(float(_no_light_hit(points, index, lights, directions[0].double().numpy(), front).sum()))
        rest = integral.off_lights * count if integral is not None else count - sum(expected)
        expected.append(max(rest, 0.0))
    else:
        bands, sectors = 8, 16
        nodes, weights, z_panel, phi_panel = sphere_rule(normal, _SPHERE_ORDER)
        cell = (z_panel // (16 // bands)) * sectors + phi_panel // (32 // sectors)
        expected = (np.bincount(cell, weights=pdf_fn(nodes) * weights, minlength=bands * sectors) * count).tolist()
        observed = np.bincount(_sphere_cell(directions[0].double().numpy(), normal, bands, sectors),
                               minlength=bands * sectors).astype(float).tolist()
    observed, expected = np.array(observed), np.array(expected)
    assert observed.sum() == count, f"{observed.sum()} of {count} samples binned (lights overlap in direction?)"
    small = expected < 5
    if small.any():
        observed = np.append(observed[~small], observed[small].sum())
        expected = np.append(expected[~small], expected[small].sum())
    keep = expected > 0
    assert observed[~keep].sum() == 0, f"{int(observed[~keep].sum())} samples in a region where the pdf integrates to 0"
    observed, expected = observed[keep], expected[keep]
    if len(observed) < 2:
        return 1.0
    statistic = ((observed - expected) ** 2 / expected).sum()
    return float(scipy.stats.chi2.sf(statistic, len(observed) - 1))


# ------------------------------------------------------------------------------------------ the check


@dataclass
class DirectionTechniqueReport:
    """What :func:`check_direction_technique` measured, per checked point (``points``: their indices)."""

    name: str
    dtype: torch.dtype
    points: list[int]
    integrals: list[SphereIntegral] = field(default_factory=list)
    pvalues: dict[int, float] = field(default_factory=dict)
    failures: list[str] = field(default_factory=list)

    def __str__(self) -> str:
        lines = [f"{self.name} ({str(self.dtype).replace('torch.', '')}):"]
        for number, integral in zip(self.points, self.integrals):
            pvalue = self.pvalues.get(number)
            lines.append(f"  point {number}: integral {integral.value:.9f} +- {integral.error:.1e} "
                         f"({integral.decomposition})" + (f", chi-square p = {pvalue:.3g}" if pvalue is not None else ""))
        lines += [f"  FAILED: {failure}" for failure in self.failures]
        return "\n".join(lines)


@torch.no_grad()   # values are checked, not gradients (a learned technique's parameters require grad)
def check_direction_technique(technique: Any, *, dtype: torch.dtype = torch.float64,
                              lights: QuadLights | TriangleLights | None = None,
                              points: ShadingPoints | None = None, bounds: torch.Tensor | None = None, seed: int = 0,
                              samples: int = 20000, own_samples: int = 4000, significance: float = 1e-4,
                              max_error: float = 1e-3) -> DirectionTechniqueReport:
    """Run the direction-technique contract (module docstring) on ``technique`` -- an instance or a
    ``TECHNIQUES`` spec (built over ``lights`` and ``bounds`` with training seed ``seed``).

    dtype: of the shading points (and of the lights a spec is built over); lights / points / bounds:
    default :func:`contract_lights` / :func:`contract_points` / :data:`CONTRACT_BOUNDS`; samples: per
    point for the chi-square test; own_samples: per point for the own-sample pdf check;
    significance: smallest accepted chi-square p-value; max_error: largest accepted quadrature error
    estimate. Returns the report; raises AssertionError (the report's text) if any check fails.
    """
    lights = (lights if lights is not None else contract_lights()).to(torch.float64)
    points = points if points is not None else contract_points(dtype)
    points = ShadingPoints(*(t.to(dtype) for t in (points.position, points.normal, points.wo, points.albedo,
                                                   points.exponent)))
    bounds = CONTRACT_BOUNDS if bounds is None else bounds
    if isinstance(technique, (Mapping, str, Spec)):
        technique = make_technique(technique, lights.to(dtype), bounds.to(dtype), torch.Generator().manual_seed(seed))
    report = DirectionTechniqueReport(str(getattr(technique, "name", technique)), dtype, list(range(points.count)))
    failures = report.failures

    # 1. shapes, unit samples, finite non-negative pdfs
    directions = technique.sample(points, own_samples, torch.Generator().manual_seed(seed + 1))
    if tuple(directions.shape) != (points.count, own_samples, 3) or directions.dtype != dtype:
        raise AssertionError(f"{report.name}: sample returned {tuple(directions.shape)} {directions.dtype}, expected "
                             f"{(points.count, own_samples, 3)} {dtype}")
    unit_tolerance = 1e-4 if dtype == torch.float32 else 1e-10
    if not bool(torch.isfinite(directions).all()) or \
            float((directions.double().norm(dim=-1) - 1).abs().max()) > unit_tolerance:
        failures.append("sample returned directions that are not finite unit vectors")
    pdf = technique.pdf(points, directions)
    if tuple(pdf.shape) != (points.count, own_samples) or pdf.dtype != dtype:
        raise AssertionError(f"{report.name}: pdf returned {tuple(pdf.shape)} {pdf.dtype}, expected "
                             f"{(points.count, own_samples)} {dtype}")
    if not bool(torch.isfinite(pdf).all()) or bool((pdf < 0).any()):
        failures.append("pdf returned negative or non-finite values at own samples")

    # 2. normalization; 4. own-sample pdfs
    samplable = []
    for index in range(points.count):
        integral = integrate_over_sphere(technique, points, index, lights)
        report.integrals.append(integral)
        tolerance = 10 * integral.error + _float_floor(dtype)
        if integral.error > max_error:
            failures.append(f"point {index}: the pdf cannot be integrated accurately here (quadrature error estimate "
                            f"{integral.error:.2g} > {max_error}): pass points and lights where it is smooth")
        elif abs(integral.value - 1) <= tolerance:
            samplable.append(index)
            zero = int((pdf[index] <= 0).sum())
            if zero:
                failures.append(f"point {index}: pdf is 0 at {zero} of {own_samples} own samples")
        elif abs(integral.value) <= tolerance:
            if bool((pdf[index] != 0).any()):
                failures.append(f"point {index}: the pdf integrates to 0 (the technique cannot sample here) but is "
                                "> 0 at own samples")
        else:
            failures.append(f"point {index}: the pdf integrates to {integral.value:.9f} +- {tolerance:.1e} over the "
                            "sphere (expected 1 where the technique can sample, 0 where it cannot)")
    if not samplable and not failures:
        failures.append("the technique cannot sample at any point of the check: give points where it can")

    # 3. samples follow the pdf
    for index in samplable:
        try:
            pvalue = light_chi_square_pvalue(technique, points, index, lights, report.integrals[index],
                                             count=samples, seed=seed + 2 + index)
        except AssertionError as error:
            failures.append(f"point {index}: {error}")
            continue
        report.pvalues[index] = pvalue
        if pvalue <= significance:
            failures.append(f"point {index}: samples do not follow the pdf (chi-square p = {pvalue:.3g} <= "
                            f"{significance})")
    if failures:
        raise AssertionError(str(report))
    return report


# ------------------------------------------------------------------------------------------ 1-D


@dataclass
class Technique1DReport:
    """What :func:`check_technique_1d` measured."""

    name: str
    dtype: torch.dtype
    integral: float = math.nan
    pvalue: float = math.nan
    failures: list[str] = field(default_factory=list)

    def __str__(self) -> str:
        lines = [f"{self.name} ({str(self.dtype).replace('torch.', '')}): integral {self.integral:.12f}, "
                 f"chi-square p = {self.pvalue:.3g}"]
        return "\n".join(lines + [f"  FAILED: {failure}" for failure in self.failures])


def check_technique_1d(technique: Any, *, dtype: torch.dtype = torch.float64, samples: int = 200_000,
                       seed: int = 1234, significance: float = 1e-5) -> Technique1DReport:
    """Run the 1-D contract (module docstring) on ``technique`` -- a Technique1D or a ``TECHNIQUES_1D``
    spec (built in ``dtype``). Returns the report; raises AssertionError (its text) on a failure."""
    if not isinstance(technique, Technique1D):
        technique = make_technique_1d(technique, dtype=dtype)
    dtype = technique.dtype
    report = Technique1DReport(type(technique).__name__, dtype)
    failures = report.failures
    low, high = (float(v) for v in technique.support)
    tolerance = 1e-10 if dtype == torch.float64 else 1e-5
    nodes, weights = gauss_legendre_rule(low, high, technique.breakpoints(), order=20, panels=8)
    report.integral = float(technique.pdf(nodes.to(dtype)).double() @ weights)
    if abs(report.integral - 1.0) > tolerance:
        failures.append(f"the pdf integrates to {report.integral:.12f} over its support [{low}, {high}], not 1")
    for fraction in (0.13, 0.5, 0.77):
        x = low + fraction * (high - low)
        sub_nodes, sub_weights = gauss_legendre_rule(low, x, technique.breakpoints(), order=20, panels=8)
        integral = float(technique.pdf(sub_nodes.to(dtype)).double() @ sub_weights)
        cdf = float(technique.cdf(torch.tensor(x, dtype=dtype)))
        if abs(integral - cdf) > tolerance:
            failures.append(f"cdf({x:.4g}) = {cdf:.12f} but the integral of the pdf up to there is {integral:.12f}")
    span = high - low
    outside = technique.pdf(torch.tensor([low - 0.5 * span, high + 0.5 * span], dtype=dtype))
    if bool((outside != 0).any()):
        failures.append("the pdf is not 0 outside the support")
    drawn = technique.sample((samples,), torch.Generator().manual_seed(seed))
    if drawn.dtype != dtype or tuple(drawn.shape) != (samples,):
        raise AssertionError(f"{report.name}: sample returned {tuple(drawn.shape)} {drawn.dtype}, expected "
                             f"({samples},) {dtype}")
    if float(drawn.min()) < low or float(drawn.max()) > high:
        failures.append(f"samples leave the support [{low}, {high}]: range [{float(drawn.min())}, {float(drawn.max())}]")
    own = technique.pdf(drawn)
    if not bool(torch.isfinite(own).all()) or bool((own <= 0).any()):
        failures.append(f"pdf is not finite and > 0 at {int((~(torch.isfinite(own) & (own > 0))).sum())} own samples")
    edges = torch.linspace(low, high, 41, dtype=torch.float64)
    probabilities = technique.cdf(edges.to(dtype)).double().diff()
    keep = probabilities > 1e-6
    observed = torch.histogram(drawn.double(), bins=edges).hist
    expected = probabilities * samples
    if float(observed[~keep].sum()) > 2:  # bins of (almost) zero mass get (almost) nothing
        failures.append(f"{int(observed[~keep].sum())} samples in bins of (almost) zero probability")
    statistic = float(((observed - expected)[keep] ** 2 / expected[keep]).sum())
    report.pvalue = float(scipy.stats.chi2.sf(statistic, int(keep.sum()) - 1))
    if report.pvalue <= significance:
        failures.append(f"samples do not follow the cdf (chi-square p = {report.pvalue:.3g} <= {significance})")
    if failures:
        raise AssertionError(str(report))
    return report


# ------------------------------------------------------------------------------------------ registry examples


def _expand(registry: Registry[Any], entry: Any, example: Mapping[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    """Every spec of ``entry`` from ``example``: each part (an option that is a spec of another
    registry) the example leaves out runs over every example of every entry of that registry."""
    spec = {registry.key: entry.name, **example}
    options = entry.options.model_validate(dict(example))
    parts = [(name, getattr(options, name)) for name in type(options).model_fields
             if isinstance(getattr(options, name), Spec) and name not in example]
    if not parts:
        return [(_label(spec), spec)]
    by_key = {}
    for name, value in parts:
        owner = next(r for r in registries().values() if value.entry.name in r and r.entry(value.entry.name) is value.entry)
        by_key[name] = [{owner.key: part.name, **part_example} for part in owner for part_example in part.examples]
    specs = []
    for choice in itertools.product(*by_key.values()):
        full = dict(spec, **dict(zip(by_key, choice)))
        specs.append((_label(full), full))
    return specs


def _label(spec: Mapping[str, Any]) -> str:
    def text(value):
        if isinstance(value, Mapping):
            inner = ",".join(f"{k}={text(v)}" for k, v in value.items() if k != "type")
            return str(value.get("type")) + (f"({inner})" if inner else "")
        return str(value)
    return text(spec)


def direction_technique_examples(registry: Registry[Any] = TECHNIQUES) -> list[tuple[str, dict[str, Any]]]:
    """``(label, spec)`` for every example of every entry of ``registry`` (parts expanded: a ``light``
    technique for every light selection example x point sampler example)."""
    return [item for entry in registry for example in entry.examples for item in _expand(registry, entry, example)]


def technique_1d_examples(registry: Registry[Any] = TECHNIQUES_1D) -> list[tuple[str, dict[str, Any]]]:
    """``(label, spec)`` for every example of every entry of ``registry``."""
    return [(_label({registry.key: entry.name, **example}), {registry.key: entry.name, **example})
            for entry in registry for example in entry.examples]
