"""Schema of a 1-D lab config (validated by pydantic; errors name the key path).

A config has a top-level ``problem`` key (that is how ``mislab run`` routes it here)::

    name: sec4-row1                  # optional, for titles
    problem:
      domain: [0.0, 1.0]
      integrand:
        terms:                       # f(x) = sum of terms
          - {type: gaussian, loc: 0.5, scale: 0.06, amplitude: 1.0}
          - {type: polynomial, coefficients: [0.1, 0.0, 1.0]}     # 0.1 + x^2
          - {type: step, low: 0.2, high: 0.4, value: 0.5}
          - {type: density, amplitude: 0.3, technique: {type: uniform, low: 0, high: 1}}
        integral: 0.866              # optional: rescale f so that int_domain f = this
      techniques:                    # Mitsuba-style dicts, see mislab.techniques.oned.make_technique
        - {name: p1, type: truncated_normal, loc: 0.25, scale: 0.11, low: 0, high: 1}
      counts: [1, 1, 1]              # samples per technique per iteration
      quadrature: {order: 24, panels: 16}
    methods:                         # weighting methods, {method: NAME, <its options>} (mislab list methods)
      - {method: balance}
      - {method: power, beta: 2}
      - {method: control-variate, alpha: exact, label: optimal}   # the EXACT alpha of the theory (the optimum)
      - {method: direct}
      - {method: direct-uncorrelated}   # the lab draws the independent sample set (matrix_pdf)
    iterations: [1, 4, 16]           # K values (an int is one K)
    replicas: 1000                   # independent estimates per K, all in one batch
    seed: 0
    dtype: float64                   # or float32
    charts: true
    allocation:                      # optional: optimal sample allocation (mislab.allocation)
      total: 6                       # samples per iteration to allocate (default: sum of counts)
      costs: [1.0, 2.0, 1.0]         # per-technique cost of a sample; null: all 1; measured: timed
      minimum: 1                     # least count per technique after rounding (>= 1 in the lab)
      run: true                      # also run the methods with the optimal counts

A method is ``{method: NAME, <its options>}`` -- the one weighting form of every config kind -- plus an
optional ``label`` (its name in metrics.json and the charts; default: the method with the options as
written, ``power(beta=2)``). Options are validated by the method's entry in
:data:`mislab.estimators.registry.WEIGHTINGS` (an unknown option is an error naming
``methods[i].<option>`` and listing the valid ones) and checked against the problem at every K before
any work. Lab-specific: ``alpha: exact`` (control variate with the exact alpha of :mod:`mislab.theory`;
the old lab-only method ``optimal``), and the uncorrelated variants get an independent sample set for
``<A>`` drawn by the lab (``matrix_pdf``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Annotated, Any, Literal, Union

from pydantic import (Field, PlainSerializer, PlainValidator, StrictBool, ValidationError, ValidationInfo,
                      field_validator, model_validator)
from pydantic_core import InitErrorDetails, PydanticCustomError

from mislab.config import ConfigError, key_path, validation_error
from mislab.estimators.registry import WEIGHTINGS, WeightingContext, WeightingMethod, spec_problem
from mislab.plugins import PluginsKey
from mislab.registry import Options, Spec

__all__ = ["LabConfig", "LabMethod", "Allocation", "parse_config", "lab_context", "allocation_total"]

class GaussianTerm(Options):
    type: Literal["gaussian"]
    loc: float
    scale: float = Field(gt=0)
    amplitude: float = 1.0


class PolynomialTerm(Options):
    type: Literal["polynomial"]
    coefficients: list[float] = Field(min_length=1)


class StepTerm(Options):
    type: Literal["step"]
    low: float
    high: float
    value: float

    @model_validator(mode="after")
    def _ordered(self):
        if not self.high > self.low:
            raise ValueError(f"high: must be greater than low = {self.low}, got {self.high}")
        return self


class DensityTerm(Options):
    type: Literal["density"]
    technique: dict[str, Any]
    amplitude: float = 1.0


Term = Annotated[Union[GaussianTerm, PolynomialTerm, StepTerm, DensityTerm], Field(discriminator="type")]


class Integrand(Options):
    terms: list[Term] = Field(min_length=1)
    integral: float | None = None


class Quadrature(Options):
    order: int = Field(24, ge=2, le=200)
    panels: int = Field(16, ge=1, le=10_000)


class Problem(Options):
    domain: tuple[float, float]
    integrand: Integrand
    techniques: list[dict[str, Any]] = Field(min_length=1)
    counts: list[int]
    quadrature: Quadrature = Quadrature()

    @field_validator("domain")
    @classmethod
    def _domain(cls, value):
        if not value[1] > value[0]:
            raise ValueError("domain must be [low, high] with low < high")
        return value

    @field_validator("counts")
    @classmethod
    def _counts(cls, value, info: ValidationInfo):
        if any(n < 1 for n in value):
            raise ValueError("every sample count must be a positive integer")
        techniques = info.data.get("techniques")
        if techniques is not None and len(value) != len(techniques):
            raise ValueError(f"counts has {len(value)} entries but there are {len(techniques)} techniques")
        return value

    @field_validator("techniques")
    @classmethod
    def _technique_types(cls, value):
        for index, spec in enumerate(value):
            if not isinstance(spec.get("type"), str):
                raise ValueError(f"{index}.type: every technique needs a string 'type', got {spec!r}")
        return value


@dataclasses.dataclass(frozen=True)
class LabMethod:
    """One method of a 1-D lab run: its validated weighting spec, the options as written, a label.

    name: the label, else ``method(option=value,...)`` with the options as written (sorted), e.g.
    ``power(beta=2)`` -- the key of the method in metrics.json and the charts.
    """

    spec: Spec[WeightingMethod]
    written: Mapping[str, Any]
    label: str | None = None

    @property
    def method(self) -> str:
        return self.spec.name

    @property
    def options(self) -> dict[str, Any]:
        """The options as written in the config (JSON values)."""
        return dict(self.written)

    @property
    def name(self) -> str:
        if self.label:
            return self.label
        if not self.written:
            return self.method
        return self.method + "(" + ",".join(f"{k}={v}" for k, v in sorted(self.written.items())) + ")"

    def dump(self) -> dict[str, Any]:
        """The config form (round-trips: the same name, the same options)."""
        return {"method": self.method, **self.written, **({"label": self.label} if self.label is not None else {})}


def _error(location: tuple[Any, ...], kind: str, message: str, value: Any) -> ValidationError:
    # no context: pydantic leaves the message as it is (braces included)
    return ValidationError.from_exception_data("method", [InitErrorDetails(
        type=PydanticCustomError(kind, message), loc=location, input=value)])


def _lab_method(value: Any) -> LabMethod:
    """``{method: NAME, <its options>, label: ...}`` (or a bare name) -> :class:`LabMethod`; pydantic
    errors located at the option (``methods[2].beta``)."""
    if isinstance(value, LabMethod):
        return value
    if isinstance(value, str):
        value = {"method": value}
    if not isinstance(value, Mapping):
        raise _error((), "method_type", f"expected a mapping {{method: NAME, <its options>}}, got "
                                        f"{type(value).__name__}", value)
    value = dict(value)
    label = value.pop("label", None)
    if label is not None and not isinstance(label, str):
        raise _error(("label",), "label_type", f"expected a string, got {label!r}", label)
    if "options" in value and isinstance(value["options"], Mapping):
        raise _error(("options",), "old_form", "write the method's options next to method: {method: power, "
                                               "beta: 2} (the options: {...} form is gone)", value["options"])
    if value.get("method") == "optimal" and "optimal" not in WEIGHTINGS:
        raise _error(("method",), "old_name", "the lab's 'optimal' is now {method: control-variate, alpha: exact} "
                                              "(add label: optimal to keep its name)", "optimal")
    spec = WEIGHTINGS.validate(value)
    return LabMethod(spec, {key: item for key, item in value.items() if key != "method"}, label)


LabMethodField = Annotated[Any, PlainValidator(_lab_method), PlainSerializer(lambda method: method.dump())]
"""Field type of a :class:`LabMethod` (validated by :func:`_lab_method`, dumped in its config form)."""


def lab_context(config: "LabConfig", iterations: int) -> WeightingContext:
    """What a 1-D lab method is checked against at K = ``iterations``: the problem's techniques and
    counts, one channel, an independent sample set for ``<A>`` (the lab draws one) and the exact alpha."""
    counts = tuple(config.problem.counts)
    return WeightingContext(techniques=len(counts), counts=counts, iterations=iterations, channels=1,
                            matrix_set=True, exact_alpha=True)


class Allocation(Options):
    """``allocation:`` block: choose the counts n_i minimising V_opt x cost (:mod:`mislab.allocation`) and
    report them beside the configured counts (exact V_opt at uniform / optimal fractions, He and Owen's
    balance-heuristic optimum); ``run``: run the methods again with the rounded optimal counts."""

    total: int | None = Field(None, ge=1)
    costs: list[float] | Literal["measured"] | None = None
    minimum: int = Field(1, ge=1)
    run: StrictBool = True

    @field_validator("costs")
    @classmethod
    def _positive(cls, value):
        if isinstance(value, list) and any(not c > 0 for c in value):
            raise ValueError(f"every cost must be positive, got {value}")
        return value


class LabConfig(PluginsKey, Options):
    name: str = "lab1d"
    description: str = ""
    problem: Problem
    methods: list[LabMethodField] = Field(min_length=1)
    iterations: list[int] | int = 1
    replicas: int = Field(1000, ge=2, le=10_000_000)
    seed: int = 0
    dtype: Literal["float32", "float64"] = "float64"
    charts: StrictBool = True
    max_batch_elements: int = Field(1 << 23, ge=1 << 10)
    allocation: Allocation | None = None

    @field_validator("iterations")
    @classmethod
    def _iterations(cls, value):
        values = [value] if isinstance(value, int) else list(value)
        if not values or any(k < 1 for k in values):
            raise ValueError("iterations must be positive integers")
        return sorted(set(values))

    @model_validator(mode="after")
    def _unique_labels(self):
        names = [m.name for m in self.methods]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ValueError(f"methods: duplicate method labels {duplicates}; give each a distinct 'label'")
        return self


def parse_config(raw: dict[str, Any], source: str = "config") -> LabConfig:
    """Validate a raw dict into a :class:`LabConfig`; ConfigError naming the key path otherwise."""
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: the top level must be a mapping")
    try:
        config = LabConfig.model_validate(raw)
    except ValidationError as error:
        raise validation_error(error, source) from error
    _check_method_options(config, source)
    _check_allocation(config, source)
    return config


def allocation_total(config: LabConfig) -> int:
    """Samples per iteration the ``allocation`` block shares out (its ``total``, default sum of counts)."""
    block = config.allocation
    return sum(config.problem.counts) if block is None or block.total is None else block.total


def _check_allocation(config: LabConfig, source: str) -> None:
    """The ``allocation`` block against the problem (a cost per technique, room for the minimum counts)."""
    block = config.allocation
    if block is None:
        return
    n_techniques = len(config.problem.techniques)
    if isinstance(block.costs, list) and len(block.costs) != n_techniques:
        raise ConfigError(f"{source}: key 'allocation.costs': expected {n_techniques} costs (one per technique), "
                          f"got {len(block.costs)}")
    total = allocation_total(config)
    if total < block.minimum * n_techniques:
        raise ConfigError(f"{source}: key 'allocation.total': {total} samples cannot give each of the "
                          f"{n_techniques} techniques minimum = {block.minimum}")


def _check_method_options(config: LabConfig, source: str) -> None:
    """Check every method's options against the problem at every K (a technique ``index`` < N, a
    fan2006 ``batch_size`` dividing K * M, an ``alpha`` of N numbers, ...) with the method's registered
    check, so that a bad option is a ConfigError naming ``methods[i].<option>`` before any work."""
    for index, method in enumerate(config.methods):
        for iterations in config.iterations:
            problem = spec_problem(method.spec, lab_context(config, iterations), key_path("methods", index))
            if problem is not None:
                raise ConfigError(f"{source}: key '{problem[0]}': {problem[1]} (method {method.method!r}, "
                                  f"K = {iterations})")
