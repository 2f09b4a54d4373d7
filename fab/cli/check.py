"""`voxfab check` (collisions, travel, coverage, magnetization audit) and `voxfab estimate` (print time,
breakdown, one design resampled to other voxel lengths and an HTML/Markdown report): parse, fab.job.prepare, render.

Input is one or more design files (``.yaml``/``.yml``: compiled first) or one program file (read back
strictly; ``--design`` gives the beams it was compiled from, for the coverage check and the
magnetization audit). The sweep is fab.sweep, the report fab.report.build_report.
"""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.console import Console
from rich.progress import Progress
from rich.table import Table as RichTable

from fab.cli.common import (
    check_output,
    design_option,
    inputs_argument,
    json_option,
    policy_option,
    print_table,
    profile_option,
)
from fab.errors import EXIT_FAILED, BadInput
from fab.profiles import load_profile
from fab.report import breakdown_rows, build_report


def _lengths(value: str | None) -> list[float] | None:
    """--resample-voxel-length: comma-separated mm, e.g. 1,2,5,10 (sorted, duplicates dropped)."""
    from fab.sweep import parse_lengths

    return parse_lengths(value) if value is not None else None


def _renamed(value: str | None) -> None:
    """--sweep-voxel-length, renamed: it resampled one design, which is not the paper's Fig. 4f."""
    if value is not None:
        raise BadInput(
            "--sweep-voxel-length is now --resample-voxel-length (it resamples one design's levels); "
            "for the paper's Fig. 4f, each length designed anew, use voxfab study voxel-length"
        )


def _report_path(value: Path | None) -> Path | None:
    """--report: an .html or .md path that passes the one output check (before any work)."""
    if value is not None and not value.is_dir() and value.suffix.lower() not in (".html", ".htm", ".md"):
        raise BadInput(f"--report {value}: the report must end in .html or .md")
    check_output(value, "--report")
    return value


def _findings_table(findings, title: str) -> RichTable:
    t = RichTable(title=title)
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
    return t


def check_cmd(
    inputs: list[Path] = inputs_argument(),
    profile: str = profile_option(),
    design: list[Path] = design_option(),
    policy: str = policy_option(),
    json_out: bool = json_option("the findings"),
) -> None:
    """Check a toolpath: collisions, machine travel, layer heights, coverage, magnetization audit.

    Exit code 1 when any finding is an error, 2 on bad input.

    Example: voxfab check beam.yaml --profile simulated
    Example: voxfab check beam.gcode --profile simulated --design beam.yaml --json
    """
    from fab.checks import counts, has_errors
    from fab.job.prepare import prepare

    prof = load_profile(profile)
    job = prepare(inputs, prof, policy, design_files=design, emit=False)
    c = counts(job.findings)
    if json_out:
        doc = {
            "input": job.source,
            "kind": job.kind,
            "profile": prof.name,
            "ok": not has_errors(job.findings),
            "counts": c,
            "findings": [f.to_dict() for f in job.findings],
        }
        typer.echo(json.dumps(doc, indent=2))
    else:
        con = Console()
        con.print(_findings_table(job.findings, f"voxfab check: {job.source} on {prof.name}"))
        con.print(f"{c['error']} errors, {c['warning']} warnings, {c['info']} info")
    if has_errors(job.findings):
        raise typer.Exit(EXIT_FAILED)


def _sweep(job, prof, lengths: list[float] | None, policy: str, progress: bool):
    """The job's one design resampled to other voxel lengths (None without --resample-voxel-length)."""
    from fab.sweep import sweep, voxel_count

    if lengths is None:
        return None
    if job.kind != "design" or len(job.designs) != 1:
        raise BadInput("--resample-voxel-length needs exactly one design file")
    for lv in lengths:
        voxel_count(job.designs[0].beam.length_mm, lv)
    with Progress(console=Console(stderr=True), transient=True, disable=not progress) as bar:
        task = bar.add_task("resampling voxel lengths", total=len(lengths))
        return sweep(job.designs[0], prof, lengths, policy, on_point=lambda: bar.advance(task))


def _render_estimate(job, prof, est, points, ratio_text: str | None, written: list[Path]) -> None:
    from fab.timing import format_duration

    con = Console()
    print_table(
        f"voxfab estimate: {job.source} on {prof.name}",
        ["category", "seconds", "share"],
        breakdown_rows(est),
        con,
    )
    print_table("by layer", ["layer", "seconds"], [[k, f"{v:.1f}"] for k, v in est.by_layer_s.items()], con)
    if points:
        rows = [
            [
                f"{p.voxel_length_mm:g}",
                p.voxels,
                format_duration(p.estimate.total_s),
                format_duration(p.naive.total_s),
                p.filaments,
                p.lifts,
            ]
            for p in points
        ]
        print_table(
            "one design resampled to other voxel lengths (nearest; not Fig. 4f: voxfab study voxel-length)",
            ["voxel length (mm)", "voxels", "time", "naive time", "filaments", "lifts"],
            rows,
            con,
        )
        if ratio_text:
            con.print(ratio_text.split("\n\n")[0])
    for p in written:
        con.print(f"wrote {p}")


def estimate_cmd(
    inputs: list[Path] = inputs_argument(),
    profile: str = profile_option(),
    design: list[Path] = design_option(),
    policy: str = policy_option(),
    sweep_lengths: str = typer.Option(
        None,
        "--resample-voxel-length",
        callback=_lengths,
        help="Resample THIS design's levels to these voxel lengths (mm), e.g. 1,2,5,10, and recompile "
        "(not the paper's Fig. 4f, which designs each length anew: voxfab study voxel-length).",
    ),
    _old: str = typer.Option(None, "--sweep-voxel-length", callback=_renamed, hidden=True),
    report: Path = typer.Option(
        None, "--report", callback=_report_path, help="Write a report: out.html (self-contained) or out.md."
    ),
    json_out: bool = json_option("the estimate"),
) -> None:
    """Estimate the print time with its breakdown (by category and layer); optionally resample the
    design to other voxel lengths.

    Example: voxfab estimate beam.yaml --profile simulated --resample-voxel-length 1,2,5,10 --report t.html
    """
    from fab.job.prepare import prepare
    from fab.sweep import ratio_note

    lengths: list[float] | None = sweep_lengths  # the callback parsed it
    prof = load_profile(profile)
    job = prepare(inputs, prof, policy, design_files=design, run_checks=False, emit=False, timing=True)
    points = _sweep(job, prof, lengths, policy, progress=not json_out)
    est = job.estimate
    written: list[Path] = []
    if report is not None:
        from fab.report import write_report

        written = write_report(build_report(job, prof, est, points), report)
    ratio, ratio_text = (
        ratio_note(points, job.designs[0], prof) if points and len(points) > 1 else (None, None)
    )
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
    _render_estimate(job, prof, est, points, ratio_text, written)


def register(app: typer.Typer) -> None:
    """Add `voxfab check` and `voxfab estimate` to the voxfab app."""
    app.command("check")(check_cmd)
    app.command("estimate")(estimate_cmd)
