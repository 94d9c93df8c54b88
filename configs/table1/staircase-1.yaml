# Table 1, Staircase I (paper Fig. 1, Sec. 8.3): exactly two small lights, Trained + Uniform light
# selection, 20 samples per technique per pixel (n_i = 1, K = 20). Baseline: power heuristic.
# Trained uses a 32^3 grid: pbrt-v3's SpatialLightDistribution (the paper's Trained) uses up to 64 voxels
# along the longest axis. Measured on staircase-2 at 96x72, 20 spp: grid 8 -> Direct Train+NoMax 1.9x over
# power Train+Uni, grid 32 -> 3.5x, grid 64 -> 3.2x (and 3x slower training).
name: staircase-1
description: >
  Staircase I: two small area lights; Trained + Uniform light selection (spherical point sampling),
  20 samples per technique per pixel. Baseline: power heuristic (beta = 2) Train+Uni.
scene: {type: staircase-1, width: 192, height: 144}
seed: 1
budget:
  samples_per_technique: 20
  ladder: [2, 4, 8, 16, 32]
  ladder_methods: [power Train+Uni, balance Train+Uni, Direct Train+Uni, Progressive U=1 Train+Uni,
                   Progressive U=2 Train+Uni, Progressive U=4 Train+Uni]
x-techniques:
  train+uni: &train_uni
    - {type: light, selection: {type: trained, grid: 32}, point: spherical}
    - {type: light, selection: uniform, point: spherical}
methods:
  - {label: power Train+Uni, techniques: *train_uni, weighting: {method: power, beta: 2}}
  - {label: balance Train+Uni, techniques: *train_uni, weighting: {method: balance}}
  - {label: Direct Train+Uni, techniques: *train_uni, weighting: {method: direct}}
  - {label: Progressive U=1 Train+Uni, techniques: *train_uni, weighting: {method: progressive, update_step: 1}}
  - {label: cross-fit Train+Uni, techniques: *train_uni, weighting: {method: cross-fit, folds: 8}}
  - {label: Progressive U=2 Train+Uni, techniques: *train_uni, weighting: {method: progressive, update_step: 2}}
  - {label: Progressive U=4 Train+Uni, techniques: *train_uni, weighting: {method: progressive, update_step: 4}}
  - label: Trained alone
    techniques: [{type: light, selection: {type: trained, grid: 32}, point: spherical}]
    samples_per_technique: 40
    weighting: {method: technique, index: 0}
comparisons:
  - {name: Direct vs power Train+Uni, method: Direct Train+Uni, baseline: power Train+Uni,
     paper: 9.56, paper_equal_time: 8.89, paper_overhead: 0.0620}
  - {name: Progressive U=1 vs power Train+Uni, method: Progressive U=1 Train+Uni, baseline: power Train+Uni,
     paper: 4.37, paper_equal_time: 3.01, paper_overhead: 0.3302}
  - {name: Progressive U=2 vs power Train+Uni, method: Progressive U=2 Train+Uni, baseline: power Train+Uni,
     paper: 3.42, paper_equal_time: 2.76, paper_overhead: 0.1932}
  - {name: Progressive U=4 vs power Train+Uni, method: Progressive U=4 Train+Uni, baseline: power Train+Uni,
     paper: 2.33, paper_equal_time: 2.03, paper_overhead: 0.1244}
  - {name: balance vs power Train+Uni, method: balance Train+Uni, baseline: power Train+Uni}
  - {name: Direct Train+Uni vs Trained alone (40), method: Direct Train+Uni, baseline: Trained alone}
  - {name: cross-fit Train+Uni vs power Train+Uni, method: cross-fit Train+Uni, baseline: power Train+Uni}
