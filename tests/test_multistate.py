"""Multi-state design (design.states, design.multistate): the mirror theorem through the rod model, the
constraint scores against shapes measured independently, a one-state design against today's code
path bit for bit, the design file's `states`, the states file and `--state` parsing."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from design.designfile import Beam, Design, Field, design_to_yaml, load_design, save_design
from design.evaluate import predict
from design.multistate import StatesEvaluator, design_states, field_relation, mirror_pairs, resolve_states
from design.request import DesignOptions, DesignRequest, design
from design.rod import RodProblem, solve
from design.search import SearchSettings, search
from design.states import Goal, State, StatesError, load_states, parse_state, states_to_yaml
from design.targets import paper_target
from fab.cli import main

ROOT = Path(__file__).resolve().parent.parent


def _wall(text: str) -> str:
    return re.sub(r'("?wall_s"?: )[0-9.e+-]+', r"\1T", text)


# ------------------------------------------------------------------------------------------------
# the mirror theorem


def _shapes(levels: np.ndarray, layers: int, b_mT: float, angle_deg: float, length_mm: float = 50.0):
    beam = Beam(length_mm=length_mm, voxel_length_mm=length_mm / levels.shape[1], layers=layers)
    d = Design(beam=beam, levels=(0,) * levels.shape[1], field=Field(b_mT, angle_deg))
    sol = solve(RodProblem.from_design(d, nodes=41), levels / layers)
    return sol.x_m * 1e3, sol.y_m * 1e3, sol.converged


@pytest.mark.parametrize("angle", [90.0, 30.0, 135.0, 171.0])
def test_mirrored_field_gives_the_mirrored_shape_for_random_designs(angle):
    """Fields at phi and -phi (and +B at 90 deg against -B at 90 deg, i.e. -90): every design's
    centreline is the mirror image (x equal, y negated) to solver precision, so the clearance is equal."""
    rng = np.random.default_rng(int(angle))
    lv = rng.integers(-3, 4, size=(40, 10))
    x1, y1, c1 = _shapes(lv, 3, 30.0, angle)
    x2, y2, c2 = _shapes(lv, 3, 30.0, -angle)
    both = c1 & c2
    assert both.sum() >= 30 and np.array_equal(c1, c2)
    assert np.max(np.abs(x1[both] - x2[both])) < 1e-9 * 50
    assert np.max(np.abs(y1[both] + y2[both])) < 1e-9 * 50
    assert np.max(np.abs(y1[both])) > 1.0  # real shapes, not straight beams


def test_reversed_field_at_an_angle_breaks_the_mirror():
    """+B and -B at 30 deg are not mirror images: the clearances of random designs differ."""
    rng = np.random.default_rng(3)
    lv = rng.integers(-2, 3, size=(30, 6))
    x1, _, c1 = _shapes(lv, 2, 75.0, 30.0, 20.0)
    x2, _, c2 = _shapes(lv, 2, 75.0, 210.0, 20.0)
    ok = c1 & c2
    assert np.median(np.abs(x1[ok, -1] - x2[ok, -1])) > 0.1
    assert field_relation(parse_state("field=75,angle=30,goal=flat<=1"), parse_state("field=-75,angle=30,goal=flat<=1")) is None


def test_field_relation_and_mirror_pairs():
    up = parse_state("field=75mT,angle=90deg,goal=clearance>=1mm")
    down = parse_state("field=-75mT,angle=90deg,goal=flat<=0.3mm")
    assert field_relation(up, down) == "mirror"
    assert field_relation(up, parse_state("field=75mT,angle=-90deg,goal=flat<=1")) == "mirror"
    assert field_relation(up, parse_state("field=0.075T,angle=90,goal=flat<=1")) == "same"
    beam = DesignRequest.resolve("dog_front").beam
    from design.designfile import Material

    pairs = mirror_pairs([up, down], [None, None], beam, Material(), "cantilever")
    assert pairs == [(0, 1, "mirror")]
    # two clearances need no difference (the stricter serves both); gravity breaks the theorem
    up2 = parse_state("field=-75mT,angle=90deg,goal=clearance>=2mm")
    assert mirror_pairs([up, up2], [None, None], beam, Material(), "cantilever") == []
    grav = Material(gravity=True, density_kg_m3=2400.0)
    assert mirror_pairs([up, down], [None, None], beam, grav, "cantilever") == []
    # mirrored tip goals are what the mirror gives: no warning; the same tip under both is a conflict
    t1 = parse_state("field=75,angle=90,goal=tip(15,5)mm")
    assert mirror_pairs([t1, parse_state("field=-75,angle=90,goal=tip(15,-5)mm")], [None, None], beam, Material(), "cantilever") == []
    assert mirror_pairs([t1, parse_state("field=-75,angle=90,goal=tip(15,5)mm")], [None, None], beam, Material(), "cantilever")


# ------------------------------------------------------------------------------------------------
# scores against independently measured shapes


def test_constraint_scores_and_verdicts_match_measured_shapes():
    rq = DesignRequest.resolve("dog_front", DesignOptions(nodes=41))
    L = rq.beam.length_mm
    states = [
        parse_state("field=75,angle=30,goal=clearance>=1mm"),
        parse_state("field=-75,angle=30,goal=clearance<=0.2mm"),
        parse_state("field=40,angle=90,goal=flat<=0.3mm"),
        parse_state("field=40,angle=90,goal=tip(15,8)mm,tol=1mm"),
    ]
    rs, ts, _ = resolve_states(states, rq.beam, "cantilever")
    ev = StatesEvaluator(rs, ts, rq.beam, rq.material, "cantilever", 41)
    designs = [(0,) * 6, (1, 0, -1, 2, -2, 2), (-2, -2, -2, 2, -2, 0), (2, 2, 2, 2, 2, 2)]
    batch = ev.measure(np.array(designs))
    for p, lv in enumerate(designs):
        d = Design(beam=rq.beam, levels=lv, field=Field(75.0, 90.0))
        for k, st in enumerate(rs):
            sh = predict(d, 41, st.magnitude_mT, st.field_angle_deg)
            x, y = sh.x_mm, sh.y_mm
            g = st.goal
            if g.kind == "clearance":
                meas, short = L - x[-1], g.clearance_min_mm - (L - x[-1])
            elif g.kind == "clearance_max":
                meas, short = L - x[-1], (L - x[-1]) - g.clearance_max_mm
            elif g.kind == "flat":
                meas = max(abs(v) for v in y)
                short = meas - g.flat_max_mm
            else:
                meas = math.dist((x[-1], y[-1]), g.tip_mm)
                short = meas - g.tip_tolerance_mm
            assert batch.measured_mm[p, k] == pytest.approx(meas, abs=1e-9)
            assert batch.score[p, k] == pytest.approx(max(0.0, short) / L, abs=1e-12)
            assert bool(batch.satisfied[p, k]) == (short <= 0)
    # the straight beam, by hand: clearance 0, flat 0, tip at (L, 0)
    assert batch.measured_mm[0].tolist() == pytest.approx([0.0, 0.0, 0.0, math.hypot(L - 15, 8)], abs=1e-12)


# ------------------------------------------------------------------------------------------------
# a one-state design is today's


def _one_state_search(rq: DesignRequest) -> tuple:
    st = State(field_mT=rq.field.magnitude_mT, angle_deg=rq.field.angle_deg, goal=Goal(target=rq.target.spec))
    ev = StatesEvaluator([st], [rq.target], rq.beam, rq.material, rq.boundary, rq.settings.nodes, rq.support)
    mine = search(None, rq.beam, rq.material, rq.field, rq.boundary, rq.settings, support=rq.support, evaluator=ev)
    ref = search(rq.target, rq.beam, rq.material, rq.field, rq.boundary, rq.settings, support=rq.support)
    return mine, ref


@pytest.mark.slow
@pytest.mark.parametrize(
    "target, options",
    [
        ("quarter_circle", {"voxel_length_mm": 10.0}),
        ("dog_front", {}),
        ("quarter_circle", {"voxel_length_mm": 5.0, "method": "ea", "generations": 3, "population": 12, "seed": 4}),
    ],
)
def test_one_state_through_the_multistate_evaluator_is_bit_for_bit_todays(target, options):
    rq = DesignRequest.resolve(target, DesignOptions(nodes=21, **options))
    mine, ref = _one_state_search(rq)
    assert mine.levels == ref.levels and mine.fitness == ref.fitness  # exact, not approx
    assert mine.hall_of_fame == ref.hall_of_fame and mine.history[-1].best == ref.history[-1].best
    assert [h.best for h in mine.history] == [h.best for h in ref.history]
    assert mine.evaluations == ref.evaluations and mine.fitness_mode == ref.fitness_mode


def test_one_state_design_writes_todays_file(tmp_path):
    rq = DesignRequest.resolve("dog_front", DesignOptions(nodes=41, voxels=3))
    st = parse_state("field=75mT,angle=90deg,goal=target", default_target="dog_front")
    mine, ref = design_states(rq, [st]), design(rq)
    assert mine.design.levels == ref.design.levels and mine.design.fitness == ref.design.fitness
    assert mine.design.states is None
    assert _wall(design_to_yaml(mine.design)) == _wall(design_to_yaml(ref.design))


def test_one_state_cli_writes_the_file_plain_design_writes(tmp_path, capsys):
    argv = ["design", "dog_front", "--voxels", "2", "--nodes", "21"]
    assert main([*argv, "-o", str(tmp_path / "plain.yaml")]) == 0
    assert main([*argv, "--state", "field=75mT,angle=90deg,goal=target", "-o", str(tmp_path / "one.yaml")]) == 0
    capsys.readouterr()
    assert _wall((tmp_path / "one.yaml").read_text()) == _wall((tmp_path / "plain.yaml").read_text())


def test_a_file_without_states_loads_and_writes_as_today(tmp_path):
    for path in sorted((ROOT / "examples").rglob("*.yaml")):
        if path.name.startswith("states") or path.name == "body.yaml":
            continue
        if path.read_text().startswith(("# voxfab measurements file", "# voxfab material file")):
            continue  # examples/calibration/: not design files (docs/calibration.md)
        d = load_design(path)  # examples/dog_trot/trot/ holds two-state designs: they round-trip too
        assert (d.states is None) == ("\nstates:" not in path.read_text()), path
        assert design_to_yaml(d) == path.read_text(), path


# ------------------------------------------------------------------------------------------------
# the design file, the states file, the shorthand


@pytest.mark.slow
def test_two_state_design_file_round_trip_and_json(tmp_path, capsys):
    out, png = tmp_path / "leg.yaml", tmp_path / "states.png"
    code = main([
        "design", "dog_front", "--voxels", "3", "--nodes", "41", "--state", "field=75mT,angle=90deg,goal=clearance>=1mm,name=lift",
        "--state", "field=-75mT,angle=90deg,goal=flat<=0.3mm", "-o", str(out), "--plot", str(png), "--json",
    ])  # fmt: skip
    stdout, err = capsys.readouterr()
    assert code == 0, err
    import json

    js = json.loads(stdout)
    assert [s["state"] for s in js["states"]] == [1, 2] and js["mirror_pairs"] == [[1, 2, "mirror"]]
    assert any("mirror images" in w for w in js["warnings"]) and err.count("mirror images") == 1
    d = load_design(out)
    assert d.states is not None and len(d.states) == 2 and d.states[0].name == "lift"
    assert d.fitness == pytest.approx(sum(s["weighted"] for s in js["states"]), abs=1e-15)
    for s, st in zip(js["states"], d.states):
        assert (s["fitness"], s["satisfied"], s["measured_mm"]) == (st.fitness, st.satisfied, st.measured_mm)
    # mirror: the same clearance in both states
    assert js["states"][0]["tip_x_mm"] == pytest.approx(js["states"][1]["tip_x_mm"], abs=1e-9)
    from design.multistate import evaluate_states

    again = evaluate_states(d, nodes=41)  # the file's levels measured again under each state
    assert [o.measured_mm for o in again] == pytest.approx([s["measured_mm"] for s in js["states"]], abs=1e-9)
    save_design(d, tmp_path / "again.yaml")
    assert (tmp_path / "again.yaml").read_text() == out.read_text()
    assert png.read_bytes().startswith(b"\x89PNG")


def test_states_file_round_trip_and_shorthand_equivalence(tmp_path):
    states = (
        parse_state("field=75mT,angle=10deg,goal=clearance>=1mm,name=lift"),
        parse_state("field=-0.075T,angle=10,goal=clearance<=0.2,weight=2"),
        parse_state("field=40,goal=tip(15, 5)mm,tol=0.25mm"),
        parse_state("field=40,goal=target:quarter_circle<=0.02"),
    )
    assert states[1].field_mT == -75.0 and states[1].weight == 2.0
    assert states[1].field_angle_deg == -170.0 and states[2].goal.tip_tolerance_mm == 0.25
    p = tmp_path / "s.yaml"
    p.write_text(states_to_yaml(states, "x"))
    sf = load_states(p)
    assert sf.states == states and sf.name == "x"


@pytest.mark.parametrize(
    "spec, needle",
    [
        ("field=75,goal=wings", "goal: expected"),
        ("field=up,goal=flat<=1", "field: expected a number"),
        ("angle=90,goal=flat<=1", "field= is required"),
        ("field=75,goal=flat<=1,colour=red", "unknown key 'colour'"),
        ("field=75,goal=flat<=-1", "flat_max_mm must be a number >= 0"),
        ("field=75,goal=flat<=1,tol=1", "tol= applies to a tip goal only"),
        ("field=75,goal=flat<=1,weight=-1", "weight must be >= 0"),
        ("field=1e9,goal=flat<=1", "beyond"),
        ("field=75,field=3,goal=flat<=1", "field is given twice"),
    ],
)
def test_bad_state_is_one_line_naming_the_option(spec, needle):
    with pytest.raises(StatesError) as exc:
        parse_state(spec)
    msg = str(exc.value)
    assert msg.startswith(f"--state {spec!r}: ") and needle in msg and "\n" not in msg


@pytest.mark.parametrize(
    "content, needle",
    [
        ("format: voxfab-states\nversion: 1\nstates: []\n", "at least one state"),
        ("format: voxfab-states\nversion: 1\nstates:\n- {field_mT: 75, goal: {flat_max_mm: 1}, colour: 1}\n", "colour"),
        ("format: voxfab-states\nversion: 1\nstates:\n- {field_mT: 75, goal: {flat_max_mm: 1}, fitness: 0}\n", "a result"),
        ("format: voxfab-states\nversion: 1\nstates:\n- {field_mT: 75, goal: {}}\n", "exactly one of"),
        ("format: other\nversion: 1\nstates:\n- {field_mT: 75, goal: {flat_max_mm: 1}}\n", "format"),
        ("states: [", "not valid YAML"),
    ],
)
def test_bad_states_file_is_one_line(tmp_path, content, needle):
    p = tmp_path / "s.yaml"
    p.write_text(content)
    with pytest.raises(StatesError) as exc:
        load_states(p)
    assert needle in str(exc.value) and str(p) in str(exc.value) and "\n" not in str(exc.value)


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--state", "field=75,goal=nope"], "--state 'field=75,goal=nope': goal"),
        (["--state", "field=75,goal=clearance>=50mm"], "beyond 2 L"),
        (["--state", "field=75,goal=tip(30,0)mm"], "farther than L"),
        (["--state", "field=75,goal=flat<=1", "--pareto"], "-o"),
        (["--pareto"], "--pareto: needs the states"),
        (["--states", "missing.yaml"], "no such file"),
        (["--state", "field=75,goal=target:nowhere.csv"], "nowhere.csv"),
    ],
)
def test_design_cli_bad_states_exit_2_nothing_written(tmp_path, capsys, monkeypatch, argv, needle):
    monkeypatch.chdir(tmp_path)
    code = main(["design", "dog_front", "--voxels", "2", "--nodes", "21", *argv, "-o", "d.yaml"])
    _, err = capsys.readouterr()
    assert code == 2 and needle in err and len(err.strip().splitlines()) == 1, err
    assert list(tmp_path.iterdir()) == []


def test_shipped_dog_states_files_load():
    files = sorted((ROOT / "examples" / "dog_trot").glob("states*.yaml"))
    assert files
    rq = DesignRequest.resolve("dog_front")
    for f in files:
        sf = load_states(f)
        resolve_states(sf.states, rq.beam, "cantilever", f.parent)
        assert len(sf.states) == 2


def test_target_goal_scores_as_the_fitness_module():
    """A target state's score is design.fitness's RMS/L for the same shapes (the same numbers)."""
    from design.fitness import fitness

    rq = DesignRequest.resolve("quarter_circle", DesignOptions(nodes=41, voxel_length_mm=10.0))
    st = parse_state("field=40,angle=90,goal=target:quarter_circle")
    rs, ts, _ = resolve_states([st], rq.beam, "cantilever")
    ev = StatesEvaluator(rs, ts, rq.beam, rq.material, "cantilever", 41)
    lv = np.array([[0, 0, 0, 0, 1], [1, 1, 0, 0, 0]])
    sol = solve(ev.problems[0], lv / 3)
    ref = fitness(paper_target("quarter_circle", 50.0), sol.x_m, sol.y_m, sol.converged, 50.0)
    assert np.array_equal(ev.measure(lv).score[:, 0], ref)
    assert SearchSettings().chosen_method(rq.beam) == "exhaustive"
