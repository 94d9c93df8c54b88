"""Input validation for the estimators (cheap: shape checks plus one pass over ``f`` and ``pdf``).

Every check raises :class:`ValueError` naming the argument and what is wrong. The value checks
(NaN/Inf, negative pdf) cost one reduction over each tensor; where the numba kernels apply
(:func:`mislab.estimators.numba_kernels.usable`) :func:`check_sample_arrays` makes them and the
undrawable-sample count of :func:`mislab.estimators.pooled.zero_undrawable` in one pass over pdf and f
(:func:`~mislab.estimators.numba_kernels.value_checks`; same errors, same order; it also sees whether f is
already 0 at the undrawable samples, so that zeroing them needs no copy). A method that declares
``checks_values`` (:class:`mislab.estimators.registry.WeightingMethod`: the heuristics, Direct, Progressive)
makes the same checks in its own kernel's pass instead (:func:`kernel_value_errors` raises what that pass found,
with these messages in this order). Pass ``validate=False`` to
:func:`mislab.estimators.estimate` to skip them on a hot path whose inputs are known good
(shape and option checks always run: they cost nothing).
"""

from __future__ import annotations

import threading
import weakref
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import torch
from torch import Tensor

from . import numba_kernels

ESTIMATOR_DTYPES = (torch.float32, torch.float64)


def check_estimator_dtype(value: Tensor | torch.dtype, name: str) -> None:
    """Raise ValueError naming ``name`` unless the tensor (or dtype) is float32 or float64.

    Half precision (float16, bfloat16) is rejected rather than computed silently wrong: its
    8-11 bit mantissa cannot resolve the Eq. 21 sums and the solve of Eq. 12 (the README example
    gave Direct 0.2511 in float16 and 0.0000 in bfloat16 for a true 0.3333)."""
    dtype = value if isinstance(value, torch.dtype) else value.dtype
    if dtype not in ESTIMATOR_DTYPES:
        raise ValueError(
            f"{name}: dtype {dtype} is not supported; the estimators compute in float32 or float64 "
            f"(convert with .float() or .double())"
        )


def check_counts(counts: Sequence[int] | Tensor, num_techniques: int | None = None) -> tuple[int, ...]:
    """Return ``counts`` as a tuple of positive Python ints (``n_1..n_N``, samples per technique per iteration)."""
    if isinstance(counts, Tensor):
        if counts.dim() != 1 or counts.is_floating_point():
            raise ValueError(f"counts: expected a 1-D sequence of integers, got tensor of shape {tuple(counts.shape)}")
        counts = [int(c) for c in counts.tolist()]
    if isinstance(counts, (str, bytes)) or not isinstance(counts, Iterable):
        raise ValueError(f"counts: expected a sequence of N positive ints, got {type(counts).__name__}")
    result = []
    for position, count in enumerate(counts):
        if isinstance(count, bool) or not hasattr(count, "__index__"):
            raise ValueError(f"counts[{position}]: expected an int, got {count!r}")
        count = int(count)
        if count <= 0:
            raise ValueError(f"counts[{position}] = {count}: every technique needs a positive sample count")
        result.append(count)
    if not result:
        raise ValueError("counts: empty; at least one technique is needed")
    if num_techniques is not None and len(result) != num_techniques:
        raise ValueError(
            f"counts: {len(result)} entries but pdf has {num_techniques} techniques in its last dimension"
        )
    return tuple(result)


def check_sample_arrays(
    f: Tensor, pdf: Tensor, counts: Sequence[int] | Tensor, *, check_values: bool = True,
    deferred_values: bool = False,
) -> tuple[Tensor, bool, tuple[int, ...]]:
    """Validate ``(f, pdf, counts)`` and return ``(f_with_channel_dim, has_channels, counts)``.

    Shapes: ``f`` is ``[*batch, K, M]`` or ``[*batch, K, M, C]``, ``pdf`` is ``[*batch, K, M, N]``,
    ``sum(counts) == M``, ``len(counts) == N``. The returned ``f`` always has a trailing channel
    dimension (``C = 1`` added when ``f`` had none). ``deferred_values`` (with ``check_values`` False): the
    values are checked later (by a method's kernel), so a bad ``f`` reports the pdf's value errors first,
    as the checks here would.
    """
    if not isinstance(f, Tensor):
        raise ValueError(f"f: expected a torch.Tensor, got {type(f).__name__}")
    fused = check_values and isinstance(pdf, Tensor) and numba_kernels.usable(f, pdf)  # one pass, below
    pdf = check_pdf(pdf, counts, check_values=check_values and not fused)
    try:
        f_channels, has_channels, counts = _check_f(f, pdf, counts)
    except ValueError:
        if fused or deferred_values:  # the pdf's value errors come first, as without the fused pass
            check_pdf(pdf, counts, check_values=True)
        raise
    if fused:
        pdf_bad, negative, f_bad, undrawable, carrying_f = numba_kernels.value_checks(f_channels, pdf, counts)
        raise_value_errors(pdf_bad, negative, f_bad)
        if not undrawable:
            _remember_drawable(pdf, counts)
        elif not carrying_f:
            # a renderer's output: f is already 0 wherever the sample was not drawable (zeroing needs no copy)
            _remember_zero_where_undrawable(f_channels, pdf, counts)
    elif check_values and f.numel() and not _all_finite(f):
        raise ValueError("f: contains NaN or Inf")
    return f_channels, has_channels, counts


def raise_value_errors(pdf_bad: bool, negative: bool, f_bad: bool) -> None:
    """The value checks' ValueError for what a pass found, in their order: pdf NaN/Inf, then a negative pdf, then
    f NaN/Inf (one message for all callers: this module's checks and the kernels that check as they read)."""
    if pdf_bad:
        raise ValueError("pdf: contains NaN or Inf")
    if negative:
        raise ValueError("pdf: contains negative densities")
    if f_bad:
        raise ValueError("f: contains NaN or Inf")


def kernel_value_errors(check_sums: Any) -> None:
    """:func:`raise_value_errors` for a kernel's three check sums ``[sum (p - p), sum (p - |p|), sum (f - f)]``
    over every value it read (0, 0, 0 when every value is finite and every pdf >= 0; NaN for a NaN or Inf)."""
    raise_value_errors(not check_sums[0] == 0, check_sums[1] < 0, not check_sums[2] == 0)


def _check_f(f: Tensor, pdf: Tensor, counts: Sequence[int] | Tensor) -> tuple[Tensor, bool, tuple[int, ...]]:
    """The shape and dtype checks of ``f`` against a checked ``pdf``: ``(f_with_channel_dim, has_channels, counts)``."""
    counts = check_counts(counts, pdf.shape[-1])
    if not f.is_floating_point():
        raise ValueError(f"f: expected a floating-point tensor, got dtype {f.dtype}")
    check_estimator_dtype(f, "f")
    if f.dtype != pdf.dtype:
        raise ValueError(f"f: dtype {f.dtype} differs from pdf dtype {pdf.dtype}")
    leading = tuple(pdf.shape[:-1])  # [*batch, K, M]
    if f.dim() == pdf.dim() - 1:
        has_channels = False
        if tuple(f.shape) != leading:
            raise ValueError(
                f"f: shape {tuple(f.shape)} does not match pdf's [*batch, K, M] = {leading}"
            )
        f_channels = f.unsqueeze(-1)
    elif f.dim() == pdf.dim():
        has_channels = True
        if tuple(f.shape[:-1]) != leading:
            raise ValueError(
                f"f: shape {tuple(f.shape)} does not match pdf's [*batch, K, M] = {leading} (plus channels C)"
            )
        f_channels = f
    else:
        raise ValueError(
            f"f: {f.dim()} dimensions, expected {pdf.dim() - 1} ([*batch, K, M]) or {pdf.dim()} "
            f"([*batch, K, M, C]) to match pdf of shape {tuple(pdf.shape)}"
        )
    return f_channels, has_channels, counts


_checked = threading.local()
"""What the fused value checks last found, per thread (the estimators of two threads' pixel parts check their own
tensors: one shared record made each thread's zeroing pass repeat the checks): ``drawable`` = (weak pdf, key),
``zero_f`` = (weak f, weak pdf, key)."""


def _drawable_key(pdf: Tensor, counts: Sequence[int]) -> tuple:
    return (pdf.data_ptr(), pdf._version, tuple(pdf.shape), tuple(pdf.stride()), tuple(counts))


def _remember_drawable(pdf: Tensor, counts: Sequence[int]) -> None:
    """Record that the fused value checks found every sample of ``pdf`` drawable (the tensor by weak reference,
    with its storage address and version: an in-place change or another tensor does not match)."""
    _checked.drawable = (weakref.ref(pdf), _drawable_key(pdf, counts))


def _remember_zero_where_undrawable(f: Tensor, pdf: Tensor, counts: Sequence[int]) -> None:
    """Record that the fused value checks found ``f`` 0 in every channel at every undrawable sample of ``pdf``
    (both tensors by weak reference, with their storage addresses and versions, as :func:`_remember_drawable`)."""
    _checked.zero_f = (weakref.ref(f), weakref.ref(pdf), (_drawable_key(f, ()), _drawable_key(pdf, counts)))


def known_zero_where_undrawable(f: Tensor, pdf: Tensor, counts: Sequence[int]) -> bool:
    """True when the last fused value checks found this very ``f`` (unchanged since) already 0 at every undrawable
    sample of this very ``pdf``: :func:`mislab.estimators.pooled.zero_undrawable` then returns ``f`` itself
    (renderers write f = 0 where a technique could not draw: veach-mis's per-light outputs, 16% of the samples)."""
    record = getattr(_checked, "zero_f", None)
    return (record is not None and record[0]() is f and record[1]() is pdf
            and record[2] == (_drawable_key(f, ()), _drawable_key(pdf, counts)))


def known_drawable(pdf: Tensor, counts: Sequence[int]) -> bool:
    """True when the last fused value checks found every sample of this very ``pdf`` (unchanged since) drawable:
    :func:`mislab.estimators.pooled.zero_undrawable` then needs no pass of its own."""
    record = getattr(_checked, "drawable", None)
    return record is not None and record[0]() is pdf and record[1] == _drawable_key(pdf, counts)


def check_pdf(pdf: Tensor, counts: Sequence[int] | Tensor, *, check_values: bool = True, name: str = "pdf") -> Tensor:
    """Validate a pdf array ``[*batch, K, M, N]`` against ``counts`` (``len == N``, ``sum == M``)."""
    if not isinstance(pdf, Tensor):
        raise ValueError(f"{name}: expected a torch.Tensor, got {type(pdf).__name__}")
    if not pdf.is_floating_point():
        raise ValueError(f"{name}: expected a floating-point tensor, got dtype {pdf.dtype}")
    check_estimator_dtype(pdf, name)
    if pdf.dim() < 3:
        raise ValueError(f"{name}: expected shape [*batch, K, M, N] (at least 3 dims), got {tuple(pdf.shape)}")
    counts = check_counts(counts)
    if len(counts) != pdf.shape[-1]:
        raise ValueError(
            f"{name}: last dimension {pdf.shape[-1]} != len(counts) = {len(counts)} (one pdf per technique)"
        )
    if sum(counts) != pdf.shape[-2]:
        raise ValueError(
            f"counts: sum(counts) = {sum(counts)} but {name} has M = {pdf.shape[-2]} samples per iteration"
        )
    if pdf.shape[-3] < 1:
        raise ValueError(f"{name}: needs at least one iteration (K >= 1), got shape {tuple(pdf.shape)}")
    if check_values and pdf.numel():
        # one fused min/max pass; NaN propagates into both and fails the comparisons
        lowest, highest = torch.aminmax(pdf.detach())
        if not (bool(lowest >= 0) and bool(highest < float("inf"))):
            if not bool(torch.isfinite(pdf).all()):
                raise ValueError(f"{name}: contains NaN or Inf")
            raise ValueError(f"{name}: contains negative densities")
    return pdf


def _all_finite(values: Tensor) -> bool:
    """True if no NaN/Inf, by one fused min/max pass (NaN propagates into both)."""
    lowest, highest = torch.aminmax(values.detach())
    return bool(lowest > float("-inf")) and bool(highest < float("inf"))


def check_chunk_against_state(f_channels: Tensor, pdf: Tensor, has_channels: bool, state_has_channels: bool,
                              state: Tensor | None, batch_index: Any) -> None:
    """ValueError naming the argument when a chunk's dtype, device, channels or batch shape differ from an
    accumulator's state (``state [*batch, C]``, any per-problem state with a channel dim)."""
    assert state is not None
    if pdf.dtype != state.dtype:
        raise ValueError(f"pdf: dtype {pdf.dtype} differs from the accumulator's dtype {state.dtype} "
                         f"(fixed by the construction or the first update)")
    if pdf.device != state.device:
        raise ValueError(f"pdf: device {pdf.device} differs from the accumulator's device {state.device}")
    if has_channels != state_has_channels:
        raise ValueError(f"f: {'has' if has_channels else 'has no'} channel dimension, unlike the accumulator's state")
    if f_channels.shape[-1] != state.shape[-1]:
        raise ValueError(f"f: {f_channels.shape[-1]} channels, but the accumulator's state has {state.shape[-1]}")
    try:
        expected = tuple(state[..., 0].shape if batch_index is None else state[..., 0][batch_index].shape)
    except (IndexError, TypeError, RuntimeError) as error:
        raise ValueError(f"batch_index: {batch_index!r} does not index the accumulator's batch shape "
                         f"{tuple(state.shape[:-1])}: {error}") from error
    if tuple(pdf.shape[:-3]) != expected:
        where = "" if batch_index is None else " (selected by batch_index)"
        raise ValueError(f"pdf: chunk batch shape {tuple(pdf.shape[:-3])} does not match the accumulator's "
                         f"{expected}{where}")
