"""The public entry points :func:`estimate` and :func:`weights` (method names -> implementations)."""

from __future__ import annotations

from collections.abc import Sequence
from numbers import Real
from typing import Any

import torch
from torch import Tensor

from . import heuristics, optimal
from .fan import default_batch_size, fan2006_estimate
from .solve import SOLVERS
from .pooled import power_of_two_scale, zero_undrawable
from .validate import check_counts, check_estimator_dtype, check_options, check_pdf, check_sample_arrays

SOLVER_OPTIONS = ("solver", "rcond", "regularization")
METHOD_OPTIONS: dict[str, tuple[str, ...]] = {
    "balance": (),
    "power": ("beta",),
    "maximum": (),
    "cutoff": ("alpha",),
    "technique": ("index",),
    "control-variate": ("alpha",),
    "direct": SOLVER_OPTIONS,
    "progressive": ("update_step",) + SOLVER_OPTIONS,
    "direct-uncorrelated": ("matrix_pdf",) + SOLVER_OPTIONS,
    "progressive-uncorrelated": ("matrix_pdf", "update_step") + SOLVER_OPTIONS,
    "fan2006": ("skip", "batch_size", "regularization", "solver", "rcond"),
}
METHODS = tuple(METHOD_OPTIONS)
WEIGHT_METHODS = ("balance", "power", "maximum", "cutoff", "technique", "optimal", "direct")


def _check_method(method: Any, known: Sequence[str]) -> str:
    if not isinstance(method, str) or method not in known:
        raise ValueError(f"method: unknown method {method!r}; choose one of {list(known)}")
    return method


def _real(name: str, value: Any, *, low: float | None = None, high: float | None = None, strict_low: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ValueError(f"{name}: expected a real number, got {value!r}")
    value = float(value)
    if value != value or value in (float("inf"), float("-inf")):
        raise ValueError(f"{name}: must be finite, got {value}")
    if low is not None and (value <= low if strict_low else value < low):
        raise ValueError(f"{name}: must be {'>' if strict_low else '>='} {low}, got {value}")
    if high is not None and value > high:
        raise ValueError(f"{name}: must be <= {high}, got {value}")
    return value


def _integer(name: str, value: Any, *, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not hasattr(value, "__index__"):
        raise ValueError(f"{name}: expected an int, got {value!r}")
    value = int(value)
    if value < low or (high is not None and value > high):
        raise ValueError(f"{name}: must be in [{low}, {high if high is not None else 'inf'}], got {value}")
    return value


def _solver_options(options: dict[str, Any], *, allow_regularization: bool = True) -> dict[str, Any]:
    result: dict[str, Any] = {}
    if "solver" in options:
        if options["solver"] not in SOLVERS:
            raise ValueError(f"solver: unknown solver {options['solver']!r}; choose one of {list(SOLVERS)}")
        result["method"] = options["solver"]
    if options.get("rcond") is not None:
        result["rcond"] = _real("rcond", options["rcond"], low=0.0)
    if allow_regularization and "regularization" in options:
        result["regularization"] = _real("regularization", options["regularization"], low=0.0)
    return result


def _channel_alpha(alpha: Any, batch: tuple[int, ...], size: int, channels: int, has_channels: bool, like: Tensor,
                   validate: bool = True) -> Tensor:
    """Check a user alpha ``[*batch, N]`` or ``[*batch, N, C]`` (dtype float32/float64 equal to pdf's,
    finite when ``validate``) and return ``[*batch, N, C]``."""
    if not isinstance(alpha, Tensor):
        try:
            alpha = torch.as_tensor(alpha, dtype=like.dtype, device=like.device)
        except (TypeError, ValueError, RuntimeError) as error:
            raise ValueError(f"alpha: expected a tensor [*batch, N] or [*batch, N, C], got {type(alpha).__name__}") from error
    check_estimator_dtype(alpha, "alpha")
    if alpha.dtype != like.dtype:
        raise ValueError(f"alpha: dtype {alpha.dtype} differs from pdf dtype {like.dtype}")
    shape = tuple(alpha.shape)
    if shape == batch + (size,):
        result = alpha[..., None].expand(*batch, size, channels)
    elif has_channels and shape == batch + (size, channels):
        result = alpha
    else:
        expected = f"{batch + (size,)}" + (f" or {batch + (size, channels)}" if has_channels else "")
        raise ValueError(f"alpha: shape {shape}, expected [*batch, N] = {expected}")
    if validate and alpha.numel() and not bool(torch.isfinite(alpha.detach()).all()):
        raise ValueError("alpha: contains NaN or Inf")
    return result


def estimate(method: str, f: Tensor, pdf: Tensor, counts: Sequence[int], **options: Any) -> Tensor:
    """Estimate the integral of ``f`` from MIS samples with the combination strategy ``method``.

    Args:
        method: one of ``"balance"``, ``"power"`` (``beta=2``), ``"maximum"``, ``"cutoff"`` (``alpha=0.1``),
            ``"technique"`` (``index``), ``"control-variate"`` (``alpha``), ``"direct"``,
            ``"progressive"`` (``update_step=1``), ``"direct-uncorrelated"``,
            ``"progressive-uncorrelated"`` (``matrix_pdf``, ``update_step``), ``"fan2006"``
            (``skip``, ``batch_size``, ``regularization``). Optimal methods also take the solver
            options ``solver`` ("ldl"/"pinv"), ``rcond``, ``regularization`` (ridge).
        f: ``[*batch, K, M]`` or ``[*batch, K, M, C]``, integrand at every sample; K iterations.
        pdf: ``[*batch, K, M, N]``, every technique's pdf at every sample, all in one measure.
        counts: ``n_1..n_N`` samples per technique per iteration, ``sum(counts) == M``; within an
            iteration the samples are ordered technique by technique.
        validate: (option, default True) check f and pdf values for NaN/Inf/negative pdfs (and a given
            alpha for NaN/Inf), and count undrawable samples (own technique's pdf 0) with f = 0.
            ``validate=False`` trusts the input to be consistent and skips both.

    Returns:
        ``[*batch]`` or ``[*batch, C]``: the estimate of the integral (mean over the K iterations).

    Raises:
        ValueError naming the argument: bad shapes, counts, values, unknown method or option.
    """
    method = _check_method(method, METHODS)
    validate = bool(options.pop("validate", True))
    check_options(method, options, METHOD_OPTIONS[method])
    f_channels, has_channels, counts = check_sample_arrays(f, pdf, counts, check_values=validate)
    if validate:  # an undrawable sample (own technique's pdf 0) counts with f = 0 (package docstring)
        f_channels = zero_undrawable(f_channels, pdf, counts)
    size = pdf.shape[-1]
    batch = tuple(pdf.shape[:-3])
    iterations = pdf.shape[-3]
    given_alpha: Tensor | None = None  # control-variate: scales with f
    if method == "balance":
        def compute(f_: Tensor, alpha_: Tensor | None) -> Tensor:
            return heuristics.balance_estimate(f_, pdf, counts)
    elif method == "power":
        beta = _real("beta", options.get("beta", 2.0), low=0.0, strict_low=True)

        def compute(f_: Tensor, alpha_: Tensor | None) -> Tensor:
            return heuristics.power_estimate(f_, pdf, counts, beta)
    elif method == "maximum":
        def compute(f_: Tensor, alpha_: Tensor | None) -> Tensor:
            return heuristics.maximum_estimate(f_, pdf, counts)
    elif method == "cutoff":
        threshold = _real("alpha", options.get("alpha", 0.1), low=0.0, high=1.0)

        def compute(f_: Tensor, alpha_: Tensor | None) -> Tensor:
            return heuristics.cutoff_estimate(f_, pdf, counts, threshold)
    elif method == "technique":
        if "index" not in options:
            raise ValueError("index: method 'technique' needs option index (which technique to use alone)")
        index = _integer("index", options["index"], low=0, high=size - 1)

        def compute(f_: Tensor, alpha_: Tensor | None) -> Tensor:
            return heuristics.single_technique_estimate(f_, pdf, counts, index)
    elif method == "control-variate":
        if "alpha" not in options:
            raise ValueError("alpha: method 'control-variate' needs option alpha ([*batch, N] or [*batch, N, C])")
        given_alpha = _channel_alpha(options["alpha"], batch, size, f_channels.shape[-1], has_channels, pdf, validate)

        def compute(f_: Tensor, alpha_: Tensor | None) -> Tensor:
            return optimal.control_variate_estimate(f_, pdf, counts, alpha_)
    elif method == "direct":
        solver = _solver_options(options)

        def compute(f_: Tensor, alpha_: Tensor | None) -> Tensor:
            return optimal.direct_estimate(f_, pdf, counts, **solver)
    elif method in ("progressive", "progressive-uncorrelated"):
        update_step = _integer("update_step", options.get("update_step", 1), low=1)
        solver = _solver_options(options)
        if method == "progressive":
            def compute(f_: Tensor, alpha_: Tensor | None) -> Tensor:
                return optimal.progressive_estimates(f_, pdf, counts, update_step=update_step, **solver).mean(-2)
        else:
            matrix_pdf, _, pdf_main = _uncorrelated_sets(options, f_channels, pdf, counts, validate)
            split = options.get("matrix_pdf") is None

            def compute(f_: Tensor, alpha_: Tensor | None) -> Tensor:
                f_main = f_[..., 1::2, :, :] if split else f_
                return optimal.progressive_uncorrelated_estimates(
                    f_main, pdf_main, counts, matrix_pdf, update_step=update_step, **solver
                ).mean(-2)
    elif method == "direct-uncorrelated":
        matrix_pdf, _, pdf_main = _uncorrelated_sets(options, f_channels, pdf, counts, validate)
        split = options.get("matrix_pdf") is None
        solver = _solver_options(options)

        def compute(f_: Tensor, alpha_: Tensor | None) -> Tensor:
            f_main = f_[..., 1::2, :, :] if split else f_
            return optimal.direct_uncorrelated_estimate(f_main, pdf_main, counts, matrix_pdf, **solver)
    elif method == "fan2006":
        skip = _integer("skip", options.get("skip", size - 1), low=0, high=size - 1)
        total = sum(counts)
        batch_size = options.get("batch_size")
        if batch_size is not None:
            batch_size = _integer("batch_size", batch_size, low=1)
            if batch_size % total:
                raise ValueError(f"batch_size: {batch_size} is not a multiple of M = sum(counts) = {total}")
        else:
            batch_size = default_batch_size(counts, iterations)
        if (iterations * total) % batch_size:
            raise ValueError(
                f"batch_size: {batch_size} samples per batch does not divide the K * M = {iterations * total} samples"
            )
        regularization = _real("regularization", options.get("regularization", 0.0), low=0.0)
        solver = _solver_options(options, allow_regularization=False)

        def compute(f_: Tensor, alpha_: Tensor | None) -> Tensor:
            return fan2006_estimate(f_, pdf, counts, skip=skip, batch_size=batch_size,
                                    regularization=regularization, **solver)
    else:  # pragma: no cover - METHODS and the branches agree
        raise AssertionError(method)
    result = _overflow_safe(compute, f_channels, given_alpha)
    return result if has_channels else result.squeeze(-1)


def _overflow_safe(compute: Any, f: Tensor, alpha: Tensor | None) -> Tensor:
    """``compute(f, alpha) -> [*batch, C]``, recomputed with ``f`` (and ``alpha``) divided by a per-problem power
    of two where the first result is not finite: every estimator is linear in ``(f, alpha)``, so for
    finite input this only removes overflow in intermediate sums (``f`` near the dtype's maximum); the
    rescaling is exact. Ordinary inputs take the first result unchanged (one cheap check)."""
    result = compute(f, alpha)
    finite = torch.isfinite(result.detach()).all(-1)  # [*batch]
    if bool(finite.all()):
        return result
    scale = power_of_two_scale(f, 3)  # [*batch], 1 where max |f| < 2
    if bool((scale[~finite] == 1).all()):
        return result  # nothing to rescale (non-finite input with validate=False, or a true overflow)
    scaled_alpha = None if alpha is None else alpha / scale[..., None, None]
    rescaled = compute(f / scale[..., None, None, None], scaled_alpha) * scale[..., None]
    return torch.where(finite[..., None], result, rescaled)


def _uncorrelated_sets(
    options: dict[str, Any], f: Tensor, pdf: Tensor, counts: tuple[int, ...], validate: bool
) -> tuple[Tensor, Tensor, Tensor]:
    """``(matrix_pdf, f, pdf)`` for the uncorrelated variants: the given ``matrix_pdf`` or the even/odd split."""
    matrix_pdf = options.get("matrix_pdf")
    if matrix_pdf is None:
        return optimal.split_iterations(f, pdf)
    check_pdf(matrix_pdf, counts, check_values=validate, name="matrix_pdf")
    if matrix_pdf.dtype != pdf.dtype:
        raise ValueError(f"matrix_pdf: dtype {matrix_pdf.dtype} differs from pdf dtype {pdf.dtype}")
    if tuple(matrix_pdf.shape[:-3]) != tuple(pdf.shape[:-3]) or tuple(matrix_pdf.shape[-2:]) != tuple(pdf.shape[-2:]):
        raise ValueError(
            f"matrix_pdf: shape {tuple(matrix_pdf.shape)} must be [*batch, K2, M, N] with pdf's "
            f"*batch = {tuple(pdf.shape[:-3])} and M, N = {tuple(pdf.shape[-2:])}"
        )
    return matrix_pdf, f, pdf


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
        method: ``"balance"``, ``"power"`` (``beta``), ``"maximum"``, ``"cutoff"`` (threshold as
            ``cutoff=`` or ``alpha=``, default 0.1), ``"technique"`` (``index``), ``"optimal"`` (Eq. 13;
            needs ``f``; ``alpha`` given, or -- when None -- estimated by the Direct estimator from
            the same samples; ``"direct"`` is an alias).
        pdf: ``[*batch, K, M, N]``; counts: ``n_1..n_N``.
        f: ``[*batch, K, M]`` or ``[*batch, K, M, C]`` (only "optimal" uses it).
        alpha: ``[*batch, N]`` or ``[*batch, N, C]`` for "optimal".

    Returns:
        ``[*batch, K, M, N]`` (``[*batch, K, M, N, C]`` for "optimal" with channels). Heuristic weights
        are in [0, 1]; optimal weights may be negative. Where ``f = 0`` the optimal weights are
        reported as the balance weights (Eq. 13 is undefined there); where all pdfs are 0 every
        weight is 0.
    """
    method = _check_method(method, WEIGHT_METHODS)
    if method == "direct":
        method = "optimal"
    if method == "cutoff" and alpha is not None:  # weights("cutoff", pdf, counts, alpha=0.1) also works
        if "cutoff" in options:
            raise ValueError("alpha: give the cutoff threshold once (alpha= or cutoff=)")
        options["cutoff"] = alpha
        alpha = None
    validate = bool(options.pop("validate", True))
    allowed = {"balance": (), "power": ("beta",), "maximum": (), "cutoff": ("cutoff",), "technique": ("index",),
               "optimal": SOLVER_OPTIONS}[method]
    check_options(method, options, allowed)
    check_pdf(pdf, counts, check_values=validate)
    counts = check_counts(counts, pdf.shape[-1])
    if method == "balance":
        return heuristics.balance_weights(pdf, counts)
    if method == "power":
        return heuristics.power_weights(pdf, counts, _real("beta", options.get("beta", 2.0), low=0.0, strict_low=True))
    if method == "maximum":
        return heuristics.maximum_weights(pdf, counts)
    if method == "cutoff":
        return heuristics.cutoff_weights(pdf, counts, _real("cutoff", options.get("cutoff", 0.1), low=0.0, high=1.0))
    if method == "technique":
        if "index" not in options:
            raise ValueError("index: method 'technique' needs option index")
        return heuristics.single_technique_weights(pdf, counts, _integer("index", options["index"], low=0, high=pdf.shape[-1] - 1))
    if f is None:
        raise ValueError("f: method 'optimal' needs the integrand values f")
    f_channels, has_channels, counts = check_sample_arrays(f, pdf, counts, check_values=validate)
    if validate:
        f_channels = zero_undrawable(f_channels, pdf, counts)
    batch = tuple(pdf.shape[:-3])
    if alpha is None:
        solver = _solver_options(options)
        # the Direct alpha [*batch, N, C], computed like estimate("direct") (rescaled where f overflows)
        alpha_channels = _overflow_safe(
            lambda f_, _: optimal.direct_estimate(f_, pdf, counts, return_alpha=True, **solver)[1].flatten(-2),
            f_channels, None,
        ).unflatten(-1, (pdf.shape[-1], f_channels.shape[-1]))
    else:
        alpha_channels = _channel_alpha(alpha, batch, pdf.shape[-1], f_channels.shape[-1], has_channels, pdf, validate)
    result = optimal.optimal_weights(pdf, counts, f_channels, alpha_channels)
    return result if has_channels else result.squeeze(-1)


def average_weights(method: str, pdf: Tensor, counts: Sequence[int], f: Tensor | None = None,
                    alpha: Tensor | None = None, **options: Any) -> Tensor:
    """Per-problem mean over all K*M samples of each technique's weight: ``[*batch, N]`` (``[*batch, N, C]``
    for "optimal" with channels). The samples follow the mixture ``p_c``, so this estimates
    ``E_{p_c}[w_i]`` -- what the paper's false-colour insets show. Optimal weights can be huge where
    ``|f|`` is tiny; :func:`contribution_shares` is the robust alternative for them."""
    values = weights(method, pdf, counts, f=f, alpha=alpha, **options)
    if method == "optimal" and f is not None and f.dim() == pdf.dim():
        return values.mean((-4, -3))
    return values.mean((-3, -2))


def contribution_shares(alpha: Tensor, *, channel_dim: bool = False) -> Tensor:
    """``alpha_i / sum_k alpha_k``: technique i's share of the integral under the optimal weights
    (``alpha_i = integral of f w_i^o``, Eq. 23). ``alpha [*batch, N]`` (or ``[*batch, N, C]`` with
    ``channel_dim=True``) -> same shape; 0 where ``sum(alpha) = 0``."""
    total = alpha.sum(-2 if channel_dim else -1, keepdim=True)
    return alpha * heuristics.safe_reciprocal(total.abs()) * torch.sign(total)

