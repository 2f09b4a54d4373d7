"""How much a host killed at any moment makes a resume print twice, measured on the virtual Marlin.

The host is a forked copy of this process printing over a real pty; the virtual Marlin (paced:
each synchronising command takes its machine time, so the host fills the receive buffer meanwhile,
as on a real board) SIGKILLs it when it parses the chosen command, then runs what it had queued, as
a board left alone does. ``voxfab resume`` (in this process) finishes the job. What was printed
twice is read off the firmware's own plate against an uninterrupted print: nothing may be missing,
every doubled deposit must have been named before the resume, the operator is asked when more than
one move is named, and the count is at most ``reprint_bound`` of the program, which the worst kill
point reaches. The bound itself is checked by hand on a short program.
"""

from __future__ import annotations

import os
import signal
import time
import warnings
from collections import Counter
from pathlib import Path

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from fab.job.prepare import prepare
from fab.job.resume import reprint_bound
from fab.job.session import PrintSession, print_job
from fab.printers.gcode_serial import program_commands
from fab.printers.machine import Machine
from fab.profiles import load_profile
from fab.virtual.marlin import VirtualMarlin
from fab.virtual.pty import PtyServer
from tests.test_job_session import ScriptedUI

MARLIN = load_profile("marlin-pneumatic")
# the shipped 10 mm-voxel quarter circle's worst serpentine (50 mm rows), in a 3-voxel beam
DESIGN = """name: rp
beam: {length_mm: 30, voxel_length_mm: 10, layers: 3}
levels: [0, 2, -1]
field: {magnitude_mT: 40}
"""
TIME_SCALE = 0.01  # real seconds per machine second near the kill (a 30 mm row: 60 ms)
PACED = 16  # commands before the kill that are paced


def _key(d) -> tuple:
    return tuple(round(v, 4) for v in d.start_xyz_plate), tuple(round(v, 4) for v in d.end_xyz_plate), d.ink


@pytest.fixture(scope="module")
def job(tmp_path_factory):
    folder = tmp_path_factory.mktemp("job")
    d = folder / "rp.yaml"
    d.write_text(DESIGN)
    lines = prepare([d], MARLIN, run_checks=False).lines
    m = Machine(MARLIN)  # the synchronous reference: what each program line deposits
    for i, line in enumerate(lines):
        m.execute(line, i)
        m.resume_operator()
    by_line = {dep.line_index: _key(dep) for dep in m.deposits}
    commands = [i for _, i in program_commands(lines)]
    # an uninterrupted print over the pty: the same plate, and the wire number of the first command
    program = folder / "rp.gcode"
    program.write_text("\n".join(lines) + "\n")
    fw = KillAt(MARLIN, [lines[i].strip() for i in commands], len(commands))
    server = PtyServer(fw)
    server.start()
    try:
        assert print_job([program], MARLIN.name, port=server.path)["status"] == "done"
    finally:
        server.close()
    assert Counter(map(_key, fw.plate)) == Counter(map(_key, m.deposits))
    return lines, Counter(map(_key, m.deposits)), by_line, commands, fw.first_n


class KillAt(VirtualMarlin):
    """SIGKILLs the host (pid ``host``) when it parses program command ``at`` (``texts[at]``; the
    commands are followed in order as parsed, so whatever else the driver sends is not counted).

    Instant up to ``PACED`` commands before that, then paced at ``TIME_SCALE``: a synchronising
    command takes its machine time, so the host (which has read every earlier answer by then)
    fills the receive buffer behind it, as it does behind a real board."""

    def __init__(self, profile, texts: list[str], at: int, **kw):
        super().__init__(profile, **kw)
        self.texts, self.at, self.next, self.host, self.killed = texts, at, 0, None, False
        self.first_n: int | None = None

    def _execute(self, text, n):
        out = super()._execute(text, n)
        if self.killed or self.next >= len(self.texts) or text != self.texts[self.next]:
            return out
        if self.next == 0:
            self.first_n = n  # the wire number of the first program command
        if self.next >= self.at - PACED:
            self.time_scale = TIME_SCALE
        if self.next >= self.at and self.host is not None:
            self.killed = True
            os.kill(self.host, signal.SIGKILL)
        self.next += 1
        return out


def fork_host(inputs: Path, port: str) -> int:
    """A forked host printing ``inputs`` as `voxfab print --yes` does (the same code, no new
    interpreter to start), to be SIGKILLed from outside; its output goes to /dev/null."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # fork with the pty thread running
        pid = os.fork()
    if pid == 0:  # pragma: no cover - the child
        code = 1
        try:
            fd = os.open(os.devnull, os.O_WRONLY)
            os.dup2(fd, 1)
            os.dup2(fd, 2)
            print_job([inputs], MARLIN.name, port=port)
            code = 0
        finally:
            os._exit(code)
    return pid


def _kill_and_resume(tmp_path: Path, lines: list[str], at: int, ui) -> tuple[VirtualMarlin, dict]:
    program = tmp_path / "rp.gcode"
    program.write_text("\n".join(lines) + "\n")
    fw = KillAt(MARLIN, [lines[i].strip() for _, i in program_commands(lines)], at)
    server = PtyServer(fw)
    server.start()
    try:
        fw.host = fork_host(program, server.path)
        _, status = os.waitpid(fw.host, 0)
        assert os.waitstatus_to_exitcode(status) == -signal.SIGKILL and fw.killed
        deadline = time.monotonic() + 5
        while (fw.planner or fw._busy_until is not None or b"\n" in fw._rx) and time.monotonic() < deadline:
            time.sleep(0.01)  # the board, left alone, finishes what it had
        fw.time_scale = 0.0  # the resume at full speed
        res = PrintSession(ui).resume(tmp_path / "rp.gcode.journal.jsonl")
    finally:
        server.close()
    return fw, res


@pytest.mark.slow
@settings(max_examples=4, deadline=None)
@given(frac=st.floats(0.05, 0.97))
@example(frac=-1.0)  # the worst kill point of the bound (computed from the program below)
def test_a_kill_at_any_line_reprints_at_most_the_bound_and_names_it(job, tmp_path_factory, frac):
    lines, ref, by_line, commands, first_n = job
    bound = reprint_bound(lines, MARLIN)  # any wire numbering (what the README states)
    exact = reprint_bound(lines, MARLIN, first_wire_n=first_n)  # this print's own frames
    assert exact.moves <= bound.moves
    at = _worst_case_kill(lines, commands, exact) if frac < 0 else max(20, int(frac * len(commands)))
    ui = ScriptedUI()
    fw, res = _kill_and_resume(tmp_path_factory.mktemp("k"), lines, at, ui)
    got = Counter(map(_key, fw.plate))
    assert res["status"] == "done"
    assert not ref - got, f"kill at command {at}: deposits missing"
    extra = got - ref
    named = Counter(by_line[m["line"]] for m in res.get("reprints") or [] if m["line"] in by_line)
    assert not extra - named, f"kill at command {at}: printed twice without being named: {extra - named}"
    reprinted = sum(extra.values())
    assert reprinted <= exact.moves, (at, reprinted, exact)
    asked = [q for q in ui.asked if "again" in q]
    assert len(asked) == (len(res.get("reprints") or []) > 1)  # asked before more than one move
    if frac < 0:
        assert reprinted == exact.moves, (at, reprinted, exact)  # the bound is reached, not just held


def _worst_case_kill(lines, commands, bound) -> int:
    """The command position of the first print move after the sync s' that follows the bound's
    sync s. The board parses it right after s' finished, in the same breath as it answers s', so
    the host never reads that ok: its journal ends at s, while the lines it sent as s' ran (the
    127-byte window) are in the board's buffer and run after the host is gone."""
    s = commands.index(bound.after_line)
    s2 = next(k for k in range(s + 1, len(commands)) if _is_sync(lines[commands[k]]))
    return next(k for k in range(s2 + 1, len(commands)) if lines[commands[k]].startswith("G1 "))


def _is_sync(text: str) -> bool:
    from fab.printers.marlin_link import is_sync, sync_words

    return is_sync(text, sync_words(MARLIN))


HAND = [
    "G21", "G90", "M83", "G28", "G0 X10 Y10 Z0.3 F1800", "M400", "M42 P6 S255", "G4 P300",  # 0-7
    "G1 X60 F300", "G1 Y10.48 F300", "G4 P0",  # 8-10
    "G1 X10 F300", "G1 Y10.96 F300", "G4 P0",  # 11-13
    "G1 X60 F300", "G1 Y11.44 F300", "G4 P0",  # 14-16
    "G1 X10 F300", "M400", "M42 P6 S0", "G4 P200", "G0 Z5 F300",  # 17-21
]  # fmt: skip


def test_the_bound_by_hand():
    """Framed on the wire a line is its command + 6 bytes: G4 P0 11, G1 X.. F300 17, G1 Y.. F300 20,
    M400 10, M42 P6 S0 15, G4 P200 13, G4 P300 13. The worst span starts at the start dwell (line 7,
    a sync): the turn-less pair 8-9 until the G4 P0 at 10, then the 127-byte window from line 10:
    11 + 17 + 20 + 11 + 17 + 20 + 11 + 17 = 124 (lines 10-17; the M400 would make 134): rows 11, 14,
    17 and turns 12, 15. 7 moves: 4 rows of 50 mm and 3 turns of 0.48 mm."""
    b = reprint_bound(HAND, MARLIN)
    assert (b.moves, b.after_line) == (7, 7)
    assert b.deposit_mm == pytest.approx(4 * 50 + 3 * 0.48)
    # no host-side queue (the simulated printer runs each line before the next): nothing twice
    assert reprint_bound(HAND, load_profile("simulated")).moves == 0


def test_maybe_deposited_after_a_dead_host_is_the_bound_at_its_worst_sync():
    """The resume's own list (the journal at the sync, every line after it queued) is the bound."""
    from fab.job.resume import maybe_deposited

    maybe = maybe_deposited(HAND, 7, 7, MARLIN, window_bytes=MARLIN.connection.rx_buffer_bytes)
    assert [m["line"] for m in maybe] == [8, 9, 11, 12, 14, 15, 17]
