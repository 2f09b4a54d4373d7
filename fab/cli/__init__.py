"""The `voxfab` operator CLI (typer): one module per command group, each registering itself here.

Command modules parse, call the library (design/, fab/job/) and render; none imports another."""

from __future__ import annotations

import sys

import typer

from design.validate import SchemaError
from fab import __version__
from fab.errors import EXIT_BAD_INPUT, EXIT_INTERRUPTED, EXIT_PRINTER, VoxfabError

app = typer.Typer(
    name="voxfab",
    help="Inverse design and DIW printing of voxel-encoded hard-magnetic soft beams.\n\n"
    "Main job: voxfab run quarter_circle --out run/  (design, compile, check, estimate, print on the "
    "simulated printer).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"voxfab {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version."
    ),
) -> None:
    """voxfab: design -> compile -> check -> estimate -> print."""


def _register_all() -> None:
    from fab.cli import calibrate, check, compile, design, print, profiles, run, simulate, simulator, study

    for mod in (design, compile, profiles, check, simulator, print, run, simulate, study, calibrate):
        mod.register(app)


_register_all()


def fail(message: str, code: int) -> None:
    """Print one line to stderr and exit with ``code``."""
    typer.echo(f"voxfab: error: {message}", err=True)
    raise SystemExit(code)


try:  # typer >= 0.20 vendors click as typer._click; older typer uses click itself
    from typer._click import exceptions as _click_exc
except ImportError:  # pragma: no cover - depends on the installed typer
    from click import exceptions as _click_exc
# click < 8.2 prints the help itself and exits 0 instead of raising this
_NoArgsIsHelp = getattr(_click_exc, "NoArgsIsHelpError", ())


def _usage_line(exc: Exception) -> str:
    """One line for a command-line usage error (unknown option, missing argument, bad value)."""
    msg = " ".join(exc.format_message().split())
    ctx = getattr(exc, "ctx", None)
    return f"{msg} (see: {ctx.command_path} --help)" if ctx is not None else msg


def _os_error(exc: OSError) -> int:
    """One line for an unwrapped OSError: a serial-port error is printer I/O (3), a file error bad input (2)."""
    try:
        from serial import SerialException
    except ImportError:  # pragma: no cover - pyserial is a dependency
        SerialException = ()  # noqa: N806
    where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
    typer.echo(f"voxfab: error: {where}{exc.strerror or exc}", err=True)
    return EXIT_PRINTER if isinstance(exc, SerialException) else EXIT_BAD_INPUT


def main(argv: list[str] | None = None) -> int:
    """Console entry point: runs the app, turning known errors into one line and an exit code."""
    try:
        rv = app(args=argv, standalone_mode=False, prog_name="voxfab")
        return rv if isinstance(rv, int) else 0
    except _NoArgsIsHelp as exc:  # `voxfab` or a group alone: its help, as click does
        exc.show()
        return exc.exit_code
    except _click_exc.ClickException as exc:  # usage errors: one line, not click's box
        typer.echo(f"voxfab: error: {_usage_line(exc)}", err=True)
        return exc.exit_code
    except typer.Abort:  # EOF at a prompt
        typer.echo("voxfab: error: aborted (no answer at a prompt)", err=True)
        return 1
    except SystemExit as exc:
        return int(exc.code or 0) if not isinstance(exc.code, str) else 1
    except VoxfabError as exc:
        typer.echo(f"voxfab: error: {exc}", err=True)
        return exc.exit_code
    except SchemaError as exc:
        typer.echo(f"voxfab: error: {exc}", err=True)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        typer.echo("voxfab: interrupted", err=True)
        return EXIT_INTERRUPTED
    except OSError as exc:  # last resort: a file or port error a command did not wrap, as one line
        return _os_error(exc)
    return 0


def run() -> None:
    sys.exit(main())


if __name__ == "__main__":
    run()
