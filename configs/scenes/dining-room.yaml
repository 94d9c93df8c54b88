# Dining room (paper Fig. 8): table, four chairs (tilted backrests), sideboard and walls under one
# large rectangular ceiling light.
type: dining-room
width: 160
height: 120
light_width: 1.4
light_depth: 0.9
light_height: 2.3
light_radiance: 4.0
