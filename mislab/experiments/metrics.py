"""Image error metrics, equal-time sample counts and Table-1 style comparisons.

All images are ``[H, W, C]`` (or ``[P, C]``) tensors/arrays of radiance; ``valid`` is a boolean
mask of the pixels that enter the metrics (emitter pixels are excluded, paper figures do the same).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

#: Regulariser of the relative MSE denominator (the usual relMSE convention).
RELATIVE_EPSILON = 1e-2
#: ``mse_worst_share`` is the share of the squared error in this fraction of worst pixels (outliers).
WORST_FRACTION = 1e-3


def _as_pixels(image: Any, valid: Any | None) -> np.ndarray:
    array = np.asarray(image, dtype=np.float64)
    if array.ndim == 2:
        array = array[..., None]
    pixels = array.reshape(-1, array.shape[-1])
    if valid is not None:
        mask = np.asarray(valid, dtype=bool).reshape(-1)
        if mask.shape[0] != pixels.shape[0]:
            raise ValueError(f"valid: {mask.shape[0]} entries for {pixels.shape[0]} pixels")
        pixels = pixels[mask]
    return pixels


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def image_metrics(estimate: Any, reference: Any, valid: Any | None = None,
                  reference_stderr: Any | None = None) -> dict[str, Any]:
    """Errors of one rendered image against the reference over the ``valid`` pixels.

    estimate, reference, reference_stderr: [H, W, C] (or [P, C]); valid: [H, W] (or [P]) bools.
    Returns a dict with
      mse            mean over pixels and channels of (estimate - reference)^2
      mse_stderr     standard error of ``mse`` over pixels (pixels are independent problems)
      mse_worst_share  share of the total squared error in the worst 0.1% of pixels (fireflies)
      rel_mse        mean of (estimate - reference)^2 / (reference^2 + 1e-2)
      bias           mean signed error (estimate - reference), bias_stderr its standard error
      relative_bias  bias / mean(reference)
      nonfinite_pixels  number of valid pixels with a NaN/inf channel (they are left out of the
                     other figures, which are then null if no finite pixel remains)
      reference_noise_mse  mean reference variance (stderr^2): the part of ``mse`` due to reference noise
    """
    est = _as_pixels(estimate, valid)
    ref = _as_pixels(reference, valid)
    if est.shape != ref.shape:
        raise ValueError(f"estimate: shape {est.shape} does not match reference {ref.shape}")
    finite = np.isfinite(est).all(axis=1)
    nonfinite = int((~finite).sum())
    est, ref = est[finite], ref[finite]
    result: dict[str, Any] = {"nonfinite_pixels": nonfinite, "pixels": int(finite.sum())}
    if est.size == 0:
        result.update(mse=None, mse_stderr=None, rel_mse=None, bias=None, bias_stderr=None, relative_bias=None)
        return result
    error = est - ref
    squared = error ** 2
    result["mse"] = _finite_or_none(squared.mean())
    per_pixel_squared = squared.mean(axis=1)
    total_squared = per_pixel_squared.sum()
    worst = max(1, int(math.ceil(WORST_FRACTION * len(per_pixel_squared))))
    result["mse_worst_share"] = (_finite_or_none(np.sort(per_pixel_squared)[-worst:].sum() / total_squared)
                                 if total_squared > 0 else None)
    result["mse_stderr"] = _finite_or_none(per_pixel_squared.std(ddof=1) / math.sqrt(len(per_pixel_squared))
                                           if len(per_pixel_squared) > 1 else float("nan"))
    result["rel_mse"] = _finite_or_none((squared / (ref ** 2 + RELATIVE_EPSILON)).mean())
    per_pixel_error = error.mean(axis=1)
    result["bias"] = _finite_or_none(per_pixel_error.mean())
    result["bias_stderr"] = _finite_or_none(per_pixel_error.std(ddof=1) / math.sqrt(len(per_pixel_error))
                                            if len(per_pixel_error) > 1 else float("nan"))
    mean_reference = ref.mean()
    result["relative_bias"] = _finite_or_none(result["bias"] / mean_reference) if mean_reference > 0 else None
    if reference_stderr is not None:
        stderr = _as_pixels(reference_stderr, valid)[finite]
        result["reference_noise_mse"] = _finite_or_none((stderr ** 2).mean())
    return result


def relative_error_map(estimate: Any, reference: Any) -> np.ndarray:
    """Per-pixel relative squared error, [H, W]: mean over channels of (e - r)^2 / (r^2 + 1e-2)."""
    est = np.asarray(estimate, dtype=np.float64)
    ref = np.asarray(reference, dtype=np.float64)
    return ((est - ref) ** 2 / (ref ** 2 + RELATIVE_EPSILON)).mean(axis=-1)


def equal_time_samples(baseline_samples: int, baseline_time: float, method_samples: int, method_time: float,
                       minimum: int = 1) -> int:
    """Iterations K of a method so that it takes about the baseline's time (paper Sec. 8.1).

    Cost per iteration is measured from a calibration run (``method_time`` for ``method_samples``
    iterations); the answer is round(baseline_time / cost), at least ``minimum``.
    """
    if baseline_samples < 1 or method_samples < 1:
        raise ValueError(f"baseline_samples/method_samples must be >= 1, got {baseline_samples}, {method_samples}")
    if not (baseline_time > 0 and method_time > 0):
        raise ValueError(f"baseline_time/method_time must be > 0, got {baseline_time}, {method_time}")
    cost_per_iteration = method_time / method_samples
    return max(minimum, int(round(baseline_time / cost_per_iteration)))


def ratio(numerator: float | None, denominator: float | None) -> float | None:
    """numerator / denominator, or None when either is missing or the denominator is not positive."""
    if numerator is None or denominator is None or not denominator > 0:
        return None
    value = numerator / denominator
    return value if math.isfinite(value) else None


def overhead(method_time: float | None, baseline_time: float | None) -> float | None:
    """Relative increase of render time at the same total sample count: t_method / t_baseline - 1."""
    value = ratio(method_time, baseline_time)
    return None if value is None else value - 1.0


def ratio_interval(numerator: float | None, numerator_stderr: float | None, denominator: float | None,
                   denominator_stderr: float | None, z: float = 1.96) -> list[float] | None:
    """Approximate confidence interval of numerator / denominator (two independent means).

    Delta method on the log ratio: se(log r)^2 = (se_a / a)^2 + (se_b / b)^2; the interval is
    r * exp(-+ z se). For MSEs of methods that share samples the two are positively correlated,
    which makes this interval conservative (too wide).
    """
    value = ratio(numerator, denominator)
    if value is None or numerator_stderr is None or denominator_stderr is None or not numerator > 0:
        return None
    spread = math.sqrt((numerator_stderr / numerator) ** 2 + (denominator_stderr / denominator) ** 2)
    return [value * math.exp(-z * spread), value * math.exp(z * spread)]
