# voxfab study spec (docs/studies.md): the quarter circle at 10 and 5 mm voxels, designed with gravity
# off and with the beam's own weight (gravity down: the beam horizontal, bending up against its weight),
# two seeds, a small EA budget. Run: voxfab study grid docs/experiments/study-gravity/study.yaml
targets: [quarter_circle]
voxel_lengths_mm: [10, 5]
materials: [paper-ink]     # its density (2400 kg/m^3) is the weight gravity down adds
gravity: [off, down]
seeds: [0, 1]
method: ea
generations: 20
population: 30
