"""What the G-code serial host knows of the machine: position, modes, valves, from confirmed lines.

``GcodeHostView`` follows every program line Marlin acknowledged (an axis is unknown, None, until
a G28 or an absolute move names it), for ``status()`` and for the safe stop's commands: every
valve off, then a lift to the one safe Z (fab/printers/safety.py), relative when Z is unknown.
"""

from __future__ import annotations

import re

from fab.printers.safety import safe_z_mm
from fab.profiles import Profile

_MOVE_WORD = re.compile(r"([XYZ])([-+]?\d*\.?\d+)")


class GcodeHostView:
    """Position (None: not known), absolute/relative mode, open valves and tool of a Marlin job."""

    def __init__(self, profile: Profile):
        self.profile = profile
        self.position: list[float | None] = [None, None, None]
        self.absolute = True
        self.valves_open: set[int] = set()
        self.tool = 0

    def track(self, command: str) -> None:
        """Follow position and valves from confirmed lines (for status())."""
        word = command.split(" ", 1)[0].upper()
        if word in ("G0", "G1"):
            for axis, value in _MOVE_WORD.findall(command):
                i = "XYZ".index(axis)
                if self.absolute:
                    self.position[i] = float(value)
                elif self.position[i] is not None:
                    self.position[i] = self.position[i] + float(value)  # type: ignore[operator]
        elif word == "G90":
            self.absolute = True
        elif word == "G91":
            self.absolute = False
        elif word == "G28":
            m = self.profile.motion
            self.position = [m.x.min_mm, m.y.min_mm, m.z.max_mm]
        for i, tool in enumerate(self.profile.tools):
            if command == tool.valve.on_command:
                self.valves_open.add(i)
                self.tool = i
            elif command == tool.valve.off_command:
                self.valves_open.discard(i)

    def safe_commands(self) -> list[str]:
        """Every tool's valve off, the nozzle lifted (only ever upwards), M400."""
        cmds: list[str] = []
        for tool in self.profile.tools:
            v = tool.valve
            if v.kind == "mcode" and v.off_command:
                cmds.append(v.off_command)
            elif v.kind == "digital_output" and v.output is not None:
                cmds.append(f"M42 P{v.output} S0")
        proc = self.profile.process
        feed = proc.z_speed_mm_s * 60.0
        z = self.position[2]
        safe_z = safe_z_mm(self.profile)
        if z is not None and self.absolute:
            if z < safe_z:
                cmds.append(f"G0 Z{safe_z:g} F{feed:g}")
        else:
            cmds += ["G91", f"G0 Z{proc.lift_height_mm:g} F{feed:g}", "G90"]
        cmds.append("M400")
        return cmds


def valve_offs(profile: Profile) -> set[str]:
    """Every tool's valve-off command (M-code valves)."""
    return {t.valve.off_command for t in profile.tools if t.valve.off_command}
