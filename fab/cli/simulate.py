"""`voxfab simulate`: a gait on PyElastica (design.dynamics.gait), its measures and pictures.

Parses the options, calls the library, renders a table or JSON; every output is written after the
run has finished (a diverged or interrupted run leaves no partial outputs), each atomically.
Errors: a bad field program or input -> exit 2; a diverged run -> exit 1 naming the time it reached;
PyElastica missing -> exit 1 with the install command.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from design.fieldprogram import FieldProgramError, plot_program, resolve_program
from design.fileio import write_atomic
from fab.cli.common import check_output, int_parser, number_parser, print_table
from fab.errors import BadInput, VoxfabError

SIMULATE_HELP = (
    "Simulate a gait on PyElastica: the body on the ground under a field program.\n\n"
    "INPUT is an inchworm half design (boundary inchworm_half: the full body is its mirrored halves) "
    "or a body file (docs/body-file.md). --field is a shorthand or a field-program file "
    "(docs/dynamics.md); without it the inchworm gets three 0 -> B -> 0 cycles of 2 s at its design "
    "field.\n\n"
    "Writes into --out: summary.json, trajectory.csv, field.png (the field program), gait.png (the "
    "field above the motion) and gait.gif (the animation); for legs also timeline.png (which feet are "
    "off the ground when, as the paper's Fig. 7f). Prints delta per cycle and h beside the static model "
    "(inchworm), or the feet lifted in each half cycle (legs).\n\n"
    "Example: voxfab simulate examples/dog_trot/body.yaml --field square:B=75mT,period=1s,cycles=3,"
    "rise=0.05s,angle=0deg --out dog-sim/\n\n"
    "Example: voxfab simulate examples/inchworm/body.yaml --field triangle:B=150mT,period=2s,cycles=3 "
    "--out sim/\n\n"
    "Needs the dynamics extra: pip install 'voxfab\\[dynamics]'."
)


def _opt(*decls: str, **kw: Any) -> Any:
    return typer.Option(*decls, **kw)


FieldSpec = Annotated[
    str | None,
    _opt(
        "--field",
        metavar="PROGRAM",
        help="Field program: a shorthand (triangle:B=150mT,period=2s,cycles=3) or a file.",
    ),
]
OutDir = Annotated[
    Path | None, _opt("--out", metavar="DIR", help="Output folder (default: INPUT's stem + '-sim').")
]
Elements = Annotated[
    int | None,
    _opt("--elements", metavar="N", parser=int_parser("--elements", minimum=4), help="Rod elements."),
]
def _number(option: str, metavar: str, help: str, **bounds: bool) -> Any:
    """An optional number option parsed by the library's parser (bad value: one line, exit 2)."""
    return Annotated[float | None, _opt(option, metavar=metavar, parser=number_parser(option, **bounds), help=help)]


MuFwd = _number("--mu-forward", "MU", "Friction sliding +X.", nonneg=True)
MuBack = _number("--mu-backward", "MU", "Friction sliding -X.", nonneg=True)
MuSide = _number("--mu-sideways", "MU", "Friction sideways.", nonneg=True)
Damping = _number("--damping-per-s", "RATE", "Damping rate (1/s).", positive=True)
Duration = _number("--duration-s", "S", "Simulated time (default: the program's).", positive=True)
DtFactor = _number(
    "--dt-factor", "F", "Time step as a fraction of the stable estimate (default 0.4; numerics only).", positive=True
)
NoGif = Annotated[bool, _opt("--no-gif", help="Skip the GIF animation (a few seconds to draw).")]
JsonOut = Annotated[bool, _opt("--json", help="Print the result as JSON.")]


def _out_dir(input_path: Path, out: Path | None) -> Path:
    """The output folder, refused before the run if it or any file it will hold cannot be written."""
    out = out if out is not None else Path(f"{input_path.stem}-sim")
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise BadInput(f"--out {out}: is not a folder")
    for name in OUTPUT_NAMES:
        check_output(out / name, "--out")
    return out


def _run_with_bar(call):
    """Run ``call(progress)`` with a bar of simulated time on a terminal (stderr)."""
    console = Console(stderr=True)
    with Progress(
        TextColumn("[bold]simulating"),
        BarColumn(),
        TextColumn("{task.completed:.2f}/{task.total:.2f} s simulated"),
        TimeElapsedColumn(),
        console=console,
        transient=True,
        disable=not console.is_terminal,
    ) as bar:
        task = bar.add_task("simulating", total=1.0)

        def progress(t_s: float, total_s: float) -> None:
            bar.update(task, total=total_s, completed=t_s)

        return call(progress)


def _library_run(input_path: Path, field: str | None, options):
    """The run, with the library's errors as voxfab's (2 for input, 1 for a diverged run)."""
    try:
        program = resolve_program(field) if field is not None else None
    except FieldProgramError as exc:
        raise BadInput(f"--field {field}: {exc}") from None
    except OSError as exc:
        raise BadInput(f"--field {field}: {exc.strerror or exc}") from None
    from design.dynamics import DynamicsUnavailable

    try:
        from design.dynamics.cantilever import SimulationDiverged
        from design.dynamics.gait import GaitInputError, simulate_file
    except DynamicsUnavailable as exc:
        raise VoxfabError(str(exc)) from None
    try:
        return _run_with_bar(lambda progress: simulate_file(input_path, program, options, progress))
    except (GaitInputError, FieldProgramError) as exc:
        raise BadInput(str(exc)) from None
    except SimulationDiverged as exc:
        raise VoxfabError(f"the simulation diverged at t = {exc.time_s:.4g} s ({exc}); try a smaller "
                          "--dt-factor or more --damping-per-s") from None  # fmt: skip


OUTPUT_NAMES = ("summary.json", "trajectory.csv", "gait.png", "field.png", "timeline.png", "gait.gif")


def _write_outputs(run, out: Path, gif: bool) -> list[Path]:
    from design.dynamics.gait import trajectory_csv, write_pictures

    out.mkdir(parents=True, exist_ok=True)
    write_atomic(out / "summary.json", json.dumps(run.summary(), indent=2) + "\n")
    write_atomic(out / "trajectory.csv", trajectory_csv(run))
    plot_program(run.program, out / "field.png")
    return [out / "summary.json", out / "trajectory.csv", out / "field.png", *write_pictures(run, out, gif)]


def _render(run, written: list[Path], json_out: bool) -> None:
    summary = run.summary()
    if json_out:
        typer.echo(json.dumps({**summary, "outputs": [str(p) for p in written]}, indent=2))
        return
    rows = [(k, v) for k, v in summary.items() if not isinstance(v, (dict, list))]
    print_table(f"voxfab simulate {run.source}", ["measure", "value"], rows, Console())
    halves = summary.get("half_cycles") or []
    if halves:
        rows = [(h["index"], f"{h['start_s']:.2f}", "+" if h["field_sign"] > 0 else "-" if h["field_sign"] < 0 else "0",
                 ", ".join(h["lifted"]) or "none", h["pair_lifted"] or "no")
                for h in halves]  # fmt: skip
        print_table("feet off the ground per half cycle", ["half", "from (s)", "field", "lifted", "pair"],
                    rows, Console())  # fmt: skip
    for p in written:
        typer.echo(f"wrote {p}")


def simulate_cmd(
    input_path: Annotated[Path, typer.Argument(metavar="INPUT", help="Inchworm half design or body file.")],
    *,
    field: FieldSpec = None,
    out: OutDir = None,
    elements: Elements = None,
    mu_forward: MuFwd = None,
    mu_backward: MuBack = None,
    mu_sideways: MuSide = None,
    damping_per_s: Damping = None,
    duration_s: Duration = None,
    dt_factor: DtFactor = None,
    no_gif: NoGif = False,
    json_out: JsonOut = False,
) -> None:
    """voxfab simulate: INPUT + --field -> design.dynamics.gait.simulate_file -> outputs and a table."""
    from design.dynamics.gait import GaitOptions

    out_dir = _out_dir(input_path, out)
    options = GaitOptions(
        elements=elements, mu_forward=mu_forward, mu_backward=mu_backward, mu_sideways=mu_sideways,
        damping_per_s=damping_per_s, duration_s=duration_s, dt_factor=dt_factor,
    )  # fmt: skip
    run = _library_run(input_path, field, options)
    written = _write_outputs(run, out_dir, gif=not no_gif)
    _render(run, written, json_out)


def register(app: typer.Typer) -> None:
    """Add `simulate` to the voxfab app."""
    app.command("simulate", help=SIMULATE_HELP, no_args_is_help=True)(simulate_cmd)


__all__ = ["register"]
