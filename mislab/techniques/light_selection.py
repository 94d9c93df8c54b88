"""Light selection (paper Sec. 8.2, 8.3) and the composite light-sampling techniques.

A light selection gives per shading point the probabilities ``[P, L]`` of choosing each light:

* :class:`UniformSelection` -- 1 / L (the defensive *Uniform* technique).
* :class:`PowerSelection` -- proportional to :attr:`QuadLights.power` (0 for all lights if all powers
  are 0: the technique then cannot sample anywhere).
* :class:`GridLightSelection` -- a per-cell table ``[cells, L]`` on a regular grid over the scene
  bounds, looked up by the shading point's cell (:meth:`GridLightSelection.cell_index`). Built by
  :func:`trained_selection` (*Trained*, pbrt-v3's SpatialLightDistribution: see
  :func:`train_light_table`) and :func:`nomax_selection` (*NoMax*, Sec. 8.3: Trained with the cell's
  strongest light at probability 0, renormalized). The design module may build its own tables.

The composite techniques (:class:`LightTechnique`, :class:`SingleLightTechnique`) implement the
:class:`~mislab.techniques.DirectionTechnique` protocol: ``sample(points, count, generator) ->
[P, count, 3]`` unit directions and ``pdf(points, directions [P, S, 3]) -> [P, S]`` in SOLID ANGLE
at the shading point, evaluated at ANY direction as

    pdf(w) = sum_l P_eff(l | x) p_l(w),   p_l(w) = p_area,l(y_l) dist_l^2 / |cos theta_l|,

summed over every light whose FRONT is hit by the ray x + t w (exact where lights overlap in
direction; 0 where no light is hit). ``P_eff`` is the selection restricted to the lights the point
sampler can sample from x (x in front of the light; for Parallel a non-empty clipped projection)
and renormalized: lights that cannot contribute are never chosen, so wherever at least one light is
samplable the pdf integrates to one. Where none is (all selection probabilities 0, or every light
behind x / below the horizon), ``sample`` returns the shading normal and ``pdf`` is 0 for every
direction at that point; the integrand assembly treats such samples as f = 0 and the estimators give
samples whose pdfs are all 0 zero contribution.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from pydantic import Field
from torch import Tensor

from mislab.config import ConfigError
from mislab.techniques.geometry import LightHits, QuadLights, ShadingPoints, tensor_key
from mislab.techniques.kernel_forms import KernelForm
from mislab.techniques.light_points import LightPointSampler, make_point_sampler
from mislab.techniques.protocols import LightMixtureTechnique, check_points_directions, mixture_pdf
from mislab.techniques.table_cache import train_or_load_table
from mislab.techniques.registry import (
    LIGHT_SELECTIONS,
    POINT_SAMPLERS,
    TECHNIQUES,
    BuildContext,
    DirectionTechniqueEntry,
    GridResolution,
    LightSelectionEntry,
    TechniqueOptions,
    spec_path,
)

__all__ = [
    "LightSelection",
    "UniformSelection",
    "PowerSelection",
    "GridLightSelection",
    "grid_resolution",
    "train_light_table",
    "nomax_table",
    "trained_selection",
    "nomax_selection",
    "choose_lights",
    "LightTechnique",
    "SingleLightTechnique",
]


class LightSelection:
    """Base: ``probabilities(points) -> [P, L]`` selection probabilities (rows sum to 1, or are all 0)."""

    name: str = "abstract"
    light_count: int

    def probabilities(self, points: ShadingPoints) -> Tensor:  # pragma: no cover
        raise NotImplementedError



def constant_kernel_grid(row: Tensor, dtype: torch.dtype) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A selection that is the same ``row`` [L] at every point, as a grid of ONE cell for the compiled
    render path's own look-up (``GridLightSelection.kernel_grid``'s format: bounds [2, 3] (zero: every
    point is in cell 0), resolution (1, 1, 1), table [1, L] of the values in ``dtype``, float64): the
    kernel then reads the row itself and no [P, L] tensor is built per pixel block."""
    return (np.zeros((2, 3)), np.ones(3, dtype=np.int64),
            row.detach().to(dtype).double().numpy().reshape(1, -1).copy())


def cached_kernel_grid(owner, dtype: torch.dtype, key: tuple, build, tensors: tuple[Tensor, ...] = ()
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``build()``'s grid (a ``kernel_grid``), kept in ``owner`` per dtype while ``key`` (plain values: what the
    grid is made of) stays equal and ``tensors`` (the ones it is made from, if any) are the same objects with the
    same :func:`tensor_key`: later renders get the SAME arrays (read them only). The compiled path stacks the grid
    tables of a plan's techniques and keeps the stack while the tables are the same objects; a fresh one-row
    table of Uniform per render made it copy Trained's 32^3-cell table beside it every render (~0.45 ms of the
    calling thread before the blocks start, staircase-2, measured), and a new copy of that table itself cost
    ~1 ms per render."""
    cache = owner.__dict__.setdefault("_kernel_grids", {})
    key = (key, tuple(tensor_key(tensor) for tensor in tensors))
    cached = cache.get(dtype)  # (key, grid, the tensors themselves: their storage stays theirs while cached)
    if cached is not None and cached[0] == key and all(a is b for a, b in zip(cached[2], tensors)):
        return cached[1]
    grid = build()
    cache[dtype] = (key, grid, tensors)
    return grid


class UniformSelection(LightSelection):
    """*Uniform*: every light with probability 1 / L."""

    name = "uniform"

    def __init__(self, light_count: int):
        if int(light_count) < 1:
            raise ValueError(f"light_count must be >= 1, got {light_count}")
        self.light_count = int(light_count)

    def probabilities(self, points: ShadingPoints) -> Tensor:
        """[P, L] all equal to 1 / L."""
        dtype = points.position.dtype
        return torch.full((points.count, self.light_count), 1.0 / self.light_count, dtype=dtype)

    def kernel_grid(self, dtype: torch.dtype) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """:meth:`probabilities` as a one-cell grid (:func:`constant_kernel_grid`); None for a subclass."""
        if type(self) is not UniformSelection:
            return None
        return cached_kernel_grid(self, dtype, (self.light_count,), lambda: constant_kernel_grid(
            torch.full((self.light_count,), 1.0 / self.light_count, dtype=dtype), dtype))


class PowerSelection(LightSelection):
    """*Power*: probability proportional to the emitted power pi * area * mean(radiance)."""

    name = "power"

    def __init__(self, lights: QuadLights):
        power = lights.power.clamp(min=0)
        if not bool(torch.isfinite(power).all()):
            raise ValueError("lights: power must be finite for power selection")
        total = power.sum()
        self.light_count = lights.count
        self.table = power / total if float(total) > 0 else torch.zeros_like(power)

    def probabilities(self, points: ShadingPoints) -> Tensor:
        """[P, L] the same power-proportional row at every point (all 0 if every power is 0)."""
        return self.table.to(points.position.dtype)[None].expand(points.count, -1)

    def kernel_grid(self, dtype: torch.dtype) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """:meth:`probabilities` as a one-cell grid (:func:`constant_kernel_grid`); None for a subclass."""
        if type(self) is not PowerSelection:
            return None
        table = self.table
        return cached_kernel_grid(self, dtype, (), lambda: constant_kernel_grid(table, dtype), tensors=(table,))


def grid_resolution(resolution: int | Sequence[int]) -> tuple[int, int, int]:
    """Validated grid resolution: an int r -> (r, r, r), or three ints >= 1 (ValueError otherwise)."""
    if isinstance(resolution, int):
        resolution = (resolution,) * 3
    resolution = tuple(int(r) for r in resolution)
    if len(resolution) != 3 or min(resolution) < 1:
        raise ValueError(f"grid resolution must be an int >= 1 or three ints >= 1, got {resolution}")
    return resolution  # type: ignore[return-value]


_resolution = grid_resolution  # (older private name, kept for callers)


def _check_bounds(bounds: Tensor) -> Tensor:
    bounds = torch.as_tensor(bounds)
    if bounds.shape != (2, 3):
        raise ValueError(f"bounds must be [2, 3] (min corner, max corner), got {tuple(bounds.shape)}")
    if not bool(torch.isfinite(bounds).all()) or not bool((bounds[1] >= bounds[0]).all()):
        raise ValueError(f"bounds must be finite with max >= min on every axis, got {bounds.tolist()}")
    return bounds


class GridLightSelection(LightSelection):
    """Per-cell light selection on a regular grid over ``bounds``.

    bounds:     [2, 3] scene box (min corner, max corner).
    resolution: cells per axis (int or 3 ints); cells = rx * ry * rz, row-major index
                ``(ix * ry + iy) * rz + iz``.
    table:      [cells, L] selection probabilities per cell (rows sum to 1 or are all 0).
    Points outside the box use the nearest cell (coordinates clamped). An axis of zero extent has
    all points in its cell 0.
    """

    def __init__(self, bounds: Tensor, resolution: int | Sequence[int], table: Tensor, name: str = "grid"):
        self.bounds = _check_bounds(bounds)
        self.resolution = _resolution(resolution)
        cells = math.prod(self.resolution)
        if table.ndim != 2 or table.shape[0] != cells:
            raise ValueError(f"table must be [cells = {cells}, L], got {tuple(table.shape)}")
        if not bool(torch.isfinite(table).all()) or bool((table < 0).any()):
            raise ValueError("table must be finite and >= 0")
        self.table = table
        self.light_count = table.shape[1]
        self.name = name

    @property
    def cell_count(self) -> int:
        return math.prod(self.resolution)

    def cell_index(self, positions: Tensor) -> Tensor:
        """[P] long cell index of world positions [P, 3]."""
        bounds = self.bounds.to(positions.dtype)
        extent = bounds[1] - bounds[0]
        resolution = torch.tensor(self.resolution, dtype=positions.dtype)
        safe_extent = torch.where(extent > 0, extent, torch.ones_like(extent))
        scaled = (positions - bounds[0]) / safe_extent * resolution
        scaled = torch.where(extent > 0, scaled, torch.zeros_like(scaled))
        cell = torch.floor(scaled).to(torch.long)
        cell = torch.minimum(cell.clamp(min=0), torch.tensor(self.resolution) - 1)
        return (cell[:, 0] * self.resolution[1] + cell[:, 1]) * self.resolution[2] + cell[:, 2]

    def cell_centers(self, dtype: torch.dtype = torch.float64) -> Tensor:
        """[cells, 3] world-space cell centres (in cell-index order)."""
        return self._cell_lows(dtype) + 0.5 * self._cell_size(dtype)

    def _cell_size(self, dtype: torch.dtype) -> Tensor:
        bounds = self.bounds.to(dtype)
        return (bounds[1] - bounds[0]) / torch.tensor(self.resolution, dtype=dtype)

    def _cell_lows(self, dtype: torch.dtype) -> Tensor:
        grids = torch.meshgrid(*(torch.arange(r, dtype=dtype) for r in self.resolution), indexing="ij")
        index = torch.stack(grids, dim=-1).reshape(-1, 3)
        return self.bounds.to(dtype)[0] + index * self._cell_size(dtype)

    def probabilities(self, points: ShadingPoints) -> Tensor:
        """[P, L] the row of the point's cell."""
        return self.table.to(points.position.dtype)[self.cell_index(points.position)]

    def kernel_grid(self, dtype: torch.dtype) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(bounds [2, 3], resolution [3] int64, table [cells, L]) as float64 arrays of the values in
        ``dtype``, for the compiled render path's own cell look-up (:meth:`cell_index`'s arithmetic in
        ``dtype``); None for a subclass (it may change :meth:`probabilities`: torch code). The arrays are
        cached while ``table`` and ``bounds`` are the same, unchanged tensors, and shared: read them only."""
        if type(self) is not GridLightSelection:
            return None
        table, bounds, resolution = self.table, self.bounds, tuple(self.resolution)
        return cached_kernel_grid(self, dtype, resolution, lambda: (
            bounds.to(dtype).double().numpy().copy(), np.asarray(resolution, dtype=np.int64),
            table.detach().to(dtype).double().numpy().copy()), tensors=(table, bounds))


TRAINING_CHUNK_NUMBERS = 1 << 23
"""Largest temporary (numbers) of the Trained table's training: cells are processed in chunks of at most
this / (training_samples x L x 3) (cost O(cells x training_samples x L) either way)."""


def train_light_table(lights: QuadLights, bounds: Tensor, resolution: int | Sequence[int], training_samples: int,
                      generator: torch.Generator, floor: float = 1e-3, chunk_cells: int = 4096) -> Tensor:
    """*Trained* selection table [cells, L]: estimated UNOCCLUDED contribution of each light per cell.

    pbrt-v3 SpatialLightDistribution: in each cell, ``training_samples`` uniform random points x_j;
    for each x_j and each light one uniform random point y_j on the light; the contribution of light l
    is estimated as ``mean_j mean(Le_l) * area_l * max(0, cos theta_l) / |y_j - x_j|^2`` (irradiance-like:
    no visibility, no receiver normal, no BRDF). As in pbrt, each light's estimate is raised to at
    least ``floor * (mean contribution of the cell)`` so every light keeps a nonzero probability
    (a cell where every estimate is 0 becomes uniform); ``floor = 0`` disables this (such a cell's
    row is then all 0: the technique cannot sample there). Rows are normalized to sum 1.
    pbrt-v3 uses 128 (Halton) points per voxel; here ``training_samples`` i.i.d. uniform points.
    Deterministic given ``generator`` (computed in float64, returned in the lights' dtype, so float32
    and float64 lights get the same table). Work chunked over cells.
    """
    resolution = _resolution(resolution)
    if int(training_samples) < 1:
        raise ValueError(f"training_samples must be >= 1, got {training_samples}")
    if not (floor >= 0 and math.isfinite(floor)):
        raise ValueError(f"floor must be a finite number >= 0, got {floor}")
    grid = GridLightSelection(bounds, resolution, torch.zeros(math.prod(resolution), lights.count), name="trained")
    output_dtype = lights.corner.dtype
    lights = lights.to(torch.float64)  # train in float64: the same table for float32 and float64 lights
    dtype = torch.float64
    lows = grid._cell_lows(dtype)
    size = grid._cell_size(dtype)
    normal = lights.normal
    area = lights.area
    emitted = lights.radiance.mean(-1).clamp(min=0)
    tiny = torch.finfo(dtype).tiny
    rows = []
    # bounded temporaries [chunk, T, L, 3] for many emitters; unchanged chunks (and draws) for few
    chunk_cells = min(chunk_cells, max(1, TRAINING_CHUNK_NUMBERS // (int(training_samples) * lights.count * 3)))
    for start in range(0, lows.shape[0], chunk_cells):
        cell_lows = lows[start:start + chunk_cells]
        cells = cell_lows.shape[0]
        x = cell_lows[:, None] + torch.rand(cells, training_samples, 3, generator=generator, dtype=dtype) * size
        uv = torch.rand(cells, training_samples, lights.count, 2, generator=generator, dtype=dtype)
        y = lights.point_at(uv)  # [C, T, L, 3] uniform on each light (quad or triangle)
        offset = x[:, :, None] - y  # from light to receiver
        dist_sq = (offset * offset).sum(-1).clamp(min=tiny)
        cos_light = ((offset * normal).sum(-1) / dist_sq.sqrt()).clamp(min=0)
        rows.append((emitted * area * cos_light / dist_sq).mean(1))
    contribution = torch.cat(rows)  # [cells, L]
    if floor > 0:
        mean = contribution.mean(-1, keepdim=True)
        minimum = torch.where(mean > 0, floor * mean, torch.ones_like(mean))
        contribution = torch.maximum(contribution, minimum)
    total = contribution.sum(-1, keepdim=True)
    safe_total = torch.where(total > 0, total, torch.ones_like(total))
    table = torch.where(total > 0, contribution / safe_total, torch.zeros_like(contribution))
    return table.to(output_dtype)


def nomax_table(table: Tensor) -> Tensor:
    """*NoMax* (Sec. 8.3): each row with its largest entry set to 0 and renormalized; [cells, L].

    Ties: the first maximal light. A row whose only nonzero entry is the maximum (e.g. L = 1)
    becomes all 0 (the technique cannot sample in that cell).
    """
    strongest = table.argmax(-1, keepdim=True)
    zeroed = table.scatter(-1, strongest, torch.zeros_like(strongest, dtype=table.dtype))
    total = zeroed.sum(-1, keepdim=True)
    safe_total = torch.where(total > 0, total, torch.ones_like(total))
    return torch.where(total > 0, zeroed / safe_total, torch.zeros_like(zeroed))


def trained_selection(lights: QuadLights, bounds: Tensor, resolution: int | Sequence[int] = 8,
                      training_samples: int = 64, generator: torch.Generator | None = None,
                      floor: float = 1e-3) -> GridLightSelection:
    """*Trained* light selection (see :func:`train_light_table`); the table comes from the active
    trained-table cache when there is one (:mod:`mislab.techniques.table_cache`: same numbers)."""
    if generator is None:
        raise ValueError("generator is required to train the light selection (training is random)")
    table = train_or_load_table(train_light_table, lights, bounds, _resolution(resolution), training_samples,
                                generator, floor)
    return GridLightSelection(bounds, resolution, table, name="trained")


def nomax_selection(lights: QuadLights, bounds: Tensor, resolution: int | Sequence[int] = 8,
                    training_samples: int = 64, generator: torch.Generator | None = None,
                    floor: float = 1e-3) -> GridLightSelection:
    """*NoMax* light selection: the Trained table (same training) through :func:`nomax_table`."""
    trained = trained_selection(lights, bounds, resolution, training_samples, generator, floor)
    return GridLightSelection(bounds, resolution, nomax_table(trained.table), name="nomax")


def choose_lights(probabilities: Tensor, uniforms: Tensor) -> Tensor:
    """Inverse-CDF light choice: probabilities [P, L] (rows >= 0), uniforms [P, S] in [0,1) -> [P, S] long.

    Lights of probability 0 are never chosen (rows of all zeros give light 0).
    """
    cdf = probabilities.cumsum(-1)
    total = cdf[:, -1:]
    index = torch.searchsorted(cdf.contiguous(), (uniforms * total).contiguous(), right=True)
    light_count = probabilities.shape[-1]
    last_positive = light_count - 1 - torch.argmax((probabilities.flip(-1) > 0).to(torch.int8), dim=-1)
    return torch.minimum(index, last_positive[:, None])


_check_points_directions = check_points_directions  # (older private name)


def _check_count(count: int) -> None:
    if int(count) < 1:
        raise ValueError(f"count must be >= 1, got {count}")


class LightTechnique(LightMixtureTechnique):
    """Light selection followed by a point sampler: pdf(w) = sum_l P_eff(l|x) p_l(w) (module docstring).

    selection:     a :class:`LightSelection` (probabilities [P, L]).
    point_sampler: a :class:`~mislab.techniques.light_points.LightPointSampler` over the same lights.
    """

    def __init__(self, selection: LightSelection, point_sampler: LightPointSampler, name: str | None = None):
        if selection.light_count != point_sampler.lights.count:
            raise ValueError(f"selection has {selection.light_count} lights but point_sampler has "
                             f"{point_sampler.lights.count}")
        self.selection = selection
        self.point_sampler = point_sampler
        self.name = name or f"{selection.name}+{point_sampler.name}"

    def effective_probabilities(self, points: ShadingPoints) -> Tensor:
        """[P, L] selection restricted to samplable lights and renormalized (all 0: cannot sample)."""
        probabilities = self.selection.probabilities(points)
        probabilities = probabilities * self.point_sampler.can_sample(points).to(probabilities.dtype)
        total = probabilities.sum(-1, keepdim=True)
        safe_total = torch.where(total > 0, total, torch.ones_like(total))
        return torch.where(total > 0, probabilities / safe_total, torch.zeros_like(probabilities))

    def kernel_uniforms(self, points: ShadingPoints, count: int, generator: torch.Generator) -> Tensor:
        """[P, count, 3] the uniforms of :meth:`sample`: the light choice (word 0), then the point's (1, 2)."""
        _check_count(count)
        dtype = points.position.dtype
        choice = torch.rand(points.count, count, generator=generator, dtype=dtype)
        point = torch.rand(points.count, count, 2, generator=generator, dtype=dtype)
        return torch.cat([choice[..., None], point], dim=-1)

    def kernel_selection(self, points: ShadingPoints) -> Tensor:
        """[P, L] the selection's probabilities: restricted to the samplable lights and renormalized they
        are :meth:`light_weights` (the compiled path does that step itself, from its own set-ups)."""
        return self.selection.probabilities(points)

    def kernel_form(self) -> KernelForm | None:
        """The point sampler's compiled form, for this class (a subclass keeps its own torch code)."""
        if type(self) is not LightTechnique:
            return None
        return self.point_sampler.kernel_form()

    def kernel_selection_grid(self, dtype: torch.dtype) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """:meth:`kernel_selection` as a grid of cells the compiled path looks up itself
        (GridLightSelection.kernel_grid: bounds, resolution, table), or None (then ``kernel_selection``)."""
        grid_of = getattr(self.selection, "kernel_grid", None)
        return grid_of(dtype) if type(self) is LightTechnique and callable(grid_of) else None

    def sample(self, points: ShadingPoints, count: int, generator: torch.Generator) -> Tensor:
        """[P, count, 3] unit directions: light by P_eff, then a direction by the point sampler."""
        uniforms = self.kernel_uniforms(points, count, generator)
        probabilities = self.effective_probabilities(points)
        light_index = choose_lights(probabilities, uniforms[..., 0])
        directions = self.point_sampler.sample(points, light_index, uniforms[..., 1:])
        able = probabilities.sum(-1) > 0
        if bool(able.all()):
            return directions
        return torch.where(able[:, None, None], directions, points.normal[:, None].expand_as(directions))

    def light_weights(self, points: ShadingPoints) -> Tensor:
        """[P, L] weights w_l(x) with pdf(w) = sum_l w_l(x) p_l(w): here P_eff (see :meth:`pdf`).

        Lets the direct-illumination assembly evaluate ``point_sampler.pdf`` ONCE for all techniques
        sharing an equivalent point sampler and combine them with one batched matmul."""
        return self.effective_probabilities(points)

    def pdf(self, points: ShadingPoints, directions: Tensor, hits: LightHits | None = None) -> Tensor:
        """[P, S] solid-angle density at any directions [P, S, 3].

        hits: optional precomputed ``intersect_lights(points.position, directions, lights)`` ([P, S, L]
        fields) shared among techniques over the same lights; computed here when None."""
        _check_points_directions(points, directions)
        return mixture_pdf(self, points, directions, hits)  # sum_l P_eff(l|x) p_l(w)


class SingleLightTechnique(LightMixtureTechnique):
    """One fixed light, sampled by ``point_sampler`` (the Veach scene's per-light problems).

    pdf(w) = p_l(w) where x can sample light l, else 0 (then ``sample`` returns the shading normal).
    """

    def __init__(self, point_sampler: LightPointSampler, light_index: int, name: str | None = None):
        light_count = point_sampler.lights.count
        if not 0 <= int(light_index) < light_count:
            raise ValueError(f"light_index must lie in [0, {light_count}), got {light_index}")
        self.point_sampler = point_sampler
        self.light_index = int(light_index)
        self.name = name or f"light{self.light_index}+{point_sampler.name}"

    def kernel_uniforms(self, points: ShadingPoints, count: int, generator: torch.Generator) -> Tensor:
        """[P, count, 3] the uniforms of :meth:`sample`: word 0 is 0 (no light choice), then the point's."""
        _check_count(count)
        point = torch.rand(points.count, count, 2, generator=generator, dtype=points.position.dtype)
        return torch.cat([torch.zeros_like(point[..., :1]), point], dim=-1)

    def kernel_selection(self, points: ShadingPoints) -> Tensor:
        """[P, L] one-hot on ``light_index``: restricted to the samplable lights and renormalized this is
        :meth:`light_weights` (1 where x can sample the light, else all 0)."""
        selection = torch.zeros(points.count, self.point_sampler.lights.count, dtype=points.position.dtype)
        selection[:, self.light_index] = 1.0
        return selection

    def kernel_form(self) -> KernelForm | None:
        """The point sampler's compiled form, for this class: its light weights are one-hot, so the
        compiled inverse-CDF choice always picks ``light_index``."""
        if type(self) is not SingleLightTechnique:
            return None
        return self.point_sampler.kernel_form()

    def kernel_selection_grid(self, dtype: torch.dtype) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """:meth:`kernel_selection` (one-hot, the same at every point) as a one-cell grid
        (:func:`constant_kernel_grid`), for this class; None for a subclass."""
        if type(self) is not SingleLightTechnique:
            return None
        light_count = self.point_sampler.lights.count

        def build():
            row = torch.zeros(light_count, dtype=dtype)
            row[self.light_index] = 1.0
            return constant_kernel_grid(row, dtype)
        return cached_kernel_grid(self, dtype, (self.light_index, light_count), build)

    def sample(self, points: ShadingPoints, count: int, generator: torch.Generator) -> Tensor:
        """[P, count, 3] unit directions towards light ``light_index``."""
        uniforms = self.kernel_uniforms(points, count, generator)[..., 1:]
        light_index = torch.full((points.count, count), self.light_index, dtype=torch.long)
        directions = self.point_sampler.sample(points, light_index, uniforms)
        able = self.point_sampler.can_sample(points)[:, self.light_index][:, None, None]
        return torch.where(able, directions, points.normal[:, None].expand_as(directions))

    def light_weights(self, points: ShadingPoints) -> Tensor:
        """[P, L] weights with pdf(w) = sum_l w_l(x) p_l(w): 1 for light ``light_index`` where x can
        sample it, else 0 (see :meth:`LightTechnique.light_weights`)."""
        able = self.point_sampler.can_sample(points)[:, self.light_index]
        dtype = points.position.dtype
        weights = torch.zeros(points.count, self.point_sampler.lights.count, dtype=dtype)
        weights[:, self.light_index] = able.to(dtype)
        return weights

    def pdf(self, points: ShadingPoints, directions: Tensor, hits: LightHits | None = None) -> Tensor:
        """[P, S] solid-angle density of light ``light_index`` only (hits of other lights ignored).

        hits: optional precomputed ``intersect_lights`` result ([P, S, L] fields), as in LightTechnique."""
        _check_points_directions(points, directions)
        if self.point_sampler.triangles:  # the mixture with the one-hot light_weights
            return mixture_pdf(self, points, directions, hits)
        if hits is None:
            hits = self.point_sampler.dense_hits(points, directions)
        density = self.point_sampler.pdf_per_light(points, directions, hits)[..., self.light_index]
        able = self.point_sampler.can_sample(points)[:, self.light_index][:, None]
        return torch.where(able, density, torch.zeros_like(density))


# ------------------------------------------------------------------------------------ registry


class UniformSelectionOptions(TechniqueOptions):
    """*Uniform* has no options."""


class PowerSelectionOptions(TechniqueOptions):
    """*Power* has no options."""


class TrainedSelectionOptions(TechniqueOptions):
    grid: GridResolution = Field(8, description="cells per axis of the grid over the scene bounds (an int, "
                                 "or 3 ints)")
    training_samples: int = Field(64, ge=1, description="uniform random training points per cell")
    floor: float = Field(1e-3, ge=0, description="every light's estimate is raised to at least floor x the "
                         "cell's mean (0: off)")
    seed: int | None = Field(None, description="training seed (null: the generator of the run, seeded per "
                             "technique)")


def _trained_builder(build):
    def make(options: TrainedSelectionOptions, context: BuildContext) -> GridLightSelection:
        lights = context.require_lights()
        where = f"config: key '{context.path}'" if context.path else "selection"
        if context.bounds is None:
            raise ConfigError(f"{where}: a grid selection needs the scene bounds")
        generator = context.generator
        if options.seed is not None:
            generator = torch.Generator().manual_seed(options.seed)
        if generator is None:
            raise ConfigError(f"config: key '{spec_path(context.path, 'seed')}': a trained selection needs a "
                              "seed or a generator")
        return build(lights, context.bounds, options.grid, options.training_samples, generator, options.floor)
    return make


_TRAINED_EXAMPLE = {"grid": 2, "training_samples": 32, "seed": 7}

LIGHT_SELECTIONS.register(LightSelectionEntry(
    name="uniform", options=UniformSelectionOptions, summary="every light with probability 1 / L (Uniform)",
    build=lambda options, context: UniformSelection(context.require_lights().count)))
LIGHT_SELECTIONS.register(LightSelectionEntry(
    name="power", options=PowerSelectionOptions, summary="probability proportional to emitted power (Power)",
    build=lambda options, context: PowerSelection(context.require_lights())))
LIGHT_SELECTIONS.register(LightSelectionEntry(
    name="trained", options=TrainedSelectionOptions,
    summary="per-cell table of estimated unoccluded contributions (Trained; pbrt-v3 SpatialLightDistribution)",
    examples=(_TRAINED_EXAMPLE,), build=_trained_builder(trained_selection)))
LIGHT_SELECTIONS.register(LightSelectionEntry(
    name="nomax", options=TrainedSelectionOptions,
    summary="the Trained table with each cell's strongest light at 0 (NoMax, Sec. 8.3)",
    examples=(_TRAINED_EXAMPLE,), build=_trained_builder(nomax_selection), shares_training_with="trained"))


class LightOptions(TechniqueOptions):
    parts = {"selection": LIGHT_SELECTIONS, "point": POINT_SAMPLERS}

    selection: LIGHT_SELECTIONS.field() = Field("uniform", description="how a light is chosen at each shading "
                                                "point (a light selection: name or {type: ..., options})")
    point: POINT_SAMPLERS.field() = Field("spherical", description="how a direction towards the chosen light is "
                                          "sampled (a point sampler: name or {type: ..., options})")
    name: str | None = Field(None, description="display name (default '<selection>+<point>')")


class SingleLightOptions(TechniqueOptions):
    parts = {"point": POINT_SAMPLERS}

    light: int = Field(ge=0, description="index of the light, in the scene's light order")
    point: POINT_SAMPLERS.field() = Field("spherical", description="how a direction towards the light is sampled "
                                          "(a point sampler: name or {type: ..., options})")
    name: str | None = Field(None, description="display name (default 'light<index>+<point>')")


def _build_light(options: LightOptions, context: BuildContext) -> LightTechnique:
    sampler = make_point_sampler(options.point, context.require_lights(), path=spec_path(context.path, "point"))
    selection = options.selection.entry.build(options.selection.options, context.part("selection"))
    return LightTechnique(selection, sampler, name=options.name)


def _build_single_light(options: SingleLightOptions, context: BuildContext) -> SingleLightTechnique:
    sampler = make_point_sampler(options.point, context.require_lights(), path=spec_path(context.path, "point"))
    return SingleLightTechnique(sampler, options.light, name=options.name)


def _single_light_of(options: LightOptions, light: int):
    """Light ``light``'s problem of a per-light scene: one light, so the selection is meaningless."""
    return TECHNIQUES.parse({"type": "single-light", "light": light, "point": options.point, "name": options.name})


def _check_light_index(options: SingleLightOptions, light_count: int, path: str) -> None:
    if options.light >= light_count:
        raise ConfigError(f"config: key '{spec_path(path, 'light')}': light index {options.light} out of range: the "
                          f"scene has {light_count} light{'s' if light_count != 1 else ''} (indices 0.."
                          f"{light_count - 1})")


TECHNIQUES.register(DirectionTechniqueEntry(
    name="light", options=LightOptions,
    summary="a light by a light selection, then a direction towards it by a point sampler "
            "(pdf sum_l P(l|x) p_l(w))",
    build=_build_light, per_light=_single_light_of))
TECHNIQUES.register(DirectionTechniqueEntry(
    name="single-light", options=SingleLightOptions,
    summary="one fixed light, by a point sampler (the per-light problems of Veach's scene)",
    examples=({"light": 0},), build=_build_single_light, check_lights=_check_light_index))
