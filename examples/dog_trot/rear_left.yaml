# voxfab design file (schema: docs/design-file.md)
beam: {length_mm: 20.0, voxel_length_mm: 3.3333333333333335, layers: 2, width_mm: 4.8,
  layer_height_mm: 0.3}
levels: [1, -1, 0, 1, -2, 1]
field: {magnitude_mT: 75.0, angle_deg: -90.0}
material: {shear_modulus_kPa: 300.5, poisson: 0.495, stiffness: uniaxial, magnetization_kA_m: 70.7,
  m_calibration: null, density_kg_m3: null, gravity: false}
boundary: cantilever
support: null
name: dog_rear-3.33333mm
target: {name: dog_rear}
fitness: 0.01784225933198424
converged: true
method: exhaustive
seed: 0
search:
  method: exhaustive
  space_size: 15625
  evaluations: 15625
  wall_s: 1.328
  generations: null
  population: null
  fitness_mode: arc_length
  nodes: 101
  batch_size: 2048
  history:
    gen: [1, 2, 3, 4, 5, 6, 7, 8]
    best: [0.0431711, 0.0279067, 0.0271063, 0.0271063, 0.0271063, 0.0178423, 0.0178423,
      0.0178423]
    mean: [0.334377, 0.348577, 0.343894, 0.332753, 0.371712, 0.395973, 0.368035, 0.500032]
    evals: [2048, 4096, 6144, 8192, 10240, 12288, 14336, 15625]
tool_version: 0.1.0
schema_version: 1
