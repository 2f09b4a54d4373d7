"""The IR replay (fab/replay.py): each rule it reports, and the words the writer and the checks give it.

The expected messages are the ones the two former walkers (fab/emit/_walk.walk, fab/checks._walk)
produced for these toolpaths, copied from their output before they became one replay.
"""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from fab import checks
from fab.emit import emit_program
from fab.errors import BadInput
from fab.profiles import load_profile
from fab.replay import Replay
from fab.toolpath import (
    NO_PROV,
    DispenseOff,
    DispenseOn,
    Dwell,
    OperatorPause,
    Print,
    Provenance,
    ToolChange,
    Toolpath,
    Travel,
)

SIM = load_profile("simulated")  # T0 magnetic at (0, 0, 0), T1 inactive at (30, 0, 0)


@dataclass(frozen=True)
class _Stray:
    """Not an op of fab/toolpath.py."""

    prov: Provenance = NO_PROV


A, B, C = (1.0, 1.0, 0.3), (5.0, 1.0, 0.3), (5.0, 2.0, 0.3)
T1 = (30.0, 0.0, 0.0)
# name -> (ops, start_tool)
CASES = {
    "start_tool": ([Travel(A, 5.0)], 5),
    "tool_unknown_print": (
        [Travel(A, 5.0), DispenseOn(0), Print(A, B, 5.0, 7, "magnetic", 1), DispenseOff(0)],
        0,
    ),
    "tool_unknown_on": ([DispenseOn(7)], 0),
    "tool_unknown_off": ([DispenseOff(7)], 0),
    "tool_unknown_change": ([ToolChange(0, 7, T1)], 0),
    "travel_valve_open": ([Travel(A, 5.0), DispenseOn(0), Travel(B, 5.0), DispenseOff(0)], 0),
    "print_start": ([Travel(A, 5.0), DispenseOn(0), Print(B, C, 5.0, 0, "magnetic", 0), DispenseOff(0)], 0),
    "print_tool_inactive": (
        [Travel(A, 5.0), DispenseOn(0), Print(A, B, 5.0, 1, "inactive", 1), DispenseOff(0)],
        0,
    ),
    "print_valve_closed": ([Travel(A, 5.0), Print(A, B, 5.0, 0, "magnetic", 1)], 0),
    "ink_not_tool": ([Travel(A, 5.0), DispenseOn(0), Print(A, B, 5.0, 0, "inactive", 0), DispenseOff(0)], 0),
    "ink_unknown_print": (
        [Travel(A, 5.0), DispenseOn(0), Print(A, B, 5.0, 0, "glitter", 0), DispenseOff(0)],
        0,
    ),
    "ink_unknown_pause": ([OperatorPause("swap", "glitter")], 0),
    "valve_tool_inactive": ([DispenseOn(1), DispenseOff(1)], 0),
    "change_valve_open": ([DispenseOn(0), ToolChange(0, 1, T1), DispenseOff(0)], 0),
    "change_from_inactive": ([ToolChange(1, 0, (0.0, 0.0, 0.0))], 0),
    "change_offset": ([ToolChange(0, 1, (31.0, 0.0, 0.0))], 0),
    "pause_valve_open": ([DispenseOn(0), OperatorPause("swap"), DispenseOff(0)], 0),
    "dwell_negative": ([Dwell(-1.0)], 0),
    "unknown_op": ([_Stray()], 0),
    "end_valve_open": ([DispenseOn(0)], 0),
    "several_in_one_print": ([Travel(A, 5.0), Print(B, C, 5.0, 1, "magnetic", 0)], 0),
    "several_in_one_change": ([DispenseOn(0), ToolChange(1, 1, (31.0, 0.0, 0.0))], 0),
}

# name -> (replay codes in order, the writer's BadInput (None: written), the checks' state findings)
EXPECTED = {
    "start_tool": (
        ["start_tool"],
        "toolpath start_tool 5 is not a tool of 'simulated'",
        [("state", "toolpath start_tool 5 is not in the profile")],
    ),
    "tool_unknown_print": (
        ["tool_unknown", "print_tool_inactive"],
        "toolpath op 2 (Print): tool 7 is not a tool of profile 'simulated' (2 tools)",
        [("state", "print with T7 while T0 is active")],
    ),
    "tool_unknown_on": (
        ["tool_unknown", "valve_tool_inactive", "end_valve_open"],
        "toolpath op 0 (DispenseOn): tool 7 is not a tool of profile 'simulated' (2 tools)",
        [
            ("state", "valve of T7 opened while T0 is active"),
            ("state", "the toolpath ends with the valve of T7 open"),
        ],
    ),
    "tool_unknown_off": (
        ["tool_unknown"],
        "toolpath op 0 (DispenseOff): tool 7 is not a tool of profile 'simulated' (2 tools)",
        [],
    ),
    "tool_unknown_change": (
        ["tool_unknown"],
        "toolpath op 0 (ToolChange): tool 7 is not a tool of profile 'simulated' (2 tools)",
        [("tool_offset", "tool change to unknown tool T7")],
    ),
    "travel_valve_open": (
        ["travel_valve_open"],
        "toolpath op 2 (Travel): travel with the valve of T0 open",
        [("state", "travel with the valve of T0 open (deposits off-path)")],
    ),
    "print_start": (
        ["print_start"],
        "toolpath op 2 (Print): print starts at (5.0, 1.0, 0.3), but the nozzle is at (1.0, 1.0, 0.3)",
        [("state", "print starts at (5.000, 1.000, 0.300) but the nozzle is at (1.000, 1.000, 0.300)")],
    ),
    "print_tool_inactive": (
        ["print_tool_inactive"],
        "toolpath op 2 (Print): print with tool T1 while T0 is active",
        [("state", "print with T1 while T0 is active")],
    ),
    "print_valve_closed": (
        ["print_valve_closed"],
        "toolpath op 1 (Print): print with the valve of T0 closed",
        [("state", "print with the valve of T0 closed")],
    ),
    "ink_not_tool": (
        ["ink_not_tool"],
        None,
        [("state", "print marked inactive ink but T0 carries the other")],
    ),
    "ink_unknown_print": (
        ["ink_not_tool", "ink_unknown"],
        "toolpath op 2 (Print): unknown ink 'glitter'",
        [("state", "print marked glitter ink but T0 carries the other")],
    ),
    "ink_unknown_pause": (
        ["ink_unknown"],
        "toolpath op 0 (OperatorPause): unknown ink 'glitter'",
        [],
    ),
    "valve_tool_inactive": (
        ["valve_tool_inactive"],
        "toolpath op 0 (DispenseOn): opening the valve of T1 while T0 is active",
        [("state", "valve of T1 opened while T0 is active")],
    ),
    "change_valve_open": (
        ["change_valve_open"],
        "toolpath op 1 (ToolChange): tool change with a valve open (T0)",
        [("state", "tool change with a valve open")],
    ),
    "change_from_inactive": (
        ["change_from_inactive"],
        "toolpath op 0 (ToolChange): change from T1, but T0 is active",
        [("tool_offset", "tool change from T1 but T0 is active")],
    ),
    "change_offset": (
        ["change_offset"],
        "toolpath op 0 (ToolChange): offset (31.0, 0.0, 0.0) differs from the profile's T1 offset (30.0, 0.0, 0.0)",
        [
            (
                "tool_offset",
                "tool change to T1 carries offset (31.000, 0.000, 0.000) but the profile simulated says (30.000, 0.000, 0.000)",
            )
        ],
    ),
    "pause_valve_open": (
        ["pause_valve_open"],
        "toolpath op 1 (OperatorPause): operator pause with a valve open",
        [],
    ),
    "dwell_negative": (
        ["dwell_negative"],
        "toolpath op 0 (Dwell): dwell seconds must be >= 0, got -1.0",
        [],
    ),
    "unknown_op": (
        ["unknown_op"],
        "toolpath op 0 (_Stray): unknown op type",
        [],
    ),
    "end_valve_open": (
        ["end_valve_open"],
        "toolpath ends with the valve of T0 open",
        [("state", "the toolpath ends with the valve of T0 open")],
    ),
    "several_in_one_print": (
        ["print_start", "print_tool_inactive", "ink_not_tool"],
        "toolpath op 1 (Print): print with tool T1 while T0 is active",
        [
            ("state", "print starts at (5.000, 1.000, 0.300) but the nozzle is at (1.000, 1.000, 0.300)"),
            ("state", "print with T1 while T0 is active"),
            ("state", "print marked magnetic ink but T1 carries the other"),
        ],
    ),
    "several_in_one_change": (
        ["change_valve_open", "change_from_inactive", "change_offset", "end_valve_open"],
        "toolpath op 1 (ToolChange): change from T1, but T0 is active",
        [
            ("state", "tool change with a valve open"),
            ("tool_offset", "tool change from T1 but T0 is active"),
            (
                "tool_offset",
                "tool change to T1 carries offset (31.000, 0.000, 0.000) but the profile simulated says (30.000, 0.000, 0.000)",
            ),
            ("state", "the toolpath ends with the valve of T0 open"),
        ],
    ),
}


def _tp(name: str) -> Toolpath:
    ops, start_tool = CASES[name]
    return Toolpath(ops=tuple(ops), profile=SIM.name, beams=(), start=(0.0, 0.0, 10.0), start_tool=start_tool)


def _codes(tp: Toolpath, tol: float = 1e-4) -> list[str]:
    r = Replay(SIM, tp.start_tool, tp.start, start_tol_mm=tol)
    codes = [v.code for v in r.violations]
    for i, op in enumerate(tp.ops):
        codes += [v.code for v in r.step(i, op)]
    return codes + [v.code for v in r.finish()]


def test_every_rule_has_a_case():
    seen = {c for codes, _, _ in EXPECTED.values() for c in codes}
    assert seen == {
        "start_tool", "tool_unknown", "travel_valve_open", "print_start", "print_tool_inactive",
        "print_valve_closed", "ink_not_tool", "ink_unknown", "valve_tool_inactive", "change_valve_open",
        "change_from_inactive", "change_offset", "pause_valve_open", "dwell_negative", "unknown_op",
        "end_valve_open",
    }  # fmt: skip


@pytest.mark.parametrize("name", sorted(CASES))
def test_replay_reports_the_rule(name):
    assert _codes(_tp(name)) == EXPECTED[name][0]


@pytest.mark.parametrize("name", sorted(CASES))
def test_the_writer_refuses_with_its_former_message(name):
    message = EXPECTED[name][1]
    if message is None:
        emit_program(_tp(name), SIM, design_name="t")
        return
    with pytest.raises(BadInput) as err:
        emit_program(_tp(name), SIM, design_name="t")
    assert str(err.value) == message


@pytest.mark.parametrize("name", sorted(CASES))
def test_the_checks_report_their_former_findings(name):
    found = [(f.kind, f.message) for f in checks._walk(_tp(name), SIM).findings]
    assert found == EXPECTED[name][2]
    assert all(f.severity == "error" for f in checks._walk(_tp(name), SIM).findings)


def test_state_follows_the_ops():
    """Position (plate frame of the active tool), tool, open valves and inks after each op."""
    r = Replay(SIM, 0, (0.0, 0.0, 10.0), start_tol_mm=1e-4)
    r.step(0, Travel(A, 5.0))
    assert r.pos == A and r.tool == 0
    r.step(1, DispenseOn(0))
    assert r.open_valves == {0}
    r.step(2, Print(A, B, 5.0, 0, "magnetic", 1))
    assert r.pos == B and r.inks == ["magnetic", "inactive"]
    r.step(3, DispenseOff(0))
    r.step(4, ToolChange(0, 1, T1))
    assert r.tool == 1 and r.pos == (5.0 - 30.0, 1.0, 0.3)  # the machine did not move
    r.step(5, OperatorPause("swap", "magnetic"))
    assert r.inks == ["magnetic", "magnetic"]
    assert r.step(6, Dwell(0.5)) == () and r.finish() == ()


def test_start_tolerance_is_the_callers():
    near = Toolpath(
        ops=(
            Travel(A, 5.0),
            DispenseOn(0),
            Print((1.00007, 1.0, 0.3), B, 5.0, 0, "magnetic", 1),
            DispenseOff(0),
        ),
        profile=SIM.name,
        beams=(),
        start=(0.0, 0.0, 10.0),
    )
    assert _codes(near, tol=1e-4) == [] and _codes(near, tol=5e-5) == ["print_start"]
