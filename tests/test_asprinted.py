"""The beam as printed (fab/asprinted.py): each filament's M by its length, checked against the
compiler's layout read by hand (fab/compiler.py: adjacent voxels of one layer with the same symbol
merge into one run; every filament row of a magnetised run is one deposit of the run's length; an
inactive run is one serpentine) and the paper's calibration (Fig. 4h: 40.8 kA/m at 1 mm, 70.7 from
5 mm, linear between)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from design import rod
from design.designfile import PAPER_M_CALIBRATION, Beam, Design, Field, Material, save_design
from fab.asprinted import (
    as_printed,
    compile_in_memory,
    evaluate_as_printed,
    evaluate_source,
    filament_m_kA_m,
    filaments,
)
from fab.cli import main
from fab.job.prepare import prepare
from fab.profiles import load_profile
from fab.toolpath import DispenseOn

PAPER_INK = Material(m_calibration=PAPER_M_CALIBRATION)
SIM = load_profile("simulated")


def _m_at(length_mm: float) -> float:
    """The paper's calibration by hand: 40.8 at <= 1 mm, 70.7 at >= 5 mm, linear between."""
    if length_mm <= 1.0:
        return 40.8
    if length_mm >= 5.0:
        return 70.7
    return 40.8 + (70.7 - 40.8) * (length_mm - 1.0) / 4.0


def _beam(levels, layers=1, material=PAPER_INK, field_mT=40.0) -> Design:
    return Design(
        Beam(float(len(levels)), 1.0, layers), tuple(levels), Field(field_mT), material,
        target={"name": "quarter_circle"}, name="t",
    )  # fmt: skip


def _solve_m(design: Design, m_kA_m: np.ndarray) -> rod.RodSolution:
    """The rod model with a per-voxel M given by hand (fractions of 70.7 kA/m)."""
    p = dataclasses.replace(rod.RodProblem.from_design(design, 101), magnetization_A_m=70.7e3)
    return rod.solve(p, np.asarray(m_kA_m, float)[None, :] / 70.7)


def _evaluate(design: Design, profile=SIM):
    printed = as_printed(compile_in_memory(design, profile), profile, 0, design.material)
    return printed, evaluate_as_printed(design, "t.yaml", printed, source="t.yaml", profile=profile.name)


def test_hand_calibration_matches_the_material():
    for length in (0.5, 1.0, 2.0, 3.5, 5.0, 10.0, 14.32):
        assert filament_m_kA_m(PAPER_INK, length) == pytest.approx(_m_at(length), abs=1e-12)


def test_one_merged_run_prints_70_7_where_the_design_assumed_40_8():
    """10 x 1 mm voxels, all +1 in one layer: one run, 10 rows of 10 mm filaments -> 70.7 kA/m each,
    where the design assumed the 1 mm calibration, 40.8. The shapes differ by 0.75 mm (7.5 % of L)."""
    d = _beam([1] * 10)
    printed, ev = _evaluate(d)
    assert [(r.layer, r.first, r.last, r.rows, r.length_mm) for r in printed.runs] == [(0, 0, 9, 10, 10.0)]
    np.testing.assert_allclose(printed.voxel_m_kA_m, 70.7, atol=1e-12)
    np.testing.assert_allclose([v["design_M_kA_m"] for v in ev.report["voxels"]], 40.8, atol=1e-12)
    want_printed = _solve_m(d, np.full(10, 70.7))
    want_designed = _solve_m(d, np.full(10, 40.8))
    np.testing.assert_allclose(ev.shape.x_mm, want_printed.x_m[0] * 1e3, atol=1e-9)
    np.testing.assert_allclose(ev.shape.y_mm, want_printed.y_m[0] * 1e3, atol=1e-9)
    np.testing.assert_allclose(ev.designed.shape.x_mm, want_designed.x_m[0] * 1e3, atol=1e-9)
    gap = np.hypot(*(want_printed.x_m[0] - want_designed.x_m[0], want_printed.y_m[0] - want_designed.y_m[0]))
    assert ev.report["max_centreline_distance_mm"] == pytest.approx(np.max(gap) * 1e3, abs=1e-9)
    assert ev.report["max_centreline_distance_L"] == pytest.approx(0.0747, abs=5e-4)  # measured: 7.47 % of L


def test_runs_of_mixed_length_get_each_their_filament_m():
    """R x5 | I | L x2 | I | R: filaments of 5, 2 and 1 mm -> 70.7, -48.275, 40.8; inactive 0."""
    d = _beam([1, 1, 1, 1, 1, 0, -1, -1, 0, 1])
    printed, ev = _evaluate(d)
    want = np.array([70.7] * 5 + [0.0, -_m_at(2.0), -_m_at(2.0), 0.0, 40.8])
    np.testing.assert_allclose(printed.voxel_m_kA_m, want, atol=1e-12)
    assert _m_at(2.0) == pytest.approx(48.275)
    sol = _solve_m(d, want)
    np.testing.assert_allclose(ev.shape.y_mm, sol.y_m[0] * 1e3, atol=1e-9)
    assert ev.report["max_centreline_distance_L"] > 0.05


def test_three_layers_each_layer_its_own_filaments():
    """Level 3 of 3 everywhere: three layers of one 5 mm run; level 2: the compiler's stacks hold two
    magnetised layers and one inactive, each layer one run over the beam."""
    printed, _ = _evaluate(_beam([3] * 5, layers=3))
    np.testing.assert_allclose(printed.layer_m_kA_m, 70.7, atol=1e-12)
    d = _beam([2] * 5, layers=3)
    tp = compile_in_memory(d, SIM)
    stacks = tp.meta["stacks"][0]
    assert len(set(stacks)) == 1 and sorted(stacks[0]) == ["I", "R", "R"]
    printed = as_printed(tp, SIM, 0, d.material)
    np.testing.assert_allclose(printed.voxel_m_kA_m, 2 / 3 * 70.7, atol=1e-12)


@pytest.mark.parametrize("levels", [[1, -1] * 5, [1, 0] * 5, [0, -1] * 5])
def test_isolated_voxels_give_the_same_shape_both_ways(levels):
    """Every magnetised filament is one 1 mm voxel: the as-printed M is the design's."""
    d = _beam(levels)
    printed, ev = _evaluate(d)
    assert all(r.length_mm == pytest.approx(1.0) for r in printed.runs if r.m_kA_m != 0)
    np.testing.assert_allclose(printed.voxel_m_kA_m, np.asarray(levels) * 40.8, atol=1e-12)
    assert ev.report["max_centreline_distance_mm"] < 1e-9 * d.beam.length_mm
    assert ev.report["as_printed"]["fitness"] == pytest.approx(ev.report["as_designed"]["fitness"], abs=1e-9)


def test_one_m_for_every_length_prints_as_designed_and_says_so():
    d = _beam([1] * 10, material=Material())
    _, ev = _evaluate(d)
    assert ev.report["max_centreline_distance_mm"] < 1e-9
    assert any("no m_calibration" in w for w in ev.warnings)


def test_a_serpentine_with_syncs_is_one_filament():
    """On the Marlin profile a long inactive serpentine gets sync dwells (fab/sync.py) but stays one
    deposit: filaments are counted by valve cycles, the serpentine's length is rows x run + turns."""
    prof = load_profile("marlin-pneumatic")
    d = _beam([0] * 10)
    tp = compile_in_memory(d, prof)
    fils = filaments(tp, prof)
    assert len(fils) == sum(isinstance(op, DispenseOn) for op in tp.ops)
    rows = 10  # ceil(4.8 / 0.48)
    serp = [f for f in fils if f.sign == 0 and f.length_mm > 20]
    assert len(serp) == 1 and len(serp[0].segments) == 2 * rows - 1
    assert serp[0].length_mm == pytest.approx(rows * 10.0 + (rows - 1) * 0.48)
    printed = as_printed(tp, prof, 0, d.material)
    assert not printed.uncovered and np.all(printed.voxel_m_kA_m == 0)


@pytest.mark.slow
def test_a_program_read_back_predicts_as_its_design_compiled_in_memory(tmp_path):
    d = _beam([1, 1, 1, 1, 1, 0, -1, -1, 0, 1])
    dfile, prog = tmp_path / "d.yaml", tmp_path / "d.gcode"
    save_design(d, dfile)
    prepare([dfile], SIM, program_out=prog, run_checks=False)
    from_program = evaluate_source(prog, SIM, design_file=dfile)
    in_memory = evaluate_source(dfile, SIM)
    assert from_program.report["voxels"] == in_memory.report["voxels"]
    assert from_program.report["max_centreline_distance_mm"] == pytest.approx(
        in_memory.report["max_centreline_distance_mm"], abs=1e-9
    )
    # decodes to the design's levels (the only other warning a 10 mm beam at this load gets is its weight)
    assert [w for w in from_program.warnings if "gravity is off" not in w] == []


def _run(capsys, *argv: str):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.slow
def test_cli_side_by_side_json_plot_and_program(tmp_path, capsys):
    d = _beam([1, 1, 1, 1, 1, 0, -1, -1, 0, 1])
    dfile, prog, png = tmp_path / "d.yaml", tmp_path / "d.gcode", tmp_path / "both.png"
    save_design(d, dfile)
    code, out, err = _run(capsys, "evaluate", str(dfile), "--as-printed", "--profile", "simulated", "--json",
                          "--plot", str(png))  # fmt: skip
    assert code == 0, err
    js = json.loads(out)
    assert js["as_printed"]["tip_x_mm"] != js["as_designed"]["tip_x_mm"]
    assert js["as_designed"]["fitness"] is not None and js["as_printed"]["fitness"] is not None
    assert math.isfinite(js["max_centreline_distance_mm"]) and len(js["voxels"]) == 10
    assert "trust" in js["as_designed"] and "trust" in js["as_printed"]
    assert png.read_bytes().startswith(b"\x89PNG")
    prepare([dfile], SIM, program_out=prog, run_checks=False)
    code, out, err = _run(capsys, "evaluate", str(prog), "--profile", "simulated", "--design", str(dfile))
    assert code == 0, err
    assert "as designed" in out and "as printed" in out and "max centreline distance" in out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["{prog}", "--profile", "simulated"], "give --design"),
        (["{prog}", "--design", "{d}"], "needs --profile"),
        (["{d}", "--as-printed"], "needs --profile"),
        (["{d}", "--profile", "simulated"], "only with --as-printed"),
        (["{d}", "--as-printed", "--profile", "simulated", "--design", "{d}"], "only for a program"),
        (["{prog}", "--profile", "simulated", "--design", "{d}", "--layer-height-mm", "0.3"], "fixes its beam"),
        (["{d}", "--as-printed", "--profile", "nosuchprofile"], "nosuchprofile"),
        (["{d}", "--as-printed", "--profile", "simulated", "--layer-height-mm", "0.5"], "differs from the profile"),
        (["{prog}", "--profile", "simulated", "--design", "{other}"], "compiled from design 't'"),
    ],
)
def test_cli_bad_input_is_one_line_exit_2(tmp_path, capsys, argv, message):
    dfile, prog = tmp_path / "d.yaml", tmp_path / "d.gcode"
    other = tmp_path / "other.yaml"
    save_design(_beam([1, 0, 1]), dfile)
    save_design(dataclasses.replace(_beam([1, 0, 1]), name="other"), other)
    if any("{prog}" in a for a in argv):
        prepare([dfile], SIM, program_out=prog, run_checks=False)
    argv = [a.format(d=dfile, prog=prog, other=other) for a in argv]
    code, out, err = _run(capsys, "evaluate", *argv)
    assert code == 2 and message in err and err.count("\n") == 1 and "Traceback" not in err
