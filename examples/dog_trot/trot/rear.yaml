# voxfab design file (schema: docs/design-file.md)
beam: {length_mm: 20.0, voxel_length_mm: 3.3333333333333335, layers: 2, width_mm: 4.8,
  layer_height_mm: 0.3}
levels: [-1, 0, 0, 0, 1, -2]
field: {magnitude_mT: 75.0, angle_deg: 10.0}
material: {shear_modulus_kPa: 300.5, poisson: 0.495, stiffness: uniaxial, magnetization_kA_m: 70.7,
  m_calibration: null, density_kg_m3: null, gravity: false}
boundary: cantilever
support: null
name: dog-leg-theta10-flat
target: null
fitness: 0.0
converged: true
method: exhaustive
seed: 0
search:
  method: exhaustive
  space_size: 15625
  evaluations: 15625
  wall_s: 2.823
  generations: null
  population: null
  fitness_mode: clearance+flat
  nodes: 101
  batch_size: 2048
  history:
    gen: [1, 2, 3, 4, 5, 6, 7, 8]
    best: [0.00569986, 0.0036462, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    mean: [0.358704, 0.430033, 0.479566, 0.391271, 0.466837, 0.520847, 0.448605, 0.59504]
    evals: [2048, 4096, 6144, 8192, 10240, 12288, 14336, 15625]
tool_version: 0.1.0
schema_version: 1
states:
- name: lift
  field_mT: 75.0
  angle_deg: 10.0
  goal: {clearance_min_mm: 1.0}
  weight: 1.0
  fitness: 0.0
  satisfied: true
  measured_mm: 12.264777125881977
- name: down
  field_mT: -75.0
  angle_deg: 10.0
  goal: {flat_max_mm: 0.3}
  weight: 1.0
  fitness: 0.0
  satisfied: true
  measured_mm: 0.21729028914938608
