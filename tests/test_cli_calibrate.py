"""`voxfab calibrate` at the command line: a good fit writes a loadable material file and a PNG; each
bad input is one line and exit 2 with nothing written; a fit that runs out of evaluations is exit 1
with what it reached and no material file."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from design.calibrate_synth import synthetic_samples, with_values
from design.materialfile import load_material
from design.plots import PNG_SIGNATURE
from fab.cli import main

DESIGN = {
    "beam": {"length_mm": 50.0, "voxel_length_mm": 5.0, "layers": 3, "layer_height_mm": 0.3},
    "levels": [-1, 0, 1, -1, 1, -1, 0, 1, 1, 1],
    "field": {"magnitude_mT": 40.0, "angle_deg": 90.0},
}
ROOT = Path(__file__).resolve().parent.parent
TRUE = with_values(load_material("paper-ink"), "true", magnetization_kA_m=62.0)


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> tuple[Path, dict]:
    """A measurements file: the design at three fields and a uniform strip, no gravity (synthetic)."""
    d = tmp_path_factory.mktemp("cal")
    (d / "beam.yaml").write_text(yaml.safe_dump(DESIGN))
    specs = [{"design": "beam.yaml", "field_mT": b, "name": f"beam {b:g} mT"} for b in (10.0, 20.0, 40.0)]
    specs.append({"beam": {"length_mm": 20.0, "voxel_length_mm": 5.0, "layers": 2, "level": 2}, "field_mT": 15.0})
    doc = {"material": "paper-ink", "samples": synthetic_samples(specs, TRUE, base=d, seed=4)}
    (d / "m.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    return d, doc


def _run(folder: Path, argv: list[str], capsys, monkeypatch) -> tuple[int, str, str, set[str]]:
    monkeypatch.chdir(folder)
    before = set(p.name for p in folder.iterdir())
    capsys.readouterr()
    code = main(argv)
    out, err = capsys.readouterr()
    new = set(p.name for p in folder.iterdir()) - before
    for name in new:
        (folder / name).unlink()
    return code, out, err, new


@pytest.mark.slow
def test_a_good_fit_writes_a_loadable_material_file_and_the_plot(good, capsys, monkeypatch):
    folder, _ = good
    argv = ["calibrate", "m.yaml", "--fit", "magnetization", "-o", "ink.yaml", "--plot", "fit.png", "--json"]
    monkeypatch.chdir(folder)
    capsys.readouterr()
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == 0, err
    doc = json.loads(out)
    (row,) = doc["parameters"]
    assert row["identified"] and abs(row["value"] / 62.0 - 1) < 0.02
    assert abs(row["value"] - 62.0) <= 3 * row["std_error"]
    assert doc["data"] == 4 * 14 and doc["dof"] == 4 * 14 - 1
    mf = load_material(folder / "ink.yaml")
    assert mf.name == "ink"
    fv = mf.calibration.fitted["magnetization_kA_m"]
    assert mf.material.magnetization_kA_m == fv.value and fv.identified and fv.std_error > 0
    # the plateau M and the whole M-against-length curve scale together
    assert mf.material.m_calibration[0][1] / 40.8 == pytest.approx(fv.value / 70.7, rel=1e-5)
    assert mf.calibration.samples == 4 and len(mf.calibration.residuals_mm) == 56
    assert mf.calibration.measurements == "m.yaml"
    assert (folder / "fit.png").read_bytes().startswith(PNG_SIGNATURE)
    for name in ("ink.yaml", "fit.png"):
        (folder / name).unlink()
    assert main(["calibrate", "m.yaml", "--fit", "magnetization", "-o", "ink.yaml"]) == 0  # the table
    assert "wrote material file ink.yaml" in capsys.readouterr().out
    (folder / "ink.yaml").unlink()


def _bad(doc: dict, path: str, value) -> dict:
    """A deep copy of ``doc`` with the dotted key set (None: deleted)."""
    out = copy.deepcopy(doc)
    *head, last = path.split(".")
    node = out
    for k in head:
        node = node[int(k)] if isinstance(node, list) else node[k]
    if value is None:
        del node[int(last) if isinstance(node, list) else last]
    else:
        node[int(last) if isinstance(node, list) else last] = value
    return out


BAD = [
    ("samples.0.design", "nosuch.yaml", [], "nosuch.yaml: no such file"),
    ("samples.1.field_mT", None, [], "samples[1].field_mT: missing key"),
    ("samples.1.field_mT", "forty", [], "samples[1].field_mT: expected a number"),
    ("samples.2.field_mT", -5.0, [], "field_mT must be in 0.."),
    ("samples.0.sigma_mm", -0.1, [], "sigma_mm must be positive"),
    ("samples.3.beam.length_mm", -20.0, [], "length_mm must be a positive number"),
    ("samples.0.points_mm.0", [1.0, "x"], [], "samples[0].points_mm[0][1]: expected a number"),
    ("samples.0.tip_mm", [1.0, 2.0, 3.0, 4.0], [], "tip_mm: expected [x, y] or [x, y, sigma]"),
    ("samples.0.gravity_angle_deg", 0.0, [], "gravity_angle_deg must be -90"),
    ("samples.0.colour", "red", [], "samples[0].colour: unknown key"),
    ("material", "no-such-ink", [], "material: material 'no-such-ink'"),
    ("samples.0.points_mm.0", [900.0, 0.0], [], "further than twice the beam's length"),
    (None, None, ["--fit", "magnetization,stiffness"], "unknown parameter 'stiffness'"),
    (None, None, ["--fit", "shear_modulus,youngs_modulus"], "shear_modulus_kPa twice"),
    (None, None, ["-o", "ink.txt"], "a material file is YAML"),
    (None, None, ["--fit", "density"], "none of density changes a predicted shape"),
    (None, None, ["-o", "bad.yaml"], "is an input of this fit"),
    (None, None, ["-o", "beam.yaml"], "is an input of this fit"),
    (None, None, ["--plot", "fit.jpg"], "must be a .png path"),
]


@pytest.mark.parametrize("key, value, extra, text", BAD, ids=[b[3][:30] for b in BAD])
def test_bad_input_is_one_line_and_exit_2(good, capsys, monkeypatch, key, value, extra, text):
    folder, doc = good
    bad = doc if key is None else _bad(doc, key, value)
    (folder / "bad.yaml").write_text(yaml.safe_dump(bad, sort_keys=False))
    argv = ["calibrate", "bad.yaml", "--fit", "magnetization", "-o", "ink.yaml", *extra]
    code, out, err, new = _run(folder, argv, capsys, monkeypatch)
    (folder / "bad.yaml").unlink()
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("voxfab: error: "), err
    assert text in lines[0], lines[0]
    assert "Traceback" not in out + err
    assert not new


def test_a_material_path_is_relative_to_the_measurements_file(good, tmp_path, capsys):
    _, doc = good
    (tmp_path / "m" / "inks").mkdir(parents=True)
    (tmp_path / "m" / "inks" / "mine.yaml").write_text((ROOT / "materials" / "paper-ink.yaml").read_text())
    strip = {"material": "inks/mine.yaml", "samples": doc["samples"][3:]}  # the uniform strip
    (tmp_path / "m" / "rel.yaml").write_text(yaml.safe_dump(strip))
    # run from the repository root: the path is found next to the measurements file, not in the cwd
    code = main(["calibrate", str(tmp_path / "m" / "rel.yaml"), "--fit", "magnetization", "-o", str(tmp_path / "i.yaml")])
    assert code == 0, capsys.readouterr().err
    assert load_material(tmp_path / "i.yaml").calibration.samples == 1


def test_fewer_data_than_parameters_is_exit_2(good, capsys, monkeypatch):
    folder, doc = good
    one = {"material": "paper-ink", "samples": [dict(doc["samples"][0], points_mm=None)]}
    (folder / "few.yaml").write_text(yaml.safe_dump(one))
    code, _, err, new = _run(folder, ["calibrate", "few.yaml", "--fit", "magnetization,shear_modulus", "-o", "i.yaml"],
                             capsys, monkeypatch)  # fmt: skip
    (folder / "few.yaml").unlink()
    assert code == 2 and not new
    assert "2 measured values for 2 parameters" in err and len(err.strip().splitlines()) == 1


def test_a_fit_that_does_not_converge_is_exit_1_with_what_it_reached(good, capsys, monkeypatch):
    folder, _ = good
    code, out, err, new = _run(
        folder, ["calibrate", "m.yaml", "--fit", "magnetization", "-o", "ink.yaml", "--max-evaluations", "1"],
        capsys, monkeypatch,
    )  # fmt: skip
    assert code == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "did not converge" in lines[0] and "it reached magnetization_kA_m = " in lines[0]
    assert "no material file written" in lines[0]
    assert not new  # no partial material file


@pytest.mark.slow
def test_no_traceback_reaches_the_terminal(tmp_path):
    (tmp_path / "m.yaml").write_text("material: paper-ink\nsamples: [{field_mT: 10, beam: 3}]\n")
    p = subprocess.run([sys.executable, "-m", "fab.cli", "calibrate", "m.yaml", "--fit", "magnetization", "-o",
                        "ink.yaml"], cwd=tmp_path, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert p.returncode == 2
    assert p.stderr.startswith("voxfab: error: m.yaml: samples[0].beam: expected a mapping"), p.stderr
    assert "Traceback" not in p.stderr and not (tmp_path / "ink.yaml").exists()


@pytest.mark.slow
def test_help_has_an_example(capsys):
    assert main(["calibrate", "--help"]) == 0
    out = capsys.readouterr().out
    assert "Example: voxfab calibrate" in out and "--fit" in out
