"""The Marlin host line protocol as a sans-I/O object: numbering, checksums, window, resends, probes.

``MarlinLink`` does no I/O, starts no thread and reads no clock: the driver
(fab/printers/gcode_serial.py) feeds it every reply line (``receive(line, now)``), asks it for the
bytes to write (``next_bytes()``, never more than the firmware's receive buffer in flight), tells it
the time (``expire(now)``, ``check_silence(now, ...)``) and reads what it settled (``confirmed()``)
and the events it returns. The rules it follows are the ones documented at the top of
gcode_serial.py (OctoPrint's resend handling, ``busy:``, ADVANCED_OK, M105 probes, operator pause).
``Execution`` turns confirmations (queued) into executed lines via the synchronising commands.
"""

from __future__ import annotations

import re
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import NamedTuple

from fab.emit.dialect import GCODE
from fab.errors import BadInput, PrinterIOError
from fab.printers.marlin_texts import protocol_error_kind
from fab.printers.marlin_window import OverflowWatch, WindowReduced, WindowRestored
from fab.profiles import Profile

_RESEND = re.compile(r"(?:Resend|rs)[: ]\s*N?:?(\d+)\s*\Z", re.IGNORECASE)
MAX_LINE_BYTES = 96  # Marlin's MAX_CMD_SIZE: a longer line loses its tail (and checksum)
UNREQUESTED_OK_LIMIT = 2  # more bare oks than lines ever in flight: no printer's protocol does that
ALONE_AFTER_RESENDS = 2  # a line requested again this many times is then sent alone (see next_bytes)
HISTORY_KEEP = 256  # confirmed lines kept for the log/status; resends only ever ask for unconfirmed ones
PAUSE_WORDS = ("M0", "M1")  # operator pause: Marlin waits for the LCD button or M108
# Commands Marlin runs only once its planner is empty (planner.synchronize(): G4.cpp, G28.cpp,
# M0_M1.cpp, M400.cpp; M18/M84 without S: finish_and_disable()). Their ok means every line before
# them has been EXECUTED; a G0/G1's ok only means it was queued (MarlinFirmware/Marlin #3214).
SYNC_WORDS = GCODE.sync_words  # G4 G28 M0 M1 M400 M18 M84: the dialect's set
MESSAGE_WORDS = ("M0", "M1", "M117")  # commands whose text may be shortened to fit a line
_ADVANCED_OK = re.compile(r"ok n(\d+)\b")
_PRINTABLE = re.compile(r"[\x20-\x7e]*\Z")
_KNOWN_PREFIXES = ("ok", "start", "echo:", "error:", "resend", "rs ", "busy:", "wait", "//", "x:", "t:")


def xor_checksum(payload: str) -> int:
    """8-bit XOR of every byte of the payload (``N<n> <cmd>``), as the firmware checks it."""
    cs = 0
    for b in payload.encode("ascii"):
        cs ^= b
    return cs


def frame(n: int, command: str, max_bytes: int | None = None) -> bytes:
    """The wire form of one line: ``N<n> <cmd>*<cs>\\n``, made merge-proof where it can be.

    A receive-buffer overflow can cut a line and run the next one into it (``N95 G0 X69.5 Y`` +
    ``N97 G0 ...*19``); Marlin checks the first number and the last checksum, so the merge passes
    iff the cut-off head XORs to 0 (1 line in ~8 has such a head). A leading zero in the number
    (``N095``) and/or a second space after it, both skipped by Marlin's parser, give all but ~0.6 %
    of lines a form none of whose heads XORs to 0 (within ``max_bytes``; else the plain form)."""
    for zeros, spaces in ((0, 1), (1, 1), (0, 2), (1, 2)):
        payload = f"N{'0' * zeros}{n}{' ' * spaces}{command}"
        wire = f"{payload}*{xor_checksum(payload)}"
        if zeros + spaces > 1 and max_bytes is not None and len(wire) + 1 > max_bytes:
            break
        if _merge_proof(wire):
            return f"{wire}\n".encode("ascii")
    payload = f"N{n} {command}"
    return f"{payload}*{xor_checksum(payload)}\n".encode("ascii")


def _merge_proof(wire: str) -> bool:
    """No head of the line (a cut anywhere before its newline) XORs to 0."""
    cs = 0
    for b in wire.encode("ascii"):
        cs ^= b
        if cs == 0:
            return False
    return True


def program_commands(lines: list[str], start_at: int = 0) -> list[tuple[str, int]]:
    """(command, program index) for every line that goes on the wire: comments and blanks stay home."""
    out = []
    for i in range(start_at, len(lines)):
        cmd = lines[i].split(";", 1)[0].strip()
        if cmd:
            out.append((cmd, i))
    return out


def sync_words(profile: Profile) -> frozenset[str]:
    """SYNC_WORDS plus the profile's valve sync commands (valve.sync_command)."""
    from fab.profiles import valve_sync_command

    extra = {valve_sync_command(profile, i) for i in range(len(profile.tools))} - {None}
    return SYNC_WORDS | {c.split(" ", 1)[0].upper() for c in extra if c}


def is_sync(command: str, words: frozenset[str]) -> bool:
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


def line_name(index: int | None) -> str:
    """A program line as the operator counts it (1-based, as the CLI and the A3200 driver say it)."""
    return f"program line {index + 1}" if index is not None else "a driver command"


# ---- events ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Note:
    """Something for the log (a garbled or unknown reply that was ignored)."""

    text: str


@dataclass(frozen=True)
class Fault:
    """The firmware refused a line or halted (``Error:`` other than a protocol error): the text, and
    the wire line it answers (the oldest in flight: replies come in order) and its program index."""

    text: str
    n: int | None = None
    index: int | None = None


@dataclass(frozen=True)
class Reset:
    """The firmware lost its state: it printed ``start``, or asked again for a confirmed line."""

    text: str = ""


@dataclass(frozen=True)
class LinkError:
    """The link cannot go on (a resend of a line never sent, too many resends)."""

    text: str


@dataclass(frozen=True)
class Probing:
    """Silence with lines in flight: an M105 probe goes out (the ``count``-th unanswered one)."""

    count: int


@dataclass(frozen=True)
class Silent:
    """``count`` timeouts in a row without a reply: the firmware is gone (stuck at wire line ``line``)."""

    count: int
    line: int


@dataclass(frozen=True)
class StillPaused:
    """Released ``count`` times with M108 and the M0 still holds: the link cannot go on."""

    count: int


Event = Note | Fault | Reset | LinkError | Probing | Silent | StillPaused | WindowReduced | WindowRestored


class Confirmed(NamedTuple):
    """A wire line the firmware answered: its number, program index (None: a driver command), text."""

    n: int
    index: int | None
    command: str


@dataclass
class _InFlight:
    n: int
    nbytes: int
    probe: bool = False
    fill: int = 0  # bytes in flight since the last rewind, itself included, when it was sent
    after_rewind: bool = False  # the first line written after a rewind


class Execution:
    """Queued vs executed: a confirmed line has run once a later (or its own) sync command is ok'd."""

    def __init__(self, words: frozenset[str]):
        self.words = words
        self.queued: list[int] = []  # program lines ok'd (queued) since the last synchronising ok

    def confirm(self, index: int | None, command: str) -> list[int]:
        """Book one confirmed line; the program lines now known executed, in order."""
        if index is not None:
            self.queued.append(index)
        if not is_sync(command, self.words):
            return []
        done, self.queued = self.queued, []
        return done


class MarlinLink:
    """Line numbers, the byte window and the replies of one Marlin link (no I/O: see the module doc)."""

    def __init__(
        self,
        rx_buffer_bytes: int,
        resend_limit: int,
        *,
        timeout_s: float,
        max_probes: int,
        resend_grace_s: float,
    ):
        self.rx_buffer_bytes = rx_buffer_bytes
        self.resend_limit = resend_limit
        self.timeout_s = timeout_s
        self.max_probes = max_probes
        self.resend_grace_s = resend_grace_s
        self.stats = {
            "sent": 0, "resends": 0, "ignored_resends": 0, "probes": 0, "garbled": 0, "unrequested_oks": 0,
        }  # fmt: skip
        self.max_in_flight = 0
        self.window = OverflowWatch(rx_buffer_bytes)  # the byte window, halved on the overflow pattern
        self.strict_oks = True  # too many unrequested oks end the link (False: the safe stop goes on)
        self.ok_after_resend: bool | None = None  # Marlin <= 2.0.x follows Resend: with ok; learnt
        self.advanced_ok = False  # the firmware numbers its oks (Marlin's ADVANCED_OK)
        self._source: Iterator[tuple[str, int | None]] = iter(())
        self.exhausted = True
        self.last_heard = 0.0
        self.restart(0)

    # ---- state -------------------------------------------------------------------------------
    def restart(self, last_n: int) -> None:
        """Forget every line: the firmware's line number is ``last_n`` (after an M110)."""
        self._wire: dict[int, bytes] = {}
        self._index: dict[int, int | None] = {}
        self._text: dict[int, str] = {}  # each line's command as given (the wire's may have more spaces)
        self.last_assigned = last_n
        self.send_n = last_n + 1
        self.sent_max = last_n  # the highest line number ever written (a rewind lowers send_n only)
        self.acked = last_n
        self._reported = last_n
        self._pruned = last_n
        self._ledger: deque[_InFlight] = deque()
        self._stale: deque[_InFlight] = deque()
        self.in_flight = 0
        self._resend_n: int | None = None
        self._resend_delta = 0
        self._resend_count = 0
        self._resend_tries: dict[int, int] = {}
        self._last_comm_error: str | None = None
        self._swallow_ok = False
        self.await_mode_until: float | None = None
        self._quiet_since_resend = False  # nothing written since the last Resend was read
        self._probe_wanted = False
        self._probes_unanswered = 0
        self._probes: set[int] = set()  # line numbers that are M105 probes
        self.last_command_n = last_n  # the last line number that is not a probe (what done waits for)
        self.op_pause: tuple[int, str] | None = None  # (line number, message) of a pending M0
        self._op_asked = False
        self._release_wanted = False  # send M108: the operator has answered
        self.release_n = 0  # line number of the last M108 sent
        self._rereleases = 0

    def start(self, commands: Iterable[tuple[str, int | None]], now: float) -> None:
        """Stream ``commands`` ((command, program index or None)) from the next line number on."""
        self._source = iter(commands)
        self.exhausted = False
        self.last_heard = now

    def heard(self, now: float) -> None:
        """The firmware (or the operator) was heard from at ``now``: the silence timer restarts."""
        self.last_heard = now

    @property
    def window_bytes(self) -> int:
        """The byte window in use (the profile's rx_buffer_bytes until the overflow pattern; 0: stop-and-wait)."""
        return self.window.window_bytes

    @property
    def busy(self) -> bool:
        """Lines in flight, or waiting to learn the resend habit: replies are due."""
        return bool(self._ledger or self._stale or self.await_mode_until)

    @property
    def done(self) -> bool:
        """Every command of the stream sent and confirmed. Probes after the last command need no answer:
        each answer settles only up to the first probe booked (it cannot say which probe it answers),
        so with answers lost the probes booked would outnumber the answers forever."""
        return self.exhausted and self.send_n > self.last_assigned and self.acked >= self.last_command_n

    def probes_in_flight(self) -> int:
        """M105 probes sent and not answered (they answer first after a stop)."""
        return sum(e.probe for e in (*self._ledger, *self._stale))

    def command(self, n: int) -> str:
        """The command (no number, no checksum) of wire line ``n``, as it was given."""
        return self._text[n]

    def index_of(self, n: int) -> int | None:
        """The program index of wire line ``n`` (None: a driver command or forgotten)."""
        return self._index.get(n)

    # ---- sending -----------------------------------------------------------------------------
    def check(self, commands: list[tuple[str, int]]) -> None:
        """Refuse, before a byte is sent, a line no Marlin can take: BadInput naming the line."""
        limit = min(self.rx_buffer_bytes, MAX_LINE_BYTES)
        n_max = self.last_assigned + 2 * len(commands) + 10_000  # room for resends' probes
        for command, index in commands:
            word = command.split(" ", 1)[0].upper()
            if word in MESSAGE_WORDS:
                continue  # shortened and cleaned to fit, a display text
            if not command.isascii() or not _PRINTABLE.match(command):
                raise BadInput(f"{line_name(index)}: {command!r} has characters a firmware cannot take")
            size = len(frame(n_max, command))
            if size > limit:
                raise BadInput(
                    f"{line_name(index)}: {size} bytes on the wire, more than {limit}, {_what(limit)}"
                )

    def _assign(self, command: str, index: int | None) -> None:
        n = self.last_assigned + 1
        limit = min(self.rx_buffer_bytes, MAX_LINE_BYTES)
        word = command.split(" ", 1)[0].upper()
        if not command.isascii() or not _PRINTABLE.match(command):
            if word not in MESSAGE_WORDS:
                raise BadInput(f"{line_name(index)}: {command!r} has characters a firmware cannot take")
            command = "".join(c if " " <= c <= "~" else "?" for c in command)  # a display message
        wire = frame(n, command, limit)
        while len(wire) > limit and word in MESSAGE_WORDS and " " in command:
            command = command[:-1].rstrip()  # a shorter message on the printer's display
            wire = frame(n, command, limit)
        if len(wire) > limit:
            raise PrinterIOError(
                f"{line_name(index)}: {len(wire)} bytes on the wire, more than {limit}, {_what(limit)}"
            )
        self._wire[n] = wire
        self._index[n] = index
        self._text[n] = command
        self.last_assigned = n

    def _assign_next(self) -> bool:
        """Number the next line to go (probe, release, or the stream's next); False: none now."""
        if self._probe_wanted:
            self._probe_wanted = False
            self._assign("M105", None)
            self._probes.add(self.last_assigned)
            return True
        if self._release_wanted:
            self._release_wanted = False
            self._assign("M108", None)
            self.release_n = self.last_assigned
        elif self.exhausted or self.op_pause is not None:
            return False  # nothing more, or nothing until the operator pause is over
        else:
            item = next(self._source, None)
            if item is None:
                self.exhausted = True
                return False
            self._assign(*item)
            text = self.command(self.last_assigned)
            if text.split(" ", 1)[0].upper() in PAUSE_WORDS:
                self.op_pause = (self.last_assigned, text.partition(" ")[2])
                self._op_asked = False
        self.last_command_n = self.last_assigned
        return True

    def next_bytes(self, budget: int | None = None) -> bytes:
        """The framed lines to write now: as many as fit in ``budget`` bytes in flight (default: the
        firmware's receive buffer); a line alone on the wire always goes. Books them as in flight."""
        if self.await_mode_until is not None:
            return b""  # learning whether the firmware follows Resend: with ok: nothing goes meanwhile
        budget = self.window.window_bytes if budget is None else budget
        if self._resend_tries.get(self.send_n, 0) >= ALONE_AFTER_RESENDS:
            # refused again and again: the head of a line an overflow cut may be spoiling it each
            # time, and each burst behind it may leave another; alone, it meets at most one
            budget = 0
        batch: list[bytes] = []
        while True:
            if self.send_n > self.last_assigned and not self._assign_next():
                break
            wire = self._wire[self.send_n]
            if self.in_flight and self.in_flight + len(wire) > budget:
                break
            self.in_flight += len(wire)
            fill = self.in_flight - sum(e.nbytes for e in self._stale)  # a drained (2.0.9+) stale line holds none
            first = self._quiet_since_resend and not batch
            self._ledger.append(_InFlight(self.send_n, len(wire), self.send_n in self._probes, fill, first))
            self.sent_max = max(self.sent_max, self.send_n)
            self.max_in_flight = max(self.max_in_flight, self.in_flight)
            batch.append(wire)
            self.send_n += 1
        if not batch:
            return b""
        self._quiet_since_resend = False
        self.stats["sent"] += len(batch)
        return b"".join(batch)

    # ---- confirmations -----------------------------------------------------------------------
    def confirmed(self) -> Iterator[Confirmed]:
        """Each line settled since the last call, in order (consume it whole)."""
        while self._reported < self.acked:
            self._reported += 1
            n = self._reported
            yield Confirmed(n, self._index.get(n), self.command(n))

    def skip_confirmed(self) -> None:
        """Mark every settled line reported without looking at them (the safe-stop sequence)."""
        self._reported = self.acked

    def prune(self) -> None:
        """Forget confirmed lines beyond the history kept (a confirmed line is never resent)."""
        while self._pruned < self._reported - HISTORY_KEEP:
            self._pruned += 1
            self._wire.pop(self._pruned, None)
            self._index.pop(self._pruned, None)
            self._text.pop(self._pruned, None)

    def _settle(self, entry: _InFlight) -> None:
        self.in_flight -= entry.nbytes
        self.acked = max(self.acked, entry.n)

    def _drop_stale(self) -> None:
        while self._stale:
            self.in_flight -= self._stale.popleft().nbytes

    # ---- time --------------------------------------------------------------------------------
    def expire(self, now: float) -> None:
        """The grace period after the first Resend is over with no ``ok``: the firmware sends none."""
        if self.await_mode_until is not None and now >= self.await_mode_until:
            self.await_mode_until = None
            self.ok_after_resend = False
            self.last_heard = now  # the wait was ours, not the firmware's silence

    def pause_to_ask(self, now: float) -> str | None:
        """An operator pause the firmware has reached, not yet asked about: its message (once)."""
        if self.op_pause is None:
            return None
        pause_n, message = self.op_pause
        if self.acked >= pause_n:
            self.op_pause = None  # the M0 finished
            self._rereleases = 0
        elif not self._op_asked and self.acked >= pause_n - 1 and self.send_n > pause_n:
            self._op_asked = True
            self.last_heard = now
            return message
        return None

    def release(self) -> None:
        """The operator answered the pause: an M108 goes out next."""
        self._release_wanted = True

    def check_silence(self, now: float, operator_answers: bool) -> Event | None:
        """Silence with lines in flight for ``timeout_s``: release again, probe, or give up."""
        on_operator = self.op_pause is not None and self.acked >= self.op_pause[0] - 1
        waiting = (self._ledger or self._stale) and not (on_operator and not operator_answers)
        silent = now - self.last_heard > self.timeout_s
        if not (waiting and silent):
            return None
        if on_operator and self.release_n > self.op_pause[0]:  # type: ignore[index]
            # released, yet the M0 still holds: our M108 may have overtaken it (the emergency parser
            # acts on arrival). Release again rather than probe.
            self._rereleases += 1
            if self._rereleases > self.max_probes:
                return StillPaused(self._rereleases)
            self._release_wanted = True
            self.last_heard = now
            return None
        if self.await_mode_until is not None:
            return None
        if self._probes_unanswered >= self.max_probes:
            return Silent(self._probes_unanswered + 1, self.acked + 1)
        self._probes_unanswered += 1
        self.stats["probes"] += 1
        self._probe_wanted = True
        # Silent, not busy (busy: would have been heard): the firmware has consumed every byte it
        # got, so the lines still booked as in flight no longer fill its buffer. Lines sent before
        # the last rewind have been drained or answered by now.
        for e in self._ledger:
            e.nbytes = 0
        self._stale.clear()
        self.in_flight = 0
        self.last_heard = now
        return Probing(self._probes_unanswered)

    # ---- replies -----------------------------------------------------------------------------
    def receive(self, line: str, now: float) -> Event | None:
        """One reply line from the firmware; an event when it is more than bookkeeping."""
        text = line.strip()
        if not text:
            return None
        if not _PRINTABLE.match(text):
            return self._garbled()
        lower = text.lower()
        if lower.startswith(("echo:busy", "busy:")):  # a keepalive, at any line boundary: it says
            return self._other(text, lower)  # nothing of a Resend's ok or of an ok to swallow
        if self.await_mode_until is not None and not lower.startswith(_KNOWN_PREFIXES):
            self.await_mode_until = None  # noise, maybe that ok garbled into printable text: the
            return Note("unrecognised reply ignored")  # habit is learnt at a later Resend
        if self.await_mode_until is not None:  # the line after the first Resend tells the habit
            self.await_mode_until = None
            self.ok_after_resend = lower == "ok"
            if self.ok_after_resend:
                return None  # that Resend's own ok
        if lower == "ok" and self._quiet_since_resend and self.ok_after_resend is not True:
            # nothing was resent yet, so this ok can only be the Resend's own: the firmware does
            # send one after all (the grace period was too short on a loaded host, or not learnt)
            self.ok_after_resend = True
            self._quiet_since_resend = False
            return None
        self._quiet_since_resend = False
        if lower == "ok" or lower.startswith("ok "):
            return self._ok(lower)
        m = _RESEND.match(text)
        if m:
            self._probes_unanswered = 0
            return self._on_resend(int(m.group(1)), now)
        if lower.startswith(_KNOWN_PREFIXES):  # unrecognised: maybe the Resend between an error
            self._swallow_ok = False  # and its ok, garbled into printable text: that ok still comes
        return self._other(text, lower)

    def _garbled(self) -> Event:
        self.stats["garbled"] += 1
        # it may have been an Error:/Resend: line whose ok comes next: do not count that ok as a
        # confirmation (at worst a real ok is missed, which a probe later makes up)
        if self.ok_after_resend is not False:
            self._swallow_ok = True
        if self.await_mode_until is not None:  # it may have been the ok we wait for: learn later
            self.await_mode_until = None
        return Note("garbled reply ignored")

    def _ok(self, lower: str) -> Event | None:
        self._probes_unanswered = 0
        numbered = _ADVANCED_OK.match(lower)
        if numbered:  # ADVANCED_OK names the line: every line up to it was executed
            n = int(numbered.group(1))
            self.advanced_ok = True
            while self._ledger and self._ledger[0].n <= n:
                self.window.answered(self.stats["sent"], self._ledger[0].fill)
                self._settle(self._ledger.popleft())
            self.acked = max(self.acked, min(n, self.send_n - 1))
            self._drop_stale()
            return None
        if " t:" in f" {lower[3:]}" and any(e.probe for e in self._ledger):
            # the probe's answer (never an error's bare ok): everything before it was executed, and
            # an ok still expected after a garbled Error line would have come before it
            self._swallow_ok = False
            while self._ledger:
                e = self._ledger.popleft()
                self._settle(e)
                if e.probe:
                    break
            self._drop_stale()
            return None
        if self._swallow_ok:
            self._swallow_ok = False
            return None
        if self._ledger and not self.advanced_ok:  # with ADVANCED_OK a bare ok is an error's
            self.window.answered(self.stats["sent"], self._ledger[0].fill)
            self._settle(self._ledger.popleft())
            self._drop_stale()  # the firmware answered a line sent after the stale ones
        elif not self._ledger and not self._stale and not self.advanced_ok:
            return self._unrequested()
        return None

    def _unrequested(self) -> Event:
        """An ok with no line outstanding: it answers nothing; a few of them are a protocol fault."""
        self.stats["unrequested_oks"] += 1
        if self.strict_oks and self.stats["unrequested_oks"] > UNREQUESTED_OK_LIMIT:
            return LinkError(
                f"the port answered 'ok' {self.stats['unrequested_oks']} times with no line outstanding "
                "(a protocol fault: a second host on the port, or no G-code printer)"
            )
        return Note("'ok' with no line outstanding ignored")

    def _other(self, text: str, lower: str) -> Event | None:
        """Neither ok nor Resend: start, Error:, busy:, unknown command, or noise."""
        if lower == "start":
            return Reset()
        if lower.startswith("error:"):
            body = text[6:].strip()
            kind = protocol_error_kind(body)  # any text naming a checksum or a line number
            if kind is not None:
                self._last_comm_error = kind
                # A bare ok right after a protocol error can only be that error's own ok
                # (Marlin <= 2.0.x), even if the Resend line between them arrives garbled:
                # nothing is resent before a Resend is understood.
                self._swallow_ok = self.ok_after_resend is not False
                return None
            return self._fault(body)
        if lower.startswith("echo:unknown command"):
            return self._fault(text[5:])
        if lower.startswith("echo:busy") or lower.startswith("busy:"):
            self._probes_unanswered = 0
            if "paused for user" in lower and self.op_pause is not None:
                if self.release_n > self.op_pause[0]:
                    self._release_wanted = True  # our M108 came before the M0 took effect: again
            return None
        if not lower.startswith(_KNOWN_PREFIXES):
            return Note("unrecognised reply ignored")
        return None

    def _fault(self, body: str) -> Fault:
        """The refusal answers the oldest line in flight (the firmware answers in order)."""
        n = self._ledger[0].n if self._ledger else (self.acked + 1 if self.acked < self.sent_max else None)
        return Fault(body, n, self._index.get(n) if n is not None else None)

    def _on_resend(self, n: int, now: float) -> Event | None:
        """A resend request (OctoPrint's rules, plus bytes-in-flight bookkeeping)."""
        last_error, self._last_comm_error = self._last_comm_error, None
        if self.ok_after_resend is None:
            self.await_mode_until = now + self.resend_grace_s
        self._swallow_ok = bool(self.ok_after_resend)
        if n == self.send_n and self._resend_n is None and n > self.last_assigned:
            return None  # it got N-1 twice (a probe raced an answer): nothing to resend
        if (
            n == self._resend_n
            and self._stale
            and self._resend_count < self._resend_delta
            and (last_error in ("linenumber", None))
        ):
            # an echo of a line that was on the wire before the first request: ignore it
            self._resend_count += 1
            self.stats["ignored_resends"] += 1
            self.in_flight -= self._stale.popleft().nbytes
            return None
        if n <= self.acked:
            return Reset(f"printer asked again for line {n}, which it had confirmed: it lost its state")
        if n > self.sent_max or n not in self._wire:
            return LinkError(f"printer requested line {n}, which was never sent (sent up to {self.sent_max})")
        tries = self._resend_tries.get(n, 0) + 1
        self._resend_tries[n] = tries
        if tries > self.resend_limit:
            return LinkError(
                f"line {n} resent {self.resend_limit} times without success "
                f"(connection.resend_limit); the serial link is too noisy"
            )
        self.stats["resends"] += 1
        refused = next((e for e in self._ledger if e.n == n), None)
        self._rewind(n)
        if refused is None:
            return None
        return self.window.refused(self.stats["sent"], refused.nbytes, refused.fill, refused.after_rewind)

    def _rewind(self, n: int) -> None:
        """Resend from line ``n``: what was before it is settled, what was after it goes stale."""
        self._drop_stale()
        while self._ledger and self._ledger[0].n < n:  # executed; their oks were lost
            self._settle(self._ledger.popleft())
        if self._ledger:  # the refused line's answer
            e = self._ledger.popleft()
            self.in_flight -= e.nbytes
        self._stale = self._ledger  # on the wire before the rewind
        self._ledger = deque()
        self.acked = max(self.acked, n - 1)
        self._resend_delta = self.send_n - 1 - n
        self._resend_count = 0
        self._resend_n = n
        self.send_n = n
        # until we resend, the firmware waits for line n: an ok now can only be this Resend's own
        self._quiet_since_resend = True


def _what(limit: int) -> str:
    """Which buffer a too-long line would overflow."""
    if limit == MAX_LINE_BYTES:
        return "Marlin's line buffer (MAX_CMD_SIZE)"
    return "the firmware's receive buffer (connection.rx_buffer_bytes)"
