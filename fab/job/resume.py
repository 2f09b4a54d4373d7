"""Resume a stopped print: rebuild the machine state at a line, reconcile it with what the machine
says, and bring a freshly started machine back to it.

The journal says which program lines the machine confirmed. To continue at line ``at`` the state the
program had there (machine position, active tool, inks, open valves) is rebuilt by replaying lines
``[:at]`` on the Machine model (``replay``); where the machine can say where it is, ``reconcile_resume``
moves ``at`` past a line it evidently ran; a short preamble (``resume_preamble``) re-establishes the
state on the real machine: every valve closed, start lines (enable/home), up to safe Z, over to the
position, down, valves opened again with the start dwell. Then the program continues at ``at``.
Over G-code serial a queued print move may have run partly: ``maybe_deposited`` names those.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from fab.emit.dialect import dialect_of
from fab.emit.header import parse_header
from fab.errors import BadInput
from fab.printers.machine import CommandError, Machine
from fab.profiles import Profile, profile_sha256


def _replay_line(m: Machine, lines: Sequence[str], i: int, swap_s: float) -> None:
    """Execute program line ``i`` on the model; an operator pause is taken as done after ``swap_s``."""
    try:
        m.execute(lines[i], i)
    except CommandError as exc:
        raise BadInput(f"program line {i + 1}: {exc} (cannot rebuild the machine state)") from None
    if m.paused_for_operator is not None:
        m.advance_clock(swap_s)
        m.resume_operator()


@dataclass(frozen=True)
class MachineState:
    """What the program has made of the machine just before a line: for resume and progress."""

    position_mm: tuple[float, float, float]  # machine coordinates
    tool: int
    open_valves: tuple[int, ...]
    tool_inks: tuple[str, ...]


def replay(lines: Sequence[str], profile: Profile, upto: int) -> tuple[MachineState, list[float]]:
    """Run ``lines[:upto]`` on the Machine model; the state before line ``upto`` and the clock per line.

    The clock (the estimator's motion model) after each line gives the ETA's time base.
    """
    m = Machine(profile, require_homing=False)
    clock = []
    for i in range(upto):
        _replay_line(m, lines, i, profile.process.ink_swap_s)
        clock.append(m.clock_s)
    state = MachineState(
        position_mm=tuple(float(v) for v in m.position_mm),
        tool=m.active_tool,
        open_valves=tuple(sorted(m.open_valves)),
        tool_inks=tuple(m.tool_inks),
    )
    return state, clock


@dataclass(frozen=True)
class Reconciled:
    """Where to resume once the machine's own position has been heard.

    ``at``: the first program line still to send. ``position_mm``: when the machine stopped partway
    along line ``at`` (a watchdog or ABORT mid-move), the point to resume from instead of the line's
    start, so only the rest of that line is printed; else None. ``reason``: one line for the journal.
    """

    at: int
    position_mm: tuple[float, float, float] | None
    reason: str
    recognised: bool = True  # False: the position matched nothing near the journal's line


def _is_command(text: str, marker: str) -> bool:
    t = text.strip()
    return bool(t) and not t.startswith(marker)


def reconcile_resume(
    lines: Sequence[str],
    profile: Profile,
    at: int,
    position: Sequence[float] | None,
    *,
    lookahead: int = 4,
    tol_mm: float = 0.01,
) -> Reconciled:
    """Advance the journal's resume line ``at`` past lines the machine has evidently executed.

    The journal lags the machine by the line in flight (the driver confirms a line after the
    controller has run it): a host killed in between would resend it, doubling a filament. Rule:
    replay the program to ``at``, then step through the next ``lookahead`` command lines. The
    machine "is at" a state when its XY is within ``tol_mm`` of the state's XY and its Z is within
    ``tol_mm`` of the state's Z or above it (a watchdog or safe stop lifts the nozzle, so a higher
    Z is expected and Z is only compared when the machine is not lifted).

    - machine at the state before ``at``, or after lines from ``at`` that do not move XY (valves,
      dwells, Z moves): nothing evident ran; resume at ``at`` (such lines deposit nothing and are
      safe to run again: the resume preamble closes the valves and re-establishes Z first);
    - machine at the end of an XY move k in the window (and not at its start): k and every line
      before it ran; resume at k + 1 (the earliest such k);
    - machine strictly inside the first XY move k (absolute mode): resume at k from that point;
    - anything else (jogged, homed, another job): unrecognised, resume at ``at`` as the journal says.

    Limits: only XY moves are evidence; a program that returns to the same XY within the window
    is ambiguous and the earliest line is taken; a machine that lost its position (re-homed,
    power cycle) is unrecognised. None for ``position`` leaves ``at`` unchanged.
    """
    if position is None:
        return Reconciled(at, None, "the machine reports no position: the journal decides")
    px, py, pz = (float(v) for v in position)
    m = Machine(profile, require_homing=False)

    def step(i: int) -> None:
        _replay_line(m, lines, i, 0.0)  # positions only: the clock does not matter here

    for i in range(at):
        step(i)

    def at_state(q: Sequence[float]) -> bool:
        return math.hypot(px - q[0], py - q[1]) <= tol_mm and pz >= q[2] - tol_mm

    before = tuple(m.position_mm)
    if at_state(before):
        return Reconciled(at, None, f"the machine is where line {at} left it: resume at line {at + 1}")
    marker = dialect_of(profile).marker
    prev, first_move, n, k = before, True, 0, at
    while k < len(lines) and n < lookahead:
        absolute = m.absolute
        step(k)
        n += _is_command(lines[k], marker)
        post = tuple(m.position_mm)
        if math.hypot(post[0] - prev[0], post[1] - prev[1]) > tol_mm:
            if at_state(post):
                return Reconciled(
                    k + 1, None, f"the machine is at the end of line {k + 1}: it ran; resume at line {k + 2}"
                )
            if first_move and absolute:
                inside = _inside_segment((px, py), prev, post, tol_mm)
                if inside is not None and pz >= prev[2] + inside * (post[2] - prev[2]) - tol_mm:
                    z = prev[2] + inside * (post[2] - prev[2])
                    return Reconciled(
                        k,
                        (px, py, z),
                        f"the machine stopped {inside:.0%} along line {k + 1}: resume there from its position",
                    )
            first_move = False
        elif first_move and at_state(post):  # e.g. the lowering ran: no XY motion, safe to run again
            return Reconciled(at, None, f"the machine is where line {k + 1} left it, no XY motion since "
                              f"line {at}: resume at line {at + 1}")  # fmt: skip
        prev = post
        k += 1
    return Reconciled(
        at,
        None,
        f"the machine's position ({px:g}, {py:g}, {pz:g}) matches no line near line {at + 1}: "
        "the journal decides",
        recognised=False,
    )


def _inside_segment(p, a, b, tol_mm: float) -> float | None:
    """Fraction t in (0, 1) of p's projection on the XY segment a->b if p lies on it (within tol)."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    length = math.hypot(dx, dy)
    t = ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / (length * length)
    if not 0.0 < t < 1.0:
        return None
    off = abs((p[0] - a[0]) * dy - (p[1] - a[1]) * dx) / length
    if off > tol_mm or t * length <= tol_mm or (1.0 - t) * length <= tol_mm:
        return None
    return t


def line_clock(lines: Sequence[str], profile: Profile) -> list[float]:
    """Estimated machine seconds at the end of each line (for progress and ETA)."""
    return replay(lines, profile, len(lines))[1]


def resume_preamble(profile: Profile, state: MachineState) -> list[str]:
    """Lines that bring a freshly started machine to ``state``: lift, move over, lower, open."""
    return dialect_of(profile).resume_preamble(profile, state)


def is_print_move(line: str, profile: Profile) -> bool:
    """True for a program line that is a print move (G1 in G-code: the valve is open)."""
    return line.strip().split(" ", 1)[0] == dialect_of(profile).print_word


def maybe_deposited(
    lines: Sequence[str], executed: int, queued: int, profile: Profile, window_bytes: int = 0
) -> list[dict]:
    """The print moves the machine took (``ok``) but that are not known to have run.

    Lines ``executed + 1 .. queued``: a G-code machine queues moves (Marlin's planner) and the
    journal only counts a line once a synchronising command after it was answered. A stop there
    (a reset, a power cut, a safe stop) may have left such a print move partly or wholly deposited;
    a resume prints it again. ``window_bytes`` > 0 (a host that died: it cannot say what was on
    the wire; the journal records queued print moves only) adds the lines up to the next
    synchronising one (ok'd, maybe, unrecorded), then those that fit in that many bytes on the wire
    (the driver never has more than ``rx_buffer_bytes`` in flight; a framed line is at least its
    command plus 6 bytes). One dict per move: program line index and its ``@`` provenance.
    """
    from fab.printers.marlin_link import is_sync, sync_words

    marker = dialect_of(profile).marker
    word = dialect_of(profile).print_word
    words = sync_words(profile)
    out = []
    at = None
    last = min(max(queued, executed), len(lines) - 1)
    budget = window_bytes
    free = window_bytes > 0  # up to the next sync the lines may have been ok'd unrecorded: count all
    i = 0
    while i < len(lines):
        text = lines[i].strip()
        if i > last and text and not text.startswith(marker):
            free = free and not is_sync(text, words)
            if free:
                pass
            elif budget >= len(text) + 6:
                budget -= len(text) + 6
            else:
                break
        if text.startswith(f"{marker} @"):
            at = text[len(marker) + 2 :].strip() or None
        elif i > executed and text.split(" ", 1)[0] == word:
            out.append({"line": i, "at": at})
        if i >= last and budget <= 0:
            break
        i += 1
    return out


@dataclass(frozen=True)
class ReprintBound:
    """The most a resume after a killed host can print twice: print moves and their deposit (mm),
    and the program line of the synchronising command after which that worst case starts."""

    moves: int
    deposit_mm: float
    after_line: int | None


def reprint_bound(lines: Sequence[str], profile: Profile, *, first_wire_n: int | None = None) -> ReprintBound:
    """The longest list ``maybe_deposited`` can give after a host died, over every kill moment.

    The journal ends at a synchronising line s (the driver confirms lines only at a sync's ok); the
    board may have run every line up to the next sync s' (ok'd, maybe unrecorded) and then what fits
    in ``connection.rx_buffer_bytes`` on the wire after s'. The print moves in that span are what a
    resume may print again; the worst s decides. A framed line is its command plus at least 6 bytes
    (``N1 ...*0``), whatever its number; with ``first_wire_n`` (the wire number of the first program
    command) each line's exact frame is counted instead. Zero where the machine answers each line
    after running it (no host-side queue)."""
    from fab.printers.marlin_link import frame, is_sync, sync_words

    if profile.connection.kind != "gcode-serial":
        return ReprintBound(0, 0.0, None)
    d = dialect_of(profile)
    words, window = sync_words(profile), profile.connection.rx_buffer_bytes
    cmds = [(i, t.strip()) for i, t in enumerate(lines) if _is_command(t, d.marker)]
    length = _print_lengths(cmds, d)
    syncs = [k for k, (_, t) in enumerate(cmds) if is_sync(t, words)]
    best = ReprintBound(0, 0.0, None)
    for a, b in zip(syncs, syncs[1:] + [len(cmds)]):
        moves = [k for k in range(a + 1, b) if k in length]
        budget = window
        for k in range(b, len(cmds)):
            text = cmds[k][1]
            budget -= len(text) + 6 if first_wire_n is None else len(frame(first_wire_n + k, text))
            if budget < 0:
                break
            if k in length:
                moves.append(k)
        mm = sum(length[k] for k in moves)
        if (len(moves), mm) > (best.moves, best.deposit_mm):
            best = ReprintBound(len(moves), mm, cmds[a][0])
    return best


def _print_lengths(cmds: Sequence[tuple[int, str]], d) -> dict[int, float]:
    """Command position -> XYZ length of each print move (absolute coordinates, as voxfab writes)."""
    pos, out = [0.0, 0.0, 0.0], {}
    for k, (_, text) in enumerate(cmds):
        words = text.split()
        if words[0] not in d.move_words:
            continue
        new = list(pos)
        for w in words[1:]:
            if w[:1] in "XYZ" and len(w) > 1:
                new["XYZ".index(w[0])] = float(w[1:])
        if words[0] == d.print_word:
            out[k] = math.dist(pos, new)
        pos = new
    return out


def check_job_matches(job_info, lines: Sequence[str], profile: Profile, source: str) -> None:
    """BadInput unless the journal's job is this program on this profile."""
    header, _ = parse_header(lines, source=source)
    if job_info.content_sha256 != header.content_sha256:
        raise BadInput(f"{source}: the journal is from another job (program content differs)")
    if job_info.profile != profile.name or job_info.profile_sha256 != profile_sha256(profile):
        raise BadInput(
            f"{source}: the journal's job was for profile {job_info.profile!r}, not {profile.name!r}"
        )




def reprints(state, at: int, lines: Sequence[str], profile: Profile) -> list[dict]:
    """The print moves that may already be (partly) deposited and that a resume at ``at`` prints again.

    From the last stop's record (``maybe_deposited``: the driver knew what was queued); after a
    host that died without a stop record, from the journal's ``queued`` records plus what may have
    been on the wire (``connection.rx_buffer_bytes``). ``state``: the journal's ``JournalState``."""
    marks = [e for e in state.events if e.get("type") in ("start", "resume", "fault", "safe_stop")]
    if marks and marks[-1]["type"] in ("fault", "safe_stop"):
        return [m for m in marks[-1].get("maybe_deposited") or [] if m.get("line", -1) >= at]
    if profile.connection.kind != "gcode-serial":
        return []
    window = profile.connection.rx_buffer_bytes
    return maybe_deposited(lines, at - 1, state.last_queued, profile, window_bytes=window)


def maybe_note(maybe: list[dict]) -> str:
    """One line naming the print moves that may be partly deposited (Marlin's planner)."""
    what = "; ".join(f"program line {m['line'] + 1} ({m['at'] or 'no provenance'})" for m in maybe[:4])
    more = f" and {len(maybe) - 4} more" if len(maybe) > 4 else ""
    return (
        f"{len(maybe)} print move(s) were queued on the printer but not known to have run: {what}{more}; "
        "they may be partly deposited, and a resume prints them again"
    )
