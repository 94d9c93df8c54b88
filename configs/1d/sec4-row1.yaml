# Paper Sec. 4.1 / Fig. 2, first row -- OUR OWN functions (the paper does not give its own):
# a near-ideal technique p2 (a normal 22% wider than the Gaussian integrand) combined with two
# defensive techniques p1, p3 flanking the peak; one sample per technique per iteration.
# Expected (exact theory): power < balance, but the best single technique (p2 alone) beats both,
# and the optimal weights beat p2 alone.  Paper: balance ~0.158, power ~0.123, best ~0.0442.
name: sec4-row1
description: near-ideal p2 with two defensive techniques (power worse than the best technique alone)
problem:
  domain: [0.0, 1.0]
  integrand:
    terms:
      - {type: gaussian, loc: 0.5, scale: 0.06}
    integral: 0.866          # F^2 = 0.75, so Veach's bound (Eq. 6) is 0.5 as in the paper
  techniques:
    - {name: p1, type: truncated_normal, loc: 0.25, scale: 0.11, low: 0.0, high: 1.0}
    - {name: p2, type: truncated_normal, loc: 0.5, scale: 0.0732, low: 0.0, high: 1.0}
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
