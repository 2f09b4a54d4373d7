"""A strict reader of voxfab programs (both dialects) back into a toolpath.

It verifies the header, then parses every body line against docs/program-format.md and rejects
anything else (unknown command, word, number format, a valve line no tool owns, a move with a valve
open in G0 ...). Machine coordinates become plate coordinates again through the active tool's offset,
known from the valve -> tool mapping and the tool-change comments. It deliberately shares no code
with the emitters, so emit -> read round trips test both.

What the text cannot carry is inferred and documented: a Travel is a "lift" (pure +Z), "lower"
(pure -Z) or "travel"; a Dwell right after a valve opens/closes is "start_flow"/"stop_flow", else
"other"; after a tool change the new nozzle's tip is where the offsets put it (the machine does
not move); a magnetic Print's direction is the sign of its X motion (0 if it has none); the program
starts where homing leaves the machine (``motion.home_mm``; its start lines home it), as the compiler assumes, in the
plate frame of the first tool (the first tool-change comment's or valve's tool, else T0).
"""

from __future__ import annotations

import re
from collections.abc import Sequence

from fab.emit.dialect import dialect_of
from fab.emit.header import HEADER_LINES, verify_program
from fab.errors import BadInput
from fab.profiles import Profile, home_position_mm
from fab.toolpath import (
    NO_PROV,
    Comment,
    DispenseOff,
    DispenseOn,
    Dwell,
    OperatorPause,
    Print,
    Provenance,
    ToolChange,
    Toolpath,
    Travel,
)

_NUM = r"-?(?:0|[1-9][0-9]*)(?:\.[0-9]*[1-9])?"
_INT = r"(?:0|[1-9][0-9]*)"
_MOVE = re.compile(rf"(G0|G1)(?: X({_NUM}))?(?: Y({_NUM}))?(?: Z({_NUM}))? F({_NUM})")
_PROV = re.compile(
    rf"@(?: beam=({_INT}))?(?: layer=({_INT}))?(?: voxels=({_INT}-{_INT}|{_INT}(?:,{_INT})+))?(?: filament=({_INT}))?"
)
_TOOL = re.compile(rf"tool T({_INT}) -> T({_INT})")
_INK = re.compile(rf"ink T({_INT}) (magnetic|inactive)")


class _Reader:
    """Walks body lines; keeps the machine state a controller would."""

    def __init__(self, profile: Profile, source: str):
        self.p = profile
        self.source = source
        self.dialect = profile.dialect.name
        self.d = dialect_of(profile)  # its words, and how its dwell / output / display lines read
        self.m = self.d.marker
        self.move_words = self.d.move_words
        self.feed_scale = self.d.feed_scale
        self.word_says_valve = self.d.move_word_says_valve  # G0 travels, G1 prints
        self.dec = profile.dialect.decimals
        self.offsets = [tuple(float(v) for v in t.offset_mm) for t in profile.tools]
        self.valves: dict[str, tuple[int, bool]] = {}
        self.bits: dict[int, int] = {}
        for i, t in enumerate(profile.tools):
            if t.valve.kind == "mcode" and t.valve.on_command and t.valve.off_command:
                self.valves[t.valve.on_command] = (i, True)
                self.valves[t.valve.off_command] = (i, False)
            if t.valve.kind == "digital_output" and t.valve.output is not None:
                self.bits[t.valve.output] = i
        # valve line -> the sync command that must stand on the line right before it (M400)
        self.syncs: dict[str, str] = {}
        for i, t in enumerate(profile.tools):
            sync = self.d.valve_sync(profile, i)
            if sync is not None and t.valve.on_command and t.valve.off_command:
                self.syncs[t.valve.on_command] = self.syncs[t.valve.off_command] = sync
        self.sync_values = set(self.syncs.values())
        self.sync_seen: str | None = None  # the sync line just read, waiting for its valve line
        pause = profile.dialect.pause
        self.pause = tuple(pause.split("{message}")) if pause else None
        self.ops: list = []
        self.prov = NO_PROV
        self.active = 0
        self.pos: list[float] | None = None  # machine coordinates written so far
        self.plate_pos: tuple[float, float, float] | None = None
        self.start: tuple[float, float, float] | None = None
        self.need_all_axes = True
        self.first_move = True  # before it the machine stands where homing left it
        self.open: set[int] = set()
        self.inks = ["magnetic" if profile.inks[t.ink].magnetised else "inactive" for t in profile.tools]
        self.pending_ink: str | None = None
        self.lineno = 0

    def fail(self, msg: str) -> BadInput:
        return BadInput(f"{self.source}: line {self.lineno}: {msg}")

    def num(self, text: str, what: str) -> float:
        if text == "-0":
            raise self.fail(f"bad number {text!r} in {what}")
        if "." in text and len(text.split(".")[1]) > self.dec:
            raise self.fail(f"number {text!r} in {what} has more than {self.dec} decimals")
        return float(text)

    def tool_index(self, text: str) -> int:
        t = int(text)
        if t >= len(self.p.tools):
            raise self.fail(f"tool T{t} is not a tool of profile {self.p.name!r}")
        return t

    # -- line kinds ---------------------------------------------------------------------------------
    def comment(self, text: str) -> None:
        if text.startswith("@"):
            mt = _PROV.fullmatch(text)
            if not mt:
                raise self.fail(f"malformed provenance comment {text!r}")
            beam, layer, voxels, filament = mt.groups()
            vox: tuple[int, ...] = ()
            if voxels and "-" in voxels:
                a, b = (int(v) for v in voxels.split("-"))
                if b < a:
                    raise self.fail(f"voxel range {voxels!r} runs backwards")
                vox = tuple(range(a, b + 1))
            elif voxels:
                vox = tuple(int(v) for v in voxels.split(","))
            self.prov = Provenance(
                beam=None if beam is None else int(beam),
                layer=None if layer is None else int(layer),
                voxels=vox,
                filament=None if filament is None else int(filament),
            )
            return
        mt = _TOOL.fullmatch(text)
        if mt:
            a, b = self.tool_index(mt.group(1)), self.tool_index(mt.group(2))
            if a != self.active:
                raise self.fail(f"tool change from T{a}, but T{self.active} is active")
            if self.open:
                raise self.fail("tool change with a valve open")
            self.ops.append(ToolChange(a, b, self.p.tools[b].offset_mm, self.prov))
            self.active = b
            self.need_all_axes = True
            if self.pos is not None:  # the machine does not move: the new tip is offset from the old
                off = self.offsets[b]
                self.plate_pos = (self.pos[0] - off[0], self.pos[1] - off[1], self.pos[2] - off[2])
            return
        mt = _INK.fullmatch(text)
        if mt:
            t = self.tool_index(mt.group(1))
            self.inks[t] = mt.group(2)
            self.pending_ink = mt.group(2)
            return
        if text.startswith(("tool", "ink")):
            raise self.fail(f"malformed annotation {text!r}")
        self.ops.append(Comment(text, self.prov))

    def move(self, mt: re.Match) -> None:
        word = mt.group(1)
        if word not in self.move_words:
            raise self.fail(f"unknown command {word} ({self.d.title} programs move with {self.d.print_word})")
        axes = [None if g is None else self.num(g, "XYZ"[k]) for k, g in enumerate(mt.groups()[1:4])]
        feed = self.num(mt.group(5), "F")
        if feed <= 0:
            raise self.fail(f"feed F{mt.group(5)} must be positive")
        first_z_only = self.first_move and axes[0] is None and axes[1] is None and axes[2] is not None
        if self.need_all_axes and None in axes and not first_z_only:
            raise self.fail(
                "the first move must give X, Y and Z or only Z (from home), and the first after a "
                "tool change X, Y and Z"
            )
        self.first_move = False
        if all(a is None for a in axes):
            raise self.fail("move without any axis")
        machine = [axes[k] if axes[k] is not None else self.pos[k] for k in range(3)]  # type: ignore[index]
        self.need_all_axes = False
        self.pos = machine
        off = self.offsets[self.active]
        plate = (machine[0] - off[0], machine[1] - off[1], machine[2] - off[2])
        prev = self.plate_pos
        assert prev is not None
        feed_mm_s = feed / self.feed_scale
        depositing = self.active in self.open
        if self.word_says_valve and word == self.d.travel_word and depositing:
            raise self.fail(f"{word} travel with the valve of T{self.active} open")
        if self.word_says_valve and word == self.d.print_word and not depositing:
            raise self.fail(f"{word} print move with the valve of T{self.active} closed")
        if depositing:
            ink = self.inks[self.active]
            dx = plate[0] - prev[0]
            tol = 0.5 * 10.0**-self.dec
            direction = 0 if ink == "inactive" or abs(dx) <= tol else (1 if dx > 0 else -1)
            self.ops.append(Print(prev, plate, feed_mm_s, self.active, ink, direction, self.prov))  # type: ignore[arg-type]
        else:
            same_xy = plate[0] == prev[0] and plate[1] == prev[1]
            kind = (
                "lift"
                if same_xy and plate[2] > prev[2]
                else "lower"
                if same_xy and plate[2] < prev[2]
                else "travel"
            )
            self.ops.append(Travel(plate, feed_mm_s, kind, self.prov))  # type: ignore[arg-type]
        self.plate_pos = plate

    def valve(self, tool: int, on: bool) -> None:
        if on:
            if tool != self.active:
                raise self.fail(f"valve of T{tool} opened while T{self.active} is the active nozzle")
            if self.open - {tool}:
                raise self.fail(f"valve of T{tool} opened while T{sorted(self.open)[0]} is open")
            self.open.add(tool)
            self.ops.append(DispenseOn(tool, self.prov))
        else:
            self.open.discard(tool)
            self.ops.append(DispenseOff(tool, self.prov))

    def dwell(self, seconds: float) -> None:
        last = self.ops[-1] if self.ops else None
        reason = (
            "start_flow"
            if isinstance(last, DispenseOn)
            else "stop_flow"
            if isinstance(last, DispenseOff)
            else "other"
        )
        self.ops.append(Dwell(seconds, reason, self.prov))  # type: ignore[arg-type]

    def line(self, line: str) -> None:
        pending, self.pending_ink = self.pending_ink, None
        if line != line.strip() or not line:
            raise self.fail(f"blank line or stray whitespace in {line!r}")
        synced, self.sync_seen = self.sync_seen, None
        want = self.syncs.get(line)  # the sync a valve line needs before it
        if synced is not None:
            if want != synced:
                raise self.fail(
                    f"{synced} must be followed by a valve line (valve.sync_command), got {line[:60]!r}"
                )
        elif want is not None:
            raise self.fail(
                f"valve line {line!r} without {want} on the line before it (valve.sync_command: the "
                "valve would switch while earlier moves are still queued)"
            )
        elif line in self.sync_values:
            self.sync_seen = line
            return
        m = self.m
        if line == m or line.startswith(m + " "):
            self.comment(line[len(m) + 1 :])
            return
        if line.startswith(m):
            raise self.fail(f"malformed comment {line!r}")
        if line in self.valves:
            self.valve(*self.valves[line])
            return
        mt = _MOVE.fullmatch(line)
        if mt:
            self.move(mt)
            return
        seconds = self.d.read_dwell(line, self.num)
        if seconds is not None:
            self.dwell(seconds)
            return
        note = self.d.read_display_note(line)
        if note is not None and _INK.fullmatch(note):  # the ink note on the display
            if self.open:
                raise self.fail("ink change with a valve open")
            self.comment(note)
            return
        output = self.d.read_output(line)
        if output is not None:
            bit, on = output
            if bit not in self.bits:
                raise self.fail(f"digital output {bit} is no tool's valve in profile {self.p.name!r}")
            self.valve(self.bits[bit], on)
            return
        if self.pause is not None:
            pre, post = self.pause
            if line.startswith(pre) and line.endswith(post) and len(line) >= len(pre) + len(post):
                msg = line[len(pre) : len(line) - len(post)]
                if any(s in msg for s in (";", "*", '"', "//")):
                    raise self.fail(f"operator pause message {msg!r} has a forbidden character")
                if self.open:
                    raise self.fail("operator pause with a valve open")
                self.ops.append(OperatorPause(msg, pending, self.prov))  # type: ignore[arg-type]
                return
        raise self.fail(f"unknown command {line[:60]!r} for dialect {self.dialect}")


def _start_tool(body: Sequence[str], reader: _Reader) -> int:
    """The tool active at the start: from the first tool-change comment or valve opening."""
    m = reader.m
    for line in body:
        mt = _TOOL.fullmatch(line[len(m) + 1 :]) if line.startswith(m + " ") else None
        if mt:
            return min(int(mt.group(1)), len(reader.p.tools) - 1)
        if line in reader.valves and reader.valves[line][1]:
            return reader.valves[line][0]
        output = reader.d.read_output(line)
        if output is not None and output[1] and output[0] in reader.bits:
            return reader.bits[output[0]]
    return 0


def read_program(lines: Sequence[str] | str, profile: Profile, *, source: str = "program") -> Toolpath:
    """Parse a voxfab program for ``profile`` into a Toolpath (plate coordinates); BadInput on anything else."""
    header = verify_program(lines, profile, source=source)
    text_lines = lines.split("\n") if isinstance(lines, str) else [ln.rstrip("\n") for ln in lines]
    if isinstance(lines, str) and lines.endswith("\n"):
        text_lines = text_lines[:-1]
    body = text_lines[HEADER_LINES:]
    start, end = list(profile.dialect.start), list(profile.dialect.end)
    r = _Reader(profile, source)
    if body[: len(start)] != start:
        r.lineno = HEADER_LINES + 1
        raise r.fail(f"the body must begin with the profile's start lines {start}")
    if end and (len(body) < len(start) + len(end) or body[len(body) - len(end) :] != end):
        r.lineno = HEADER_LINES + len(body)
        raise r.fail(f"the body must end with the profile's end lines {end}")
    middle = body[len(start) : len(body) - len(end)]
    r.active = _start_tool(middle, r)
    start_tool = r.active
    # the start lines home the machine: before the first move it is where homing leaves it
    off = r.offsets[start_tool]
    home = home_position_mm(profile.motion)
    r.pos = list(home)
    r.plate_pos = r.start = (home[0] - off[0], home[1] - off[1], home[2] - off[2])
    for i, line in enumerate(middle):
        r.lineno = HEADER_LINES + len(start) + i + 1
        r.line(line)
    if r.sync_seen is not None:
        raise BadInput(f"{source}: line {r.lineno}: {r.sync_seen} must be followed by a valve line")
    if r.open:
        raise BadInput(f"{source}: the program ends with the valve of T{sorted(r.open)[0]} open")
    return Toolpath(
        ops=tuple(_mark_leads(r.ops, r.start)),
        profile=profile.name,
        beams=(),
        start=r.start,
        start_tool=start_tool,
        meta={"header": header, "source": source},
    )


_VALVE_OR_DWELL = (DispenseOn, DispenseOff, Dwell)


def _mark_leads(ops: list, start: tuple[float, float, float]) -> list:
    """Travels at print height that run straight into a print (lead-in) or straight on out of one
    (lead-out) are the compiler's lead moves; the text does not say so, the geometry does."""
    out = list(ops)
    before = []  # position before each op
    pos = start
    for op in out:
        before.append(pos)
        if isinstance(op, Travel):
            pos = op.to
        elif isinstance(op, Print):
            pos = op.end
    for i, op in enumerate(out):
        if not isinstance(op, Print) or op.end[0] == op.start[0]:
            continue
        d = 1.0 if op.end[0] > op.start[0] else -1.0
        j = i - 1
        while j >= 0 and isinstance(out[j], _VALVE_OR_DWELL):
            j -= 1
        if j >= 0 and isinstance(out[j], Travel) and out[j].kind == "travel":
            a, b = before[j], out[j].to
            if b == op.start and a[1] == b[1] and a[2] == b[2] and (b[0] - a[0]) * d > 0:
                out[j] = Travel(b, out[j].feed_mm_s, "lead_in", out[j].prov)
        k = i + 1
        while k < len(out) and isinstance(out[k], _VALVE_OR_DWELL):
            k += 1
        if k < len(out) and isinstance(out[k], Travel) and out[k].kind == "travel":
            a, b = before[k], out[k].to
            if a == op.end and a[1] == b[1] and a[2] == b[2] and (b[0] - a[0]) * d > 0:
                out[k] = Travel(b, out[k].feed_mm_s, "lead_out", out[k].prov)
    return out
