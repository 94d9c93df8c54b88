"""Turn a validated 1-D problem config into an integrand, techniques and the exact theory.

The integrand is a sum of terms (Gaussian bumps, a polynomial, steps, scaled technique
densities), evaluated on tensors of any float dtype. Sampling (:func:`draw`) produces the
estimator inputs ``(f [*R, K, M], pdf [*R, K, M, N])`` with the samples of one iteration
ordered technique by technique, as ``mislab.estimators`` expects.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
from torch import Tensor

from mislab.config import ConfigError
from mislab.lab1d.config import DensityTerm, GaussianTerm, PolynomialTerm, Problem, StepTerm
from mislab.techniques.oned import Technique1D, make_technique
from mislab.theory import IntervalProblem, gauss_legendre_rule

__all__ = ["LabProblem", "build_problem", "draw"]


class Integrand:
    """``f(x) = scale * sum(terms)(x)``; callable on ``x [...]`` of any float dtype -> ``[...]``."""

    def __init__(self, terms, scale: float = 1.0, dtype: torch.dtype = torch.float64):
        self.terms = list(terms)
        self.scale = float(scale)
        self.densities = {i: make_technique(t.technique, dtype=dtype) for i, t in enumerate(self.terms)
                          if isinstance(t, DensityTerm)}

    def __call__(self, x: Tensor) -> Tensor:
        total = torch.zeros_like(x)
        for i, term in enumerate(self.terms):
            if isinstance(term, GaussianTerm):
                total = total + term.amplitude * torch.exp(-0.5 * ((x - term.loc) / term.scale) ** 2)
            elif isinstance(term, PolynomialTerm):
                power = torch.ones_like(x)
                for coefficient in term.coefficients:
                    total = total + coefficient * power
                    power = power * x
            elif isinstance(term, StepTerm):
                total = total + term.value * ((x >= term.low) & (x < term.high)).to(x.dtype)
            elif isinstance(term, DensityTerm):
                total = total + term.amplitude * self.densities[i].pdf(x.to(self.densities[i].dtype)).to(x.dtype)
        return self.scale * total

    def breakpoints(self) -> list[float]:
        """Discontinuities of f (steps, density supports) and Gaussian scale marks (for quadrature)."""
        points: list[float] = []
        for i, term in enumerate(self.terms):
            if isinstance(term, GaussianTerm):
                points += [term.loc + k * term.scale for k in (-8, -4, -2, -1, 0, 1, 2, 4, 8)]
            elif isinstance(term, StepTerm):
                points += [term.low, term.high]
            elif isinstance(term, DensityTerm):
                points += self.densities[i].breakpoints().tolist()
        return points


@dataclass
class LabProblem:
    """integrand (run dtype), techniques (run dtype), counts, and the float64 exact theory."""

    integrand: Callable[[Tensor], Tensor]
    techniques: list[Technique1D]
    counts: list[int]
    theory: IntervalProblem
    labels: list[str]
    dtype: torch.dtype


def build_problem(problem: Problem, dtype: torch.dtype) -> LabProblem:
    """Build techniques (ConfigError naming ``problem.techniques[i]`` on bad specs) and the theory."""
    low, high = problem.domain
    techniques, techniques64, labels = [], [], []
    for i, spec in enumerate(problem.techniques):
        spec = dict(spec)
        label = str(spec.pop("name", f"p{i + 1}"))
        try:
            techniques.append(make_technique(spec, dtype=dtype))
            techniques64.append(make_technique(spec, dtype=torch.float64))
        except ValueError as error:
            raise ConfigError(f"config: key 'problem.techniques[{i}]': {error}") from error
        labels.append(label)
        support = techniques64[-1].support
        if float(support[0]) < low - 1e-12 or float(support[1]) > high + 1e-12:
            raise ConfigError(f"config: key 'problem.techniques[{i}]': support [{float(support[0])}, "
                              f"{float(support[1])}] leaves the domain [{low}, {high}]")
    try:
        integrand64 = Integrand(problem.integrand.terms, 1.0, torch.float64)
    except ValueError as error:
        raise ConfigError(f"config: key 'problem.integrand.terms': {error}") from error
    scale = 1.0
    if problem.integrand.integral is not None:
        breakpoints = integrand64.breakpoints()
        nodes, weights = gauss_legendre_rule(low, high, breakpoints, problem.quadrature.order, problem.quadrature.panels)
        raw_integral = float(integrand64(nodes) @ weights)
        if raw_integral == 0.0:
            raise ConfigError("config: key 'problem.integrand.integral': the terms integrate to 0, cannot rescale")
        scale = problem.integrand.integral / raw_integral
    integrand64 = Integrand(problem.integrand.terms, scale, torch.float64)
    integrand = Integrand(problem.integrand.terms, scale, dtype)
    theory = IntervalProblem(integrand64, techniques64, problem.counts, low=low, high=high,
                             integrand_breakpoints=integrand64.breakpoints(), order=problem.quadrature.order,
                             panels=problem.quadrature.panels)
    return LabProblem(integrand, techniques, list(problem.counts), theory, labels, dtype)


def draw(problem: LabProblem, replicas: int, iterations: int, generator: torch.Generator,
         with_f: bool = True) -> tuple[Tensor | None, Tensor]:
    """Draw ``replicas x iterations`` MIS iterations.

    Returns ``f [R, K, M]`` (None if ``with_f`` is False) and ``pdf [R, K, M, N]`` in the run
    dtype, samples of each iteration ordered technique by technique (n_1 from p_1, then n_2 ...).
    """
    samples = torch.cat([t.sample((replicas, iterations, n), generator)
                         for t, n in zip(problem.techniques, problem.counts)], dim=-1)       # [R, K, M]
    pdf = torch.stack([t.pdf(samples) for t in problem.techniques], dim=-1)                 # [R, K, M, N]
    f = problem.integrand(samples) if with_f else None
    return f, pdf
