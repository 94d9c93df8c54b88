"""Markdown report over rendering and scene-design runs: ``mislab report RUN_DIR... --out DIR``.

:func:`write_report` reads each run's ``metrics.json`` (schema: docs/metrics-schema.md), copies
its images and charts under ``DIR/<run name>/`` and writes ``DIR/report.md`` with

1. the Table-1 analogue: every comparison of every run, our figures beside the paper's, and for
   each figure not reached by how much, with the measured evidence (MSEs, their standard errors,
   the reference-noise floor, the squared-bias share);
2. per scene: the method table, images, relative-error and weight maps, charts and a paragraph of
   computed facts about the weight maps (fraction of negative weights, mean weights in pixels whose
   samples are mostly zero vs mostly non-zero);
3. per scene-design run (``mislab design`` of kind ``light_selection`` / ``plane_orientation``, whose
   metrics.json has the rendering schema: its methods were evaluated on held-out pixels by the
   experiments layer): what was trained and learned, then the same section as a rendering run;
4. a stability section for runs marked ``stress`` (MSE, bias, non-finite pixels per method).

Only complete runs are read (the completion marker of :mod:`mislab.runs`); a missing folder, a
folder without a run, an incomplete or interrupted run and a run kind the report cannot table
(1-D lab runs, 1-D design runs) are refused with one line naming the folder and the reason
(:class:`mislab.runs.RunFolderError`). The report folder is written all or nothing.

Every sentence states a number read from metrics.json; nothing is claimed that was not measured.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path
from typing import Any

from mislab.outputs import read_json, write_text
from mislab.runs import MARKER, RunFolderError, is_staging_folder, read_marker, staged_folder
from mislab.sweep.report import same_total_samples

__all__ = ["write_report", "load_run", "REPORTED_KINDS"]

REPORTED_KINDS = ("rendering", "design/light_selection", "design/plane_orientation")
"""Run kinds (completion marker ``kind``) the report tables."""

_UNREPORTED = {"lab1d": "a 1-D lab run (exact theory, no images or Table-1 cells); read its summary.txt",
               "design/oned": "a 1-D design run (exact variances, no Table-1 cells); read its summary.md"}
_RUN_FILES = ("metrics.json", "config.resolved.yaml", "config.yaml", "run_info.json", "summary.md", "summary.txt")


def load_run(run_dir: Path) -> dict[str, Any]:
    """The parsed metrics.json of a complete rendering or scene-design run, with its marker's
    ``kind`` under the key ``run_kind``. Raises :class:`RunFolderError` (a ValueError) with one
    line naming the folder and the reason otherwise."""
    run_dir = Path(run_dir)

    def refuse(reason: str) -> RunFolderError:
        return RunFolderError(f"cannot report {str(run_dir)!r}: {reason}")

    if not run_dir.exists():
        raise refuse("no such folder")
    if not run_dir.is_dir():
        raise refuse("a file, not a run folder")
    if is_staging_folder(run_dir):
        raise refuse("the staging folder of an unfinished (interrupted) run, not a run")
    marker = read_marker(run_dir)
    if marker is None:
        if any((run_dir / name).exists() for name in _RUN_FILES + (MARKER,)):
            raise refuse(f"an incomplete run (no valid {MARKER}: interrupted, still running, or written before "
                         "run markers); run it again")
        raise refuse(f"holds no run (no {MARKER}, no metrics.json)")
    kind = marker["kind"]
    if kind in _UNREPORTED:
        raise refuse(_UNREPORTED[kind] + "; the report tables rendering and scene-design runs")
    if kind not in REPORTED_KINDS:
        raise refuse(f"a run of kind {kind!r}, which the report cannot table")
    path = run_dir / "metrics.json"
    try:
        data = read_json(path)
    except OSError as error:
        raise refuse(f"metrics.json cannot be read ({error.strerror or error})") from error
    except ValueError as error:
        raise refuse(f"metrics.json is not valid JSON ({error})") from error
    if not isinstance(data, dict):
        raise refuse("metrics.json is not a JSON object")
    if kind != "rendering" and "schema_version" not in data:
        raise refuse("a design run written before design runs were evaluated through the experiments layer "
                     "(no schema_version in metrics.json); run it again")
    needed = ("name", "methods", "comparisons", "scene") + (() if kind == "rendering" else
                                                            ("design", "training", "pixels"))
    missing = [key for key in needed if key not in data]
    if missing:
        raise refuse(f"metrics.json of a {kind} run lacks {', '.join(repr(k) for k in missing)}")
    data["run_kind"] = kind
    return data


def _fmt(value: Any, digits: int = 3, suffix: str = "") -> str:
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if value != 0 and (abs(value) < 1e-3 or abs(value) >= 1e5):
            return f"{value:.{digits - 1}e}{suffix}"
        return f"{value:.{digits}g}{suffix}"
    return str(value)


def _times(value: Any) -> str:
    return "n/a" if value is None else _fmt(value) + "x"


def _percent(value: float | None) -> str:
    return "n/a" if value is None else f"{100 * value:+.1f}%"


def metrics_ratio(numerator: float | None, denominator: float | None) -> float | None:
    """numerator / denominator or None."""
    if numerator is None or not denominator:
        return None
    return numerator / denominator


def _copy(run_dir: Path, relative: str | None, target_dir: Path, name: str) -> str | None:
    """Copy ``run_dir/relative`` into ``target_dir``; returns its path relative to the report dir."""
    if not relative:
        return None
    source = Path(run_dir) / relative
    if not source.is_file():
        return None
    destination = target_dir / name / relative
    destination.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy2(source, destination)
    return str(Path(name) / relative)


def _evidence(comparison: dict[str, Any], methods: dict[str, Any], reference_noise: float | None) -> str:
    """Measured facts behind an equal-sample ratio that is below its target."""
    method = methods.get(comparison["method"], {})
    baseline = methods.get(comparison["baseline"], {})
    parts = [f"MSE {comparison['baseline']} = {_fmt(baseline.get('mse'))} (se {_fmt(baseline.get('mse_stderr'))}), "
             f"{comparison['method']} = {_fmt(method.get('mse'))} (se {_fmt(method.get('mse_stderr'))})"]
    interval = comparison.get("equal_sample_improvement_ci95")
    if interval:
        parts.append(f"95% interval of the ratio {_fmt(interval[0])}-{_fmt(interval[1])}")
    if reference_noise is not None and method.get("mse"):
        share = reference_noise / method["mse"]
        parts.append(f"reference noise is {100 * share:.1f}% of the method's MSE"
                     + (" (the ratio is capped by reference noise)" if share > 0.1 else ""))
    for label, entry in ((comparison["baseline"], baseline), (comparison["method"], method)):
        if entry.get("mse_worst_share") is not None:
            parts.append(f"the worst 0.1% of pixels hold {100 * entry['mse_worst_share']:.1f}% of the squared error "
                         f"of {label}")
    if method.get("mse_mostly_zero") is not None and baseline.get("mse_mostly_zero") is not None:
        parts.append(
            f"in the {method.get('pixels_mostly_zero')} pixels where most samples of {method.get('region_source')} "
            f"are zero (shadows) the ratio is {_times(metrics_ratio(baseline.get('mse_mostly_zero'), method.get('mse_mostly_zero')))}"
            f", in the {method.get('pixels_mostly_nonzero')} mostly-non-zero pixels "
            f"{_times(metrics_ratio(baseline.get('mse_mostly_nonzero'), method.get('mse_mostly_nonzero')))}")
    if method.get("bias") is not None and method.get("mse"):
        parts.append(f"squared bias is {100 * method['bias'] ** 2 / method['mse']:.2f}% of the method's MSE")
    for label, entry in ((comparison["baseline"], baseline), (comparison["method"], method)):
        if entry.get("nonfinite_pixels"):
            parts.append(f"{label} has {entry['nonfinite_pixels']} non-finite pixels")
    return "; ".join(parts)


def _table1(runs: list[tuple[Path, dict[str, Any]]]) -> list[str]:
    lines = ["## Table 1 analogue", "",
             "Equal-sample improvement and equal-time speedup are MSE ratios baseline / method; overhead is the "
             "relative increase of render time per sample against the baseline (paper Table 1). "
             "`reached` compares the equal-sample figure with the target (the paper's figure unless set).", "",
             "| run | comparison | equal-sample (ours) | paper | 95% interval | equal-time (ours) | paper | "
             "overhead (ours) | paper | reached |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    misses = []
    for run_dir, data in runs:
        if data.get("stress"):
            continue
        for comparison in data.get("comparisons", []):
            interval = comparison.get("equal_sample_improvement_ci95")
            interval_text = f"{_fmt(interval[0])}-{_fmt(interval[1])}" if interval else "n/a"
            equal_sample = _times(comparison.get("equal_sample_improvement"))
            if same_total_samples(comparison, data["methods"]) is not True:
                equal_sample, interval_text = "n/a (unequal samples)", "n/a"
            lines.append(
                f"| {data['name']} | {comparison['name']} | {equal_sample} | "
                f"{_times(comparison.get('paper'))} | {interval_text} | {_times(comparison.get('equal_time_speedup'))} | "
                f"{_times(comparison.get('paper_equal_time'))} | {_percent(comparison.get('overhead'))} | "
                f"{_percent(comparison.get('paper_overhead'))} | {_fmt(comparison.get('target_reached'))} |")
            if comparison.get("target_reached") is False and equal_sample != "n/a (unequal samples)":
                misses.append(f"- **{data['name']} / {comparison['name']}**: measured "
                              f"{_fmt(comparison.get('equal_sample_improvement'))}x against the target "
                              f"{_fmt(comparison.get('target'))}x (short by a factor "
                              f"{_fmt(comparison.get('shortfall_factor'))}). Evidence: "
                              + _evidence(comparison, data["methods"], (data.get("reference") or {}).get("noise_mse")))
            if comparison.get("equal_time"):
                eq = comparison["equal_time"]
                if eq.get("time_ratio") is not None and abs(eq["time_ratio"] - 1) > 0.25:
                    misses.append(f"- {data['name']} / {comparison['name']}: the equal-time run took "
                                  f"{_fmt(eq['time_ratio'])}x the baseline's time (K = "
                                  f"{eq['method_samples_per_technique']} vs {eq['baseline_samples_per_technique']}); "
                                  "the equal-time figure is only approximate.")
    if misses:
        lines += ["", "### Figures not reached / caveats", ""] + misses
    return lines


def _method_table(data: dict[str, Any]) -> list[str]:
    lines = ["| method | K per technique | samples per pixel | MSE | rel. MSE | MSE share of worst 0.1% px | "
             "MSE mostly-zero px | MSE mostly-non-zero px | bias (+-se) | time [s] | non-finite pixels |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for label, entry in data["methods"].items():
        if entry.get("skipped"):
            lines.append(f"| {label} | {entry['samples_per_technique']} | - | skipped: {entry['skipped']} | | | | | | | |")
            continue
        lines.append(f"| {label} | {entry['samples_per_technique']} | {entry['total_samples_per_pixel']} | "
                     f"{_fmt(entry.get('mse'))} | {_fmt(entry.get('rel_mse'))} | {_fmt(entry.get('mse_worst_share'))} | "
                     f"{_fmt(entry.get('mse_mostly_zero'))} | {_fmt(entry.get('mse_mostly_nonzero'))} | "
                     f"{_fmt(entry.get('bias'))} "
                     f"(+-{_fmt(entry.get('bias_stderr'))}) | {_fmt(entry.get('time_s'))} | "
                     f"{entry.get('nonfinite_pixels')} |")
    return lines


def weight_paragraph(label: str, stats: dict[str, Any]) -> str:
    """One paragraph of computed facts about a method's weight maps (from metrics.json weight_stats)."""
    sentences = [f"**{label}** ({stats['pixels']} pixels; {stats['pixels_mostly_zero']} with more than half of "
                 f"their samples at f = 0, {stats['pixels_mostly_nonzero']} with fewer than 10%):"]
    for name, entry in stats["techniques"].items():
        if entry.get("mean") is None:
            continue
        text = (f"technique {name} has mean contribution-weighted weight {_fmt(entry['mean'])} "
                f"(5-95%: {_fmt(entry['p05'])} to {_fmt(entry['p95'])}); "
                f"{100 * entry['fraction_negative']:.1f}% of pixels have a negative weight")
        if entry.get("mean_mostly_zero") is not None or entry.get("mean_mostly_nonzero") is not None:
            text += (f"; mean {_fmt(entry.get('mean_mostly_zero'))} in mostly-zero pixels vs "
                     f"{_fmt(entry.get('mean_mostly_nonzero'))} in mostly-non-zero pixels")
        sentences.append(text + ".")
    return " ".join(sentences)


def _scene_section(run_dir: Path, data: dict[str, Any], out: Path, name: str) -> list[str]:
    design = data["run_kind"] != "rendering"
    lines = [f"## {data['name']}" + (f" (stress: {data['stress']})" if data.get("stress") else "")
             + (f" (design: {data.get('design')})" if design else ""), ""]
    if data.get("description"):
        lines += [data["description"].strip(), ""]
    if design:
        lines += _design_lines(data)
    width, height = data.get("resolution", [None, None])
    lines += [f"Scene `{data['scene'].get('type')}`, {width}x{height}, {data.get('pixels_evaluated')} evaluated "
              f"pixels, seed {data.get('seed')}, {data.get('dtype')}; reference noise MSE "
              f"{_fmt((data.get('reference') or {}).get('noise_mse'))}; total run time "
              f"{_fmt((data.get('timing') or {}).get('total_s'))} s (setup {_fmt((data.get('timing') or {}).get('setup_s'))} s); "
              f"samples with f != 0 but pdf 0 under their own technique: {data.get('own_pdf_zero_samples', 'n/a')}.",
              ""]
    lines += _method_table(data) + [""]
    reference_png = _copy(run_dir, (data.get("reference") or {}).get("png"), out, name)
    images = [("reference", reference_png)]
    for label, entry in data["methods"].items():
        images.append((label, _copy(run_dir, (entry.get("files") or {}).get("png"), out, name)))
    shown = [(label, path) for label, path in images if path]
    if shown:
        lines += ["| " + " | ".join(label for label, _ in shown) + " |", "|" + "---|" * len(shown),
                  "| " + " | ".join(f"![{label}]({path})" for label, path in shown) + " |", ""]
    for chart_name, relative in (data.get("charts") or {}).items():
        path = _copy(run_dir, relative, out, name)
        if path:
            lines += [f"![{chart_name}]({path})", ""]
    paragraphs = []
    for label, entry in data["methods"].items():
        files = entry.get("files") or {}
        weights_png = _copy(run_dir, files.get("weights_png"), out, name)
        error_png = _copy(run_dir, files.get("relative_error_png"), out, name)
        if weights_png:
            lines += [f"![weights {label}]({weights_png})", ""]
        if error_png and not data.get("stress"):
            lines += [f"<details><summary>relative error {label}</summary>\n\n![relerr {label}]({error_png})\n\n"
                      "</details>", ""]
        if entry.get("weight_stats"):
            paragraphs.append(weight_paragraph(label, entry["weight_stats"]))
    if paragraphs:
        lines += ["### What the weight maps show (computed)", "",
                  "The map of technique i is the contribution-weighted mean of its MIS weight over a pixel's "
                  "samples, sum w_i f / p_mix / sum f / p_mix (its share of the pixel value; shares sum to 1; "
                  "optimal weights from the Direct alpha, Eq. 13).", ""]
        lines += [p + "\n" for p in paragraphs]
    return lines


def _stability(runs: list[tuple[Path, dict[str, Any]]]) -> list[str]:
    stress = [(run_dir, data) for run_dir, data in runs if data.get("stress")]
    if not stress:
        return []
    lines = ["## Stability", "",
             "| stress case | method | K | MSE | bias (+-se) | relative bias | non-finite pixels |",
             "|---|---|---|---|---|---|---|"]
    for _, data in stress:
        for label, entry in data["methods"].items():
            if entry.get("skipped"):
                continue
            lines.append(f"| {data['stress']} ({data['name']}) | {label} | {entry['samples_per_technique']} | "
                         f"{_fmt(entry.get('mse'))} | {_fmt(entry.get('bias'))} (+-{_fmt(entry.get('bias_stderr'))}) | "
                         f"{_fmt(entry.get('relative_bias'))} | {entry.get('nonfinite_pixels')} |")
        for label, points in (data.get("ladder") or {}).items():
            for point in points:
                if point.get("nonfinite_pixels"):
                    lines.append(f"| {data['stress']} | {label} | {point['samples_per_technique']} | "
                                 f"{_fmt(point.get('mse'))} | {_fmt(point.get('bias'))} | | "
                                 f"{point['nonfinite_pixels']} |")
    total = sum(entry.get("nonfinite_pixels") or 0 for _, data in stress for entry in data["methods"].values())
    total += sum(point.get("nonfinite_pixels") or 0 for _, data in stress
                 for points in (data.get("ladder") or {}).values() for point in points)
    lines += ["", f"Non-finite pixels over all stress runs and sample counts: {total}.", ""]
    return lines


def _design_lines(data: dict[str, Any]) -> list[str]:
    """What a scene-design run trained (metrics.json ``training``, ``pixels``, ``learned``)."""
    pixels, training, learned = data.get("pixels") or {}, data.get("training") or {}, data.get("learned") or {}
    lines = [f"Design `{data.get('design')}`: {pixels.get('training')} training pixels, methods evaluated on the "
             f"{pixels.get('held_out')} held-out pixels; objective {training.get('objective')}, "
             f"{training.get('steps')} Adam steps: {_fmt(training.get('first'))} -> {_fmt(training.get('last'))} "
             f"(training time {_fmt(training.get('time_s'))} s)."]
    if "tv_distance_learned_to_nomax" in learned:
        lines.append(f"Learned table: total-variation distance to NoMax {_fmt(learned['tv_distance_learned_to_nomax'])}, "
                     f"to Trained {_fmt(learned.get('tv_distance_learned_to_trained'))}, to Uniform "
                     f"{_fmt(learned.get('tv_distance_learned_to_uniform'))}; in the "
                     f"{learned.get('cells_strongest_mostly_occluded')} cells whose strongest light is mostly occluded "
                     f"the learned / Trained probability of that light is "
                     f"{_fmt(learned.get('mean_learned_over_trained_strongest_occluded_cells'))}.")
    if "fraction" in learned:
        fractions = learned["fraction"]
        shown = _fmt(fractions[0]) if len(fractions) == 1 else f"{len(fractions)} values"
        lines.append(f"Learned plane fraction t: {shown} (initial {_fmt(learned.get('initial_fraction'))}); mean angle "
                     f"of the learned plane normal to the shading normal "
                     f"{_fmt(learned.get('mean_angle_to_shading_normal_deg'))} deg (initial "
                     f"{_fmt(learned.get('mean_angle_to_shading_normal_initial_deg'))} deg).")
    return [" ".join(lines), ""]


def _prepare_report_folder(out: Path) -> None:
    """Refuse a report ``out`` that is a file, a run folder, or a folder with other files."""
    if out.exists() and not out.is_dir():
        raise RunFolderError(f"report --out {str(out)!r}: is an existing file, not a folder")
    if out.is_dir() and any(out.iterdir()):
        if read_marker(out) is not None or (out / "metrics.json").exists():
            raise RunFolderError(f"report --out {str(out)!r}: is a run folder; write the report elsewhere "
                                 "(e.g. a 'report' folder inside it)")
        if not (out / "report.md").is_file():
            raise RunFolderError(f"report --out {str(out)!r}: is not empty and holds no report; not replaced")


def write_report(runs: list[Path], out: Path | None) -> Path:
    """Write ``out/report.md`` (plus copied images/charts) from complete rendering and scene-design
    run directories; returns its path. Every run is checked before anything is written
    (:func:`load_run`); the report folder replaces an earlier report as a whole. One sweep folder
    (``mislab sweep``; it holds ``sweep.json``) gets the aggregated report instead
    (:func:`mislab.sweep.report.write_sweep_report`; ``out`` default ``SWEEP_DIR/report``)."""
    if not runs:
        raise RunFolderError("runs: at least one run directory is needed")
    from mislab.sweep import SWEEP_FILE

    sweeps = [Path(run_dir) for run_dir in runs if (Path(run_dir) / SWEEP_FILE).is_file()]
    if sweeps:
        if len(runs) != 1:
            raise RunFolderError(f"cannot report {str(sweeps[0])!r} with other folders: a sweep folder is "
                                 "reported on its own (mislab report SWEEP_DIR)")
        from mislab.sweep.report import write_sweep_report

        return write_sweep_report(sweeps[0], out)
    loaded = [(Path(run_dir), load_run(Path(run_dir))) for run_dir in runs]   # a missing or 1-D run: its own line
    if out is None:
        raise RunFolderError("report --out: required for run folders (only a sweep folder has a default)")
    out = Path(out)
    _prepare_report_folder(out)
    with staged_folder(out, replace=True) as folder:
        _write_report(loaded, folder)
    return out / "report.md"


def _write_report(loaded: list[tuple[Path, dict[str, Any]]], out: Path) -> Path:
    names: dict[str, int] = {}
    lines = ["# mislab rendering report", "",
             f"Generated {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} from {len(loaded)} run(s): "
             + ", ".join(f"`{run_dir}`" for run_dir, _ in loaded) + ".", ""]
    commits = sorted({(data.get("run_info") or {}).get("git_commit", "unknown") for _, data in loaded})
    dirty = any((data.get("run_info") or {}).get("git_dirty") for _, data in loaded)
    hosts = sorted({str((data.get("run_info") or {}).get("host", "unknown")) for _, data in loaded})
    lines += [f"Source commits: {', '.join(commits)}{' (some with uncommitted changes)' if dirty else ''}; hosts: "
              f"{', '.join(hosts)} (each run's run_info.json records its own). Ratios within one run are what "
              "count.", ""]
    lines += _table1(loaded) + [""]
    lines += ["### Run times", "", "| run | total [s] | of which setup (scene, reference, techniques) [s] | pixels | "
              "non-finite pixels (all methods) | own-pdf-zero samples |", "|---|---|---|---|---|---|"]
    for _, data in loaded:
        timing = data.get("timing") or {}
        nonfinite = sum(entry.get("nonfinite_pixels") or 0 for entry in data["methods"].values())
        lines.append(f"| {data['name']} | {_fmt(timing.get('total_s'))} | {_fmt(timing.get('setup_s'))} | "
                     f"{data.get('pixels_evaluated')} | {nonfinite} | {data.get('own_pdf_zero_samples', 'n/a')} |")
    lines.append("")
    rendering = [(run_dir, data) for run_dir, data in loaded if data["run_kind"] == "rendering"]
    for run_dir, data in rendering:
        if data.get("stress"):
            continue
        name = _unique(data["name"], names)
        lines += _scene_section(run_dir, data, out, name)
    for run_dir, data in loaded:
        if data["run_kind"] != "rendering":
            lines += _scene_section(run_dir, data, out, _unique(data["name"], names))
    lines += _stability(rendering)
    for run_dir, data in rendering:
        if data.get("stress"):
            name = _unique(data["name"], names)
            lines += _scene_section(run_dir, data, out, name)
    return write_text(out / "report.md", "\n".join(lines) + "\n")


def _unique(name: str, seen: dict[str, int]) -> str:
    safe = "".join(c if c.isalnum() or c in "-_" else "-" for c in name) or "run"
    count = seen.get(safe, 0)
    seen[safe] = count + 1
    return safe if count == 0 else f"{safe}-{count}"
