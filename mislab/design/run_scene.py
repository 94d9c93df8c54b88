"""Scene technique design: learn a light-selection table (NoMax) or a plane orientation (Parallel).

Pipeline of one run (all in SOLID ANGLE at the shading point, the measure of every technique):

1. Build the scene (``mislab.scenes.build_scene``), one shading point per pixel; split the points
   at random into TRAINING and HELD-OUT pixels (``training.pixel_fraction``).
2. Training set (fixed for the whole optimisation): ``samples_per_pixel`` directions per training
   pixel from a proposal ``q`` = equal-count mixture of hand-designed techniques (light selection:
   Trained + Uniform; plane: Spherical + Uniform area + Parallel), so ``q = mean_c p_c``; the
   integrand ``f`` (RGB, reduced to the channel mean, :func:`mislab.design.objective.reduce_channels`)
   and every light's point-sampling pdf at those directions.
3. Adam on ``sum over pixels`` of the estimated variance of the chosen combination (``objective``:
   optimal -- Eq. 16/18 with the differentiable robust solve -- or balance / power, Eq. 7) of
   [fixed technique, learned technique] with ``counts``; divided by the pixel count.
4. Save ``learned.pt`` (state_dict) and ``learned.json``.
5. Evaluate on the held-out pixels with FRESH samples: Direct estimator (Alg. 2) for every method,
   equal samples per technique, against an independent reference (Direct estimator of three
   hand-designed techniques, ``reference_samples_per_technique`` iterations, its own fresh samples). ``metrics.json``
   (``methods.<label>.mse`` / ``time_s``, ``comparisons``), figures, ``summary.md``.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, StrictBool, field_validator
from torch import Tensor

from mislab.design.objective import reduce_channels, variance_objective
from mislab.design.scene_techniques import LearnedGridSelection, LearnedPlaneSampler, effective_selection
from mislab.design.train import fit, plot_history
from mislab.plugins import PluginsKey
from mislab.techniques.registry import GridResolution

__all__ = ["LightSelectionDesignConfig", "PlaneDesignConfig", "run_scene_design"]


# ---------------------------------------------------------------------------------------------- config
class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)  # NaN/inf numbers: error naming the key


class TrainingConfig(_Strict):
    """pixel_fraction: share of the shading points used for training (the rest is held out);
    max_pixels: cap on training pixels (random subset); samples_per_pixel: proposal samples per pixel
    (split evenly over the proposal's techniques); objective: optimal | balance | power."""

    pixel_fraction: float = Field(0.5, gt=0, lt=1)
    max_pixels: int = Field(4096, ge=1)
    samples_per_pixel: int = Field(48, ge=3)
    steps: int = Field(300, ge=0)
    learning_rate: float = Field(0.1, gt=0)
    objective: Literal["optimal", "balance", "power"] = "optimal"


class EvaluationConfig(_Strict):
    """samples_per_technique: iterations K (one sample per technique per iteration, Sec. 8.1);
    repeats: independent renders (fresh samples) per method, MSE averaged over them; max_pixels: cap
    on held-out pixels (>= 2, for the standard errors); reference_samples_per_technique: iterations
    of the reference; chunk_pixels: pixels per chunk (bounds memory); block_samples: samples per
    pixel block of a chunk, the unit of work of one ray worker
    (``mislab.scenes.sample_direct_illumination``)."""

    samples_per_technique: int = Field(20, ge=1)
    repeats: int = Field(1, ge=1)
    max_pixels: int = Field(8192, ge=2)
    reference_samples_per_technique: int = Field(512, ge=2)
    chunk_pixels: int = Field(1024, ge=1)
    block_samples: int = Field(32768, ge=1)


class TrainedConfig(_Strict):
    """The Trained light selection (pbrt-style grid, see mislab.techniques.light_selection)."""

    grid: GridResolution = 8
    training_samples: int = Field(64, ge=1)
    floor: float = Field(1e-3, ge=0)
    seed: int | None = None


class _SceneDesign(PluginsKey, _Strict):
    """Keys shared by the scene designs. ray_workers: ray-tracing processes, also the threads that
    render a chunk's pixel blocks (default: ``$MISLAB_RAY_WORKERS``, else 2); results do not depend on it."""

    name: str = "design"
    seed: int = 1
    dtype: Literal["float32", "float64"] = "float64"
    scene: dict[str, Any]
    threads: int | None = Field(None, ge=1)
    ray_workers: int | None = Field(None, ge=1)
    training: TrainingConfig = TrainingConfig()
    evaluation: EvaluationConfig = EvaluationConfig()
    show_progress: StrictBool = True

    @field_validator("scene")
    @classmethod
    def _scene_type(cls, value: dict[str, Any]) -> dict[str, Any]:
        if "type" not in value:
            raise ValueError("type: the scene needs a 'type' key (e.g. staircase-2, dining-room)")
        return value

    def scene_model(self):
        """The validated scene config model (:mod:`mislab.scenes.config`; ConfigError ``scene: key ...``)."""
        from mislab.scenes.config import parse_scene_config

        return parse_scene_config(self.scene)


class LearnedSelectionConfig(_Strict):
    """init: start the learned table at Uniform or at Trained (never at NoMax); third_technique:
    keep NoMax in the fixed set too (Trained + NoMax + learned, past the paper)."""

    init: Literal["uniform", "trained"] = "uniform"
    third_technique: StrictBool = False


class LightSelectionDesignConfig(_SceneDesign):
    """Learn a per-cell light selection next to Trained (NoMax rediscovered, Sec. 8.3)."""

    design: Literal["light_selection"]
    point: Literal["uniform-area", "spherical"] = "spherical"
    trained: TrainedConfig = TrainedConfig()
    learned: LearnedSelectionConfig = LearnedSelectionConfig()


class LearnedPlaneConfig(_Strict):
    """initial_fraction: start t (0 = Uniform area, 1 = Parallel); regions: None = one global t,
    else a grid resolution (int or 3 ints) over the scene bounds with one t per cell (past the
    paper); third_technique: also keep Parallel in the set (Spherical + Parallel + learned);
    scan: values of a GLOBAL t at which the training objective is also evaluated (chart
    ``objective_scan.png``; shows the landscape the optimiser walks on)."""

    initial_fraction: float = 0.0
    regions: int | list[int] | None = None
    third_technique: StrictBool = False
    scan: list[float] = Field(default_factory=list)

    @field_validator("regions")
    @classmethod
    def _regions(cls, value):
        if value is None:
            return value
        sizes = [value] * 3 if isinstance(value, int) else list(value)
        if len(sizes) != 3 or min(sizes) < 1:
            raise ValueError("regions must be an int >= 1 or 3 ints >= 1 (grid cells per axis)")
        return value


class PlaneDesignConfig(_SceneDesign):
    """Learn the plane orientation of a plane-projection sampler next to Spherical (Parallel rediscovered)."""

    design: Literal["plane_orientation"]
    learned: LearnedPlaneConfig = LearnedPlaneConfig()
    clip_epsilon: float = Field(1e-3, gt=0)


# ---------------------------------------------------------------------------------------------- helpers
def _integrand_at(scene, points, directions: Tensor) -> Tensor:
    """f [P, S, 3] of the scene's direct illumination at ``directions`` [P, S, 3] (solid angle)."""
    from mislab.scenes.integrand import evaluate_direct_integrand

    return evaluate_direct_integrand(scene, points, directions)


def _chunks(count: int, size: int):
    for start in range(0, count, size):
        yield slice(start, min(count, start + size))


def _sample_training_set(scene, points, proposal: list, samples_per_pixel: int, generator: torch.Generator,
                         chunk: int) -> dict[str, Tensor]:
    """Directions from the equal-count proposal mixture, q = mean_c p_c, f at the directions.

    Returns directions [P, S, 3], f [P, S] (channel mean), q [P, S]; chunked over pixels.
    """
    start = time.perf_counter()
    per_component = max(1, samples_per_pixel // len(proposal))
    parts: dict[str, list[Tensor]] = {"directions": [], "f": [], "q": []}
    for block in _chunks(points.count, chunk):
        sub = points.index(block)
        directions = torch.cat([t.sample(sub, per_component, generator) for t in proposal], 1)   # [p, S, 3]
        q = torch.stack([t.pdf(sub, directions) for t in proposal], -1).mean(-1)                 # [p, S]
        f = reduce_channels(_integrand_at(scene, sub, directions))                              # [p, S]
        parts["directions"].append(directions)
        parts["f"].append(f)
        parts["q"].append(q)
    PHASES["training_set_s"] = time.perf_counter() - start
    return {key: torch.cat(value, 0) for key, value in parts.items()}


def _render_method(scene, points, techniques: list, counts: list[int], iterations: int, method: str,
                   generator: torch.Generator, chunk: int, options: dict | None = None,
                   block_samples: int = 32768) -> tuple[Tensor, float]:
    """[P, 3] estimates with fresh samples (mislab.scenes.integrand + mislab.estimators.estimate); seconds.

    Chunks of ``chunk`` pixels; each is drawn in pixel blocks of ~``block_samples`` samples on the
    scene's ray workers (threads that keep this function's ``no_grad``)."""
    from mislab.estimators.api import estimate
    from mislab.scenes.integrand import sample_direct_illumination

    results = []
    start = time.perf_counter()
    with torch.no_grad():
        for block in _chunks(points.count, chunk):
            sub = points.index(block)
            f, pdf, used_counts = sample_direct_illumination(scene, sub, techniques, counts, iterations, generator,
                                                             block_samples=block_samples)
            results.append(estimate(method, f, pdf, list(used_counts), **(options or {})))
    return torch.cat(results, 0), time.perf_counter() - start


def _reference(scene, points, techniques: list, iterations: int, generator: torch.Generator,
               chunk: int, block_samples: int = 32768) -> tuple[Tensor, float]:
    """Reference [P, 3] from fresh, independent samples: the Direct estimator (Alg. 2) of ``techniques``
    (one sample each per iteration) in two independent halves, and its noise MSE estimate.

    The noise MSE of the mean of two independent halves r1, r2 is ``mean((r1 - r2)^2) / 4``; it adds
    (in expectation) to every method's measured MSE alike.
    """
    half = max(1, iterations // 2)
    counts = [1] * len(techniques)
    first, _ = _render_method(scene, points, techniques, counts, half, "direct", generator, chunk,
                              block_samples=block_samples)
    second, _ = _render_method(scene, points, techniques, counts, half, "direct", generator, chunk,
                               block_samples=block_samples)
    noise = float(((first - second) ** 2).mean() / 4)
    return 0.5 * (first + second), noise


def _shading(scene, dtype: torch.dtype):
    shading = scene.shading_points(dtype=dtype)
    return shading.points


def _split(count: int, fraction: float, max_train: int, max_test: int, generator: torch.Generator):
    order = torch.randperm(count, generator=generator)
    cut = int(round(fraction * count))
    return order[:cut][:max_train], order[cut:][:max_test]


PER_PIXEL: dict[str, Tensor] = {}
"""Per-pixel squared errors [P] of the last evaluation, by method label (for paired standard errors)."""


def _ratio_stderr(method: str, baseline: str) -> float | None:
    """Delta-method standard error of MSE(baseline) / MSE(method) from the PAIRED per-pixel errors
    (same held-out pixels and reference for both; pixel-to-pixel magnitude differences cancel)."""
    if method not in PER_PIXEL or baseline not in PER_PIXEL:
        return None
    first, second = PER_PIXEL[method], PER_PIXEL[baseline]
    count = first.numel()
    mean_m, mean_b = float(first.mean()), float(second.mean())
    if mean_m <= 0 or mean_b <= 0 or count < 2:
        return None
    covariance = torch.cov(torch.stack([first, second]))
    ratio = mean_b / mean_m
    relative = (float(covariance[1, 1]) / mean_b ** 2 + float(covariance[0, 0]) / mean_m ** 2
                - 2 * float(covariance[0, 1]) / (mean_m * mean_b)) / count
    return ratio * math.sqrt(max(relative, 0.0))


def _comparison(name: str, method: str, baseline: str, methods: dict, paper: float | None) -> dict:
    mse_m, mse_b = methods[method]["mse"], methods[baseline]["mse"]
    time_m, time_b = methods[method]["time_s"], methods[baseline]["time_s"]
    improvement = mse_b / mse_m if mse_m > 0 else None
    # equal-time speedup from the measured (noisy) times: ratio of the inverse efficiencies MSE * time
    speedup = (mse_b * time_b) / (mse_m * time_m) if mse_m > 0 and time_m > 0 else None
    return {"name": name, "method": method, "baseline": baseline, "equal_sample_improvement": improvement,
            "equal_sample_improvement_stderr": _ratio_stderr(method, baseline), "equal_time_speedup": speedup, "overhead": time_m / time_b - 1 if time_b > 0 else None,
            "paper": paper}


def _write_outputs(out: Path, config, metrics: dict, summary_lines: list[str]) -> None:
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    (out / "summary.md").write_text("\n".join(summary_lines) + "\n")


def _methods_table(methods: dict) -> list[str]:
    lines = ["| method | MSE (held-out pixels) +- std. error | time per render [s] |", "|---|---|---|"]
    for label, entry in methods.items():
        lines.append(f"| {label} | {entry['mse']:.5g} +- {entry['mse_stderr']:.2g} | {entry['time_s']:.2f} |")
    return lines


def _comparison_lines(comparisons: list[dict]) -> list[str]:
    lines = []
    for c in comparisons:
        paper = f" (paper, its own scene: {c['paper']}x)" if c["paper"] is not None else ""
        stderr = c.get("equal_sample_improvement_stderr")
        spread = f" +- {stderr:.2g}" if stderr is not None else ""
        lines.append(f"- {c['name']}: equal-sample MSE improvement {_fmt(c['equal_sample_improvement'])}x{spread} "
                     f"({c['method']} vs {c['baseline']}){paper}")
    return lines


# ---------------------------------------------------------------------------------------------- runs
def run_scene_design(config, out: Path) -> dict:
    """Run a light_selection or plane_orientation design (module docstring); returns the metrics dict."""
    from mislab.scenes import build_scene

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    dtype = torch.float64 if config.dtype == "float64" else torch.float32
    generator = torch.Generator().manual_seed(config.seed)
    if config.threads is not None:   # intra-op threads of this process (ray tracing has its own workers)
        torch.set_num_threads(config.threads)
    started = time.perf_counter()
    PHASES.clear()
    scene = build_scene(dict(config.scene), workers=design_ray_workers(config))
    try:
        points = _shading(scene, dtype)
        train_index, test_index = _split(points.count, config.training.pixel_fraction, config.training.max_pixels,
                                         config.evaluation.max_pixels, generator)
        _check_split(points.count, train_index.numel(), test_index.numel(), config)
    except BaseException:
        scene.close()
        raise
    train_points, test_points = points.index(train_index), points.index(test_index)
    try:
        if isinstance(config, LightSelectionDesignConfig):
            result = _light_selection(config, scene, train_points, test_points, generator, out, dtype)
        else:
            result = _plane_orientation(config, scene, train_points, test_points, generator, out, dtype)
    finally:
        close = getattr(scene, "close", None)
        if close is not None:
            close()
    metrics, summary = result
    metrics.update({"design": config.design, "name": config.name, "scene": config.scene, "phases_s": dict(PHASES),
                    "pixels": {"training": int(train_points.count), "held_out": int(test_points.count)},
                    "total_time_s": time.perf_counter() - started})
    summary.append("")
    summary.append(f"Total run time {metrics['total_time_s']:.0f} s (2 shared CPU cores; timings are noisy).")
    _write_outputs(out, config, metrics, summary)
    return metrics


def design_ray_workers(config) -> int:
    """Ray-tracing processes of a scene design: ``ray_workers``, else ``$MISLAB_RAY_WORKERS``, else 2."""
    from mislab.scenes.scene import default_ray_workers

    return config.ray_workers if config.ray_workers is not None else default_ray_workers()


def _check_split(shading: int, training: int, held_out: int, config) -> None:
    """ConfigError before training when the image has too few shading points for both pixel sets."""
    from mislab.config import ConfigError

    if shading == 0:
        raise ConfigError("config: key 'scene.camera': no primary ray hits a shading surface (the camera sees "
                          "only lights or the background); point the camera at the scene")
    if training < 1 or held_out < 2:
        raise ConfigError(f"config: key 'training.pixel_fraction': the {shading} shading points of the "
                          f"{config.scene.get('width', 'default')}x{config.scene.get('height', 'default')} image "
                          f"split into {training} training and {held_out} held-out pixels; the design needs >= 1 "
                          "and >= 2 (a larger image or a pixel_fraction nearer 0.5)")


def _train(config, objective_fn, parameters, out: Path, label: str) -> tuple[list[float], float]:
    start = time.perf_counter()
    history = fit(objective_fn, parameters, config.training.steps, config.training.learning_rate,
                  description=f"design {label}", show_progress=config.show_progress)
    seconds = time.perf_counter() - start
    PHASES["training_s"] = seconds
    plot_history({f"{config.training.objective} objective": history}, out / "objective.png",
                 f"{config.name}: training objective (mean over training pixels)")
    return history, seconds


PHASES: dict[str, float] = {}


def _evaluate(config, scene, test_points, methods: dict[str, tuple[list, list[int]]], reference_techniques: list,
              generator: torch.Generator) -> tuple[dict, float]:
    ev = config.evaluation
    start = time.perf_counter()
    reference, noise = _reference(scene, test_points, reference_techniques, ev.reference_samples_per_technique,
                                  generator, ev.chunk_pixels, ev.block_samples)
    PHASES["reference_s"] = time.perf_counter() - start
    results = {}
    PER_PIXEL.clear()
    warm = test_points.index(slice(0, min(64, test_points.count)))
    for techniques, counts in methods.values():   # warm-up (tracer helpers, caches) so timings compare
        _render_method(scene, warm, techniques, counts, 1, "balance", generator, ev.chunk_pixels,
                       block_samples=ev.block_samples)
    start = time.perf_counter()
    for label, (techniques, counts) in methods.items():
        method = "power" if label.startswith("power") else ("balance" if len(techniques) == 1 else "direct")
        squared, seconds = [], 0.0
        for _ in range(ev.repeats):
            estimate, elapsed = _render_method(scene, test_points, techniques, counts, ev.samples_per_technique,
                                               method, generator, ev.chunk_pixels, block_samples=ev.block_samples)
            squared.append(((estimate - reference) ** 2).mean(-1))                          # [P] channel mean
            seconds += elapsed
        per_pixel = torch.stack(squared).mean(0)                                            # [P]
        PER_PIXEL[label] = per_pixel
        mse = float(per_pixel.mean())
        # standard error of the MSE over pixels (pixels are independent given the reference)
        stderr = float(per_pixel.std() / math.sqrt(per_pixel.numel()))
        results[label] = {"mse": mse, "mse_stderr": stderr, "mse_minus_reference_noise": mse - noise,
                          "time_s": seconds / ev.repeats, "estimator": method, "counts": counts,
                          "iterations": ev.samples_per_technique, "repeats": ev.repeats}
    PHASES["evaluation_s"] = time.perf_counter() - start
    return results, noise


def _light_selection(config: LightSelectionDesignConfig, scene, train_points, test_points,
                     generator: torch.Generator, out: Path, dtype: torch.dtype):
    from mislab.techniques.geometry import intersect_lights
    from mislab.techniques.light_points import make_point_sampler
    from mislab.techniques.light_selection import (GridLightSelection, LightTechnique, UniformSelection,
                                                   nomax_table, trained_selection)

    lights = scene.lights
    trained_generator = torch.Generator().manual_seed(config.trained.seed if config.trained.seed is not None
                                                      else config.seed + 1)
    trained_grid = trained_selection(lights, scene.bounds, config.trained.grid, config.trained.training_samples,
                                     trained_generator, config.trained.floor)
    sampler = make_point_sampler(config.point, lights)
    trained = LightTechnique(trained_grid, sampler, name="trained")
    uniform = LightTechnique(UniformSelection(lights.count), sampler, name="uniform")
    nomax = LightTechnique(GridLightSelection(scene.bounds, config.trained.grid, nomax_table(trained_grid.table),
                                              name="nomax"), sampler, name="nomax")
    learned_selection = LearnedGridSelection(trained_grid, config.learned.init)
    learned = LightTechnique(learned_selection, sampler, name="learned")

    # fixed training set from the proposal {Trained, Uniform} (equal counts)
    data = _sample_training_set(scene, train_points, [trained, uniform], config.training.samples_per_pixel,
                                generator, config.evaluation.chunk_pixels)
    directions, f_train, q_train = data["directions"], data["f"], data["q"]
    with torch.no_grad():
        hits = intersect_lights(train_points.position, directions, sampler._lights_for(train_points))
        per_light = sampler.pdf(train_points, directions, hits)                                  # [P, S, L]
        can_sample = sampler.can_sample(train_points)                                            # [P, L]
        fixed = [trained, nomax] if config.learned.third_technique else [trained]
        fixed_pdf = torch.stack([t.pdf(train_points, directions) for t in fixed], -1)           # [P, S, F]
    cells = learned_selection.cell_index(train_points.position)
    counts = [1] * (len(fixed) + 1)
    pixels = train_points.count

    def objective() -> Tensor:
        probabilities = effective_selection(learned_selection.table.to(dtype)[cells], can_sample)  # [P, L]
        learned_pdf = (per_light * probabilities[:, None, :]).sum(-1)                             # [P, S]
        pdf = torch.cat([fixed_pdf, learned_pdf.unsqueeze(-1)], -1)
        return variance_objective(config.training.objective, f_train, pdf, q_train, counts).sum() / pixels

    history, train_seconds = _train(config, objective, learned_selection.parameters(), out, "light selection")
    torch.save(learned_selection.state_dict(), out / "learned.pt")

    # what was learned: per cell, the probability of the cell's strongest (Trained) light
    with torch.no_grad():
        table = learned_selection.table.double()
        base = trained_grid.table.double()
        strongest = base.argmax(-1)
        cell_ids = torch.arange(base.shape[0])
        occlusion, samples_on_strongest = _occlusion_of_strongest(f_train, hits, strongest[cells], cells, base.shape[0])
        used = samples_on_strongest > 0
        learned_p = table[cell_ids, strongest]
        trained_p = base[cell_ids, strongest]
        nomax_rows = nomax_table(base)
        weights = samples_on_strongest / samples_on_strongest.sum().clamp_min(1)

        def distance(first: Tensor, second: Tensor) -> float:
            """Total-variation distance of two tables, averaged over cells weighted by training samples."""
            return float((0.5 * (first - second).abs().sum(-1) * weights).sum())

        shadowed = used & (occlusion > 0.5)
        lit = used & (occlusion < 0.1)
        stats = {
            "cells_with_training_samples": int(used.sum()),
            "tv_distance_learned_to_nomax": distance(table, nomax_rows),
            "tv_distance_learned_to_trained": distance(table, base),
            "tv_distance_learned_to_uniform": distance(table, torch.full_like(table, 1.0 / table.shape[1])),
            "tv_distance_nomax_to_trained": distance(nomax_rows, base),
            "cells_strongest_mostly_occluded": int(shadowed.sum()),
            "cells_strongest_mostly_visible": int(lit.sum()),
            "mean_learned_over_trained_strongest_occluded_cells":
                float((learned_p[shadowed] / trained_p[shadowed]).mean()) if bool(shadowed.any()) else None,
            "mean_learned_over_trained_strongest_visible_cells":
                float((learned_p[lit] / trained_p[lit]).mean()) if bool(lit.any()) else None,
            "mean_learned_strongest_probability_occluded_cells":
                float(learned_p[shadowed].mean()) if bool(shadowed.any()) else None,
            "mean_trained_strongest_probability_occluded_cells":
                float(trained_p[shadowed].mean()) if bool(shadowed.any()) else None,
        }
    (out / "learned.json").write_text(json.dumps({
        "init": config.learned.init, "grid": config.trained.grid, "table": table.tolist(),
        "trained_table": base.tolist(), "strongest_light": strongest.tolist(),
        "strongest_occlusion_rate": occlusion.tolist(), "summary": stats}, indent=1))
    _plot_selection_factors(trained_p[used], learned_p[used], occlusion[used], out / "learned_factors.png",
                            config.name)

    if config.learned.third_technique:   # equal samples: 3 per iteration for every method
        learned_label = "Direct Train+NoMax+Learned"
        methods = {
            "Direct Train+Uni": ([trained, uniform], [2, 1]),
            "Direct Train+NoMax": ([trained, nomax], [2, 1]),
            "Direct Train+NoMax+Uni": ([trained, nomax, uniform], [1, 1, 1]),
            learned_label: ([trained, nomax, learned], [1, 1, 1]),
            "power Train+Uni": ([trained, uniform], [2, 1]),
        }
    else:
        learned_label = "Direct Train+Learned"
        methods = {
            "Direct Train+Uni": ([trained, uniform], [1, 1]),
            "Direct Train+NoMax": ([trained, nomax], [1, 1]),
            learned_label: ([trained, learned], [1, 1]),
            "power Train+Uni": ([trained, uniform], [1, 1]),
        }
    results, noise = _evaluate(config, scene, test_points, methods, [trained, uniform, nomax], generator)
    comparisons = [
        _comparison("learned-vs-nomax", learned_label, "Direct Train+NoMax", results, None),
        _comparison("learned-vs-uniform", learned_label, "Direct Train+Uni", results, None),
        _comparison("nomax-vs-uniform", "Direct Train+NoMax", "Direct Train+Uni", results, 3.7),
        _comparison("learned-vs-power", learned_label, "power Train+Uni", results, None),
    ]
    if config.learned.third_technique:
        comparisons.append(_comparison("learned-vs-nomax-uniform", learned_label, "Direct Train+NoMax+Uni",
                                       results, None))
    metrics = {"methods": results, "comparisons": comparisons, "reference_noise_mse": noise,
               "training": {"objective": config.training.objective, "first": history[0], "last": history[-1],
                            "steps": config.training.steps, "time_s": train_seconds, "history": history,
                            "samples_per_pixel": int(directions.shape[1])},
               "learned": stats}
    summary = [f"# {config.name}: learned light selection next to Trained ({config.scene['type']})", "",
               f"Learned per-cell table initialised at {config.learned.init}; objective {config.training.objective} "
               f"variance, {config.training.steps} Adam steps: {history[0]:.4g} -> {history[-1]:.4g} "
               f"(training pixels, fixed samples).", "",
               f"Held-out pixels, fresh samples, {config.evaluation.samples_per_technique} samples per technique "
               f"per pixel; reference noise MSE {noise:.3g}.", ""] + _methods_table(results) + [""] \
        + _comparison_lines(comparisons) + ["",
        f"Cells whose strongest light is mostly occluded in training (>50% of its samples f = 0): "
        f"{stats['cells_strongest_mostly_occluded']}; there the learned probability of that light is "
        f"{_fmt(stats['mean_learned_strongest_probability_occluded_cells'])} vs Trained "
        f"{_fmt(stats['mean_trained_strongest_probability_occluded_cells'])} (learned/Trained ratio "
        f"{_fmt(stats['mean_learned_over_trained_strongest_occluded_cells'])}); in mostly-visible cells the "
        f"ratio is {_fmt(stats['mean_learned_over_trained_strongest_visible_cells'])}.",
        "",
        f"Total-variation distance of the learned table (cells weighted by training samples) to NoMax "
        f"{stats['tv_distance_learned_to_nomax']:.3f}, to Trained {stats['tv_distance_learned_to_trained']:.3f}, "
        f"to Uniform {stats['tv_distance_learned_to_uniform']:.3f} (NoMax to Trained: "
        f"{stats['tv_distance_nomax_to_trained']:.3f})."]
    if config.learned.third_technique:
        summary += ["", "Third technique: the learned table is trained next to Trained AND NoMax; two-technique "
                        "baselines take 2 Trained + 1 other sample per iteration (3 per iteration everywhere)."]
    return metrics, summary


def _fmt(value) -> str:
    return "n/a" if value is None else f"{value:.3g}"


def _occlusion_of_strongest(f_train: Tensor, hits, strongest_per_pixel: Tensor, cells: Tensor,
                            cell_count: int) -> tuple[Tensor, Tensor]:
    """Per cell: fraction of training samples that hit the cell's strongest light with f = 0 (occluded),
    and the number of such samples. f_train [P, S]; hits.hit [P, S, L]; strongest_per_pixel [P]."""
    on_strongest = hits.hit.gather(-1, strongest_per_pixel[:, None, None].expand(-1, hits.hit.shape[1], 1))[..., 0]
    blocked = on_strongest & (f_train <= 0)
    total = torch.zeros(cell_count, dtype=torch.float64).index_add_(0, cells, on_strongest.sum(-1).double())
    occluded = torch.zeros(cell_count, dtype=torch.float64).index_add_(0, cells, blocked.sum(-1).double())
    rate = torch.where(total > 0, occluded / total.clamp_min(1), torch.zeros_like(total))
    return rate, total


def _plot_selection_factors(trained_p: Tensor, learned_p: Tensor, occlusion: Tensor, path: Path, name: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(5.5, 4.5))
    scatter = axis.scatter(trained_p.numpy(), learned_p.numpy(), c=occlusion.numpy(), cmap="viridis", vmin=0, vmax=1,
                           s=14)
    axis.plot([0, 1], [0, 1], color="0.6", lw=0.8, label="learned = Trained")
    axis.set_xlabel("Trained: P(strongest light | cell)")
    axis.set_ylabel("learned: P(strongest light | cell)")
    axis.set_title(f"{name}: per grid cell")
    figure.colorbar(scatter, label="training occlusion rate of the strongest light")
    axis.legend(loc="upper left")
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def _plane_orientation(config: PlaneDesignConfig, scene, train_points, test_points, generator: torch.Generator,
                       out: Path, dtype: torch.dtype):
    from mislab.techniques.geometry import intersect_lights
    from mislab.techniques.light_points import make_point_sampler
    from mislab.techniques.light_selection import GridLightSelection, LightTechnique, UniformSelection

    lights = scene.lights
    selection = UniformSelection(lights.count)
    spherical = LightTechnique(selection, make_point_sampler("spherical", lights), name="spherical")
    uniform_area = LightTechnique(selection, make_point_sampler("uniform-area", lights), name="uniform-area")
    parallel = LightTechnique(selection, make_point_sampler("parallel", lights, clip_epsilon=config.clip_epsilon),
                              name="parallel")
    regions = None
    if config.learned.regions is not None:
        regions_spec = config.learned.regions
        resolution = [regions_spec] * 3 if isinstance(regions_spec, int) else list(regions_spec)
        regions = GridLightSelection(scene.bounds, resolution, torch.zeros(math.prod(resolution), lights.count),
                                     name="regions")
    learned_sampler = LearnedPlaneSampler(lights, config.learned.initial_fraction, regions,
                                          clip_epsilon=config.clip_epsilon)
    learned = LightTechnique(selection, learned_sampler, name="learned-plane")
    fixed = [spherical, parallel] if config.learned.third_technique else [spherical]
    counts = [1] * (len(fixed) + 1)

    data = _sample_training_set(scene, train_points, [spherical, uniform_area, parallel],
                                config.training.samples_per_pixel, generator, config.evaluation.chunk_pixels)
    directions, f_train, q_train = data["directions"], data["f"], data["q"]
    with torch.no_grad():
        hits = intersect_lights(train_points.position, directions, learned_sampler._lights_for(train_points))
        fixed_pdf = torch.stack([t.pdf(train_points, directions) for t in fixed], -1)          # [P, S, F]
        uniform_probabilities = selection.probabilities(train_points)
    pixels = train_points.count

    def objective() -> Tensor:
        probabilities = effective_selection(uniform_probabilities, learned_sampler.can_sample(train_points))
        per_light = learned_sampler.pdf(train_points, directions, hits)                         # [P, S, L]
        learned_pdf = (per_light * probabilities[:, None, :]).sum(-1)
        pdf = torch.cat([fixed_pdf, learned_pdf.unsqueeze(-1)], -1)
        return variance_objective(config.training.objective, f_train, pdf, q_train, counts).sum() / pixels

    scan = {}
    if config.learned.scan:
        with torch.no_grad():
            saved = learned_sampler.fraction.detach().clone()
            for value in config.learned.scan:
                learned_sampler.fraction.fill_(value)
                scan[value] = float(objective())
            learned_sampler.fraction.copy_(saved)
        _plot_scan(scan, out / "objective_scan.png", config.name)
    initial_angle = _angles(learned_sampler, test_points)
    history, train_seconds = _train(config, objective, learned_sampler.parameters(), out, "plane orientation")
    torch.save(learned_sampler.state_dict(), out / "learned.pt")
    angles = _angles(learned_sampler, test_points)
    with torch.no_grad():
        light_angle = torch.rad2deg(torch.arccos((learned_sampler.light_facing_normal(test_points)
                                                  * test_points.normal).sum(-1).clamp(-1, 1)))
    tilted = light_angle > 10.0
    angle_stats = {
        "fraction": learned_sampler.fraction.detach().tolist(),
        "initial_fraction": config.learned.initial_fraction,
        "mean_angle_to_shading_normal_deg": float(angles.mean()),
        "mean_angle_to_shading_normal_initial_deg": float(initial_angle.mean()),
        "mean_angle_light_normal_to_shading_normal_deg": float(light_angle.mean()),
        "mean_angle_to_shading_normal_deg_tilted_pixels": float(angles[tilted].mean()) if bool(tilted.any()) else None,
        "mean_angle_light_normal_to_shading_normal_deg_tilted_pixels":
            float(light_angle[tilted].mean()) if bool(tilted.any()) else None,
        "tilted_pixels": int(tilted.sum()),
        "objective_scan": {str(k): v for k, v in scan.items()},
    }
    (out / "learned.json").write_text(json.dumps({"regions": config.learned.regions, "third_technique":
                                                  config.learned.third_technique, **angle_stats}, indent=1))
    _plot_angles(angles, light_angle, out / "plane_angles.png", config.name)

    learned_label = "Direct Sp+Par+Learned" if config.learned.third_technique else "Direct Sp+Learned"
    methods = {
        "Spherical alone": ([spherical], [2] if not config.learned.third_technique else [3]),
        "Direct Sp+UniArea": ([spherical, uniform_area], [1, 1]),
        "Direct Sp+Par": ([spherical, parallel], [1, 1]),
        learned_label: (fixed + [learned], counts),
    }
    if config.learned.third_technique:   # equal samples: 3 per iteration for every method
        methods["Direct Sp+UniArea"] = ([spherical, uniform_area], [2, 1])
        methods["Direct Sp+Par"] = ([spherical, parallel], [2, 1])
    results, noise = _evaluate(config, scene, test_points, methods, [spherical, uniform_area, parallel], generator)
    comparisons = [
        _comparison("learned-vs-parallel", learned_label, "Direct Sp+Par", results, None),
        _comparison("learned-vs-spherical", learned_label, "Spherical alone", results, None),
        _comparison("parallel-vs-spherical", "Direct Sp+Par", "Spherical alone", results, 2.12),
    ]
    metrics = {"methods": results, "comparisons": comparisons, "reference_noise_mse": noise,
               "training": {"objective": config.training.objective, "first": history[0], "last": history[-1],
                            "steps": config.training.steps, "time_s": train_seconds, "history": history,
                            "samples_per_pixel": int(directions.shape[1])},
               "learned": angle_stats}
    where = "one global fraction" if regions is None else f"one fraction per cell of a {config.learned.regions} grid"
    summary = [f"# {config.name}: learned plane orientation next to Spherical ({config.scene['type']})", "",
               f"Plane normal m(t) rotated from the light-facing normal (t=0, Uniform area) towards the shading "
               f"normal (t=1, Parallel), {where}, t initialised at {config.learned.initial_fraction}; objective "
               f"{config.training.objective} variance, {config.training.steps} Adam steps: {history[0]:.4g} -> "
               f"{history[-1]:.4g}.", "",
               f"Learned t: {_short(angle_stats['fraction'])}. Mean angle between learned plane normal and shading "
               f"normal over held-out pixels: {angle_stats['mean_angle_to_shading_normal_deg']:.2f} deg (initial "
               f"{angle_stats['mean_angle_to_shading_normal_initial_deg']:.2f} deg; light normal vs shading normal "
               f"{angle_stats['mean_angle_light_normal_to_shading_normal_deg']:.2f} deg). On the "
               f"{angle_stats['tilted_pixels']} pixels whose surface is tilted >10 deg from the light: "
               f"{_fmt(angle_stats['mean_angle_to_shading_normal_deg_tilted_pixels'])} deg (light normal "
               f"{_fmt(angle_stats['mean_angle_light_normal_to_shading_normal_deg_tilted_pixels'])} deg).", "",
               f"Held-out pixels, fresh samples, {config.evaluation.samples_per_technique} iterations; "
               f"reference noise MSE {noise:.3g}.", ""] + _methods_table(results) + [""] \
        + _comparison_lines(comparisons)
    if config.learned.third_technique:
        summary += ["", "Note: with the third technique, 'Direct Sp+Par' and 'Direct Sp+UniArea' here take 2 "
                        "Spherical + 1 other sample per iteration so that all methods use 3 samples per iteration."]
    return metrics, summary


def _plot_scan(scan: dict[float, float], path: Path, name: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(5.5, 4))
    axis.plot(list(scan), list(scan.values()), "o-")
    axis.axvline(0.0, color="0.6", lw=0.8)
    axis.axvline(1.0, color="k", lw=0.8)
    axis.set_xlabel("global fraction t (0 = Uniform area, 1 = Parallel)")
    axis.set_ylabel("training objective (mean optimal variance)")
    axis.set_title(f"{name}: objective along t")
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def _short(values: list[float]) -> str:
    if len(values) <= 4:
        return ", ".join(f"{v:.3f}" for v in values)
    array = np.asarray(values)
    return f"{len(values)} values, mean {array.mean():.3f}, min {array.min():.3f}, max {array.max():.3f}"


def _angles(sampler: LearnedPlaneSampler, points) -> Tensor:
    with torch.no_grad():
        return torch.rad2deg(sampler.angle_to_shading_normal(points)).double()


def _plot_angles(angles: Tensor, light_angle: Tensor, path: Path, name: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(5.5, 4.5))
    axis.scatter(light_angle.numpy(), angles.numpy(), s=3, alpha=0.4)
    top = float(max(light_angle.max(), angles.max(), 1.0))
    axis.plot([0, top], [0, top], color="0.6", lw=0.8, label="Uniform area (plane parallel to light)")
    axis.plot([0, top], [0, 0], color="k", lw=0.8, label="Parallel (plane parallel to surface)")
    axis.set_xlabel("angle(light normal, shading normal) [deg]")
    axis.set_ylabel("angle(learned plane normal, shading normal) [deg]")
    axis.set_title(f"{name}: held-out pixels")
    axis.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
