# Issue 13, item 2 on scenes: per-pixel sample allocation from a pilot pass (mislab.experiments.allocation)
# on the Table-1 scene dining-room (configs/table1/dining-room.yaml, its technique pair Par+Sp), at the Table-1 resolution
# (192 x 144). Direct with allocation: K0 = 4 pilot iterations at
# n = (1, 1), per 4 x 4-pixel region (or once for the image) the count vector with the least estimated
# V_opt(n) x C(n) among the directions with entries 1..3, the remaining budget rendered at it; the pilot's
# estimate kept at its cost share (K0 / K). The power heuristic with allocation uses the balance heuristic's
# variance (Eq. 7) as its rule. Compared at equal samples and at equal time with the methods at n_i = 1.
name: dining-room-allocation
description: >
  dining-room: Direct and power with per-region sample allocation (pilot of 4 iterations) against
  Direct and the power heuristic at n_i = 1, Par+Sp, 20 samples per technique per pixel, 192 x 144.
scene: {type: dining-room, width: 192, height: 144}
seed: 3
budget:
  samples_per_technique: 20
x-techniques:
  pair: &pair
    - {type: light, selection: uniform, point: parallel}
    - {type: light, selection: uniform, point: spherical}
methods:
  - {label: power Par+Sp, techniques: *pair, weighting: {method: power, beta: 2}}
  - {label: Direct Par+Sp, techniques: *pair, weighting: {method: direct}}
  - label: Direct allocated Par+Sp
    techniques: *pair
    weighting: {method: direct}
    allocation: {pilot_iterations: 4, rule: optimal, max_count: 3, cost: samples, region: 4, reuse_pilot: true}
  - label: Direct allocated per image Par+Sp
    techniques: *pair
    weighting: {method: direct}
    allocation: {pilot_iterations: 4, rule: optimal, max_count: 3, region: image}
  - label: power allocated Par+Sp
    techniques: *pair
    weighting: {method: power, beta: 2}
    allocation: {pilot_iterations: 4, rule: balance, max_count: 3, region: 4}
comparisons:
  - {name: Direct allocated vs Direct, method: Direct allocated Par+Sp, baseline: Direct Par+Sp}
  - {name: Direct allocated per image vs Direct, method: Direct allocated per image Par+Sp, baseline: Direct Par+Sp}
  - {name: Direct allocated vs power, method: Direct allocated Par+Sp, baseline: power Par+Sp}
  - {name: Direct vs power, method: Direct Par+Sp, baseline: power Par+Sp}
  - {name: power allocated vs power, method: power allocated Par+Sp, baseline: power Par+Sp}
