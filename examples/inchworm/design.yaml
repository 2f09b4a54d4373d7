# voxfab design file (schema: docs/design-file.md)
beam: {length_mm: 25.0, voxel_length_mm: 5.0, layers: 3, width_mm: 4.8, layer_height_mm: 0.3}
levels: [-2, -1, -1, 1, 0]
field: {magnitude_mT: 70.0, angle_deg: 90.0}
material: {shear_modulus_kPa: 300.5, poisson: 0.495, stiffness: uniaxial, magnetization_kA_m: 70.7,
  m_calibration: null, density_kg_m3: null, gravity: false}
boundary: inchworm_half
support: ground
name: inchworm_half-5mm
target: {name: inchworm_half}
fitness: 0.00518726474711819
converged: true
method: exhaustive
seed: 0
search:
  method: exhaustive
  space_size: 16807
  evaluations: 16807
  wall_s: 11.385
  generations: null
  population: null
  fitness_mode: arc_length
  nodes: 101
  batch_size: 2048
  history:
    gen: [1, 2, 3, 4, 5, 6, 7, 8, 9]
    best: [0.0095849, 0.00518726, 0.00518726, 0.00518726, 0.00518726, 0.00518726,
      0.00518726, 0.00518726, 0.00518726]
    mean: [0.281817, 0.296829, 0.31782, 0.345127, 0.378142, 0.412403, 0.434303, 0.416632,
      0.633672]
    evals: [2048, 4096, 6144, 8192, 10240, 12288, 14336, 16384, 16807]
  trust:
    nodes: 101
    fine_nodes: 201
    discretisation_L: 0.001094
    discretisation_warn_L: 0.001
    branch_sensitive: false
    warnings: ['trust: the mesh of 101 nodes is coarse for this load (q = 51): 101
        against 201 nodes differ by 0.0011 L (> 0.001 L); use more --nodes']
    wall_s: 0.0899
tool_version: 0.1.0
schema_version: 1
sensitivity:
  tolerances: layer_height=10%,magnetization=15%,field=5%
  nominal: 0.00518726474711819
  rows:
  - {parameter: layer_height, tolerance_pct: 10.0, distribution: uniform, minus: 0.031224243479142634,
    plus: 0.030486522666859795}
  - {parameter: magnetization, tolerance_pct: 15.0, distribution: uniform, minus: 0.031954530277965,
    plus: 0.024743439610122195}
  - {parameter: field, tolerance_pct: 5.0, distribution: uniform, minus: 0.011140948919400881,
    plus: 0.009904213670561974}
  samples: 16
  seed: 0
  mean: 0.029135147532416014
  worst: 0.0718876042766158
  converged_samples: 16
  objective: null
