"""Regenerate the SYNTHETIC example measurements (measurements.yaml, magnetic-only.yaml).

They are not photographs: they are what the rod model predicts for a made-up "true" ink that
differs from paper-ink (M 62 kA/m instead of 70.7, its M-against-length curve scaled alike, and
0.33 mm layers instead of 0.3), digitised as 12 points along each centreline plus the tip, each
coordinate with Gaussian noise of 0.1 mm (seed 11), the truth solved on 201 nodes.

Run from the repository root:  python examples/calibration/make_measurements.py
"""

from __future__ import annotations

from pathlib import Path

import yaml

from design.calibrate_synth import synthetic_samples, with_values
from design.materialfile import load_material

HERE = Path(__file__).resolve().parent
TRUE = with_values(load_material("paper-ink"), "true-ink", magnetization_kA_m=62.0, layer_height_mm=0.33)
HEADER = """\
# voxfab measurements file (schema: docs/calibration.md)
# SYNTHETIC: made by examples/calibration/make_measurements.py, not measured. The shapes are the rod
# model's for a "true" ink unlike paper-ink (M 62 kA/m, 0.33 mm layers; G, nu, density as paper-ink),
# digitised as 12 points along each centreline and the tip (mm, root at 0,0, undeformed beam along +X,
# y up), with 0.1 mm Gaussian noise on every coordinate (seed 11).
"""

# the two designs lie on a glass plate (gravity across the bending plane: off), field in the plate
DESIGN_SAMPLES = [
    {"name": f"{d} @ {b:g} mT", "design": f"{d}.yaml", "field_mT": b, "field_angle_deg": 90.0}
    for d in ("quarter_circle", "parabola")
    for b in (10.0, 20.0, 40.0)
]
# a second kind of test: a 20 mm fully magnetised strip clamped level, photographed from the side,
# sagging under its weight (density known: 2400 kg/m^3) with the field off and at 10 mT up
STRIP = {"length_mm": 20.0, "voxel_length_mm": 5.0, "layers": 2, "level": 2}
GRAVITY_SAMPLES = [
    {"name": f"strip @ {b:g} mT, hanging", "beam": STRIP, "field_mT": b, "field_angle_deg": 90.0,
     "gravity_angle_deg": -90.0}
    for b in (0.0, 10.0)
]  # fmt: skip


def write(name: str, specs: list[dict], description: str) -> None:
    samples = synthetic_samples(specs, TRUE, base=HERE, layer_height_mm=0.33, noise_mm=0.1, points=12, seed=11)
    doc = {"schema_version": 1, "description": description, "material": "paper-ink", "samples": samples}
    text = yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=110)
    (HERE / name).write_text(HEADER + text)


if __name__ == "__main__":
    write("measurements.yaml", DESIGN_SAMPLES + GRAVITY_SAMPLES,
          "two designs x three fields on a plate, and a strip hanging under its weight (synthetic)")
    write("magnetic-only.yaml", DESIGN_SAMPLES, "two designs x three fields on a plate only (synthetic)")
