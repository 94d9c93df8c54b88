# Past the paper: the plane orientation of the learned plane-projection sampler is learned PER REGION
# (one fraction t per cell of a 4x4x4 grid over the scene), initialised halfway (t = 0.5), next to
# Spherical. Same evaluation as parallel.yaml (held-out pixels, fresh samples, Direct estimator).
# Run: mislab design configs/design/parallel_regions.yaml
design: plane_orientation
name: parallel-regions-dining-room
seed: 1
threads: 1   # intra-op torch threads; 1 was 3-4x faster than 2 on the shared 2-core machine
scene: {type: dining-room, width: 128, height: 96}
x-techniques:
  spherical: &spherical {type: light, selection: uniform, point: spherical}
  uniform-area: &uniform-area {type: light, selection: uniform, point: uniform-area}
  parallel: &parallel {type: light, selection: uniform, point: parallel}
  learned: &learned {type: learned-plane, selection: uniform, initial_fraction: 0.5, regions: 4}
learned: {technique: *learned}
training:
  proposal: [*spherical, *uniform-area, *parallel]
  fixed: [*spherical]
  pixel_fraction: 0.5
  max_pixels: 4096
  held_out_pixels: 6144
  samples_per_pixel: 48
  steps: 100
  learning_rate: 0.05
  objective: optimal
budget: {samples_per_technique: 20, equal_time: true}
methods:
  - {label: Spherical alone, techniques: [*spherical], counts: [2], weighting: {method: balance}}
  - {label: Direct Sp+UniArea, techniques: [*spherical, *uniform-area], weighting: {method: direct}}
  - {label: Direct Sp+Par, techniques: [*spherical, *parallel], weighting: {method: direct}}
  - {label: Direct Sp+Learned, techniques: [*spherical, *learned], weighting: {method: direct}}
comparisons:
  - {name: learned-vs-parallel, method: Direct Sp+Learned, baseline: Direct Sp+Par}
  - {name: learned-vs-spherical, method: Direct Sp+Learned, baseline: Spherical alone}
  - {name: parallel-vs-spherical, method: Direct Sp+Par, baseline: Spherical alone, paper: 2.12}
