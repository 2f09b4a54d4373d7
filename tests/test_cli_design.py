"""`voxfab design` and `voxfab evaluate` end to end: exit codes, JSON, files written or not, PNGs."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import yaml

from design.designfile import Beam, Design, Field, load_design, save_design
from design.plots import PNG_SIGNATURE
from design.targets import paper_target
from fab.cli import main

FAST = ["--nodes", "41"]


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def _png(path) -> bool:
    data = path.read_bytes()
    return data.startswith(PNG_SIGNATURE) and len(data) > 5000


@pytest.mark.slow
def test_design_small_paper_case_end_to_end(tmp_path, capsys):
    out = tmp_path / "d.yaml"
    shape, hist = tmp_path / "shape.png", tmp_path / "hist.png"
    code, stdout, err = run(
        capsys, "design", "dog_front", "--voxels", "3", "-o", str(out), "--plot", str(shape),
        "--history-plot", str(hist), "--json", *FAST,
    )  # fmt: skip
    assert code == 0, err
    res = json.loads(stdout)
    for key in (
        "levels",
        "fitness",
        "converged",
        "method",
        "seed",
        "evaluations",
        "q",
        "tip_x_mm",
        "field_mT",
    ):
        assert key in res
    assert res["method"] == "exhaustive" and res["evaluations"] == 5**3 and res["layers"] == 2
    d = load_design(out)
    assert list(d.levels) == res["levels"] and d.fitness == pytest.approx(res["fitness"])
    assert d.target == {"name": "dog_front"} and d.method == "exhaustive" and d.converged is True
    assert d.beam.length_mm == 20.0 and d.beam.voxels == 3 and d.field.magnitude_mT == 75.0
    assert d.search["evaluations"] == 125 and len(d.search["history"]["best"]) >= 1
    assert _png(shape) and _png(hist)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.yaml", "hist.png", "shape.png"]  # no temp files

    # evaluate re-predicts the same design independently of the search's batch: same fitness
    code, stdout, err = run(capsys, "evaluate", str(out), "--json", *FAST)
    assert code == 0, err
    ev = json.loads(stdout)
    for key in ("tip_x_mm", "tip_y_mm", "tip_angle_deg", "nodes_mm", "converged", "q", "fitness"):
        assert key in ev
    assert ev["fitness"] == pytest.approx(res["fitness"], rel=1e-6)
    assert ev["converged"] is True and len(ev["nodes_mm"]) == 41
    assert ev["nodes_mm"][0] == [0.0, 0.0] and ev["nodes_mm"][-1] == [ev["tip_x_mm"], ev["tip_y_mm"]]
    # q = 12 M B L^2 / (E t^2), E = 2 G (1 + nu), by hand from the paper's numbers
    E = 2 * 300.5e3 * 1.495
    q = 12 * 70.7e3 * 0.075 * 0.020**2 / (E * 0.0006**2)
    assert ev["q"] == pytest.approx(q, rel=1e-9)


def test_evaluate_zero_field_is_straight(tmp_path, capsys):
    p = tmp_path / "hand.yaml"
    p.write_text(
        "beam: {length_mm: 20, voxel_length_mm: 5, layers: 2}\nlevels: [2, -1, 0, 1]\nfield: {magnitude_mT: 75}\n"
    )
    code, stdout, err = run(capsys, "evaluate", str(p), "--field-mT", "0", "--json", *FAST)
    assert code == 0, err
    ev = json.loads(stdout)
    assert ev["tip_x_mm"] == pytest.approx(20.0) and ev["tip_y_mm"] == pytest.approx(0.0, abs=1e-12)
    assert ev["tip_angle_deg"] == pytest.approx(0.0, abs=1e-12) and ev["q"] == 0.0
    assert "fitness" not in ev  # no target in the design
    code, stdout, _ = run(capsys, "evaluate", str(p), *FAST)
    assert code == 0 and "tip (" in stdout and "q = 78.69" in stdout


def test_evaluate_small_load_matches_linear_beam_theory(tmp_path, capsys):
    # uniform M at phi = 90 deg is a tip dead load F = A M B normal to the beam: y_tip = F L^3 / (3 EI)
    d = Design(beam=Beam(50.0, 10.0, 3), levels=(3,) * 5, field=Field(0.005, 90.0))
    p = tmp_path / "u.yaml"
    save_design(d, p)
    code, stdout, err = run(capsys, "evaluate", str(p), "--json", "--nodes", "201")
    assert code == 0, err
    ev = json.loads(stdout)
    q = ev["q"]  # = F L^2 / EI
    assert ev["tip_y_mm"] == pytest.approx(50.0 * q / 3, rel=1e-3)
    assert ev["tip_angle_deg"] == pytest.approx(math.degrees(q / 2), rel=1e-3)


@pytest.mark.slow
def test_evaluate_plot_and_field_override(tmp_path, capsys):
    t = paper_target("quarter_circle", 50.0)
    d = Design(
        beam=Beam(50.0, 5.0, 3), levels=(1,) * 10, field=Field(40.0), target={"name": "quarter_circle"}
    )
    p = tmp_path / "q.yaml"
    save_design(d, p)
    png = tmp_path / "e.png"
    code, stdout, err = run(capsys, "evaluate", str(p), "--field-mT", "5", "--field-angle-deg", "45", "--json",
                            "--plot", str(png), *FAST)  # fmt: skip
    assert code == 0, err
    ev = json.loads(stdout)
    assert ev["field_mT"] == 5.0 and ev["field_angle_deg"] == 45.0 and 0 < ev["tip_angle_deg"] < 45.0
    assert ev["fitness"] > 0 and ev["target"] == "quarter_circle" and _png(png)
    assert len(t.x_mm) > 0


def test_design_curve_file_with_length_warning(tmp_path, capsys):
    t = paper_target("dog_rear", 20.0, samples=60)
    csv = tmp_path / "leg.csv"
    csv.write_text("x_mm,y_mm\n" + "\n".join(f"{x:.6f},{y:.6f}" for x, y in t.points_mm()))
    out = tmp_path / "c.yaml"
    code, stdout, err = run(capsys, "design", str(csv), "--voxels", "3", "--layers", "1", "--field-mT", "30",
                            "--length-mm", "25", "-o", str(out), "--json", *FAST)  # fmt: skip
    assert code == 0, err
    assert "voxfab: warning: target" in err and "beam is 25.000 mm" in err
    res = json.loads(stdout)
    assert res["warnings"] and res["length_mm"] == 25.0
    d = load_design(out)
    assert d.target["file"] == str(csv) and len(d.target["points_mm"]) == 60
    assert d.search["fitness_mode"] == "closest_point"  # lengths differ by 25 %
    csv.unlink()  # the design file is self-contained: evaluate still finds its target
    code, stdout, err = run(capsys, "evaluate", str(out), "--json", *FAST)
    assert code == 0, err
    assert json.loads(stdout)["fitness"] == pytest.approx(res["fitness"], rel=1e-6)


def test_default_length_of_a_curve_is_its_own(tmp_path, capsys):
    y = tmp_path / "line.yaml"
    y.write_text("x_mm: [0, 30]\ny_mm: [0, 0]\n")
    out = tmp_path / "l.yaml"
    code, stdout, err = run(capsys, "design", str(y), "--voxels", "2", "--layers", "1", "--field-mT", "0",
                            "-o", str(out), "--json", *FAST)  # fmt: skip
    assert code == 0, err
    assert "warning" not in err
    res = json.loads(stdout)
    assert res["length_mm"] == pytest.approx(30.0) and res["fitness"] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["design", "banana"], "unknown target 'banana'"),
        (
            ["design", "dog_front", "--field-angle-deg", "up"],
            "--field-angle-deg: expected a number, got 'up'",
        ),
        (["design", "dog_front", "--field-angle-deg", "nan"], "--field-angle-deg: expected a finite number"),
        (["design", "dog_front", "--layers", "0"], "--layers: must be >= 1"),
        (["design", "dog_front", "--length-mm", "-5"], "--length-mm: must be positive"),
        (["design", "dog_front", "--voxels", "0"], "--voxels: must be >= 1"),
        (["design", "quarter_circle", "--voxel-length-mm", "3"], "whole number of voxels"),
        (["design", "dog_front", "--voxels", "2", "--voxel-length-mm", "3"], "but the beam is 20 mm"),
        (["design", "dog_front", "--method", "banana"], "--method: must be one of"),
        (["design", "dog_front", "--field-mT", "-1"], "--field-mT: must be >= 0"),
        (["design", "dog_front", "--seed", "1.5"], "--seed: expected an integer"),
        (["design", "quarter_circle", "--method", "exhaustive"], "too large"),
        (
            ["design", "missing.csv", "--layers", "1", "--voxels", "2", "--field-mT", "3"],
            "no such target file",
        ),
        (["design", "dog_front", "--field-max-mT", "30"], "only with --co-design-field"),
    ],
)
@pytest.mark.slow
def test_design_bad_input_one_line_exit_2_nothing_written(tmp_path, capsys, monkeypatch, argv, needle):
    out = tmp_path / "d.yaml"
    monkeypatch.chdir(tmp_path)
    code, stdout, err = run(capsys, *argv, "-o", str(out), "--plot", str(tmp_path / "p.png"))
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("voxfab: error: ") and needle in lines[0], err
    assert list(tmp_path.iterdir()) == []


def test_curve_target_needs_layers_and_field(tmp_path, capsys):
    c = tmp_path / "c.csv"
    c.write_text("0,0\n20,0\n")
    code, _, err = run(capsys, "design", str(c), "--voxels", "2", "-o", str(tmp_path / "d.yaml"))
    assert code == 2 and "--layers: required" in err
    code, _, err = run(
        capsys, "design", str(c), "--voxels", "2", "--layers", "1", "-o", str(tmp_path / "d.yaml")
    )
    assert code == 2 and "--field-mT: required" in err
    code, _, err = run(
        capsys, "design", str(c), "--layers", "1", "--field-mT", "3", "-o", str(tmp_path / "d.yaml")
    )
    assert code == 2 and "--voxels or --voxel-length-mm" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.csv"]


def test_output_is_a_directory(tmp_path, capsys):
    code, _, err = run(capsys, "design", "dog_front", "-o", str(tmp_path))
    assert code == 2 and "is a directory" in err


def _good_design_dict() -> dict:
    return yaml.safe_load(
        "beam: {length_mm: 20, voxel_length_mm: 5, layers: 2}\nlevels: [2, -1, 0, 1]\nfield: {magnitude_mT: 75}\n"
    )


@pytest.mark.parametrize(
    "content, extra, needle",
    [
        (None, [], "no such file"),
        ("beam: [unclosed", [], "not valid YAML"),
        ({"levels": [3, 0, 0, 0]}, [], "levels[0] = 3 is out of range"),
        ({"colour": "red"}, [], "colour: unknown key"),
        ({"beam": {"length_mm": -20, "voxel_length_mm": 5, "layers": 2}}, [], "length_mm must be a positive"),
        ({"beam": {"length_mm": 20, "voxel_length_mm": 5, "layers": 0}}, [], "layers must be a positive"),
        ({"field": {"magnitude_mT": 75, "angle_deg": "up"}}, [], "field.angle_deg"),
        ({"target": {"name": "banana"}}, [], "unknown target 'banana'"),
        ({"target": {"file": "nope.csv"}}, [], "nope.csv: no such target file"),
        ({"target": {"points_mm": [[0, 0]]}}, [], "need at least two points"),
        ({"target": {"points_mm": [[0, 0], [1, "x"]]}}, [], "point 1: not a number"),
        ({"material": {"gravity": True}}, [], "density_kg_m3 is not set"),
        (
            {"material": {"gravity": True, "density_kg_m3": 1800}, "boundary": "inchworm_half"},
            [],
            "with gravity",
        ),
        ({}, ["--field-angle-deg", "north"], "--field-angle-deg: expected a number, got 'north'"),
        ({}, ["--field-mT", "-3"], "--field-mT: must be >= 0"),
        ({}, ["--nodes", "2"], "--nodes: must be >= 3"),
    ],
)
@pytest.mark.slow
def test_evaluate_bad_input_one_line_exit_2(tmp_path, capsys, content, extra, needle):
    p = tmp_path / "d.yaml"
    if isinstance(content, str):
        p.write_text(content)
    elif isinstance(content, dict):
        data = _good_design_dict()
        data.update(content)
        p.write_text(yaml.safe_dump(data))
    png = tmp_path / "e.png"
    code, stdout, err = run(capsys, "evaluate", str(p), "--plot", str(png), *extra)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("voxfab: error: ") and needle in lines[0], err
    assert not png.exists() and stdout == ""


def test_help_has_examples(capsys):
    for cmd in ("design", "evaluate"):
        code, out, _ = run(capsys, cmd, "--help")
        assert code == 0 and f"Example: voxfab {cmd}" in out


@pytest.mark.slow
def test_real_console_script_quarter_circle_defaults(tmp_path):
    # the installed entry point, as an operator runs it: paper defaults, EA (7^10 designs)
    exe = [sys.executable, "-m", "fab.cli"]
    out = tmp_path / "d.yaml"
    p = subprocess.run(
        [*exe, "design", "quarter_circle", "-o", str(out), "--generations", "8", "--population", "20", "--json", *FAST],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    assert res["method"] == "ea" and res["space_size"] == 7**10 and res["voxels"] == 10 and res["layers"] == 3
    assert res["field_mT"] == 40.0 and 0 < res["fitness"] < 0.05
    d = load_design(out)
    assert d.seed == 0 and d.search["generations"] == 8 and np.all(np.abs(d.levels) <= 3)
    bad = subprocess.run(
        [*exe, "evaluate", str(tmp_path / "none.yaml")], capture_output=True, text=True, timeout=120
    )
    assert bad.returncode == 2 and bad.stderr.startswith("voxfab: error: ") and "Traceback" not in bad.stderr


def test_design_co_design_field_writes_the_found_field(tmp_path, capsys):
    out = tmp_path / "co.yaml"
    code, stdout, err = run(capsys, "design", "dog_front", "--voxels", "2", "--co-design-field", "--field-min-mT",
                            "10", "--field-max-mT", "40", "--generations", "5", "--population", "8", "-o", str(out),
                            "--json", *FAST)  # fmt: skip
    assert code == 0, err
    res = json.loads(stdout)
    d = load_design(out)
    assert res["method"] == "ea" and 10.0 <= d.field.magnitude_mT <= 40.0
    assert d.field.magnitude_mT == res["field_mT"] and d.search["field_range_mT"] == [10.0, 40.0]


def _never_converges(real):
    def fake(problem, m, *a, **kw):
        sol = real(problem, m, *a, **kw)
        return type(sol)(**{**sol.__dict__, "converged": np.zeros_like(sol.converged)})

    return fake


def test_design_with_nothing_converged_exits_1_and_writes_nothing(tmp_path, capsys, monkeypatch):
    import design.search

    monkeypatch.setattr(design.search, "solve", _never_converges(design.search.solve))
    out = tmp_path / "d.yaml"
    code, stdout, err = run(capsys, "design", "dog_front", "--voxels", "2", "-o", str(out), "--plot",
                            str(tmp_path / "p.png"), *FAST)  # fmt: skip
    assert code == 1 and "no design converged" in err and len(err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_evaluate_not_converged_exits_1_without_a_shape(tmp_path, capsys, monkeypatch):
    import design.rod

    monkeypatch.setattr(design.rod, "solve", _never_converges(design.rod.solve))
    p = tmp_path / "hand.yaml"
    p.write_text(
        "beam: {length_mm: 20, voxel_length_mm: 5, layers: 2}\nlevels: [2, -1, 0, 1]\nfield: {magnitude_mT: 75}\n"
    )
    png = tmp_path / "e.png"
    code, stdout, err = run(capsys, "evaluate", str(p), "--json", "--plot", str(png), *FAST)
    assert code == 1 and "did not converge" in err and not png.exists()
    ev = json.loads(stdout)
    assert ev["converged"] is False and ev["nodes_mm"] is None and ev["tip_x_mm"] is None


def test_voxel_colours_follow_the_paper_legend():
    from matplotlib.colors import to_rgb

    from design.plots import ZERO_COLOUR, level_colour

    lum = []
    for k in (1, 2, 3):
        r, g, b = to_rgb(level_colour(k, 3))
        assert b > r  # blue family for + (along +X)
        lum.append(0.3 * r + 0.6 * g + 0.1 * b)
        r, g, b = to_rgb(level_colour(-k, 3))
        assert r > b  # orange family for - (along -X)
    assert lum == sorted(lum, reverse=True)  # darker for a denser voxel
    assert level_colour(0, 3) == ZERO_COLOUR


@pytest.mark.slow
def test_plots_are_real_pngs_for_many_voxels(tmp_path):
    from design.plots import history_figure, save_png, shape_figure

    s = np.linspace(0, 50, 101)
    save_png(shape_figure(s, 0 * s, [1, -1, 0, 3, -3] * 10, 3, title="50 voxels"), tmp_path / "a.png")
    save_png(history_figure([0, 1, 2], [0.3, 0.1, 0.05], [0.5, 0.3, 0.2], [10, 20, 30]), tmp_path / "b.png")
    assert _png(tmp_path / "a.png") and _png(tmp_path / "b.png")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png", "b.png"]
