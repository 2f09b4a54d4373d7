# voxfab body file (format: docs/body-file.md)
# ../body.yaml with the legs splayed 10 deg: front legs at orientation -80 (foot forward), rear at -100
# (foot back), the field straight down (world -90 deg). The front legs then see the field at leg-frame
# -10 deg, the rear at +10 deg: the same two-state levels lift in mirror image, the front feet curling
# forward and the rear feet backward, so the lifting pair's root couples on the body cancel.
#   voxfab simulate examples/dog_trot/trot/splayed/body.yaml \
#       --field 'square:B=75mT,period=1s,cycles=2,rise=0.05s,angle=-90deg' --out splayed-sim
# Measured (../../README.md): with these (paper-section) legs the dog folds while it settles, field off;
# with legs 3x thicker it trots, but only while the model is exactly symmetric.
format: voxfab-body
version: 1
name: dog-trot-two-state-splayed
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
    orientation: -80
    design: ../front.yaml
  - name: front_left
    x_mm: 10.5
    z_mm: -5.0
    orientation: -80
    copy_of: front_right
    negate: true
  - name: rear_right
    x_mm: -10.5
    z_mm: 5.0
    orientation: -100
    copy_of: rear_left
    negate: true
  - name: rear_left
    x_mm: -10.5
    z_mm: -5.0
    orientation: -100
    design: ../rear.yaml
