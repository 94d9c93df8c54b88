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
variance, Eq. 18 check and Veach's bound. With an ``allocation`` block, an ``allocation`` block of
metrics.json holds the optimal and He-Owen sample allocations (:func:`mislab.allocation.allocation_report`)
and, with ``run: true``, every method's results at the rounded optimal counts (same seed and replicas).
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from mislab.config import ConfigError
from mislab.estimators.registry import WEIGHTINGS, estimate_spec
from mislab.lab1d.config import LabConfig, LabMethod, allocation_total, parse_config
from mislab.lab1d.problem import LabProblem, build_problem, draw
from mislab.outputs import write_json, write_text, write_yaml

__all__ = ["run_config", "run_experiment", "exact_variance"]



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
        results[method.name] = {"method": method.method, "options": dict(method.options),
                                "exact_variance_per_iteration": variance, "exact_variance_kind": kind, "by_iterations": rows}

    strategies = [("balance", "balance", {}), ("power", "power", {"beta": 2.0}), ("maximum", "maximum", {}),
                  ("cutoff", "cutoff", {"alpha": 0.1}), ("optimal", "optimal", {})]
    strategies += [(f"technique-{i} ({label})", "technique", {"index": i}) for i, label in enumerate(problem.labels)]
    theory_block = theory.summary(strategies)
    theory_block["technique_labels"] = problem.labels
    theory_block["optimal_below_veach_floor"] = theory_block["variance"]["optimal"] < theory_block["veach_nonnegative_floor"]
    theory_block["eq18_abs_difference"] = abs(theory_block["optimal_variance_eq18"] - theory_block["optimal_variance_control_form"])
    allocation = None if config.allocation is None else _allocation_block(config, problem, show_progress)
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
        **({} if allocation is None else {"allocation": allocation}),
        "_problem": problem,
    }


def _allocation_block(config: LabConfig, problem: LabProblem, show_progress: bool | None) -> dict[str, Any]:
    """The ``allocation`` block of metrics.json (:func:`mislab.allocation.allocation_report` for the
    configured total and costs; ``costs: measured`` times each technique, :func:`mislab.allocation.measure_costs`),
    V_opt at the configured counts, and -- with ``run`` -- every method's results with the rounded optimal
    counts (the same methods, seed and replicas; ``methods`` as in the top level)."""
    from mislab.allocation import allocation_report, measure_costs

    block = config.allocation
    theory = problem.theory
    costs = block.costs
    if costs == "measured":
        costs = measure_costs(problem.techniques, problem.integrand)   # the run dtype: what the run pays
    report = allocation_report(theory, allocation_total(config), costs, block.minimum)
    report["costs_source"] = "measured" if block.costs == "measured" else ("given" if block.costs else "unit")
    report["configured"] = {"counts": list(problem.counts), "optimal_variance": theory.optimal_variance(),
                            "balance_variance": theory.variance("balance"),
                            "optimal_variance_x_cost": theory.optimal_variance()
                            * sum(n * c for n, c in zip(problem.counts, report["costs"]))}
    if block.run:
        raw = config.model_dump(mode="json")
        raw["problem"]["counts"] = report["optimal"]["counts"]
        raw.update(allocation=None, charts=False)
        try:
            allocated = parse_config(raw, source="allocation")
        except ConfigError as error:
            raise ConfigError(f"config: key 'allocation': the methods do not accept the optimal counts "
                              f"{report['optimal']['counts']}: {error}") from error
        metrics = run_experiment(allocated, show_progress=show_progress)
        report["methods"] = metrics["methods"]
        report["run_counts"] = report["optimal"]["counts"]
    return report


def _allocation_text(metrics: dict[str, Any]) -> list[str]:
    block = metrics["allocation"]
    optimal, balance, uniform = block["optimal"], block["balance"], block["uniform"]
    fractions = lambda values: "[" + ", ".join(f"{v:.3f}" for v in values) + "]"
    lines = [f"allocation of {block['total']} samples/iteration ({block['costs_source']} costs "
             f"{fractions(block['costs'])}): V_opt x cost uniform {optimal['uniform_value']:.4g}, optimal "
             f"{optimal['objective_value']:.4g} (gain {optimal['uniform_value'] / optimal['objective_value']:.3g}x) at "
             f"fractions {fractions(optimal['fractions'])}",
             f"  V_opt: configured counts {block['configured']['counts']} {block['configured']['optimal_variance']:.4g}, "
             f"uniform {uniform['optimal_variance']:.4g}, optimal fractions {optimal['variance']:.4g}, rounded "
             f"{optimal['counts']} {optimal['optimal_variance']:.4g}",
             f"  He-Owen balance optimum: fractions {fractions(balance['fractions'])}, mixture variance uniform "
             f"{uniform['mixture_variance']:.4g} -> {balance['variance']:.4g}; V_opt there "
             f"{block['optimal_variance_at_balance_optimum']:.4g}"]
    if "methods" in block:
        k = metrics["iterations"][-1]
        for name, result in block["methods"].items():
            row, base = result["by_iterations"][-1], metrics["methods"][name]["by_iterations"][-1]
            lines.append(f"  K={k:<5d} {name:<28s} mse counts {block['run_counts']} {row['mse']:.4g} +- "
                         f"{row['mse_standard_error']:.2g} vs configured {base['mse']:.4g}")
    return lines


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
    if "allocation" in metrics:
        lines += _allocation_text(metrics)
    return "\n".join(lines)


RUN_KIND = "lab1d"
"""Run kind of a 1-D lab run in its completion marker (:mod:`mislab.runs`)."""


def run_config(raw: dict[str, Any], out: Path | str, overwrite: bool = False, resume: bool = False,
               show_progress: bool | None = None, announce_kept: bool = True) -> str:
    """Validate ``raw`` (a 1-D lab config with a top-level ``problem`` key), run it, and write to ``out``:
    ``config.yaml`` (the resolved config), ``run_info.json`` (:func:`mislab.runs.run_info`: versions,
    commit, plugins), ``metrics.json``, PNG charts, ``summary.txt`` and last the
    completion marker ``run.complete.json``. Returns a short text summary.

    The folder is all or nothing (:func:`mislab.runs.staged_run`); a non-empty ``out`` raises
    :class:`mislab.runs.RunFolderError` unless ``overwrite`` or ``resume`` (a complete run of the same
    config is kept and its summary returned; ``announce_kept``: log that it was, :func:`mislab.runs.staged_run`).
    show_progress: the progress bar (None: only for long runs, :func:`run_experiment`; False: never,
    as in a sweep's workers). Raises :class:`mislab.config.ConfigError` naming the key for an invalid
    config (before the folder is touched)."""
    from mislab.runs import run_info, staged_run

    config = parse_config(raw)
    out = Path(out)
    with staged_run(out, RUN_KIND, config.model_dump(mode="json"), overwrite=overwrite, resume=resume,
                    announce_kept=announce_kept) as run:
        if run.kept:
            return (out / "summary.txt").read_text().rstrip("\n")
        folder = run.path
        write_yaml(folder / "config.yaml", config.model_dump(mode="json"))
        write_json(folder / "run_info.json", run_info(run.run_id, config.plugins))
        metrics = run_experiment(config, show_progress=show_progress)
        problem = metrics.pop("_problem")
        if config.charts:
            metrics["charts"] = write_charts(metrics, problem, folder)
        write_json(folder / "metrics.json", metrics)    # non-finite numbers -> null (mislab.outputs)
        summary = _summary_text(metrics)
        write_text(folder / "summary.txt", summary + "\n")
    return summary


# ------------------------------------------------------------------------------------------ charts
# The data of the charts (drawn by mislab.plots):
# - problem.png (paper Fig. 2): f and the technique pdfs; weights of balance, power, the best single
#   technique and the optimal weights (Eq. 13), each titled with its exact variance;
# - difference.png (paper Fig. 3): f - g with g = sum_k alpha_k p_k, with V_opt and V_bal / V_opt;
# - variances.png: exact one-iteration variance of every strategy, with Veach's non-negative floor;
# - convergence.png (paper Fig. 5, only with more than one K): empirical MSE against K (log-log) with
#   the exact V_opt / K line, the bias of the optimal-weight estimators against K (|mean error| with
#   +-2 standard errors and a 1/K guide) and the paper's footnote-5 "bias", the mean absolute error
#   over replicas, with the Gaussian reference sqrt(2 V_opt / (pi K)).
def _chart_weights(problem: LabProblem, method: str, **options) -> torch.Tensor:
    """[Q, N] weights of a strategy at the quadrature nodes (NaN where f is ~0: not shown)."""
    theory = problem.theory
    weighted = theory.weighted_contributions(method, **options)
    f = theory.f_values
    visible = f.abs() > 2e-2 * float(f.abs().max())   # weights are only shown where f is not ~0
    weights = weighted / torch.where(visible, f, torch.ones_like(f))[:, None]
    return torch.where(visible[:, None], weights, torch.full_like(weights, float("nan")))


def write_charts(metrics: dict[str, Any], problem: LabProblem, out: Path) -> list[str]:
    """Write the PNG charts of a 1-D run into ``out`` (see above); returns the file names."""
    from mislab import plots   # matplotlib loads only for runs that chart (``charts: false`` runs start faster)

    out = Path(out)
    theory, block = problem.theory, metrics["theory"]
    x, f = theory.nodes.numpy(), theory.f_values.numpy()
    best_index = block["best_technique"]["index"]
    panels = [("a) integrand and pdfs", None, None),
              (f"b) balance  V={block['variance']['balance']:.3g}", "balance", {}),
              (f"c) power  V={block['variance']['power']:.3g}", "power", {"beta": 2.0}),
              (f"d) best technique ({problem.labels[best_index]})  V={block['best_technique']['variance']:.3g}",
               "technique", {"index": best_index}),
              (f"e) optimal  V={block['variance']['optimal']:.3g}", "optimal", {})]
    panels = [(title, None if method is None else _chart_weights(problem, method, **options).numpy())
              for title, method, options in panels]
    names = [plots.oned_problem(out / "problem.png", x, f, theory.pdf_values.numpy(), problem.labels, panels,
                                f"{metrics['name']}: F={block['integral']:.4g}, counts={block['counts']}").name]
    optimal, balance = block["variance"]["optimal"], block["variance"]["balance"]
    ratio = balance / optimal if optimal > 0 else float("inf")
    names.append(plots.oned_difference(
        out / "difference.png", x, f, (theory.f_values - theory.control_function()).numpy(),
        f"f - g, g = sum alpha_k p_k   V_opt={optimal:.3g}, V_bal/V_opt={ratio:.3g}").name)
    names.append(plots.oned_variances(out / "variances.png", list(block["variance"]), list(block["variance"].values()),
                                      block["veach_nonnegative_floor"]).name)
    if len(metrics["iterations"]) > 1:
        series = []
        for name, result in metrics["methods"].items():
            rows = result["by_iterations"]
            weighting = WEIGHTINGS.entry(result["method"])
            entry: dict[str, Any] = {"label": name, "dashed": weighting.independent_matrix,
                                     "mse": [r["mse"] for r in rows]}
            if weighting.estimates_alpha:   # alpha from the samples: a bias (Direct) or an alpha that changes
                entry.update(bias=[abs(r["bias"]) for r in rows], bias_bars=[2 * r["bias_standard_error"] for r in rows],
                             mean_absolute_error=[r["mean_absolute_error"] for r in rows])
            series.append(entry)
        # an asymptotic reference other than V_opt (Direct-uncorrelated: 2 V_bal - V_opt), per method
        asymptotic = [(name, result["exact_variance_per_iteration"]) for name, result in metrics["methods"].items()
                      if result["exact_variance_kind"] == "asymptotic" and result["exact_variance_per_iteration"]
                      is not None and abs(result["exact_variance_per_iteration"] - optimal) > 1e-9 * abs(optimal)]
        names.append(plots.oned_convergence(
            out / "convergence.png", metrics["iterations"], series, optimal, balance, asymptotic,
            metrics["replicas"], metrics["name"]).name)
    return names
