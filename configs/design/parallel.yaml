# Parallel rediscovered (Sec. 8.3): Spherical stays fixed; the second technique projects the light onto
# a plane whose normal is rotated from the light's normal (t = 0, Uniform area) towards the shading
# normal (t = 1, Parallel) by ONE learned global fraction t, initialised halfway (t = 0.5): along t the
# objective has a shallow local minimum near t = -0.1 (so a start at t = 0 stays at Uniform area) and
# its global minimum between 0.5 and 1 (see objective_scan.png).
# Evaluated on held-out pixels: Spherical alone (2 per iteration), Sp+UniArea, Sp+Par, Sp+Learned.
# Run: mislab design configs/design/parallel.yaml
design: plane_orientation
name: parallel-dining-room
seed: 1
threads: 1   # intra-op torch threads; 1 was 3-4x faster than 2 on the shared 2-core machine
scene: {type: dining-room, width: 128, height: 96}
learned: {initial_fraction: 0.5, scan: [-0.5, -0.25, -0.1, 0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5]}
training: {pixel_fraction: 0.5, max_pixels: 4096, samples_per_pixel: 48, steps: 100, learning_rate: 0.05,
           objective: optimal}
evaluation: {samples_per_technique: 20, repeats: 3, max_pixels: 6144, reference_samples_per_technique: 512, chunk_pixels: 1024}
