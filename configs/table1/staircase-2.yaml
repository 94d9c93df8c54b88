# Table 1, Staircase II (paper Fig. 6, Fig. 10, Sec. 8.3): several small lights; Trained + Uniform and
# Trained + NoMax light selection, 20 samples per technique per pixel. Baselines: power Train+Uni and
# power Train+NoMax. The ladder (2..64 samples per technique) reproduces Fig. 10: Direct vs
# Progressive U = 1, 2, 4 and Fan et al. 2006 (batch 8) with either technique skipped.
# Trained uses a 32^3 grid: pbrt-v3's SpatialLightDistribution (the paper's Trained) uses up to 64 voxels
# along the longest axis. Measured on staircase-2 at 96x72, 20 spp: grid 8 -> Direct Train+NoMax 1.9x over
# power Train+Uni, grid 32 -> 3.5x, grid 64 -> 3.2x (and 3x slower training).
name: staircase-2
description: >
  Staircase II: several small area lights; Trained + Uniform and Trained + NoMax light selection
  (spherical point sampling), 20 samples per technique per pixel.
scene: {type: staircase-2, width: 192, height: 144}
seed: 2
budget:
  samples_per_technique: 20
  ladder: [2, 4, 8, 16, 32, 64]
  ladder_methods: [Direct Train+Uni, Progressive U=1 Train+Uni, Progressive U=2 Train+Uni,
                   Progressive U=4 Train+Uni, fan2006 skip Uni, fan2006 skip Train, power Train+Uni]
x-techniques:
  train+uni: &train_uni
    - {type: light, selection: {type: trained, grid: 32}, point: spherical}
    - {type: light, selection: uniform, point: spherical}
  train+nomax: &train_nomax
    - {type: light, selection: {type: trained, grid: 32}, point: spherical}
    - {type: light, selection: {type: nomax, grid: 32}, point: spherical}
methods:
  - {label: power Train+Uni, techniques: *train_uni, weighting: {method: power, beta: 2}}
  - {label: balance Train+Uni, techniques: *train_uni, weighting: {method: balance}}
  - {label: Direct Train+Uni, techniques: *train_uni, weighting: {method: direct}}
  - {label: Progressive U=1 Train+Uni, techniques: *train_uni, weighting: {method: progressive, update_step: 1}}
  - {label: cross-fit Train+Uni, techniques: *train_uni, weighting: {method: cross-fit, folds: 8}}
  - {label: Progressive U=2 Train+Uni, techniques: *train_uni, weighting: {method: progressive, update_step: 2}}
  - {label: Progressive U=4 Train+Uni, techniques: *train_uni, weighting: {method: progressive, update_step: 4}}
  - {label: fan2006 skip Uni, techniques: *train_uni, weighting: {method: fan2006, skip: 1, batch_size: 8}}
  - {label: fan2006 skip Train, techniques: *train_uni, weighting: {method: fan2006, skip: 0, batch_size: 8}}
  - {label: power Train+NoMax, techniques: *train_nomax, weighting: {method: power, beta: 2}}
  - {label: balance Train+NoMax, techniques: *train_nomax, weighting: {method: balance}}
  - {label: Direct Train+NoMax, techniques: *train_nomax, weighting: {method: direct}}
  - {label: Progressive U=1 Train+NoMax, techniques: *train_nomax, weighting: {method: progressive, update_step: 1}}
  - {label: cross-fit Train+NoMax, techniques: *train_nomax, weighting: {method: cross-fit, folds: 8}}
  - {label: Progressive U=2 Train+NoMax, techniques: *train_nomax, weighting: {method: progressive, update_step: 2}}
  - {label: Progressive U=4 Train+NoMax, techniques: *train_nomax, weighting: {method: progressive, update_step: 4}}
  - label: Trained alone
    techniques: [{type: light, selection: {type: trained, grid: 32}, point: spherical}]
    samples_per_technique: 40
    weighting: {method: technique, index: 0}
  - label: NoMax alone
    techniques: [{type: light, selection: {type: nomax, grid: 32}, point: spherical}]
    samples_per_technique: 40
    weighting: {method: technique, index: 0}
comparisons:
  - {name: Direct Train+NoMax vs power Train+Uni, method: Direct Train+NoMax, baseline: power Train+Uni,
     paper: 9.90, paper_equal_time: 8.86, paper_overhead: 0.0993}
  - {name: Direct Train+NoMax vs power Train+NoMax, method: Direct Train+NoMax, baseline: power Train+NoMax,
     paper: 7.83, paper_equal_time: 7.53, paper_overhead: 0.0254}
  - {name: Direct Train+NoMax vs Direct Train+Uni, method: Direct Train+NoMax, baseline: Direct Train+Uni,
     paper: 3.7}
  - {name: Direct Train+Uni vs power Train+Uni, method: Direct Train+Uni, baseline: power Train+Uni, paper: 2.7}
  - {name: Progressive U=1 Train+NoMax vs power Train+Uni, method: Progressive U=1 Train+NoMax,
     baseline: power Train+Uni, paper: 6.68, paper_equal_time: 5.25, paper_overhead: 0.3532}
  - {name: Progressive U=1 Train+NoMax vs power Train+NoMax, method: Progressive U=1 Train+NoMax,
     baseline: power Train+NoMax, paper: 5.29, paper_equal_time: 4.46, paper_overhead: 0.2623}
  - {name: Progressive U=2 Train+NoMax vs power Train+Uni, method: Progressive U=2 Train+NoMax,
     baseline: power Train+Uni, paper: 5.35, paper_equal_time: 4.81, paper_overhead: 0.2407}
  - {name: Progressive U=2 Train+NoMax vs power Train+NoMax, method: Progressive U=2 Train+NoMax,
     baseline: power Train+NoMax, paper: 4.23, paper_equal_time: 4.09, paper_overhead: 0.1573}
  - {name: Progressive U=4 Train+NoMax vs power Train+Uni, method: Progressive U=4 Train+NoMax,
     baseline: power Train+Uni, paper: 3.90, paper_equal_time: 3.82, paper_overhead: 0.1764}
  - {name: Progressive U=4 Train+NoMax vs power Train+NoMax, method: Progressive U=4 Train+NoMax,
     baseline: power Train+NoMax, paper: 3.09, paper_equal_time: 3.25, paper_overhead: 0.0973}
  - {name: balance Train+Uni vs power Train+Uni, method: balance Train+Uni, baseline: power Train+Uni}
  - {name: cross-fit Train+Uni vs power Train+Uni, method: cross-fit Train+Uni, baseline: power Train+Uni}
  - {name: cross-fit Train+NoMax vs power Train+NoMax, method: cross-fit Train+NoMax, baseline: power Train+NoMax}
  - {name: cross-fit Train+NoMax vs power Train+Uni, method: cross-fit Train+NoMax, baseline: power Train+Uni}
