# voxfab material file (schema: docs/material-file.md)
# The paper's hmSAM ink: 20 vol% NdFeB in SE1700 / Ecoflex 00-30 (paper, Methods), printed through a
# 410 um SmoothFlow nozzle. Every value names its source; the two the paper does not give are marked
# ASSUMPTION and are what `voxfab calibrate` is for.
schema_version: 1
name: paper-ink
description: hmSAM ink of the paper (20 vol% NdFeB, SE1700 + Ecoflex 00-30), as used in its FEM and EA
material:
  shear_modulus_kPa: 300.5
  poisson: 0.495
  stiffness: uniaxial
  magnetization_kA_m: 70.7
  m_calibration: [[1.0, 40.8], [5.0, 70.7], [10.0, 70.7]]
  density_kg_m3: 2400.0
layer_height_mm: 0.3
width_mm: 4.8
sources:
  shear_modulus_kPa: "paper, Fig. 4h: shear modulus of printed 20 x 4.8 mm stripes, ~300.5 kPa at every voxel length"
  poisson: "paper, Methods (FEM): Poisson's ratio 0.495 (nearly incompressible silicone)"
  stiffness: "voxfab: E = 2G(1 + nu), a slender beam in uniaxial bending (docs/rod-model.md)"
  magnetization_kA_m: "paper, Fig. 4h: plateau M-density of a printed filament, 70.7 kA/m for voxels >= 5 mm"
  m_calibration: "paper, Fig. 4h: 40.8 kA/m at 1 mm voxels, 70.7 kA/m plateau from 5 mm"
  density_kg_m3: "ASSUMPTION (the paper gives none): 0.2 x 7600 (NdFeB) + 0.8 x 1070 (silicone) ~ 2400 kg/m^3"
  layer_height_mm: "ASSUMPTION (the paper gives none): 0.3 mm layers from the 410 um nozzle"
  width_mm: "paper, Fig. 4g and Methods: 4.8 mm wide beams and stripes"
