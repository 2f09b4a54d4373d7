"""One replay of the toolpath IR: the state a machine would be in op by op, and the rules it breaks.

A :class:`Replay` is a small state machine (active tool, nozzle position in the plate frame, open
valves, the ink each tool carries) stepped once per op, FullControl-style. Each step first checks
the op against the state before it and returns the :class:`Violation` s it finds, then applies the
op. The checks (fab/checks.py) turn violations into findings and go on; the emitter (fab/emit/)
refuses the toolpath at the first one; each words them as it always has. Both read the same state.

Rules (codes):
- ``start_tool``: the toolpath starts with a tool the profile does not have (the replay uses T0);
- ``tool_unknown``: an op names a tool the profile does not have;
- ``travel_valve_open``: a travel with a valve open (it would deposit off-path);
- ``print_tool_inactive`` / ``print_valve_closed``: a print from a tool that is not active, or with
  its valve closed; ``print_start``: a print that does not start where the nozzle is;
- ``ink_unknown``: an ink that is neither magnetic nor inactive; ``ink_not_tool``: a print marked with
  the ink its tool does not carry on a machine without a manual syringe swap;
- ``valve_tool_inactive``: a valve opened on a tool that is not active;
- ``change_valve_open`` / ``change_from_inactive`` / ``change_offset``: a tool change with a valve open,
  from a tool that is not active, or carrying an offset other than the profile's;
- ``pause_valve_open``: an operator pause with a valve open; ``dwell_negative``: a dwell of < 0 s;
- ``unknown_op``: not an op type of fab/toolpath.py; ``end_valve_open``: a valve still open at the end.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from fab.profiles import Profile
from fab.toolpath import (
    Comment,
    DispenseOff,
    DispenseOn,
    Dwell,
    Op,
    OperatorPause,
    Print,
    ToolChange,
    Travel,
    Vec3,
)

INKS = ("magnetic", "inactive")
OFFSET_TOL_MM = 1e-6  # a tool change's offset may differ from the profile's by this much
_NONE: tuple = ()


@dataclass(frozen=True)
class Violation:
    """One broken rule: its code, the op (index) and the state it was judged against."""

    code: str
    op_index: int | None
    op: Op | None
    tool: int  # the active tool before the op
    pos: Vec3  # the nozzle before the op (plate frame of the active tool; as the op gave it)
    other: int | None = None  # the tool whose valve is open (travel, tool change, end)
    want: Vec3 | None = None  # the profile's offset of a tool change's target tool


def ink_name(profile: Profile, tool: int) -> str:
    """The toolpath ink name ('magnetic'/'inactive') a tool carries according to the profile."""
    return "magnetic" if profile.inks[profile.tools[tool].ink].magnetised else "inactive"


def _known(tool: object, n: int) -> bool:
    if type(tool) is int:  # the common case, fast
        return 0 <= tool < n
    try:
        return 0 <= tool < n  # type: ignore[operator]
    except TypeError:
        return False


class Replay:
    """The IR's state machine; ``step`` each op in order, then ``finish``.

    ``start_tol_mm``: how far a print may start from the nozzle (the emitter allows half its last
    decimal, the checks 1e-4 mm). ``violations`` holds the ones found before the first op.
    ``record_moves``: keep ``moves``, one (op index, start, end, active tool, is a print) per travel or
    print, start and end in the plate frame of that tool.
    """

    def __init__(
        self,
        profile: Profile,
        start_tool: int,
        start: Vec3,
        *,
        start_tol_mm: float,
        record_moves: bool = False,
    ):
        self.profile = profile
        self.ntools = len(profile.tools)
        self.offsets: list[Vec3] = [tuple(float(c) for c in t.offset_mm) for t in profile.tools]  # type: ignore[misc]
        self.start_tol_mm = start_tol_mm
        self.pos: Vec3 = tuple(float(c) for c in start)  # type: ignore[assignment]
        self.tool = start_tool
        self.violations: list[Violation] = []
        if not 0 <= start_tool < self.ntools:
            self.violations.append(Violation("start_tool", None, None, start_tool, self.pos))
            self.tool = 0
        self.open_valves: set[int] = set()
        self.moves: list[tuple[int, Vec3, Vec3, int, bool]] | None = [] if record_moves else None
        self.inks = [ink_name(profile, i) for i in range(self.ntools)]
        self._magnetised = [profile.inks[t.ink].magnetised for t in profile.tools]
        self._manual_swap = profile.manual_swap
        self.steps: dict[type, Callable[[int, Op], tuple]] = {
            Travel: self._travel,
            Print: self._print,
            DispenseOn: self._dispense_on,
            DispenseOff: self._dispense_off,
            Dwell: self._dwell,
            ToolChange: self._tool_change,
            OperatorPause: self._pause,
            Comment: self._comment,
        }

    def step(self, i: int, op: Op) -> tuple[Violation, ...]:
        """Judge op ``i`` against the current state, apply it; the violations (usually none)."""
        fn = self.steps.get(type(op))  # op type -> its step (callers may dispatch themselves)
        if fn is None:
            fn = next((f for t, f in self.steps.items() if isinstance(op, t)), self._unknown)
        return fn(i, op)

    def finish(self) -> tuple[Violation, ...]:
        """The violations of the end state (a valve left open)."""
        if self.open_valves:
            return (self._v("end_valve_open", None, None, other=self._first_open()),)
        return _NONE

    # -- helpers ---------------------------------------------------------------------------------
    def _v(self, code: str, i: int | None, op: Op | None, **kw) -> Violation:
        return Violation(code, i, op, self.tool, self.pos, **kw)

    def _first_open(self) -> int:
        return sorted(self.open_valves)[0]

    # -- one method per op type -----------------------------------------------------------------
    def _travel(self, i: int, op: Travel) -> tuple:
        out = (self._v("travel_valve_open", i, op, other=self._first_open()),) if self.open_valves else _NONE
        to = op.to
        if self.moves is not None:
            self.moves.append((i, self.pos, to, self.tool, False))
        self.pos = to if type(to) is tuple else tuple(to)
        return out

    def _print(self, i: int, op: Print) -> tuple:
        tool, t, s, p, ink = self.tool, op.tool, op.start, self.pos, op.ink
        off = max(abs(s[0] - p[0]), abs(s[1] - p[1]), abs(s[2] - p[2])) > self.start_tol_mm
        out = _NONE
        if off or t != tool or tool not in self.open_valves or ink not in INKS or not self._ink_fits(t, ink):
            known = _known(t, self.ntools)
            inactive = t != tool
            closed = not inactive and tool not in self.open_valves
            wrong_ink = known and not self._ink_fits(t, ink)
            out = self._print_violations(i, op, known, off, inactive, closed, wrong_ink)
        self.inks[tool] = ink
        end = op.end
        if self.moves is not None:
            self.moves.append((i, p, end, tool, True))
        self.pos = end if type(end) is tuple else tuple(end)
        return out

    def _ink_fits(self, t: int, ink: str) -> bool:
        """Whether a print of ``ink`` suits tool ``t`` (any ink does on a manual-swap machine)."""
        return self._manual_swap or (ink == "magnetic") == self._magnetised[t]

    def _print_violations(self, i, op, known, off, inactive, closed, wrong_ink) -> tuple:
        flags = (
            ("tool_unknown", not known),
            ("print_start", off),
            ("print_tool_inactive", inactive),
            ("print_valve_closed", closed),
            ("ink_not_tool", wrong_ink),
            ("ink_unknown", op.ink not in INKS),
        )
        return tuple(self._v(code, i, op) for code, bad in flags if bad)

    def _dispense_on(self, i: int, op: DispenseOn) -> tuple:
        t = op.tool
        known = _known(t, self.ntools)
        self.open_valves.add(t)
        if known and t == self.tool:
            return _NONE
        out = (("tool_unknown", not known), ("valve_tool_inactive", t != self.tool))
        return tuple(self._v(code, i, op) for code, bad in out if bad)

    def _dispense_off(self, i: int, op: DispenseOff) -> tuple:
        self.open_valves.discard(op.tool)
        return _NONE if _known(op.tool, self.ntools) else (self._v("tool_unknown", i, op),)

    def _dwell(self, i: int, op: Dwell) -> tuple:
        if not (op.seconds >= 0 and math.isfinite(op.seconds)):
            return (self._v("dwell_negative", i, op),)
        return _NONE

    def _tool_change(self, i: int, op: ToolChange) -> tuple:
        out = []
        if self.open_valves:
            out.append(self._v("change_valve_open", i, op, other=self._first_open()))
        if op.from_tool != self.tool:
            out.append(self._v("change_from_inactive", i, op))
        if not _known(op.to_tool, self.ntools):
            out.append(self._v("tool_unknown", i, op))
            return tuple(out)  # the state stays: there is no such tool to change to
        want = self.offsets[op.to_tool]
        if max(abs(a - b) for a, b in zip(op.offset_mm, want)) > OFFSET_TOL_MM:
            out.append(self._v("change_offset", i, op, want=want))
        # the machine does not move: the new nozzle's tip is where the offsets put it
        old = self.offsets[self.tool]
        self.pos = tuple(self.pos[k] + old[k] - want[k] for k in range(3))  # type: ignore[assignment]
        self.tool = op.to_tool
        return tuple(out) if out else _NONE

    def _pause(self, i: int, op: OperatorPause) -> tuple:
        out = []
        if self.open_valves:
            out.append(self._v("pause_valve_open", i, op))
        if op.ink is not None:
            if op.ink not in INKS:
                out.append(self._v("ink_unknown", i, op))
            self.inks[self.tool] = op.ink
        return tuple(out) if out else _NONE

    def _comment(self, i: int, op: Comment) -> tuple:
        return _NONE

    def _unknown(self, i: int, op: Op) -> tuple:
        return (self._v("unknown_op", i, op),)
