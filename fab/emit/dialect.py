"""One object per program dialect: everything voxfab knows about writing and reading it.

A :class:`Dialect` owns the words (moves, units/absolute setup), the number format, the valve,
dwell, pause, ink-note and sync lines, the synchronising words of its firmware, the program suffix,
the virtual firmware that serves it and the resume preamble. The emitters, the reader, the machine
model and resume ask it (``dialect_of(profile)``) instead of branching on the dialect's name; a new
dialect is one more subclass and one more entry in ``DIALECTS`` (docs/program-format.md).

The reading helpers (``read_dwell``, ``read_output``, ``read_display_note``) are regexes written
apart from the formatting methods, so emit -> read round trips still test one against the other.
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

from fab.emit.marlin_args import pause_timeout_s as _marlin_pause_timeout_s
from fab.errors import BadInput
from fab.profiles import Profile, valve_sync_command

_INT = r"(?:0|[1-9][0-9]*)"
_NUM = r"-?(?:0|[1-9][0-9]*)(?:\.[0-9]*[1-9])?"
_G4 = re.compile(rf"G4 P({_INT})")
_DWELL = re.compile(rf"DWELL ({_NUM})")
_DO = re.compile(rf"\$DO\[({_INT})\]\.X = ([01])")


@functools.lru_cache(maxsize=1 << 16)  # coordinates repeat a lot (rows, layer heights, feeds)
def fmt_num(value: float, decimals: int) -> str:
    """A number as the program format writes it: fixed decimals, trailing zeros trimmed, never -0."""
    if not math.isfinite(value):
        raise BadInput(f"cannot write non-finite number {value!r}")
    s = f"{value:.{decimals}f}"
    if "." in s:
        s = s.rstrip("0").rstrip(".")
    return "0" if s == "-0" else s


class ResumeState(Protocol):
    """What resume knows of the machine just before the line it resumes at (machine coordinates)."""

    position_mm: tuple[float, float, float]
    tool: int
    open_valves: tuple[int, ...]
    tool_inks: tuple[str, ...]


@dataclass(frozen=True)
class Dialect:
    """A program dialect: its words and lines; subclasses write the lines that differ."""

    name: str  # the profile's dialect.name
    title: str  # how messages name it
    marker: str  # comment marker
    travel_word: str  # G0 in G-code, G1 in AeroBasic
    print_word: str
    feed_scale: float  # mm/s -> program feed unit
    setup_words: tuple[str, ...]  # words dialect.start must hold (units, absolute, feed time base)
    valve_kind: str  # the profile valve kind this dialect switches (tools[i].valve.kind)
    suffix: str  # program file suffix
    firmware: str  # the virtual firmware that runs it (fab/virtual, `voxfab simulator serve --kind`)
    sync_words: frozenset[str]  # commands whose ok comes only once every earlier move has run
    homes_before_moving: bool  # the firmware refuses a move before homing (Marlin G28)
    axes_enabled_at_power_on: bool  # False: an axis moves only after ENABLE (A3200)
    blends_moves: bool  # moves blend at junctions unless told otherwise (A3200: VELOCITY ON)
    note_ink_on_display: bool  # an ink note before a pause also goes on the display (M117)

    @property
    def move_words(self) -> frozenset[str]:
        """The words a move line starts with."""
        return frozenset((self.travel_word, self.print_word))

    @property
    def move_word_says_valve(self) -> bool:
        """Whether the move word tells travel (valves closed) from print (a valve open)."""
        return self.travel_word != self.print_word

    # -- numbers and plain lines -----------------------------------------------------------------
    def fmt_num(self, value: float, decimals: int) -> str:
        """A number in this dialect's format (:func:`fmt_num`)."""
        return fmt_num(value, decimals)

    def comment(self, text: str) -> str:
        """A comment line (the bare marker for empty text)."""
        return f"{self.marker} {text}" if text else self.marker

    def dwell(self, seconds: float, decimals: int) -> str:
        raise NotImplementedError

    def valve(self, profile: Profile, tool: int, on: bool) -> str:
        """The line that opens/closes ``tool``'s valve; BadInput for a valve of another kind."""
        v = profile.tools[tool].valve
        if v.kind != self.valve_kind:
            raise BadInput(
                f"profile {profile.name!r}: tools[{tool}].valve.kind must be {self.valve_kind} for "
                f"{self.title}, got {v.kind!r}"
            )
        return self._valve_line(v, on)

    def _valve_line(self, valve, on: bool) -> str:
        raise NotImplementedError

    def valve_sync(self, profile: Profile, tool: int) -> str | None:
        """The sync line written right before each of ``tool``'s valve lines, or None."""
        return None

    def sync_lines(self, profile: Profile) -> dict[str, str]:
        """Valve line -> the sync command on the line right before it (empty: none needed)."""
        return {}

    def ink_note(self, tool: int, ink: str) -> list[str]:
        """The ink note before an operator pause: ``ink T<t> <ink>`` (and its display line)."""
        return [self.comment(f"ink T{tool} {ink}")]

    def pause_timeout_s(self, line: str) -> float | None:
        """Seconds after which the firmware ends the pause ``line`` by itself; None: it waits."""
        return None

    def output_line(self, bit: int, on: bool) -> str:
        """The line that sets digital output ``bit`` (a digital_output valve) as the machine reads it."""
        raise NotImplementedError

    def normalise(self, text: str) -> str:
        """A command as the firmware compares it (spaces collapsed)."""
        return " ".join(text.split())

    def limit_fault(self, axis: str, beyond_max: bool, value: str, travel: str) -> str:
        """The firmware's text for a move outside the travel (number texts given)."""
        raise NotImplementedError

    # -- reading -------------------------------------------------------------------------------
    def read_dwell(self, line: str, number: Callable[[str, str], float]) -> float | None:
        """Seconds of a dwell line (``number`` parses a number word strictly), or None."""
        return None

    def read_output(self, line: str) -> tuple[int, bool] | None:
        """(bit, on) of a digital-output line, or None."""
        return None

    def read_display_note(self, line: str) -> str | None:
        """The text of a display message line, or None."""
        return None

    # -- the resume preamble -------------------------------------------------------------------
    def resume_preamble(self, profile: Profile, state: ResumeState) -> list[str]:
        """Lines that bring a freshly started machine to ``state``: lift, move over, lower, open."""
        dec = profile.dialect.decimals
        num = self.fmt_num
        zoff = max(0.0, max(t.offset_mm[2] for t in profile.tools))
        safe_z = min(profile.motion.z.max_mm, profile.process.safe_z_mm + zoff)
        x, y, z = state.position_mm
        travel = profile.process.travel_speed_mm_s * self.feed_scale
        zfeed = profile.process.z_speed_mm_s * self.feed_scale
        go = self.travel_word
        out = [self.comment("voxfab resume: re-establish position, tool and valves")]
        # every valve closed first: a machine left with a valve open (host killed mid-filament) would
        # otherwise deposit while the start lines home it
        out += [self.valve(profile, t, False) for t in range(len(profile.tools))]
        out += list(profile.dialect.start)
        out.append(f"{go} Z{num(safe_z, dec)} F{num(zfeed, dec)}")
        if state.tool != 0:  # as the program body changes tools: the offsets are in its coordinates
            out.append(self.comment(f"tool T0 -> T{state.tool}"))
        # every tool's ink as the program body says it before a swap (Marlin drops comments: its
        # display line is what the firmware, and the operator at the printer, see); a restarted
        # firmware knows only the profile's inks, so each is restated, not only those that differ
        for t, ink in enumerate(state.tool_inks):
            out += self.ink_note(t, ink)
        out.append(f"{go} X{num(x, dec)} Y{num(y, dec)} F{num(travel, dec)}")
        out.append(f"{go} Z{num(z, dec)} F{num(zfeed, dec)}")
        out += self._reopen(profile, state.open_valves)
        syncs = {self.valve_sync(profile, t) for t in range(len(profile.tools))} - {None}
        if syncs and out[-1].startswith(go + " "):
            # the program may go on with a valve line whose sync (before the resume point) already ran:
            # the moves above must have run before it switches (Marlin's planner)
            out.append(sorted(syncs)[0])  # type: ignore[type-var]
        return out

    def _reopen(self, profile: Profile, open_valves: Sequence[int]) -> list[str]:
        """Reopen the valves that were open, each after its sync, then the start dwell."""
        out = []
        for t in open_valves:
            sync = self.valve_sync(profile, t)
            if sync is not None:  # the lowering must have run before the valve opens (Marlin's planner)
                out.append(sync)
            out.append(self.valve(profile, t, True))
        if open_valves and profile.process.start_dwell_s > 0:
            out.append(self.dwell(profile.process.start_dwell_s, profile.dialect.decimals))
        return out


def _fmt_limit(v: float) -> str:
    return f"{v:.6f}".rstrip("0").rstrip(".") if v != int(v) else str(int(v))


@dataclass(frozen=True)
class GcodeDialect(Dialect):
    """Marlin-like G-code: G0/G1 with F in mm/min, G4 P<ms>, M-code valves, M400 before valve lines."""

    def dwell(self, seconds: float, decimals: int) -> str:
        return f"G4 P{int(round(seconds * 1000.0))}"

    def _valve_line(self, valve, on: bool) -> str:
        line = valve.on_command if on else valve.off_command
        assert line is not None  # Valve validation guarantees it for kind mcode
        return line

    def valve_sync(self, profile: Profile, tool: int) -> str | None:
        return valve_sync_command(profile, tool)

    def sync_lines(self, profile: Profile) -> dict[str, str]:
        out: dict[str, str] = {}
        for i, tool in enumerate(profile.tools):
            sync = valve_sync_command(profile, i)
            if sync is not None and tool.valve.on_command and tool.valve.off_command:
                out[tool.valve.on_command] = sync
                out[tool.valve.off_command] = sync
        return out

    def ink_note(self, tool: int, ink: str) -> list[str]:
        # firmware drops comments: say it on the display, where a virtual firmware also learns it
        return [*super().ink_note(tool, ink), f"M117 ink T{tool} {ink}"]

    def pause_timeout_s(self, line: str) -> float | None:
        return _marlin_pause_timeout_s(line)

    def output_line(self, bit: int, on: bool) -> str:
        return f"M42 P{bit} S{255 if on else 0}"

    def normalise(self, text: str) -> str:
        """Marlin's view of a command: code without leading zeros, words upper-cased."""
        words = text.split()
        head = words[0].upper()
        if len(head) > 1 and head[0] in "GM" and head[1:].isdigit():
            head = f"{head[0]}{int(head[1:])}"
        return " ".join([head, *(w.upper() for w in words[1:])])

    def limit_fault(self, axis: str, beyond_max: bool, value: str, travel: str) -> str:
        return f"Move outside travel: {axis}{value} (limits {travel})"

    def read_dwell(self, line: str, number: Callable[[str, str], float]) -> float | None:
        mt = _G4.fullmatch(line)
        return int(mt.group(1)) / 1000.0 if mt else None

    def read_display_note(self, line: str) -> str | None:
        return line[5:] if line.startswith("M117 ") else None


@dataclass(frozen=True)
class AeroBasicDialect(Dialect):
    """Aerotech A3200 AeroBasic: G1 moves with F in mm/s (G76), DWELL seconds, valves on $DO bits."""

    def dwell(self, seconds: float, decimals: int) -> str:
        return f"DWELL {fmt_num(seconds, decimals)}"

    def _valve_line(self, valve, on: bool) -> str:
        return self.output_line(valve.output, on)

    def output_line(self, bit: int, on: bool) -> str:
        return f"$DO[{bit}].X = {1 if on else 0}"

    def limit_fault(self, axis: str, beyond_max: bool, value: str, travel: str) -> str:
        side = "CW" if beyond_max else "CCW"
        return f"{axis} axis: {side} software limit fault (target {value} mm, travel {travel})"

    def read_dwell(self, line: str, number: Callable[[str, str], float]) -> float | None:
        mt = _DWELL.fullmatch(line)
        return number(mt.group(1), "DWELL") if mt else None

    def read_output(self, line: str) -> tuple[int, bool] | None:
        mt = _DO.fullmatch(line)
        return (int(mt.group(1)), mt.group(2) == "1") if mt else None


# Marlin's synchronising commands: their ok comes once the moves before them have run
# (G4, G28, M0/M1, M400, M18/M84 without S); fab/printers/gcode_serial.py adds the profile's
# valve.sync_command.
MARLIN_SYNC_WORDS = frozenset({"G4", "G28", "M0", "M1", "M400", "M18", "M84"})

GCODE = GcodeDialect(
    name="gcode",
    title="G-code",
    marker=";",
    travel_word="G0",
    print_word="G1",
    feed_scale=60.0,
    setup_words=("G21", "G90"),
    valve_kind="mcode",
    suffix=".gcode",
    firmware="marlin",
    sync_words=MARLIN_SYNC_WORDS,
    homes_before_moving=True,
    axes_enabled_at_power_on=True,
    blends_moves=True,
    note_ink_on_display=True,
)
AEROBASIC = AeroBasicDialect(
    name="aerobasic",
    title="AeroBasic",
    marker="//",
    travel_word="G1",
    print_word="G1",
    feed_scale=1.0,
    setup_words=("G71", "G76", "G90"),
    valve_kind="digital_output",
    suffix=".pgm",
    firmware="a3200",
    sync_words=frozenset(),  # the A3200 runs a program itself: no host-side queue to synchronise
    homes_before_moving=False,
    axes_enabled_at_power_on=False,
    blends_moves=False,
    note_ink_on_display=False,
)
DIALECTS: dict[str, Dialect] = {d.name: d for d in (GCODE, AEROBASIC)}


def get_dialect(name: str) -> Dialect:
    """The dialect called ``name``; BadInput naming the known ones otherwise."""
    try:
        return DIALECTS[name]
    except KeyError:
        raise BadInput(f"unknown dialect {name!r} (known: {', '.join(DIALECTS)})") from None


def dialect_of(profile: Profile) -> Dialect:
    """The dialect ``profile``'s programs are written in."""
    return get_dialect(profile.dialect.name)
