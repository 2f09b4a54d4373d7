"""`voxfab simulator serve` (a virtual firmware on a pty) and `voxfab ports` (serial ports on this host)."""

from __future__ import annotations

import contextlib
import json
import math
import signal
import sys
import threading
from pathlib import Path

import typer

from fab.errors import BadInput
from fab.profiles import load_profile
from fab.virtual.faultspec import parse_faults
from fab.virtual.record import check_log_dir, write_record

KINDS = ("marlin", "a3200", "ultimus")

simulator_app = typer.Typer(
    help="Virtual firmwares on a pseudo-terminal, to rehearse a print or test a driver without hardware.\n\n"
    "Example: voxfab simulator serve --profile marlin-pneumatic --faults resend=0.02,seed=1",
    no_args_is_help=True,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _serve_marlin(profile, faults_spec, resend_without_ok: bool, time_scale: float, advanced_ok: bool):
    from fab.virtual.marlin import MarlinFaults, VirtualMarlin
    from fab.virtual.pty import PtyServer

    faults = parse_faults(MarlinFaults, faults_spec)
    fw = VirtualMarlin(
        profile,
        faults=faults,
        ok_after_resend=not resend_without_ok,
        time_scale=time_scale,
        advanced_ok=advanced_ok,
    )
    server = PtyServer(fw)
    return server, server.start(), fw


def _serve_other(kind: str, profile, faults_spec, transport: str, tcp_port: int, time_scale: float):
    if kind == "a3200":
        import inspect

        from fab.virtual import a3200

        faults = parse_faults(a3200.A3200Faults, faults_spec)
        extra = (
            {"time_scale": time_scale} if "time_scale" in inspect.signature(a3200.serve).parameters else {}
        )
        return a3200.serve(profile, transport=transport, port=tcp_port, faults=faults, **extra)
    from fab.virtual import ultimus

    faults = parse_faults(ultimus.UltimusFaults, faults_spec)
    return ultimus.serve(transport=transport, port=tcp_port, faults=faults)


def _kind(value: str | None) -> str | None:
    """--kind: one of KINDS (None: from the profile's dialect)."""
    if value is not None and value not in KINDS:
        raise BadInput(f"--kind: {value!r} is not one of {', '.join(KINDS)}")
    return value


def _transport(value: str) -> str:
    if value not in ("pty", "tcp"):
        raise BadInput(f"--transport: {value!r} is not pty or tcp")
    return value


def _time_scale(value: float) -> float:
    if not (math.isfinite(value) and value >= 0):
        raise BadInput(f"--time-scale: must be >= 0 and finite, got {value:g}")
    return value


def _resolve_kind(prof, kind: str | None, transport: str) -> str:
    """The virtual firmware for ``prof``: --kind, or the one its dialect runs; BadInput on a mismatch."""
    from fab.emit.dialect import DIALECTS, dialect_of

    if kind is None:
        kind = dialect_of(prof).firmware
    wants = next((d.name for d in DIALECTS.values() if d.firmware == kind), None)
    if wants is not None and dialect_of(prof).firmware != kind:
        raise BadInput(
            f"--kind {kind}: profile {prof.name!r} is written in the {prof.dialect.name} dialect; "
            f"the virtual {kind} runs {wants} programs"
        )
    if kind == "marlin" and transport != "pty":
        raise BadInput("--transport: the virtual Marlin is served on a pty only")
    return kind


@simulator_app.command("serve")
def serve(
    profile: str = typer.Option(..., "--profile", "-p", help="Printer profile (shipped name or YAML path)."),
    kind: str = typer.Option(
        None, "--kind", callback=_kind, help="marlin | a3200 | ultimus (default: from the profile's dialect)."
    ),
    faults: str = typer.Option(
        None,
        "--faults",
        help="Fault injection, key=value list, e.g. 'resend=0.02,checksum=0.02,drop_ok=0.01,seed=3' "
        "(marlin: resend checksum lose drop_ok garble reset_at_line silent seed).",
    ),
    resend_without_ok: bool = typer.Option(
        False, "--resend-without-ok", help="Marlin: answer Resend: without ok (as Marlin 2.0.9+ does)."
    ),
    advanced_ok: bool = typer.Option(
        False, "--advanced-ok", help="Marlin: ADVANCED_OK replies (ok N<line> P<planner> B<queue>)."
    ),
    time_scale: float = typer.Option(
        0.0,
        "--time-scale",
        callback=_time_scale,
        help="marlin/a3200: real seconds per machine second (0 = instant, 1 = real time).",
    ),
    transport: str = typer.Option(
        "pty", "--transport", callback=_transport, help="a3200/ultimus: pty or tcp."
    ),
    tcp_port: int = typer.Option(0, "--tcp-port", help="a3200/ultimus with --transport tcp (0 = any)."),
    log: Path = typer.Option(
        None, "--log", help="Folder for what the firmware did, written at exit: lines, deposits with ink, "
        "the final machine state (state.json, state.txt).",
    ),
    json_out: bool = typer.Option(False, "--json", help="Print the address as JSON."),
) -> None:
    """Serve a virtual firmware and print its device path (first line of stdout) until Ctrl-C.

    Example: voxfab simulator serve --profile simulated --kind marlin --faults resend=0.05,seed=1

    Rehearse a print on it from another terminal, then read rehearsal/state.txt:
    voxfab simulator serve --profile marlin-pneumatic --log rehearsal
    voxfab print design.yaml --profile marlin-pneumatic --port /dev/pts/N
    """
    prof = load_profile(profile)
    kind = _resolve_kind(prof, kind, transport)
    if log is not None:
        check_log_dir(log)
    if kind == "marlin":
        server, address, fw = _serve_marlin(prof, faults, resend_without_ok, time_scale, advanced_ok)
    else:
        server, address, fw = _serve_other(kind, prof, faults, transport, tcp_port, time_scale)
    stop = threading.Event()  # before the address goes out: a SIGTERM right after it still writes the record
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
    if json_out:
        typer.echo(json.dumps({"address": address, "kind": kind, "profile": prof.name}))
    else:
        typer.echo(address)
    sys.stdout.flush()
    typer.echo(f"virtual {kind} for profile {prof.name!r} on {address}; Ctrl-C to stop", err=True)
    _serve_until_stopped(server, stop)
    if log is not None:
        with _signals_held():  # a second Ctrl-C must not cut the record short
            write_record(log, fw, kind, prof)
        typer.echo(f"record written to {log}/ (state.txt, state.json, lines.txt, deposits.csv)", err=True)
    typer.echo("stopped", err=True)


@contextlib.contextmanager
def _signals_held():
    """Ctrl-C and SIGTERM ignored meanwhile (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _serve_until_stopped(server, stop: threading.Event) -> None:
    """Serve until Ctrl-C or ``stop`` (SIGTERM); the server is closed (its thread stopped) on the way out."""
    try:
        while not stop.wait(0.2):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        server.close()


def list_ports() -> list[dict]:
    """Serial ports pyserial finds on this host (device, description, hardware id)."""
    from serial.tools import list_ports as lp

    return [
        {"device": p.device, "description": p.description, "hwid": p.hwid}
        for p in sorted(lp.comports(), key=lambda p: p.device)
    ]


def ports(json_out: bool = typer.Option(False, "--json", help="Print JSON instead of a table.")) -> None:
    """List the serial ports on this host (for connection.port in a profile).

    Example: voxfab ports --json
    """
    rows = list_ports()
    if json_out:
        typer.echo(json.dumps(rows, indent=2))
        return
    if not rows:
        typer.echo("no serial ports found (a virtual one: voxfab simulator serve --profile simulated)")
        return
    from rich.console import Console
    from rich.table import Table

    table = Table("device", "description", "hardware id")
    for r in rows:
        table.add_row(r["device"], r["description"], r["hwid"])
    Console().print(table)


def register(app: typer.Typer) -> None:
    """Add `simulator serve` and `ports` to the voxfab app."""
    app.add_typer(simulator_app, name="simulator")
    app.command("ports")(ports)
