"""Technique design by autograd (paper Sec. 8.3, generalized).

With optimal weights the MIS variance is the balance-heuristic variance of ``f - sum_k alpha_k p_k``
(Eq. 18, Sec. 6.3), so a new technique helps when it widens the span of the pdfs towards ``f``.

Modules: :mod:`.objective` (the importance-weighted variance objectives), :mod:`.config` (the
schemas of ``mislab design`` configs), :mod:`.training` (Adam, the pixel split, the training set,
the scene designs' objectives), :mod:`.analysis` (what a scene design learned), :mod:`.evaluation`
(held-out pixels through the experiments layer), :mod:`.summary` (summary.md), :mod:`.oned` (the
learnable 1-D mixture and its integrands), :mod:`.run_oned` / :mod:`.run_scene` (the runs) and
:mod:`.run` (``mislab design CONFIG``, :func:`mislab.design.run.run_config`). The learned scene
techniques themselves are techniques: :mod:`mislab.techniques.learned`.
"""

from mislab.design.objective import (balance_variance, importance_weighted_system, optimal_variance,
                                     power_variance, reduce_channels, variance_objective)

__all__ = ["balance_variance", "importance_weighted_system", "optimal_variance", "power_variance",
           "reduce_channels", "variance_objective"]
