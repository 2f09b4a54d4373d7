"""Print-time estimator: hand-computed cases, an independent time-stepped simulator, breakdowns."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fab.errors import BadInput
from fab.profiles import Axis, Motion, load_profile
from fab.timing import estimate, estimate_moves
from fab.toolpath import (
    BeamPlacement,
    Comment,
    DispenseOff,
    DispenseOn,
    Dwell,
    OperatorPause,
    Print,
    Provenance,
    ToolChange,
    Toolpath,
    Travel,
)

FAST = Axis(min_mm=0, max_mm=500, max_speed_mm_s=1000.0, max_accel_mm_s2=1e6)


def motion(**kw) -> Motion:
    base = dict(x=FAST, y=FAST, z=FAST, max_accel_mm_s2=1000.0, junction="deviation")
    base.update(kw)
    return Motion(**base)


def one(start, end, feed, m):
    return estimate_moves(np.array([start], float), np.array([end], float), np.array([feed], float), m)


# ---------------------------------------------------------------- hand-computed cases


def test_single_move_trapezoid():
    # 100 mm at 50 mm/s, a = 1000: accel 0.05 s over 1.25 mm, cruise 97.5 mm, brake 0.05 s
    t = one((0, 0, 0), (100, 0, 0), 50, motion()).total_s
    assert t == pytest.approx(0.05 + 97.5 / 50 + 0.05, rel=1e-12)


def test_single_move_triangle():
    # 1 mm at up to 100 mm/s, a = 1000: never cruises; peak sqrt(a d) = 31.62 mm/s; t = 2 sqrt(d/a)
    mt = one((0, 0, 0), (1, 0, 0), 100, motion())
    assert mt.total_s == pytest.approx(2 * math.sqrt(1 / 1000), rel=1e-12)
    assert mt.v_peak_mm_s[0] == pytest.approx(math.sqrt(1000), rel=1e-12)


def test_z_move_held_to_z_limits():
    z = Axis(min_mm=0, max_mm=100, max_speed_mm_s=10.0, max_accel_mm_s2=200.0)
    # 10 mm straight up, feed 50: cruise 10 mm/s, accel 200 -> 0.05 s, 0.25 mm each end
    t = one((0, 0, 0), (0, 0, 10), 50, motion(z=z)).total_s
    assert t == pytest.approx(0.05 + 9.5 / 10 + 0.05, rel=1e-12)


def test_diagonal_move_tightest_projection():
    z = Axis(min_mm=0, max_mm=100, max_speed_mm_s=10.0, max_accel_mm_s2=200.0)
    # move (3, 0, 4): |u_z| = 0.8, so v <= 10/0.8 = 12.5 and a <= 200/0.8 = 250
    mt = one((0, 0, 0), (3, 0, 4), 50, motion(z=z))
    v, a, d = 12.5, 250.0, 5.0
    assert mt.v_max_mm_s[0] == pytest.approx(v)
    assert mt.accel_mm_s2[0] == pytest.approx(a)
    assert mt.total_s == pytest.approx(2 * v / a + (d - v * v / a) / v, rel=1e-12)


def test_90_degree_corner_junction_deviation():
    m = motion(junction_deviation_mm=0.05)
    a, f = 1000.0, 50.0
    # hand: theta = 90 deg -> sin(theta/2) = sqrt(.5); R = sin/(1-sin); v_j^2 = R * jd * a
    s = math.sqrt(0.5)
    vj2 = s / (1 - s) * 0.05 * a  # 120.7 mm^2/s^2 -> v_j = 10.99 mm/s (well below 50 and the
    # mid-move limit 0.5 * 40 mm * tan(45) * 1000 = 20000)
    mt = estimate_moves(
        np.array([[0, 0, 0], [40, 0, 0]], float),
        np.array([[40, 0, 0], [40, 40, 0]], float),
        np.array([f, f]),
        m,
    )
    assert mt.v_end_mm_s[0] == pytest.approx(math.sqrt(vj2), rel=1e-12)
    assert mt.v_start_mm_s[1] == pytest.approx(math.sqrt(vj2), rel=1e-12)
    vj = math.sqrt(vj2)
    # each leg: 0 -> 50 (t=f/a, d=f^2/2a), cruise, 50 -> vj (t=(f-vj)/a, d=(f^2-vj^2)/2a)
    d_acc = f * f / (2 * a)
    d_dec = (f * f - vj2) / (2 * a)
    leg = f / a + (f - vj) / a + (40 - d_acc - d_dec) / f
    assert mt.total_s == pytest.approx(2 * leg, rel=1e-12)


def test_square_corner_velocity_runs_a_right_angle_at_scv():
    m = motion(junction="square_corner", square_corner_velocity_mm_s=5.0)
    mt = estimate_moves(
        np.array([[0, 0, 0], [40, 0, 0]], float),
        np.array([[40, 0, 0], [40, 40, 0]], float),
        np.array([50.0, 50.0]),
        m,
    )
    assert mt.v_end_mm_s[0] == pytest.approx(5.0, rel=1e-9)


def test_reversal_must_stop():
    m = motion(junction_deviation_mm=10.0)  # a huge deviation still cannot turn back at speed
    single = one((0, 0, 0), (20, 0, 0), 50, m).total_s
    mt = estimate_moves(
        np.array([[0, 0, 0], [20, 0, 0]], float),
        np.array([[20, 0, 0], [0, 0, 0]], float),
        np.array([50.0, 50.0]),
        m,
    )
    assert mt.v_end_mm_s[0] == 0.0
    assert mt.total_s == pytest.approx(2 * single, rel=1e-12)


def test_collinear_split_equals_one_move():
    m = motion()
    whole = one((0, 0, 0), (30, 0, 0), 40, m).total_s
    pts = np.array([[0, 0, 0], [7, 0, 0], [7.5, 0, 0], [21, 0, 0], [30, 0, 0]], float)
    mt = estimate_moves(pts[:-1], pts[1:], np.full(4, 40.0), m)
    assert mt.total_s == pytest.approx(whole, rel=1e-9)


def test_stop_before_and_junction_stop():
    pts = np.array([[0, 0, 0], [10, 0, 0], [20, 0, 0]], float)
    single = one((0, 0, 0), (10, 0, 0), 40, motion()).total_s
    stopped = estimate_moves(pts[:-1], pts[1:], np.full(2, 40.0), motion(), np.array([False, True]))
    assert stopped.total_s == pytest.approx(2 * single, rel=1e-12)
    never = estimate_moves(pts[:-1], pts[1:], np.full(2, 40.0), motion(junction="stop"))
    assert never.total_s == pytest.approx(2 * single, rel=1e-12)


def test_zero_length_moves_are_transparent():
    pts = np.array([[0, 0, 0], [10, 0, 0], [10, 0, 0], [20, 0, 0]], float)
    mt = estimate_moves(pts[:-1], pts[1:], np.full(3, 40.0), motion())
    assert mt.time_s[1] == 0.0
    assert mt.total_s == pytest.approx(one((0, 0, 0), (20, 0, 0), 40, motion()).total_s, rel=1e-9)


@pytest.mark.parametrize("feed", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_feed_is_bad_input(feed):
    with pytest.raises(BadInput, match="move 0: feed_mm_s"):
        one((0, 0, 0), (1, 0, 0), feed, motion())


# ---------------------------------------------------------------- independent simulator


def _junction_caps_plain(pts, feeds, m):
    """Per-move limits and junction caps, written out in plain Python for the simulator."""
    axes = (m.x, m.y, m.z)
    moves = []
    for i in range(len(pts) - 1):
        d = [pts[i + 1][j] - pts[i][j] for j in range(3)]
        length = math.sqrt(sum(c * c for c in d))
        u = [c / length for c in d]
        vmax, acc = feeds[i], m.max_accel_mm_s2
        for j, ax in enumerate(axes):
            if abs(u[j]) > 0:
                vmax = min(vmax, ax.max_speed_mm_s / abs(u[j]))
                acc = min(acc, ax.max_accel_mm_s2 / abs(u[j]))
        moves.append((length, u, vmax, acc))
    caps = [0.0]
    for i in range(1, len(moves)):
        (l0, u0, v0, a0), (l1, u1, v1, a1) = moves[i - 1], moves[i]
        cos_t = -sum(p * q for p, q in zip(u0, u1))
        sd2 = math.sqrt(max(0.5 * (1 - cos_t), 0.0))  # Klipper since 847331260: no 0.999999 clamps
        cd2 = math.sqrt(max(0.5 * (1 + cos_t), 0.0))
        cap = min(v0**2, v1**2)
        if 1 - sd2 > 0 and cd2 > 0:
            r, td2, jd = sd2 / (1 - sd2), sd2 / cd2, m.junction_deviation_mm
            cap = min(cap, r * jd * a1, r * jd * a0, 0.5 * l1 * td2 * a1, 0.5 * l0 * td2 * a0)
        caps.append(cap)
    return moves, caps


def simulate(pts, feeds, m, dt=2e-5):
    """Step time: accelerate at the move's limit unless a downstream junction (or the final stop)
    would then be unreachable by braking; never exceed the cruise limit. Returns the elapsed time."""
    moves, caps = _junction_caps_plain(pts, feeds, m)
    k = len(moves)
    caps = caps + [0.0]
    bounds = [0.0]
    for length, *_ in moves:
        bounds.append(bounds[-1] + length)
    # allowed squared speed at the END of move i: brute-force min over every downstream junction
    end_allow = []
    for i in range(k):
        best = math.inf
        reach = 0.0
        for j in range(i + 1, k + 1):
            best = min(best, caps[j] + reach)
            if j < k:
                reach += 2 * moves[j][3] * moves[j][0]
        end_allow.append(best)
    s, v, t, i = 0.0, 0.0, 0.0, 0
    total = bounds[-1]
    while s < total - 1e-9:
        while i < k - 1 and s >= bounds[i + 1]:
            i += 1
        _, _, vmax, a = moves[i]
        s_probe = s + v * dt
        # braking curve of this move, and of the next if the step crosses into it
        allow2 = end_allow[i] + 2 * a * max(bounds[i + 1] - s_probe, 0.0)
        if s_probe > bounds[i + 1] and i + 1 < k:
            a1 = moves[i + 1][3]
            allow2 = min(allow2, end_allow[i + 1] + 2 * a1 * max(bounds[i + 2] - s_probe, 0.0))
        v_new = min(v + a * dt, vmax, math.sqrt(max(allow2, 0.0)))
        if v_new <= 0 and v <= 0:
            v_new = a * dt  # creep onto the braking curve at the very end
        s += 0.5 * (v + v_new) * dt
        v = v_new
        t += dt
    return t


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(6))
def test_matches_time_stepped_simulation(seed):
    rng = np.random.default_rng(seed)
    z = Axis(min_mm=0, max_mm=100, max_speed_mm_s=10.0, max_accel_mm_s2=200.0)
    m = motion(z=z, junction_deviation_mm=float(rng.uniform(0.01, 0.2)))
    n = int(rng.integers(3, 8))
    steps = rng.normal(size=(n, 3)) * np.array([8.0, 8.0, 1.0])
    pts = np.vstack([[0, 0, 0], np.cumsum(steps, axis=0)])
    feeds = rng.uniform(5, 60, size=n)
    est = estimate_moves(pts[:-1], pts[1:], feeds, m).total_s
    sim = simulate(pts.tolist(), feeds.tolist(), m)
    assert est == pytest.approx(sim, rel=0.005)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(-20, 20), st.floats(-20, 20), st.floats(-2, 2), st.floats(1, 80)),
        min_size=1,
        max_size=12,
    )
)
def test_bounds_on_random_paths(steps):
    """Never faster than cruising everywhere; never slower than stopping at every junction."""
    m = load_profile("simulated").motion
    pts = np.vstack([[0, 0, 0], np.cumsum([s[:3] for s in steps], axis=0)])
    feeds = np.array([s[3] for s in steps])
    mt = estimate_moves(pts[:-1], pts[1:], feeds, m)
    stopped = estimate_moves(pts[:-1], pts[1:], feeds, dataclasses.replace(m, junction="stop"))
    lower = float(np.sum(mt.length_mm / np.where(mt.v_max_mm_s > 0, mt.v_max_mm_s, 1.0)))
    assert lower - 1e-9 <= mt.total_s <= stopped.total_s + 1e-9
    assert np.all(mt.v_start_mm_s <= mt.v_max_mm_s + 1e-9)
    assert np.all(mt.v_end_mm_s <= mt.v_max_mm_s + 1e-9)


def test_vectorised_handles_a_long_random_path():
    # speed (10^6 moves <= 5 s) is measured in tools/bench_timing.py, not in a timed test
    rng = np.random.default_rng(1)
    pts = np.cumsum(rng.normal(size=(200_001, 3)), axis=0)
    m = load_profile("simulated").motion
    mt = estimate_moves(pts[:-1], pts[1:], np.full(200_000, 20.0), m)
    assert np.all(np.isfinite(mt.time_s)) and np.all(mt.time_s > 0)


# ---------------------------------------------------------------- toolpath breakdown


def _toolpath():
    pv = Provenance(beam=0, layer=0, voxels=(0,), filament=0)
    pv1 = Provenance(beam=0, layer=1, voxels=(0,), filament=0)
    ops = (
        Comment("start"),
        Travel((10, 0, 0.3), 20.0, "travel"),
        DispenseOn(0, pv),
        Dwell(0.2, "start_flow", pv),
        Print((10, 0, 0.3), (20, 0, 0.3), 5.0, 0, "magnetic", 1, pv),
        DispenseOff(0, pv),
        Dwell(0.1, "stop_flow", pv),
        Travel((20, 0, 1.3), 5.0, "lift", pv),
        ToolChange(0, 1, (30.0, 0.0, 0.0), pv1),
        OperatorPause("swap", "inactive", pv1),
        Travel((10, 0, 1.3), 20.0, "travel", pv1),
    )
    beam = BeamPlacement(0, "b", (10.0, 0.0), 10.0, 4.8, 2, 0.3, 10.0, (1,))
    return Toolpath(ops=ops, profile="simulated", beams=(beam,))


def test_estimate_breakdown_adds_up():
    prof = load_profile("simulated")
    prof = dataclasses.replace(prof, motion=dataclasses.replace(prof.motion, command_overhead_s=0.01))
    tp = _toolpath()
    est = estimate(tp, prof)
    m = prof.motion
    assert est.dwells_s == pytest.approx(0.3)
    assert est.valve_s == pytest.approx(0.02)
    assert est.tool_changes_s == pytest.approx(prof.process.tool_change_s)
    assert est.operator_s == pytest.approx(prof.process.ink_swap_s)
    assert est.overhead_s == pytest.approx(0.01 * 10)  # every op but the comment
    # every move here is separated by a stopping op, so each is a lone move from rest
    assert est.printing_s == pytest.approx(one((10, 0, 0.3), (20, 0, 0.3), 5.0, m).total_s)
    assert est.lifts_s == pytest.approx(one((20, 0, 0.3), (20, 0, 1.3), 5.0, m).total_s)
    # after the tool change the plate target (10, 0, 1.3) of T1 is machine (40, 0, 1.3): a 20 mm move
    travel = one((0, 0, 0), (10, 0, 0.3), 20.0, m).total_s + one((20, 0, 1.3), (40, 0, 1.3), 20.0, m).total_s
    assert est.travel_s == pytest.approx(travel)
    assert sum(est.breakdown().values()) == pytest.approx(est.total_s)
    assert sum(est.by_layer_s.values()) == pytest.approx(est.total_s)
    assert set(est.by_layer_s) == {"0", "1", "other"}
    for key, row in est.by_layer_breakdown_s.items():
        assert sum(row.values()) == pytest.approx(est.by_layer_s[key])
    for c, v in est.breakdown().items():
        assert sum(row[c] for row in est.by_layer_breakdown_s.values()) == pytest.approx(v)
    assert est.by_layer_breakdown_s["1"]["tool_changes_s"] == pytest.approx(prof.process.tool_change_s)
    assert est.by_layer_breakdown_s["0"]["printing_s"] == pytest.approx(est.printing_s)
    assert est.per_op_s.shape == (len(tp.ops),)
    assert est.stops == 3  # the print, the lift and the last travel each start from rest
    d = est.to_dict()
    assert d["total_s"] == pytest.approx(est.total_s) and "by_layer_s" in d


def test_estimate_rejects_unknown_tool_and_negative_dwell():
    prof = load_profile("simulated")
    tp = Toolpath(ops=(DispenseOn(7),), profile="simulated", beams=())
    with pytest.raises(BadInput, match="op 0: tool 7"):
        estimate(tp, prof)
    tp = Toolpath(ops=(Dwell(-1.0),), profile="simulated", beams=())
    with pytest.raises(BadInput, match="op 0: dwell"):
        estimate(tp, prof)


@pytest.mark.parametrize("name", ["simulated", "aerotech-a3200-dual", "marlin-pneumatic"])
def test_compiled_toolpath_equals_machine_frame_reconstruction(name):
    """estimate() on a compiled beam (tool changes, pauses, primes) against the path rebuilt here in
    machine coordinates op by op, timed with estimate_moves, plus the profile's fixed costs."""
    from design.designfile import Beam, Design, Field
    from fab.compiler import compile_job

    prof = load_profile(name)
    levels = tuple(int(v) for v in np.random.default_rng(3).integers(-3, 4, 10))
    d = Design(beam=Beam(length_mm=50, voxel_length_mm=5, layers=3), levels=levels, field=Field(40))
    tp = compile_job([d], prof, policy="inactive")
    off = prof.tools[tp.start_tool].offset_mm
    pos = tuple(a + b for a, b in zip(tp.start, off))
    s, e, f, stop = [], [], [], []
    fixed = 0.0
    halt = False
    for op in tp.ops:
        if isinstance(op, (Travel, Print)):
            end = op.to if isinstance(op, Travel) else op.end
            end = tuple(a + b for a, b in zip(end, off))
            s.append(pos), e.append(end), f.append(op.feed_mm_s), stop.append(halt)
            if (halt or not s[:-1]) and end != pos:  # motion starts from rest: the sync delay
                fixed += prof.motion.sync_delay_s
            pos, halt = end, False
        elif isinstance(op, ToolChange):
            off = prof.tools[op.to_tool].offset_mm
            fixed += prof.process.tool_change_s
            halt = True
        elif isinstance(op, (DispenseOn, DispenseOff)):
            fixed += prof.tools[op.tool].valve.switch_s
            halt = True
        elif isinstance(op, Dwell):
            fixed += op.seconds
            halt = True
        elif isinstance(op, OperatorPause):
            fixed += prof.process.ink_swap_s
            halt = True
        if not isinstance(op, Comment):
            fixed += prof.motion.command_overhead_s
    ref = estimate_moves(np.array(s), np.array(e), np.array(f), prof.motion, np.array(stop)).total_s + fixed
    est = estimate(tp, prof)
    assert est.total_s == pytest.approx(ref, rel=1e-12)
    if prof.manual_swap:
        assert est.operator_s >= prof.process.ink_swap_s
    else:
        assert est.tool_changes_s >= prof.process.tool_change_s


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(0, 500), st.floats(0, 2000)),
        min_size=1,
        max_size=30,
    )
)
def test_plan_scans_equal_the_plain_recurrences(pairs):
    """The cumulative-minimum passes against Klipper-style loops written out one move at a time."""
    from fab.timing import plan_v2

    cap = np.array([0.0] + [p[0] for p in pairs[1:]])
    delta = np.array([p[1] for p in pairs])
    start, end = plan_v2(cap, delta)
    k = len(delta)
    back = [0.0] * (k + 1)
    for i in range(k - 1, -1, -1):
        back[i] = min(cap[i], back[i + 1] + delta[i])
    fwd = [back[0]]
    for i in range(k):
        fwd.append(min(back[i + 1], fwd[i] + delta[i]))
    assert np.allclose(start, fwd[:k], rtol=1e-9, atol=1e-6)
    assert np.allclose(end, fwd[1:], rtol=1e-9, atol=1e-6)


@settings(max_examples=30, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(-20, 20), st.floats(-20, 20), st.floats(-2, 2), st.floats(1, 80)),
        min_size=1,
        max_size=10,
    )
)
def test_time_is_invariant_under_reversal_and_xy_rotation(steps):
    """Symmetric accel/brake limits: the path run backwards, or turned 90 degrees in XY (X and Y have
    the same limits), takes the same time."""
    m = load_profile("simulated").motion
    pts = np.vstack([[0, 0, 0], np.cumsum([s[:3] for s in steps], axis=0)])
    feeds = np.array([s[3] for s in steps])
    t = estimate_moves(pts[:-1], pts[1:], feeds, m).total_s
    rev = pts[::-1]
    t_rev = estimate_moves(rev[:-1], rev[1:], feeds[::-1], m).total_s
    rot = pts[:, [1, 0, 2]] * np.array([-1.0, 1.0, 1.0])
    t_rot = estimate_moves(rot[:-1], rot[1:], feeds, m).total_s
    assert t_rev == pytest.approx(t, rel=1e-9, abs=1e-12)
    assert t_rot == pytest.approx(t, rel=1e-9, abs=1e-12)


def test_unknown_op_is_bad_input():
    tp = Toolpath(ops=(Comment("ok"), "G1 X1"), profile="simulated", beams=())
    with pytest.raises(BadInput, match="op 1: unknown op type str"):
        estimate(tp, load_profile("simulated"))


@pytest.mark.slow
def test_benchmark_script_runs_small(capsys):
    import importlib.util
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "tools" / "bench_timing.py"
    spec = importlib.util.spec_from_file_location("bench_timing", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    code = mod.main(["--moves", "3000", "--baseline-moves", "1000", "--check-sample", "5", "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert code == 0 and doc["baseline_agreement"] < 1e-9
    # the benchmark's own verdicts include its time targets: a benchmark's business, not a test's (a
    # loaded machine missed the 1 s check target); the test holds what does not depend on the machine
    assert all(r["seconds"] > 0 and "ok" in r for r in doc["rows"])
    assert all("all checks, 0 errors" in r["note"] for r in doc["rows"] if r["case"].startswith("check"))
