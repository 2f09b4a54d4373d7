"""Tolerance-aware design (design.tolerance, design.robust, design.sensitivity; docs/robust.md).

Independent checks: the load-scaling trick against RodProblems built with the changed thickness, M,
B and E; the robust optimum against brute force over a small space with every sample solved as its
own problem; the sensitivity rows against the designs re-solved with the changed parameter.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math

import numpy as np
import pytest

from design.designfile import Beam, Design, Field, Material, design_to_yaml, load_design, save_design
from design.fitness import fitness
from design.plots import ENVELOPE_FILL, PNG_SIGNATURE, shape_figure
from design.request import DesignOptions, DesignRequest, RequestError, design
from design.robust import RobustEvaluator, robust_spec
from design.rod import RodProblem, solve, solve_levels
from design.sensitivity import sensitivity_of
from design.targets import resolve_target
from design.tolerance import (
    ToleranceError,
    draw_samples,
    load_factor,
    parse_tolerances,
    realise,
)
from fab.cli import main

ALL4 = "layer_height=10%,magnetization=15%,field=5%,modulus=8%"
# a small beam: 5 voxels x 1 layer of 0.9 mm (the paper's 3 x 0.3 mm thickness): 3^5 = 243 designs
SMALL = dict(voxels=5, layers=1, layer_height_mm=0.9, method="exhaustive", nodes=41)


# ------------------------------------------------------------------------------------------------
# the sample set


def test_sample_set_is_reproduced_by_its_seed_and_not_by_another():
    tols = parse_tolerances(ALL4)
    a, b, c = draw_samples(tols, 16, 7), draw_samples(tols, 16, 7), draw_samples(tols, 16, 8)
    assert np.array_equal(a.deltas, b.deltas) and a.kinds == b.kinds
    assert not np.allclose(a.deltas[3:], c.deltas[3:])
    assert np.array_equal(a.deltas[:3], c.deltas[:3])  # nominal and the corners do not depend on the seed
    # the item order does not matter (canonical columns), and a smaller K draws a prefix of the same set
    swapped = parse_tolerances("modulus=8%,field=5%,magnetization=15%,layer_height=10%")
    assert swapped == tols and np.array_equal(draw_samples(swapped, 16, 7).deltas, a.deltas)
    assert np.array_equal(draw_samples(tols, 9, 7).deltas, a.deltas[:9])


def test_sample_set_holds_the_nominal_point_the_extreme_corners_and_stays_in_range():
    tols = parse_tolerances("layer_height=10%,magnetization=15%,field=5%")
    s = draw_samples(tols, 16, 0)
    assert s.kinds[:3] == ("nominal", "lowest load", "highest load") and s.size == 16
    assert np.array_equal(s.deltas[0], [0, 0, 0])
    assert np.allclose(s.deltas[1], [0.10, -0.15, -0.05]) and np.allclose(s.deltas[2], [-0.10, 0.15, 0.05])
    f = s.load_factor
    assert f[1] == pytest.approx(0.85 * 0.95 / 1.1**2) and f[2] == pytest.approx(1.15 * 1.05 / 0.9**2)
    assert np.all(f >= f[1] - 1e-15) and np.all(f <= f[2] + 1e-15)  # the corners bound every draw
    assert np.all(np.abs(s.deltas) <= np.array([0.10, 0.15, 0.05]) + 1e-15)
    normal = draw_samples(parse_tolerances("magnetization=10%:normal"), 256, 3)
    z = normal.deltas[3:, 0] / 0.10
    assert np.all(np.abs(z) <= 3.0 + 1e-12) and abs(np.mean(z)) < 0.2 and 0.8 < np.std(z) < 1.2
    assert np.allclose(normal.deltas[1:3, 0], [-0.2, 0.2])  # corners at 2 sigma
    assert draw_samples(tols, 1, 0).kinds == ("nominal",)


# ------------------------------------------------------------------------------------------------
# the load-scaling trick against direct rod problems


def _paper_design(levels, nodes=61) -> Design:
    beam = Beam(length_mm=50.0, voxel_length_mm=5.0, layers=3)
    return Design(beam=beam, levels=tuple(levels), field=Field(20.0, 90.0))


def test_scaled_rows_equal_rod_problems_built_with_the_changed_thickness_m_b_and_e():
    tols = parse_tolerances(ALL4)
    s = draw_samples(tols, 6, 11)
    rng = np.random.default_rng(5)
    levels = rng.integers(-3, 4, size=(4, 10))
    d0 = _paper_design(levels[0])
    base = RodProblem.from_design(d0, nodes=61)
    fmax = float(s.load_factor.max())
    scaled = dataclasses.replace(base, magnetization_A_m=base.magnetization_A_m * fmax)
    rows = (levels[:, None, :] / 3.0) * (s.load_factor / fmax)[None, :, None]
    fast = solve(scaled, rows.reshape(-1, 10))
    L = base.length_m
    for k, (dt, dm, db, de) in enumerate(s.deltas):
        direct = RodProblem(  # built by hand, not through realise(): thickness, M, B and E changed
            length_m=L, width_m=base.width_m, thickness_m=base.thickness_m * (1 + dt),
            youngs_modulus_Pa=base.youngs_modulus_Pa * (1 + de), magnetization_A_m=base.magnetization_A_m * (1 + dm),
            field_T=base.field_T * (1 + db), field_angle_rad=base.field_angle_rad, nodes=61,
        )  # fmt: skip
        ref = solve(direct, levels / 3.0)
        assert ref.converged.all() and fast.converged.reshape(4, -1)[:, k].all()
        for name in ("x_m", "y_m"):
            got = getattr(fast, name).reshape(4, len(s.deltas), -1)[:, k]
            assert np.max(np.abs(got - getattr(ref, name))) < 1e-8 * L
        # and realise() builds the same problem from the design file side
        via = RodProblem.from_design(realise(d0, tols, s.deltas[k]), nodes=61)
        assert via.q_full == pytest.approx(direct.q_full, rel=1e-12)


def test_robust_evaluator_fitness_matches_the_direct_samples():
    target = resolve_target("parabola", 50.0)
    tols = parse_tolerances("layer_height=10%,field=5%")
    s = draw_samples(tols, 8, 2)
    d0 = _paper_design([3, -2, 2, -1, 1, 1, -2, 2, 1, -1])
    ev = RobustEvaluator(target, d0.beam, d0.material, d0.field, s, "worst", nodes=61)
    fit, conv = ev.measure(np.array([d0.levels]))
    for k, dv in enumerate(s.deltas):
        dd = realise(d0, tols, dv)
        sol = solve_levels(RodProblem.from_design(dd, nodes=61), np.array([dd.levels]), 3)
        assert fit[0, k] == pytest.approx(fitness(target, sol.x_m, sol.y_m, sol.converged, 50.0)[0], abs=1e-9)
    obj, ok = ev.evaluate(np.array([d0.levels]))
    assert ok[0] and obj[0] == pytest.approx(fit[0].max())


def test_gravity_and_the_inchworm_are_refused_with_one_line():
    target = resolve_target("parabola", 50.0)
    d0 = _paper_design([0] * 10)
    heavy = Material(gravity=True, density_kg_m3=2400.0)
    with pytest.raises(ToleranceError, match="gravity"):
        RobustEvaluator(target, d0.beam, heavy, d0.field, draw_samples(parse_tolerances("field=5%"), 4), "worst")
    with pytest.raises(RequestError, match="cantilever"):
        DesignRequest.resolve("inchworm_half", DesignOptions(robust="field=5%"))


# ------------------------------------------------------------------------------------------------
# the robust optimum against brute force (every sample its own rod problem)


def _brute_force(objective: str, seed: int) -> tuple[tuple[int, ...], float, np.ndarray]:
    rq = DesignRequest.resolve("parabola", DesignOptions(**SMALL, seed=seed))
    tols = parse_tolerances("layer_height=10%,magnetization=15%")
    s = draw_samples(tols, 16, seed)
    space = np.array(list(itertools.product(range(-1, 2), repeat=5)))
    template = Design(beam=rq.beam, levels=(0,) * 5, field=rq.field)
    fit = np.empty((len(space), s.size))
    for k, dv in enumerate(s.deltas):
        dd = realise(template, tols, dv)
        sol = solve_levels(RodProblem.from_design(dd, nodes=41), space, 1)
        fit[:, k] = fitness(rq.target, sol.x_m, sol.y_m, sol.converged, 50.0)
    score = fit.max(axis=1) if objective == "worst" else fit.mean(axis=1)
    best = int(np.argmin(score))
    return tuple(int(v) for v in space[best]), float(score[best]), fit


@pytest.mark.slow
@pytest.mark.parametrize("objective", ["worst", "mean"])
def test_robust_optimum_is_the_brute_force_minimum_and_beats_the_nominal_design(objective):
    spec = "layer_height=10%,magnetization=15%"
    robust = design(DesignRequest.resolve("parabola", DesignOptions(
        **SMALL, seed=3, robust=spec, robust_objective=objective)))  # fmt: skip
    nominal = design(DesignRequest.resolve("parabola", DesignOptions(**SMALL, seed=3, robust_samples=None)))
    levels, score, fit = _brute_force(objective, 3)
    assert robust.design.levels == levels
    rec = robust.design.sensitivity
    got = rec.worst if objective == "worst" else rec.mean
    assert got == pytest.approx(score, abs=1e-9) and rec.objective == objective
    assert robust.search.fitness == pytest.approx(score, abs=1e-9)
    # the nominal design's worst (mean) over the same samples is no better than the robust one's
    space = list(itertools.product(range(-1, 2), repeat=5))
    nom_row = fit[space.index(nominal.design.levels)]
    nom_score = nom_row.max() if objective == "worst" else nom_row.mean()
    assert score <= nom_score + 1e-12
    assert nominal.design.fitness == pytest.approx(fit[:, 0].min(), abs=1e-9)  # sample 0 is nominal
    assert robust.design.fitness == pytest.approx(fit[space.index(levels), 0], abs=1e-9)


# ------------------------------------------------------------------------------------------------
# the sensitivity table: every design


def _fast_cli(tmp_path, capsys, *extra):
    out = tmp_path / "d.yaml"
    code = main(["design", "parabola", "--voxels", "5", "--layers", "1", "--layer-height-mm", "0.9",
                 "--nodes", "41", "-o", str(out), *extra])  # fmt: skip
    stdout, err = capsys.readouterr()
    return code, out, stdout, err


@pytest.mark.slow
def test_plain_design_reports_its_sensitivity_in_json_file_and_text(tmp_path, capsys):
    code, out, stdout, err = _fast_cli(tmp_path, capsys, "--json")
    assert code == 0, err
    sens = json.loads(stdout)["sensitivity"]
    assert [r["parameter"] for r in sens["rows"]] == ["layer_height", "magnetization", "field"]
    assert sens["tolerances"] == "layer_height=10%,magnetization=15%,field=5%" and sens["objective"] is None
    d = load_design(out)
    assert d.sensitivity is not None and d.sensitivity.rows[0].minus == pytest.approx(sens["rows"][0]["minus"])
    # independent: the same levels re-solved on layers 10 % thinner, and with 5 % more field
    target = resolve_target("parabola", 50.0)
    for row, change in ((0, dict(beam=dataclasses.replace(d.beam, layer_height_mm=0.81))),
                        (2, dict(field=Field(21.0, 90.0)))):  # fmt: skip
        dd = dataclasses.replace(d, **change)
        sol = solve_levels(RodProblem.from_design(dd, nodes=41), np.array([d.levels]), 1)
        f = fitness(target, sol.x_m, sol.y_m, sol.converged, 50.0)[0]
        assert f == pytest.approx(sens["rows"][row]["minus" if row == 0 else "plus"], abs=1e-9)
    assert sens["nominal"] == pytest.approx(d.fitness)
    code, out, stdout, err = _fast_cli(tmp_path, capsys)
    assert code == 0 and "sensitivity (fitness RMS/L" in stdout and "layer_height  +-10 %" in stdout


def test_design_file_sensitivity_block_is_optional_and_strict(tmp_path):
    d = _paper_design([0] * 10)
    assert "sensitivity" not in design_to_yaml(d)  # an old-style file stays as it was
    target = resolve_target("parabola", 50.0)
    sens = sensitivity_of(d, target, parse_tolerances("field=5%"), samples=4, nodes=41)
    p = tmp_path / "d.yaml"
    save_design(dataclasses.replace(d, sensitivity=sens.record), p)
    assert load_design(p).sensitivity == sens.record
    from design.sensitivity import SENSITIVITY_COLUMNS, record_rows

    rows = record_rows(sens.record)  # the run report's table
    assert record_rows(None) == [] and all(len(r) == len(SENSITIVITY_COLUMNS) for r in rows)
    assert rows[0][:2] == ["field", "+-5 %"] and rows[0][2] == f"{sens.record.rows[0].minus:.5f}"
    text = p.read_text().replace("converged_samples:", "converged_samplez:")
    p.write_text(text)
    with pytest.raises(ValueError, match="sensitivity.converged_samplez"):
        load_design(p)


def test_sensitivity_fast_path_equals_the_direct_path():
    import design.sensitivity as sensitivity

    d = _paper_design([3, -2, 2, -1, 1, 1, -2, 2, 1, -1])
    tols = parse_tolerances(ALL4)
    deltas = draw_samples(tols, 6, 1).deltas
    fast = sensitivity._fast(d, load_factor(tols, deltas), 41)
    direct = sensitivity._direct(d, tols, deltas, 41)
    assert np.max(np.abs(fast.x_m - direct.x_m)) < 1e-8 * 0.05
    assert np.max(np.abs(fast.y_m - direct.y_m)) < 1e-8 * 0.05


@pytest.mark.slow
def test_envelope_band_is_drawn_behind_the_beam():
    d = _paper_design([3, -2, 2, -1, 1, 1, -2, 2, 1, -1])
    sens = sensitivity_of(d, resolve_target("parabola", 50.0), nodes=41)
    xs, ys = sens.envelope()
    assert len(xs) == 16 and np.all(np.diff(sens.samples.load_factor[np.argsort(sens.samples.load_factor)]) >= 0)
    fig = shape_figure(xs[0], ys[0], d.levels, 3, envelope=(xs, ys))
    from matplotlib.patches import Polygon

    band = [p for p in fig.axes[0].patches if isinstance(p, Polygon) and p.get_facecolor()[:3] == pytest.approx(
        tuple(int(ENVELOPE_FILL[i:i + 2], 16) / 255 for i in (1, 3, 5)))]  # fmt: skip
    assert len(band) == 15 and all(p.get_zorder() < 1 for p in band)
    from design.plots import figure_png_bytes

    assert figure_png_bytes(fig).startswith(PNG_SIGNATURE)


# ------------------------------------------------------------------------------------------------
# bad --robust input: one line, exit 2, nothing written


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--robust", ""], "--robust: empty"),
        (["--robust", "layer_height"], "expected NAME=PERCENT%"),
        (["--robust", "layer_height=10"], "in percent"),
        (["--robust", "layer_height=abc%"], "not a percentage"),
        (["--robust", "layer_height=-5%"], "positive percentage"),
        (["--robust", "layer_height=nan%"], "positive percentage"),
        (["--robust", "layer_height=60%"], "at most 50 %"),
        (["--robust", "magnetization=20%:normal"], "clipped at 3 sigma"),
        (["--robust", "layer_height=10%:gauss"], "uniform or normal"),
        (["--robust", "banana=10%"], "unknown parameter 'banana'"),
        (["--robust", "field_angle=5%"], "not a scaled load"),
        (["--robust", "width=5%"], "does not depend on the width"),
        (["--robust", "field=5%,field=3%"], "given twice"),
        (["--robust", "field=5%", "--robust-samples", "0"], "--robust-samples: must be within 1..256"),
        (["--robust", "field=5%", "--robust-samples", "x"], "--robust-samples: expected an integer"),
        (["--robust", "field=5%", "--robust-objective", "best"], "--robust-objective: must be mean or worst"),
        (["--robust-samples", "8"], "--robust-samples: only with --robust"),
        (["--robust", "field=5%", "--co-design-field"], "not with --co-design-field"),
    ],
)
def test_bad_robust_input_is_one_line_exit_2_nothing_written(tmp_path, capsys, extra, needle):
    code, out, stdout, err = _fast_cli(tmp_path, capsys, "--plot", str(tmp_path / "p.png"), *extra)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("voxfab: error: ") and needle in lines[0], err
    assert list(tmp_path.iterdir()) == []


def test_robust_spec_defaults_and_the_default_keyword():
    spec = robust_spec("default")
    assert spec.spec == "layer_height=10%,magnetization=15%,field=5%" and spec.objective == "worst"
    assert spec.samples == 16 and robust_spec(None) is None
    assert robust_spec("thickness=3%:normal", "mean", "8").tolerances[0].distribution == "normal"
    assert math.isclose(load_factor(parse_tolerances("layer_height=10%"), np.array([[0.1]]))[0], 1 / 1.21)


def test_worst_screening_returns_exact_values_for_contenders_and_lower_bounds_for_the_rest(monkeypatch):
    import design.robust as robust

    monkeypatch.setattr(robust, "SCREEN_KEEP", 5)
    target = resolve_target("parabola", 50.0)
    d0 = _paper_design([0] * 10)
    s = draw_samples(parse_tolerances("layer_height=10%,magnetization=15%"), 10, 4)
    levels = np.random.default_rng(9).integers(-3, 4, size=(60, 10))
    ev = RobustEvaluator(target, d0.beam, d0.material, d0.field, s, "worst", nodes=41)
    assert ev.screen and list(ev.first) == [0, 1, 2]
    got = np.concatenate([ev.evaluate(levels[i : i + 20])[0] for i in range(0, 60, 20)])
    fit, conv = ev.measure(levels)
    true = np.where(conv.all(axis=1), fit.max(axis=1), 10.0)
    assert np.all(got <= true + 1e-12)  # never above the true worst
    exact = np.isclose(got, true, atol=1e-12)
    assert ev.screened_out > 0 and not exact.all()
    # every design screened out is beaten by at least SCREEN_KEEP exact ones: the best 5 are exact
    best = np.argsort(true)[:5]
    assert exact[best].all() and np.sort(got)[:5] == pytest.approx(np.sort(true)[:5], abs=1e-12)
