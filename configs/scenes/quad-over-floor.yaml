# One rectangular light over an unoccluded Lambertian floor: exact radiance by Lambert's formula.
type: quad-over-floor
width: 96
height: 72
light_width: 1.0
light_depth: 0.6
light_height: 1.0
tilt: 30.0
light_radiance: [5.0, 5.0, 5.0]
floor_albedo: [0.7, 0.7, 0.7]
