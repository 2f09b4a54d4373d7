"""`voxfab check` (collisions, travel, coverage, magnetization audit) and `voxfab estimate` (print time,
breakdown, voxel-length sweep and an HTML/Markdown report).

Input is one or more design files (``.yaml``/``.yml``: compiled with the compiler first) or one
program file (read back strictly with fab.emit.reader; ``--design`` gives the beams it was compiled
from, for the coverage check and the magnetization audit).

Voxel-length sweep: the same beam is recompiled with each voxel length; its levels are resampled to
the new voxel count by *nearest* sampling (a new voxel takes the level of the old voxel that holds
its centre), so a coarse sweep point is not an optimised design, just the same magnetization profile
at that resolution.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import typer
from rich.console import Console
from rich.progress import Progress
from rich.table import Table as RichTable

from design.designfile import Design, load_design
from fab.compiler import MAX_VOXELS_PER_BEAM
from fab.errors import EXIT_FAILED, BadInput
from fab.profiles import Profile, load_profile
from fab.timing import TimeEstimate, estimate, format_duration
from fab.toolpath import Toolpath

PAPER_FIG4F_RATIO = 11.0  # paper, Fig. 4f: 1 mm voxels print ~11x slower than 10 mm ones
LABELS = {
    "printing_s": "printing",
    "travel_s": "travel",
    "lifts_s": "lifts (lift/lower)",
    "dwells_s": "dwells",
    "tool_changes_s": "tool changes",
    "operator_s": "operator (ink swaps)",
    "valve_s": "valve switching",
    "overhead_s": "command overhead",
}


# --------------------------------------------------------------------------- loading


@dataclass
class Job:
    """What a check/estimate works on: the toolpath, the designs (if known) and where it came from."""

    toolpath: Toolpath
    designs: list[Design] | None
    kind: str  # "design" | "program"
    source: str


def _is_design(path: Path) -> bool:
    return path.suffix.lower() in (".yaml", ".yml")


def _compile(designs: Sequence[Design], profile: Profile, policy: str, naive: bool = False) -> Toolpath:
    from fab.compiler import compile_job

    return compile_job(list(designs), profile, policy=policy, naive=naive)


def load_job(inputs: Sequence[Path], profile: Profile, policy: str, design_files: Sequence[Path] = ()) -> Job:
    """Compile design files, or read one program (with optional --design for its beams)."""
    from fab.voxel import POLICIES

    if policy not in POLICIES:  # refused for program input too, not silently ignored
        raise BadInput(f"--policy: must be one of {', '.join(POLICIES)}, got {policy!r}")
    if not inputs:
        raise BadInput("give a design file (.yaml) or a program file")
    for p in inputs:
        if not p.exists():
            raise BadInput(f"{p}: no such file")
        if p.is_dir():
            raise BadInput(f"{p}: is a directory, not a design or program file")
        if not p.is_file():  # a device or FIFO: /dev/zero would be read forever
            raise BadInput(f"{p}: not a regular file, not a design or program file")
    if all(_is_design(p) for p in inputs):
        if design_files:
            raise BadInput("--design is only for program input (design files are compiled directly)")
        designs = [load_design(p) for p in inputs]
        return Job(_compile(designs, profile, policy), designs, "design", ", ".join(map(str, inputs)))
    if len(inputs) != 1 or any(_is_design(p) for p in inputs):
        raise BadInput("give design files (.yaml) or exactly one program file, not a mix")
    from fab.compiler import place_beams
    from fab.emit.reader import read_program

    path = inputs[0]
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise BadInput(f"{path}: not a voxfab program (not text)") from None
    except OSError as exc:
        raise BadInput(f"{path}: cannot read: {exc.strerror or exc}") from None
    tp = read_program(text, profile, source=str(path))
    designs = [load_design(p) for p in design_files] if design_files else None
    if designs:
        tp = dataclasses.replace(tp, beams=place_beams(designs, profile))
    return Job(tp, designs, "program", str(path))


# --------------------------------------------------------------------------- sweep


def resample_levels(levels: Sequence[int], length_mm: float, new_voxel_mm: float) -> tuple[int, ...]:
    """Nearest resampling: new voxel j takes the level of the old voxel holding its centre."""
    m_old = len(levels)
    m_new = _voxel_count(length_mm, new_voxel_mm)
    old_lv = length_mm / m_old
    return tuple(
        int(levels[min(m_old - 1, int(math.floor((j + 0.5) * new_voxel_mm / old_lv)))]) for j in range(m_new)
    )


MAX_SWEEP_VOXELS = MAX_VOXELS_PER_BEAM  # what the compiler accepts: a typo (1e-9 mm) must not hang


def _voxel_count(length_mm: float, voxel_mm: float) -> int:
    if not (math.isfinite(voxel_mm) and voxel_mm > 0):
        raise BadInput(f"--sweep-voxel-length: {voxel_mm!r} must be a positive number of mm")
    m = length_mm / voxel_mm
    if m > MAX_SWEEP_VOXELS:
        raise BadInput(
            f"--sweep-voxel-length: {voxel_mm:g} mm makes {m:.0f} voxels of the {length_mm:g} mm beam "
            f"(at most {MAX_SWEEP_VOXELS})"
        )
    if abs(m - round(m)) > 1e-6 or round(m) < 1:
        raise BadInput(
            f"--sweep-voxel-length: {voxel_mm:g} mm does not divide the beam length {length_mm:g} mm"
        )
    return int(round(m))


def parse_lengths(text: str) -> list[float]:
    out = []
    for part in text.split(","):
        part = part.strip()
        try:
            v = float(part)
        except ValueError:
            raise BadInput(f"--sweep-voxel-length: {part!r} is not a number (example: 1,2,5,10)") from None
        if not (math.isfinite(v) and v > 0):
            raise BadInput(f"--sweep-voxel-length: {part!r} must be a positive number of mm")
        out.append(v)
    if not out:
        raise BadInput("--sweep-voxel-length: give at least one voxel length (example: 1,2,5,10)")
    return sorted(set(out))


@dataclass
class SweepPoint:
    voxel_length_mm: float
    voxels: int
    estimate: TimeEstimate
    naive: TimeEstimate
    filaments: int
    lifts: int
    naive_filaments: int
    naive_lifts: int

    def to_dict(self) -> dict:
        return {
            "voxel_length_mm": self.voxel_length_mm,
            "voxels": self.voxels,
            "total_s": self.estimate.total_s,
            "naive_total_s": self.naive.total_s,
            "filaments": self.filaments,
            "lifts": self.lifts,
            "naive_filaments": self.naive_filaments,
            "naive_lifts": self.naive_lifts,
            "breakdown": self.estimate.breakdown(),
            "naive_breakdown": self.naive.breakdown(),
        }


def _rows_printed(tp: Toolpath) -> int:
    """Filament rows along X inside beams (the segments a non-serpentine raster starts and stops)."""
    from fab.toolpath import Print

    return sum(
        1
        for op in tp.ops
        if isinstance(op, Print) and op.prov.beam is not None and abs(op.end[0] - op.start[0]) > 1e-6
    )


def sweep(
    design: Design, profile: Profile, lengths: Sequence[float], policy: str, progress: bool = False
) -> list[SweepPoint]:
    """Recompile ``design`` at each voxel length (levels resampled, nearest) and estimate merged + naive."""
    for lv in lengths:
        _voxel_count(design.beam.length_mm, lv)
    out = []
    con = Console(stderr=True)
    with Progress(console=con, transient=True, disable=not progress) as bar:
        task = bar.add_task("sweeping voxel lengths", total=len(lengths))
        for lv in lengths:
            levels = resample_levels(design.levels, design.beam.length_mm, lv)
            d = dataclasses.replace(
                design, beam=dataclasses.replace(design.beam, voxel_length_mm=lv), levels=levels
            )
            tp = _compile([d], profile, policy)
            tn = _compile([d], profile, policy, naive=True)
            out.append(
                SweepPoint(
                    lv,
                    len(levels),
                    estimate(tp, profile),
                    estimate(tn, profile),
                    _rows_printed(tp),
                    tp.counts()["lifts"],
                    _rows_printed(tn),
                    tn.counts()["lifts"],
                )
            )
            bar.advance(task)
    return out


def ratio_note(points: Sequence[SweepPoint], design: Design, profile: Profile) -> tuple[dict, str]:
    """The 1 mm / 10 mm time ratio beside the paper's ~11x, and where the difference comes from."""
    by = {p.voxel_length_mm: p for p in points}
    lo, hi = min(by), max(by)
    a, b = by[lo], by[hi]
    r = a.estimate.total_s / b.estimate.total_s
    rn = a.naive.total_s / b.naive.total_s
    ok_case = (
        math.isclose(design.beam.length_mm, 50)
        and math.isclose(design.beam.width_mm, 4.8)
        and design.beam.layers == 3
        and math.isclose(lo, 1.0)
        and math.isclose(hi, 10.0)
    )
    pr = profile.process
    # cost of one extra non-serpentine filament segment in this profile (valve, dwells, lift/lower)
    seg_s = (
        pr.start_dwell_s
        + pr.stop_dwell_s
        + 2 * profile.tools[0].valve.switch_s
        + 2 * pr.lift_height_mm / pr.z_speed_mm_s
    )
    dep_s = a.naive.printing_s
    data = {
        "short_mm": lo,
        "long_mm": hi,
        "ratio": r,
        "naive_ratio": rn,
        "paper_ratio": PAPER_FIG4F_RATIO if ok_case else None,
        "voxel_ratio": hi / lo,
    }
    head = (
        f"Print time with {lo:g} mm voxels / {hi:g} mm voxels: {r:.1f}x with voxfab's layout (adjacent voxels "
        f"of the same direction merged into one filament), {rn:.1f}x printing voxel by voxel (naive)."
    )
    if ok_case:
        head += f" The paper (Fig. 4f, 50 x 4.8 mm three-layer beam) reports ~{PAPER_FIG4F_RATIO:.0f}x."
    why = (
        f"Where the difference comes from: the deposited length is the same at every voxel length "
        f"({dep_s:.0f} s of printing here), while the number of filament segments, each paying a fixed "
        f"start/stop cost (valve switching, {pr.start_dwell_s:g} s + {pr.stop_dwell_s:g} s flow dwells, a "
        f"{pr.lift_height_mm:g} mm lift and lower at {pr.z_speed_mm_s:g} mm/s, the travel back: about "
        f"{seg_s:.2f} s plus travel per segment in this profile), grows with the voxel count. Voxel by voxel "
        f"there are {a.naive_filaments} segments at {lo:g} mm against {b.naive_filaments} at {hi:g} mm "
        f"({a.naive_filaments / max(b.naive_filaments, 1):.0f}x), so the ratio is bounded by that segment ratio "
        f"plus extra ink switches, and approaches it only when the per-segment cost dominates the printing. "
        f"Merging same-direction neighbours removes segments ({a.filaments} vs {a.naive_filaments} at "
        f"{lo:g} mm), which lowers the ratio further, by an amount that depends on the design's levels."
    )
    if ok_case:
        why += (
            f" The paper's ~{PAPER_FIG4F_RATIO:.0f}x is above the {hi / lo:.0f}x segment ratio, so its per-voxel "
            f"cost must also grow for short voxels (slower moves and settling, pressure re-equilibration, "
            f"operator handling), none of which the paper quantifies; our model charges only the profile's "
            f"stated dwells, speeds and accelerations. The sweep's coarse designs are the same levels resampled "
            f"(nearest), not re-optimised designs as in the paper."
        )
    return data, head + "\n\n" + why


# --------------------------------------------------------------------------- output


def breakdown_rows(est: TimeEstimate) -> list[list]:
    total = est.total_s or 1.0
    rows = [[LABELS[k], round(v, 2), f"{100 * v / total:.1f} %"] for k, v in est.breakdown().items() if v > 0]
    rows.append(["total", round(est.total_s, 2), format_duration(est.total_s)])
    return rows


def _print_table(title: str, columns: Sequence[str], rows: Sequence[Sequence], con: Console) -> None:
    t = RichTable(title=title)
    for i, c in enumerate(columns):
        t.add_column(c, justify="left" if i == 0 else "right")
    for r in rows:
        t.add_row(*[str(c) for c in r])
    con.print(t)


def build_report(job: Job, profile: Profile, est: TimeEstimate, points: list[SweepPoint] | None):
    from fab import report as rp

    rep = rp.Report(f"voxfab print-time estimate: {job.source}")
    rep.add(
        rp.Text(
            f"Profile {profile.name} ({profile.description}). Estimated print time "
            f"{format_duration(est.total_s)} ({est.total_s:.1f} s) over {est.moves} moves; the machine "
            f"comes to rest {est.stops} times for valve, dwell, tool-change and pause ops. Model: trapezoidal "
            f"velocity profiles, junction speeds by {profile.motion.junction} with lookahead, per-axis limits, "
            f"plus dwells, valve switching, tool changes and operator swaps from the profile."
        ),
        rp.Table("Breakdown", ["category", "seconds", "share"], breakdown_rows(est)),
    )
    layers = list(est.by_layer_s)
    stacked = {
        LABELS[c]: [est.by_layer_breakdown_s[k][c] for k in layers]
        for c in est.CATEGORIES
        if any(est.by_layer_breakdown_s[k][c] > 0 for k in layers)
    }
    rep.add(
        rp.Chart(
            "Time per layer",
            rp.bar_chart(
                [("layer " + k) if k != "other" else "other" for k in layers],
                [est.by_layer_s[k] for k in layers],
                title="Estimated time per layer, by category",
                xlabel="layer (provenance); other = start, primes, tool changes, park",
                ylabel="time (s)",
                stacked=stacked,
            ),
            "per_layer",
            "Ops without a layer (start, prime lines, parking) are counted under 'other'.",
        ),
        rp.Table("Per layer", ["layer", "seconds"], [[k, round(v, 2)] for k, v in est.by_layer_s.items()]),
    )
    if points:
        xs = [p.voxel_length_mm for p in points]
        rep.add(
            rp.Chart(
                "Print time against voxel length",
                rp.line_chart(
                    xs,
                    {
                        "voxfab layout (merged runs)": [p.estimate.total_s for p in points],
                        "voxel by voxel (naive)": [p.naive.total_s for p in points],
                    },
                    title="Estimated print time against voxel length",
                    xlabel="voxel length (mm)",
                    ylabel="print time (s)",
                ),
                "sweep",
                "Levels resampled to each voxel count by nearest sampling (a new voxel takes the level of the "
                "old voxel holding its centre).",
            ),
            rp.Table(
                "Voxel-length sweep",
                [
                    "voxel length (mm)",
                    "voxels",
                    "time (s)",
                    "naive time (s)",
                    "filaments",
                    "naive filaments",
                    "lifts",
                ],
                [
                    [
                        p.voxel_length_mm,
                        p.voxels,
                        round(p.estimate.total_s, 1),
                        round(p.naive.total_s, 1),
                        p.filaments,
                        p.naive_filaments,
                        p.lifts,
                    ]
                    for p in points
                ],
            ),
        )
        if len(points) > 1:
            rep.add(rp.Text(ratio_note(points, job.designs[0], profile)[1]))
    return rep


def register(app: typer.Typer) -> None:
    """Add `voxfab check` and `voxfab estimate` to the voxfab app."""

    @app.command("check")
    def check_cmd(
        inputs: list[Path] = typer.Argument(..., help="Design file(s) (.yaml) or one program file."),
        profile: str = typer.Option(..., "--profile", "-p", help="Printer profile name or path."),
        design: list[Path] = typer.Option([], "--design", help="Design file(s) a program was compiled from."),
        policy: str = typer.Option(
            "auto", "--policy", help="Stack policy when compiling: auto|inactive|cancel."
        ),
        json_out: bool = typer.Option(False, "--json", help="Print the findings as JSON."),
    ) -> None:
        """Check a toolpath: collisions, machine travel, layer heights, coverage, magnetization audit.

        Exit code 1 when any finding is an error, 2 on bad input.

        Example: voxfab check beam.yaml --profile simulated
        Example: voxfab check beam.gcode --profile simulated --design beam.yaml --json
        """
        from fab.checks import counts, has_errors, run_checks

        prof = load_profile(profile)
        job = load_job(inputs, prof, policy, design)
        findings = run_checks(job.toolpath, prof, job.designs)
        c = counts(findings)
        if json_out:
            doc = {
                "input": job.source,
                "kind": job.kind,
                "profile": prof.name,
                "ok": not has_errors(findings),
                "counts": c,
                "findings": [f.to_dict() for f in findings],
            }
            typer.echo(json.dumps(doc, indent=2))
        else:
            con = Console()
            t = RichTable(title=f"voxfab check: {job.source} on {prof.name}")
            for col in ("severity", "kind", "op", "layer", "voxel", "x, y, z (mm)", "message"):
                t.add_column(col)
            style = {"error": "bold red", "warning": "yellow", "info": "dim"}
            for f in findings:
                xyz = (
                    ""
                    if f.x_mm is None
                    else f"{f.x_mm:.2f}, {f.y_mm:.2f}" + ("" if f.z_mm is None else f", {f.z_mm:.2f}")
                )
                t.add_row(
                    f"[{style[f.severity]}]{f.severity}[/]",
                    f.kind,
                    "" if f.op_index is None else str(f.op_index),
                    "" if f.layer is None else str(f.layer),
                    "" if f.voxel is None else str(f.voxel),
                    xyz,
                    f.message,
                )
            con.print(t)
            con.print(f"{c['error']} errors, {c['warning']} warnings, {c['info']} info")
        if has_errors(findings):
            raise typer.Exit(EXIT_FAILED)

    @app.command("estimate")
    def estimate_cmd(
        inputs: list[Path] = typer.Argument(..., help="Design file(s) (.yaml) or one program file."),
        profile: str = typer.Option(..., "--profile", "-p", help="Printer profile name or path."),
        design: list[Path] = typer.Option([], "--design", help="Design file(s) a program was compiled from."),
        policy: str = typer.Option(
            "auto", "--policy", help="Stack policy when compiling: auto|inactive|cancel."
        ),
        sweep_lengths: str = typer.Option(
            None, "--sweep-voxel-length", help="Recompile at these voxel lengths (mm), e.g. 1,2,5,10."
        ),
        report: Path = typer.Option(
            None, "--report", help="Write a report: out.html (self-contained) or out.md."
        ),
        json_out: bool = typer.Option(False, "--json", help="Print the estimate as JSON."),
    ) -> None:
        """Estimate the print time with its breakdown (by category and layer); optionally sweep voxel lengths.

        Example: voxfab estimate beam.yaml --profile simulated --sweep-voxel-length 1,2,5,10 --report t.html
        """
        prof = load_profile(profile)
        lengths = parse_lengths(sweep_lengths) if sweep_lengths is not None else None
        if report is not None and report.suffix.lower() not in (".html", ".htm", ".md"):
            raise BadInput(f"--report {report}: the report must end in .html or .md")
        job = load_job(inputs, prof, policy, design)
        if lengths is not None:
            if job.kind != "design" or not job.designs or len(job.designs) != 1:
                raise BadInput("--sweep-voxel-length needs exactly one design file")
            for lv in lengths:
                _voxel_count(job.designs[0].beam.length_mm, lv)
        est = estimate(job.toolpath, prof)
        points = sweep(job.designs[0], prof, lengths, policy, progress=not json_out) if lengths else None
        written: list[Path] = []
        if report is not None:
            from fab.report import write_report

            written = write_report(build_report(job, prof, est, points), report)
        ratio = ratio_note(points, job.designs[0], prof)[0] if points and len(points) > 1 else None
        if json_out:
            doc = {
                "input": job.source,
                "kind": job.kind,
                "profile": prof.name,
                "estimate": est.to_dict(),
                "sweep": [p.to_dict() for p in points] if points else None,
                "ratio": ratio,
                "report": [str(p) for p in written],
            }
            typer.echo(json.dumps(doc, indent=2))
            return
        con = Console()
        _print_table(
            f"voxfab estimate: {job.source} on {prof.name}",
            ["category", "seconds", "share"],
            breakdown_rows(est),
            con,
        )
        _print_table(
            "by layer", ["layer", "seconds"], [[k, f"{v:.1f}"] for k, v in est.by_layer_s.items()], con
        )
        if points:
            _print_table(
                "voxel-length sweep (levels resampled, nearest)",
                ["voxel length (mm)", "voxels", "time", "naive time", "filaments", "lifts"],
                [
                    [
                        f"{p.voxel_length_mm:g}",
                        p.voxels,
                        format_duration(p.estimate.total_s),
                        format_duration(p.naive.total_s),
                        p.filaments,
                        p.lifts,
                    ]
                    for p in points
                ],
                con,
            )
            if ratio:
                con.print(ratio_note(points, job.designs[0], prof)[1].split("\n\n")[0])
        for p in written:
            con.print(f"wrote {p}")
