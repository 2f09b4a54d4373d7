"""The ink and gravity where designs are made (issue 11, items 1 and 4): --material and --gravity on
design, evaluate and run; `voxfab run --profile P` designing with P's ink; the gravity warning.

Checked against closed forms typed here by hand (q = 12 M B L^2 / (E t^2); the small-load cantilever:
tip y/L = q m / 3 for a uniform couple, -/+ q_g / 8 for its own weight down / up; the weight-to-load
ratio rho g L / (M B max|m|)), and "up" (solved mirrored) against scipy's solve_bvp run directly with
gravity along +Y (design/rod_reference.py, an independent solver)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import yaml

from design.designfile import (
    Beam,
    Design,
    DesignFileError,
    Field,
    Material,
    design_to_yaml,
    load_design,
    save_design,
)
from design.evaluate import predict
from design.inputs import (
    GRAVITY_WARN_RATIO,
    evaluate_with_inputs,
    gravity_load_ratio,
    solve_design,
    with_gravity,
)
from design.materialfile import load_material, material_sha256
from design.request import DesignOptions, DesignRequest, RequestError
from fab.cli import main

G = 9.80665
L_M = 0.050
PAPER_INK = "materials/paper-ink.yaml"


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def ink(tmp_path, name="ink60", m_kA_m=60.0, g_kPa=250.0, density=1800.0, layer=0.4, width=6.0):
    """A material file written by hand (the schema of docs/material-file.md)."""
    p = tmp_path / f"{name}.yaml"
    body = {"schema_version": 1, "name": name, "material": {
        "shear_modulus_kPa": g_kPa, "poisson": 0.495, "magnetization_kA_m": m_kA_m, "density_kg_m3": density}}
    if layer is not None:
        body["layer_height_mm"] = layer
    if width is not None:
        body["width_mm"] = width
    p.write_text(yaml.safe_dump(body))
    return p


def q_by_hand(m_A_m, field_T, g_Pa, thickness_m, nu=0.495):
    return 12 * m_A_m * field_T * L_M**2 / (2 * g_Pa * (1 + nu) * thickness_m**2)


# --- --material ---------------------------------------------------------------------------------------


def test_material_gives_the_design_its_values_beam_and_record(tmp_path):
    path = ink(tmp_path)
    rq = DesignRequest.resolve("quarter_circle", DesignOptions(material=str(path)))
    m = rq.material
    assert (m.shear_modulus_kPa, m.magnetization_kA_m, m.density_kg_m3, m.gravity) == (250.0, 60.0, 1800.0, False)
    assert (rq.beam.layer_height_mm, rq.beam.width_mm, rq.beam.layers) == (0.4, 6.0, 3)  # the file's beam
    assert rq.material_file.name == "ink60" and rq.material_file.sha256 == material_sha256(m)
    given = DesignRequest.resolve("quarter_circle", DesignOptions(material=str(path), layer_height_mm=0.35))
    assert (given.beam.layer_height_mm, given.beam.width_mm) == (0.35, 6.0)  # the command line wins
    # q of the design's beam with this ink, by hand: M 60 kA/m, G 250 kPa, 3 x 0.4 mm
    d = Design(rq.beam, (3,) * 10, rq.field, material=rq.material)
    assert predict(d, 21).problem.q_full == pytest.approx(q_by_hand(60e3, 0.040, 250e3, 1.2e-3), rel=1e-12)
    shipped = DesignRequest.resolve("quarter_circle", DesignOptions(material="paper-ink"))
    assert shipped.material == load_material("paper-ink").material and shipped.material_file.name == "paper-ink"


def test_without_material_nothing_changes():
    rq = DesignRequest.resolve("quarter_circle")
    assert rq.material == Material() and rq.material_file is None and rq.gravity == "off"
    d = Design(Beam(50.0, 5.0, 3), (1,) * 10, Field(40.0))
    text = design_to_yaml(d)  # no new keys: a file written today is byte for byte the one before
    assert "material_file" not in text and "gravity_direction" not in text


def test_design_file_records_material_and_gravity_and_reads_them_back(tmp_path):
    mf = load_material("paper-ink")
    rq = DesignRequest.resolve("quarter_circle", DesignOptions(material="paper-ink", gravity="up"))
    d = Design(rq.beam, (1,) * 10, rq.field, material=rq.material, material_file=rq.material_file,
               gravity_direction="up")  # fmt: skip
    p = tmp_path / "d.yaml"
    save_design(d, p)
    raw = yaml.safe_load(p.read_text())
    assert raw["material_file"] == {"name": "paper-ink", "sha256": mf.sha256} and raw["gravity_direction"] == "up"
    assert raw["material"]["gravity"] is True and load_design(p) == d
    raw["material"]["gravity"] = False  # a direction without gravity is refused, naming the key
    p.write_text(yaml.safe_dump(raw))
    with pytest.raises(DesignFileError, match="gravity_direction"):
        load_design(p)


# --- gravity: up is the mirror of down ----------------------------------------------------------------


def _small_load_design(q: float, q_g: float) -> Design:
    """A uniform fully magnetised 50 mm beam (m = 1) with q = q and q_g = q_g: field and density scaled
    from the paper's q = 12 M B L^2 / (E t^2) ~ 116.6 at 40 mT and q_g = 12 rho g L^3 / (E t^2)."""
    e, t = 2 * 300.5e3 * 1.495, 0.9e-3
    b_T = q * e * t**2 / (12 * 70.7e3 * L_M**2)
    rho = q_g * e * t**2 / (12 * G * L_M**3)
    return Design(Beam(50.0, 5.0, 3), (3,) * 10, Field(b_T * 1e3, 90.0), material=Material(density_kg_m3=rho))


def test_small_loads_match_the_linear_cantilever_each_way():
    q, q_g = 1e-3, 1e-3
    d = _small_load_design(q, q_g)
    tips = {}
    for g in ("off", "down", "up"):
        problem, sol = solve_design(with_gravity(d, g), 101, None, None, None)
        assert sol.converged[0]
        tips[g] = sol.y_m[0, -1] / L_M
        if g != "off":
            assert problem.q_gravity == pytest.approx(q_g if g == "down" else -q_g, rel=1e-9)
    # tip deflection / L: q/3 from the uniform couple (field up), -q_g/8 (down) or +q_g/8 (up) from the weight
    assert tips["off"] == pytest.approx(q / 3, rel=1e-3)
    assert tips["down"] == pytest.approx(q / 3 - q_g / 8, rel=1e-3)
    assert tips["up"] == pytest.approx(q / 3 + q_g / 8, rel=1e-3)


@pytest.mark.slow
def test_up_matches_solve_bvp_with_gravity_along_plus_y():
    from design.rod_reference import solve_bvp_design

    levels = (1, -1, 2, 3, 0)
    d = Design(Beam(50.0, 10.0, 3), levels, Field(30.0, 60.0), material=Material(density_kg_m3=1500.0, gravity=True),
               gravity_direction="up")  # fmt: skip
    problem, sol = solve_design(d, 101, None, None, None)
    assert problem.q_gravity < -25  # along +Y, large: the beam is lifted by its weight
    ref = solve_bvp_design(problem.q_full, problem.field_angle_rad, np.array(levels) / 3, q_gravity=problem.q_gravity)
    assert sol.converged[0] and ref.converged
    th, x, y = ref.at(np.linspace(0, 1, 101))
    assert np.max(np.abs(sol.theta_rad[0] - th)) < 2e-3
    assert abs(sol.x_m[0, -1] / L_M - x[-1]) < 1e-3 and abs(sol.y_m[0, -1] / L_M - y[-1]) < 1e-3
    down = solve_design(with_gravity(d, "down"), 101, None, None, None)[1]
    assert abs(down.y_m[0, -1] - sol.y_m[0, -1]) / L_M > 0.1  # the direction matters


# --- the warning: weight against magnetic load --------------------------------------------------------


@pytest.mark.parametrize("field_mT", [150.0, 160.0, 175.0, 190.0])
def test_gravity_warning_at_both_sides_of_ten_percent(tmp_path, field_mT):
    d = Design(Beam(50.0, 10.0, 3), (3, 3, 3, 3, 3), Field(field_mT, 90.0), target={"name": "quarter_circle"})
    by_hand = 2400.0 * G * L_M / (70.7e3 * field_mT * 1e-3 * 1.0)  # rho g L / (M B max|m|): 10 % at 166.4 mT
    ev = evaluate_with_inputs(d, tmp_path / "d.yaml", nodes=41)
    assert gravity_load_ratio(d, ev.shape.problem) == pytest.approx(by_hand, rel=1e-12)
    warned = [w for w in ev.report["warnings"] if "gravity is off" in w]
    assert bool(warned) == (by_hand > GRAVITY_WARN_RATIO)
    on = evaluate_with_inputs(d, tmp_path / "d.yaml", nodes=41, gravity="down")
    assert not [w for w in on.report["warnings"] if "gravity is off" in w]  # on: nothing to warn about


def test_ratio_counts_the_largest_level_only():
    d = Design(Beam(50.0, 10.0, 3), (1, -1, 0, 1, 1), Field(40.0, 90.0))
    ratio = gravity_load_ratio(d, predict(d, 21).problem)
    assert ratio == pytest.approx(2400.0 * G * L_M / (70.7e3 * 0.040 / 3), rel=1e-12)  # max|m| = 1/3: 125 %
    zero = dataclasses.replace(d, levels=(0,) * 5)
    assert gravity_load_ratio(zero, predict(zero, 21).problem) is None  # no magnetic load: nothing to compare


@pytest.mark.slow
def test_the_issues_figure_quarter_circle_with_and_without_gravity(tmp_path, capsys):
    # the quarter circle's optimum without gravity (voxfab design quarter_circle, seed 0: 0.47 %)
    d = Design(Beam(50.0, 5.0, 3), (-1, 0, 1, -1, 1, -1, 0, 1, 1, 1), Field(40.0, 90.0), target={"name": "quarter_circle"})
    p = tmp_path / "qc.yaml"
    save_design(d, p)
    fit = {}
    for g in ("off", "down"):
        code, out, err = run(capsys, "evaluate", str(p), "--gravity", g, "--json")
        assert code == 0, err
        fit[g] = json.loads(out)["fitness"]
        assert ("gravity is off" in err) == (g == "off") and len(err.strip().splitlines()) == (g == "off")
    assert fit["off"] < 0.005 and fit["down"] > 0.5  # measured: 0.47 % -> 62.7 % (the issue: 63 %)


@pytest.mark.slow
def test_designing_with_gravity_undoes_most_of_it(tmp_path, capsys):
    fast = ("--voxel-length-mm", "10", "--layers", "2", "--method", "exhaustive", "--nodes", "41")
    res = {}
    for g in ("off", "down", "up"):
        out = tmp_path / f"{g}.yaml"
        code, stdout, err = run(capsys, "design", "quarter_circle", *fast, "--gravity", g, "-o", str(out), "--json")
        assert code == 0, err
        res[g] = json.loads(stdout)
        assert res[g]["gravity"] == g and load_design(out).material.gravity == (g != "off")
        # the search's fitness is what evaluate finds for the file it wrote (up: solved mirrored both times)
        code, ev, err = run(capsys, "evaluate", str(out), "--nodes", "41", "--json")
        assert json.loads(ev)["fitness"] == pytest.approx(res[g]["fitness"], rel=1e-9)
    off_under_gravity = evaluate_with_inputs(load_design(tmp_path / "off.yaml"), tmp_path / "off.yaml", nodes=41,
                                             gravity="down").report["fitness"]  # fmt: skip
    assert res["down"]["fitness"] < off_under_gravity / 3  # designed for its weight: far better under it
    assert load_design(tmp_path / "up.yaml").gravity_direction == "up"


# --- evaluate with another ink ------------------------------------------------------------------------


def test_evaluate_with_another_material_repredicts(tmp_path, capsys):
    p = tmp_path / "d.yaml"
    save_design(Design(Beam(50.0, 10.0, 3), (1, -1, 2, 0, 3), Field(40.0, 90.0)), p)
    path = ink(tmp_path, layer=0.3, width=4.8)
    code, out, err = run(capsys, "evaluate", str(p), "--nodes", "41", "--json")
    base = json.loads(out)
    code, out, err = run(capsys, "evaluate", str(p), "--nodes", "41", "--material", str(path), "--json")
    assert code == 0, err
    ev = json.loads(out)
    assert ev["q"] / base["q"] == pytest.approx((60.0 / 70.7) * (300.5 / 250.0), rel=1e-12)  # q ~ M / G
    assert ev["material_file"]["name"] == "ink60" and ev["design_material_file"] is None
    assert "re-predicted with material ink60" in ev["repredicted"]
    code, out, err = run(capsys, "evaluate", str(p), "--nodes", "41", "--material", str(ink(tmp_path, name="thick")))
    assert code == 0 and "re-predicted with material thick" in out
    assert "prints at 0.4 mm layers" in err  # the design's beam is kept, and the report says so


# --- refusals: one line, exit 2, nothing written ------------------------------------------------------


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--material", "no-such-ink"], "not a shipped material"),
        (["--material", "missing.yaml"], "no such file"),
        (["--material", "BAD"], "unknown"),
        (["--gravity", "sideways"], "--gravity: must be one of off, down, up"),
        (["--gravity", "down", "--co-design-field"], "not with --co-design-field"),
        (["--gravity", "up", "--state", "field=40mT,angle=90deg,goal=target"], "--gravity up: not with --state"),
    ],
)
def test_design_refusals(tmp_path, capsys, argv, words):
    bad = tmp_path / "bad.yaml"
    bad.write_text("schema_version: 1\nname: bad\nmaterial: {shear_modulus_kPa: 300}\ncolour: red\n")
    argv = [str(bad) if a == "BAD" else str(tmp_path / a) if a == "missing.yaml" else a for a in argv]
    out = tmp_path / "out" / "d.yaml"
    code, _, err = run(capsys, "design", "quarter_circle", *argv, "-o", str(out))
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and words in lines[0] and "Traceback" not in err, err
    assert not out.exists()


def test_gravity_on_the_inchworm_is_refused(tmp_path, capsys):
    code, _, err = run(capsys, "design", "inchworm_half", "--gravity", "down", "-o", str(tmp_path / "d.yaml"))
    assert code == 2 and "--support" in err and len(err.strip().splitlines()) == 1
    with pytest.raises(RequestError, match="inchworm"):
        DesignRequest.resolve("inchworm_half", DesignOptions(gravity="off"))
    assert list(tmp_path.iterdir()) == []


def _profile(tmp_path, name="p04", layer=0.4, **ink_keys):
    prof = yaml.safe_load(open("printer_profiles/simulated.yaml"))
    prof["name"] = name
    prof["process"]["layer_height_mm"] = layer
    mag = prof["inks"]["magnetic"]
    for k, v in ink_keys.items():
        if v is None:
            mag.pop(k, None)
        else:
            mag[k] = v
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(prof))
    return path


def test_profile_ink_material_is_checked_on_load(tmp_path, capsys):
    from fab.errors import BadInput
    from fab.profiles import ink_material, load_profile

    ink(tmp_path)  # ink60.yaml beside the profile
    good = load_profile(str(_profile(tmp_path, material="ink60.yaml", m_density_kA_m=None)))
    where, mf = ink_material(good, "magnetic", tmp_path / "p04.yaml")
    assert where == tmp_path / "ink60.yaml" and mf.material.magnetization_kA_m == 60.0
    assert ink_material(load_profile("simulated"), "magnetic", tmp_path / "x.yaml") is None
    for keys, words in [
        ({"material": "gone.yaml"}, "inks.magnetic.material"),
        ({"material": "ink60.yaml", "m_density_kA_m": 70.7}, "m_density_kA_m 70.7 differs from material ink60's"),
    ]:
        with pytest.raises(BadInput, match=words):
            load_profile(str(_profile(tmp_path, name="bad", **keys)))
    prof = yaml.safe_load(_profile(tmp_path, name="bad").read_text())
    prof["inks"]["inactive"]["material"] = "paper-ink"
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(prof))
    with pytest.raises(BadInput, match="inks.inactive: material"):
        load_profile(str(tmp_path / "bad.yaml"))


def test_run_refuses_a_material_that_is_not_the_profiles_ink(tmp_path, capsys):
    ink(tmp_path)
    for profile, material, words in [
        (_profile(tmp_path, name="m60", material="ink60.yaml", m_density_kA_m=None), "paper-ink", "is material ink60"),
        (_profile(tmp_path, name="plain"), str(tmp_path / "ink60.yaml"), "m_density_kA_m) is 70.7"),
    ]:
        out = tmp_path / "job"
        code, stdout, err = run(capsys, "run", "quarter_circle", "--profile", str(profile), "--material", material,
                                "--out", str(out))  # fmt: skip
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and words in lines[0], err
        assert not out.exists() and "1/5" not in stdout  # refused before any work


# --- voxfab run --profile P: P's layer height, width and ink ------------------------------------------


@pytest.mark.slow
def test_run_designs_for_the_profiles_layers_and_ink_and_prints(tmp_path, capsys):
    ink(tmp_path, layer=0.3, width=4.8)  # the profile's process wins over the ink file's beam in a run
    profile = _profile(tmp_path, material="ink60.yaml", m_density_kA_m=None)
    out = tmp_path / "job"
    code, stdout, err = run(
        capsys, "run", "quarter_circle", "--profile", str(profile), "--out", str(out), "--voxel-length-mm", "10",
        "--method", "ea", "--generations", "2", "--population", "6", "--json",
    )  # fmt: skip
    assert code == 0, err
    res = json.loads(stdout)
    d = load_design(out / "design.yaml")
    assert d.beam.layer_height_mm == 0.4 and d.beam.thickness_mm == pytest.approx(1.2) and res["width_mm"] == 4.8
    assert d.material_file.name == "ink60" and d.material.magnetization_kA_m == 60.0 == res["magnetization_kA_m"]
    assert predict(d, 21).problem.q_full == pytest.approx(q_by_hand(60e3, 0.040, 250e3, 1.2e-3), rel=1e-12)
    assert res["print"]["status"] == "done" and res["print"]["matches_design"] is True
    assert res["print"]["decoded"] == [list(d.levels)]


def test_run_takes_the_ink_m_density_without_a_material(tmp_path):
    from fab.job.mainjob import profile_ink
    from fab.profiles import load_profile

    path = _profile(tmp_path, m_density_kA_m=65.0)
    opts = profile_ink(load_profile(str(path)), path, {"layer_height_mm": 0.4})
    assert opts == {"layer_height_mm": 0.4, "magnetization_kA_m": 65.0}
    rq = DesignRequest.resolve("quarter_circle", DesignOptions.of(**opts))
    assert rq.material == Material(magnetization_kA_m=65.0) and rq.material_file is None
    sim = load_profile("simulated")  # the shipped profiles' 70.7 is the default: today's design, unchanged
    assert DesignRequest.resolve("quarter_circle", DesignOptions.of(**profile_ink(sim, path, {}))).material == Material()
    assert math.isclose(load_material("paper-ink").material.magnetization_kA_m, 70.7)
