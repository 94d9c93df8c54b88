"""Charts of a 1-D lab run (matplotlib, Agg backend), written atomically as PNG.

- ``problem.png`` (paper Fig. 2): f and the technique pdfs; weights of balance, power,
  the best single technique and the optimal weights (Eq. 13), each titled with its exact variance.
- ``difference.png`` (paper Fig. 3): f - g with g = sum_k alpha_k p_k, with V_opt and V_bal / V_opt.
- ``variances.png``: exact one-iteration variance of every strategy, with Veach's non-negative floor.
- ``convergence.png`` (paper Fig. 5, only with more than one K): empirical MSE against K
  (log-log) with the exact V_opt / K line, and the bias of each estimator against K:
  |mean error| with +-2 standard-error bars and a 1/K guide (middle), and the paper's footnote-5
  "bias" -- the mean absolute error over replicas -- with the Gaussian reference sqrt(2 V_opt / (pi K)) (right).
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402

from mislab.estimators.registry import WEIGHTINGS  # noqa: E402
from mislab.lab1d.problem import LabProblem  # noqa: E402

__all__ = ["write_charts"]


def _save(figure, path: Path) -> str:
    from mislab.lab1d.run import write_atomic

    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    plt.close(figure)
    write_atomic(path, buffer.getvalue())
    return path.name


def _weights(problem: LabProblem, method: str, **options):
    theory = problem.theory
    weighted = theory.weighted_contributions(method, **options)
    f = theory.f_values
    visible = f.abs() > 2e-2 * float(f.abs().max())   # weights are only shown where f is not ~0
    weights = weighted / torch.where(visible, f, torch.ones_like(f))[:, None]
    return torch.where(visible[:, None], weights, torch.full_like(weights, float("nan")))


def _problem_chart(metrics: dict[str, Any], problem: LabProblem, out: Path) -> str:
    theory = problem.theory
    block = metrics["theory"]
    x = theory.nodes.numpy()
    best_index = block["best_technique"]["index"]
    panels = [("a) integrand and pdfs", None, None),
              (f"b) balance  V={block['variance']['balance']:.3g}", "balance", {}),
              (f"c) power  V={block['variance']['power']:.3g}", "power", {"beta": 2.0}),
              (f"d) best technique ({problem.labels[best_index]})  V={block['best_technique']['variance']:.3g}",
               "technique", {"index": best_index}),
              (f"e) optimal  V={block['variance']['optimal']:.3g}", "optimal", {})]
    figure, axes = plt.subplots(1, 5, figsize=(19, 3.4))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for axis, (title, method, options) in zip(axes, panels):
        if method is None:
            axis.plot(x, theory.f_values.numpy(), color="black", lw=2, label="f")
            for i, label in enumerate(problem.labels):
                axis.plot(x, theory.pdf_values[:, i].numpy(), color=colours[i % len(colours)], label=label)
            axis.legend(fontsize=8)
        else:
            weights = _weights(problem, method, **options).numpy()
            for i, label in enumerate(problem.labels):
                axis.plot(x, weights[:, i], color=colours[i % len(colours)], label=f"w {label}")
            axis.axhline(0.0, color="grey", lw=0.5)
        axis.set_title(title, fontsize=9)
        axis.set_xlabel("x")
    figure.suptitle(f"{metrics['name']}: F={block['integral']:.4g}, counts={block['counts']}", fontsize=10)
    return _save(figure, out / "problem.png")


def _difference_chart(metrics: dict[str, Any], problem: LabProblem, out: Path) -> str:
    theory = problem.theory
    block = metrics["theory"]
    g = theory.control_function()
    figure, axis = plt.subplots(figsize=(6, 3.6))
    axis.plot(theory.nodes.numpy(), (theory.f_values - g).numpy(), color="tab:red", label="f - g")
    axis.plot(theory.nodes.numpy(), theory.f_values.numpy(), color="black", lw=0.8, alpha=0.5, label="f")
    axis.axhline(0.0, color="grey", lw=0.5)
    optimal, balance = block["variance"]["optimal"], block["variance"]["balance"]
    ratio = balance / optimal if optimal > 0 else float("inf")
    axis.set_title(f"f - g, g = sum alpha_k p_k   V_opt={optimal:.3g}, V_bal/V_opt={ratio:.3g}", fontsize=9)
    axis.set_xlabel("x")
    axis.legend(fontsize=8)
    return _save(figure, out / "difference.png")


def _variance_chart(metrics: dict[str, Any], out: Path) -> str:
    block = metrics["theory"]
    labels = list(block["variance"])
    values = [block["variance"][k] for k in labels]
    finite = [v if isinstance(v, float) and v < float("inf") else float("nan") for v in values]
    figure, axis = plt.subplots(figsize=(max(6, 0.9 * len(labels)), 3.6))
    axis.bar(range(len(labels)), finite, color="tab:blue")
    axis.axhline(block["veach_nonnegative_floor"], color="tab:red", ls="--",
                 label=f"Veach floor V_bal - bound = {block['veach_nonnegative_floor']:.3g}")
    axis.set_xticks(range(len(labels)), labels, rotation=30, ha="right", fontsize=8)
    axis.set_yscale("log")
    axis.set_ylabel("exact variance (one iteration)")
    axis.legend(fontsize=8)
    return _save(figure, out / "variances.png")


def _convergence_chart(metrics: dict[str, Any], out: Path) -> str:
    iterations = metrics["iterations"]
    block = metrics["theory"]
    figure, (left, right, third) = plt.subplots(1, 3, figsize=(17, 4.4))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    ks = torch.tensor(iterations, dtype=torch.float64)
    optimal = block["variance"]["optimal"]
    bias_starts: list[float] = []
    for index, (name, result) in enumerate(metrics["methods"].items()):
        rows = result["by_iterations"]
        entry = WEIGHTINGS.entry(result["method"])
        style = "--" if entry.independent_matrix else "-"
        colour = colours[index % len(colours)]
        left.plot(iterations, [r["mse"] for r in rows], style, marker="o", ms=3, color=colour, label=name)
        if entry.estimates_alpha:   # alpha from the samples: a bias (Direct) or an alpha that changes (Progressive)
            bias = [abs(r["bias"]) for r in rows]
            bias_starts.append(bias[0])
            bars = [2 * r["bias_standard_error"] for r in rows]
            right.errorbar(iterations, bias, yerr=bars, fmt="o" + style, ms=3, color=colour, capsize=2,
                           label=f"|bias| {name}")
            third.plot(iterations, [r["mean_absolute_error"] for r in rows], style, marker="o", ms=3, color=colour,
                       label=name)
    if optimal > 0:
        left.plot(iterations, (optimal / ks).numpy(), color="black", lw=1.5, label="exact V_opt / K")
    left.plot(iterations, (block["variance"]["balance"] / ks).numpy(), color="grey", lw=1, ls="-.",
              label="exact V_bal / K")
    for name, result in metrics["methods"].items():   # an asymptotic reference other than V_opt (Direct-uncorrelated)
        reference = result["exact_variance_per_iteration"]
        if result["exact_variance_kind"] == "asymptotic" and reference is not None and abs(reference - optimal) > \
                1e-9 * abs(optimal):
            left.plot(iterations, (reference / ks).numpy(), color="black", lw=1, ls=":",
                      label=f"{reference:.3g} / K: {name}, leading order")
    left.set_xscale("log")
    left.set_yscale("log")
    left.set_xlabel("iterations K")
    left.set_ylabel(f"MSE over {metrics['replicas']} replicas")
    left.legend(fontsize=7)
    if bias_starts:
        anchor = max(bias_starts[0], 1e-12)
        right.plot(iterations, (anchor / ks).numpy(), color="black", lw=1, label="1/K guide")
        right.set_xscale("log")
        right.set_yscale("log")
        right.set_xlabel("iterations K")
        right.set_ylabel("signed bias: |mean error| +- 2 SE")
        right.legend(fontsize=7)
        third.plot(iterations, (optimal / ks).sqrt().numpy() * (2 / torch.pi) ** 0.5, color="black", lw=1.5,
                   label="E|error| of N(0, V_opt/K)")
        third.set_xscale("log")
        third.set_yscale("log")
        third.set_xlabel("iterations K")
        third.set_ylabel("mean |error| over replicas (paper footnote 5)")
        third.legend(fontsize=7)
    else:
        third.set_visible(False)
        right.set_visible(False)
    figure.suptitle(metrics["name"], fontsize=10)
    return _save(figure, out / "convergence.png")


def write_charts(metrics: dict[str, Any], problem: LabProblem, out: Path) -> list[str]:
    """Write the PNG charts of a run into ``out``; returns the file names."""
    out = Path(out)
    names = [_problem_chart(metrics, problem, out), _difference_chart(metrics, problem, out),
             _variance_chart(metrics, out)]
    if len(metrics["iterations"]) > 1:
        names.append(_convergence_chart(metrics, out))
    return names
