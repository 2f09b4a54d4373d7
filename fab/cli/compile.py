"""`voxfab compile`: design or body file(s) + printer profile -> checked, timed program file and a summary.

Parse, fab.job.prepare (compile, naive layout, checks, timing, emit), write (fab.job.prepare.write_outputs),
render."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from fab.cli.common import (
    check_inputs_kept,
    check_plot_path,
    check_program_path,
    json_option,
    plot_option,
    policy_option,
    profile_option,
    step_progress,
)
from fab.errors import EXIT_FAILED
from fab.profiles import load_profile

_ROWS = (
    ("filaments", "filament rows printed"),
    ("lifts", "nozzle lifts"),
    ("tool_changes", "tool changes"),
    ("operator_pauses", "operator pauses (ink swaps)"),
    ("valve_cycles", "valve cycles"),
    ("print_length_mm", "print path (mm)"),
    ("travel_length_mm", "travel path (mm)"),
    ("estimated_time_s", "estimated time (s)"),
)


def _prepare(designs: list[Path], prof, policy: str, plot: Path | None, quiet: bool):
    """The compiled job and its PNG (or None), under a progress bar on a terminal."""
    from fab.job.prepare import prepare

    err = Console(stderr=True)
    with step_progress(err, disable=quiet) as bar:
        task = bar.add_task("compiling", total=5 + (plot is not None))
        job = prepare(
            designs, prof, policy, designs_only=True, naive=True,
            on_step=lambda name: bar.update(task, advance=1, description=name),
        )  # fmt: skip
        png = None
        if plot is not None:
            bar.update(task, advance=1, description="plotting")
            from fab.plot_toolpath import render_png

            png = render_png(job.toolpath, prof)
        bar.update(task, advance=1)
    return job, png


def _refuse_errors(job, out: Path, force: bool) -> list[str]:
    """Exit 1 (nothing written) on check errors unless --force; the forced errors' lines otherwise."""
    errors = [f for f in job.findings if f.severity == "error"]
    if errors and not force:
        err = Console(stderr=True)
        for f in errors[:10]:
            err.print(f"[red]check error[/red] {f.kind}: {f.message}", highlight=False)
        more = f" (and {len(errors) - 10} more)" if len(errors) > 10 else ""
        typer.echo(
            f"voxfab: error: {len(errors)} check error(s){more}; nothing written (use --force to write anyway)",
            err=True,
        )
        raise typer.Exit(EXIT_FAILED)
    if errors:
        kinds = sorted({f.kind for f in errors})
        typer.echo(
            f"voxfab: warning: --force: wrote {out} despite {len(errors)} check error(s) ({', '.join(kinds)})",
            err=True,
        )
    return [f"{f.kind}: {f.message}" for f in errors]


def _summary_doc(job, out: Path, plot: Path | None, forced: list[str]) -> dict:
    from fab.compiler import summary

    prof, tp = job.profile, job.toolpath
    s, sn = summary(tp, prof), summary(job.naive, prof)
    s["estimated_time_s"] = round(job.estimate.total_s, 3)
    sn["estimated_time_s"] = round(job.naive_estimate.total_s, 3)
    return {
        "output": str(out),
        "profile": prof.name,
        "dialect": prof.dialect.name,
        "policy": job.policy,
        "program_lines": len(job.lines),
        "beams": [
            {"name": b.name, "levels": list(b.levels), "origin_mm": list(b.origin_mm), "stacks": st}
            for b, st in zip(tp.beams, tp.meta["stacks"])
        ],
        "summary": s,
        "naive": sn,
        "checks": {k: sum(1 for f in job.findings if f.severity == k) for k in ("error", "warning", "info")},
        "forced": forced,
        "plot": str(plot) if plot is not None else None,
    }


def _render(report: dict, name: str, out: Path) -> None:
    s, sn = report["summary"], report["naive"]
    table = Table(title=f"{name} -> {out} ({report['profile']}, policy {report['policy']})")
    table.add_column("")
    table.add_column("compiled", justify="right")
    table.add_column("naive (voxel by voxel)", justify="right")
    table.add_column("ratio", justify="right")
    for key, label in _ROWS:
        a, b = s.get(key), sn.get(key)
        if a is None:
            continue
        ratio = f"{a / b:.2f}" if b else "-"
        fmt = (lambda v: f"{v:.1f}") if isinstance(a, float) else str
        table.add_row(label, fmt(a), fmt(b), ratio)
    Console().print(table)
    c = report["checks"]
    typer.echo(f"checks: {c['error']} error(s), {c['warning']} warning(s); wrote {out}")


def compile_cmd(
    designs: list[Path] = typer.Argument(..., help="Design or body file(s) (YAML, docs/body-file.md); several beams go on one plate."),
    profile: str = profile_option(),
    out: Path = typer.Option(..., "--out", "-o", help="Program file to write (.gcode or .pgm, by dialect)."),
    policy: str = policy_option(),
    plot: Path | None = plot_option(),
    json_out: bool = json_option("the summary"),
    force: bool = typer.Option(False, "--force", help="Write the program even when checks find errors."),
) -> None:
    """Compile design(s) or a body's beams into a printer program, check it, estimate its time, and
    summarise it.

    Example: voxfab compile quarter.yaml --profile simulated -o quarter.gcode --plot quarter.png
    Body:    voxfab compile examples/dog_trot/body.yaml -p aerotech-a3200-dual -o legs.pgm
    """
    from fab.emit import check_profile
    from fab.job.prepare import write_outputs
    from fab.profiles import resolve_profile_path

    prof = load_profile(profile)
    check_profile(prof)
    check_program_path(out, prof.dialect.name)
    check_plot_path(plot)
    check_inputs_kept((("-o", out), ("--plot", plot)), [*designs, resolve_profile_path(profile)])
    job, png = _prepare(designs, prof, policy, plot, quiet=json_out)
    forced = _refuse_errors(job, out, force)
    write_outputs(out, job.lines, plot, png)
    report = _summary_doc(job, out, plot, forced)
    if json_out:
        typer.echo(json.dumps(report, indent=2))
        return
    _render(report, job.design_name, out)


def register(app: typer.Typer) -> None:
    """Add `voxfab compile` to the voxfab app."""
    app.command("compile")(compile_cmd)
