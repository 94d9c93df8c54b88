# Two techniques proportional on most of the support but not all of it (as a renderer's light
# selection trained from two different random sets: at a pixel the two pdfs differ by a factor
# 1.28-1.32 on most lights, and the light where they differ is rarely sampled). Six bins:
# p1 = 1.3 (1 + eps_i) p0 on bins 1-5, the rest of p1's mass on bin 6, where f = 0.
# Exact theory: cond(A) = 10 only, V_bal / V_opt = 1.56. But in the replicas where bin 6 gets no or
# few samples <A> is nearly singular along a null vector whose components do NOT sum to 0, so
# sum(alpha) (Eq. 24) and Eq. 16 explode unless the solve is safeguarded.
# scripts/progressive_tails.py --problems proportional-on-most measures the MSE and largest errors.
name: proportional-on-most
description: two techniques proportional except on one rarely sampled bin (near-singular <A> in a few replicas)
problem:
  domain: [0.0, 1.0]
  integrand:
    terms:
      - {type: step, low: 0.0, high: 0.1666666666666667, value: 1.3}
      - {type: step, low: 0.1666666666666667, high: 0.3333333333333333, value: 8.1}
      - {type: step, low: 0.3333333333333333, high: 0.5, value: 8.8}
      - {type: step, low: 0.5, high: 0.6666666666666666, value: 3.7}
      - {type: step, low: 0.6666666666666666, high: 0.8333333333333334, value: 7.9}
  techniques:
    - {name: p0, type: piecewise_constant, edges: [0.0, 0.1666666666666667, 0.3333333333333333, 0.5, 0.6666666666666666, 0.8333333333333334, 1.0],
       values: [0.08, 0.11, 0.15, 0.16, 0.24, 0.26]}
    - {name: p1, type: piecewise_constant, edges: [0.0, 0.1666666666666667, 0.3333333333333333, 0.5, 0.6666666666666666, 0.8333333333333334, 1.0],
       values: [0.10504, 0.141284, 0.19578, 0.209664, 0.310128, 0.038104]}
  counts: [1, 1]
methods:
  - {method: balance}
  - {method: control-variate, alpha: exact, label: optimal}
  - {method: direct}
  - {method: direct, safeguard: true, label: direct safeguard}
  - {method: progressive, update_step: 1, label: progressive U=1}
  - {method: progressive, update_step: 2, label: progressive U=2}
  - {method: progressive, update_step: 4, label: progressive U=4}
  - {method: cross-fit}
iterations: [4, 16, 64, 256]
replicas: 20000
seed: 1
dtype: float64
