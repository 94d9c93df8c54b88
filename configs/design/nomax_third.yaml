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
point: spherical
trained: {grid: 8, training_samples: 64, floor: 0.001}
learned: {init: uniform, third_technique: true}
training: {pixel_fraction: 0.5, max_pixels: 4096, samples_per_pixel: 64, steps: 200, learning_rate: 0.1,
           objective: optimal}
evaluation: {samples_per_technique: 20, repeats: 3, max_pixels: 6144, reference_samples_per_technique: 512, chunk_pixels: 1024}
