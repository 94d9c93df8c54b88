"""Run a rendering experiment: equal-sample pass, equal-time pass, sample-count ladder, outputs.

Pipeline (paper Sec. 8): scene -> one shading point per pixel -> for every *sample group*
(methods with the same techniques, counts and K share the SAME samples) and every chunk of
pixels, draw blocks of iterations and stream them through each method's :class:`Combiner`
-> images -> metrics against the scene's reference -> comparisons (Table 1) -> files.

Timing: a method's ``time_s`` is its group's sampling time (drawing samples and evaluating all
pdfs, paid in full by every method of the group, as if it ran alone) plus the time of its own
combiner calls, on the configured clock (default: CPU time of this process and its ray-tracing
helpers, one torch thread, in-process ray tracing unless ``ray_workers`` says otherwise; wall time is
recorded too). Technique construction (e.g. training the
Trained grid) and the replay pass that computes weight maps are not timed into any method. An
untimed warm-up render precedes the timed passes. Ratios within one run are what count.
"""

from __future__ import annotations

import json
import math
import time
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import ValidationError
from tqdm import tqdm

from mislab.config import ConfigError, validation_error
from mislab.outputs import write_json, write_yaml
from mislab.experiments import metrics, report_data
from mislab.estimators import numba_kernels
from mislab.estimators.registry import check_spec
from mislab.experiments.allocation import WARM_UP_PASS, render_allocated
from mislab.experiments.combine import Combiner, WeightMapAccumulator, has_weight_map
from mislab.experiments.schema import ExperimentConfig, MethodConfig, cross_reference_errors, weighting_context
from mislab.runs import run_info, staged_run
from mislab.scenes.config import parse_scene_config
from mislab.scenes.integrand import (
    make_per_light_techniques,
    make_scene_techniques,
    sample_direct_illumination,
    sample_per_light_problems,
)
from mislab.scenes.reference import load_or_make_reference, reference_settings_from_config
from mislab.scenes.scene import build_scene, default_ray_workers
from mislab.techniques.registry import check_technique_for_scene, seed_form, training_form
from mislab.techniques.table_cache import TableCache, use_table_cache

METRICS_SCHEMA_VERSION = 1


def parse_config(raw: dict[str, Any], model: type[ExperimentConfig] = ExperimentConfig) -> ExperimentConfig:
    """Validate a raw config dict; raises ConfigError naming the failing key (before any work).

    model: the schema (:class:`ExperimentConfig`, or a subclass such as a scene design's config,
    which adds keys and is checked by :func:`check_config` the same way)."""
    # Top-level keys starting with 'x-' only hold YAML anchors (e.g. shared technique lists).
    raw = {key: value for key, value in raw.items() if not str(key).startswith("x-")}
    try:
        config = model.model_validate(raw)
    except ValidationError as error:
        raise validation_error(error) from error
    check_config(config)
    return config


def check_config(config: ExperimentConfig) -> int | None:
    """The checks between config parts, from the config alone (before any work): labels and the
    comparisons' references, fan2006 batches, the scene block, the reference block, every method's
    techniques against the scene's lights, ``$MISLAB_RAY_WORKERS``. Returns the scene's light count
    (None when the scene type cannot tell);
    ConfigError naming the key otherwise."""
    problems = cross_reference_errors(config)
    if problems:
        raise ConfigError("; ".join(f"config: key '{key}': {message}" for key, message in problems))
    try:
        light_count = scene_light_count(config.scene)
    except ConfigError:
        raise
    except ValueError as error:
        raise ConfigError(f"config: key 'scene': {error}") from error
    reference_settings_from_config(config.reference)
    if light_count is not None:
        for index, method in enumerate(config.methods):
            for position, spec in enumerate(method.techniques):
                check_technique_for_scene(spec, light_count, f"methods[{index}].techniques[{position}]")
    ray_workers(config)  # an invalid MISLAB_RAY_WORKERS is an error now, not after the scene is built
    return light_count


def ray_workers(config: ExperimentConfig) -> int:
    """Ray-tracing processes (= pixel-block threads) of a run: the config's ``ray_workers``, else
    ``$MISLAB_RAY_WORKERS``, else 1 with ``clock: cpu`` and 2 with ``clock: wall`` (schema docstring)."""
    if config.ray_workers is not None:
        return config.ray_workers
    return default_ray_workers(fallback=1 if config.clock == "cpu" else 2)


# ==================================================================== scenes and techniques
# The runner's calls into mislab.scenes and mislab.techniques (module functions, so tests can swap
# them for a synthetic scene). Shapes: P shading points, H x W image, K iterations, M = sum(counts)
# samples per iteration, N techniques, L lights (per-light problems, Veach scene).


@dataclass
class View:
    """Everything the runner needs from a scene's camera pass.

    points: the ShadingPoints of the P evaluated pixels; pixel_index: [P] flat indices into H*W;
    emitter: [H, W, 3] radiance seen directly (emitters, background), added to every estimate;
    valid: [H, W] bool, the pixels entering the error metrics (shading points, not emitters).
    """

    points: Any
    pixel_index: torch.Tensor
    emitter: torch.Tensor
    valid: torch.Tensor
    height: int
    width: int


def scene_light_count(scene_config: dict[str, Any]) -> int | None:
    """Validate the scene block without building it (ConfigError naming the key); its light count."""
    return parse_scene_config(scene_config).count_lights()


def primary_view(scene, dtype: torch.dtype) -> View:
    """Primary rays through the pixel centres -> shading points (``Scene.shading_points``)."""
    hits = scene.shading_points(dtype=dtype)
    return View(points=hits.points, pixel_index=torch.as_tensor(hits.pixel_index).long(),
                emitter=torch.as_tensor(hits.emission, dtype=torch.float64),
                valid=torch.as_tensor(hits.shading_mask).bool(), height=int(hits.height), width=int(hits.width))


def load_reference(scene_config: dict[str, Any], reference_config: dict[str, Any],
                   progress: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(reference [H, W, 3], per-pixel standard error [H, W, 3]) of the scene, from the reference cache
    (:func:`mislab.scenes.reference.load_or_make_reference`; the ``reference`` block: budget and root);
    ``progress``: a progress bar while a missing reference is rendered."""
    settings, root = reference_settings_from_config(reference_config)
    result = load_or_make_reference(scene_config, settings, root=root, progress=progress)
    return result.image.numpy().astype(np.float64), result.standard_error.numpy().astype(np.float64)


def make_techniques(specs: list[Any], scene, generator: torch.Generator, per_light: bool,
                    dtype: torch.dtype) -> list[Any]:
    """N techniques for the specs, or with ``per_light`` L lists of N (light l's problem)."""
    if per_light:
        return make_per_light_techniques(scene, specs, generator, dtype=dtype)
    return make_scene_techniques(scene, specs, generator, dtype=dtype)


def draw_samples(scene, points, techniques: list[Any], counts: list[int], iterations: int,
                 generator: torch.Generator, per_light: bool, block_samples: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(f [P(, L), K, M, 3], pdf [P(, L), K, M, N]) of ``iterations`` iterations at the points, in
    pixel blocks of about ``block_samples`` samples on ``scene.ray_workers`` threads."""
    sample = sample_per_light_problems if per_light else sample_direct_illumination
    f, pdf, _ = sample(scene, points, techniques, counts, iterations, generator, block_samples=block_samples)
    return f, pdf


@dataclass
class Rendered:
    """One method rendered at one sample count. image: [H, W, 3] float64 (incl. emitters)."""

    label: str
    samples_per_technique: int
    image: np.ndarray
    time_s: float
    sampling_time_s: float
    estimator_time_s: float
    weight_maps: np.ndarray | None = None      # [H, W, N] contribution-weighted mean weights
    weight_valid: np.ndarray | None = None     # [H, W] bool
    zero_fraction: np.ndarray | None = None    # [H, W] fraction of samples with f = 0
    skipped: str | None = None
    valid: np.ndarray | None = None            # [H, W] pixels rendered and evaluated (None: all of the view)
    wall_time_s: float = math.nan              # wall-clock time (time_s is this or the CPU time, config.clock)
    cpu_time_s: float = math.nan               # CPU time of this process (all threads)
    pixel_fraction: float = 1.0                # rendered shading points / all shading points
    allocation: dict | None = None             # what a method with an allocation block chose (JSON-ready)


@dataclass
class Experiment:
    """A scene, its view and reference, and cached technique instances. show_progress: progress bars
    of the renders and of a reference rendered on the way (None: tqdm's default, only on a terminal;
    False: never, as in a sweep's workers)."""

    config: ExperimentConfig
    show_progress: bool | None = None
    setup_time_s: float = 0.0
    own_pdf_zero_samples: int = 0      # replayed samples with f != 0 but pdf 0 under their own technique
    _techniques: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        start = time.perf_counter()
        self.dtype = getattr(torch, self.config.dtype)
        self.scene = build_scene(self.config.scene, workers=ray_workers(self.config))
        self.view = primary_view(self.scene, self.dtype)
        if self.view.points.count == 0:  # before the reference is rendered
            raise ConfigError("config: key 'scene.camera': no primary ray hits a shading surface (the camera sees "
                              "only lights or the background); point the camera at the scene")
        self.reference, self.reference_stderr = load_reference(self.config.scene, self.config.reference,
                                                               progress=self.show_progress is not False)
        expected = (self.view.height, self.view.width)
        if self.reference.shape[:2] != expected:
            raise ValueError(f"reference: shape {self.reference.shape} does not match the view {expected}")
        self.table_cache = TableCache.from_options(self.config.tables)   # None: cache off
        self.setup_time_s = time.perf_counter() - start

    @property
    def light_tables(self) -> list[dict[str, Any]]:
        """What the trained-table cache did for this experiment: ``{entry, source: trained | cache,
        seconds}`` per table (empty with the cache off)."""
        return list(self.table_cache.events) if self.table_cache is not None else []

    def close(self) -> None:
        """Release the scene's ray-tracing workers (the experiment renders nothing afterwards)."""
        self.scene.close()

    def use_points(self, index: torch.Tensor) -> None:
        """Evaluate only the shading points ``index`` ([P'] long, into ``view.points``) from now on:
        every later render draws samples there only, and the metrics are taken over those pixels
        (``view.valid`` becomes their mask; the other pixels of an image hold only the emission seen
        directly). A design run evaluates its held-out pixels this way."""
        view = self.view
        pixel_index = view.pixel_index[index]
        mask = torch.zeros(view.height * view.width, dtype=torch.bool)
        mask[pixel_index] = True
        self.view = View(view.points.index(index), pixel_index, view.emitter,
                         view.valid & mask.reshape(view.height, view.width), view.height, view.width)

    # ---------------------------------------------------------------- techniques
    def techniques(self, specs: list[Any]) -> list[Any]:
        """Technique instances for the specs; one instance per distinct spec (:func:`seed_form`),
        shared by all methods. Returns N techniques, or for per-light problems L lists of N.

        The instances are the experiment's own: every later render uses exactly these objects. A
        caller that changes one changes what is rendered -- a design run trains the parameters of its
        learned technique (fetched here) in place before it renders the methods that use it."""
        per_spec = []
        for spec in specs:
            key = json.dumps(seed_form(spec), sort_keys=True)
            if key not in self._techniques:
                start = time.perf_counter()
                generator = torch.Generator().manual_seed(technique_seed(self.config.seed, spec))
                with use_table_cache(self.table_cache):   # Trained / NoMax tables: trained once per key
                    made = make_techniques([spec], self.scene, generator, per_light=self.config.per_light,
                                           dtype=self.dtype)
                self._techniques[key] = [group[0] for group in made] if self.config.per_light else made[0]
                self.setup_time_s += time.perf_counter() - start
            per_spec.append(self._techniques[key])
        if self.config.per_light:
            return [[per_spec[i][light] for i in range(len(specs))] for light in range(len(per_spec[0]))]
        return per_spec

    # ---------------------------------------------------------------- rendering
    def render(self, jobs: list[tuple[MethodConfig, int]], pass_name: str, weight_maps: bool = False,
               stride: int = 1, salt: str = "") -> dict:
        """Render every (method, K) job; returns {(label, K): Rendered}.

        Jobs with the same techniques, counts and K form a group drawing one set of samples.
        ``stride`` > 1 renders only every stride-th shading point (a regular subset of the image:
        its MSE estimates the full image's; its time is for the subset, see ``pixel_fraction``).
        ``salt`` is appended to the groups' seed keys (other samples for the same jobs). A method
        with an ``allocation`` block is rendered by :func:`mislab.experiments.allocation.render_allocated`
        (pilot, per-pixel counts, groups; no weight maps).
        """
        groups: dict[str, list[tuple[MethodConfig, int]]] = {}
        allocated = [(method, samples) for method, samples in jobs if method.allocation is not None]
        for method, samples in jobs:
            if method.allocation is not None:
                continue
            key = sample_group_key(method, samples)
            groups.setdefault(key, []).append((method, samples))
        full_view = self.view
        valid = None
        if stride > 1:
            subset = torch.arange(0, full_view.points.count, stride)
            pixel_index = full_view.pixel_index[subset]
            mask = torch.zeros(full_view.height * full_view.width, dtype=torch.bool)
            mask[pixel_index] = True
            valid = (full_view.valid & mask.reshape(full_view.height, full_view.width)).numpy()
            self.view = View(full_view.points.index(subset), pixel_index, full_view.emitter, full_view.valid,
                             full_view.height, full_view.width)
        results = {}
        try:
            for key, members in groups.items():
                results.update(self._render_group(key + salt + (f"|stride{stride}" if stride > 1 else ""), members,
                                                  pass_name, weight_maps))
            for method, samples in allocated:
                results[(method.label, samples)] = Rendered(**render_allocated(self, method, samples, pass_name))
        finally:
            fraction = self.view.points.count / full_view.points.count
            self.view = full_view
        for rendered in results.values():
            rendered.valid = valid
            rendered.pixel_fraction = fraction
        return results

    def draw(self, points, techniques: list[Any], counts: list[int], iterations: int,
             generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """(f, pdf) of ``iterations`` iterations at ``points`` (:func:`draw_samples` with this experiment's
        scene, per-light setting and pixel blocks)."""
        return draw_samples(self.scene, points, techniques, counts, iterations, generator, self.config.per_light,
                            block_samples=self.config.block_samples)

    def derive_seed(self, *parts: Any) -> int:
        """A generator seed from the run seed and a key (the derivation of the chunk seeds)."""
        return _derive_seed(self.config.seed, *parts)

    @contextmanager
    def points_subset(self, index: torch.Tensor) -> Iterator[None]:
        """Within the block, render only the shading points ``index`` ([P'] long, into the current view's
        points); the images stay full size (other pixels hold the emission seen directly). Restores the view."""
        saved = self.view
        self.view = View(saved.points.index(index), saved.pixel_index[index], saved.emitter, saved.valid,
                         saved.height, saved.width)
        try:
            yield
        finally:
            self.view = saved

    def clock(self) -> np.ndarray:
        """(wall, cpu) time stamps in seconds: perf_counter, and the CPU time of this process (all
        threads) plus that of the scene's ray-tracing helper processes (``ray_workers`` > 1)."""
        helpers = getattr(getattr(self.scene, "tracer", None), "helper_cpu_time", None)
        return np.array([time.perf_counter(), time.process_time() + (helpers() if helpers is not None else 0.0)])

    def warm_up(self, methods: list[MethodConfig]) -> None:
        """Untimed tiny render of every method (first calls pay lazy initialisation: kernels, tracer)."""
        saved_view = self.view
        count = min(256, saved_view.points.count)
        self.view = View(saved_view.points.index(slice(0, count)), saved_view.pixel_index[:count], saved_view.emitter,
                         saved_view.valid, saved_view.height, saved_view.width)
        try:
            jobs = []
            for method in methods:
                multiple = Combiner(method.weighting, method.counts).batch_iterations
                jobs.append((method, -(-method.weighting.entry.min_iterations // multiple) * multiple))
            self.render(jobs, WARM_UP_PASS)
            numba_kernels.compile_kernels(self.dtype)  # kernels of paths the tiny render did not take
        finally:
            self.view = saved_view

    def _render_group(self, key: str, members: list[tuple[MethodConfig, int]], pass_name: str,
                      weight_maps: bool) -> dict:
        config = self.config
        first, samples = members[0]
        counts = list(first.counts)
        techniques = self.techniques(first.techniques)
        points = self.view.points
        total_points = points.count
        per_light = config.per_light
        light_count = int(self.scene.lights.count) if per_light else 1
        chunk = max(1, config.chunk_pixels // light_count)
        batch_iterations = [Combiner(m.weighting, counts, samples).batch_iterations for m, _ in members]
        block = _block_size(config.iteration_block, batch_iterations)
        skipped = {m.label: reason for m, _ in members if (reason := _unfit(m, samples)) is not None}
        active = [m for m, _ in members if m.label not in skipped]
        estimates = {m.label: torch.zeros(total_points, 3, dtype=torch.float64) for m in active}
        maps = {m.label: torch.zeros(total_points, len(first.techniques), dtype=torch.float64) for m in active}
        maps_valid = {m.label: torch.zeros(total_points, dtype=torch.bool) for m in active}
        zero_fraction = torch.zeros(total_points, dtype=torch.float64)
        sampling_time = np.zeros(2)                       # (wall, cpu) seconds
        estimator_time = {m.label: np.zeros(2) for m in active}
        names = ", ".join(m.label for m in active)
        chunks = range(0, total_points, chunk)
        for chunk_index, start in enumerate(tqdm(chunks, desc=f"{pass_name} K={samples} [{names}]", leave=False,
                                                 unit="chunk",
                                                 disable=None if self.show_progress is None else not self.show_progress)):
            stop = min(start + chunk, total_points)
            chunk_points = points.index(slice(start, stop))
            seed = _derive_seed(config.seed, key, chunk_index)
            generator = torch.Generator().manual_seed(seed)
            combiners = {m.label: Combiner(m.weighting, counts, samples) for m in active}
            remaining = samples
            while remaining > 0:
                iterations = min(block, remaining)
                tick = self.clock()
                f, pdf = draw_samples(self.scene, chunk_points, techniques, counts, iterations, generator, per_light,
                                      block_samples=config.block_samples)
                sampling_time += self.clock() - tick
                for label, combiner in combiners.items():
                    tick = self.clock()
                    combiner.update(f, pdf)
                    estimator_time[label] += self.clock() - tick
                remaining -= iterations
                del f, pdf
            alphas = {}
            for label, combiner in combiners.items():
                tick = self.clock()
                value = combiner.result()
                if per_light:
                    value = value.sum(dim=1)     # Veach: per-light problems are summed (Sec. 8.4)
                estimator_time[label] += self.clock() - tick
                estimates[label][start:stop] = value.to(torch.float64)
                alphas[label] = combiner.alpha()
            if weight_maps:
                self._replay_weight_maps(members, active, combiners, alphas, chunk_points, techniques, counts, samples,
                                         block, seed, per_light, maps, maps_valid, zero_fraction, start, stop)
        results = {}
        for method, samples_k in members:
            label = method.label
            if label in skipped:
                results[(label, samples_k)] = Rendered(label, samples_k, np.full((1,), np.nan), math.nan, math.nan,
                                                       math.nan, skipped=skipped[label])
                continue
            image = self._image(estimates[label])
            pick = 0 if config.clock == "wall" else 1
            total = sampling_time + estimator_time[label]
            rendered = Rendered(label, samples_k, image, float(total[pick]), float(sampling_time[pick]),
                                float(estimator_time[label][pick]), wall_time_s=float(total[0]),
                                cpu_time_s=float(total[1]))
            if weight_maps and method.weight_map and maps_valid[label].any():
                rendered.weight_maps = self._pixel_image(maps[label])
                rendered.weight_valid = self._pixel_image(maps_valid[label].double()[:, None])[..., 0] > 0.5
                rendered.zero_fraction = self._pixel_image(zero_fraction[:, None])[..., 0]
            results[(label, samples_k)] = rendered
        return results

    def _replay_weight_maps(self, members, active, combiners, alphas, chunk_points, techniques, counts, samples,
                            block, seed, per_light, maps, maps_valid, zero_fraction, start, stop) -> None:
        """Re-draw the chunk's samples (same generator seed: identical samples) to average the weights.

        Optimal weights (Eq. 13) need the final alpha, known only after all blocks: Direct methods
        use their own alpha, a control variate its given one; methods without one fixed alpha
        (Progressive, fan2006: it varies over time) get no map (:func:`has_weight_map`).
        """
        accumulators = {}
        for method in active:
            if not method.weight_map or not has_weight_map(method.weighting):
                continue
            accumulators[method.label] = WeightMapAccumulator(method.weighting, counts, alpha=alphas[method.label],
                                                              sum_dims=1 if per_light else 0)
        if not accumulators:
            return
        generator = torch.Generator().manual_seed(seed)
        zero_count = torch.zeros(stop - start, dtype=torch.float64)
        total = 0
        own_technique = torch.repeat_interleave(torch.arange(len(counts)), torch.as_tensor(counts))   # [M]
        remaining = samples
        while remaining > 0:
            iterations = min(block, remaining)
            f, pdf = draw_samples(self.scene, chunk_points, techniques, counts, iterations, generator, per_light,
                                  block_samples=self.config.block_samples)
            for accumulator in accumulators.values():
                accumulator.update(f, pdf)
            is_zero = (f.mean(dim=-1) == 0).to(torch.float64)          # [P(, L), k, M]
            # Consistency check: a sample with f != 0 must have a non-zero pdf under the technique that drew it.
            own_pdf = pdf.gather(-1, own_technique.expand(*pdf.shape[:-1]).unsqueeze(-1)).squeeze(-1)
            self.own_pdf_zero_samples += int(((f.mean(dim=-1) != 0) & (own_pdf == 0)).sum())
            zero_count += is_zero.flatten(start_dim=1).sum(dim=1)
            total += is_zero[0].numel()
            remaining -= iterations
        zero_fraction[start:stop] = zero_count / max(total, 1)
        for label, accumulator in accumulators.items():
            chunk_maps, valid = accumulator.result()
            maps[label][start:stop] = chunk_maps.to(torch.float64)
            maps_valid[label][start:stop] = valid

    def _pixel_image(self, values: torch.Tensor) -> np.ndarray:
        """Scatter per-point values [P, D] into an [H, W, D] image (0 elsewhere)."""
        view = self.view
        image = torch.zeros(view.height * view.width, values.shape[-1], dtype=torch.float64)
        image[view.pixel_index] = values.to(torch.float64)
        return image.reshape(view.height, view.width, -1).numpy()

    def _image(self, estimate: torch.Tensor) -> np.ndarray:
        """Per-point estimates [P, 3] + directly seen emission -> [H, W, 3]."""
        return self._pixel_image(estimate) + self.view.emitter.numpy()

    def metrics(self, image: np.ndarray, valid: np.ndarray | None = None) -> dict[str, Any]:
        """Error figures of an image over ``valid`` (default: all evaluated pixels of the view)."""
        mask = self.view.valid.numpy() if valid is None else valid
        return metrics.image_metrics(image, self.reference, mask, self.reference_stderr)


def _unfit(method: MethodConfig, samples: int) -> str | None:
    """Why ``method``'s weighting cannot run with K = ``samples`` (e.g. a ladder K that is not a whole
    number of fan2006 batches, K = 1 for an uncorrelated variant), or None."""
    try:
        check_spec(method.weighting, weighting_context(method, samples))
    except ValueError as error:
        option, separator, message = str(error).partition(": ")
        return message if separator and option in method.weighting.entry.options.model_fields else str(error)
    return None


def _block_size(block: int, batch_iterations: list[int]) -> int:
    """Iterations per streamed block: ``block`` rounded up to a multiple of every fan2006 batch."""
    multiple = 1
    for value in batch_iterations:
        multiple = multiple * value // math.gcd(multiple, value)
    return max(multiple, int(math.ceil(block / multiple)) * multiple)


def sample_group_key(method: MethodConfig, samples: int) -> str:
    """Key of a sample group (methods with the same techniques, counts and K share their samples);
    it also seeds the group's chunks. Built from each spec's :func:`seed_form` (the pre-nesting flat
    form: the same key, hence the same samples, as before specs were nested)."""
    return json.dumps([[seed_form(spec) for spec in method.techniques], method.counts, samples], sort_keys=True)


def technique_seed(seed: int, spec: Any) -> int:
    """Seed of the generator that builds (trains) the technique of ``spec`` in a run with ``seed``.

    Derived from the spec's :func:`~mislab.techniques.registry.training_form`: its flat seed form with
    a selection that shares another's training named as that one, so a NoMax spec takes the seed of
    the same spec with a Trained selection: NoMax is the Trained technique with its strongest light
    removed (paper Sec. 8.3), so both must come from ONE training run. With independent seeds the NoMax
    table was NoMax of a differently trained table and, in cells where two lights are close, gave
    the paired Trained technique's strongest light a high probability (measured: 13 of 512 cells
    of staircase-2 at grid 8, up to 0.87), breaking the complementary span of Train + NoMax.
    """
    return _derive_seed(seed, "technique", json.dumps(training_form(spec), sort_keys=True))


def _derive_seed(seed: int, *parts: Any) -> int:
    """A 63-bit generator seed from the run seed and a key (stable across runs and platforms)."""
    text = "|".join([str(seed), *map(str, parts)])
    return (zlib.crc32(text.encode()) << 31 | zlib.crc32(text[::-1].encode())) & ((1 << 63) - 1)


# ==================================================================== the run
RUN_KIND = "rendering"
"""Run kind of a rendering run in its completion marker (:mod:`mislab.runs`)."""


def run_config(raw: dict[str, Any], out: Path, overwrite: bool = False, resume: bool = False,
               show_progress: bool | None = None, announce_kept: bool = True) -> Path:
    """Validate ``raw``, run the experiment and write the run directory ``out``; returns metrics.json.

    Files: config.resolved.yaml, run_info.json, metrics.json (schema: docs/metrics-schema.md),
    images/<method>.exr|.png, errors/<method>_relerr.png, weights/<method>.png|.npz, charts/*.png,
    and last the completion marker run.complete.json. The folder is all or nothing
    (:func:`mislab.runs.staged_run`): it is written into a staging folder next to ``out`` and moved
    into place when complete. A non-empty ``out`` raises :class:`mislab.runs.RunFolderError` unless
    ``overwrite`` (replace it once the new run is complete) or ``resume`` (keep a complete run of
    the same config and return its metrics.json; redo an incomplete one; ``announce_kept``: log that
    it was kept). show_progress: progress bars (:class:`Experiment`; False in a sweep's workers).
    """
    config = parse_config(raw)
    out = Path(out)
    if config.name is None:   # the run's name is its folder's, not the staging folder's
        config = config.model_copy(update={"name": out.name})
    with staged_run(out, RUN_KIND, config.model_dump(mode="json"), overwrite=overwrite, resume=resume,
                    announce_kept=announce_kept) as run:
        if run.kept:
            return out / "metrics.json"
        previous_threads = torch.get_num_threads()
        torch.set_num_threads(config.threads)
        try:
            _run(config, run.path, run.run_id, show_progress)
        finally:
            torch.set_num_threads(previous_threads)
    return out / "metrics.json"


def _run(config: ExperimentConfig, out: Path, run_id: str | None = None, show_progress: bool | None = None) -> Path:
    """The body of :func:`run_config` (threads already set), writing into the folder ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    started = time.time()
    write_yaml(out / "config.resolved.yaml", config.model_dump(mode="json"))
    info = dict(run_info(run_id, config.plugins), torch_threads=torch.get_num_threads())
    write_json(out / "run_info.json", info)

    experiment = Experiment(config, show_progress=show_progress)
    try:
        evaluated = evaluate(experiment, out)
    finally:
        experiment.close()
    result = metrics_head(config, out) | evaluated | {
        "timing": {"setup_s": experiment.setup_time_s, "total_s": time.time() - started,
                   "light_tables": experiment.light_tables},
        "own_pdf_zero_samples": experiment.own_pdf_zero_samples,
        "run_info": info,
    }
    return write_json(out / "metrics.json", result)


def metrics_head(config: ExperimentConfig, out: Path) -> dict[str, Any]:
    """The first keys of a rendering metrics.json (docs/metrics-schema.md): schema version and what ran."""
    return {
        "schema_version": METRICS_SCHEMA_VERSION,
        "name": config.name or out.name,
        "description": config.description,
        "stress": config.stress,
        "scene": config.scene,
        "seed": config.seed,
        "dtype": config.dtype,
        "per_light": config.per_light,
    }


def evaluate(experiment: Experiment, out: Path) -> dict[str, Any]:
    """Render every method of the experiment's config on its view and write the images, error and
    weight maps and charts into ``out``; returns the evaluation keys of metrics.json (``resolution``,
    ``pixels_evaluated``, ``reference``, ``methods``, ``comparisons``, ``ladder``, ``charts``).

    Passes: an untimed warm-up, the equal-sample pass at the main budget (with weight maps), the
    equal-time pass of every comparison (``budget.equal_time``), the ladder. Used by rendering runs
    and by design runs (on their held-out pixels, :meth:`Experiment.use_points`).
    """
    config = experiment.config
    experiment.warm_up(config.methods)
    main_jobs = [(method, config.samples_of(method)) for method in config.methods]
    main = experiment.render(main_jobs, "equal-sample", weight_maps=True)

    methods = report_data.method_entries(experiment, main, out)
    comparisons = report_data.comparisons(experiment, main, methods)
    if config.budget.equal_time and comparisons:
        report_data.equal_time(experiment, main, comparisons)
    ladder = report_data.ladder(experiment, main) if config.budget.ladder else {}
    charts = report_data.charts(experiment, methods, comparisons, ladder, out)

    view = experiment.view
    return {
        "resolution": [view.width, view.height],
        "pixels_evaluated": int(view.valid.sum()),
        "reference": {"noise_mse": metrics.image_metrics(experiment.reference, experiment.reference,
                                                         view.valid.numpy(), experiment.reference_stderr)
                      .get("reference_noise_mse"),
                      "png": "images/reference.png", "exr": "images/reference.exr"},
        "methods": methods,
        "comparisons": comparisons,
        "ladder": ladder,
        "charts": charts,
    }
