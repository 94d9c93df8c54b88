# Table-1-style experiment on a scene of your own (type: mesh, the scene of configs/scenes/mesh-example.yaml):
# a room lit by an emissive icosahedron lamp (20 triangle emitters) and a rectangular window light
# (2 triangle emitters). Direct (optimal weights) against the power heuristic, for the point samplers
# Spherical (Arvo's spherical triangles), Uniform area and Parallel on triangles; Power light selection
# over the 22 emitters. 40 light samples per pixel everywhere. Rendered by the torch path (triangle
# emitters have no compiled form yet).
name: mesh-example
description: >
  Mesh example (room + emissive triangle-mesh lamp): Spherical alone (40) vs Parallel + Spherical and
  Uniform area + Spherical (20 + 20 per pixel), Direct vs power.
scene:
  type: mesh
  width: 96
  height: 72
  meshes:
    - file: ../../mislab/scenes/data/mesh_example/room.obj
      materials:
        floor: {albedo: [0.55, 0.45, 0.35]}
        walls: {albedo: [0.7, 0.7, 0.7]}
        wood: {albedo: [0.5, 0.35, 0.2], exponent: 20}
    - file: ../../mislab/scenes/data/mesh_example/lamp.ply
      radiance: [30, 27, 22]
  lights:
    - {center: [-1.98, 1.5, -0.6], normal: [1, 0, 0], size: [0.8, 0.6], radiance: [3, 3, 3.5]}
  camera: {position: [0, 1.4, 3.4], look_at: [0, 0.9, -0.6], vertical_fov: 60}
seed: 5
budget:
  samples_per_technique: 20
  ladder: [2, 4, 8, 16]
  ladder_methods: [Spherical alone, power Par+Sp, Direct Par+Sp, power UniArea+Sp, Direct UniArea+Sp]
x-techniques:
  par+sp: &par_sp
    - {type: light, selection: power, point: parallel}
    - {type: light, selection: power, point: spherical}
  uni+sp: &uni_sp
    - {type: light, selection: power, point: uniform-area}
    - {type: light, selection: power, point: spherical}
methods:
  - label: Spherical alone
    techniques: [{type: light, selection: power, point: spherical}]
    samples_per_technique: 40
    weighting: {method: technique, index: 0}
  - label: Uniform area alone
    techniques: [{type: light, selection: power, point: uniform-area}]
    samples_per_technique: 40
    weighting: {method: technique, index: 0}
  - {label: power Par+Sp, techniques: *par_sp, weighting: {method: power, beta: 2}}
  - {label: Direct Par+Sp, techniques: *par_sp, weighting: {method: direct}}
  - {label: power UniArea+Sp, techniques: *uni_sp, weighting: {method: power, beta: 2}}
  - {label: Direct UniArea+Sp, techniques: *uni_sp, weighting: {method: direct}}
comparisons:
  - {name: Direct Par+Sp vs power Par+Sp, method: Direct Par+Sp, baseline: power Par+Sp}
  - {name: Direct Par+Sp vs Spherical alone, method: Direct Par+Sp, baseline: Spherical alone}
  - {name: Direct UniArea+Sp vs power UniArea+Sp, method: Direct UniArea+Sp, baseline: power UniArea+Sp}
  - {name: Direct UniArea+Sp vs Uniform area alone, method: Direct UniArea+Sp, baseline: Uniform area alone}
  - {name: Spherical alone vs Uniform area alone, method: Spherical alone, baseline: Uniform area alone}
