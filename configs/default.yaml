# A small rendering experiment (a couple of minutes at most on 2 cores): Staircase I at 96x72,
# Trained + Uniform light selection, 8 samples per technique per pixel; power, balance, Direct and
# Progressive U=2 on the same samples, equal-time comparison and a small ladder for the charts.
# (Not a Table-1 cell: the paper's figures are at 20 samples per technique, see configs/table1.)
name: demo
description: Staircase I at low resolution; optimal weights (Direct) against the power heuristic.
scene: {type: staircase-1, width: 96, height: 72}
seed: 1
budget: {samples_per_technique: 8, ladder: [2, 4, 8], equal_time: true, equal_time_stride: 2}
x-techniques:
  train+uni: &train_uni
    - {type: light, selection: {type: trained, grid: 32}, point: spherical}
    - {type: light, selection: uniform, point: spherical}
methods:
  - {label: power Train+Uni, techniques: *train_uni, weighting: {method: power, beta: 2}}
  - {label: balance Train+Uni, techniques: *train_uni, weighting: {method: balance}}
  - {label: Direct Train+Uni, techniques: *train_uni, weighting: {method: direct}}
  - {label: Progressive U=2 Train+Uni, techniques: *train_uni, weighting: {method: progressive, update_step: 2}}
comparisons:
  - {name: Direct vs power Train+Uni, method: Direct Train+Uni, baseline: power Train+Uni}
  - {name: Progressive U=2 vs power Train+Uni, method: Progressive U=2 Train+Uni, baseline: power Train+Uni}
