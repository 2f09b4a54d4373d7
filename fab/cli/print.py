"""`voxfab print` and `voxfab resume`: print a design or program at the printer, continue a stopped job."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from fab.cli.common import json_option, policy_option
from fab.errors import EXIT_FAILED
from fab.job.session import PrintOptions, PrintSession
from fab.terminal import TerminalUI


def print_cmd(
    inputs: list[Path] = typer.Argument(
        None, help="Design file(s) (.yaml) or one program (.gcode/.pgm)."
    ),
    profile: str = typer.Option(
        None,
        "--profile",
        "-p",
        help="Printer profile name or YAML path (default: simulated; on --resume the journal's).",
    ),
    port: str = typer.Option(
        None, "--port", help="Serial device or URL (socket://host:8000). None: simulated."
    ),
    dispenser_port: str = typer.Option(None, "--dispenser-port", help="Ultimus dispenser serial port."),
    yes: bool = typer.Option(
        False, "--yes", "-y", help="Do not ask: confirm operator pauses, abort on Ctrl-C."
    ),
    resume: Path = typer.Option(None, "--resume", help="Continue the job of this journal."),
    program: Path = typer.Option(None, "--program", help="Where to write the compiled program."),
    journal: Path = typer.Option(
        None, "--journal", help="Journal path (default: PROGRAM.journal.jsonl)."
    ),
    log: Path = typer.Option(
        None, "--log", help="Log of every line sent and received (default: PROGRAM.log)."
    ),
    policy: str = policy_option(),
    force: bool = typer.Option(False, "--force", help="Print even if the checks find errors."),
    realtime: float = typer.Option(
        0.0, "--realtime", help="Simulated printer pace (1 = real time; 0 = fast)."
    ),
    faults: str = typer.Option(None, "--faults", help="Simulated faults, e.g. 'seed=1,drop_reply=0.05'."),
    as_json: bool = json_option(),
) -> None:
    """Print a design or program: preflight checks, live progress, journal, safe stop on Ctrl-C.

    Example: voxfab print design.yaml --profile simulated --yes
    Resume:  voxfab print --resume design.gcode.journal.jsonl   (profile and ports from the journal)
    Moved:   voxfab print moved/design.gcode --resume design.gcode.journal.jsonl
    """
    options = PrintOptions(port=port, dispenser_port=dispenser_port, program=program, journal_path=journal,
                           log_path=log, policy=policy, force=force, realtime=realtime, faults=faults)  # fmt: skip
    session = PrintSession(TerminalUI(yes=yes, quiet=as_json), options)
    paths = list(inputs or [])
    result = session.resume(resume, profile, inputs=paths) if resume is not None else session.run(paths, profile)
    _show_print_result(result, as_json, "print")

def resume_cmd(
    journal: Path = typer.Argument(..., help="The journal of the stopped job (PROGRAM.journal.jsonl)."),
    program: Path = typer.Argument(
        None, help="The program, if it moved since the job started (default: the journal's path)."
    ),
    profile: str = typer.Option(
        None, "--profile", "-p", help="Printer profile name or YAML path (default: the journal's)."
    ),
    port: str = typer.Option(None, "--port", help="Serial device or URL (default: the journal's)."),
    dispenser_port: str = typer.Option(None, "--dispenser-port", help="Ultimus dispenser serial port."),
    yes: bool = typer.Option(
        False, "--yes", "-y", help="Do not ask: confirm operator pauses, abort on Ctrl-C."
    ),
    log: Path = typer.Option(None, "--log", help="Log of every line sent and received."),
    realtime: float = typer.Option(
        0.0, "--realtime", help="Simulated printer pace (1 = real time; 0 = fast)."
    ),
    as_json: bool = json_option(),
) -> None:
    """Continue a stopped print from the last line the machine confirmed (same as print --resume).

    First re-establishes position, tool and valve state (lift, move over, lower, open), then goes on.

    Example: voxfab resume run/print.journal.jsonl
    Moved:   voxfab resume old/beam.gcode.journal.jsonl new/beam.gcode --port /dev/ttyUSB0
    """
    options = PrintOptions(port=port, dispenser_port=dispenser_port, log_path=log, realtime=realtime)
    session = PrintSession(TerminalUI(yes=yes, quiet=as_json), options)
    result = session.resume(journal, profile, inputs=[program] if program is not None else [])
    _show_print_result(result, as_json, "resume")


def register(app: typer.Typer) -> None:
    """Add `print` and `resume` to the voxfab app."""
    app.command("print")(print_cmd)
    app.command("resume")(resume_cmd)


def _show_print_result(result: dict, as_json: bool, title: str) -> None:
    """The result of a print as JSON or a table; exit 1 when the deposits do not decode to the design."""
    if as_json:
        typer.echo(json.dumps(result, indent=2))
    else:
        t = Table(title=title, show_header=False)
        for k, v in result.items():
            t.add_row(k, str(v))
        Console().print(t)
    if result.get("matches_design") is False:
        raise typer.Exit(EXIT_FAILED)


