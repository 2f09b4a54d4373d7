"""Cost and accuracy of one Cosserat cantilever steady state (design/dynamics), beside the static model.

    python tools/bench_dynamics.py                 # table
    python tools/bench_dynamics.py --json          # JSON for machines
    python tools/bench_dynamics.py --elements 40 --design examples/quarter_circle_5mm/design.yaml
    python tools/bench_dynamics.py --inchworm 3    # also: 3 inchworm cycles on the ground (150 mT, 2 s)
    python tools/bench_dynamics.py --dog 3         # also: 3 cycles of the dog (+-75 mT square, 1 s)
    python tools/bench_dynamics.py --dog 1 --dog-angle 45 --swap-rear --repeats 0   # the field-angle study

Case: by default the uniform 50 mm, 10 x 3 beam at q = 20, field at 90 deg (--q, --angle), or a design
file (--design). Reported: the import of pyelastica, the first run (includes numba's compile of the
magnetic-torque kernel; pyelastica's own kernels are cached on disk after the first ever run), then
the median of --repeats warm runs as wall and CPU time of this process (on a shared machine the wall
time mostly measures the others), steps, microseconds per step and the tip error / L against the
static model (design.rod at 401 nodes). With --inchworm N: N cycles of the examples/inchworm body on
the ground (design.dynamics.ground, triangle 0 -> 150 mT -> 0, period 2 s): wall and CPU time,
delta per cycle and h. With --dog N: N cycles of the examples/dog_trot legs under the body
(design.dynamics.legged, alternating +-75 mT, period 1 s, rise 0.05 s, at --dog-angle deg; --swap-rear
swaps the rear legs' designs left <-> right): wall and CPU time, steps, delta per cycle, the lifted
diagonal pair per half cycle and each foot's largest clearance. --repeats 0 skips the cantilever.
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
    ap.add_argument("--inchworm", type=int, default=0, metavar="CYCLES", help="also time the inchworm")
    ap.add_argument("--dog", type=int, default=0, metavar="CYCLES", help="also time the dog")
    ap.add_argument("--dog-angle", type=float, default=0.0, help="the dog's field angle (deg, 0 = right)")
    ap.add_argument("--swap-rear", action="store_true", help="swap the dog's rear leg designs left <-> right")
    ap.add_argument("--dog-elements", type=int, default=None, help="elements per dog leg")
    args = ap.parse_args(argv)
    if args.repeats <= 0:  # only the robots
        out: dict = {}
        if args.inchworm > 0:
            out["inchworm"] = inchworm(args.inchworm)
        if args.dog > 0:
            out["dog"] = dog(args.dog, args.dog_angle, args.swap_rear, args.dog_elements)
        print(json.dumps(out, indent=2) if args.json else render_robots(out))
        return 0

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
    if args.inchworm > 0:
        out["inchworm"] = inchworm(args.inchworm)
    if args.dog > 0:
        out["dog"] = dog(args.dog, args.dog_angle, args.swap_rear, args.dog_elements)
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
    print(render_robots(out))
    return 0


def render_robots(out: dict) -> str:
    lines = []
    if "inchworm" in out:
        iw = out["inchworm"]
        lines.append(
            f"Inchworm on the ground: {iw['cycles']} cycles at {iw['field_mT']:g} mT, period {iw['period_s']:g} s"
        )
        for key in ("elements", "steps", "wall_s", "cpu_s", "delta_per_cycle_mm", "peak_height_mm"):
            v = iw[key]
            lines.append(f"  {key:<18} {v:.3f}" if isinstance(v, float) else f"  {key:<18} {v}")
    if "dog" in out:
        d = out["dog"]
        lines.append(
            f"Dog: {d['cycles']} cycles of +-{d['field_mT']:g} mT at {d['angle_deg']:g} deg, period {d['period_s']:g} s"
            + (" (rear designs swapped)" if d["swap_rear"] else "")
        )
        for key in ("elements", "steps", "simulated_s", "wall_s", "cpu_s", "delta_per_cycle_mm", "diverged_at_s",
                    "alternates", "max_abs_roll_deg", "max_abs_pitch_deg", "min_body_height_mm"):  # fmt: skip
            v = d[key]
            lines.append(f"  {key:<18} {v:.3f}" if isinstance(v, float) else f"  {key:<18} {v}")
        for h in d["half_cycles"]:
            clr = " ".join(f"{k} {v:.2f}" for k, v in h["max_clearance_mm"].items())
            lines.append(
                f"  half {h['index']} (B {h['field_sign']:+d}): lifted pair {h['pair_lifted']}; max clearance mm: {clr}"
            )
    return "\n".join(lines)


def inchworm(cycles: int, field_mT: float = 150.0, period_s: float = 2.0) -> dict:
    from design.dynamics.ground import GroundSettings, full_body_beam, simulate_ground
    from design.fieldprogram import triangle

    root = Path(__file__).resolve().parents[1]
    beam = full_body_beam(load_design(root / "examples" / "inchworm" / "design.yaml"))
    settings = GroundSettings()
    w, c = time.perf_counter(), time.process_time()
    res = simulate_ground(beam, triangle(field_mT, period_s, cycles), settings)
    return {
        "cycles": cycles,
        "field_mT": field_mT,
        "period_s": period_s,
        "elements": settings.elements,
        "steps": res.steps,
        "wall_s": time.perf_counter() - w,
        "cpu_s": time.process_time() - c,
        "delta_per_cycle_mm": res.delta_per_cycle_mm,
        "peak_height_mm": res.peak_height_mm,
    }


def dog(cycles: int, angle_deg: float = 0.0, swap_rear: bool = False, elements: int | None = None) -> dict:
    from design.dynamics.cantilever import CosseratBeam, SimulationDiverged
    from design.dynamics.legged import (
        PAPER_DOG_BODY,
        LeggedSettings,
        alternating_field,
        dog_legs,
        simulate_legged,
    )  # fmt: skip

    root = Path(__file__).resolve().parents[1] / "examples" / "dog_trot"
    beams = {k: CosseratBeam.from_design(load_design(root / f"{k}.yaml"))
             for k in ("front_right", "front_left", "rear_right", "rear_left")}  # fmt: skip
    rr, rl = (
        (beams["rear_left"], beams["rear_right"]) if swap_rear else (beams["rear_right"], beams["rear_left"])
    )
    legs = dog_legs(beams["front_right"], beams["front_left"], rr, rl)
    settings = LeggedSettings() if elements is None else LeggedSettings(elements=elements)
    program = alternating_field(75.0, 1.0, cycles, angle_deg=angle_deg)
    w, c = time.perf_counter(), time.process_time()
    out = {"cycles": cycles, "field_mT": 75.0, "period_s": 1.0, "angle_deg": angle_deg, "swap_rear": swap_rear,
           "elements": settings.elements, "diverged_at_s": None}  # fmt: skip
    try:
        res = simulate_legged(PAPER_DOG_BODY, legs, program, settings)
    except SimulationDiverged as exc:
        out.update(diverged_at_s=exc.time_s, steps=0, simulated_s=exc.time_s, wall_s=time.perf_counter() - w,
                   cpu_s=time.process_time() - c, delta_per_cycle_mm=float("nan"), alternates=False,
                   max_abs_roll_deg=float("nan"), max_abs_pitch_deg=float("nan"),
                   min_body_height_mm=float("nan"), half_cycles=[])  # fmt: skip
        return out
    out.update(
        steps=res.steps, simulated_s=float(res.times_s[-1]), wall_s=time.perf_counter() - w,
        cpu_s=time.process_time() - c, delta_per_cycle_mm=res.delta_per_cycle_mm, alternates=res.alternates,
        max_abs_roll_deg=float(np.max(np.abs(res.roll_deg))), max_abs_pitch_deg=float(np.max(np.abs(res.pitch_deg))),
        min_body_height_mm=float(np.min(res.body_mm[:, 1])),
        half_cycles=[{"index": h.index, "field_sign": h.field_sign, "pair_lifted": h.pair_lifted,
                      "lifted": list(h.lifted), "max_clearance_mm": h.max_clearance_mm} for h in res.half_cycles],
    )  # fmt: skip
    return out


if __name__ == "__main__":
    raise SystemExit(main())
