"""The paper's Fig. 4f as one study: design a target anew at each voxel length (design.nested: a finer
length is never worse than a coarser one that divides it), compile, check and time each design
through fab.job.prepare, merged (voxfab's compiler: same-direction neighbours in one filament) and
one voxel at a time (the compiler's naive layout), and set fitness and print time side by side.

Unlike `voxfab estimate --resample-voxel-length` (one design's levels resampled, fab.sweep), every
point here is its own optimised design, so the number of filaments, valve openings and stops at
each length is that of a real design at that length.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from design.designfile import save_design
from design.nested import NestedResult, design_lengths
from design.request import DesignOptions, DesignRequest
from fab.errors import BadInput
from fab.profiles import Profile
from fab.timing import TimeEstimate

StudyProgress = Callable[[str], None]  # called with a short description of the step starting
MAX_STUDY_VOXELS = 500  # per beam: the rod model and the climb at 0.1 mm on a 50 mm beam take hours


@dataclass(frozen=True)
class LengthPoint:
    """One voxel length of the study: its design (nested search) and its print, merged and naive."""

    nested: NestedResult
    merged: TimeEstimate
    naive: TimeEstimate
    filaments: int  # Print ops of the merged toolpath
    naive_filaments: int
    valve_openings: int  # DispenseOn ops (each pays the valve switch and the start dwell)
    naive_valve_openings: int
    lifts: int
    naive_lifts: int
    errors: int  # check findings of severity error (the merged toolpath)
    warnings: int

    @property
    def voxel_length_mm(self) -> float:
        return self.nested.voxel_length_mm

    @property
    def fitness(self) -> float:
        return self.nested.fitness

    def to_dict(self) -> dict:
        return {
            **self.nested.to_dict(),
            "print_time_s": self.merged.total_s,
            "naive_print_time_s": self.naive.total_s,
            "filaments": self.filaments,
            "naive_filaments": self.naive_filaments,
            "valve_openings": self.valve_openings,
            "naive_valve_openings": self.naive_valve_openings,
            "lifts": self.lifts,
            "naive_lifts": self.naive_lifts,
            "check_errors": self.errors,
            "check_warnings": self.warnings,
            "breakdown_s": self.merged.breakdown(),
            "naive_breakdown_s": self.naive.breakdown(),
        }


@dataclass(frozen=True)
class VoxelLengthStudy:
    """The study's points, coarsest first, and what it was run with."""

    target: str
    profile: str
    policy: str
    seed: int
    points: tuple[LengthPoint, ...]
    inputs: dict | None = None  # material, gravity, robust where given (inputs_of): shown, else as before

    def ratios(self) -> dict:
        """Finest / coarsest: print time merged and naive, fitness, and the counts behind the time."""
        a, b = self.points[-1], self.points[0]  # finest, coarsest

        def r(x: float, y: float) -> float | None:
            return x / y if y else None

        return {
            "fine_mm": a.voxel_length_mm,
            "coarse_mm": b.voxel_length_mm,
            "time_ratio": r(a.merged.total_s, b.merged.total_s),
            "naive_time_ratio": r(a.naive.total_s, b.naive.total_s),
            "fitness_ratio": r(a.fitness, b.fitness),
            "valve_openings_ratio": r(a.valve_openings, b.valve_openings),
            "naive_valve_openings_ratio": r(a.naive_valve_openings, b.naive_valve_openings),
        }

    def explanation(self) -> str:
        """The time ratio in words, from the measured breakdown: which categories the added time is."""
        if len(self.points) < 2:
            return "One voxel length: no trend."
        q = self.ratios()
        a, b = self.points[-1], self.points[0]
        lines = [
            f"From {q['coarse_mm']:g} mm to {q['fine_mm']:g} mm voxels the fitness goes from "
            f"{100 * b.fitness:.3f} % to {100 * a.fitness:.3f} % RMS/L and the print time grows "
            f"{q['time_ratio']:.1f}x merged ({b.merged.total_s:.0f} s to {a.merged.total_s:.0f} s) and "
            f"{q['naive_time_ratio']:.1f}x one voxel at a time ({b.naive.total_s:.0f} s to {a.naive.total_s:.0f} s)."
        ]
        for name, fine, coarse, vf, vc in (
            ("merged", a.merged, b.merged, a.valve_openings, b.valve_openings),
            ("one voxel at a time", a.naive, b.naive, a.naive_valve_openings, b.naive_valve_openings),
        ):
            added = fine.total_s - coarse.total_s
            if added <= 0:
                continue
            fb, cb = fine.breakdown(), coarse.breakdown()
            shares = sorted(((fb[k] - cb[k], k) for k in fb), reverse=True)
            top = ", ".join(
                f"{_label(k)} {d:.0f} s ({100 * d / added:.0f} %)" for d, k in shares[:3] if d > 0
            )
            lines.append(
                f"{name}: of the {added:.0f} s added, {top}. The deposited length is the same at every "
                f"length ({coarse.printing_s:.0f} s vs {fine.printing_s:.0f} s of printing); what grows is "
                f"the number of valve openings ({vc} to {vf}, {vf / max(vc, 1):.1f}x), each paying the "
                f"profile's valve switching, start/stop dwells, lift and travel."
            )
        return "\n\n".join(lines)


def _label(key: str) -> str:
    from fab.report import LABELS

    return LABELS.get(key, key)


def check_lengths(lengths: Sequence[float], beam_length_mm: float) -> list[float]:
    """The voxel lengths, coarsest first; BadInput naming --lengths for one that does not divide the
    beam or makes too many voxels."""
    out = sorted({float(v) for v in lengths}, reverse=True)
    if not out:
        raise BadInput("--lengths: give at least one voxel length (example: 1,2,5,10)")
    for v in out:
        if not (math.isfinite(v) and v > 0):
            raise BadInput(f"--lengths: {v!r} must be a positive number of mm")
        m = beam_length_mm / v
        if abs(m - round(m)) > 1e-6 or round(m) < 1:
            raise BadInput(f"--lengths: {v:g} mm does not divide the beam length {beam_length_mm:g} mm")
        if m > MAX_STUDY_VOXELS:
            raise BadInput(f"--lengths: {v:g} mm makes {m:.0f} voxels (at most {MAX_STUDY_VOXELS})")
    return out


def parse_lengths(text: str) -> list[float]:
    """--lengths 1,2,5,10 -> [10, 5, 2, 1] (sign and divisibility are checked by check_lengths)."""
    out = []
    for part in str(text).split(","):
        try:
            out.append(float(part.strip()))
        except ValueError:
            raise BadInput(f"--lengths: {part.strip()!r} is not a number (example: 1,2,5,10)") from None
    return out


def _point(nr: NestedResult, profile: Profile, policy: str, folder: Path) -> LengthPoint:
    """Compile, check and time one design through fab.job.prepare (merged and naive)."""
    from fab.job.prepare import prepare

    path = folder / f"{nr.design.name}.yaml"
    save_design(nr.design, path)
    job = prepare([path], profile, policy, designs_only=True, emit=False, timing=True, naive=True)
    tp, tn = job.toolpath, job.naive
    ct, cn = tp.counts(), tn.counts()
    sev = [f.severity for f in job.findings]
    return LengthPoint(
        nested=nr, merged=job.estimate, naive=job.naive_estimate,
        filaments=ct["filaments"], naive_filaments=cn["filaments"],
        valve_openings=ct.get("DispenseOn", 0), naive_valve_openings=cn.get("DispenseOn", 0),
        lifts=ct["lifts"], naive_lifts=cn["lifts"], errors=sev.count("error"), warnings=sev.count("warning"),
    )  # fmt: skip


def run_study(
    target: str,
    lengths_mm: Sequence[float],
    profile: Profile,
    options: DesignOptions | None = None,
    policy: str = "auto",
    restarts: int = 0,
    progress: StudyProgress | None = None,
) -> VoxelLengthStudy:
    """Design ``target`` at each voxel length (design.nested), then compile, check and time each.
    Raises RequestError (a bad design option), BadInput (a bad length or policy), NotConvergedError."""
    from fab.job.prepare import check_policy

    check_policy(policy)
    o = options if options is not None else DesignOptions()
    beam_mm = DesignRequest.resolve(target, o).beam.length_mm
    lengths = check_lengths(lengths_mm, beam_mm)
    say = progress or (lambda _s: None)
    nested = design_lengths(
        target, lengths, o, progress=lambda vl, step: say(f"{vl:g} mm: {step}"), restarts=restarts
    )
    points = []
    with tempfile.TemporaryDirectory(prefix="voxfab-study-") as tmp:
        for nr in nested:
            say(f"{nr.voxel_length_mm:g} mm: compile, check, time")
            points.append(_point(nr, profile, policy, Path(tmp)))
    return VoxelLengthStudy(target, profile.name, policy, o.seed, tuple(points), inputs_of(nested[0].result.request))


def inputs_of(rq: DesignRequest) -> dict | None:
    """The request's material file, gravity and robust setting where not the defaults (None: none is)."""
    out: dict = {}
    if rq.material_file is not None:
        out["material"] = {"name": rq.material_file.name, "sha256": rq.material_file.sha256}
    if rq.gravity != "off":
        out["gravity"] = rq.gravity
    if rq.robust is not None:
        out["robust"] = {"tolerances": rq.robust.spec, "objective": rq.robust.objective, "samples": rq.robust.samples}
    return out or None


def inputs_text(inputs: dict | None) -> str:
    """``material my-ink, gravity down, robust worst of 16 (layer_height=10%)`` ("" for the defaults)."""
    if not inputs:
        return ""
    parts = [f"material {inputs['material']['name']}"] if "material" in inputs else []
    parts += [f"gravity {inputs['gravity']}"] if "gravity" in inputs else []
    if "robust" in inputs:
        r = inputs["robust"]
        parts.append(f"robust: {r['objective']} of {r['samples']} samples ({r['tolerances']})")
    return ", ".join(parts)


def study_options(profile: Profile, profile_name: str, options: dict) -> DesignOptions:
    """The design options of a study on ``profile``: the beam it prints and its magnetic ink where not
    given (fab.job.mainjob.for_profile, as `voxfab design --profile` designs; a --material must agree
    with the ink). Raises RequestError for a bad option, BadInput for a material the ink contradicts."""
    from fab.job.mainjob import for_profile

    return DesignOptions.of(**for_profile(profile, profile_name, {k: v for k, v in options.items() if v is not None}))


def table_rows(study: VoxelLengthStudy) -> list[list]:
    """The Fig. 4f table: per length, fitness, print times, counts and where the design came from (and
    a robust study's objective, last)."""
    robust = bool(study.inputs and "robust" in study.inputs)
    return [
        [
            f"{p.voxel_length_mm:g}", p.nested.design.beam.voxels, f"{100 * p.fitness:.3f}",
            round(p.merged.total_s, 1), round(p.naive.total_s, 1), p.filaments, p.naive_filaments,
            p.valve_openings, p.naive_valve_openings, p.nested.origin,
            *([f"{100 * p.nested.objective:.3f}"] if robust else []),
        ]
        for p in study.points
    ]  # fmt: skip


def table_columns(study: VoxelLengthStudy) -> list[str]:
    """TABLE_COLUMNS, and a robust study's objective (what the nesting never lets get worse)."""
    if not (study.inputs and "robust" in study.inputs):
        return list(TABLE_COLUMNS)
    return [*TABLE_COLUMNS, f"robust {study.inputs['robust']['objective']} (% RMS/L)"]


TABLE_COLUMNS = [
    "voxel (mm)", "voxels", "fitness (% RMS/L)", "time merged (s)", "time 1 voxel at a time (s)",
    "filaments", "filaments naive", "valve openings", "openings naive", "design from",
]  # fmt: skip


def breakdown_table(study: VoxelLengthStudy) -> tuple[list[str], list[list]]:
    """Columns and rows: each time category (s) per length, merged and naive."""
    from fab.report import LABELS

    cols = ["category"]
    for p in study.points:
        cols += [f"{p.voxel_length_mm:g} mm merged", f"{p.voxel_length_mm:g} mm naive"]
    rows = []
    for k in TimeEstimate.CATEGORIES:
        vals = []
        for p in study.points:
            vals += [getattr(p.merged, k), getattr(p.naive, k)]
        if any(v > 0 for v in vals):
            rows.append([LABELS[k], *[round(v, 1) for v in vals]])
    rows.append(["total", *[round(v, 1) for p in study.points for v in (p.merged.total_s, p.naive.total_s)]])
    return cols, rows


def to_json(study: VoxelLengthStudy, written: Sequence[Path] = ()) -> dict:
    return {
        "target": study.target,
        "profile": study.profile,
        "policy": study.policy,
        "seed": study.seed,
        **(study.inputs or {}),
        "points": [p.to_dict() for p in study.points],
        "ratios": study.ratios(),
        "explanation": study.explanation(),
        "written": [str(p) for p in written],
    }


def check_out_dir(out_dir: Path, option: str = "--out") -> None:
    """BadInput unless ``out_dir`` is a folder or can be made one (checked before any work is done)."""
    p = Path(out_dir)
    if p.exists() and not p.is_dir():
        raise BadInput(f"{option} {p}: exists and is not a folder")
    probe = p
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK):
        raise BadInput(f"{option} {p}: {probe} is not a writable folder")


def write_outputs(study: VoxelLengthStudy, out_dir: Path) -> list[Path]:
    """The figure (PNG), the HTML report, the table (CSV), the JSON and each length's design file,
    in ``out_dir``; every picture is rendered before anything is written, each file atomically."""
    import csv
    import io
    import json

    from design.fileio import write_atomic
    from fab.report import write_report
    from fab.study.plots import study_figure_png, study_report

    png = study_figure_png(study)
    report = study_report(study, png)
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(table_columns(study))
    w.writerows(table_rows(study))
    out_dir = Path(out_dir)
    check_out_dir(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BadInput(f"--out {out_dir}: cannot create: {exc.strerror or exc}") from None
    if not out_dir.is_dir():
        raise BadInput(f"--out {out_dir}: not a folder")
    written = []
    try:
        for p in study.points:
            path = out_dir / f"{p.nested.design.name}.yaml"
            save_design(p.nested.design, path)
            written.append(path)
        for name, data in (("voxel_length.png", png), ("voxel_length.csv", buf.getvalue())):
            write_atomic(out_dir / name, data)
            written.append(out_dir / name)
        write_atomic(out_dir / "voxel_length.json", json.dumps(to_json(study), indent=2) + "\n")
        written.append(out_dir / "voxel_length.json")
    except OSError as exc:
        raise BadInput(f"--out {out_dir}: cannot write: {exc.strerror or exc}") from None
    written += write_report(report, out_dir / "report.html")
    return written
