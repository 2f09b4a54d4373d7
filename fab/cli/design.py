"""`voxfab design` (inverse design: target -> design file) and `voxfab evaluate` (design -> shape).

Numbers are parsed here rather than by click so that a bad value (``--field-angle-deg up``) gives one
line, ``voxfab: error: ...``, exit code 2, like every other bad input. Nothing is written until the
search and any plot have succeeded; each file is written atomically.
"""

from __future__ import annotations

import json
import math
import re
import time
import warnings
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from design.designfile import (
    MAX_FIELD_MT,
    Beam,
    Design,
    DesignFileError,
    Field,
    Material,
    load_design,
    save_design,
    support_of,
)
from design.fileio import check_writable, write_atomic
from design.fitness import fitness as centreline_fitness
from design.targets import PAPER_CASES, PAPER_TARGETS, Target, TargetError, TargetWarning, resolve_target
from design.validate import SchemaError
from fab.errors import BadInput, VoxfabError

DESIGN_HELP = (
    "Design the voxel levels of a beam so it bends into TARGET under a field.\n\n"
    "TARGET is a paper target (quarter_circle, parabola, cosine, half_circle, inchworm_half, dog_front, "
    "dog_rear) or a curve file (.csv with x_mm,y_mm columns, or .yaml). Paper targets default to the "
    "paper's beam, layers and field; every option overrides.\n\n"
    "Example: voxfab design quarter_circle -o d.yaml --plot shape.png\n\n"
    "Example: voxfab design curve.csv --voxels 8 --layers 2 --field-mT 30 -o d.yaml --json\n\n"
    "Example: voxfab design inchworm_half --support roller -o iw.yaml   # the paper's FEM foot"
)

SUPPORT_HELP = (
    "inchworm_half only: ground (the body on the ground under its weight, foot one-sided; default) "
    "or roller (the paper's FEM: foot pinned to the ground line, no weight)."
)

EVALUATE_HELP = (
    "Predict the shape of a design file under its field (or another one) with the rod model.\n\n"
    "Prints the tip position and angle, the dimensionless load q = A*M*B*L^2/(EI) of a fully magnetised "
    "voxel, and the fitness when the design has a target; --json adds every node.\n\n"
    "Example: voxfab evaluate d.yaml --field-mT 30 --json --plot shape.png\n\n"
    "Example: voxfab evaluate iw.yaml --support roller --json   # the inchworm on the paper's roller"
)


def _support(value: Any, boundary: str) -> str | None:
    """--support: ground | roller, inchworm_half only (None: the design's / the default)."""
    if not isinstance(value, str):  # not given (or called from Python without it)
        return None
    if value not in ("ground", "roller"):
        raise BadInput(f"--support: must be ground or roller, got {value!r}")
    if boundary != "inchworm_half":
        raise BadInput(
            f"--support: only the inchworm half model (target inchworm_half) stands on a support; "
            f"this beam is a {boundary} (clamped root, free tip)"
        )
    return value


# ------------------------------------------------------------------------------------------------
# parsing helpers: one clear line per bad value


def _float(value: str | None, option: str, *, positive: bool = False, nonneg: bool = False) -> float | None:
    if value is None:
        return None
    try:
        v = float(value)
    except ValueError:
        raise BadInput(f"{option}: expected a number, got {value!r}") from None
    if not math.isfinite(v):
        raise BadInput(f"{option}: expected a finite number, got {value!r}")
    if positive and v <= 0:
        raise BadInput(f"{option}: must be positive, got {value}")
    if nonneg and v < 0:
        raise BadInput(f"{option}: must be >= 0, got {value}")
    return v


def _int(value: str | None, option: str, *, minimum: int | None = None) -> int | None:
    if value is None:
        return None
    try:
        v = int(value)
    except ValueError:
        raise BadInput(f"{option}: expected an integer, got {value!r}") from None
    if minimum is not None and v < minimum:
        raise BadInput(f"{option}: must be >= {minimum}, got {v}")
    return v


def _field_mT(value: str | None) -> float | None:
    """--field-mT: a number in 0..MAX_FIELD_MT (a typo such as 1e308 would overflow the model)."""
    b = _float(value, "--field-mT", nonneg=True)
    if b is not None and b > MAX_FIELD_MT:
        raise BadInput(f"--field-mT: {b:g} mT is beyond {MAX_FIELD_MT:g} mT (10 T)")
    return b


def _check_output(path: Path, option: str) -> None:
    """Before any work: the output can be written; pictures must be .png."""
    try:
        check_writable(path, option)
    except SchemaError as exc:
        raise BadInput(str(exc)) from None
    if option.endswith("plot") and path.suffix.lower() != ".png":
        raise BadInput(f"{option} {path}: pictures are written as PNG; give a .png file name")


def _resolve_target(
    spec: Any, length_mm: float | None, base_dir: Path | None = None
) -> tuple[Target, list[str]]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", TargetWarning)
        try:
            tgt = resolve_target(spec, length_mm, base_dir=base_dir)
        except TargetError as exc:
            raise BadInput(str(exc)) from None
    return tgt, [str(w.message) for w in caught if issubclass(w.category, TargetWarning)]


def _warn(messages: list[str]) -> None:
    for m in messages:
        typer.echo(f"voxfab: warning: {m}", err=True)


def _solve_one(
    design: Design,
    nodes: int,
    field_mT: float | None = None,
    field_angle_deg: float | None = None,
    support: str | None = None,
):
    from design.rod import RodProblem, solve_levels

    try:
        problem = RodProblem.from_design(
            design, nodes=nodes, field_mT=field_mT, field_angle_deg=field_angle_deg, support=support
        )
        sol = solve_levels(problem, np.array([design.levels], dtype=int), design.beam.layers)
    except (ValueError, NotImplementedError) as exc:
        raise BadInput(f"rod model: {exc}") from None
    return problem, sol


def _contact_summary(sol, x_mm: np.ndarray, problem) -> dict[str, Any]:
    """The inchworm's ground contact (design 0): nodes on the ground, their length, the forces; on
    the ground the forces sum to the weight, on the roller the roller pulls the foot down by their sum."""
    f = sol.contact_force_N[0]
    loaded = np.flatnonzero(f > 0)
    ground = problem.support == "ground"
    weight = problem.density_kg_m3 * problem.area_m2 * problem.gravity_m_s2 * problem.length_m
    return {
        "support": problem.support,
        "nodes": [int(i) for i in np.flatnonzero(sol.ground_nodes[0])],
        "length_mm": float(sol.contact_length_m[0] * 1e3),
        "total_force_N": float(sol.contact_total_N[0]),
        "weight_N": float(weight) if ground else 0.0,  # of the half body
        "foot_lifted": bool(ground and not sol.ground_nodes[0, -1]),
        "roller_force_N": 0.0 if ground else -float(sol.contact_total_N[0]),
        "loaded": [{"node": int(i), "x_mm": float(x_mm[i]), "force_N": float(f[i])} for i in loaded],
    }


def _support_note(problem) -> str:
    """The inchworm's support for a plot subtitle ("" for a cantilever)."""
    if problem.boundary != "inchworm_half":
        return ""
    if problem.support == "roller":
        return ", foot on a roller (paper's FEM)"
    w = problem.density_kg_m3 * problem.area_m2 * problem.gravity_m_s2 * problem.length_m
    return f", on the ground (half-body weight {w * 1e3:.2g} mN)"


def _root_label(boundary: str) -> str:
    return "mid-plane (symmetry)" if boundary == "inchworm_half" else "root (clamped)"


def _safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", Path(text).stem if ("/" in text or "." in text) else text).strip(
        "-"
    )


# ------------------------------------------------------------------------------------------------
# voxfab design


def design_cmd(
    target: str = typer.Argument(..., help="Paper target name or a .csv/.yaml curve file (x_mm, y_mm)."),
    voxels: str = typer.Option(None, "--voxels", "-m", metavar="M", help="Number of voxels m."),
    voxel_length_mm: str = typer.Option(None, "--voxel-length-mm", metavar="MM", help="Voxel length (mm)."),
    layers: str = typer.Option(
        None, "--layers", "-n", metavar="N", help="Layers per voxel n (levels -n..n)."
    ),
    field_mT: str = typer.Option(None, "--field-mT", metavar="MT", help="Field magnitude (mT)."),
    field_angle_deg: str = typer.Option(
        None,
        "--field-angle-deg",
        metavar="DEG",
        help="Field angle from +X, counter-clockwise (deg; 90 = up).",
    ),
    length_mm: str = typer.Option(
        None, "--length-mm", metavar="MM", help="Beam length (mm); default: paper case or curve length."
    ),
    boundary: str = typer.Option(
        None, "--boundary", help="cantilever or inchworm_half (default: paper case)."
    ),
    method: str = typer.Option(
        "auto", "--method", help="auto | ea | exhaustive (auto: exhaustive when small)."
    ),
    seed: str = typer.Option("0", "--seed", metavar="S", help="Random seed (same seed, same result)."),
    generations: str = typer.Option(None, "--generations", metavar="G", help="EA generations (default 60)."),
    population: str = typer.Option(None, "--population", metavar="P", help="EA population mu (default 80)."),
    co_design_field: bool = typer.Option(
        False, "--co-design-field", help="Also search the field magnitude (a continuous gene)."
    ),
    field_min_mT: str = typer.Option(None, "--field-min-mT", metavar="MT", help="Co-design: lowest field."),
    field_max_mT: str = typer.Option(None, "--field-max-mT", metavar="MT", help="Co-design: highest field."),
    nodes: str = typer.Option("101", "--nodes", metavar="N", help="Rod-model nodes along the beam."),
    output: Path = typer.Option(..., "-o", "--output", help="Design file to write (YAML)."),
    plot: Path = typer.Option(None, "--plot", help="Write the predicted vs target shape (PNG)."),
    history_plot: Path = typer.Option(None, "--history-plot", help="Write the fitness history (PNG)."),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON."),
    support: Annotated[str | None, typer.Option("--support", help=SUPPORT_HELP)] = None,
) -> None:
    from design.plots import figure_png_bytes, history_figure, shape_figure
    from design.search import EXHAUSTIVE_LIMIT, METHODS, SearchError, run_search, space_size

    case = PAPER_CASES.get(target)
    m = _int(voxels, "--voxels", minimum=1)
    vl = _float(voxel_length_mm, "--voxel-length-mm", positive=True)
    n = _int(layers, "--layers", minimum=1)
    b_mT = _field_mT(field_mT)
    ang = _float(field_angle_deg, "--field-angle-deg")
    L = _float(length_mm, "--length-mm", positive=True)
    s = _int(seed, "--seed")
    g = _int(generations, "--generations", minimum=0)
    p = _int(population, "--population", minimum=2)
    nn = _int(nodes, "--nodes", minimum=3)
    bmin = _float(field_min_mT, "--field-min-mT", nonneg=True)
    bmax = _float(field_max_mT, "--field-max-mT", positive=True)
    if method not in METHODS:
        raise BadInput(f"--method: must be one of {', '.join(METHODS)}, got {method!r}")
    if boundary is not None and boundary not in ("cantilever", "inchworm_half"):
        raise BadInput(f"--boundary: must be cantilever or inchworm_half, got {boundary!r}")
    for path, opt in ((output, "-o"), (plot, "--plot"), (history_plot, "--history-plot")):
        if path is not None:
            _check_output(path, opt)

    # target first: a curve file's length is the default beam length
    notes: list[str] = []
    if case is None and L is None:
        probe, _ = _resolve_target(target, None)
        L = probe.length_mm
    if L is None:
        L = case.length_mm
    tgt, notes = _resolve_target(target, L)
    if n is None:
        if case is None:
            raise BadInput("--layers: required for a curve target (no paper default)")
        n = case.layers
    if b_mT is None:
        if case is None:
            raise BadInput("--field-mT: required for a curve target (no paper default)")
        b_mT = case.field_mT
    if ang is None:
        ang = case.field_angle_deg if case is not None else 90.0
    if m is not None and vl is not None and abs(m * vl - L) > 1e-6 * L:
        raise BadInput(f"--voxels {m} x --voxel-length-mm {vl} = {m * vl:g} mm, but the beam is {L:g} mm")
    if vl is None:
        if m is not None:
            vl = L / m
        elif case is not None and abs(L - case.length_mm) < 1e-9:
            vl = case.voxel_length_mm
        elif case is not None:
            vl = L / case.voxels
        else:
            raise BadInput("--voxels or --voxel-length-mm: one is required for a curve target")
    try:
        beam = Beam(length_mm=L, voxel_length_mm=vl, layers=n)
    except ValueError as exc:
        raise BadInput(f"beam: {exc}") from None
    bnd = boundary or (case.boundary if case is not None else "cantilever")
    sup = _support(support, bnd)
    if bnd == "inchworm_half" and sup is None:
        sup = support_of(Design(beam=beam, levels=(0,) * beam.voxels, field=Field(b_mT), boundary=bnd))
    material = Material()
    fld = Field(magnitude_mT=b_mT, angle_deg=ang)
    frange = None
    if co_design_field:
        frange = (0.5 * b_mT if bmin is None else bmin, 1.5 * b_mT if bmax is None else bmax)
    elif bmin is not None or bmax is not None:
        raise BadInput("--field-min-mT/--field-max-mT: only with --co-design-field")
    _warn(notes)

    small = space_size(beam) <= EXHAUSTIVE_LIMIT and not co_design_field
    label = "generation" if method == "ea" or (method == "auto" and not small) else "batch"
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
                task,
                total=total,
                completed=st.gen,
                best=f"{st.best:.5f}",
                rate=f"{st.evals / el:,.0f}",
                description=label,
            )

        try:
            result = run_search(
                tgt, beam, material, fld, bnd, method=method, seed=s, generations=g, population=p,
                co_design_field=co_design_field, progress=progress, nodes=nn, field_range_mT=frange,
                support=sup,
            )  # fmt: skip
        except (SearchError, ValueError) as exc:
            raise BadInput(str(exc)) from None
    if not result.converged:
        raise VoxfabError(
            f"no design converged in the rod model ({result.evaluations} evaluated); nothing written"
        )
    design = Design(
        beam=beam,
        levels=result.levels,
        field=result.field,
        material=material,
        boundary=bnd,  # type: ignore[arg-type]
        support=sup,  # type: ignore[arg-type]
        name=f"{_safe_name(target)}-{vl:g}mm",
        target=tgt.spec,
        fitness=float(result.fitness),
        converged=True,
        method=result.method,
        seed=s,
        search=result.search_stats(),
    )
    problem, sol = _solve_one(design, nn)
    x_mm, y_mm = sol.x_m[0] * 1e3, sol.y_m[0] * 1e3
    images: list[tuple[Path, bytes]] = []
    if plot is not None:
        fig = shape_figure(
            x_mm, y_mm, design.levels, n, tgt.points_mm(),
            title=f"{design.name}: {result.method}, {m or beam.voxels} voxels x {n} layers",
            field_mT=design.field.magnitude_mT, field_angle_deg=ang, thickness_mm=beam.thickness_mm,
            subtitle=f"fitness {result.fitness:.4f} (RMS/L), B = {design.field.magnitude_mT:.4g} mT"
            + _support_note(problem),
            root_label=_root_label(bnd),
            ground=None if sol.ground_nodes is None else sol.ground_nodes[0],
        )  # fmt: skip
        images.append((plot, figure_png_bytes(fig)))
    if history_plot is not None:
        h = result.search_stats()["history"]
        fig = history_figure(
            h["gen"], h["best"], h["mean"], h["evals"], title=f"{design.name}: {result.method} seed {s}",
            xlabel="generation" if result.method == "ea" else "batch",
        )  # fmt: skip
        images.append((history_plot, figure_png_bytes(fig)))
    save_design(design, output)
    for path, data in images:
        write_atomic(path, data)
    summary = {
        "output": str(output),
        "target": tgt.spec.get("name") or tgt.spec.get("file"),
        "levels": list(design.levels),
        "fitness": design.fitness,
        "converged": True,
        "method": result.method,
        "seed": s,
        "evaluations": result.evaluations,
        "space_size": result.space_size,
        "wall_s": round(result.wall_s, 3),
        "field_mT": design.field.magnitude_mT,
        "field_angle_deg": design.field.angle_deg,
        "length_mm": beam.length_mm,
        "voxels": beam.voxels,
        "voxel_length_mm": beam.voxel_length_mm,
        "layers": n,
        "boundary": bnd,
        "support": sup,
        "q": problem.q_full,
        "tip_x_mm": float(x_mm[-1]),
        "tip_y_mm": float(y_mm[-1]),
        **({} if sol.contact_total_N is None else {"contact": _contact_summary(sol, x_mm, problem)}),
        "plots": [str(p_) for p_, _ in images],
        "warnings": notes,
    }
    if json_out:
        typer.echo(json.dumps(summary, indent=2))
    else:
        typer.echo(
            f"{output}: levels {list(design.levels)}  fitness {design.fitness:.5f} (RMS/L)  "
            f"{result.method}, {result.evaluations:,} evaluations in {result.wall_s:.1f} s  "
            f"B = {design.field.magnitude_mT:.4g} mT at {ang:g} deg"
        )
        for p_, _ in images:
            typer.echo(f"wrote {p_}")


# ------------------------------------------------------------------------------------------------
# voxfab evaluate


def evaluate_cmd(
    design_file: Path = typer.Argument(..., help="A design file (YAML)."),
    field_mT: str = typer.Option(
        None, "--field-mT", metavar="MT", help="Field magnitude (default: the design's)."
    ),
    field_angle_deg: str = typer.Option(
        None, "--field-angle-deg", metavar="DEG", help="Field angle (deg; default: the design's)."
    ),
    nodes: str = typer.Option("101", "--nodes", metavar="N", help="Rod-model nodes along the beam."),
    plot: Path = typer.Option(None, "--plot", help="Write the predicted (and target) shape (PNG)."),
    json_out: bool = typer.Option(
        False, "--json", help="Print the prediction as JSON (every node; inchworm: the ground contact)."
    ),
    support: Annotated[
        str | None, typer.Option("--support", help=SUPPORT_HELP.replace("default", "default: the design's"))
    ] = None,
) -> None:
    from design.plots import figure_png_bytes, shape_figure

    b_mT = _field_mT(field_mT)
    ang = _float(field_angle_deg, "--field-angle-deg")
    nn = _int(nodes, "--nodes", minimum=3)
    if plot is not None:
        _check_output(plot, "--plot")
    design = load_design(design_file)  # DesignFileError -> exit 2 (fab.cli)
    sup = _support(support, design.boundary)
    problem, sol = _solve_one(design, nn, b_mT, ang, sup)
    B = design.field.magnitude_mT if b_mT is None else b_mT
    A = design.field.angle_deg if ang is None else ang
    converged = bool(sol.converged[0])
    tgt, notes = (None, [])
    if design.target is not None:
        try:
            tgt, notes = _resolve_target(design.target, design.beam.length_mm, base_dir=design_file.parent)
        except BadInput as exc:
            raise DesignFileError(f"{design_file}: target: {exc}") from None
    _warn(notes)
    out: dict[str, Any] = {
        "design": str(design_file),
        "name": design.name,
        "levels": list(design.levels),
        "layers": design.beam.layers,
        "boundary": design.boundary,
        "support": problem.support if design.boundary == "inchworm_half" else None,
        "field_mT": B,
        "field_angle_deg": A,
        "q": problem.q_full,
        "converged": converged,
        "iterations": int(sol.iterations[0]),
        "residual": float(sol.residual[0]),
    }
    if converged:
        x_mm, y_mm = sol.x_m[0] * 1e3, sol.y_m[0] * 1e3
        out.update(
            tip_x_mm=float(x_mm[-1]),
            tip_y_mm=float(y_mm[-1]),
            tip_angle_deg=math.degrees(float(sol.tip_angle_rad[0])),
            nodes_mm=[[float(a), float(b)] for a, b in zip(x_mm, y_mm)],
        )
        if sol.contact_total_N is not None:
            out["contact"] = _contact_summary(sol, x_mm, problem)
    else:
        out.update(tip_x_mm=None, tip_y_mm=None, tip_angle_deg=None, nodes_mm=None)
    if tgt is not None:
        f = centreline_fitness(tgt, sol.x_m, sol.y_m, sol.converged, design.beam.length_mm)[0]
        out["target"] = tgt.spec.get("name") or tgt.spec.get("file")
        out["fitness"] = float(f) if converged else None
    out["warnings"] = notes
    image = None
    if plot is not None and converged:
        fig = shape_figure(
            x_mm, y_mm, design.levels, design.beam.layers, None if tgt is None else tgt.points_mm(),
            title=f"{design.name}: prediction", field_mT=B, field_angle_deg=A,
            thickness_mm=design.beam.thickness_mm,
            subtitle=(f"fitness {out['fitness']:.4f} (RMS/L), " if tgt is not None else "") + f"q = {problem.q_full:.3g}"
            + _support_note(problem),
            root_label=_root_label(design.boundary),
            ground=None if sol.ground_nodes is None else sol.ground_nodes[0],
        )  # fmt: skip
        image = figure_png_bytes(fig)
    if json_out:
        typer.echo(json.dumps(out, indent=2))
    elif converged:
        fit = f"  fitness {out['fitness']:.5f} (RMS/L, target {out['target']})" if tgt is not None else ""
        typer.echo(
            f"{design_file}: tip ({out['tip_x_mm']:.3f}, {out['tip_y_mm']:.3f}) mm at {out['tip_angle_deg']:.2f} deg  "
            f"B = {B:g} mT at {A:g} deg  q = {problem.q_full:.4g}{fit}"
        )
    if not converged:
        raise VoxfabError(
            f"{design_file}: the rod model did not converge at {B:g} mT, {A:g} deg "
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
