"""Technique design by autograd (paper Sec. 8.3, generalized).

With optimal weights the MIS variance is the balance-heuristic variance of ``f - sum_k alpha_k p_k``
(Eq. 18, Sec. 6.3), so a new technique helps when it widens the span of the pdfs towards ``f``.
This package holds parametric techniques (``torch.nn.Module`` with differentiable pdfs and exact
samplers), the importance-weighted variance objectives (:mod:`mislab.design.objective`), an Adam
trainer (:mod:`mislab.design.train`) and the config runner ``mislab design CONFIG``
(:func:`mislab.design.run.run_config`).
"""

from mislab.design.objective import (balance_variance, importance_weighted_system, optimal_variance,
                                     power_variance, reduce_channels, variance_objective)

__all__ = ["balance_variance", "importance_weighted_system", "optimal_variance", "power_variance",
           "reduce_channels", "variance_objective"]
