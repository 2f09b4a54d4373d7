# voxfab body file (format: docs/body-file.md)
# What if the body were lighter: ../body.yaml with a 0.05 g body instead of 0.15 g (the legs, 0.55 g,
# stay). Same two-state legs, same field (world -80 deg = leg-frame 10 deg):
#   voxfab simulate examples/dog_trot/trot/light/body.yaml \
#       --field 'square:B=75mT,period=1s,cycles=2,rise=0.05s,angle=-80deg' --out trot-light-sim
# Measured (../../README.md): it folds as the 0.15 g dog does: the legs buckle under their own weight.
# (At 0.01 g the run diverges during the settle: the root joints' dampers are sized by the leg
# element's mass, which is then comparable to the body's.)
format: voxfab-body
version: 1
name: dog-trot-two-state-light
body:
  type: rigid
  mass_g: 0.05
  length_mm: 30.0
  width_mm: 15.0
  thickness_mm: 0.4
beams:
  - name: front_right
    x_mm: 10.5
    z_mm: 5.0
    orientation: down
    design: ../front.yaml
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
    design: ../rear.yaml
