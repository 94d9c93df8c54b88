"""Contract checks of weighting methods -- the ones mislab's own tests run on every registered entry.

One call checks a method (a spec of :data:`mislab.estimators.registry.WEIGHTINGS`, or its name)::

    from mislab.testing import check_weighting

    check_weighting({"method": "my-weighting", "gamma": 0.5})
    check_weighting("power")

It returns a :class:`WeightingReport` and raises ``AssertionError`` listing every failed check. No
pytest needed. The checks run on the contract problem (:func:`contract_problem`): a 1-D integrand on
[0, 1] with N = 3 techniques (two truncated normals and a uniform density) and counts (1, 2, 1), so
M = 4 samples per iteration, whose exact integral F, technique matrix, alpha and variances
:mod:`mislab.theory` knows by quadrature. An example of a registered method must fit that problem
(e.g. ``alpha`` of a control variate: 3 numbers, ``index`` < 3). With R replicas of K iterations
(two values of K: ``iterations``, rounded up to the method's iteration multiple and minimum K) and
``z`` standard errors of the replicate means:

1. **Options**: the spec validates; an option the method does not have, and for every option a
   value of the wrong type and (where its field declares bounds) a value beyond them, are each a
   ``ValueError`` from :func:`mislab.estimators.estimate` naming the option.
2. **Unbiased** (entry flag ``unbiased``): ``|mean - F| < z SE`` at both K. **Consistent but biased**
   (``consistent`` and not ``unbiased``): the bias shrinks at least like 1/K up to noise,
   ``|bias(K2)| <= z SE(K2) + 2 (K1 / K2) (|bias(K1)| + z SE(K1))``, and ``MSE(K2) < MSE(K1)``.
   Not consistent (fan2006): finite estimates only.
3. **Exact variance** (where :meth:`mislab.theory.IntervalProblem.exact_variance` claims ``exact``):
   the replicate variance times K equals V within z standard errors of the variance estimate.
4. **Weights** (methods with per-sample weights): they sum to 1 over the techniques at every
   sample, and -- for methods whose alpha does not come from the samples (heuristics, a given
   control variate) -- Eq. 1 with these weights (each sample ``w_t f / (n_t p_t)``) is the method's
   estimate. (Direct's ``sum(alpha)`` equals Eq. 1 with its Eq. 13 weights only without a ridge.)
5. **float32 and float64**: the same samples in both dtypes; the float32 result is float32, finite,
   and passes check 2 too; its mean agrees with float64's within z SE.
6. **Streaming**: the method's streaming combiner, fed the K2 iterations with two colour channels in
   blocks of every tested split (one block; the iteration multiple at a time; uneven blocks), gives
   the one-shot estimate (float64, relative 1e-9).

Methods with an independent ``<A>`` set (``independent_matrix``) are checked without a matrix set
(the even/odd split, as rendering streams them) and 2-3 also with an independent ``matrix_pdf``.
:func:`weighting_examples` enumerates every example of every registered method: the generated
contract tests (tests/test_weighting_contracts.py) are parametrized over them, so a method added to
the registry (or by a plugin) is tested without editing a test file.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from collections.abc import Sequence
from typing import Any

import torch
from pydantic import ValidationError
from pydantic.fields import FieldInfo
from torch import Tensor

from mislab.estimators import estimate
from mislab.estimators.api import weights_spec
from mislab.estimators.registry import (WEIGHTINGS, WeightingContext, WeightingMethod, estimate_spec, has_weights,
                                        iteration_multiple, options_error)
from mislab.registry import Registry, Spec
from mislab.techniques.oned import Technique1D
from mislab.techniques.oned import make_technique as make_technique_1d
from mislab.theory import IntervalProblem

__all__ = ["CONTRACT_TECHNIQUES", "CONTRACT_COUNTS", "contract_integrand", "ContractProblem", "contract_problem",
           "WeightingReport", "check_weighting", "weighting_examples"]

CONTRACT_TECHNIQUES = (
    {"type": "truncated_normal", "loc": 0.3, "scale": 0.15, "low": 0.0, "high": 1.0},
    {"type": "truncated_normal", "loc": 0.65, "scale": 0.2, "low": 0.0, "high": 1.0},
    {"type": "uniform", "low": 0.0, "high": 1.0},
)
"""The contract problem's techniques (1-D technique specs on [0, 1])."""

CONTRACT_COUNTS = (1, 2, 1)
"""Samples per technique per iteration of the contract problem (M = 4)."""


def contract_integrand(x: Tensor) -> Tensor:
    """f(x) = 0.2 + exp(-(x - 0.55)^2 / (2 0.1^2)) on [0, 1] (any dtype)."""
    return 0.2 + torch.exp(-0.5 * ((x - 0.55) / 0.1) ** 2)


@dataclasses.dataclass(frozen=True)
class ContractProblem:
    """The contract problem: techniques (float64), counts, and the exact theory (:class:`IntervalProblem`)."""

    techniques: tuple[Technique1D, ...]
    counts: tuple[int, ...]
    theory: IntervalProblem

    def draw(self, replicas: int, iterations: int, generator: torch.Generator) -> tuple[Tensor, Tensor]:
        """``(f [R, K, M], pdf [R, K, M, N])`` in float64, samples of an iteration technique by technique."""
        samples = torch.cat([technique.sample((replicas, iterations, count), generator)
                             for technique, count in zip(self.techniques, self.counts)], dim=-1)   # [R, K, M]
        pdf = torch.stack([technique.pdf(samples) for technique in self.techniques], dim=-1)      # [R, K, M, N]
        return contract_integrand(samples), pdf


@functools.lru_cache(maxsize=1)
def contract_problem() -> ContractProblem:
    """The contract problem of the module docstring (built once)."""
    techniques = tuple(make_technique_1d(dict(spec), dtype=torch.float64) for spec in CONTRACT_TECHNIQUES)
    theory = IntervalProblem(contract_integrand, list(techniques), list(CONTRACT_COUNTS), low=0.0, high=1.0)
    return ContractProblem(techniques, CONTRACT_COUNTS, theory)


@dataclasses.dataclass
class WeightingReport:
    """What :func:`check_weighting` measured (``measured``: name -> text) and what failed."""

    name: str
    spec: dict[str, Any]
    measured: dict[str, str] = dataclasses.field(default_factory=dict)
    failures: list[str] = dataclasses.field(default_factory=list)

    def __str__(self) -> str:
        lines = [f"{self.name} {self.spec}:"] + [f"  {key}: {value}" for key, value in self.measured.items()]
        lines += [f"  FAILED: {failure}" for failure in self.failures]
        return "\n".join(lines)


# ------------------------------------------------------------------------------------------ option errors
_BEYOND = {"gt": 0, "ge": -1, "lt": 0, "le": 1}
"""A value beyond a bound: ``gt b`` -> b, ``ge b`` -> b - 1, ``lt b`` -> b, ``le b`` -> b + 1."""


def _bad_values(field: FieldInfo) -> list[tuple[str, Any]]:
    """(what, value) pairs an option must reject: a value of the wrong type, values beyond its bounds."""
    values: list[tuple[str, Any]] = [("a value of the wrong type", object())]
    for item in _metadata(field.annotation) + _flatten(field.metadata):
        for attribute, offset in _BEYOND.items():
            bound = getattr(item, attribute, None)
            if isinstance(bound, (int, float)) and not isinstance(bound, bool):
                values.append((f"a value beyond its bound ({attribute} {bound})", bound + offset))
    return values


def _flatten(items: Sequence[Any]) -> list[Any]:
    flat = []
    for item in items:
        flat += _flatten(item.metadata) if isinstance(item, FieldInfo) else [item]
    return flat


def _metadata(annotation: Any) -> list[Any]:
    """Constraint metadata inside an annotation (``Annotated[float, Field(ge=0)] | None``)."""
    origin, arguments = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is typing.Annotated:
        return _flatten(arguments[1:]) + _metadata(arguments[0])
    if origin in (typing.Union, types.UnionType):
        return [item for argument in arguments for item in _metadata(argument)]
    return []


def _check_option_errors(spec: Spec[WeightingMethod], f: Tensor, pdf: Tensor, counts: Sequence[int],
                         report: WeightingReport) -> None:
    given = {name: value for name, value in dict(spec.options).items() if name in spec.options.model_fields_set}
    cases = [("no_such_option", "an option the method does not have", 1)]
    for name, field in type(spec.options).model_fields.items():
        cases += [(name, what, value) for what, value in _bad_values(field)]
    registered = spec.name in WEIGHTINGS and WEIGHTINGS.entry(spec.name) is spec.entry
    checked = 0
    for option, what, value in cases:
        try:
            options = dict(given, **{option: value})
            if registered:  # the public call path
                estimate(spec.name, f, pdf, counts, **options)
            else:           # an entry not (yet) in the registry: its options model, then the same estimate
                estimate_spec(_validated(spec.entry, options), f, pdf, counts)
        except ValueError as error:
            if option not in str(error):
                report.failures.append(f"options: {what} ({option}={value!r}) raised a ValueError that does not name "
                                       f"the option: {error}")
            checked += 1
            continue
        except Exception as error:  # noqa: BLE001 - the contract: a ValueError
            report.failures.append(f"options: {what} ({option}={value!r}) raised {type(error).__name__}, not "
                                   f"ValueError: {error}")
            continue
        report.failures.append(f"options: {what} ({option}={value!r}) was accepted")
    report.measured["option errors"] = f"{checked} of {len(cases)} bad option sets rejected naming the option"


def _validated(entry: WeightingMethod, options: dict[str, Any]) -> Spec[WeightingMethod]:
    try:
        return Spec(entry, entry.options.model_validate(options), WEIGHTINGS.key)
    except ValidationError as error:
        raise options_error(error, entry.name) from None


# ------------------------------------------------------------------------------------------ statistics
@dataclasses.dataclass
class _Moments:
    iterations: int
    mean_error: float
    standard_error: float
    mse: float
    variance: float
    variance_error: float
    finite: bool

    @classmethod
    def of(cls, values: Tensor, integral: float, iterations: int) -> "_Moments":
        values = values.double()
        errors = values - integral
        replicas = values.numel()
        centred = (values - values.mean()) ** 2
        return cls(iterations, float(errors.mean()), float(errors.std()) / math.sqrt(replicas),
                   float((errors**2).mean()), float(values.var()), float(centred.std()) / math.sqrt(replicas),
                   bool(torch.isfinite(values).all()))

    def text(self) -> str:
        return (f"K={self.iterations}: bias {self.mean_error:+.3g} +- {self.standard_error:.2g}, MSE {self.mse:.4g}, "
                f"variance x K {self.variance * self.iterations:.4g} +- {self.variance_error * self.iterations:.2g}")


def _check_statistics(entry: WeightingMethod, label: str, small: _Moments, large: _Moments, z: float,
                      exact: tuple[float | None, str], report: WeightingReport) -> None:
    report.measured[label] = f"{small.text()}; {large.text()}"
    if not (small.finite and large.finite):
        report.failures.append(f"{label}: non-finite estimates")
        return
    if entry.unbiased:
        for moments in (small, large):
            if abs(moments.mean_error) >= z * moments.standard_error:
                report.failures.append(f"{label}: biased at K = {moments.iterations}: mean error "
                                       f"{moments.mean_error:+.3g} >= {z} x its standard error {moments.standard_error:.2g}")
    elif entry.consistent:
        allowed = z * large.standard_error + 2.0 * small.iterations / large.iterations * (
            abs(small.mean_error) + z * small.standard_error)
        if abs(large.mean_error) > allowed:
            report.failures.append(f"{label}: the bias does not shrink like 1/K: {small.mean_error:+.3g} at K = "
                                   f"{small.iterations}, {large.mean_error:+.3g} at K = {large.iterations} "
                                   f"(allowed {allowed:.2g})")
        if not large.mse < small.mse:
            report.failures.append(f"{label}: the MSE does not fall with K ({small.mse:.4g} at K = {small.iterations}, "
                                   f"{large.mse:.4g} at K = {large.iterations})")
    value, kind = exact
    if kind == "exact" and value is not None:
        for moments in (small, large):
            measured, error = moments.variance * moments.iterations, moments.variance_error * moments.iterations
            if abs(measured - value) > z * error:
                report.failures.append(f"{label}: exact variance {value:.5g} (mislab.theory) but the replicates give "
                                       f"{measured:.5g} +- {error:.2g} at K = {moments.iterations}")


def _check_weights(spec: Spec[WeightingMethod], f: Tensor, pdf: Tensor, counts: Sequence[int],
                   report: WeightingReport) -> None:
    values = weights_spec(spec, pdf, counts, f=f)                               # [R, K, M, N]
    if tuple(values.shape) != tuple(pdf.shape):
        report.failures.append(f"weights: shape {tuple(values.shape)}, expected {tuple(pdf.shape)}")
        return
    covered = (pdf > 0).any(-1)
    total = values.sum(-1)
    deviation = float((total - 1.0).abs()[covered].max()) if bool(covered.any()) else 0.0
    if not deviation < 1e-9:
        report.failures.append(f"weights: do not sum to 1 over the techniques (largest deviation {deviation:.3g})")
    counts_vector = torch.tensor(list(counts), dtype=pdf.dtype)
    owner = torch.repeat_interleave(torch.arange(len(counts)), torch.tensor(list(counts)))          # [M]
    own = lambda values_: values_.gather(-1, owner.expand(*values_.shape[:-1]).unsqueeze(-1)).squeeze(-1)  # noqa: E731
    own_density = own(pdf * counts_vector)
    terms = torch.where(own_density > 0, own(values) * f / torch.where(own_density > 0, own_density, 1.0), 0.0)
    eq1 = terms.sum((-2, -1)) / pdf.shape[-3]
    value = estimate_spec(spec, f, pdf, counts)
    difference = float((eq1 - value).abs().max() / value.abs().max().clamp(min=1e-300))
    report.measured["weights"] = f"sum to 1 within {deviation:.1e}; Eq. 1 with them - the estimate: {difference:.1e}"
    if not spec.entry.estimates_alpha and not difference < 1e-7:
        report.failures.append(f"weights: Eq. 1 with the method's weights differs from its estimate (relative "
                               f"{difference:.3g})")


def _splits(total: int, multiple: int) -> list[list[int]]:
    """Block sizes (multiples of ``multiple``) covering ``total``: one block, unit blocks, uneven blocks."""
    units = total // multiple
    uneven, left, size = [], units, 1
    while left > 0:
        uneven.append(min(size, left) * multiple)
        left -= min(size, left)
        size += 1
    return [[total], [multiple] * units, uneven]


def _check_streaming(spec: Spec[WeightingMethod], f: Tensor, pdf: Tensor, counts: Sequence[int],
                     report: WeightingReport) -> None:
    channels = f[..., None] * torch.tensor([1.0, 0.5], dtype=f.dtype)                   # [R, K, M, 2]
    iterations = pdf.shape[-3]
    one_shot = estimate_spec(spec, channels, pdf, counts)
    multiple = iteration_multiple(spec, counts, iterations)
    context = WeightingContext(techniques=pdf.shape[-1], counts=tuple(counts), iterations=iterations, channels=2)
    worst = 0.0
    for split in _splits(iterations, multiple):
        combiner = spec.entry.combiner(spec, context)
        start = 0
        for size in split:
            combiner.update(channels[:, start:start + size], pdf[:, start:start + size])
            start += size
        streamed = combiner.result()
        if tuple(streamed.shape) != tuple(one_shot.shape):
            report.failures.append(f"streaming: result shape {tuple(streamed.shape)}, expected {tuple(one_shot.shape)}")
            return
        difference = float(((streamed - one_shot).abs() / one_shot.abs().clamp(min=1e-12)).max())
        worst = max(worst, difference)
        if not difference < 1e-9:
            report.failures.append(f"streaming: blocks {split} give a different estimate than one shot "
                                   f"(relative {difference:.3g})")
    report.measured["streaming"] = f"{len(_splits(iterations, multiple))} splits = one shot within {worst:.1e}"


# ------------------------------------------------------------------------------------------ the check
def _tested_iterations(spec: Spec[WeightingMethod], counts: Sequence[int], iterations: Sequence[int]) -> list[int]:
    chosen = []
    for wanted in iterations:
        multiple = iteration_multiple(spec, counts, None)
        value = max(wanted, spec.entry.min_iterations)
        chosen.append(-(-value // multiple) * multiple)
    return chosen


def check_weighting(method: Any, *, replicas: int = 4000, iterations: Sequence[int] = (4, 32), seed: int = 0,
                    z: float = 5.0, dtypes: Sequence[torch.dtype] = (torch.float64, torch.float32)) -> WeightingReport:
    """Run the weighting-method contract (module docstring) on ``method`` -- a spec (``{method: NAME,
    <options>}``, a bare name, or a :class:`~mislab.registry.Spec`) of a registered method.

    replicas: R; iterations: the two K (rounded up to the method's iteration multiple and minimum K);
    seed: of the samples; z: standard errors allowed by the statistical checks; dtypes: checked dtypes
    (float64 is the reference). Returns the report; raises AssertionError (the report's text) if any
    check fails.
    """
    spec = method if isinstance(method, Spec) else WEIGHTINGS.parse(method)   # a Spec: its entry need not be registered
    entry = spec.entry
    report = WeightingReport(entry.name, spec.dump() if _dumpable(spec) else {"method": entry.name})
    problem = contract_problem()
    counts, theory, integral = problem.counts, problem.theory, problem.theory.integral()
    small, large = _tested_iterations(spec, counts, iterations)
    generator = torch.Generator().manual_seed(seed)
    f, pdf = problem.draw(replicas, large, generator)
    matrix_pdf = problem.draw(replicas, large, generator)[1] if entry.independent_matrix else None
    exact = theory.exact_variance(spec)
    report.measured["theory"] = f"F = {integral:.6g}; variance ({exact[1]}) {exact[0]}"
    _check_option_errors(spec, f[:8, :large], pdf[:8, :large], counts, report)
    float64_means = {}
    for dtype in dtypes:
        name = str(dtype).replace("torch.", "")
        f_d, pdf_d = f.to(dtype), pdf.to(dtype)
        variants = [("", None)] + ([(" with matrix_pdf", matrix_pdf)] if matrix_pdf is not None else [])
        for suffix, matrix in variants:
            label = f"{name}{suffix}"
            moments = []
            for k in (small, large):
                value = estimate_spec(spec, f_d[:, :k], pdf_d[:, :k], counts,
                                      matrix_pdf=None if matrix is None else matrix[:, :k].to(dtype))
                if value.dtype != dtype or tuple(value.shape) != (replicas,):
                    report.failures.append(f"{label}: result {tuple(value.shape)} {value.dtype}, expected "
                                           f"({replicas},) {dtype}")
                moments.append(_Moments.of(value, integral, k))
            _check_statistics(entry, label, moments[0], moments[1], z, exact, report)
            if dtype == torch.float64:
                float64_means[suffix] = moments[1]
            elif suffix in float64_means:
                reference = float64_means[suffix]
                if abs(moments[1].mean_error - reference.mean_error) > z * reference.standard_error:
                    report.failures.append(f"{label}: mean differs from float64's by more than {z} standard errors")
    if has_weights(spec):
        _check_weights(spec, f[:200, :small], pdf[:200, :small], counts, report)
    _check_streaming(spec, f[:200, :large], pdf[:200, :large], counts, report)
    if report.failures:
        raise AssertionError(str(report))
    return report


def _dumpable(spec: Spec[Any]) -> bool:
    try:
        spec.dump()
    except Exception:  # noqa: BLE001 - a Python-only option (a tensor): reported by name only
        return False
    return True


def weighting_examples(registry: Registry[WeightingMethod] = WEIGHTINGS) -> list[tuple[str, dict[str, Any]]]:
    """``(label, spec)`` for every example of every registered weighting method."""
    examples = []
    for entry in registry:
        for example in entry.examples:
            spec = {registry.key: entry.name, **dict(example)}
            inner = ",".join(f"{key}={value}" for key, value in example.items())
            examples.append((entry.name + (f"({inner})" if inner else ""), spec))
    return examples

