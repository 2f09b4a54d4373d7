# voxfab body file (format: docs/body-file.md)
# The paper's dog (Fig. 7): four 20 mm legs (six 2-layer voxels) glued under a body of thick paper.
# World frame: X forward, Y up, Z right, origin at the body centre. The legs hang down (-Y): a leg's
# design field of +90 deg is world +X ("rightward" in the paper's Fig. 7e, where +X points to the
# right of the picture), so the right legs take their designed shape under +75 mT along +X and the
# left legs (designed for -90 deg) under -X.
# From the paper: legs 20 mm long, 21 mm between the front and rear legs (taken centre to centre).
# ASSUMPTIONS (the paper gives no numbers): the body is 30 mm x 15 mm of 300 g/m^2 card, 0.4 mm
# thick: 300 g/m^2 x 450 mm^2 = 0.135 g, with the glue about 0.15 g; the legs sit 5 mm either side
# of the centre line (their 4.8 mm width inside the 15 mm body).
format: voxfab-body
version: 1
name: dog-trot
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
    design: front_right.yaml
  - name: front_left
    x_mm: 10.5
    z_mm: -5.0
    orientation: down
    design: front_left.yaml
  - name: rear_right
    x_mm: -10.5
    z_mm: 5.0
    orientation: down
    design: rear_right.yaml
  - name: rear_left
    x_mm: -10.5
    z_mm: -5.0
    orientation: down
    design: rear_left.yaml
