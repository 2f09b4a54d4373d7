"""The operator's print workflow: prepare a job, preflight it, print it with a journal, resume it.

Pure orchestration over the compiler, checks, estimator, emitters and printers; the CLI
(fab/cli/print.py) adds the terminal: progress bar, prompts, Ctrl-C.

Resume: the journal says which program lines the machine confirmed. To continue at line ``at`` the
state the program had there (machine position, active tool, inks, open valves) is rebuilt by
replaying lines ``[:at]`` on the Machine model, and a short preamble re-establishes it on the real
machine: start lines (enable/home), every valve closed, up to safe Z, over to the position, down,
valves opened again with the start dwell. Then the program continues at ``at``.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from design.designfile import Design, DesignFileError, load_design
from fab.emit.header import MARKERS, ProgramHeader, parse_header, verify_program
from fab.errors import BadInput
from fab.printers.machine import CommandError, Machine
from fab.profiles import Profile, profile_sha256, valve_sync_command
from fab.toolpath import BeamPlacement, Toolpath

PROGRAM_MAGIC_PREFIXES = tuple(f"{m} voxfab program" for m in MARKERS.values())


@dataclass
class PreparedJob:
    """A program ready to print, with what it was made from and what was found about it."""

    lines: list[str]
    header: ProgramHeader
    profile: Profile
    toolpath: Toolpath | None
    designs: list[Design] = field(default_factory=list)
    findings: list = field(default_factory=list)
    estimated_time_s: float = 0.0
    program_path: Path | None = None
    estimate: object | None = None  # fab.timing.TimeEstimate, when the job was compiled here

    @property
    def beams(self) -> tuple[BeamPlacement, ...]:
        return self.toolpath.beams if self.toolpath is not None else ()


def is_program_file(path: Path) -> bool:
    """True when the file starts with a voxfab program header (either dialect)."""
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            first = fh.readline().strip()
    except OSError:
        return False
    return first.startswith(PROGRAM_MAGIC_PREFIXES)


def read_program_lines(path: Path) -> list[str]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise BadInput(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise BadInput(f"{path}: cannot read: {exc}") from None
    return text.split("\n")[:-1] if text.endswith("\n") else text.split("\n")


def load_designs(paths: Sequence[Path]) -> list[Design]:
    designs = []
    for p in paths:
        if not Path(p).exists():
            raise BadInput(f"{p}: no such file")
        try:
            designs.append(load_design(p))
        except DesignFileError as exc:
            raise BadInput(str(exc)) from None
    return designs


def prepare(
    inputs: Sequence[Path],
    profile: Profile,
    *,
    policy: str = "auto",
    program_out: Path | None = None,
    run_checks: bool = True,
) -> PreparedJob:
    """Design files -> compiled, checked, timed program (written to ``program_out``), or a program file.

    A program file is verified against the profile (header, hashes) and read back into a toolpath
    for the checks. Raises BadInput for bad input; check findings are returned, not raised.
    """
    from fab import checks, timing
    from fab.emit import emit_program, write_program

    inputs = [Path(p) for p in inputs]
    if not inputs:
        raise BadInput("no input: give a design file (design.yaml) or a program")
    for p in inputs:
        if not p.exists():
            raise BadInput(f"{p}: no such file")
    if len(inputs) == 1 and is_program_file(inputs[0]):
        from fab.emit.reader import read_program

        lines = read_program_lines(inputs[0])
        header = verify_program(lines, profile, source=str(inputs[0]))
        toolpath = read_program(lines, profile, source=str(inputs[0]))
        findings = checks.run_checks(toolpath, profile, None) if run_checks else []
        return PreparedJob(
            lines=lines,
            header=header,
            profile=profile,
            toolpath=toolpath,
            findings=findings,
            estimated_time_s=header.estimated_time_s,
            program_path=inputs[0],
        )
    if any(is_program_file(p) for p in inputs):
        raise BadInput("give either one program or one or more design files, not a mix")
    from fab.compiler import compile_job

    designs = load_designs(inputs)
    toolpath = compile_job(designs, profile, policy=policy)
    findings = checks.run_checks(toolpath, profile, designs) if run_checks else []
    est = timing.estimate(toolpath, profile)
    name = "+".join(d.name for d in designs)
    lines = emit_program(toolpath, profile, design_name=name, estimated_time_s=est.total_s)
    header, _ = parse_header(lines)
    if program_out is not None:
        write_program(program_out, lines)
    return PreparedJob(
        lines=lines,
        header=header,
        profile=profile,
        toolpath=toolpath,
        designs=designs,
        findings=findings,
        estimated_time_s=est.total_s,
        program_path=program_out,
        estimate=est,
    )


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
    marker = MARKERS[profile.dialect.name]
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


def _spec(profile: Profile):
    from fab.emit import aerobasic, gcode

    return {"gcode": gcode.SPEC, "aerobasic": aerobasic.SPEC}[profile.dialect.name]


def resume_preamble(profile: Profile, state: MachineState) -> list[str]:
    """Lines that bring a freshly started machine to ``state``: lift, move over, lower, open."""
    from fab.emit._walk import fmt_num

    spec = _spec(profile)
    c = MARKERS[profile.dialect.name]
    dec = profile.dialect.decimals
    z_axis = profile.motion.z
    zoff = max(0.0, max(t.offset_mm[2] for t in profile.tools))
    safe_z = min(z_axis.max_mm, profile.process.safe_z_mm + zoff)
    x, y, z = state.position_mm
    travel = profile.process.travel_speed_mm_s * spec.feed_scale
    zfeed = profile.process.z_speed_mm_s * spec.feed_scale
    out = [f"{c} voxfab resume: re-establish position, tool and valves"]
    # every valve closed first: a machine left with a valve open (host killed mid-filament) would
    # otherwise deposit while the start lines home it
    out += [spec.valve(profile, t, False) for t in range(len(profile.tools))]
    out += list(profile.dialect.start)
    out.append(f"{spec.travel_word} Z{fmt_num(safe_z, dec)} F{fmt_num(zfeed, dec)}")
    if state.tool != 0:
        out.append(f"{c} tool T0 -> T{state.tool}")
    for t, ink in enumerate(state.tool_inks):
        if ink != profile.tools[t].ink:
            out.append(f"{c} ink T{t} {ink}")
    out.append(f"{spec.travel_word} X{fmt_num(x, dec)} Y{fmt_num(y, dec)} F{fmt_num(travel, dec)}")
    out.append(f"{spec.travel_word} Z{fmt_num(z, dec)} F{fmt_num(zfeed, dec)}")
    for t in state.open_valves:
        sync = valve_sync_command(profile, t) if profile.dialect.name == "gcode" else None
        if sync is not None:  # the lowering must have run before the valve opens (Marlin's planner)
            out.append(sync)
        out.append(spec.valve(profile, t, True))
    if state.open_valves and profile.process.start_dwell_s > 0:
        out.append(spec.dwell(profile.process.start_dwell_s, dec))
    syncs = {valve_sync_command(profile, t) for t in range(len(profile.tools))} - {None}
    if profile.dialect.name == "gcode" and syncs and out[-1].startswith(spec.travel_word + " "):
        # the program may go on with a valve line whose sync (before the resume point) already ran:
        # the moves above must have run before it switches (Marlin's planner)
        out.append(sorted(syncs)[0])
    return out


class PlateLog:
    """The simulated machine's persistent memory: every executed line and what it deposited.

    Written before the journal records the line, so after a crash the plate log is at least as far
    as the journal; resume then starts after the later of the two. Append-only, flushed JSON lines.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 - kept open for the job
        self._seen = 0

    def record(self, line_index: int, deposits: Sequence) -> None:
        new = deposits[self._seen :]
        self._seen = len(deposits)
        rec = {
            "line": line_index,
            "deposits": [[list(d.start_xyz_plate), list(d.end_xyz_plate), d.tool, d.ink] for d in new],
        }
        self._fh.write(json.dumps(rec, separators=(",", ":")) + "\n")
        self._fh.flush()

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()


def read_plate(path: str | os.PathLike) -> tuple[int, list[tuple]]:
    """(last executed program line or -1, deposits as (start, end, tool, ink)) from a plate log."""
    last, deps = -1, []
    try:
        raw = Path(path).read_bytes()
    except FileNotFoundError:
        return last, deps
    for line in raw.split(b"\n"):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError):
            continue  # a torn last line
        last = max(last, int(rec["line"]))
        deps += [(tuple(s), tuple(e), int(t), ink) for s, e, t, ink in rec["deposits"]]
    return last, deps


def beams_to_json(beams: Sequence[BeamPlacement]) -> list[dict]:
    from design.validate import to_dict

    return [to_dict(b) for b in beams]


def beams_from_json(data: Sequence[dict]) -> tuple[BeamPlacement, ...]:
    out = []
    for b in data:
        b = dict(b)
        b["origin_mm"] = tuple(b["origin_mm"])
        b["levels"] = tuple(b["levels"])
        out.append(BeamPlacement(**b))
    return tuple(out)


def check_job_matches(job_info, lines: Sequence[str], profile: Profile, source: str) -> None:
    """BadInput unless the journal's job is this program on this profile."""
    header, _ = parse_header(lines, source=source)
    if job_info.content_sha256 != header.content_sha256:
        raise BadInput(f"{source}: the journal is from another job (program content differs)")
    if job_info.profile != profile.name or job_info.profile_sha256 != profile_sha256(profile):
        raise BadInput(
            f"{source}: the journal's job was for profile {job_info.profile!r}, not {profile.name!r}"
        )


ProgressFn = Callable[[int, str | None], None]  # (program line index confirmed, latest @ comment)


def attach_io(
    printer, *, log: Callable[[str, str], None] | None, operator: Callable[[str], bool] | None
) -> None:
    """Give a printer back end the log hook and operator prompt in the form it takes."""
    from fab.printers.simulated import SimulatedPrinter

    if isinstance(printer, SimulatedPrinter):
        printer.operator = operator
        return
    kind = type(printer).__name__
    if kind == "AerotechPrinter":
        if log is not None:
            printer.log = lambda text: log(text[:1], text[2:])
        if operator is not None:

            def _pause(message: str) -> None:
                if not operator(message):
                    raise KeyboardInterrupt

            printer.on_operator_pause = _pause
        return
    if log is not None and hasattr(printer, "log"):
        printer.log = log
    if operator is not None and hasattr(printer, "operator"):
        printer.operator = operator


def is_print_move(line: str, profile: Profile) -> bool:
    """True for a program line that is a print move (G1 in G-code: the valve is open)."""
    return line.strip().split(" ", 1)[0] == _spec(profile).print_word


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
    from fab.printers.gcode_serial import _is_sync, sync_words

    marker = MARKERS[profile.dialect.name]
    word = _spec(profile).print_word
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
            free = free and not _is_sync(text, words)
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


def run_lines(
    printer,
    lines: Sequence[str],
    *,
    at: int,
    preamble: Sequence[str],
    on_line: Callable[[int, str | None], None],
    plate: PlateLog | None = None,
    on_queued: Callable[[int], None] | None = None,
) -> None:
    """Send ``preamble`` then ``lines[at:]``; ``on_line(program_index, comment)`` per confirmed line.

    A fresh job (at == 0, no preamble) goes to the printer whole, header included, so a back end that
    verifies the header does; a resumed one goes as preamble + rest with header checks done by us.
    A back end that executes later than it answers (gcode-serial: Marlin's planner; it has
    ``on_executed``) calls ``on_line`` only for lines known executed, and ``on_queued`` per ``ok``.
    """
    from fab.printers.base import Progress

    if at == 0 and not preamble:
        send, offset, skip = list(lines), 0, 0
    else:
        for attr in ("verify_header", "require_header"):  # the header was verified by prepare/resume
            if hasattr(printer, attr):
                setattr(printer, attr, False)
        send = list(preamble) + list(lines[at:])
        offset, skip = at - len(preamble), len(preamble)

    deferred = hasattr(printer, "on_executed")

    def cb(p: Progress) -> None:
        if p.line_index < skip:
            return
        i = p.line_index + offset
        if plate is not None:
            plate.record(i, printer.deposits)
        if not deferred:
            on_line(i, p.comment)
        elif on_queued is not None:
            on_queued(i)

    def executed(index: int, comment: str | None) -> None:
        if index >= skip:
            on_line(index + offset, comment)

    if deferred:
        printer.on_executed = executed
    try:
        printer.run(send, on_progress=cb, start_at=0)
    finally:
        if deferred:
            printer.on_executed = None
