"""G-code serial driver (Marlin/RepRap hosts' protocol) over pyserial: numbered, checksummed, windowed.

How it streams (the reasoning, so the rules can be checked):

- ``N0 M110 N0`` first, then ``M115``: the firmware must name itself (``FIRMWARE_NAME``, and its
  ``Cap:`` lines) before its ``ok``, or the port is refused (PrinterIOError, exit 3: anything that
  answers ``ok`` to every line is not a printer). What it said is logged and in ``kind``.
- Every line goes out as ``N<n> <cmd>*<xor>``, where it can with no head XORing to 0 (``N0<n>``
  and/or two spaces after the number if needed): an overflow that cuts a line and runs the next
  one into it then fails the checksum instead of running as the cut line (``marlin_link.frame``).
- Window: the bytes of lines sent and not yet answered never exceed the firmware's receive
  buffer (``profile.connection.rx_buffer_bytes``), so its UART ring can never overflow. If the
  firmware's buffer is smaller than the profile says, lines sent behind others are lost and refused
  while lines alone are not: on that pattern the window halves (down to stop-and-wait), said once
  (``notify`` and the log, naming ``rx_buffer_bytes``). A line requested again twice then goes
  alone: the head of a line an overflow cut may spoil it each time, and alone it meets at most one.
- An ``ok`` with no line outstanding answers nothing; a few of them are a protocol fault.
- Each answer (``ok``, or a ``Resend:`` that refuses a line) settles the oldest line in flight;
  the firmware executes in order, so a lost ``ok`` only makes the bookkeeping conservative.
- Any ``Error:`` naming a checksum or a line number (Marlin's, Repetier's and OctoPrint's words:
  fab/printers/marlin_texts.py) is a communication error whose ``Resend:`` follows; the number in
  the ``Resend:`` is authoritative. Any other ``Error:`` is a fault naming the line it answers.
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

The protocol itself (numbering, window, resends, probes, replies) is the sans-I/O ``MarlinLink``
(fab/printers/marlin_link.py); this module is the port I/O, the handshake and the safe stop around it.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Iterable

import serial

from fab.errors import EXIT_INTERRUPTED, MachineFault, PrinterIOError, VoxfabError
from fab.printers.base import LogHook, Printer, Progress, ProgressCallback, Status
from fab.printers.gcode_host import GcodeHostView, valve_offs
from fab.printers.marlin_link import (  # noqa: F401  (SYNC_WORDS, frame, ...: importable from here too)
    _RESEND,
    MAX_LINE_BYTES,
    SYNC_WORDS,
    Execution,
    Fault,
    LinkError,
    MarlinLink,
    Note,
    Probing,
    Reset,
    Silent,
    StillPaused,
    WindowReduced,
    WindowRestored,
    frame,
    is_sync,
    line_name,
    program_commands,
    sync_words,
    xor_checksum,
)
from fab.printers.marlin_texts import FirmwareIdentity, parse_m115
from fab.printers.safety import ctrl_c_deferred
from fab.profiles import Profile

IDENTITY_GRACE_S = 0.5  # after an ok without FIRMWARE_NAME, how long the real M115 answer may take


class _Reset(Exception):
    """The firmware printed ``start``: it was reset."""


class _Fault(Exception):
    """The firmware refused a line or halted: its text, the wire line and program index it answers."""

    def __init__(self, text: str, n: int | None = None, index: int | None = None):
        super().__init__(text)
        self.n, self.index = n, index


class _Aborted(Exception):
    """The operator asked for an abort."""


class GcodeSerialPrinter(Printer):
    """A Marlin-like printer on a serial port or any pyserial URL (``/dev/ttyUSB0``, a pty, ``loop://``)."""

    reports_execution = True  # an ok means queued (Marlin's planner): on_executed says what has run
    logs_lines = True  # every line on the wire goes to ``log``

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
        self.identity: FirmwareIdentity | None = None  # what the firmware said to M115 at connect
        self._rxbuf = bytearray()
        self._state = "idle"
        self._last_error: str | None = None
        self._pause = threading.Event()
        self._abort = threading.Event()
        self._running = threading.Lock()
        self._host = GcodeHostView(profile)  # what the host knows of the machine, for status()
        # on_executed(program index, latest "; @" comment): each line once it is known EXECUTED,
        # i.e. once the ok of a later (or its own) synchronising command has come (SYNC_WORDS);
        # on_progress reports each ok (queued). The journal follows on_executed.
        self.on_executed: Callable[[int, str | None], None] | None = None
        self._link = MarlinLink(
            self.rx_buffer_bytes,
            self.resend_limit,
            timeout_s=self.timeout_s,
            max_probes=max_probes,
            resend_grace_s=resend_grace_s,
        )

    @property
    def stats(self) -> dict[str, int]:
        """Lines sent, resends, ignored resends, probes, garbled replies (since the driver was made)."""
        return self._link.stats

    @property
    def max_in_flight(self) -> int:
        """The most bytes ever in flight (never more than the firmware's receive buffer)."""
        return self._link.max_in_flight

    @property
    def kind(self) -> str:
        """The class name and, once connected, the firmware it found (for the ``connected:`` log line)."""
        name = type(self).__name__
        return f"{name} ({self.identity.describe()})" if self.identity is not None else name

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
        self._identify()

    def _identify(self) -> None:
        """``M115``: a printer names itself (``FIRMWARE_NAME``) before its ``ok``. An ``ok`` alone
        (a port that answers ok to anything) or no answer is refused: PrinterIOError, exit 3."""
        refusals, resets, silent, lines, oks = 0, 0, 0, [], 0
        while refusals <= self.resend_limit and resets <= self.max_probes:
            self._link.restart(0)  # unnumbered: the program still starts at N1 after the M110 N0
            self._write(b"M115\n")
            lines, oks, again, deadline = [], 0, "", time.monotonic() + self.timeout_s
            while time.monotonic() < deadline and oks < 3 and not again:
                for line in self._read_lines(min(0.1, max(0.0, deadline - time.monotonic()))):
                    text = line.strip()
                    if text.startswith("echo:busy") or text.startswith("busy:"):
                        deadline = time.monotonic() + self.timeout_s
                    elif text == "start" or _RESEND.match(text):
                        again = text  # reset, or the line was refused: ask again
                        break
                    elif text == "ok" or text.startswith("ok "):
                        oks += 1
                        found = parse_m115(lines)
                        if found is not None:
                            return self._identified(found)
                        # a nameless ok: a stale one (an earlier M110's) is followed at once by the
                        # real answer; a port that answers ok to anything has none to give
                        deadline = min(deadline, time.monotonic() + IDENTITY_GRACE_S)
                    else:
                        lines.append(text)
            found = parse_m115(lines)
            if found is not None:  # it named itself; its ok was lost on the wire
                return self._identified(found)
            if not again:
                if oks or silent >= self.max_probes:  # only oks (an ok flood), or silent throughout
                    break
                silent += 1  # no answer at all: a noisy link may have eaten it; ask again
                continue
            refusals += again != "start"
            resets += again == "start"
            if again == "start":
                self._sync()
            else:
                self._read_lines(0.05)  # the refusal's own ok, if the firmware sends one
        if resets > self.max_probes:
            raise PrinterIOError(f"{self.port!r} keeps resetting (it printed 'start' {resets} times at connect)")
        if refusals > self.resend_limit:
            raise PrinterIOError(
                f"M115 (the identity query) resent {self.resend_limit} times without success "
                "(connection.resend_limit); the serial link is too noisy"
            )
        got = f"got {lines[0][:40]!r}" if lines else ("it answered only 'ok'" if oks else "no answer")
        raise PrinterIOError(
            f"{self.port!r} does not identify itself: no FIRMWARE_NAME in its answer to M115 ({got}); "
            "not a Marlin-like printer (a port that answers 'ok' to anything is refused)"
        )

    def _identified(self, found: FirmwareIdentity) -> None:
        """Keep and report what the firmware said of itself (log; the operator's note if any)."""
        self.identity = found
        self._rxbuf.clear()
        text = f"firmware: {found.describe()}"
        self._note("!", text)
        if self.notify is not None:
            self.notify(text)

    def _sync(self, heard: list[str] | None = None) -> None:
        """``N0 M110 N0`` until an ``ok`` (M110 is accepted whatever the firmware's line number)."""
        heard = [] if heard is None else heard
        for _attempt in range(self.max_probes):
            self._link.restart(0)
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
        expect = 1 + self._link.probes_in_flight()
        for _attempt in range(self.max_probes + 3):
            self._link.restart(1)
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

    # ---- the streaming loop --------------------------------------------------------------------
    def _stream(
        self,
        commands: Iterable[tuple[str, int | None]],
        on_confirm: Callable[[int, int | None, str], None] | None = None,
        tolerant: bool = False,
    ) -> list[str]:
        """Send every command numbered and windowed; return when all are confirmed.

        ``on_confirm(n, program_index, command)`` runs for each confirmed line in order. With
        ``tolerant`` (the safe-stop sequence) firmware refusals are collected and returned.
        """
        link = self._link
        link.strict_oks = not tolerant  # stray oks never stop a safe stop
        link.start(commands, time.monotonic())
        refusals: list[str] = []
        while True:
            if self._abort.is_set() and not tolerant:
                raise _Aborted()
            link.expire(time.monotonic())
            # 1. fill the window -- once every answer read so far is reported (journaled): a host
            # that dies after sending has then recorded all but the bytes in flight
            self._report(on_confirm)
            if tolerant or not self._pause.is_set():
                data = link.next_bytes()
                if data:
                    self._write(data)
            # 2. report what is confirmed
            self._report(on_confirm)
            link.prune()
            if link.done:
                return refusals
            # 3. read and handle replies
            lines = self._read_lines(0.05 if link.busy or self._pause.is_set() else 0.0)
            now = time.monotonic()
            if lines:
                link.heard(now)
            for line in lines:
                self._on_event(link.receive(line, now), on_confirm, tolerant, refusals)
            # 4. an operator pause the firmware has reached: ask, then release it with M108
            self._ask_operator()
            # 5. silence with lines in flight: probe, then give up
            self._on_event(
                link.check_silence(time.monotonic(), self.operator is not None),
                on_confirm,
                tolerant,
                refusals,
            )

    def _ask_operator(self) -> None:
        """An M0 the firmware has reached: the operator answers (no: abort), M108 releases it."""
        message = self._link.pause_to_ask(time.monotonic())
        if message is None or self.operator is None:
            return
        self._note("!", f"operator pause: {message}")
        if not self.operator(message):
            raise _Aborted()
        self._link.release()
        self._link.heard(time.monotonic())

    def _report(self, on_confirm: Callable[[int, int | None, str], None] | None) -> None:
        if on_confirm is None:
            self._link.skip_confirmed()
            return
        for c in self._link.confirmed():
            on_confirm(c.n, c.index, c.command)

    def _on_event(self, event, on_confirm, tolerant: bool, refusals: list[str]) -> None:
        """Act on what the link said: log, raise, or collect a refusal (safe stop)."""
        if event is None:
            return
        if isinstance(event, Note):
            self._note("!", event.text)
        elif isinstance(event, Fault):
            if tolerant:
                refusals.append(event.text)
                return
            self._report(on_confirm)
            raise _Fault(event.text, event.n, event.index)
        elif isinstance(event, Reset):
            self._report(on_confirm)  # the oks read with the "start": they tell what was queued and run
            raise _Reset(event.text)
        elif isinstance(event, LinkError):
            raise PrinterIOError(event.text)
        elif isinstance(event, WindowRestored):
            self._note("!", event.text)
        elif isinstance(event, WindowReduced):
            self._note("!", event.text)
            if event.first and self.notify is not None:
                self.notify(event.text)  # once: the operator sees it, the log has every step
        elif isinstance(event, Probing):
            self._note("!", f"timeout: probing with M105 (probe {event.count})")
        elif isinstance(event, Silent):
            raise PrinterIOError(
                f"printer on {self.port!r} stopped answering: no reply for "
                f"{event.count} x {self.timeout_s:g} s (line {event.line})"
            )
        elif isinstance(event, StillPaused):
            raise PrinterIOError(
                f"printer on {self.port!r} stays paused after {event.count} x M108 "
                "(is Marlin's EMERGENCY_PARSER enabled?)"
            )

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
        comments = _comments(lines, start_at)
        execution = Execution(sync_words(self.profile))
        confirmed = 0

        def on_confirm(n: int, index: int | None, command: str) -> None:
            nonlocal confirmed
            if index is not None:
                confirmed += 1
                self._host.track(command)
            done = execution.confirm(index, command)  # sync: everything up to here has run
            if index is not None and on_progress is not None:
                on_progress(Progress(index, len(lines), confirmed, comments.get(index)))
            if self.on_executed is not None:
                for i in done:
                    self.on_executed(i, comments.get(i))

        self._link.check(commands)
        try:
            self._stream([*commands, ("M400", None)], on_confirm)
        except BaseException as exc:
            self._stopped(exc, execution.queued)
        self._state = "done"

    def _stopped(self, exc: BaseException, queued: list[int]) -> None:
        """The stream stopped on ``exc``: stop safely, then raise what the caller should see."""
        if isinstance(exc, _Aborted):
            self._safe_stop(reset=False)
            self._state = "aborted"
            raise VoxfabError(
                "print aborted by the operator; valves closed, nozzle lifted", EXIT_INTERRUPTED
            ) from None
        if isinstance(exc, _Reset):
            where = f"after line {self._index_of_acked()}"
            if queued:  # ok'd but not known run: a reset empties Marlin's planner
                where += f"; program lines {queued[0] + 1}..{queued[-1] + 1} were queued and may not have run"
            self._safe_stop(reset=True)
            self._state = "fault"
            msg = str(exc) or "printer reset (it printed 'start') mid-print"
            self._last_error = f"{msg} {where}; job stopped, valves closed"
            raise MachineFault(self._last_error) from None
        refused = _refused_line(exc) if isinstance(exc, _Fault) else ""  # before the stop renumbers
        self._safe_stop(reset=False)
        if isinstance(exc, _Fault):
            self._state = "fault"
            self._last_error = f"printer refused {refused}: {exc}; job stopped, valves closed"
            raise MachineFault(self._last_error) from None
        if isinstance(exc, PrinterIOError):
            self._state = "fault"
            self._last_error = str(exc)
            raise exc
        # a progress callback raised (Ctrl-C, a full journal disk, a prompt)
        self._state = "aborted"
        self._last_error = f"stopped: {type(exc).__name__}: {exc}"
        raise exc

    def _index_of_acked(self, ahead: int = 0) -> str:
        n = self._link.acked + ahead
        idx = self._link.index_of(n)
        return f"({line_name(idx)})" if idx is not None else f"(wire line N{n})"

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
            commands = self._host.safe_commands()
            if self._link.op_pause is not None:  # a pending M0 blocks the queue: release it first
                self._write(b"M108\n")
            if not reset:  # M410 (emergency parser: at once): drop the planner's queued moves, so
                self._write(b"M410\n")  # motion stops now, not after up to 15 more moves
            self._resync()
            problems = self._stream(((c, None) for c in commands), None, tolerant=True)
            self._resync()  # its answer comes after every safe line has been executed
            self._host.valves_open.clear()
        except (VoxfabError, _Reset, _Fault) as exc:
            problems.append(str(exc) or type(exc).__name__)
        for p in problems:
            self._note("!", f"safe stop: {p}")
        return problems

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
        offs = [c for c in self._host.safe_commands() if c in valve_offs(self.profile) or c.startswith("M42")]
        try:
            if self._link.op_pause is not None:
                offs.insert(0, "M108")  # a pending M0 would hold the valve lines back
            self._write("".join(f"{c}\n" for c in offs).encode("ascii"))
            time.sleep(valve_grace_s)
            self._write(b"M112\n")
        except PrinterIOError as exc:
            self._last_error = str(exc)
        self._host.valves_open.clear()
        self._state = "aborted"

    def status(self) -> Status:
        pos = self._host.position
        known = all(p is not None for p in pos)
        return Status(
            connected=self._ser is not None,
            state="paused" if self._state == "running" and self._pause.is_set() else self._state,
            position_mm=(pos[0], pos[1], pos[2]) if known else None,  # type: ignore[arg-type]
            tool=self._host.tool,
            valves_open=tuple(sorted(self._host.valves_open)),
            last_error=self._last_error,
            extra={
                **self.stats,
                "max_in_flight_bytes": self.max_in_flight,
                "window_bytes": self._link.window_bytes,
                "line": self._link.acked,
                **({"firmware": self.identity.name} if self.identity is not None else {}),
            },
        )


def _refused_line(exc: _Fault) -> str:
    """The line a refusal answers, as the operator counts it, with its wire number."""
    if exc.n is None:
        return "a line"
    if exc.index is None:
        return f"a driver command (wire line N{exc.n})"
    return f"{line_name(exc.index)} (wire line N{exc.n})"


def _comments(lines: list[str], start_at: int) -> dict[int, str | None]:
    """Program index -> the latest ``; @`` provenance comment at or before it (from ``start_at``)."""
    comments: dict[int, str | None] = {}
    latest: str | None = None
    for i, text in enumerate(lines):
        if text.lstrip().startswith("; @"):
            latest = text.strip()
        if i >= start_at:
            comments[i] = latest
    return comments
