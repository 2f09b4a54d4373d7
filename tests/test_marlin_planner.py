"""Marlin's planner is asynchronous: G0/G1 are answered ``ok`` once QUEUED, M42 acts the moment it
is parsed, G4/M400/M0/G28/M84 wait for the queue to empty (MarlinFirmware/Marlin #3214, #11060;
Marlin/src/gcode/control/M42.cpp has no planner.synchronize()). voxfab must be true to it:

- the program puts the profile's valve.sync_command (M400) before every valve line;
- the virtual Marlin runs moves as Marlin does (so the old program, without M400, prints wrong);
- the serial driver counts a line as executed only once a synchronising command's ok has come, so a
  resume after a reset (planner lost) misses nothing; the print moves in doubt are reported.

Expected orders and positions are written out by hand from those rules, not taken from the module.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import operator
import random
from collections import Counter
from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from design.designfile import load_design
from fab.compiler import compile_job
from fab.decode import DecodeError, decode_filaments
from fab.emit import emit_program
from fab.emit.reader import read_program
from fab.errors import BadInput, MachineFault
from fab.job.session import print_job
from fab.journal import read_journal
from fab.printers.gcode_serial import GcodeSerialPrinter, program_commands
from fab.printers.machine import Machine
from fab.printers.simulated import SimulatedPrinter
from fab.profiles import PROFILE_DIR, load_profile
from fab.timing import estimate
from fab.toolpath import NO_PROV, DispenseOff, DispenseOn, Dwell, Print, Toolpath, Travel
from fab.virtual.marlin import MarlinFaults, VirtualMarlin, serve_marlin

MARLIN = load_profile("marlin-pneumatic")
DESIGN = """name: qc
beam: {length_mm: 20, voxel_length_mm: 5, layers: 3}
levels: [3, -2, 0, 1]
field: {magnitude_mT: 40}
"""
ON, OFF = "M42 P6 S255", "M42 P6 S0"
HOME = Machine(MARLIN).home_mm  # where G28 leaves the nozzle (machine frame)


def L(n: int, cmd: str) -> bytes:
    payload = f"N{n} {cmd}"
    return f"{payload}*{functools.reduce(operator.xor, payload.encode(), 0)}\n".encode()


@pytest.fixture(scope="module")
def job(tmp_path_factory):
    d = tmp_path_factory.mktemp("job") / "d.yaml"
    d.write_text(DESIGN)
    tp = compile_job([load_design(d)], MARLIN)
    return d, tp, emit_program(tp, MARLIN, design_name="qc")


def _filaments(deposits) -> list[tuple]:
    return [(d.start_xyz_plate, d.end_xyz_plate, d.tool, d.ink) for d in deposits]


def _plate(deposits) -> Counter:
    return Counter(
        (tuple(round(v, 4) for v in d.start_xyz_plate), tuple(round(v, 4) for v in d.end_xyz_plate), d.ink)
        for d in deposits
    )


def _print_over_pty(lines: list[str]) -> VirtualMarlin:
    """Stream ``lines`` with the real driver to a virtual Marlin on a pty; the firmware afterwards."""
    server, fw = serve_marlin(MARLIN)
    try:
        with GcodeSerialPrinter(MARLIN, server.path, operator=lambda message: True) as pr:
            pr.run(lines)
        assert not server.handler_errors
    finally:
        server.close()
    return fw


# ---- 1. the program: M400 before every valve line ------------------------------------------------
def test_every_valve_line_follows_m400_and_nothing_else_changes(job):
    _, tp, lines = job
    body = lines[9:]
    valve_at = [i for i, line in enumerate(body) if line in (ON, OFF)]
    assert valve_at and all(body[i - 1] == "M400" for i in valve_at)
    assert body.count("M400") == len(valve_at)  # one per valve line, none elsewhere
    # without the M400 lines the body is what a profile without a sync command gets (same toolpath)
    plain = dataclasses.replace(
        MARLIN, connection=dataclasses.replace(MARLIN.connection, kind="simulated"), tools=tuple(
            dataclasses.replace(t, valve=dataclasses.replace(t.valve, sync_command=None)) for t in MARLIN.tools
        ),
    )  # fmt: skip
    other = emit_program(dataclasses.replace(tp, profile=plain.name), plain, design_name="qc")
    assert [x for x in body if x != "M400"] == other[9:]
    # the strict reader understands it: the same ops as the compiled toolpath, no extra op
    back = read_program(lines, MARLIN)
    assert [type(op) for op in back.ops if not type(op).__name__ == "Comment"] == [
        type(op) for op in tp.ops if not type(op).__name__ == "Comment"
    ]


def test_the_reader_refuses_a_valve_line_without_its_m400_and_a_stray_m400(job):
    _, _, lines = job
    i = lines.index(ON)
    for bad, why in (
        (lines[: i - 1] + lines[i:], "without M400"),  # the M400 before a valve line removed
        (lines[:i] + ["G4 P0"] + lines[i:], "must be followed by a valve line"),  # M400 then a dwell
    ):
        from fab.emit.header import make_header

        body = bad[9:]
        prog = make_header(body, MARLIN, design_name="qc") + body
        with pytest.raises(BadInput, match=why):
            read_program(prog, MARLIN)


def test_sync_command_is_validated_naming_the_key(tmp_path):
    data = yaml.safe_load((PROFILE_DIR / "marlin-pneumatic.yaml").read_text())
    data["tools"][0]["valve"]["sync_command"] = "G4 P0"
    (tmp_path / "a.yaml").write_text(yaml.safe_dump(data))
    with pytest.raises(BadInput, match=r"tools\[0\]\.valve.*sync_command.*M400.*'G4 P0'"):
        load_profile(str(tmp_path / "a.yaml"))
    data = yaml.safe_load((PROFILE_DIR / "aerotech-a3200-dual.yaml").read_text())
    data["tools"][0]["valve"]["sync_command"] = "M400"
    (tmp_path / "b.yaml").write_text(yaml.safe_dump(data))
    with pytest.raises(BadInput, match=r"tools\[0\]\.valve.*only an mcode valve"):
        load_profile(str(tmp_path / "b.yaml"))


def test_m400_costs_one_command_overhead_and_no_extra_stop():
    """Hand case: lower, valve on, dwell, print 5 mm, valve off. A valve op already stops the machine,
    so the sync line adds exactly command_overhead_s per valve op: 2 x 0.01 s."""
    motion = dataclasses.replace(MARLIN.motion, command_overhead_s=0.01)
    synced = dataclasses.replace(MARLIN, motion=motion)
    tool = dataclasses.replace(
        MARLIN.tools[0], valve=dataclasses.replace(MARLIN.tools[0].valve, sync_command=None)
    )
    unsynced = dataclasses.replace(
        synced, tools=(tool,), connection=dataclasses.replace(MARLIN.connection, kind="simulated")
    )
    ops = (
        Travel((30.0, 30.0, 0.3), 5.0, "lower", NO_PROV),
        DispenseOn(0, NO_PROV),
        Dwell(0.3, "start_flow", NO_PROV),
        Print((30.0, 30.0, 0.3), (35.0, 30.0, 0.3), 5.0, 0, "magnetic", 1, NO_PROV),
        DispenseOff(0, NO_PROV),
    )
    a = estimate(Toolpath(ops, synced.name, (), (0.0, 0.0, 0.0), 0, {}), synced)
    b = estimate(Toolpath(ops, unsynced.name, (), (0.0, 0.0, 0.0), 0, {}), unsynced)
    assert a.total_s - b.total_s == pytest.approx(0.02, abs=1e-12)
    assert a.overhead_s == pytest.approx(7 * 0.01) and a.stops == b.stops
    # the print move alone, by hand: 5 mm at 5 mm/s from rest to rest, a = 1500 mm/s^2
    v, acc = 5.0, 1500.0
    assert a.printing_s == pytest.approx(5.0 / v + v / acc, rel=1e-12)
    # the machine model (independent planner) running the emitted text agrees, M400 lines included
    lines = emit_program(Toolpath(ops, synced.name, (), (0.0, 0.0, 0.0), 0, {}), synced, design_name="t")
    assert lines.count("M400") == 2
    m = Machine(synced, require_homing=False)
    m.position_mm = (0.0, 0.0, 0.0)  # where the toolpath starts (the compiler's origin)
    for line in lines[9 + len(synced.dialect.start) : len(lines) - len(synced.dialect.end)]:
        m.execute(line)
    assert m.clock_s == pytest.approx(a.total_s, rel=1e-9)


# ---- 2. the planner ------------------------------------------------------------------------------
@pytest.fixture
def fw():
    f = VirtualMarlin(MARLIN, advanced_ok=True)
    f.reset()
    assert f(L(0, "M110 N0")) == b"ok N0 P15 B3\n"
    assert f(L(1, "G28")) == b"ok N1 P15 B3\n"
    return f


def test_m42_runs_before_the_moves_queued_ahead_of_it(fw):
    """G1 x3, M42, G1, M400: every line is ok'd at once, M42 acts first, the moves run at M400."""
    seq = ["G1 X10 Y10 Z1 F600", "G1 X20 F600", "G1 Z0.3 F300", ON, "G1 X25 F300", "M400"]
    replies = [fw(L(2 + k, cmd)) for k, cmd in enumerate(seq)]
    # ADVANCED_OK counts the free planner blocks: 15, minus one per queued move
    assert replies[:5] == [b"ok N2 P14 B3\n", b"ok N3 P13 B3\n", b"ok N4 P12 B3\n", b"ok N5 P12 B3\n",
                           b"ok N6 P11 B3\n"]  # fmt: skip
    assert replies[5] == b"ok N7 P15 B3\n"
    assert fw.ran == ["G28", ON, "G1 X10 Y10 Z1 F600", "G1 X20 F600", "G1 Z0.3 F300", "G1 X25 F300", "M400"]
    assert fw.executed == ["G28", *seq]  # the parser took them in order
    # so the valve was open during the travel, the lowering and the print: four deposits, by hand
    # (the first starts where G28 left the nozzle: HOME)
    got = [(d.start_xyz_plate, d.end_xyz_plate) for d in fw.machine.deposits]
    assert got == [
        (HOME, (10.0, 10.0, 1.0)),
        ((10.0, 10.0, 1.0), (20.0, 10.0, 1.0)),
        ((20.0, 10.0, 1.0), (20.0, 10.0, 0.3)),
        ((20.0, 10.0, 0.3), (25.0, 10.0, 0.3)),
    ]


def test_with_m400_before_the_valve_only_the_print_deposits(fw):
    seq = ["G1 X10 Y10 Z1 F600", "G1 X20 F600", "G1 Z0.3 F300", "M400", ON, "G4 P300", "G1 X25 F300",
           "M400", OFF]  # fmt: skip
    for k, cmd in enumerate(seq):
        fw(L(2 + k, cmd))
    assert fw.ran == ["G28", "G1 X10 Y10 Z1 F600", "G1 X20 F600", "G1 Z0.3 F300", "M400", ON, "G4 P300",
                      "G1 X25 F300", "M400", OFF]  # fmt: skip
    assert [(d.start_xyz_plate, d.end_xyz_plate) for d in fw.machine.deposits] == [
        ((20.0, 10.0, 0.3), (25.0, 10.0, 0.3))
    ]


def test_a_full_planner_runs_its_oldest_move_when_another_arrives(fw):
    moves = [f"G1 X{k + 1} F6000" for k in range(17)]
    for k, cmd in enumerate(moves):
        fw(L(2 + k, cmd))
    # 15 blocks fit (BLOCK_BUFFER_SIZE - 1); the 16th and 17th each wait for the oldest to finish
    assert fw.ran == ["G28", moves[0], moves[1]]
    assert fw.machine.position_mm == (2.0, HOME[1], HOME[2]) and len(fw.planner) == 15
    # M114 reports the planned ("projected") position, as Marlin 2.x does without M114_LEGACY
    assert fw(L(19, "M114")).decode().startswith(f"X:17.00 Y:{HOME[1]:.2f} Z:{HOME[2]:.2f}")
    assert fw(L(20, "G4 P0")) == b"ok N20 P15 B3\n" and fw.machine.position_mm == (17.0, HOME[1], HOME[2])


@pytest.mark.parametrize("how", ["reset", "M112", "M410", "M84 S60"])
def test_what_ends_or_keeps_the_queued_moves(fw, how):
    for k, cmd in enumerate(["G1 X10 F600", "G1 X20 F600", "G1 X30 F600"]):
        fw(L(2 + k, cmd))
    if how == "reset":
        fw.reset()
    elif how == "M112":
        fw(L(5, "M112"))
    elif how == "M410":  # quickstop (emergency parser): dropped, the parser's position follows
        fw(L(5, "M410"))
    else:  # M84 S<t> only sets the stepper timeout: no synchronisation
        fw(L(5, how))
    if how == "M84 S60":
        assert fw.lost_moves == [] and len(fw.planner) == 3 and fw.machine.position_mm == HOME
        fw(L(6, "M400"))  # the steppers stayed on: the moves still run
        assert fw.machine.position_mm == (30.0, HOME[1], HOME[2])
        return
    assert fw.lost_moves == ["G1 X10 F600", "G1 X20 F600", "G1 X30 F600"]  # none of them ran
    assert not fw.planner and fw.machine.position_mm[0] == HOME[0]
    if how == "M410":
        assert fw.logic.position_mm == fw.machine.position_mm


def test_a_host_gone_quiet_finds_its_moves_run(fw):
    fw(L(2, "G1 X10 F600"))
    t = fw._last_rx
    fw.tick(t + fw.idle_drain_s / 2)
    assert fw.ran == ["G28"]  # still queued while the host keeps talking
    fw.tick(t + fw.idle_drain_s * 1.01)  # (t + d) - t can round below d
    assert fw.ran == ["G28", "G1 X10 F600"] and fw.machine.position_mm == (10.0, HOME[1], HOME[2])
    fw(L(3, "G1 X20 F600"))
    fw.on_disconnect()  # the host let go of the port: the board keeps power, the move runs
    assert fw.machine.position_mm == (20.0, HOME[1], HOME[2])


# ---- 3. through the real driver and a pty: the old program prints wrong, the new one right -------
@pytest.mark.slow
def test_old_program_without_m400_prints_wrong_new_program_decodes_exactly(job):
    _, tp, lines = job
    # what voxfab wrote before valve.sync_command (and before the syncs inside serpentines, G4 P0)
    old = [line for line in lines if line not in ("M400", "G4 P0")]
    fw_old = _print_over_pty(old)
    fw_new = _print_over_pty(lines)
    # the synchronous reference: the simulated printer runs each line to the end before the next
    ref = SimulatedPrinter(MARLIN)
    ref.run(lines)
    want = [tuple(b.levels) for b in tp.beams]
    assert decode_filaments(_filaments(fw_new.machine.deposits), tp.beams, MARLIN) == want
    assert _plate(fw_new.machine.deposits) == _plate(ref.machine.deposits)
    # the old program: the valve opened while the nozzle still travelled and lowered, and closed as
    # each print move started (those ran dry)
    lowering = [d for d in fw_old.machine.deposits if d.start_xyz_plate[2] != d.end_xyz_plate[2]]
    assert len(lowering) > 50
    printed, laid = _plate(ref.machine.deposits), _plate(fw_old.machine.deposits)
    # hardly a designed filament laid down (only where a long serpentine filled the planner, so its
    # first rows ran before the valve closed)
    assert sum((printed & laid).values()) < 0.1 * sum(printed.values())
    with pytest.raises(DecodeError, match="is on no layer"):  # deposits in mid-air, from lowering
        decode_filaments(_filaments(fw_old.machine.deposits), tp.beams, MARLIN)


@pytest.mark.slow
def test_the_driver_reports_lines_executed_only_once_they_ran(job):
    """on_executed(i) comes only after the firmware really ran line i; an ok (on_progress) does not
    mean that: some print moves are ok'd while still queued (the old rule's mistake)."""
    _, _, lines = job
    server, fw = serve_marlin(MARLIN)
    acked, executed = [], []

    def ran_prints() -> int:
        return sum(1 for c in list(fw.ran) if c.startswith("G1 "))

    try:
        with GcodeSerialPrinter(MARLIN, server.path, operator=lambda message: True) as pr:
            pr.on_executed = lambda i, comment: executed.append((i, ran_prints()))
            pr.run(lines, on_progress=lambda p: acked.append((p.line_index, ran_prints())))
    finally:
        server.close()
    commands = [i for _, i in program_commands(lines)]
    assert [i for i, _ in acked] == commands and [i for i, _ in executed] == commands  # once, in order
    prints_upto = {i: sum(1 for j in commands if j <= i and lines[j].startswith("G1 ")) for i in commands}
    assert all(ran >= prints_upto[i] for i, ran in executed)  # executed means run
    assert any(ran < prints_upto[i] for i, ran in acked)  # ok means queued: not yet run
    assert fw.machine.is_safe()


# ---- 4. resume after a reset: nothing missing, the doubt reported --------------------------------
@pytest.fixture(scope="module")
def reference(job) -> tuple[Counter, dict[int, tuple]]:
    """The plate of an uninterrupted print, and each print move's geometry by program line."""
    _, _, lines = job
    m = Machine(MARLIN, require_homing=False)
    for i, line in enumerate(lines):
        m.execute(line, i)
        m.resume_operator()
    by_line = {}
    for d in m.deposits:
        by_line[d.line_index] = (tuple(round(v, 4) for v in d.start_xyz_plate),
                                 tuple(round(v, 4) for v in d.end_xyz_plate), d.ink)  # fmt: skip
    return _plate(m.deposits), by_line


def _reset_points(lines: list[str]) -> list[tuple[str, int]]:
    """Wire line numbers to reset at: three random ones (seeded) and the M400 right after a print
    move, where the move has been ok'd (queued) but not run. Wire N = command position + 1."""
    commands = [c for c, _ in program_commands(lines)]
    after_print = next(
        k for k in range(40, len(commands)) if commands[k - 1].startswith("G1 ") and commands[k] == "M400"
    )
    # and the valve-on right after its M400: the journal ends at the M400, the resume goes on with
    # the valve line, so the preamble's moves must have run before it (they deposit otherwise)
    valve_on = next(k for k in range(40, len(commands)) if commands[k] == ON and commands[k - 1] == "M400")
    points = [("after-print", after_print + 1), ("at-valve-on", valve_on + 1)]
    for seed in (1, 2, 3, 4, 5):
        points.append((f"seed{seed}", random.Random(seed).randrange(20, len(commands) - 5)))
    return points


@pytest.mark.slow
def test_resume_after_a_reset_anywhere_misses_nothing_and_reports_the_doubt(tmp_path, job, reference):
    _, _, lines = job
    ref_plate, by_line = reference
    for name, at_line in _reset_points(lines):
        folder = tmp_path / name
        folder.mkdir()
        d = folder / "d.yaml"
        d.write_text(DESIGN)
        server, fw = serve_marlin(MARLIN, faults=MarlinFaults(reset_at_line=at_line))
        try:
            with pytest.raises(MachineFault):
                print_job([d], MARLIN.name, port=server.path)
            assert fw.resets >= 2  # the connect, then the injected one
            journal = folder / "d.gcode.journal.jsonl"
            st = read_journal(journal)
            fault = [e for e in st.events if e["type"] == "fault"][-1]
            maybe = fault.get("maybe_deposited") or []
            before = _plate(fw.plate)
            # the old rule (resume after the last ok) would have skipped these queued, never-run moves
            skipped = [m for m in maybe if by_line[m["line"]] not in before]
            res = print_job([], None, resume=journal)
            assert res["status"] == "done"
            got = _plate(fw.plate)
        finally:
            server.close()
        assert not ref_plate - got, f"{name}: deposits missing after the resume"
        extra = got - ref_plate
        doubtful = Counter(by_line[m["line"]] for m in maybe)
        assert not extra - doubtful, f"{name}: a doubled deposit that was not reported: {extra - doubtful}"
        assert len({m["at"] for m in maybe}) <= 1  # at most the one filament being printed
        if name == "after-print":
            assert maybe and skipped == maybe  # queued, lost in the reset, reported, printed again
            assert read_journal(journal).events[-1]["type"] == "done"
            resume_ev = [e for e in read_journal(journal).events if e["type"] == "resume"][-1]
            assert resume_ev["reprints"] == maybe
            assert "partly deposited" in (folder / "d.gcode.log").read_text()
            assert json.loads(json.dumps(maybe))[0]["at"].startswith("beam=0 layer=")


def test_the_journal_ends_at_a_synchronising_line_after_a_reset(tmp_path, job):
    """After a reset the journal's last line is one whose ok proved everything before it ran."""
    _, _, lines = job
    d = tmp_path / "d.yaml"
    d.write_text(DESIGN)
    at_line = _reset_points(lines)[0][1]
    server, fw = serve_marlin(MARLIN, faults=MarlinFaults(reset_at_line=at_line))
    try:
        with pytest.raises(MachineFault):
            print_job([d], MARLIN.name, port=server.path)
    finally:
        server.close()
    st = read_journal(tmp_path / "d.gcode.journal.jsonl")
    last = lines[st.last_confirmed].split()[0]
    assert last in ("M400", "G4", "G28", "M0", "M84")
    assert Path(tmp_path / "d.gcode.log").exists()


# ---- 5. property: with the sync lines, the asynchronous firmware deposits what a synchronous one does
def _dual_marlin():
    """The shipped two-nozzle G-code machine behind a Marlin serial port (sync command derived)."""
    data = yaml.safe_load((PROFILE_DIR / "simulated.yaml").read_text())
    data["name"] = "dual-marlin"
    data["connection"] = {"kind": "gcode-serial", "baudrate": 115200, "rx_buffer_bytes": 127}
    from design.validate import from_dict
    from fab.profiles import Profile

    return from_dict(Profile, data, "dual-marlin")


def _feed(fw: VirtualMarlin, lines: list[str]) -> None:
    """Send a program line by line, numbered; an operator pause is released with M108 at once."""
    fw.reset()
    assert fw(L(0, "M110 N0")).endswith(b"ok\n")
    n = 0
    for cmd, _ in program_commands(lines):
        n += 1
        out = fw(L(n, cmd))
        if fw.machine.paused_for_operator is not None:
            out += fw(b"M108\n")
        assert b"Error" not in out and b"Unknown" not in out, (cmd, out)
    fw(L(n + 1, "M400"))


@given(
    levels=st.lists(st.integers(-3, 3), min_size=1, max_size=5),
    voxel_mm=st.sampled_from([2.0, 5.0]),
    dual=st.booleans(),
)
@pytest.mark.slow
@settings(max_examples=12, deadline=None)
def test_synced_programs_deposit_on_the_async_planner_what_the_synchronous_machine_does(
    levels, voxel_mm, dual
):
    from design.designfile import Beam, Design, Field

    profile = _dual_marlin() if dual else MARLIN
    design = Design(
        name="p", beam=Beam(length_mm=voxel_mm * len(levels), voxel_length_mm=voxel_mm, layers=3),
        levels=tuple(levels), field=Field(magnitude_mT=40.0),
    )  # fmt: skip
    tp = compile_job([design], profile)
    lines = emit_program(tp, profile, design_name="p")
    fw = VirtualMarlin(profile)
    _feed(fw, lines)
    sync = Machine(profile)  # runs every line to its end before the next: what the program means
    for i, line in enumerate(lines):
        sync.execute(line, i)
        sync.resume_operator()
    assert _plate(fw.plate) == _plate(sync.deposits)
    assert decode_filaments(_filaments(fw.plate), tp.beams, profile) == [tuple(levels)]


# ---- 6. the host killed outright: the journal's queued records and the wire window name the doubt --
class KillingMarlin(VirtualMarlin):
    """SIGKILLs the host right after queuing a print move, before its ok goes out."""

    def __init__(self, profile, after: int, **kw):
        super().__init__(profile, **kw)
        self.after, self.proc, self.killed_on = after, None, None

    def _execute(self, text, n):
        out = super()._execute(text, n)
        if (
            self.proc is not None
            and self.killed_on is None
            and len(self.executed) > self.after
            and text.startswith("G1 ")
            and self.machine.open_valves
        ):
            self.killed_on = (text, len(self.plate))
            self.proc.kill()
            self.proc.wait()
        return out


@pytest.mark.slow
@pytest.mark.parametrize("after", [150, 420])
def test_host_killed_with_a_print_move_queued_resume_reports_it_and_misses_nothing(
    tmp_path, reference, after
):
    import subprocess
    import sys

    ref_plate, by_line = reference
    d = tmp_path / "d.yaml"
    d.write_text(DESIGN)
    fw = KillingMarlin(MARLIN, after=after)
    from fab.virtual.pty import PtyServer

    server = PtyServer(fw)
    server.start()
    try:
        fw.proc = subprocess.Popen(
            [sys.executable, "-c", "from fab.cli import run; run()", "print", str(d), "-p", MARLIN.name,
             "--port", server.path, "--yes"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        assert fw.proc.wait(timeout=60) != 0 and fw.killed_on is not None
        journal = tmp_path / "d.gcode.journal.jsonl"
        for _ in range(100):  # the board, left alone, runs what it had queued
            if not fw.planner:
                break
            import time

            time.sleep(0.02)
        before = _plate(fw.plate)
        res = print_job([], None, resume=journal)
        got = _plate(fw.plate)
    finally:
        server.close()
    assert res["status"] == "done"
    assert not ref_plate - got  # nothing missing
    extra = got - ref_plate
    reprints = res.get("reprints") or []
    assert extra, "the queued print move ran after the host died: the resume prints it a second time"
    assert not extra - Counter(by_line[m["line"]] for m in reprints)  # and that was said beforehand
    assert sum(extra.values()) <= 2 and len(before) < len(got)
    ev = [e for e in read_journal(journal).events if e["type"] == "resume"][-1]
    assert ev["reprints"] == reprints


@pytest.mark.parametrize("stop_after", [60, 200])
def test_a_stop_mid_print_drops_the_queued_moves_closes_the_valve_and_lifts(job, stop_after):
    """Ctrl-C mid-print: the driver's safe stop begins with M410, so the moves still in Marlin's
    planner never run (the nozzle does not finish up to 15 more moves), then valves off and the lift."""
    _, _, lines = job
    # stop on the ok of a print move (valve open, dwell done): Marlin has queued it
    at = next(i for i in range(stop_after, len(lines)) if lines[i].startswith("G1 X") and lines[i - 2] == ON)
    server, fw = serve_marlin(MARLIN)

    def progress(p):
        if p.line_index >= at:
            raise KeyboardInterrupt

    try:
        with GcodeSerialPrinter(MARLIN, server.path, operator=lambda message: True) as pr:
            with pytest.raises(KeyboardInterrupt):
                pr.run(lines, on_progress=progress)
        assert not server.handler_errors
    finally:
        server.close()
    ran = fw.ran  # what the machine did, in Marlin's order (a queued move when it ran)
    assert "M410" in ran
    after = ran[ran.index("M410") + 1 :]
    safe = {OFF, "M400", "M105", "M110 N0", "M410", "M108"}
    lifts = [c for c in after if c not in safe]
    # after the quickstop only the safe stop ran: valve off and one pure-Z lift, no program move
    assert OFF in after and all(c.startswith("G0 Z") for c in lifts) and len(lifts) <= 1, after
    assert fw.machine.open_valves == set()
    assert fw.machine.position_mm[2] >= MARLIN.process.safe_z_mm - 1e-9  # lifted to safe Z
    # what the planner held at the stop was dropped unrun, not finished
    assert all(m.startswith(("G0", "G1")) for m in fw.lost_moves)
