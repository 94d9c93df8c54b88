# Paper Sec. 4.3 / Fig. 2, second row -- OUR OWN functions: the same integrand and defensive
# techniques as sec4-row1, but p2 is a broad normal (a poor match). Expected (exact theory):
# balance variance well above Veach's bound (Eq. 6), so every non-negative-weight strategy has
# variance >= V_bal - bound; the optimal weights (negative alpha_2) go below that floor.
# Paper: balance ~1.3, bound ~0.5 (floor ~0.8), optimal ~0.3.
name: sec4-row2
description: p2 replaced by a broad normal; optimal weights go below Veach's non-negative floor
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
  - {method: power, beta: 2}
  - {method: maximum}
  - {method: cutoff, alpha: 0.1}
  - {method: technique, index: 1, label: p2 alone}
  - {method: control-variate, alpha: exact, label: optimal}
  - {method: direct}
  - {method: progressive, update_step: 1}
iterations: [1, 16, 256]
replicas: 20000
seed: 1
dtype: float64
