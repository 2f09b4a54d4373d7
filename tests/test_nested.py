"""design.nested: a finer voxel length is never worse than a coarser one that divides it, the copy of
a coarse design is the same shape at the fine length (checked with a fresh Evaluator), the climb
ends at a local optimum, and the EA with the climb finds the exhaustive optimum of a small space."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from design.designfile import Beam
from design.nested import climb, design_lengths, divides, evaluator_for, neighbours, refine_levels
from design.request import DesignOptions, DesignRequest, RequestError


def test_refine_and_divides():
    assert refine_levels((1, -2, 3), 2) == (1, 1, -2, -2, 3, 3)
    assert divides(1.0, 10.0) == 10 and divides(2.0, 10.0) == 5 and divides(2.0, 5.0) is None
    assert divides(5.0, 5.0) is None and divides(10.0, 5.0) is None


def test_neighbours_are_the_one_voxel_changes_and_adjacent_transfers():
    n, base = 2, (0, 2, -1)
    got = {tuple(g) for g in neighbours(base, n)}
    want = set()
    for g in itertools.product(range(-n, n + 1), repeat=3):
        diff = [i for i in range(3) if g[i] != base[i]]
        one = len(diff) == 1
        transfer = len(diff) == 2 and diff[1] == diff[0] + 1 and sum(g) == sum(base)
        if one or transfer:
            want.add(g)
    assert got == want


def _small_request(seed=0, method="ea"):
    opts = DesignOptions(voxels=5, layers=2, method=method, generations=5, population=12, seed=seed)
    return DesignRequest.resolve("quarter_circle", opts)


def test_climb_stops_at_a_local_optimum():
    rq = _small_request()
    ev = evaluator_for(rq)
    start = (0, 0, 0, 0, 0)
    f0, _ = ev.evaluate(np.array([start]))
    lv, f, steps = climb(ev, start, float(f0[0]))
    assert steps >= 1 and f < f0[0]
    fresh = evaluator_for(rq)  # independent of the climb's cache
    fn, cn = fresh.evaluate(neighbours(lv, rq.beam.layers))
    assert np.all(fn[cn] >= f - 1e-9)  # batched Newton: last digits depend on the batch
    assert fresh.evaluate(np.array([lv]))[0][0] == pytest.approx(f, abs=1e-9)


def test_bad_lengths_are_refused():
    with pytest.raises(RequestError, match="--lengths"):
        design_lengths("quarter_circle", [], DesignOptions())
    with pytest.raises(RequestError, match="--lengths"):
        design_lengths("quarter_circle", [-1.0], DesignOptions())


@pytest.mark.slow
def test_ea_with_climb_reaches_the_exhaustive_optimum_on_a_small_space():
    """5 voxels x 2 layers (3,125 designs), a rugged space: this EA budget alone finds the optimum on
    4 of 20 seeds, with the climbs from its hall of fame on 7, with 8 random restarts too on 20."""
    opts = DesignOptions(voxels=5, layers=2, method="exhaustive")
    exact = design_lengths("quarter_circle", [10.0], opts)[0]
    assert exact.search_method == "exhaustive" and exact.climb_steps == 0  # the global optimum
    hits, results = 0, []
    for seed in range(20):
        ea = DesignOptions(voxels=5, layers=2, method="ea", generations=4, population=10)
        r = design_lengths("quarter_circle", [10.0], ea, seed=seed, restarts=8)[0]
        results.append(r.fitness)
        hits += r.fitness <= exact.fitness + 1e-9
    assert hits >= 19, (hits, exact.fitness, results)
    again = design_lengths("quarter_circle", [10.0], ea, seed=19, restarts=8)[0]  # reproducible by seed
    assert again.design.levels == r.design.levels and again.fitness == r.fitness


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0])  # seeds 1-4: ~6 s each (the suite's budget); run by hand, all hold
def test_quarter_circle_fitness_never_worse_than_a_coarser_length_that_divides_it(seed):
    lengths = (10.0, 5.0, 2.0, 1.0)
    opts = DesignOptions(generations=3, population=10)
    out = {r.voxel_length_mm: r for r in design_lengths("quarter_circle", lengths, opts, seed=seed)}
    assert list(out) == [10.0, 5.0, 2.0, 1.0]  # coarsest first
    for fine, coarse in itertools.permutations(lengths, 2):
        k = divides(fine, coarse)
        if k is None:
            continue
        f, c = out[fine], out[coarse]
        assert f.fitness <= c.fitness + 1e-9, (fine, coarse, f.fitness, c.fitness)
        # the copy is the same magnetization profile: a fresh Evaluator at the fine length agrees
        rq = DesignRequest.resolve("quarter_circle", DesignOptions(voxel_length_mm=fine))
        assert rq.beam == Beam(50.0, fine, 3)
        copy = np.array([refine_levels(c.design.levels, k)])
        fc, cc = evaluator_for(rq).evaluate(copy)
        assert cc[0] and fc[0] == pytest.approx(c.fitness, rel=1e-7, abs=1e-9)
        assert f.seed_fitness[coarse] == pytest.approx(c.fitness, rel=1e-7, abs=1e-9)
    assert "climbed" in out[1.0].origin and out[1.0].design.search["start"] == out[1.0].start
