# Many techniques (issue 13): the staircase room with 16 small ceiling lights (staircase-many), each light
# sampled by two single-light techniques, spherical and uniform-area point sampling, adjacent: N = 32
# techniques, n_i = 1, K = 8 iterations. Techniques of different lights never overlap in direction, so
# <A> (Eq. 10) is block-diagonal in the pairs: direct-block B = 2 (mislab.estimators.blockwise) keeps
# all of it (the optimum, at N B instead of N^2/2 products per sample), B = 3 cuts pairs, B = 1 is the
# diagonal (no coupling between a light's two samplers). Measured on the same samples by
# scripts/bench_many_techniques.py --pairs: variance / Direct 1.00 (B = 2, 4, 8), 1.98 (B = 1),
# 3.81 power, 1.97 balance; estimator CPU time 0.48 x Direct's (B = 2).
# No weight maps: 32 or 64 panels per method are unreadable (and cost ~6 s of plotting per method).
name: staircase-many-32
description: >
  staircase-many with 16 ceiling lights, each sampled by a spherical and a uniform-area single-light
  technique: N = 32; power, balance, Direct, block-diagonal Direct (B = 1, 2, 3) and cross-fit.
scene: {type: staircase-many, light_count: 16, width: 96, height: 72}
seed: 6
budget:
  samples_per_technique: 8
  ladder: [2, 4, 8]
  ladder_methods: [power, Direct, direct-block B=2]
x-techniques:
  light-pairs: &pairs
    - {type: single-light, light: 0, point: spherical}
    - {type: single-light, light: 0, point: uniform-area}
    - {type: single-light, light: 1, point: spherical}
    - {type: single-light, light: 1, point: uniform-area}
    - {type: single-light, light: 2, point: spherical}
    - {type: single-light, light: 2, point: uniform-area}
    - {type: single-light, light: 3, point: spherical}
    - {type: single-light, light: 3, point: uniform-area}
    - {type: single-light, light: 4, point: spherical}
    - {type: single-light, light: 4, point: uniform-area}
    - {type: single-light, light: 5, point: spherical}
    - {type: single-light, light: 5, point: uniform-area}
    - {type: single-light, light: 6, point: spherical}
    - {type: single-light, light: 6, point: uniform-area}
    - {type: single-light, light: 7, point: spherical}
    - {type: single-light, light: 7, point: uniform-area}
    - {type: single-light, light: 8, point: spherical}
    - {type: single-light, light: 8, point: uniform-area}
    - {type: single-light, light: 9, point: spherical}
    - {type: single-light, light: 9, point: uniform-area}
    - {type: single-light, light: 10, point: spherical}
    - {type: single-light, light: 10, point: uniform-area}
    - {type: single-light, light: 11, point: spherical}
    - {type: single-light, light: 11, point: uniform-area}
    - {type: single-light, light: 12, point: spherical}
    - {type: single-light, light: 12, point: uniform-area}
    - {type: single-light, light: 13, point: spherical}
    - {type: single-light, light: 13, point: uniform-area}
    - {type: single-light, light: 14, point: spherical}
    - {type: single-light, light: 14, point: uniform-area}
    - {type: single-light, light: 15, point: spherical}
    - {type: single-light, light: 15, point: uniform-area}
methods:
  - {label: power, techniques: *pairs, weighting: {method: power, beta: 2}, weight_map: false}
  - {label: balance, techniques: *pairs, weighting: {method: balance}, weight_map: false}
  - {label: Direct, techniques: *pairs, weighting: {method: direct}, weight_map: false}
  - {label: direct-block B=2, techniques: *pairs, weighting: {method: direct-block, block_size: 2}, weight_map: false}
  - {label: direct-block B=3, techniques: *pairs, weighting: {method: direct-block, block_size: 3}, weight_map: false}
  - {label: direct-block B=1, techniques: *pairs, weighting: {method: direct-block, block_size: 1}, weight_map: false}
  - {label: cross-fit, techniques: *pairs, weighting: {method: cross-fit, folds: 8}, weight_map: false}
comparisons:
  - {name: Direct vs power, method: Direct, baseline: power}
  - {name: Direct vs balance, method: Direct, baseline: balance}
  - {name: direct-block B=2 vs power, method: direct-block B=2, baseline: power}
  - {name: direct-block B=2 vs Direct, method: direct-block B=2, baseline: Direct}
  - {name: direct-block B=3 vs Direct, method: direct-block B=3, baseline: Direct}
  - {name: direct-block B=1 vs Direct, method: direct-block B=1, baseline: Direct}
  - {name: cross-fit vs power, method: cross-fit, baseline: power}
