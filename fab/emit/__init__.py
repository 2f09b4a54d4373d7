"""Emitters: toolpath IR -> program text, one module per dialect (docs/program-format.md).

``emit_program`` dispatches on the profile's dialect; ``write_program`` writes atomically;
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
    """Program lines (no newlines) for ``toolpath`` in ``profile.dialect.name``; BadInput if impossible."""
    from fab.emit import aerobasic, gcode

    emitters = {"gcode": gcode.emit_program, "aerobasic": aerobasic.emit_program}
    try:
        fn = emitters[profile.dialect.name]
    except KeyError:
        raise BadInput(f"profile {profile.name!r}: no emitter for dialect {profile.dialect.name!r}") from None
    return fn(toolpath, profile, design_name=design_name, estimated_time_s=estimated_time_s)


def check_profile(profile: Profile) -> None:
    """BadInput unless programs can be emitted for ``profile`` (start lines, valve kinds, distinct valves)."""
    from fab.emit import _walk, aerobasic, gcode

    specs = {"gcode": gcode.SPEC, "aerobasic": aerobasic.SPEC}
    _walk.check_emittable(profile, specs[profile.dialect.name])


def write_program(path: str | os.PathLike, lines: list[str]) -> None:
    """Write program lines to ``path`` atomically (temp file + rename), one '\\n' after each line.

    BadInput (nothing written) when the path cannot be written, e.g. its folder is a file.
    """
    try:
        write_atomic(path, "".join(f"{ln}\n" for ln in lines))
    except OSError as exc:
        raise BadInput(f"{path}: cannot write the program: {exc.strerror or exc}") from None
