# voxfab design file (schema: docs/design-file.md)
beam: {length_mm: 50.0, voxel_length_mm: 5.0, layers: 3, width_mm: 4.8, layer_height_mm: 0.3}
levels: [3, -2, 2, -1, 1, 1, -2, 2, 1, -1]
field: {magnitude_mT: 20.0, angle_deg: 90.0}
material: {shear_modulus_kPa: 300.5, poisson: 0.495, stiffness: uniaxial, magnetization_kA_m: 70.7,
  m_calibration: null, density_kg_m3: null, gravity: false}
boundary: cantilever
support: null
name: parabola-5mm
target: {name: parabola}
fitness: 0.0024483650970229336
converged: true
method: ea
seed: 0
search: null
tool_version: 0.1.0
schema_version: 1
