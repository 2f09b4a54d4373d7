"""G-code emitter (Marlin-like): absolute mm, F in mm/min, valves from the profile's M-code templates."""

from __future__ import annotations

from fab.emit._walk import DialectSpec, walk
from fab.errors import BadInput
from fab.profiles import Profile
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


def emit_program(
    toolpath: Toolpath, profile: Profile, *, design_name: str, estimated_time_s: float = 0.0
) -> list[str]:
    """The G-code program (header + body lines, no newlines) for ``toolpath`` on ``profile``."""
    return walk(toolpath, profile, SPEC, design_name=design_name, estimated_time_s=estimated_time_s)
