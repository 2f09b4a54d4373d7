"""`voxfab study voxel-length` and `voxfab study pareto` with --material, --gravity and --robust, as
`voxfab design` takes them: the written design files record the material and gravity and their
fitness is what `voxfab evaluate` (another code path: one rod solve, mirrored for gravity up) gives;
with --robust the nesting holds on the robust objective, recomputed by design.sensitivity; bad values
are design's one-line refusals, exit 2, before any work."""

from __future__ import annotations

import json

import pytest

from design.designfile import load_design
from design.evaluate import evaluate
from fab.cli import main

SMALL = ["--layers", "1", "-p", "simulated"]


def _ink(tmp_path):
    from design.materialfile import resolve_material_path

    text = resolve_material_path("paper-ink").read_text().replace("name: paper-ink", "name: soft-ink")
    p = tmp_path / "soft.yaml"
    p.write_text(text.replace("shear_modulus_kPa: 300.5", "shear_modulus_kPa: 200.0", 1))
    return p


@pytest.mark.parametrize(
    "cmd, args, text",
    [
        ("voxel-length", ["--gravity", "sideways"], "--gravity: must be one of off, down, up, got 'sideways'"),
        ("voxel-length", ["--material", "nope"], "--material: material 'nope': no such file"),
        ("voxel-length", ["--robust", "colour=10%"], "--robust: unknown parameter 'colour'"),
        ("voxel-length", ["--robust-samples", "4"], "--robust-samples: only with --robust"),
        ("pareto", ["--robust", "layer_height=10%", "--gravity", "down"], "--robust: not with gravity on"),
        ("pareto", ["--material", "nope"], "--material: material 'nope'"),
    ],
)
def test_bad_inputs_are_design_s_one_line_refusals(tmp_path, capsys, cmd, args, text):
    out = tmp_path / "o"
    lengths = ["--lengths", "10,25"] if cmd == "voxel-length" else ["--voxel-length-mm", "10"]
    assert main(["study", cmd, "quarter_circle", *SMALL, *lengths, "--out", str(out), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and text in err and "Traceback" not in err, err
    assert not out.exists()


@pytest.mark.slow
def test_voxel_length_with_a_material_and_gravity_up_writes_designs_evaluate_agrees_with(tmp_path, capsys):
    ink, out = _ink(tmp_path), tmp_path / "vl"
    args = ["study", "voxel-length", "quarter_circle", "--lengths", "10,25", *SMALL, "--material", str(ink),
            "--gravity", "up", "--out", str(out), "--json"]  # fmt: skip
    assert main(args) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["gravity"] == "up" and doc["material"]["name"] == "soft-ink"
    fits = []
    for p in doc["points"]:
        path = out / f"quarter_circle-{p['voxel_length_mm']:g}mm.yaml"
        d = load_design(path)
        assert d.material_file.name == "soft-ink" and d.gravity_direction == "up" and d.material.gravity
        ev = evaluate(d, path)  # one solve, mirrored for gravity up (design.inputs.solve_design)
        assert ev.report["fitness"] == pytest.approx(p["fitness"], rel=1e-9, abs=1e-12)
        fits.append(p["fitness"])
    # the options took effect: the same length designed without them scores otherwise
    from design.request import DesignOptions, DesignRequest, design

    plain = design(DesignRequest.resolve("quarter_circle", DesignOptions(voxel_length_mm=10, layers=1)))
    assert abs(plain.design.fitness - doc["points"][1]["fitness"]) > 1e-3


@pytest.mark.slow
def test_voxel_length_robust_nests_on_the_robust_objective(tmp_path, capsys):
    from design.request import DesignOptions, DesignRequest
    from design.sensitivity import design_sensitivity

    out = tmp_path / "vr"
    args = ["study", "voxel-length", "quarter_circle", "--lengths", "5,10", *SMALL, "--method", "ea",
            "--generations", "2", "--population", "8", "--robust", "layer_height=10%", "--robust-samples", "8",
            "--out", str(out), "--json"]  # fmt: skip
    assert main(args) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["robust"] == {"tolerances": "layer_height=10%", "objective": "worst", "samples": 8}
    coarse, fine = doc["points"]
    assert fine["robust_fitness"] <= coarse["robust_fitness"]  # 5 mm is seeded from 10 mm
    for p in doc["points"]:
        d = load_design(out / f"quarter_circle-{p['voxel_length_mm']:g}mm.yaml")
        rq = DesignRequest.resolve("quarter_circle", DesignOptions(
            voxel_length_mm=p["voxel_length_mm"], layers=1, robust="layer_height=10%", robust_samples=8,
        ))  # fmt: skip
        rec = design_sensitivity(rq, d).record  # the worst over the same 8 samples, recomputed
        assert rec.worst == pytest.approx(p["robust_fitness"], rel=1e-7)
        assert rec.nominal == pytest.approx(p["fitness"], rel=1e-7) == pytest.approx(d.fitness, rel=1e-7)
    csv_head = (out / "voxel_length.csv").read_text().splitlines()[0]
    assert csv_head.endswith("robust worst (% RMS/L)")


@pytest.mark.slow
def test_pareto_with_a_material_and_gravity_down_is_for_that_beam(tmp_path, capsys):
    ink, out = _ink(tmp_path), tmp_path / "pg"
    args = ["study", "pareto", "quarter_circle", *SMALL, "--voxel-length-mm", "10", "--generations", "2",
            "--population", "6", "--material", str(ink), "--gravity", "down", "--max-print-time", "1e6",
            "--out", str(out), "--json"]  # fmt: skip
    assert main(args) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["gravity"] == "down" and doc["material"]["name"] == "soft-ink"
    path = out / "quarter_circle-10mm-pareto.yaml"
    d = load_design(path)
    assert d.material_file.name == "soft-ink" and d.material.gravity and d.material.shear_modulus_kPa == 200.0
    assert evaluate(d, path).report["fitness"] == pytest.approx(doc["picked"]["fitness"], rel=1e-9)
    assert main(["design", "quarter_circle", "--layers", "1", "--voxel-length-mm", "10", "--material", str(ink),
                 "--gravity", "down", "-o", str(tmp_path / "d.yaml"), "--json"]) == 0  # fmt: skip
    single = json.loads(capsys.readouterr().out)
    assert doc["single"]["levels"] == single["levels"] and doc["single"]["fitness"] == single["fitness"]
