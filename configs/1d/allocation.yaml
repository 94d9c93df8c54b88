# Optimal sample allocation (issue 13, item 2; mislab.allocation): the Sec. 4.3 problem (sec4-row2:
# a broad p2 between two defensive techniques) with 12 samples per iteration. The exact theory picks
# the counts n_i minimising V_opt(n) x cost over the simplex (autograd through the quadrature), beside
# the uniform counts [4, 4, 4] and He and Owen's balance-heuristic optimum; the methods then run again
# with the rounded optimal counts. Look at summary.txt (last lines) and metrics.json "allocation".
# With unit costs the optimum sends (almost) every sample to the broad p2 -- p1 and p3 still serve as
# control functions g = sum alpha_k p_k with no samples of their own; the lab keeps one sample each
# (minimum: 1), so the rounded counts are [1, 10, 1].
name: allocation-sec4-row2
description: optimal counts n_i (V_opt x cost) against uniform counts and the He-Owen balance optimum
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
  counts: [4, 4, 4]
methods:
  - {method: balance}
  - {method: power, beta: 2}
  - {method: control-variate, alpha: exact, label: optimal}
  - {method: direct}
iterations: [1, 4, 16]
replicas: 4000
seed: 3
dtype: float64
allocation:
  total: 12
  costs: null
  minimum: 1
  run: true
