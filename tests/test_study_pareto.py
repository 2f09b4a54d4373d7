"""`voxfab study pareto`: NSGA-II on (fitness, print time). The front is non-dominated (checked
pairwise), each point's fitness and print time are recomputed independently (a fresh Evaluator; the
design file through fab.job.prepare), the low-error end is within 5 % of the exhaustive optimum, and
the budget pick is the best front point within the budget."""

from __future__ import annotations

import json

import numpy as np
import pytest

from design.designfile import Design, save_design
from design.nested import evaluator_for
from design.pareto_time import ParetoPoint, ParetoResult, dominates
from design.request import DesignOptions, DesignRequest, design
from fab.cli import main
from fab.errors import BadInput
from fab.job.prepare import prepare
from fab.profiles import load_profile
from fab.study.pareto import pick

OPTS = DesignOptions(voxels=5, layers=2)


def test_pick_and_dominates_by_hand():
    rq = DesignRequest.resolve("quarter_circle", OPTS)
    a, b, c = (
        ParetoPoint((0,) * 5, 0.3, 100.0),
        ParetoPoint((1,) * 5, 0.1, 200.0),
        ParetoPoint((2,) * 5, 0.05, 300.0),
    )
    assert dominates(ParetoPoint((0,) * 5, 0.2, 100.0), a) and not dominates(a, b) and not dominates(b, a)
    r = ParetoResult(rq, (a, b, c), b, 0, 0, 0)
    assert pick(r, 250.0) == b and pick(r, 300.0) == c and pick(r, None) is None
    with pytest.raises(BadInput, match="--max-print-time 50 s: the fastest design on the front takes 100 s"):
        pick(r, 50.0)


@pytest.mark.slow
def test_front_is_non_dominated_recomputed_reaches_the_optimum_and_the_cli_writes_it(tmp_path, capsys):
    out = tmp_path / "par"
    args = ["study", "pareto", "quarter_circle", "-p", "simulated", "--voxel-length-mm", "10", "--layers", "2",
            "--generations", "6", "--population", "12", "--max-print-time", "1e6", "--out", str(out), "--json"]  # fmt: skip
    assert main(args) == 0
    doc = json.loads(capsys.readouterr().out)
    front = [ParetoPoint(tuple(p["levels"]), p["fitness"], p["print_time_s"]) for p in doc["front"]]
    assert len(front) >= 2
    assert not any(dominates(p, q) for p in front for q in front if p is not q)
    assert [p.cost for p in front] == sorted(p.cost for p in front)
    rq = DesignRequest.resolve("quarter_circle", OPTS)
    f, c = evaluator_for(rq).evaluate(np.array([p.levels for p in front]))  # a fresh Evaluator
    assert c.all() and np.allclose(f, [p.fitness for p in front], rtol=1e-7, atol=1e-9)
    prof = load_profile("simulated")
    for p in front[:1] + front[-1:]:  # the print time again, from a design file through prepare
        d = Design(beam=rq.beam, levels=p.levels, field=rq.field, name="p" + "".join(map(str, p.levels)))
        path = tmp_path / f"{d.name}.yaml"
        save_design(d, path)
        job = prepare([path], prof, emit=False, timing=True, run_checks=False)
        assert job.estimate.total_s == pytest.approx(p.cost, rel=1e-9)
    exact = design(
        DesignRequest.resolve("quarter_circle", DesignOptions(voxels=5, layers=2, method="exhaustive"))
    )
    assert min(p.fitness for p in front) <= 1.05 * exact.design.fitness
    r = ParetoResult(rq, tuple(front), front[-1], 0, 0, 0)
    budget = (front[0].cost + front[-1].cost) / 2
    chosen = pick(r, budget)
    assert chosen in front and chosen.cost <= budget
    assert chosen.fitness == min(p.fitness for p in front if p.cost <= budget)
    assert doc["picked"] == min(doc["front"], key=lambda p: p["fitness"])  # a budget above every time
    assert (out / "pareto.png").read_bytes()[:4] == b"\x89PNG"
    assert len((out / "pareto.csv").read_text().splitlines()) == len(front) + 1
    assert (out / "quarter_circle-10mm-pareto.yaml").is_file()
