# Past the paper: a THIRD light-selection technique. Trained and NoMax both stay fixed; a free per-cell,
# per-light table (initialised at Uniform) is trained next to them for the optimal-weight variance of
# {Trained, NoMax, learned}. Equal samples (3 per iteration): against Trained+NoMax (2+1), Trained+Uni
# (2+1) and the hand-designed triple Trained+NoMax+Uniform (1+1+1), held-out pixels, Direct estimator.
# Run: mislab design configs/design/nomax_third.yaml
design: light_selection
name: nomax-third-staircase-2
seed: 1
threads: 1   # intra-op torch threads; 1 was 3-4x faster than 2 on the shared 2-core machine
scene: {type: staircase-2, width: 128, height: 96}
x-techniques:   # one instance per spec: the SAME Trained / NoMax tables in training and evaluation
  trained: &trained {type: light, selection: {type: trained, grid: 8, training_samples: 64, floor: 0.001, seed: 2},
                     point: spherical}
  nomax: &nomax {type: light, selection: {type: nomax, grid: 8, training_samples: 64, floor: 0.001, seed: 2},
                 point: spherical}
  uniform: &uniform {type: light, selection: uniform, point: spherical}
  learned: &learned {type: light, selection: {type: learned, grid: 8}, point: spherical}
learned: {technique: *learned, init: uniform}
training:
  proposal: [*trained, *uniform]
  fixed: [*trained, *nomax]        # the third technique: trained next to Trained AND NoMax
  pixel_fraction: 0.5
  max_pixels: 4096
  held_out_pixels: 6144
  samples_per_pixel: 64
  steps: 200
  learning_rate: 0.1
  objective: optimal
budget: {samples_per_technique: 20, equal_time: true}
methods:   # equal samples: 3 per iteration for every method
  - {label: Direct Train+Uni, techniques: [*trained, *uniform], counts: [2, 1], weighting: {method: direct}}
  - {label: Direct Train+NoMax, techniques: [*trained, *nomax], counts: [2, 1], weighting: {method: direct}}
  - {label: Direct Train+NoMax+Uni, techniques: [*trained, *nomax, *uniform], weighting: {method: direct}}
  - {label: Direct Train+NoMax+Learned, techniques: [*trained, *nomax, *learned], weighting: {method: direct}}
  - {label: power Train+Uni, techniques: [*trained, *uniform], counts: [2, 1], weighting: {method: power, beta: 2}}
comparisons:
  - {name: learned-vs-nomax, method: Direct Train+NoMax+Learned, baseline: Direct Train+NoMax}
  - {name: learned-vs-uniform, method: Direct Train+NoMax+Learned, baseline: Direct Train+Uni}
  - {name: nomax-vs-uniform, method: Direct Train+NoMax, baseline: Direct Train+Uni, paper: 3.7}
  - {name: learned-vs-power, method: Direct Train+NoMax+Learned, baseline: power Train+Uni}
  - {name: learned-vs-nomax-uniform, method: Direct Train+NoMax+Learned, baseline: Direct Train+NoMax+Uni}
