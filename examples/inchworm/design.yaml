# voxfab design file (schema: docs/design-file.md)
beam: {length_mm: 25.0, voxel_length_mm: 5.0, layers: 3, width_mm: 4.8, layer_height_mm: 0.3}
levels: [-2, -1, -1, 3, 3]
field: {magnitude_mT: 70.0, angle_deg: 90.0}
material: {shear_modulus_kPa: 300.5, poisson: 0.495, stiffness: uniaxial, magnetization_kA_m: 70.7,
  m_calibration: null, density_kg_m3: null, gravity: false}
boundary: inchworm_half
name: inchworm_half-5mm
target: {name: inchworm_half}
fitness: 0.006651945219945591
converged: true
method: exhaustive
seed: 0
search:
  method: exhaustive
  space_size: 16807
  evaluations: 16807
  wall_s: 22.76
  generations: null
  population: null
  fitness_mode: arc_length
  nodes: 101
  batch_size: 2048
  history:
    gen: [1, 2, 3, 4, 5, 6, 7, 8, 9]
    best: [0.00782068, 0.00665195, 0.00665195, 0.00665195, 0.00665195, 0.00665195,
      0.00665195, 0.00665195, 0.00665195]
    mean: [0.219363, 0.220841, 0.226733, 0.237227, 0.252485, 0.268221, 0.279085, 0.269939,
      0.380827]
    evals: [2048, 4096, 6144, 8192, 10240, 12288, 14336, 16384, 16807]
tool_version: 0.1.0
schema_version: 1
