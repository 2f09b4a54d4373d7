"""`voxfab compile`: design file(s) + printer profile -> checked, timed program file and a summary."""

from __future__ import annotations

import importlib.util
import json
import os
from pathlib import Path

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from design.designfile import load_design
from fab.compiler import compile_job, summary
from fab.errors import EXIT_FAILED, BadInput
from fab.profiles import load_profile
from fab.voxel import POLICIES

DIALECT_SUFFIX = {"gcode": ".gcode", "aerobasic": ".pgm"}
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


def _have(module: str) -> bool:
    """True when an optional part of voxfab (checks, timing) is present in this install."""
    return importlib.util.find_spec(module) is not None


def _writable_dir(path: Path, opt: str) -> None:
    """BadInput unless ``path``'s folder exists (or can be made) and is writable."""
    parent = path.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise BadInput(f"{opt} {path}: {parent} is not a folder")
    if not os.access(parent, os.W_OK):
        raise BadInput(f"{opt} {path}: folder {parent} is not writable")


def _same_file(a: Path, b: Path) -> bool:
    """True when ``a`` and ``b`` name one file (or would: the same resolved path)."""
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and a.samefile(b))
    except OSError:
        return False


def _check_inputs_kept(out: Path, plot: Path | None, inputs: list[Path]) -> None:
    """BadInput when an output would overwrite an input (design file or profile): swapped arguments."""
    for opt, path in (("-o", out), ("--plot", plot)):
        if path is None:
            continue
        for src in inputs:
            if _same_file(path, src):
                raise BadInput(f"{opt} {path}: is an input of this compile ({src}); it would be overwritten")


def _check_paths(out: Path, plot: Path | None, dialect: str) -> None:
    if out.is_dir():
        raise BadInput(f"-o {out}: is a directory")
    if out.suffix.lower() in (".yaml", ".yml"):
        raise BadInput(
            f"-o {out}: a program is not YAML (write {DIALECT_SUFFIX[dialect]}; arguments swapped?)"
        )
    _writable_dir(out, "-o")
    want = DIALECT_SUFFIX[dialect]
    other = {s for d, s in DIALECT_SUFFIX.items() if d != dialect}
    if out.suffix.lower() in other:
        raise BadInput(f"-o {out}: the profile writes {dialect} programs ({want}), not {out.suffix}")
    if plot is not None:
        if plot.suffix.lower() != ".png":
            raise BadInput(f"--plot {plot}: must be a .png path")
        if plot.is_dir():
            raise BadInput(f"--plot {plot}: is a directory")
        _writable_dir(plot, "--plot")


def _write_outputs(out: Path, lines: list[str], plot: Path | None, png: bytes | None) -> None:
    """Write the plot, then the program, each atomically; on failure remove what this call wrote."""
    from design.fileio import write_atomic
    from fab.emit import write_program

    wrote_plot = False
    try:
        if png is not None:
            write_atomic(plot, png)
            wrote_plot = True
        write_program(out, lines)
    except OSError as exc:
        if wrote_plot:
            plot.unlink(missing_ok=True)
        where = out if wrote_plot or png is None else plot
        raise BadInput(f"{where}: cannot write: {exc.strerror or exc}") from None


def compile_cmd(
    designs: list[Path] = typer.Argument(..., help="Design file(s) (YAML); several go on one plate."),
    profile: str = typer.Option(..., "--profile", "-p", help="Shipped profile name or a profile YAML path."),
    out: Path = typer.Option(..., "--out", "-o", help="Program file to write (.gcode or .pgm, by dialect)."),
    policy: str = typer.Option("auto", "--policy", help=f"Stack policy: {', '.join(POLICIES)}."),
    plot: Path | None = typer.Option(None, "--plot", help="Also write a PNG of the filaments per layer."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    force: bool = typer.Option(False, "--force", help="Write the program even when checks find errors."),
) -> None:
    """Compile design(s) into a printer program, check it, estimate its time, and summarise it.

    Example: voxfab compile quarter.yaml --profile simulated -o quarter.gcode --plot quarter.png
    """
    if policy not in POLICIES:
        raise BadInput(f"--policy: must be one of {', '.join(POLICIES)}, got {policy!r}")
    prof = load_profile(profile)
    from fab.emit import check_profile, emit_program

    check_profile(prof)
    _check_paths(out, plot, prof.dialect.name)
    from fab.profiles import resolve_profile_path

    _check_inputs_kept(out, plot, [*designs, resolve_profile_path(profile)])
    loaded = [load_design(p) for p in designs]
    err = Console(stderr=True)
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TimeElapsedColumn(),
        console=err,
        transient=True,
        disable=json_out or not err.is_terminal,
    ) as bar:
        steps = 5 + (plot is not None)
        task = bar.add_task("compiling", total=steps)
        tp = compile_job(loaded, prof, policy=policy)
        bar.update(task, advance=1, description="naive layout")
        naive = compile_job(loaded, prof, policy=policy, naive=True)
        bar.update(task, advance=1, description="checks")
        findings = []
        if _have("fab.checks"):
            from fab.checks import run_checks

            findings = run_checks(tp, prof, loaded)
        bar.update(task, advance=1, description="timing")
        est = est_naive = None
        if _have("fab.timing"):
            from fab.timing import estimate

            est = estimate(tp, prof).total_s
            est_naive = estimate(naive, prof).total_s
        bar.update(task, advance=1, description="emitting")
        name = "+".join(d.name for d in loaded)
        lines = emit_program(tp, prof, design_name=name, estimated_time_s=est or 0.0)
        png = None
        if plot is not None:
            bar.update(task, advance=1, description="plotting")
            from fab.plot_toolpath import render_png

            png = render_png(tp, prof)
        bar.update(task, advance=1)
    errors = [f for f in findings if f.severity == "error"]
    forced = []
    if errors and not force:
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
        forced = [f"{f.kind}: {f.message}" for f in errors]
        typer.echo(
            f"voxfab: warning: --force: wrote {out} despite {len(errors)} check error(s) ({', '.join(kinds)})",
            err=True,
        )
    _write_outputs(out, lines, plot, png)
    s, sn = summary(tp, prof), summary(naive, prof)
    s["estimated_time_s"] = round(est, 3) if est is not None else None
    sn["estimated_time_s"] = round(est_naive, 3) if est_naive is not None else None
    report = {
        "output": str(out),
        "profile": prof.name,
        "dialect": prof.dialect.name,
        "policy": policy,
        "program_lines": len(lines),
        "beams": [
            {"name": b.name, "levels": list(b.levels), "origin_mm": list(b.origin_mm), "stacks": st}
            for b, st in zip(tp.beams, tp.meta["stacks"])
        ],
        "summary": s,
        "naive": sn,
        "checks": {k: sum(1 for f in findings if f.severity == k) for k in ("error", "warning", "info")}
        if _have("fab.checks")
        else None,
        "forced": forced,
        "plot": str(plot) if plot is not None else None,
    }
    if json_out:
        typer.echo(json.dumps(report, indent=2))
        return
    table = Table(title=f"{name} -> {out} ({prof.name}, policy {policy})")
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
    if report["checks"] is not None:
        c = report["checks"]
        typer.echo(f"checks: {c['error']} error(s), {c['warning']} warning(s); wrote {out}")
    else:
        typer.echo(f"wrote {out} (checks not available)")


def register(app: typer.Typer) -> None:
    """Add `voxfab compile` to the voxfab app."""
    app.command("compile")(compile_cmd)
