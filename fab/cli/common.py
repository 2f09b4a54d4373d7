"""Options and render helpers shared by the command modules (defined once here; no command module
imports another): --profile, --policy, --json, --design, the job inputs, the output paths with their
checks (folder writable, not an input, suffix for the dialect), tables and progress bars."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from design.fileio import OutputPathError, check_output_path
from design.limits import MAX_GENERATIONS, MAX_LAYERS, MAX_NODES, MAX_POPULATION, MAX_SEARCH_SIZE, MAX_VOXELS
from design.request import (
    BOUNDARY_CHOICES,
    SUPPORT_CHOICES,
    RequestError,
    parse_choice,
    parse_field_mT,
    parse_int,
    parse_layer_height_mm,
    parse_number,
    parse_width_mm,
)
from design.search import METHODS
from fab.emit.dialect import DIALECTS
from fab.errors import BadInput

DIALECT_SUFFIX = {name: d.suffix for name, d in DIALECTS.items()}  # ".gcode", ".pgm"


def _policy(value: str) -> str:
    """--policy: one of fab.voxel.POLICIES, refused with the message the library uses."""
    from fab.job.prepare import check_policy

    check_policy(value)
    return value


def profile_option(help: str = "Printer profile: a shipped name or a profile YAML path."):
    return typer.Option(..., "--profile", "-p", help=help)


def policy_option():
    return typer.Option(
        "auto", "--policy", callback=_policy, help="Stack policy when compiling: auto|inactive|cancel."
    )


def json_option(what: str = "the result"):
    return typer.Option(False, "--json", help=f"Print {what} as JSON.")


def inputs_argument():
    return typer.Argument(..., help="Design file(s) (.yaml) or one program file.")


def design_option():
    return typer.Option([], "--design", help="Design file(s) a program was compiled from.")


def plot_option():
    return typer.Option(None, "--plot", help="Also write a PNG of the filaments per layer.")


# --------------------------------------------------------------------------- output paths


def check_output(path: Path | None, opt: str) -> None:
    """BadInput unless ``path`` (given as option ``opt``) can be written: the one output check
    (design.fileio.check_output_path: no symlink, FIFO, device or directory there, folder writable)
    that every output option of every command goes through."""
    if path is None:
        return
    try:
        check_output_path(path, opt)
    except OutputPathError as exc:
        raise BadInput(str(exc)) from None


def same_file(a: Path, b: Path) -> bool:
    """True when ``a`` and ``b`` name one file (or would: the same resolved path)."""
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and a.samefile(b))
    except OSError:
        return False


def check_inputs_kept(outputs: Sequence[tuple[str, Path | None]], inputs: Sequence[Path]) -> None:
    """BadInput when an output (option, path) would overwrite an input (design file, profile)."""
    for opt, path in outputs:
        if path is None:
            continue
        for src in inputs:
            if same_file(path, src):
                raise BadInput(f"{opt} {path}: is an input of this compile ({src}); it would be overwritten")


def check_program_path(out: Path, dialect: str) -> None:
    """BadInput unless ``-o out`` can take a program of ``dialect`` (not a folder, not YAML, its suffix)."""
    if out.is_dir():
        raise BadInput(f"-o {out}: is a directory")
    if out.suffix.lower() in (".yaml", ".yml"):
        raise BadInput(
            f"-o {out}: a program is not YAML (write {DIALECT_SUFFIX[dialect]}; arguments swapped?)"
        )
    check_output(out, "-o")
    want = DIALECT_SUFFIX[dialect]
    other = {s for d, s in DIALECT_SUFFIX.items() if d != dialect}
    if out.suffix.lower() in other:
        raise BadInput(f"-o {out}: the profile writes {dialect} programs ({want}), not {out.suffix}")


def check_plot_path(plot: Path | None, opt: str = "--plot") -> None:
    """BadInput unless ``--plot`` is a writable .png path (or not given)."""
    if plot is None:
        return
    if plot.is_dir():
        raise BadInput(f"{opt} {plot}: is a directory")
    if plot.suffix.lower() != ".png":
        raise BadInput(f"{opt} {plot}: must be a .png path (pictures are written as PNG)")
    check_output(plot, opt)


# --------------------------------------------------------------------------- rendering


def print_table(title: str, columns: Sequence[str], rows: Sequence[Sequence], con: Console) -> None:
    """A rich table: the first column left-aligned, the others right-aligned."""
    t = Table(title=title)
    for i, c in enumerate(columns):
        t.add_column(c, justify="left" if i == 0 else "right")
    for r in rows:
        t.add_row(*[str(c) for c in r])
    con.print(t)


def step_progress(console: Console, disable: bool) -> Progress:
    """A transient progress bar on stderr for a few named steps (shown on a terminal only)."""
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TimeElapsedColumn(),
        console=console,
        transient=True,
        disable=disable or not console.is_terminal,
    )


# --------------------------------------------------------------------------- design options (design, run)
SUPPORT_HELP = (
    "inchworm_half only: ground (the body on the ground under its weight, foot one-sided; default) "
    "or roller (the paper's FEM: foot pinned to the ground line, no weight)."
)




def typed_parser(parse: Callable[[Any], Any]) -> Callable[[Any], Any]:
    """A typer ``parser`` from a library parser (RequestError -> BadInput: today's one line)."""

    def parser(value: Any) -> Any:
        try:
            return parse(value)
        except RequestError as exc:
            raise BadInput(str(exc)) from None

    return parser


def number_parser(option: str, **bounds: bool) -> Callable[[Any], Any]:
    return typed_parser(lambda v: parse_number(v, option, **bounds))


def int_parser(option: str, minimum: int | None = None, maximum: int | None = None, why: str = "") -> Callable[[Any], Any]:
    return typed_parser(lambda v: parse_int(v, option, minimum=minimum, maximum=maximum, why=why))


def choice_parser(option: str, choices: tuple[str, ...]) -> Callable[[Any], Any]:
    return typed_parser(lambda v: parse_choice(v, option, choices))


FIELD_PARSER = typed_parser(parse_field_mT)
ANGLE_PARSER = number_parser("--field-angle-deg")
NODES_PARSER = int_parser("--nodes", minimum=3, maximum=MAX_NODES, why=" rod-model nodes")
SUPPORT_PARSER = choice_parser("--support", SUPPORT_CHOICES)
LAYER_HEIGHT_PARSER = typed_parser(parse_layer_height_mm)
WIDTH_PARSER = typed_parser(parse_width_mm)


def _opt(*decls: str, **kw: Any) -> Any:
    return typer.Option(*decls, **kw)


# the options of `voxfab design` (typed; parsed by the library's parsers)
Voxels = Annotated[
    int | None, _opt(
        "--voxels", "-m", metavar="M", parser=int_parser("--voxels"),
        help=f"Number of voxels m (at most {MAX_VOXELS}; docs/limits.md).",
    ),  # fmt: skip
]
VoxelLength = Annotated[
    float | None,
    _opt("--voxel-length-mm", metavar="MM", parser=number_parser("--voxel-length-mm"), help="Voxel length (mm)."),
]
Layers = Annotated[
    int | None,
    _opt(
        "--layers", "-n", metavar="N", parser=int_parser("--layers"),
        help=f"Layers per voxel n (levels -n..n; at most {MAX_LAYERS}, and a search at most voxels^2 x layers "
        f"= {MAX_SEARCH_SIZE:,}; docs/limits.md).",
    ),  # fmt: skip,
]
LayerHeightMM = Annotated[
    float | None,
    _opt(
        "--layer-height-mm", metavar="MM", parser=LAYER_HEIGHT_PARSER,
        help="Printed layer height (mm; thickness = layers x it; default 0.3, voxfab run: the profile's).",
    ),  # fmt: skip
]
WidthMM = Annotated[
    float | None,
    _opt(
        "--width-mm", metavar="MM", parser=WIDTH_PARSER,
        help="Beam width (mm; default 4.8, voxfab run: whole filaments of the profile's width).",
    ),  # fmt: skip
]
FieldMT = Annotated[
    float | None, _opt("--field-mT", metavar="MT", parser=number_parser("--field-mT"), help="Field magnitude (mT).")
]
FieldAngle = Annotated[
    float | None,
    _opt(
        "--field-angle-deg",
        metavar="DEG",
        parser=ANGLE_PARSER,
        help="Field angle from +X, counter-clockwise (deg; 90 = up).",
    ),
]
LengthMM = Annotated[
    float | None,
    _opt(
        "--length-mm",
        metavar="MM",
        parser=number_parser("--length-mm"),
        help="Beam length (mm); default: paper case or curve length.",
    ),
]
BoundaryOpt = Annotated[
    str | None,
    _opt(
        "--boundary",
        parser=choice_parser("--boundary", BOUNDARY_CHOICES),
        help="cantilever or inchworm_half (default: paper case).",
    ),
]
Method = Annotated[
    str,
    _opt(
        "--method",
        parser=choice_parser("--method", METHODS),
        help="auto | ea | exhaustive (auto: exhaustive when small).",
    ),
]
Seed = Annotated[
    int, _opt("--seed", metavar="S", parser=int_parser("--seed"), help="Random seed (same seed, same result).")
]
Generations = Annotated[
    int | None,
    _opt(
        "--generations", metavar="G", parser=int_parser("--generations"),
        help=f"EA generations (default 60, at most {MAX_GENERATIONS:,}).",
    ),  # fmt: skip
]
Population = Annotated[
    int | None,
    _opt(
        "--population", metavar="P", parser=int_parser("--population"),
        help=f"EA population mu (default 80, at most {MAX_POPULATION:,}).",
    ),  # fmt: skip
]
CoDesign = Annotated[
    bool, _opt("--co-design-field", help="Also search the field magnitude (a continuous gene).")
]
FieldMin = Annotated[
    float | None,
    _opt("--field-min-mT", metavar="MT", parser=number_parser("--field-min-mT"), help="Co-design: lowest field."),
]
FieldMax = Annotated[
    float | None,
    _opt("--field-max-mT", metavar="MT", parser=number_parser("--field-max-mT"), help="Co-design: highest field."),
]
Nodes = Annotated[
    int, _opt("--nodes", metavar="N", parser=NODES_PARSER, help=f"Rod-model nodes along the beam (at most {MAX_NODES}).")
]
Output = Annotated[Path, _opt("-o", "--output", help="Design file to write (YAML).")]
Plot = Annotated[Path | None, _opt("--plot", help="Write the predicted vs target shape (PNG).")]
HistoryPlot = Annotated[Path | None, _opt("--history-plot", help="Write the fitness history (PNG).")]
JsonOut = Annotated[bool, _opt("--json", help="Print the result as JSON.")]
SupportOpt = Annotated[str | None, _opt("--support", parser=SUPPORT_PARSER, help=SUPPORT_HELP)]
StatesOpt = Annotated[
    Path | None,
    _opt("--states", metavar="FILE", help="Multi-state design: a states file (YAML, docs/multistate.md)."),
]
StateOpt = Annotated[
    list[str] | None,
    _opt(
        "--state",
        metavar="SPEC",
        help="A state, repeatable: 'field=75mT,angle=90deg,goal=clearance>=1mm[,weight=1][,name=lift]'; "
        "goals: clearance>=H, clearance<=H, flat<=D (mm), tip(X,Y)mm[,tol=T], target[:NAME|FILE][<=F].",
    ),
]
ParetoOpt = Annotated[
    bool,
    _opt("--pareto", help="Multi-state: the Pareto front over the states (NSGA-II); -o front.json, --plot front.png."),
]
# the ink and gravity (design, evaluate, run; design/inputs.py, docs/design-file.md)
MaterialOpt = Annotated[
    str | None,
    _opt(
        "--material", metavar="NAME|FILE",
        help="Material file: a shipped name (paper-ink) or a path (docs/material-file.md); G, nu, M, density "
        "and, unless given, its layer height and width. Default: the paper's values.",
    ),  # fmt: skip
]
GravityOpt = Annotated[
    str | None,
    _opt(
        "--gravity", metavar="off|down|up", parser=choice_parser("--gravity", ("off", "down", "up")),
        help="Gravity in the beam's frame: off (default), down (along -Y: the beam horizontal, the field's "
        "90 deg up) or up (+Y: the beam upside down).",
    ),  # fmt: skip
]
# tolerance-aware design (design, study voxel-length, study pareto; docs/robust.md)
ROBUST_HELP = (
    "Tolerance-aware design: score each design over tolerance samples. Comma-separated NAME=PCT% "
    "(+-PCT % uniform) or NAME=PCT%:normal (sigma PCT %); NAME: layer_height, magnetization, field, modulus; "
    "'default': layer height 10 %, magnetization 15 %, field 5 %. Cantilever, gravity off (docs/robust.md)."
)
RobustOpt = Annotated[str | None, typer.Option("--robust", metavar="TOLERANCES", help=ROBUST_HELP)]
RobustObjectiveOpt = Annotated[
    str | None,
    typer.Option("--robust-objective", metavar="mean|worst", help="With --robust: the mean or the worst "
                 "fitness over the samples is minimised (default worst)."),
]  # fmt: skip
RobustSamplesOpt = Annotated[
    str | None,
    typer.Option("--robust-samples", metavar="K", help="With --robust: K samples (default 16: the nominal "
                 "point, the two extreme-load corners, 13 drawn from --seed; at most 256)."),
]  # fmt: skip
