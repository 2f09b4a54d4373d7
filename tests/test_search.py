"""Search: exhaustive against a one-by-one brute force, EA against the exhaustive optimum, seeds,
co-design of the field, penalties. Small spaces and 41 rod nodes keep it fast."""

from __future__ import annotations

import itertools
import random

import numpy as np
import pytest

import design.search as search
from design.designfile import Beam, Design, Field, Material
from design.fitness import NONCONVERGED_FITNESS, fitness
from design.rod import RodProblem, solve_levels
from design.search import EXHAUSTIVE_LIMIT, SearchError, run_search, space_size
from design.targets import curve_target, paper_target

NODES = 41
MAT = Material()


def _rod_shape(beam: Beam, levels, field_mT: float, nodes: int = NODES):
    d = Design(beam=beam, levels=tuple(levels), field=Field(field_mT, 90.0))
    sol = solve_levels(RodProblem.from_design(d, nodes=nodes), np.array([levels]), beam.layers)
    assert sol.converged[0]
    return np.column_stack([sol.x_m[0], sol.y_m[0]]) * 1e3


@pytest.fixture(scope="module", params=["dog_front", "dog_rear"])
def dog_leg(request):
    beam = Beam(20.0, 20.0 / 6.0, 2)
    fld = Field(75.0, 90.0)
    ex = run_search(request.param, beam, MAT, fld, method="exhaustive", nodes=NODES)
    return request.param, beam, fld, ex


@pytest.fixture(scope="module")
def n1m8():
    # n = 1, m = 8: 3^8 = 6561 designs; quarter circle of a 50 mm one-layer beam at 5 mT (q = 52)
    beam = Beam(50.0, 6.25, 1)
    fld = Field(5.0, 90.0)
    ex = run_search("quarter_circle", beam, MAT, fld, method="exhaustive", nodes=NODES)
    return beam, fld, ex


def test_exhaustive_equals_one_by_one_brute_force():
    beam = Beam(30.0, 10.0, 1)  # 3^3 = 27 designs
    tgt = paper_target("parabola", 30.0)
    res = run_search(tgt, beam, MAT, Field(3.0), method="exhaustive", nodes=NODES, batch_size=5)
    best = None
    for lv in itertools.product(range(-1, 2), repeat=3):  # independent loop: one rod call per design
        pts = _rod_shape(beam, lv, 3.0)
        f = fitness(tgt, pts[:, 0] * 1e-3, pts[:, 1] * 1e-3, np.array([True]), 30.0)[0]
        if best is None or f < best[1] - 1e-12:
            best = (lv, f)
    assert res.levels == best[0] and res.fitness == pytest.approx(best[1], rel=1e-9)
    assert res.evaluations == 27 and res.space_size == 27 and res.method == "exhaustive"
    assert len(res.history) == 6  # ceil(27 / 5) batches
    assert res.hall_of_fame[0][0] == res.levels and len(res.hall_of_fame) == 5
    assert [h[1] for h in res.hall_of_fame] == sorted(h[1] for h in res.hall_of_fame)


def test_exhaustive_recovers_a_design_from_its_own_shape():
    # ground truth: the target IS the rod shape of a known design, so that design scores ~0
    beam = Beam(40.0, 10.0, 2)  # 5^4 = 625 designs
    truth = (2, -1, 1, 0)
    pts = _rod_shape(beam, truth, 10.0, nodes=81)
    tgt = curve_target(pts, "truth", beam_length_mm=40.0)
    res = run_search(tgt, beam, MAT, Field(10.0), method="auto", nodes=81)
    assert res.method == "exhaustive" and res.levels == truth and res.fitness < 1e-3


@pytest.mark.slow
def test_ea_reaches_the_dog_leg_optimum_on_most_seeds(dog_leg):
    name, beam, fld, ex = dog_leg
    assert ex.space_size == 5**6 and ex.evaluations == 5**6
    hits = 0
    for seed in range(5):
        r = run_search(
            name, beam, MAT, fld, method="ea", seed=seed, population=30, generations=30, nodes=NODES
        )
        assert r.method == "ea" and r.converged
        assert r.fitness >= ex.fitness - 1e-9  # never better than the exact optimum
        assert r.evaluations < 0.35 * ex.space_size
        hits += r.levels == ex.levels
    assert hits >= 4


@pytest.mark.slow
def test_ea_reaches_the_n1_m8_optimum_on_most_seeds(n1m8):
    beam, fld, ex = n1m8
    hits = 0
    for seed in range(5):
        r = run_search(
            "quarter_circle",
            beam,
            MAT,
            fld,
            method="ea",
            seed=seed,
            population=40,
            generations=30,
            nodes=NODES,
        )
        assert r.fitness >= ex.fitness - 1e-9
        hits += r.levels == ex.levels
    assert hits >= 4


def test_same_seed_same_result_and_random_state_restored(n1m8):
    beam, fld, _ = n1m8
    random.seed(1234)
    before = random.getstate()
    kw = dict(method="ea", population=12, generations=6, nodes=NODES)
    a = run_search("quarter_circle", beam, MAT, fld, seed=7, **kw)
    assert random.getstate() == before
    b = run_search("quarter_circle", beam, MAT, fld, seed=7, **kw)
    c = run_search("quarter_circle", beam, MAT, fld, seed=8, **kw)
    strip = lambda r: [(h.gen, h.best, h.mean, h.evals) for h in r.history]  # noqa: E731
    assert (a.levels, a.fitness, a.evaluations, strip(a)) == (b.levels, b.fitness, b.evaluations, strip(b))
    assert strip(a) != strip(c)


def test_history_is_monotone_and_consistent(n1m8):
    beam, fld, _ = n1m8
    seen = []
    r = run_search(
        "quarter_circle", beam, MAT, fld, method="ea", seed=3, population=16, generations=8, nodes=NODES,
        progress=lambda st, total: seen.append((st.gen, total)),
    )  # fmt: skip
    best = [h.best for h in r.history]
    evals = [h.evals for h in r.history]
    assert best == sorted(best, reverse=True) and evals == sorted(evals)
    assert r.fitness == best[-1] and r.evaluations == evals[-1]
    assert seen == [(g, 8) for g in range(9)] and r.generations == 8 and r.population == 16
    stats = r.search_stats()
    assert stats["history"]["gen"] == list(range(9)) and stats["evaluations"] == r.evaluations


def test_auto_method_choice():
    small = Beam(20.0, 20.0 / 6.0, 2)
    big = Beam(50.0, 5.0, 3)
    assert space_size(small) == 15625 <= EXHAUSTIVE_LIMIT < space_size(big) == 7**10
    r = run_search(
        "quarter_circle", big, MAT, Field(40.0), method="auto", population=6, generations=1, nodes=NODES
    )
    assert r.method == "ea"
    tiny = Beam(20.0, 10.0, 1)
    assert run_search("dog_front", tiny, MAT, Field(20.0), nodes=NODES).method == "exhaustive"
    co = run_search(
        "dog_front", tiny, MAT, Field(20.0), co_design_field=True, population=6, generations=1, nodes=NODES
    )
    assert co.method == "ea"


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::design.targets.TargetWarning")  # coarse polyline: first chord at 11 deg
def test_codesign_finds_the_field_of_a_known_shape():
    beam = Beam(40.0, 10.0, 1)  # 81 designs, so the levels are easy: the field is what is searched
    truth = (1, -1, 1, 1)
    tgt = curve_target(_rod_shape(beam, truth, 12.0), "truth", beam_length_mm=40.0)
    r = run_search(
        tgt, beam, MAT, Field(8.0), co_design_field=True, field_range_mT=(4.0, 20.0), seed=2,
        population=30, generations=40, nodes=NODES,
    )  # fmt: skip
    assert r.levels == truth
    assert r.field.magnitude_mT == pytest.approx(12.0, abs=0.3)
    assert 4.0 <= r.field.magnitude_mT <= 20.0 and r.fitness < 3e-3


def test_codesign_scaling_equals_a_direct_solve_at_that_field():
    # the evaluator solves field B as magnetization * B/B_max at B_max: check against a rod call at B
    beam = Beam(40.0, 10.0, 2)
    tgt = paper_target("cosine", 40.0)
    ev = search.Evaluator(tgt, beam, MAT, Field(10.0), "cantilever", NODES, field_max_mT=30.0)
    lv = np.array([[2, -1, 1, 0], [0, 1, -2, 2]])
    f, _ = ev.evaluate(lv, np.array([12.5, 21.0]))
    for i, b in enumerate((12.5, 21.0)):
        pts = _rod_shape(beam, lv[i], b)
        direct = fitness(tgt, pts[:, 0] * 1e-3, pts[:, 1] * 1e-3, np.array([True]), 40.0)[0]
        assert f[i] == pytest.approx(direct, rel=1e-6, abs=1e-9)


def test_nonconverged_designs_are_never_best(monkeypatch):
    beam = Beam(30.0, 10.0, 1)
    tgt = paper_target("parabola", 30.0)
    honest = run_search(tgt, beam, MAT, Field(3.0), method="exhaustive", nodes=NODES)
    real = search.solve

    def flaky(problem, m, **kw):  # report the true optimum as not converged
        sol = real(problem, m, **kw)
        bad = np.all(np.isclose(m, np.array(honest.levels) / 1.0), axis=1)
        return type(sol)(**{**sol.__dict__, "converged": sol.converged & ~bad})

    monkeypatch.setattr(search, "solve", flaky)
    r = run_search(tgt, beam, MAT, Field(3.0), method="exhaustive", nodes=NODES)
    assert r.levels != honest.levels and r.converged
    assert r.fitness > honest.fitness and r.fitness == honest.hall_of_fame[1][1]
    ea = run_search(tgt, beam, MAT, Field(3.0), method="ea", population=10, generations=10, nodes=NODES)
    assert ea.levels != honest.levels and ea.fitness < NONCONVERGED_FITNESS


@pytest.mark.parametrize(
    "kw, needle",
    [
        (dict(method="banana"), "method must be one of"),
        (dict(method="exhaustive", co_design_field=True), "cannot search a continuous field"),
        (dict(population=1), "population must be"),
        (dict(generations=-1), "generations must be"),
        (dict(cxpb=0.8, mutpb=0.5), r"cxpb \+ mutpb <= 1"),
        (dict(co_design_field=True, field_range_mT=(30.0, 10.0)), "field range"),
        (dict(seed="x"), "seed must be an integer"),
    ],
)
def test_bad_settings_raise_search_error(kw, needle):
    with pytest.raises(SearchError, match=needle):
        run_search("dog_front", Beam(20.0, 10.0, 1), MAT, Field(20.0), nodes=NODES, **kw)


def test_codesign_refuses_gravity():
    with pytest.raises(SearchError, match="needs gravity off"):
        run_search("dog_front", Beam(20.0, 10.0, 1), Material(gravity=True, density_kg_m3=1800.0), Field(20.0),
                   co_design_field=True)  # fmt: skip


def test_exhaustive_refuses_huge_spaces():
    with pytest.raises(SearchError, match="282,475,249 designs"):
        run_search("quarter_circle", Beam(50.0, 5.0, 3), MAT, Field(40.0), method="exhaustive")


def test_no_random_design_beats_the_exhaustive_optimum(n1m8):
    beam, fld, ex = n1m8
    tgt = paper_target("quarter_circle", beam.length_mm)
    ev = search.Evaluator(tgt, beam, MAT, fld, "cantilever", NODES)
    rng = np.random.default_rng(5)
    lv = rng.integers(-1, 2, size=(300, beam.voxels))
    f, c = ev.evaluate(lv)
    assert np.all(f >= ex.fitness - 1e-9) and c.all()
    # and the optimum itself scores what the exhaustive search reported
    f0, _ = ev.evaluate(np.array([ex.levels]))
    assert f0[0] == pytest.approx(ex.fitness, rel=1e-6)
