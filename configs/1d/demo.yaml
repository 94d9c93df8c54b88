# A quick (< 1 min) 1-D lab demo (`mislab run configs/1d/demo.yaml --out runs/demo-1d`):
# every weighting strategy and the optimal estimators on the same samples, against exact theory.
# Look at runs/demo-1d/summary.txt, metrics.json and the PNG charts (problem, difference, variances,
# convergence). The optimal weights beat the balance heuristic by ~4x and go below Veach's bound.
name: demo-sec4-row2
description: Sec. 4.3 analogue -- optimal MIS weights below Veach's non-negative-weight floor
problem:
  domain: [0.0, 1.0]
  integrand:
    terms:
      - {type: gaussian, loc: 0.5, scale: 0.06}
    integral: 0.866
  techniques:
    - {name: p1, type: truncated_normal, loc: 0.25, scale: 0.11, low: 0.0, high: 1.0}
    - {name: p2, type: truncated_normal, loc: 0.5, scale: 0.3, low: 0.0, high: 1.0}
    - {name: p3, type: truncated_normal, loc: 0.75, scale: 0.11, low: 0.0, high: 1.0}
  counts: [1, 1, 1]
methods:
  - {method: balance}
  - {method: power, beta: 2}
  - {method: technique, index: 1, label: p2 alone}
  - {method: control-variate, alpha: exact, label: optimal}
  - {method: direct}
  - {method: progressive, update_step: 2}
  - {method: direct-uncorrelated}
iterations: [1, 4, 16, 64, 256]
replicas: 2000
seed: 0
dtype: float64
