"""``summary.md`` of a scene design run: what was trained, what it learned, how it compares.

Every sentence states a number of the run's metrics.json (``mislab report`` gives the full
rendering-style section with images, maps and charts).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["scene_summary"]


def _fmt(value: Any) -> str:
    return "n/a" if value is None else f"{value:.3g}"


def _short(values: list[float]) -> str:
    if len(values) <= 4:
        return ", ".join(f"{v:.3f}" for v in values)
    array = np.asarray(values)
    return f"{len(values)} values, mean {array.mean():.3f}, min {array.min():.3f}, max {array.max():.3f}"


def _methods_table(methods: dict[str, Any]) -> list[str]:
    lines = ["| method | weighting | counts | K | MSE (held-out pixels) +- std. error | time [s] |",
             "|---|---|---|---|---|---|"]
    for label, entry in methods.items():
        if entry.get("skipped"):
            lines.append(f"| {label} | {entry['weighting']['method']} | {entry['counts']} | "
                         f"{entry['samples_per_technique']} | skipped: {entry['skipped']} | |")
            continue
        lines.append(f"| {label} | {entry['weighting']['method']} | {entry['counts']} | "
                     f"{entry['samples_per_technique']} | {_fmt(entry.get('mse'))} +- {_fmt(entry.get('mse_stderr'))} "
                     f"| {_fmt(entry.get('time_s'))} |")
    return lines


def _comparison_lines(comparisons: list[dict[str, Any]]) -> list[str]:
    lines = []
    for c in comparisons:
        interval = c.get("equal_sample_improvement_ci95")
        spread = f" (95% interval {interval[0]:.3g}-{interval[1]:.3g})" if interval else ""
        paper = f"; paper, its own scene: {c['paper']}x" if c.get("paper") is not None else ""
        lines.append(f"- {c['name']}: equal-sample MSE improvement {_fmt(c['equal_sample_improvement'])}x{spread}, "
                     f"equal time {_fmt(c.get('equal_time_speedup'))}x ({c['method']} vs {c['baseline']}{paper})")
    return lines


def _selection_lines(config, metrics: dict[str, Any]) -> list[str]:
    stats, training = metrics["learned"], metrics["training"]
    lines = [f"Learned per-cell table initialised at {config.learned.init}, trained next to "
             f"{len(config.training.fixed)} fixed technique(s); objective {training['objective']} variance, "
             f"{training['steps']} Adam steps: {training['first']:.4g} -> {training['last']:.4g} "
             "(training pixels, fixed samples).", "",
             f"Cells whose strongest light is mostly occluded in training (>50% of its samples f = 0): "
             f"{stats['cells_strongest_mostly_occluded']}; there the learned probability of that light is "
             f"{_fmt(stats['mean_learned_strongest_probability_occluded_cells'])} vs Trained "
             f"{_fmt(stats['mean_trained_strongest_probability_occluded_cells'])} (learned/Trained ratio "
             f"{_fmt(stats['mean_learned_over_trained_strongest_occluded_cells'])}); in mostly-visible cells the "
             f"ratio is {_fmt(stats['mean_learned_over_trained_strongest_visible_cells'])}.", "",
             f"Total-variation distance of the learned table (cells weighted by training samples) to NoMax "
             f"{stats['tv_distance_learned_to_nomax']:.3f}, to Trained {stats['tv_distance_learned_to_trained']:.3f}, "
             f"to Uniform {stats['tv_distance_learned_to_uniform']:.3f} (NoMax to Trained: "
             f"{stats['tv_distance_nomax_to_trained']:.3f})."]
    return lines


def _plane_lines(config, metrics: dict[str, Any]) -> list[str]:
    stats, training = metrics["learned"], metrics["training"]
    regions = config.learned.technique.options.regions
    where = "one global fraction" if regions is None else f"one fraction per cell of a {regions} grid"
    return [f"Plane normal m(t) rotated from the light-facing normal (t=0, Uniform area) towards the shading "
            f"normal (t=1, Parallel), {where}, t initialised at {stats['initial_fraction']}; objective "
            f"{training['objective']} variance, {training['steps']} Adam steps: {training['first']:.4g} -> "
            f"{training['last']:.4g}.", "",
            f"Learned t: {_short(stats['fraction'])}. Mean angle between learned plane normal and shading "
            f"normal over held-out pixels: {stats['mean_angle_to_shading_normal_deg']:.2f} deg (initial "
            f"{stats['mean_angle_to_shading_normal_initial_deg']:.2f} deg; light normal vs shading normal "
            f"{stats['mean_angle_light_normal_to_shading_normal_deg']:.2f} deg). On the "
            f"{stats['tilted_pixels']} pixels whose surface is tilted >10 deg from the light: "
            f"{_fmt(stats['mean_angle_to_shading_normal_deg_tilted_pixels'])} deg (light normal "
            f"{_fmt(stats['mean_angle_light_normal_to_shading_normal_deg_tilted_pixels'])} deg)."]


def scene_summary(config, metrics: dict[str, Any]) -> str:
    """The Markdown text of ``summary.md`` from the run's config and metrics.json contents."""
    selection = metrics["design"] == "light_selection"
    what = "learned light selection next to Trained" if selection else "learned plane orientation"
    lines = [f"# {metrics['name']}: {what} ({metrics['scene']['type']})", ""]
    lines += _selection_lines(config, metrics) if selection else _plane_lines(config, metrics)
    pixels = metrics["pixels"]
    lines += ["", f"{pixels['training']} training pixels; evaluated on the {pixels['held_out']} held-out pixels "
                  f"with fresh samples (the experiments layer: equal samples, seeds of its own) against the scene's "
                  f"reference (noise MSE {_fmt(metrics['reference']['noise_mse'])}).", ""]
    lines += _methods_table(metrics["methods"]) + [""] + _comparison_lines(metrics["comparisons"])
    lines += ["", f"Total run time {metrics['timing']['total_s']:.0f} s (timings on a shared machine are noisy)."]
    return "\n".join(lines) + "\n"
