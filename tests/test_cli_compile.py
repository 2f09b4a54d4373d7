"""`voxfab compile`: outputs, summary numbers, plots, check gating, and bad input (exit 2, nothing written)."""

from __future__ import annotations

import json

import pytest
import yaml

from design.designfile import Beam, Design, Field, load_design, save_design
from fab.cli import main
from fab.compiler import place_beams
from fab.decode import decode_filaments
from fab.emit.reader import read_program
from fab.profiles import PROFILE_DIR, load_profile


def write_design(path, levels, n, voxel_mm=1.0, width_mm=0.96, name="beam"):
    beam = Beam(length_mm=len(levels) * voxel_mm, voxel_length_mm=voxel_mm, layers=n, width_mm=width_mm)
    save_design(Design(beam=beam, levels=tuple(levels), field=Field(40.0), name=name), path)
    return path


def decode_program(lines, prof, *design_paths):
    """Read a program back with the strict reader and decode its deposits on the designs' placement."""
    tp = read_program(lines, prof)
    beams = place_beams([load_design(p) for p in design_paths], prof)
    return decode_filaments([(o.start, o.end, o.tool, o.ink) for o in tp.prints()], beams, prof)


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_compile_json_hand_counted(tmp_path, capsys):
    d = write_design(tmp_path / "d.yaml", [2, 2, -2], 2)
    out = tmp_path / "beam.gcode"
    code, stdout, err = run(capsys, "compile", d, "--profile", "simulated", "-o", out, "--json")
    assert code == 0, err
    rep = json.loads(stdout)
    # the hand count of tests/test_compiler.py: 8 rows, 10 lifts; naive 12 rows, 14 lifts
    assert rep["summary"]["filaments"] == 8 and rep["summary"]["lifts"] == 10
    assert rep["naive"]["filaments"] == 12 and rep["naive"]["lifts"] == 14
    assert rep["summary"]["tool_changes"] == 0 == rep["naive"]["tool_changes"]
    assert rep["summary"]["estimated_time_s"] < rep["naive"]["estimated_time_s"]
    assert rep["beams"][0]["stacks"] == ["RR", "RR", "LL"]
    assert rep["checks"]["error"] == 0
    lines = out.read_text().splitlines()
    assert lines[0] == "; voxfab program 1"
    assert len(lines) == rep["program_lines"]
    # read back by the strict reader (independent of the emitter) and decoded: the design's levels
    prof = load_profile("simulated")
    assert decode_program(lines, prof, d) == [(2, 2, -2)]


@pytest.mark.parametrize("profile, suffix", [("aerotech-a3200-dual", ".pgm"), ("marlin-pneumatic", ".gcode")])
def test_compile_other_dialects_and_table(tmp_path, capsys, profile, suffix):
    d = write_design(tmp_path / "d.yaml", [1, 0, -1, 3], 3, voxel_mm=2.0, width_mm=1.5)
    out = tmp_path / f"beam{suffix}"
    code, stdout, err = run(capsys, "compile", d, "--profile", profile, "-o", out, "--policy", "inactive")
    assert code == 0, err
    assert "naive" in stdout and "nozzle lifts" in stdout and "estimated time" in stdout
    prof = load_profile(profile)
    assert decode_program(out.read_text().splitlines(), prof, d) == [(1, 0, -1, 3)]


@pytest.mark.slow
def test_plate_of_two_and_plot(tmp_path, capsys):
    a = write_design(
        tmp_path / "a.yaml", [2, -1, 0, 1, -2, 2], 2, voxel_mm=20 / 6, width_mm=1.5, name="front"
    )
    b = write_design(tmp_path / "b.yaml", [-2, 1, 0, -1, 2, 1], 2, voxel_mm=20 / 6, width_mm=1.5, name="rear")
    out, png = tmp_path / "legs.gcode", tmp_path / "legs.png"
    code, stdout, err = run(capsys, "compile", a, b, "-p", "simulated", "-o", out, "--plot", png, "--json")
    assert code == 0, err
    rep = json.loads(stdout)
    (y0, y1) = (bm["origin_mm"][1] for bm in rep["beams"])
    assert y1 - (y0 + 1.5) == pytest.approx(load_profile("simulated").process.beam_spacing_mm)
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    import matplotlib.image

    img = matplotlib.image.imread(png)
    assert img.shape[0] > 300 and img.shape[1] > 600
    assert rep["plot"] == str(png)


def _profile_copy(tmp_path, mutate):
    data = yaml.safe_load((PROFILE_DIR / "simulated.yaml").read_text())
    mutate(data)
    path = tmp_path / "broken.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_check_errors_stop_the_compile_unless_forced(tmp_path, capsys):
    # lifts of 0.05 mm drag the nozzle over fresh material: the checks report errors
    prof = _profile_copy(tmp_path, lambda d: d["process"].update(lift_height_mm=0.05))
    d = write_design(tmp_path / "d.yaml", [1, 1, -1], 2, voxel_mm=2.0)
    out = tmp_path / "beam.gcode"
    code, _, err = run(capsys, "compile", d, "--profile", prof, "-o", out)
    assert code == 1
    assert "check error(s)" in err and "nothing written" in err
    assert not out.exists()
    code, stdout, err = run(capsys, "compile", d, "--profile", prof, "-o", out, "--force", "--json")
    assert code == 0 and out.exists()
    assert "--force" in err and "despite" in err
    assert json.loads(stdout)["forced"]


def _bad_cases(tmp_path):
    good = write_design(tmp_path / "good.yaml", [1, 0], 1, voxel_mm=5.0)
    long_beam = write_design(tmp_path / "long.yaml", [1] * 40, 1, voxel_mm=5.0)
    beyond = tmp_path / "beyond.yaml"
    data = yaml.safe_load(good.read_text())
    data["levels"] = [2, 0]
    beyond.write_text(yaml.safe_dump(data))
    garbage = tmp_path / "garbage.yaml"
    garbage.write_text("levels: [1, 2\n  beam: {")
    unknown_key = _profile_copy(tmp_path, lambda d: d["process"].update(nozzle_colour="red"))
    missing = tmp_path / "missing_key.yaml"
    m = yaml.safe_load((PROFILE_DIR / "simulated.yaml").read_text())
    del m["process"]["filament_width_mm"]
    missing.write_text(yaml.safe_dump(m))
    typed = tmp_path / "typed.yaml"
    t = yaml.safe_load((PROFILE_DIR / "simulated.yaml").read_text())
    t["process"]["lift_height_mm"] = "high"
    typed.write_text(yaml.safe_dump(t))
    return [
        ((good, "--profile", "no-such-printer"), "unknown profile 'no-such-printer'"),
        ((good, "--profile", unknown_key), "process.nozzle_colour: unknown key"),
        ((good, "--profile", missing), "process.filament_width_mm: missing key"),
        ((good, "--profile", typed), "process.lift_height_mm: expected a number"),
        ((long_beam, "--profile", "simulated"), "does not fit the machine travel"),
        ((beyond, "--profile", "simulated"), "levels[0] = 2 is out of range"),
        ((garbage, "--profile", "simulated"), "not valid YAML"),
        ((tmp_path / "nope.yaml", "--profile", "simulated"), "no such file"),
        ((good, "--profile", "simulated", "--policy", "fastest"), "--policy: must be one of"),
        ((good, "--profile", "aerotech-a3200-dual"), "writes aerobasic programs (.pgm)"),
        ((good, "--profile", "simulated", "--plot", tmp_path / "p.jpg"), "must be a .png"),
        ((good, "--profile", "simulated", "--plot", good / "p.png"), "is not a folder"),
    ]


@pytest.mark.slow
def test_bad_input_exit_2_one_line_nothing_written(tmp_path, capsys):
    for args, needle in _bad_cases(tmp_path):
        out = tmp_path / "out.gcode"
        code, stdout, err = run(capsys, "compile", *args, "-o", out)
        assert code == 2, (args, err)
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("voxfab: error: "), err
        assert needle in lines[0], (needle, lines[0])
        assert "Traceback" not in err
        assert not out.exists()
        assert not list(tmp_path.glob(".out.gcode.*"))  # no temp file left behind
        assert not (tmp_path / "p.jpg").exists()


def test_output_under_a_file_is_bad_input(tmp_path, capsys):
    good = write_design(tmp_path / "good.yaml", [1, 0], 1, voxel_mm=5.0)
    code, _, err = run(capsys, "compile", good, "-p", "simulated", "-o", good / "beam.gcode")
    assert code == 2 and "is not a folder" in err and err.count("\n") == 1


def test_help_has_an_example(capsys):
    code, stdout, _ = run(capsys, "compile", "--help")
    assert code == 0
    assert "Example: voxfab compile" in stdout
    for opt in ("--profile", "--policy", "--plot", "--json", "--force"):
        assert opt in stdout


def _colour_pixels(png: bytes, hex_colour: str, tol: float = 0.04) -> int:
    import io

    import matplotlib.image
    import numpy as np
    from matplotlib.colors import to_rgb

    img = matplotlib.image.imread(io.BytesIO(png), format="png")[..., :3]
    return int((np.abs(img - np.array(to_rgb(hex_colour))).max(axis=2) < tol).sum())


@pytest.mark.slow
def test_plot_colours_follow_magnetization():
    from fab.compiler import compile_job
    from fab.plot_toolpath import INACTIVE, MINUS_X, PLUS_X, render_png

    prof = load_profile("simulated")
    plus = Design(beam=Beam(length_mm=10, voxel_length_mm=5, layers=2), levels=(2, 2), field=Field(40.0))
    png = render_png(compile_job([plus], prof), prof)
    assert _colour_pixels(png, PLUS_X) > 20000
    # absent colours appear only in the legend's patches (and grey in anti-aliased text): < 1500 px
    assert _colour_pixels(png, MINUS_X) < 1500 and _colour_pixels(png, INACTIVE) < 1500
    minus = Design(beam=Beam(length_mm=10, voxel_length_mm=5, layers=2), levels=(-2, -1), field=Field(40.0))
    png = render_png(compile_job([minus], prof, policy="inactive"), prof)
    assert _colour_pixels(png, MINUS_X) > 20000 and _colour_pixels(png, INACTIVE) > 20000
    assert _colour_pixels(png, PLUS_X) < 1500
