# Issue 13, item 2 on scenes: per-pixel sample allocation from a pilot pass (mislab.experiments.allocation)
# on the Table-1 scene veach-mis (configs/table1/veach-mis.yaml, its technique pair BSDF+Light), at the Table-1 resolution
# (192 x 144). Direct with allocation: K0 = 4 pilot iterations at
# n = (1, 1), per 4 x 4-pixel region (or once for the image) the count vector with the least estimated
# V_opt(n) x C(n) among the directions with entries 1..3, the remaining budget rendered at it; the pilot's
# estimate kept at its cost share (K0 / K). The power heuristic with allocation uses the balance heuristic's
# variance (Eq. 7) as its rule. Compared at equal samples and at equal time with the methods at n_i = 1.
name: veach-mis-allocation
description: >
  veach-mis: Direct and power with per-region sample allocation (pilot of 4 iterations) against
  Direct and the power heuristic at n_i = 1, BSDF+Light, 10 samples per light per technique per pixel, 192 x 144.
scene: {type: veach-mis, width: 192, height: 144}
seed: 4
per_light: true
dtype: float64
budget:
  samples_per_technique: 10
x-techniques:
  pair: &pair
    - {type: bsdf}
    - {type: light, selection: uniform, point: uniform-area}
methods:
  - {label: power BSDF+Light, techniques: *pair, weighting: {method: power, beta: 2}}
  - {label: Direct BSDF+Light, techniques: *pair, weighting: {method: direct}}
  - label: Direct allocated BSDF+Light
    techniques: *pair
    weighting: {method: direct}
    allocation: {pilot_iterations: 4, rule: optimal, max_count: 3, cost: samples, region: 4, reuse_pilot: true}
  - label: Direct allocated per image BSDF+Light
    techniques: *pair
    weighting: {method: direct}
    allocation: {pilot_iterations: 4, rule: optimal, max_count: 3, region: image}
  - label: power allocated BSDF+Light
    techniques: *pair
    weighting: {method: power, beta: 2}
    allocation: {pilot_iterations: 4, rule: balance, max_count: 3, region: 4}
comparisons:
  - {name: Direct allocated vs Direct, method: Direct allocated BSDF+Light, baseline: Direct BSDF+Light}
  - {name: Direct allocated per image vs Direct, method: Direct allocated per image BSDF+Light, baseline: Direct BSDF+Light}
  - {name: Direct allocated vs power, method: Direct allocated BSDF+Light, baseline: power BSDF+Light}
  - {name: Direct vs power, method: Direct BSDF+Light, baseline: power BSDF+Light}
  - {name: power allocated vs power, method: power allocated BSDF+Light, baseline: power BSDF+Light}
