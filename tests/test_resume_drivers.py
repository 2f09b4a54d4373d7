"""Resume over the real A3200 driver after a killed host or a cut link: no filament missing, none doubled.

The virtual A3200 is served over TCP from this test process, so its machine (and what it deposited)
outlives the host: `voxfab print` runs as a subprocess and is SIGKILLed, either at random moments
(the controller paced with time_scale, so the kill lands mid-print) or exactly inside the window
the journal cannot see (the controller kills the host after executing a line, before answering it).
`voxfab print --resume` must then leave the plate as an uninterrupted print does. The rule itself
(fab.job.resume.reconcile_resume) is checked on hand-made programs and, as a property, on a compiled one.
"""

from __future__ import annotations

import json
import math
import random
import re
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fab.cli import main
from fab.job.prepare import prepare
from fab.job.resume import reconcile_resume
from fab.journal import read_journal
from fab.printers.aerotech import AerotechPrinter
from fab.printers.machine import Machine
from fab.profiles import load_profile
from fab.virtual import a3200

PROFILE = load_profile("aerotech-a3200-dual")
DESIGN = """name: qc
beam: {length_mm: 20, voxel_length_mm: 5, layers: 3}
levels: [3, -2, 0, 1]
field: {magnitude_mT: 40}
"""
VOXFAB = [sys.executable, "-c", "from fab.cli import run; run()"]
_XY = re.compile(r"\b[XY]-?[\d.]")


def _design(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / "d.yaml"
    p.write_text(DESIGN)
    return p


def _plate(machine: Machine) -> Counter:
    """The controller's deposits as a multiset of rounded (start, end, tool)."""
    return Counter(
        (tuple(round(v, 4) for v in d.start_xyz_plate), tuple(round(v, 4) for v in d.end_xyz_plate), d.tool)
        for d in machine.deposits
    )


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Counter:
    """An uninterrupted print of the same design on its own virtual controller."""
    d = _design(tmp_path_factory.mktemp("ref"))
    server, url, ctl = a3200.serve(PROFILE, transport="tcp")
    try:
        code = main(
            [
                "print",
                str(d),
                "-p",
                PROFILE.name,
                "--port",
                url,
                "--dispenser-port",
                "none",
                "--yes",
                "--json",
            ]
        )
        assert code == 0
    finally:
        server.close()
    plate = _plate(ctl.machine)
    assert len(plate) == sum(plate.values()) > 50  # every filament once
    return plate


class KillingA3200(a3200.VirtualA3200):
    """A virtual A3200 that SIGKILLs the host right after executing a chosen line, before answering."""

    def __init__(self, profile, kind: str, after: int, **kw):
        super().__init__(profile, **kw)
        self.kind, self.after = kind, after
        self.proc: subprocess.Popen | None = None
        self.killed_on: str | None = None

    def _is_kind(self, line: str) -> bool:
        text = " ".join(line.split())
        if self.kind == "print":
            return text.startswith("G1") and bool(_XY.search(text)) and bool(self.machine.open_valves)
        if self.kind == "travel":
            return text.startswith("G1") and bool(_XY.search(text)) and not self.machine.open_valves
        if self.kind == "valve_on":
            return text.startswith("$DO[") and text.endswith("= 1")
        if self.kind == "valve_off":
            return text.startswith("$DO[") and text.endswith("= 0")
        raise AssertionError(self.kind)

    def _handle(self, line: str):
        reply = super()._handle(line)
        if (
            self.proc is not None
            and self.killed_on is None
            and self.state.commands > self.after
            and reply == a3200.SUCCESS
            and self._is_kind(line)
        ):
            self.killed_on = line  # executed; the host dies before it reads the '%'
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait()
        return reply


def _start_print(d: Path, url: str) -> subprocess.Popen:
    return subprocess.Popen(
        [*VOXFAB, "print", str(d), "-p", PROFILE.name, "--port", url, "--dispenser-port", "none", "--yes"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def _resume(journal: Path, capsys) -> tuple[int, dict]:
    capsys.readouterr()
    code = main(["print", "--resume", str(journal), "--yes", "--json"])
    cap = capsys.readouterr()
    return code, (json.loads(cap.out) if cap.out.strip().startswith("{") else {"stderr": cap.err[-600:]})


def _reconcile_event(journal: Path) -> dict:
    return [e for e in read_journal(journal).events if e["type"] == "reconcile"][-1]


# ---- the host killed inside the window: executed by the controller, not in the journal --------------
@pytest.mark.parametrize(
    ("kind", "after"), [("print", 40), ("print", 260), ("valve_on", 120), ("travel", 300)]
)
@pytest.mark.slow
def test_host_killed_after_the_controller_ran_a_line_resumes_without_doubling(
    tmp_path, capsys, reference, kind, after
):
    d = _design(tmp_path)
    ctl = KillingA3200(PROFILE, kind, after)
    server, url = a3200.serve_tcp(ctl)
    try:
        ctl.proc = _start_print(d, url)
        assert ctl.proc.wait(timeout=60) == -signal.SIGKILL
        assert ctl.killed_on is not None
        journal = tmp_path / "d.pgm.journal.jsonl"
        st = read_journal(journal)
        lines = Path(st.job.program).read_text().splitlines()
        in_flight = (
            st.last_confirmed
            + 1
            + next(
                i
                for i, t in enumerate(lines[st.last_confirmed + 1 :])
                if t.strip() and not t.startswith("//")
            )
        )
        assert lines[in_flight].strip() == ctl.killed_on  # the journal lags the machine by that line
        code, res = _resume(journal, capsys)
        assert code == 0 and res["status"] == "done", res
        ev = _reconcile_event(journal)
        moved_xy = kind in ("print", "travel")
        # an XY move is evidence: resume after it; a valve line is not, and running it again is harmless
        assert ev["at"] == (in_flight + 1 if moved_xy else ev["journal_at"]), ev
        assert _plate(ctl.machine) == reference  # no filament missing, none doubled
        assert ctl.machine.is_safe()
    finally:
        server.close()


@pytest.mark.slow
def test_without_the_machine_position_the_same_kill_doubles_a_filament(
    tmp_path, capsys, reference, monkeypatch
):
    """Negative control: the journal alone resends the print move the controller already ran."""
    d = _design(tmp_path)
    ctl = KillingA3200(PROFILE, "print", 100)
    server, url = a3200.serve_tcp(ctl)
    try:
        ctl.proc = _start_print(d, url)
        ctl.proc.wait(timeout=60)
        monkeypatch.setattr(AerotechPrinter, "machine_position", lambda self: None)
        code, _ = _resume(tmp_path / "d.pgm.journal.jsonl", capsys)
        assert code == 0
        got = _plate(ctl.machine)
        assert (
            got != reference and max(got.values()) == 2 and sum(got.values()) == sum(reference.values()) + 1
        )
    finally:
        server.close()


# ---- the host killed at random moments, the controller paced ------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2])
def test_host_killed_at_a_random_moment_then_resumed_prints_identically(tmp_path, capsys, reference, seed):
    d = _design(tmp_path)
    server, url, ctl = a3200.serve(PROFILE, transport="tcp", time_scale=0.01)  # ~2 s of held replies
    try:
        journal = tmp_path / "d.pgm.journal.jsonl"
        proc = _start_print(d, url)
        target = random.Random(seed).randint(30, 500)  # lines confirmed before the kill
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline and proc.poll() is None:
            if journal.exists() and journal.read_text().count('"ok"') >= target:
                break
            time.sleep(0.003)
        proc.send_signal(signal.SIGKILL)
        assert proc.wait() == -signal.SIGKILL
        assert not read_journal(journal).done
        ctl.time_scale = 0.0  # the rest at full speed
        code, res = _resume(journal, capsys)
        assert code == 0 and res["status"] == "done", res
        assert _plate(ctl.machine) == reference
    finally:
        server.close()


# ---- the link cut / the controller's reply lost -----------------------------------------------------------
@pytest.mark.parametrize(
    ("fault", "command"),
    [("drop_at", 150), ("timeout_at", 93), ("garble_at", 211)],
)
@pytest.mark.slow
def test_link_fault_exit_3_then_resume_prints_identically(tmp_path, capsys, reference, fault, command):
    """drop_at: link gone before the line ran; timeout_at/garble_at: it ran but its answer was lost."""
    d = _design(tmp_path)
    ctl = a3200.VirtualA3200(PROFILE, a3200.A3200Faults(**{fault: command}))
    server, url = a3200.serve_tcp(ctl)
    try:
        code = main(["print", str(d), "-p", PROFILE.name, "--port", url, "--dispenser-port", "none", "--yes"])
        assert code == 3  # printer I/O
        journal = tmp_path / "d.pgm.journal.jsonl"
        st = read_journal(journal)
        assert st.events[-1]["type"] == "fault" and st.events[-1]["valves_open"] == []
        assert ctl.machine.is_safe()
        code, res = _resume(journal, capsys)
        assert code == 0 and res["status"] == "done", res
        assert _plate(ctl.machine) == reference
    finally:
        server.close()


# ---- the rule on hand-made programs --------------------------------------------------------------------
HAND = [
    "ENABLE X Y Z",  # 0
    "G71",  # 1
    "G76",  # 2
    "G90",  # 3
    "G1 X10 Y10 Z5 F40",  # 4
    "G1 Z0.3 F10",  # 5
    "$DO[0].X = 1",  # 6
    "G1 X15 Y10 F5",  # 7 print 10,10 -> 15,10
    "$DO[0].X = 0",  # 8
    "G1 Z1.3 F10",  # 9
    "// @ beam=0 layer=0 voxels=0-0 filament=0",  # 10
    "G1 X20 Y20 F40",  # 11 travel
]


@pytest.mark.parametrize(
    ("at", "position", "want_at", "want_from", "recognised"),
    [
        (7, None, 7, None, True),  # no position: the journal decides
        (7, (10, 10, 0.3), 7, None, True),  # not yet run
        (7, (15, 10, 0.3), 8, None, True),  # ran: resume after it
        (7, (15, 10, 10.0), 8, None, True),  # ran, then lifted by a safe stop
        (7, (15.004, 9.996, 0.3), 8, None, True),  # within 0.01 mm
        (7, (12.5, 10, 0.3), 7, (12.5, 10, 0.3), True),  # stopped halfway: print only the rest
        (7, (12.5, 10, 10.0), 7, (12.5, 10, 0.3), True),  # halfway, then lifted
        (7, (15, 10, 0.1), 7, None, False),  # below the layer: not a state of the program
        (7, (0, 0, 100), 7, None, False),  # re-homed: unrecognised
        (8, (15, 10, 0.3), 8, None, True),  # valve line in flight: XY says nothing, run it again
        (9, (15, 10, 1.3), 9, None, True),  # the lift in flight
        (8, (20, 20, 1.3), 12, None, True),  # valve off, lift, travel all ran (comment not counted)
        (5, (10, 10, 0.3), 5, None, True),  # lowered, XY unchanged: run the lowering again
        (4, (10, 10, 5), 5, None, True),  # the first move ran
    ],
)
def test_reconcile_hand_cases(at, position, want_at, want_from, recognised):
    rec = reconcile_resume(HAND, PROFILE, at, position)
    assert rec.at == want_at, rec
    assert rec.recognised is recognised
    if want_from is None:
        assert rec.position_mm is None
    else:
        assert rec.position_mm == pytest.approx(want_from)


def test_reconcile_window_is_command_lines():
    # from line 8 the travel is the 3rd command line: a window of 2 cannot see it
    assert reconcile_resume(HAND, PROFILE, 8, (20, 20, 1.3), lookahead=2).recognised is False
    assert reconcile_resume(HAND, PROFILE, 8, (20, 20, 1.3), lookahead=3).at == 12


# ---- the rule as a property of a compiled program ---------------------------------------------------------
_JOB_LINES: list[str] = []


def _job_lines() -> list[str]:
    if not _JOB_LINES:
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            _JOB_LINES.extend(prepare([_design(Path(tmp))], PROFILE, run_checks=False).lines)
    return _JOB_LINES


def _after(lines: list[str], upto: int) -> tuple[tuple[float, float, float], int]:
    """(position, deposits so far) of the machine model after lines[:upto] (independent replay)."""
    m = Machine(PROFILE, require_homing=False)
    for i in range(upto):
        m.execute(lines[i], i)
        if m.paused_for_operator is not None:
            m.resume_operator()
    return tuple(m.position_mm), len(m.deposits)


@pytest.mark.slow
@settings(max_examples=40, deadline=None)
@given(frac=st.floats(0.0, 1.0), lifted=st.booleans())
def test_reconcile_never_doubles_nor_drops_the_line_in_flight(frac, lifted):
    lines = _job_lines()
    at = 9 + int(frac * (len(lines) - 10))
    k = next((i for i in range(at, len(lines)) if lines[i].strip() and not lines[i].startswith("//")), None)
    if k is None:
        return
    (x, y, z), deps_before = _after(lines, k)
    (px, py, pz), deps_after = _after(lines, k + 1)  # the machine ran line k, the journal says at - 1
    if lifted:
        pz = max(pz, PROFILE.process.safe_z_mm)
    rec = reconcile_resume(lines, PROFILE, at, (px, py, pz))
    assert rec.recognised and rec.position_mm is None
    assert rec.at <= k + 1  # nothing after line k skipped (none missing)
    if deps_after > deps_before:
        assert rec.at == k + 1  # a line that deposited is not sent again (none doubled)
    if math.hypot(px - x, py - y) > 0.01:
        assert rec.at == k + 1


@pytest.mark.slow
@settings(max_examples=25, deadline=None)
@given(frac=st.floats(0.0, 1.0), t=st.floats(0.05, 0.95))
def test_reconcile_mid_move_resumes_from_the_machine(frac, t):
    lines = _job_lines()
    start = 9 + int(frac * (len(lines) - 10))
    moves = []
    for k in range(start, len(lines)):
        a, _ = _after(lines, k)
        b, _ = _after(lines, k + 1)
        if math.hypot(b[0] - a[0], b[1] - a[1]) > 1.0:
            moves.append((k, a, b))
            break
    if not moves:
        return
    k, a, b = moves[0]
    p = tuple(a[i] + t * (b[i] - a[i]) for i in range(3))
    rec = reconcile_resume(lines, PROFILE, k, p)
    assert rec.at == k and rec.position_mm == pytest.approx(p, abs=1e-9)


# ---- what each back end says about the machine -----------------------------------------------------------
class _Moving(a3200.VirtualA3200):
    """Reports X moving for the first ``moving_for`` velocity queries (a move the dead host sent)."""

    def __init__(self, profile, moving_for: int, refuse_outputs: bool = False):
        super().__init__(profile)
        self.moving_for, self.refuse_outputs, self.queries = moving_for, refuse_outputs, 0

    def _status_item(self, target, item):
        if item == "programvelocityfeedback" and target == "X":
            self.queries += 1
            return "12.5" if self.queries <= self.moving_for else "0"
        if item == "digitaloutput" and self.refuse_outputs:
            return None  # not a status item this controller knows: the whole query is '!'
        return super()._status_item(target, item)


def _drive(ctl: a3200.VirtualA3200, text: str) -> None:
    for line in text.strip().splitlines():
        assert ctl.handle_line(line.strip()).startswith("%"), line


def test_a3200_reports_the_controllers_position_and_valve_outputs():
    ctl = _Moving(PROFILE, moving_for=0)
    _drive(ctl, "ENABLE X Y Z\nHOME X Y Z\nG71\nG76\nG90\nG1 X62.5 Y40.25 Z0.3 F40\n$DO[1].X = 1")
    server, url = a3200.serve_tcp(ctl)
    try:
        with AerotechPrinter(PROFILE, url, dispenser_port="none") as p:
            assert p.machine_position() == pytest.approx((62.5, 40.25, 0.3), abs=1e-6)
            assert p.machine_valves_open() == (1,)  # output bit 1 is T1's valve
            assert p.status().position_mm == pytest.approx((62.5, 40.25, 0.3), abs=1e-6)
            sent = [s for s in p.sent if s.startswith("~STATUS") and "ProgramPositionFeedback" in s]
            assert sent == [
                "~STATUS (X, ProgramPositionFeedback) (Y, ProgramPositionFeedback) (Z, ProgramPositionFeedback)"
                " (X, ProgramVelocityFeedback) (Y, ProgramVelocityFeedback) (Z, ProgramVelocityFeedback)"
            ]
    finally:
        server.close()


@pytest.mark.slow
def test_a3200_waits_for_the_axes_to_stop_and_gives_up_on_a_machine_that_keeps_moving():
    ctl = _Moving(PROFILE, moving_for=3, refuse_outputs=True)
    _drive(ctl, "ENABLE X Y Z\nHOME X Y Z\nG71\nG76\nG90\nG1 X10 Y20 Z30 F40")
    server, url = a3200.serve_tcp(ctl)
    try:
        with AerotechPrinter(PROFILE, url, dispenser_port="none") as p:
            assert p.machine_position() == pytest.approx((10, 20, 30), abs=1e-6)
            assert ctl.queries == 4  # three answers "moving", the fourth at rest
            assert p.machine_valves_open() is None  # DigitalOutput refused ('!'): cannot say
            ctl.moving_for, ctl.queries = 10**9, 0
            p.settle_timeout_s = 0.2
            t0 = time.monotonic()
            assert p.machine_position() is None
            assert time.monotonic() - t0 < 2.0
    finally:
        server.close()


def test_simulated_printer_knows_its_position_only_after_running_lines():
    from fab.printers.simulated import SimulatedPrinter

    profile = load_profile("simulated")
    p = SimulatedPrinter(profile, verify_header=False)
    with p:
        assert p.machine_position() is None and p.machine_valves_open() is None  # a fresh process
        p.run(list(profile.dialect.start) + ["G0 X12 Y7 Z5 F3000"])
        x, y, z = p.machine_position()
        assert (x, y) == pytest.approx((12, 7)) and z >= profile.process.safe_z_mm - 1e-9  # lifted at the end
        assert p.machine_valves_open() == ()


def test_reconcile_ignores_a_position_that_is_not_finite():
    rec = reconcile_resume(HAND, PROFILE, 7, (float("nan"), 10, 0.3))
    assert rec.at == 7 and rec.position_mm is None and not rec.recognised


# ---- an ABORT stops a print move partway: resume prints exactly the rest --------------------------------
class _AbortMidway(a3200.VirtualA3200):
    """Paces one filament and ABORTs it (a watchdog, another client) partway along its print move."""

    def __init__(self, profile, after: int):
        super().__init__(profile, abort_stops_midway=True)
        self.after, self.cut_line, self._armed = after, None, False

    def _handle(self, line: str):
        text = " ".join(line.split())
        if (
            self.cut_line is None
            and self.state.commands > self.after
            and text.startswith("$DO[")
            and text.endswith("= 1")
        ):
            self._armed = True
            self.time_scale = 1.0  # this filament in real time: its print move holds the reply ~1 s
        reply = super()._handle(line)
        if self._armed and text.startswith("G1") and _XY.search(text) and self.machine.open_valves:
            self._armed, self.cut_line = False, text
            threading.Timer(0.3, lambda: self.handle_line("ABORT X Y Z")).start()
        return reply


def _length(seg) -> float:
    (a, b, _) = seg
    return math.dist(a, b)


@pytest.mark.slow
def test_print_move_aborted_partway_then_resumed_prints_the_rest_once(tmp_path, capsys, reference):
    d = _design(tmp_path)
    ctl = _AbortMidway(PROFILE, after=180)
    server, url = a3200.serve_tcp(ctl)
    try:
        code = main(["print", str(d), "-p", PROFILE.name, "--port", url, "--dispenser-port", "none", "--yes"])
        assert code == 4 and ctl.cut_line is not None  # the controller answered '#' (motion aborted)
        assert ctl.machine.is_safe()
        ctl.time_scale = 0.0
        journal = tmp_path / "d.pgm.journal.jsonl"
        code, res = _resume(journal, capsys)
        assert code == 0 and res["status"] == "done", res
        assert _reconcile_event(journal)["from_mm"] is not None  # resumed from where the machine stopped
        got = _plate(ctl.machine)
        missing, extra = reference - got, got - reference
        # the one cut filament A->B is there as A->P and P->B: nothing missing, nothing twice
        assert sum(missing.values()) == 1 and sum(extra.values()) == 2, (missing, extra)
        ((a, b, tool),) = missing
        halves = sorted(extra, key=lambda s: s[0] != a)
        assert halves[0][0] == a and halves[1][1] == b
        # they meet where the machine stopped, to the program's 4-decimal resolution (the resume moves to
        # the reported stop point written with 4 decimals; the deposit's own end is rounded here: one
        # last digit apart when the stop point falls on a rounding boundary, 1 of ~20 runs)
        assert math.dist(halves[0][1], halves[1][0]) <= 1.5e-4
        assert {s[2] for s in halves} == {tool}
        assert _length(halves[0]) + _length(halves[1]) == pytest.approx(_length((a, b, tool)), abs=1e-3)
        assert 0 < _length(halves[0]) < _length((a, b, tool))
    finally:
        server.close()


def test_resume_preamble_closes_every_valve_before_the_start_lines_home_the_machine():
    """A host killed mid-filament leaves a valve open: homing with it open would draw a filament."""
    from fab.job.resume import MachineState, resume_preamble

    state = MachineState(
        position_mm=(40.0, 21.68, 0.3), tool=0, open_valves=(0,), tool_inks=("magnetic", "inactive")
    )
    pre = resume_preamble(PROFILE, state)
    home = pre.index("HOME X Y Z")
    assert {"$DO[0].X = 0", "$DO[1].X = 0"} <= set(pre[:home])
    m = Machine(PROFILE)
    for line in ["ENABLE X Y Z", "HOME X Y Z", "G71", "G76", "G90", "G1 X40 Y21.68 Z0.3 F10", "$DO[0].X = 1"]:
        m.execute(line)
    for line in pre:
        m.execute(line)
    assert m.deposits == []  # nothing drawn on the way back
    assert m.position_mm == pytest.approx((40.0, 21.68, 0.3)) and m.open_valves == {0}
