"""1-D technique design: a learned mixture added to a fixed technique set, checked by exact quadrature.

Config (``design: oned``)::

    design: oned
    seed: 1
    integrands: {count: 24, centre_low: 0.1, centre_high: 0.9, width: 0.03, height: 1.0, offset: 0.2}
    fixed: [{type: uniform}, {type: truncated_normal, loc: 0.5, scale: 0.2}]   # mislab.techniques.oned specs
    learned: {loc: [0.3, 0.7], scale: [0.2, 0.2]}                             # initial mixture
    counts: [1, 1, 1]                                                         # fixed..., learned
    objectives: [optimal, balance, power]                                     # one training per objective
    training: {samples: 4096, steps: 300, learning_rate: 0.05}

Training samples: ``samples`` points from the uniform proposal on [low, high], shared by all
integrands (fixed for the whole run). Evaluation is exact (mislab.theory Gauss-Legendre rule):
the summed optimal / balance variance over all integrands of (a) the fixed set alone, (b) the fixed
set plus the initial learned technique, (c) the fixed set plus each trained technique.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import torch

from mislab import plots, theory
from mislab.config import ConfigError
from mislab.design.config import OneDDesignConfig
from mislab.design.objective import variance_objective
from mislab.design.oned import BumpIntegrands, LearnedTruncatedNormalMixture
from mislab.design.training import fit
from mislab.outputs import atomic_write, write_json, write_text
from mislab.techniques.oned import Mixture, TruncatedNormal, Uniform, make_technique

__all__ = ["exact_variances", "run_oned"]


def exact_variances(integrands: BumpIntegrands, techniques: list, counts: list[int], low: float, high: float,
                    order: int = 24, panels: int = 16) -> dict[str, float]:
    """Exact per-iteration variances summed over the P integrands, by mislab.theory quadrature.

    One composite Gauss-Legendre rule (panel cuts at every technique and integrand breakpoint)
    serves all P integrands: A (Eq. 10) is shared, b (Eq. 11) is [N, P], alpha (Eq. 12) [N, P].
    Returns {"optimal": sum_j int (f_j - g_j)^2 / mix, "balance": sum_j (int f_j^2/mix - n.b_j^2)}.
    Both are ``inf`` when some f_j != 0 at a node where every technique's pdf is 0 (the set cannot
    estimate that integral: biased, :mod:`mislab.theory`'s convention; ``null`` in metrics.json).
    """
    breakpoints = torch.cat([t.breakpoints() for t in techniques] + [integrands.breakpoints()])
    nodes, weights = theory.gauss_legendre_rule(low, high, breakpoints, order, panels)
    pdf_values = torch.stack([t.pdf(nodes.to(t.dtype)).double() for t in techniques], -1)          # [Q, N]
    f_values = integrands(nodes).double().T                                                        # [Q, P]
    matrix = theory.technique_matrix(pdf_values, counts, weights)
    vector = theory.contribution_vector(f_values, pdf_values, counts, weights)                    # [N, P]
    alpha = theory.optimal_alpha(matrix, vector)                                                  # [N, P]
    mixture = theory.mixture_density(pdf_values, counts)
    inverse = torch.where(mixture > 0, 1.0 / torch.where(mixture > 0, mixture, 1.0), 0.0)
    residual = f_values - pdf_values @ alpha                                                      # f - g, [Q, P]
    counts_t = torch.as_tensor(counts, dtype=torch.float64)
    optimal = ((residual ** 2) * (inverse * weights)[:, None]).sum(0)
    # second term of the exact optimal variance (zero when alpha solves Eq. 12, kept for exactness)
    leftover = (pdf_values.T @ (residual * (inverse * weights)[:, None]))                         # [N, P]
    optimal = optimal - (counts_t[:, None] * leftover ** 2).sum(0)
    balance = ((f_values ** 2) * (inverse * weights)[:, None]).sum(0) - (counts_t[:, None] * vector ** 2).sum(0)
    uncovered = ((mixture <= 0)[:, None] & (f_values != 0)).any(0)                                # [P]
    optimal = torch.where(uncovered, math.inf, optimal)
    balance = torch.where(uncovered, math.inf, balance)
    return {"optimal": float(optimal.sum()), "balance": float(balance.sum())}


def run_oned(config: OneDDesignConfig, out: Path, show_progress: bool | None = None) -> dict:
    """Train one learned technique per objective, evaluate exactly, write outputs into ``out``;
    show_progress: the training bars (None: the config's ``show_progress``)."""
    show_progress = config.show_progress if show_progress is None else show_progress
    out.mkdir(parents=True, exist_ok=True)
    if config.threads is not None:   # intra-op torch threads of this process
        torch.set_num_threads(config.threads)
    dtype = torch.float64
    generator = torch.Generator().manual_seed(config.seed)
    integ = config.integrands
    integrands = integ.build(config.low, config.high, dtype)
    try:
        fixed = [make_technique(dict(spec), dtype=dtype) for spec in config.fixed]
    except ValueError as error:
        raise ConfigError(f"config: key 'fixed': {error}") from error

    proposal = Uniform(config.low, config.high, dtype=dtype)
    x_train = proposal.sample((config.training.samples,), generator)                    # [S]
    q_train = proposal.pdf(x_train).expand(integrands.count, -1)                        # [P, S]
    f_train = integrands(x_train)                                                       # [P, S]
    fixed_pdf = torch.stack([t.pdf(x_train) for t in fixed], -1)                        # [S, N-1]

    def build() -> LearnedTruncatedNormalMixture:
        return LearnedTruncatedNormalMixture(config.learned.loc, config.learned.scale, None, config.low,
                                             config.high, config.learned.min_scale, dtype)

    fixed_counts = config.counts[:-1]
    results: dict = {
        "fixed_alone": exact_variances(integrands, fixed, fixed_counts, config.low, config.high),
        "fixed_plus_initial": exact_variances(integrands, fixed + [build().to_technique()], config.counts,
                                              config.low, config.high),
        "trained": {},
    }
    histories: dict[str, list[float]] = {}
    states = {}
    for objective_name in config.objectives:
        learned = build()

        def objective() -> torch.Tensor:
            pdf = torch.cat([fixed_pdf, learned.pdf(x_train).unsqueeze(-1)], -1)       # [S, N]
            pdf = pdf.expand(integrands.count, -1, -1)                                  # [P, S, N]
            return variance_objective(objective_name, f_train, pdf, q_train, config.counts).sum()

        start = time.perf_counter()
        history = fit(objective, learned.parameters(), config.training.steps, config.training.learning_rate,
                      description=f"design 1-D ({objective_name})", show_progress=show_progress)
        seconds = time.perf_counter() - start
        histories[objective_name] = history
        states[objective_name] = learned.state_dict()
        exact = exact_variances(integrands, fixed + [learned.to_technique()], config.counts, config.low, config.high)
        results["trained"][objective_name] = {
            "exact": exact, "objective_first": history[0], "objective_last": history[-1], "history": history,
            "train_time_s": seconds, "technique": learned.describe(),
        }

    atomic_write(out / "learned.pt", lambda temporary: torch.save(states, temporary))
    write_json(out / "learned.json", {k: v["technique"] for k, v in results["trained"].items()})
    plots.objective_history(out / "objective.png", histories, "1-D design: summed variance on training samples")
    _plot_oned(integrands, fixed, results["trained"], config, out / "techniques.png")
    metrics = {"design": "oned", "name": config.name, "counts": config.counts, "results": results}
    write_json(out / "metrics.json", metrics)
    lines = [f"# {config.name}: 1-D technique design", "",
             f"{integrands.count} integrands ({integ.type}: see config), offset {integ.offset}; counts {config.counts}.",
             "Exact per-iteration variances summed over the integrands (mislab.theory quadrature):", "",
             "| technique set | optimal | balance |", "|---|---|---|",
             f"| fixed alone (counts {fixed_counts}) | {results['fixed_alone']['optimal']:.6g} | "
             f"{results['fixed_alone']['balance']:.6g} |",
             f"| fixed + initial learned | {results['fixed_plus_initial']['optimal']:.6g} | "
             f"{results['fixed_plus_initial']['balance']:.6g} |"]
    for name, entry in results["trained"].items():
        lines.append(f"| fixed + learned (objective {name}) | {entry['exact']['optimal']:.6g} | "
                     f"{entry['exact']['balance']:.6g} |")
    if "optimal" in results["trained"]:
        learned_variance = results["trained"]["optimal"]["exact"]["optimal"]
        # f = 0 (or an exactly representable f) gives variance 0: the ratio is then undefined, not an error
        ratio = (f"{results['fixed_plus_initial']['optimal'] / learned_variance:.3g}x" if learned_variance > 0
                 else "n/a (the learned set's variance is 0)")
        lines += ["", f"Exact optimal-weight variance reduction by training (initial / learned): {ratio}."]
    write_text(out / "summary.md", "\n".join(lines) + "\n")
    return metrics


def _plot_oned(integrands: BumpIntegrands, fixed: list, trained: dict, config: OneDDesignConfig, path: Path) -> Path:
    """techniques.png: every sixth integrand (scaled), the fixed densities and each learned mixture."""
    x = torch.linspace(config.low, config.high, 1001, dtype=torch.float64)
    f = integrands(x)
    densities = [(f"fixed {i}: {config.fixed[i].get('type')}", "--", technique.pdf(x).numpy())
                 for i, technique in enumerate(fixed)]
    for name, entry in trained.items():
        t = entry["technique"]
        mixture = Mixture([TruncatedNormal(m, s, t["low"], t["high"], dtype=torch.float64)
                           for m, s in zip(t["loc"], t["scale"])], t["weights"], dtype=torch.float64)
        densities.append((f"learned ({name} objective)", "-", mixture.pdf(x).numpy()))
    return plots.oned_techniques(path, x.numpy(), f[:: max(1, integrands.count // 6)].numpy(), densities)
