"""Geometric inputs that sampling techniques read: shading points and quad lights.

Scenes produce these; techniques (Sec. 8) only sample directions and evaluate pdfs from them;
estimators never see them. Everything is a plain torch tensor (float32 or float64), batched
over the leading dimension, so one technique call serves a whole chunk of pixels.

The common measure of the direct-illumination integrands in mislab is **solid angle at the
shading point** (steradians). It is the one measure in which light samples, BSDF samples and BSDF
samples that miss every light all live; an area density on a light converts as
``p_solid_angle = p_area * distance**2 / |cos(theta_light)|``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass(frozen=True)
class ShadingPoints:
    """A batch of P shading points (one per pixel).

    position: [P, 3] world position.
    normal:   [P, 3] unit geometric normal, facing the viewer.
    wo:       [P, 3] unit direction towards the viewer (camera).
    albedo:   [P, 3] diffuse/specular reflectance in [0, 1] (RGB).
    exponent: [P]    Phong exponent of the glossy lobe; 0 means a Lambertian surface.
    """

    position: Tensor
    normal: Tensor
    wo: Tensor
    albedo: Tensor
    exponent: Tensor

    @property
    def count(self) -> int:
        return self.position.shape[0]

    def index(self, selection: Tensor | slice) -> "ShadingPoints":
        """Sub-batch of the points (selection: index tensor, boolean mask or slice)."""
        return ShadingPoints(
            self.position[selection],
            self.normal[selection],
            self.wo[selection],
            self.albedo[selection],
            self.exponent[selection],
        )


@dataclass(frozen=True)
class QuadLights:
    """L one-sided diffuse parallelogram lights y = corner + u*edge_u + v*edge_v, (u, v) in [0,1]^2.

    corner, edge_u, edge_v: [L, 3] world-space corner and edges.
    radiance: [L, 3] emitted RGB radiance, emitted on the side of normal = normalize(edge_u x edge_v).
    """

    corner: Tensor
    edge_u: Tensor
    edge_v: Tensor
    radiance: Tensor

    @property
    def count(self) -> int:
        return self.corner.shape[0]

    @property
    def normal(self) -> Tensor:
        """[L, 3] unit emitting normal."""
        return torch.nn.functional.normalize(torch.linalg.cross(self.edge_u, self.edge_v), dim=-1)

    @property
    def area(self) -> Tensor:
        """[L] surface area."""
        return torch.linalg.cross(self.edge_u, self.edge_v).norm(dim=-1)

    @property
    def power(self) -> Tensor:
        """[L] emitted power pi * area * mean(radiance) (luminance-free RGB mean)."""
        return torch.pi * self.area * self.radiance.mean(dim=-1)

    def select(self, indices: Tensor | list[int] | slice) -> "QuadLights":
        """Sub-set of the lights (index tensor, list or slice)."""
        return QuadLights(*(t[indices] for t in (self.corner, self.edge_u, self.edge_v, self.radiance)))

    def to(self, dtype: torch.dtype) -> "QuadLights":
        return QuadLights(*(t.to(dtype) for t in (self.corner, self.edge_u, self.edge_v, self.radiance)))


# ---------------------------------------------------------------------------------------------
# Shared geometric helpers of the direct-illumination techniques (owned by the techniques code).
# ---------------------------------------------------------------------------------------------


def safe_normalize(vectors: Tensor, fallback: Tensor) -> Tensor:
    """Unit vectors ``vectors / |vectors|`` ([..., 3]); where ``|vectors|`` is 0 or not finite, ``fallback``.

    ``fallback`` ([..., 3], broadcastable, unit) keeps every returned direction a unit vector, so a
    degenerate input (a shading point lying on a light) never produces NaN.
    """
    length = vectors.norm(dim=-1, keepdim=True)
    good = (length > torch.finfo(vectors.dtype).tiny) & torch.isfinite(length)
    safe_length = torch.where(good, length, torch.ones_like(length))
    return torch.where(good, vectors / safe_length, fallback.expand_as(vectors))


def orthonormal_basis(axis: Tensor) -> tuple[Tensor, Tensor]:
    """Two unit tangents (t, b) with (t, b, axis) right-handed orthonormal, for unit ``axis`` [..., 3].

    Branch-free construction of Duff et al. 2017 ("Building an orthonormal basis, revisited").
    """
    x, y, z = axis.unbind(-1)
    sign = torch.where(z >= 0, torch.ones_like(z), -torch.ones_like(z))
    a = -1.0 / (sign + z)
    b = x * y * a
    tangent = torch.stack([1.0 + sign * x * x * a, sign * b, -sign * x], dim=-1)
    bitangent = torch.stack([b, sign + y * y * a, -y], dim=-1)
    return tangent, bitangent


class LightHits:
    """Where the rays ``x + t w`` (t > 0) hit the EMITTING side of each light (all [P, S, L]).

    hit:       bool, the ray hits light l from the side its normal points to (w . n_l < 0).
    distance:  t, the distance x -> y_l (the directions are unit); 1 where ``hit`` is False.
    cos_light: |cos theta_l| = -w . n_l at the hit point; 1 where ``hit`` is False.
    u, v:      parallelogram coordinates of the hit point y = corner + u edge_u + v edge_v
               (meaningful only where ``hit``).
    The placeholder values 1 keep every density formula finite where there is no hit.

    ``LightHits(hit, distance, cos_light, u, v)`` as before; :func:`intersect_lights` fills
    ``distance`` and ``cos_light`` lazily on first access (the Spherical pdf needs only ``hit``: two
    [P, S, L] blends saved). Treat as read-only.
    """

    __slots__ = ("hit", "u", "v", "_distance", "_cos_light", "_raw")

    def __init__(self, hit: Tensor, distance: Tensor | None, cos_light: Tensor | None, u: Tensor, v: Tensor,
                 _raw: tuple | None = None):
        self.hit, self.u, self.v = hit, u, v
        self._distance, self._cos_light, self._raw = distance, cos_light, _raw

    def _placeholder_weights(self) -> tuple[Tensor, Tensor]:
        hit_weight = self.hit.to(self._raw[0].dtype)
        return hit_weight, 1 - hit_weight

    @property
    def distance(self) -> Tensor:
        if self._distance is None:
            # placeholder 1 where not hit, by multiply-add (torch.where on [P, S, L] measured ~7x slower);
            # finite for finite inputs (safe denominator)
            hit_weight, miss_weight = self._placeholder_weights()
            self._distance = torch.addcmul(miss_weight, self._raw[0], hit_weight)
        return self._distance

    @property
    def cos_light(self) -> Tensor:
        if self._cos_light is None:
            hit_weight, miss_weight = self._placeholder_weights()
            denom, inverse_area = self._raw[1], self._raw[2]
            self._cos_light = torch.addcmul(miss_weight, denom * (-inverse_area), hit_weight)
        return self._cos_light


EDGE_TOLERANCE = 16.0
"""Half-width of the tolerance band of the parallelogram tests, in units of the dtype's machine epsilon
times the ray length (see :func:`parallelogram_tolerance`)."""


def parallelogram_tolerance(distance: Tensor, edge_length: Tensor) -> Tensor:
    """Tolerance on (u, v) of a ray/parallelogram hit: ``EDGE_TOLERANCE * eps * distance / edge_length``.

    A light sample aims at a point y of the light, but in float32 the direction w = normalize(y - x) is
    rounded, so the ray x + t w reaches the light plane up to ~ a few eps * |y - x| away from y. The pdfs
    accept hits within that band around the light's edges (u, v in [-tol, 1 + tol]); the band has a
    relative area ~ 1e-5 (float32) / 1e-14 (float64) of the light for lights seen from 10x their size,
    and it keeps a sample drawn on the light from getting pdf 0 for its own technique. distance [...],
    edge_length broadcastable; returns [...] in (u, v) units.
    """
    return (EDGE_TOLERANCE * torch.finfo(distance.dtype).eps) * distance / edge_length


def _light_frames(lights: QuadLights) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Per-light constants of the ray test: matrix [3, 3L] = (e_u x e_v | grad_u | grad_v) columns,
    cross_sq [L], edge lengths |e_u| [L], |e_v| [L]."""
    cross = torch.linalg.cross(lights.edge_u, lights.edge_v)  # [L, 3], |cross| = area
    cross_sq = (cross * cross).sum(-1)  # [L]
    grad_u = torch.linalg.cross(lights.edge_v, cross) / cross_sq[:, None]  # u = (y - corner) . grad_u
    grad_v = torch.linalg.cross(cross, lights.edge_u) / cross_sq[:, None]
    matrix = torch.cat([cross, grad_u, grad_v], dim=0).T.contiguous()  # [3, 3L]
    return matrix, cross_sq, lights.edge_u.norm(dim=-1), lights.edge_v.norm(dim=-1)


def intersect_lights(position: Tensor, directions: Tensor, lights: QuadLights) -> LightHits:
    """Analytic ray/parallelogram intersection of every ray with every light.

    position:   [P, 3] ray origins (shading points).
    directions: [P, S, 3] unit ray directions.
    lights:     L parallelogram lights.
    Returns :class:`LightHits` with [P, S, L] fields. Only front-side hits count (one-sided emitters).
    The (u, v) test accepts a band of :func:`parallelogram_tolerance` around the light's edges, taken
    at the farthest point of the light (|corner - x| + |e_u| + |e_v|), so float32 light samples aimed
    at the light hit it.
    Cost: one matmul [P*S, 3] x [3, 3L] for the dot products, then [P, S, L] element-wise work; no
    [P, S, L, 3] temporaries. The direct-illumination assembly computes this once per sample set
    and passes it to every light technique (``pdf(..., hits=)``).
    """
    if position.ndim != 2 or position.shape[-1] != 3:
        raise ValueError(f"position must be [P, 3], got {tuple(position.shape)}")
    if directions.ndim != 3 or directions.shape[-1] != 3 or directions.shape[0] != position.shape[0]:
        raise ValueError(f"directions must be [P, S, 3] with P = {position.shape[0]}, got {tuple(directions.shape)}")
    light_count = lights.count
    matrix, cross_sq, length_u, length_v = _light_frames(lights)
    offset = lights.corner[None, :, :] - position[:, None, :]  # [P, L, 3] corner - x
    projected = torch.bmm(offset, matrix[None].expand(offset.shape[0], 3, 3 * light_count))  # [P, L, 3L]
    index = torch.arange(light_count)
    numer = projected[:, index, index][:, None, :]  # [P, 1, L] (corner - x) . cross
    offset_u = projected[:, index, light_count + index][:, None, :]  # (corner - x) . grad_u
    offset_v = projected[:, index, 2 * light_count + index][:, None, :]
    # w . cross, w . grad_u, w . grad_v as views of ONE matmul [P, S, 3] x [3, 3L] (measured ~25% faster
    # than three matmuls into contiguous [P, S, L]: small-K matmuls are slow per call)
    denom, direction_u, direction_v = torch.matmul(directions, matrix).split(light_count, dim=-1)
    front = denom < 0
    # t > 0 <=> (corner - x) . cross < 0 on front hits: a [P, 1, L] test instead of a [P, S, L] one
    front_ahead = front & (numer < 0)
    distance = numer / torch.where(front, denom, -torch.ones_like(denom))
    # (y - corner) = t w - (corner - x)
    u = torch.addcmul(-offset_u, distance, direction_u)
    v = torch.addcmul(-offset_v, distance, direction_v)
    # edge band: parallelogram_tolerance at the largest distance of a hit, |corner - x| + |e_u| + |e_v|
    # (a [P, 1, L] bound, so the band costs no extra [P, S, L] work)
    reach = (offset.norm(dim=-1) + length_u + length_v)[:, None, :]
    tol_u, tol_v = parallelogram_tolerance(reach, length_u), parallelogram_tolerance(reach, length_v)
    # (a non-finite t gives a non-finite u or v, which fails the range tests)
    hit = front_ahead & (u >= -tol_u) & (u <= 1 + tol_u) & (v >= -tol_v) & (v <= 1 + tol_v)
    # distance and cos_light (placeholders 1 where not hit) are filled on first access
    return LightHits(hit, None, None, u, v, _raw=(distance, denom, 1 / cross_sq.sqrt()))


def intersect_parallelogram(
    position: Tensor, directions: Tensor, corner: Tensor, edge_u: Tensor, edge_v: Tensor
) -> tuple[Tensor, Tensor, Tensor]:
    """Front-side hit of rays with ONE parallelogram per ray, all arguments broadcast together.

    position, directions (unit), corner, edge_u, edge_v: [..., 3] (broadcastable).
    Returns (hit [...] bool, distance [...], cos_light [...]); distance and cos_light are 1 where not hit.
    The (u, v) test has the same edge tolerance as :func:`intersect_lights`.
    """
    cross = torch.linalg.cross(*torch.broadcast_tensors(edge_u, edge_v))
    cross_sq = (cross * cross).sum(-1)
    offset = corner - position
    denom = (directions * cross).sum(-1)
    front = denom < 0
    safe_denom = torch.where(front, denom, -torch.ones_like(denom))
    distance = (offset * cross).sum(-1) / safe_denom
    relative = distance[..., None] * directions - offset
    grad_u = torch.linalg.cross(*torch.broadcast_tensors(edge_v, cross))
    grad_v = torch.linalg.cross(*torch.broadcast_tensors(cross, edge_u))
    u = (relative * grad_u).sum(-1) / cross_sq
    v = (relative * grad_v).sum(-1) / cross_sq
    tol_u = parallelogram_tolerance(distance, edge_u.norm(dim=-1))
    tol_v = parallelogram_tolerance(distance, edge_v.norm(dim=-1))
    hit = front & (distance > 0) & (u >= -tol_u) & (u <= 1 + tol_u) & (v >= -tol_v) & (v <= 1 + tol_v) \
        & torch.isfinite(distance)
    one = torch.ones_like(distance)
    cos_light = torch.where(hit, -denom / cross_sq.sqrt(), one)
    return hit, torch.where(hit, distance, one), cos_light


def in_front_of_lights(position: Tensor, lights: QuadLights) -> Tensor:
    """[P, L] bool: the point lies strictly on the emitting side of light l's plane (it can receive light)."""
    cross = torch.linalg.cross(lights.edge_u, lights.edge_v)
    return ((position[:, None, :] - lights.corner[None]) * cross[None]).sum(-1) > 0
