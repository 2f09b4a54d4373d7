"""The beam where designs are made: --layer-height-mm and --width-mm on design, evaluate and run, and
`voxfab run --profile P` designing for P's layer height and filament width (issue 11, item 1).

Checked against the rod model's closed-form load q = A M B L^2 / (E I) = 12 M B L^2 / (E t^2) (the
width cancels), by hand from the paper's numbers, and against the heights the G-code prints at."""

from __future__ import annotations

import dataclasses
import json
import re

import pytest
import yaml

from design.designfile import Beam, Design, Field, load_design, save_design
from design.evaluate import predict
from design.request import DesignOptions, DesignRequest, RequestError
from fab.cli import main
from fab.job.mainjob import profile_beam
from fab.profiles import load_profile

E_PA = 2 * 300.5e3 * 1.495  # E = 2 G (1 + nu), the paper's G and nu
M_A_M, L_M = 70.7e3, 0.050  # the plateau M of one filament, the quarter circle's 50 mm


def q_by_hand(field_T: float, thickness_m: float) -> float:
    return 12 * M_A_M * field_T * L_M**2 / (E_PA * thickness_m**2)


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_request_at_0p4_mm_layers_is_3_x_0p4_thick():
    rq = DesignRequest.resolve("quarter_circle", DesignOptions(layer_height_mm="0.4", width_mm=6))
    b = rq.beam
    assert (b.layers, b.layer_height_mm, b.width_mm) == (3, 0.4, 6.0)
    assert b.thickness_mm == pytest.approx(1.2)
    default = DesignRequest.resolve("quarter_circle").beam  # unchanged without the options
    assert (default.layer_height_mm, default.width_mm) == (0.3, 4.8)


def test_q_scales_as_one_over_thickness_squared():
    levels = (1, -1, 2, 0, 3)
    qs, tips = {}, {}
    for h in (0.3, 0.4):
        for w in (4.8, 9.6):
            d = Design(Beam(50.0, 10.0, 3, width_mm=w, layer_height_mm=h), levels, Field(40.0, 90.0))
            sh = predict(d, 41)
            qs[h, w], tips[h, w] = sh.problem.q_full, (float(sh.x_mm[-1]), float(sh.y_mm[-1]))
    assert qs[0.3, 4.8] == pytest.approx(q_by_hand(0.040, 0.9e-3), rel=1e-9)  # ~117, the figure
    assert qs[0.4, 4.8] == pytest.approx(q_by_hand(0.040, 1.2e-3), rel=1e-9)
    assert qs[0.4, 4.8] / qs[0.3, 4.8] == pytest.approx((0.3 / 0.4) ** 2, rel=1e-12)
    assert qs[0.4, 9.6] == pytest.approx(qs[0.4, 4.8], rel=1e-12)  # width cancels in A / I
    assert tips[0.4, 9.6] == pytest.approx(tips[0.4, 4.8], abs=1e-9)
    assert tips[0.4, 4.8] != pytest.approx(tips[0.3, 4.8], abs=1e-3)  # a stiffer beam bends less


@pytest.mark.parametrize(
    "option, value, words",
    [
        ("--layer-height-mm", "0", "must be positive"),
        ("--layer-height-mm", "-0.3", "must be positive"),
        ("--layer-height-mm", "thin", "expected a number"),
        ("--layer-height-mm", "nan", "finite"),
        ("--layer-height-mm", "1e9", "within 0.01..10 mm"),
        ("--layer-height-mm", "0.001", "within 0.01..10 mm"),
        ("--width-mm", "0", "must be positive"),
        ("--width-mm", "inf", "finite"),
        ("--width-mm", "5000", "within 0.01..1000 mm"),
    ],
)
def test_bad_beam_values_exit_2_naming_the_option(tmp_path, capsys, option, value, words):
    for argv in (
        ["design", "quarter_circle", option, value, "-o", str(tmp_path / "d.yaml")],
        ["run", "quarter_circle", option, value, "--out", str(tmp_path / "job")],
    ):
        code, out, err = run(capsys, *argv)
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1, err
        assert option in lines[0] and words in lines[0] and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []  # nothing written
    with pytest.raises(RequestError, match=re.escape(option)):
        DesignOptions(**{option[2:].replace("-", "_"): value})


def test_evaluate_on_other_layers_and_bad_value(tmp_path, capsys):
    p = tmp_path / "d.yaml"
    save_design(Design(Beam(50.0, 10.0, 3), (1, -1, 2, 0, 3), Field(40.0, 90.0)), p)
    qs = {}
    for h in ("0.3", "0.4"):
        code, out, err = run(capsys, "evaluate", str(p), "--layer-height-mm", h, "--nodes", "41", "--json")
        assert code == 0, err
        qs[h] = json.loads(out)["q"]
    assert qs["0.4"] / qs["0.3"] == pytest.approx(0.5625, rel=1e-12)
    code, out, err = run(capsys, "evaluate", str(p), "--width-mm", "-1")
    assert code == 2 and "--width-mm" in err and len(err.strip().splitlines()) == 1


def test_run_takes_the_profile_beam_unless_given():
    sim = load_profile("simulated")
    assert profile_beam(sim, {}) == {"layer_height_mm": 0.3, "width_mm": 4.8}  # today's beam, unchanged
    wide = dataclasses.replace(sim, process=dataclasses.replace(sim.process, filament_width_mm=0.5, layer_height_mm=0.4))
    assert profile_beam(wide, {"voxels": 5}) == {"voxels": 5, "layer_height_mm": 0.4, "width_mm": 5.0}  # 10 rows
    coarse = dataclasses.replace(sim, process=dataclasses.replace(sim.process, filament_width_mm=0.41))
    assert profile_beam(coarse, {})["width_mm"] == pytest.approx(12 * 0.41)  # ceil(4.8 / 0.41) = 12 rows
    given = profile_beam(wide, {"layer_height_mm": 0.35, "width_mm": 3.0})
    assert given == {"layer_height_mm": 0.35, "width_mm": 3.0}  # the command line wins


def _valve_on_heights(gcode: str, on_commands: set[str]) -> set[float]:
    """The Z of every valve opening: the heights material is deposited at."""
    z, heights = None, set()
    for line in gcode.splitlines():
        line = line.split(";")[0].strip()
        if m := re.match(r"G[01]\b.*\bZ(-?[\d.]+)", line):
            z = float(m.group(1))
        if line in on_commands:
            heights.add(round(z, 4))
    return heights


@pytest.mark.slow
def test_run_with_a_0p4_mm_layer_profile(tmp_path, capsys):
    prof = yaml.safe_load(open("printer_profiles/simulated.yaml"))
    prof["process"]["layer_height_mm"] = 0.4
    path = tmp_path / "p04.yaml"
    path.write_text(yaml.safe_dump(prof))
    out = tmp_path / "job"
    code, stdout, err = run(
        capsys, "run", "quarter_circle", "--profile", str(path), "--out", str(out), "--voxel-length-mm", "10",
        "--method", "ea", "--generations", "2", "--population", "6", "--json",
    )  # fmt: skip
    assert code == 0, err
    res = json.loads(stdout)
    d = load_design(out / "design.yaml")
    assert d.beam.layer_height_mm == 0.4 and d.beam.thickness_mm == pytest.approx(1.2)
    assert res["layer_height_mm"] == 0.4 and res["width_mm"] == 4.8
    assert res["print"]["status"] == "done" and res["print"]["matches_design"] is True
    assert res["print"]["decoded"] == [list(d.levels)]
    # the program deposits at Z = (k + 1) x 0.4 mm for the 3 layers, nowhere else
    on = {t["valve"]["on_command"] for t in prof["tools"]}
    assert _valve_on_heights((out / "beam.gcode").read_text(), on) == {0.4, 0.8, 1.2}


@pytest.mark.slow
def test_design_cli_at_0p4_mm_layers(tmp_path, capsys):
    out = tmp_path / "d.yaml"
    code, stdout, err = run(
        capsys, "design", "quarter_circle", "--layer-height-mm", "0.4", "--width-mm", "5", "--voxel-length-mm",
        "10", "--method", "ea", "--generations", "1", "--population", "4", "--nodes", "41", "-o", str(out), "--json",
    )  # fmt: skip
    assert code == 0, err
    res = json.loads(stdout)
    assert (res["layer_height_mm"], res["width_mm"], res["thickness_mm"]) == (0.4, 5.0, pytest.approx(1.2))
    assert res["q"] == pytest.approx(q_by_hand(0.040, 1.2e-3), rel=1e-9)  # ~65.6 against 117 at 0.3 mm
    b = load_design(out).beam
    assert (b.layers, b.layer_height_mm, b.width_mm) == (3, 0.4, 5.0)
    assert yaml.safe_load(out.read_text())["beam"]["layer_height_mm"] == 0.4
