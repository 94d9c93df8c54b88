"""The weighting method ``plugin-blend`` (:data:`mislab.estimators.registry.WEIGHTINGS`): a blend of the
balance and the power heuristic, ``w_i = (1 - mix) w_i^balance + mix w_i^power(beta)`` -- weights that
sum to 1, so the estimate is unbiased. Options, code and registration in one module; every config kind
can then use ``{method: plugin-blend, mix: 0.5}``, ``mislab list methods`` shows it, mislab.theory
knows its exact variance, and ``mislab.testing.check_weighting`` checks it in one call."""

from __future__ import annotations

from pydantic import Field

from mislab.estimators import exact
from mislab.estimators.heuristics import balance_weights, power_weights, weighted_estimate
from mislab.estimators.registry import WEIGHTINGS, Real, WeightingMethod, block_mean_combiner
from mislab.registry import Options


class BlendOptions(Options):
    mix: Real = Field(0.5, ge=0, le=1, description="share of the power heuristic (0: balance, 1: power)")
    beta: Real = Field(2.0, gt=0, description="exponent of the power heuristic part")


def blend_weights(options: BlendOptions, pdf, counts):
    """``[*, K, M, N]`` weights at every sample."""
    return (1.0 - options.mix) * balance_weights(pdf, counts) + options.mix * power_weights(pdf, counts, options.beta)


def blend_estimate(options: BlendOptions, samples):
    """Eq. 1 with the blended weights: ``[*batch, C]``."""
    return weighted_estimate(samples.f, samples.pdf, samples.counts, blend_weights(options, samples.pdf, samples.counts))


def blend_exact_weights(options: BlendOptions, f_values, pdf_values, counts):
    """``w_i f`` at exact quadrature nodes (for mislab.theory's exact variance)."""
    return ((1.0 - options.mix) * exact.balance(options, f_values, pdf_values, counts)
            + options.mix * exact.power(options, f_values, pdf_values, counts))


WEIGHTINGS.register(WeightingMethod(
    name="plugin-blend", options=BlendOptions,
    summary="(1 - mix) balance + mix power weights (a test plugin's weighting method)",
    examples=({}, {"mix": 0.25, "beta": 3.0}),
    estimate=blend_estimate, weights=blend_weights, combiner=block_mean_combiner, exact_weights=blend_exact_weights,
))
