"""`voxfab study voxel-length` (the paper's Fig. 4f: fitness and print time against voxel length, each
length designed anew) and `voxfab study grid` (a grid of design jobs on dask.distributed): parse,
call fab.study, render."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from design.request import NotConvergedError, RequestError
from fab.cli.common import (
    FieldMT,
    Generations,
    GravityOpt,
    JsonOut,
    Layers,
    MaterialOpt,
    Method,
    Population,
    RobustObjectiveOpt,
    RobustOpt,
    RobustSamplesOpt,
    Seed,
    VoxelLength,
    policy_option,
    print_table,
    profile_option,
    step_progress,
)
from fab.errors import BadInput, VoxfabError

study_app = typer.Typer(
    help="Design studies: Fig. 4f (voxel length) and grids of design jobs on Dask.\n\n"
    "Example: voxfab study voxel-length quarter_circle --lengths 1,2,5,10 --profile marlin-pneumatic",
    no_args_is_help=True,
)

Restarts = Annotated[
    int, typer.Option("--restarts", min=0, help="Random restarts climbed at each length (seeded).")
]


@study_app.command("voxel-length")
def voxel_length_cmd(
    target: str = typer.Argument(..., help="A paper target name or a curve file."),
    lengths: str = typer.Option("1,2,5,10", "--lengths", help="Voxel lengths (mm), comma-separated."),
    profile: str = profile_option(),
    policy: str = policy_option(),
    out: Path = typer.Option(Path("voxel-length-study"), "--out", "-o", help="Folder for the outputs."),
    layers: Layers = None,
    field_mT: FieldMT = None,
    method: Method = "auto",
    seed: Seed = 0,
    generations: Generations = None,
    population: Population = None,
    restarts: Restarts = 0,
    material: MaterialOpt = None,
    gravity: GravityOpt = None,
    robust: RobustOpt = None,
    robust_objective: RobustObjectiveOpt = None,
    robust_samples: RobustSamplesOpt = None,
    json_out: JsonOut = False,
) -> None:
    """Design TARGET anew at each voxel length, compile, check and time each design (merged and one
    voxel at a time): the paper's Fig. 4f. Each design is for the beam --profile prints and its ink
    (as voxfab design --profile), with --material, --gravity and --robust as voxfab design takes them.
    Writes voxel_length.png/.csv/.json, report.html and each length's design file into --out.

    Example: voxfab study voxel-length quarter_circle --lengths 1,2,5,10 --profile marlin-pneumatic

    Example: voxfab study voxel-length quarter_circle --lengths 5,10 -p simulated --gravity down
    """
    from fab.profiles import load_profile
    from fab.study.voxel_length import (
        check_out_dir,
        parse_lengths,
        run_study,
        study_options,
        to_json,
        write_outputs,
    )

    prof = load_profile(profile)
    wanted = parse_lengths(lengths)
    check_out_dir(out)
    try:
        opts = study_options(prof, profile, dict(
            layers=layers, field_mT=field_mT, method=method, seed=seed, generations=generations,
            population=population, material=material, gravity=gravity, robust=robust,
            robust_objective=robust_objective, robust_samples=robust_samples,
        ))  # fmt: skip
        con = Console(stderr=True)
        with step_progress(con, disable=json_out) as bar:
            task = bar.add_task("designing", total=None)
            study = run_study(
                target, wanted, prof, opts, policy, restarts, progress=lambda s: bar.update(task, description=s)
            )
    except RequestError as exc:
        raise BadInput(str(exc)) from None
    except NotConvergedError as exc:
        raise VoxfabError(str(exc)) from None
    written = write_outputs(study, out)
    if json_out:
        typer.echo(json.dumps(to_json(study, written), indent=2))
        return
    _print_voxel_length(study, written, f"voxfab study voxel-length: {target} on {prof.name}")


def _print_voxel_length(study, written: list[Path], title: str) -> None:
    """The terminal table (the origin of each design below it), the explanation, the files written."""
    from fab.study.voxel_length import TABLE_COLUMNS, table_rows

    con, cols = Console(), [0, 1, 2, 3, 4, 7, 8]  # the terminal table; the origin goes below it
    rows = [[r[i] for i in cols] for r in table_rows(study)]
    print_table(title, [TABLE_COLUMNS[i] for i in cols], rows, con)
    rb = (study.inputs or {}).get("robust")
    for p in study.points:
        robust = f"; robust {rb['objective']} {100 * p.nested.objective:.3f} %" if rb else ""
        con.print(
            f"{p.voxel_length_mm:g} mm: {p.nested.origin}; checks {p.errors} errors, {p.warnings} warnings{robust}"
        )
    con.print(study.explanation())
    for p in written:
        con.print(f"wrote {p}")


@study_app.command("grid")
def grid_cmd(
    spec: Path = typer.Argument(..., help="The study spec (YAML): targets, voxel_lengths_mm, layers, ..."),
    store: Path = typer.Option(None, "--store", help="Results folder (default: SPEC's name + '-results')."),
    scheduler: str = typer.Option(None, "--scheduler", help="A running Dask scheduler (tcp://HOST:8786)."),
    serial: bool = typer.Option(False, "--serial", help="Run the jobs one after another in this process."),
    workers: int = typer.Option(2, "--workers", min=1, help="Worker processes of the local cluster."),
    yes: bool = typer.Option(False, "--yes", help="Run a grid of over 100,000 jobs."),
    job_timeout_s: float = typer.Option(
        None, "--job-timeout-s", help="A job designing longer is recorded as timed out (default: the spec's)."
    ),
    json_out: JsonOut = False,
) -> None:
    """Run a grid of design jobs (targets x voxel lengths x layers x fields x materials x gravity x
    seeds; robust and profile for every job) on Dask: a local cluster by default, or --scheduler. Results are stored by a key of each job's inputs: a rerun
    skips what is done, a killed study resumes. Writes summary.csv and summary.png in --store.

    Example: voxfab study grid study.yaml --store study-results
    Example: voxfab study grid study.yaml --scheduler tcp://10.0.0.5:8786
    Example: voxfab study grid study.yaml --job-timeout-s 600
    """
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from fab.study.grid import (
        axes,
        check_timeout,
        load_spec,
        run_grid,
        summary_columns,
        summary_rows,
        write_summary,
    )
    from fab.study.store import ResultStore, job_key

    if serial and scheduler is not None:
        raise BadInput("--serial and --scheduler: give one")
    grid = load_spec(spec, yes=yes)
    if job_timeout_s is not None:
        grid = dataclasses.replace(grid, job_timeout_s=check_timeout(job_timeout_s, "--job-timeout-s"))
    rs = ResultStore(store if store is not None else spec.with_name(spec.stem + "-results"))
    rs.check()
    con = Console(stderr=True)
    cols = (TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"))
    with Progress(*cols, TimeElapsedColumn(), console=con, transient=True, disable=json_out) as bar:
        task = bar.add_task("design jobs", total=None)
        run = run_grid(
            grid, rs, scheduler=scheduler, serial=serial, n_workers=workers,
            progress=lambda done, total: bar.update(task, completed=done, total=total),
        )  # fmt: skip
    written = write_summary(run, rs)
    if json_out:
        doc = {
            "spec": str(spec), "store": str(rs.root), "jobs": len(run.rows), "computed": run.computed,
            "skipped": run.skipped, "wall_s": round(run.wall_s, 3), "where": run.where,
            "results": [{"job": j, "result": r} for j, r in run.rows], "written": [str(p) for p in written],
            "timed_out": [job_key(j) for j in run.timed_out], **({"axes": ax} if (ax := axes(run)) else {}),
        }  # fmt: skip
        typer.echo(json.dumps(doc, indent=2))
        return
    out = Console()
    print_table(f"voxfab study grid: {spec}", summary_columns(run), summary_rows(run), out)
    out.print(
        f"{len(run.rows)} jobs: {run.computed} computed ({run.where}), {run.skipped} already stored; "
        f"{run.wall_s:.1f} s"
    )
    late = [(j, r) for j, r in run.rows if r.get("timed_out")]
    if late:
        names = ", ".join(
            f"{Path(j['target']).name} {j['voxel_length_mm']:g} mm seed {j['seed']} ({r['timeout_s']:g} s)"
            for j, r in late
        )
        out.print(f"{len(late)} timed out: {names}")
    for p in written:
        out.print(f"wrote {p}")


@study_app.command("pareto")
def pareto_cmd(
    target: str = typer.Argument(..., help="A paper target name or a curve file."),
    profile: str = profile_option(),
    policy: str = policy_option(),
    out: Path = typer.Option(Path("pareto-study"), "--out", "-o", help="Folder for the outputs."),
    voxel_length_mm: VoxelLength = None,
    layers: Layers = None,
    field_mT: FieldMT = None,
    seed: Seed = 0,
    generations: int = typer.Option(30, "--generations", min=0, help="NSGA-II generations."),
    population: int = typer.Option(40, "--population", min=4, help="NSGA-II population."),
    max_print_time: float = typer.Option(
        None, "--max-print-time", min=0, help="Pick the lowest-error design printing within S seconds."
    ),
    material: MaterialOpt = None,
    gravity: GravityOpt = None,
    robust: RobustOpt = None,
    robust_objective: RobustObjectiveOpt = None,
    robust_samples: RobustSamplesOpt = None,
    json_out: JsonOut = False,
) -> None:
    """Shape error against print time: NSGA-II over the levels with the estimated print time on
    --profile as the second objective; the Pareto front as a table, pareto.png and pareto.csv, and
    with --max-print-time the picked design file. The designs are for the beam --profile prints and
    its ink (as voxfab design --profile), with --material and --gravity as voxfab design takes them;
    with --robust the error objective is the robust one (the mean or worst over the samples).

    Example: voxfab study pareto quarter_circle --profile marlin-pneumatic --max-print-time 600
    """
    from fab.profiles import load_profile
    from fab.study.pareto import columns, pick, rows, run_pareto, to_json, write_outputs
    from fab.study.voxel_length import check_out_dir, study_options

    prof = load_profile(profile)
    check_out_dir(out)
    try:
        opts = study_options(prof, profile, dict(
            voxel_length_mm=voxel_length_mm, layers=layers, field_mT=field_mT, seed=seed, material=material,
            gravity=gravity, robust=robust, robust_objective=robust_objective, robust_samples=robust_samples,
        ))  # fmt: skip
        with step_progress(Console(stderr=True), disable=json_out) as bar:
            task = bar.add_task("NSGA-II generations", total=generations)
            res = run_pareto(
                target, opts, prof, policy, generations, population,
                progress=lambda g, _t: bar.update(task, completed=g),
            )  # fmt: skip
    except RequestError as exc:
        raise BadInput(str(exc)) from None
    except NotConvergedError as exc:
        raise VoxfabError(str(exc)) from None
    chosen = pick(res, max_print_time)
    written = write_outputs(res, chosen, out, prof.name)
    if json_out:
        typer.echo(json.dumps(to_json(res, chosen, written), indent=2))
        return
    con = Console()
    print_table(f"voxfab study pareto: {res.request.name} on {prof.name}", columns(res), rows(res), con)
    s, rb = res.single, res.request.robust
    what = f"robust {rb.objective} over {rb.samples} samples" if rb is not None else "RMS/L"
    con.print(f"single-objective design: {100 * s.fitness:.3f} % {what}, {s.cost:.0f} s")
    if chosen is not None:
        con.print(
            f"picked within {max_print_time:g} s: {100 * chosen.fitness:.3f} % {what}, {chosen.cost:.0f} s"
        )
    for p in written:
        con.print(f"wrote {p}")


def register(app: typer.Typer) -> None:
    """Add `voxfab study ...` to the voxfab app."""
    app.add_typer(study_app, name="study")
