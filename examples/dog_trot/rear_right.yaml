# voxfab design file (schema: docs/design-file.md)
beam: {length_mm: 20.0, voxel_length_mm: 3.3333333333333335, layers: 2, width_mm: 4.8,
  layer_height_mm: 0.3}
levels: [-1, 1, 0, -1, 2, -1]
field: {magnitude_mT: 75.0, angle_deg: 90.0}
material: {shear_modulus_kPa: 300.5, poisson: 0.495, stiffness: uniaxial, magnetization_kA_m: 70.7,
  m_calibration: null, density_kg_m3: null, gravity: false}
boundary: cantilever
support: null
name: dog_rear-3.33333mm
target: {name: dog_rear}
fitness: 0.017842259331963414
converged: true
method: exhaustive
seed: 0
search:
  method: exhaustive
  space_size: 15625
  evaluations: 15625
  wall_s: 2.103
  generations: null
  population: null
  fitness_mode: arc_length
  nodes: 101
  batch_size: 2048
  history:
    gen: [1, 2, 3, 4, 5, 6, 7, 8]
    best: [0.0569148, 0.0314235, 0.0178423, 0.0178423, 0.0178423, 0.0178423, 0.0178423,
      0.0178423]
    mean: [0.469164, 0.391007, 0.322354, 0.39599, 0.353581, 0.312323, 0.34832, 0.34525]
    evals: [2048, 4096, 6144, 8192, 10240, 12288, 14336, 15625]
  trust:
    nodes: 101
    fine_nodes: 201
    discretisation_L: 0.0003197
    discretisation_warn_L: 0.001
    branch_sensitive: false
    warnings: []
    wall_s: 0.0106
tool_version: 0.1.0
schema_version: 1
sensitivity:
  tolerances: layer_height=10%,magnetization=15%,field=5%
  nominal: 0.01784225933196492
  rows:
  - {parameter: layer_height, tolerance_pct: 10.0, distribution: uniform, minus: 0.0220971414134168,
    plus: 0.016426134509654133}
  - {parameter: magnetization, tolerance_pct: 15.0, distribution: uniform, minus: 0.01651571429446812,
    plus: 0.020307131732977872}
  - {parameter: field, tolerance_pct: 5.0, distribution: uniform, minus: 0.017260975761905124,
    plus: 0.018550534046477236}
  samples: 16
  seed: 0
  mean: 0.019313772569679227
  worst: 0.02877888093194661
  converged_samples: 16
  objective: null
