"""Direct-illumination integrand assembly: ``(f, pdf, counts)`` for the estimators.

The integration problem of a pixel is the direct illumination at its shading point x,
``F = integral over the sphere of f(w) dw`` (solid angle at x, the one measure of all pdfs) with

    f(w) = Le(y(w), -w) * brdf(x, wo, w) * max(0, n . w),

where y(w) is the CLOSEST surface hit along w (paper Sec. 8.2: F_DI = int Le B V G dy, here
changed to solid angle, G dy = cos dw). Le is the light's radiance if y lies on a light and the
ray arrives on its emitting side, else 0. f depends on the direction only, so a light sample and
a BSDF sample along the same direction get the same f; a BSDF sample that misses every light is
a legal sample with f = 0 and is kept (Sec. 7.3).

The boundary to scenes and techniques is declared, not discovered:

* a scene is an :class:`IntegrandScene` (``lights``, the first-light-hit query, ray workers);
* a technique is a :class:`~mislab.techniques.protocols.DirectionTechnique`; one that declares a
  :class:`~mislab.techniques.protocols.CompiledTechnique` form takes the compiled path
  (:mod:`mislab.scenes.compiled`: one numba kernel per pixel block, GIL released) when all do; otherwise
  a :class:`~mislab.techniques.protocols.LightMixtureTechnique` takes the torch fast path (pdfs of
  all techniques sharing a point sampler from one ``pdf_per_light`` evaluation, grouped by the
  samplers' declared ``group_key``);
* per-light problems (:func:`sample_per_light_problems`) wrap the one-problem path per light (compiled:
  a block's L problems in one kernel call, :class:`mislab.scenes.compiled.CompiledProblems`);
* pixel blocks and their threads are scheduled by :func:`mislab.parallel.map_blocks`.
"""

from __future__ import annotations

from typing import Any, Protocol, Sequence

import torch
from torch import Tensor

from mislab.parallel import map_blocks
from mislab.scenes.compiled import compiled_plan, compiled_problems
from mislab.techniques.bsdf import brdf_lobe
from mislab.techniques.geometry import (EmitterCrossings, LightHits, QuadLights, ShadingPoints, TriangleLights,
                                        emitter_crossings, intersect_lights)
from mislab.techniques.protocols import LightMixtureTechnique, check_points_directions
from mislab.techniques.registry import make_technique, per_light_spec

__all__ = ["IntegrandScene", "evaluate_direct_integrand", "sample_direct_illumination", "sample_per_light_problems",
           "make_scene_techniques", "make_per_light_techniques"]


class IntegrandScene(Protocol):
    """What the assembly needs from a scene (:class:`mislab.scenes.scene.Scene` implements it).

    lights:      the emitters (QuadLights, float64), which are also geometry;
    bounds:      [2, 3] box of all geometry (techniques with spatial tables are built over it);
    ray_workers: ray-tracing processes, the default number of pixel-block threads;
    """

    lights: QuadLights
    bounds: Tensor
    ray_workers: int

    def first_hit_light(self, position: Tensor, normal: Tensor, directions: Tensor) -> Tensor:
        """[P, S] long: the light whose EMITTING side the ray from each point first hits, or -1
        (position, normal [P, 3]; directions [P, S, 3] unit; rays with n . w <= 0 give -1)."""

    def prepare_concurrent_queries(self) -> None:
        """Get ready for ``ray_workers`` threads querying at once (before the block threads start)."""

    # Optional: ``kernel_scene() -> mislab.scenes.compiled.KernelScene | None`` -- what the compiled path
    # needs (an embree scene of the same triangles); a scene without it gets the torch path.


def _check_counts(counts: Sequence[int], technique_count: int) -> list[int]:
    counts = [int(c) for c in counts]
    if len(counts) != technique_count:
        raise ValueError(f"counts: expected {technique_count} entries (one per technique), got {len(counts)}")
    if any(c < 0 for c in counts) or sum(counts) == 0:
        raise ValueError(f"counts: expected non-negative sample counts with a positive sum, got {counts}")
    return counts


def evaluate_direct_integrand(scene: IntegrandScene, points: ShadingPoints, directions: Tensor,
                              light: int | None = None) -> Tensor:
    """f(w) at the given directions (see the module docstring): [P, S, 3] RGB.

    points: P shading points; directions: [P, S, 3] unit (solid angle at the point).
    light: None for the whole f; a light index for light ``light``'s problem (f restricted to the
    directions whose closest hit is that light).
    """
    if directions.ndim != 3 or directions.shape[0] != points.count or directions.shape[-1] != 3:
        raise ValueError(f"directions: expected [P={points.count}, S, 3], got {tuple(directions.shape)}")
    return _integrand(scene, points, directions, light)


def _integrand(scene: IntegrandScene, points: ShadingPoints, directions: Tensor, light: int | None) -> Tensor:
    hit_light = scene.first_hit_light(points.position, points.normal, directions)  # [P, S]
    if light is not None:  # light l's problem: only light l's contribution
        hit_light = torch.where(hit_light == light, hit_light, torch.full_like(hit_light, -1))
    return _integrand_from_hits(scene, points, directions, hit_light)


def _integrand_from_hits(scene: IntegrandScene, points: ShadingPoints, directions: Tensor, hit_light: Tensor) -> Tensor:
    """f [P, S, 3] from the closest-hit light of every direction (``hit_light`` [P, S], -1: none)."""
    dtype = directions.dtype
    seen = hit_light >= 0
    # Le of the closest-hit light, 0 for misses: row L of the padded table is the zero radiance
    radiance = torch.cat([scene.lights.radiance.to(dtype), torch.zeros(1, 3, dtype=dtype)])
    emitted = radiance[torch.where(seen, hit_light, scene.lights.count)]  # [P, S, 3]
    # scalar part brdf * cos (the BRDF is a scalar lobe times the RGB albedo); directions that were not
    # traced (n . w <= 0 or not finite) have light -1, so the torch.where drops any NaN from them
    cosine = torch.bmm(directions, points.normal[:, :, None]).squeeze(-1)  # [P, S]
    lobe = brdf_lobe(points, directions, cosine)
    scalar = torch.where(seen & (cosine > 0), lobe * cosine, torch.zeros((), dtype=dtype))
    return emitted * scalar[..., None] * points.albedo[:, None, :].to(dtype)


def _draw(techniques: Sequence[Any], points: ShadingPoints, counts: list[int], iterations: int,
          generator: torch.Generator) -> Tensor:
    """Directions [P, K, M, 3], technique-by-technique within each iteration."""
    blocks = []
    for technique, count in zip(techniques, counts):
        if count == 0:
            continue
        drawn = technique.sample(points, count * iterations, generator)  # iid, so one call for all K
        if drawn.shape != (points.count, count * iterations, 3):
            raise ValueError(f"techniques: {getattr(technique, 'name', technique)!r}.sample returned shape "
                             f"{tuple(drawn.shape)}, expected {(points.count, count * iterations, 3)}")
        blocks.append(drawn.reshape(points.count, iterations, count, 3))
    return torch.cat(blocks, dim=2)


def _same_lights(a, b) -> bool:
    if type(a) is not type(b):
        return False
    return a is b or all(torch.equal(x, y) for x, y in zip((a.corner, a.edge_u, a.edge_v), (b.corner, b.edge_u, b.edge_v)))


def _all_pdfs(techniques: Sequence[Any], points: ShadingPoints, directions: Tensor) -> Tensor:
    """pdf [P, K, M, N] of every technique at every sample (solid angle).

    :class:`LightMixtureTechnique` s are evaluated together: the ray/light intersections ONCE per
    set of lights, ``pdf_per_light`` [P, S, L] once per group of point samplers with equal
    ``group_key`` over equal lights, and the techniques' pdfs sum_l w_l(x) p_l(w) as one batched
    matmul [P, S, L] x [P, L, n]. Other techniques call their own ``pdf``.
    """
    points_count, iterations, samples, _ = directions.shape
    flat = directions.reshape(points_count, iterations * samples, 3)
    columns: list[Tensor | None] = [None] * len(techniques)
    hit_sets: list[tuple[QuadLights, LightHits]] = []
    groups: list[tuple[Any, Any, list[int]]] = []  # (group key, sampler, technique numbers)
    for number, technique in enumerate(techniques):
        if not isinstance(technique, LightMixtureTechnique):
            columns[number] = technique.pdf(points, flat)
            continue
        sampler = technique.point_sampler
        for group_key, group_sampler, members in groups:
            if group_key == sampler.group_key and _same_lights(group_sampler.lights, sampler.lights):
                members.append(number)
                break
        else:
            groups.append((sampler.group_key, sampler, [number]))
    if groups and flat.shape[0] > 0:
        check_points_directions(points, flat)
    for _, sampler, members in groups:
        lights = sampler.lights_for(points)
        for known_lights, known_hits in hit_sets:
            if _same_lights(known_lights, lights):
                hits = known_hits
                break
        else:
            if isinstance(lights, TriangleLights):  # the crossed emitters only (embree query), [P, S, H]
                hits = emitter_crossings(points.position, flat, lights)
            else:
                hits = intersect_lights(points.position, flat, lights)
            hit_sets.append((lights, hits))
        if isinstance(hits, EmitterCrossings):  # sum_h w_{l_h}(x) p_h(w) per technique, no [P, S, L]
            density = sampler.pdf_per_crossing(points, flat, hits)  # [P, S, H]
            for number in members:
                weights = hits.gather(techniques[number].light_weights(points).to(density.dtype))
                columns[number] = (density * weights).sum(-1)
            continue
        per_light = sampler.pdf_per_light(points, flat, hits)  # [P, S, L]
        weights = torch.stack([techniques[number].light_weights(points) for number in members], dim=-1)  # [P, L, n]
        combined = torch.bmm(per_light, weights.to(per_light.dtype))  # [P, S, n]: sum_l w_l(x) p_l(w)
        for position, number in enumerate(members):
            columns[number] = combined[..., position]
    return torch.stack([column.reshape(points_count, iterations, samples) for column in columns], dim=-1)


def _sample_block(scene: IntegrandScene, points: ShadingPoints, techniques: Sequence[Any], counts: list[int],
                  iterations: int, generator: torch.Generator, light: int | None = None,
                  out: tuple[Tensor, Tensor] | None = None) -> tuple[Tensor, Tensor]:
    """(f [P, K, M, 3], pdf [P, K, M, N]) of one block of pixels on the torch path (arguments validated; the
    compiled path's blocks: :class:`mislab.scenes.compiled.PlanBlocks`); ``light``: light ``light``'s problem
    (f restricted to it). ``out``: (f, pdf) to write into (contiguous, those shapes), returned."""
    directions = _draw(techniques, points, counts, iterations, generator)  # [P, K, M, 3]
    pdf = _all_pdfs(techniques, points, directions)
    flat = directions.reshape(points.count, directions.shape[1] * directions.shape[2], 3)
    f = _integrand(scene, points, flat, light).reshape(*directions.shape[:3], 3)
    if out is not None:
        out[0].copy_(f)
        out[1].copy_(pdf)
        return out
    return f, pdf


def _check_run(iterations: int, generator: torch.Generator, block_samples: int, workers: int | None,
               scene: IntegrandScene) -> int:
    if not isinstance(iterations, int) or iterations < 1:
        raise ValueError(f"iterations: expected an integer >= 1, got {iterations!r}")
    if not isinstance(generator, torch.Generator):
        raise ValueError(f"generator: expected a torch.Generator, got {type(generator).__name__}")
    if not isinstance(block_samples, int) or block_samples < 1:
        raise ValueError(f"block_samples: expected an integer >= 1, got {block_samples!r}")
    if workers is None:
        workers = scene.ray_workers
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers: expected an integer >= 1, got {workers!r}")
    return workers


def _outputs(out: tuple[Tensor, Tensor] | None, f_shape: tuple[int, ...], pdf_shape: tuple[int, ...],
             dtype: torch.dtype) -> tuple[Tensor, Tensor]:
    """The pipeline's outputs (f, pdf): ``out`` checked (ValueError naming it: contiguous tensors of those
    shapes and the points' dtype), or new tensors."""
    if out is None:
        return torch.empty(f_shape, dtype=dtype), torch.empty(pdf_shape, dtype=dtype)
    if not (isinstance(out, (tuple, list)) and len(out) == 2):
        raise ValueError(f"out: expected a pair (f, pdf) of tensors, got {type(out).__name__}")
    for name, tensor, shape in (("f", out[0], f_shape), ("pdf", out[1], pdf_shape)):
        if not isinstance(tensor, Tensor) or tuple(tensor.shape) != shape or tensor.dtype != dtype \
                or not tensor.is_contiguous():
            got = (f"{tensor.dtype} {tuple(tensor.shape)}, contiguous {tensor.is_contiguous()}"
                   if isinstance(tensor, Tensor) else type(tensor).__name__)
            raise ValueError(f"out: {name} must be a contiguous {dtype} tensor of shape {shape}, got {got}")
    return out[0], out[1]


def _in_blocks(scene: IntegrandScene, points: ShadingPoints, block_function, samples_per_pixel: int,
               generator: torch.Generator, block_samples: int, workers: int,
               compiled: bool = False, outputs: tuple[Tensor, Tensor] | None = None) -> tuple[Tensor, Tensor]:
    """Run ``block_function(points of a block, generator) -> (f, pdf)`` over pixel blocks of about
    ``block_samples`` samples (at least one pixel) on ``workers`` threads; concatenated results.
    ``compiled``: every block takes the compiled path (it traces in the calling thread, GIL released:
    no ray-tracing helper processes are started); ``block_function(rows, generator, first_point)`` then
    renders the points ``rows`` (a slice) into their rows of ``outputs`` itself (the render's
    :class:`~mislab.scenes.compiled.PlanBlocks`), and a part of a block gets the block's numbers, so the
    last blocks are cut for the threads to end together. ``outputs``: (f, pdf) of all the points (first
    dimension P, contiguous): each block writes its rows in place (``block_function(points, generator,
    out=(f[rows], pdf[rows]))``) and they are returned -- no concatenation (a serial copy of every
    output after the threads: ~10% of the compiled path's time, measured)."""
    block_pixels = max(1, block_samples // samples_per_pixel)
    before_threads = None if compiled else scene.prepare_concurrent_queries
    if compiled:  # every block's kernel seeds drawn before the threads start (block_seed)
        map_blocks(block_function, points.count, block_pixels, generator, workers=workers, torch_threads=1,
                   split_tail=True, block_state=block_function.block_seed)
        return outputs
    if outputs is not None:
        map_blocks(lambda rows, block_generator: block_function(points.index(rows), block_generator,
                                                                out=(outputs[0][rows], outputs[1][rows])),
                   points.count, block_pixels, generator, workers=workers, torch_threads=1,
                   before_threads=before_threads)
        return outputs
    results = map_blocks(lambda rows, block_generator: block_function(points.index(rows), block_generator),
                         points.count, block_pixels, generator, workers=workers, torch_threads=1,
                         before_threads=before_threads)
    if len(results) == 1:
        return results[0]
    return torch.cat([result[0] for result in results]), torch.cat([result[1] for result in results])


def sample_direct_illumination(scene: IntegrandScene, points: ShadingPoints, techniques: Sequence[Any],
                               counts: Sequence[int], iterations: int, generator: torch.Generator,
                               block_samples: int = 32768, workers: int | None = None,
                               out: tuple[Tensor, Tensor] | None = None):
    """Draw samples and assemble ``(f, pdf, counts)`` for the estimators (one problem per pixel).

    scene:      an :class:`IntegrandScene` (rays are traced in it).
    points:     P shading points (e.g. a chunk of ``scene.shading_points().points``).
    techniques: N DirectionTechniques (``sample(points, count, generator) -> [P, count, 3]``,
                ``pdf(points, directions [P, S, 3]) -> [P, S]``, solid angle), e.g. from
                :func:`make_scene_techniques`.
    counts:     n_1..n_N samples per technique per iteration; M = sum(counts).
    iterations: K >= 1.
    generator:  torch.Generator for all random numbers.

    Returns ``(f [P, K, M, 3] (RGB), pdf [P, K, M, N], counts)``. Within an iteration the M samples
    are ordered technique by technique (n_1 of technique 1, then n_2 of technique 2, ...). Every
    technique's pdf is evaluated at every sample. Samples with f = 0 (occluded, BSDF misses, below
    the horizon) are kept.

    block_samples: the pixels are processed in blocks of about this many samples (P_block * K * M,
                at least one pixel), :func:`mislab.parallel.map_blocks`: the [P, S, L] temporaries of
                a block stay cache-sized, much faster in eager torch than one big batch. With more
                than one block, block b draws from its own generator seeded by ``generator``, so the
                result depends on P, K, M, block_samples and the seed -- NOT on ``workers``.
    workers:    blocks processed at once by this many threads (default ``scene.ray_workers``); each
                runs the whole pipeline on its blocks and traces on its own ray-tracing helper.

    out:        optional (f, pdf), contiguous tensors of the result's shapes and the points' dtype, written
                and returned (a caller rendering chunk after chunk reuses its buffers: fresh outputs cost
                a page fault per 4 KiB on first write, ~0.8 us each here -- ~10% of the compiled path's
                time for float64 outputs, measured).

    Memory: the outputs, P * K * M * (3 + N) numbers of the points' dtype, plus per worker the
    temporaries of one block (~block_samples * (L + a few) * 3 numbers). Chunk pixels so that
    P * K * M stays near 1-4 million (e.g. P = 4096 pixels for K = 20 iterations of M = 2 samples).

    Paths: the compiled path (:mod:`mislab.scenes.compiled`) whenever every technique declares a
    compiled form (every built-in technique does), else the torch path (the reference implementation).
    The compiled path draws its own uniforms (one seed per block from the block's generator), so for
    the same seed its samples differ from the torch path's; it gives the same distribution (and the
    same numbers for the same uniforms: tests/test_render_kernels.py).

    Cost (staircase-2, 6 lights, Trained + Uniform spherical, float64, 1 worker, scripts/bench_render.py
    --pixels 16384, load 0.3-0.8): compiled ~120 ns of process CPU per sample -- preparation 3-6 (seed,
    light selections), sampling and every pdf 65-69, shadow rays + f 48-53 (thread CPU, best..worst of 5
    rounds); the torch path 1.26-1.34 us (`--path torch --pixels 4096`).
    """
    workers = _check_run(iterations, generator, block_samples, workers, scene)
    techniques = list(techniques)
    counts = _check_counts(counts, len(techniques))
    plan = compiled_plan(scene, techniques)

    def torch_block(sub: ShadingPoints, block_generator: torch.Generator, out=None) -> tuple[Tensor, Tensor]:
        return _sample_block(scene, sub, techniques, counts, iterations, block_generator, out=out)

    shapes = ((points.count, iterations, sum(counts), 3), (points.count, iterations, sum(counts), len(techniques)))
    outputs = None
    if plan is not None or out is not None:  # compiled: the blocks write into the outputs
        outputs = _outputs(out, *shapes, points.position.dtype)
    # compiled: the blocks' kernel calls, what they share prepared once
    block = plan.blocks(points, counts, iterations, out=outputs) if plan is not None else torch_block
    f, pdf = _in_blocks(scene, points, block, iterations * sum(counts), generator, block_samples, workers,
                        compiled=plan is not None, outputs=outputs if plan is not None else None)
    if plan is None and outputs is not None:  # the torch path's concatenated blocks, into ``out``
        outputs[0].copy_(f)
        outputs[1].copy_(pdf)
        f, pdf = outputs
    return f, pdf, counts


def sample_per_light_problems(scene: IntegrandScene, points: ShadingPoints,
                              techniques_per_light: Sequence[Sequence[Any]], counts: Sequence[int], iterations: int,
                              generator: torch.Generator, block_samples: int = 32768, workers: int | None = None,
                              out: tuple[Tensor, Tensor] | None = None):
    """:func:`sample_direct_illumination` for L problems per pixel, one per light (Veach, Sec. 8.4:
    each light's illumination estimated separately, then added).

    techniques_per_light: L lists of N techniques (list l: light l's problem, e.g. from
    :func:`make_per_light_techniques`). Problem (p, l) has f restricted to light l and samples
    drawn by light l's techniques; within a pixel block the problems draw light by light from the
    block's generator (compiled path: one kernel call renders a block's L problems,
    :class:`mislab.scenes.compiled.CompiledProblems`). Returns ``(f [P, L, K, M, 3], pdf [P, L, K, M, N], counts)``; blocks hold
    about ``block_samples`` samples of all L problems together. ``out``: optional (f, pdf) to write into,
    as in :func:`sample_direct_illumination`.
    """
    workers = _check_run(iterations, generator, block_samples, workers, scene)
    groups = [list(group) for group in techniques_per_light]
    if len(groups) != scene.lights.count:
        raise ValueError(f"techniques_per_light: needs one technique list per light ({scene.lights.count}), "
                         f"got {len(groups)}")
    technique_count = len(groups[0])
    if any(len(group) != technique_count for group in groups):
        raise ValueError("techniques_per_light: every light needs the same number of techniques")
    counts = _check_counts(counts, technique_count)
    plans = [compiled_plan(scene, group) for group in groups]  # (over the same lights: one emitter table)
    # compiled: every light's problem of a block in one kernel call (one set-up per block, not one per light)
    problems = compiled_problems(plans, range(len(groups)))

    def torch_block(sub: ShadingPoints, block_generator: torch.Generator, out=None) -> tuple[Tensor, Tensor]:
        if out is not None:  # each light's problem written in place into its rows of the outputs
            for light, group in enumerate(groups):
                _sample_block(scene, sub, group, counts, iterations, block_generator, light=light,
                              out=(out[0][:, light], out[1][:, light]))
            return out
        results = [_sample_block(scene, sub, group, counts, iterations, block_generator, light=light)
                   for light, group in enumerate(groups)]
        return torch.stack([r[0] for r in results], dim=1), torch.stack([r[1] for r in results], dim=1)

    samples_per_pixel = iterations * sum(counts) * len(groups)
    compiled = all(plan is not None for plan in plans)
    shapes = ((points.count, len(groups), iterations, sum(counts), 3),
              (points.count, len(groups), iterations, sum(counts), technique_count))
    outputs = None
    if compiled or out is not None:  # compiled: no stack per block, no concatenation of the blocks
        outputs = _outputs(out, *shapes, points.position.dtype)
    if problems is not None:  # the blocks' kernel calls, what they share prepared once
        block = problems.blocks(points, counts, iterations, out=outputs)
    elif compiled:  # the plans differ in more than their selections: each light's problem by its own calls, in order
        block = _ProblemByProblem([plan.blocks(points, counts, iterations, light=light,
                                               out=(outputs[0][:, light], outputs[1][:, light]))
                                   for light, plan in enumerate(plans)])
    else:
        block = torch_block
    f, pdf = _in_blocks(scene, points, block, samples_per_pixel, generator, block_samples, workers,
                        compiled=compiled, outputs=outputs if compiled else None)
    if not compiled and outputs is not None:  # the torch path's concatenated blocks, into ``out``
        outputs[0].copy_(f)
        outputs[1].copy_(pdf)
        f, pdf = outputs
    return f, pdf, counts


class _ProblemByProblem:
    """The per-light problems' block calls when their plans cannot share one kernel call: each light's
    :class:`~mislab.scenes.compiled.PlanBlocks` in light order, drawing from the block's generator in turn."""

    def __init__(self, calls: Sequence[Any]) -> None:
        self.calls = list(calls)

    def block_seed(self, generator: torch.Generator) -> list:
        return [calls.block_seed(generator) for calls in self.calls]

    def __call__(self, rows: slice, seeds: list, first_point: int = 0) -> None:
        for calls, seed in zip(self.calls, seeds):
            calls(rows, seed, first_point)


def make_scene_techniques(scene: IntegrandScene, specs: Sequence[Any], generator: torch.Generator | None = None,
                          dtype: torch.dtype = torch.float64, path: str = "techniques") -> list[Any]:
    """The N techniques of ``specs`` (``TECHNIQUES`` specs) over all of ``scene.lights``.

    generator: training randomness for trained / nomax selections; path: the specs' key path in
    error messages (``<path>.<i>``).
    """
    lights = scene.lights.to(dtype)
    bounds = scene.bounds.to(dtype)
    return [make_technique(spec, lights, bounds, generator, path=f"{path}.{i}") for i, spec in enumerate(specs)]


def make_per_light_techniques(scene: IntegrandScene, specs: Sequence[Any], generator: torch.Generator | None = None,
                              dtype: torch.dtype = torch.float64, path: str = "techniques") -> list[list[Any]]:
    """L lists of N techniques: list l holds light l's problem, where each spec becomes its
    per-light form (the registry's ``per_light``: a ``light`` spec becomes ``single-light`` l, the
    selection being meaningless for one light); other specs (``bsdf``, ``single-light``) as given."""
    lights = scene.lights.to(dtype)
    bounds = scene.bounds.to(dtype)
    return [[make_technique(per_light_spec(spec, light, f"{path}.{i}"), lights, bounds, generator,
                           path=f"{path}.{i}")
             for i, spec in enumerate(specs)] for light in range(scene.lights.count)]
