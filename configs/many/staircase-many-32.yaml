# Many techniques (issue 13): the staircase room with 31 small ceiling lights (staircase-many), one
# single-light technique per light plus BSDF sampling: N = 32 techniques, n_i = 1, K = 8 iterations.
# Direct solves an 32 x 32 system per pixel; direct-block (mislab.estimators.blockwise) keeps only the
# diagonal blocks of <A> (block_size techniques each) and applies Eq. 16 with that alpha -- the
# variance it loses and the time it saves are the comparisons below and scripts/bench_many_techniques.py.
# No weight maps: 32 or 64 panels per method are unreadable (and cost ~6 s of plotting per method).
name: staircase-many-32
description: >
  staircase-many with 31 ceiling lights; N = 32 techniques (one single-light technique per
  light, spherical point sampling, plus BSDF); power, balance, Direct and block-diagonal Direct.
scene: {type: staircase-many, light_count: 31, columns: 8, width: 96, height: 72}
seed: 6
budget:
  samples_per_technique: 8
  ladder: [2, 4, 8]
  ladder_methods: [power, Direct, direct-block B=8]
x-techniques:
  per-light: &per_light
    - {type: bsdf}
    - {type: single-light, light: 0, point: spherical}
    - {type: single-light, light: 1, point: spherical}
    - {type: single-light, light: 2, point: spherical}
    - {type: single-light, light: 3, point: spherical}
    - {type: single-light, light: 4, point: spherical}
    - {type: single-light, light: 5, point: spherical}
    - {type: single-light, light: 6, point: spherical}
    - {type: single-light, light: 7, point: spherical}
    - {type: single-light, light: 8, point: spherical}
    - {type: single-light, light: 9, point: spherical}
    - {type: single-light, light: 10, point: spherical}
    - {type: single-light, light: 11, point: spherical}
    - {type: single-light, light: 12, point: spherical}
    - {type: single-light, light: 13, point: spherical}
    - {type: single-light, light: 14, point: spherical}
    - {type: single-light, light: 15, point: spherical}
    - {type: single-light, light: 16, point: spherical}
    - {type: single-light, light: 17, point: spherical}
    - {type: single-light, light: 18, point: spherical}
    - {type: single-light, light: 19, point: spherical}
    - {type: single-light, light: 20, point: spherical}
    - {type: single-light, light: 21, point: spherical}
    - {type: single-light, light: 22, point: spherical}
    - {type: single-light, light: 23, point: spherical}
    - {type: single-light, light: 24, point: spherical}
    - {type: single-light, light: 25, point: spherical}
    - {type: single-light, light: 26, point: spherical}
    - {type: single-light, light: 27, point: spherical}
    - {type: single-light, light: 28, point: spherical}
    - {type: single-light, light: 29, point: spherical}
    - {type: single-light, light: 30, point: spherical}
methods:
  - {label: power, techniques: *per_light, weighting: {method: power, beta: 2}, weight_map: false}
  - {label: balance, techniques: *per_light, weighting: {method: balance}, weight_map: false}
  - {label: Direct, techniques: *per_light, weighting: {method: direct}, weight_map: false}
  - {label: direct-block B=8, techniques: *per_light, weighting: {method: direct-block, block_size: 8}, weight_map: false}
  - {label: direct-block B=1, techniques: *per_light, weighting: {method: direct-block, block_size: 1}, weight_map: false}
  - {label: cross-fit, techniques: *per_light, weighting: {method: cross-fit, folds: 8}, weight_map: false}
comparisons:
  - {name: Direct vs power, method: Direct, baseline: power}
  - {name: Direct vs balance, method: Direct, baseline: balance}
  - {name: direct-block B=8 vs power, method: direct-block B=8, baseline: power}
  - {name: direct-block B=8 vs Direct, method: direct-block B=8, baseline: Direct}
  - {name: direct-block B=1 vs Direct, method: direct-block B=1, baseline: Direct}
  - {name: cross-fit vs power, method: cross-fit, baseline: power}
