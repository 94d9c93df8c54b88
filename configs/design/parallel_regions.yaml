# Past the paper: the plane orientation of the learned plane-projection sampler is learned PER REGION
# (one fraction t per cell of a 4x4x4 grid over the scene), initialised halfway (t = 0.5), next to
# Spherical. Same evaluation as parallel.yaml (held-out pixels, fresh samples, Direct estimator).
# Run: mislab design configs/design/parallel_regions.yaml
design: plane_orientation
name: parallel-regions-dining-room
seed: 1
threads: 1   # intra-op torch threads; 1 was 3-4x faster than 2 on the shared 2-core machine
scene: {type: dining-room, width: 128, height: 96}
learned: {initial_fraction: 0.5, regions: 4}
training: {pixel_fraction: 0.5, max_pixels: 4096, samples_per_pixel: 48, steps: 100, learning_rate: 0.05,
           objective: optimal}
evaluation: {samples_per_technique: 20, repeats: 3, max_pixels: 6144, reference_samples_per_technique: 512, chunk_pixels: 1024}
