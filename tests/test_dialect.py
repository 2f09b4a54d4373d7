"""The dialect objects (fab/emit/dialect.py): each dialect's lines and number format against
hand-written text, the reading helpers against the writing ones, and the resume preamble by hand and
run on the machine model (it must leave the machine in the state it was asked for, depositing nothing)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fab.emit import emit_program
from fab.emit.dialect import AEROBASIC, DIALECTS, GCODE, dialect_of, fmt_num, get_dialect
from fab.emit.reader import read_program
from fab.errors import BadInput
from fab.printers.gcode_serial import SYNC_WORDS
from fab.profiles import load_profile
from fab.toolpath import DispenseOff, DispenseOn, Dwell, OperatorPause, Print, Toolpath, Travel

GOLDEN = Path(__file__).parent / "golden"
MARLIN = load_profile("marlin-pneumatic")
SIM = load_profile("simulated")
AERO = load_profile("aerotech-a3200-dual")
SWAP = load_profile(str(GOLDEN / "golden-swap.yaml"))
PROFILES = (SIM, MARLIN, AERO, SWAP)


def test_lookup_by_name_and_from_the_profile():
    assert get_dialect("gcode") is GCODE and get_dialect("aerobasic") is AEROBASIC
    assert dialect_of(MARLIN) is GCODE and dialect_of(SIM) is GCODE and dialect_of(AERO) is AEROBASIC
    assert set(DIALECTS) == {"gcode", "aerobasic"}
    with pytest.raises(BadInput, match=r"unknown dialect 'rs274' \(known: gcode, aerobasic\)"):
        get_dialect("rs274")


def test_words_suffix_firmware_and_sync_set():
    assert (GCODE.travel_word, GCODE.print_word, GCODE.feed_scale) == ("G0", "G1", 60.0)
    assert (AEROBASIC.travel_word, AEROBASIC.print_word, AEROBASIC.feed_scale) == ("G1", "G1", 1.0)
    assert GCODE.move_word_says_valve and not AEROBASIC.move_word_says_valve
    assert GCODE.move_words == {"G0", "G1"} and AEROBASIC.move_words == {"G1"}
    assert (GCODE.marker, AEROBASIC.marker) == (";", "//")
    assert (GCODE.suffix, AEROBASIC.suffix) == (".gcode", ".pgm")
    assert (GCODE.firmware, AEROBASIC.firmware) == ("marlin", "a3200")
    assert GCODE.setup_words == ("G21", "G90") and AEROBASIC.setup_words == ("G71", "G76", "G90")
    assert GCODE.sync_words == SYNC_WORDS == {"G4", "G28", "M0", "M1", "M400", "M18", "M84"}
    assert AEROBASIC.sync_words == frozenset()


@pytest.mark.parametrize(
    "value, decimals, text",
    [(1.0, 4, "1"), (0.30000000001, 4, "0.3"), (-0.00001, 4, "0"), (-1.25, 1, "-1.2"), (12.5, 0, "12"),
     (1800.0, 3, "1800"), (21.68, 4, "21.68"), (-0.0, 2, "0"), (0.00005, 4, "0.0001")],
)  # fmt: skip
def test_number_format_is_the_same_for_both_dialects(value, decimals, text):
    assert (
        GCODE.fmt_num(value, decimals)
        == AEROBASIC.fmt_num(value, decimals)
        == fmt_num(value, decimals)
        == text
    )


def test_number_format_refuses_non_finite():
    with pytest.raises(BadInput, match="non-finite"):
        GCODE.fmt_num(float("inf"), 4)


def test_gcode_lines_by_hand():
    assert GCODE.dwell(0.25, 4) == "G4 P250" and GCODE.dwell(0.0004, 4) == "G4 P0"
    assert GCODE.valve(MARLIN, 0, True) == "M42 P6 S255" and GCODE.valve(MARLIN, 0, False) == "M42 P6 S0"
    assert GCODE.valve(SIM, 1, True) == "M42 P5 S255"
    assert GCODE.valve_sync(MARLIN, 0) == "M400" and GCODE.valve_sync(SIM, 0) is None
    assert GCODE.sync_lines(MARLIN) == {"M42 P6 S255": "M400", "M42 P6 S0": "M400"}
    assert GCODE.sync_lines(SIM) == {}
    assert GCODE.ink_note(0, "inactive") == ["; ink T0 inactive", "M117 ink T0 inactive"]
    assert GCODE.comment("hello") == "; hello" and GCODE.comment("") == ";"
    assert GCODE.pause_timeout_s("M0 swap the tips 3") == 3.0 and GCODE.pause_timeout_s("M0 swap") is None
    assert GCODE.output_line(6, True) == "M42 P6 S255" and GCODE.output_line(6, False) == "M42 P6 S0"
    assert GCODE.normalise("m042  p6 s255") == "M42 P6 S255"
    assert GCODE.limit_fault("X", True, "301", "0..300 mm") == "Move outside travel: X301 (limits 0..300 mm)"
    with pytest.raises(
        BadInput, match=r"tools\[0\]\.valve\.kind must be mcode for G-code, got 'digital_output'"
    ):
        GCODE.valve(AERO, 0, True)


def test_aerobasic_lines_by_hand():
    assert AEROBASIC.dwell(0.25, 4) == "DWELL 0.25" and AEROBASIC.dwell(0.00004, 4) == "DWELL 0"
    assert (
        AEROBASIC.valve(AERO, 1, True) == "$DO[1].X = 1" and AEROBASIC.valve(AERO, 0, False) == "$DO[0].X = 0"
    )
    assert AEROBASIC.valve_sync(AERO, 0) is None and AEROBASIC.sync_lines(AERO) == {}
    assert AEROBASIC.ink_note(1, "magnetic") == ["// ink T1 magnetic"]
    assert AEROBASIC.comment("hello") == "// hello"
    assert AEROBASIC.pause_timeout_s('MSGPAUSE 0, "tips 3"') is None
    assert AEROBASIC.normalise("$DO[1].X  =   1") == "$DO[1].X = 1"
    assert AEROBASIC.limit_fault("Z", False, "-1", "0..100 mm") == (
        "Z axis: CCW software limit fault (target -1 mm, travel 0..100 mm)"
    )
    with pytest.raises(BadInput, match=r"must be digital_output for AeroBasic, got 'mcode'"):
        AEROBASIC.valve(SIM, 0, True)


def _num(text: str, what: str) -> float:
    return float(text)


@given(ms=st.integers(0, 10**6), bit=st.integers(0, 63), on=st.booleans())
def test_reading_helpers_read_the_written_lines(ms, bit, on):
    assert GCODE.read_dwell(GCODE.dwell(ms / 1000.0, 4), _num) == ms / 1000.0
    assert AEROBASIC.read_dwell(AEROBASIC.dwell(ms / 1000.0, 4), _num) == float(fmt_num(ms / 1000.0, 4))
    assert AEROBASIC.read_output(AEROBASIC.output_line(bit, on)) == (bit, on)
    assert GCODE.read_output(GCODE.output_line(bit, on)) is None  # M42 is a valve line in G-code
    assert GCODE.read_display_note(GCODE.ink_note(0, "magnetic")[1]) == "ink T0 magnetic"
    assert AEROBASIC.read_display_note("M117 ink T0 magnetic") is None
    assert GCODE.read_dwell("DWELL 1", _num) is None and AEROBASIC.read_dwell("G4 P1", _num) is None


def _program(profile, ink_pause: bool) -> Toolpath:
    a, b = (5.0, 5.0, 0.3), (9.0, 5.0, 0.3)
    ops = [Travel((5.0, 5.0, 5.0), 10.0, "travel"), Travel(a, 5.0, "lower"), DispenseOn(0),
           Dwell(0.25, "start_flow"), Print(a, b, 5.0, 0, "magnetic", 1), DispenseOff(0),
           Travel((9.0, 5.0, 5.0), 5.0, "lift")]  # fmt: skip
    if ink_pause:
        ops.append(OperatorPause("swap the syringe", "inactive"))
    return Toolpath(ops=tuple(ops), profile=profile.name, beams=(), start=(0.0, 0.0, 50.0))


@pytest.mark.parametrize("profile", PROFILES, ids=lambda p: p.name)
def test_the_reader_reads_what_the_emitter_writes(profile):
    tp = _program(profile, ink_pause=profile.manual_swap)
    lines = emit_program(tp, profile, design_name="t")
    back = read_program(lines, profile)
    kinds = [type(op).__name__ for op in back.ops]
    assert kinds == [type(op).__name__ for op in tp.ops]
    printed = next(op for op in back.ops if isinstance(op, Print))
    assert printed.end == pytest.approx((9.0, 5.0, 0.3)) and printed.feed_mm_s == pytest.approx(5.0)
    d = dialect_of(profile)
    assert d.dwell(0.25, profile.dialect.decimals) in lines
    assert d.valve(profile, 0, True) in lines and d.valve(profile, 0, False) in lines
    for valve_line, sync in d.sync_lines(profile).items():
        assert lines[lines.index(valve_line) - 1] == sync


# -- the resume preamble -----------------------------------------------------------------------------


def test_resume_preamble_by_hand():
    from fab.job.resume import MachineState

    marlin = MachineState((40.0, 21.68, 0.3), 0, (0,), ("magnetic",))
    assert GCODE.resume_preamble(MARLIN, marlin) == [
        "; voxfab resume: re-establish position, tool and valves", "M42 P6 S0", "G21", "G90", "M83",
        "G28", "G0 Z15 F300", "; ink T0 magnetic", "M117 ink T0 magnetic", "G0 X40 Y21.68 F1800",
        "G0 Z0.3 F300", "M400", "M42 P6 S255", "G4 P300",
    ]  # fmt: skip
    # the ink is restated as a command even where it is the profile's (a reset firmware knows only that)
    swapped = dataclasses.replace(marlin, tool_inks=("inactive",))
    assert "M117 ink T0 inactive" in GCODE.resume_preamble(MARLIN, swapped)
    closed = dataclasses.replace(marlin, open_valves=())
    assert GCODE.resume_preamble(MARLIN, closed)[-2:] == ["G0 Z0.3 F300", "M400"]
    aero = MachineState((90.5, 21.0, 0.6), 1, (1,), ("magnetic", "magnetic"))
    assert AEROBASIC.resume_preamble(AERO, aero) == [
        "// voxfab resume: re-establish position, tool and valves", "$DO[0].X = 0", "$DO[1].X = 0",
        "ENABLE X Y Z", "HOME X Y Z", "G71", "G76", "G90", "G1 Z10 F10", "// tool T0 -> T1",
        "// ink T0 magnetic", "// ink T1 magnetic", "G1 X90.5 Y21 F40", "G1 Z0.6 F10", "$DO[1].X = 1", "DWELL 0.25",
    ]  # fmt: skip


@st.composite
def _resume_case(draw):
    from fab.job.resume import MachineState

    profile = draw(st.sampled_from(PROFILES))
    n = len(profile.tools)
    coord = st.floats(-50.0, 400.0, allow_nan=False).map(lambda v: round(v, draw(st.integers(0, 6))))
    profile = dataclasses.replace(
        profile,
        process=dataclasses.replace(
            profile.process,
            start_dwell_s=draw(st.sampled_from([0.0, 0.25, profile.process.start_dwell_s])),
            safe_z_mm=draw(st.sampled_from([1.0, profile.process.safe_z_mm, 500.0])),
        ),
        dialect=dataclasses.replace(profile.dialect, decimals=draw(st.integers(0, 6))),
    )
    state = MachineState(
        position_mm=(draw(coord), draw(coord), draw(coord)),
        tool=draw(st.integers(0, n - 1)),
        open_valves=tuple(sorted(draw(st.sets(st.integers(0, n - 1))))),
        tool_inks=tuple(draw(st.sampled_from(sorted(profile.inks))) for _ in range(n)),
    )
    return profile, state


@pytest.mark.slow
@settings(max_examples=400, deadline=None)
@given(case=_resume_case())
def test_the_preamble_brings_a_fresh_machine_to_the_state_depositing_nothing(case):
    from fab.printers.machine import Machine

    profile, state = case
    travel = [(a.min_mm, a.max_mm) for a in (profile.motion.x, profile.motion.y, profile.motion.z)]
    state = dataclasses.replace(  # a state a program can leave: within travel, only the active tool's valve
        state,
        position_mm=tuple(min(max(v, lo), hi) for v, (lo, hi) in zip(state.position_mm, travel)),
        open_valves=(state.tool,) if state.open_valves else (),
    )
    m = Machine(profile)  # power-on: not homed, as after a reset
    for i, line in enumerate(dialect_of(profile).resume_preamble(profile, state)):
        m.execute(line, i)
    tol = 0.5 * 10.0 ** -profile.dialect.decimals + 1e-9  # coordinates are written rounded
    assert all(abs(a - b) <= tol for a, b in zip(m.position_mm, state.position_mm)), (m.position_mm, state)
    assert tuple(sorted(m.open_valves)) == state.open_valves
    assert m.active_tool == state.tool and tuple(m.tool_inks) == state.tool_inks
    assert m.deposits == []  # every valve stayed closed while the nozzle moved
