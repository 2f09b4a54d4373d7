"""Operator pauses on Marlin: text in an M0 message that Marlin reads as a timeout is refused, and the
machine model (the simulated printer, the virtual Marlin) times such a pause out as Marlin does."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from design.designfile import Beam, Design, Field
from fab.compiler import compile_job
from fab.emit import emit_program
from fab.emit.marlin_args import marlin_parameters, pause_timeout_s
from fab.errors import BadInput
from fab.printers.machine import Machine
from fab.profiles import load_profile
from fab.toolpath import NO_PROV, OperatorPause, Toolpath, Travel

MARLIN = load_profile("marlin-pneumatic")
AERO = load_profile("aerotech-a3200-dual")


@pytest.mark.parametrize(
    ("line", "timeout_s"),
    [
        ("M0 S5 You Win!", 5.0),  # the example in Marlin's parser.cpp comment
        ("M0 P1500", 1.5),
        ("M0 Swap the tips 3", 3.0),  # "...s 3": S = 3
        ("M1 press 2 to go on", 2.0),  # "...s 2": S = 2
        ("m0 s7", 7.0),  # GCODE_CASE_INSENSITIVE
        ("M0 S0 then wait", None),  # S0: no timeout, waits for the user
        ("M0 load layer 12 then resume", None),  # R = 12 first, but no P/S value
        ("M0", None),
        ("M117 S5 on the display", None),  # not a pause
        ("G4 S5", None),
    ],
)
def test_timeouts_marlin_reads_in_a_pause_line(line, timeout_s):
    assert pause_timeout_s(line) == timeout_s


def test_a_later_letter_replaces_an_earlier_one():
    """FASTER_GCODE_PARSER set(): the last occurrence wins, a value-less one clears the value."""
    assert marlin_parameters("S3 again S")["S"] is None
    assert marlin_parameters("S nothing S4")["S"] == "4"


def _swap_design(layers: int) -> Design:
    beam = Beam(length_mm=10.0, voxel_length_mm=5.0, layers=layers, width_mm=0.96)
    return Design(beam=beam, levels=(1, -1), field=Field(40.0), name="swaps")


@pytest.mark.parametrize("layers", [2, 5, 8])
def test_the_compilers_swap_messages_never_carry_a_timeout(layers):
    tp = compile_job([_swap_design(layers)], MARLIN, policy="inactive")
    pauses = [op for op in tp.ops if isinstance(op, OperatorPause)]
    assert pauses  # one nozzle, two inks: the operator swaps syringes
    lines = emit_program(tp, MARLIN, design_name="swaps")
    m0 = [ln for ln in lines if ln.startswith("M0 ")]
    assert len(m0) == len(pauses) and all(pause_timeout_s(ln) is None for ln in m0)


@settings(max_examples=60, deadline=None)
@given(layer=st.integers(0, 10_000), ink=st.sampled_from(["magnetic", "inactive"]))
def test_swap_message_for_any_layer_and_ink_waits_for_the_user(layer, ink):
    from fab import compiler

    line = MARLIN.dialect.pause.replace("{message}", compiler.swap_message(ink, layer))
    assert pause_timeout_s(line) is None


def _one_pause(message: str) -> Toolpath:
    home = (0.0, 0.0, 200.0)
    ops = (Travel((10.0, 10.0, 20.0), 10.0, "travel", NO_PROV), OperatorPause(message, None, NO_PROV))
    return Toolpath(ops=ops, profile=MARLIN.name, beams=(), start=home, start_tool=0)


def test_a_pause_marlin_would_time_out_is_refused_naming_the_line_and_time():
    with pytest.raises(BadInput, match=r"'M0 Swap the tips 3' would time out after 3 s on Marlin"):
        emit_program(_one_pause("Swap the tips 3"), MARLIN, design_name="x")
    emit_program(_one_pause("Swap the syringe, then resume"), MARLIN, design_name="x")  # fine


def test_the_machine_model_times_the_pause_out_as_marlin_does():
    m = Machine(MARLIN)
    for ln in ["G21", "G90", "G28", "G0 X10 Y10 Z20 F600"]:
        m.execute(ln)
    t0 = m.clock_s
    m.execute("M0 Swap the tips 3")
    assert m.paused_for_operator is None and m.timed_out_pauses == ["M0 Swap the tips 3"]
    assert m.clock_s == pytest.approx(t0 + 3.0, abs=1e-9)
    m.execute("M0 Swap the syringe, then resume")
    assert m.paused_for_operator == "Swap the syringe, then resume"  # this one waits for the user


def test_aerobasic_pauses_are_not_read_the_marlin_way():
    m = Machine(AERO)
    for ln in ["ENABLE X Y Z", "HOME X Y Z"]:
        m.execute(ln)
    m.execute('MSGPAUSE 0, "Swap the tips 3"')
    assert m.paused_for_operator is not None and m.timed_out_pauses == []
