# voxfab design file (schema: docs/design-file.md)
beam: {length_mm: 50.0, voxel_length_mm: 5.0, layers: 3, width_mm: 4.8, layer_height_mm: 0.3}
levels: [0, 0, 3, -1, -3, 3, 3, -1, 1, -1]
field: {magnitude_mT: 20.0, angle_deg: 90.0}
material: {shear_modulus_kPa: 300.5, poisson: 0.495, stiffness: uniaxial, magnetization_kA_m: 70.7,
  m_calibration: null, density_kg_m3: null, gravity: false}
boundary: cantilever
support: null
name: parabola-5mm
target: {name: parabola}
fitness: 0.010202826067720034
converged: true
method: ea
seed: 0
search:
  method: ea
  space_size: 282475249
  evaluations: 7427
  wall_s: 2.807
  generations: 20
  population: 80
  fitness_mode: arc_length
  nodes: 101
  offspring: 80
  local_search: 5
  cxpb: 0.5
  mutpb: 0.4
  indpb: 0.15
  tournament_size: 3
  elite: 2
  history:
    gen: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20]
    best: [0.0386597, 0.0226236, 0.0197443, 0.0197443, 0.0165839, 0.0165839, 0.016478,
      0.016478, 0.016478, 0.016478, 0.0155662, 0.0155662, 0.0133588, 0.0133588, 0.0131105,
      0.0118777, 0.0118777, 0.0118777, 0.0118777, 0.0118777, 0.0118777]
    mean: [0.41994, 0.0846222, 0.0668956, 0.0626675, 0.0648479, 0.0600564, 0.0434089,
      0.0620722, 0.0558734, 0.0684864, 0.0671777, 0.0586865, 0.0544855, 0.0446914,
      0.0518014, 0.0477801, 0.0417855, 0.045051, 0.0494872, 0.0491906, 0.0533529]
    evals: [80, 560, 1026, 1431, 1773, 2247, 2442, 2913, 3176, 3653, 3984, 4398, 4807,
      5139, 5469, 5727, 6051, 6373, 6780, 7106, 7427]
  robust: {tolerances: layer_height=10%, objective: worst, samples: 16, rod_rows: 35515,
    screened_out: 6409}
  trust:
    nodes: 101
    fine_nodes: 201
    discretisation_L: 0.0004768
    discretisation_warn_L: 0.001
    branch_sensitive: false
    warnings: []
    wall_s: 0.0144
tool_version: 0.1.0
schema_version: 1
sensitivity:
  tolerances: layer_height=10%
  nominal: 0.010202826067720034
  rows:
  - {parameter: layer_height, tolerance_pct: 10.0, distribution: uniform, minus: 0.011877683124348379,
    plus: 0.009991116725746974}
  samples: 16
  seed: 0
  mean: 0.010265800705370557
  worst: 0.011877683124348379
  converged_samples: 16
  objective: worst
