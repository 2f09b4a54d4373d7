"""How far to trust a prediction (design/trust.py): the N against 2N - 1 node estimate on both sides
of its 1e-3 L threshold, checked against a much finer mesh, and the fold check on a design found
near a fold (and the same levels at the paper's field, which are not)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from design import rod
from design.designfile import load_design
from design.evaluate import evaluate
from design.request import DesignOptions, DesignRequest, design
from design.trust import DISCRETISATION_WARN_L, assess, assess_levels, discretisation_L, summary_line

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
QC10 = EXAMPLES / "quarter_circle_10mm" / "design.yaml"  # 5 voxels x 3 layers, 50 mm, 40 mT


def _problem(field_mT: float | None = None, nodes: int = 101) -> rod.RodProblem:
    return rod.RodProblem.from_design(load_design(QC10), nodes, field_mT=field_mT)


@pytest.mark.parametrize("example", ["quarter_circle_10mm", "parabola", "cosine"])
def test_the_paper_designs_at_40_mT_are_under_the_threshold(example):
    d = load_design(EXAMPLES / example / "design.yaml")
    t = assess_levels(rod.RodProblem.from_design(d, 101), d.levels, d.beam.layers)
    assert t.discretisation_L is not None and t.discretisation_L < 0.5 * DISCRETISATION_WARN_L
    assert not t.branch_sensitive and t.warnings == () and t.fine_nodes == 201


@pytest.mark.slow
def test_a_stiff_load_warns_and_the_estimate_tracks_a_fine_mesh():
    """q = 29,000 (a uniform beam at 10 T): the issue's 2.4e-3 L error at N = 101 against a fine mesh.
    N against 2N - 1 (second order: 3/4 of N's own error) is 1.8e-3 L, past the threshold; at
    q = 2,900 it is 5.5e-4 L, under it."""
    p = _problem(10_000.0)
    assert p.q_full == pytest.approx(29_143, rel=1e-3)
    m = np.ones(5)
    est, fine_n = discretisation_L(p, m)
    ref = rod.solve(dataclasses.replace(p, nodes=801), m[None])  # every 8th node is one of N = 101
    c = rod.solve(p, m[None])
    true = np.max(np.hypot(c.x_m[0] - ref.x_m[0, ::8], c.y_m[0] - ref.y_m[0, ::8])) / p.length_m
    assert true == pytest.approx(2.4e-3, rel=0.05)
    assert est == pytest.approx(0.75 * true, rel=0.05)  # Richardson, h against h/2
    t = assess(p, m)
    assert t.discretisation_L > DISCRETISATION_WARN_L and len(t.warnings) == 1
    assert "coarse" in t.warnings[0] and "differ by 0.0018 L (> 0.001 L)" in t.warnings[0]
    under = assess(_problem(1_000.0), m)
    assert under.discretisation_L < DISCRETISATION_WARN_L and under.warnings == ()
    fine = assess(dataclasses.replace(p, nodes=201), m)  # more nodes: under the threshold again
    assert fine.discretisation_L < DISCRETISATION_WARN_L and fine.warnings == ()


@pytest.mark.slow
def test_a_design_near_a_fold_is_flagged_and_the_paper_field_is_not():
    """[3, 3, 3, -1, 3] at 150 mT (found among 600 random designs): the default and a 200-step ramp
    end 0.44 L apart at the tip; at 40 mT they agree to 1e-12 L."""
    lv = np.array([3, 3, 3, -1, 3])
    for field, folded in ((150.0, True), (40.0, False)):
        p = _problem(field)
        a, b = rod.solve(p, lv[None] / 3), rod.solve(p, lv[None] / 3, steps=200)
        assert a.converged[0] and b.converged[0]
        tip_gap = np.hypot(a.x_m[0, -1] - b.x_m[0, -1], a.y_m[0, -1] - b.y_m[0, -1]) / p.length_m
        assert bool(tip_gap > 0.1) is folded
        t = assess_levels(p, lv, 3)
        assert t.branch_sensitive is folded
        assert any("near a fold" in w for w in t.warnings) is folded


def test_evaluate_reports_trust_and_its_warnings():
    d = load_design(QC10)
    ev = evaluate(d, QC10)
    assert ev.report["trust"]["discretisation_L"] < DISCRETISATION_WARN_L
    assert [w for w in ev.warnings if "gravity is off" not in w] == []  # nothing of trust
    assert summary_line(ev.report["trust"]).startswith("trust: 101 against 201 nodes differ by")
    folded = evaluate(dataclasses.replace(d, levels=(3, 3, 3, -1, 3)), QC10, field_mT=150.0)
    assert folded.report["trust"]["branch_sensitive"] is True
    assert any("near a fold" in w for w in folded.warnings) and folded.warnings == tuple(folded.report["warnings"])


def test_design_records_trust_in_its_search_block_json_and_text():
    rq = DesignRequest.resolve("dog_front", DesignOptions(voxels=3, nodes=41))
    result = design(rq)
    trust = result.design.search["trust"]
    assert trust["nodes"] == 41 and trust["fine_nodes"] == 81 and trust["branch_sensitive"] is False
    assert trust["discretisation_L"] == result.summary("d.yaml", [])["trust"]["discretisation_L"]
    assert "trust: 41 against 81 nodes" in result.text("d.yaml", [])
    assert result.warnings == rq.warnings + tuple(trust["warnings"])
