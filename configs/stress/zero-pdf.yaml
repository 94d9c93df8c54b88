# Stress: regions where every technique but one has pdf 0. Technique 1 samples only light 0
# (single-light); technique 2 selects any light uniformly. At every sample on lights 1..L-1 the
# single-light pdf is 0, and where light 0 is behind the surface it cannot sample at all (its pdf is
# 0 everywhere at that point: a technique with pdf 0 everywhere for that problem).
name: stress-zero-pdf
stress: zero pdf (single-light + uniform selection)
scene: {type: staircase-2, width: 96, height: 72}
seed: 14
budget: {samples_per_technique: 8, ladder: [2, 8, 16], equal_time: false}
x-techniques:
  single+uni: &single_uni
    - {type: single-light, light: 0, point: spherical}
    - {type: light, selection: uniform, point: spherical}
methods:
  - {label: balance, techniques: *single_uni, weighting: {method: balance}}
  - {label: power, techniques: *single_uni, weighting: {method: power, beta: 2}}
  - {label: Direct, techniques: *single_uni, weighting: {method: direct}}
  - {label: Progressive U=1, techniques: *single_uni, weighting: {method: progressive, update_step: 1}}
  - {label: Progressive U=2, techniques: *single_uni, weighting: {method: progressive, update_step: 2}}
comparisons:
  - {name: Direct vs power (zero pdf), method: Direct, baseline: power}
