# voxfab design file (schema: docs/design-file.md)
beam: {length_mm: 20.0, voxel_length_mm: 3.3333333333333335, layers: 2, width_mm: 4.8,
  layer_height_mm: 0.3}
levels: [1, 0, -1, 2, -2, 2]
field: {magnitude_mT: 75.0, angle_deg: 90.0}
material: {shear_modulus_kPa: 300.5, poisson: 0.495, stiffness: uniaxial, magnetization_kA_m: 70.7,
  m_calibration: null, density_kg_m3: null, gravity: false}
boundary: cantilever
support: null
name: dog_front-3.33333mm
target: {name: dog_front}
fitness: 0.017573500717838798
converged: true
method: exhaustive
seed: 0
search:
  method: exhaustive
  space_size: 15625
  evaluations: 15625
  wall_s: 1.823
  generations: null
  population: null
  fitness_mode: arc_length
  nodes: 101
  batch_size: 2048
  history:
    gen: [1, 2, 3, 4, 5, 6, 7, 8]
    best: [0.0672026, 0.0290124, 0.025455, 0.025455, 0.025455, 0.0175735, 0.0175735,
      0.0175735]
    mean: [0.498156, 0.407001, 0.33055, 0.414871, 0.360699, 0.31038, 0.354565, 0.328136]
    evals: [2048, 4096, 6144, 8192, 10240, 12288, 14336, 15625]
tool_version: 0.1.0
schema_version: 1
