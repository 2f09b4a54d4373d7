"""The Pareto front of a multi-state design (design.pareto): non-dominated by brute force over the
front, against every design evaluated, and on a small space against the exhaustive set of all designs;
the per-state RMS/L of a front member against design.fitness on its predicted shape."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from design.designfile import Design
from design.evaluate import predict
from design.fitness import fitness
from design.multistate import StatesEvaluator, resolve_states
from design.pareto import dominates, nondominated, pareto_front
from design.request import DesignOptions, DesignRequest
from design.states import parse_state
from fab.cli import main

TOL = 1e-9  # designs solved in different batches differ by round-off (~1e-15)


def _brute_front(vectors: list[tuple[float, ...]], tol: float = 0.0) -> set[tuple[float, ...]]:
    return {v for v in vectors if not any(dominates(w, v, tol) for w in vectors)}


def _rounded(vectors) -> list[tuple[float, ...]]:
    return sorted({tuple(round(x, 9) for x in v) for v in vectors})


@pytest.mark.parametrize("seed", range(5))
def test_nondominated_is_the_brute_force_front(seed):
    rng = np.random.default_rng(seed)
    s = rng.integers(0, 6, size=(200, 2 + seed % 2)).astype(float)  # many ties and duplicates
    idx = nondominated(s)
    got = [tuple(v) for v in s[idx]]
    assert len(got) == len(set(got))  # one per distinct vector
    assert set(got) == _brute_front([tuple(v) for v in s])


STATES = [  # bend into the arc at 40 mT, stay within 0.5 mm of flat at 20 mT: a trade-off (9 on the front)
    "field=40mT,angle=90deg,goal=target:quarter_circle,name=arc",
    "field=20mT,angle=90deg,goal=flat<=0.5mm,name=flat",
]
TARGETS = [  # two curves: per-state RMS/L
    "field=40mT,angle=90deg,goal=target:quarter_circle,name=arc",
    "field=30mT,angle=180deg,goal=target:half_circle,name=half",
]


def _all_scores(rq: DesignRequest, states) -> tuple[list[tuple[int, ...]], np.ndarray]:
    rs, ts, _ = resolve_states(states, rq.beam, rq.boundary)
    ev = StatesEvaluator(rs, ts, rq.beam, rq.material, rq.boundary, rq.settings.nodes)
    n, m = rq.beam.layers, rq.beam.voxels
    designs = list(itertools.product(range(-n, n + 1), repeat=m))
    b = ev.measure(np.array(designs))
    ok = np.all(b.converged, axis=1)
    return [d for d, k in zip(designs, ok) if k], b.score[ok]


@pytest.mark.slow
def test_nsga2_front_on_a_small_space_is_the_exhaustive_front():
    states = [parse_state(s) for s in STATES]
    rq = DesignRequest.resolve(
        "quarter_circle", DesignOptions(nodes=31, voxels=3, layers=2, method="ea", generations=60, population=30, seed=1)
    )
    front = pareto_front(rq, states)
    assert front.method == "ea" and len(front.members) >= 3
    vecs = [tuple(o.fitness for o in outs) for _, outs, _ in front.members]
    for a, b in itertools.permutations(vecs, 2):  # brute force over the front
        assert not dominates(a, b)
    designs, every = _all_scores(rq, states)  # the exhaustive set of all 125 designs
    every_t = [tuple(v) for v in every]
    for lv, v in zip((m[0] for m in front.members), vecs):
        assert not any(dominates(w, v, TOL) for w in every_t), lv
        assert v == pytest.approx(every_t[designs.index(lv)], abs=TOL)  # the reported scores are the design's
    exact = pareto_front(rq.__class__.resolve("quarter_circle", DesignOptions(nodes=31, voxels=3, layers=2)), states)
    assert exact.method == "exhaustive"
    truth = _rounded(_brute_front(every_t, TOL))
    assert _rounded(tuple(o.fitness for o in outs) for _, outs, _ in exact.members) == truth
    assert _rounded(vecs) == truth  # this budget finds the whole front (119 of 125 designs)


@pytest.mark.slow
def test_two_state_10x3_beam_front_reports_per_state_rms():
    states = [parse_state(s) for s in TARGETS]
    rq = DesignRequest.resolve(
        "quarter_circle", DesignOptions(nodes=31, method="ea", generations=4, population=16, seed=1)
    )
    assert (rq.beam.voxels, rq.beam.layers) == (10, 3)
    front = pareto_front(rq, states)
    vecs = [tuple(o.fitness for o in outs) for _, outs, _ in front.members]
    assert len(vecs) >= 1
    evaluated = [tuple(v) for v in front.evaluated]
    for v in vecs:
        assert not any(dominates(w, v, TOL) for w in evaluated)
    lv, outs, w = front.members[0]
    d = Design(beam=rq.beam, levels=lv, field=rq.field)
    for k, (st, tname) in enumerate(zip(states, ("quarter_circle", "half_circle"))):
        from design.targets import paper_target

        sh = predict(d, 31, st.magnitude_mT, st.field_angle_deg)
        rms = fitness(paper_target(tname, 50.0), sh.solution.x_m, sh.solution.y_m, sh.solution.converged, 50.0)[0]
        assert outs[k].fitness == rms and outs[k].measured_mm == pytest.approx(rms * 50.0)
    assert w == pytest.approx(sum(vecs[0]))


@pytest.mark.slow
def test_pareto_cli_writes_the_front_json_and_png(tmp_path, capsys):
    out, png = tmp_path / "front.json", tmp_path / "front.png"
    code = main([
        "design", "quarter_circle", "--voxels", "2", "--layers", "1", "--nodes", "21", "--state", STATES[0],
        "--state", STATES[1], "--pareto", "-o", str(out), "--plot", str(png),
    ])  # fmt: skip
    stdout, err = capsys.readouterr()
    assert code == 0, err
    data = json.loads(out.read_text())
    assert data["pareto"] and data["method"] == "exhaustive" and data["evaluations"] == 9
    assert len(data["front"]) >= 1 and "Pareto front" in stdout and f"wrote {out}" in stdout
    assert all(len(m["states"]) == 2 for m in data["front"])
    assert png.read_bytes().startswith(b"\x89PNG")
    # three states: no front picture (one line, exit 2, nothing written)
    code = main([
        "design", "quarter_circle", "--voxels", "2", "--layers", "1", "--nodes", "21", "--state", STATES[0],
        "--state", STATES[1], "--state", STATES[1], "--pareto", "-o", str(tmp_path / "f3.json"), "--plot",
        str(tmp_path / "f3.png"),
    ])  # fmt: skip
    _, err = capsys.readouterr()
    assert code == 2 and "exactly two states" in err and not (tmp_path / "f3.json").exists()
