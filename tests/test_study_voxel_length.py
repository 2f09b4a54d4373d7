"""`voxfab study voxel-length` (Fig. 4f): each length designed anew and timed merged and one voxel at
a time; fitness checked by evaluating the written design files, the time by `voxfab estimate` of
them; bad input exits 2 with one line before any work; the renamed resampling option points here."""

from __future__ import annotations

import csv
import json

import pytest

from design.designfile import load_design
from design.evaluate import evaluate
from fab.cli import main
from fab.report import PNG_MAGIC

SMALL = ["--layers", "1", "--method", "ea", "--generations", "2", "--population", "8", "-p", "simulated"]


def _err(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


@pytest.mark.parametrize(
    "args, text",
    [
        (["--lengths", "3"], "--lengths: 3 mm does not divide the beam length 50 mm"),
        (["--lengths", "1,x"], "--lengths: 'x' is not a number"),
        (["--lengths", "-5"], "--lengths: -5.0 must be a positive"),
        (["--lengths", "0.01"], "at most 500"),
        (["--policy", "bogus"], "--policy"),
        (["--layers", "0"], "--layers"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, args, text):
    out = tmp_path / "o"
    assert main(["study", "voxel-length", "quarter_circle", *SMALL, "--out", str(out), *args]) == 2
    assert text in _err(capsys)
    assert not out.exists()


def test_out_that_is_a_file_is_refused_before_any_work(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["study", "voxel-length", "quarter_circle", *SMALL, "--out", str(f)]) == 2
    assert "not a folder" in _err(capsys)


def test_the_old_sweep_option_says_where_it_went(tmp_path, capsys):
    assert (
        main(["estimate", str(tmp_path / "x.yaml"), "-p", "simulated", "--sweep-voxel-length", "1,10"]) == 2
    )
    err = _err(capsys)
    assert "--resample-voxel-length" in err and "voxfab study voxel-length" in err


@pytest.mark.slow
def test_study_writes_fig4f_and_each_point_checks_out(tmp_path, capsys):
    out = tmp_path / "study"
    assert (
        main(
            [
                "study",
                "voxel-length",
                "quarter_circle",
                *SMALL,
                "--lengths",
                "5,10",
                "--out",
                str(out),
                "--json",
            ]
        )
        == 0
    )
    doc = json.loads(capsys.readouterr().out)
    pts = {p["voxel_length_mm"]: p for p in doc["points"]}
    assert list(pts) == [10.0, 5.0] and [pts[v]["voxels"] for v in pts] == [5, 10]
    assert pts[5.0]["fitness"] <= pts[10.0]["fitness"] + 1e-9  # nesting: 10 mm copied into 5 mm
    assert pts[5.0]["seed_fitness"]["10"] == pytest.approx(pts[10.0]["fitness"], rel=1e-7)
    for v, p in pts.items():
        path = out / f"quarter_circle-{v:g}mm.yaml"
        d = load_design(path)
        assert list(d.levels) == p["levels"]
        ev = evaluate(d, path).report  # the written design, predicted anew
        assert ev["fitness"] == pytest.approx(p["fitness"], rel=1e-6)
        assert p["naive_print_time_s"] >= p["print_time_s"] and p["naive_filaments"] >= p["filaments"]
        assert sum(p["breakdown_s"].values()) == pytest.approx(p["print_time_s"], rel=1e-9)
        assert main(["estimate", str(path), "-p", "simulated", "--json"]) == 0
        est = json.loads(capsys.readouterr().out)["estimate"]
        assert est["total_s"] == pytest.approx(p["print_time_s"], rel=1e-9)
    r = doc["ratios"]
    assert r["time_ratio"] == pytest.approx(pts[5.0]["print_time_s"] / pts[10.0]["print_time_s"])
    assert (out / "voxel_length.png").read_bytes().startswith(PNG_MAGIC)
    html = (out / "report.html").read_text()
    assert "data:image/png;base64," in html and "Print-time breakdown" in html
    rows = list(csv.reader((out / "voxel_length.csv").open()))
    assert len(rows) == 3 and rows[1][0] == "10"
    assert json.loads((out / "voxel_length.json").read_text())["ratios"] == r
    assert sorted(p.name for p in out.iterdir() if ".tmp" in p.name) == []
