"""Emitters: toolpath IR -> program text in the profile's dialect (docs/program-format.md).

``emit_program`` writes a toolpath with the dialect object of fab/emit/dialect.py; ``write_program`` writes atomically;
``fab.emit.reader.read_program`` reads a program back, strictly and independently of the emitters.
"""

from __future__ import annotations

import os

from design.fileio import write_atomic
from fab.errors import BadInput
from fab.profiles import Profile
from fab.toolpath import Toolpath


def emit_program(
    toolpath: Toolpath, profile: Profile, *, design_name: str, estimated_time_s: float = 0.0
) -> list[str]:
    """Program lines (no newlines) for ``toolpath`` in ``profile.dialect.name``; BadInput if impossible.

    A G-code valve with a sync command (``M400``: Marlin's planner runs G0/G1 after their ``ok``, M42
    at once) gets it on the line before each of its on/off lines, so the valve switches only once
    the moves before it have run. The start and end lines stay the profile's, as written.
    """
    from fab.emit.dialect import DIALECTS
    from fab.emit.writer import write_lines

    dialect = DIALECTS.get(profile.dialect.name)
    if dialect is None:
        raise BadInput(f"profile {profile.name!r}: no emitter for dialect {profile.dialect.name!r}")
    return write_lines(toolpath, profile, dialect, design_name=design_name, estimated_time_s=estimated_time_s)


def check_profile(profile: Profile) -> None:
    """BadInput unless programs can be emitted for ``profile`` (start lines, valve kinds, distinct valves)."""
    from fab.emit.dialect import DIALECTS
    from fab.emit.writer import check_emittable

    check_emittable(profile, DIALECTS[profile.dialect.name])


def write_program(path: str | os.PathLike, lines: list[str]) -> None:
    """Write program lines to ``path`` atomically (temp file + rename), one '\\n' after each line.

    BadInput (nothing written) when the path cannot be written, e.g. its folder is a file.
    """
    try:
        write_atomic(path, "".join(f"{ln}\n" for ln in lines))
    except OSError as exc:
        raise BadInput(f"{path}: cannot write the program: {exc.strerror or exc}") from None
