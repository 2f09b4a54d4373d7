"""One gait simulation from a file, for `voxfab simulate`: the input (an inchworm half design or a
body file) under a field program -> the run's measures (delta per cycle, h, the feet's contact
timeline), its summary for JSON, and its pictures (trajectory beside the field program, GIF).

The CLI parses and renders; everything between the file and the written outputs is here, so a
script gets the same run as the operator. Outputs are written atomically into one folder.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from design.fieldprogram import FieldProgram, triangle


class GaitInputError(ValueError):
    """A simulate input or option that cannot be run (the CLI's exit 2)."""


@dataclass(frozen=True)
class GaitOptions:
    """What an operator may change about a run; None keeps the model's default (docs/dynamics.md)."""

    elements: int | None = None
    mu_forward: float | None = None
    mu_backward: float | None = None
    mu_sideways: float | None = None
    damping_per_s: float | None = None
    dt_factor: float | None = None  # time step / the stable estimate (numerics: docs/dynamics.md)
    duration_s: float | None = None

    def overrides(self) -> dict[str, Any]:
        """The settings fields this run changes (names as GroundSettings/LeggedSettings spell them)."""
        keys = ("elements", "mu_forward", "mu_backward", "mu_sideways", "damping_per_s", "dt_factor")
        return {k: getattr(self, k) for k in keys if getattr(self, k) is not None}


@dataclass
class GaitRun:
    """A finished run: what was simulated, the raw result and the measures the report shows."""

    kind: str  # "inchworm" | "legged"
    source: Path
    program: FieldProgram
    result: Any  # GroundResult | LeggedResult
    measures: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """The run as plain data (the CLI's --json and summary.json)."""
        r = self.result
        return {
            "kind": self.kind,
            "input": str(self.source),
            "field_program": self.program.name,
            "period_s": self.program.period_s,
            "simulated_s": round(float(r.times_s[-1]), 6),
            "steps": int(r.steps),
            "dt_s": float(f"{r.dt_s:.4g}"),
            "wall_s": round(float(r.wall_s), 3),
            **self.measures,
        }


def default_program(kind: str, field_mT: float) -> FieldProgram:
    """The field a run gets without --field: the inchworm's periodic 0 -> B -> 0 at its design field
    (paper Fig. 6e), three cycles of 2 s; legs: the alternating +-B along world +X (Fig. 7e), three
    cycles of 1 s."""
    if kind == "inchworm":
        return triangle(field_mT, 2.0, 3)
    from design.dynamics.legged import alternating_field

    return alternating_field(field_mT, 1.0, 3)


def simulate_file(
    path: Path,
    program: FieldProgram | None,
    options: GaitOptions = GaitOptions(),
    progress: Callable[[float, float], None] | None = None,
) -> GaitRun:
    """Load ``path`` and run it under ``program`` (None: the input's default program)."""
    from design.body import is_body_file, load_body
    from design.designfile import load_design

    if is_body_file(path):
        body = load_body(path)
        if body.kind == "soft":
            return _run_inchworm(path, body.beam_designs()[0][1], program, options, progress)
        return _run_legged(path, body, program, options, progress)
    design = load_design(path)
    if design.boundary != "inchworm_half":
        raise GaitInputError(
            f"{path}: a design file to simulate must be an inchworm half (boundary inchworm_half), "
            f"got boundary {design.boundary}; give a body file for legs on a body"
        )
    return _run_inchworm(path, design, program, options, progress)


def _run_inchworm(path, design, program, options, progress) -> GaitRun:
    import dataclasses

    from design.dynamics.ground import GroundSettings, full_body_beam, simulate_ground

    program = program or default_program("inchworm", design.field.magnitude_mT)
    try:
        settings = dataclasses.replace(GroundSettings(), **options.overrides())
    except ValueError as exc:
        raise GaitInputError(str(exc)) from None
    res = simulate_ground(
        full_body_beam(design), program, settings, duration_s=options.duration_s, progress=progress
    )
    t_end = float(res.times_s[-1])
    peak = max(abs(b) for t, b in zip(program.times_s, program.field_mT) if t <= t_end + 1e-9)
    measures = {
        "elements": settings.elements,
        "friction": {
            "forward": settings.mu_forward,
            "backward": settings.mu_backward,
            "sideways": settings.mu_sideways,
        },  # fmt: skip
        "delta_mm": [round(d, 4) for d in res.delta_mm],
        "delta_per_cycle_mm": round(res.delta_per_cycle_mm, 4),
        "peak_height_mm": round(res.peak_height_mm, 4),
        "static_height_mm": round(static_height_mm(design, peak), 4) if peak > 0 else 0.0,
        "peak_field_mT": peak,
        "displacement_mm": round(float(res.centroid_x_mm[-1] - res.centroid_x_mm[0]), 4),
    }
    return GaitRun("inchworm", Path(path), program, res, measures)


def _run_legged(path, body, program, options, progress) -> GaitRun:
    """A rigid body on its legs (design.dynamics.legged), each leg placed as the body file says."""
    import dataclasses

    from design.body import body_to_sim, wrap_deg
    from design.dynamics.cantilever import CosseratBeam
    from design.dynamics.legged import LeggedSettings, LegMount, RigidBodySpec, simulate_legged

    sim = body_to_sim(body)
    try:
        legs = [
            LegMount(b.name, CosseratBeam.from_design(b.design), b.x_mm, b.z_mm,
                     tilt_deg=wrap_deg(b.axis_angle_deg + 90.0))  # fmt: skip
            for b in sim.beams
        ]
        spec = RigidBodySpec(sim.mass_g, sim.length_mm, sim.width_mm, sim.thickness_mm)
        settings = dataclasses.replace(LeggedSettings(), **options.overrides())
    except ValueError as exc:
        raise GaitInputError(f"{path}: {exc}") from None
    program = program or default_program("legged", sim.beams[0].design.field.magnitude_mT)
    try:
        res = simulate_legged(spec, legs, program, settings, duration_s=options.duration_s, progress=progress)
    except ValueError as exc:
        raise GaitInputError(f"{path}: {exc}") from None
    half = [
        {"index": h.index, "start_s": round(h.start_s, 4), "field_sign": h.field_sign,
         "lifted": list(h.lifted), "pair_lifted": h.pair_lifted,
         "max_clearance_mm": {k: round(v, 3) for k, v in h.max_clearance_mm.items()}}
        for h in res.half_cycles
    ]  # fmt: skip
    measures = {
        "elements": settings.elements,
        "friction": {"forward": settings.mu_forward, "backward": settings.mu_backward,
                     "sideways": settings.mu_sideways},  # fmt: skip
        "legs": list(res.leg_names),
        "alternates": res.alternates,
        "half_cycles": half,
        "delta_mm": [round(d, 4) for d in res.delta_mm],
        "delta_per_cycle_mm": round(res.delta_per_cycle_mm, 4),
        "displacement_mm": round(float(res.body_mm[-1, 0] - res.body_mm[0, 0]), 4),
        "lowest_body_height_mm": round(float(np.min(res.body_mm[:, 1])), 3),
        "largest_roll_deg": round(float(np.max(np.abs(res.roll_deg))), 2),
        "largest_pitch_deg": round(float(np.max(np.abs(res.pitch_deg))), 2),
        "total_weight_mN": round(res.total_weight_N * 1e3, 4),
    }
    return GaitRun("legged", Path(path), program, res, measures)


def static_height_mm(design, field_mT: float) -> float:
    """The static model's body height at ``field_mT`` (design.rod, on the frictionless ground): the
    slow-field limit the simulated h is checked against (docs/dynamics.md)."""
    from design.rod import RodProblem, solve_levels

    prob = RodProblem.from_design(design, nodes=201, field_mT=field_mT)
    sol = solve_levels(prob, np.asarray(design.levels), design.beam.layers)
    return float(np.max(sol.y_m)) * 1e3


# --------------------------------------------------------------------------- outputs


def trajectory_csv(run: GaitRun) -> str:
    """The time series as CSV: time, field, and the run's tracked quantities (mm; legs: the body's
    centre, pitch and roll, each foot's clearance and contact 0/1)."""
    r = run.result
    b_mT, ang = run.program.field_at(np.asarray(r.times_s))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    if run.kind == "inchworm":
        w.writerow(["time_s", "field_mT", "angle_deg", "centroid_x_mm", "height_mm"])
        cols = [r.centroid_x_mm, r.height_mm]
    else:
        names = list(r.leg_names)
        w.writerow(["time_s", "field_mT", "angle_deg", "body_x_mm", "body_y_mm", "body_z_mm", "pitch_deg",
                    "roll_deg", *[f"{n}_clearance_mm" for n in names], *[f"{n}_contact" for n in names]])  # fmt: skip
        cols = [*r.body_mm.T, r.pitch_deg, r.roll_deg, *r.clearance_mm.T, *r.contact.T.astype(int)]
    for row in zip(r.times_s, b_mT, ang, *cols, strict=True):
        w.writerow([f"{v:.6g}" for v in row])
    return buf.getvalue()


def write_pictures(run: GaitRun, out: Path, gif: bool = True) -> list[Path]:
    """The run's pictures in ``out``: gait.png (the field above the motion), for legs also
    timeline.png (which feet are off the ground when, as the paper's Fig. 7f), and gait.gif."""
    from design.dynamics import animate

    written = [out / "gait.png"]
    if run.kind == "inchworm":
        plot_run(run, written[0])
        if gif:
            written.append(animate.animate_ground(run.result, run.program, out / "gait.gif"))
        return written
    animate.plot_trajectory(run.result, written[0])
    written.append(animate.plot_contact_timeline(run.result, out / "timeline.png"))
    if gif:
        written.append(animate.animate_legged(run.result, run.program, out / "gait.gif"))
    return written


def plot_run(run: GaitRun, path: Path) -> None:
    """A PNG: the field program above the body's displacement and height, per-cycle delta marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from design.fileio import write_atomic

    r = run.result
    t = np.asarray(r.times_s)
    b_mT, _ = run.program.field_at(t)
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 7.0), sharex=True)
    axes[0].plot(t, b_mT, color="tab:purple")
    axes[0].set_ylabel("field (mT)")
    axes[0].set_title(f"{run.source} under {run.program.name}")
    axes[1].plot(t, r.centroid_x_mm - r.centroid_x_mm[0], color="tab:blue")
    axes[1].set_ylabel("displacement (mm)")
    if run.program.period_s:
        for k in range(1, int(math.floor(t[-1] / run.program.period_s + 1e-9)) + 1):
            axes[1].axvline(k * run.program.period_s, color="0.8", lw=0.8)
    d = run.measures.get("delta_per_cycle_mm")
    if d is not None:
        axes[1].text(0.01, 0.9, f"delta {d:.2f} mm / cycle", transform=axes[1].transAxes, va="top")
    axes[2].plot(t, r.height_mm, color="tab:green")
    h_static = run.measures.get("static_height_mm")
    if h_static:
        axes[2].axhline(h_static, color="k", ls="--", lw=0.8, label=f"static model {h_static:.2f} mm")
        axes[2].legend(loc="upper right", fontsize=8)
    axes[2].set_ylabel("height h (mm)")
    axes[2].set_xlabel("time (s)")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    write_atomic(path, buf.getvalue())


__all__ = [
    "GaitInputError",
    "GaitOptions",
    "GaitRun",
    "default_program",
    "plot_run",
    "simulate_file",
    "write_pictures",
    "static_height_mm",
    "trajectory_csv",
]
