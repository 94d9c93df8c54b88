# Stress: very few samples (1-4 per technique per pixel). Direct solves <A> alpha = <b> from 1-4
# iterations (rank-deficient <A> at K = 1); Progressive's first iteration is the balance heuristic.
name: stress-few-samples
stress: few samples (K = 1..4)
scene: {type: staircase-1, width: 96, height: 72}
seed: 11
budget: {samples_per_technique: 1, ladder: [1, 2, 3, 4], equal_time: false}
x-techniques:
  train+uni: &train_uni
    - {type: light, selection: {type: trained, grid: 32}, point: spherical}
    - {type: light, selection: uniform, point: spherical}
methods:
  - {label: balance, techniques: *train_uni, weighting: {method: balance}}
  - {label: power, techniques: *train_uni, weighting: {method: power, beta: 2}}
  - {label: Direct, techniques: *train_uni, weighting: {method: direct}}
  - {label: Progressive U=1, techniques: *train_uni, weighting: {method: progressive, update_step: 1}}
  - {label: Progressive U=2, techniques: *train_uni, weighting: {method: progressive, update_step: 2}}
comparisons:
  - {name: Direct vs power (K = 1), method: Direct, baseline: power}
