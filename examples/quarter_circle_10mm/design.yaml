# voxfab design file (schema: docs/design-file.md)
beam: {length_mm: 50.0, voxel_length_mm: 10.0, layers: 3, width_mm: 4.8, layer_height_mm: 0.3}
levels: [0, 0, 0, 0, 1]
field: {magnitude_mT: 40.0, angle_deg: 90.0}
material: {shear_modulus_kPa: 300.5, poisson: 0.495, stiffness: uniaxial, magnetization_kA_m: 70.7,
  m_calibration: null, density_kg_m3: null, gravity: false}
boundary: cantilever
support: null
name: quarter_circle-10mm
target: {name: quarter_circle}
fitness: 0.0027093724720582725
converged: true
method: exhaustive
seed: 0
search:
  method: exhaustive
  space_size: 16807
  evaluations: 16807
  wall_s: 1.637
  generations: null
  population: null
  fitness_mode: arc_length
  nodes: 101
  batch_size: 2048
  history:
    gen: [1, 2, 3, 4, 5, 6, 7, 8, 9]
    best: [0.0744219, 0.0567798, 0.038381, 0.0253746, 0.00270937, 0.00270937, 0.00270937,
      0.00270937, 0.00270937]
    mean: [0.546721, 0.511273, 0.465546, 0.418419, 0.378115, 0.351113, 0.332847, 0.349974,
      0.31784]
    evals: [2048, 4096, 6144, 8192, 10240, 12288, 14336, 16384, 16807]
  trust:
    nodes: 101
    fine_nodes: 201
    discretisation_L: 2.826e-05
    discretisation_warn_L: 0.001
    branch_sensitive: false
    warnings: []
    wall_s: 0.0095
tool_version: 0.1.0
schema_version: 1
sensitivity:
  tolerances: layer_height=10%,magnetization=15%,field=5%
  nominal: 0.002709372472286995
  rows:
  - {parameter: layer_height, tolerance_pct: 10.0, distribution: uniform, minus: 0.011247672619856201,
    plus: 0.007595465144807647}
  - {parameter: magnetization, tolerance_pct: 15.0, distribution: uniform, minus: 0.006174288002952158,
    plus: 0.008397351018257355}
  - {parameter: field, tolerance_pct: 5.0, distribution: uniform, minus: 0.001807179622671094,
    plus: 0.004622955886227023}
  samples: 16
  seed: 0
  mean: 0.008350684815092392
  worst: 0.019627719854455532
  converged_samples: 16
  objective: null
