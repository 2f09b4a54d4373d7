# voxfab states file (format: docs/multistate.md): a dog leg (20 mm, 6 x 2, hanging from the body,
# +X root -> foot) under the alternating field of the paper's Fig. 7e at 10 deg to the leg.
# State 1 must lift the foot >= 1 mm, state 2 (the reversed field) keep the leg within 0.3 mm of flat.
#   voxfab design dog_front --states examples/dog_trot/states_theta10_flat.yaml -o leg.yaml --plot leg.png
format: voxfab-states
version: 1
name: dog-leg-theta10-flat
states:
- name: lift
  field_mT: 75.0
  angle_deg: 10.0
  goal: {clearance_min_mm: 1.0}
  weight: 1.0
- name: down
  field_mT: -75.0
  angle_deg: 10.0
  goal: {flat_max_mm: 0.3}
  weight: 1.0
