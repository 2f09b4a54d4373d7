"""Options and render helpers shared by the command modules (defined once here; no command module
imports another): --profile, --policy, --json, --design, the job inputs, the output paths with their
checks (folder writable, not an input, suffix for the dialect), tables and progress bars."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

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


def writable_dir(path: Path, opt: str) -> None:
    """BadInput unless ``path``'s folder exists (or can be made) and is writable."""
    parent = path.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise BadInput(f"{opt} {path}: {parent} is not a folder")
    if not os.access(parent, os.W_OK):
        raise BadInput(f"{opt} {path}: folder {parent} is not writable")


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
    writable_dir(out, "-o")
    want = DIALECT_SUFFIX[dialect]
    other = {s for d, s in DIALECT_SUFFIX.items() if d != dialect}
    if out.suffix.lower() in other:
        raise BadInput(f"-o {out}: the profile writes {dialect} programs ({want}), not {out.suffix}")


def check_plot_path(plot: Path | None) -> None:
    """BadInput unless ``--plot`` is a writable .png path (or not given)."""
    if plot is None:
        return
    if plot.suffix.lower() != ".png":
        raise BadInput(f"--plot {plot}: must be a .png path")
    if plot.is_dir():
        raise BadInput(f"--plot {plot}: is a directory")
    writable_dir(plot, "--plot")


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
