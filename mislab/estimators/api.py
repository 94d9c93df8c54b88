"""The public entry points :func:`estimate` and :func:`weights`: method names -> registry entries.

Both parse the method and its options with the weighting-method registry
(:data:`mislab.estimators.registry.WEIGHTINGS`: an option the method does not have, a missing or an
out-of-range one is a ValueError naming the option) and dispatch to the entry; nothing here knows a
method by name except the ``"optimal"`` alias of :func:`weights` (Eq. 13 with the Direct alpha).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor

from mislab.registry import Spec

from . import heuristics, optimal, progressive, fan  # noqa: F401,I001  (register the built-ins, in this order)
from . import blockwise  # noqa: F401,I001  (registers direct-block, beyond the paper)
from .pooled import zero_undrawable
from .registry import (WEIGHTINGS, Samples, WeightingContext, WeightingMethod, channel_alpha, estimate_spec,
                       has_weights, overflow_safe, parse_weighting)
from .validate import check_counts, check_pdf, check_sample_arrays

__all__ = ["estimate", "weights", "weights_spec", "average_weights", "contribution_shares", "METHODS",
           "WEIGHT_METHODS"]

WEIGHT_ALIASES = {"optimal": "direct"}
"""Names :func:`weights` accepts besides the methods with per-sample weights: ``optimal`` = Eq. 13 with
the given alpha, or the Direct alpha when none is given."""


def __getattr__(name: str) -> Any:
    """``METHODS`` / ``WEIGHT_METHODS``: the registered names now (plugins registered later included)."""
    if name == "METHODS":
        return WEIGHTINGS.names()
    if name == "WEIGHT_METHODS":
        return tuple(entry.name for entry in WEIGHTINGS if has_weights(entry)) + tuple(WEIGHT_ALIASES)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def estimate(method: str, f: Tensor, pdf: Tensor, counts: Sequence[int], **options: Any) -> Tensor:
    """Estimate the integral of ``f`` from MIS samples with the combination strategy ``method``.

    Args:
        method: a registered weighting method (``mislab list methods``): ``"balance"``, ``"power"``
            (``beta=2``), ``"maximum"``, ``"cutoff"`` (``alpha=0.1``), ``"technique"`` (``index``),
            ``"control-variate"`` (``alpha``), ``"direct"``, ``"progressive"`` (``update_step=1``),
            ``"direct-uncorrelated"``, ``"progressive-uncorrelated"`` (``update_step``), ``"fan2006"``
            (``skip``, ``batch_size``, ``regularization``). The optimal methods also take the solver
            options ``solver`` ("ldl"/"pinv"), ``rcond``, ``regularization`` (ridge).
        f: ``[*batch, K, M]`` or ``[*batch, K, M, C]``, integrand at every sample; K iterations.
        pdf: ``[*batch, K, M, N]``, every technique's pdf at every sample, all in one measure.
        counts: ``n_1..n_N`` samples per technique per iteration, ``sum(counts) == M``; within an
            iteration the samples are ordered technique by technique.
        validate: (keyword, default True) check f and pdf values for NaN/Inf/negative pdfs (and a given
            alpha for NaN/Inf), and count undrawable samples (own technique's pdf 0) with f = 0.
            ``validate=False`` trusts the input to be consistent and skips both.
        matrix_pdf: (keyword, the uncorrelated variants only) ``[*batch, K2, M, N]``, an independent
            sample set for ``<A>``; without it the even iterations give ``<A>``, the odd ones the rest.

    Returns:
        ``[*batch]`` or ``[*batch, C]``: the estimate of the integral (mean over the K iterations).

    Raises:
        ValueError naming the argument: bad shapes, counts, values, unknown method or option.
    """
    validate = bool(options.pop("validate", True))
    matrix_pdf = options.pop("matrix_pdf", None) if method in WEIGHTINGS and \
        WEIGHTINGS.entry(method).independent_matrix else None
    spec = parse_weighting(method, options)
    return estimate_spec(spec, f, pdf, counts, validate=validate, matrix_pdf=matrix_pdf)


def weights(
    method: str,
    pdf: Tensor,
    counts: Sequence[int],
    f: Tensor | None = None,
    alpha: Tensor | None = None,
    **options: Any,
) -> Tensor:
    """MIS weights ``w_i`` at every sample for every technique.

    Args:
        method: a method with per-sample weights: the heuristics ``"balance"``, ``"power"`` (``beta``),
            ``"maximum"``, ``"cutoff"`` (threshold ``alpha``, default 0.1; also given positionally as
            ``alpha=``; ``cutoff=`` is a deprecated alias), ``"technique"`` (``index``); or Eq. 13:
            ``"control-variate"`` (its option ``alpha``), ``"direct"`` / ``"optimal"`` (``alpha`` given,
            or -- when None -- estimated by the Direct estimator from the same samples). Eq. 13 needs ``f``.
        pdf: ``[*batch, K, M, N]``; counts: ``n_1..n_N``.
        f: ``[*batch, K, M]`` or ``[*batch, K, M, C]`` (only Eq. 13 uses it).
        alpha: ``[*batch, N]`` or ``[*batch, N, C]`` for Eq. 13 (``[N]``: every problem); for
            ``"cutoff"`` the threshold.

    Returns:
        ``[*batch, K, M, N]`` (``[*batch, K, M, N, C]`` for Eq. 13 with channels). Heuristic weights
        are in [0, 1]; optimal weights may be negative. Where ``f = 0`` the optimal weights are
        reported as the balance weights (Eq. 13 is undefined there); where all pdfs are 0 every
        weight is 0.
    """
    name = WEIGHT_ALIASES.get(method, method) if isinstance(method, str) else method
    with_weights = [entry.name for entry in WEIGHTINGS if has_weights(entry)] + list(WEIGHT_ALIASES)
    if not isinstance(name, str) or name not in WEIGHTINGS:
        raise ValueError(f"method: unknown method {method!r}; choose one of {with_weights}")
    entry = WEIGHTINGS.entry(name)
    if not has_weights(entry):
        raise ValueError(f"method: {name!r} has no per-sample weights (its alpha is not one fixed vector); choose "
                         f"one of {with_weights}")
    for alias, option in entry.option_aliases.items():
        if alias in options:
            warnings.warn(f"weights({name!r}, ..., {alias}=...) is deprecated: write {option}= (the option's name in "
                          f"estimate and in configs)", DeprecationWarning, stacklevel=2)
            if option in options or (option == "alpha" and alpha is not None):
                raise ValueError(f"{option}: given twice ({option}= and its deprecated alias {alias}=)")
            options[option] = options.pop(alias)
    if alpha is not None and "alpha" in entry.options.model_fields:  # the method's own option alpha
        if "alpha" in options:
            raise ValueError("alpha: given twice")
        options["alpha"], alpha = alpha, None
    validate = bool(options.pop("validate", True))
    spec = parse_weighting(name, options)
    return weights_spec(spec, pdf, counts, f=f, alpha=alpha, validate=validate)


def weights_spec(spec: Spec[WeightingMethod], pdf: Tensor, counts: Sequence[int], f: Tensor | None = None,
                 alpha: Tensor | None = None, *, validate: bool = True) -> Tensor:
    """Per-sample weights of a validated spec (:func:`weights` after parsing): heuristics
    ``[*batch, K, M, N]``; optimal methods Eq. 13 ``[*batch, K, M, N(, C)]`` with ``alpha``
    (``[*batch, N(, C)]``, or ``[N]`` for every problem) or, when None, the method's own alpha from
    the samples (Direct: solved; control variate: its option)."""
    entry = spec.entry
    check_pdf(pdf, counts, check_values=validate)
    counts = check_counts(counts, pdf.shape[-1])
    if entry.check is not None:
        entry.check(spec.options, WeightingContext(techniques=pdf.shape[-1], counts=counts,
                                                   iterations=pdf.shape[-3]))
    if entry.weights is not None:
        return entry.weights(spec.options, pdf, counts)
    if not has_weights(entry):
        raise ValueError(f"method: {entry.name!r} has no per-sample weights")
    if f is None:
        raise ValueError(f"f: method 'optimal' needs the integrand values f (Eq. 13 divides by f; method "
                         f"{entry.name!r})")
    f_channels, has_channels, counts = check_sample_arrays(f, pdf, counts, check_values=validate)
    if validate:
        f_channels = zero_undrawable(f_channels, pdf, counts)
    samples = Samples(f_channels, pdf, counts, has_channels, validate)
    if alpha is None:
        size, channels = samples.techniques, samples.channels
        # the method's alpha [*batch, N, C] (Direct: computed like estimate("direct"), rescaled where f overflows)
        alpha_channels = overflow_safe(lambda s: entry.alpha(spec.options, s).flatten(-2), samples)
        alpha_channels = alpha_channels.unflatten(-1, (size, channels))
    else:
        alpha_channels = channel_alpha(alpha, samples)
    result = optimal.optimal_weights(pdf, counts, f_channels, alpha_channels)
    return result if has_channels else result.squeeze(-1)


def average_weights(method: str, pdf: Tensor, counts: Sequence[int], f: Tensor | None = None,
                    alpha: Tensor | None = None, **options: Any) -> Tensor:
    """Per-problem mean over all K*M samples of each technique's weight: ``[*batch, N]`` (``[*batch, N, C]``
    for Eq. 13 with channels). The samples follow the mixture ``p_c``, so this estimates
    ``E_{p_c}[w_i]`` -- what the paper's false-colour insets show. Optimal weights can be huge where
    ``|f|`` is tiny; :func:`contribution_shares` is the robust alternative for them."""
    values = weights(method, pdf, counts, f=f, alpha=alpha, **options)
    if values.dim() == pdf.dim() + 1:
        return values.mean((-4, -3))
    return values.mean((-3, -2))


def contribution_shares(alpha: Tensor, *, channel_dim: bool = False) -> Tensor:
    """``alpha_i / sum_k alpha_k``: technique i's share of the integral under the optimal weights
    (``alpha_i = integral of f w_i^o``, Eq. 23). ``alpha [*batch, N]`` (or ``[*batch, N, C]`` with
    ``channel_dim=True``) -> same shape; 0 where ``sum(alpha) = 0``."""
    total = alpha.sum(-2 if channel_dim else -1, keepdim=True)
    return alpha * heuristics.safe_reciprocal(total.abs()) * torch.sign(total)
