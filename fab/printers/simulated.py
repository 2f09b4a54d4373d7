"""The simulated printer: runs program text on the strict Machine model through a simulated link.

It stands in for a real machine in dry runs, tests and rehearsals. The host side (``run``) talks to a
simulated controller over a line-numbered link with checksummed replies, so injected faults
(fab/printers/faults.py) exercise real recovery: a lost or garbled reply is re-requested by sending
the same line number again (the controller replays its cached reply instead of executing twice), a
resend request resends, a stall is probed. A disconnect, a silent controller or a controller fault is
reported, and in every case the run ends with every valve closed and the nozzle lifted: the
simulated controller goes safe by itself when its host link is lost (the watchdog a real installation
needs in hardware), and the printer checks ``is_safe()`` before it returns or raises.
"""

from __future__ import annotations

import random
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from fab.errors import EXIT_INTERRUPTED, BadInput, MachineFault, PrinterIOError, VoxfabError
from fab.printers.base import Printer, Progress, ProgressCallback, Status
from fab.printers.faults import FaultPlan
from fab.printers.machine import CommandError, Deposit, Machine
from fab.profiles import Profile

OperatorCallback = Callable[[str], bool]  # message -> True to continue, False to abort
PROBES = 8  # unanswered probes of one line before the controller is declared silent


def _cs(text: str) -> int:
    c = 0
    for b in text.encode():
        c ^= b
    return c


def _frame(text: str) -> str:
    return f"{text}*{_cs(text)}"


def _unframe(raw: str) -> str | None:
    """The reply text if its checksum holds, else None (garbled)."""
    body, sep, cs = raw.rpartition("*")
    if not sep or not cs.isdigit() or _cs(body) != int(cs):
        return None
    return body


@dataclass
class LinkStats:
    """What the host saw on the simulated link."""

    sent: int = 0  # transmissions, including retries
    resends: int = 0  # resend requests honoured
    dropped: int = 0  # replies that never came
    garbled: int = 0  # replies that failed their checksum
    timeouts: int = 0  # waits that ran out (dropped replies and stalls)
    replays: int = 0  # duplicate lines answered from the controller's cache
    wait_s: float = 0.0  # simulated time spent waiting for replies that did not come


class _Silent(Exception):
    """No reply within the host's timeout."""


class _Disconnected(Exception):
    """The link is gone."""


class _Controller:
    """The controller end of the simulated link: line numbers, checksums, reply cache, faults."""

    def __init__(self, machine: Machine, faults: FaultPlan, rng: random.Random):
        self.machine = machine
        self.faults = faults
        self.rng = rng
        self.last_n = 0  # last line number accepted
        self.cached: list[str] = []  # replies to the last accepted line (replayed on a duplicate)
        self.stalled: set[int] = set()
        self.silent = False
        self.connected = True
        self.faulted: str | None = None
        self.replays = 0
        self.fault_done = False

    def host_lost(self) -> None:
        """Watchdog: the host link dropped, so close the valves and lift."""
        self.connected = False
        self.machine.safe_state()

    def receive(self, n: int, text: str, cs: int, index: int, corrupt: bool) -> list[str]:
        """Handle one transmission; returns the framed replies that are put on the wire."""
        if not self.connected:
            raise _Disconnected()
        if self.silent:
            raise _Silent()
        if corrupt or _cs(f"N{n} {text}") != cs:
            return self._send([f"rs {n}"])  # checksum mismatch: ask for the line again
        if n == self.last_n:  # a duplicate: the host missed our reply; do not execute again
            self.replays += 1
            return self._send(self.cached)
        if n != self.last_n + 1:
            return self._send([f"rs {self.last_n + 1}"])
        if self.faults.silent_at is not None and index >= self.faults.silent_at:
            self.silent = True
            raise _Silent()
        self.last_n = n
        if self.faulted is None and self.faults.fault_at == index and not self.fault_done:
            self.faulted = self.faults.fault_text
            self.fault_done = True  # the planned fault happens once
        if self.faulted is not None:
            self.cached = [f"fault {self.faulted}"]  # refuses every line until acknowledged
        else:
            try:
                reply = self.machine.execute(text, index)
                self.cached = [f"ok {reply}" if reply else "ok"]
            except CommandError as exc:
                self.cached = [f"err {exc}"]
        if self.faults.timeout_at == index and index not in self.stalled:
            self.stalled.add(index)  # stall once: the reply comes after the host has given up
            raise _Silent()
        return self._send(self.cached)

    def _send(self, replies: list[str]) -> list[str]:
        out = []
        for r in replies:
            framed = _frame(r)
            roll = self.rng.random()
            if roll < self.faults.drop_reply:
                continue
            if roll < self.faults.drop_reply + self.faults.garble:
                pos = self.rng.randrange(len(framed))
                framed = (
                    framed[:pos]
                    + chr((ord(framed[pos]) + 1 + self.rng.randrange(90)) % 128)
                    + framed[pos + 1 :]
                )
            out.append(framed)
        return out


class SimulatedPrinter(Printer):
    """A printer that runs programs on the Machine model, faster than real time.

    ``realtime`` > 0 paces the run to ``realtime`` times real speed (1.0 = real time) for rehearsals.
    ``operator`` answers operator pauses (M0 / MSGPAUSE): it gets the message and returns True to go
    on; without one, a simulated operator confirms after ``process.ink_swap_s`` simulated seconds.
    ``verify_header`` checks the program header against the profile before running (on by default).
    """

    acknowledges_faults = True  # a planned controller fault latches until acknowledge_faults()
    supports_realtime = True

    def __init__(
        self,
        profile: Profile,
        faults: FaultPlan | None = None,
        realtime: float = 0,
        *,
        operator: OperatorCallback | None = None,
        verify_header: bool = True,
        require_homing: bool = True,
    ):
        if not (isinstance(realtime, (int, float)) and 0 <= realtime < float("inf")):
            raise BadInput(
                f"realtime: must be a speed-up factor >= 0 (0 = as fast as possible), got {realtime!r}"
            )
        self.profile = profile
        self.faults = faults or FaultPlan()
        self.realtime = float(realtime)
        self.operator = operator
        self.verify_header = verify_header
        self.machine = Machine(profile, require_homing=require_homing, strict_moves=True)
        self.stats = LinkStats()
        self._rng = random.Random(self.faults.seed)
        self._controller = _Controller(self.machine, self.faults, self._rng)
        self._connected = False
        self._state = "idle"
        self._last_error: str | None = None
        self._abort = threading.Event()
        self._resume = threading.Event()
        self._resume.set()
        self._paused_valves: set[int] = set()
        self._lock = threading.RLock()
        self._n = 0  # last line number sent
        self.header = None

    # -- Printer interface ---------------------------------------------------------------------

    @property
    def deposits(self) -> list[Deposit]:
        """Every filament segment deposited so far (plate coordinates)."""
        return self.machine.deposits

    def connect(self) -> None:
        if not self._controller.connected:
            raise PrinterIOError("simulated printer: link is disconnected; make a new printer")
        self._connected = True

    def run(self, lines: list[str], on_progress: ProgressCallback | None = None, start_at: int = 0) -> None:
        """Run ``lines`` from ``start_at``; returns when done, raises VoxfabError otherwise, always safe."""
        if isinstance(lines, str):  # a whole program text
            lines = lines.split("\n")[:-1] if lines.endswith("\n") else lines.split("\n")
        if not all(isinstance(ln, str) for ln in lines):
            raise BadInput("program: lines must be text (str), one program line each")
        lines = [ln[:-1] if ln.endswith("\n") else ln for ln in lines]
        if not (isinstance(start_at, int) and 0 <= start_at <= len(lines)):
            raise BadInput(f"start_at: {start_at!r} is outside the program (0..{len(lines)})")
        if self.verify_header:
            from fab.emit.header import verify_program

            self.header = verify_program(lines, self.profile)
        if not self._connected:
            self.connect()
        self._abort.clear()
        self._state = "running"
        comment = None
        try:
            t0_wall = time.monotonic()
            t0_sim = self.machine.clock_s
            for i in range(start_at, len(lines)):
                self._wait_if_paused()
                if self._abort.is_set():
                    raise VoxfabError(
                        f"aborted by the operator before line {i + 1}", exit_code=EXIT_INTERRUPTED
                    )
                line = lines[i]
                self._transmit(i, line)
                self._operator_pause_if_any(i)
                stripped = line.strip()
                if stripped.startswith(("; @", "// @")):
                    comment = stripped
                if self.realtime > 0:
                    lag = (self.machine.clock_s - t0_sim) / self.realtime - (time.monotonic() - t0_wall)
                    if lag > 0:
                        self._abort.wait(lag)  # an abort from another thread cuts the wait short
                if on_progress is not None:
                    on_progress(Progress(i, len(lines), i + 1 - start_at, comment))
            self._state = "done"
        except _Disconnected:
            self._fail("fault", None)
            raise PrinterIOError(f"simulated printer: link disconnected at line {i + 1}") from None
        except _Silent:
            self._fail("fault", None)
            raise PrinterIOError(
                f"simulated printer: no answer to line {i + 1} after {PROBES} probes "
                f"({self.profile.connection.timeout_s:g} s timeout each)"
            ) from None
        except VoxfabError as exc:
            self._fail("aborted" if exc.exit_code == EXIT_INTERRUPTED else "fault", str(exc))
            raise
        except BaseException:
            self._fail("fault", "interrupted")
            raise
        finally:
            if self._state == "running":
                self._state = "fault"
            if not self.machine.is_safe() and self._controller.connected:
                self.machine.safe_state()  # end of job: valves off, nozzle up
            self._ensure_safe()

    def pause(self) -> None:
        """Hold between lines; open valves are closed (and reopened on resume) so no blob forms."""
        with self._lock:
            self._resume.clear()
            if self._state == "running":
                self._state = "paused"

    def resume(self) -> None:
        with self._lock:
            if self._state == "paused":
                self._state = "running"
            self._resume.set()

    def abort(self) -> None:
        """Stop at the next line, close every valve, lift the nozzle; safe to call any time, twice."""
        self._abort.set()
        self._resume.set()
        if self._state != "running":
            self.machine.safe_state()
            self._ensure_safe()
            if self._state in ("idle", "paused"):
                self._state = "aborted"

    def machine_position(self) -> tuple[float, float, float] | None:
        """The model machine's position once this printer has run lines; None for a fresh one.

        A fresh simulated printer (a new process) has no memory of an earlier job: there the plate
        log is the machine's memory, and its position would be the power-on one, not the job's.
        """
        if self._n == 0:
            return None
        return tuple(float(v) for v in self.machine.position_mm)  # type: ignore[return-value]

    def machine_valves_open(self) -> tuple[int, ...] | None:
        return tuple(sorted(self.machine.open_valves)) if self._n else None

    def status(self) -> Status:
        m = self.machine
        return Status(
            connected=self._connected,
            state=self._state,
            position_mm=m.position_mm,
            tool=m.active_tool,
            valves_open=tuple(sorted(m.open_valves)),
            last_error=self._last_error,
            extra={
                "clock_s": m.clock_s,
                "lines_executed": len(m.executed),
                "deposits": len(m.deposits),
                "paused_for_operator": m.paused_for_operator,
                "link": dict(vars(self.stats)),
            },
        )

    def close(self) -> None:
        if self._controller.connected:
            self.machine.safe_state()
        self._ensure_safe()
        self._connected = False

    def acknowledge_faults(self) -> None:
        """Clear a controller fault (the operator confirmed); the machine accepts lines again."""
        self._controller.faulted = None
        if self._state == "fault":
            self._state = "idle"

    # -- results -------------------------------------------------------------------------------

    def filaments(self) -> list[tuple]:
        """Deposits as (start_xyz, end_xyz, tool, ink) in plate coordinates (fab.decode's input)."""
        return [(d.start_xyz_plate, d.end_xyz_plate, d.tool, d.ink) for d in self.machine.deposits]

    def decode_levels(self, beams: Sequence) -> list[tuple[int, ...]]:
        """Levels per beam decoded from what was really deposited (fab.decode.decode_filaments)."""
        from fab.decode import decode_filaments

        return decode_filaments(self.filaments(), tuple(beams), self.profile)

    # -- internals -----------------------------------------------------------------------------

    def _transmit(self, index: int, text: str) -> None:
        """Send one line until the controller has accepted it exactly once; act on its reply."""
        n = self._n + 1
        cs = _cs(f"N{n} {text}")
        limit = self.profile.connection.resend_limit
        resends = probes = garbled = 0
        if self.faults.disconnect_at == index:
            self._controller.host_lost()
        while True:
            self.stats.sent += 1
            corrupt = self._rng.random() < self.faults.resend
            try:
                raw = self._controller.receive(n, text, cs, index, corrupt)
            except _Silent:
                raw = []
            replies = []
            for r in raw:
                body = _unframe(r)
                if body is None:
                    self.stats.garbled += 1
                else:
                    replies.append(body)
            self.stats.replays = self._controller.replays
            final = next((r for r in replies if r.split(" ", 1)[0] in ("ok", "err", "fault", "rs")), None)
            if final is None:
                self.stats.timeouts += 1
                wait = self.profile.connection.timeout_s
                self.stats.wait_s += wait
                self.machine.advance_clock(wait)
                if raw:  # garbled: the controller is there and answering; the link is noisy
                    probes = 0
                    garbled += 1
                    if garbled > limit:
                        raise PrinterIOError(
                            f"simulated printer: line {index + 1}: {garbled} replies garbled "
                            f"(connection.resend_limit {limit}); the link is too noisy"
                        )
                    continue  # the same line number again (a duplicate is answered from cache)
                self.stats.dropped += 1
                probes += 1
                if probes > PROBES:
                    raise _Silent()
                continue  # probe: the same line number again (a duplicate is answered from cache)
            probes = 0
            kind, _, rest = final.partition(" ")
            if kind == "rs":
                want = int(rest)
                if want == n + 1:  # it already has this line: our reply was lost
                    break
                if want != n:
                    raise PrinterIOError(
                        f"simulated printer: resend request for line {want} while sending {n}"
                    )
                resends += 1
                self.stats.resends += 1
                if resends > limit:
                    raise PrinterIOError(
                        f"simulated printer: line {index + 1} resent {limit} times, giving up"
                    )
                continue
            self._n = n
            if kind == "ok":
                return
            if kind == "err":
                raise MachineFault(f"line {index + 1} {text.strip()!r}: {rest}")
            raise MachineFault(f"controller fault at line {index + 1}: {rest}")
        self._n = n

    def _operator_pause_if_any(self, index: int) -> None:
        msg = self.machine.paused_for_operator
        if msg is None:
            return
        prev = self._state
        self._state = "paused"
        try:
            if self.operator is not None:
                if not self.operator(msg):
                    raise VoxfabError(
                        f"aborted by the operator at the pause on line {index + 1}: {msg}",
                        exit_code=EXIT_INTERRUPTED,
                    )
            else:
                self.machine.advance_clock(self.profile.process.ink_swap_s)
        finally:
            self._state = prev
        self.machine.resume_operator()

    def _wait_if_paused(self) -> None:
        if self._resume.is_set():
            return
        self._paused_valves = set(self.machine.open_valves)
        for t in sorted(self._paused_valves):
            self.machine.set_valve(t, False)
        self._resume.wait()
        if not self._abort.is_set():
            for t in sorted(self._paused_valves):
                self.machine.set_valve(t, True)
                self.machine.advance_clock(self.profile.process.start_dwell_s)
        self._paused_valves = set()

    def _fail(self, state: str, error: str | None) -> None:
        self._state = state
        if error is not None:
            self._last_error = error
        if self._controller.connected and not self._controller.silent:
            self.machine.safe_state()  # the host's safe stop: valves off, lift
        else:
            self._controller.host_lost()  # the controller's watchdog

    def _ensure_safe(self) -> None:
        if not self.machine.is_safe():
            raise AssertionError(
                f"simulated printer left unsafe: valves {sorted(self.machine.open_valves)}, "
                f"z {self.machine.position_mm[2]:.3f} mm < safe {self.machine.safe_z_mm:.3f} mm"
            )
