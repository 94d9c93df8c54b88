# 1-D analogue of NoMax (Sec. 8.3): every integrand has two bumps at 0.25 and 0.7; in some
# integrands the strong bump is "occluded" (height 0). The fixed set is {Uniform, "Trained"} where
# "Trained" fits the unoccluded shape (strong bump + weak bump). The learned 2-component mixture
# starts broad (Uniform-like) and is trained on the exact-variance objective's MC estimate.
# Evaluated by exact Gauss-Legendre quadrature (mislab.theory). Run: mislab design configs/design/oned.yaml
design: oned
name: oned-occlusion
seed: 1
threads: 1   # intra-op torch threads; 1 was 3-4x faster than 2 on the shared 2-core machine
integrands:
  type: bumps
  centres: [0.25, 0.7]
  widths: [0.05, 0.07]
  heights: [[1.0, 0.3], [1.0, 0.2], [0.8, 0.4], [0.5, 0.3], [0.0, 0.3], [0.0, 0.2], [0.0, 0.4], [0.1, 0.3]]
  offset: 0.02
fixed:
  - {type: uniform, low: 0.0, high: 1.0}
  - type: mixture
    components:
      - {type: truncated_normal, loc: 0.25, scale: 0.05, low: 0.0, high: 1.0}
      - {type: truncated_normal, loc: 0.7, scale: 0.07, low: 0.0, high: 1.0}
    weights: [0.7, 0.3]
learned: {loc: [0.4, 0.6], scale: [0.3, 0.3]}
counts: [1, 1, 1]
objectives: [optimal, balance, power]
training: {samples: 4096, steps: 200, learning_rate: 0.05}
