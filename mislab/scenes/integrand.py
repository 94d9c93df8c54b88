"""Direct-illumination integrand assembly: ``(f, pdf, counts)`` for the estimators (DESIGN.md).

The integration problem of a pixel is the direct illumination at its shading point x,
``F = integral over the sphere of f(w) dw`` (solid angle at x, the one measure of all pdfs) with

    f(w) = Le(y(w), -w) * brdf(x, wo, w) * max(0, n . w),

where y(w) is the CLOSEST surface hit along w (paper Sec. 8.2: F_DI = int Le B V G dy, here
changed to solid angle, G dy = cos dw). Le is the light's radiance if y lies on a light and the
ray arrives on its emitting side, else 0. f depends on the direction only, so a light sample and
a BSDF sample along the same direction get the same f; a BSDF sample that misses every light is
a legal sample with f = 0 and is kept (Sec. 7.3).
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np
import torch
from torch import Tensor

from mislab.techniques.bsdf import brdf_lobe
from mislab.techniques.geometry import ShadingPoints

__all__ = ["evaluate_direct_integrand", "sample_direct_illumination", "make_scene_techniques"]


def _check_counts(counts: Sequence[int], technique_count: int) -> list[int]:
    counts = [int(c) for c in counts]
    if len(counts) != technique_count:
        raise ValueError(f"counts: expected {technique_count} entries (one per technique), got {len(counts)}")
    if any(c < 0 for c in counts) or sum(counts) == 0:
        raise ValueError(f"counts: expected non-negative sample counts with a positive sum, got {counts}")
    return counts


def evaluate_direct_integrand(scene, points: ShadingPoints, directions: Tensor,
                              per_light: bool = False) -> Tensor:
    """f(w) at the given directions (see the module docstring).

    points: P shading points; directions: [P, S, 3] unit (solid angle at the point).
    Returns [P, S, 3] RGB, or with ``per_light`` [P, L, S, 3] where entry l keeps only the
    contribution of light l (f restricted to the directions whose closest hit is light l).
    Closest-hit rays via the scene's embree tracer (chunked, ``scene.tracer.workers`` processes).
    """
    if directions.ndim != 3 or directions.shape[0] != points.count or directions.shape[-1] != 3:
        raise ValueError(f"directions: expected [P={points.count}, S, 3], got {tuple(directions.shape)}")
    light = _first_hit_light(scene, points, directions)  # [P, S]
    return _integrand_from_hits(scene, points, directions, light, per_light)


def _first_hit_light(scene, points: ShadingPoints, directions: Tensor) -> Tensor:
    """Same result as ``scene.first_hit_light(points.position, points.normal, directions)`` ([P, S] long,
    -1: no light's emitting side seen), without compacting the traced rays: every ray is traced
    (rays below the horizon, a few percent, are traced and then discarded; non-finite directions are
    replaced by the normal first) so no boolean indexing of [P, S, 3] tensors is needed. Falls back to
    the scene's method for scene objects without an embree tracer."""
    tracer = getattr(scene, "tracer", None)
    triangle_light = getattr(scene, "_triangle_light_padded", None)
    light_normals = getattr(scene, "_light_normals_f32", None)
    if tracer is None or triangle_light is None or light_normals is None:
        return scene.first_hit_light(points.position, points.normal, directions)
    points_count, sample_count = directions.shape[:2]
    directions32 = directions.to(torch.float32)
    normal32 = points.normal.to(torch.float32)
    traced = (torch.bmm(directions, points.normal[:, :, None].to(directions.dtype)).squeeze(-1) > 0)  # NaN: False
    # ray directions and origins are data for embree (no gradient flows through a hit index): detached,
    # so tracing works under any grad mode (directions from learned techniques require grad)
    ray_directions = torch.where(traced[..., None], directions32, normal32[:, None, :]).reshape(-1, 3).detach().numpy()
    origins = points.position.to(torch.float32)[:, None, :].expand(points_count, sample_count, 3).reshape(-1, 3)
    triangle = tracer.first_hit(origins.detach().numpy(), ray_directions)
    light = torch.from_numpy(triangle_light[triangle].astype(np.int64, copy=False)).reshape(points_count, sample_count)
    seen = light >= 0
    # emitting side only: w . n_light < 0 (float32, as the scene's method)
    facing = (directions32 * torch.from_numpy(light_normals)[light.clamp(min=0)]).sum(-1) < 0
    return torch.where(traced & seen & facing, light, torch.full((), -1, dtype=torch.int64))


def _integrand_from_hits(scene, points: ShadingPoints, directions: Tensor, light: Tensor, per_light: bool) -> Tensor:
    dtype = directions.dtype
    seen = light >= 0
    # Le of the closest-hit light, 0 for misses: row L of the padded table is the zero radiance
    radiance = torch.cat([scene.lights.radiance.to(dtype), torch.zeros(1, 3, dtype=dtype)])
    emitted = radiance[torch.where(seen, light, scene.lights.count)]  # [P, S, 3]
    # scalar part brdf * cos (the BRDF is a scalar lobe times the RGB albedo); directions that were not
    # traced (n . w <= 0 or not finite) have light -1, so the torch.where drops any NaN from them
    cosine = torch.bmm(directions, points.normal[:, :, None]).squeeze(-1)  # [P, S]
    lobe = brdf_lobe(points, directions, cosine)
    scalar = torch.where(seen & (cosine > 0), lobe * cosine, torch.zeros((), dtype=dtype))
    f = emitted * scalar[..., None] * points.albedo[:, None, :].to(dtype)
    if not per_light:
        return f
    light_ids = torch.arange(scene.lights.count)[None, :, None]  # [1, L, 1]
    mask = light[:, None, :] == light_ids  # [P, L, S]
    return torch.where(mask[..., None], f[:, None], torch.zeros((), dtype=dtype))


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
    return a is b or all(torch.equal(x, y) for x, y in zip((a.corner, a.edge_u, a.edge_v), (b.corner, b.edge_u, b.edge_v)))


def _sampler_key(sampler) -> tuple:
    """Point samplers with equal keys (and equal lights) give identical ``pdf`` values: the built-in
    samplers are equivalent when their class and scalar options agree; any other sampler (e.g. a
    subclass with learned parameters) only equals itself."""
    from mislab.techniques.light_points import ParallelSampler, SphericalSampler, UniformAreaSampler

    if type(sampler) in (UniformAreaSampler, SphericalSampler, ParallelSampler):
        options = tuple(sorted((k, v) for k, v in vars(sampler).items() if isinstance(v, (int, float, str, bool))))
        return (type(sampler), options)
    return ("object", id(sampler))


def _all_pdfs(techniques: Sequence[Any], points: ShadingPoints, directions: Tensor) -> Tensor:
    """pdf [P, K, M, N] of every technique at every sample (solid angle).

    Light techniques (those with ``point_sampler`` and ``light_weights``, i.e. LightTechnique and
    SingleLightTechnique) are evaluated together: the ray/light intersections are computed ONCE per
    set of lights, each distinct point sampler's per-light density p_l(w) [P, S, L] once, and the
    techniques' pdfs sum_l w_l(x) p_l(w) as one batched matmul [P, S, L] x [P, L, n]. Other
    techniques call their own ``pdf``. Identical values to calling every technique's ``pdf``.
    """
    from mislab.techniques.geometry import intersect_lights

    points_count, iterations, samples, _ = directions.shape
    flat = directions.reshape(points_count, iterations * samples, 3)
    columns: list[Tensor | None] = [None] * len(techniques)
    hit_sets: list[tuple[Any, Any]] = []  # (lights, LightHits)
    groups: list[tuple[tuple, Any, list[int]]] = []  # (key, sampler, technique numbers)
    for number, technique in enumerate(techniques):
        sampler = getattr(technique, "point_sampler", None)
        if sampler is None or not hasattr(technique, "light_weights"):
            columns[number] = technique.pdf(points, flat)
            continue
        key = _sampler_key(sampler)
        for group_key, group_sampler, members in groups:
            if group_key == key and _same_lights(group_sampler.lights, sampler.lights):
                members.append(number)
                break
        else:
            groups.append((key, sampler, [number]))
    if groups and flat.shape[0] > 0:
        from mislab.techniques.light_selection import _check_points_directions

        _check_points_directions(points, flat)
    for _, sampler, members in groups:
        lights = sampler.lights_for(points)
        for known_lights, known_hits in hit_sets:
            if _same_lights(known_lights, lights):
                hits = known_hits
                break
        else:
            hits = intersect_lights(points.position, flat, lights)
            hit_sets.append((lights, hits))
        per_light = sampler.pdf(points, flat, hits)  # [P, S, L]
        weights = torch.stack([techniques[number].light_weights(points) for number in members], dim=-1)  # [P, L, n]
        combined = torch.bmm(per_light, weights.to(per_light.dtype))  # [P, S, n]: sum_l w_l(x) p_l(w)
        for position, number in enumerate(members):
            columns[number] = combined[..., position]
    return torch.stack([column.reshape(points_count, iterations, samples) for column in columns], dim=-1)


def sample_direct_illumination(scene, points: ShadingPoints, techniques, counts: Sequence[int], iterations: int,
                               generator: torch.Generator, per_light: bool = False, block_samples: int = 32768,
                               workers: int | None = None):
    """Draw samples and assemble ``(f, pdf, counts)`` for the estimators (DESIGN.md contract).

    scene:      :class:`mislab.scenes.scene.Scene` (rays are traced in it).
    points:     P shading points (e.g. a chunk of ``scene.shading_points().points``).
    techniques: N DirectionTechniques (``sample(points, count, generator) -> [P, count, 3]``,
                ``pdf(points, directions [P, S, 3]) -> [P, S]``, solid angle). With ``per_light``,
                a sequence of L such lists (one per light: techniques[l][i] is technique i of
                light l's problem, e.g. from :func:`make_scene_techniques`).
    counts:     n_1..n_N samples per technique per iteration; M = sum(counts).
    iterations: K >= 1.
    generator:  torch.Generator for all random numbers.

    Returns ``(f, pdf, counts)``:
      * per_light=False: f [P, K, M, 3] (RGB), pdf [P, K, M, N];
      * per_light=True (Veach: each light's illumination estimated separately, then added):
        f [P, L, K, M, 3], pdf [P, L, K, M, N], where problem (p, l) has f restricted to light l
        and samples drawn by light l's techniques.
    Within an iteration the M samples are ordered technique by technique (n_1 of technique 1,
    then n_2 of technique 2, ...). Every technique's pdf is evaluated at every sample.
    Samples with f = 0 (occluded, BSDF misses, below the horizon) are kept.

    block_samples: the pixels are processed in blocks of about this many samples (P_block * K * M,
                at least one pixel): the [P, S, L] temporaries of a block stay cache-sized, which is
                much faster in eager torch than one big batch. With more than one block, block b draws
                from its own generator seeded by ``generator`` (one draw per block), so the result
                depends on P, K, M, block_samples and the seed -- NOT on ``workers``. A call with one
                block uses ``generator`` directly.
    workers:    blocks processed at once by this many threads (default ``scene.tracer.workers``).
                With workers > 1 each thread runs the WHOLE pipeline (sampling, pdfs, rays, f) on its
                own blocks under the caller's grad / inference mode (:func:`mislab.parallel.map_in_threads`),
                with torch intra-op threading set to 1 during the call (torch kernels
                release the GIL; torch's own OpenMP threads measured 2-20x slower on the shared
                2-core machine), and traces its rays on its own embree helper process
                (:meth:`RayTracer.concurrent`), so no thread holds the GIL inside embree.

    Memory: the outputs, P * K * M * (3 + N) numbers of the points' dtype (times L with per_light),
    plus per worker the temporaries of one block (~block_samples * (L + a few) * 3 numbers: the
    [block, L] intersection fields). Chunk pixels so that P * K * M stays near 1-4 million: e.g.
    P = 4096 pixels for K = 20 iterations of M = 2 samples, P = 1024 for per_light with L = 4
    lights and K * M = 20 * 2.

    Cost (staircase-2, 6 lights, float64, 1 worker, measured by scripts/bench_render.py on a loaded
    machine): ~1 us per sample -- sampling ~0.4, all pdfs ~0.3-0.5 (one shared ray/light
    intersection + one bmm), closest-hit rays ~0.2 (embree itself ~0.12), f ~0.04.
    """
    if not isinstance(iterations, int) or iterations < 1:
        raise ValueError(f"iterations: expected an integer >= 1, got {iterations!r}")
    if not isinstance(generator, torch.Generator):
        raise ValueError(f"generator: expected a torch.Generator, got {type(generator).__name__}")
    if not isinstance(block_samples, int) or block_samples < 1:
        raise ValueError(f"block_samples: expected an integer >= 1, got {block_samples!r}")
    tracer = getattr(scene, "tracer", None)
    if workers is None:
        workers = getattr(tracer, "workers", 1)
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers: expected an integer >= 1, got {workers!r}")
    if not per_light:
        techniques = list(techniques)
        counts = _check_counts(counts, len(techniques))
    else:
        techniques = [list(group) for group in techniques]
        if len(techniques) != scene.lights.count:
            raise ValueError(f"techniques: per_light needs one technique list per light "
                             f"({scene.lights.count}), got {len(techniques)}")
        technique_count = len(techniques[0])
        if any(len(group) != technique_count for group in techniques):
            raise ValueError("techniques: every light needs the same number of techniques")
        counts = _check_counts(counts, technique_count)
    samples_per_pixel = iterations * sum(counts) * (scene.lights.count if per_light else 1)
    block_pixels = max(1, block_samples // samples_per_pixel)
    starts = list(range(0, points.count, block_pixels))
    if len(starts) <= 1:
        f, pdf = _sample_block(scene, points, techniques, counts, iterations, generator, per_light)
        return f, pdf, counts
    seeds = torch.randint(0, 2**62, (len(starts),), generator=generator).tolist()

    def run(block: int):
        sub = points.index(slice(starts[block], starts[block] + block_pixels))
        return _sample_block(scene, sub, techniques, counts, iterations, torch.Generator().manual_seed(seeds[block]),
                             per_light)

    workers = min(workers, len(starts))
    if workers == 1:
        results = [run(block) for block in range(len(starts))]
    else:
        from mislab.parallel import map_in_threads

        if tracer is not None and hasattr(tracer, "concurrent"):
            tracer.concurrent()
        # the caller's grad / inference mode carries into the threads (a caller's no_grad must hold there)
        results = map_in_threads(run, range(len(starts)), workers, torch_threads=1)
    f = torch.cat([result[0] for result in results])
    pdf = torch.cat([result[1] for result in results])
    return f, pdf, counts


def _sample_block(scene, points: ShadingPoints, techniques, counts: list[int], iterations: int,
                  generator: torch.Generator, per_light: bool) -> tuple[Tensor, Tensor]:
    """(f, pdf) of :func:`sample_direct_illumination` for one block of pixels (arguments validated)."""
    if not per_light:
        directions = _draw(techniques, points, counts, iterations, generator)  # [P, K, M, 3]
        pdf = _all_pdfs(techniques, points, directions)
        flat = directions.reshape(points.count, directions.shape[1] * directions.shape[2], 3)
        f = evaluate_direct_integrand(scene, points, flat).reshape(*directions.shape[:3], 3)
        return f, pdf

    per_light_techniques = techniques
    f_blocks, pdf_blocks = [], []
    for light_number, group in enumerate(per_light_techniques):
        directions = _draw(group, points, counts, iterations, generator)
        pdf_blocks.append(_all_pdfs(group, points, directions))
        flat = directions.reshape(points.count, directions.shape[1] * directions.shape[2], 3)
        light = _first_hit_light(scene, points, flat)
        light = torch.where(light == light_number, light, torch.full_like(light, -1))  # restrict to light l
        f = _integrand_from_hits(scene, points, flat, light, per_light=False)
        f_blocks.append(f.reshape(*directions.shape[:3], 3))
    return torch.stack(f_blocks, dim=1), torch.stack(pdf_blocks, dim=1)


def make_scene_techniques(scene, specs: Sequence[dict], generator: torch.Generator | None = None,
                          per_light: bool = False, dtype: torch.dtype = torch.float64):
    """Instantiate technique specs (mislab.techniques.registry) for a scene.

    per_light=False: list of N techniques over all of ``scene.lights``.
    per_light=True: list of L lists; in light l's list a ``{type: light, point: X}`` spec becomes
    ``{type: single-light, light: l, point: X}`` (selection is meaningless for one light), other
    specs (``bsdf``, ``single-light``) are used as given.
    generator: training randomness for trained / nomax selection.
    """
    from mislab.techniques.registry import make_technique

    lights = scene.lights.to(dtype)
    bounds = scene.bounds.to(dtype)
    if not per_light:
        return [make_technique(spec, lights, bounds, generator, source=f"techniques[{i}]")
                for i, spec in enumerate(specs)]
    groups = []
    for light_number in range(scene.lights.count):
        group = []
        for i, spec in enumerate(specs):
            spec = dict(spec)
            if spec.get("type") == "light":
                spec = {"type": "single-light", "light": light_number,
                        **{k: v for k, v in spec.items() if k not in ("type", "selection", "grid",
                                                                      "training_samples", "floor", "seed")}}
            group.append(make_technique(spec, lights, bounds, generator, source=f"techniques[{i}]"))
        groups.append(group)
    return groups
