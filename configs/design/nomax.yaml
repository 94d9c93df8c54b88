# NoMax rediscovered (Sec. 8.3): Trained light selection stays fixed; a second technique with a free
# per-cell, per-light selection table (initialised at Uniform, NOT at NoMax) is trained so that the
# optimal-weight variance of {Trained, learned} is minimal on training pixels. Evaluated on held-out
# pixels against Trained+Uniform and Trained+NoMax (Direct estimator, 20 samples per technique).
# Run: mislab design configs/design/nomax.yaml
design: light_selection
name: nomax-staircase-2
seed: 1
threads: 1   # intra-op torch threads; 1 was 3-4x faster than 2 on the shared 2-core machine
scene: {type: staircase-2, width: 128, height: 96}
point: spherical
trained: {grid: 8, training_samples: 64, floor: 0.001}
learned: {init: uniform}
training: {pixel_fraction: 0.5, max_pixels: 4096, samples_per_pixel: 64, steps: 200, learning_rate: 0.1,
           objective: optimal}
evaluation: {samples_per_technique: 20, repeats: 3, max_pixels: 6144, reference_samples_per_technique: 512, chunk_pixels: 1024}
