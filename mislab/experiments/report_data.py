"""From rendered images to the entries of metrics.json: per-method figures and files, Table-1
comparisons, the equal-time pass, the sample-count ladder and the charts.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from mislab import plots
from mislab.experiments import metrics
from mislab.outputs import slug, write_exr, write_npz, write_png
from mislab.techniques.registry import seed_form

#: A pixel is "mostly zero" when more than this fraction of its samples have f = 0 (shadowed,
#: or BSDF samples missing the lights), "mostly non-zero" below ``NONZERO_FRACTION``.
MOSTLY_ZERO_FRACTION = 0.5
NONZERO_FRACTION = 0.1


def technique_name(spec: Any) -> str:
    """Short human name of a technique spec, e.g. 'light trained/spherical' (from its flat seed form)."""
    flat = seed_form(spec)
    details = [str(flat[key]) for key in ("selection", "light", "point") if key in flat]
    return str(flat["type"]) + (" " + "/".join(details) if details else "")


def exposure_of(image: np.ndarray) -> float:
    """Exposure mapping the 99th percentile of the positive pixels to 1 (the tone mapping's default rule)."""
    positive = np.asarray(image)[np.asarray(image) > 0]
    level = float(np.percentile(positive, 99)) if positive.size else 1.0
    return 1.0 / level if level > 0 else 1.0


def weight_statistics(maps: np.ndarray, valid: np.ndarray, zero_fraction: np.ndarray, emitters_valid: np.ndarray,
                      names: list[str]) -> dict[str, Any]:
    """Computed facts of a weight map [H, W, N] over valid pixels, per technique.

    fraction_negative: share of pixels whose contribution-weighted weight is < 0;
    mean / p05 / p50 / p95 over pixels; mean_mostly_zero / mean_mostly_nonzero: mean weight over
    pixels where more than 50% / fewer than 10% of the samples have f = 0.
    """
    mask = valid & emitters_valid
    mostly_zero = mask & (zero_fraction > MOSTLY_ZERO_FRACTION)
    mostly_nonzero = mask & (zero_fraction < NONZERO_FRACTION)
    result: dict[str, Any] = {"pixels": int(mask.sum()), "pixels_mostly_zero": int(mostly_zero.sum()),
                              "pixels_mostly_nonzero": int(mostly_nonzero.sum()), "techniques": {}}
    for index, name in enumerate(names):
        values = maps[..., index]
        chosen = values[mask]
        entry: dict[str, Any] = {"index": index}
        if chosen.size:
            entry.update(mean=float(chosen.mean()), fraction_negative=float((chosen < 0).mean()),
                         p05=float(np.percentile(chosen, 5)), p50=float(np.percentile(chosen, 50)),
                         p95=float(np.percentile(chosen, 95)))
        entry["mean_mostly_zero"] = float(values[mostly_zero].mean()) if mostly_zero.any() else None
        entry["mean_mostly_nonzero"] = float(values[mostly_nonzero].mean()) if mostly_nonzero.any() else None
        result["techniques"][f"{index}: {name}"] = entry
    return result


def _write_image_pair(out: Path, stem: str, image: np.ndarray, exposure: float) -> dict[str, str]:
    exr = Path("images") / f"{stem}.exr"
    png = Path("images") / f"{stem}.png"
    write_exr(out / exr, np.asarray(image, dtype=np.float32))
    # one exposure (the reference's) for every PNG of a run: one tone mapping
    write_png(out / png, np.asarray(image, dtype=np.float32), exposure=exposure)
    return {"exr": str(exr), "png": str(png)}


def method_entries(experiment, main: dict, out: Path) -> dict[str, Any]:
    """metrics.json ``methods``: figures of every method at its main budget; writes its files."""
    config = experiment.config
    valid = experiment.view.valid.numpy()
    exposure = exposure_of(experiment.reference)       # one tone mapping for all PNGs of the run
    _write_image_pair(out, "reference", experiment.reference, exposure)
    light_factor = int(experiment.scene.lights.count) if config.per_light else 1
    entries = {}
    for method in config.methods:
        samples = config.samples_of(method)
        rendered = main[(method.label, samples)]
        entry: dict[str, Any] = {
            "samples_per_technique": samples,
            "counts": list(method.counts),
            "total_samples_per_pixel": samples * sum(method.counts) * light_factor,
            "techniques": [technique_name(spec) for spec in method.techniques],
            "technique_specs": [spec.dump() for spec in method.techniques],
            "weighting": method.weighting.dump(),
        }
        if rendered.skipped:
            entry["skipped"] = rendered.skipped
            entries[method.label] = entry
            continue
        entry.update(experiment.metrics(rendered.image))
        entry.update(time_s=rendered.time_s, sampling_time_s=rendered.sampling_time_s,
                     estimator_time_s=rendered.estimator_time_s, wall_time_s=rendered.wall_time_s,
                     cpu_time_s=rendered.cpu_time_s, clock=config.clock)
        if rendered.allocation is not None:     # per-pixel counts chosen by a pilot (experiments.allocation)
            entry["allocation"] = rendered.allocation
        stem = slug(method.label)
        files = _write_image_pair(out, stem, rendered.image, exposure)
        error_map = metrics.relative_error_map(rendered.image, experiment.reference)
        files["relative_error_png"] = str(Path("errors") / f"{stem}_relerr.png")
        plots.scalar_map(out / files["relative_error_png"], error_map, valid=valid,
                         title=f"{method.label}: per-pixel relative squared error")
        files["relative_error_exr"] = str(Path("errors") / f"{stem}_relerr.exr")
        write_exr(out / files["relative_error_exr"], np.repeat(error_map[..., None], 3, axis=-1).astype(np.float32))
        if rendered.weight_maps is not None:
            names = entry["techniques"]
            files["weights_png"] = str(Path("weights") / f"{stem}.png")
            files["weights_npz"] = str(Path("weights") / f"{stem}.npz")
            plots.diverging_maps(out / files["weights_png"], rendered.weight_maps, names,
                                 valid=rendered.weight_valid & valid,
                                 suptitle=f"{method.label}: contribution-weighted mean weight per technique")
            write_npz(out / files["weights_npz"], maps=rendered.weight_maps, valid=rendered.weight_valid,
                      zero_fraction=rendered.zero_fraction)
            entry["weight_stats"] = weight_statistics(rendered.weight_maps, rendered.weight_valid,
                                                      rendered.zero_fraction, valid, names)
        entry["files"] = files
        entries[method.label] = entry
    _region_errors(experiment, main, entries, valid)
    return entries


def _region_errors(experiment, main: dict, entries: dict[str, Any], valid: np.ndarray) -> None:
    """Per-method MSE in 'mostly zero' vs 'mostly non-zero' pixels (e.g. shadow vs lit).

    The regions come from the zero-sample fraction map of the first method (config order) that has
    weight maps, so every method is measured on the same pixels; stored as ``mse_mostly_zero`` /
    ``mse_mostly_nonzero`` and ``region_source`` in each method entry.
    """
    config = experiment.config
    source = next((m for m in config.methods
                   if main[(m.label, config.samples_of(m))].zero_fraction is not None), None)
    if source is None:
        return
    zero_fraction = main[(source.label, config.samples_of(source))].zero_fraction
    regions = {"mostly_zero": valid & (zero_fraction > MOSTLY_ZERO_FRACTION),
               "mostly_nonzero": valid & (zero_fraction < NONZERO_FRACTION)}
    for method in config.methods:
        rendered = main[(method.label, config.samples_of(method))]
        if rendered.skipped:
            continue
        entry = entries[method.label]
        entry["region_source"] = source.label
        for name, mask in regions.items():
            figures = experiment.metrics(rendered.image, mask) if mask.any() else {}
            entry[f"mse_{name}"] = figures.get("mse")
            entry[f"pixels_{name}"] = int(mask.sum())


def comparisons(experiment, main: dict, methods: dict[str, Any]) -> list[dict[str, Any]]:
    """metrics.json ``comparisons`` at equal samples (equal time is filled in by :func:`equal_time`)."""
    result = []
    for comparison in experiment.config.comparisons:
        method, baseline = methods[comparison.method], methods[comparison.baseline]
        improvement = metrics.ratio(baseline.get("mse"), method.get("mse"))
        cost_method = _cost_per_sample(method)
        cost_baseline = _cost_per_sample(baseline)
        target = comparison.target if comparison.target is not None else comparison.paper
        entry = {
            "name": comparison.name,
            "method": comparison.method,
            "baseline": comparison.baseline,
            "equal_sample_improvement": improvement,
            "equal_sample_improvement_ci95": metrics.ratio_interval(baseline.get("mse"), baseline.get("mse_stderr"),
                                                                    method.get("mse"), method.get("mse_stderr")),
            "equal_time_speedup": None,
            "overhead": metrics.overhead(cost_method, cost_baseline),
            "same_total_samples": method.get("total_samples_per_pixel") == baseline.get("total_samples_per_pixel"),
            "paper": comparison.paper,
            "paper_equal_time": comparison.paper_equal_time,
            "paper_overhead": comparison.paper_overhead,
            "target": target,
            "target_reached": None if (target is None or improvement is None) else bool(improvement >= target),
            "shortfall_factor": (target / improvement if (target is not None and improvement and improvement < target)
                                 else None),
        }
        result.append(entry)
    return result


def _cost_per_sample(entry: dict[str, Any]) -> float | None:
    """Render time per total sample per pixel (overhead at the same total sample count)."""
    time_s, samples = entry.get("time_s"), entry.get("total_samples_per_pixel")
    if time_s is None or not samples:
        return None
    return time_s / samples


def equal_time(experiment, main: dict, comparison_entries: list[dict[str, Any]], rounds: int = 2,
               tolerance: float = 0.15) -> None:
    """Equal-time pass (paper Sec. 8.1): per comparison, K of the method from its measured cost so it
    takes about the baseline's time; renders those K and fills ``equal_time_speedup`` in place.

    Calibration: the cost per iteration comes from the equal-sample run; when the equal-time run
    misses the baseline's time by more than ``tolerance``, K is re-estimated from that run's cost
    and rendered again (at most ``rounds`` renders). The achieved times are reported.
    """
    from mislab.experiments.combine import Combiner

    config = experiment.config
    rendered = dict(main)
    plans = []
    for entry in comparison_entries:
        method, baseline = config.method(entry["method"]), config.method(entry["baseline"])
        method_run = main[(method.label, config.samples_of(method))]
        baseline_run = main[(baseline.label, config.samples_of(baseline))]
        if method_run.skipped or baseline_run.skipped:
            continue
        multiple = Combiner(method.weighting, method.counts).batch_iterations
        least = -(-method.weighting.entry.min_iterations // multiple) * multiple   # e.g. K >= 2 (uncorrelated)
        plans.append({"entry": entry, "method": method, "baseline_run": baseline_run, "calibration": method_run,
                      "multiple": multiple, "least": least, "samples": None})
    for round_index in range(rounds):
        jobs: dict[tuple[str, int], Any] = {}
        for plan in plans:
            if plan["samples"] is not None:
                run = rendered[(plan["method"].label, plan["samples"])]
                if abs(_full_time(run) / plan["baseline_run"].time_s - 1) <= tolerance:
                    continue
                plan["calibration"] = run
            calibration, baseline_run, multiple = plan["calibration"], plan["baseline_run"], plan["multiple"]
            samples = metrics.equal_time_samples(baseline_run.samples_per_technique, baseline_run.time_s,
                                                 calibration.samples_per_technique, _full_time(calibration),
                                                 minimum=plan["least"])
            samples = max(plan["least"], int(round(samples / multiple)) * multiple)
            if samples == plan["samples"]:
                continue
            plan["samples"] = samples
            if (plan["method"].label, samples) not in rendered:
                jobs[(plan["method"].label, samples)] = plan["method"]
        if not jobs:
            break
        rendered.update(experiment.render([(method, samples) for (label, samples), method in jobs.items()],
                                          f"equal-time {round_index + 1}", stride=config.budget.equal_time_stride))
    for plan in plans:
        entry, baseline_run, samples = plan["entry"], plan["baseline_run"], plan["samples"]
        run = rendered[(plan["method"].label, samples)]
        figures = experiment.metrics(run.image, run.valid)
        baseline_figures = experiment.metrics(baseline_run.image, run.valid)     # the same pixels
        entry["equal_time_speedup"] = metrics.ratio(baseline_figures.get("mse"), figures.get("mse"))
        entry["equal_time"] = {
            "method_samples_per_technique": samples,
            "baseline_samples_per_technique": baseline_run.samples_per_technique,
            "method_time_s": _full_time(run),
            "baseline_time_s": baseline_run.time_s,
            "time_ratio": metrics.ratio(_full_time(run), baseline_run.time_s),
            "pixel_fraction": run.pixel_fraction,
            "method_mse": figures.get("mse"),
            "baseline_mse": baseline_figures.get("mse"),
            "method_nonfinite_pixels": figures.get("nonfinite_pixels"),
        }


def ladder(experiment, main: dict) -> dict[str, list[dict[str, Any]]]:
    """Every ladder method at every ladder K (scaled by the method's K / budget K); for the charts."""
    config = experiment.config
    labels = config.budget.ladder_methods or [m.label for m in config.methods]
    jobs = []
    for label in labels:
        method = config.method(label)
        scale = config.samples_of(method) / config.budget.samples_per_technique
        for samples in config.budget.ladder:
            jobs.append((method, max(1, int(round(samples * scale)))))
    todo = [(m, k) for m, k in jobs if (m.label, k) not in main]
    rendered = dict(main)
    if todo:
        rendered.update(experiment.render(todo, "ladder", stride=config.budget.ladder_stride))
    result: dict[str, list[dict[str, Any]]] = {label: [] for label in labels}
    for method, samples in jobs:
        run = rendered[(method.label, samples)]
        point: dict[str, Any] = {"samples_per_technique": samples}
        if run.skipped:
            point["skipped"] = run.skipped
        else:
            point.update(experiment.metrics(run.image, run.valid))
            point["time_s"] = _full_time(run)
            point["pixel_fraction"] = run.pixel_fraction
        result[method.label].append(point)
    return result


def charts(experiment, methods: dict[str, Any], comparison_entries: list[dict[str, Any]],
           ladder_points: dict[str, list[dict[str, Any]]], out: Path) -> dict[str, str]:
    """Write the charts; returns {chart name: path relative to the run directory}."""
    written: dict[str, str] = {}
    name = experiment.config.name or out.name
    labels = [label for label, entry in methods.items() if not entry.get("skipped")]
    written["equal_sample_mse"] = _relative(out, plots.bar_chart(
        out / "charts" / "equal_sample_mse.png", labels, {"MSE": [methods[l].get("mse") for l in labels]},
        ylabel="MSE", title=f"{name}: MSE at the main budget", logy=True))
    written["equal_sample_bias"] = _relative(out, plots.bar_chart(
        out / "charts" / "equal_sample_bias.png", labels,
        {"|mean error|": [abs(methods[l]["bias"]) if methods[l].get("bias") is not None else None for l in labels],
         "2 x its standard error": [2 * methods[l]["bias_stderr"] if methods[l].get("bias_stderr") else None
                                    for l in labels]},
        ylabel="|bias| (mean signed error over pixels)", title=f"{name}: bias at the main budget", logy=True))
    if comparison_entries:
        names = [c["name"] for c in comparison_entries]
        written["comparisons"] = _relative(out, plots.bar_chart(
            out / "charts" / "comparisons.png", names,
            {"ours, equal samples": [c["equal_sample_improvement"] for c in comparison_entries],
             "paper, equal samples": [c["paper"] for c in comparison_entries],
             "ours, equal time": [c["equal_time_speedup"] for c in comparison_entries],
             "paper, equal time": [c["paper_equal_time"] for c in comparison_entries]},
            ylabel="MSE ratio baseline / method", title=f"{name}: improvement over baseline", logy=True))
    if ladder_points:
        series_time, series_mse, series_bias = [], [], []
        for label, points in ladder_points.items():
            good = [p for p in points if not p.get("skipped")]
            if not good:
                continue
            series_time.append({"label": label, "x": [p["time_s"] for p in good], "y": [p["mse"] for p in good]})
            series_mse.append({"label": label, "x": [p["samples_per_technique"] for p in good],
                               "y": [p["mse"] for p in good]})
            series_bias.append({"label": label, "x": [p["samples_per_technique"] for p in good],
                                "y": [abs(p["bias"]) if p.get("bias") is not None else None for p in good],
                                "hollow": [p.get("bias") is None or p.get("bias_stderr") is None
                                           or abs(p["bias"]) < 2 * p["bias_stderr"] for p in good]})
        written["mse_vs_time"] = _relative(out, plots.line_chart(
            out / "charts" / "mse_vs_time.png", series_time,
            f"{'CPU' if experiment.config.clock == 'cpu' else 'wall'} time [s]", "MSE",
            title=f"{name}: accuracy against time (ladder of sample counts)"))
        written["mse_vs_samples"] = _relative(out, plots.line_chart(
            out / "charts" / "mse_vs_samples.png", series_mse, "samples per technique per pixel", "MSE",
            title=f"{name}: MSE against samples"))
        written["bias_vs_samples"] = _relative(out, plots.line_chart(
            out / "charts" / "bias_vs_samples.png", series_bias, "samples per technique per pixel",
            "|mean signed error| (hollow: < 2 standard errors)", title=f"{name}: bias against samples"))
    return written


def _full_time(run) -> float:
    """A render's time scaled to the full image (runs on a pixel subset are timed on the subset)."""
    return run.time_s / run.pixel_fraction


def _relative(out: Path, path: Path) -> str:
    return str(Path(path).relative_to(out))
