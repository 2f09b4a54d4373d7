# voxfab material file (schema: docs/material-file.md)
schema_version: 1
name: fitted-ink
description: paper-ink calibrated by voxfab calibrate from measurements.yaml
material:
  shear_modulus_kPa: 300.5
  poisson: 0.495
  stiffness: uniaxial
  magnetization_kA_m: 62.1357
  m_calibration: [[1.0, 35.8577], [5.0, 62.1357], [10.0, 62.1357]]
  density_kg_m3: 2400.0
layer_height_mm: 0.330381
width_mm: 4.8
sources:
  shear_modulus_kPa: 'paper, Fig. 4h: shear modulus of printed 20 x 4.8 mm stripes, ~300.5 kPa at every voxel length'
  poisson: 'paper, Methods (FEM): Poisson''s ratio 0.495 (nearly incompressible silicone)'
  stiffness: 'voxfab: E = 2G(1 + nu), a slender beam in uniaxial bending (docs/rod-model.md)'
  magnetization_kA_m: 'voxfab calibrate: fitted to measurements.yaml (8 samples): 62.136 +- 0.34'
  m_calibration: 'voxfab calibrate: fitted to measurements.yaml (8 samples): paper-ink''s scaled by the fitted M'
  density_kg_m3: 'ASSUMPTION (the paper gives none): 0.2 x 7600 (NdFeB) + 0.8 x 1070 (silicone) ~ 2400 kg/m^3'
  layer_height_mm: 'voxfab calibrate: fitted to measurements.yaml (8 samples): 0.33038 +- 0.00089'
  width_mm: 'paper, Fig. 4g and Methods: 4.8 mm wide beams and stripes'
calibration:
  fitted:
    magnetization_kA_m:
      value: 62.1357
      std_error: 0.336
      identified: true
    layer_height_mm:
      value: 0.330381
      std_error: 0.000887
      identified: true
  not_identified: []
  residual_rms_mm: 0.091708
  residuals_mm: [0.13476, -0.07251, -0.0427, -0.0246, -0.20002, -0.08568, -0.04853, 0.059, -0.07235, 0.05671, -0.02322, -0.07056, 0.19272, 0.08093, -0.11636, 0.03538, -0.05468, 0.06578, -0.06396, 0.04893, -0.04909, -0.01144, -0.16517, 0.0172, 0.16246, -0.07688, -0.13906, -0.08084, 0.03488, -0.15543, 0.02671, 0.11318, 0.07503, 0.02464, -0.09068, -0.0601, -0.07371, -0.08804, 0.02726, -0.09343, 0.15337, -0.08305, -0.01531, 0.14265, 0.0926, -0.19657, -0.10564, 0.11942, -0.25766, 0.0904, -0.05664, 0.06929, -0.01496, 0.07451, -0.03116, 0.00959, -0.12025, 0.12931, -0.11889, -0.02955, -0.12746, -0.07245, 0.07425, 0.0142, -0.10284, -0.00215, 0.04262, 0.04967, 0.03661, -0.02821, -0.06648, -0.08525, 0.00486, -0.03697, -0.08991, 0.01334, -0.02196, 0.03172, -0.05256, 0.15809, 0.00583, -0.10301, 0.0506, -0.18753, 0.19338, -0.00919, 0.05592, 0.07183, 0.02124, -0.11114, -0.04638, 0.00533, 0.06693, 0.01524, -0.05798, -0.02356, 0.01014, -0.04319, 0.11106, -0.04271, -0.04032, -0.06516, 0.01368, -0.10383, 0.09475,
    0.21773, 0.15396, -0.1099, 0.00053, -0.04144, -0.09989, -0.01196]
  samples: 8
  measurements: measurements.yaml
  measurements_sha256: 98e74ae756f38af401cec8e907e9000dfe51b6931a787080ee419319bc4f851b
  tool_version: 0.1.0
