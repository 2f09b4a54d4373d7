"""`voxfab evaluate` of a multi-state design reports every state, each as a plain prediction at that
state's field gives it (a second code path: design.evaluate.predict, not the states evaluator)."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from design.designfile import load_design
from design.evaluate import evaluate
from fab.cli import app

TROT = Path(__file__).resolve().parents[1] / "examples" / "dog_trot" / "trot" / "front.yaml"


def test_every_state_is_reported_and_matches_a_prediction_at_its_field():
    d = load_design(TROT)
    ev = evaluate(d, TROT)
    states = ev.report["states"]
    assert [s["state"] for s in states] == list(range(1, len(d.states) + 1)) and len(states) == 2
    for st, rep in zip(d.states, states):
        b, ang = st.field_mT, st.angle_deg
        one = evaluate(d, TROT, field_mT=abs(b), field_angle_deg=ang + (180.0 if b < 0 else 0.0))
        assert "states" not in one.report  # another field given: the one prediction asked for
        assert rep["tip_x_mm"] == pytest.approx(one.report["tip_x_mm"], abs=1e-6)
        assert rep["tip_y_mm"] == pytest.approx(one.report["tip_y_mm"], abs=1e-6)
    assert [s["satisfied"] for s in states] == [True, True]  # lifts >= 1 mm, then lies within 0.3 mm


def test_the_cli_prints_a_line_per_state():
    res = CliRunner().invoke(app, ["evaluate", str(TROT)])
    assert res.exit_code == 0, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip().startswith("state ")]
    assert len(lines) == 2 and "clearance>=1mm" in lines[0] and "met" in lines[1]
