"""A virtual Aerotech A3200 behind its ASCII command interface, on TCP or a pseudo-terminal.

What it follows of the real interface (sources: Aerotech's A3200 Help, "ASCII Command Interface",
as quoted by public drivers: the EPICS motor module's drvA3200Asyn.cc (Aerotech, Inc.),
reincas/NanoFactorySystem and hannesrobben/NanoFactorySystem_automated nanofactorysystem/aerobasic/
ascii.py, and A3200Controller drivers that use ~INITQUEUE / ~STATUS):

- a command is one line ended by the CommandTerminatingCharacter ``\\n`` (10);
- every reply is one line: a code character, then any returned data, then ``\\n``:
  ``%`` CommandSuccessCharacter (37), ``!`` CommandInvalidCharacter (33: the command could not be
  parsed), ``#`` CommandFaultCharacter (35: it parsed but failed to execute), ``$``
  CommandTimeOutCharacter (36: it did not finish within the CommandTimeout);
- after ``#`` the host sends ``~LASTERROR`` and gets ``%<error text>``;
- ``~STATUS (X, ProgramPositionCommand) (Z, DriveStatus) ...`` answers ``%v1 v2 ...``, one value per
  (axis-or-task, item) pair, space separated (EPICS polls AxisStatus, DriveStatus, AxisFault,
  ProgramPositionFeedback, ProgramPositionCommand, ProgramVelocityFeedback this way);
- ``~INITQUEUE [task]`` puts a task in queue mode, ``~STOPTASK [task]`` stops and resets it,
  ``~TASK n`` selects the task, ``~VERSION`` answers ``%MAJOR.MINOR.REVISION.BUILD``,
  ``~RESETCONTROLLER`` resets; ``ACKNOWLEDGEALL`` clears faults; ``ABORT <axes>`` stops motion.

AeroBasic program lines are executed strictly by fab.printers.machine.Machine: an unknown command or
a malformed word is ``!``; a move outside the travel is an axis fault ``#`` whose ``~LASTERROR`` text
reads like the controller's ("X axis: CW software limit fault (...)"). While faulted, until
``ACKNOWLEDGEALL``, the virtual controller accepts only what a safe stop needs (queries, outputs
off, ABORT, G90, a straight Z lift upwards); anything else is refused with ``#``. This interlock is
our model, stricter than a real controller, so a host that prints on after a fault is caught.

The virtual machine executes a command instantly (its clock is simulated), so queue mode behaves
like immediate mode here (``abort_stops_midway``: an ABORT that cuts a paced motion short leaves
the machine and that line's filament partway, for resume tests). Fault injection (seeded, counted over AeroBasic commands, 0-based): a
fault at line k, a timeout reply, a controller that goes silent, garbled replies, a dropped link.
"""

from __future__ import annotations

import dataclasses
import random
import re
import socket
import socketserver
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from fab.printers.machine import CommandError, Machine
from fab.profiles import Profile

SUCCESS = "%"
INVALID = "!"
FAULT = "#"
TIMEOUT = "$"
VERSION = "4.09.000.0142"  # what ~VERSION reports (an A3200 4.x style number)

# Status bits (A3200CommonStructures.h as used by drvA3200Asyn.cc / nanofactorysystem)
DRIVESTATUS_ENABLED = 0x00000001
DRIVESTATUS_IN_POSITION = 0x02000000
AXISSTATUS_HOMED = 0x00000001
AXISFAULT_POSITION_ERROR = 0x00000001
AXISFAULT_CW_SOFTWARE_LIMIT = 0x00000010
AXISFAULT_CCW_SOFTWARE_LIMIT = 0x00000020
TASKSTATE_IDLE = 2
TASKSTATE_PROGRAM_RUNNING = 4
TASKSTATE_ERROR = 8
TASKSTATE_QUEUE = 9

_AXES = "XYZ"
LOG_LIMIT = 200_000  # lines of received/replies kept for tests and diagnostics
_STATUS_PAIR = re.compile(r"\(\s*([A-Za-z0-9_]+)\s*,\s*([A-Za-z_]+)\s*\)")
_LIFT = re.compile(r"(?:G0?[01]|LINEAR)\s+Z(-?\d+(?:\.\d*)?|-?\.\d+)(?:\s+F\d+(?:\.\d*)?)?\Z", re.IGNORECASE)
_DO_OFF = re.compile(r"\$DO\[\d+\]\.X\s*=\s*0\Z")
_ABORT = re.compile(r"ABORT(?:\s+[XYZ])*\Z", re.IGNORECASE)


class DropConnection(Exception):
    """Raised by a handler to make the server close the link (injected disconnect)."""


@dataclass
class A3200Faults:
    """Seeded fault injection; line numbers count AeroBasic commands received (0-based)."""

    seed: int = 0
    fault_at: int | None = None  # that command faults (#) and is not executed
    fault_text: str = "X axis: Position Error fault (position error exceeded PositionErrorThreshold)"
    timeout_at: int | None = None  # that command is executed but answered $ (took too long)
    silent_from: int | None = None  # from that command on nothing is answered (hung controller)
    silent: bool = False  # never answers anything (wrong port, interface disabled)
    garble: float = 0.0  # probability a reply is replaced by line noise
    garble_at: int | None = None  # that command's reply is line noise
    drop_at: int | None = None  # the link drops when that command arrives (not executed)


@dataclass
class A3200State:
    """Interface-level state and a log for tests."""

    faulted: bool = False
    fault_text: str = ""  # the fault that latched the controller
    last_error: str = ""  # what ~LASTERROR answers
    axis_fault: dict[str, int] = field(default_factory=lambda: {a: 0 for a in _AXES})
    task: int = 1
    queue_mode: bool = False
    received: list[str] = field(default_factory=list)  # every line received, in order
    replies: list[str] = field(default_factory=list)  # every reply sent (without \n)
    acknowledged: int = 0  # ACKNOWLEDGEALL count
    aborts: int = 0
    commands: int = 0  # AeroBasic commands received (the fault injection counter)


class VirtualA3200:
    """The controller: feed(bytes) -> bytes (PtyServer handler) or handle_line(str) -> reply."""

    def __init__(
        self,
        profile: Profile,
        faults: A3200Faults | None = None,
        *,
        time_scale: float = 0.0,
        abort_stops_midway: bool = False,
    ):
        if not time_scale >= 0:
            from fab.errors import BadInput

            raise BadInput(f"time_scale must be >= 0, got {time_scale!r}")
        self.profile = profile
        self.faults = faults or A3200Faults()
        self.time_scale = float(time_scale)  # wall seconds per machine second before a reply (0: at once)
        # an ABORT that cuts a held motion leaves the machine (and the filament) where the motion was
        # at that moment (the fraction of the hold elapsed), as a real stage would; off: at its end
        self.abort_stops_midway = bool(abort_stops_midway)
        self.machine = Machine(profile)
        self.state = A3200State()
        self._rng = random.Random(self.faults.seed)
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._abort_gen = 0  # bumped by ABORT: a reply being held for a running motion gives up
        self._default = _Session(self)

    # ---- byte / line interface ------------------------------------------------------------------
    def __call__(self, data: bytes) -> bytes:
        return self.feed(data)

    def feed(self, data: bytes) -> bytes:
        """Bytes in, reply bytes out; raises DropConnection for an injected disconnect."""
        return self._default(data)

    def session(self) -> _Session:
        """A byte handler with its own line buffer, for one more client (TCP allows several)."""
        return _Session(self)

    def _feed_line(self, line: str) -> str | None:
        with self._lock:
            timed = self.time_scale > 0
            before = self.machine.clock_s if timed else 0.0
            gen = self._abort_gen
            start_mm, n_deps = self.machine.position_mm, len(self.machine.deposits)
            reply = self._handle(line)
            hold_s = (self.machine.clock_s - before) * self.time_scale if timed and reply == SUCCESS else 0.0
            if hold_s > 0:
                # the controller answers when the motion is done, unless an ABORT (from any client) stops it
                t0 = time.monotonic()
                if self._cond.wait_for(lambda: self._abort_gen != gen, timeout=hold_s):
                    self.state.last_error = f"Task {self.state.task}: motion aborted by ABORT"
                    reply = FAULT
                    self.state.replies[-1] = reply
                    if self.abort_stops_midway:
                        self._stop_midway(start_mm, n_deps, min(1.0, (time.monotonic() - t0) / hold_s))
        return reply

    def _stop_midway(self, start_mm, n_deps: int, fraction: float) -> None:
        """Put the machine and the line's deposits ``fraction`` of the way along its motion."""
        m = self.machine
        end_mm = m.position_mm

        def lerp(a, b):
            return tuple(a[i] + fraction * (b[i] - a[i]) for i in range(3))

        m.position_mm = lerp(start_mm, end_mm)
        for i in range(n_deps, len(m.deposits)):
            d = m.deposits[i]
            m.deposits[i] = dataclasses.replace(d, end_xyz_plate=lerp(d.start_xyz_plate, d.end_xyz_plate))

    def handle_line(self, line: str) -> str | None:
        """One command line (no terminator) -> the reply line (None when nothing is answered)."""
        with self._lock:
            return self._handle(line)

    # ---- dispatch --------------------------------------------------------------------------------
    def _handle(self, line: str) -> str | None:
        st = self.state
        st.received.append(line)
        if len(st.received) > LOG_LIMIT:  # a long rehearsal: keep the recent half of the log
            del st.received[: LOG_LIMIT // 2]
            del st.replies[: max(0, len(st.replies) - LOG_LIMIT // 2)]
        text = line.strip()
        f = self.faults
        k = None
        if text and not text.startswith("~"):
            k = st.commands
            st.commands += 1
            if f.drop_at is not None and k == f.drop_at:
                raise DropConnection(f"injected disconnect at command {k}")
        if f.silent or (f.silent_from is not None and k is not None and k >= f.silent_from):
            return None
        if f.silent_from is not None and st.commands > f.silent_from:
            return None  # a hung controller answers no queries either
        if k is not None and f.fault_at is not None and k == f.fault_at:
            reply = self._fault(f.fault_text, "X", AXISFAULT_POSITION_ERROR)
        elif text.startswith("~"):
            reply = self._interface(text)
        else:
            reply = self._aerobasic(text)
            if k is not None and f.timeout_at is not None and k == f.timeout_at:
                reply = TIMEOUT
        if (k is not None and f.garble_at == k) or (f.garble and self._rng.random() < f.garble):
            reply = self._noise()
        st.replies.append(reply)
        return reply

    def _noise(self) -> str:
        alphabet = "abcdefghijklmnopqrstuvwxyz0123456789@&*?^{}|"
        return "".join(self._rng.choice(alphabet) for _ in range(self._rng.randint(1, 12)))

    def _fault(self, text: str, axis: str | None = None, bits: int = 0) -> str:
        st = self.state
        if not st.faulted:
            st.fault_text = text
        st.faulted = True
        st.last_error = text
        if axis is not None:
            st.axis_fault[axis] |= bits
        return FAULT

    # ---- ~ interface commands -------------------------------------------------------------------
    def _interface(self, text: str) -> str:
        st = self.state
        words = text.split(None, 1)
        head = words[0].upper()
        arg = words[1].strip() if len(words) > 1 else ""
        if head == "~LASTERROR" and not arg:
            return SUCCESS + st.last_error
        if head == "~VERSION" and not arg:
            return SUCCESS + VERSION
        if head == "~STATUS":
            return self._status(arg)
        if head in ("~INITQUEUE", "~STOPTASK", "~TASK"):
            if arg and not (arg.isdigit() and 0 <= int(arg) <= 32):
                return INVALID
            if head == "~TASK":
                if not arg:
                    return INVALID
                st.task = int(arg)
            elif head == "~INITQUEUE":
                st.queue_mode = True
            else:
                st.queue_mode = False
            return SUCCESS
        if head == "~RESETCONTROLLER" and not arg:
            self.machine = Machine(self.profile)
            received = st.received
            self.state = A3200State(received=received)
            return SUCCESS
        return INVALID

    def _status(self, arg: str) -> str:
        pairs = _STATUS_PAIR.findall(arg)
        if not pairs or _STATUS_PAIR.sub("", arg).strip():
            return INVALID
        values = []
        for target, item in pairs:
            v = self._status_item(target.upper(), item.lower())
            if v is None:
                return INVALID
            values.append(v)
        return SUCCESS + " ".join(values)

    def _status_item(self, target: str, item: str) -> str | None:
        m, st = self.machine, self.state
        if target in _AXES:
            i = _AXES.index(target)
            if item in (
                "programpositioncommand",
                "programpositionfeedback",
                "positioncommand",
                "positionfeedback",
            ):
                return f"{m.position_mm[i]:.6f}"
            if item in ("programvelocityfeedback", "velocityfeedback", "velocitycommand"):
                return "0"
            if item == "drivestatus":
                bits = DRIVESTATUS_IN_POSITION | (DRIVESTATUS_ENABLED if target in m.enabled else 0)
                return str(bits)
            if item == "axisstatus":
                return str(AXISSTATUS_HOMED if target in m.homed else 0)
            if item == "axisfault":
                return str(st.axis_fault[target])
            if item == "digitaloutput":
                bits = {b for b, v in m.pins.items() if v}
                for t in m.open_valves:  # valve outputs are tracked as open valves by the machine
                    valve = self.profile.tools[t].valve
                    if valve.kind == "digital_output" and valve.output is not None:
                        bits.add(valve.output)
                return str(sum(1 << b for b in bits))
            return None
        if target.isdigit() and 0 <= int(target) <= 32:
            if item == "taskstate":
                if st.faulted:
                    return str(TASKSTATE_ERROR)
                return str(TASKSTATE_QUEUE if st.queue_mode else TASKSTATE_IDLE)
            if item == "taskerrorcode":
                return "1" if st.faulted else "0"
            return None
        return None

    # ---- AeroBasic --------------------------------------------------------------------------------
    def _aerobasic(self, text: str) -> str:
        st, m = self.state, self.machine
        if not text:
            return SUCCESS
        head = text.split()[0].upper()
        if head == "ACKNOWLEDGEALL":
            if text.upper() != "ACKNOWLEDGEALL":
                return INVALID
            st.faulted = False
            st.fault_text = ""
            st.axis_fault = {a: 0 for a in _AXES}
            st.acknowledged += 1
            if m.halted:  # a fault that killed the machine model: fresh state at the same place
                pos = m.position_mm
                self.machine = Machine(self.profile)
                self.machine.position_mm = pos
            return SUCCESS
        if head == "ABORT":
            if not _ABORT.match(text):
                return INVALID
            st.aborts += 1
            self._abort_gen += 1
            self._cond.notify_all()  # a motion whose reply is being held (time_scale > 0) stops
            return SUCCESS
        if st.faulted and not self._allowed_while_faulted(text):
            st.last_error = (
                f"Task {st.task}: command refused while a fault is active ({st.fault_text}); "
                "acknowledge with ACKNOWLEDGEALL"
            )
            return FAULT
        try:
            reply = m.execute(text)
        except CommandError as exc:
            if exc.kind in ("unknown", "syntax"):
                st.last_error = f"Task {st.task}: {exc}"
                return INVALID
            if exc.kind == "limit":
                axis = str(exc)[0] if str(exc)[:1] in _AXES else None
                bits = AXISFAULT_CW_SOFTWARE_LIMIT if " CW " in f" {exc} " else AXISFAULT_CCW_SOFTWARE_LIMIT
                return self._fault(str(exc), axis, bits)
            return self._fault(f"Task {st.task}: {exc}")
        if m.paused_for_operator is not None:
            # MSGPAUSE: the real controller holds the reply until the operator clicks OK on the
            # controller's display; the virtual operator confirms at once.
            m.resume_operator()
        return SUCCESS + (reply or "")

    def _allowed_while_faulted(self, text: str) -> bool:
        norm = " ".join(text.split())
        if _DO_OFF.match(norm) or norm.upper() in ("G90", "G71", "G76"):
            return True
        lift = _LIFT.match(norm)
        if lift:
            z = float(lift.group(1))
            return self.machine.absolute and z >= self.machine.position_mm[2] - 1e-9
        return False

    # ---- convenience for tests ----------------------------------------------------------------------
    @property
    def valves_open(self) -> set[int]:
        return set(self.machine.open_valves)

    def is_safe(self) -> bool:
        return self.machine.is_safe()


# ---------------------------------------------------------------------------------------------------
# Transports


class _Session:
    """One client's line buffer in front of the shared controller."""

    def __init__(self, controller: VirtualA3200):
        self.controller = controller
        self.buf = bytearray()

    def __call__(self, data: bytes) -> bytes:
        out = bytearray()
        self.buf += data
        while True:
            nl = self.buf.find(b"\n")
            if nl < 0:
                break
            raw, self.buf = bytes(self.buf[:nl]), self.buf[nl + 1 :]
            reply = self.controller._feed_line(raw.decode("ascii", "replace").rstrip("\r"))
            if reply is not None:
                out += reply.encode("ascii", "replace") + b"\n"
        return bytes(out)


class TcpServer:
    """Serve a byte handler (feed(bytes) -> bytes) on TCP 127.0.0.1:port (0 = ephemeral).

    One handler (one machine) for every connection, as a controller has one state whatever the
    link; a handler raising DropConnection closes that connection (an injected disconnect).
    """

    def __init__(self, handler, port: int = 0, host: str = "127.0.0.1"):
        self.handler = handler
        owner = self

        class _Conn(socketserver.BaseRequestHandler):
            def handle(self) -> None:
                sock: socket.socket = self.request
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                owner.connections += 1
                session = getattr(owner.handler, "session", None)
                feed = session() if session is not None else owner.handler
                while not owner._closing.is_set():
                    try:
                        data = sock.recv(65536)
                    except OSError:
                        return
                    if not data:
                        return
                    try:
                        out = feed(data)
                    except DropConnection:
                        owner.drops += 1
                        try:
                            sock.shutdown(socket.SHUT_RDWR)
                        except OSError:
                            pass
                        return
                    if out:
                        try:
                            sock.sendall(out)
                        except OSError:
                            return

        class _Server(socketserver.ThreadingTCPServer):
            allow_reuse_address = True
            daemon_threads = True

        self._closing = threading.Event()
        self.connections = 0
        self.drops = 0
        try:
            self._server = _Server((host, port), _Conn)
        except OSError as exc:
            from fab.errors import PrinterIOError

            raise PrinterIOError(f"cannot listen on {host}:{port}: {exc}") from None
        self.host, self.port = self._server.server_address[:2]
        self._thread: threading.Thread | None = None
        self._serving = False

    @property
    def url(self) -> str:
        return f"socket://{self.host}:{self.port}"

    def start(self) -> str:
        """Serve from a daemon thread; returns the pyserial URL ``socket://host:port``."""
        if self._thread is None:
            self._thread = threading.Thread(
                target=self._server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True
            )
            self._thread.start()
        return self.url

    def serve_forever(self) -> None:
        """Serve in the calling thread until close() (from another thread) or KeyboardInterrupt."""
        self._serving = True
        try:
            self._server.serve_forever(poll_interval=0.05)
        finally:
            self._serving = False
            self._server.server_close()

    def close(self) -> None:
        """Stop serving (idempotent)."""
        if self._closing.is_set():
            return
        self._closing.set()
        if self._thread is not None or self._serving:
            self._server.shutdown()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._server.server_close()

    def __enter__(self) -> TcpServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _PtyDropper:
    """Wraps a handler for PtyServer: an injected DropConnection closes the pty (link gone)."""

    def __init__(self, handler):
        self.handler = handler
        self.server = None

    def __call__(self, data: bytes) -> bytes:
        try:
            return self.handler(data)
        except DropConnection:
            if self.server is not None:
                self.server.close()
            return b""


def serve_pty(controller: VirtualA3200):
    """Serve the controller on a pseudo-terminal; returns (server, device path)."""
    from fab.virtual.pty import PtyServer

    wrapper = _PtyDropper(controller)
    server = PtyServer(wrapper)
    wrapper.server = server
    return server, server.start()


def serve_tcp(controller: VirtualA3200, port: int = 0, host: str = "127.0.0.1"):
    """Serve the controller on TCP; returns (server, ``socket://host:port``)."""
    server = TcpServer(controller, port=port, host=host)
    return server, server.start()


def serve(
    profile: Profile,
    *,
    transport: str = "pty",
    port: int = 0,
    faults: A3200Faults | None = None,
    time_scale: float = 0.0,
):
    """Make a virtual A3200 for ``profile`` and serve it; returns (server, address, controller).

    ``transport`` is ``pty`` (address = device path) or ``tcp`` (address = ``socket://127.0.0.1:port``).
    ``time_scale`` > 0 holds each reply for the motion's machine time x time_scale (1 = real time,
    for rehearsals; an ABORT from another TCP client cuts it short and the command answers ``#``,
    though the modelled machine has already reached the move's end: motion is instant here). The caller runs
    ``server.close()`` when done (or ``server.serve_forever()`` in the foreground).
    """
    controller = VirtualA3200(profile, faults, time_scale=time_scale)
    server, address = on_transport(
        transport, lambda: serve_pty(controller), lambda: serve_tcp(controller, port=port)
    )
    return server, address, controller


def on_transport(transport: str, pty: Callable[[], tuple], tcp: Callable[[], tuple]) -> tuple:
    """(server, address) from ``pty()`` or ``tcp()`` as ``transport`` names; BadInput otherwise."""
    if transport == "pty":
        return pty()
    if transport == "tcp":
        return tcp()
    from fab.errors import BadInput

    raise BadInput(f"transport: {transport!r} is not pty or tcp")
