"""The machine model's motion planner: lookahead over buffered moves, as plain loops.

Written independently of the vectorised estimator (fab/timing.py) so the two check each other, and
in the shape of Klipper's ``klippy/toolhead.py`` (commit 84104bb): junction speeds by junction
deviation with the arc touching each move no further than mid-move (no clamp near a U-turn or a
straight line: Klipper 847331260), a backward pass from a stop at the end, and, with
``motion.minimum_cruise_ratio`` r > 0, Klipper's second backward pass at the pseudo acceleration
min(max_accel (1 - r), the move's own accel) whose humps cap each move's cruise speed, propagated
forward to the moves that cannot accelerate (LookAheadQueue.flush after 41901ec38).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from fab.profiles import Motion

Vec3 = tuple[float, float, float]

LOOKAHEAD = 16  # planner window: at least this many moves are committed at a time


@dataclass(frozen=True)
class _Move:
    start: Vec3
    end: Vec3
    feed_mm_s: float


class _Seg(NamedTuple):
    length_mm: float
    unit: tuple[float, float, float]
    v_max: float
    accel: float
    junction2: float  # max entry v^2 from cornering with the previous move
    mcr_delta2: float  # 2 d a' at the minimum_cruise_ratio pseudo acceleration a'


class Entry(NamedTuple):
    """What the committed moves hand the next one: its start v^2, its pseudo (ratio) start v^2, and
    the last committed move's cruise v^2 (a move that cannot accelerate inherits it)."""

    v2: float = 0.0
    mcr_v2: float = 0.0
    cruise2: float = 0.0


REST = Entry()


def _axis_limits(u: tuple[float, float, float], motion: Motion, feed: float) -> tuple[float, float]:
    """Cruise speed and acceleration of a move along unit vector ``u``: tightest over its axes."""
    v = feed
    a = motion.max_accel_mm_s2
    for ui, ax in zip(u, (motion.x, motion.y, motion.z)):
        c = abs(ui)
        if c > 1e-12:
            v = min(v, ax.max_speed_mm_s / c)
            a = min(a, ax.max_accel_mm_s2 / c)
    return v, a


def _trapezoid_time(d: float, v0: float, v1: float, vc: float, a: float) -> float:
    """Time to cover ``d`` starting at ``v0``, ending at ``v1``, cruising at most at ``vc``."""
    peak2 = (2.0 * a * d + v0 * v0 + v1 * v1) / 2.0
    if peak2 >= vc * vc:
        d_acc = (vc * vc - v0 * v0) / (2.0 * a)
        d_dec = (vc * vc - v1 * v1) / (2.0 * a)
        return (vc - v0) / a + (vc - v1) / a + max(0.0, d - d_acc - d_dec) / vc
    vp = math.sqrt(max(peak2, 0.0))
    return max(0.0, vp - v0) / a + max(0.0, vp - v1) / a


def plan_segment(moves: list[_Move], motion: Motion, stop_at_junctions: bool = False) -> float:
    """Seconds to run ``moves`` from rest to rest with lookahead (see the module docstring);
    ``stop`` junctions (or ``stop_at_junctions``) stop at every junction; a U-turn always stops."""
    return sum(plan_moves(moves, motion, stop_at_junctions)[0])


def plan_moves(
    moves: list[_Move], motion: Motion, stop_at_junctions: bool = False, entry2: float = 0.0
) -> tuple[list[float], list[float]]:
    """(time_s, exit v^2) of each move, entering the first at speed^2 ``entry2`` and ending at rest."""
    segs: list[_Seg] = []
    index = []
    for k, m in enumerate(moves):
        seg = _segment(m, motion)
        if seg is not None:
            j2 = _junction2(segs[-1], seg, motion, stop_at_junctions) if segs else entry2
            segs.append(seg._replace(junction2=j2))
            index.append(k)
    times = [0.0] * len(moves)
    exits = [entry2] * len(moves)
    t, states = _passes(segs, Entry(entry2, entry2, 0.0), motion.minimum_cruise_ratio)
    for i, k in enumerate(index):
        times[k], exits[k] = t[i], states[i].v2
    if len(index) < len(moves):  # a zero-length move carries the speed through
        real = set(index)
        for k in range(1, len(moves)):
            if k not in real:
                exits[k] = exits[k - 1]
    return times, exits


def _segment(m: _Move, motion: Motion) -> _Seg | None:
    """A move's length, direction and limits; None for a zero-length move."""
    dx = (m.end[0] - m.start[0], m.end[1] - m.start[1], m.end[2] - m.start[2])
    d = math.sqrt(dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2])
    if d < 1e-9:
        return None
    inv = 1.0 / d  # Klipper's axes_r = d * (1 / move_d): the same last bits at a U-turn
    u = (dx[0] * inv, dx[1] * inv, dx[2] * inv)
    vc, a = _axis_limits(u, motion, m.feed_mm_s)
    pseudo = min(motion.max_accel_mm_s2 * (1.0 - motion.minimum_cruise_ratio), a)
    return _Seg(d, u, vc, a, 0.0, 2.0 * d * pseudo)


def _junction2(prev: _Seg, seg: _Seg, motion: Motion, stop_at_junctions: bool) -> float:
    """Max squared speed through the junction of two moves (0 for a stop or a U-turn)."""
    if stop_at_junctions or motion.junction == "stop":
        return 0.0
    if motion.junction == "square_corner":  # Klipper: jd from the square-corner velocity and max accel
        jd = motion.square_corner_velocity_mm_s**2 * (math.sqrt(2.0) - 1.0) / motion.max_accel_mm_s2
    else:
        jd = motion.junction_deviation_mm
    up, u = prev.unit, seg.unit
    cos_t = -(u[0] * up[0] + u[1] * up[1] + u[2] * up[2])  # -1 straight on, +1 U-turn
    sin_h = math.sqrt(max(0.5 * (1.0 - cos_t), 0.0))
    cos_h = math.sqrt(max(0.5 * (1.0 + cos_t), 0.0))
    lim = min(prev.v_max**2, seg.v_max**2)
    if 1.0 - sin_h > 0.0 and cos_h > 0.0:  # not straight on (no limit there)
        r = sin_h / (1.0 - sin_h)
        tan_h = sin_h / cos_h
        arc = 0.5 * min(seg.length_mm * seg.accel, prev.length_mm * prev.accel) * tan_h
        lim = min(lim, r * jd * min(prev.accel, seg.accel), arc)
    return lim


def _passes(segs: list[_Seg], entry: Entry, ratio: float) -> tuple[list[float], list[Entry]]:
    """Lookahead over planned segments, ending at rest: (time_s, state after) of each."""
    if ratio > 0.0:
        return _passes_mcr(segs, entry)
    n = len(segs)
    ent = [0.0] * n
    nxt = 0.0
    for i in range(n - 1, -1, -1):  # backward: every later move can still brake to rest
        d, _, vc, a, j2, _ = segs[i]
        j2 = entry.v2 if i == 0 else j2
        ent[i] = min(j2, vc * vc, nxt + 2.0 * a * d)
        nxt = ent[i]
    times = [0.0] * n
    states = [REST] * n
    v0_2 = entry.v2
    for i in range(n):  # forward: what acceleration from the previous entry actually reaches
        d, _, vc, a, _, _ = segs[i]
        v0_2 = min(v0_2, ent[i])
        v1_2 = min(ent[i + 1] if i + 1 < n else 0.0, v0_2 + 2.0 * a * d)
        times[i] = _trapezoid_time(d, math.sqrt(v0_2), math.sqrt(v1_2), vc, a)
        states[i] = Entry(v1_2, v1_2, 0.0)
        v0_2 = v1_2
    return times, states


def _passes_mcr(segs: list[_Seg], entry: Entry) -> tuple[list[float], list[Entry]]:
    """The same with minimum_cruise_ratio: forward caps (calc_junction), then Klipper's flush."""
    n = len(segs)
    max_s, max_m = [0.0] * n, [0.0] * n
    for i, sg in enumerate(segs):
        if i == 0:
            max_s[0], max_m[0] = entry.v2, entry.mcr_v2
        else:
            p = segs[i - 1]
            max_s[i] = min(sg.junction2, sg.v_max**2, max_s[i - 1] + 2.0 * p.accel * p.length_mm)
            max_m[i] = min(max_s[i], max_m[i - 1] + p.mcr_delta2)
    plan: list[tuple[float, float | None, float, float]] = [(0.0, None, 0.0, 0.0)] * n
    next_s = next_m = peak = 0.0
    pending = 0
    for i in range(n - 1, -1, -1):
        sg = segs[i]
        reach = next_s + 2.0 * sg.accel * sg.length_mm
        s = min(max_s[i], reach)
        reach_m = next_m + sg.mcr_delta2
        m = min(max_m[i], reach_m)
        cruise = None
        pending += 1
        if m < reach_m:  # this move can accelerate in the pseudo profile
            if m + sg.mcr_delta2 > next_m or pending > 1:  # it tops a hump (or precedes a braking run)
                peak = 0.5 * (m + reach_m)
            cruise = min(0.5 * (s + reach), sg.v_max**2, peak)
            pending = 0
        plan[i] = (s, cruise, next_s, next_m)
        next_s, next_m = s, m
    times = [0.0] * n
    states = [REST] * n
    prev_c = entry.cruise2
    for i, (s, c, e, m_next) in enumerate(plan):
        if c is None:  # cannot accelerate: no faster than the move before, nor than its own start
            c = min(prev_c, s)
        s, e = min(s, c), min(e, c)
        d, a = segs[i].length_mm, segs[i].accel
        acc_d, dec_d = (c - s) / (2.0 * a), (c - e) / (2.0 * a)
        vs, vc, ve = math.sqrt(s), math.sqrt(c), math.sqrt(e)
        t = acc_d / (0.5 * (vs + vc)) if acc_d > 0 else 0.0
        t += (d - acc_d - dec_d) / vc if vc > 0 else 0.0
        t += dec_d / (0.5 * (ve + vc)) if dec_d > 0 else 0.0
        times[i], states[i] = t, Entry(e, m_next, c)
        prev_c = c
    return times, states
