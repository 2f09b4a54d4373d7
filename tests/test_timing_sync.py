"""Time-model gaps (issue 10, item 11): Klipper's minimum_cruise_ratio and the fixed delay after syncs.

minimum_cruise_ratio is checked against a hand-computed move here and against Klipper's planner in
tests/test_timing_klipper.py; ratio 0 against the estimator as committed before the option existed. sync_delay_s is checked by counting restarts by hand, and estimate against
the machine model (its own planner, run line by line on the program text) on every shipped profile.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from design.designfile import load_design
from fab.compiler import compile_job
from fab.emit import emit_program
from fab.errors import BadInput
from fab.printers.machine import Machine
from fab.profiles import Axis, Motion, load_profile, profile_to_dict, shipped_profiles
from fab.timing import estimate, estimate_moves
from fab.toolpath import NO_PROV, DispenseOff, DispenseOn, Dwell, Print, Toolpath, Travel

ROOT = Path(__file__).resolve().parent.parent
FAST = Axis(min_mm=0, max_mm=500, max_speed_mm_s=1000.0, max_accel_mm_s2=1e6)


def motion(**kw) -> Motion:
    base = dict(x=FAST, y=FAST, z=FAST, max_accel_mm_s2=1000.0, junction="deviation")
    base.update(kw)
    return Motion(**base)


def _path(points, feeds):
    p = np.asarray(points, float)
    p3 = np.hstack([p, np.zeros((len(p), 1))])
    return p3[:-1], p3[1:], np.asarray(feeds, float)


# ---------------------------------------------------------------- minimum_cruise_ratio


def test_short_move_cruise_is_capped_by_hand():
    """2 mm from rest to rest, a = 1000 mm/s^2, feed 100 mm/s. Plain: a triangle peaking at
    v^2 = a d, t = 2 sqrt(d/a). Ratio 0.5: cruise v^2 = a (1 - 0.5) d = 1000 (mm/s)^2, so it
    accelerates over d/4, cruises d/2, brakes d/4: t = 2 (d/4)/(v/2) + (d/2)/v = 1.5 d / v."""
    s, e, f = _path([(0, 0), (2, 0)], [100.0])
    plain = estimate_moves(s, e, f, motion())
    capped = estimate_moves(s, e, f, motion(minimum_cruise_ratio=0.5))
    assert plain.total_s == pytest.approx(2 * math.sqrt(2.0 / 1000.0), rel=1e-12)
    v = math.sqrt(1000.0 * 0.5 * 2.0)
    assert capped.total_s == pytest.approx(1.5 * 2.0 / v, rel=1e-12)
    assert capped.v_peak_mm_s[0] == pytest.approx(v, rel=1e-12)
    # a long move reaches its feed either way: the cap does not bind
    s, e, f = _path([(0, 0), (100, 0)], [10.0])
    assert estimate_moves(s, e, f, motion(minimum_cruise_ratio=0.5)).total_s == pytest.approx(
        estimate_moves(s, e, f, motion()).total_s, rel=1e-15
    )


STEPS = st.lists(
    st.tuples(st.floats(0.05, 20.0), st.floats(-math.pi, math.pi), st.floats(2.0, 300.0)),
    min_size=1,
    max_size=25,
)


def _random_path(steps):
    pts, feeds, x, y, h = [(0.0, 0.0)], [], 0.0, 0.0, 0.0
    for d, turn, feed in steps:
        h += turn * 0.5
        x, y = x + d * math.cos(h), y + d * math.sin(h)
        pts.append((x, y))
        feeds.append(feed)
    return _path(pts, feeds)


@functools.cache
def _committed_source() -> str | None:
    src = subprocess.run(
        ["git", "show", "05e86ac:fab/timing.py"], cwd=ROOT, capture_output=True, text=True, check=False
    )
    return src.stdout if src.returncode == 0 else None


@functools.cache
def _load_committed() -> types.ModuleType | None:
    src = _committed_source()
    if src is None:
        return None
    mod = types.ModuleType("timing_before_i10")
    sys.modules[mod.__name__] = mod  # dataclasses look their module up
    exec(compile(src, "timing_before_i10", "exec"), mod.__dict__)
    return mod


def _committed_timing():
    """fab/timing.py as committed before minimum_cruise_ratio and sync_delay_s existed."""
    mod = _load_committed()
    if mod is None:
        pytest.skip("the pre-change commit is not in this checkout")
    return mod


@settings(max_examples=40, deadline=None)
@given(STEPS)
def test_ratio_zero_and_no_delay_are_the_old_times_but_near_straight_or_u_turn(steps):
    """Ratio 0 and no delay give the old times, except that the 0.999999 clamps current Klipper
    dropped (847331260) are gone: a junction within them may only get faster."""
    old = _committed_timing()
    s, e, f = _random_path(steps)
    m = motion()
    new_t, old_t = estimate_moves(s, e, f, m).time_s, old.estimate_moves(s, e, f, m).time_s
    d = e - s
    u = d / np.linalg.norm(d, axis=1)[:, None]
    clamped = (np.abs((u[1:] * u[:-1]).sum(axis=1)) > 0.999999).any()
    if clamped:
        assert new_t.sum() <= old_t.sum() * (1 + 1e-12)
    else:
        assert new_t == pytest.approx(old_t, rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("name", ["simulated", "aerotech-a3200-dual"])
def test_unchanged_profiles_give_exactly_the_old_estimate(name):
    old = _committed_timing()
    pr = load_profile(name)
    tp = compile_job([load_design(ROOT / "examples/quarter_circle_5mm/design.yaml")], pr, policy="auto")
    assert estimate(tp, pr).total_s == pytest.approx(old.estimate(tp, pr).total_s, rel=1e-12)


# ---------------------------------------------------------------- sync_delay_s


def _hand_toolpath():
    ops = (
        Travel((10.0, 10.0, 0.3), 20.0, "travel", NO_PROV),  # first move: from rest (1)
        DispenseOn(0, NO_PROV),
        Dwell(0.3, "start_flow", NO_PROV),
        Print((10.0, 10.0, 0.3), (15.0, 10.0, 0.3), 5.0, 0, "magnetic", 1, NO_PROV),  # after a stop (2)
        Print((15.0, 10.0, 0.3), (15.0, 11.0, 0.3), 5.0, 0, "magnetic", 1, NO_PROV),  # blends
        Dwell(0.0, "other", NO_PROV),  # a fab/sync.py sync
        Print((15.0, 11.0, 0.3), (10.0, 11.0, 0.3), 5.0, 0, "magnetic", 1, NO_PROV),  # after a stop (3)
        DispenseOff(0, NO_PROV),
        Travel((10.0, 11.0, 1.3), 5.0, "lift", NO_PROV),  # after a stop (4)
    )
    return Toolpath(ops, "marlin-pneumatic", (), (0.0, 0.0, 0.0), 0, {})


def _with_delay(pr, delay):
    return dataclasses.replace(pr, motion=dataclasses.replace(pr.motion, sync_delay_s=delay))


def test_sync_delay_counted_by_hand_in_estimate_and_machine():
    """Four restarts from rest (the first move, after the valve-on dwell, after the zero dwell,
    after the valve off): 4 x 0.1 s, in the estimate's "sync delays" and on the machine's clock."""
    pr = load_profile("marlin-pneumatic")
    tp = _hand_toolpath()
    a, b = estimate(tp, _with_delay(pr, 0.1)), estimate(tp, _with_delay(pr, 0.0))
    assert a.total_s - b.total_s == pytest.approx(0.4, abs=1e-12)
    assert a.sync_delays_s == pytest.approx(0.4, abs=1e-12) and b.sync_delays_s == 0.0
    assert sum(a.breakdown().values()) == pytest.approx(a.total_s, rel=1e-12)
    assert sum(row["sync_delays_s"] for row in a.by_layer_breakdown_s.values()) == pytest.approx(0.4)
    clocks = []
    for delay in (0.1, 0.0):
        p = _with_delay(pr, delay)
        lines = emit_program(tp, p, design_name="t")
        m = Machine(p, require_homing=False)
        m.position_mm = (0.0, 0.0, 0.0)
        for line in lines[9 + len(p.dialect.start) : len(lines) - len(p.dialect.end)]:
            m.execute(line)
        clocks.append(m.clock_s)
    assert clocks[0] - clocks[1] == pytest.approx(0.4, abs=1e-9)
    assert clocks[0] == pytest.approx(a.total_s, rel=1e-9)


def _machine_clock(pr, lines):
    m = Machine(pr)
    for ln in lines:
        m.execute(ln)
        if m.paused_for_operator is not None:
            m.resume_operator()
    return m.clock_s


PROGRAMS = {
    "q10": ROOT / "examples/quarter_circle_10mm/design.yaml",
    "q5": ROOT / "examples/quarter_circle_5mm/design.yaml",
    "q1": ROOT / "tests/data/quarter_circle_1mm.yaml",  # voxfab design quarter_circle --voxel-length-mm 1
    "inchworm": ROOT / "examples/inchworm/design.yaml",
}
CASES = [
    pytest.param(name, prog, klipper, marks=[] if prog == "q5" else [pytest.mark.slow])
    for name in shipped_profiles()
    for prog in PROGRAMS
    for klipper in (False, True)
]


@pytest.mark.parametrize(("name", "prog", "klipper"), CASES)
def test_estimate_and_machine_within_half_a_percent(name, prog, klipper):
    """Each program compiled for each shipped profile, with its own motion settings and with
    Klipper's (minimum_cruise_ratio 0.5, 0.25 s after each sync): the machine model's clock, line by
    line on the program text, against the estimate less the allowances the program does not command
    (operator swaps, tool_change_s). Issue 10 asks 0.5 %; measured under 0.01 % (docs/profiles.md)."""
    pr = load_profile(name)
    if klipper:
        pr = dataclasses.replace(
            pr, motion=dataclasses.replace(pr.motion, minimum_cruise_ratio=0.5, sync_delay_s=0.25)
        )
    tp = compile_job([load_design(PROGRAMS[prog])], pr, policy="auto")
    est = estimate(tp, pr)
    clock = _machine_clock(pr, emit_program(tp, pr, design_name="q"))
    expected = est.total_s - est.operator_s - est.tool_changes_s
    assert clock == pytest.approx(expected, rel=1e-3), (clock, expected)
    if pr.motion.sync_delay_s:
        assert est.sync_delays_s == pytest.approx(pr.motion.sync_delay_s * (est.stops + 1), rel=1e-12)


@pytest.mark.parametrize("name", ["simulated", "aerotech-a3200-dual"])
def test_machine_stops_at_a_tool_change_as_the_estimate_does(name):
    """Both two-tool profiles change tools in the 5 mm quarter circle: the machine's clock grows by
    the delay once per restart from rest, the estimator's count (stops + 1) that includes the tool
    change; and the program's moves around the change are planned as two segments."""
    pr = load_profile(name)
    tp = compile_job([load_design(PROGRAMS["q5"])], pr, policy="auto")
    assert any(type(op).__name__ == "ToolChange" for op in tp.ops)
    clocks = [
        _machine_clock(_with_delay(pr, d), emit_program(tp, _with_delay(pr, d), design_name="q"))
        for d in (0, 1)
    ]
    assert clocks[1] - clocks[0] == pytest.approx(estimate(tp, _with_delay(pr, 1.0)).stops + 1, abs=1e-6)


def test_marlin_profile_carries_marlins_delay():
    assert load_profile("marlin-pneumatic").motion.sync_delay_s == pytest.approx(0.1)
    assert load_profile("simulated").motion.sync_delay_s == 0.0
    assert load_profile("simulated").motion.minimum_cruise_ratio == 0.0


@pytest.mark.parametrize(
    ("key", "value", "words"),
    [
        ("minimum_cruise_ratio", 1.0, "minimum_cruise_ratio must be in [0, 1)"),
        ("minimum_cruise_ratio", -0.1, "minimum_cruise_ratio"),
        ("sync_delay_s", -0.1, "sync_delay_s must be >= 0"),
        ("sync_delay_s", "soon", "sync_delay_s"),
    ],
)
def test_bad_values_name_the_key(tmp_path, key, value, words):
    d = profile_to_dict(load_profile("simulated"))
    d["motion"][key] = value
    path = tmp_path / "p.yaml"
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    with pytest.raises(BadInput, match=words.replace("[", r"\[").replace(")", r"\)")):
        load_profile(str(path))
