"""voxfab calibrate's library: the residual geometry, the batched prediction against the rod model
solved one beam at a time, the identifiability test, and fits of synthetic measurements made with a
known "true" ink (two designs x three fields, 0.1 mm noise, seeded) that must recover it."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from design.calibrate import PARAMETERS, Params, calibrate, identify, point_to_curve, predict
from design.calibrate_io import load_measurements
from design.calibrate_synth import synthetic_samples, with_values
from design.materialfile import load_material
from design.rod import RodProblem, solve

# the levels of the shipped quarter-circle (5 mm voxels) and parabola designs (50 mm, 3 layers)
DESIGNS = {
    "qc.yaml": [-1, 0, 1, -1, 1, -1, 0, 1, 1, 1],
    "parabola.yaml": [3, -2, 2, -1, 1, 1, -2, 2, 1, -1],
}
FIELDS_MT = (10.0, 20.0, 40.0)
PAPER = load_material("paper-ink")


def write_designs(folder) -> None:
    for name, levels in DESIGNS.items():
        doc = {
            "beam": {"length_mm": 50.0, "voxel_length_mm": 5.0, "layers": 3, "layer_height_mm": 0.3},
            "levels": levels,
            "field": {"magnitude_mT": 40.0, "angle_deg": 90.0},
            "name": name.removesuffix(".yaml"),
        }
        (folder / name).write_text(yaml.safe_dump(doc))


def specs(gravity: bool) -> list[dict]:
    extra = {"gravity_angle_deg": -90.0} if gravity else {}
    return [{"design": d, "field_mT": b, "field_angle_deg": 90.0, **extra} for d in DESIGNS for b in FIELDS_MT]


def measurements(folder, true, *, gravity: bool, seed: int, layer_height_mm: float | None = None):
    write_designs(folder)
    samples = synthetic_samples(specs(gravity), true, base=folder, layer_height_mm=layer_height_mm, seed=seed)
    path = folder / f"m{seed}.yaml"
    path.write_text(yaml.safe_dump({"material": "paper-ink", "samples": samples}, sort_keys=False))
    return load_measurements(path)


# --------------------------------------------------------------------------- geometry and batching


def test_point_to_curve_hand_cases():
    line = np.array([[0.0, 0.0], [5.0, 0.0], [10.0, 0.0]])
    got = point_to_curve(np.array([[2.0, 1.0], [7.0, -0.5], [13.0, 4.0], [-3.0, -4.0]]), line)
    assert got == pytest.approx([1.0, -0.5, 5.0, -5.0])  # left +, right -, past the tip, behind the root
    corner = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])  # a point inside the corner: nearer leg wins
    assert point_to_curve(np.array([[8.0, 3.0]]), corner) == pytest.approx([2.0])


def test_point_to_curve_against_a_dense_sampling():
    rng = np.random.default_rng(3)
    t = np.linspace(0, 1.5, 40)
    curve = np.column_stack([20 * np.sin(t), 20 * (1 - np.cos(t))])
    pts = rng.uniform(-5, 25, (50, 2))
    dense = np.concatenate([np.linspace(a, b, 400, endpoint=False) for a, b in zip(curve[:-1], curve[1:])] + [curve[-1:]])
    brute = np.min(np.hypot(*(pts[:, None, :] - dense[None]).transpose(2, 0, 1)), axis=1)
    assert np.abs(point_to_curve(pts, curve)) == pytest.approx(brute, abs=2e-3)


def test_batched_prediction_equals_one_solve_per_beam(tmp_path):
    """predict() carries each beam's load in its scaled magnetization and solves groups at once; the
    rod model solved beam by beam with its own RodProblem must give the same shapes."""
    lm = measurements(tmp_path, PAPER, gravity=True, seed=0)
    par = Params(PAPER.material, None)
    xy, conv = predict(lm.samples, [par])
    assert conv.all()
    e = PAPER.material.youngs_modulus_Pa()
    for i, s in enumerate(lm.samples):
        pr = RodProblem(0.05, 4.8e-3, 0.9e-3, e, 70.7e3, s.sample.field_mT * 1e-3, math.pi / 2,
                        gravity_m_s2=9.80665, density_kg_m3=2400.0)  # fmt: skip
        one = solve(pr, s.beam.fractions)
        assert np.max(np.abs(xy[i, 0, :, 0] - one.x_m[0] * 1e3)) < 1e-6
        assert np.max(np.abs(xy[i, 0, :, 1] - one.y_m[0] * 1e3)) < 1e-6


def test_gravity_up_is_the_mirror_image_of_gravity_down(tmp_path):
    write_designs(tmp_path)
    down = synthetic_samples([{"design": "qc.yaml", "field_mT": 20.0, "field_angle_deg": 90.0,
                               "gravity_angle_deg": -90.0}], PAPER, base=tmp_path, noise_mm=0.0)  # fmt: skip
    up = synthetic_samples([{"design": "qc.yaml", "field_mT": 20.0, "field_angle_deg": -90.0,
                             "gravity_angle_deg": 90.0}], PAPER, base=tmp_path, noise_mm=0.0)  # fmt: skip
    assert np.array(up[0]["points_mm"]) == pytest.approx(np.array(down[0]["points_mm"]) * [1, -1], abs=2e-4)


def test_identify_finds_exact_dependences():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 30))
    jac = np.column_stack([a, -a, b, 2 * a - b, np.zeros(30)])
    fit = [PARAMETERS[n] for n in ("magnetization", "shear_modulus", "density", "layer_height", "youngs_modulus")]
    kept, dropped = identify(jac, fit)
    assert kept == [0, 2]
    assert dropped[1] == pytest.approx([-1.0])
    assert dropped[3] == pytest.approx([2.0, -1.0])
    assert dropped[4] is None


# --------------------------------------------------------------------------- fits of synthetic data

TRUE = with_values(PAPER, "true-ink", magnetization_kA_m=62.0, layer_height_mm=0.33)


@pytest.mark.slow
def test_fit_recovers_m_and_layer_height_under_gravity(tmp_path):
    """Two designs x three fields under gravity (known density), 0.1 mm noise, four seeds: M and the
    layer height within 2 % of the truth, |fit - truth| <= 3 sigma each time, and the standard errors
    about right (the z-scores' rms below 2)."""
    z = []
    for seed in range(4):
        lm = measurements(tmp_path, TRUE, gravity=True, seed=seed, layer_height_mm=0.33)
        r = calibrate(lm, "magnetization,layer_height")
        assert r.converged, r.message
        assert r.identified == [True, True] and r.reason is None
        for v, se, truth in zip(r.values, r.std_errors, (62.0, 0.33)):
            assert abs(v / truth - 1) < 0.02
            assert abs(v - truth) <= 3 * se
            z.append((v - truth) / se)
        assert 0.07 < r.rms_mm < 0.13  # the residuals are the 0.1 mm noise
    assert math.sqrt(np.mean(np.square(z))) < 2.0


@pytest.mark.slow
def test_magnetic_loads_only_cannot_separate_m_and_g(tmp_path):
    """Without gravity M and G enter only as M/G: G is reported not identified (kept at its start,
    no standard error) and the combination M/G the data do determine is the truth's."""
    true = with_values(PAPER, "stiff-ink", magnetization_kA_m=62.0, shear_modulus_kPa=330.0)
    lm = measurements(tmp_path, true, gravity=False, seed=1)
    r = calibrate(lm, "magnetization,shear_modulus")
    assert r.converged, r.message
    assert r.identified == [True, False]
    assert r.values[1] == 300.5 and r.std_errors[1] is None
    assert r.not_identified == ("shear_modulus_kPa",)
    assert "gravity" in r.reason
    (combo,) = r.combinations
    assert combo.expression == "magnetization_kA_m / shear_modulus_kPa"
    assert abs(combo.value / (62.0 / 330.0) - 1) < 0.02
    assert abs(combo.value - 62.0 / 330.0) <= 3 * combo.std_error
    mf = r.material_file(lm, "fitted")
    assert mf.calibration.fitted["shear_modulus_kPa"].identified is False
    assert mf.calibration.not_identified == ("shear_modulus_kPa",)


@pytest.mark.slow
def test_gravity_separates_m_from_g_but_never_g_from_layer_height(tmp_path):
    lm = measurements(tmp_path, TRUE, gravity=True, seed=2, layer_height_mm=0.33)
    r = calibrate(lm, "magnetization,shear_modulus,layer_height,density")
    assert r.identified == [True, True, False, False]
    combos = {c.expression: c.value for c in r.combinations}
    # M / rho and G h^2 / rho are what the shapes fix (the truth: G 300.5 kPa, h 0.33 mm, rho 2400)
    assert combos["magnetization_kA_m / density_kg_m3"] == pytest.approx(62.0 / 2400, rel=0.02)
    assert combos["shear_modulus_kPa * layer_height_mm^2 / density_kg_m3"] == pytest.approx(
        300.5 * 0.33**2 / 2400, rel=0.02
    )
    assert "G h^2" in r.reason


def test_density_without_gravity_changes_nothing(tmp_path):
    write_designs(tmp_path)
    samples = synthetic_samples(specs(False)[:1], PAPER, base=tmp_path, seed=0)
    path = tmp_path / "m.yaml"
    path.write_text(yaml.safe_dump({"material": "paper-ink", "samples": samples}))
    r = calibrate(load_measurements(path), "magnetization,density")
    assert r.identified == [True, False]
    assert "changes no predicted point" in r.reason and "gravity_angle_deg" in r.reason
