"""`voxfab simulate` end to end: exit codes, no partial outputs, the written files against the run."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from design.plots import PNG_SIGNATURE
from fab.cli import main

ROOT = Path(__file__).resolve().parents[1]
INCHWORM = ROOT / "examples" / "inchworm" / "design.yaml"
FAST = ["--elements", "20", "--no-gif"]


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize(
    "argv, says",
    [
        (["--field", "triangle:B=70mT"], "--field triangle:B=70mT: field program: triangle: missing"),
        (["--field", "triangle:B=x,period=1s,cycles=1"], "--field"),
        (["--field", "nowhere.yaml"], "nowhere.yaml"),
        (["--elements", "3"], "--elements"),
        pytest.param(["--elements", "21"], "elements must be even", marks=pytest.mark.slow),  # imports numba
        (["--mu-forward", "-1"], "--mu-forward"),
        (["--dt-factor", "0"], "--dt-factor"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(capsys, tmp_path, argv, says):
    out = tmp_path / "sim"
    code, _, err = run(capsys, "simulate", INCHWORM, *argv, "--out", out)
    assert code == 2, err
    assert says in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not out.exists()


@pytest.mark.slow  # imports PyElastica (numba), ~1 s
def test_a_cantilever_design_is_refused(capsys, tmp_path):
    code, _, err = run(capsys, "simulate", ROOT / "examples/parabola/design.yaml", "--out", tmp_path / "s")
    assert code == 2 and "inchworm_half" in err


def test_out_must_be_a_folder(capsys, tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    code, _, err = run(capsys, "simulate", INCHWORM, "--out", f)
    assert code == 2 and "is not a folder" in err and f.read_text() == "x"


@pytest.mark.slow
def test_a_diverged_run_exits_1_naming_the_time_and_leaves_nothing(capsys, tmp_path):
    out = tmp_path / "sim"
    code, _, err = run(capsys, "simulate", INCHWORM, "--field", "triangle:B=70mT,period=1s,cycles=1",
                       "--dt-factor", "4", *FAST, "--out", out)  # fmt: skip
    assert code == 1
    assert "diverged at t = 0.1" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


@pytest.mark.slow
def test_a_run_writes_its_files_and_they_agree(capsys, tmp_path):
    """One 0 -> 70 mT -> 0 cycle: the JSON's measures are those of the CSV written beside them."""
    out = tmp_path / "sim"
    code, stdout, err = run(capsys, "simulate", INCHWORM, "--field", "triangle:B=70mT,period=0.5s,cycles=1",
                            *FAST, "--out", out, "--json")  # fmt: skip
    assert code == 0, err
    summary = json.loads(stdout)
    assert summary == {**json.loads((out / "summary.json").read_text()), "outputs": summary["outputs"]}
    rows = list(csv.DictReader((out / "trajectory.csv").open()))
    x = [float(r["centroid_x_mm"]) for r in rows]
    h = [float(r["height_mm"]) for r in rows]
    assert summary["displacement_mm"] == pytest.approx(x[-1] - x[0], abs=1e-3)
    assert summary["peak_height_mm"] == pytest.approx(max(h), abs=1e-3)
    assert float(rows[-1]["time_s"]) == pytest.approx(0.5, abs=1e-3)
    assert max(float(r["field_mT"]) for r in rows) == pytest.approx(70.0, rel=0.02)
    assert summary["delta_per_cycle_mm"] > 0  # anisotropic friction: it crawls forward
    assert summary["peak_field_mT"] == 70.0
    # the static model at 70 mT bounds the quick cycle's height from above only loosely; it is the
    # slow-ramp limit (tests/test_dynamics_ground.py checks that within 5 %)
    assert 0.5 * summary["static_height_mm"] < summary["peak_height_mm"] < 1.5 * summary["static_height_mm"]
    for name in ("gait.png", "field.png"):
        data = (out / name).read_bytes()
        assert data.startswith(PNG_SIGNATURE) and len(data) > 5000
    assert sorted(p.name for p in out.iterdir()) == ["field.png", "gait.png", "summary.json", "trajectory.csv"]


def test_without_pyelastica_it_says_how_to_install(capsys, tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "elastica", None)  # import elastica now raises ImportError
    for name in ("cantilever", "magnetic", "ground", "gait", "legged", "animate"):
        monkeypatch.delitem(sys.modules, f"design.dynamics.{name}", raising=False)
    code, _, err = run(capsys, "simulate", INCHWORM, "--out", tmp_path / "s")
    assert code == 1 and "pip install 'voxfab[dynamics]'" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "s").exists()


@pytest.mark.slow
def test_a_legged_body_writes_the_timeline_and_the_gif(capsys, tmp_path):
    """The dog's body file: its default field (the legs' 75 mT, alternating along +X), per-foot columns
    in the CSV, the timeline and a real GIF (read back with PIL)."""
    from PIL import Image

    out = tmp_path / "dog"
    code, stdout, err = run(capsys, "simulate", ROOT / "examples/dog_trot/body.yaml", "--duration-s", "0.05",
                            "--elements", "8", "--out", out, "--json")  # fmt: skip
    assert code == 0, err
    summary = json.loads(stdout)
    assert summary["kind"] == "legged" and summary["legs"] == ["front_right", "front_left", "rear_right", "rear_left"]
    assert summary["period_s"] == 1.0 and summary["simulated_s"] == pytest.approx(0.05, abs=1e-3)
    rows = list(csv.DictReader((out / "trajectory.csv").open()))
    assert {r["front_right_contact"] for r in rows} <= {"0", "1"}
    assert max(abs(float(r["field_mT"])) for r in rows) <= 75.0 + 1e-9
    assert summary["lowest_body_height_mm"] == pytest.approx(min(float(r["body_y_mm"]) for r in rows), abs=1e-3)
    with Image.open(out / "gait.gif") as gif:
        assert gif.format == "GIF" and gif.n_frames > 1
    assert (out / "timeline.png").read_bytes().startswith(PNG_SIGNATURE)
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["summary.json", "trajectory.csv", "field.png", "gait.png", "timeline.png", "gait.gif"]
    )
