"""`voxfab design` (inverse design: target -> design file) and `voxfab evaluate` (design -> shape).

Each command parses its options, calls the library (design.request.design, design.evaluate.evaluate)
and renders the result (a line or JSON, the pictures, a progress bar). Option values are parsed by
the library's parsers so that a bad value (``--field-angle-deg up``) gives one line,
``voxfab: error: ...``, exit code 2, like every other bad input. Nothing is written until the search
and any plot have succeeded; each file is written atomically.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from design.designfile import load_design
from design.evaluate import Evaluation
from design.fileio import write_atomic
from design.inputs import evaluate_with_inputs
from design.request import (
    DesignOptions,
    DesignRequest,
    DesignResult,
    NotConvergedError,
    RequestError,
    design,
)
from design.targets import PAPER_TARGETS
from design.trust import summary_line
from fab.cli.common import (
    ANGLE_PARSER,
    FIELD_PARSER,
    LAYER_HEIGHT_PARSER,
    NODES_PARSER,
    SUPPORT_HELP,
    SUPPORT_PARSER,
    WIDTH_PARSER,
    BoundaryOpt,
    CoDesign,
    FieldAngle,
    FieldMax,
    FieldMin,
    FieldMT,
    Generations,
    GravityOpt,
    HistoryPlot,
    JsonOut,
    LayerHeightMM,
    Layers,
    LengthMM,
    MaterialOpt,
    Method,
    Nodes,
    Output,
    ParetoOpt,
    Plot,
    Population,
    RobustObjectiveOpt,
    RobustOpt,
    RobustSamplesOpt,
    Seed,
    StateOpt,
    StatesOpt,
    SupportOpt,
    VoxelLength,
    Voxels,
    WidthMM,
    check_output,
    check_plot_path,
    print_table,
)
from fab.errors import BadInput, VoxfabError
from fab.job.prepare import is_program_file

DESIGN_HELP = (
    "Design the voxel levels of a beam so it bends into TARGET under a field.\n\n"
    "TARGET is a paper target (quarter_circle, parabola, cosine, half_circle, inchworm_half, dog_front, "
    "dog_rear; '-' and '_' alike: quarter-circle) or a curve file (.csv with x_mm,y_mm columns, or "
    ".yaml). Paper targets default to the paper's beam, layers and field; every option overrides. "
    "Curve files: at most 1 MB and 10,000 points; design files 1 MB (docs/limits.md).\n\n"
    "Example: voxfab design quarter_circle -o d.yaml --plot shape.png\n\n"
    "Example: voxfab design curve.csv --voxels 8 --layers 2 --field-mT 30 -o d.yaml --json\n\n"
    "Example: voxfab design inchworm_half --support roller -o iw.yaml   # the paper's FEM foot\n\n"
    "Example: voxfab design quarter_circle --layer-height-mm 0.4 --width-mm 4.8 -o d.yaml   # 3 x 0.4 mm thick\n\n"
    "Example: voxfab design quarter_circle --material paper-ink --gravity down -o d.yaml   # its own weight too\n\n"
    "Example: voxfab design dog_front --state 'field=75mT,angle=10deg,goal=clearance>=1mm' "
    "--state 'field=-75mT,angle=10deg,goal=clearance<=0.2mm' -o leg.yaml --plot states.png   # multi-state\n\n"
    "Example: voxfab design dog_front --states examples/dog_trot/states_theta10_flat.yaml --pareto -o front.json "
    "--plot front.png\n\n"
    "Example: voxfab design parabola --robust 'layer_height=10%,magnetization=15%:normal' --robust-objective worst "
    "-o d.yaml --plot shape.png   # tolerance-aware (docs/robust.md)\n\n"
    "Example: voxfab design quarter_circle --voxel-length-mm 1 --as-printed --profile simulated -o d.yaml   # as printed\n\n"
    "Every design reports its sensitivity: the fitness with layer height, magnetization and field at their "
    "-/+ tolerance (default 10 %, 15 %, 5 %; with --robust, its tolerances) and over 16 samples."
)

EVALUATE_HELP = (
    "Predict the shape of a design file under its field (or another one) with the rod model.\n\n"
    "Prints the tip position and angle, the dimensionless load q = A*M*B*L^2/(EI) of a fully magnetised "
    "voxel, and the fitness when the design has a target; --json adds every node.\n\n"
    "Example: voxfab evaluate d.yaml --field-mT 30 --json --plot shape.png\n\n"
    "Example: voxfab evaluate iw.yaml --support roller --json   # the inchworm on the paper's roller\n\n"
    "Example: voxfab evaluate d.yaml --layer-height-mm 0.33   # the same levels on 10 % thicker layers\n\n"
    "Example: voxfab evaluate d.yaml --material my-ink.yaml --gravity down   # another ink, under its weight\n\n"
    "Example: voxfab evaluate d.yaml --as-printed --profile simulated --plot both.png   # M per filament length\n\n"
    "Example: voxfab evaluate beam.gcode --profile simulated --design d.yaml --json   # a compiled program"
)
ProfileOpt = Annotated[str | None, typer.Option("--profile", metavar="P", help="Printer profile (name or file) "
                       "the beam is printed on: for a program input or --as-printed.")]  # fmt: skip
AsPrintedOpt = Annotated[bool, typer.Option("--as-printed", help="Compile for --profile in memory and predict "
                         "the beam as printed: each filament's M by its length (docs/as-printed.md).")]  # fmt: skip
DesignProfileOpt = Annotated[str | None, typer.Option("--profile", metavar="P", help="Printer profile (name or "
                             "file): design for the beam P prints (its layer height, a width of whole filaments) "
                             "and its magnetic ink, where not given, as voxfab run --profile does; with "
                             "--as-printed, also the printer the climb prints on.")]  # fmt: skip
DesignAsPrintedOpt = Annotated[bool, typer.Option("--as-printed", help="Then climb the found design on its "
                               "fitness as printed on --profile (M per filament length; docs/as-printed.md).")]  # fmt: skip
ProgramDesignOpt = Annotated[Path | None, typer.Option("--design", help="For a program input: the design file "
                             "it was compiled from (material, field, target).")]  # fmt: skip


def _check_output(path: Path | None, option: str) -> None:
    """Before any work: the output can be written (the one output check); pictures must be .png."""
    if option.endswith("plot"):
        check_plot_path(path, option)
    else:
        check_output(path, option)


def _warn(messages: Any) -> None:
    for m in messages:
        typer.echo(f"voxfab: warning: {m}", err=True)


def _library(call: Callable[[], Any]) -> Any:
    """Run a library call; its bad-input and non-convergence errors as voxfab's (exit 2, exit 1)."""
    try:
        return call()
    except RequestError as exc:
        raise BadInput(str(exc)) from None
    except NotConvergedError as exc:
        raise VoxfabError(str(exc)) from None


# ------------------------------------------------------------------------------------------------
# voxfab design


def _search_with_bar(request: DesignRequest, run: Callable[[Any], Any] | None = None) -> Any:
    """design(request) (or ``run(progress)``) with a progress bar on a terminal (stderr): generations
    or batches, the best fitness so far, the rod evaluations per second."""
    console = Console(stderr=True)
    t0 = time.perf_counter()
    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TextColumn("best {task.fields[best]}"),
        TextColumn("{task.fields[rate]} evals/s"),
        TimeElapsedColumn(),
        console=console,
        transient=True,
        disable=not console.is_terminal,
    ) as bar:
        task = bar.add_task("searching", total=None, best="-", rate="-")

        def progress(st, total: int) -> None:
            el = max(time.perf_counter() - t0, 1e-9)
            bar.update(
                task, total=total, completed=st.gen, best=f"{st.best:.5f}", rate=f"{st.evals / el:,.0f}",
                description=request.progress_unit,
            )  # fmt: skip

        return _library(lambda: (run or (lambda p: design(request, p)))(progress))


def _states_of(target: str, states_file: Path | None, specs: list[str] | None) -> tuple[tuple, Path | None, Any]:
    """The states from --states and --state (file first), the folder their curves are relative to,
    the states file's name; () when neither is given."""
    from design.states import StatesError, load_states, parse_state

    try:
        sf = load_states(states_file) if states_file is not None else None
        given = tuple(parse_state(s, "--state", target) for s in specs or [])
    except StatesError as exc:
        raise BadInput(str(exc)) from None
    states = (sf.states if sf else ()) + given
    return states, (states_file.parent if states_file else None), (sf.name if sf else None)


def _multistate(request: DesignRequest, found: tuple, pareto: bool, paths: tuple, json_out: bool) -> None:
    """--state/--states: the weighted-sum design (a design file), or with --pareto the front (JSON)."""
    from design.multistate import design_states
    from design.pareto import pareto_front

    states, base, name = found
    output, plot, history_plot = paths
    if not pareto:
        result = _search_with_bar(request, lambda p: design_states(request, states, p, base_dir=base, name=name))
        _warn(result.warnings[len(request.warnings):])
        return _print_design(result, output, result.write(output, plot, history_plot), json_out)
    if output.suffix.lower() != ".json":
        raise BadInput(f"-o {output}: --pareto writes the front as JSON; give a .json file name")
    if plot is not None and len(states) != 2:
        raise BadInput(f"--plot {plot}: the front picture needs exactly two states, got {len(states)}")
    if history_plot is not None:
        raise BadInput("--history-plot: not with --pareto (the front has no single best)")
    front = _search_with_bar(request, lambda p: pareto_front(request, states, p, base_dir=base))
    _warn(front.warnings[len(request.warnings):])
    plots = front.write(output, plot)
    if json_out:
        return typer.echo(json.dumps(front.summary(output, plots), indent=2))
    cols = ["#", "levels", *[f"{lab} {st.goal.label}" for lab, st in zip(front.labels, front.states)], "weighted"]
    title = f"Pareto front: {len(front.members)} designs ({front.method}, {front.evaluations:,} evaluated)"
    print_table(title, cols, front.rows(), Console())
    typer.echo("\n".join([f"wrote {output}", *(f"wrote {p}" for p in plots)]))


def _inputs(material: Any, gravity: Any) -> dict[str, Any]:
    """--material and --gravity as DesignOptions keywords (typer's OptionInfo when called as a function)."""
    return {k: v for k, v in (("material", material), ("gravity", gravity)) if isinstance(v, str)}


def _robust_kw(robust: Any, objective: Any, samples: Any) -> dict[str, Any]:
    """The --robust options for DesignOptions (strings; the library parses them; typer's OptionInfo
    defaults when design_cmd is called as a function are dropped)."""
    given = {"robust": robust, "robust_objective": objective, "robust_samples": samples}
    return {k: v for k, v in given.items() if isinstance(v, (str, int))}


def _print_design(result: DesignResult, output: Path, plots: list[Path], json_out: bool) -> None:
    typer.echo(
        json.dumps(result.summary(output, plots), indent=2) if json_out else result.text(output, plots)
    )


def _for_profile(profile: Any, options: dict[str, Any]) -> dict[str, Any]:
    """--profile P: the design options with the beam P prints and its magnetic ink where not given
    (fab.job.mainjob, as voxfab run --profile designs); unchanged without a profile."""
    if not isinstance(profile, str):
        return options
    from fab.job.mainjob import for_profile
    from fab.profiles import load_profile

    return for_profile(load_profile(profile), profile, options)


def _as_printed_profile(request: DesignRequest, as_printed: Any, profile: Any, states: bool) -> Any:
    """--as-printed --profile P: the profile (checked to print the beam before the search), else None."""
    if as_printed is not True:
        return None
    if not isinstance(profile, str):
        raise BadInput("--as-printed: needs --profile (the printer profile the beam is printed on)")
    if states:
        raise BadInput("--as-printed: one-state designs only, not with --state / --states")
    from fab.asprinted_design import check_printable
    from fab.profiles import load_profile

    printer = load_profile(profile)
    check_printable(request, printer)
    return printer


def design_cmd(
    target: Annotated[str, typer.Argument(help="Paper target name or a .csv/.yaml curve file (x_mm, y_mm).")],
    *,
    voxels: Voxels = None,
    voxel_length_mm: VoxelLength = None,
    layers: Layers = None,
    field_mT: FieldMT = None,
    field_angle_deg: FieldAngle = None,
    length_mm: LengthMM = None,
    boundary: BoundaryOpt = None,
    method: Method = "auto",
    seed: Seed = 0,
    generations: Generations = None,
    population: Population = None,
    co_design_field: CoDesign = False,
    field_min_mT: FieldMin = None,
    field_max_mT: FieldMax = None,
    nodes: Nodes = 101,
    output: Output,
    plot: Plot = None,
    history_plot: HistoryPlot = None,
    json_out: JsonOut = False,
    support: SupportOpt = None,
    states: StatesOpt = None,
    state: StateOpt = None,
    pareto: ParetoOpt = False,
    layer_height_mm: LayerHeightMM = None,
    width_mm: WidthMM = None,
    material: MaterialOpt = None,
    gravity: GravityOpt = None,
    robust: RobustOpt = None,
    robust_objective: RobustObjectiveOpt = None,
    robust_samples: RobustSamplesOpt = None,
    as_printed: DesignAsPrintedOpt = False,
    profile: DesignProfileOpt = None,
) -> None:
    """voxfab design: options -> DesignRequest -> design() -> files and a report. Also callable as a
    function with the options as strings (``voxfab run`` does, until it calls the library)."""
    options = _library(lambda: DesignOptions(**_for_profile(profile, dict(
        voxels=voxels, voxel_length_mm=voxel_length_mm, layers=layers, field_mT=field_mT,
        field_angle_deg=field_angle_deg, length_mm=length_mm, boundary=boundary, method=method, seed=seed,
        generations=generations, population=population, co_design_field=co_design_field,
        field_min_mT=field_min_mT, field_max_mT=field_max_mT, nodes=nodes,
        support=support, layer_height_mm=layer_height_mm, width_mm=width_mm, **_inputs(material, gravity),
        **_robust_kw(robust, robust_objective, robust_samples),
    ))))  # fmt: skip
    for path, opt in ((output, "-o"), (plot, "--plot"), (history_plot, "--history-plot")):
        _check_output(path, opt)
    found = _states_of(target, states if isinstance(states, Path) else None, state if isinstance(state, list) else None)
    if pareto is True and not found[0]:
        raise BadInput("--pareto: needs the states (--states FILE or --state SPEC, two or more)")
    request = _library(lambda: DesignRequest.resolve(target, options))
    printer = _as_printed_profile(request, as_printed, profile, bool(found[0]))
    _warn(request.warnings)
    if found[0]:
        if request.gravity == "up":
            raise BadInput("--gravity up: not with --state/--states (multi-state designs take gravity down only)")
        if options.robust is not None:
            raise BadInput("--robust: not with --state/--states (a robust design has one target)")
        return _multistate(request, found, pareto is True, (output, plot, history_plot), json_out)
    result = _search_with_bar(request)
    if printer is not None:  # --as-printed: climb the found design on its as-printed fitness
        from fab.asprinted_design import design_as_printed

        result = _search_with_bar(request, lambda p, found=result: design_as_printed(found, printer, p))
    _warn(result.warnings[len(request.warnings):])  # the design's own: its weight, its trust checks
    plots = result.write(output, plot, history_plot)
    _print_design(result, output, plots, json_out)


# ------------------------------------------------------------------------------------------------
# voxfab evaluate


def _print_evaluation(ev: Evaluation, design_file: Path, json_out: bool) -> None:
    out = ev.report
    if json_out:
        typer.echo(json.dumps(out, indent=2))
    elif ev.converged:
        fit = (
            f"  fitness {out['fitness']:.5f} (RMS/L, target {out['target']})" if ev.target is not None else ""
        )
        typer.echo(
            f"{design_file}: tip ({out['tip_x_mm']:.3f}, {out['tip_y_mm']:.3f}) mm at {out['tip_angle_deg']:.2f} deg  "
            f"B = {out['field_mT']:g} mT at {out['field_angle_deg']:g} deg  q = {ev.shape.problem.q_full:.4g}{fit}"
            + (f"  gravity {out['gravity']}" if out["gravity"] != "off" else "")
        )
        if "repredicted" in out:
            typer.echo(f"  {out['repredicted']}")
        for st in out.get("states", []):  # a multi-state design: the line above is state 1's field
            ok = {True: "met", False: "NOT met", None: "-"}[st["satisfied"]]
            typer.echo(
                f"  state {st['state']} ({st['field_mT']:g} mT at {st['angle_deg']:g} deg, {st['goal']}): "
                f"fitness {st['fitness']:.5f}, measured {st['measured_mm']:.3f} mm, {ok}"
            )
        typer.echo(summary_line(out.get("trust")))


def _evaluate_as_printed(source: Path, profile: Any, design_file: Any, beam: dict, solve: dict, outs: tuple) -> None:
    """voxfab evaluate SOURCE --profile P (a program, or a design with --as-printed): fab.asprinted."""
    from fab.asprinted import evaluate_source
    from fab.profiles import load_profile

    json_out, plot = outs
    if not isinstance(profile, str):
        raise BadInput(f"{source}: as printed needs --profile (the printer profile it is printed on)")
    prof = load_profile(profile)
    ev = _library(lambda: evaluate_source(source, prof, design_file=design_file, beam_changes=beam, **solve))
    _warn(ev.warnings)
    image = ev.shape_png() if plot is not None and ev.converged else None
    if json_out:
        typer.echo(json.dumps(ev.report, indent=2))
    elif ev.converged:
        typer.echo(ev.text())
        cols = ["voxel", "level", "design M (kA/m)", "as printed M (kA/m)", "by layer (kA/m)"]
        print_table("M per voxel: as designed (voxel length) against as printed (filament length)", cols, ev.rows(), Console())
    if not ev.converged:
        raise VoxfabError(f"{source}: the rod model did not converge as designed or as printed; no shape reported")
    if image is not None:
        write_atomic(plot, image)
        if not json_out:
            typer.echo(f"wrote {plot}")


def evaluate_cmd(
    design_file: Path = typer.Argument(..., help="A design file (YAML), or a compiled program (with --profile, --design)."),
    field_mT: float = typer.Option(
        None, "--field-mT", metavar="MT", parser=FIELD_PARSER, help="Field magnitude (default: the design's)."
    ),
    field_angle_deg: float = typer.Option(
        None,
        "--field-angle-deg",
        metavar="DEG",
        parser=ANGLE_PARSER,
        help="Field angle (deg; default: the design's).",
    ),
    nodes: int = typer.Option(
        101, "--nodes", metavar="N", parser=NODES_PARSER, help="Rod-model nodes along the beam."
    ),
    plot: Path = typer.Option(None, "--plot", help="Write the predicted (and target) shape (PNG)."),
    json_out: bool = typer.Option(
        False, "--json", help="Print the prediction as JSON (every node; inchworm: the ground contact)."
    ),
    support: Annotated[
        str | None,
        typer.Option(
            "--support", parser=SUPPORT_PARSER, help=SUPPORT_HELP.replace("default", "default: the design's")
        ),
    ] = None,
    layer_height_mm: Annotated[
        float | None,
        typer.Option("--layer-height-mm", metavar="MM", parser=LAYER_HEIGHT_PARSER,
                     help="Evaluate on this layer height (mm; default: the design's)."),
    ] = None,
    width_mm: Annotated[
        float | None,
        typer.Option("--width-mm", metavar="MM", parser=WIDTH_PARSER, help="Beam width (mm; default: the design's)."),
    ] = None,
    material: MaterialOpt = None,
    gravity: GravityOpt = None,
    profile: ProfileOpt = None,
    as_printed: AsPrintedOpt = False,
    design: ProgramDesignOpt = None,
) -> None:
    """voxfab evaluate: a design file -> evaluate() -> a line or JSON, and the picture; a program, or
    --as-printed: _evaluate_as_printed."""
    field_mT, field_angle_deg, nodes = FIELD_PARSER(field_mT), ANGLE_PARSER(field_angle_deg), NODES_PARSER(nodes)
    beam_given = {"layer_height_mm": LAYER_HEIGHT_PARSER(layer_height_mm), "width_mm": WIDTH_PARSER(width_mm)}
    _check_output(plot, "--plot")
    if as_printed is True or isinstance(design, Path) or is_program_file(design_file):
        solve = {"nodes": nodes, "field_mT": field_mT, "field_angle_deg": field_angle_deg,
                 "support": support if isinstance(support, str) else None}  # fmt: skip
        given = {k: v for k, v in beam_given.items() if isinstance(v, float)}
        return _evaluate_as_printed(design_file, profile, design if isinstance(design, Path) else None, given, solve, (json_out, plot))
    if isinstance(profile, str):
        raise BadInput(f"--profile {profile}: for a design file, only with --as-printed")
    d = load_design(design_file)  # DesignFileError -> exit 2 (fab.cli)
    if given := {k: v for k, v in beam_given.items() if isinstance(v, float)}:  # the same levels, another beam
        d = dataclasses.replace(d, beam=dataclasses.replace(d.beam, **given))
    sup = support if isinstance(support, str) else None
    ev = _library(
        lambda: evaluate_with_inputs(
            d, design_file, field_mT=field_mT, field_angle_deg=field_angle_deg, nodes=nodes, support=sup,
            **_inputs(material, gravity),
        )
    )  # fmt: skip
    _warn(ev.warnings)
    image = ev.shape_png() if plot is not None and ev.converged else None
    _print_evaluation(ev, design_file, json_out)
    if not ev.converged:
        out = ev.report
        raise VoxfabError(
            f"{design_file}: the rod model did not converge at {out['field_mT']:g} mT, {out['field_angle_deg']:g} deg "
            f"(residual {out['residual']:.3g}); no shape reported"
        )
    if image is not None:
        write_atomic(plot, image)
        if not json_out:
            typer.echo(f"wrote {plot}")


def register(app: typer.Typer) -> None:
    """Add `design` and `evaluate` to the voxfab app."""
    app.command("design", help=DESIGN_HELP, no_args_is_help=True)(design_cmd)
    app.command("evaluate", help=EVALUATE_HELP, no_args_is_help=True)(evaluate_cmd)


__all__ = ["register", "PAPER_TARGETS"]
