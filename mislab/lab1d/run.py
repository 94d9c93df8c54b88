"""Run a 1-D lab experiment: every configured estimator on the same samples, against exact theory.

For each K in ``iterations`` and each method, ``replicas`` independent estimates of F are made
in one batch (a replica is one ``*batch`` entry of ``mislab.estimators.estimate``). Replicas are
split into chunks only to bound memory (``max_batch_elements``); the samples of a replica are
drawn once for the largest K and the smaller K use its first K iterations (nested, so the
curves over K are smooth; each K on its own is an honest set of independent replicas).

Per method and K, ``metrics.json`` records: mean estimate, empirical MSE against the exact F
(with its standard error), signed bias (mean error, with standard error), mean absolute error
(the paper's footnote-5 "bias"), sample variance, the exact variance ``V/K`` where theory
knows it (heuristics, known-alpha optimum; for Direct/Progressive ``V_opt/K`` is the asymptotic
reference, flagged ``exact_variance_kind = "asymptotic"``; for Direct-uncorrelated it is
``2 V_bal - V_opt``, see :func:`mislab.theory.direct_asymptotic_variance`; fan2006 has none, it
is not consistent), and wall time of the estimator call
(noisy on a shared machine). The ``theory`` block holds A, b, alpha, every strategy's exact
variance, Eq. 18 check and Veach's bound.
"""

from __future__ import annotations

import io
import json
import math
import time
from pathlib import Path
from typing import Any

import torch
import yaml
from tqdm import tqdm

from mislab.config import ConfigError
from mislab.imageio import atomic_write
from mislab.estimators.registry import estimate_spec
from mislab.lab1d.config import LabConfig, LabMethod, parse_config
from mislab.lab1d.problem import LabProblem, build_problem, draw

__all__ = ["run_config", "run_experiment", "write_atomic", "exact_variance"]


def write_atomic(path: Path, data: bytes | str) -> None:
    """Write ``data`` (text is UTF-8 encoded) to ``path`` atomically (:func:`mislab.imageio.atomic_write`)."""
    payload = data.encode() if isinstance(data, str) else data
    atomic_write(path, lambda temporary: temporary.write_bytes(payload))


def _json_ready(value: Any) -> Any:
    """Replace non-finite floats by strings ('inf', '-inf', 'nan') so the JSON stays strict."""
    if isinstance(value, float):
        return value if math.isfinite(value) else str(value)
    if isinstance(value, dict):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    return value


def exact_variance(problem: LabProblem, method: LabMethod) -> tuple[float | None, str]:
    """Exact one-iteration variance of a configured method and its kind ('exact', 'asymptotic', 'none'),
    from the method's registry entry (:meth:`mislab.theory.IntervalProblem.exact_variance`: exact
    weights -> Eq. 7; Direct / Progressive -> V_opt, Direct-uncorrelated -> 2 V_bal - V_opt as K grows).

    fan2006 has none: the mean of fixed-size batch estimates is not consistent (its batch bias does not
    shrink with K, paper Sec. 8.4), so V_opt / K is no limit of its MSE (measured on the sec4-row2
    problem, 8-sample batches: bias -0.165 at K = 6, 60 and 600, MSE / (V_opt / K) = 2.1, 6.8, 55)."""
    return problem.theory.exact_variance(method.spec)


def _call_estimator(method: LabMethod, f, pdf, counts, alpha_exact, matrix_pdf):
    """One method on the replicas' samples: the exact alpha (``alpha: exact``) and, for methods with an
    independent ``<A>`` set, the lab's independent samples ``matrix_pdf`` go with the call."""
    return estimate_spec(method.spec, f, pdf, counts,
                         matrix_pdf=matrix_pdf if method.spec.entry.independent_matrix else None,
                         exact_alpha=alpha_exact.to(pdf.dtype).expand(pdf.shape[0], -1))


def run_experiment(config: LabConfig, show_progress: bool | None = None) -> dict[str, Any]:
    """Run all methods for all K; return the metrics dict (see module doc)."""
    dtype = torch.float64 if config.dtype == "float64" else torch.float32
    problem = build_problem(config.problem, dtype)
    theory = problem.theory
    reference = theory.integral()
    alpha_exact = theory.optimal_alpha()
    counts = problem.counts
    n_samples, n_techniques = sum(counts), len(counts)
    iterations = config.iterations
    k_max = max(iterations)
    needs_matrix_set = any(m.spec.entry.independent_matrix for m in config.methods)
    per_replica = k_max * n_samples * n_techniques * (2 if needs_matrix_set else 1) + k_max * n_samples
    chunk = max(1, min(config.replicas, config.max_batch_elements // per_replica))
    generator = torch.Generator().manual_seed(config.seed)
    matrix_generator = torch.Generator().manual_seed(config.seed + 1_000_003)

    estimates = torch.empty(len(iterations), len(config.methods), config.replicas, dtype=torch.float64)
    seconds = torch.zeros(len(iterations), len(config.methods), dtype=torch.float64)
    sampling_seconds = 0.0
    chunks = list(range(0, config.replicas, chunk))
    total = len(chunks) * len(iterations) * len(config.methods)
    disable = (not show_progress) if show_progress is not None else (total < 20 and per_replica * config.replicas < 1e7)
    with tqdm(total=total, desc=f"lab1d {config.name}", unit="run", disable=disable, leave=False) as bar:
        for start in chunks:
            size = min(chunk, config.replicas - start)
            began = time.perf_counter()
            f, pdf = draw(problem, size, k_max, generator)
            matrix_pdf = draw(problem, size, k_max, matrix_generator, with_f=False)[1] if needs_matrix_set else None
            sampling_seconds += time.perf_counter() - began
            for k_index, k in enumerate(iterations):
                for m_index, method in enumerate(config.methods):
                    began = time.perf_counter()
                    with torch.no_grad():
                        value = _call_estimator(method, f[:, :k], pdf[:, :k], counts, alpha_exact,
                                                None if matrix_pdf is None else matrix_pdf[:, :k])
                    seconds[k_index, m_index] += time.perf_counter() - began
                    if value.shape != (size,):
                        raise RuntimeError(f"estimator {method.method!r} returned shape {tuple(value.shape)}, expected ({size},)")
                    estimates[k_index, m_index, start:start + size] = value.double()
                    bar.update(1)

    results: dict[str, Any] = {}
    for m_index, method in enumerate(config.methods):
        variance, kind = exact_variance(problem, method)
        rows = []
        for k_index, k in enumerate(iterations):
            values = estimates[k_index, m_index]
            error = values - reference
            finite = bool(torch.isfinite(values).all())
            squared = error ** 2
            replicas = values.numel()
            row = {
                "iterations": k,
                "samples_per_technique": [n * k for n in counts],
                "mean": float(values.mean()),
                "sample_variance": float(values.var(unbiased=True)),
                "mse": float(squared.mean()),
                "mse_standard_error": float(squared.std(unbiased=True) / math.sqrt(replicas)),
                "bias": float(error.mean()),
                "bias_standard_error": float(error.std(unbiased=True) / math.sqrt(replicas)),
                "mean_absolute_error": float(error.abs().mean()),
                "exact_variance": None if variance is None else variance / k,
                "mse_over_exact": None if not variance else float(squared.mean()) / (variance / k),
                "all_finite": finite,
                "seconds": float(seconds[k_index, m_index]),
            }
            rows.append(row)
        results[method.name] = {"method": method.method, "options": _json_ready(dict(method.options)),
                                "exact_variance_per_iteration": variance, "exact_variance_kind": kind, "by_iterations": rows}

    strategies = [("balance", "balance", {}), ("power", "power", {"beta": 2.0}), ("maximum", "maximum", {}),
                  ("cutoff", "cutoff", {"alpha": 0.1}), ("optimal", "optimal", {})]
    strategies += [(f"technique-{i} ({label})", "technique", {"index": i}) for i, label in enumerate(problem.labels)]
    theory_block = theory.summary(strategies)
    theory_block["technique_labels"] = problem.labels
    theory_block["optimal_below_veach_floor"] = theory_block["variance"]["optimal"] < theory_block["veach_nonnegative_floor"]
    theory_block["eq18_abs_difference"] = abs(theory_block["optimal_variance_eq18"] - theory_block["optimal_variance_control_form"])
    return {
        "name": config.name,
        "description": config.description,
        "reference_integral": reference,
        "dtype": config.dtype,
        "replicas": config.replicas,
        "iterations": iterations,
        "replica_chunk": chunk,
        "sampling_seconds": sampling_seconds,
        "theory": theory_block,
        "methods": results,
        "_problem": problem,
    }


def _summary_text(metrics: dict[str, Any]) -> str:
    theory = metrics["theory"]
    v = theory["variance"]
    lines = [f"{metrics['name']}: F = {theory['integral']:.6g}; exact one-iteration variances: "
             + ", ".join(f"{k} {val:.4g}" for k, val in v.items())
             + f"; Veach bound {theory['veach_bound']:.4g} (non-negative floor {theory['veach_nonnegative_floor']:.4g})"]
    k = metrics["iterations"][-1]
    for name, result in metrics["methods"].items():
        row = result["by_iterations"][-1]
        exact = "n/a" if row["exact_variance"] is None else f"{row['exact_variance']:.4g}"
        lines.append(f"  K={k:<5d} {name:<28s} mse {row['mse']:.4g} +- {row['mse_standard_error']:.2g}  "
                     f"exact/{result['exact_variance_kind']} {exact}  bias {row['bias']:+.3g} +- {row['bias_standard_error']:.2g}")
    return "\n".join(lines)


RUN_KIND = "lab1d"
"""Run kind of a 1-D lab run in its completion marker (:mod:`mislab.runs`)."""


def run_config(raw: dict[str, Any], out: Path | str, overwrite: bool = False, resume: bool = False) -> str:
    """Validate ``raw`` (a 1-D lab config with a top-level ``problem`` key), run it, and write to ``out``:
    ``config.yaml`` (the resolved config), ``run_info.json`` (:func:`mislab.runs.run_info`: versions,
    commit, plugins), ``metrics.json``, PNG charts, ``summary.txt`` and last the
    completion marker ``run.complete.json``. Returns a short text summary.

    The folder is all or nothing (:func:`mislab.runs.staged_run`); a non-empty ``out`` raises
    :class:`mislab.runs.RunFolderError` unless ``overwrite`` or ``resume`` (a complete run of the same
    config is kept and its summary returned). Raises :class:`mislab.config.ConfigError` naming the
    key for an invalid config (before the folder is touched)."""
    from mislab.runs import run_info, staged_run

    config = parse_config(raw)
    out = Path(out)
    with staged_run(out, RUN_KIND, config.model_dump(mode="json"), overwrite=overwrite, resume=resume) as run:
        if run.kept:
            return (out / "summary.txt").read_text().rstrip("\n")
        folder = run.path
        write_atomic(folder / "config.yaml", yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False))
        write_atomic(folder / "run_info.json", json.dumps(run_info(run.run_id, config.plugins), indent=2) + "\n")
        metrics = run_experiment(config)
        problem = metrics.pop("_problem")
        if config.charts:
            from mislab.lab1d.plots import write_charts

            metrics["charts"] = write_charts(metrics, problem, folder)
        write_atomic(folder / "metrics.json", json.dumps(_json_ready(metrics), indent=2))
        summary = _summary_text(metrics)
        write_atomic(folder / "summary.txt", summary + "\n")
    return summary
