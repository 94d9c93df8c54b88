# A scene of your own from mesh files (type: mesh): a room (room.obj, three OBJ material groups mapped
# by name) lit by an emissive triangle-mesh lamp (lamp.ply: an icosahedron, 20 triangle emitters) and a
# rectangular "window" light (2 more triangle emitters: with an emissive mesh every emitter is a triangle).
# The meshes are made by scripts/make_mesh_example.py; paths are relative to this file.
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
