"""The weighting-method registry: what a weighting method is, and ``WEIGHTINGS``, every method by name.

A weighting method (a way to combine the samples of N techniques into one estimate) is ONE
declaration beside its code -- :mod:`mislab.estimators.heuristics` (balance, power, maximum, cutoff,
technique), :mod:`mislab.estimators.optimal` (control-variate, direct, direct-uncorrelated),
:mod:`mislab.estimators.progressive` (progressive, progressive-uncorrelated),
:mod:`mislab.estimators.fan` (fan2006) -- a :class:`WeightingMethod` with

* ``name``, ``options`` (an :class:`~mislab.registry.Options` model: defaults, constraints, one
  ``Field(description=...)`` per option; the solver options are the shared :class:`SolverOptions`),
  ``summary`` (one line) and ``examples`` (option sets the contract tests instantiate, on the
  contract problem of :mod:`mislab.testing.weighting`: N = 3 techniques, counts (1, 2, 1));
* the callables every layer needs: ``estimate`` (the one-shot estimate), ``weights`` (per-sample
  heuristic weights) or ``alpha`` (the alpha of Eq. 13's optimal weights) when the method has
  per-sample weights, ``combiner`` (a streaming combiner, memory bounded per problem independent of
  K), ``check`` (options against the problem: technique index < N, fan2006 batches dividing K, ...),
  ``exact_weights`` / ``asymptotic_variance`` (for :mod:`mislab.theory`);
* flags: ``optimal`` (Eq. 13 / 16 form), ``unbiased``, ``consistent``, ``estimates_alpha`` (alpha
  from the samples), ``independent_matrix`` (``<A>`` from an independent sample set, Sec. 7.4),
  ``min_iterations``, ``iteration_multiple``.

Everything else is generated from the registry: :func:`mislab.estimators.estimate` and
:func:`~mislab.estimators.weights` dispatch through it, the 1-D lab, rendering and design schemas
validate ``{method: NAME, <its options>}`` with it, the combiners, weight maps and theory strategies
come from the entries, and ``mislab list methods`` prints them. A plugin registers its own entry
the same way (``WEIGHTINGS.register(WeightingMethod(...))``) and checks it with
:func:`mislab.testing.weighting.check_weighting`.

Conventions of the callables (shapes as in :mod:`mislab.estimators`): the sample arrays always carry
a channel dim: ``f [*batch, K, M, C]``, ``pdf [*batch, K, M, N]``; results are ``[*batch, C]``; the
options argument is a validated instance of the entry's options model.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from numbers import Real as _RealNumber
from typing import TYPE_CHECKING, Annotated, Any, Literal, Protocol

import torch
from pydantic import BeforeValidator, Field, ValidationError
from torch import Tensor

from mislab.config import ConfigError, key_path
from mislab.registry import Entry, Options, Registry, Spec

from .pooled import power_of_two_scale, zero_undrawable
from .validate import check_estimator_dtype, check_pdf, check_sample_arrays

if TYPE_CHECKING:  # typing only: mislab.theory imports this module
    from mislab.theory import IntervalProblem

__all__ = [
    "Real", "Index", "AlphaValue", "SolverChoice", "SolverOptions", "NoOptions",
    "Samples", "WeightingContext", "StreamingCombiner", "WeightingMethod", "WEIGHTINGS", "Weighting",
    "BlockMeanCombiner", "block_mean_combiner",
    "parse_weighting", "options_error", "check_spec", "spec_problem", "config_check", "iteration_multiple",
    "estimate_spec", "checked_values", "overflow_safe", "has_weights", "channel_alpha",
]


# ------------------------------------------------------------------------------------ option types
def _real_number(value: Any) -> Any:
    """A real number (not a bool, not a string) as a Python float (ValueError otherwise)."""
    if isinstance(value, _RealNumber) and not isinstance(value, bool):
        return float(value)
    raise ValueError(f"expected a real number, got {value!r}")


def _integer(value: Any) -> Any:
    """An integer-like object (``__index__``: numpy ints, 0-d integer tensors; not a bool) as an int."""
    if not isinstance(value, (bool, float)) and hasattr(value, "__index__"):
        return int(value)
    raise ValueError(f"expected an integer, got {value!r}")


Real = Annotated[float, BeforeValidator(_real_number)]
"""Option type: a finite real number (ints accepted; strings and booleans are errors)."""

Index = Annotated[int, BeforeValidator(_integer)]
"""Option type: an integer (numpy / 0-d tensor integers accepted; floats, strings, booleans are errors)."""


def _alpha_value(value: Any) -> Any:
    """A given alpha: ``"exact"``, a tensor / array, or (nested) lists of finite real numbers."""
    if isinstance(value, str):
        if value != "exact":
            raise ValueError(f"expected 'exact' (the exact alpha, 1-D lab), a list of N numbers, N x C numbers "
                             f"or a tensor, got {value!r}")
        return value
    if isinstance(value, Tensor):
        return value
    if isinstance(value, (list, tuple)) or hasattr(value, "__array__"):
        try:
            array = torch.as_tensor(value, dtype=torch.float64)
        except (TypeError, ValueError, RuntimeError) as error:
            raise ValueError(f"expected numbers (N, or N x C), got {value!r}") from error
        if array.dim() == 0 or array.numel() == 0:
            raise ValueError(f"expected a non-empty list of N numbers (or N x C), got {value!r}")
        if not bool(torch.isfinite(array).all()):
            raise ValueError("contains NaN or Inf")
        return value if isinstance(value, (list, tuple)) else array
    raise ValueError(f"expected 'exact', a list of N numbers, N x C numbers or a tensor, got {type(value).__name__}")


AlphaValue = Annotated[Any, BeforeValidator(_alpha_value)]
"""Option type of a given alpha (control variate): ``exact`` (1-D lab: the exact solution of Eq. 12),
N numbers (one per technique, every channel), N x C numbers, or (Python) a tensor ``[*batch, N]`` /
``[*batch, N, C]``."""


class NoOptions(Options):
    """A method without options."""


class SolverChoice(Options):
    """The solve of Eq. 12 (:func:`mislab.estimators.solve_alpha`): which solver and its pivot cutoff."""

    solver: Literal["ldl", "pinv"] = Field("ldl", description="solve of Eq. 12: pivot-dropping LDL^T ('ldl') or "
                                                              "minimum-norm eigh pseudo-inverse ('pinv')")
    rcond: Annotated[Real, Field(ge=0)] | None = Field(None, description="relative pivot / eigenvalue cutoff; null: "
                                                                          "1000 eps of the dtype")


class SolverOptions(SolverChoice):
    """:class:`SolverChoice` plus the solve's ridge (shared by the optimal estimators)."""

    regularization: Real = Field(0.0, ge=0, description="ridge lambda: solve (A + lambda mean(diag A) I) alpha = b")

    def solver_options(self) -> dict[str, Any]:
        """Keyword arguments of :func:`mislab.estimators.solve_alpha`."""
        return {"method": self.solver, "rcond": self.rcond, "regularization": self.regularization}


# ------------------------------------------------------------------------------------ data
@dataclasses.dataclass(frozen=True)
class Samples:
    """The validated samples of one estimate (what an entry's ``estimate`` and ``alpha`` receive).

    f: ``[*batch, K, M, C]`` (channel dim always present; undrawable samples already set to 0 when
    ``validate``); pdf: ``[*batch, K, M, N]``; counts: ``n_1..n_N``; has_channels: whether the caller's
    f had a channel dim; validate: the caller asked for value checks; matrix_pdf: ``[*batch, K2, M, N]``
    an independent sample set for ``<A>`` (uncorrelated variants; None: split the iterations);
    exact_alpha: ``[*batch, N]`` or ``[N]`` the exact alpha of :mod:`mislab.theory` (1-D lab; None
    elsewhere); f_scale: ``[*batch]`` power of two ``f`` was divided by (overflow-safe recomputation):
    f-proportional options (a given alpha) must be divided by it too; None: 1. values_checked: False when
    ``validate`` and the method checks the values itself (``WeightingMethod.checks_values``): f may then
    still be non-zero at undrawable samples (:func:`checked_values` gives the checked samples).
    """

    f: Tensor
    pdf: Tensor
    counts: tuple[int, ...]
    has_channels: bool = True
    validate: bool = True
    matrix_pdf: Tensor | None = None
    exact_alpha: Tensor | None = None
    f_scale: Tensor | None = None
    values_checked: bool = True

    @property
    def batch(self) -> tuple[int, ...]:
        return tuple(self.pdf.shape[:-3])

    @property
    def iterations(self) -> int:
        return self.pdf.shape[-3]

    @property
    def techniques(self) -> int:
        return self.pdf.shape[-1]

    @property
    def channels(self) -> int:
        return self.f.shape[-1]


@dataclasses.dataclass(frozen=True)
class WeightingContext:
    """What a method's options are checked against before any work.

    techniques: N; counts: ``n_1..n_N`` (None: unknown); iterations: K (None: unknown, e.g. a stream
    of unknown length); channels: C (None: unknown); matrix_set: an independent sample set for
    ``<A>`` is given (``matrix_pdf``; the 1-D lab draws one) -- without it the uncorrelated variants
    split the iterations; exact_alpha: the exact alpha of :mod:`mislab.theory` is known (1-D lab);
    batch: the problems' batch shape of a Python call (None: a config, whose values apply to every
    problem).
    """

    techniques: int
    counts: tuple[int, ...] | None = None
    iterations: int | None = None
    channels: int | None = None
    matrix_set: bool = False
    exact_alpha: bool = False
    batch: tuple[int, ...] | None = None


class StreamingCombiner(Protocol):
    """Streams blocks of iterations into one method's estimate; memory per problem independent of K.

    ``update(f [*batch, k, M, C], pdf [*batch, k, M, N])``: the next k iterations (consecutive blocks
    are consecutive iterations; k a multiple of the entry's ``iteration_multiple``). ``result()`` ->
    ``[*batch, C]`` after the last block. ``alpha()`` -> ``[*batch, N, C]``: the alpha this method's
    optimal weights use (Direct: solved from the stream, after ``result()``; control variate: the given
    one), or None (heuristics, methods whose alpha changes over the iterations)."""

    def update(self, f: Tensor, pdf: Tensor) -> None: ...

    def result(self) -> Tensor: ...

    def alpha(self) -> Tensor | None: ...


EstimateFunction = Callable[[Any, Samples], Tensor]
WeightsFunction = Callable[[Any, Tensor, tuple[int, ...]], Tensor]
AlphaFunction = Callable[[Any, Samples], Tensor]
CombinerFactory = Callable[[Spec[Any], WeightingContext], StreamingCombiner]
CheckFunction = Callable[[Any, WeightingContext], None]
ExactWeightsFunction = Callable[[Any, Tensor, Tensor, Tensor], Tensor]
VarianceFunction = Callable[[Any, "IntervalProblem"], float]


@dataclasses.dataclass(frozen=True, kw_only=True)
class WeightingMethod(Entry):
    """A registered weighting method (module docstring).

    estimate(options, samples) -> ``[*batch, C]``: the estimate (mean over the K iterations).
    weights(options, pdf [*, K, M, N], counts) -> ``[*, K, M, N]``: per-sample weights of a heuristic
        (they depend on the pdfs only; work on any leading shape); None otherwise.
    alpha(options, samples) -> ``[*batch, N, C]``: the alpha of the optimal weights Eq. 13 (Direct:
        solved from the samples; control variate: the given one); None when the method has no such
        fixed alpha (Progressive: it changes over the iterations).
    combiner(spec, context) -> :class:`StreamingCombiner` for the validated ``spec`` of this method;
        context.iterations is the stream's total K when known.
    check(options, context): raise ``ValueError("<option>: <message>")`` when the options do not fit
        the problem (called at config validation and by every estimate); None: nothing to check.
    exact_weights(options, f_values [Q], pdf_values [Q, N], counts [N] float64) -> ``w_i f`` ``[Q, N]``
        at the nodes of an exact quadrature rule (:mod:`mislab.theory`: the exact variance Eq. 7 of
        one iteration); None when the method has no fixed per-sample weights.
    exact_variance(options, problem) -> the exact one-iteration variance in closed form, preferred
        over Eq. 7 from ``exact_weights`` (control variate: ``int (f - g)^2 / sum n p - ...``); or None.
    asymptotic_variance(options, problem) -> V such that the MSE ~ V / K as K grows (consistent
        estimators without fixed weights); None: no such reference (fan2006 is not consistent).

    checks_values: ``estimate`` makes the value checks itself when ``samples.values_checked`` is False -- in
    its kernel's pass over the samples where it can (no pass of their own over memory: 3-7 ns per sample
    on veach-mis's outputs after a render, measured), else by :func:`checked_values` first -- with the same
    errors in the same order and the undrawable-sample convention (f counts as 0 where the own pdf is 0);
    the option checks against the problem then come before the value errors.

    optimal: Eq. 13 / Eq. 16 form (weight maps need its alpha); unbiased: E[estimate] = F for every
    K; consistent: the estimate converges to F as K grows; estimates_alpha: alpha comes from the
    samples (so the estimate has a ~1/K bias or an iteration-dependent alpha); independent_matrix:
    ``<A>`` from an independent sample set (``matrix_pdf``, else the even iterations, Sec. 7.4);
    min_iterations: smallest K without a matrix set; iteration_multiple(options, counts, K) -> blocks
    and K must be multiples of it (fan2006 batches; default 1); option_aliases: deprecated spellings of
    options that :func:`mislab.estimators.weights` still accepts with a DeprecationWarning (old name ->
    option).
    """

    estimate: EstimateFunction
    combiner: CombinerFactory
    weights: WeightsFunction | None = None
    alpha: AlphaFunction | None = None
    check: CheckFunction | None = None
    exact_weights: ExactWeightsFunction | None = None
    exact_variance: VarianceFunction | None = None
    asymptotic_variance: VarianceFunction | None = None
    checks_values: bool = False
    optimal: bool = False
    unbiased: bool = True
    consistent: bool = True
    estimates_alpha: bool = False
    independent_matrix: bool = False
    min_iterations: int = 1
    iteration_multiple: Callable[[Any, Sequence[int], int | None], int] | None = None
    option_aliases: Mapping[str, str] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("estimate", "combiner"):
            if not callable(getattr(self, name)):
                raise TypeError(f"entry.{name}: expected a callable, got {getattr(self, name)!r}")
        for name in ("weights", "alpha", "check", "exact_weights", "exact_variance", "asymptotic_variance",
                     "iteration_multiple"):
            value = getattr(self, name)
            if value is not None and not callable(value):
                raise TypeError(f"entry.{name}: expected a callable or None, got {value!r}")
        if self.weights is not None and self.optimal:
            raise ValueError(f"entry {self.name!r}: an optimal method has Eq. 13 weights: give alpha, not weights")
        if isinstance(self.min_iterations, bool) or not isinstance(self.min_iterations, int) or self.min_iterations < 1:
            raise ValueError(f"entry.min_iterations: expected an int >= 1, got {self.min_iterations!r}")


WEIGHTINGS: Registry[WeightingMethod] = Registry("weighting method", key="method", entry_type=WeightingMethod)
"""Every weighting method by name; the built-ins register when :mod:`mislab.estimators` is imported."""


# ------------------------------------------------------------------------------------ specs and checks
def options_error(error: ValidationError, method: str) -> ValueError:
    """A pydantic error of a method's options as one ValueError naming each option
    (``beta: Input should be greater than 0``; a missing required option says what it is)."""
    messages: dict[str, list[str]] = {}
    entry = WEIGHTINGS.entry(method) if method in WEIGHTINGS else None
    for item in error.errors():
        location = str(item["loc"][0]) if item.get("loc") else "options"   # options are flat: the first part
        message = str(item.get("msg", ""))
        if message.startswith("Value error, "):
            message = message[len("Value error, "):]
        if item.get("type") == "missing" and entry is not None and location in entry.options.model_fields:
            help_text = entry.options.model_fields[location].description
            message = f"method {method!r} needs option {location}" + (f" ({help_text})" if help_text else "")
        if message not in messages.setdefault(location, []):
            messages[location].append(message)
    return ValueError("; ".join(f"{location}: {', or '.join(texts)}" for location, texts in messages.items()))


def parse_weighting(method: Any, options: Mapping[str, Any] | None = None) -> Spec[WeightingMethod]:
    """``(method, options)`` of a Python call -> a validated Spec (ValueError naming the method or the
    option; the method's choices are listed)."""
    if isinstance(method, Spec):
        return method
    if not isinstance(method, str) or method not in WEIGHTINGS:
        raise ValueError(f"method: unknown method {method!r}; choose one of {list(WEIGHTINGS.names())}")
    try:
        return WEIGHTINGS.validate({"method": method, **(options or {})})
    except ValidationError as error:
        raise options_error(error, method) from None


class Weighting:
    """The field type of a weighting spec in a config schema, and a factory of validated specs.

    As a pydantic field (``weighting: Weighting``) it validates ``{method: NAME, <its options>}`` (or the
    bare name) with :data:`WEIGHTINGS` into a :class:`~mislab.registry.Spec` at validation time: an
    option the method does not have is an error at ``...weighting.<option>`` listing the valid ones.
    From Python, ``Weighting(method="power", beta=3)`` and ``Weighting.model_validate({...})`` return
    the validated Spec (``model_validate`` raises pydantic's ValidationError, the call a ConfigError).
    """

    def __new__(cls, value: Any = None, /, **options: Any) -> Spec[WeightingMethod]:  # type: ignore[misc]
        return WEIGHTINGS.parse(value if value is not None else options)

    @classmethod
    def model_validate(cls, value: Any) -> Spec[WeightingMethod]:
        return WEIGHTINGS.validate(value)

    @classmethod
    def __get_pydantic_core_schema__(cls, source: Any, handler: Any) -> Any:
        return handler.generate_schema(WEIGHTINGS.field())

    @classmethod
    def __get_pydantic_json_schema__(cls, schema: Any, handler: Any) -> dict[str, Any]:
        return WEIGHTINGS.json_schema()


def check_spec(spec: Spec[WeightingMethod], context: WeightingContext) -> None:
    """Check ``spec`` against ``context`` (ValueError ``"<option>: ..."``): the entry's own check, its
    minimum K without a matrix set and K a multiple of its iteration multiple."""
    entry = spec.entry
    if entry.check is not None:
        entry.check(spec.options, context)
    if context.iterations is not None and not context.matrix_set and context.iterations < entry.min_iterations:
        raise ValueError(f"iterations: method {entry.name!r} needs K >= {entry.min_iterations} without an "
                         f"independent sample set (even iterations -> <A>, odd -> <b>), got K = {context.iterations}")


def spec_problem(spec: Spec[WeightingMethod], context: WeightingContext, path: str) -> tuple[str, str] | None:
    """``(key path, message)`` when ``spec`` does not fit ``context`` (:func:`check_spec`), else None. The
    key is ``path.<option>`` when the check names one of the method's options, else ``path``."""
    try:
        check_spec(spec, context)
    except ValueError as error:
        message = str(error)
        option, separator, rest = message.partition(": ")
        if separator and option in spec.entry.options.model_fields:
            return key_path(path, option), rest
        return path, message
    return None


def config_check(spec: Spec[WeightingMethod], context: WeightingContext, path: str, what: str = "") -> None:
    """:func:`check_spec` for a config: ConfigError naming the key (:func:`spec_problem`; ``what`` is
    appended in brackets, e.g. ``K = 16``)."""
    problem = spec_problem(spec, context, path)
    if problem is not None:
        suffix = f" ({what})" if what else ""
        raise ConfigError(f"config: key '{problem[0]}': {problem[1]}{suffix}")


def iteration_multiple(spec: Spec[WeightingMethod], counts: Sequence[int], iterations: int | None = None) -> int:
    """Blocks of iterations streamed into ``spec``'s combiner (and K) must be multiples of this."""
    entry = spec.entry
    return 1 if entry.iteration_multiple is None else int(entry.iteration_multiple(spec.options, counts, iterations))


def has_weights(method: WeightingMethod | Spec[WeightingMethod]) -> bool:
    """Does the method (an entry or a spec) have per-sample weights (a heuristic's, or Eq. 13 with one
    fixed alpha)?"""
    entry = method.entry if isinstance(method, Spec) else method
    return entry.weights is not None or entry.alpha is not None


# ------------------------------------------------------------------------------------ the call path
def channel_alpha(alpha: Any, samples: Samples, name: str = "alpha") -> Tensor:
    """A given alpha as ``[*batch, N, C]``: ``[*batch, N]`` or ``[*batch, N, C]`` (those first), or
    ``[N]`` / ``[N, C]`` broadcast over the problems; dtype float32/float64 equal to pdf's (lists are
    converted); finite when ``samples.validate``. ``alpha == "exact"`` takes ``samples.exact_alpha``."""
    like = samples.pdf
    if isinstance(alpha, str):  # "exact": the options validator admits no other string
        if samples.exact_alpha is None:
            raise ValueError(f"{name}: 'exact' is the exact alpha of mislab.theory, known only to the 1-D lab; "
                             "pass the alpha values (N numbers, or a tensor [*batch, N])")
        alpha = samples.exact_alpha
    if not isinstance(alpha, Tensor):
        try:
            alpha = torch.as_tensor(alpha, dtype=like.dtype, device=like.device)
        except (TypeError, ValueError, RuntimeError) as error:
            raise ValueError(f"{name}: expected a tensor [*batch, N] or [*batch, N, C], "
                             f"got {type(alpha).__name__}") from error
    check_estimator_dtype(alpha, name)
    if alpha.dtype != like.dtype:
        raise ValueError(f"{name}: dtype {alpha.dtype} differs from pdf dtype {like.dtype}")
    batch, size, channels = samples.batch, samples.techniques, samples.channels
    shape = tuple(alpha.shape)
    if shape == batch + (size,):
        result = alpha[..., None].expand(*batch, size, channels)
    elif samples.has_channels and shape == batch + (size, channels):
        result = alpha
    elif shape == (size,):
        result = alpha[:, None].expand(*batch, size, channels)
    elif samples.has_channels and shape == (size, channels):
        result = alpha.expand(*batch, size, channels)
    else:
        expected = f"{batch + (size,)}" + (f" or {batch + (size, channels)}" if samples.has_channels else "")
        raise ValueError(f"{name}: shape {shape}, expected [*batch, N] = {expected} (or [N] for every problem)")
    if samples.validate and alpha.numel() and not bool(torch.isfinite(alpha.detach()).all()):
        raise ValueError(f"{name}: contains NaN or Inf")
    if samples.f_scale is not None:
        result = result / samples.f_scale[..., None, None]
    return result


def checked_values(samples: Samples) -> Samples:
    """``samples`` with their values checked (:func:`~mislab.estimators.validate.check_sample_arrays`' value
    checks: ValueError for NaN/Inf or a negative pdf) and f set to 0 at the undrawable samples: what a method
    with ``checks_values`` does where its kernel does not check as it reads. Checked samples are returned as
    they are."""
    if samples.values_checked:
        return samples
    f, _, _ = check_sample_arrays(samples.f, samples.pdf, samples.counts, check_values=True)
    return dataclasses.replace(samples, f=zero_undrawable(f, samples.pdf, samples.counts), values_checked=True)


def overflow_safe(compute: Callable[[Samples], Tensor], samples: Samples) -> Tensor:
    """``compute(samples) -> [*batch, C]``, recomputed with ``f`` divided by a per-problem power of two
    (``samples.f_scale``, which f-proportional options follow) where the first result is not finite:
    every estimator is linear in ``(f, alpha)``, so for finite input this only removes overflow in
    intermediate sums (``f`` near the dtype's maximum); the rescaling is exact. Ordinary inputs take
    the first result unchanged (one cheap check)."""
    result = compute(samples)
    finite = torch.isfinite(result.detach()).all(-1)  # [*batch]
    if bool(finite.all()):
        return result
    scale = power_of_two_scale(samples.f, 3)  # [*batch], 1 where max |f| < 2
    if bool((scale[~finite] == 1).all()):
        return result  # nothing to rescale (non-finite input with validate=False, or a true overflow)
    rescaled = compute(dataclasses.replace(samples, f=samples.f / scale[..., None, None, None], f_scale=scale))
    return torch.where(finite[..., None], result, rescaled * scale[..., None])


def _check_matrix_pdf(matrix_pdf: Tensor, pdf: Tensor, counts: tuple[int, ...], validate: bool) -> None:
    check_pdf(matrix_pdf, counts, check_values=validate, name="matrix_pdf")
    if matrix_pdf.dtype != pdf.dtype:
        raise ValueError(f"matrix_pdf: dtype {matrix_pdf.dtype} differs from pdf dtype {pdf.dtype}")
    if tuple(matrix_pdf.shape[:-3]) != tuple(pdf.shape[:-3]) or tuple(matrix_pdf.shape[-2:]) != tuple(pdf.shape[-2:]):
        raise ValueError(
            f"matrix_pdf: shape {tuple(matrix_pdf.shape)} must be [*batch, K2, M, N] with pdf's "
            f"*batch = {tuple(pdf.shape[:-3])} and M, N = {tuple(pdf.shape[-2:])}"
        )


def estimate_spec(spec: Spec[WeightingMethod], f: Tensor, pdf: Tensor, counts: Sequence[int], *,
                  validate: bool = True, matrix_pdf: Tensor | None = None,
                  exact_alpha: Tensor | None = None) -> Tensor:
    """The estimate of a validated spec (what :func:`mislab.estimators.estimate` does after parsing
    the method and its options): checks the arrays (values too when ``validate``), sets undrawable
    samples' f to 0 (when ``validate``), checks the options against the problem, and computes
    overflow-safely. ``f [*batch, K, M(, C)]``, ``pdf [*batch, K, M, N]`` -> ``[*batch(, C)]``.
    matrix_pdf: independent set for ``<A>`` (methods with ``independent_matrix`` only); exact_alpha:
    the exact alpha (``alpha: exact``, 1-D lab)."""
    entry = spec.entry
    if matrix_pdf is not None and not entry.independent_matrix:
        raise ValueError(f"matrix_pdf: unknown option of weighting method {entry.name!r} (only methods with an "
                         f"independent <A> set take it: {[e.name for e in WEIGHTINGS if e.independent_matrix]})")
    deferred = validate and entry.checks_values and matrix_pdf is None  # the method checks the values itself
    f_channels, has_channels, counts = check_sample_arrays(f, pdf, counts, check_values=validate and not deferred,
                                                           deferred_values=deferred)
    if matrix_pdf is not None:
        _check_matrix_pdf(matrix_pdf, pdf, counts, validate)
    check_spec(spec, WeightingContext(techniques=pdf.shape[-1], counts=counts, iterations=pdf.shape[-3],
                                      channels=f_channels.shape[-1], matrix_set=matrix_pdf is not None,
                                      exact_alpha=exact_alpha is not None, batch=tuple(pdf.shape[:-3])))
    if validate and not deferred:  # an undrawable sample (own technique's pdf 0) counts with f = 0 (package docstring)
        f_channels = zero_undrawable(f_channels, pdf, counts)
    samples = Samples(f_channels, pdf, counts, has_channels, validate, matrix_pdf, exact_alpha,
                      values_checked=not deferred)
    result = overflow_safe(lambda s: entry.estimate(spec.options, s), samples)
    return result if has_channels else result.squeeze(-1)


# ------------------------------------------------------------------------------------ generic combiner
class BlockMeanCombiner:
    """Streaming combiner of a method whose estimate over K iterations is the k-weighted mean of its
    estimates over blocks of k iterations (heuristics, a fixed-alpha control variate; fan2006 over
    whole batches): keeps one ``[*batch, C]`` sum per problem.

    spec: the method; counts: n_1..n_N; multiple: blocks must be multiples of this many iterations;
    alpha: what :meth:`alpha` returns (the given alpha of a control variate, ``[N]`` or ``[N, C]``
    numbers broadcast over the problems), or None."""

    def __init__(self, spec: Spec[WeightingMethod], counts: Sequence[int], multiple: int = 1, alpha: Any = None):
        self.spec = spec
        self.counts = tuple(counts)
        self.multiple = multiple
        self.given_alpha = alpha
        self._sum: Tensor | None = None
        self._iterations = 0
        self._like: Tensor | None = None

    def update(self, f: Tensor, pdf: Tensor) -> None:
        iterations = f.shape[-3]
        if iterations % self.multiple:
            raise ValueError(f"f: a block of {iterations} iterations is not a multiple of {self.multiple} "
                             f"(method {self.spec.name!r})")
        block = estimate_spec(self.spec, f, pdf, self.counts) * iterations
        self._sum = block if self._sum is None else self._sum + block
        self._iterations += iterations
        self._like = pdf

    def result(self) -> Tensor:
        if self._sum is None:
            raise ValueError("combiner: no samples were added (call update first)")
        return self._sum / self._iterations

    def alpha(self) -> Tensor | None:
        if self.given_alpha is None or self._like is None or self._sum is None:
            return None
        like = self._like
        samples = Samples(self._sum[..., None, None, :], like[..., :1, :, :], self.counts)  # shapes only
        return channel_alpha(self.given_alpha, samples)


def block_mean_combiner(spec: Spec[WeightingMethod], context: WeightingContext) -> BlockMeanCombiner:
    """A combiner factory: :class:`BlockMeanCombiner` (blocks of the method's iteration multiple)."""
    counts = context.counts if context.counts is not None else (1,) * context.techniques
    return BlockMeanCombiner(spec, counts, iteration_multiple(spec, counts, context.iterations))
