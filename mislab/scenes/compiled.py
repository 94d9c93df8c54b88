"""The Python side of the compiled render path: which blocks take it, and the tables it needs.

:func:`compiled_plan` decides once per call of the assembly (:mod:`mislab.scenes.integrand`) whether a
technique list takes the compiled path (:mod:`mislab.scenes.kernel`): the scene offers a
:class:`KernelScene` (``Scene.kernel_scene()``), every technique declares a
:class:`~mislab.techniques.protocols.CompiledTechnique` form, and every light-mixture technique samples
the scene's lights, and no technique's pdf has to carry a gradient (grad mode on and a parameter that
requires grad: the design module's training). Otherwise the torch path runs, with the same results.
``MISLAB_RENDER_PATH=torch`` forces the torch path (benchmarks, debugging).

:meth:`CompiledPlan.sample_block` is the compiled ``_sample_block``: one seed from the block's generator
(or, with ``torch_streams``, the techniques' ``kernel_uniforms``: the same draws as their ``sample``),
the light-mixture techniques' light weights (``light_weights`` or the raw ``kernel_selection``, torch,
[P, L] per technique -- or, for a grid of cells, ``kernel_selection_grid``: the table, looked up by the
kernel itself, no torch per block), and one kernel call, with the GIL released, does the rest.
"""

from __future__ import annotations

import dataclasses
import os
import threading
import time
from typing import Any, Sequence

import numpy as np
import torch
from torch import Tensor

from mislab.techniques.geometry import QuadLights, ShadingPoints, TriangleLights, tensor_key
from mislab.techniques.kernel_forms import TECHNIQUE_BSDF, TECHNIQUE_PARALLEL, TECHNIQUE_SPHERICAL, KernelForm
from mislab.techniques.protocols import LightMixtureTechnique

__all__ = ["KernelScene", "CompiledPlan", "CompiledProblems", "compiled_plan", "compiled_problems", "RENDER_PATH_VARIABLE", "render_path"]

EMITTER_QUERY_MARGIN = 0.01
"""The emitter query's quads are enlarged by this fraction of each edge on every side: a superset of the
directions the ray/emitter tests accept (their edge band is < 1e-3 of an edge for emitters seen from
less than ~500 times their size in float32); the exact test then decides."""

EMITTER_QUERY_FROM = 40
"""Emitters from which the kernel queries embree for the emitters a direction crosses instead of testing
every emitter for every sample. Measured crossover (``scripts/bench_emitter_query.py``, grid of small
lights, 4 techniques, float64, one thread, shared machine): query / walk cost 1.47 at 4 emitters, 1.17
at 16, 1.00 at 36, 0.85 at 64."""

SHADOW_EPSILON = 1e-3
"""A shadow ray towards an emitter at distance t ends at (1 - SHADOW_EPSILON) t (it must not hit the emitter;
Mitsuba 3's ShadowEpsilon is 8.9e-4). At 1e-4 embree's float32 intersection reported the emitter itself for
directions grazing a small light (veach-mis: 16 of 8189 such samples falsely shadowed, robust mode or not;
tests/test_render_kernels.py); geometry closer than this fraction in front of an emitter does not occlude."""

RENDER_PATH_VARIABLE = "MISLAB_RENDER_PATH"
"""Environment variable: ``compiled`` (default) or ``torch`` (the reference path everywhere)."""


def render_path() -> str:
    """``compiled`` or ``torch``, from ``$MISLAB_RENDER_PATH`` (read at every call); ValueError naming
    the variable otherwise."""
    value = os.environ.get(RENDER_PATH_VARIABLE, "compiled").strip() or "compiled"
    if value not in ("compiled", "torch"):
        raise ValueError(f"environment variable {RENDER_PATH_VARIABLE}={value!r}: expected 'compiled' or 'torch'")
    return value


@dataclasses.dataclass(frozen=True)
class KernelScene:
    """What the kernel needs of a scene (built once per scene by ``Scene.kernel_scene()``).

    embree: :class:`mislab.scenes.embree.EmbreeTriangles` of the scene's triangles;
    triangle_light [T] int64: the light of a triangle, -1 for a surface;
    lights: the emitters (QuadLights or TriangleLights, float64); emitter_normal32 [L, 3] float32 (the facing test).
    emitter_query: an EmbreeTriangles of the emitters alone, each enlarged by EMITTER_QUERY_MARGIN of
    its edges (so it covers the edge band of the ray/emitter tests), built to collect every hit;
    emitter_of_triangle [2 L] int64: its triangles' emitters.
    """

    embree: Any
    triangle_light: np.ndarray
    lights: QuadLights | TriangleLights
    emitter_normal32: np.ndarray
    emitter_query: Any = None
    emitter_of_triangle: np.ndarray | None = None


def _same_lights(a, b) -> bool:
    return a is b or (a.count == b.count and all(
        torch.equal(x.double(), y.double()) for x, y in ((a.corner, b.corner), (a.edge_u, b.edge_u),
                                                          (a.edge_v, b.edge_v))))


_CACHES_LOCK = threading.Lock()
"""Guards the changes of this module's small caches (renders in several threads at once, e.g. a sweep's, may
fill them at once)."""


def _keep(cache: dict, key, entry: tuple, most_entries: int, over_budget=lambda: False) -> None:
    """``cache[key] = entry`` after dropping the oldest entries while the cache holds ``most_entries`` or
    ``over_budget()`` says it is too large (under the lock: another thread may be filling it)."""
    with _CACHES_LOCK:
        while cache and (len(cache) >= most_entries or over_budget()):
            cache.pop(next(iter(cache)))
        cache[key] = entry


def _geometry_keys(lights) -> tuple:
    return tuple(tensor_key(tensor) for tensor in (lights.corner, lights.edge_u, lights.edge_v))


_SCENE_LIGHT_MATCHES: dict = {}
"""The last few answers of :func:`_are_scene_lights`: {(id, id): (the two lights, their geometry keys, answer)}."""


def _are_scene_lights(lights, scene_lights) -> bool:
    """Are ``lights`` (a technique's emitters) the scene's emitters ``scene_lights`` in the technique's dtype
    (``_same_lights`` with the scene's rounded to it)? Kept while both objects are the same and their geometry
    tensors unchanged (:func:`tensor_key`): a render asks once per call, and the comparison's dozen torch calls
    cost ~0.3 ms of the calling thread right after a render's kernels (staircase-2, measured)."""
    keys = (_geometry_keys(lights), _geometry_keys(scene_lights))
    cached = _SCENE_LIGHT_MATCHES.get((id(lights), id(scene_lights)))
    if cached is not None and cached[0] is lights and cached[1] is scene_lights and cached[2] == keys:
        return cached[3]
    answer = _same_lights(lights, scene_lights.to(lights.corner.dtype))
    _keep(_SCENE_LIGHT_MATCHES, (id(lights), id(scene_lights)), (lights, scene_lights, keys, answer), 8)  # kept alive
    return answer


class CompiledPlan:
    """The compiled ``_sample_block`` for one technique list (see the module docstring)."""

    def __init__(self, kernel_scene: KernelScene, techniques: Sequence[Any], forms: Sequence[KernelForm],
                 emitter_lights, emitter_query: bool | None = None) -> None:
        from mislab.scenes import embree

        self.scene = kernel_scene
        # emitter query: from EMITTER_QUERY_FROM emitters on, or as asked (tests)
        use_query = emitter_lights.count >= EMITTER_QUERY_FROM if emitter_query is None else emitter_query
        self.emitter_query = np.uint64(kernel_scene.emitter_query.handle) if use_query else np.uint64(0)
        self.filter_address = np.uint64(embree.collect_hits_filter()) if use_query else np.uint64(0)
        self.techniques = list(techniques)
        self.codes = np.asarray([form.code for form in forms], dtype=np.int64)
        self.parameters = np.asarray([form.parameter for form in forms], dtype=np.float64)
        # set-up caches: one per distinct set-up (Spherical: per min_solid_angle; Parallel: per group key,
        # i.e. equal spec and so equal plane normals)
        keys: dict = {}
        slots = []
        for technique, form in zip(self.techniques, forms):
            if form.code == TECHNIQUE_SPHERICAL:
                key = ("spherical", form.parameter)
            elif form.code == TECHNIQUE_PARALLEL:
                key = ("parallel", technique.point_sampler.group_key)
            else:
                key = ("none",)
            slots.append(keys.setdefault(key, len(keys)))
        self.slots = np.asarray(slots, dtype=np.int64)
        self.emitter_kind, self.emitter = _emitter_table_of(emitter_lights)
        self.radiance = np.ascontiguousarray(kernel_scene.lights.radiance.double().numpy())
        self._grid_cache: dict = {}
        self._sample_technique_cache: dict = {}
        self._needs_point_arrays: dict = {}
        self._zeros: dict = {}  # per block size: (zero weights, restrict, zero plane normals), never written

    def _grids(self, dtype: torch.dtype) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(grid_cells [N, 4], grid_bounds [N, 2, 3], grid_table [rows, L]) of the techniques whose selection
        is a grid of cells (``kernel_selection_grid``), in ``dtype`` (cached per dtype): the kernel then
        looks each point's cell up itself (no torch per block)."""
        cached = self._grid_cache.get(dtype)
        if cached is not None:
            return cached
        technique_count, light_count = len(self.techniques), self.emitter.shape[0]
        cells = np.zeros((technique_count, 4), dtype=np.int64)
        bounds = np.zeros((technique_count, 2, 3))
        tables = []
        rows = 0
        for number, technique in enumerate(self.techniques):
            grid_of = getattr(technique, "kernel_selection_grid", None)
            grid = grid_of(dtype) if self.codes[number] != TECHNIQUE_BSDF and callable(grid_of) else None
            if grid is None:
                continue
            grid_bounds, resolution, table = grid
            if table.shape[1] != light_count or table.shape[0] != int(np.prod(resolution)):
                raise ValueError(f"techniques: {getattr(technique, 'name', technique)!r}.kernel_selection_grid "
                                 f"returned a table of shape {table.shape}, expected ({int(np.prod(resolution))}, "
                                 f"{light_count})")
            cells[number, :3] = resolution
            cells[number, 3] = rows
            bounds[number] = grid_bounds
            tables.append(np.asarray(table, dtype=np.float64))
            rows += table.shape[0]
        result = (cells, bounds, _stacked_tables(tables, light_count))
        self._grid_cache[dtype] = result
        return result

    def sample_technique(self, counts: Sequence[int]) -> np.ndarray:
        """[M] int64: the technique of each sample of an iteration (n_1 of technique 0, then n_2 of technique
        1, ...), cached per ``counts``."""
        key = tuple(int(count) for count in counts)
        cached = self._sample_technique_cache.get(key)
        if cached is None:
            cached = np.repeat(np.arange(len(key), dtype=np.int64), key)
            self._sample_technique_cache[key] = cached
        return cached

    def stream_uniforms(self, points: ShadingPoints, counts: Sequence[int], iterations: int,
                        generator: torch.Generator) -> np.ndarray:
        """[P, K * M, 3] float64: the techniques' ``kernel_uniforms`` (the torch path's draws, technique by
        technique from ``generator``), laid out as the kernel's samples (``torch_streams``)."""
        count_points = points.count
        blocks = []
        for technique, count in zip(self.techniques, counts):
            if count == 0:
                continue
            drawn = technique.kernel_uniforms(points, count * iterations, generator)
            if drawn.shape != (count_points, count * iterations, 3):
                raise ValueError(f"techniques: {getattr(technique, 'name', technique)!r}.kernel_uniforms "
                                 f"returned shape {tuple(drawn.shape)}, expected "
                                 f"{(count_points, count * iterations, 3)}")
            blocks.append(drawn.reshape(count_points, iterations, count, 3))
        return np.ascontiguousarray(torch.cat(blocks, dim=2).reshape(
            count_points, iterations * sum(counts), 3).double().numpy())

    def needs_point_arrays(self, dtype: torch.dtype) -> bool:
        """Does a block need per-point light weights (a light technique without a ``kernel_selection_grid``)
        or plane normals (a Parallel technique)? Cached per dtype."""
        needed = self._needs_point_arrays.get(dtype)
        if needed is None:
            grid_cells = self._grids(dtype)[0]
            needed = any(code == TECHNIQUE_PARALLEL or (code != TECHNIQUE_BSDF and grid_cells[number, 0] == 0)
                         for number, code in enumerate(self.codes))
            self._needs_point_arrays[dtype] = needed
        return needed

    def constant_light_arrays(self, count_points: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`light_arrays` when no technique needs per-point arrays (``needs_point_arrays`` False): zero
        weights and plane normals for ``count_points`` points and the restrict flags, cached per count (shared:
        the kernel only reads them)."""
        zeros = self._zeros.get(count_points)
        if zeros is None:
            technique_count, light_count = len(self.techniques), self.emitter.shape[0]
            zeros = (np.zeros((technique_count, count_points, light_count)),
                     np.asarray([code != TECHNIQUE_BSDF for code in self.codes], dtype=np.bool_),
                     np.zeros((technique_count, count_points, 3)))
            self._zeros[count_points] = zeros
        return zeros

    def light_arrays(self, points: ShadingPoints) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(weights [N, P, L], restrict [N] bool, plane_normal [N, P, 3]) of the kernel for these points: the
        light techniques' light weights (zero for those whose selection is a grid, ``kernel_selection_grid``:
        the kernel looks the row up itself; every built-in selection is one), whether the kernel restricts
        them to the samplable emitters, and the Parallel techniques' plane normals. Without per-point
        weights and Parallel techniques: :meth:`constant_light_arrays`."""
        dtype = points.position.dtype
        count_points = points.count
        technique_count, light_count = len(self.techniques), self.emitter.shape[0]
        grid_cells = self._grids(dtype)[0]
        if not self.needs_point_arrays(dtype):  # every selection is a grid: cached zeros (never written)
            return self.constant_light_arrays(count_points)
        weights = np.zeros((technique_count, count_points, light_count))
        restrict = np.zeros(technique_count, dtype=np.bool_)
        plane_normal = np.zeros((technique_count, count_points, 3))
        for number, technique in enumerate(self.techniques):
            if self.codes[number] == TECHNIQUE_BSDF:
                continue
            selection = getattr(technique, "kernel_selection", None)
            if grid_cells[number, 0] > 0:  # the kernel looks the cell up itself
                restrict[number] = True
            elif callable(selection):  # the kernel restricts it to the samplable emitters and renormalizes
                weights[number] = selection(points).detach().double().numpy()
                restrict[number] = True
            else:
                weights[number] = technique.light_weights(points).detach().double().numpy()
            if self.codes[number] == TECHNIQUE_PARALLEL:
                plane_normal[number] = technique.point_sampler.kernel_plane_normal(points).double().numpy()
        return weights, restrict, plane_normal

    def blocks(self, points: ShadingPoints, counts: Sequence[int], iterations: int, light: int | None = None,
               keep_directions: bool = False, torch_streams: bool = False, given: np.ndarray | None = None,
               trace: bool = True, out: tuple[Tensor, Tensor] | None = None) -> "PlanBlocks":
        """The kernel calls of one render over ``points``, block by block (:class:`PlanBlocks`); the arguments
        as :meth:`sample_block`'s, ``out`` for all the points."""
        return PlanBlocks(self, points, counts, iterations, light, keep_directions, torch_streams, given, trace, out)

    def sample_block(self, points: ShadingPoints, counts: Sequence[int], iterations: int,
                     generator: torch.Generator, light: int | None = None, keep_directions: bool = False,
                     torch_streams: bool = False, given: np.ndarray | None = None, trace: bool = True,
                     timings: dict | None = None, out: tuple[Tensor, Tensor] | None = None, first_point: int = 0,
                     ) -> tuple[Tensor, Tensor] | tuple[Tensor, Tensor, Tensor]:
        """(f [P, K, M, 3], pdf [P, K, M, N]) of one block, as integrand._sample_block; with
        ``keep_directions`` also the directions [P, K, M, 3].

        Random numbers: by default ONE seed is drawn from ``generator`` and the kernel draws the uniforms
        (SplitMix64, 3 per sample, one stream per point: ~1 ns per number against ~7 ns for torch.rand);
        ``torch_streams`` draws them with the techniques' ``kernel_uniforms`` instead -- the torch path's
        numbers, so both paths give the same samples (tests). ``trace=False`` skips the rays (f = 0; the
        stage split of scripts/bench_render.py); ``timings``: adds the thread CPU seconds of the kernel
        (``kernel``) and of the rest (``prepare``). ``out``: (f, pdf) tensors of the result's shapes and
        the points' dtype, each row (point) contiguous (e.g. row slices of the whole chunk's outputs, or one
        light's problem of [P, L, K, M, C] outputs), written in place
        and returned (the pipeline's blocks then need no concatenation). ``first_point``: these points are a
        part of a block starting at its point ``first_point``, drawn from the block's generator (a new one with
        the block's seed): the kernel's streams are the block's, so the part gets the block's numbers for
        these points (:func:`mislab.parallel.map_blocks`' ``split_tail``)."""
        start = time.thread_time()
        calls = self.blocks(points, counts, iterations, light, keep_directions, torch_streams, given, trace, out)
        calls(slice(0, points.count), generator, first_point, timings=timings, started=start)
        if keep_directions:
            return calls.f, calls.pdf, calls.directions
        return calls.f, calls.pdf

    def evaluate(self, points: ShadingPoints, directions: Tensor, light: int | None = None) -> tuple[Tensor, Tensor]:
        """(f [P, S, 3], pdf [P, S, N]) at given directions [P, S, 3] (unit, the points' dtype): the
        compiled counterparts of ``evaluate_direct_integrand`` and every technique's ``pdf`` (tests)."""
        count_points, samples = directions.shape[:2]
        f, pdf = self.sample_block(points, [samples] + [0] * (len(self.techniques) - 1), 1, torch.Generator(),
                                   light, given=np.ascontiguousarray(directions.detach().double().numpy()))
        return f.reshape(count_points, samples, 3), pdf.reshape(count_points, samples, len(self.techniques))


class PlanBlocks:
    """The kernel calls of one render of a :class:`CompiledPlan` over P points, one per pixel block: what is the
    same for every block -- the points as kernel arrays, the outputs' buffers and strides, the grids, the light
    arrays -- is prepared here once, and a block's call (:meth:`__call__`) draws its seed, slices and calls
    the kernel. That per-block Python holds the GIL: done per block it cost ~80 us of CPU per block on one
    thread and about twice that on two (staircase-1, 128x96: ~8% of the render on one thread, ~15% on two;
    ``scripts/bench_vs_mitsuba.py``).

    ``f [P, K, M, 3]``, ``pdf [P, K, M, N]``: the outputs (``out``, each row contiguous, checked here, or new),
    written in place by the calls; ``directions [P or 0, K, M, 3]`` (``keep_directions``). The other arguments
    as :meth:`CompiledPlan.sample_block`'s."""

    def __init__(self, plan: CompiledPlan, points: ShadingPoints, counts: Sequence[int], iterations: int,
                 light: int | None = None, keep_directions: bool = False, torch_streams: bool = False,
                 given: np.ndarray | None = None, trace: bool = True, out: tuple[Tensor, Tensor] | None = None) -> None:
        from mislab.techniques.kernels import band_epsilon

        dtype = points.position.dtype
        count_points = points.count
        samples_per_iteration = sum(counts)
        samples = iterations * samples_per_iteration
        self.plan, self.points, self.counts, self.iterations = plan, points, counts, iterations
        self.torch_streams = torch_streams and given is None
        self._own_streams = not torch_streams and given is None
        f_shape = (count_points, iterations, samples_per_iteration, 3)
        pdf_shape = (count_points, iterations, samples_per_iteration, len(plan.techniques))
        if out is None:
            f, pdf = torch.empty(f_shape, dtype=dtype), torch.empty(pdf_shape, dtype=dtype)
        else:
            f, pdf = out
            for name, tensor, shape in (("f", f, f_shape), ("pdf", pdf, pdf_shape)):
                if tuple(tensor.shape) != shape or tensor.dtype != dtype or not _rows_contiguous(tensor):
                    raise ValueError(f"out: {name} must be a {dtype} tensor of shape {shape} whose rows (one per "
                                     f"point) are contiguous, got {tensor.dtype} {tuple(tensor.shape)} with strides "
                                     f"{tensor.stride()}")
        if not trace:
            f.zero_()
        self.f, self.pdf = f, pdf
        self.directions = torch.empty((count_points if keep_directions else 0), iterations, samples_per_iteration, 3,
                                      dtype=dtype)
        self._directions = self.directions.numpy().reshape(self.directions.shape[0], samples, 3)
        self._given = (given.reshape(given.shape[0], -1, 3) if given is not None else np.zeros((0, samples, 3)))
        self._no_uniforms = np.zeros((0, samples, 3))
        self._points = point_arrays(points)
        self._f, self._f_offset, self._f_stride = _flat(f)
        self._pdf, self._pdf_offset, self._pdf_stride = _flat(pdf)
        self._grids = plan._grids(dtype)
        # per-point light arrays (rare: no built-in selection needs them; Parallel's plane normals) for all the
        # points at once, sliced per block; else the cached zeros of the block's size
        self._light = plan.light_arrays(points) if plan.needs_point_arrays(dtype) else None
        self._sample_technique = plan.sample_technique(counts)
        self._band = band_epsilon(torch.finfo(dtype).eps)
        self._round32 = dtype == torch.float32
        self._light_codes = np.full(1, -1 if light is None else int(light), dtype=np.int64)
        self._trace = trace
        self._handle = np.uint64(plan.scene.embree.handle)

    def block_seed(self, generator: torch.Generator) -> np.uint64 | torch.Generator:
        """What a block's call draws from the block's ``generator``, drawn now: the kernel's seed (one draw);
        with ``torch_streams`` the generator itself (the uniforms are drawn for the block's points)."""
        if self.torch_streams:
            return generator
        return np.uint64(int(torch.randint(0, 2**62, (1,), generator=generator)))

    def __call__(self, rows: slice, source: torch.Generator | np.uint64, first_point: int = 0,
                 timings: dict | None = None, started: float | None = None) -> None:
        """Render the points ``rows`` (a slice of the P points: a block, or a part of one from its point
        ``first_point`` on) into their rows of the outputs, from the block's generator (``source``) or from
        what :meth:`block_seed` drew from it. ``timings``: adds the thread CPU seconds of the kernel
        (``kernel``) and of the rest (``prepare``, from ``started``)."""
        from mislab.scenes.kernel import render_block

        start = time.thread_time() if started is None else started
        if first_point and not self._own_streams:
            raise ValueError("first_point: a part of a block has the block's numbers only with the kernel's own "
                             "random streams (torch_streams=False, no given directions)")
        low, high, _ = rows.indices(self.points.count)
        plan = self.plan
        if isinstance(source, torch.Generator):
            source = self.block_seed(source)
        if self.torch_streams:
            uniforms = plan.stream_uniforms(self.points.index(rows), self.counts, self.iterations, source)
            seed = 0
        else:
            uniforms = self._no_uniforms
            seed = source
        if self._light is None:
            weights, restrict, plane_normal = plan.constant_light_arrays(high - low)
        else:
            weights, restrict, plane_normal = (np.ascontiguousarray(self._light[0][:, low:high]), self._light[1],
                                               np.ascontiguousarray(self._light[2][:, low:high]))
        grid_cells, grid_bounds, grid_table = self._grids
        given = self._given[low:high] if self._given.shape[0] else self._given
        directions = self._directions[low:high] if self._directions.shape[0] else self._directions
        kernel_start = time.thread_time()
        # one problem: the kernel's per-problem arguments with a first axis of 1 (views, no copies)
        render_block(*(array[low:high] for array in self._points), uniforms[None], np.full(1, seed, dtype=np.uint64),
                     self._sample_technique, plan.codes, plan.parameters, plan.slots, weights[None], restrict[None],
                     grid_cells[None], grid_bounds[None], grid_table, plane_normal[None], plan.emitter_kind, plan.emitter,
                     plan.radiance, self._handle, self._band, self._round32, self._light_codes, self._trace,
                     SHADOW_EPSILON, self._f, np.full(1, self._f_offset + low * self._f_stride, dtype=np.int64),
                     self._f_stride, self._pdf, np.full(1, self._pdf_offset + low * self._pdf_stride, dtype=np.int64),
                     self._pdf_stride, directions, given, plan.emitter_query, plan.filter_address,
                     plan.scene.emitter_of_triangle, int(first_point))
        if timings is not None:
            end = time.thread_time()
            timings["kernel"] = timings.get("kernel", 0.0) + end - kernel_start
            timings["prepare"] = timings.get("prepare", 0.0) + kernel_start - start


class CompiledProblems:
    """Q problems of the same points in ONE kernel call per pixel block (per-light problems, Veach Sec. 8.4):
    one :class:`CompiledPlan` per problem, all over the same kernel scene and emitters with techniques of the
    same compiled forms (they differ in their light selections: ``kernel_selection_grid`` rows, or weights),
    problem q keeping emitter ``restrict_lights[q]``'s contribution alone. Built by :func:`compiled_problems`.

    The numbers are those of the plans' ``sample_block`` called one after the other on the same generator
    (one seed per problem, in problem order; or with ``torch_streams`` their uniforms in that order): the
    per-block set-up (point arrays, outputs, grids, the call itself) is done once, not Q times -- the
    serial, GIL-holding part of a block (kernel.render_block)."""

    def __init__(self, plans: Sequence[CompiledPlan], restrict_lights: Sequence[int]) -> None:
        self.plans = list(plans)
        self.restrict_lights = np.asarray(restrict_lights, dtype=np.int64)
        if not self.plans or len(self.plans) != len(self.restrict_lights):
            raise ValueError(f"restrict_lights: expected one light per plan ({len(self.plans)}), got "
                             f"{len(self.restrict_lights)}")
        self._grid_cache: dict = {}
        self._stacked: dict = {}

    def _grids(self, dtype: torch.dtype) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(grid_cells [Q, N, 4], grid_bounds [Q, N, 2, 3], grid_table): every plan's grids, their rows in one
        table (cached per dtype)."""
        cached = self._grid_cache.get(dtype)
        if cached is not None:
            return cached
        cells, bounds, tables = [], [], []
        rows = 0
        for plan in self.plans:
            plan_cells, plan_bounds, plan_table = plan._grids(dtype)
            plan_cells = plan_cells.copy()
            plan_cells[:, 3] += rows
            cells.append(plan_cells)
            bounds.append(plan_bounds)
            tables.append(plan_table)
            rows += plan_table.shape[0]
        cached = (np.ascontiguousarray(np.stack(cells)), np.ascontiguousarray(np.stack(bounds)),
                  np.ascontiguousarray(np.concatenate(tables)))
        self._grid_cache[dtype] = cached
        return cached

    def needs_point_arrays(self, dtype: torch.dtype) -> bool:
        """Does some plan need per-point light arrays (:meth:`CompiledPlan.needs_point_arrays`)?"""
        return any(plan.needs_point_arrays(dtype) for plan in self.plans)

    def light_arrays(self, points: ShadingPoints) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(weights [Q, N, P, L], restrict [Q, N], plane_normal [Q, N, P, 3]): the plans' ``light_arrays``
        stacked; cached per number of points when no plan builds per-point arrays (the kernel only reads them)."""
        dtype = points.position.dtype
        if not self.needs_point_arrays(dtype):
            return self.constant_light_arrays(points.count, dtype)
        arrays = [plan.light_arrays(points) for plan in self.plans]
        return tuple(np.stack([a[part] for a in arrays]) for part in range(3))

    def constant_light_arrays(self, count_points: int, dtype: torch.dtype) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`light_arrays` when no plan needs per-point arrays: the plans' ``constant_light_arrays``
        stacked, cached per number of points (shared: the kernel only reads them)."""
        key = (count_points, dtype)
        stacked = self._stacked.get(key)
        if stacked is None:
            arrays = [plan.constant_light_arrays(count_points) for plan in self.plans]
            stacked = tuple(np.stack([a[part] for a in arrays]) for part in range(3))
            self._stacked[key] = stacked
        return stacked

    def blocks(self, points: ShadingPoints, counts: Sequence[int], iterations: int, torch_streams: bool = False,
               trace: bool = True, out: tuple[Tensor, Tensor] | None = None) -> "ProblemBlocks":
        """The kernel calls of one render over ``points``, block by block (:class:`ProblemBlocks`); the
        arguments as :meth:`sample_block`'s, ``out`` for all the points."""
        return ProblemBlocks(self, points, counts, iterations, torch_streams, trace, out)

    def sample_block(self, points: ShadingPoints, counts: Sequence[int], iterations: int, generator: torch.Generator,
                     torch_streams: bool = False, trace: bool = True, timings: dict | None = None,
                     out: tuple[Tensor, Tensor] | None = None, first_point: int = 0) -> tuple[Tensor, Tensor]:
        """(f [P, Q, K, M, 3], pdf [P, Q, K, M, N]) of one block: problem q is plan q's
        ``sample_block(points, counts, iterations, generator, light=restrict_lights[q])``, the problems
        drawing from ``generator`` in order. ``torch_streams``, ``trace``, ``timings``, ``first_point``: as
        :meth:`CompiledPlan.sample_block`. ``out``: (f, pdf) of those shapes and the points' dtype, each
        [p, q] problem contiguous (e.g. row slices of the chunk's outputs), written in place and returned."""
        start = time.thread_time()
        calls = self.blocks(points, counts, iterations, torch_streams, trace, out)
        calls(slice(0, points.count), generator, first_point, timings=timings, started=start)
        return calls.f, calls.pdf


class ProblemBlocks:
    """:class:`PlanBlocks` for the Q problems of a :class:`CompiledProblems`: one render's kernel calls
    (``kernel.render_block``), one per pixel block, with what every block shares prepared once.
    ``f [P, Q, K, M, 3]``, ``pdf [P, Q, K, M, N]``: the outputs (``out``, each [p, q] problem contiguous,
    checked here, or new)."""

    def __init__(self, problems: CompiledProblems, points: ShadingPoints, counts: Sequence[int], iterations: int,
                 torch_streams: bool = False, trace: bool = True, out: tuple[Tensor, Tensor] | None = None) -> None:
        from mislab.techniques.kernels import band_epsilon

        first = problems.plans[0]
        dtype = points.position.dtype
        count_points, problem_count = points.count, len(problems.plans)
        samples = iterations * sum(counts)
        self.problems, self.points, self.counts, self.iterations = problems, points, counts, iterations
        self.torch_streams = torch_streams
        f_shape = (count_points, problem_count, iterations, sum(counts), 3)
        pdf_shape = (count_points, problem_count, iterations, sum(counts), len(first.techniques))
        if out is None:
            f, pdf = torch.empty(f_shape, dtype=dtype), torch.empty(pdf_shape, dtype=dtype)
        else:
            f, pdf = out
            for name, tensor, shape in (("f", f, f_shape), ("pdf", pdf, pdf_shape)):
                if tuple(tensor.shape) != shape or tensor.dtype != dtype or not (
                        count_points == 0 or tensor[0, 0].is_contiguous()):
                    raise ValueError(f"out: {name} must be a {dtype} tensor of shape {shape} whose problems (one per "
                                     f"point and light) are contiguous, got {tensor.dtype} {tuple(tensor.shape)} with "
                                     f"strides {tensor.stride()}")
        if not trace:
            f.zero_()
        self.f, self.pdf = f, pdf
        problem = np.arange(problem_count, dtype=np.int64)
        self._f, f_offset, self._f_stride = _flat(f)
        self._pdf, pdf_offset, self._pdf_stride = _flat(pdf)
        self._f_offsets = f_offset + problem * f.stride(1)  # of point 0's problems
        self._pdf_offsets = pdf_offset + problem * pdf.stride(1)
        self._no_uniforms = np.zeros((problem_count, 0, samples, 3))
        self._no_directions_out = np.zeros((0, samples, 3), dtype=self._f.dtype)
        self._no_directions_in = np.zeros((0, samples, 3))
        self._points = point_arrays(points)
        self._grids = problems._grids(dtype)
        self._light = problems.light_arrays(points) if problems.needs_point_arrays(dtype) else None
        self._sample_technique = first.sample_technique(counts)
        self._band = band_epsilon(torch.finfo(dtype).eps)
        self._round32 = dtype == torch.float32
        self._trace = trace
        self._dtype = dtype
        self._handle = np.uint64(first.scene.embree.handle)

    def block_seed(self, generator: torch.Generator) -> np.ndarray | torch.Generator:
        """What a block's call draws from the block's ``generator``, drawn now: the kernel's Q seeds (one draw
        of Q: the Q single draws of the plans one after the other, mt19937); with ``torch_streams`` the
        generator itself."""
        if self.torch_streams:
            return generator
        return torch.randint(0, 2**62, (len(self.problems.plans),), generator=generator).numpy().astype(np.uint64)

    def __call__(self, rows: slice, source: torch.Generator | np.ndarray, first_point: int = 0,
                 timings: dict | None = None, started: float | None = None) -> None:
        """Render the points ``rows`` (a block, or a part of one from its point ``first_point`` on) into their
        rows of the outputs, from the block's generator (``source``) or from what :meth:`block_seed` drew from
        it; ``timings``, ``started``: as :meth:`PlanBlocks.__call__`."""
        from mislab.scenes.kernel import render_block

        start = time.thread_time() if started is None else started
        if first_point and self.torch_streams:
            raise ValueError("first_point: a part of a block has the block's numbers only with the kernel's own "
                             "random streams (torch_streams=False)")
        low, high, _ = rows.indices(self.points.count)
        problems = self.problems
        first = problems.plans[0]
        if isinstance(source, torch.Generator):
            source = self.block_seed(source)
        if self.torch_streams:
            block = self.points.index(rows)
            uniforms = np.ascontiguousarray(np.stack([plan.stream_uniforms(block, self.counts, self.iterations,
                                                                           source) for plan in problems.plans]))
            seeds = np.zeros(len(problems.plans), dtype=np.uint64)
        else:
            uniforms = self._no_uniforms
            seeds = source
        if self._light is None:
            weights, restrict, plane_normal = problems.constant_light_arrays(high - low, self._dtype)
        else:
            weights, restrict, plane_normal = (np.ascontiguousarray(self._light[0][:, :, low:high]), self._light[1],
                                               np.ascontiguousarray(self._light[2][:, :, low:high]))
        grid_cells, grid_bounds, grid_table = self._grids
        kernel_start = time.thread_time()
        render_block(*(array[low:high] for array in self._points), uniforms, seeds, self._sample_technique,
                     first.codes, first.parameters, first.slots, weights, restrict, grid_cells, grid_bounds,
                     grid_table, plane_normal, first.emitter_kind, first.emitter, first.radiance, self._handle,
                     self._band, self._round32, problems.restrict_lights, self._trace, SHADOW_EPSILON,
                     self._f, self._f_offsets + low * self._f_stride, self._f_stride,
                     self._pdf, self._pdf_offsets + low * self._pdf_stride, self._pdf_stride,
                     self._no_directions_out, self._no_directions_in, first.emitter_query, first.filter_address,
                     first.scene.emitter_of_triangle, int(first_point))
        if timings is not None:
            end = time.thread_time()
            timings["kernel"] = timings.get("kernel", 0.0) + end - kernel_start
            timings["prepare"] = timings.get("prepare", 0.0) + kernel_start - start


def compiled_problems(plans: Sequence[CompiledPlan | None], restrict_lights: Sequence[int]) -> CompiledProblems | None:
    """A :class:`CompiledProblems` of the per-problem plans, or None when a plan is None (the torch path) or
    the plans differ in more than their light selections (scene, emitters, compiled forms, emitter query):
    then each plan renders its problem on its own."""
    if not plans or any(plan is None for plan in plans):
        return None
    first = plans[0]
    for plan in plans[1:]:
        if not (plan.scene is first.scene and np.array_equal(plan.codes, first.codes)
                and np.array_equal(plan.parameters, first.parameters) and np.array_equal(plan.slots, first.slots)
                and np.array_equal(plan.emitter_kind, first.emitter_kind) and np.array_equal(plan.emitter, first.emitter)
                and np.array_equal(plan.radiance, first.radiance) and plan.emitter_query == first.emitter_query):
            return None
    return CompiledProblems(plans, restrict_lights)


_EMITTER_TABLES: dict = {}
"""The kernel's emitter tables of the last few light objects: {id: (the lights, their tensors' keys, (kinds,
rows))} (a render builds its plan anew; the table cost ~0.5 ms of the calling thread per render right after
a render's kernel, staircase-2, measured; the per-light problems' plans share their lights' one table)."""


def _emitter_table_of(lights) -> tuple[np.ndarray, np.ndarray]:
    """(kinds [L] int64, rows [L, EMITTER_COLUMNS] float64) of ``emitter_table(lights)``, the same arrays while
    ``lights`` is the same object with unchanged geometry tensors (:func:`tensor_key`; read them only)."""
    from mislab.techniques.kernels import emitter_table

    keys = tuple(tensor_key(tensor) for tensor in (lights.corner, lights.edge_u, lights.edge_v))
    cached = _EMITTER_TABLES.get(id(lights))
    if cached is not None and cached[0] is lights and cached[1] == keys:
        return cached[2]
    table = emitter_table(lights)[:2]
    _keep(_EMITTER_TABLES, id(lights), (lights, keys, table), 8)  # the lights kept alive: their id stays theirs
    return table


_STACKED_TABLES: dict = {}
"""The last few stacks of grid tables: {ids: (the tables, their stack)} (a render builds its plan anew;
staircase-2's two 32^3-cell tables cost ~1 ms per render to stack)."""


def _stacked_tables(tables: list[np.ndarray], light_count: int) -> np.ndarray:
    """The grid tables [cells_i, L] one under the other, [rows, L] float64 contiguous: one table as it is, a stack
    from a small cache when the tables are the same objects as before (``kernel_selection_grid`` returns arrays
    the kernel only reads and nobody changes in place: GridLightSelection.kernel_grid's cached ones; numba
    arrays marked read-only would be another signature, so they are not marked)."""
    if not tables:
        return np.zeros((0, light_count))
    if len(tables) == 1:
        return np.ascontiguousarray(tables[0])
    key = tuple(id(table) for table in tables)
    cached = _STACKED_TABLES.get(key)
    if cached is not None and all(a is b for a, b in zip(cached[0], tables)):
        return cached[1]
    stacked = np.ascontiguousarray(np.concatenate(tables))
    _keep(_STACKED_TABLES, key, (list(tables), stacked), 8)  # the tables kept alive: their ids stay theirs
    return stacked


def _rows_contiguous(tensor: Tensor) -> bool:
    """Is every row ``tensor[p]`` contiguous (any stride between rows, e.g. one light's problem of a
    [P, L, K, M, C] output)?"""
    return tensor[0].is_contiguous() if tensor.shape[0] > 0 else True


_POINT_ARRAYS: dict = {}
"""The last few conversions of :func:`point_arrays`: {keys of the five tensors: (the tensors, the arrays, bytes)}."""

POINT_ARRAYS_CACHED_BYTES = 64 << 20
"""Most bytes of converted point arrays :func:`point_arrays` keeps (larger conversions are not kept)."""


def point_arrays(points: ShadingPoints) -> tuple[np.ndarray, ...]:
    """(position, normal, wo, albedo [P, 3], exponent [P]) as contiguous float64 arrays for the kernel (no
    copy for float64 points that are already contiguous). The kernel only reads them: converted arrays
    (float32 points) are kept while the tensors are unchanged (:func:`tensor_key`: the same memory, shape,
    strides and version; a view of the same rows has the same key), up to POINT_ARRAYS_CACHED_BYTES, so
    that a render of the same points again (a reference's passes, a benchmark's rounds, a chunk for
    another method) does not convert them again: staircase-2's 12,239 float32 points cost ~0.25 ms of
    the calling thread per render right after a render's kernels (~50 us in a loop of conversions)."""
    tensors = tuple(tensor.detach() for tensor in (points.position, points.normal, points.wo, points.albedo,
                                                   points.exponent))
    if all(tensor.dtype == torch.float64 and tensor.is_contiguous() for tensor in tensors):
        return tuple(tensor.numpy() for tensor in tensors)
    keys = tuple(tensor_key(tensor) for tensor in tensors)
    cached = _POINT_ARRAYS.get(keys)
    if cached is not None:
        return cached[1]
    # numpy's conversion: a torch .double() per array cost ~5 us of dispatch, 6 per block (measured)
    arrays = tuple(np.ascontiguousarray(tensor.numpy(), dtype=np.float64) for tensor in tensors)
    size = sum(array.nbytes for array in arrays)
    if size <= POINT_ARRAYS_CACHED_BYTES:  # the tensors kept alive: their memory stays theirs
        _keep(_POINT_ARRAYS, keys, (tensors, arrays, size), 16, lambda: size + sum(
            entry[2] for entry in _POINT_ARRAYS.values()) > POINT_ARRAYS_CACHED_BYTES)
    return arrays


def _flat(tensor: Tensor) -> tuple[np.ndarray, int, int]:
    """(the 1-D numpy buffer of the tensor's storage, offset of element [0, ...], stride between rows) for
    the kernel's in-place writes (no copy: the kernel writes into the tensor's memory)."""
    buffer = torch.empty(0, dtype=tensor.dtype).set_(tensor.untyped_storage())
    return buffer.numpy(), tensor.storage_offset(), tensor.stride(0) if tensor.dim() > 0 else 0


def _needs_gradients(technique: Any) -> bool:
    """Does a pdf of ``technique`` carry a gradient (grad mode on and a parameter or light tensor of the
    technique or its parts requires grad)? The compiled path computes no gradients."""
    if not torch.is_grad_enabled():
        return False
    parts = [technique, getattr(technique, "point_sampler", None), getattr(technique, "selection", None)]
    for part in parts:
        if isinstance(part, torch.nn.Module) and any(p.requires_grad for p in part.parameters()):
            return True
        lights = getattr(part, "lights", None)
        if isinstance(lights, (QuadLights, TriangleLights)) and any(
                t.requires_grad for t in (lights.corner, lights.edge_u, lights.edge_v)):
            return True
    return False


def emitter_query_triangles(lights, margin: float = EMITTER_QUERY_MARGIN) -> tuple[np.ndarray, np.ndarray]:
    """(triangles [2 L, 3, 3] float32 of the quad lights enlarged by ``margin`` of each edge on every side,
    emitter of each triangle [2 L] int64) for :attr:`KernelScene.emitter_query`; triangle lights: each
    triangle enlarged about its centroid by 3 ``margin`` ([L, 3, 3], [L])."""
    corner, edge_u, edge_v = (t.detach().double().numpy() for t in (lights.corner, lights.edge_u, lights.edge_v))
    if isinstance(lights, TriangleLights):  # each triangle enlarged about its centroid
        vertices = np.stack([corner, corner + edge_u, corner + edge_v], axis=1)  # [L, 3, 3]
        centroid = vertices.mean(axis=1, keepdims=True)
        enlarged = centroid + (1 + 3 * margin) * (vertices - centroid)
        return enlarged.astype(np.float32), np.arange(lights.count, dtype=np.int64)
    corner = corner - margin * (edge_u + edge_v)
    edge_u, edge_v = (1 + 2 * margin) * edge_u, (1 + 2 * margin) * edge_v
    first = np.stack([corner, corner + edge_u, corner + edge_u + edge_v], axis=1)
    second = np.stack([corner, corner + edge_u + edge_v, corner + edge_v], axis=1)
    triangles = np.stack([first, second], axis=1).reshape(-1, 3, 3)
    return triangles.astype(np.float32), np.repeat(np.arange(lights.count, dtype=np.int64), 2)


def compiled_plan(scene: Any, techniques: Sequence[Any], emitter_query: bool | None = None) -> CompiledPlan | None:
    """A :class:`CompiledPlan` for the techniques in the scene, or None (the torch path; see the
    module docstring for when; also when a technique's pdf must carry a gradient). ``emitter_query``:
    None -- from EMITTER_QUERY_FROM emitters on; True / False -- always / never (tests, benchmarks)."""
    if render_path() != "compiled" or not techniques:
        return None
    if any(_needs_gradients(technique) for technique in techniques):
        return None
    make_kernel_scene = getattr(scene, "kernel_scene", None)
    if make_kernel_scene is None:
        return None
    forms = []
    emitter_lights = None
    for technique in techniques:
        form_of = getattr(technique, "kernel_form", None)
        form = form_of() if callable(form_of) else None
        if form is None or not callable(getattr(technique, "kernel_uniforms", None)):
            return None
        if form.code != TECHNIQUE_BSDF:
            if not isinstance(technique, LightMixtureTechnique):
                return None
            lights = technique.point_sampler.lights
            if emitter_lights is None:
                emitter_lights = lights
            elif not _same_lights(emitter_lights, lights):
                return None
        forms.append(form)
    kernel_scene = make_kernel_scene()
    if kernel_scene is None:
        return None
    if emitter_lights is None:
        emitter_lights = kernel_scene.lights
    elif not _are_scene_lights(emitter_lights, kernel_scene.lights):
        return None
    return CompiledPlan(kernel_scene, techniques, forms, emitter_lights, emitter_query=emitter_query)
