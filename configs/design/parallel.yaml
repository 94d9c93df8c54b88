# Parallel rediscovered (Sec. 8.3): Spherical stays fixed; the second technique projects the light onto
# a plane whose normal is rotated from the light's normal (t = 0, Uniform area) towards the shading
# normal (t = 1, Parallel) by ONE learned global fraction t, initialised at Uniform area (t = 0).
# Evaluated on held-out pixels: Spherical alone (2 per iteration), Sp+UniArea, Sp+Par, Sp+Learned.
# Run: mislab design configs/design/parallel.yaml
design: plane_orientation
name: parallel-dining-room
seed: 1
scene: {type: dining-room, width: 128, height: 96}
learned: {initial_fraction: 0.0}
training: {pixel_fraction: 0.5, max_pixels: 4096, samples_per_pixel: 48, steps: 150, learning_rate: 0.05,
           objective: optimal}
evaluation: {samples_per_technique: 20, max_pixels: 6144, reference_samples_per_technique: 512, chunk_pixels: 1024}
