"""Where a program starts: homing leaves the machine at ``motion.home_mm``, and the compiler, the
reader, the estimator and the machine model all agree on it (so the estimate is the machine's time)."""

from __future__ import annotations

import dataclasses

import pytest
import yaml

from design.designfile import Beam, Design, Field
from fab import timing
from fab.compiler import compile_job, summary
from fab.emit import emit_program
from fab.emit.reader import read_program
from fab.errors import BadInput
from fab.printers.machine import Machine
from fab.profiles import home_position_mm, load_profile, profile_to_dict

PROFILES = ["simulated", "aerotech-a3200-dual", "marlin-pneumatic"]


def _design(levels=(1, -2, 0, 3, -1, 2, 0, -3, 1, 1)) -> Design:
    beam = Beam(length_mm=50.0, width_mm=4.8, layers=3, layer_height_mm=0.3, voxel_length_mm=5.0)
    return Design(beam=beam, levels=tuple(levels), field=Field(40.0), name="q")


def _machine_clock(profile, lines) -> float:
    """Run the program on the machine model, confirming every operator pause at once."""
    m = Machine(profile)
    for ln in lines:
        m.execute(ln)
        if m.paused_for_operator is not None:
            m.resume_operator()
    return m.clock_s


@pytest.mark.parametrize("name", PROFILES)
def test_the_estimate_is_the_machine_models_time_from_home(name):
    """Machine model (its own planner, run line by line on the program text) against fab.timing.

    The machine does not charge operator time (the operator confirms at once here) nor the
    profile's tool-change allowance; apart from those the two agree to 0.5 %. Starting the
    estimate at the machine origin instead of at home (nozzle up at z max) was 3.4 % short.
    """
    pr = load_profile(name)
    tp = compile_job([_design()], pr, policy="auto")
    est = timing.estimate(tp, pr)
    s = summary(tp, pr)
    allowance = s["tool_changes"] * pr.process.tool_change_s + s["operator_pauses"] * pr.process.ink_swap_s
    clock = _machine_clock(pr, emit_program(tp, pr, design_name="q"))
    assert clock == pytest.approx(est.total_s - allowance, rel=5e-3), (clock, est.total_s, allowance)


@pytest.mark.parametrize("name", PROFILES)
def test_compiler_reader_and_machine_start_at_the_same_home(name):
    pr = load_profile(name)
    home = home_position_mm(pr.motion)
    assert Machine(pr).home_mm == home == (pr.motion.x.min_mm, pr.motion.y.min_mm, pr.motion.z.max_mm)
    tp = compile_job([_design()], pr, policy="auto")
    off = pr.tools[tp.start_tool].offset_mm
    assert tp.start == pytest.approx(tuple(home[i] - off[i] for i in range(3)))
    back = read_program(emit_program(tp, pr, design_name="q"), pr)
    assert back.start == pytest.approx(tp.start)


def _profile_file(tmp_path, home):
    """The simulated profile with motion.home_mm set, written as a real YAML file."""
    base = profile_to_dict(load_profile("simulated"))
    base["motion"]["home_mm"] = home
    path = tmp_path / "home.yaml"
    path.write_text(yaml.safe_dump(base, sort_keys=False))
    return str(path)


def test_a_machine_that_homes_onto_the_bed_lifts_before_it_travels(tmp_path):
    """home_mm = [0, 0, 0] (Z homed onto the plate): the first move is a pure lift, never a drag."""
    pr = load_profile(_profile_file(tmp_path, [0.0, 0.0, 0.0]))
    tp = compile_job([_design()], pr, policy="auto")
    first = next(op for op in tp.ops if type(op).__name__ in ("Travel", "Print"))
    assert first.kind == "lift" and first.to[:2] == pytest.approx(tp.start[:2]) and first.to[2] > 0
    assert Machine(pr).home_mm == (0.0, 0.0, 0.0)
    clock = _machine_clock(pr, emit_program(tp, pr, design_name="q"))
    s = summary(tp, pr)
    est = timing.estimate(tp, pr).total_s - s["tool_changes"] * pr.process.tool_change_s
    assert clock == pytest.approx(est, rel=5e-3)


def test_home_outside_the_travel_is_refused_naming_the_field(tmp_path):
    with pytest.raises(BadInput, match=r"home\.yaml.*home_mm.*z = 500"):
        load_profile(_profile_file(tmp_path, [0.0, 0.0, 500.0]))


def test_manual_swap_machine_primes_the_syringe_loaded_at_the_start():
    """One nozzle, the operator swaps syringes: the first ink is primed before its first filament too."""
    pr = load_profile("marlin-pneumatic")
    d = dataclasses.replace(_design(levels=(3,) * 10))  # magnetic ink only: the loaded syringe, no swap
    tp = compile_job([d], pr, policy="auto")
    s = summary(tp, pr)
    assert s["operator_pauses"] == 0
    prints = [op for op in tp.ops if type(op).__name__ == "Print"]
    first = prints[0]
    assert first.prov.beam is None  # a prime line (no provenance) comes before any beam filament
    assert abs(first.end[0] - first.start[0]) == pytest.approx(pr.process.prime_length_mm)


@pytest.mark.parametrize("home", [None, [0.0, 0.0, 0.0], [5.0, 5.0, 50.0]])
def test_the_first_move_is_a_pure_z_move_to_safe_z_wherever_homing_left_the_machine(tmp_path, home):
    """Not a diagonal that starts at the bed (a Marlin homing Z onto it), not a travel at the top of Z."""
    pr = load_profile(_profile_file(tmp_path, home)) if home is not None else load_profile("simulated")
    tp = compile_job([_design()], pr, policy="auto")
    first = next(op for op in tp.ops if type(op).__name__ in ("Travel", "Print"))
    assert first.to[:2] == pytest.approx(tp.start[:2]) and first.to[2] == pytest.approx(pr.process.safe_z_mm)
    assert first.kind == ("lift" if pr.process.safe_z_mm > tp.start[2] else "lower")
    lines = emit_program(tp, pr, design_name="q")
    moves = [ln for ln in lines if ln.startswith(("G0", "G1"))]
    assert moves[0].split()[1].startswith("Z") and not any(w[0] in "XY" for w in moves[0].split()[1:])
