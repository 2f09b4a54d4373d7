"""The simulated printer: programs from the emitters run, deposit and decode; faults recover or stop safely."""

from __future__ import annotations

import random
import sys
import threading
import time
from pathlib import Path

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from design.designfile import Beam, Design, Field
from fab.errors import EXIT_INTERRUPTED, BadInput, MachineFault, PrinterIOError, VoxfabError
from fab.printers.faults import FaultPlan
from fab.printers.simulated import PROBES, SimulatedPrinter
from fab.profiles import load_profile
from fab.toolpath import Print, ToolChange

sys.path.insert(0, str(Path(__file__).parent / "golden"))
from handbuilt_toolpaths import handbuilt  # noqa: E402  (D's hand-built toolpath, no compiler)

import fab.emit as emit

SIM = load_profile("simulated")
AERO = load_profile("aerotech-a3200-dual")
SWAP = load_profile("marlin-pneumatic")
PROFILES = {"gcode": SIM, "aerobasic": AERO}


def handbuilt_job(profile):
    tp = handbuilt(profile.name, two_tools=len(profile.tools) > 1, t1_offset=profile.tools[-1].offset_mm)
    return tp, emit.emit_program(tp, profile, design_name="golden")


def expected_prints(tp):
    return [(op.start, op.end, op.tool) for op in tp.ops if isinstance(op, Print)]


def approx_deposits(printer):
    return [
        (tuple(round(c, 6) for c in d.start_xyz_plate), tuple(round(c, 6) for c in d.end_xyz_plate), d.tool)
        for d in printer.deposits
    ]


def rounded(prints):
    return [(tuple(round(c, 6) for c in s), tuple(round(c, 6) for c in e), t) for s, e, t in prints]


# -- a real program: deposits are the toolpath's prints ------------------------------------------


@pytest.mark.parametrize("dialect", ["gcode", "aerobasic"])
def test_handbuilt_program_deposits_exactly_the_toolpath_prints(dialect):
    profile = PROFILES[dialect]
    tp, lines = handbuilt_job(profile)
    pr = SimulatedPrinter(profile)
    seen = []
    pr.run(lines, on_progress=seen.append)
    # the toolpath IR is the ground truth; the printer only read program text
    assert approx_deposits(pr) == rounded(expected_prints(tp))
    assert pr.machine.executed == list(range(len(lines)))
    assert [p.line_index for p in seen] == list(range(len(lines)))
    assert seen[-1].confirmed == len(lines)
    assert any(p.comment and "layer=1" in p.comment for p in seen)
    st_ = pr.status()
    assert st_.state == "done" and st_.valves_open == () and pr.machine.is_safe()
    assert pr.decode_levels(tp.beams) == [(1, -1)]


def test_manual_swap_program_asks_the_operator_and_decodes():
    tp, lines = handbuilt_job(SWAP)
    asked = []

    def operator(msg):
        st_ = pr.status()
        asked.append((msg, st_.state, st_.valves_open))
        return True

    pr = SimulatedPrinter(SWAP, operator=operator)
    pr.run(lines)
    # asked once, while paused, with the valve closed
    assert asked == [("load the inactive ink syringe, then resume", "paused", ())]
    assert approx_deposits(pr) == rounded(expected_prints(tp))
    assert {d.ink for d in pr.deposits} == {"magnetic", "inactive"}  # one tool, two inks
    assert pr.decode_levels(tp.beams) == [(1, -1)]
    # an operator who says no: the run stops safely
    pr2 = SimulatedPrinter(SWAP, operator=lambda msg: False)
    with pytest.raises(VoxfabError) as ei:
        pr2.run(lines)
    assert ei.value.exit_code == EXIT_INTERRUPTED and pr2.machine.is_safe()


# -- compile -> emit -> run -> decode, both dialects --------------------------------------------

DESIGNS = [
    Design(beam=Beam(10, 2, 3, width_mm=1.44), levels=(3, -2, 1, 0, -3), field=Field(40.0, 90.0), name="a"),
    Design(beam=Beam(8, 2, 2, width_mm=0.96), levels=(-2, 2, 1, -1), field=Field(40.0, 90.0), name="b"),
]


@pytest.mark.parametrize("name", ["simulated", "aerotech-a3200-dual", "marlin-pneumatic"])
def test_compiled_job_prints_and_decodes_to_the_design_levels(name):
    import fab.compiler as compiler
    profile = load_profile(name)
    tp = compiler.compile_job(DESIGNS, profile)
    lines = emit.emit_program(tp, profile, design_name="ab")
    at_pause = []
    pr = SimulatedPrinter(profile, operator=lambda msg: at_pause.append(pr.machine.is_safe()) or True)
    pr.run(lines)
    assert pr.decode_levels(tp.beams) == [d.levels for d in DESIGNS]
    # a compiled syringe swap happens with the valve closed and the nozzle at the safe Z
    assert at_pause == [True] * sum(1 for op in tp.ops if type(op).__name__ == "OperatorPause")
    assert bool(at_pause) == profile.manual_swap
    assert approx_deposits(pr) == rounded(expected_prints(tp))


@settings(max_examples=8, deadline=None)
@given(
    levels=st.lists(st.integers(-2, 2), min_size=2, max_size=5),
    dialect=st.sampled_from(["gcode", "aerobasic"]),
)
def test_random_levels_round_trip_through_the_printer(levels, dialect):
    import fab.compiler as compiler
    profile = PROFILES[dialect]
    d = Design(
        beam=Beam(2.0 * len(levels), 2, 2, width_mm=0.96), levels=tuple(levels), field=Field(40.0, 90.0)
    )
    tp = compiler.compile_job([d], profile)
    pr = SimulatedPrinter(profile)
    pr.run(emit.emit_program(tp, profile, design_name="r"))
    assert pr.decode_levels(tp.beams) == [tuple(levels)]


# -- clock ------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["simulated", "aerotech-a3200-dual", "marlin-pneumatic"])
def test_clock_within_one_percent_of_the_estimator_and_faster_than_real_time(name):
    import fab.compiler as compiler
    import fab.timing as timing
    profile = load_profile(name)
    tp = compiler.compile_job(DESIGNS, profile)
    lines = emit.emit_program(tp, profile, design_name="ab")
    est = timing.estimate(tp, profile)
    clocks = []
    pr = SimulatedPrinter(profile)
    t0 = time.perf_counter()
    pr.run(lines, on_progress=lambda p: clocks.append(pr.machine.clock_s))
    wall = time.perf_counter() - t0
    # The machine starts at home (Z at the top) but the toolpath at its start point: compare from the
    # end of the first move on. A tool change is a comment in the program, so the machine spends only
    # its moves on it, while the estimator adds process.tool_change_s per ToolChange.
    first_move_op = next(i for i, op in enumerate(tp.ops) if type(op).__name__ in ("Travel", "Print"))
    first_move_line = next(i for i, ln in enumerate(lines) if ln.startswith(("G0 ", "G1 ")))
    # the end lines (dialect.end) are not ops: take their command overhead out
    machine_s = (
        clocks[-1] - clocks[first_move_line] - profile.motion.command_overhead_s * len(profile.dialect.end)
    )
    expected = float(est.per_op_s[first_move_op + 1 :].sum()) - sum(
        profile.process.tool_change_s for op in tp.ops if isinstance(op, ToolChange)
    )
    assert machine_s == pytest.approx(expected, rel=0.01)
    assert wall < clocks[-1] / 20  # far faster than real time


@pytest.mark.slow
def test_realtime_pacing_follows_the_speedup_factor():
    lines = ["G21", "G90", "G28", "G0 X0 Y0 Z50 F600", "G4 P400", "G0 Z60 F600"]
    pr = SimulatedPrinter(SIM, realtime=10.0, verify_header=False)
    t0 = time.perf_counter()
    pr.run(lines)
    wall = time.perf_counter() - t0
    sim = pr.machine.clock_s  # 50 mm at 10 mm/s, 0.4 s dwell, 10 mm: about 6.5 s
    assert wall == pytest.approx(sim / 10.0, rel=0.3, abs=0.05)


# -- abort, pause ------------------------------------------------------------------------------


def _abort_at(profile, lines, k):
    pr = SimulatedPrinter(profile)

    def cb(p):
        if p.line_index == k:
            pr.abort()

    with pytest.raises(VoxfabError) as ei:
        pr.run(lines, on_progress=cb)
    return pr, ei.value


@pytest.mark.slow
@pytest.mark.parametrize("dialect", ["gcode", "aerobasic"])
def test_abort_at_every_line_leaves_the_machine_safe(dialect):
    profile = PROFILES[dialect]
    tp, lines = handbuilt_job(profile)
    for k in range(len(lines) - 1):
        pr, err = _abort_at(profile, lines, k)
        m = pr.machine
        assert err.exit_code == EXIT_INTERRUPTED
        assert not m.open_valves and m.position_mm[2] >= profile.process.safe_z_mm - 1e-9, k
        assert m.executed == list(range(k + 1))  # nothing ran after the abort
        assert pr.status().state == "aborted"
        pr.abort()  # twice is fine
        assert m.is_safe()


@settings(max_examples=30, deadline=None)
@given(
    k=st.integers(0, 10_000), name=st.sampled_from(["gcode", "aerobasic", "swap"]), seed=st.integers(0, 99)
)
@pytest.mark.slow
def test_abort_anywhere_under_faults_is_safe(k, name, seed):
    profile = {**PROFILES, "swap": SWAP}[name]
    _, lines = handbuilt_job(profile)
    k %= len(lines) - 1
    pr = SimulatedPrinter(profile, FaultPlan(seed, drop_reply=0.1, garble=0.1, resend=0.1))
    with pytest.raises(VoxfabError):
        pr.run(lines, on_progress=lambda p: pr.abort() if p.line_index == k else None)
    assert pr.machine.is_safe() and pr.machine.executed == list(range(k + 1))


def test_abort_from_another_thread_during_a_realtime_run():
    tp, lines = handbuilt_job(SIM)
    pr = SimulatedPrinter(SIM, realtime=20.0)
    threading.Timer(0.3, pr.abort).start()
    t0 = time.perf_counter()
    with pytest.raises(VoxfabError, match="aborted by the operator"):
        pr.run(lines)
    assert time.perf_counter() - t0 < 1.0
    assert pr.machine.is_safe()
    assert 0 < len(pr.machine.executed) < len(lines)


def test_pause_closes_valves_and_resume_finishes_the_same_print():
    tp, lines = handbuilt_job(SIM)
    pr = SimulatedPrinter(SIM)
    held = {}
    print_line = next(i for i, ln in enumerate(lines) if ln.startswith("G1 "))

    def cb(p):
        if p.line_index == print_line - 1:  # the valve is open, the print move is next
            pr.pause()
            threading.Timer(0.05, resume).start()

    def resume():
        held["state"] = pr.status().state
        held["valves"] = set(pr.machine.open_valves)
        pr.resume()

    pr.run(lines, on_progress=cb)
    assert held == {"state": "paused", "valves": set()}
    assert pr.decode_levels(tp.beams) == [(1, -1)]
    assert approx_deposits(pr) == rounded(expected_prints(tp))


# -- faults on the simulated link --------------------------------------------------------------


def long_program(n_filaments=400, seed=1):
    r = random.Random(seed)
    lines = ["G21", "G90", "M83", "G28"]
    for _ in range(n_filaments):
        x, y = r.randint(20, 60), r.randint(20, 60)
        lines += [f"G0 X{x} Y{y} Z1 F1200", "G0 Z0.3", "M42 P4 S255", "G4 P200"]
        lines += [f"G1 X{r.randint(20, 60)} F300", "M42 P4 S0", "G0 Z1.3"]
    return lines + ["G0 Z10"]


def test_five_percent_drops_garbles_and_resends_execute_every_line_once_in_order():
    lines = long_program()
    clean = SimulatedPrinter(SIM, verify_header=False)
    clean.run(lines)
    pr = SimulatedPrinter(
        SIM, FaultPlan(seed=7, drop_reply=0.05, garble=0.05, resend=0.05), verify_header=False
    )
    pr.run(lines)
    assert pr.machine.executed == list(range(len(lines)))
    assert pr.deposits == clean.deposits
    s = pr.stats
    n = len(lines)
    # every kind of fault really happened, at about the planned rate
    assert 0.03 * n < s.resends < 0.08 * n
    assert 0.03 * n < s.dropped < 0.08 * n
    assert 0.03 * n < s.garbled < 0.08 * n
    assert s.replays > 0.03 * n  # lost replies were answered from the cache, not re-executed
    assert pr.machine.clock_s > clean.machine.clock_s  # waiting for lost replies costs time


def test_timeout_is_probed_and_recovered():
    lines = long_program(20)
    pr = SimulatedPrinter(SIM, FaultPlan(timeout_at=30), verify_header=False)
    pr.run(lines)
    assert pr.machine.executed == list(range(len(lines)))
    assert pr.stats.timeouts == 1 and pr.stats.replays == 1
    assert pr.stats.wait_s == SIM.connection.timeout_s


@pytest.mark.parametrize(
    "plan,error,executed",
    [
        (FaultPlan(disconnect_at=40), PrinterIOError, 40),
        (FaultPlan(silent_at=41), PrinterIOError, 41),
        (FaultPlan(fault_at=42), MachineFault, 42),
        (FaultPlan(seed=3, drop_reply=0.05, fault_at=43), MachineFault, 43),
    ],
)
def test_disconnect_silence_and_fault_end_safe_with_the_right_error(plan, error, executed):
    lines = long_program(20)
    # line `executed` is a valve-open print in the middle of a filament: the worst moment
    pr = SimulatedPrinter(SIM, plan, verify_header=False)
    with pytest.raises(error) as ei:
        pr.run(lines)
    assert pr.machine.is_safe()
    assert pr.machine.executed == list(range(executed))
    assert f"line {executed + 1}" in str(ei.value)
    if error is MachineFault:
        assert plan.fault_text in str(ei.value)
        assert pr.status().last_error == str(ei.value)


def test_controller_fault_holds_until_acknowledged():
    lines = long_program(5)
    pr = SimulatedPrinter(SIM, FaultPlan(fault_at=10), verify_header=False)
    with pytest.raises(MachineFault):
        pr.run(lines)
    with pytest.raises(MachineFault):  # still faulted
        pr.run(lines, start_at=10)
    pr.acknowledge_faults()
    pr.run(lines, start_at=10)
    assert pr.machine.executed == list(range(len(lines)))


def test_a_refused_line_stops_the_run_safely_with_the_firmware_text():
    lines = long_program(3)
    lines.insert(9, "G1 X250 F300")  # outside the 200 mm travel, valve open
    pr = SimulatedPrinter(SIM, verify_header=False)
    with pytest.raises(
        MachineFault, match=r"line 10 'G1 X250 F300': Move outside travel: X250 \(limits 0..200 mm\)"
    ):
        pr.run(lines)
    assert pr.machine.is_safe() and pr.machine.executed == list(range(9))
    with pytest.raises(MachineFault, match='Unknown command: "G99"'):
        SimulatedPrinter(SIM, verify_header=False).run(["G28", "G99"])


# -- header and bad input ----------------------------------------------------------------------


def test_header_is_verified_before_anything_runs():
    tp, lines = handbuilt_job(SIM)
    edited = list(lines)
    edited[20] = edited[20].replace("1", "2", 1)
    for bad in (edited, lines[:-3]):
        pr = SimulatedPrinter(SIM)
        with pytest.raises(BadInput):
            pr.run(bad)
        assert pr.machine.executed == []
    with pytest.raises(BadInput, match="profile"):
        SimulatedPrinter(AERO).run(lines)  # compiled for another printer
    with pytest.raises(BadInput, match="not a voxfab program"):
        SimulatedPrinter(SIM).run(["G28"])


def test_fault_plan_validation_and_parsing():
    assert FaultPlan.parse("seed=3, drop_reply=0.05,fault_at=12") == FaultPlan(
        3, drop_reply=0.05, fault_at=12
    )
    for spec, key in [
        ("drop_reply=1.5", "drop_reply"),
        ("bogus=1", "bogus"),
        ("fault_at=x", "fault_at"),
        ("garble=-0.1", "garble"),
    ]:
        with pytest.raises(BadInput, match=key):
            FaultPlan.parse(spec)
    for bad in (-1, float("nan"), "fast"):
        with pytest.raises(BadInput, match="realtime"):
            SimulatedPrinter(SIM, realtime=bad)


def test_bad_run_arguments_are_bad_input_and_nothing_runs():
    tp, lines = handbuilt_job(SIM)
    pr = SimulatedPrinter(SIM)
    for kw, key in [({"start_at": -1}, "start_at"), ({"start_at": len(lines) + 1}, "start_at")]:
        with pytest.raises(BadInput, match=key):
            pr.run(lines, **kw)
    with pytest.raises(BadInput, match="lines must be text"):
        pr.run([b"G28"])
    assert pr.machine.executed == []
    pr.run("\n".join(lines) + "\n")  # a whole program text works too
    assert pr.decode_levels(tp.beams) == [(1, -1)]


def test_garbled_replies_show_the_controller_is_there_and_a_garble_storm_is_too_noisy():
    # found by hypothesis (seed 766 below): nine replies in a row to one line lost or garbled, six of
    # them garbled, were counted as nine silent probes: "no answer" from a controller that answered
    lines = long_program(5)
    pr = SimulatedPrinter(SIM, FaultPlan(seed=3, garble=0.5), verify_header=False)
    pr.run(lines)
    assert pr.machine.executed == list(range(len(lines))) and pr.stats.garbled > PROBES
    pr = SimulatedPrinter(SIM, FaultPlan(seed=3, garble=0.999), verify_header=False)
    with pytest.raises(PrinterIOError, match=f"line 1: {SIM.connection.resend_limit + 1} replies garbled"):
        pr.run(lines)
    assert pr.machine.is_safe() and pr.machine.executed == [0]  # it ran once, its answers were noise
    pr = SimulatedPrinter(SIM, FaultPlan(seed=3, drop_reply=0.999), verify_header=False)
    with pytest.raises(PrinterIOError, match=f"no answer to line 1 after {PROBES} probes"):
        pr.run(lines)
    assert pr.machine.is_safe()


@settings(max_examples=20, deadline=None)
# found by hypothesis: garbled replies counted as silence (see the test above)
@example(seed=766, p_drop=0.109375, p_garble=0.125, p_resend=0.0, stall=0)
@given(
    seed=st.integers(0, 10_000),
    p_drop=st.floats(0, 0.2),
    p_garble=st.floats(0, 0.2),
    p_resend=st.floats(0, 0.2),
    stall=st.integers(0, 60),
)
def test_any_recoverable_fault_mix_executes_every_line_once_and_prints_the_same(
    seed, p_drop, p_garble, p_resend, stall
):
    tp, lines = handbuilt_job(SIM)
    plan = FaultPlan(seed, drop_reply=p_drop, garble=p_garble, resend=p_resend, timeout_at=stall)
    pr = SimulatedPrinter(SIM, plan)
    pr.run(lines)
    assert pr.machine.executed == list(range(len(lines)))
    assert approx_deposits(pr) == rounded(expected_prints(tp))


# -- factory -----------------------------------------------------------------------------------


def test_factory_picks_the_back_end():
    from fab.printers.factory import open_printer

    assert isinstance(open_printer(SIM), SimulatedPrinter)
    assert isinstance(open_printer(AERO), SimulatedPrinter)  # no port: a dry run of any profile
    plan = FaultPlan(seed=1, drop_reply=0.1)
    assert open_printer(SWAP, faults=plan).faults == plan
    with pytest.raises(BadInput, match="fault injection"):
        open_printer(SWAP, "/dev/ttyUSB0", faults=plan)
    import fab.printers.gcode_serial as gs
    assert isinstance(open_printer(SWAP, "loop://"), gs.GcodeSerialPrinter)


def test_factory_aerotech_back_end():
    import fab.printers.aerotech as aero
    from fab.printers.factory import open_printer
    assert isinstance(open_printer(AERO, "socket://127.0.0.1:9", dispenser_port=None), aero.AerotechPrinter)


def test_resend_storm_gives_up_after_the_profile_limit_and_ends_safe():
    lines = long_program(5)
    pr = SimulatedPrinter(SIM, FaultPlan(seed=2, resend=0.95), verify_header=False)
    with pytest.raises(PrinterIOError, match=f"resent {SIM.connection.resend_limit} times"):
        pr.run(lines)
    assert pr.machine.is_safe()
    assert pr.machine.executed == list(range(len(pr.machine.executed)))  # in order, no duplicate


def test_abort_while_paused_and_status_while_running():
    tp, lines = handbuilt_job(SIM)
    pr = SimulatedPrinter(SIM)
    seen = {}

    def cb(p):
        if p.line_index == 20:
            s = pr.status()
            seen["running"] = (s.state, s.connected, s.extra["lines_executed"])
            pr.pause()
            threading.Timer(0.05, lambda: (seen.setdefault("paused", pr.status().state), pr.abort())).start()

    with pytest.raises(VoxfabError) as ei:
        pr.run(lines, on_progress=cb)
    assert ei.value.exit_code == EXIT_INTERRUPTED
    assert seen == {"running": ("running", True, 21), "paused": "paused"}
    assert pr.machine.is_safe() and pr.machine.executed == list(range(21))
    assert pr.status().state == "aborted"


def test_disconnected_printer_refuses_to_reconnect_and_close_is_safe():
    lines = long_program(3)
    pr = SimulatedPrinter(SIM, FaultPlan(disconnect_at=8), verify_header=False)
    with pytest.raises(PrinterIOError):
        pr.run(lines)
    with pytest.raises(PrinterIOError, match="disconnected"):
        pr.connect()
    pr.close()
    assert pr.machine.is_safe() and not pr.status().connected
    with SimulatedPrinter(SIM, verify_header=False) as p2:  # context manager connects and closes
        p2.run(lines[:9])  # ends with the valve open, low: run itself makes it safe
        assert p2.machine.is_safe() and p2.status().state == "done"
