"""A Marlin-like virtual firmware: Marlin 2.x's serial line protocol in front of the machine model.

Serve it on a pty (``serve_marlin(profile)`` or ``PtyServer(VirtualMarlin(profile))``) and drive it
with any host. What it reproduces, checked against the Marlin source (MarlinFirmware/Marlin):

- ``Marlin/src/gcode/queue.cpp`` ``get_serial_commands()``: a line must start with ``N`` to be
  numbered; for ``M110`` the number is taken from its second ``N``; the line-number check
  (``gcode_N != last_N + 1 && !M110``) comes before the checksum check (XOR of every byte before
  the last ``*``); a numbered line without ``*`` is refused; unnumbered lines are executed
  unchecked; ``;`` starts a comment; empty lines are skipped.
- ``gcode_line_error()``: ``"Error:" + <text> + last_N``, then ``flush_and_request_resend()``:
  ``"Resend: " + (last_N + 1)``. Marlin up to 2.0.x (queue.cpp at 3b3ec2cf) then sends ``ok``;
  later 2.0.9+ (queue.cpp at 012c1a4d) sends no ``ok`` and empties the RX buffer first. Both are
  offered: ``ok_after_resend=True`` (default) or ``False`` (no ``ok``, RX drained).
- ``language.h``: STR_ERR_LINE_NO "Line Number is not Last Line Number+1, Last Line: ",
  STR_ERR_CHECKSUM_MISMATCH "checksum mismatch, Last Line: ", STR_ERR_NO_CHECKSUM "No Checksum
  with line number, Last Line: ", STR_RESEND "Resend: ", STR_OK "ok", STR_ERR_KILLED "Printer
  halted. kill() called!", STR_BUSY_PROCESSING "busy: processing" (printed with SERIAL_ECHO_MSG,
  so ``echo:busy: processing``), STR_UNKNOWN_COMMAND ``Unknown command: "`` (``echo:`` prefix).
- ``feature/e_parser.h`` (EMERGENCY_PARSER): ``M108`` (continue after ``M0``), ``M112`` and ``M410``
  act the moment their bytes arrive, a leading ``N<n>`` allowed; ``M0`` blocks with
  ``echo:busy: paused for user`` keepalives until ``M108``. ``MAX_CMD_SIZE`` 96: the rest of a
  longer line is dropped (so its checksum is lost and the line refused).
- ``MarlinCore.cpp`` ``setup()``: ``start`` is the first line after a reset (a board resets when a
  host opens the port, DTR); ``M112`` kills: the error line, then silence until the next reset.

The planner (``Marlin/src/module/planner.h``, ``gcode/control/M42.cpp``): G0/G1 are answered
``ok`` once QUEUED in a planner of ``block_buffer_size - 1`` moves (BLOCK_BUFFER_SIZE 16) and run
later: when the planner is full and another move arrives, when a synchronising command comes
(``SYNC_CODES``: G4, G28, M0/M1, M400, M18/M84 without S all call ``planner.synchronize()``), or
when the host has been silent for ``idle_drain_s``. Everything else (M42, M117 ...) takes effect
the moment it is parsed, i.e. before the moves still queued. A reset, M112 or M410 loses the queued
moves (``lost_moves``). ``machine`` is the hardware (its deposits are ``plate``, which outlives
resets); ``logic`` is Marlin's parser state, which checks (and refuses) a move as it is queued.

Machine refusals that are not "unknown command" (a move outside the travel, not homed, a bad
number) are answered ``Error:<text>`` then ``ok``: a host must treat a non-protocol ``Error:`` as a
fault. With ``advanced_ok`` the ``ok`` carries the line number as Marlin's ADVANCED_OK does
(queue.cpp ``ok_to_send()``: ``ok N<n> P<planner free> B<queue free>``).

``error_texts`` words the line-protocol errors as Marlin, Repetier or OctoPrint's VirtualPrinter
do (``ERROR_TEXTS``; same protocol); ``M115`` answers ``FIRMWARE_NAME:...`` and ``Cap:`` lines.

The receive buffer is modelled as ``rx_buffer_bytes`` of bytes received and not yet acknowledged
(the line executing counts until its ``ok``; a trailing part line, once the firmware is idle, is in
its line buffer of MAX_CMD_SIZE, not the ring); bytes beyond it are lost, as a real UART ring loses
them. ``overflow_bytes`` / ``max_fill`` record it, and ``strict_buffer=True`` makes an overflow
raise inside the firmware, so a test proves a host never overflows it. ``time_scale`` > 0 makes
commands take their machine time (from the Machine's clock, moves included when they run) in real
time x time_scale, with ``busy:`` keepalives every ``keepalive_s``. ``executed`` lists every command
the parser took, in order (a move: queued); ``ran`` what the machine did, in Marlin's order.
"""

from __future__ import annotations

import math
import random
import re
import time
from collections import deque
from dataclasses import dataclass, fields

from fab.printers.machine import CommandError, Deposit, Machine, Vec3
from fab.profiles import Profile

STR_OK = "ok"
STR_RESEND = "Resend: "
STR_ERR_LINE_NO = "Line Number is not Last Line Number+1, Last Line: "
STR_ERR_CHECKSUM_MISMATCH = "checksum mismatch, Last Line: "
STR_ERR_NO_CHECKSUM = "No Checksum with line number, Last Line: "
STR_ERR_KILLED = "Printer halted. kill() called!"
STR_BUSY_PROCESSING = "busy: processing"
STR_BUSY_PAUSED_FOR_USER = "busy: paused for user"
MAX_CMD_SIZE = 96  # Marlin's line buffer: characters past MAX_CMD_SIZE - 1 are dropped
BLOCK_BUFFER_SIZE = 16  # Configuration_adv.h default; the ring holds BLOCK_BUFFER_SIZE - 1 moves
# Commands that run planner.synchronize() (or finish_and_disable()) first: every queued move has
# run before they do (G4.cpp, G28.cpp, M0_M1.cpp, M400.cpp, M17_M18_M84.cpp without S). M114 only
# with M114_LEGACY (off by default): it reports the planned ("projected") position.
SYNC_CODES = frozenset({"G4", "G28", "M0", "M1", "M400", "M18", "M84"})
# Parser state only (current_position, units, modes): nothing happens on the machine itself.
_PARSER_ONLY = frozenset({"G20", "G21", "G90", "G91", "G92", "M82", "M83", "M105", "M110", "M114", "M115"})
_EMERGENCY = re.compile(rb" *(?:N[-0-9 ]*)?M *(108|112|410)(?![0-9])", re.IGNORECASE)
# error_texts: the line-protocol errors as other firmwares word them (the same protocol: the error,
# "Resend:" + last_N + 1, then ok). Marlin language.h; Repetier-Firmware Communication.cpp
# (tExpectedLine "Error:expected line ", tGot " got ", tWrongChecksum, tMissingChecksum, tResend
# "Resend:"); OctoPrint's VirtualPrinter (plugins/virtual_printer/__init__.py "errors", virtual.py
# _triggerResend: "Resend:%d"). ``{last}`` is last_N, ``{got}`` the number received.
ERROR_TEXTS = {
    "marlin": {
        "line": "Error:" + STR_ERR_LINE_NO + "{last}",
        "checksum": "Error:" + STR_ERR_CHECKSUM_MISMATCH + "{last}",
        "no_checksum": "Error:" + STR_ERR_NO_CHECKSUM + "{last}",
        "resend": STR_RESEND + "{n}",
    },
    "repetier": {
        "line": "Error:expected line {n} got {got}",
        "checksum": "Error:Wrong checksum",
        "no_checksum": "Error:Missing checksum",
        "resend": "Resend:{n}",
    },
    "octoprint": {
        "line": "Error: expected line {n} got {got}",
        "checksum": "Error: Checksum mismatch",
        "no_checksum": "Error: Missing checksum",
        "resend": "Resend:{n}",
    },
}
# M115 (gcode/host/M115.cpp; Repetier; OctoPrint's m115FormatString), then Cap: lines where reported
FIRMWARE_LINES = {
    "marlin": "FIRMWARE_NAME:Marlin 2.1.2 (voxfab virtual) SOURCE_CODE_URL:github.com/MarlinFirmware/Marlin "
    "PROTOCOL_VERSION:1.0 MACHINE_TYPE:voxfab virtual Marlin EXTRUDER_COUNT:1",
    "repetier": "FIRMWARE_NAME:Repetier_1.0.4 FIRMWARE_URL:https://github.com/repetier/Repetier-Firmware/ "
    "PROTOCOL_VERSION:1.0 MACHINE_TYPE:voxfab virtual EXTRUDER_COUNT:1 REPETIER_PROTOCOL:3",
    "octoprint": "FIRMWARE_NAME:Virtual Marlin 1.0 PROTOCOL_VERSION:1.0",
}
REPORTS_CAPABILITIES = frozenset({"marlin", "octoprint"})  # Cap: lines (Repetier prints none)
STR_START = "start"
BOOT_LINES = ("start", "echo:voxfab virtual Marlin (Marlin 2.x serial protocol)")

_GARBLE_CHARS = "~#&%@!?^{}|<>" + "".join(chr(c) for c in range(0x80, 0x9F))
_CORRUPT_CHARS = "ABCDEFGHIJKLMOPQRSTUVWXYZ0123456789. "


def checksum(payload: str) -> int:
    """Marlin's line checksum: XOR of every byte of ``N<n> <cmd>`` (before ``*``)."""
    cs = 0
    for b in payload.encode("latin-1"):
        cs ^= b
    return cs


@dataclass
class MarlinFaults:
    """Seeded fault injection; rates are probabilities per numbered line received.

    resend: a good line is refused with a checksum error (as if noise hit it); checksum: one byte of
    the received line is corrupted before parsing (the real parse path then rejects it); lose: the
    line's bytes vanish; drop_ok: the ``ok`` is not sent; garble: a reply line is garbled;
    reset_at_line: the board resets (``start``) when this line number arrives; silent: never answer.
    """

    seed: int = 0
    resend: float = 0.0
    checksum: float = 0.0
    lose: float = 0.0
    drop_ok: float = 0.0
    garble: float = 0.0
    reset_at_line: int | None = None
    silent: bool = False

    @classmethod
    def parse(cls, spec: str) -> MarlinFaults:
        """Parse ``"resend=0.02,checksum=0.02,drop_ok=0.01,seed=3,silent"``; ValueError names the key."""
        out = cls()
        names = {f.name: f for f in fields(cls)}
        for item in filter(None, (s.strip() for s in spec.split(","))):
            key, _, value = item.partition("=")
            key = key.strip().replace("-", "_")
            if key not in names:
                raise ValueError(f"unknown fault {key!r} (known: {', '.join(names)})")
            try:
                if key == "silent":
                    setattr(out, key, value.strip().lower() in ("", "1", "true", "yes", "on"))
                elif key in ("seed", "reset_at_line"):
                    setattr(out, key, int(value))
                else:
                    rate = float(value)
                    if not 0.0 <= rate <= 1.0:
                        raise ValueError
                    setattr(out, key, rate)
            except ValueError:
                raise ValueError(f"fault {key}: bad value {value!r}") from None
        return out


@dataclass(frozen=True)
class Block:
    """A move in the planner: the command that queued it and where it goes (machine mm, mm/s)."""

    text: str
    end_mm: Vec3
    feed_mm_s: float


class VirtualMarlin:
    """The firmware as a PtyServer handler: bytes in, bytes out, plus timed output in ``tick``."""

    def __init__(
        self,
        profile: Profile,
        *,
        rx_buffer_bytes: int | None = None,
        ok_after_resend: bool = True,
        faults: MarlinFaults | None = None,
        time_scale: float = 0.0,
        keepalive_s: float = 2.0,
        require_homing: bool = True,
        advanced_ok: bool = False,
        strict_buffer: bool = False,
        block_buffer_size: int = BLOCK_BUFFER_SIZE,
        idle_drain_s: float = 0.2,
        error_texts: str = "marlin",
    ):
        if error_texts not in ERROR_TEXTS:
            raise ValueError(f"error_texts must be one of {', '.join(ERROR_TEXTS)}, got {error_texts!r}")
        self.error_texts = error_texts  # whose wording of the line-protocol errors (ERROR_TEXTS)
        self.profile = profile
        self.rx_buffer_bytes = rx_buffer_bytes or profile.connection.rx_buffer_bytes
        self.ok_after_resend = ok_after_resend
        self.faults = faults or MarlinFaults()
        self.time_scale = time_scale  # real seconds per simulated second of machine time (0: instant)
        self.keepalive_s = keepalive_s  # Marlin's DEFAULT_KEEPALIVE_INTERVAL is 2 s
        self.require_homing = require_homing
        self.advanced_ok = advanced_ok  # Marlin's ADVANCED_OK: "ok N<n> P<planner> B<queue>"
        self.strict_buffer = strict_buffer  # a host that overflows the buffer is a bug: raise
        if block_buffer_size < 2:
            raise ValueError(f"block_buffer_size must be >= 2, got {block_buffer_size}")
        self.block_buffer_size = block_buffer_size  # the planner holds block_buffer_size - 1 moves
        self.idle_drain_s = idle_drain_s  # host silent this long: the queued moves have run
        self._rng = random.Random(self.faults.seed)
        # statistics that outlive resets
        self.executed: list[str] = []  # every command the parser took, in order (a move: queued)
        self.ran: list[str] = []  # what the machine did, in Marlin's order: M42 before queued moves
        self.lost_moves: list[str] = []  # queued moves a reset / M112 / M410 threw away unrun
        self.plate: list[Deposit] = []  # every deposit since power-on: material outlives a reset
        self.max_fill = 0
        self.overflow_bytes = 0
        self.resets = 0
        self.errors_sent = 0
        self.injected: dict[str, int] = {}
        self._reset_done = False
        self._boot()

    # ---- state -------------------------------------------------------------------------------
    def _boot(self) -> None:
        """Power-on / reset state: a fresh machine, line number 0, empty buffers and planner.

        ``machine`` is the hardware (position, valves, deposits), fed in the order Marlin runs
        things; ``logic`` is Marlin's parser state (current_position, modes, homed axes): it takes
        every command as it is parsed, so a move is checked (and refused) when it is queued."""
        if getattr(self, "planner", None):
            self.lost_moves += [b.text for b in self.planner]
        self.machine = Machine(self.profile, require_homing=self.require_homing)
        self.machine.deposits = self.plate  # the plate keeps what was deposited before the reset
        self.logic = Machine(self.profile, require_homing=self.require_homing)
        self.planner: deque[Block] = deque()
        self._last_rx = time.monotonic()
        self.last_n = 0
        self.halted = False
        self._rx = bytearray()
        self._exec_bytes = 0  # bytes of the line executing (not yet acknowledged)
        self._busy_until: float | None = None
        self._busy_text = STR_BUSY_PROCESSING
        self._pending_reply: list[str] = []
        self._next_keepalive = 0.0
        self._ep_line = bytearray()  # the emergency parser's view of the line being received

    def reset(self) -> bytes:
        """A board reset (DTR on connect, or the watchdog): state lost, ``start`` printed."""
        self.resets += 1
        self._boot()
        return self._out(list(BOOT_LINES))

    def on_connect(self) -> bytes:
        return b"" if self.faults.silent else self.reset()

    def on_disconnect(self) -> None:
        """The host let go of the port: the board keeps power and its receive buffer, so it parses
        the lines it had received and its queued moves still run (the reset comes when a host next
        opens the port: DTR). With no host to pace it, the rest runs at once: the command running
        (``time_scale``), then every line received; an operator pause (M0) keeps waiting."""
        if self.halted:
            return
        now, scale = time.monotonic(), self.time_scale
        self.time_scale = 0.0
        try:
            if self._busy_until is not None and self._busy_until != math.inf:
                self._busy_until = now
            self._process(now)  # its replies go to no one
            if self._busy_until is None:
                self._drain()
        finally:
            self.time_scale = scale

    # ---- I/O ---------------------------------------------------------------------------------
    def __call__(self, data: bytes) -> bytes:
        """Receive bytes from the host; return the bytes the firmware writes back."""
        if self.faults.silent or self.halted:
            return b""
        out = self._emergency_parser(data)
        if self.halted:
            return out
        held = len(self._rx)
        if self._busy_until is None:  # not busy: the main loop has read a trailing part line into its
            held = max(self._rx.rfind(b"\n"), self._rx.rfind(b"\r")) + 1  # line buffer, out of the ring
            if len(self._rx) - held > MAX_CMD_SIZE:  # that buffer keeps MAX_CMD_SIZE characters
                del self._rx[held + MAX_CMD_SIZE :]
        room = self.rx_buffer_bytes - held - self._exec_bytes
        if len(data) > room:
            self.overflow_bytes += len(data) - max(room, 0)
            data = data[: max(room, 0)]
            if self.strict_buffer:
                raise AssertionError(
                    f"host overflowed the {self.rx_buffer_bytes}-byte receive buffer "
                    f"({self.overflow_bytes} bytes lost)"
                )
        self._rx += data
        self._last_rx = time.monotonic()
        self.max_fill = max(self.max_fill, len(self._rx) + self._exec_bytes)
        return out + self._process(time.monotonic())

    def _emergency_parser(self, data: bytes) -> bytes:
        """EMERGENCY_PARSER (feature/e_parser.h): M108, M112, M410 act as their bytes arrive,
        even while the queue is blocked; ``N<n>`` before them is allowed. They are also queued."""
        out = b""
        self._ep_line += data
        *lines, rest = self._ep_line.replace(b"\r", b"\n").split(b"\n")
        self._ep_line = bytearray(rest[-MAX_CMD_SIZE:])
        for line in lines:
            m = _EMERGENCY.match(line)
            if not m:
                continue
            code = m.group(1)
            if code == b"112":
                self._kill()
                self.executed.append("M112")
                return out + self._out([f"Error:{STR_ERR_KILLED}"])
            if code == b"410":  # quickstop: the planner is emptied, the moves in it never run
                self._quickstop()
            if code == b"108" and self.machine.paused_for_operator is not None:
                self.machine.resume_operator()  # wait_for_user = false: the M0 finishes now
                self.logic.resume_operator()
                self._busy_until = time.monotonic()
        return out

    def tick(self, now: float) -> bytes:
        """Timed output: the ``ok`` of a finished long command, ``busy:`` keepalives meanwhile;
        and the steppers: a host silent for ``idle_drain_s`` finds its queued moves run."""
        if (
            self.planner
            and self._busy_until is None
            and not self.halted
            and now - self._last_rx >= self.idle_drain_s
        ):
            self._drain()
        if self._busy_until is None or self.halted:
            return b""
        if now >= self._busy_until:
            return self._process(now)
        if now >= self._next_keepalive:
            self._next_keepalive = now + self.keepalive_s
            return self._out(["echo:" + self._busy_text])
        return b""

    def _out(self, lines: list[str]) -> bytes:
        out = []
        for line in lines:
            if self.faults.garble and self._rng.random() < self.faults.garble:
                self._count("garble")
                n = max(1, len(line) // 2)
                start = self._rng.randrange(0, max(1, len(line) - n + 1))
                junk = "".join(self._rng.choice(_GARBLE_CHARS) for _ in range(n))
                line = line[:start] + junk + line[start + n :]
            out.append(line.encode("latin-1", "replace") + b"\n")
        return b"".join(out)

    def _count(self, key: str) -> None:
        self.injected[key] = self.injected.get(key, 0) + 1

    # ---- protocol ----------------------------------------------------------------------------
    def _process(self, now: float) -> bytes:
        out: list[bytes] = []
        if self._busy_until is not None and now >= self._busy_until:  # the long command is done
            self._busy_until = None
            out.append(self._out(self._pending_reply))
            self._pending_reply = []
            self._exec_bytes = 0
        while self._busy_until is None and not self.halted:
            nl = self._rx.find(b"\n")
            cr = self._rx.find(b"\r", 0, nl if nl >= 0 else len(self._rx))
            nl = cr if cr >= 0 else nl
            if nl < 0:
                break
            raw = bytes(self._rx[:nl])
            del self._rx[: nl + 1]
            self._exec_bytes = len(raw) + 1
            replies, duration_s = self._line(raw[: MAX_CMD_SIZE - 1].decode("latin-1"))
            if self.machine.paused_for_operator is not None:  # M0/M1: wait for the user (M108)
                self._busy_until = math.inf
                self._busy_text = STR_BUSY_PAUSED_FOR_USER
                self._next_keepalive = now + self.keepalive_s
                self._pending_reply = replies
                break
            if duration_s > 0 and self.time_scale > 0:
                self._busy_until = now + duration_s * self.time_scale
                self._busy_text = STR_BUSY_PROCESSING
                self._next_keepalive = now + self.keepalive_s
                self._pending_reply = replies
                break
            out.append(self._out(replies))
            self._exec_bytes = 0
        return b"".join(out)

    def _error(self, kind: str, got: int = 0) -> list[str]:
        """gcode_line_error(): the error (``error_texts``' wording), Resend last_N+1, ok or RX drained."""
        self.errors_sent += 1
        texts = ERROR_TEXTS[self.error_texts]
        values = {"last": self.last_n, "n": self.last_n + 1, "got": got}
        lines = [texts[kind].format(**values), texts["resend"].format(**values)]
        if self.ok_after_resend:
            lines.append(STR_OK)
        else:
            self._rx.clear()  # Marlin 2.0.9+: while (read_serial() != -1) {}
        return lines

    def _line(self, line: str) -> tuple[list[str], float]:
        """One received line -> (reply lines, machine seconds it takes)."""
        f = self.faults
        command = line.split(";", 1)[0]  # ';' starts a comment: the rest is not stored
        command = command.lstrip(" ")
        if not command.strip():
            return [], 0.0
        numbered = command.startswith("N")
        if numbered:
            if f.lose and self._rng.random() < f.lose:
                self._count("lose")
                return [], 0.0
            if f.checksum and self._rng.random() < f.checksum:
                self._count("checksum")
                i = self._rng.randrange(len(command))
                repl = self._rng.choice([c for c in _CORRUPT_CHARS if c != command[i]])
                command = command[:i] + repl + command[i + 1 :]
            is_m110 = "M110" in command
            npos = 0
            if is_m110:
                second = command.find("N", 4)
                if second >= 0:
                    npos = second
            gcode_n = _strtol(command[npos + 1 :])
            if gcode_n != self.last_n + 1 and not is_m110:
                return self._error("line", gcode_n), 0.0
            star = command.rfind("*")
            if star < 0:
                return self._error("no_checksum"), 0.0
            if _strtol(command[star + 1 :]) != checksum(command[:star]):
                return self._error("checksum"), 0.0
            if f.resend and self._rng.random() < f.resend:
                self._count("resend")
                return self._error("checksum"), 0.0
            self.last_n = gcode_n
            if f.reset_at_line is not None and gcode_n == f.reset_at_line and not self._reset_done:
                self._reset_done = True
                self._count("reset")
                self.resets += 1
                self._boot()
                return list(BOOT_LINES), 0.0
            body = command[:star]
            space = body.find(" ")
            text = body[space + 1 :].strip() if space >= 0 else ""
            return self._execute(text, gcode_n)
        star = command.rfind("*")
        text = (command[:star] if star >= 0 else command).strip()
        return self._execute(text, None)

    def _ok(self, n: int | None) -> str:
        """ok_to_send(): plain ``ok``, or with ADVANCED_OK the line number and free planner/queue slots."""
        if not self.advanced_ok:
            return STR_OK
        # planner.moves_free() = BLOCK_BUFFER_SIZE - 1 - moves planned; BUFSIZE 4 (this model
        # parses each line as it arrives, so the command queue always has 3 free)
        free = self.block_buffer_size - 1 - len(self.planner)
        return f"{STR_OK}{'' if n is None else f' N{n}'} P{free} B3"

    def _m115(self) -> list[str]:
        """The M115 answer: the FIRMWARE_NAME line, then Marlin's Cap: lines (OctoPrint's and Marlin's)."""
        lines = [FIRMWARE_LINES[self.error_texts]]
        if self.error_texts in REPORTS_CAPABILITIES:
            caps = {"EEPROM": 0, "AUTOREPORT_TEMP": 0, "PROGRESS": 0, "PRINT_JOB": 1, "SDCARD": 0}
            caps |= {"EMERGENCY_PARSER": 1, "ADVANCED_OK": int(self.advanced_ok)}
            lines += [f"Cap:{k}:{v}" for k, v in caps.items()]
        return lines

    # ---- the planner and the machine ---------------------------------------------------------
    def _run_block(self) -> None:
        """The stepper finishes the oldest queued move (it deposits if a valve is open now)."""
        block = self.planner.popleft()
        self.machine.move_to(block.end_mm, block.feed_mm_s)
        self.ran.append(block.text)

    def _drain(self) -> None:
        """planner.synchronize(): every queued move runs, in order."""
        while self.planner:
            self._run_block()

    def _kill(self) -> None:
        """M112 / kill(): the planner is dropped unrun; valves closed, nozzle lifted (the model)."""
        self.lost_moves += [b.text for b in self.planner]
        self.planner.clear()
        for m in (self.machine, self.logic):
            m.resume_operator()  # kill() does not wait for the user
            m.execute("M112")
        self.ran.append("M112")
        self.halted = True

    def _quickstop(self) -> None:
        """M410: the queued moves are dropped; the parser's position becomes the machine's."""
        self.lost_moves += [b.text for b in self.planner]
        self.planner.clear()
        self.logic.position_mm = self.machine.position_mm
        self.ran.append("M410")

    def _execute(self, text: str, n: int | None) -> tuple[list[str], float]:
        f = self.faults
        word = text.split(" ", 1)[0].upper()
        if word == "M112":
            self._kill()
            self.executed.append(text)
            return [f"Error:{STR_ERR_KILLED}"], 0.0
        if word == "M110":  # the protocol layer already took the number
            return [self._ok(n)], 0.0
        if word in ("M108", "M410"):  # already acted on by the emergency parser
            self.executed.append(text)
            return [self._ok(n)], 0.0
        if word == "M115":  # report firmware info (and capabilities, EXTENDED_CAPABILITIES_REPORT)
            self.executed.append(text)
            return [*self._m115(), self._ok(n)], 0.0
        before = self.machine.clock_s
        planned = self.logic.position_mm
        try:  # the parser: a bad or impossible command is refused as it is queued
            reply = self.logic.execute(text)
        except CommandError as exc:
            if exc.kind == "unknown":
                return [f"echo:{exc}", self._ok(n)], 0.0
            return [f"Error:{exc}", self._ok(n)], 0.0
        self.logic.deposits.clear()  # the parser's copy deposits nothing
        self.executed.append(text)
        code = _code(text)
        if code in ("G0", "G1"):
            if self.logic.position_mm != planned:  # a zero-length move makes no block
                if len(self.planner) >= self.block_buffer_size - 1:  # full: wait for the oldest
                    self._run_block()
                self.planner.append(Block(text, self.logic.position_mm, self.logic.feed_mm_s))
        elif code not in _PARSER_ONLY:
            if code in SYNC_CODES and not (code in ("M18", "M84") and "S" in text.upper()[len(code) :]):
                self._drain()
            try:  # M42, M117 ... take effect as they are parsed, ahead of the queued moves
                self.machine.execute(text)
            except CommandError as exc:  # the parser took it, so the hardware must: a model bug
                raise RuntimeError(
                    f"virtual Marlin: machine refused {text!r} the parser took: {exc}"
                ) from exc
            self.ran.append(text)
        duration_s = max(0.0, self.machine.clock_s - before)
        if f.drop_ok and self._rng.random() < f.drop_ok:
            self._count("drop_ok")
            ok: list[str] = []
        else:
            ok = [self._ok(n)]
        if reply is None:
            return ok, duration_s
        if word == "M105":  # Marlin prints the temperatures on the ok line
            return ([f"{STR_OK} {reply}"] if ok else []), duration_s
        return [reply, *ok], duration_s


def _code(text: str) -> str:
    """The normalised command word of a line: "G1" for "g01 X1", "M0" for a pause message."""
    head = text.split(" ", 1)[0].upper()
    if len(head) > 1 and head[0] in "GM" and head[1:].isdigit():
        return f"{head[0]}{int(head[1:])}"
    return head


def _strtol(s: str) -> int:
    """C strtol(s, nullptr, 10): optional spaces and sign, then digits; 0 when there are none."""
    s = s.lstrip(" ")
    sign = 1
    if s[:1] in ("+", "-"):
        sign = -1 if s[0] == "-" else 1
        s = s[1:]
    digits = ""
    for ch in s:
        if ch not in "0123456789":
            break
        digits += ch
    return sign * int(digits) if digits else 0


def serve_marlin(profile: Profile, **kwargs):
    """Start a VirtualMarlin on a new pty; returns (server, firmware). ``server.path`` is the device."""
    from fab.virtual.pty import PtyServer

    fw = VirtualMarlin(profile, **kwargs)
    server = PtyServer(fw)
    server.start()
    return server, fw
