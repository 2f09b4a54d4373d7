"""Aerotech A3200 back end: AeroBasic lines over the ASCII command interface (pyserial URL or device).

One command at a time (the reply to line n arrives before line n+1 is sent), so every reply code
belongs to exactly one program line:

- ``%`` done; ``!`` the controller refused the line as invalid -> safe stop, MachineFault naming it;
- ``#`` fault -> ``~LASTERROR`` for the controller's text, safe stop, MachineFault carrying the text;
  the controller stays faulted until the operator confirms and the CLI calls ``acknowledge_faults()``
  (the only place ``ACKNOWLEDGEALL`` is ever sent);
- ``$`` (command timeout), no reply, a garbled reply or a lost link -> a probe, a safe stop as far as
  the link allows, PrinterIOError.

Safe stop = every tool's valve output off (``$DO[bit].X = 0``), ``ABORT X Y Z``, a straight lift to
the safe Z. At job start each dispenser gets its ink's pressure (psi, steady mode) through the
Ultimus driver. Reply format and commands: see fab/virtual/a3200.py (sources cited there).

Why immediate mode and not ``~INITQUEUE``: in queue mode the controller answers ``%`` when a line is
queued, and a fault surfaces lines later as a task error, so it could not be pinned to its line;
DIW moves are long next to a round trip (a few ms), so stop-and-wait costs little. The reply
timeout of each line is the link timeout plus the time the machine needs for it (move length /
feed, dwell, homing), so long moves are not mistaken for a dead link. While a move holds the link,
``abort()`` sends valves-off and ``ABORT`` over a second TCP connection at once.
"""

from __future__ import annotations

import re
import threading
from collections import deque
from collections.abc import Callable, Mapping

import serial

from fab.emit.dialect import AEROBASIC, dialect_of
from fab.errors import EXIT_INTERRUPTED, BadInput, MachineFault, PrinterIOError, VoxfabError
from fab.printers.aerotech_host import (
    HostView,
    _Garbled,
    _line_hook,
    _LinkLost,
    _NoReply,
    _num,
    _pause_regex,
    dispenser_ports,
    dispenser_pressures,
    drain_stale,
    query_faults,
    query_position,
    query_valves_open,
)
from fab.printers.base import LogHook, Printer, Progress, ProgressCallback, Status
from fab.printers.dispensers import LINK_ERRORS, UltimusDispenser, close_quietly, no_delay
from fab.printers.safety import ctrl_c_deferred, safe_z_mm
from fab.profiles import Profile

CODES = "%!#$"

PROBE = "~VERSION"
_TOOL = re.compile(r"//\s*tool T(\d+) -> T(\d+)\s*\Z")
_LONG_WAIT_S = 3600.0  # a pause the operator confirms on the controller's own display


class AerotechPrinter(Printer):
    """The A3200 driver behind the Printer interface.

    ``port``: pyserial URL (``socket://host:8000``) or device; default ``profile.connection.port``.
    ``dispenser_port``: a port (one dispenser), ``name=port,name=port`` or a mapping per dispenser
    name, ``"none"`` to skip pressures; default: the ports in ``profile.dispensers``.
    ``operator(message)`` (the Printer hook) answers a pause line instead of sending it: True goes
    on, False stops as Ctrl-C does; ``on_operator_pause(message)`` (returns once the operator has
    confirmed, raises to stop) is the older form of it. With neither the pause goes to the
    controller, which waits for its OK. ``log``: every line sent (``>``) and received (``<``), as
    ``log(direction, text)`` or, the older form, ``log("> text")``.
    """

    logs_lines = True
    acknowledges_faults = True  # a fault latches until ACKNOWLEDGEALL

    def __init__(
        self,
        profile: Profile,
        port: str | None = None,
        dispenser_port: str | Mapping[str, str] | None = None,
        *,
        timeout_s: float | None = None,
        on_operator_pause: Callable[[str], None] | None = None,
        log: Callable[[str], None] | None = None,
        verify_header: bool = True,
    ):
        if dialect_of(profile) is not AEROBASIC:
            raise BadInput(
                f"profile {profile.name}: dialect is {profile.dialect.name!r}, the A3200 needs aerobasic"
            )
        self.profile = profile
        self.port = port or profile.connection.port
        if not self.port:
            raise BadInput(f"profile {profile.name}: connection.port is not set and no --port was given")
        self.timeout_s = float(timeout_s if timeout_s is not None else profile.connection.timeout_s)
        self.dispenser_ports = dispenser_ports(profile, dispenser_port)
        self.on_operator_pause = on_operator_pause
        self.operator: Callable[[str], bool] | None = None
        self.log = log
        self.verify_header = verify_header
        self._ser: serial.SerialBase | None = None
        self._io = threading.RLock()
        self._abort = threading.Event()
        self._running = threading.Event()
        self._resume = threading.Event()
        self._resume.set()
        self._state = "idle"
        self._last_error: str | None = None
        self.version: str | None = None
        self.pressures_set: dict[str, float] = {}
        self.sent: deque[str] = deque(maxlen=1000)  # the last commands written, for diagnostics
        self._host = HostView(profile)  # what the host knows of the machine, for status()
        self.safe_z_mm = safe_z_mm(profile)
        self.settle_timeout_s = 4.0 * self.timeout_s  # machine_position: how long to wait for rest
        self._pause_re = _pause_regex(profile.dialect.pause)

    @property
    def log(self) -> LogHook | None:
        """The wire log hook (direction, text); set it to a (direction, text) or a ("> text") hook."""
        return self._log_hook

    @log.setter
    def log(self, hook: LogHook | Callable[[str], None] | None) -> None:
        self._log_hook = hook
        self._line_log = _line_hook(hook)

    def _pause_hook(self) -> Callable[[str], None] | None:
        """What answers a pause line: the operator (False stops as Ctrl-C does), or the older hook."""
        operator = self.operator
        if operator is None:
            return self.on_operator_pause

        def ask(message: str) -> None:
            if not operator(message):
                raise KeyboardInterrupt

        return ask

    # ---- configuration ------------------------------------------------------------------------------
    # ---- connection ---------------------------------------------------------------------------------
    @property
    def kind(self) -> str:
        """The class name and, once connected, what the controller answered to ~VERSION (the log)."""
        name = type(self).__name__
        return f"{name} (A3200 {PROBE}: {self.version})" if self.version else name

    def connect(self) -> None:
        if self._ser is not None:
            return
        self._open_port()
        try:
            drain_stale(self._ser, self.timeout_s)
            code, data = self._transact(PROBE, self.timeout_s)
        except _Garbled as exc:
            self.close()
            raise PrinterIOError(f"{self.port} answers, but not as an A3200 ASCII interface: {exc}") from None
        except PrinterIOError as exc:
            self.close()
            raise PrinterIOError(
                f"{self.port}: no A3200 answering ({exc}): wrong port, controller off, or the ASCII "
                "command interface not enabled?"
            ) from None
        except LINK_ERRORS as exc:  # the drain found the link gone
            self.close()
            raise PrinterIOError(f"cannot use A3200 port {self.port}: {exc}") from None
        except BaseException:  # Ctrl-C: a half-open link would skip the probe on the next connect
            self.close()
            raise
        if code != "%":
            self.close()
            raise PrinterIOError(
                f"{self.port}: answers {code + data!r} to {PROBE}, not an A3200 ASCII interface"
            )
        self.version = data
        self._check_faults()

    def _open_port(self) -> None:
        try:
            self._ser = serial.serial_for_url(
                self.port,
                baudrate=self.profile.connection.baudrate,
                timeout=self.timeout_s,
                write_timeout=self.timeout_s,
                exclusive=True,  # a serial port another program holds is refused (no effect on TCP)
            )
        except (*LINK_ERRORS, ValueError) as exc:
            self._ser = None
            reason = "the port is in use by another program" if "exclusively lock" in str(exc) else exc
            raise PrinterIOError(f"cannot open A3200 port {self.port}: {reason}") from None
        no_delay(self._ser)

    def _check_faults(self) -> None:
        """A controller that is already faulted is reported (state fault) and refuses to run."""
        try:
            fault = query_faults(self._transact, self.timeout_s, self.port)
        except PrinterIOError:
            self.close()
            raise
        if fault is not None:
            self._state = "fault"
            self._last_error = self._lasterror() or fault

    def close(self) -> None:
        with self._io:
            ser, self._ser = self._ser, None
            close_quietly(ser)

    # ---- wire -----------------------------------------------------------------------------------------
    def _transact(self, text: str, timeout_s: float) -> tuple[str, str]:
        """Send one command, read one reply line -> (code, data). PrinterIOError on timeout/garble/link."""
        with self._io:
            ser = self._ser
            if ser is None:
                raise PrinterIOError(f"A3200 at {self.port} is not connected")
            try:
                ser.timeout = timeout_s
                ser.write(text.encode("ascii") + b"\n")
                ser.flush()
                self.sent.append(text)
                if self._line_log:
                    self._line_log(f"> {text}")
                raw = ser.read_until(b"\n")
            except LINK_ERRORS as exc:
                raise _LinkLost(f"link to A3200 at {self.port} lost: {exc}") from None
            except UnicodeEncodeError:
                raise BadInput(f"line {text!r} is not ASCII") from None
        if self._line_log and raw:
            self._line_log(f"< {raw.decode('ascii', 'replace').rstrip()}")
        if not raw.endswith(b"\n"):
            if raw:
                raise _Garbled(f"incomplete reply {raw!r} to {text!r}")
            raise _NoReply(f"no reply to {text!r} within {timeout_s:g} s")
        try:
            line = raw.decode("ascii").rstrip("\r\n")
        except UnicodeDecodeError:
            raise _Garbled(f"garbled reply {raw!r} to {text!r}") from None
        if not line or line[0] not in CODES:
            raise _Garbled(f"garbled reply {raw!r} to {text!r}")
        return line[0], line[1:]

    def _lasterror(self) -> str | None:
        try:
            code, data = self._transact("~LASTERROR", self.timeout_s)
        except PrinterIOError:
            return None
        return data.strip() if code == "%" else None

    def _probe(self) -> bool:
        """After a timeout or garble: does the controller still answer? Drains stale replies."""
        try:
            with self._io:
                assert self._ser is not None
                self._ser.reset_input_buffer()
                self._transact(PROBE, self.timeout_s)
                return True
        except (PrinterIOError, AssertionError, *LINK_ERRORS):
            return False

    # ---- safe stop --------------------------------------------------------------------------------
    def _safe_stop(self) -> list[str]:
        """Valves off for every tool, ABORT, lift straight up to the safe Z; returns what failed.
        A second Ctrl-C meanwhile is deferred (fab/printers/safety.py) so the stop runs to its end."""
        with ctrl_c_deferred(lambda text: self._line_log(f"! {text}") if self._line_log else None):
            return self._safe_stop_now()

    def _safe_stop_now(self) -> list[str]:
        problems: list[str] = []

        def step(cmd: str, timeout_s: float) -> str | None:
            try:
                with self._io:
                    if self._ser is not None:
                        self._ser.reset_input_buffer()
                code, data = self._transact(cmd, timeout_s)
            except (PrinterIOError, *LINK_ERRORS) as exc:
                problems.append(f"{cmd}: {exc}")
                return None
            if code != "%":
                problems.append(f"{cmd}: controller answered {code}{data}")
                return None
            return data

        for bit, tool in sorted(self._host.valve_bits.items()):
            if step(f"$DO[{bit}].X = 0", self.timeout_s) is not None:
                self._host.open.discard(tool)
        step("ABORT X Y Z", self.timeout_s)
        z_txt = step("~STATUS (Z, ProgramPositionCommand)", self.timeout_s)
        try:
            z = float(z_txt) if z_txt is not None else self._host.pos[2]
        except ValueError:
            z = self._host.pos[2]
        if z is None or z < self.safe_z_mm - 1e-6:
            lift_s = self.timeout_s + 2.0 * self.profile.motion.z.max_mm / self.profile.process.z_speed_mm_s
            for cmd in ("G71", "G76", "G90"):
                step(cmd, self.timeout_s)
            self._host.feed_per_s, self._host.absolute = True, True
            if (
                step(f"G1 Z{_num(self.safe_z_mm)} F{_num(self.profile.process.z_speed_mm_s)}", lift_s)
                is not None
            ):
                self._host.pos[2] = self.safe_z_mm
        return problems

    def _reconnect(self) -> bool:
        """Reopen a lost link for the safe stop, only if the same controller answers on it.

        A device path can come back as another device (a re-enumerated USB port, a reused pty):
        the controller must answer the probe with the version it gave at connect.
        """
        self.close()
        try:
            self._open_port()
            code, data = self._transact(PROBE, self.timeout_s)
        except PrinterIOError:
            self.close()
            return False
        if code != "%" or data != self.version:
            self.close()
            return False
        return True

    def _stop_summary(self, problems: list[str]) -> str:
        if not problems:
            return f"stopped safely: valves closed, nozzle lifted to Z{_num(self.safe_z_mm)}"
        return "safe stop INCOMPLETE, check the machine: " + "; ".join(problems)

    def _fail_io(self, where: str, exc: PrinterIOError) -> PrinterIOError:
        """A link problem during a job: probe, reconnect if the link is gone, stop safely, report."""
        if isinstance(exc, _LinkLost):
            alive = self._reconnect()
        else:
            alive = self._probe()
        if alive:
            summary = self._stop_summary(self._safe_stop())
        else:
            summary = (
                "the link could not be re-established"
                if isinstance(exc, _LinkLost)
                else "controller does not answer the probe"
            ) + ": valve state unknown, check the machine"
        self._state = "aborted"
        self._last_error = f"{where}: {exc}"
        return PrinterIOError(f"{where}: {exc}; {summary}")

    # ---- job ----------------------------------------------------------------------------------------
    def run(self, lines: list[str], on_progress: ProgressCallback | None = None, start_at: int = 0) -> None:
        lines = [ln.rstrip("\r\n") for ln in lines]
        first = self._body_start(lines)
        if not 0 <= start_at <= len(lines):
            raise BadInput(f"start_at {start_at} is outside the program (0..{len(lines)})")
        self.connect()
        if self._state == "fault":
            raise MachineFault(
                f"A3200 at {self.port} has an unacknowledged fault: {self._last_error}; "
                "acknowledge it (voxfab asks) before printing"
            )
        self._abort.clear()
        self._running.set()
        self._state = "running"
        started = False  # a program line may have reached the controller
        try:
            self._set_pressures()
            started = True
            self._run_lines(lines, max(start_at, first), on_progress)
            if self._abort.is_set():
                raise self._aborted()
            problems = self._finish()
            if problems:
                raise PrinterIOError(f"{self.port}: program ended but " + self._stop_summary(problems))
            self._state = "done"
        except KeyboardInterrupt:
            self._state = "aborted"
            summary = self._stop_summary(self._safe_stop())
            raise VoxfabError(f"interrupted by the operator; {summary}", exit_code=EXIT_INTERRUPTED) from None
        except VoxfabError as exc:
            # the driver's own paths stop safely and leave "fault"/"aborted"; still running or paused
            # means a callback raised it (a progress or pause hook) or a dispenser failed before any
            # motion (nothing to stop then)
            if self._state in ("running", "paused"):
                if started:
                    self._safe_stop()
                self._state, self._last_error = "aborted", str(exc)
            raise
        except BaseException:  # a failing progress/pause callback (OSError, click's Abort): stop safely
            self._state = "aborted"
            self._safe_stop()
            raise
        finally:
            self._running.clear()

    def _run_lines(self, lines: list[str], start: int, on_progress: ProgressCallback | None) -> None:
        """Send every program line from ``start``, one at a time; comments stay home."""
        confirmed = 0
        comment: str | None = None
        for i in range(start, len(lines)):
            text = lines[i].strip()
            if not text or text.startswith("//"):
                m = _TOOL.match(text)
                if m:
                    self._host.tool = int(m.group(2))
                elif text.startswith("// @"):
                    comment = text
                continue
            self._wait_if_paused()
            if self._abort.is_set():
                raise self._aborted()
            self._program_line(i, text)
            confirmed += 1
            if on_progress is not None:
                on_progress(Progress(i, len(lines), confirmed, comment))

    def _program_line(self, i: int, text: str) -> None:
        """One program line: a pause the operator answers here, or a command for the controller."""
        pause = self._pause_re.match(text) if self._pause_re else None
        ask = self._pause_hook()
        if pause is not None and ask is not None:
            self._state = "paused"
            ask(pause.group(1))
            self._state = "running"
        elif pause is not None:
            self._line(i, text, _LONG_WAIT_S)
        else:
            self._line(i, text, self._host.expected_s(text, self.timeout_s))

    def _body_start(self, lines: list[str]) -> int:
        """Verify the header (profile, hashes) and return the index of the first body line."""
        if lines and lines[0].startswith("// voxfab program"):
            from fab.emit.header import HEADER_LINES, verify_program

            verify_program(lines, self.profile)
            return HEADER_LINES
        if self.verify_header:
            raise BadInput("program: no voxfab header (first line must be '// voxfab program 1')")
        return 0

    def _set_pressures(self) -> None:
        """Each dispenser: units psi, steady mode, its ink's pressure (before any motion)."""
        table = self.profile.dispensers or {}
        for name, psi in dispenser_pressures(self.profile, self.dispenser_ports).items():
            d = table[name]
            with UltimusDispenser(
                self.dispenser_ports[name], baudrate=d.baudrate, timeout_s=d.timeout_s, name=name
            ) as u:
                u.set_units_psi()
                u.set_steady_mode()
                u.set_pressure_psi(psi)
            self.pressures_set[name] = psi

    def _line(self, i: int, text: str, timeout_s: float) -> None:
        """Send program line i and handle its reply code; raises after a safe stop."""
        where = f"program line {i + 1} ({text!r})"
        with self._io:  # an abort() from another thread cannot slip between this check and the send
            if self._abort.is_set():
                raise self._aborted()
            try:
                code, data = self._transact(text, timeout_s)
            except PrinterIOError as exc:
                raise self._fail_io(where, exc) from None
        if code == "%":
            self._host.track(text)
            return
        if self._abort.is_set():  # the operator's abort stopped this command: report the abort
            raise self._aborted()
        if code == "#":
            err = self._lasterror() or "(~LASTERROR gave no text)"
            summary = self._stop_summary(self._safe_stop())
            self._state, self._last_error = "fault", err
            raise MachineFault(
                f"A3200 fault at {where}: {err}; {summary}; the controller stays faulted until the "
                "operator acknowledges it"
            )
        if code == "!":
            summary = self._stop_summary(self._safe_stop())
            self._state = "aborted"
            self._last_error = f"invalid command at {where}"
            raise MachineFault(f"A3200 rejected {where} as an invalid command ('!'); {summary}")
        # '$': the controller gave up on the command (CommandTimeout): its state is uncertain
        raise self._fail_io(where, PrinterIOError("the controller timed out executing it ('$')"))

    def _finish(self) -> list[str]:
        """End of program: make sure every valve is closed and the nozzle is up."""
        problems: list[str] = []
        for bit, tool in sorted(self._host.valve_bits.items()):
            if tool in self._host.open:
                code, data = self._transact(f"$DO[{bit}].X = 0", self.timeout_s)
                if code == "%":
                    self._host.open.discard(tool)
                else:
                    problems.append(f"$DO[{bit}].X = 0: {code}{data}")
        z = self._host.pos[2]
        if self._host.enabled and z is not None and z < self.safe_z_mm - 1e-6:
            problems += self._safe_stop()
        return problems

    def _aborted(self) -> VoxfabError:
        with self._io:
            summary = self._stop_summary(self._safe_stop())
        self._state = "aborted"
        return VoxfabError(f"print aborted by the operator; {summary}", exit_code=EXIT_INTERRUPTED)

    def _wait_if_paused(self) -> None:
        """Hold between lines while paused, but only where no valve is open (between filaments)."""
        if self._resume.is_set() or self._host.open:
            return
        self._state = "paused"
        while not self._resume.wait(0.05):
            if self._abort.is_set():
                break
        if not self._abort.is_set():
            self._state = "running"

    # ---- interface ---------------------------------------------------------------------------------
    def pause(self) -> None:
        """Hold at the next line boundary where no valve is open (between filaments)."""
        self._resume.clear()

    def resume(self) -> None:
        self._resume.set()
        if self._state == "paused":
            self._state = "running"

    def abort(self) -> None:
        """Stop now: valves off, ABORT, lift. A running job raises at its next line boundary.

        If a command is in flight (a long move holds the link until it is done) and the link is TCP,
        valves-off and ABORT go at once over a second connection (the ASCII interface serves several
        clients); a serial link has to wait for the move's reply first.
        """
        self._abort.set()
        self._resume.set()
        if self._ser is None:
            return
        if not self._io.acquire(timeout=0.05):
            if self.port.startswith("socket://"):
                self._side_stop()
            self._io.acquire()
        try:
            problems = self._safe_stop()
        finally:
            self._io.release()
        self._state = "aborted"
        if problems:
            self._last_error = self._stop_summary(problems)

    def _side_stop(self) -> None:
        """Valves off and ABORT over a second TCP connection, while the first waits on a move."""
        try:
            side = serial.serial_for_url(self.port, timeout=self.timeout_s, write_timeout=self.timeout_s)
        except (*LINK_ERRORS, ValueError):
            return
        try:
            no_delay(side)
            for cmd in [f"$DO[{bit}].X = 0" for bit in sorted(self._host.valve_bits)] + ["ABORT X Y Z"]:
                side.write(cmd.encode("ascii") + b"\n")
                side.read_until(b"\n")
                if self._line_log:
                    self._line_log(f"> {cmd} (second link)")
        except LINK_ERRORS:
            pass
        finally:
            close_quietly(side)

    def acknowledge_faults(self) -> None:
        """ACKNOWLEDGEALL: the CLI calls this only after the operator has confirmed."""
        self.connect()
        code, data = self._transact("ACKNOWLEDGEALL", self.timeout_s)
        if code != "%":
            raise MachineFault(
                f"A3200 refused ACKNOWLEDGEALL: {code}{data} {self._lasterror() or ''}".rstrip()
            )
        self._state = "idle"
        self._last_error = None

    def status(self) -> Status:
        pos = tuple(self._host.pos) if all(p is not None for p in self._host.pos) else None
        return Status(
            connected=self._ser is not None,
            state=self._state,
            position_mm=pos,  # type: ignore[arg-type]
            tool=self._host.tool,
            valves_open=tuple(sorted(self._host.open)),
            last_error=self._last_error,
            extra={"port": self.port, "version": self.version, "pressures_psi": dict(self.pressures_set)},
        )

    def machine_position(self) -> tuple[float, float, float] | None:
        """The controller's own position once the axes are at rest, or None if it cannot say
        (fab/printers/aerotech_host.query_position). The host-side position is set from it, so
        reply timeouts are right from the first line."""
        self.connect()
        pos = query_position(self._transact, self.timeout_s, self.settle_timeout_s)
        if pos is not None:
            self._host.pos = list(pos)
        return pos

    def machine_valves_open(self) -> tuple[int, ...] | None:
        """Tools whose valve bit is on in ``~STATUS (X, DigitalOutput)`` (None if not answered)."""
        if not self._host.valve_bits:
            return None
        self.connect()
        return query_valves_open(self._transact, self.timeout_s, self._host.valve_bits)
