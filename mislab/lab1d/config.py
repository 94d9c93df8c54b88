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
    methods:                         # estimators to run (mislab.estimators.estimate names)
      - {method: balance}
      - {method: power, options: {beta: 2}}
      - {method: optimal}            # lab-only: control variate with the EXACT alpha (known optimum)
      - {method: direct}
      - {method: direct-uncorrelated}   # the lab draws the independent sample set (matrix_pdf)
    iterations: [1, 4, 16]           # K values (an int is one K)
    replicas: 1000                   # independent estimates per K, all in one batch
    seed: 0
    dtype: float64                   # or float32
    charts: true
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, Union

from pydantic import (BaseModel, ConfigDict, Field, StrictBool, ValidationError, ValidationInfo, field_validator,
                      model_validator)

from mislab.config import ConfigError, validation_error
from mislab.plugins import PluginsKey

__all__ = ["LabConfig", "parse_config", "ESTIMATOR_METHODS", "LAB_METHODS"]

# names understood by mislab.estimators.estimate
ESTIMATOR_METHODS = ("balance", "power", "maximum", "cutoff", "technique", "control-variate", "direct",
                     "progressive", "direct-uncorrelated", "progressive-uncorrelated", "fan2006")
# extra lab-level names
LAB_METHODS = ("optimal",)


class _Strict(BaseModel):
    # NaN / inf numbers are rejected everywhere (the key is named), not found later as a NaN integrand
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class GaussianTerm(_Strict):
    type: Literal["gaussian"]
    loc: float
    scale: float = Field(gt=0)
    amplitude: float = 1.0


class PolynomialTerm(_Strict):
    type: Literal["polynomial"]
    coefficients: list[float] = Field(min_length=1)


class StepTerm(_Strict):
    type: Literal["step"]
    low: float
    high: float
    value: float

    @model_validator(mode="after")
    def _ordered(self):
        if not self.high > self.low:
            raise ValueError(f"high: must be greater than low = {self.low}, got {self.high}")
        return self


class DensityTerm(_Strict):
    type: Literal["density"]
    technique: dict[str, Any]
    amplitude: float = 1.0


Term = Annotated[Union[GaussianTerm, PolynomialTerm, StepTerm, DensityTerm], Field(discriminator="type")]


class Integrand(_Strict):
    terms: list[Term] = Field(min_length=1)
    integral: float | None = None


class Quadrature(_Strict):
    order: int = Field(24, ge=2, le=200)
    panels: int = Field(16, ge=1, le=10_000)


class Problem(_Strict):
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


class Method(_Strict):
    method: str
    label: str | None = None
    options: dict[str, Any] = {}

    @field_validator("method")
    @classmethod
    def _known(cls, value):
        if value not in ESTIMATOR_METHODS + LAB_METHODS:
            raise ValueError(f"unknown method {value!r}; expected one of {ESTIMATOR_METHODS + LAB_METHODS}")
        return value

    @property
    def name(self) -> str:
        if self.label:
            return self.label
        if not self.options:
            return self.method
        return self.method + "(" + ",".join(f"{k}={v}" for k, v in sorted(self.options.items())) + ")"


class LabConfig(PluginsKey, _Strict):
    name: str = "lab1d"
    description: str = ""
    problem: Problem
    methods: list[Method] = Field(min_length=1)
    iterations: list[int] | int = 1
    replicas: int = Field(1000, ge=2, le=10_000_000)
    seed: int = 0
    dtype: Literal["float32", "float64"] = "float64"
    charts: StrictBool = True
    max_batch_elements: int = Field(1 << 23, ge=1 << 10)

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
    return config


def _check_method_options(config: LabConfig, source: str) -> None:
    """Dry-run every method with its options at every K on a tiny synthetic input (2 replicas,
    all pdfs 1), so that a bad option (``update_step: 0``, a fan2006 ``batch_size`` that does not
    divide K * M, an ``alpha`` of the wrong length, an unknown option) is a ConfigError naming
    ``methods.<i>.options`` before any work is done, not a ValueError in the middle of the run."""
    import torch

    from mislab.lab1d.run import _call_estimator

    counts = list(config.problem.counts)
    samples, size = sum(counts), len(counts)
    alpha = torch.zeros(size, dtype=torch.float64)
    for index, method in enumerate(config.methods):
        for iterations in config.iterations:
            pdf = torch.ones(2, iterations, samples, size, dtype=torch.float64)
            f = torch.ones(2, iterations, samples, dtype=torch.float64)
            try:
                _call_estimator(method, f, pdf, counts, alpha, pdf)
            except (ValueError, TypeError) as error:
                raise ConfigError(f"{source}: key 'methods.{index}.options' (method {method.method!r}, "
                                  f"K = {iterations}): {error}") from error
