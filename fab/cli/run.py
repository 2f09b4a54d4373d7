"""`voxfab run`: the main job in one command (design, compile, check, estimate, print)."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from fab.cli.common import (
    FieldAngle,
    FieldMT,
    Generations,
    GravityOpt,
    LayerHeightMM,
    Layers,
    MaterialOpt,
    Method,
    Population,
    Seed,
    VoxelLength,
    Voxels,
    WidthMM,
    json_option,
    policy_option,
)
from fab.errors import EXIT_FAILED
from fab.job.mainjob import run_job
from fab.terminal import TerminalUI


def register(app: typer.Typer) -> None:
    """Add `run` to the voxfab app."""
    app.command("run")(run_cmd)


def run_cmd(
    target: str = typer.Argument(
        ..., help="Paper target (quarter_circle, parabola, ...) or a curve file."
    ),
    out: Path = typer.Option(
        Path("voxfab-run"), "--out", "-o", help="Folder for everything the job makes."
    ),
    profile: str = typer.Option(
        "simulated", "--profile", "-p", help="Printer profile name or YAML path."
    ),
    port: str = typer.Option(None, "--port", help="Printer port or URL; none: the simulated printer."),
    dispenser_port: str = typer.Option(None, "--dispenser-port", help="Ultimus dispenser port(s)."),
    voxels: Voxels = None,
    voxel_length_mm: VoxelLength = None,
    layers: Layers = None,
    layer_height_mm: LayerHeightMM = None,
    width_mm: WidthMM = None,
    material: MaterialOpt = None,
    gravity: GravityOpt = None,
    field_mT: FieldMT = None,
    field_angle_deg: FieldAngle = None,
    method: Method = "auto",
    seed: Seed = 0,
    generations: Generations = None,
    population: Population = None,
    policy: str = policy_option(),
    ask: bool = typer.Option(
        False, "--ask", help="Ask at operator pauses and on Ctrl-C (default: --yes)."
    ),
    force: bool = typer.Option(False, "--force", help="Print even if the checks find errors."),
    as_json: bool = json_option(),
) -> None:
    """The main job in one command: design, compile, check, estimate and print.

    Leaves in OUT: design.yaml, shape.png, fitness.png, beam.gcode (or .pgm), toolpath.png,
    report.html, print.log and the print journal. The design is made for the profile's layer height,
    whole filaments of its filament width (--layer-height-mm and --width-mm override them) and the
    M of its magnetic ink (inks.<ink>.material or m_density_kA_m; --material must agree with it).

    Example: voxfab run quarter_circle --out run/
    Example: voxfab run dog_front --profile aerotech-a3200-dual --out legs/ --json
    Example: voxfab run quarter_circle --profile my-0.4mm-layers.yaml --out run04/
    Example: voxfab run quarter_circle --material paper-ink --gravity down --out run-g/
    """
    ui = TerminalUI(yes=not ask, quiet=as_json)
    result = run_job(
        target, out, profile_name=profile, port=port, dispenser_port=dispenser_port, ui=ui,
        design_options={
            "voxels": voxels, "voxel_length_mm": voxel_length_mm, "layers": layers, "field_mT": field_mT,
            "layer_height_mm": layer_height_mm, "width_mm": width_mm,
            "field_angle_deg": field_angle_deg, "method": method, "seed": seed,
            "generations": generations, "population": population, "material": material, "gravity": gravity,
        },
        policy=policy, force=force,
    )  # fmt: skip
    if as_json:
        typer.echo(json.dumps(result, indent=2))
        return
    _show(target, result)


def _show(target: str, result: dict) -> None:
    """The main job's result as a table; exit 1 when the deposits do not decode to the design."""
    t = Table(title=f"voxfab run {target}", show_header=False)
    for k in ("out", "design", "program", "report", "log", "levels"):
        t.add_row(k, str(result[k]))
    t.add_row("fitness (RMS / L)", f"{result['fitness']:.5f}")
    t.add_row("estimated print time", f"{result['estimated_time_s']:.1f} s")
    c, n = result["compiled"], result["naive"]
    t.add_row("filaments / lifts / ink switches", f"{c['filaments']} / {c['lifts']} / {c['ink_switches']}"
              f"   (naive {n['filaments']} / {n['lifts']} / {n['ink_switches']})")  # fmt: skip
    p = result["print"]
    t.add_row("printed", f"{p.get('status')}: decoded {p.get('decoded')} "
              f"{'matches the design' if p.get('matches_design') else 'DOES NOT MATCH'}")  # fmt: skip
    Console().print(t)
    if p.get("matches_design") is False:
        raise typer.Exit(EXIT_FAILED)
