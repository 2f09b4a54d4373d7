# voxfab body file (format: docs/body-file.md)
# The dog of ../body.yaml (the same body and leg places) on two-state legs (docs/multistate.md):
# front.yaml and rear.yaml come from ../states_theta10_flat.yaml (the foot lifts >= 1 mm under +75 mT
# at 10 deg to the leg, the leg stays within 0.3 mm of flat under -75 mT; see examples/make.sh).
# FR and RL carry those levels; FL and RR the same levels negated (negate: true), which under +B act
# as the design under -B, so the diagonal pairs swap each half cycle. A leg hanging down sees a world
# field angle A at leg-frame A + 90 deg, so leg-frame 10 deg is world -80 deg:
#   voxfab simulate examples/dog_trot/trot/body.yaml \
#       --field 'square:B=75mT,period=1s,cycles=2,rise=0.05s,angle=-80deg' --out trot-sim
# Measured (../README.md): the legs fold under the dog's weight; the pairs do not alternate.
format: voxfab-body
version: 1
name: dog-trot-two-state
body:
  type: rigid
  mass_g: 0.15
  length_mm: 30.0
  width_mm: 15.0
  thickness_mm: 0.4
beams:
  - name: front_right
    x_mm: 10.5
    z_mm: 5.0
    orientation: down
    design: front.yaml
  - name: front_left
    x_mm: 10.5
    z_mm: -5.0
    orientation: down
    copy_of: front_right
    negate: true
  - name: rear_right
    x_mm: -10.5
    z_mm: 5.0
    orientation: down
    copy_of: rear_left
    negate: true
  - name: rear_left
    x_mm: -10.5
    z_mm: -5.0
    orientation: down
    design: rear.yaml
