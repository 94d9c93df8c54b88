# NoMax rediscovered (Sec. 8.3): Trained light selection stays fixed; a second technique with a free
# per-cell, per-light selection table (initialised at Uniform, NOT at NoMax) is trained so that the
# optimal-weight variance of {Trained, learned} is minimal on training pixels. Evaluated on held-out
# pixels like a rendering experiment (the methods below, 20 samples per technique) against
# Trained+Uniform and Trained+NoMax. Run: mislab design configs/design/nomax.yaml
design: light_selection
name: nomax-staircase-2
seed: 1
threads: 1   # intra-op torch threads; 1 was 3-4x faster than 2 on the shared 2-core machine
scene: {type: staircase-2, width: 128, height: 96}
x-techniques:   # one instance per spec: the SAME Trained table in training and evaluation (its seed pinned)
  trained: &trained {type: light, selection: {type: trained, grid: 8, training_samples: 64, floor: 0.001, seed: 2},
                     point: spherical}
  nomax: &nomax {type: light, selection: {type: nomax, grid: 8, training_samples: 64, floor: 0.001, seed: 2},
                 point: spherical}
  uniform: &uniform {type: light, selection: uniform, point: spherical}
  learned: &learned {type: light, selection: {type: learned, grid: 8}, point: spherical}
learned: {technique: *learned, init: uniform}
training:
  proposal: [*trained, *uniform]   # the training samples: equal-count mixture of these
  fixed: [*trained]                # the learned table is trained next to these
  pixel_fraction: 0.5
  max_pixels: 4096
  held_out_pixels: 6144
  samples_per_pixel: 64
  steps: 200
  learning_rate: 0.1
  objective: optimal
budget: {samples_per_technique: 20, equal_time: true}
methods:
  - {label: Direct Train+Uni, techniques: [*trained, *uniform], weighting: {method: direct}}
  - {label: Direct Train+NoMax, techniques: [*trained, *nomax], weighting: {method: direct}}
  - {label: Direct Train+Learned, techniques: [*trained, *learned], weighting: {method: direct}}
  - {label: power Train+Uni, techniques: [*trained, *uniform], weighting: {method: power, beta: 2}}
comparisons:
  - {name: learned-vs-nomax, method: Direct Train+Learned, baseline: Direct Train+NoMax}
  - {name: learned-vs-uniform, method: Direct Train+Learned, baseline: Direct Train+Uni}
  - {name: nomax-vs-uniform, method: Direct Train+NoMax, baseline: Direct Train+Uni, paper: 3.7}
  - {name: learned-vs-power, method: Direct Train+Learned, baseline: power Train+Uni}
