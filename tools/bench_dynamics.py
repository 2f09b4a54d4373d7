"""Cost and accuracy of one Cosserat cantilever steady state (design/dynamics), beside the static model.

    python tools/bench_dynamics.py                 # table
    python tools/bench_dynamics.py --json          # JSON for machines
    python tools/bench_dynamics.py --elements 40 --design examples/quarter_circle_5mm/design.yaml

Case: by default the uniform 50 mm, 10 x 3 beam at q = 20, field at 90 deg (--q, --angle), or a design
file (--design). Reported: the import of pyelastica, the first run (includes numba's compile of the
magnetic-torque kernel; pyelastica's own kernels are cached on disk after the first ever run), then
the median of --repeats warm runs as wall and CPU time of this process (on a shared machine the wall
time mostly measures the others), steps, microseconds per step and the tip error / L against the
static model (design.rod at 401 nodes).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from design.designfile import Beam, Design, Field, load_design  # noqa: E402


def uniform(q: float, angle_deg: float, beam_cls) -> Design:
    d0 = Design(beam=Beam(length_mm=50.0, voxel_length_mm=5.0, layers=3), levels=(3,) * 10, field=Field(1.0))
    cb = beam_cls.from_design(d0)
    b_T = q * cb.bending_stiffness_N_m2 / (cb.area_m2 * cb.magnetization_A_m[0] * cb.length_m**2)
    return dataclasses.replace(d0, field=Field(b_T * 1e3, angle_deg), name=f"uniform-q{q:g}-{angle_deg:g}deg")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print JSON instead of a table")
    ap.add_argument("--repeats", type=int, default=3, help="warm runs (median reported)")
    ap.add_argument("--elements", type=int, default=None, help="rod elements (default: CosseratSettings)")
    ap.add_argument("--q", type=float, default=20.0, help="dimensionless load of the uniform beam")
    ap.add_argument("--angle", type=float, default=90.0, help="field angle (deg) of the uniform beam")
    ap.add_argument("--design", type=Path, default=None, help="a cantilever design file instead")
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    from design.dynamics.cantilever import CosseratBeam, CosseratSettings, static_tip_mm, steady_state

    import_s = time.perf_counter() - t0
    settings = CosseratSettings() if args.elements is None else CosseratSettings(elements=args.elements)
    design = load_design(args.design) if args.design else uniform(args.q, args.angle, CosseratBeam)
    ref = np.array(static_tip_mm(design))

    t0 = time.perf_counter()
    first = steady_state(design, settings)
    first_s = time.perf_counter() - t0
    walls, cpus, res = [], [], first
    for _ in range(max(1, args.repeats)):
        w, c = time.perf_counter(), time.process_time()
        res = steady_state(design, settings)
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    err = float(np.hypot(*(np.array(res.tip_mm) - ref))) / design.beam.length_mm
    out = {
        "case": design.name,
        "elements": res.elements,
        "ramp_s": settings.ramp_s,
        "simulated_s": res.time_s,
        "steps": res.steps,
        "dt_s": res.dt_s,
        "steady": res.steady,
        "tip_error_L": err,
        "import_s": import_s,
        "first_run_wall_s": first_s,
        "wall_s": statistics.median(walls),
        "cpu_s": statistics.median(cpus),
        "us_per_step_cpu": statistics.median(cpus) / res.steps * 1e6,
    }
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"Cosserat cantilever steady state: {out['case']}")
    for key, fmt in (
        ("elements", "{}"),
        ("ramp_s", "{:g} s"),
        ("simulated_s", "{:.3f} s"),
        ("steps", "{}"),
        ("dt_s", "{:.3g} s"),
        ("steady", "{}"),
        ("tip_error_L", "{:.2e}"),
        ("import_s", "{:.2f} s"),
        ("first_run_wall_s", "{:.2f} s"),
        ("wall_s", "{:.2f} s"),
        ("cpu_s", "{:.2f} s"),
        ("us_per_step_cpu", "{:.0f} us"),
    ):
        print(f"  {key:<18} {fmt.format(out[key])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
