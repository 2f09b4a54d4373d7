"""The strict machine model: both dialects' lines, exact error texts, hand-computed state and times."""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fab.printers.machine import CommandError, Deposit, Machine, _Move, plan_segment
from fab.profiles import load_profile

SIM = load_profile("simulated")  # gcode, T0 valve M42 P4, T1 valve M42 P5 at offset (30, 0, 0)
AERO = load_profile("aerotech-a3200-dual")  # aerobasic, $DO[0]/$DO[1], T1 offset (50, 0, 0)
START_G = ["G21", "G90", "M83", "G28"]
START_A = ["ENABLE X Y Z", "HOME X Y Z", "G71", "G76", "G90"]


def run(profile, lines, **kw) -> Machine:
    m = Machine(profile, **kw)
    for ln in lines:
        m.execute(ln)
    return m


# -- G-code: good lines ----------------------------------------------------------------------


def test_gcode_positions_units_and_modes_by_hand():
    m = run(SIM, START_G)
    assert m.position_mm == (0.0, 0.0, 100.0)  # home: X/Y min, Z max (nozzle up)
    m.execute("G0 X10 Y20 Z5 F600")
    assert m.position_mm == (10.0, 20.0, 5.0)
    assert m.feed_mm_s == pytest.approx(10.0)  # F is mm/min
    m.execute("G1 Z4.5")  # axes left out keep their value
    assert m.position_mm == (10.0, 20.0, 4.5)
    m.execute("G91")
    m.execute("G1 X-2.5 Y.5")
    assert m.position_mm == pytest.approx((7.5, 20.5, 4.5))
    m.execute("G90")
    m.execute("G20")  # inches
    m.execute("G1 X1")
    assert m.position_mm[0] == pytest.approx(25.4)
    m.execute("G21")
    m.execute("G01 X3")  # leading zero in the code, as Marlin reads it
    assert m.position_mm[0] == pytest.approx(3.0)
    assert m.execute("M114") == "X:3.00 Y:20.50 Z:4.50 E:0.00 Count X:300 Y:2050 Z:450"
    assert re.fullmatch(r"T:[\d.]+ /[\d.]+ B:[\d.]+ /[\d.]+ @:0 B@:0", m.execute("M105"))


def test_gcode_deposits_plate_coordinates_per_tool_by_hand():
    m = run(SIM, START_G)
    for ln in [
        "G0 X20 Y20 Z0.3 F1200",
        "M42 P4 S255",  # T0 valve open
        "G1 X25 F300",
        "G1 Y20.48",
        "M42 P4 S0",
        "G0 Z10",
        "; tool T0 -> T1",
        "G0 X60 Y21 Z0.6",  # T1 tip at plate (30, 21, 0.6): machine = plate + (30, 0, 0)
        "M42 P5 S255",
        "G1 X55",
        "M42 P5 S0",
        "G0 Z10",
    ]:
        m.execute(ln)
    assert m.deposits == [
        Deposit((20.0, 20.0, 0.3), (25.0, 20.0, 0.3), 0, 6, "magnetic"),
        Deposit((25.0, 20.0, 0.3), (25.0, 20.48, 0.3), 0, 7, "magnetic"),
        Deposit((30.0, 21.0, 0.6), (25.0, 21.0, 0.6), 1, 13, "inactive"),
    ]
    assert m.active_tool == 1 and not m.open_valves and m.is_safe()


def test_ink_note_changes_the_ink_of_later_deposits():
    m = run(SIM, [*START_G, "G0 X20 Y20 Z0.3 F600", "; ink T0 inactive", "M42 P4 S255", "G1 X21"])
    assert m.deposits[-1].ink == "inactive" and m.deposits[-1].tool == 0
    with pytest.raises(CommandError, match="valve open"):
        m.execute("; ink T0 magnetic")


def test_operator_pause_blocks_until_resumed():
    m = run(SIM, [*START_G, "M0 load the inactive ink"])
    assert m.paused_for_operator == "load the inactive ink"
    with pytest.raises(CommandError, match="Paused for operator"):
        m.execute("G0 X1 F600")
    m.execute("; a comment is fine while paused")
    m.resume_operator()
    m.execute("G0 X1 F600")
    assert m.position_mm[0] == 1.0


# -- G-code: bad lines, exact texts ----------------------------------------------------------

BAD_GCODE = [
    ("G99", 'Unknown command: "G99"', "unknown"),
    ("T1", 'Unknown command: "T1"', "unknown"),
    ("M05", 'Unknown command: "M05"', "unknown"),
    ("HELLO", 'Unknown command: "HELLO"', "unknown"),
    ("G1 X1.2.3", 'Malformed number "X1.2.3" in "G1 X1.2.3"', "syntax"),
    ("G1 X1e3", 'Malformed number "X1e3" in "G1 X1e3"', "syntax"),
    ("G1 X", 'Malformed number "X" in "G1 X"', "syntax"),
    ("G1 X--1", 'Malformed number "X--1" in "G1 X--1"', "syntax"),
    ("G1 Q1", 'Unknown parameter "Q1" for G1', "syntax"),
    ("G1 E1", 'Unknown parameter "E1" for G1', "syntax"),
    ("G1 X1 X2", 'Duplicate parameter "X2" for G1', "syntax"),
    ("G1 X250", "Move outside travel: X250 (limits 0..200 mm)", "limit"),
    ("G1 Y-0.5", "Move outside travel: Y-0.5 (limits 0..200 mm)", "limit"),
    ("G1 Z100.01", "Move outside travel: Z100.01 (limits 0..100 mm)", "limit"),
    ("G1 X1 F0", "Invalid feedrate F0: must be positive", "syntax"),
    ("G4", "G4 needs exactly one of P<ms> or S<s>", "syntax"),
    ("G4 P-5", "Invalid dwell -0.005 s: must not be negative", "syntax"),
    ("M42 P4", 'M42 needs P<pin> and S<0..255>: "M42 P4"', "syntax"),
    ("M42 P4 S300", 'M42 needs P<pin> and S<0..255>: "M42 P4 S300"', "syntax"),
    ("G92 X0", 'Unknown parameter "X0" for G92', "syntax"),
    ("; tool T0 -> T7", "Tool change T0 -> T7: this machine has tools T0..T1", "state"),
    ("; tool T1 -> T0", "Tool change from T1 but T0 is active", "state"),
]


@pytest.mark.parametrize("line,text,kind", BAD_GCODE)
def test_gcode_bad_lines_are_refused_with_exact_text_and_no_state_change(line, text, kind):
    m = run(SIM, [*START_G, "G0 X10 Y10 Z5 F600"])
    before = (m.position_mm, set(m.open_valves), m.active_tool, m.feed_mm_s, len(m.executed), m.clock_s)
    with pytest.raises(CommandError) as ei:
        m.execute(line)
    assert str(ei.value) == text
    assert ei.value.kind == kind
    assert (m.position_mm, m.open_valves, m.active_tool, m.feed_mm_s, len(m.executed), m.clock_s) == before


def test_moves_before_homing_are_refused_and_m84_loses_home():
    m = Machine(SIM)
    with pytest.raises(CommandError, match="^Home XYZ first$") as ei:
        m.execute("G0 X1 F600")
    assert ei.value.kind == "state"
    m.execute("G28")
    m.execute("G0 X1 F600")
    m.execute("M84")
    with pytest.raises(CommandError, match="Home XYZ first"):
        m.execute("G0 X2")
    assert Machine(SIM, require_homing=False).execute("G0 X1 F600") is None


def test_m112_kills_safely_and_refuses_everything_after():
    m = run(SIM, [*START_G, "G0 X20 Y20 Z0.3 F600", "M42 P4 S255"])
    assert not m.is_safe()
    m.execute("M112")
    assert m.is_safe() and m.halted
    with pytest.raises(CommandError, match=r"^Printer halted\. kill\(\) called!$"):
        m.execute("G0 X1")


# -- AeroBasic -------------------------------------------------------------------------------


def test_aerobasic_good_lines_by_hand():
    m = run(AERO, START_A)
    m.execute("G1 X20 Y20 Z0.3 F10")  # G76: F in mm/s
    assert m.feed_mm_s == 10.0
    m.execute("$DO[0].X = 1")
    m.execute("DWELL 0.25")
    m.execute("G1 X24 F5")
    m.execute("$DO[0].X = 0")
    m.execute("G1 Z10 F10")
    m.execute("// tool T0 -> T1")
    m.execute("G1 X74 Y20 Z0.6 F10")  # T1 at plate (24, 20, 0.6)
    m.execute("$DO[1].X = 1")
    m.execute("G1 X70 F5")
    m.execute("$DO[1].X = 0")
    m.execute('MSGPAUSE 0, "load ink"')
    assert m.paused_for_operator == "load ink"
    assert [(d.start_xyz_plate, d.end_xyz_plate, d.tool) for d in m.deposits] == [
        ((20.0, 20.0, 0.3), (24.0, 20.0, 0.3), 0),
        ((24.0, 20.0, 0.6), (20.0, 20.0, 0.6), 1),
    ]
    m.resume_operator()
    m.execute("G75")  # minutes time base
    m.execute("G1 Z5 F600")
    assert m.feed_mm_s == pytest.approx(10.0)
    m.execute("DISABLE X Y Z")
    with pytest.raises(CommandError, match="^Axis Z is disabled: ENABLE Z first$"):
        m.execute("G1 Z6 F600")


BAD_AERO = [
    ("FOO", 'Unknown command: "FOO"', "unknown"),
    ("G99 X1", 'Unknown command: "G99"', "unknown"),
    ("$DO[0].X = 2", 'Unknown command: "$DO[0].X"', "unknown"),
    ("G1 X400 F10", "X axis: CW software limit fault (target 400 mm, travel 0..300 mm)", "limit"),
    ("G1 Z-1 F10", "Z axis: CCW software limit fault (target -1 mm, travel 0..100 mm)", "limit"),
    ("G1 X1,5 F10", 'Malformed number "X1,5" in "G1 X1,5 F10"', "syntax"),
    ("DWELL", 'DWELL needs one time in seconds: "DWELL"', "syntax"),
    ("DWELL x", 'Malformed number "Dx" in "DWELL x"', "syntax"),
    ("ENABLE Q", 'Unknown axis "Q" in "ENABLE Q"', "syntax"),
    ("VELOCITY MAYBE", 'VELOCITY needs ON or OFF: "VELOCITY MAYBE"', "syntax"),
    ("M42 P4 S255", 'Unknown command: "M42"', "unknown"),
]


@pytest.mark.parametrize("line,text,kind", BAD_AERO)
def test_aerobasic_bad_lines_are_refused_with_exact_text(line, text, kind):
    m = run(AERO, [*START_A, "G1 X10 Y10 Z5 F10"])
    before = (m.position_mm, set(m.open_valves), m.clock_s)
    with pytest.raises(CommandError) as ei:
        m.execute(line)
    assert (str(ei.value), ei.value.kind) == (text, kind)
    assert (m.position_mm, m.open_valves, m.clock_s) == before


def test_aerobasic_needs_enable_but_not_home():
    m = Machine(AERO)
    with pytest.raises(CommandError, match="Axis X is disabled"):
        m.execute("G1 X1 F10")
    m.execute("ENABLE X Y Z")
    m.execute("G1 X1 F10")
    assert m.position_mm[0] == 1.0


# -- safety ----------------------------------------------------------------------------------


def test_safe_state_closes_valves_and_lifts_straight_up_never_down():
    m = run(SIM, [*START_G, "G0 X20 Y20 Z0.3 F600", "M42 P4 S255", "M42 P5 S255"])
    assert not m.is_safe()
    m.safe_state()
    assert m.is_safe() and not m.open_valves
    assert m.position_mm == (20.0, 20.0, SIM.process.safe_z_mm)
    m.execute("G0 Z50")
    m.safe_state()
    assert m.position_mm[2] == 50.0  # already above: not lowered


# -- clock: closed forms ---------------------------------------------------------------------


def test_single_move_times_closed_form():
    mo = SIM.motion
    # trapezoid: 50 mm at 20 mm/s, a = 1000: t = d/v + v/a
    t = plan_segment([_Move((0, 0, 0), (50, 0, 0), 20.0)], mo)
    assert t == pytest.approx(50 / 20 + 20 / 1000, rel=1e-12)
    # triangle: 0.1 mm at 100 mm/s never reaches cruise: t = 2 sqrt(d / a)
    t = plan_segment([_Move((0, 0, 0), (0.1, 0, 0), 100.0)], mo)
    assert t == pytest.approx(2 * math.sqrt(0.1 / 1000), rel=1e-12)
    # a Z move is held to Z's limits (10 mm/s, 200 mm/s^2) whatever the feed
    t = plan_segment([_Move((0, 0, 0), (0, 0, 20), 50.0)], mo)
    assert t == pytest.approx(20 / 10 + 10 / 200, rel=1e-12)
    # a 3-4-5 diagonal in XZ: Z share 0.8 limits speed to 12.5 mm/s and accel to 250
    t = plan_segment([_Move((0, 0, 0), (30, 0, 40), 50.0)], mo)
    assert t == pytest.approx(50 / 12.5 + 12.5 / 250, rel=1e-12)


def test_right_angle_corner_junction_deviation_by_hand():
    mo = SIM.motion  # jd 0.013 mm, a 1000
    moves = [_Move((0, 0, 0), (10, 0, 0), 20.0), _Move((10, 0, 0), (10, 10, 0), 20.0)]
    s = math.sin(math.pi / 4)
    vj = math.sqrt(1000 * 0.013 * s / (1 - s))  # ~5.6 mm/s, below the arc limit 0.5*d*a*tan45
    v, a, d = 20.0, 1000.0, 10.0
    one = (v / a) + (v - vj) / a + (d - v * v / (2 * a) - (v * v - vj * vj) / (2 * a)) / v
    assert plan_segment(moves, mo) == pytest.approx(2 * one, rel=1e-12)
    assert plan_segment(moves, mo, stop_at_junctions=True) == pytest.approx(2 * (d / v + v / a), rel=1e-12)
    # straight on: one 20 mm move
    straight = [_Move((0, 0, 0), (10, 0, 0), 20.0), _Move((10, 0, 0), (20, 0, 0), 20.0)]
    assert plan_segment(straight, mo) == pytest.approx(20 / 20 + 20 / 1000, rel=1e-12)
    # reversal stops
    back = [_Move((0, 0, 0), (10, 0, 0), 20.0), _Move((10, 0, 0), (0, 0, 0), 20.0)]
    assert plan_segment(back, mo) == pytest.approx(2 * (d / v + v / a), rel=1e-12)


def test_dwell_valve_and_overhead_add_to_the_clock():
    m = run(AERO, START_A)  # command_overhead_s 0.004 per command
    c0 = m.clock_s
    m.execute("DWELL 1.5")
    m.execute("$DO[0].X = 1")
    m.execute("// comments cost nothing")
    assert m.clock_s - c0 == pytest.approx(1.5 + 0.01 + 2 * 0.004)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    pts=st.lists(
        st.tuples(
            st.floats(1, 199, allow_nan=False),
            st.floats(1, 199, allow_nan=False),
            st.floats(0, 99, allow_nan=False),
        ),
        min_size=2,
        max_size=12,
    ),
    feeds=st.lists(st.floats(1, 150), min_size=11, max_size=11),
    junction=st.sampled_from(["deviation", "square_corner", "stop"]),
)
def test_planner_agrees_with_the_independent_estimator(pts, feeds, junction):
    """Two implementations of the lookahead model (this planner, fab.timing's vectorised one)."""
    import fab.timing as timing
    motion = dataclasses.replace(SIM.motion, junction=junction)
    moves = [_Move(a, b, f) for a, b, f in zip(pts[:-1], pts[1:], feeds)]
    mine = plan_segment(moves, motion)
    theirs = timing.estimate_moves(
        np.array([m.start for m in moves]),
        np.array([m.end for m in moves]),
        np.array([m.feed_mm_s for m in moves]),
        motion,
    ).total_s
    assert mine == pytest.approx(theirs, rel=1e-9, abs=1e-12)


# -- property: random lines, state unchanged on refusal --------------------------------------

_word = st.sampled_from(["X", "Y", "Z", "F", "Q", "E"])
_num = st.one_of(
    st.floats(-50, 300, allow_nan=False).map(lambda v: f"{v:.3f}"),
    st.sampled_from(["1e2", "1.2.3", "", "-", "abc", ".5", "7."]),
)


@settings(max_examples=150, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.sampled_from(["G0", "G1", "G4", "M42", "G7"]), st.lists(st.tuples(_word, _num), max_size=4)
        ),
        max_size=12,
    )
)
@pytest.mark.slow
def test_random_lines_either_apply_exactly_or_change_nothing(cmds):
    m = run(SIM, [*START_G, "G0 X10 Y10 Z5 F600"])
    for code, words in cmds:
        line = " ".join([code, *(w + n for w, n in words)])
        before = (m.position_mm, set(m.open_valves), m.feed_mm_s, len(m.executed))
        try:
            m.execute(line)
        except CommandError as exc:
            assert exc.kind in ("unknown", "syntax", "limit")
            assert (m.position_mm, m.open_valves, m.feed_mm_s, len(m.executed)) == before
            continue
        assert code in ("G0", "G1", "G4", "M42")
        if code in ("G0", "G1"):  # accepted: exactly the written targets, inside the travel
            vals = {w: float(n) for w, n in words}
            for k, axis in enumerate("XYZ"):
                expect = vals.get(axis, before[0][k])
                assert m.position_mm[k] == pytest.approx(expect)
                ax = (SIM.motion.x, SIM.motion.y, SIM.motion.z)[k]
                assert ax.min_mm - 1e-6 <= m.position_mm[k] <= ax.max_mm + 1e-6


@pytest.mark.slow
@pytest.mark.parametrize("shape", ["random", "fine_arc"])
def test_windowed_planner_clock_equals_one_full_lookahead_pass(shape):
    """The machine commits moves in windows as lines arrive; the total must equal planning them all at once."""
    r = np.random.default_rng(0)
    if shape == "random":
        pts = [(float(x), float(y), float(z)) for x, y, z in r.uniform((1, 1, 0), (199, 199, 99), (600, 3))]
    else:  # 0.05 mm chords: the window must grow past a braking distance (1.25 mm at 50 mm/s)
        t = np.arange(2000) * 1e-3
        pts = [(100 + 50 * math.cos(a), 100 + 50 * math.sin(a), 5.0) for a in t]
    lines = [f"G1 X{x:.4f} Y{y:.4f} Z{z:.4f} F3000" for x, y, z in pts]
    m = Machine(SIM, require_homing=False)
    clocks = []
    for ln in lines:
        m.execute(ln)
        clocks.append(m.clock_s)  # queried every line, as a virtual firmware does
    q = [m.home_mm] + [tuple(float(w[1:]) for w in ln.split()[1:4]) for ln in lines]
    full = plan_segment([_Move(a, b, 50.0) for a, b in zip(q[:-1], q[1:])], SIM.motion)
    assert m.clock_s == pytest.approx(full, rel=1e-12)
    # the clock includes the window planned to rest; a next move may only shorten that braking
    assert all(b >= a - 0.01 for a, b in zip(clocks, clocks[1:]))


def test_strict_moves_hold_gcode_to_the_program_format():
    m = run(SIM, [*START_G, "G0 X20 Y20 Z0.3 F600"], strict_moves=True)
    with pytest.raises(CommandError, match=r"^G1 print move with every valve closed \(a travel is G0\)$"):
        m.execute("G1 X21")
    m.execute("M42 P4 S255")
    with pytest.raises(CommandError, match=r"^G0 travel with the valve of T0 open \(a print move is G1\)$"):
        m.execute("G0 X21")
    m.execute("G1 X21")
    assert len(m.deposits) == 1
    # a firmware (the default) takes both, as Marlin does
    loose = run(SIM, [*START_G, "G0 X20 Y20 Z0.3 F600", "G1 X21", "M42 P4 S255", "G0 X22"])
    assert [d.end_xyz_plate[0] for d in loose.deposits] == [22.0]


def test_homing_lifts_first_then_moves_xy_at_top_speed_by_hand():
    m = run(SIM, [*START_G, "G0 X60 Y80 Z10 F6000"])
    c0 = m.clock_s
    m.execute("G28")
    assert m.position_mm == (0.0, 0.0, 100.0)
    z = 90 / 10 + 10 / 200  # Z: 90 mm at 10 mm/s, 200 mm/s^2
    # then the XY diagonal (-60, -80), 100 mm long: axis shares 0.6 and 0.8 leave the path limits
    # min(100, 100/0.6, 100/0.8) = 100 mm/s and min(1000, 1000/0.6, 1000/0.8) = 1000 mm/s^2
    xy = 100 / 100 + 100 / 1000
    assert m.clock_s - c0 == pytest.approx(z + xy, rel=1e-12)
    m.execute("G0 X10 Z50")
    m.execute("G28 X")  # only X
    assert m.position_mm == (0.0, 0.0, 50.0)
