# voxfab body file (format: docs/body-file.md)
# The paper's inchworm (Fig. 6): the soft body is one 50 mm beam of ten 5 mm voxels whose two halves
# mirror each other. design.yaml is the half (mid-plane -> foot, boundary inchworm_half); the full
# beam, left foot -> right foot, has levels [0, -1, 1, 1, 2, -2, -1, -1, 1, 0].
format: voxfab-body
version: 1
name: inchworm
body:
  type: soft
beams:
  - name: body
    design: design.yaml
