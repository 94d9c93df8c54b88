"""The aggregated report of a sweep folder: ``mislab report SWEEP_DIR [--out DIR]``.

Runs are grouped by their non-seed overrides (:func:`mislab.sweep.plan.is_seed_key`: the seeds are
the replicas of one configuration). For every figure of a run -- a comparison's equal-sample MSE
improvement and equal-time speedup (rendering and scene-design runs), a method's MSE at the largest
K and its MSE over the exact variance (1-D lab runs), the exact variances of each trained technique
set and the variance reduction by training (1-D design runs), a method's MSE (other runs with
per-method MSEs) -- each group gets

* the mean over its seeds and a 95% interval across seeds (Student t, n - 1 degrees of freedom;
  n/a with one seed), beside
* the pooled per-run interval: the mean +- 1.96 sqrt(sum se_i^2) / n from the runs' own standard
  errors.

Ratios (improvements, speedups, variance reductions) are summarised on the log scale: the geometric
mean, both intervals symmetric in ln ratio (a rendering run's 95% ratio interval is symmetric there:
se_i of ln ratio = (ln high - ln low) / 3.92), so they stay positive.

An equal-sample improvement is shown only for comparisons whose two methods used the same total
samples (``same_total_samples``, or for design runs the methods' counts x iterations); others say so.
A column per swept key; a chart per figure against each swept numeric key, with error bars (the
interval across seeds, else the pooled one). Runs that are not complete, or whose metrics hold
nothing to aggregate, are listed with one line each, never a traceback.
"""

from __future__ import annotations

import json
import math
import re
import time
from pathlib import Path
from typing import Any

from mislab.outputs import write_text
from mislab.runs import MARKER, RunFolderError, read_marker, staged_folder
from mislab.sweep.plan import is_seed_key

__all__ = ["write_sweep_report", "run_figures", "same_total_samples"]


def same_total_samples(comparison: dict[str, Any], methods: dict[str, Any]) -> bool | None:
    """Whether a comparison's two methods used the same total samples (None: not recorded)."""
    if "same_total_samples" in comparison:
        return bool(comparison["same_total_samples"])
    method, baseline = methods.get(comparison.get("method"), {}), methods.get(comparison.get("baseline"), {})

    def total(entry):
        if entry.get("total_samples_per_pixel") is not None:
            return entry["total_samples_per_pixel"]
        if entry.get("counts") is not None and entry.get("iterations") is not None:
            return sum(entry["counts"]) * entry["iterations"]
        return None

    first, second = total(method), total(baseline)
    return None if first is None or second is None else first == second


Figure = tuple[float, float | None, bool]
"""(value, its standard error or None, ratio): a ratio's standard error is that of its natural log."""


def _ratio_figure(ratio: float, interval: Any, stderr: Any) -> Figure:
    """A ratio with the standard error of its log: from its 95% interval (symmetric on the log scale,
    as the rendering runs' ratio intervals are: se = (ln high - ln low) / 3.92), else from its
    standard error by the delta method (se / ratio)."""
    error = None
    if interval and len(interval) == 2 and all(isinstance(v, (int, float)) and v > 0 for v in interval):
        error = (math.log(interval[1]) - math.log(interval[0])) / 3.92
    elif isinstance(stderr, (int, float)) and ratio > 0:
        error = stderr / ratio
    return (ratio, error, True)


def run_figures(kind: str, data: dict[str, Any]) -> dict[str, Figure]:
    """``{figure name: (value, its standard error or None, whether it is a ratio)}`` of one run's
    metrics.json (a ratio's standard error is that of its log, :func:`_ratio_figure`)."""
    figures: dict[str, Figure] = {}
    methods = data.get("methods") or {}
    if kind == "lab1d":
        for label, entry in methods.items():
            rows = entry.get("by_iterations") or []
            if not rows:
                continue
            last = rows[-1]
            if isinstance(last.get("mse"), (int, float)):
                figures[f"MSE of {label} at K = {last.get('iterations')}"] = (last["mse"], last.get("mse_standard_error"),
                                                                              False)
            if isinstance(last.get("mse_over_exact"), (int, float)):
                error = last.get("mse_standard_error")
                exact = last.get("exact_variance")
                figures[f"MSE / exact variance of {label} at K = {last.get('iterations')}"] = (
                    last["mse_over_exact"], error / exact if error is not None and exact else None, False)
        return figures
    if kind == "design/oned":   # exact quadrature variances (mislab.design.run_oned): no standard errors
        results = data.get("results") or {}
        initial = (results.get("fixed_plus_initial") or {}).get("optimal")
        for objective, entry in (results.get("trained") or {}).items():
            exact = (entry.get("exact") or {}) if isinstance(entry, dict) else {}
            for weighting in ("optimal", "balance"):
                if isinstance(exact.get(weighting), (int, float)):
                    figures[f"exact {weighting}-weight variance, fixed + learned ({objective} objective)"] = (
                        exact[weighting], None, False)
            learned = exact.get("optimal")
            if isinstance(initial, (int, float)) and isinstance(learned, (int, float)) and learned > 0:
                figures[f"optimal-weight variance reduction by training ({objective} objective)"] = (
                    initial / learned, None, True)
        return figures
    for comparison in data.get("comparisons") or []:
        name = comparison.get("name")
        ratio = comparison.get("equal_sample_improvement")
        if name is None:
            continue
        if isinstance(ratio, (int, float)) and same_total_samples(comparison, methods):
            figures[f"equal-sample improvement: {name}"] = _ratio_figure(
                ratio, comparison.get("equal_sample_improvement_ci95"), comparison.get("equal_sample_improvement_stderr"))
        speedup = comparison.get("equal_time_speedup")
        if isinstance(speedup, (int, float)):
            figures[f"equal-time speedup: {name}"] = (speedup, None, True)
    if not figures:
        for label, entry in methods.items():
            if isinstance(entry, dict) and isinstance(entry.get("mse"), (int, float)):
                figures[f"MSE of {label}"] = (entry["mse"], entry.get("mse_stderr"), False)
    return figures


def _unequal_comparisons(data: dict[str, Any]) -> list[str]:
    methods = data.get("methods") or {}
    return [comparison.get("name") for comparison in data.get("comparisons") or []
            if same_total_samples(comparison, methods) is not True]


def _summary(values: list[float], errors: list[float | None], ratio: bool = False) -> dict[str, Any]:
    """n, mean, the 95% interval across the values (Student t, n - 1 degrees of freedom; None for
    n = 1) and the pooled one (mean +- 1.96 sqrt(sum se_i^2) / n; None without every se_i).
    ``ratio`` (all values positive and finite): all of it on the log scale -- the geometric mean,
    intervals exp(mean ln +- ...) with the se_i those of ln value_i -- so a ratio's interval stays
    positive and keeps the multiplicative symmetry of the runs' own ratio intervals
    (``log_scale`` says which was used)."""
    from scipy import stats

    count = len(values)
    log_scale = ratio and all(math.isfinite(value) and value > 0 for value in values)
    points = [math.log(value) for value in values] if log_scale else list(values)
    centre = sum(points) / count
    back = math.exp if log_scale else (lambda value: value)
    across = None
    if count > 1:
        spread = math.sqrt(sum((point - centre) ** 2 for point in points) / (count - 1))
        half = float(stats.t.ppf(0.975, count - 1)) * spread / math.sqrt(count)
        across = (back(centre - half), back(centre + half))
    pooled = None
    if errors and all(error is not None and math.isfinite(error) for error in errors) and (log_scale or not ratio):
        half = 1.96 * math.sqrt(sum(error ** 2 for error in errors)) / count
        pooled = (back(centre - half), back(centre + half))
    return {"n": count, "mean": back(centre), "across": across, "pooled": pooled, "log_scale": log_scale}


def _fmt(value: Any) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, float):
        if value != 0 and (abs(value) < 1e-3 or abs(value) >= 1e5):
            return f"{value:.3e}"
        return f"{value:.4g}"
    return str(value)


def _interval(pair) -> str:
    return "n/a" if pair is None else f"{_fmt(pair[0])} to {_fmt(pair[1])}"


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "-", text).strip("-").lower()[:80] or "figure"


def _chart(path: Path, figure: str, key: str, other_keys: list[str], groups: list[tuple[dict, dict]]) -> bool:
    """A chart of ``figure`` against the numeric swept ``key``: one line per value of the other keys,
    error bars the interval across seeds (else the pooled per-run one); a log y axis for ratios
    summarised on the log scale (their intervals are symmetric there)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines: dict[str, list[tuple[float, float, float, float]]] = {}
    for values, summary in groups:
        x = values.get(key)
        if not isinstance(x, (int, float)) or isinstance(x, bool):
            continue
        interval = summary["across"] or summary["pooled"]
        low, high = (summary["mean"], summary["mean"]) if interval is None else interval
        label = ", ".join(f"{other}={values.get(other)}" for other in other_keys) or figure
        lines.setdefault(label, []).append((float(x), summary["mean"], summary["mean"] - low, high - summary["mean"]))
    if not any(len(points) > 1 for points in lines.values()):
        return False
    figure_handle, axes = plt.subplots(figsize=(6, 4))
    for label, points in lines.items():
        points.sort()
        axes.errorbar([p[0] for p in points], [p[1] for p in points], yerr=[[p[2] for p in points], [p[3] for p in points]],
                      marker="o", capsize=3, label=label)
    if all(summary.get("log_scale") for _, summary in groups):
        axes.set_yscale("log")
    xs = sorted({p[0] for points in lines.values() for p in points})
    if len(xs) <= 12 and all(x == int(x) for x in xs):
        axes.set_xticks(xs)
        axes.xaxis.set_minor_locator(plt.NullLocator())
    across = any(summary["across"] is not None for _, summary in groups)
    axes.set_xlabel(key)
    axes.set_ylabel(figure.split(":")[0])
    axes.set_title(f"{figure}\n(error bars: 95% {'across seeds' if across else 'pooled per-run'})", fontsize=9)
    if len(lines) > 1 or other_keys:
        axes.legend(fontsize=7)
    figure_handle.tight_layout()
    from mislab.outputs import atomic_write

    atomic_write(path, lambda temporary: figure_handle.savefig(temporary, format="png", dpi=100))
    plt.close(figure_handle)
    return True


def write_sweep_report(sweep_dir: Path | str, out: Path | str | None = None) -> Path:
    """Write ``out/report.md`` (default ``SWEEP_DIR/report``) and its charts; returns its path."""
    from mislab.sweep import read_sweep

    sweep_dir = Path(sweep_dir)
    sweep = read_sweep(sweep_dir)
    if sweep is None:
        raise RunFolderError(f"cannot report {str(sweep_dir)!r}: no readable sweep.json (not a sweep folder)")
    out = Path(out) if out is not None else sweep_dir / "report"
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not (out / "report.md").is_file())):
        raise RunFolderError(f"report --out {str(out)!r}: exists and holds no report; not replaced")
    swept = [key for key in sweep.get("swept_keys", [])]
    group_keys = [key for key in swept if not is_seed_key(key)]
    seed_keys = [key for key in swept if is_seed_key(key)]
    notes: list[str] = []
    rows: list[tuple[dict[str, Any], dict[str, Figure]]] = []
    kinds, commits, hosts, dirty = set(), set(), set(), False
    unequal: set[str] = set()
    for run in sweep["runs"]:
        name = str(run.get("name"))
        folder = sweep_dir / name
        marker = read_marker(folder)
        if marker is None:
            notes.append(f"- `{name}`: not complete (no valid {MARKER}); rerun the sweep to finish it")
            continue
        try:
            data = json.loads((folder / "metrics.json").read_text())
        except (OSError, ValueError) as error:
            notes.append(f"- `{name}`: metrics.json cannot be read ({type(error).__name__})")
            continue
        kind = marker["kind"]
        figures = run_figures(kind, data if isinstance(data, dict) else {})
        if not figures:
            notes.append(f"- `{name}` ({kind}): its metrics.json holds no comparisons or method MSEs to aggregate")
            continue
        kinds.add(kind)
        unequal.update(_unequal_comparisons(data))
        try:
            info = json.loads((folder / "run_info.json").read_text())
        except (OSError, ValueError):
            info = {}
        commits.add(str(info.get("git_commit", "unknown")))
        hosts.add(str(info.get("host", "unknown")))
        dirty = dirty or bool(info.get("git_dirty"))
        rows.append((run.get("values") or {}, figures))
    groups: dict[str, tuple[dict, dict[str, list]]] = {}
    for values, figures in rows:
        group_values = {key: values.get(key) for key in group_keys}
        identity = json.dumps(group_values, sort_keys=True, default=str)
        _, collected = groups.setdefault(identity, (group_values, {}))
        for figure, pair in figures.items():
            collected.setdefault(figure, []).append(pair)
    figure_names = list(dict.fromkeys(figure for _, figures in rows for figure in figures))
    with staged_folder(out, replace=True) as folder:
        lines = [f"# mislab sweep report: {sweep_dir.name}", "",
                 f"Generated {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} from `{sweep_dir}` (sweep "
                 f"{', '.join(sweep.get('sweep_ids', [sweep.get('sweep_id')]))}; config `{sweep.get('config')}`): "
                 f"{len(rows)} complete run(s) of kind {', '.join(sorted(kinds)) or 'none'} in {len(groups)} group(s).",
                 "", f"Swept keys: {', '.join(f'`{key}`' for key in swept) or 'none'}; runs are grouped by "
                 f"{', '.join(f'`{key}`' for key in group_keys) or 'nothing (one group)'}, the seeds "
                 f"({', '.join(f'`{key}`' for key in seed_keys) or 'none swept'}) are its replicas. Source commits: "
                 f"{', '.join(sorted(commits)) or 'n/a'}{' (some with uncommitted changes)' if dirty else ''}; hosts: "
                 f"{', '.join(sorted(hosts)) or 'n/a'} (each run's run_info.json records its own).", "",
                 "Each row: the mean over the group's seeds, a 95% interval across seeds (Student t) and the pooled "
                 "95% interval of the runs' own standard errors. Ratios (improvements, speedups, variance "
                 "reductions) are summarised on the log scale: their geometric mean, and intervals symmetric in "
                 "log ratio, as the runs' own ratio intervals are.", ""]
        if unequal:
            lines += ["Comparisons with unequal total samples (no equal-sample figure shown): "
                      + ", ".join(f"`{name}`" for name in sorted(unequal)) + ".", ""]
        charts = folder / "charts"
        for figure in figure_names:
            ratio = any(figures.get(figure, (0, None, False))[2] for _, figures in rows)
            lines += [f"## {figure}", "",
                      "| " + " | ".join([f"`{key}`" for key in group_keys] + ["seeds", "geometric mean" if ratio else "mean",
                                                                             "95% across seeds",
                                                                             "pooled per-run 95%"]) + " |",
                      "|" + "---|" * (len(group_keys) + 4)]
            summaries = []
            for group_values, collected in groups.values():
                pairs = collected.get(figure)
                if not pairs:
                    continue
                summary = _summary([pair[0] for pair in pairs], [pair[1] for pair in pairs], ratio)
                summaries.append((group_values, summary))
                lines.append("| " + " | ".join([_fmt(group_values.get(key)) for key in group_keys]
                                              + [str(summary["n"]), _fmt(summary["mean"]), _interval(summary["across"]),
                                                 _interval(summary["pooled"])]) + " |")
            lines.append("")
            for key in group_keys:
                charts.mkdir(exist_ok=True)
                path = charts / f"{_slug(figure)}--{_slug(key)}.png"
                if _chart(path, figure, key, [other for other in group_keys if other != key], summaries):
                    lines += [f"![{figure} against {key}](charts/{path.name})", ""]
        if notes:
            lines += ["## Runs not aggregated", ""] + notes + [""]
        text = "\n".join(lines) + "\n"
        write_text(folder / "report.md", text)
    return out / "report.md"
