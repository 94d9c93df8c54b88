# Parallel rediscovered (Sec. 8.3): Spherical stays fixed; the second technique projects the light onto
# a plane whose normal is rotated from the light's normal (t = 0, Uniform area) towards the shading
# normal (t = 1, Parallel) by ONE learned global fraction t, initialised halfway (t = 0.5): along t the
# objective has a shallow local minimum near t = -0.1 (so a start at t = 0 stays at Uniform area) and
# its global minimum between 0.5 and 1 (see objective_scan.png).
# Evaluated on held-out pixels like a rendering experiment: Spherical alone (2 per iteration),
# Sp+UniArea, Sp+Par, Sp+Learned. Run: mislab design configs/design/parallel.yaml
design: plane_orientation
name: parallel-dining-room
seed: 1
threads: 1   # intra-op torch threads; 1 was 3-4x faster than 2 on the shared 2-core machine
scene: {type: dining-room, width: 128, height: 96}
x-techniques:
  spherical: &spherical {type: light, selection: uniform, point: spherical}
  uniform-area: &uniform-area {type: light, selection: uniform, point: uniform-area}
  parallel: &parallel {type: light, selection: uniform, point: parallel}
  learned: &learned {type: learned-plane, selection: uniform, initial_fraction: 0.5}
learned:
  technique: *learned
  scan: [-0.5, -0.25, -0.1, 0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5]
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
