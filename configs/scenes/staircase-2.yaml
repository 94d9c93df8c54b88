# Staircase II (paper Fig. 6): the same staircase with six small lights, several of them under the
# stairs (occluded from much of the room), so Trained light selection suffers in shadows.
type: staircase-2
width: 160
height: 120
light_count: 6
light_size: 0.25
light_radiance: 30.0
seed: 0
