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

import dataclasses
import threading
from dataclasses import dataclass

import numpy as np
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


def tensor_key(tensor: Tensor) -> tuple:
    """What identifies a tensor's values for a cache that also keeps the tensor itself (so that its storage is
    not reused while cached): storage address, version counter (bumped by every in-place change), shape,
    strides, dtype."""
    return (tensor.data_ptr(), tensor._version, tuple(tensor.shape), tuple(tensor.stride()), tensor.dtype)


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
    lights:     L parallelogram lights (QuadLights; a TriangleLights gets :func:`intersect_triangle_lights`).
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
    if isinstance(lights, TriangleLights):  # the dense triangle test (few emitters; many: emitter_crossings)
        return intersect_triangle_lights(position, directions, lights)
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


# ---------------------------------------------------------------------------------------------
# Triangle emitters (emissive meshes): dense tests for few emitters, an embree query for many.
# ---------------------------------------------------------------------------------------------


class _EmitterQuery:
    """The embree scene (embreex, float32) of a :class:`TriangleLights`' triangles, each enlarged about
    its centroid by ``1 + 2 * TRIANGLE_QUERY_MARGIN`` (a superset of the directions the exact tests
    accept), and the vertex-neighbour table of the triangles. Built on first use, shared by the
    ``to`` copies of the lights; never pickled (rebuilt on first use)."""

    def __init__(self, vertices: Tensor | np.ndarray):
        self._source = vertices  # [L, 3, 3], converted when the scene is first built
        self._vertices_array = None
        self._lock = threading.Lock()
        self._scene = None
        self._neighbours = None

    @property
    def _vertices(self) -> np.ndarray:
        if self._vertices_array is None:
            source = self._source
            if isinstance(source, Tensor):
                source = source.detach().double().cpu().numpy()
            self._vertices_array = np.ascontiguousarray(source, dtype=np.float64)
        return self._vertices_array

    def __getstate__(self):
        return {"_vertices": self._vertices}

    def __setstate__(self, state):
        self.__init__(state["_vertices"])

    def scene(self):
        with self._lock:
            if self._scene is None:
                from embreex.mesh_construction import TriangleMesh
                from embreex.rtcore_scene import EmbreeScene

                centroid = self._vertices.mean(axis=1, keepdims=True)
                enlarged = centroid + (1 + 2 * TRIANGLE_QUERY_MARGIN) * (self._vertices - centroid)
                scene = EmbreeScene()
                TriangleMesh(scene, np.ascontiguousarray(enlarged, dtype=np.float32))
                self._scene = scene
            return self._scene

    def neighbours(self) -> Tensor:
        """[L, K] long: the triangles sharing a vertex (position) with each triangle, -1 padded."""
        with self._lock:
            if self._neighbours is None:
                self._neighbours = _vertex_neighbours(self._vertices)
            return self._neighbours


def _vertex_neighbours(vertices: np.ndarray) -> Tensor:
    """[L, K] long table of the other triangles sharing a vertex position with each triangle (-1 padded)."""
    count = vertices.shape[0]
    _, vertex_id = np.unique(vertices.reshape(-1, 3), axis=0, return_inverse=True)
    vertex_id = vertex_id.reshape(-1)
    owner = np.repeat(np.arange(count), 3)
    order = np.argsort(vertex_id, kind="stable")
    vertex_sorted, owner_sorted = vertex_id[order], owner[order]
    starts = np.searchsorted(vertex_sorted, np.arange(vertex_sorted.max() + 1 if count else 0))
    ends = np.searchsorted(vertex_sorted, np.arange(vertex_sorted.max() + 1 if count else 0), side="right")
    pairs = set()
    for start, end in zip(starts, ends):  # per shared vertex position (setup, not per sample)
        group = owner_sorted[start:end]
        if len(group) > 1:
            for a in group:
                for b in group:
                    if a != b:
                        pairs.add((int(a), int(b)))
    neighbours = [[] for _ in range(count)]
    for a, b in sorted(pairs):
        neighbours[a].append(b)
    width = max([len(n) for n in neighbours] + [0])
    table = torch.full((count, width), -1, dtype=torch.long)
    for a, row in enumerate(neighbours):
        if row:
            table[a, :len(row)] = torch.tensor(row, dtype=torch.long)
    return table


TRIANGLE_QUERY_MARGIN = 0.01
"""The emitter query's triangles are enlarged about their centroids by 1 + 2 x this (each barycentric
coordinate accepted down to about -0.0067): a superset of the edge band of the exact tests."""

CROSSING_ROUNDS = 8
"""Most emitter surfaces one query direction is followed through (each round re-traces the rays that hit,
from just beyond their last hit)."""


@dataclass(frozen=True)
class TriangleLights:
    """L one-sided diffuse triangle lights y = vertex0 + u*edge1 + v*edge2, u, v >= 0, u + v <= 1.

    vertex0, edge1, edge2: [L, 3]; radiance: [L, 3] RGB, emitted on the side of
    normal = normalize(edge1 x edge2) (counter-clockwise vertices seen from the lit side).
    The same interface as :class:`QuadLights` where the techniques need one (count, normal, area,
    power, select, to, :meth:`point_at`); which emitters a direction crosses comes from
    :func:`emitter_crossings` (an embree query over the emitters, memory per block independent of L).
    """

    vertex0: Tensor
    edge1: Tensor
    edge2: Tensor
    radiance: Tensor
    query: _EmitterQuery | None = dataclasses.field(default=None, compare=False, repr=False)

    def __post_init__(self):
        if self.query is None:
            object.__setattr__(self, "query", _EmitterQuery(self.vertices))

    @property
    def count(self) -> int:
        return self.vertex0.shape[0]

    @property
    def vertices(self) -> Tensor:
        """[L, 3, 3] the three vertices of each triangle."""
        return torch.stack([self.vertex0, self.vertex0 + self.edge1, self.vertex0 + self.edge2], dim=1)

    @property
    def normal(self) -> Tensor:
        """[L, 3] unit emitting normal."""
        return torch.nn.functional.normalize(torch.linalg.cross(self.edge1, self.edge2), dim=-1)

    @property
    def area(self) -> Tensor:
        """[L] surface area."""
        return 0.5 * torch.linalg.cross(self.edge1, self.edge2).norm(dim=-1)

    @property
    def power(self) -> Tensor:
        """[L] emitted power pi * area * mean(radiance)."""
        return torch.pi * self.area * self.radiance.mean(dim=-1)

    # the parallelogram spanned by a triangle's edges (the dense ray test works on it, then u + v <= 1)
    @property
    def corner(self) -> Tensor:
        return self.vertex0

    @property
    def edge_u(self) -> Tensor:
        return self.edge1

    @property
    def edge_v(self) -> Tensor:
        return self.edge2

    def point_at(self, uv: Tensor) -> Tensor:
        """Points [..., L, 3] uniform on the triangles for uniforms uv [..., L, 2] in [0, 1)^2
        (y = v0 + sqrt(u0) ((1 - u1) e1 + u1 e2): uniform in area)."""
        root = uv[..., 0:1].sqrt()
        return self.vertex0 + root * ((1 - uv[..., 1:2]) * self.edge1 + uv[..., 1:2] * self.edge2)

    def select(self, indices) -> "TriangleLights":
        """Sub-set of the lights (index tensor, list or slice)."""
        return TriangleLights(*(t[indices] for t in (self.vertex0, self.edge1, self.edge2, self.radiance)))

    def to(self, dtype: torch.dtype) -> "TriangleLights":
        return TriangleLights(*(t.to(dtype) for t in (self.vertex0, self.edge1, self.edge2, self.radiance)),
                              query=self.query)


def _quad_point_at(lights: QuadLights, uv: Tensor) -> Tensor:
    return lights.corner + uv[..., 0:1] * lights.edge_u + uv[..., 1:2] * lights.edge_v


QuadLights.point_at = _quad_point_at  # type: ignore[attr-defined]
QuadLights.point_at.__doc__ = """Points [..., L, 3] uniform on the parallelograms for uniforms uv [..., L, 2]."""

Emitters = QuadLights | TriangleLights
"""The two kinds of emitter sets the light techniques sample."""


def intersect_triangle_lights(position: Tensor, directions: Tensor, lights: TriangleLights) -> LightHits:
    """Dense front-side ray/triangle test of every ray with every triangle ([P, S, L] fields, as
    :func:`intersect_lights`: the parallelogram test on (vertex0, edge1, edge2), then u + v <= 1 within
    the same edge band). For few emitters (tests, the contract checks); the techniques use
    :func:`emitter_crossings`."""
    quads = QuadLights(lights.vertex0, lights.edge1, lights.edge2, lights.radiance)
    hits = intersect_lights(position, directions, quads)
    reach = ((lights.vertex0[None] - position[:, None]).norm(dim=-1) + lights.edge1.norm(dim=-1)
             + lights.edge2.norm(dim=-1))[:, None, :]
    third = (lights.edge2 - lights.edge1).norm(dim=-1)
    tolerance = parallelogram_tolerance(reach, torch.minimum(lights.edge1.norm(dim=-1), third))
    hit = hits.hit & (hits.u + hits.v <= 1 + tolerance)
    return LightHits(hit, None, None, hits.u, hits.v, _raw=hits._raw)  # noqa: SLF001 (same module)


def in_front_of_emitters(position: Tensor, lights: Emitters) -> Tensor:
    """[P, L] bool: the point lies strictly on the emitting side of each emitter's plane."""
    return in_front_of_lights(position, lights)


@dataclass(frozen=True)
class EmitterCrossings:
    """The emitters a batch of directions crosses on their emitting side (all [P, S, H], H small).

    emitter:   long, the emitter of crossing h, -1 for an empty slot (each emitter at most once per ray);
    distance:  distance x -> y along the unit direction (1 in empty slots);
    cos_light: |cos theta_l| at y (1 in empty slots).
    """

    emitter: Tensor
    distance: Tensor
    cos_light: Tensor

    @property
    def hit(self) -> Tensor:
        return self.emitter >= 0

    def gather(self, table: Tensor) -> Tensor:
        """[P, S, H] entries of a per-point table [P, L] at the crossed emitters (0 in empty slots)."""
        points, samples, slots = self.emitter.shape
        index = self.emitter.clamp(min=0).reshape(points, samples * slots)
        values = torch.gather(table, 1, index).reshape(points, samples, slots)
        return torch.where(self.hit, values, torch.zeros((), dtype=values.dtype))


def _query_candidates(position: Tensor, directions: Tensor, lights: TriangleLights) -> Tensor:
    """[P, S, C] long candidate emitters (-1 padded, no duplicates) of each ray: the enlarged triangles
    the ray crosses (embree, float32, re-traced from just beyond each hit, :data:`CROSSING_ROUNDS` at
    most) and their vertex neighbours (a ray near a shared edge may report either side)."""
    points, samples, _ = directions.shape
    query = lights.query
    scene = query.scene()
    origin64 = position.detach().double()[:, None, :].expand(points, samples, 3).reshape(-1, 3).numpy()
    direction64 = directions.detach().double().reshape(-1, 3).numpy()
    rays = origin64.shape[0]
    scale = float(np.abs(origin64).max()) if rays else 1.0
    found = []
    active = np.arange(rays)
    travelled = np.zeros(rays)
    for _ in range(CROSSING_ROUNDS):
        if active.size == 0:
            break
        origins = origin64[active] + travelled[active, None] * direction64[active]
        result = scene.run(np.ascontiguousarray(origins, dtype=np.float32),
                           np.ascontiguousarray(direction64[active], dtype=np.float32), output=1)
        primitive = np.asarray(result["primID"]).astype(np.int64)
        distance = np.asarray(result["tfar"], dtype=np.float64)
        hit = primitive >= 0
        row = np.full(rays, -1, dtype=np.int64)
        row[active[hit]] = primitive[hit]
        found.append(row)
        # offset the next origin past this surface: relative to the distance and the scene's scale
        step = distance[hit] + 1e-5 * (distance[hit] + 1e-3 * max(scale, 1.0))
        travelled[active[hit]] += step
        active = active[hit]
    if not found:
        return torch.full((points, samples, 0), -1, dtype=torch.long)
    direct = torch.from_numpy(np.stack(found, axis=1))  # [R, rounds]
    neighbours = query.neighbours()
    if neighbours.shape[1]:
        padded = torch.cat([neighbours, torch.full((1, neighbours.shape[1]), -1, dtype=torch.long)])
        around = padded[torch.where(direct >= 0, direct, torch.full_like(direct, lights.count))]  # [R, rounds, K]
        candidates = torch.cat([direct, around.reshape(rays, -1)], dim=1)
    else:
        candidates = direct
    candidates, _ = torch.sort(candidates, dim=1)
    duplicate = torch.zeros_like(candidates, dtype=torch.bool)
    duplicate[:, 1:] = candidates[:, 1:] == candidates[:, :-1]
    candidates = torch.where(duplicate, torch.full_like(candidates, -1), candidates)
    candidates, _ = torch.sort(candidates, dim=1, descending=True)
    width = max(int((candidates >= 0).sum(1).max()) if rays else 0, 1)
    return candidates[:, :width].reshape(points, samples, width)


def emitter_crossings(position: Tensor, directions: Tensor, lights: TriangleLights) -> EmitterCrossings:
    """Which triangle emitters each ray x + t w (t > 0) crosses on their emitting side, without touching
    every emitter: candidates from an embree query (:func:`_query_candidates`), then the exact
    front-side ray/triangle test in the directions' dtype, with the edge band of
    :func:`intersect_lights` (so a light sample always crosses its own triangle).

    position [P, 3]; directions [P, S, 3] unit. Returns :class:`EmitterCrossings` ([P, S, H]).
    Memory: O(P S C) with C the candidates of the busiest ray (crossed triangles and their vertex
    neighbours), independent of L; the result keeps H = the most crossings of any ray (usually 1).
    """
    if position.ndim != 2 or position.shape[-1] != 3:
        raise ValueError(f"position must be [P, 3], got {tuple(position.shape)}")
    if directions.ndim != 3 or directions.shape[-1] != 3 or directions.shape[0] != position.shape[0]:
        raise ValueError(f"directions must be [P, S, 3] with P = {position.shape[0]}, got {tuple(directions.shape)}")
    dtype = directions.dtype
    candidate = _query_candidates(position, directions, lights)  # [P, S, C]
    valid = candidate >= 0
    index = candidate.clamp(min=0)
    corner, edge1, edge2 = (t.to(dtype)[index] for t in (lights.vertex0, lights.edge1, lights.edge2))  # [P,S,C,3]
    cross = torch.linalg.cross(edge1, edge2)
    cross_sq = (cross * cross).sum(-1)
    origin = position.to(dtype)[:, None, None, :]
    offset = corner - origin
    w = directions[:, :, None, :]
    denominator = (w * cross).sum(-1)
    front = denominator < 0
    distance = (offset * cross).sum(-1) / torch.where(front, denominator, -torch.ones_like(denominator))
    relative = distance[..., None] * w - offset
    u = (relative * torch.linalg.cross(edge2, cross)).sum(-1) / cross_sq
    v = (relative * torch.linalg.cross(cross, edge1)).sum(-1) / cross_sq
    length1, length2 = edge1.norm(dim=-1), edge2.norm(dim=-1)
    reach = offset.norm(dim=-1) + length1 + length2
    tolerance = parallelogram_tolerance(reach, torch.minimum(torch.minimum(length1, length2),
                                                             (edge2 - edge1).norm(dim=-1)))
    hit = valid & front & (distance > 0) & torch.isfinite(distance) & (u >= -tolerance) & (v >= -tolerance) \
        & (u + v <= 1 + tolerance)
    one = torch.ones((), dtype=dtype)
    cos_light = -denominator / cross_sq.sqrt()
    # keep the crossed emitters only: hits first, trimmed to the most crossings of any ray (usually 1)
    order = torch.argsort((~hit).to(torch.int8), dim=-1, stable=True)
    width = max(int(hit.sum(-1).max()) if hit.numel() else 0, 1)
    order = order[..., :width]
    hit = torch.gather(hit, -1, order)
    return EmitterCrossings(torch.where(hit, torch.gather(candidate, -1, order), torch.full_like(order, -1)),
                            torch.where(hit, torch.gather(distance, -1, order), one),
                            torch.where(hit, torch.gather(cos_light, -1, order), one))
