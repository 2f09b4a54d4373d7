"""AeroBasic emitter (Aerotech A3200): G1 moves with F in mm/s (G76), DWELL seconds, valves on $DO bits."""

from __future__ import annotations

from fab.emit._walk import DialectSpec, fmt_num, walk
from fab.errors import BadInput
from fab.profiles import Profile
from fab.toolpath import Toolpath


class _AeroBasicSpec(DialectSpec):
    def dwell(self, seconds: float, decimals: int) -> str:
        return f"DWELL {fmt_num(seconds, decimals)}"

    def valve(self, profile: Profile, tool: int, on: bool) -> str:
        v = profile.tools[tool].valve
        if v.kind != "digital_output":
            raise BadInput(
                f"profile {profile.name!r}: tools[{tool}].valve.kind must be digital_output for AeroBasic, got {v.kind!r}"
            )
        return f"$DO[{v.output}].X = {1 if on else 0}"


SPEC = _AeroBasicSpec(name="aerobasic", travel_word="G1", print_word="G1", feed_scale=1.0)


def emit_program(
    toolpath: Toolpath, profile: Profile, *, design_name: str, estimated_time_s: float = 0.0
) -> list[str]:
    """The AeroBasic program (header + body lines, no newlines) for ``toolpath`` on ``profile``."""
    return walk(toolpath, profile, SPEC, design_name=design_name, estimated_time_s=estimated_time_s)
