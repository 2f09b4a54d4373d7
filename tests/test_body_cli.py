"""Body files through the one pipeline: `voxfab compile BODY.yaml` prints the inchworm's full beam and
the dog's four legs as a plate; the programs, read back by the strict reader and decoded from the
deposits' geometry (fab.decode), give the levels written out by hand; bad bodies exit 2 on one line."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from design.designfile import Beam, Design, Field
from fab.cli import main
from fab.compiler import place_beams
from fab.decode import decode_filaments
from fab.emit.reader import read_program
from fab.profiles import load_profile

ROOT = Path(__file__).resolve().parents[1]
INCHWORM = ROOT / "examples" / "inchworm" / "body.yaml"
DOG = ROOT / "examples" / "dog_trot" / "body.yaml"


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def decoded(path: Path, profile: str, footprints: list[Design]) -> list[tuple[int, ...]]:
    """The program read back and decoded on footprints placed from hand-made designs of the same
    geometry (placement depends on the beams' sizes only, not on their levels)."""
    prof = load_profile(profile)
    tp = read_program(path.read_text().splitlines(), prof)
    beams = place_beams(footprints, prof)
    return decode_filaments([(o.start, o.end, o.tool, o.ink) for o in tp.prints()], beams, prof)


def blank(length_mm, voxel_mm, layers, n=1):
    """Designs of all-zero levels with the given geometry: footprints only, no levels from the body."""
    beam = Beam(length_mm=length_mm, voxel_length_mm=voxel_mm, layers=layers)
    return [Design(beam=beam, levels=(0,) * beam.voxels, field=Field(0.0), name=f"b{i}") for i in range(n)]


@pytest.mark.slow
def test_compile_inchworm_body_is_the_full_beam_of_ten_voxels(tmp_path, capsys):
    out = tmp_path / "inchworm.gcode"
    code, stdout, err = run(capsys, "compile", INCHWORM, "--profile", "simulated", "-o", out, "--json")
    assert code == 0, err
    rep = json.loads(stdout)
    (b,) = rep["beams"]
    assert b["name"] == "inchworm-full" and rep["checks"]["error"] == 0
    assert decoded(out, "simulated", blank(50.0, 5.0, 3)) == [(0, -1, 1, 1, 2, -2, -1, -1, 1, 0)]
    assert out.read_text().splitlines()[1] == "; design: inchworm-full"
    # the program read back by `check` against the body it came from (--design takes a body file too)
    code, stdout, err = run(capsys, "check", out, "-p", "simulated", "--design", INCHWORM, "--json")
    assert code == 0, err
    assert "levels match the design for 1 beam(s)" in stdout


@pytest.mark.slow
def test_compile_dog_body_is_a_plate_of_four_legs(tmp_path, capsys):
    out = tmp_path / "legs.pgm"
    code, stdout, err = run(capsys, "compile", DOG, "-p", "aerotech-a3200-dual", "-o", out, "--json")
    assert code == 0, err
    rep = json.loads(stdout)
    assert [b["name"] for b in rep["beams"]] == ["front_right", "front_left", "rear_right", "rear_left"]
    # examples/dog_trot/*.yaml, read off by hand, in the body's order
    assert decoded(out, "aerotech-a3200-dual", blank(20.0, 20 / 6, 2, 4)) == [
        (1, 0, -1, 2, -2, 2),
        (-1, 0, 1, -2, 2, -2),
        (-1, 1, 0, -1, 2, -1),
        (1, -1, 0, 1, -2, 1),
    ]


def test_check_and_estimate_take_a_body(capsys):
    code, stdout, err = run(capsys, "check", INCHWORM, "-p", "simulated", "--json")
    assert code == 0, err
    code, stdout, err = run(capsys, "estimate", INCHWORM, "-p", "simulated", "--json")
    assert code == 0, err
    assert json.loads(stdout)


@pytest.mark.parametrize(
    "edit, message",
    [
        (
            ("x_mm: 10.5\n    z_mm: -5.0", "x_mm: 10.5\n    z_mm: 3.0"),
            "beams[1] (front_left): x_mm = 10.5, z_mm = 3",
        ),
        (("design: rear_left.yaml", "design: gone.yaml"), "beams[3] (rear_left).design: no such file"),
        (("mass_g: 0.15", "mass_g: -2"), "body.mass_g: must be >= 0, got -2"),
        (("version: 1", "version: 7"), "version: must be 1, got 7"),
        (
            ("design: rear_left.yaml", "mirror_of: nobody"),
            "beams[3] (rear_left).mirror_of: no beam named 'nobody'",
        ),
    ],
)
def test_bad_body_exits_2_on_one_line_and_writes_nothing(tmp_path, capsys, edit, message):
    for f in DOG.parent.glob("*.yaml"):
        shutil.copy(f, tmp_path / f.name)
    body = tmp_path / "body.yaml"
    text = body.read_text()
    assert edit[0] in text
    body.write_text(text.replace(edit[0], edit[1], 1))
    out = tmp_path / "legs.pgm"
    code, stdout, err = run(capsys, "compile", body, "-p", "aerotech-a3200-dual", "-o", out)
    assert code == 2
    assert err == f"voxfab: error: {body}: {message}" + err.split(message, 1)[1]
    assert err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()
