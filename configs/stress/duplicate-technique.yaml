# Stress: a technique that is a duplicate of another (Trained twice: identical pdf columns, so the
# technique matrix A is exactly singular; optimal weights are then not unique, Appendix C).
name: stress-duplicate-technique
stress: duplicate technique (Trained + Trained)
scene: {type: staircase-1, width: 96, height: 72}
seed: 12
budget: {samples_per_technique: 8, ladder: [2, 8, 16], equal_time: false}
x-techniques:
  train+train: &train_train
    - {type: light, selection: {type: trained, grid: 32}, point: spherical}
    - {type: light, selection: {type: trained, grid: 32}, point: spherical}
methods:
  - {label: balance, techniques: *train_train, weighting: {method: balance}}
  - {label: power, techniques: *train_train, weighting: {method: power, beta: 2}}
  - {label: Direct, techniques: *train_train, weighting: {method: direct}}
  - {label: Progressive U=1, techniques: *train_train, weighting: {method: progressive, update_step: 1}}
  - {label: Progressive U=2, techniques: *train_train, weighting: {method: progressive, update_step: 2}}
comparisons:
  - {name: Direct vs balance (duplicate), method: Direct, baseline: balance}
