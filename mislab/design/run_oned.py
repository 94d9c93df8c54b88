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

import json
import time
from pathlib import Path
from typing import Literal

import torch
from pydantic import BaseModel, ConfigDict, Field, StrictBool, model_validator

from mislab.design.objective import variance_objective
from mislab.design.oned import BumpIntegrands, LearnedTruncatedNormalMixture
from mislab.design.train import fit, plot_history
from mislab.plugins import PluginsKey


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)  # NaN/inf numbers: error naming the key


class IntegrandsConfig(_Strict):
    """Either explicit bumps (``centres`` [B] shared, ``heights`` [P][B], ``widths`` [B]) or a
    sweep of one bump (``count`` integrands, centres from ``centre_low`` to ``centre_high``)."""

    type: Literal["bumps", "sweep"] = "bumps"
    centres: list[float] = Field(default_factory=lambda: [0.25, 0.7])
    widths: list[float] = Field(default_factory=lambda: [0.05, 0.05])
    heights: list[list[float]] = Field(default_factory=lambda: [[1.0, 0.3], [0.0, 0.3]])
    count: int = Field(24, ge=1, le=4096)
    centre_low: float = 0.1
    centre_high: float = 0.9
    width: float = Field(0.03, gt=0)
    height: float = Field(1.0, ge=0)
    offset: float = Field(0.2, ge=0)

    @model_validator(mode="after")
    def _shapes(self):
        if self.type == "bumps":
            if len(self.widths) != len(self.centres) or any(w <= 0 for w in self.widths):
                raise ValueError("widths: needs one positive width per centre")
            if not self.heights or any(len(row) != len(self.centres) for row in self.heights):
                raise ValueError("heights: needs one row per integrand with one height per centre")
            if any(h < 0 for row in self.heights for h in row):
                raise ValueError("heights: must be non-negative")
        return self

    def build(self, low: float, high: float, dtype: torch.dtype) -> BumpIntegrands:
        if self.type == "sweep":
            return BumpIntegrands.sweep(self.count, self.centre_low, self.centre_high, self.width, self.height,
                                        self.offset, low, high, dtype)
        centres = [self.centres] * len(self.heights)
        return BumpIntegrands(centres, self.heights, self.widths, self.offset, low, high, dtype)


class LearnedConfig(_Strict):
    loc: list[float] = Field(default_factory=lambda: [0.3, 0.7], min_length=1)
    scale: list[float] = Field(default_factory=lambda: [0.2, 0.2], min_length=1)
    min_scale: float = Field(0.005, gt=0)

    @model_validator(mode="after")
    def _same_length(self):
        if len(self.loc) != len(self.scale):
            raise ValueError(f"scale: needs one width per component of loc ({len(self.loc)}), got {len(self.scale)}")
        return self


class TrainingConfig(_Strict):
    samples: int = Field(4096, ge=16)
    steps: int = Field(300, ge=0)
    learning_rate: float = Field(0.05, gt=0)


class OneDDesignConfig(PluginsKey, _Strict):
    design: Literal["oned"]
    name: str = "design-oned"
    seed: int = 1
    low: float = 0.0
    high: float = 1.0
    integrands: IntegrandsConfig = IntegrandsConfig()
    fixed: list[dict] = Field(default_factory=lambda: [{"type": "uniform"}], min_length=1)
    learned: LearnedConfig = LearnedConfig()
    counts: list[int] = Field(default_factory=lambda: [1, 1])
    objectives: list[Literal["optimal", "balance", "power"]] = Field(default_factory=lambda: ["optimal"], min_length=1)
    training: TrainingConfig = TrainingConfig()
    show_progress: StrictBool = True
    threads: int | None = Field(None, ge=1)

    @model_validator(mode="after")
    def _check(self):
        """Cross-key checks, before any work (messages start with the key path they are about)."""
        from mislab.techniques.oned import make_technique

        if not self.high > self.low:
            raise ValueError(f"high: must be greater than low = {self.low}, got {self.high}")
        if len(self.counts) != len(self.fixed) + 1:
            raise ValueError(f"counts: needs {len(self.fixed) + 1} entries (fixed techniques, then the learned one), "
                             f"got {len(self.counts)}")
        if any(n < 1 for n in self.counts):
            raise ValueError(f"counts: must be integers >= 1, got {self.counts}")
        learned = self.learned
        if any(not self.low < loc < self.high for loc in learned.loc):
            raise ValueError(f"learned.loc: every mean must lie strictly inside the domain ({self.low}, {self.high}), "
                             f"got {learned.loc}")
        if any(not scale > learned.min_scale for scale in learned.scale):
            raise ValueError(f"learned.scale: every width must exceed learned.min_scale = {learned.min_scale}, "
                             f"got {learned.scale}")
        for index, spec in enumerate(self.fixed):
            try:
                technique = make_technique(dict(spec), dtype=torch.float64)
            except ValueError as error:
                raise ValueError(f"fixed.{index}: {error}") from None
            low, high = (float(end) for end in technique.support)
            if low < self.low - 1e-12 or high > self.high + 1e-12:
                raise ValueError(f"fixed.{index}: support [{low}, {high}] leaves the domain [{self.low}, {self.high}]")
        return self


def exact_variances(integrands: BumpIntegrands, techniques: list, counts: list[int], low: float, high: float,
                    order: int = 24, panels: int = 16) -> dict[str, float]:
    """Exact per-iteration variances summed over the P integrands, by mislab.theory quadrature.

    One composite Gauss-Legendre rule (panel cuts at every technique and integrand breakpoint)
    serves all P integrands: A (Eq. 10) is shared, b (Eq. 11) is [N, P], alpha (Eq. 12) [N, P].
    Returns {"optimal": sum_j int (f_j - g_j)^2 / mix, "balance": sum_j (int f_j^2/mix - n.b_j^2)}.
    """
    from mislab import theory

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
    return {"optimal": float(optimal.sum()), "balance": float(balance.sum())}


def run_oned(config: OneDDesignConfig, out: Path) -> dict:
    """Train one learned technique per objective, evaluate exactly, write outputs into ``out``."""
    from mislab.techniques.oned import Uniform, make_technique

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
        from mislab.config import ConfigError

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
                      description=f"design 1-D ({objective_name})", show_progress=config.show_progress)
        seconds = time.perf_counter() - start
        histories[objective_name] = history
        states[objective_name] = learned.state_dict()
        exact = exact_variances(integrands, fixed + [learned.to_technique()], config.counts, config.low, config.high)
        results["trained"][objective_name] = {
            "exact": exact, "objective_first": history[0], "objective_last": history[-1], "history": history,
            "train_time_s": seconds, "technique": learned.describe(),
        }

    torch.save(states, out / "learned.pt")
    (out / "learned.json").write_text(json.dumps({k: v["technique"] for k, v in results["trained"].items()}, indent=2))
    plot_history(histories, out / "objective.png", "1-D design: summed variance on training samples")
    _plot_oned(integrands, fixed, {k: v for k, v in results["trained"].items()}, config, out / "techniques.png")
    metrics = {"design": "oned", "name": config.name, "counts": config.counts, "results": results}
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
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
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    return metrics


def _plot_oned(integrands: BumpIntegrands, fixed: list, trained: dict, config: OneDDesignConfig, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = torch.linspace(config.low, config.high, 1001, dtype=torch.float64)
    figure, axis = plt.subplots(figsize=(7, 4))
    f = integrands(x)
    for row in f[:: max(1, integrands.count // 6)]:
        axis.plot(x, row / row.max(), color="0.75", lw=0.8)
    for i, technique in enumerate(fixed):
        axis.plot(x, technique.pdf(x), "--", label=f"fixed {i}: {config.fixed[i].get('type')}")
    for name, entry in trained.items():
        t = entry["technique"]
        from mislab.techniques.oned import Mixture, TruncatedNormal

        mixture = Mixture([TruncatedNormal(m, s, t["low"], t["high"], dtype=torch.float64)
                           for m, s in zip(t["loc"], t["scale"])], t["weights"], dtype=torch.float64)
        axis.plot(x, mixture.pdf(x), label=f"learned ({name} objective)")
    axis.set_xlabel("x")
    axis.set_ylabel("pdf (integrands grey, scaled)")
    axis.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
