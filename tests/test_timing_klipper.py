"""Motion time against Klipper's planner (klippy/toolhead.py, commit 84104bb, 2026-08-07).

Three planners must agree move by move, with and without minimum_cruise_ratio:
- fab/timing.py (vectorised estimator) and fab/printers/planner.py (the machine model's loops);
- a plain transcription here of Klipper's current Move.calc_junction (no 0.999999 clamps since
  Klipper 847331260), LookAheadQueue.flush (the forward-propagating form of 41901ec38) and
  Move.set_junction, with its own junction caps (nothing of fab/timing.py is reused);
- and, when VOXFAB_KLIPPER_TOOLHEAD names a copy of Klipper's own klippy/toolhead.py, that file's
  Move and LookAheadQueue classes themselves (their mcu/chelper imports stubbed: the planner is pure
  Python). Not vendored (GPLv3); `git show 84104bb:klippy/toolhead.py > /tmp/toolhead.py` gives it.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import sys
import types
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fab.printers.machine import Machine
from fab.printers.planner import _Move, plan_moves
from fab.profiles import Axis, Motion, load_profile
from fab.timing import estimate_moves

SLOW_Z = Axis(min_mm=-500, max_mm=500, max_speed_mm_s=15.0, max_accel_mm_s2=150.0)
XY = Axis(min_mm=-500, max_mm=500, max_speed_mm_s=400.0, max_accel_mm_s2=5000.0)


def motion(**kw) -> Motion:
    base = dict(
        x=XY, y=XY, z=SLOW_Z, max_accel_mm_s2=1000.0, junction="deviation", junction_deviation_mm=0.05
    )
    base.update(kw)
    return Motion(**base)


def _jd(m: Motion) -> float:
    if m.junction == "square_corner":
        return m.square_corner_velocity_mm_s**2 * (math.sqrt(2.0) - 1.0) / m.max_accel_mm_s2
    return m.junction_deviation_mm


def _limits(d, m: Motion) -> tuple[float, float]:
    """What a kinematics' check_move hands Move.limit_speed: each moving axis' speed and accel over
    its share of the move."""
    n = math.sqrt(sum(c * c for c in d))
    v = a = math.inf
    for c, ax in zip(d, (m.x, m.y, m.z)):
        if c:
            v = min(v, ax.max_speed_mm_s * n / abs(c))
            a = min(a, ax.max_accel_mm_s2 * n / abs(c))
    return v, a


def klipper_transcribed(starts, ends, feeds, m: Motion, stops) -> list[float]:
    """Move times by Klipper's current toolhead.py, as plain loops (a stop flushes the queue)."""
    a_max, jd, r = m.max_accel_mm_s2, _jd(m), m.minimum_cruise_ratio
    times: list[float] = []
    queue: list[dict] = []

    def flush() -> None:
        n = len(queue)
        info = [None] * n
        next_s = next_m = peak = 0.0
        pending = 0
        for i in range(n - 1, -1, -1):
            mv = queue[i]
            reach = next_s + mv["delta"]
            s = min(mv["max_start"], reach)
            cruise = None
            pending += 1
            reach_m = next_m + mv["mdelta"]
            mm = min(mv["max_mcr"], reach_m)
            if mm < reach_m:
                if mm + mv["mdelta"] > next_m or pending > 1:
                    peak = (mm + reach_m) * 0.5
                cruise = min((s + reach) * 0.5, mv["cruise2"], peak)
                pending = 0
            info[i] = (s, cruise, next_s)
            next_s, next_m = s, mm
        prev_c = 0.0
        for mv, (s, c, e) in zip(queue, info):
            if c is None:
                c = min(prev_c, s)
            s, e = min(s, c), min(e, c)
            half_inv = 0.5 / mv["accel"]
            acc_d, dec_d = (c - s) * half_inv, (c - e) * half_inv
            sv, cv, ev = math.sqrt(s), math.sqrt(c), math.sqrt(e)
            times.append(
                acc_d / ((sv + cv) * 0.5) + (mv["d"] - acc_d - dec_d) / cv + dec_d / ((ev + cv) * 0.5)
            )
            prev_c = c
        queue.clear()

    for st_, en, feed, stop in zip(starts, ends, feeds, stops):
        if stop:
            flush()
        d = [en[j] - st_[j] for j in range(3)]
        dist = math.sqrt(sum(c * c for c in d))
        v_lim, a_lim = _limits(d, m)
        accel = min(a_max, a_lim)
        mv = {
            "d": dist, "r": [c * (1.0 / dist) for c in d], "accel": accel, "cruise2": min(feed, v_lim) ** 2,
            "delta": 2.0 * dist * accel, "mdelta": min(2.0 * dist * a_max * (1.0 - r), 2.0 * dist * accel),
            "max_start": 0.0, "max_mcr": 0.0,
        }  # fmt: skip
        if queue:  # calc_junction
            pv = queue[-1]
            ms = min(mv["cruise2"], pv["cruise2"], pv["max_start"] + pv["delta"])
            cos_t = -sum(p * q for p, q in zip(mv["r"], pv["r"]))
            sin_h = math.sqrt(max(0.5 * (1.0 - cos_t), 0.0))
            cos_h = math.sqrt(max(0.5 * (1.0 + cos_t), 0.0))
            if 1.0 - sin_h > 0.0 and cos_h > 0.0:
                r_jd = sin_h / (1.0 - sin_h)
                qtan = 0.25 * sin_h / cos_h
                ms = min(
                    ms,
                    r_jd * jd * mv["accel"],
                    r_jd * jd * pv["accel"],
                    mv["delta"] * qtan,
                    pv["delta"] * qtan,
                )
            mv["max_start"] = ms
            mv["max_mcr"] = min(ms, pv["max_mcr"] + pv["mdelta"])
        queue.append(mv)
    flush()
    return times


@functools.cache
def _klipper_module(path: str) -> types.ModuleType:
    """Klipper's own toolhead.py, imported with its firmware-side imports stubbed."""
    saved = {k: sys.modules.get(k) for k in ("mcu", "chelper", "kinematics", "kinematics.extruder")}
    for k in saved:
        sys.modules[k] = types.ModuleType(k)
    sys.modules["kinematics"].extruder = sys.modules["kinematics.extruder"]
    try:
        mod = types.ModuleType("klipper_toolhead")
        exec(compile(Path(path).read_text(), path, "exec"), mod.__dict__)
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v
    return mod


def klipper_itself(mod, starts, ends, feeds, m: Motion, stops) -> list[float]:
    """Move times from Klipper's Move / LookAheadQueue classes (full flush; a stop flushes)."""
    th = types.SimpleNamespace(
        max_accel=m.max_accel_mm_s2, junction_deviation=_jd(m), max_velocity=1e12, extra_axes=[],
        mcr_pseudo_accel=m.max_accel_mm_s2 * (1.0 - m.minimum_cruise_ratio),
    )  # fmt: skip
    q, done = mod.LookAheadQueue(), []
    for st_, en, feed, stop in zip(starts, ends, feeds, stops):
        if stop:
            done += q.flush()
        mv = mod.Move(th, (*st_, 0.0), (*en, 0.0), feed)
        mv.limit_speed(*_limits([en[j] - st_[j] for j in range(3)], m))
        q.add_move(mv)
    done += q.flush()
    return [mv.accel_t + mv.cruise_t + mv.decel_t for mv in done]


STEPS = st.lists(
    st.tuples(
        st.floats(0.05, 25.0),  # length (mm)
        st.sampled_from([0.0, 0.0, 0.3, -0.7, 1.5, math.pi, -math.pi / 2, 2.9]),  # turn (rad)
        st.floats(-0.5, 0.5),  # climb per mm (a Z share, held to Z's limits)
        st.floats(2.0, 300.0),  # feed (mm/s)
        st.booleans(),  # a stop (dwell, valve) before this move
    ),
    min_size=1,
    max_size=40,
)


def _path(steps):
    pts, feeds, stops, h = [(0.0, 0.0, 0.0)], [], [], 0.0
    for d, turn, climb, feed, stop in steps:
        h += turn
        x, y, z = pts[-1]
        z_step = climb * d if abs(climb) > 0.05 else 0.0
        pts.append((x + d * math.cos(h), y + d * math.sin(h), z + z_step))
        feeds.append(feed)
        stops.append(stop and len(feeds) > 1 and len(feeds) % 5 == 0)
    p = np.asarray(pts)
    return p[:-1], p[1:], np.asarray(feeds), np.asarray(stops)


RATIOS = st.sampled_from([0.0, 0.1, 0.5, 0.5, 0.9])
JUNCTIONS = st.sampled_from(["deviation", "square_corner"])


@pytest.mark.slow
@settings(max_examples=80, deadline=None)
@given(STEPS, RATIOS, JUNCTIONS)
def test_estimator_and_machine_planner_equal_klipper_transcribed(steps, ratio, junction):
    m = motion(minimum_cruise_ratio=ratio, junction=junction)
    s, e, f, stops = _path(steps)
    ref = klipper_transcribed(s.tolist(), e.tolist(), f.tolist(), m, stops.tolist())
    got = estimate_moves(s, e, f, m, stops)
    assert got.time_s == pytest.approx(ref, rel=1e-9, abs=1e-12)
    # the machine model's loops, one segment per run between stops
    cuts = [0, *np.flatnonzero(stops).tolist(), len(f)]
    mach = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        mach += plan_moves([_Move(tuple(s[i]), tuple(e[i]), float(f[i])) for i in range(a, b)], m)[0]
    assert mach == pytest.approx(ref, rel=1e-9, abs=1e-12)


KLIPPER = os.environ.get("VOXFAB_KLIPPER_TOOLHEAD")


@pytest.mark.slow
@pytest.mark.skipif(not KLIPPER, reason="VOXFAB_KLIPPER_TOOLHEAD (Klipper's klippy/toolhead.py) not set")
@settings(max_examples=60, deadline=None)
@given(STEPS, RATIOS, JUNCTIONS)
def test_transcription_and_estimator_equal_klippers_own_code(steps, ratio, junction):
    mod = _klipper_module(KLIPPER)
    m = motion(minimum_cruise_ratio=ratio, junction=junction)
    s, e, f, stops = _path(steps)
    real = klipper_itself(mod, s.tolist(), e.tolist(), f.tolist(), m, stops.tolist())
    assert klipper_transcribed(s.tolist(), e.tolist(), f.tolist(), m, stops.tolist()) == pytest.approx(
        real, rel=1e-12, abs=1e-15
    )
    assert estimate_moves(s, e, f, m, stops).time_s == pytest.approx(real, rel=1e-9, abs=1e-12)


def test_near_u_turn_is_not_a_stop_any_more():
    """Klipper dropped its 0.999999 clamp (847331260): a junction 0.05 degrees short of a U-turn
    passes at the tiny speed R_jd jd a allows (sin(t/2) = sin(0.025 deg)), an exact U-turn stops."""
    m = motion(junction_deviation_mm=0.05)
    eps = math.radians(0.05)
    s = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    e = np.array([[10.0, 0, 0], [10.0 - 10 * math.cos(eps), 10 * math.sin(eps), 0]])
    got = estimate_moves(s, e, np.array([50.0, 50.0]), m)
    sin_h = math.sin(eps / 2)
    assert got.v_end_mm_s[0] ** 2 == pytest.approx(sin_h / (1 - sin_h) * 0.05 * 1000.0, rel=1e-6)
    u_turn = estimate_moves(s, np.array([[10.0, 0, 0], [0.0, 0, 0]]), np.array([50.0, 50.0]), m)
    assert u_turn.v_end_mm_s[0] == 0.0


def test_pseudo_accel_is_held_to_the_moves_own_accel():
    """A pure Z move at Z's 150 mm/s^2 with max_accel 1000 and r = 0.5: Klipper's mcr_delta_v2 is
    min(2 d 500, 2 d 150), so the cap does not bind and the move is the plain triangle 2 sqrt(d/a)."""
    m = motion(minimum_cruise_ratio=0.5)
    got = estimate_moves(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), np.array([100.0]), m)
    assert got.total_s == pytest.approx(2 * math.sqrt(1.0 / 150.0), rel=1e-12)


def _program(steps):
    s, e, f, _ = _path(steps)
    lines = []
    for i in range(len(f)):
        x, y, z = e[i]
        lines.append(f"G1 X{x + 200:.6f} Y{y + 200:.6f} Z{z + 200:.6f} F{f[i] * 60:.6f}")
    s, e = s + 200, e + 200
    return s, e, f, lines


@pytest.mark.slow
@settings(max_examples=25, deadline=None)
@given(STEPS.map(lambda x: x * 3), RATIOS)  # up to 120 moves: several planner windows
def test_machine_clock_with_its_bounded_window_equals_one_full_plan(steps, ratio):
    """The machine commits its planner window in pieces (LOOKAHEAD): its clock over a program line
    by line equals one full lookahead of the estimator, with the ratio too."""
    base = load_profile("simulated")
    m = motion(minimum_cruise_ratio=ratio, x=XY, y=XY, z=SLOW_Z)
    pr = dataclasses.replace(base, motion=m)
    s, e, f, lines = _program(steps)
    mach = Machine(pr, require_homing=False)
    mach.position_mm = (200.0, 200.0, 200.0)
    for ln in lines:
        mach.execute(ln)
    e6 = np.round(e, 6)
    s6 = np.vstack([[200.0, 200.0, 200.0], e6[:-1]])
    est = estimate_moves(s6, e6, np.round(f * 60, 6) / 60, m)
    assert mach.clock_s == pytest.approx(est.total_s, rel=1e-9)
