"""G-code serial driver (Marlin/RepRap hosts' protocol) over pyserial: numbered, checksummed, windowed.

How it streams (the reasoning, so the rules can be checked):

- ``N0 M110 N0`` first; every line goes out as ``N<n> <cmd>*<xor>``.
- Window: the bytes of lines sent and not yet answered never exceed the firmware's receive
  buffer (``profile.connection.rx_buffer_bytes``), so its UART ring can never overflow.
- Each answer (``ok``, or a ``Resend:`` that refuses a line) settles the oldest line in flight;
  the firmware executes in order, so a lost ``ok`` only makes the bookkeeping conservative.
- Resends as OctoPrint's ``comm.py`` handles them: a ``Resend: n`` rewinds to ``n``; the further
  requests for ``n`` caused by lines that were already on the wire (``Line Number is not Last Line
  Number+1``) are ignored, up to the number of such lines; a line resent more than
  ``resend_limit`` times stops the job; a request for a line already confirmed means the firmware
  lost its state (a reset) and stops the job too. Whether the firmware follows ``Resend:`` with an
  ``ok`` (Marlin <= 2.0.x) or not (2.0.9+) is learnt at the first resend: that ``ok`` is swallowed,
  otherwise the ``Resend:`` itself counts as the answer (a "fake ok").
- Timeout: with lines in flight and nothing heard for ``timeout_s`` (``busy:`` keepalives count
  as heard) a numbered ``M105`` probe goes out; its ``ok T:`` answer confirms everything before it
  (a lost ``ok``), a lost line shows up as a line-number error and is resent. A silent, not busy
  firmware has consumed its buffer, so the window is reopened then. After ``max_probes``
  unanswered probes: PrinterIOError. ``timeout_s`` must exceed the firmware's keepalive interval
  (Marlin: 2 s); the shipped profiles use 5 s.
- Operator pause (``M0``/``M1``): nothing after it is sent; once every line before it is
  confirmed, ``operator(message)`` is asked; yes -> a numbered ``M108`` (Marlin's emergency parser
  ends the wait; sent again if it overtook the ``M0``), no -> abort. Without an operator callback
  the driver waits for the pause to be ended on the printer. Over-long messages are shortened to
  Marlin's 96-byte line (MAX_CMD_SIZE); any other over-long line is refused before sending.
- ``start`` mid-print is a reset: the job stops (valves off, lift) and MachineFault is raised.
- Executed is not ok'd: Marlin answers a G0/G1 once it is queued in its planner and runs M42 at
  once (MarlinFirmware/Marlin #3214). A line counts as executed only once the ok of a later (or its
  own) synchronising command (``SYNC_WORDS``: G4, G28, M0/M1, M400, M18/M84 without S, plus the
  profile's ``valve.sync_command``) has come. ``on_progress`` reports every ok (queued);
  ``on_executed(index, comment)`` every executed line, in order: the journal follows it, so a
  resume after a reset (planner lost) restarts at the first line not known to have run.
- The end of a program is ``M400`` (wait for moves). ``abort()`` = every tool's valve off, lift, M400;
  ``emergency_stop()`` = valves off then ``M112``.
- ``ok N<n> P.. B..`` (Marlin's ADVANCED_OK) settles every line up to ``n`` at once, so a lost
  ``ok`` costs nothing there.
- Reply lines with bytes outside printable ASCII are treated as garbled and ignored (logged).
"""

from __future__ import annotations

import os
import re
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass

import serial

from fab.errors import EXIT_INTERRUPTED, BadInput, MachineFault, PrinterIOError, VoxfabError
from fab.printers.base import Printer, Progress, ProgressCallback, Status
from fab.printers.safety import ctrl_c_deferred
from fab.profiles import Profile

LogHook = Callable[[str, str], None]  # (direction ">" sent | "<" received | "!" note, text)

_RESEND = re.compile(r"(?:Resend|rs)[: ]\s*N?:?(\d+)\s*\Z", re.IGNORECASE)
MAX_LINE_BYTES = 96  # Marlin's MAX_CMD_SIZE: a longer line loses its tail (and checksum)
_HISTORY_KEEP = 256  # confirmed lines kept for the log/status; resends only ever ask for unconfirmed ones
_PAUSE_WORDS = ("M0", "M1")  # operator pause: Marlin waits for the LCD button or M108
# Commands Marlin runs only once its planner is empty (planner.synchronize(): G4.cpp, G28.cpp,
# M0_M1.cpp, M400.cpp; M18/M84 without S: finish_and_disable()). Their ok means every line before
# them has been EXECUTED; a G0/G1's ok only means it was queued (MarlinFirmware/Marlin #3214).
SYNC_WORDS = frozenset({"G4", "G28", "M0", "M1", "M400", "M18", "M84"})
_MESSAGE_WORDS = ("M0", "M1", "M117")  # commands whose text may be shortened to fit a line
_ADVANCED_OK = re.compile(r"ok n(\d+)\b")
_MOVE_WORD = re.compile(r"([XYZ])([-+]?\d*\.?\d+)")
_PRINTABLE = re.compile(r"[\x20-\x7e]*\Z")
_PROTOCOL_ERRORS = {
    "line number is not last line number+1": "linenumber",
    "expected line": "linenumber",
    "checksum mismatch": "checksum",
    "no checksum with line number": "checksum",
    "no line number with checksum": "checksum",
}
_KNOWN_PREFIXES = ("ok", "start", "echo:", "error:", "resend", "rs ", "busy:", "wait", "//", "x:", "t:")


def xor_checksum(payload: str) -> int:
    """8-bit XOR of every byte of the payload (``N<n> <cmd>``), as the firmware checks it."""
    cs = 0
    for b in payload.encode("ascii"):
        cs ^= b
    return cs


def frame(n: int, command: str) -> bytes:
    """The wire form of one line: ``N<n> <cmd>*<cs>\\n``."""
    payload = f"N{n} {command}"
    return f"{payload}*{xor_checksum(payload)}\n".encode("ascii")


def program_commands(lines: list[str], start_at: int = 0) -> list[tuple[str, int]]:
    """(command, program index) for every line that goes on the wire: comments and blanks stay home."""
    out = []
    for i in range(start_at, len(lines)):
        cmd = lines[i].split(";", 1)[0].strip()
        if cmd:
            out.append((cmd, i))
    return out


@dataclass
class _InFlight:
    n: int
    nbytes: int
    probe: bool = False


class _Reset(Exception):
    """The firmware printed ``start``: it was reset."""


class _Fault(Exception):
    """The firmware refused a line or halted."""


class _Aborted(Exception):
    """The operator asked for an abort."""


def _line_name(index: int | None) -> str:
    """A program line as the operator counts it (1-based, as the CLI and the A3200 driver say it)."""
    return f"program line {index + 1}" if index is not None else "a driver command"


class GcodeSerialPrinter(Printer):
    """A Marlin-like printer on a serial port or any pyserial URL (``/dev/ttyUSB0``, a pty, ``loop://``)."""

    def __init__(
        self,
        profile: Profile,
        port: str | None = None,
        *,
        log: LogHook | None = None,
        timeout_s: float | None = None,
        max_probes: int = 3,
        boot_wait_s: float = 0.2,
        resend_grace_s: float = 0.5,
        operator: Callable[[str], bool] | None = None,
    ):
        conn = profile.connection
        self.profile = profile
        self.port = port if port is not None else conn.port
        self.baudrate = conn.baudrate
        self.timeout_s = timeout_s if timeout_s is not None else conn.timeout_s
        self.rx_buffer_bytes = conn.rx_buffer_bytes
        self.resend_limit = conn.resend_limit
        self.max_probes = max_probes
        self.boot_wait_s = boot_wait_s
        self.resend_grace_s = resend_grace_s
        self.log = log
        # answers an operator pause (M0): gets the message, returns True to go on, False to abort;
        # None: wait for the operator to continue on the printer itself
        self.operator = operator
        self._ser: serial.SerialBase | None = None
        self._rxbuf = bytearray()
        self._state = "idle"
        self._last_error: str | None = None
        self._pause = threading.Event()
        self._abort = threading.Event()
        self._running = threading.Lock()
        self._position: list[float | None] = [None, None, None]
        self._absolute = True
        self._valves_open: set[int] = set()
        self._tool = 0
        self.stats = {"sent": 0, "resends": 0, "ignored_resends": 0, "probes": 0, "garbled": 0}
        self.max_in_flight = 0
        # on_executed(program index, latest "; @" comment): each line once it is known EXECUTED,
        # i.e. once the ok of a later (or its own) synchronising command has come (SYNC_WORDS);
        # on_progress reports each ok (queued). The journal follows on_executed.
        self.on_executed: Callable[[int, str | None], None] | None = None
        self._ok_after_resend: bool | None = None
        self._advanced_ok = False  # the firmware numbers its oks (Marlin's ADVANCED_OK)
        self._reset_line_state(0)

    # ---- connection ----------------------------------------------------------------------------
    def connect(self) -> None:
        """Open the port and synchronise line numbers (M110); PrinterIOError if it is no printer."""
        if self._ser is not None:
            return
        if not self.port:
            raise PrinterIOError("no serial port: set connection.port in the profile or pass --port")
        try:
            self._ser = serial.serial_for_url(  # exclusive: a port another program holds is refused
                self.port, baudrate=self.baudrate, timeout=0.05, write_timeout=self.timeout_s, exclusive=True
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            code = getattr(exc, "errno", None)
            if "exclusively lock" in str(exc):
                reason = "exclusively lock"
            elif isinstance(code, int):
                reason = os.strerror(code)  # e.g. "No such file or directory", "Permission denied"
            else:
                reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            if "exclusively lock" in reason:
                reason = "the port is in use by another program (another voxfab print, a terminal, a host)"
            raise PrinterIOError(f"cannot open serial port {self.port!r}: {reason}") from None
        try:
            self._handshake()
        except BaseException:  # also Ctrl-C: a half-open port would skip the handshake next time
            self._close_port()
            raise
        self._state = "idle"

    def _handshake(self) -> None:
        """Wait briefly for ``start`` (boards reset when the port opens), then synchronise."""
        heard: list[str] = []
        deadline = time.monotonic() + self.boot_wait_s
        while time.monotonic() < deadline:
            lines = self._read_lines(deadline - time.monotonic())
            heard += lines
            if any(line.strip() == "start" for line in lines):
                heard += self._read_lines(0.05)  # the boot messages that follow "start"
                break
        self._sync(heard)

    def _sync(self, heard: list[str] | None = None) -> None:
        """``N0 M110 N0`` until an ``ok`` (M110 is accepted whatever the firmware's line number)."""
        heard = [] if heard is None else heard
        for _attempt in range(self.max_probes):
            self._reset_line_state(0)
            self._write(frame(0, "M110 N0"))
            deadline = time.monotonic() + self.timeout_s
            restart = False
            while time.monotonic() < deadline and not restart:
                for line in self._read_lines(min(0.1, max(0.0, deadline - time.monotonic()))):
                    heard.append(line)
                    text = line.strip()
                    if text == "ok" or text.startswith("ok "):
                        self._rxbuf.clear()
                        return
                    if text == "start":  # reset while we talked: our M110 may be lost
                        restart = True
                        break
                    if text.startswith("echo:busy") or text.startswith("busy:"):
                        deadline = time.monotonic() + self.timeout_s
        if not heard:
            raise PrinterIOError(
                f"no answer from {self.port!r} after {self.max_probes} x {self.timeout_s:g} s "
                f"(is a printer on this port, at {self.baudrate} baud?)"
            )
        sample = next((h for h in heard if h.strip()), heard[0])[:40]
        raise PrinterIOError(
            f"{self.port!r} answers but not as a Marlin-like printer (no 'ok' to M110; got {sample!r})"
        )

    def _resync(self) -> None:
        """After an interrupted stream: ``M110 N0`` and a numbered ``M105``. Answers to lines
        still in flight come first; the ``ok T:`` of the M105 marks the point where all are
        done (from a firmware without temperatures: a quiet spell after two oks)."""
        # earlier M105 probes still unanswered answer first, in order: ours is the last "ok T:"
        expect = 1 + sum(e.probe for e in (*self._ledger, *self._stale))
        for _attempt in range(self.max_probes + 3):
            self._reset_line_state(1)
            self._write(frame(0, "M110 N0") + frame(1, "M105"))
            deadline = time.monotonic() + self.timeout_s
            oks, refused, quiet_from, heard = 0, False, time.monotonic(), False
            while time.monotonic() < deadline:
                lines = self._read_lines(0.05)
                if not lines:
                    quiet = time.monotonic() - quiet_from > 0.2
                    if quiet and refused:
                        expect = 1
                        break  # our pair (or an old line) was refused: once all is quiet, again
                    if quiet and oks >= 2:
                        return
                    continue
                quiet_from, heard = time.monotonic(), True
                texts = [line.strip().lower() for line in lines]
                expect -= sum(t.startswith("ok") and "t:" in t for t in texts)
                if expect <= 0:
                    self._rxbuf.clear()
                    return
                if "start" in texts:
                    expect = 1
                    break  # reset meanwhile: say it again
                refused = refused or any(_RESEND.match(t) for t in texts)
                oks += sum(t == "ok" or t.startswith("ok ") for t in texts)
                if any(t.startswith("echo:busy") for t in texts):
                    deadline = time.monotonic() + self.timeout_s
            if not heard:
                break  # a whole timeout of silence: the link is dead, do not wait again
        raise PrinterIOError(f"printer on {self.port!r} did not answer M110/M105 after the stop")

    def close(self) -> None:
        self._close_port()
        self._state = "idle" if self._state not in ("aborted", "fault", "done") else self._state

    def _close_port(self) -> None:
        if self._ser is not None:
            try:
                self._ser.close()
            except (serial.SerialException, OSError):
                pass
            self._ser = None

    # ---- low-level I/O -------------------------------------------------------------------------
    def _note(self, direction: str, text: str) -> None:
        if self.log is not None:
            self.log(direction, text)

    def _write(self, data: bytes) -> None:
        assert self._ser is not None
        try:
            self._ser.write(data)
        except (serial.SerialException, OSError) as exc:
            raise PrinterIOError(f"lost the serial port {self.port!r}: {exc}") from None
        if self.log is not None:
            for line in data.decode("ascii").splitlines():
                self.log(">", line)

    def _read_lines(self, timeout_s: float) -> list[str]:
        """Lines received within ``timeout_s`` (returns as soon as at least one line is complete)."""
        ser = self._ser
        assert ser is not None
        deadline = time.monotonic() + max(0.0, timeout_s)
        while True:
            try:
                waiting = ser.in_waiting
                if waiting:
                    chunk = ser.read(waiting)
                else:
                    ser.timeout = max(0.0, min(0.05, deadline - time.monotonic()))
                    chunk = ser.read(1)
                    if chunk and ser.in_waiting:
                        chunk += ser.read(ser.in_waiting)
            except (serial.SerialException, OSError) as exc:
                raise PrinterIOError(f"lost the serial port {self.port!r}: {exc}") from None
            if chunk:
                self._rxbuf += chunk
            if b"\n" in self._rxbuf or time.monotonic() >= deadline:
                break
        if b"\n" not in self._rxbuf:
            return []
        *complete, rest = self._rxbuf.split(b"\n")
        self._rxbuf = bytearray(rest)
        out = []
        for raw in complete:
            text = raw.rstrip(b"\r").decode("latin-1")
            self._note("<", text)
            out.append(text)
        return out

    # ---- line bookkeeping ----------------------------------------------------------------------
    def _reset_line_state(self, last_n: int) -> None:
        self._wire: dict[int, bytes] = {}
        self._index: dict[int, int | None] = {}
        self._last_assigned = last_n
        self._send_n = last_n + 1
        self._acked = last_n
        self._reported = last_n
        self._pruned = last_n
        self._ledger: deque[_InFlight] = deque()
        self._stale: deque[_InFlight] = deque()
        self._in_flight = 0
        self._resend_n: int | None = None
        self._resend_delta = 0
        self._resend_count = 0
        self._resend_tries: dict[int, int] = {}
        self._last_comm_error: str | None = None
        self._swallow_ok = False
        self._await_mode_until: float | None = None
        self._quiet_since_resend = False  # nothing written since the last Resend was read
        self._probe_wanted = False
        self._probes_unanswered = 0
        self._probes: set[int] = set()  # line numbers that are M105 probes
        self._op_pause: tuple[int, str] | None = None  # (line number, message) of a pending M0
        self._op_asked = False
        self._release_wanted = False  # send M108: the operator has answered
        self._release_n = 0  # line number of the last M108 sent
        self._rereleases = 0

    def _assign(self, command: str, index: int | None) -> None:
        n = self._last_assigned + 1
        limit = min(self.rx_buffer_bytes, MAX_LINE_BYTES)
        word = command.split(" ", 1)[0].upper()
        if not command.isascii() or not _PRINTABLE.match(command):
            if word not in _MESSAGE_WORDS:
                raise BadInput(f"{_line_name(index)}: {command!r} has characters a firmware cannot take")
            command = "".join(c if " " <= c <= "~" else "?" for c in command)  # a display message
        wire = frame(n, command)
        while len(wire) > limit and word in _MESSAGE_WORDS and " " in command:
            command = command[:-1].rstrip()  # a shorter message on the printer's display
            wire = frame(n, command)
        if len(wire) > limit:
            what = "the firmware's receive buffer (connection.rx_buffer_bytes)"
            if limit == MAX_LINE_BYTES:
                what = "Marlin's line buffer (MAX_CMD_SIZE)"
            raise PrinterIOError(
                f"{_line_name(index)}: {len(wire)} bytes on the wire, more than {limit}, {what}"
            )
        self._wire[n] = wire
        self._index[n] = index
        self._last_assigned = n

    def _check_program(self, commands: list[tuple[str, int]]) -> None:
        """Refuse, before a byte is sent, a line no Marlin can take: BadInput naming the line."""
        limit = min(self.rx_buffer_bytes, MAX_LINE_BYTES)
        n_max = self._last_assigned + 2 * len(commands) + 10_000  # room for resends' probes
        for command, index in commands:
            word = command.split(" ", 1)[0].upper()
            if word in _MESSAGE_WORDS:
                continue  # shortened and cleaned to fit, a display text
            if not command.isascii() or not _PRINTABLE.match(command):
                raise BadInput(f"{_line_name(index)}: {command!r} has characters a firmware cannot take")
            size = len(frame(n_max, command))
            if size > limit:
                what = (
                    "Marlin's line buffer (MAX_CMD_SIZE)"
                    if limit == MAX_LINE_BYTES
                    else ("the firmware's receive buffer (connection.rx_buffer_bytes)")
                )
                raise BadInput(f"{_line_name(index)}: {size} bytes on the wire, more than {limit}, {what}")

    def _settle(self, entry: _InFlight) -> None:
        self._in_flight -= entry.nbytes
        self._acked = max(self._acked, entry.n)

    def _drop_stale(self) -> None:
        while self._stale:
            self._in_flight -= self._stale.popleft().nbytes

    # ---- the streaming loop --------------------------------------------------------------------
    def _stream(
        self,
        commands: Iterable[tuple[str, int | None]],
        on_confirm: Callable[[int, int | None], None] | None = None,
        tolerant: bool = False,
    ) -> list[str]:
        """Send every command numbered and windowed; return when all are confirmed.

        ``on_confirm(n, program_index)`` runs for each confirmed line in order. With ``tolerant``
        (the safe-stop sequence) firmware refusals are collected and returned instead of raised.
        """
        source: Iterator[tuple[str, int | None]] = iter(commands)

        def report() -> None:
            if on_confirm is not None:
                while self._reported < self._acked:
                    self._reported += 1
                    on_confirm(self._reported, self._index.get(self._reported))
            else:
                self._reported = self._acked

        exhausted = False
        refusals: list[str] = []
        last_heard = time.monotonic()
        while True:
            if self._abort.is_set() and not tolerant:
                raise _Aborted()
            now = time.monotonic()
            if self._await_mode_until is not None and now >= self._await_mode_until:
                self._await_mode_until = None
                self._ok_after_resend = False
                last_heard = now  # the wait was ours, not the firmware's silence
            # 1. fill the window -- once every answer read so far is reported (journaled): a host
            # that dies after sending has then recorded all but the bytes in flight
            report()
            if self._await_mode_until is None and (tolerant or not self._pause.is_set()):
                batch: list[bytes] = []
                while True:
                    if self._send_n > self._last_assigned:
                        if self._probe_wanted:
                            self._probe_wanted = False
                            self._assign("M105", None)
                            self._probes.add(self._last_assigned)
                        elif self._release_wanted:
                            self._release_wanted = False
                            self._assign("M108", None)
                            self._release_n = self._last_assigned
                        elif exhausted or self._op_pause is not None:
                            break  # nothing more, or nothing until the operator pause is over
                        else:
                            item = next(source, None)
                            if item is None:
                                exhausted = True
                                break
                            self._assign(*item)
                            if (
                                self._wire_command(self._last_assigned).split(" ", 1)[0].upper()
                                in _PAUSE_WORDS
                            ):
                                text = self._wire_command(self._last_assigned)
                                self._op_pause = (self._last_assigned, text.partition(" ")[2])
                                self._op_asked = False
                    probe = self._send_n in self._probes  # a resent probe is still a probe
                    wire = self._wire[self._send_n]
                    if self._in_flight and self._in_flight + len(wire) > self.rx_buffer_bytes:
                        break
                    self._ledger.append(_InFlight(self._send_n, len(wire), probe))
                    self._in_flight += len(wire)
                    self.max_in_flight = max(self.max_in_flight, self._in_flight)
                    batch.append(wire)
                    self._send_n += 1
                if batch:
                    self._quiet_since_resend = False
                    self._write(b"".join(batch))
                    self.stats["sent"] += len(batch)
            # 2. report what is confirmed
            report()
            while self._pruned < self._reported - _HISTORY_KEEP:  # a confirmed line is never resent
                self._pruned += 1
                self._wire.pop(self._pruned, None)
                self._index.pop(self._pruned, None)
            if exhausted and self._send_n > self._last_assigned and self._acked >= self._last_assigned:
                return refusals
            # 3. read and handle replies
            busy = self._ledger or self._stale or self._pause.is_set() or self._await_mode_until
            lines = self._read_lines(0.05 if busy else 0.0)
            if lines:
                last_heard = time.monotonic()
            for line in lines:
                try:
                    self._handle(line)
                except _Fault as exc:
                    if not tolerant:
                        report()
                        raise
                    refusals.append(str(exc))
                except _Reset:
                    report()  # the oks read with the "start": they tell what was queued and run
                    raise
            # 4. an operator pause the firmware has reached: ask, then release it with M108
            if self._op_pause is not None:
                pause_n, message = self._op_pause
                if self._acked >= pause_n:
                    self._op_pause = None  # the M0 finished
                    self._rereleases = 0
                elif not self._op_asked and self._acked >= pause_n - 1 and self._send_n > pause_n:
                    self._op_asked = True
                    if self.operator is not None:
                        self._note("!", f"operator pause: {message}")
                        if not self.operator(message):
                            raise _Aborted()
                        self._release_wanted = True
                    last_heard = time.monotonic()
            # 5. silence with lines in flight: probe, then give up
            on_operator = self._op_pause is not None and self._acked >= self._op_pause[0] - 1
            waiting = (self._ledger or self._stale) and not (on_operator and self.operator is None)
            silent = time.monotonic() - last_heard > self.timeout_s
            if waiting and on_operator and self._release_n > self._op_pause[0] and silent:
                # released, yet the M0 still holds: our M108 may have overtaken it (the
                # emergency parser acts on arrival). Release again rather than probe.
                self._rereleases += 1
                if self._rereleases > self.max_probes:
                    raise PrinterIOError(
                        f"printer on {self.port!r} stays paused after {self._rereleases} x M108 "
                        "(is Marlin's EMERGENCY_PARSER enabled?)"
                    )
                self._release_wanted = True
                last_heard = time.monotonic()
                continue
            if waiting and self._await_mode_until is None and silent:
                if self._probes_unanswered >= self.max_probes:
                    raise PrinterIOError(
                        f"printer on {self.port!r} stopped answering: no reply for "
                        f"{self._probes_unanswered + 1} x {self.timeout_s:g} s (line {self._acked + 1})"
                    )
                self._probes_unanswered += 1
                self.stats["probes"] += 1
                self._note("!", f"timeout: probing with M105 (probe {self._probes_unanswered})")
                self._probe_wanted = True
                # Silent, not busy (busy: would have been heard): the firmware has consumed every
                # byte it got, so the lines still booked as in flight no longer fill its buffer.
                # Lines sent before the last rewind have been drained or answered by now.
                for e in self._ledger:
                    e.nbytes = 0
                self._stale.clear()
                self._in_flight = 0
                last_heard = time.monotonic()

    def _handle(self, line: str) -> None:
        """One reply line from the firmware."""
        text = line.strip()
        if not text:
            return
        if not _PRINTABLE.match(text):
            self.stats["garbled"] += 1
            self._note("!", "garbled reply ignored")
            # it may have been an Error:/Resend: line whose ok comes next: do not count that ok
            # as a confirmation (at worst a real ok is missed, which a probe later makes up)
            if self._ok_after_resend is not False:
                self._swallow_ok = True
            if self._await_mode_until is not None:  # it may have been the ok we wait for: learn later
                self._await_mode_until = None
            return
        lower = text.lower()
        if self._await_mode_until is not None:  # the line after the first Resend tells the habit
            self._await_mode_until = None
            self._ok_after_resend = lower == "ok"
            if self._ok_after_resend:
                return  # that Resend's own ok
        if lower == "ok" and self._quiet_since_resend and self._ok_after_resend is False:
            # nothing was resent yet, so this ok can only be the Resend's own: the firmware does
            # send one after all (the grace period was too short on a loaded host)
            self._ok_after_resend = True
            self._quiet_since_resend = False
            return
        self._quiet_since_resend = False
        if lower == "ok" or lower.startswith("ok "):
            self._probes_unanswered = 0
            numbered = _ADVANCED_OK.match(lower)
            if numbered:  # ADVANCED_OK names the line: every line up to it was executed
                n = int(numbered.group(1))
                self._advanced_ok = True
                while self._ledger and self._ledger[0].n <= n:
                    self._settle(self._ledger.popleft())
                self._acked = max(self._acked, min(n, self._send_n - 1))
                self._drop_stale()
                return
            if self._swallow_ok:
                self._swallow_ok = False
                return
            if " t:" in f" {lower[3:]}" and any(e.probe for e in self._ledger):
                while self._ledger:  # the probe's answer: everything before it was executed
                    e = self._ledger.popleft()
                    self._settle(e)
                    if e.probe:
                        break
                self._drop_stale()
                return
            if self._ledger and not self._advanced_ok:  # with ADVANCED_OK a bare ok is an error's
                self._settle(self._ledger.popleft())
                self._drop_stale()  # the firmware answered a line sent after the stale ones
            return
        m = _RESEND.match(text)
        if not m:
            self._swallow_ok = False
        if m:
            self._probes_unanswered = 0
            self._on_resend(int(m.group(1)))
            return
        if lower == "start":
            raise _Reset()
        if lower.startswith("error:"):
            body = text[6:].strip()
            low = body.lower()
            for key, kind in _PROTOCOL_ERRORS.items():
                if low.startswith(key):
                    self._last_comm_error = kind
                    # A bare ok right after a protocol error can only be that error's own ok
                    # (Marlin <= 2.0.x), even if the Resend line between them arrives garbled:
                    # nothing is resent before a Resend is understood.
                    self._swallow_ok = self._ok_after_resend is not False
                    return
            raise _Fault(body)
        if lower.startswith("echo:unknown command"):
            raise _Fault(text[5:])
        if lower.startswith("echo:busy") or lower.startswith("busy:"):
            self._probes_unanswered = 0
            if "paused for user" in lower and self._op_pause is not None:
                if self._release_n > self._op_pause[0]:
                    self._release_wanted = True  # our M108 came before the M0 took effect: again
            return
        if not lower.startswith(_KNOWN_PREFIXES):
            self._note("!", "unrecognised reply ignored")

    def _on_resend(self, n: int) -> None:
        """A resend request (OctoPrint's rules, plus bytes-in-flight bookkeeping)."""
        last_error, self._last_comm_error = self._last_comm_error, None
        if self._ok_after_resend is None:
            self._await_mode_until = time.monotonic() + self.resend_grace_s
        self._swallow_ok = bool(self._ok_after_resend)
        if n == self._send_n and self._resend_n is None and n > self._last_assigned:
            return  # it got N-1 twice (a probe raced an answer): nothing to resend
        if (
            n == self._resend_n
            and self._stale
            and self._resend_count < self._resend_delta
            and last_error in ("linenumber", None)
        ):
            # an echo of a line that was on the wire before the first request: ignore it
            self._resend_count += 1
            self.stats["ignored_resends"] += 1
            if self._stale:
                self._in_flight -= self._stale.popleft().nbytes
            return
        if n <= self._acked:
            raise _Reset(f"printer asked again for line {n}, which it had confirmed: it lost its state")
        if n > self._send_n or n not in self._wire:
            raise PrinterIOError(
                f"printer requested line {n}, which was never sent (sent up to {self._send_n - 1})"
            )
        tries = self._resend_tries.get(n, 0) + 1
        self._resend_tries[n] = tries
        if tries > self.resend_limit:
            raise PrinterIOError(
                f"line {n} resent {self.resend_limit} times without success "
                f"(connection.resend_limit); the serial link is too noisy"
            )
        self.stats["resends"] += 1
        self._drop_stale()
        while self._ledger and self._ledger[0].n < n:  # executed; their oks were lost
            self._settle(self._ledger.popleft())
        if self._ledger:  # the refused line's answer
            e = self._ledger.popleft()
            self._in_flight -= e.nbytes
        self._stale = self._ledger  # on the wire before the rewind
        self._ledger = deque()
        self._acked = max(self._acked, n - 1)
        self._resend_delta = self._send_n - 1 - n
        self._resend_count = 0
        self._resend_n = n
        self._send_n = n
        # until we resend, the firmware waits for line n: an ok now can only be this Resend's own
        self._quiet_since_resend = True

    # ---- the Printer interface -----------------------------------------------------------------
    def run(self, lines: list[str], on_progress: ProgressCallback | None = None, start_at: int = 0) -> None:
        """Stream the program (then M400); on any failure stop safely and raise."""
        if self._ser is None:
            self.connect()
        if not self._running.acquire(blocking=False):
            raise PrinterIOError("a program is already running on this printer")
        try:
            self._run(lines, on_progress, start_at)
        finally:
            self._running.release()

    def _run(self, lines: list[str], on_progress: ProgressCallback | None, start_at: int) -> None:
        self._abort.clear()
        self._state = "running"
        self._last_error = None
        commands = program_commands(lines, start_at)
        comments: dict[int, str] = {}
        latest: str | None = None
        for i, text in enumerate(lines):
            if text.lstrip().startswith("; @"):
                latest = text.strip()
            if i >= start_at:
                comments[i] = latest  # type: ignore[assignment]
        words = sync_words(self.profile)

        def is_sync(command: str) -> bool:
            return _is_sync(command, words)

        confirmed = 0
        queued: list[int] = []  # program lines ok'd (queued) since the last synchronising ok

        def on_confirm(n: int, index: int | None) -> None:
            nonlocal confirmed
            command = self._wire_command(n)
            if index is not None:
                confirmed += 1
                self._track(command)
                queued.append(index)
                if on_progress is not None:
                    on_progress(Progress(index, len(lines), confirmed, comments.get(index)))
            if is_sync(command):  # everything up to here has run on the machine
                done = list(queued)
                queued.clear()
                if self.on_executed is not None:
                    for i in done:
                        self.on_executed(i, comments.get(i))

        self._check_program(commands)
        body: list[tuple[str, int | None]] = [*commands, ("M400", None)]
        try:
            self._stream(body, on_confirm)
        except _Aborted:
            self._safe_stop(reset=False)
            self._state = "aborted"
            raise VoxfabError(
                "print aborted by the operator; valves closed, nozzle lifted", EXIT_INTERRUPTED
            ) from None
        except _Reset as exc:
            where = f"after line {self._index_of_acked()}"
            if queued:  # ok'd but not known run: a reset empties Marlin's planner
                where += f"; program lines {queued[0] + 1}..{queued[-1] + 1} were queued and may not have run"
            self._safe_stop(reset=True)
            self._state = "fault"
            msg = str(exc) or "printer reset (it printed 'start') mid-print"
            self._last_error = f"{msg} {where}; job stopped, valves closed"
            raise MachineFault(self._last_error) from None
        except _Fault as exc:
            self._safe_stop(reset=False)
            self._state = "fault"
            self._last_error = (
                f"printer refused a line {self._index_of_acked(1)}: {exc}; job stopped, valves closed"
            )
            raise MachineFault(self._last_error) from None
        except PrinterIOError as exc:
            self._safe_stop(reset=False)
            self._state = "fault"
            self._last_error = str(exc)
            raise
        except BaseException as exc:  # a progress callback raised (Ctrl-C, a full journal disk, a prompt)
            self._safe_stop(reset=False)
            self._state = "aborted"
            self._last_error = f"stopped: {type(exc).__name__}: {exc}"
            raise
        self._state = "done"

    def _index_of_acked(self, ahead: int = 0) -> str:
        idx = self._index.get(self._acked + ahead)
        return f"({_line_name(idx)})" if idx is not None else f"(wire line N{self._acked + ahead})"

    def _wire_command(self, n: int) -> str:
        payload = self._wire[n].decode("ascii").rsplit("*", 1)[0]
        return payload.split(" ", 1)[1] if " " in payload else ""

    def _safe_commands(self) -> list[str]:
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
        z = self._position[2]
        # every nozzle safe_z above the plate (tools may sit lower than tool 0), within the travel
        zoff = max(0.0, max(t.offset_mm[2] for t in self.profile.tools))
        safe_z = min(self.profile.motion.z.max_mm, proc.safe_z_mm + zoff)
        if z is not None and self._absolute:
            if z < safe_z:
                cmds.append(f"G0 Z{safe_z:g} F{feed:g}")
        else:
            cmds += ["G91", f"G0 Z{proc.lift_height_mm:g} F{feed:g}", "G90"]
        cmds.append("M400")
        return cmds

    def _safe_stop(self, reset: bool) -> list[str]:
        """Best effort: quickstop (M410), valves off, lift, M400. Records (not raises) what goes wrong; a second
        Ctrl-C meanwhile is deferred (fab/printers/safety.py) so the stop runs to its end."""
        with ctrl_c_deferred(lambda text: self._note("!", text)):
            return self._safe_stop_now(reset)

    def _safe_stop_now(self, reset: bool) -> list[str]:
        if self._ser is None:
            return []
        problems: list[str] = []
        try:
            self._pause.clear()
            commands = self._safe_commands()
            if self._op_pause is not None:  # a pending M0 blocks the queue: release it first
                self._write(b"M108\n")
            if not reset:  # M410 (emergency parser: at once): drop the planner's queued moves, so
                self._write(b"M410\n")  # motion stops now, not after up to 15 more moves
            self._resync()
            problems = self._stream(((c, None) for c in commands), None, tolerant=True)
            self._resync()  # its answer comes after every safe line has been executed
            self._valves_open.clear()
        except (VoxfabError, _Reset, _Fault) as exc:
            problems.append(str(exc) or type(exc).__name__)
        for p in problems:
            self._note("!", f"safe stop: {p}")
        return problems

    def _track(self, command: str) -> None:
        """Follow position and valves from confirmed lines (for status())."""
        word = command.split(" ", 1)[0].upper()
        if word in ("G0", "G1"):
            for axis, value in _MOVE_WORD.findall(command):
                i = "XYZ".index(axis)
                if self._absolute:
                    self._position[i] = float(value)
                elif self._position[i] is not None:
                    self._position[i] = self._position[i] + float(value)  # type: ignore[operator]
        elif word == "G90":
            self._absolute = True
        elif word == "G91":
            self._absolute = False
        elif word == "G28":
            m = self.profile.motion
            self._position = [m.x.min_mm, m.y.min_mm, m.z.max_mm]
        for i, tool in enumerate(self.profile.tools):
            if command == tool.valve.on_command:
                self._valves_open.add(i)
                self._tool = i
            elif command == tool.valve.off_command:
                self._valves_open.discard(i)

    def pause(self) -> None:
        """Stop sending new lines (lines already sent finish)."""
        self._pause.set()

    def resume(self) -> None:
        self._pause.clear()

    def abort(self) -> None:
        """Valves off, lift, stop. From another thread during run(): run() stops and raises."""
        self._abort.set()
        self._pause.clear()
        if self._running.acquire(blocking=False):  # not running: do it here
            try:
                self._safe_stop(reset=False)
                self._state = "aborted"
            finally:
                self._running.release()

    def emergency_stop(self, valve_grace_s: float = 0.2) -> None:
        """Every valve off, then M112 (unnumbered: Marlin takes them whatever its line number).

        Marlin's emergency parser acts on M112 the moment it arrives, before queued lines, so the
        valve lines go first and get ``valve_grace_s`` to run. M112 halts the firmware until it
        is reset; it is not a safety-rated stop."""
        if self._ser is None:
            return
        self._abort.set()
        offs = [c for c in self._safe_commands() if c in _valve_offs(self.profile) or c.startswith("M42")]
        try:
            if self._op_pause is not None:
                offs.insert(0, "M108")  # a pending M0 would hold the valve lines back
            self._write("".join(f"{c}\n" for c in offs).encode("ascii"))
            time.sleep(valve_grace_s)
            self._write(b"M112\n")
        except PrinterIOError as exc:
            self._last_error = str(exc)
        self._valves_open.clear()
        self._state = "aborted"

    def status(self) -> Status:
        pos = self._position
        known = all(p is not None for p in pos)
        return Status(
            connected=self._ser is not None,
            state="paused" if self._state == "running" and self._pause.is_set() else self._state,
            position_mm=(pos[0], pos[1], pos[2]) if known else None,  # type: ignore[arg-type]
            tool=self._tool,
            valves_open=tuple(sorted(self._valves_open)),
            last_error=self._last_error,
            extra={**self.stats, "max_in_flight_bytes": self.max_in_flight, "line": self._acked},
        )


def sync_words(profile: Profile) -> frozenset[str]:
    """SYNC_WORDS plus the profile's valve sync commands (valve.sync_command)."""
    from fab.profiles import valve_sync_command

    extra = {valve_sync_command(profile, i) for i in range(len(profile.tools))} - {None}
    return SYNC_WORDS | {c.split(" ", 1)[0].upper() for c in extra if c}


def _is_sync(command: str, words: frozenset[str]) -> bool:
    """True for a command Marlin runs only after every queued move (M84 S<t> only sets a timeout)."""
    parts = command.upper().split()
    if not parts:
        return False
    head = parts[0]
    if len(head) > 1 and head[0] in "GM" and head[1:].isdigit():
        head = f"{head[0]}{int(head[1:])}"
    if head in ("M18", "M84") and any(p.startswith("S") for p in parts[1:]):
        return False
    return head in words


def _valve_offs(profile: Profile) -> set[str]:
    return {t.valve.off_command for t in profile.tools if t.valve.off_command}
