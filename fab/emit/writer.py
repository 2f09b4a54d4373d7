"""The program writer: toolpath ops -> program lines of a dialect, one op per line.

It steps the IR replay (fab/replay.py) for the state (active tool, open valves, inks) and refuses a
toolpath the replay finds broken (valve open on a travel, a print with the valve closed, a toolpath
left with a valve open ...) with BadInput naming the op; it keeps what only the text needs (the last
written axis values, the provenance) and asks the dialect (fab/emit/dialect.py) for every word.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from fab.emit.dialect import Dialect, fmt_num
from fab.emit.header import make_header
from fab.errors import BadInput
from fab.profiles import Profile
from fab.replay import Replay, Violation
from fab.toolpath import (
    NO_PROV,
    Comment,
    DispenseOff,
    DispenseOn,
    Dwell,
    Op,
    OperatorPause,
    Print,
    Provenance,
    ToolChange,
    Toolpath,
    Travel,
)

_FORBIDDEN_IN_MESSAGE = (";", "*", '"', "//", "\n", "\r")
# which violation the writer names when an op breaks several rules (the first in this order)
_FIRST = (
    "tool_unknown",
    "print_tool_inactive",
    "print_valve_closed",
    "print_start",
    "valve_tool_inactive",
    "change_from_inactive",
    "change_valve_open",
    "change_offset",
    "pause_valve_open",
    "ink_unknown",
    "travel_valve_open",
    "dwell_negative",
    "unknown_op",
    "start_tool",
    "end_valve_open",
)
_RANK = {code: k for k, code in enumerate(_FIRST)}


def prov_line(marker: str, prov: Provenance) -> str:
    """The `@` provenance comment for ``prov``."""
    parts = []
    if prov.beam is not None:
        parts.append(f"beam={prov.beam}")
    if prov.layer is not None:
        parts.append(f"layer={prov.layer}")
    if prov.voxels:
        v = list(prov.voxels)
        if v == list(range(v[0], v[0] + len(v))):
            parts.append(f"voxels={v[0]}-{v[-1]}")
        else:
            parts.append("voxels=" + ",".join(str(i) for i in v))
    if prov.filament is not None:
        parts.append(f"filament={prov.filament}")
    return " ".join([f"{marker} @", *parts])


def check_emittable(profile: Profile, dialect: Dialect) -> None:
    """BadInput unless ``profile`` can be written in ``dialect`` (start lines, valve kinds)."""
    d = profile.dialect
    if d.name != dialect.name:
        raise BadInput(f"profile {profile.name!r}: dialect.name is {d.name!r}, not {dialect.name!r}")
    missing = [c for c in dialect.setup_words if c not in d.start]
    if missing:
        raise BadInput(
            f"profile {profile.name!r}: dialect.start must contain {', '.join(missing)} for {dialect.name}"
        )
    seen: dict[str, str] = {}
    for i, _tool in enumerate(profile.tools):
        for on in (True, False):
            line = dialect.valve(profile, i, on)
            if line in seen:
                raise BadInput(
                    f"profile {profile.name!r}: tools[{i}].valve line {line!r} is also {seen[line]}"
                )
            seen[line] = f"tools[{i}] valve {'on' if on else 'off'}"


def _floats(p) -> tuple[float, ...]:
    return tuple(float(c) for c in p)


def _where(i: int | None, op: object) -> str:
    """How messages name op ``i``."""
    return f"toolpath op {i} ({type(op).__name__})"


def _refusal(v: Violation, profile: Profile, toolpath: Toolpath) -> str:
    """The writer's message for a violation (as the emitters have always worded it)."""
    op, t = v.op, v.tool
    if v.code == "start_tool":
        return f"toolpath start_tool {toolpath.start_tool} is not a tool of {profile.name!r}"
    if v.code == "end_valve_open":
        return f"toolpath ends with the valve of T{v.other} open"
    where = _where(v.op_index, op)
    tool = getattr(op, "to_tool", getattr(op, "tool", None))
    texts = {
        "tool_unknown": lambda: (
            f"tool {tool!r} is not a tool of profile {profile.name!r} ({len(profile.tools)} tools)"
        ),
        "travel_valve_open": lambda: f"travel with the valve of T{t} open",
        "print_tool_inactive": lambda: f"print with tool T{op.tool} while T{t} is active",
        "print_valve_closed": lambda: f"print with the valve of T{op.tool} closed",
        "print_start": lambda: f"print starts at {op.start}, but the nozzle is at {_floats(v.pos)}",
        "ink_unknown": lambda: f"unknown ink {op.ink!r}",
        "valve_tool_inactive": lambda: f"opening the valve of T{op.tool} while T{t} is active",
        "dwell_negative": lambda: f"dwell seconds must be >= 0, got {op.seconds!r}",
        "change_from_inactive": lambda: f"change from T{op.from_tool}, but T{t} is active",
        "change_valve_open": lambda: f"tool change with a valve open (T{v.other})",
        "change_offset": lambda: (
            f"offset {op.offset_mm} differs from the profile's T{op.to_tool} "
            f"offset {profile.tools[op.to_tool].offset_mm}"
        ),
        "pause_valve_open": lambda: "operator pause with a valve open",
        "unknown_op": lambda: "unknown op type",
    }
    return f"{where}: {texts[v.code]()}"


class _Writer:
    """The text side of one program: body lines, last written axes, provenance."""

    def __init__(self, toolpath: Toolpath, profile: Profile, dialect: Dialect):
        self.tp, self.p, self.d = toolpath, profile, dialect
        self.c = dialect.marker
        self.dec = profile.dialect.decimals
        tol = 0.5 * 10.0**-self.dec + 1e-9
        self.replay = Replay(profile, toolpath.start_tool, toolpath.start, start_tol_mm=tol)
        self.offsets = [t.offset_mm for t in profile.tools]
        self.body: list[str] = list(profile.dialect.start)
        self.last_axes: list[str | None] = [None, None, None]
        self.started = False  # a move has been written
        self.last_prov = NO_PROV
        self.write = {
            Travel: self.travel,
            Print: self.print_,
            DispenseOn: self.valve,
            DispenseOff: self.valve,
            Dwell: self.dwell,
            ToolChange: self.tool_change,
            OperatorPause: self.pause,
            Comment: self.comment,
        }

    def refuse(self, violations: Sequence[Violation]) -> None:
        """BadInput for the first (in the writer's order) of the ``violations`` it refuses, if any."""
        if not violations:
            return
        named = [v for v in violations if v.code in _RANK]  # ink_not_tool is for the checks only
        if named:
            first = min(named, key=lambda v: _RANK[v.code])
            raise BadInput(_refusal(first, self.p, self.tp))

    def step(self, i: int, op: Op) -> None:
        """Check op ``i`` (its text first, then the replay's rules) and write its lines."""
        if op.prov != self.last_prov:
            self.body.append(prov_line(self.c, op.prov))
            self.last_prov = op.prov
        write = self.write.get(type(op))
        if write is None:
            write = next((w for t, w in self.write.items() if isinstance(op, t)), self.unknown)
        write(i, op)

    def int_tool(self, i: int, op: Op, tool: object) -> None:
        """BadInput unless ``tool`` is an int: program text names tools by integer."""
        if not isinstance(tool, int):
            raise BadInput(
                f"{_where(i, op)}: tool {tool!r} is not a tool of profile {self.p.name!r} "
                f"({len(self.p.tools)} tools)"
            )

    def move(
        self, word: str, pos: Sequence[float], to: Sequence[float], feed_mm_s: float, i: int, op: Op
    ) -> str:
        """A move line from ``pos``: only the axes whose written value changes (all after a tool change)."""
        if not (feed_mm_s > 0 and math.isfinite(feed_mm_s)):
            raise BadInput(f"{_where(i, op)}: feed_mm_s must be positive, got {feed_mm_s!r}")
        dec, off, last = self.dec, self.offsets[self.replay.tool], self.last_axes
        vals = [fmt_num(to[k] + off[k], dec) for k in range(3)]
        changed = [k for k in range(3) if vals[k] != last[k]] or [0, 1, 2]
        if not self.started and to[:2] == pos[:2]:
            changed = [2]  # the first move, a pure Z move from home: Z only, wherever XY homed
        self.started = True
        words = [word] + [f"{'XYZ'[k]}{vals[k]}" for k in changed]
        feed = fmt_num(feed_mm_s * self.d.feed_scale, dec)
        if feed == "0":
            raise BadInput(f"{_where(i, op)}: feed {feed_mm_s!r} mm/s rounds to F0 at {dec} decimals")
        words.append(f"F{feed}")
        last[:] = vals
        return " ".join(words)

    def travel(self, i: int, op: Travel) -> None:
        pos = self.replay.pos
        self.refuse(self.replay.step(i, op))
        self.body.append(self.move(self.d.travel_word, pos, op.to, op.feed_mm_s, i, op))

    def print_(self, i: int, op: Print) -> None:
        self.int_tool(i, op, op.tool)
        r = self.replay
        ink_before, pos = r.inks[r.tool], r.pos
        self.refuse(r.step(i, op))
        if op.ink != ink_before:
            self.body.append(f"{self.c} ink T{r.tool} {op.ink}")
        self.body.append(self.move(self.d.print_word, pos, op.end, op.feed_mm_s, i, op))

    def valve(self, i: int, op: DispenseOn | DispenseOff) -> None:
        self.int_tool(i, op, op.tool)
        self.refuse(self.replay.step(i, op))
        self.body.append(self.d.valve(self.p, op.tool, isinstance(op, DispenseOn)))

    def dwell(self, i: int, op: Dwell) -> None:
        self.refuse(self.replay.step(i, op))
        self.body.append(self.d.dwell(op.seconds, self.dec))

    def tool_change(self, i: int, op: ToolChange) -> None:
        self.int_tool(i, op, op.to_tool)
        self.refuse(self.replay.step(i, op))
        self.body.append(f"{self.c} tool T{op.from_tool} -> T{op.to_tool}")
        self.last_axes[:] = [None, None, None]

    def pause(self, i: int, op: OperatorPause) -> None:
        where = _where(i, op)
        template = self.p.dialect.pause
        if template is None:
            raise BadInput(f"{where}: profile {self.p.name!r} has no dialect.pause for an operator pause")
        bad = [s for s in _FORBIDDEN_IN_MESSAGE if s in op.message]
        if bad:
            raise BadInput(
                f"{where}: message {op.message!r} contains {bad[0]!r}, which the program cannot carry"
            )
        if not op.message or op.message != op.message.strip():
            raise BadInput(
                f"{where}: message {op.message!r} must be non-empty text without surrounding spaces"
            )
        tool = self.replay.tool
        self.refuse(self.replay.step(i, op))
        if op.ink is not None:
            self.body.extend(self.d.ink_note(tool, op.ink))
        line = template.replace("{message}", op.message)
        timeout_s = self.d.pause_timeout_s(line)
        if timeout_s is not None:
            raise BadInput(
                f"{where}: pause {line!r} would time out after {timeout_s:g} s on Marlin "
                "(it reads a letter P or S followed by a number in the message as a timeout) and go "
                "on without the operator; reword the message"
            )
        self.body.append(line)

    def comment(self, i: int, op: Comment) -> None:
        where = _where(i, op)
        text = op.text
        if "\n" in text or "\r" in text or text.startswith(("@", "tool ", "ink ")) or text != text.strip():
            raise BadInput(
                f"{where}: comment {text!r} cannot be written (line break, reserved start or padding)"
            )
        self.body.append(self.d.comment(text))

    def unknown(self, i: int, op: Op) -> None:
        self.refuse(self.replay.step(i, op))

    def finish(self) -> list[str]:
        """The body: start lines, the ops' lines (each valve line after its sync), end lines."""
        self.refuse(self.replay.finish())
        if self.last_prov != NO_PROV:
            self.body.append(prov_line(self.c, NO_PROV))
        syncs = self.d.sync_lines(self.p)
        if syncs:
            head = len(self.p.dialect.start)
            middle: list[str] = []
            for line in self.body[head:]:
                sync = syncs.get(line)
                if sync is not None:
                    middle.append(sync)
                middle.append(line)
            self.body[head:] = middle
        self.body.extend(self.p.dialect.end)
        return self.body


def write_lines(
    toolpath: Toolpath, profile: Profile, dialect: Dialect, *, design_name: str, estimated_time_s: float
) -> list[str]:
    """Header + start lines + one line per op (+ provenance/annotation comments) + end lines."""
    check_emittable(profile, dialect)
    if toolpath.profile != profile.name:
        raise BadInput(f"toolpath was compiled for profile {toolpath.profile!r}, not {profile.name!r}")
    w = _Writer(toolpath, profile, dialect)
    w.refuse(w.replay.violations)
    for i, op in enumerate(toolpath.ops):
        w.step(i, op)
    body = w.finish()
    return make_header(body, profile, design_name=design_name, estimated_time_s=estimated_time_s) + body
