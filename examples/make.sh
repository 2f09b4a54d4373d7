#!/usr/bin/env bash
# Rebuild every example of the paper's designs; each line is the one command that reproduces it.
# Run from the repository root after `pip install -e .`:  bash examples/make.sh
set -euo pipefail
cd "$(dirname "$0")"
rm -rf quarter_circle_2mm quarter_circle_5mm quarter_circle_10mm parabola cosine half_circle parabola_robust calibration_loop
# the body and states files and the READMEs are inputs written by hand (docs/body-file.md,
# docs/multistate.md): kept; every other file in these folders is rebuilt
for d in inchworm dog_trot; do
  if [ -d "$d" ]; then find "$d" -mindepth 1 -type f ! -name body.yaml ! -name 'states*.yaml' ! -name README.md -delete; fi
done

# Fig. 4: the quarter circle (50 mm beam, 3 layers, 40 mT up) with 2, 5 and 10 mm voxels
voxfab run quarter_circle --voxel-length-mm 2 --out quarter_circle_2mm
voxfab run quarter_circle --voxel-length-mm 5 --out quarter_circle_5mm
voxfab run quarter_circle --voxel-length-mm 10 --out quarter_circle_10mm
# Fig. 5: parabola (20 mT), cosine (30 mT), half circle (35 mT)
voxfab run parabola --out parabola
voxfab run cosine --out cosine
voxfab run half_circle --out half_circle
# Fig. 6: the inchworm's half body (25 mm, symmetry at the mid-plane, on the ground under its weight, 70 mT; `voxfab design inchworm_half --support roller` is the paper's FEM roller)
voxfab run inchworm_half --out inchworm
# ... printed as the paper prints it: the full 50 mm body, one beam of ten voxels (the half mirrored)
voxfab compile inchworm/body.yaml --profile aerotech-a3200-dual -o inchworm/full_body.pgm \
  --plot inchworm/full_body.png
# Fig. 7: the four dog-trot legs (20 mm, 6 voxels x 2 layers, 75 mT) printed as one plate on the
# two-nozzle Aerotech. The left legs are designed for the reversed field (the paper's intent: the
# diagonal pairs lift in turn; the gait model finds they do not, see dog_trot/README.md).
mkdir -p dog_trot
voxfab design dog_front -o dog_trot/front_right.yaml --plot dog_trot/front_right.png
voxfab design dog_front --field-angle-deg -90 -o dog_trot/front_left.yaml --plot dog_trot/front_left.png
voxfab design dog_rear -o dog_trot/rear_right.yaml --plot dog_trot/rear_right.png
voxfab design dog_rear --field-angle-deg -90 -o dog_trot/rear_left.yaml --plot dog_trot/rear_left.png
# The plate is the body's four legs (dog_trot/body.yaml: their places under the thick-paper body)
voxfab compile dog_trot/body.yaml --profile aerotech-a3200-dual -o dog_trot/legs.pgm --plot dog_trot/legs.png
voxfab print dog_trot/body.yaml --profile aerotech-a3200-dual --program dog_trot/legs.pgm --yes
# Two-state legs (docs/multistate.md; dog_trot/README.md): lift under +75 mT at 10 deg to the leg, flat
# under -75 mT; dog_trot/trot/body.yaml puts them on FR + RL and their negation on FL + RR
mkdir -p dog_trot/trot
voxfab design dog_front --states dog_trot/states_theta10_flat.yaml -o dog_trot/trot/front.yaml --plot dog_trot/trot/front.png
voxfab design dog_rear --states dog_trot/states_theta10_flat.yaml -o dog_trot/trot/rear.yaml --plot dog_trot/trot/rear.png
# Gait simulations on PyElastica (pip install 'voxfab[dynamics]'): the full inchworm crawling under
# 0 -> 150 mT -> 0 (paper Fig. 6e-f), the dog under the alternating +-75 mT field (Fig. 7e)
voxfab simulate inchworm/body.yaml --field triangle:B=150mT,period=2s,cycles=3 --out inchworm/gait
voxfab simulate dog_trot/body.yaml --field square:B=75mT,period=1s,cycles=2,rise=0.05s,angle=0deg \
  --out dog_trot/gait
# Tolerance-aware design (docs/robust.md): the parabola kept on target over layer height +-10 %
mkdir -p parabola_robust
voxfab design parabola --robust 'layer_height=10%' -o parabola_robust/design.yaml --plot parabola_robust/shape.png
# The calibration loop (README, examples/calibration/README.md): synthetic measurements of a "true"
# ink, the fit, and the quarter circle designed with the fitted ink
bash calibration/make.sh
mkdir -p calibration_loop
voxfab design quarter_circle --material calibration/fitted-ink.yaml -o calibration_loop/quarter_circle.yaml --plot calibration_loop/quarter_circle.png
# The table of examples/README.md, from the design files just made (so it cannot go stale)
python ../tools/examples_table.py --write
