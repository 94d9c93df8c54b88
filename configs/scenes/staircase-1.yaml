# Staircase I (paper Fig. 1): floating-slab staircase, exactly two small area lights.
type: staircase-1
width: 160
height: 120
light_size: 0.3
light_radiance: 30.0
