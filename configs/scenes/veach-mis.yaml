# Veach's MIS scene (paper Fig. 9): four plates of increasing glossiness (normalized Phong),
# four lights of increasing size and equal power.
type: veach-mis
width: 160
height: 120
exponents: [20, 100, 500, 5000]
light_sizes: [0.05, 0.15, 0.45, 1.2]
light_power: 1.5
