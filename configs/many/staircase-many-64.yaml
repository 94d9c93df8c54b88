# Many techniques (issue 13): the staircase room with 63 small ceiling lights (staircase-many), one
# single-light technique per light plus BSDF sampling: N = 64 techniques, n_i = 1, K = 8 iterations.
# Direct solves an 64 x 64 system per pixel; direct-block (mislab.estimators.blockwise) keeps only the
# diagonal blocks of <A> (block_size techniques each) and applies Eq. 16 with that alpha -- the
# variance it loses and the time it saves are the comparisons below and scripts/bench_many_techniques.py
# (same samples, 256 pixels x 8 replicas: variance / Direct 1.000 for B = 1..16, power 1.003, balance 1.54;
# estimator CPU time 0.36-0.48 x Direct's: the BSDF technique barely couples the lights here).
# No weight maps: 32 or 64 panels per method are unreadable (and cost ~6 s of plotting per method).
name: staircase-many-64
description: >
  staircase-many with 63 ceiling lights; N = 64 techniques (one single-light technique per
  light, spherical point sampling, plus BSDF); power, balance, Direct and block-diagonal Direct.
scene: {type: staircase-many, light_count: 63, columns: 9, width: 96, height: 72}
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
    - {type: single-light, light: 31, point: spherical}
    - {type: single-light, light: 32, point: spherical}
    - {type: single-light, light: 33, point: spherical}
    - {type: single-light, light: 34, point: spherical}
    - {type: single-light, light: 35, point: spherical}
    - {type: single-light, light: 36, point: spherical}
    - {type: single-light, light: 37, point: spherical}
    - {type: single-light, light: 38, point: spherical}
    - {type: single-light, light: 39, point: spherical}
    - {type: single-light, light: 40, point: spherical}
    - {type: single-light, light: 41, point: spherical}
    - {type: single-light, light: 42, point: spherical}
    - {type: single-light, light: 43, point: spherical}
    - {type: single-light, light: 44, point: spherical}
    - {type: single-light, light: 45, point: spherical}
    - {type: single-light, light: 46, point: spherical}
    - {type: single-light, light: 47, point: spherical}
    - {type: single-light, light: 48, point: spherical}
    - {type: single-light, light: 49, point: spherical}
    - {type: single-light, light: 50, point: spherical}
    - {type: single-light, light: 51, point: spherical}
    - {type: single-light, light: 52, point: spherical}
    - {type: single-light, light: 53, point: spherical}
    - {type: single-light, light: 54, point: spherical}
    - {type: single-light, light: 55, point: spherical}
    - {type: single-light, light: 56, point: spherical}
    - {type: single-light, light: 57, point: spherical}
    - {type: single-light, light: 58, point: spherical}
    - {type: single-light, light: 59, point: spherical}
    - {type: single-light, light: 60, point: spherical}
    - {type: single-light, light: 61, point: spherical}
    - {type: single-light, light: 62, point: spherical}
methods:
  - {label: power, techniques: *per_light, weighting: {method: power, beta: 2}, weight_map: false}
  - {label: balance, techniques: *per_light, weighting: {method: balance}, weight_map: false}
  - {label: Direct, techniques: *per_light, weighting: {method: direct}, weight_map: false}
  - {label: direct-block B=8, techniques: *per_light, weighting: {method: direct-block, block_size: 8}, weight_map: false}
  - {label: direct-block B=1, techniques: *per_light, weighting: {method: direct-block, block_size: 1}, weight_map: false}
comparisons:
  - {name: Direct vs power, method: Direct, baseline: power}
  - {name: Direct vs balance, method: Direct, baseline: balance}
  - {name: direct-block B=8 vs power, method: direct-block B=8, baseline: power}
  - {name: direct-block B=8 vs Direct, method: direct-block B=8, baseline: Direct}
  - {name: direct-block B=1 vs Direct, method: direct-block B=1, baseline: Direct}
