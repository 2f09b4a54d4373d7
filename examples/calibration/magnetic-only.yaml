# voxfab measurements file (schema: docs/calibration.md)
# SYNTHETIC: made by examples/calibration/make_measurements.py, not measured. The shapes are the rod
# model's for a "true" ink unlike paper-ink (M 62 kA/m, 0.33 mm layers; G, nu, density as paper-ink),
# digitised as 12 points along each centreline and the tip (mm, root at 0,0, undeformed beam along +X,
# y up), with 0.1 mm Gaussian noise on every coordinate (seed 11).
schema_version: 1
description: two designs x three fields on a plate only (synthetic)
material: paper-ink
samples:
- name: quarter_circle @ 10 mT
  design: quarter_circle.yaml
  field_mT: 10.0
  field_angle_deg: 90.0
  sigma_mm: 0.1
  tip_mm: [40.7511, 24.4878]
  points_mm:
  - [3.8467, 0.2602]
  - [7.7816, 0.5416]
  - [11.3758, 1.4021]
  - [15.1206, 2.6349]
  - [18.7096, 3.8812]
  - [22.2215, 5.7935]
  - [25.4237, 7.779]
  - [28.451, 10.0675]
  - [31.472, 12.524]
  - [34.0176, 15.405]
  - [36.3727, 18.168]
  - [38.7783, 21.3504]
- name: quarter_circle @ 20 mT
  design: quarter_circle.yaml
  field_mT: 20.0
  field_angle_deg: 90.0
  sigma_mm: 0.1
  tip_mm: [36.1328, 29.3909]
  points_mm:
  - [3.7962, 0.0076]
  - [7.4937, 0.703]
  - [11.4102, 1.7913]
  - [14.7777, 3.374]
  - [18.337, 5.0754]
  - [21.5065, 7.359]
  - [24.4142, 9.6002]
  - [27.2262, 12.3855]
  - [29.6889, 15.2439]
  - [31.4942, 18.5825]
  - [33.0417, 22.1499]
  - [34.7097, 25.6287]
- name: quarter_circle @ 40 mT
  design: quarter_circle.yaml
  field_mT: 40.0
  field_angle_deg: 90.0
  sigma_mm: 0.1
  tip_mm: [32.4664, 31.592]
  points_mm:
  - [3.9076, 0.1077]
  - [7.7353, 0.5225]
  - [11.3127, 2.022]
  - [14.4916, 3.7604]
  - [17.9649, 5.7404]
  - [20.9732, 8.0274]
  - [23.8589, 10.5699]
  - [26.453, 13.5057]
  - [28.5108, 16.7009]
  - [30.0823, 20.3463]
  - [31.0484, 24.0353]
  - [32.0304, 27.9046]
- name: parabola @ 10 mT
  design: parabola.yaml
  field_mT: 10.0
  field_angle_deg: 90.0
  sigma_mm: 0.1
  tip_mm: [43.9811, 21.8901]
  points_mm:
  - [3.8784, 0.2864]
  - [7.5277, 1.0347]
  - [11.2256, 1.9196]
  - [15.0895, 3.0342]
  - [18.4567, 4.5943]
  - [21.9165, 6.6629]
  - [25.3908, 8.3148]
  - [28.3818, 10.6183]
  - [31.8117, 12.7015]
  - [34.6581, 14.9931]
  - [37.7491, 17.3271]
  - [40.7429, 19.7087]
- name: parabola @ 20 mT
  design: parabola.yaml
  field_mT: 20.0
  field_angle_deg: 90.0
  sigma_mm: 0.1
  tip_mm: [37.3441, 30.5307]
  points_mm:
  - [3.7834, 0.3714]
  - [7.4818, 1.576]
  - [11.0689, 2.7561]
  - [14.5066, 4.9501]
  - [17.7115, 7.1401]
  - [20.328, 9.5426]
  - [23.1658, 12.7224]
  - [25.5455, 15.2403]
  - [28.238, 18.0998]
  - [30.4474, 21.2321]
  - [32.6819, 24.5395]
  - [34.9557, 27.6109]
- name: parabola @ 40 mT
  design: parabola.yaml
  field_mT: 40.0
  field_angle_deg: 90.0
  sigma_mm: 0.1
  tip_mm: [31.1779, 36.303]
  points_mm:
  - [3.5317, 0.6442]
  - [7.4411, 2.0398]
  - [10.7559, 4.0388]
  - [13.673, 6.6528]
  - [16.2865, 9.3519]
  - [18.3847, 12.3912]
  - [20.3895, 15.6461]
  - [22.3555, 19.0517]
  - [24.4298, 22.315]
  - [25.8529, 25.8184]
  - [27.5828, 29.4692]
  - [29.3349, 32.7366]
