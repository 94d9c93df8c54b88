# Issue 13, item 2 on scenes: per-pixel sample allocation from a pilot pass (mislab.experiments.allocation)
# on the Table-1 scene staircase-2 (configs/table1/staircase-2.yaml, its technique pair Train+NoMax), at the Table-1 resolution
# (192 x 144). Direct with allocation: K0 = 4 pilot iterations at
# n = (1, 1), per 4 x 4-pixel region (or once for the image) the count vector with the least estimated
# V_opt(n) x C(n) among the directions with entries 1..3, the remaining budget rendered at it; the pilot's
# estimate kept at its cost share (K0 / K). The power heuristic with allocation uses the balance heuristic's
# variance (Eq. 7) as its rule. Compared at equal samples and at equal time with the methods at n_i = 1.
name: staircase-2-allocation
description: >
  staircase-2: Direct and power with per-region sample allocation (pilot of 4 iterations) against
  Direct and the power heuristic at n_i = 1, Train+NoMax, 20 samples per technique per pixel, 192 x 144.
scene: {type: staircase-2, width: 192, height: 144}
seed: 2
budget:
  samples_per_technique: 20
x-techniques:
  pair: &pair
    - {type: light, selection: {type: trained, grid: 32}, point: spherical}
    - {type: light, selection: {type: nomax, grid: 32}, point: spherical}
methods:
  - {label: power Train+NoMax, techniques: *pair, weighting: {method: power, beta: 2}}
  - {label: Direct Train+NoMax, techniques: *pair, weighting: {method: direct}}
  - label: Direct allocated Train+NoMax
    techniques: *pair
    weighting: {method: direct}
    allocation: {pilot_iterations: 4, rule: optimal, max_count: 3, cost: samples, region: 4, reuse_pilot: true}
  - label: Direct allocated per image Train+NoMax
    techniques: *pair
    weighting: {method: direct}
    allocation: {pilot_iterations: 4, rule: optimal, max_count: 3, region: image}
  - label: power allocated Train+NoMax
    techniques: *pair
    weighting: {method: power, beta: 2}
    allocation: {pilot_iterations: 4, rule: balance, max_count: 3, region: 4}
comparisons:
  - {name: Direct allocated vs Direct, method: Direct allocated Train+NoMax, baseline: Direct Train+NoMax}
  - {name: Direct allocated per image vs Direct, method: Direct allocated per image Train+NoMax, baseline: Direct Train+NoMax}
  - {name: Direct allocated vs power, method: Direct allocated Train+NoMax, baseline: power Train+NoMax}
  - {name: Direct vs power, method: Direct Train+NoMax, baseline: power Train+NoMax}
  - {name: power allocated vs power, method: power allocated Train+NoMax, baseline: power Train+NoMax}
