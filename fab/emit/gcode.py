"""G-code emitter (Marlin-like): absolute mm, F in mm/min, valves from the profile's M-code templates."""

from __future__ import annotations

from fab.emit._walk import DialectSpec, walk
from fab.emit.header import HEADER_LINES, make_header
from fab.errors import BadInput
from fab.profiles import Profile, valve_sync_command
from fab.toolpath import Toolpath


class _GcodeSpec(DialectSpec):
    def dwell(self, seconds: float, decimals: int) -> str:
        return f"G4 P{int(round(seconds * 1000.0))}"

    def valve(self, profile: Profile, tool: int, on: bool) -> str:
        v = profile.tools[tool].valve
        if v.kind != "mcode":
            raise BadInput(
                f"profile {profile.name!r}: tools[{tool}].valve.kind must be mcode for G-code, got {v.kind!r}"
            )
        line = v.on_command if on else v.off_command
        assert line is not None  # Valve validation guarantees it for kind mcode
        return line


SPEC = _GcodeSpec(name="gcode", travel_word="G0", print_word="G1", feed_scale=60.0)


def sync_lines(profile: Profile) -> dict[str, str]:
    """Valve line -> the sync command written on its own line right before it (valve.sync_command)."""
    out: dict[str, str] = {}
    for i, tool in enumerate(profile.tools):
        sync = valve_sync_command(profile, i)
        if sync is not None and tool.valve.on_command and tool.valve.off_command:
            out[tool.valve.on_command] = sync
            out[tool.valve.off_command] = sync
    return out


def emit_program(
    toolpath: Toolpath, profile: Profile, *, design_name: str, estimated_time_s: float = 0.0
) -> list[str]:
    """The G-code program (header + body lines, no newlines) for ``toolpath`` on ``profile``.

    A valve with a sync command (``M400``: Marlin's planner runs G0/G1 after their ``ok``, M42 at
    once) gets it on the line before each of its on/off lines, so the valve switches only once the
    moves before it have run. The start and end lines stay the profile's, as written.
    """
    lines = walk(toolpath, profile, SPEC, design_name=design_name, estimated_time_s=estimated_time_s)
    syncs = sync_lines(profile)
    if not syncs:
        return lines
    body = lines[HEADER_LINES:]
    head, tail = len(profile.dialect.start), len(body) - len(profile.dialect.end)
    middle: list[str] = []
    for line in body[head:tail]:
        sync = syncs.get(line)
        if sync is not None:
            middle.append(sync)
        middle.append(line)
    body = body[:head] + middle + body[tail:]
    return make_header(body, profile, design_name=design_name, estimated_time_s=estimated_time_s) + body
