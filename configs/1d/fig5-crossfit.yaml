# Fig. 5-style chart (paper Sec. 7.4) for the estimators beyond the paper, on OUR sec4-row2 problem:
# MSE and bias against K of Direct (biased ~1/K), Progressive U = 1/2/4 (Alg. 1 with the safe early
# solves; unbiased) and cross-fit (unbiased: each fold of iterations uses an alpha solved from the
# other folds, mislab.estimators.crossfit), with the exact V_opt / K line and the known-alpha optimum.
# Measured (scripts/progressive_tails.py, 20,000 replicas, K = 16): MSE / (V_opt/K) = 1.14 cross-fit,
# 1.15 Direct (bias z -16), 1.66 / 1.75 / 2.02 Progressive U = 1 / 2 / 4, 4.16 balance.
name: fig5-crossfit
description: sec4-row2 -- cross-fit against Direct and Progressive U = 1, 2, 4
problem:
  domain: [0.0, 1.0]
  integrand:
    terms:
      - {type: gaussian, loc: 0.5, scale: 0.06}
    integral: 0.866          # F^2 = 0.75, so Veach's bound (Eq. 6) is 0.5 as in the paper
  techniques:
    - {name: p1, type: truncated_normal, loc: 0.25, scale: 0.11, low: 0.0, high: 1.0}
    - {name: p2, type: truncated_normal, loc: 0.5, scale: 0.3, low: 0.0, high: 1.0}
    - {name: p3, type: truncated_normal, loc: 0.75, scale: 0.11, low: 0.0, high: 1.0}
  counts: [1, 1, 1]
methods:
  - {method: balance}
  - {method: control-variate, alpha: exact, label: optimal}
  - {method: direct}
  - {method: progressive, update_step: 1, label: progressive U=1}
  - {method: progressive, update_step: 2, label: progressive U=2}
  - {method: progressive, update_step: 4, label: progressive U=4}
  - {method: cross-fit, folds: 8}
iterations: [1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024]
replicas: 1000
seed: 5
dtype: float64
