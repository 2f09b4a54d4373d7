"""`voxfab calibrate`: fit an ink's parameters to measured beam shapes and write a material file
(parse, design.calibrate, render). Measurements file and method: docs/calibration.md."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.console import Console
from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

from fab.cli.common import NODES_PARSER, check_output, check_plot_path, json_option, print_table, same_file
from fab.errors import EXIT_FAILED, BadInput, VoxfabError


def register(app: typer.Typer) -> None:
    """Add `calibrate` to the voxfab app."""
    app.command("calibrate")(calibrate_cmd)


def _check_paths(output: Path, plot: Path | None) -> None:
    if output.suffix.lower() not in (".yaml", ".yml"):
        raise BadInput(f"-o {output}: a material file is YAML (.yaml)")
    check_output(output, "-o")
    check_plot_path(plot)


def _check_inputs_kept(lm, output: Path, plot: Path | None) -> None:
    """BadInput when -o or --plot would overwrite a file the fit reads (measurements, material, designs)."""
    for opt, path in (("-o", output), ("--plot", plot)):
        for src in lm.input_files():
            if path is not None and same_file(path, src):
                raise BadInput(f"{opt} {path}: is an input of this fit ({src}); it would be overwritten")


def _fmt(v: float | None, digits: int = 4) -> str:
    return "-" if v is None else f"{v:.{digits}g}"


def _render(result, lm, output: Path | None, plot: Path | None, con: Console) -> None:
    rows = []
    for r in result.table():
        fitted = f"{_fmt(r['value'], 5)} ± {_fmt(r['std_error'], 2)}" if r["identified"] else f"{_fmt(r['value'], 5)} (kept)"
        rel = "-" if r["relative_std_error"] is None else f"{100 * r['relative_std_error']:.2f} %"
        rows.append([r["key"], _fmt(r["start"], 5), fitted, rel, "yes" if r["identified"] else "NOT identified"])
    print_table(f"voxfab calibrate: {lm.path.name} ({result.data} values, {len(lm.samples)} samples)",
                ["parameter", "start", "fitted ± std error", "rel.", "identified"], rows, con)
    print_table("residuals by sample", ["sample", "rms (mm)", "tip error (mm)", "rod model"],
                [[s.label, f"{s.rms_mm:.3f}", _fmt(s.tip_error_mm, 3), "ok" if s.converged else "NOT converged"]
                 for s in result.per_sample], con)
    con.print(f"residual rms {result.rms_mm:.3f} mm over {result.data} values (dof {result.dof}); {result.message}")
    for c in result.combinations:
        rel = "" if not c.std_error else f" ({100 * c.std_error / abs(c.value):.2f} %)"
        con.print(f"identified instead: {c.expression} = {c.value:.5g} ± {_fmt(c.std_error, 2)}{rel}")
    if result.reason:
        con.print(f"[yellow]note:[/] {result.reason}")
    for what, path in (("material file", output), ("plot", plot)):
        if path is not None:
            con.print(f"wrote {what} {path}")


def calibrate_cmd(
    measurements: Path = typer.Argument(..., help="Measurements file (YAML, docs/calibration.md)."),
    fit: str = typer.Option(
        ..., "--fit", help="Parameters to fit, comma-separated: magnetization, shear_modulus (or "
        "youngs_modulus), layer_height, density."
    ),  # fmt: skip
    output: Path = typer.Option(..., "-o", "--output", help="Material file to write (YAML)."),
    plot: Path | None = typer.Option(None, "--plot", help="Write measured against fitted shapes (PNG)."),
    name: str | None = typer.Option(None, "--name", help="The new material's name (default: -o's stem)."),
    max_evaluations: int = typer.Option(
        100, "--max-evaluations", min=1, max=10_000, help="Least-squares evaluations allowed (exit 1 past it)."
    ),
    nodes: int = typer.Option(101, "--nodes", metavar="N", parser=NODES_PARSER, help="Rod-model nodes."),
    json_out: bool = json_option("the fit"),
) -> None:
    """Fit ink parameters to measured shapes; write a material file with values and standard errors.

    Parameters the data cannot separate (e.g. M and G under magnetic loads only) are reported as not
    identified, kept at their starting values, and the combination the data do determine is given.
    Exit 2 on bad input, 1 when the fit does not converge (no material file is written then).

    Example: voxfab calibrate examples/calibration/measurements.yaml --fit magnetization,layer_height -o ink.yaml --plot fit.png
    """
    from design.calibrate import calibrate, material_name, parse_fit
    from design.calibrate_io import load_measurements
    from design.materialfile import save_material

    _check_paths(output, plot)
    parse_fit(fit)
    mat_name = material_name(output, name)
    lm = load_measurements(measurements)
    _check_inputs_kept(lm, output, plot)
    err = Console(stderr=True)
    columns = (SpinnerColumn(), TextColumn("fitting: {task.completed} model evaluations"), TimeElapsedColumn())
    with Progress(*columns, console=err, transient=True, disable=json_out or not err.is_terminal) as bar:
        task = bar.add_task("fit", total=None)
        result = calibrate(lm, fit, nodes=nodes, max_evaluations=max_evaluations,
                           on_evaluation=lambda k: bar.update(task, completed=k))
    if result.converged:
        save_material(result.material_file(lm, mat_name), output)
        if plot is not None:
            from design.calibrate_plot import save_calibration_plot

            save_calibration_plot(lm, result, plot)
    if json_out:
        doc = result.to_dict() | {"measurements": str(measurements)}
        doc |= {"material_file": str(output), "plot": None if plot is None else str(plot)} if result.converged else {}
        typer.echo(json.dumps(doc, indent=2))
    else:
        _render(result, lm, output if result.converged else None, plot if result.converged else None, Console())
    if not result.converged:
        reached = ", ".join(f"{r['key']} = {r['value']:.5g}" for r in result.table())
        raise VoxfabError(
            f"calibrate: the fit did not converge: {result.message}; it reached {reached}, residual rms "
            f"{result.rms_mm:.3g} mm; no material file written",
            EXIT_FAILED,
        )
