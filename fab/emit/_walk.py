"""The state walker both emitters share: toolpath ops -> program body lines, one op per line.

It tracks the active tool, the open valves, the last written axis values and the provenance, and
refuses a toolpath that cannot be written faithfully (valve open on a travel, a print with the valve
closed, a toolpath left with a valve open ...) with BadInput naming the op.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

from fab.emit.header import comment_marker, make_header
from fab.emit.marlin_args import pause_timeout_s
from fab.errors import BadInput
from fab.profiles import Profile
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

_FORBIDDEN_IN_MESSAGE = (";", "*", '"', "//", "\n", "\r")


@functools.lru_cache(maxsize=1 << 16)  # coordinates repeat a lot (rows, layer heights, feeds)
def fmt_num(value: float, decimals: int) -> str:
    """A number as the program format writes it: fixed decimals, trailing zeros trimmed, never -0."""
    if not math.isfinite(value):
        raise BadInput(f"cannot write non-finite number {value!r}")
    s = f"{value:.{decimals}f}"
    if "." in s:
        s = s.rstrip("0").rstrip(".")
    return "0" if s == "-0" else s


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


def ink_name(profile: Profile, tool: int) -> str:
    """The toolpath ink name ('magnetic'/'inactive') a tool carries according to the profile."""
    return "magnetic" if profile.inks[profile.tools[tool].ink].magnetised else "inactive"


@dataclass(frozen=True)
class DialectSpec:
    """What differs between dialects: move word, feed unit, dwell line, valve lines."""

    name: str
    travel_word: str  # G0 in G-code, G1 in AeroBasic
    print_word: str
    feed_scale: float  # mm/s -> program feed unit

    def dwell(self, seconds: float, decimals: int) -> str:
        raise NotImplementedError

    def valve(self, profile: Profile, tool: int, on: bool) -> str:
        raise NotImplementedError


def check_emittable(profile: Profile, spec: DialectSpec) -> None:
    """BadInput unless ``profile`` can be written in ``spec``'s dialect (start lines, valve kinds)."""
    d = profile.dialect
    if d.name != spec.name:
        raise BadInput(f"profile {profile.name!r}: dialect.name is {d.name!r}, not {spec.name!r}")
    need = ("G21", "G90") if spec.name == "gcode" else ("G71", "G76", "G90")
    missing = [c for c in need if c not in d.start]
    if missing:
        raise BadInput(
            f"profile {profile.name!r}: dialect.start must contain {', '.join(missing)} for {spec.name}"
        )
    seen: dict[str, str] = {}
    for i, _tool in enumerate(profile.tools):
        for on in (True, False):
            line = spec.valve(profile, i, on)
            if line in seen:
                raise BadInput(
                    f"profile {profile.name!r}: tools[{i}].valve line {line!r} is also {seen[line]}"
                )
            seen[line] = f"tools[{i}] valve {'on' if on else 'off'}"


def walk(
    toolpath: Toolpath, profile: Profile, spec: DialectSpec, *, design_name: str, estimated_time_s: float
) -> list[str]:
    """Header + start lines + one line per op (+ provenance/annotation comments) + end lines."""
    check_emittable(profile, spec)
    if toolpath.profile != profile.name:
        raise BadInput(f"toolpath was compiled for profile {toolpath.profile!r}, not {profile.name!r}")
    ntools = len(profile.tools)
    if not 0 <= toolpath.start_tool < ntools:
        raise BadInput(f"toolpath start_tool {toolpath.start_tool} is not a tool of {profile.name!r}")
    c = comment_marker(spec.name)
    dec = profile.dialect.decimals
    tol = 0.5 * 10.0**-dec + 1e-9
    offsets = [t.offset_mm for t in profile.tools]
    body: list[str] = list(profile.dialect.start)
    active = toolpath.start_tool
    pos = tuple(float(v) for v in toolpath.start)
    open_valves: set[int] = set()
    last_axes: list[str | None] = [None, None, None]
    started = [False]  # a move has been written
    last_prov = NO_PROV
    inks = [ink_name(profile, i) for i in range(ntools)]

    def move(word: str, to: Sequence[float], feed_mm_s: float, where: str) -> str:
        if not (feed_mm_s > 0 and math.isfinite(feed_mm_s)):
            raise BadInput(f"{where}: feed_mm_s must be positive, got {feed_mm_s!r}")
        vals = [fmt_num(to[k] + offsets[active][k], dec) for k in range(3)]
        changed = [k for k in range(3) if vals[k] != last_axes[k]]
        if not changed:
            changed = [0, 1, 2]
        if not started[0] and to[:2] == pos[:2]:
            changed = [2]  # the first move, a pure Z move from home: Z only, wherever XY homed
        started[0] = True
        words = [word] + [f"{'XYZ'[k]}{vals[k]}" for k in changed]
        feed = fmt_num(feed_mm_s * spec.feed_scale, dec)
        if feed == "0":
            raise BadInput(f"{where}: feed {feed_mm_s!r} mm/s rounds to F0 at {dec} decimals")
        words.append(f"F{feed}")
        last_axes[:] = vals
        return " ".join(words)

    def tool_ok(t: int, where: str) -> None:
        if not (isinstance(t, int) and 0 <= t < ntools):
            raise BadInput(f"{where}: tool {t!r} is not a tool of profile {profile.name!r} ({ntools} tools)")

    for i, op in enumerate(toolpath.ops):
        where = f"toolpath op {i} ({type(op).__name__})"
        if op.prov != last_prov:
            body.append(prov_line(c, op.prov))
            last_prov = op.prov
        if isinstance(op, Travel):
            if active in open_valves:
                raise BadInput(f"{where}: travel with the valve of T{active} open")
            body.append(move(spec.travel_word, op.to, op.feed_mm_s, where))
            pos = tuple(float(v) for v in op.to)
        elif isinstance(op, Print):
            tool_ok(op.tool, where)
            if op.tool != active:
                raise BadInput(f"{where}: print with tool T{op.tool} while T{active} is active")
            if op.tool not in open_valves:
                raise BadInput(f"{where}: print with the valve of T{op.tool} closed")
            if max(abs(a - b) for a, b in zip(op.start, pos)) > tol:
                raise BadInput(f"{where}: print starts at {op.start}, but the nozzle is at {pos}")
            if op.ink not in ("magnetic", "inactive"):
                raise BadInput(f"{where}: unknown ink {op.ink!r}")
            if op.ink != inks[active]:
                body.append(f"{c} ink T{active} {op.ink}")
                inks[active] = op.ink
            body.append(move(spec.print_word, op.end, op.feed_mm_s, where))
            pos = tuple(float(v) for v in op.end)
        elif isinstance(op, DispenseOn):
            tool_ok(op.tool, where)
            if op.tool != active:
                raise BadInput(f"{where}: opening the valve of T{op.tool} while T{active} is active")
            body.append(spec.valve(profile, op.tool, True))
            open_valves.add(op.tool)
        elif isinstance(op, DispenseOff):
            tool_ok(op.tool, where)
            body.append(spec.valve(profile, op.tool, False))
            open_valves.discard(op.tool)
        elif isinstance(op, Dwell):
            if not (op.seconds >= 0 and math.isfinite(op.seconds)):
                raise BadInput(f"{where}: dwell seconds must be >= 0, got {op.seconds!r}")
            body.append(spec.dwell(op.seconds, dec))
        elif isinstance(op, ToolChange):
            tool_ok(op.to_tool, where)
            if op.from_tool != active:
                raise BadInput(f"{where}: change from T{op.from_tool}, but T{active} is active")
            if open_valves:
                raise BadInput(f"{where}: tool change with a valve open (T{sorted(open_valves)[0]})")
            want = offsets[op.to_tool]
            if max(abs(a - b) for a, b in zip(op.offset_mm, want)) > 1e-6:
                raise BadInput(
                    f"{where}: offset {op.offset_mm} differs from the profile's T{op.to_tool} offset {want}"
                )
            body.append(f"{c} tool T{op.from_tool} -> T{op.to_tool}")
            # the machine does not move: the new nozzle's tip is where the offsets put it
            pos = tuple(pos[k] + offsets[active][k] - want[k] for k in range(3))
            active = op.to_tool
            last_axes[:] = [None, None, None]
        elif isinstance(op, OperatorPause):
            template = profile.dialect.pause
            if template is None:
                raise BadInput(
                    f"{where}: profile {profile.name!r} has no dialect.pause for an operator pause"
                )
            bad = [s for s in _FORBIDDEN_IN_MESSAGE if s in op.message]
            if bad:
                raise BadInput(
                    f"{where}: message {op.message!r} contains {bad[0]!r}, which the program cannot carry"
                )
            if not op.message or op.message != op.message.strip():
                raise BadInput(
                    f"{where}: message {op.message!r} must be non-empty text without surrounding spaces"
                )
            if open_valves:
                raise BadInput(f"{where}: operator pause with a valve open")
            if op.ink is not None:
                if op.ink not in ("magnetic", "inactive"):
                    raise BadInput(f"{where}: unknown ink {op.ink!r}")
                body.append(f"{c} ink T{active} {op.ink}")
                if spec.name == "gcode":  # firmware drops comments: say it on the display, where a
                    body.append(f"M117 ink T{active} {op.ink}")  # virtual firmware also learns it
                inks[active] = op.ink
            line = template.replace("{message}", op.message)
            timeout_s = pause_timeout_s(line) if spec.name == "gcode" else None
            if timeout_s is not None:
                raise BadInput(
                    f"{where}: pause {line!r} would time out after {timeout_s:g} s on Marlin "
                    "(it reads a letter P or S followed by a number in the message as a timeout) and go "
                    "on without the operator; reword the message"
                )
            body.append(line)
        elif isinstance(op, Comment):
            text = op.text
            if (
                "\n" in text
                or "\r" in text
                or text.startswith(("@", "tool ", "ink "))
                or text != text.strip()
            ):
                raise BadInput(
                    f"{where}: comment {text!r} cannot be written (line break, reserved start or padding)"
                )
            body.append(f"{c} {text}" if text else c)
        else:
            raise BadInput(f"{where}: unknown op type")
    if open_valves:
        raise BadInput(f"toolpath ends with the valve of T{sorted(open_valves)[0]} open")
    if last_prov != NO_PROV:
        body.append(prov_line(c, NO_PROV))
    body.extend(profile.dialect.end)
    return make_header(body, profile, design_name=design_name, estimated_time_s=estimated_time_s) + body
