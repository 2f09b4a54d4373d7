"""A strict machine model that executes program lines of both dialects as a firmware would.

The simulated printer and the virtual firmwares (Marlin-like, A3200-like) run every program line
through :class:`Machine`: it parses strictly (an unknown command, word or number format is refused),
checks every move against the profile's travel, keeps position / tool / valve state, records what
was deposited (in plate coordinates) and advances a simulated clock with a lookahead motion planner
(trapezoids, junction speeds, per-axis limits) written independently of ``fab/timing.py`` so the two
can check each other.

Conventions (documented so firmware and tests agree):

- Home is ``(x.min_mm, y.min_mm, z.max_mm)``: a DIW gantry homes with the nozzle up, away from the
  plate. A fresh machine stands at home but is *not homed*: in the G-code dialect a move before
  ``G28`` is refused ("Home XYZ first", Marlin's NO_MOTION_BEFORE_HOMING) unless
  ``require_homing=False``; in the AeroBasic dialect a move of an axis that was not ``ENABLE``d is
  refused (the A3200 needs enabled axes, homing is optional).
- Program coordinates are machine coordinates; a deposit of tool ``j`` is recorded at
  ``machine - tools[j].offset_mm`` (the plate frame of fab/toolpath.py).
- The clock advances per planner segment (fab/printers/planner.py): moves are buffered and planned
  together until a command that needs the machine at rest (dwell, valve, pause, home, M400, M114,
  a tool change ...) arrives, so moves separated by such a command come to a stop, as in
  fab/timing.py; motion restarting from rest costs ``motion.sync_delay_s``.
- ``strict_moves=True`` (the simulated printer) also holds G-code programs to docs/program-format.md:
  a ``G0`` with a valve open or a ``G1`` with every valve closed is refused; a firmware takes both.
- AeroBasic moves stop at every junction unless ``VELOCITY ON`` (as the A3200 does without it);
  G-code moves blend with the profile's junction model.
- ``M112`` kills the machine: valves closed, nozzle lifted (the simulation is kinder than a real
  M112, which only stops), then every command is refused until a new Machine is made.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from fab.emit.dialect import dialect_of
from fab.printers.planner import LOOKAHEAD, REST, _junction2, _Move, _passes, _Seg, _segment, plan_segment
from fab.printers.safety import safe_z_mm
from fab.profiles import Axis, Profile, home_position_mm

Vec3 = tuple[float, float, float]

STEPS_PER_MM = 100.0  # only for the "Count" part of the M114 report (Marlin prints stepper steps)
_EPS_MM = 1e-6  # tolerance on travel limits and heights (program numbers are rounded to decimals)
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)\Z")
_TOOL_COMMENT = re.compile(r"tool T(\d+) -> T(\d+)\Z")
_INK_COMMENT = re.compile(r"ink T(\d+) (\S+)\Z")
_DO = re.compile(r"\$DO\[(\d+)\]\.X = ([01])\Z")  # an A3200 digital output, set by hand or by a valve
_AXES = "XYZ"


class CommandError(Exception):
    """A line the machine refuses; the message reads as the firmware's error text.

    ``kind`` tells a virtual firmware how to answer: ``unknown`` (no such command: Marlin echoes
    "Unknown command", the A3200 answers ``!``), ``syntax`` (bad word or number), ``limit`` (move
    outside the travel: an axis fault on the A3200), ``state`` (not homed / not enabled / paused),
    ``halted`` (killed by M112).
    """

    def __init__(self, message: str, kind: str = "syntax"):
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class Deposit:
    """One filament segment deposited by ``tool`` while its valve was open (plate coordinates)."""

    start_xyz_plate: Vec3
    end_xyz_plate: Vec3
    tool: int
    line_index: int
    ink: str | None = None  # the tool's ink when deposited (changes on a manual syringe swap)


def _fmt(v: float) -> str:
    return f"{v:.6f}".rstrip("0").rstrip(".") if v != int(v) else str(int(v))


def _number(word: str, line: str) -> float:
    body = word[1:]
    if not _NUMBER.match(body):
        raise CommandError(f'Malformed number "{word}" in "{line}"', "syntax")
    return float(body)


def _parse_command(text: str) -> tuple[str, list[str]]:
    """Split a G/M command into its normalised code ("G1", "M42") and its parameter words."""
    words = text.split()
    head = words[0].upper()
    if len(head) < 2 or head[0] not in "GM" or not head[1:].isdigit():
        raise CommandError(f'Unknown command: "{words[0]}"', "unknown")
    return f"{head[0]}{int(head[1:])}", words[1:]


class Machine:
    """Executes one program line at a time, strictly, for the profile's dialect."""

    def __init__(self, profile: Profile, *, require_homing: bool = True, strict_moves: bool = False):
        self.profile = profile
        self.dialect = profile.dialect.name
        self.spec = spec = dialect_of(profile)  # the dialect's words and its firmware's habits
        self.motion = profile.motion
        self._axes: tuple[Axis, Axis, Axis] = (profile.motion.x, profile.motion.y, profile.motion.z)
        self.home_mm: Vec3 = home_position_mm(profile.motion)
        self.safe_z_mm: float = safe_z_mm(profile)  # every nozzle safe_z above the plate
        self.position_mm: Vec3 = self.home_mm
        self.open_valves: set[int] = set()
        self.active_tool: int = 0
        self.tool_inks: list[str] = [t.ink for t in profile.tools]  # updated by "ink T<t> <ink>" notes
        self.deposits: list[Deposit] = []
        self.paused_for_operator: str | None = None
        self.timed_out_pauses: list[str] = []  # M0/M1 lines Marlin ended by their timeout, not the user
        self.halted: bool = False
        self.executed: list[int] = []  # line indices accepted, in order
        self.homed: set[str] = set() if require_homing and spec.homes_before_moving else set(_AXES)
        self.enabled: set[str] = set(_AXES) if spec.axes_enabled_at_power_on else set()
        self.absolute = True
        self.unit_mm = 1.0  # G21/G71 mm; G20/G70 inch
        self.feed_per_s = False  # AeroBasic time base: G75 minutes (the A3200 default) or G76 seconds
        self.feed_mm_s: float = profile.process.travel_speed_mm_s
        self.velocity_blending = spec.blends_moves  # AeroBasic VELOCITY ON blends moves
        self.pins: dict[int, int] = {}  # M42 pin / $DO bit states
        self._committed_s = 0.0
        self._pending: list[_Seg] = []  # the planner window
        self._last_seg: _Seg | None = None
        self._pending_s: float | None = 0.0
        self._entry = REST  # speeds handed from the committed moves to the first pending one
        self._next_index = 0
        self._line = 0  # index of the line being executed
        self._homing_required = require_homing
        self._strict_moves = strict_moves and spec.move_word_says_valve
        self._commands = {"marlin": self._gcode, "a3200": self._aerobasic}[spec.firmware]
        self._valves = self._valve_table()
        self._pause_re = self._pause_regex()

    # -- state ---------------------------------------------------------------------------------

    @property
    def clock_s(self) -> float:
        """Simulated seconds since power-on, including the planned moves not yet flushed."""
        if self._pending_s is None:
            times, _ = _passes(self._pending, self._entry, self.motion.minimum_cruise_ratio)
            self._pending_s = sum(times)
        return self._committed_s + self._pending_s

    def is_safe(self) -> bool:
        """Every valve closed and the nozzle at or above the safe Z."""
        return not self.open_valves and self.position_mm[2] >= self.safe_z_mm - _EPS_MM

    def safe_state(self) -> None:
        """Close every valve and lift the nozzle straight up to the safe Z (never lowers it)."""
        self._flush()
        for tool in sorted(self.open_valves):
            self._committed_s += self.profile.tools[tool].valve.switch_s
        self.open_valves.clear()
        x, y, z = self.position_mm
        if z < self.safe_z_mm:
            lift = _Move((x, y, z), (x, y, self.safe_z_mm), self._axes[2].max_speed_mm_s)
            self._committed_s += plan_segment([lift], self.motion)
            self.position_mm = (x, y, self.safe_z_mm)

    def set_valve(self, tool: int, open_: bool) -> None:
        """Switch a tool's valve directly (the controller's own action, e.g. on a host pause)."""
        self._valve("on" if open_ else "off", tool)

    def resume_operator(self) -> None:
        """The operator confirmed an M0 / MSGPAUSE: accept commands again."""
        self.paused_for_operator = None

    def advance_clock(self, seconds: float) -> None:
        """Add time spent outside the program (operator, link waits) to the clock."""
        self._flush()
        self._committed_s += max(0.0, seconds)

    def move_to(self, end_mm: Vec3, feed_mm_s: float, index: int | None = None) -> None:
        """Run one move to machine coordinates ``end_mm`` at ``feed_mm_s`` mm/s, whatever the modal
        state (G91, G20): a firmware's planner running a block it queued and checked earlier.
        Checked (travel, homing), planned and deposited exactly as the G0/G1 that queued it."""
        idx = self._next_index if index is None else index
        self._line = idx
        if self.halted:
            raise CommandError("Printer halted. kill() called!", "halted")
        saved = (self.absolute, self.unit_mm)
        self.absolute, self.unit_mm = True, 1.0
        try:
            self._move({"X": end_mm[0], "Y": end_mm[1], "Z": end_mm[2]}, feed_mm_s)
        finally:
            self.absolute, self.unit_mm = saved
        self._accept(idx)
        if self.motion.command_overhead_s:
            self._committed_s += self.motion.command_overhead_s

    def report_position(self) -> str:
        """The M114 position report, in Marlin's format."""
        x, y, z = self.position_mm
        cx, cy, cz = (round(c * STEPS_PER_MM) for c in self.position_mm)
        return f"X:{x:.2f} Y:{y:.2f} Z:{z:.2f} E:0.00 Count X:{cx} Y:{cy} Z:{cz}"

    # -- execution -----------------------------------------------------------------------------

    def execute(self, line: str, index: int | None = None) -> str | None:
        """Execute one program line (no line number or checksum); a reply text for queries.

        Raises CommandError (firmware's text) and leaves the state unchanged for a refused line.
        ``index`` is the line's index in the program (for deposits); by default lines are counted.
        """
        idx = self._next_index if index is None else index
        self._line = idx
        if self.halted:
            raise CommandError("Printer halted. kill() called!", "halted")
        text = line.strip()
        pause = self._pause_re.match(text) if self._pause_re else None
        if pause is None:
            text = self._strip_comment(text, idx)
        if not text:
            self._accept(idx)
            return None
        if self.paused_for_operator is not None:
            raise CommandError(f"Paused for operator: {self.paused_for_operator}", "state")
        if pause is not None:
            self._operator_pause(pause.group(1) if pause.groups() else "", text)
            reply = None
        else:
            reply = self._commands(text)
        self._accept(idx)
        if self.motion.command_overhead_s:
            self._committed_s += self.motion.command_overhead_s
        return reply

    def _accept(self, idx: int) -> None:
        self.executed.append(idx)
        self._next_index = idx + 1

    def _strip_comment(self, text: str, idx: int) -> str:
        marker = self.spec.marker
        pos = text.find(marker)
        if pos < 0:
            return text
        comment = text[pos + len(marker) :].strip()
        code = text[:pos].strip()
        if not code:
            m = _TOOL_COMMENT.match(comment)
            if m:
                self._tool_change(int(m.group(1)), int(m.group(2)))
            m = _INK_COMMENT.match(comment)
            if m:
                self._ink_note(int(m.group(1)), m.group(2))
        return code

    def _tool_change(self, a: int, b: int) -> None:
        n = len(self.profile.tools)
        if not (0 <= a < n and 0 <= b < n):
            raise CommandError(f"Tool change T{a} -> T{b}: this machine has tools T0..T{n - 1}", "state")
        if a != self.active_tool:
            raise CommandError(f"Tool change from T{a} but T{self.active_tool} is active", "state")
        if self.open_valves:
            raise CommandError(f"Tool change T{a} -> T{b} with a valve open", "state")
        self._flush()  # a tool change waits for motion to end (Marlin's T, an A3200 head swap): a stop
        self.active_tool = b

    def _ink_note(self, tool: int, ink: str) -> None:
        if not 0 <= tool < len(self.profile.tools):
            raise CommandError(
                f"Ink note for T{tool}: this machine has tools T0..T{len(self.profile.tools) - 1}", "state"
            )
        if ink not in self.profile.inks:
            raise CommandError(f"Ink note for T{tool}: unknown ink {ink!r}", "state")
        if tool in self.open_valves:
            raise CommandError(f"Ink change on T{tool} with its valve open", "state")
        self.tool_inks[tool] = ink

    # -- valves and pauses ---------------------------------------------------------------------

    def _valve_table(self) -> dict[str, tuple[str, int]]:
        """Normalised valve command text -> ("on"|"off", tool)."""
        table: dict[str, tuple[str, int]] = {}
        d = self.spec
        for i, t in enumerate(self.profile.tools):
            v = t.valve
            if v.kind == "mcode" and v.on_command and v.off_command:
                table[d.normalise(v.on_command)] = ("on", i)
                table[d.normalise(v.off_command)] = ("off", i)
            elif v.kind == "digital_output" and v.output is not None:
                table[d.output_line(v.output, True)] = ("on", i)
                table[d.output_line(v.output, False)] = ("off", i)
        return table

    def _pause_regex(self) -> re.Pattern[str] | None:
        tpl = self.profile.dialect.pause
        if not tpl or "{message}" not in tpl:
            return None
        before, after = tpl.split("{message}", 1)
        return re.compile(re.escape(before.lstrip()) + r"(.*?)" + re.escape(after.rstrip()) + r"\Z")

    def _valve(self, action: str, tool: int) -> None:
        """Switch a valve; every valve command costs the valve's switch time (as fab/timing.py counts)."""
        self._flush()
        if action == "on":
            self.open_valves.add(tool)
            self.active_tool = tool
        else:
            self.open_valves.discard(tool)
        self._committed_s += self.profile.tools[tool].valve.switch_s

    def _operator_pause(self, message: str, line: str = "") -> None:
        """M0/M1 (MSGPAUSE): wait for the operator, unless Marlin reads a timeout in the line."""
        self._flush()
        timeout_s = self.spec.pause_timeout_s(line)
        if timeout_s is not None:  # "M0 ... S3": Marlin goes on after 3 s, operator or not
            self.timed_out_pauses.append(line)
            self._committed_s += timeout_s
            return
        self.paused_for_operator = message or "paused"

    # -- motion --------------------------------------------------------------------------------

    def _flush(self) -> None:
        if self._pending:
            self._committed_s = self.clock_s
            self._pending = []
        self._pending_s = 0.0
        self._entry = REST
        self._last_seg = None

    def _plan(self, move: _Move) -> None:
        """Add a move to the planner window (its limits and junction computed once)."""
        seg = _segment(move, self.motion)
        if seg is None:
            return
        if self._last_seg is None:  # motion starts from rest: the firmware's fixed delay (fab/timing.py)
            self._committed_s += self.motion.sync_delay_s
        else:
            seg = seg._replace(
                junction2=_junction2(self._last_seg, seg, self.motion, not self.velocity_blending)
            )
        self._last_seg = seg
        self._pending.append(seg)
        self._pending_s = None
        if len(self._pending) % LOOKAHEAD == 0:
            self._commit_head()

    def _commit_head(self) -> None:
        """Keep the planner window bounded: commit the oldest moves once their plan is final.

        A move's plan can no longer change when the moves behind it are long enough to brake from
        the window's top speed, so the stop assumed at the window's end cannot bind: committing then
        gives the same clock as one full lookahead pass (fab/timing.py). A real firmware's fixed
        16-block buffer would be slower on runs of sub-millimetre moves; these programs have none.
        """
        ratio = self.motion.minimum_cruise_ratio
        top2 = max(seg.v_max for seg in self._pending) ** 2
        need = 2.0 * top2 if ratio > 0 else top2  # with the ratio: the pseudo hump must top out too
        reach = 0.0
        tail = len(self._pending)
        while tail > 0 and reach < need:
            tail -= 1
            seg = self._pending[tail]
            reach += seg.mcr_delta2 if ratio > 0 else 2.0 * seg.accel * seg.length_mm
        if tail < LOOKAHEAD:
            return
        times, states = _passes(self._pending, self._entry, ratio)
        self._committed_s += sum(times[:tail])
        self._entry = states[tail - 1]
        self._pending = self._pending[tail:]
        self._pending_s = None

    def _move(self, target: dict[str, float], feed_mm_s: float | None) -> None:
        if feed_mm_s is not None:
            if not feed_mm_s > 0:
                raise CommandError(f"Invalid feedrate F{_fmt(feed_mm_s)}: must be positive", "syntax")
        new = list(self.position_mm)
        for axis, value in target.items():
            k = _AXES.index(axis)
            v = value * self.unit_mm
            new[k] = v if self.absolute else new[k] + v
        for k, axis in enumerate(_AXES):
            if axis in target and axis not in self.enabled:
                raise CommandError(f"Axis {axis} is disabled: ENABLE {axis} first", "state")
            if axis in target and axis not in self.homed:
                raise CommandError("Home XYZ first", "state")
            ax = self._axes[k]
            if not (ax.min_mm - _EPS_MM <= new[k] <= ax.max_mm + _EPS_MM):
                raise CommandError(self._limit_text(axis, new[k], ax), "limit")
        if feed_mm_s is not None:
            self.feed_mm_s = feed_mm_s
        end = (new[0], new[1], new[2])
        start = self.position_mm
        if end == start:
            return
        self._plan(_Move(start, end, self.feed_mm_s))
        self._record_deposit(_Move(start, end, self.feed_mm_s))
        self.position_mm = end

    def _check_move_kind(self, code: str) -> None:
        """docs/program-format.md: G0 travels with every valve closed, G1 prints with one open."""
        if code == "G0" and self.open_valves:
            tools = ", ".join(f"T{t}" for t in sorted(self.open_valves))
            raise CommandError(f"G0 travel with the valve of {tools} open (a print move is G1)", "state")
        if code == "G1" and not self.open_valves:
            raise CommandError("G1 print move with every valve closed (a travel is G0)", "state")

    def _limit_text(self, axis: str, value: float, ax: Axis) -> str:
        lim = f"{_fmt(ax.min_mm)}..{_fmt(ax.max_mm)} mm"
        return self.spec.limit_fault(axis, value > ax.max_mm, _fmt(round(value, 6)), lim)

    def _home(self, axes: str) -> None:
        """Home the named axes: Z up first, then X and Y, at each axis' top speed."""
        self._flush()
        x, y, z = self.position_mm
        hx, hy, hz = self.home_mm
        moves = []
        if "Z" in axes and z != hz:
            moves.append(_Move((x, y, z), (x, y, hz), self._axes[2].max_speed_mm_s))
            z = hz
        nx = hx if "X" in axes else x
        ny = hy if "Y" in axes else y
        if (nx, ny) != (x, y):
            moves.append(
                _Move((x, y, z), (nx, ny, z), min(self._axes[0].max_speed_mm_s, self._axes[1].max_speed_mm_s))
            )
        for m in moves:  # homing stops between axes
            self._committed_s += plan_segment([m], self.motion)
            self._record_deposit(m)
        self.position_mm = (nx, ny, z)
        self.homed |= set(axes)

    def _record_deposit(self, m: _Move) -> None:
        for tool in sorted(self.open_valves):
            off = self.profile.tools[tool].offset_mm
            self.deposits.append(
                Deposit(
                    (m.start[0] - off[0], m.start[1] - off[1], m.start[2] - off[2]),
                    (m.end[0] - off[0], m.end[1] - off[1], m.end[2] - off[2]),
                    tool,
                    self._line,
                    self.tool_inks[tool],
                )
            )

    def _dwell(self, seconds: float) -> None:
        if seconds < 0:
            raise CommandError(f"Invalid dwell {_fmt(seconds)} s: must not be negative", "syntax")
        self._flush()
        self._committed_s += seconds

    # -- G-code dialect ------------------------------------------------------------------------

    def _params(self, code: str, words: list[str], allowed: str, line: str) -> dict[str, float]:
        out: dict[str, float] = {}
        for w in words:
            letter = w[0].upper()
            if letter not in allowed:
                raise CommandError(f'Unknown parameter "{w}" for {code}', "syntax")
            if letter in out:
                raise CommandError(f'Duplicate parameter "{w}" for {code}', "syntax")
            out[letter] = _number(w, line)
        return out

    def _gcode(self, text: str) -> str | None:
        norm = self.spec.normalise(text)
        if norm in self._valves:
            action, tool = self._valves[norm]
            self._valve(action, tool)
            return None
        code, words = _parse_command(text)
        if code in ("G0", "G1"):
            p = self._params(code, words, "XYZF", text)
            if self._strict_moves:
                self._check_move_kind(code)
            feed = p.pop("F") * self.unit_mm / 60.0 if "F" in p else None
            self._move(p, feed)
        elif code == "G4":
            p = self._params(code, words, "PS", text)
            if len(p) != 1:
                raise CommandError("G4 needs exactly one of P<ms> or S<s>", "syntax")
            self._dwell(p["P"] / 1000.0 if "P" in p else p["S"])
        elif code in ("G20", "G21"):
            self._params(code, words, "", text)
            self.unit_mm = 25.4 if code == "G20" else 1.0
        elif code in ("G90", "G91"):
            self._params(code, words, "", text)
            self.absolute = code == "G90"
        elif code == "G28":
            axes = ""
            for w in words:
                letter = w[0].upper()
                if letter not in _AXES or (len(w) > 1 and not _NUMBER.match(w[1:])):
                    raise CommandError(f'Unknown parameter "{w}" for G28', "syntax")
                axes += letter
            self._home(axes or _AXES)
        elif code == "G92":
            p = self._params(code, words, "E", text)
            if p.get("E", 0.0) != 0.0:
                raise CommandError("G92: this pneumatic machine has no extruder axis", "syntax")
        elif code in ("M0", "M1"):
            self._operator_pause(" ".join(words), text)
        elif code == "M117":  # LCD message; "ink T<t> <ink>" is the program's ink note (one-nozzle swaps)
            m = _INK_COMMENT.match(" ".join(words))
            if m:
                self._ink_note(int(m.group(1)), m.group(2))
        elif code in ("M17",):
            self._params(code, words, "", text)
        elif code in ("M18", "M84"):
            p = self._params(code, words, "XYZS", text)
            if "S" in p:  # M84 S<seconds> only sets the idle timeout (Marlin M17_M18_M84.cpp)
                return None
            self._flush()
            if self._homing_required:
                self.homed = set()  # steppers off: position lost
        elif code in ("M82", "M83"):
            self._params(code, words, "", text)
        elif code == "M42":
            p = self._params(code, words, "PS", text)
            if "P" not in p or "S" not in p or p["P"] != int(p["P"]) or not 0 <= p["S"] <= 255:
                raise CommandError(f'M42 needs P<pin> and S<0..255>: "{text}"', "syntax")
            self._flush()
            self.pins[int(p["P"])] = int(p["S"])
        elif code == "M105":
            return "T:0.00 /0.00 B:0.00 /0.00 @:0 B@:0"
        elif code == "M110":
            self._params(code, words, "N", text)
        elif code == "M112":
            self.safe_state()
            self.halted = True
        elif code == "M114":
            self._params(code, words, "", text)
            self._flush()
            return self.report_position()
        elif code == "M115":
            return "FIRMWARE_NAME:voxfab-simulated-machine SOURCE_CODE_URL:local PROTOCOL_VERSION:1.0"
        elif code == "M400":
            self._params(code, words, "", text)
            self._flush()
        else:
            raise CommandError(f'Unknown command: "{text.split()[0]}"', "unknown")
        return None

    # -- AeroBasic dialect ---------------------------------------------------------------------

    def _axis_list(self, words: list[str], text: str) -> str:
        axes = ""
        for w in words:
            if w.upper() not in _AXES:
                raise CommandError(f'Unknown axis "{w}" in "{text}"', "syntax")
            axes += w.upper()
        if not axes:
            raise CommandError(f'No axes given in "{text}"', "syntax")
        return axes

    def _aerobasic(self, text: str) -> str | None:
        norm = self.spec.normalise(text)
        if norm in self._valves:
            action, tool = self._valves[norm]
            self._valve(action, tool)
            return None
        m = _DO.match(norm)
        if m:
            self._flush()
            self.pins[int(m.group(1))] = int(m.group(2))
            return None
        words = norm.split()
        head = words[0].upper()
        if head == "ENABLE":
            self.enabled |= set(self._axis_list(words[1:], text))
        elif head == "DISABLE":
            axes = self._axis_list(words[1:], text)
            self._flush()
            self.enabled -= set(axes)
        elif head == "HOME":
            axes = self._axis_list(words[1:], text)
            missing = [a for a in axes if a not in self.enabled]
            if missing:
                raise CommandError(f"Axis {missing[0]} is disabled: ENABLE {missing[0]} first", "state")
            self._home(axes)
        elif head == "DWELL":
            if len(words) != 2:
                raise CommandError(f'DWELL needs one time in seconds: "{text}"', "syntax")
            self._dwell(_number("D" + words[1], text))
        elif head == "VELOCITY":
            if len(words) != 2 or words[1].upper() not in ("ON", "OFF"):
                raise CommandError(f'VELOCITY needs ON or OFF: "{text}"', "syntax")
            self._flush()
            self.velocity_blending = words[1].upper() == "ON"
        elif head == "ACKNOWLEDGEALL":
            if len(words) != 1:
                raise CommandError(f'ACKNOWLEDGEALL takes no arguments: "{text}"', "syntax")
        else:
            code, params = _parse_command(norm)
            if code in ("G0", "G1"):
                p = self._params(code, params, "XYZF", text)
                feed = None
                if "F" in p:
                    f = p.pop("F") * self.unit_mm
                    feed = f if self.feed_per_s else f / 60.0
                if code == "G0" and feed is None:
                    feed = min(a.max_speed_mm_s for a in self._axes)
                self._move(p, feed)
            elif code in ("G70", "G71"):
                self._params(code, params, "", text)
                self.unit_mm = 25.4 if code == "G70" else 1.0
            elif code in ("G75", "G76"):
                self._params(code, params, "", text)
                self.feed_per_s = code == "G76"
            elif code in ("G90", "G91"):
                self._params(code, params, "", text)
                self.absolute = code == "G90"
            elif code == "G4":
                p = self._params(code, params, "F", text)
                if "F" not in p:
                    raise CommandError("G4 needs F<seconds>", "syntax")
                self._dwell(p["F"])
            else:
                raise CommandError(f'Unknown command: "{words[0]}"', "unknown")
        return None
