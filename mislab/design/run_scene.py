"""Scene technique design: learn a light-selection table (NoMax) or a plane orientation (Parallel).

Pipeline of one run (all in SOLID ANGLE at the shading point, the measure of every technique):

1. The experiment of the config (:class:`mislab.experiments.runner.Experiment`): the scene, one
   shading point per pixel, the scene's reference. The shading points are split at random (the
   design's ``seed``) into TRAINING and HELD-OUT pixels (``training.pixel_fraction``, caps
   ``training.max_pixels`` / ``training.held_out_pixels``).
2. The techniques of ``training`` and ``learned.technique`` are the experiment's own instances (one
   per spec, the same in training and evaluation). A fixed training set on the training pixels
   (:func:`mislab.design.training.sample_training_set`): ``samples_per_pixel`` directions from the
   equal-count mixture of ``training.proposal``, the integrand f there (channel mean).
3. Adam on the summed estimated variance (``training.objective``) of [``training.fixed`` ...,
   learned] (:mod:`mislab.design.training`); the learned instance is trained in place.
4. ``learned.pt`` (the learned module's ``state_dict``: a rendering config names it as the learned
   technique's ``parameters``), ``learned.json`` (what was learned, :mod:`mislab.design.analysis`),
   charts ``objective.png`` and ``learned_factors.png`` / ``plane_angles.png`` / ``objective_scan.png``.
5. The methods of the config on the held-out pixels through the experiments layer
   (:mod:`mislab.design.evaluation`): images, weight maps, charts and a ``metrics.json`` with the
   rendering schema plus the design keys (``design``, ``training``, ``learned``, ``pixels``,
   ``phases_s``; docs/metrics-schema.md), then ``summary.md``.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import torch

from mislab import plots
from mislab.design import analysis, training
from mislab.design.config import LightSelectionDesignConfig, PlaneDesignConfig, SceneDesignConfig
from mislab.design.evaluation import evaluate_held_out
from mislab.design.summary import scene_summary
from mislab.experiments.runner import Experiment, metrics_head
from mislab.outputs import atomic_write, write_json, write_text, write_yaml

__all__ = ["run_scene_design"]


def run_scene_design(config: SceneDesignConfig, out: Path, info: dict[str, Any],
                     show_progress: bool | None = None) -> dict[str, Any]:
    """Run a light_selection or plane_orientation design (module docstring) into the folder ``out``;
    ``info`` is the run's run_info (also recorded in metrics.json); show_progress: the bars of
    training and rendering (None: the config's ``show_progress``). Returns the metrics dict."""
    show_progress = config.show_progress if show_progress is None else show_progress
    started = time.time()
    out = Path(out)
    write_yaml(out / "config.resolved.yaml", config.model_dump(mode="json"))
    generator = torch.Generator().manual_seed(config.seed)
    experiment = Experiment(config, show_progress=None if show_progress else False)   # None: on a terminal
    try:
        return _run(config, experiment, generator, out, info, started, show_progress)
    finally:
        experiment.close()


def _run(config: SceneDesignConfig, experiment: Experiment, generator: torch.Generator, out: Path,
         info: dict[str, Any], started: float, show_progress: bool) -> dict[str, Any]:
    settings = config.training
    view = experiment.view
    points = view.points
    train_index, held_out = training.split_pixels(points.count, settings.pixel_fraction, settings.max_pixels,
                                                  settings.held_out_pixels, generator)
    training.check_split(points.count, train_index.numel(), held_out.numel(), view.width, view.height)
    train_points, test_points = points.index(train_index), points.index(held_out)
    learned = experiment.techniques([config.learned.technique])[0]
    fixed = experiment.techniques(settings.fixed)
    proposal = experiment.techniques(settings.proposal)
    phases = {"setup_s": experiment.setup_time_s}

    tick = time.perf_counter()
    data = training.sample_training_set(experiment.scene, train_points, proposal, settings.samples_per_pixel,
                                        generator, settings.chunk_pixels)
    phases["training_set_s"] = time.perf_counter() - tick
    if isinstance(config, LightSelectionDesignConfig):
        trained, learned_block, charts = _train_selection(config, learned, fixed, train_points, data, out,
                                                                  show_progress)
    else:
        trained, learned_block, charts = _train_plane(config, learned, fixed, train_points, test_points, data,
                                                              out, show_progress)
    phases["training_s"] = trained["time_s"]

    tick = time.perf_counter()
    evaluated = evaluate_held_out(experiment, held_out, out)
    phases["evaluation_s"] = time.perf_counter() - tick
    evaluated["charts"] = dict(evaluated["charts"], **charts)
    metrics = metrics_head(config, out) | evaluated | {
        "timing": {"setup_s": experiment.setup_time_s, "total_s": time.time() - started,
                   "light_tables": experiment.light_tables},
        "own_pdf_zero_samples": experiment.own_pdf_zero_samples,
        "design": config.design,
        "training": trained,
        "learned": learned_block,
        "pixels": {"training": int(train_points.count), "held_out": int(test_points.count)},
        "phases_s": phases,
        "run_info": info,
    }
    write_json(out / "metrics.json", metrics)
    write_text(out / "summary.md", scene_summary(config, metrics))
    return metrics


def _train(config: SceneDesignConfig, objective, parameters, out: Path, label: str,
           show_progress: bool = True) -> dict[str, Any]:
    """Adam on ``objective``; the ``training`` block of metrics.json; writes objective.png."""
    settings = config.training
    start = time.perf_counter()
    history = training.fit(objective, parameters, settings.steps, settings.learning_rate,
                           description=f"design {label}", show_progress=show_progress)
    seconds = time.perf_counter() - start
    plots.objective_history(out / "objective.png", {f"{settings.objective} objective": history},
                            f"{config.name}: training objective (mean over training pixels)")
    return {"objective": settings.objective, "first": history[0], "last": history[-1], "steps": settings.steps,
            "learning_rate": settings.learning_rate, "time_s": seconds, "history": history}


def _save_parameters(module: torch.nn.Module, out: Path) -> None:
    state = module.state_dict()
    atomic_write(out / "learned.pt", lambda temporary: torch.save(state, temporary))


def _train_selection(config: LightSelectionDesignConfig, learned, fixed: list, points, data: training.TrainingSet,
                     out: Path, show_progress: bool = True) -> tuple[dict[str, Any], dict[str, Any], dict[str, str]]:
    selection = learned.selection
    trained_table = fixed[0].selection.table          # training.fixed[0]: Trained on the same grid (config)
    if config.learned.init == "trained":
        selection.start_from(trained_table)
    objective, problem = training.selection_objective(learned, fixed, points, data, config.training.objective)
    trained = _train(config, objective, selection.parameters(), out, "light selection", show_progress)
    trained["samples_per_pixel"] = data.samples_per_pixel
    _save_parameters(selection, out)
    statistics = analysis.selection_statistics(selection.table, trained_table, data.f, problem.hits, problem.cells)
    write_json(out / "learned.json", {"technique": config.learned.technique.dump(), "init": config.learned.init,
                                      **statistics.tables, "summary": statistics.summary}, indent=1)
    plots.selection_factors(out / "learned_factors.png", statistics.trained_p.numpy(), statistics.learned_p.numpy(),
                            statistics.occlusion.numpy(), f"{config.name}: per grid cell")
    return trained, statistics.summary, {"objective": "objective.png", "learned_factors": "learned_factors.png"}


def _train_plane(config: PlaneDesignConfig, learned, fixed: list, points, test_points, data: training.TrainingSet,
                 out: Path, show_progress: bool = True) -> tuple[dict[str, Any], dict[str, Any], dict[str, str]]:
    sampler = learned.point_sampler
    objective = training.plane_objective(learned, fixed, points, data, config.training.objective)
    charts = {"objective": "objective.png"}
    scan = {}
    if config.learned.scan:
        with torch.no_grad():
            saved = sampler.fraction.detach().clone()
            for value in config.learned.scan:
                sampler.fraction.fill_(value)
                scan[value] = float(objective())
            sampler.fraction.copy_(saved)
        plots.objective_scan(out / "objective_scan.png", scan, f"{config.name}: objective along t")
        charts["objective_scan"] = "objective_scan.png"
    initial_angles = analysis.plane_angles(sampler, test_points)
    initial_fraction = config.learned.technique.options.initial_fraction
    trained = _train(config, objective, sampler.parameters(), out, "plane orientation", show_progress)
    trained["samples_per_pixel"] = data.samples_per_pixel
    _save_parameters(sampler, out)
    summary, angles, light_angle = analysis.plane_statistics(sampler, test_points, initial_angles, initial_fraction)
    summary["objective_scan"] = {str(key): value for key, value in scan.items()}
    write_json(out / "learned.json", {"technique": config.learned.technique.dump(), **summary}, indent=1)
    plots.plane_angles(out / "plane_angles.png", light_angle.numpy(), angles.numpy(), f"{config.name}: held-out pixels")
    charts["plane_angles"] = "plane_angles.png"
    return trained, summary, charts
