"""Emitters: golden programs for both dialects, hand-checked lines, the header hash, bad toolpaths."""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.util
import os
import re
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from fab.emit import check_profile, emit_program, write_program
from fab.emit.dialect import fmt_num
from fab.errors import BadInput
from fab.profiles import load_profile, profile_sha256
from fab.toolpath import (
    Comment,
    DispenseOff,
    DispenseOn,
    Dwell,
    OperatorPause,
    Print,
    ToolChange,
    Toolpath,
    Travel,
)

GOLDEN = Path(__file__).parent / "golden"
_spec = importlib.util.spec_from_file_location("handbuilt_toolpaths", GOLDEN / "handbuilt_toolpaths.py")
hb = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(hb)

# (golden program, profile file, toolpath kwargs)
CASES = {
    "handbuilt.gcode": ("golden-gcode.yaml", {"two_tools": True, "t1_offset": (30.0, 0.0, 0.0)}),
    "handbuilt.pgm": ("golden-aerobasic.yaml", {"two_tools": True, "t1_offset": (50.0, 0.0, 0.0)}),
    "handbuilt-swap.gcode": ("golden-swap.yaml", {"two_tools": False}),
}


def golden_case(name: str):
    prof_file, kw = CASES[name]
    profile = load_profile(str(GOLDEN / prof_file))
    return profile, hb.handbuilt(profile.name, **kw)


@pytest.mark.parametrize("name", sorted(CASES))
def test_golden_program(name):
    profile, tp = golden_case(name)
    lines = emit_program(tp, profile, design_name="golden", estimated_time_s=12.5)
    path = GOLDEN / name
    if os.environ.get("VOXFAB_UPDATE_GOLDEN"):
        write_program(path, lines)
    expected = path.read_text().splitlines()
    # The profile hash is a function of the schema too: compare it against today's, the rest verbatim.
    expected = [
        f"{ln.split(':')[0]}: {profile_sha256(profile)}" if "profile_sha256:" in ln else ln for ln in expected
    ]
    assert lines == expected


@pytest.mark.parametrize("name", sorted(CASES))
def test_golden_header_hashes_recomputed_independently(name):
    profile, tp = golden_case(name)
    lines = emit_program(tp, profile, design_name="golden", estimated_time_s=12.5)
    marker = "//" if profile.dialect.name == "aerobasic" else ";"
    assert lines[0] == f"{marker} voxfab program 1"
    head = dict(ln[len(marker) + 1 :].split(": ", 1) for ln in lines[1:9])
    body = lines[9:]
    assert head["design"] == "golden" and head["profile"] == profile.name
    assert head["dialect"] == profile.dialect.name
    assert float(head["estimated_time_s"]) == 12.5
    assert int(head["body_lines"]) == len(body)
    assert head["content_sha256"] == hashlib.sha256("\n".join(body).encode()).hexdigest()
    assert body[: len(profile.dialect.start)] == list(profile.dialect.start)
    assert body[-len(profile.dialect.end) :] == list(profile.dialect.end)


def test_gcode_lines_hand_checked():
    profile, tp = golden_case("handbuilt.gcode")
    body = emit_program(tp, profile, design_name="golden")[9:]
    # first move carries every axis; F in mm/min (20 mm/s -> 1200)
    assert body[4] == "; hand-built golden job"
    assert body[5] == "G0 X20 Y20 Z10 F1200"
    assert body[6] == "; @ beam=0 layer=0 voxels=0-0 filament=0"
    # Y changes to 20.24 (row 0 centre), Z stays 10 -> left out; then lower to 1.3, then 0.3
    assert body[7:9] == ["G0 Y20.24 Z1.3 F1200", "G0 Z0.3 F300"]
    assert body[9:13] == ["M42 P4 S255", "G4 P250", "G1 X22 F300", "M42 P4 S0"]
    assert body[13] == "G4 P150"
    # the next filament (voxel 1, printed toward -X) starts at X24 and prints back to X22
    assert body[14:17] == ["G0 Z1.3 F300", "; @ beam=0 layer=0 voxels=1-1 filament=1", "G0 X24 F1200"]
    # after the tool change to T1 (offset +30 in X) plate X 20 is machine X 50, all three axes given
    i = body.index("; tool T0 -> T1")
    assert body[i + 1 : i + 3] == ["; @ beam=0 layer=1 voxels=0-1 filament=4", "G0 X50 Y20.24 Z1.6 F1200"]
    assert "M42 P5 S255" in body and body.count("M42 P5 S0") == 2  # closed after printing and at the end


def test_aerobasic_lines_hand_checked():
    profile, tp = golden_case("handbuilt.pgm")
    body = emit_program(tp, profile, design_name="golden")[9:]
    assert body[:5] == ["ENABLE X Y Z", "HOME X Y Z", "G71", "G76", "G90"]
    assert body[6] == "G1 X20 Y20 Z10 F20"  # G76: F in mm/s, travels are G1 too
    assert "$DO[0].X = 1" in body and "DWELL 0.25" in body and "DWELL 0.15" in body
    i = body.index("// tool T0 -> T1")
    assert body[i + 2] == "G1 X70 Y20.24 Z1.6 F20"  # 20 + 50 mm offset
    assert body[-1] == "DISABLE X Y Z"
    assert not any(ln.startswith(";") for ln in body)


def test_swap_program_pauses_and_annotates_ink():
    profile, tp = golden_case("handbuilt-swap.gcode")
    body = emit_program(tp, profile, design_name="golden")[9:]
    i = body.index("M0 load the inactive ink syringe, then resume")
    # the ink note as a comment, and on the display (firmware never sees comments)
    assert body[i - 2 : i] == ["; ink T0 inactive", "M117 ink T0 inactive"]
    # decimals 3 in this profile
    assert all(
        len(w.split(".")[1]) <= 3 for ln in body if ln.startswith("G") for w in ln.split()[1:] if "." in w
    )


@pytest.mark.parametrize(
    "value,decimals,text",
    [
        (10.0, 4, "10"),
        (1.2345, 4, "1.2345"),
        (1.23456, 4, "1.2346"),
        (0.1 + 0.2, 4, "0.3"),
        (-0.00001, 4, "0"),
        (-2.5, 4, "-2.5"),
        (20.24, 0, "20"),
        (1e-5, 6, "0.00001"),
        (300.0, 3, "300"),
    ],
)
def test_fmt_num_by_hand(value, decimals, text):
    assert fmt_num(value, decimals) == text


NUM = re.compile(r"-?(0|[1-9][0-9]*)(\.[0-9]*[1-9])?")


@given(st.floats(min_value=-1e4, max_value=1e4, allow_nan=False), st.integers(0, 6))
def test_fmt_num_grammar_and_precision(value, decimals):
    s = fmt_num(value, decimals)
    assert NUM.fullmatch(s) and s != "-0"
    assert abs(float(s) - value) <= 0.5 * 10.0**-decimals + 1e-9 * max(1.0, abs(value))


def _sim():
    return load_profile("simulated")


def _tp(ops, profile="simulated", start=(0.0, 0.0, 5.0)):
    return Toolpath(tuple(ops), profile, (), start=start)


def _raises(ops, match, tp_profile="simulated"):
    with pytest.raises(BadInput, match=match):
        emit_program(_tp(ops, profile=tp_profile), _sim(), design_name="t")


def test_bad_toolpaths_are_refused_naming_the_op():
    a, b = (1.0, 1.0, 0.3), (5.0, 1.0, 0.3)
    _raises(
        [Travel(a, 5.0), DispenseOn(0), Travel(b, 5.0)], r"op 2 \(Travel\): travel with the valve of T0 open"
    )
    _raises(
        [Travel(a, 5.0), Print(a, b, 5.0, 0, "magnetic", 1)],
        r"op 1 \(Print\): print with the valve of T0 closed",
    )
    _raises(
        [Travel(a, 5.0), DispenseOn(0), Print(a, b, 5.0, 1, "magnetic", 1)], "print with tool T1 while T0"
    )
    _raises([Travel(a, 5.0), DispenseOn(0), Print(b, a, 5.0, 0, "magnetic", -1)], "print starts at")
    _raises([DispenseOn(1)], "opening the valve of T1 while T0 is active")
    _raises([DispenseOn(0), ToolChange(0, 1, (30.0, 0.0, 0.0))], "tool change with a valve open")
    _raises([ToolChange(0, 1, (31.0, 0.0, 0.0))], "differs from the profile's T1 offset")
    _raises([ToolChange(1, 0, (0.0, 0.0, 0.0))], "change from T1, but T0 is active")
    _raises([ToolChange(0, 7, (0.0, 0.0, 0.0))], "tool 7 is not a tool")
    _raises([DispenseOn(0)], "ends with the valve of T0 open")
    _raises([OperatorPause("swap; now")], "contains ';'")
    _raises([OperatorPause('say "hi"')], "contains '\"'")
    _raises([OperatorPause("")], "must be non-empty")
    _raises([OperatorPause("swap ")], "without surrounding spaces")
    _raises([Comment("@ beam=1")], "cannot be written")
    _raises([Comment("two\nlines")], "cannot be written")
    _raises([Travel(a, 0.0)], "feed_mm_s must be positive")
    _raises([Travel((float("nan"), 0.0, 0.0), 5.0)], "non-finite")
    _raises([Dwell(-1.0)], "dwell seconds")
    _raises([Travel(a, 5.0)], "compiled for profile 'other'", tp_profile="other")


def test_profile_that_cannot_be_emitted():
    sim = _sim()
    tools = list(sim.tools)
    tools[1] = dataclasses.replace(tools[1], valve=tools[0].valve)
    with pytest.raises(BadInput, match="also tools"):
        check_profile(dataclasses.replace(sim, tools=tuple(tools)))
    aero = load_profile("aerotech-a3200-dual")
    no_g76 = dataclasses.replace(aero, dialect=dataclasses.replace(aero.dialect, start=("G71", "G90")))
    with pytest.raises(BadInput, match="must contain G76"):
        emit_program(_tp([], profile=aero.name), no_g76, design_name="t")
    mixed = dataclasses.replace(aero, tools=sim.tools, inks=sim.inks, dispensers=None)
    with pytest.raises(BadInput, match="must be digital_output for AeroBasic"):
        check_profile(mixed)
    nopause = dataclasses.replace(sim, dialect=dataclasses.replace(sim.dialect, pause=None))
    with pytest.raises(BadInput, match="no dialect.pause"):
        emit_program(_tp([OperatorPause("swap")]), nopause, design_name="t")
    for name in ("simulated", "aerotech-a3200-dual", "marlin-pneumatic"):
        check_profile(load_profile(name))


def test_feed_that_rounds_to_zero_is_refused():
    aero = load_profile("aerotech-a3200-dual")
    coarse = dataclasses.replace(aero, dialect=dataclasses.replace(aero.dialect, decimals=0))
    with pytest.raises(BadInput, match="rounds to F0 at 0 decimals"):
        emit_program(_tp([Travel((1.0, 1.0, 1.0), 0.4)], profile=aero.name), coarse, design_name="t")


def test_dispenser_valves_cannot_be_written_in_a_program():
    sim = _sim()
    tools = tuple(
        dataclasses.replace(t, valve=dataclasses.replace(t.valve, kind="dispenser")) for t in sim.tools
    )
    with pytest.raises(BadInput, match="must be mcode for G-code, got 'dispenser'"):
        check_profile(dataclasses.replace(sim, tools=tools))


def test_design_name_must_be_one_line():
    with pytest.raises(BadInput, match="one line"):
        emit_program(_tp([]), _sim(), design_name="a\nb")


def test_write_program_atomic(tmp_path):
    profile, tp = golden_case("handbuilt.gcode")
    lines = emit_program(tp, profile, design_name="golden")
    out = tmp_path / "sub" / "beam.gcode"
    write_program(out, lines)
    text = out.read_text()
    assert text.endswith("\n") and not text.endswith("\n\n")
    assert text.splitlines() == lines
    assert [p.name for p in out.parent.iterdir()] == ["beam.gcode"]  # no temp file left behind


def test_write_program_to_a_bad_path_writes_nothing(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(BadInput, match="cannot write the program"):
        write_program(blocker / "beam.gcode", ["; a"])
    assert blocker.read_text() == "x" and sorted(p.name for p in tmp_path.iterdir()) == ["file"]
    existing = tmp_path / "old.gcode"
    existing.write_text("old\n")
    with pytest.raises(BadInput):
        write_program(tmp_path, ["; a"])  # a folder: refused, the folder left as it was
    assert existing.read_text() == "old\n"


def test_one_op_per_line():
    """Every op gives exactly one command or comment line; extra lines are only @/tool/ink annotations."""
    profile, tp = golden_case("handbuilt.gcode")
    body = emit_program(tp, profile, design_name="golden")[9:]
    middle = body[len(profile.dialect.start) : len(body) - len(profile.dialect.end)]
    annotations = [ln for ln in middle if ln.startswith(("; @", "; ink "))]
    assert len(middle) - len(annotations) == len(tp.ops)
    commands = [ln for ln in middle if not ln.startswith(";")]
    assert len(commands) == sum(1 for op in tp.ops if not isinstance(op, (Comment, ToolChange)))
    assert sum(1 for op in tp.ops if isinstance(op, (DispenseOn, DispenseOff))) == sum(
        1 for ln in commands if ln.startswith("M42")
    )
