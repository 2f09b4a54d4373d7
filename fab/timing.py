"""Print-time estimation: trapezoidal motion with junction speeds and lookahead, plus every non-motion op.

Motion model (after Klipper's ``toolhead.py``, written independently here, vectorised with numpy):

- each move cruises at most at ``min(feed, axis max speed / |axis share|)`` over the axes it moves, and
  accelerates at ``min(path accel, axis max accel / |axis share|)`` (so a Z lift is held to Z's limits);
- the speed at the junction of two moves is limited by junction deviation (Marlin/Klipper: the speed
  of a virtual arc of deviation ``junction_deviation_mm``, and that arc must touch each move no
  further than mid-move), or by square-corner velocity (Klipper's mapping onto a deviation), or is 0
  (``junction: stop``); an exact U-turn stops (R = 0) and, as in Klipper since 847331260, nothing is
  clamped near a U-turn or a straight line (docs/profiles.md);
- lookahead: a backward pass makes every junction speed reachable when braking to a stop at the end
  (or before any dwell, valve, tool change or pause op, which all stop the machine) and a forward pass
  caps it by what acceleration from the previous junction can reach. Both passes are min-plus
  recurrences, evaluated exactly as reversed/forward cumulative minima over prefix sums (no Python
  loop), so 10^6 moves take well under a second;
- each move is then a trapezoid (or a triangle when it cannot reach cruise speed).

Klipper's ``minimum_cruise_ratio`` (``motion.minimum_cruise_ratio`` r, default 0: plain trapezoids):
a second lookahead at the pseudo acceleration ``min(max_accel (1 - r), a)`` gives each hump of the
speed profile a peak, and every move's cruise speed is capped by the peak of the hump it belongs to,
so a short move cruises over at least about r of its length (``cruise_cap_v2``; Klipper's own
default is 0.5; checked against Klipper's own code in tests/test_timing_klipper.py).
Sync delays: ``motion.sync_delay_s`` each time motion starts from rest after a synchronising op (and
for the first move): Klipper schedules the next move ~0.25 s ahead after a wait, Marlin holds a first
move ~0.1 s while its queue is short (docs/profiles.md). The machine model charges it the same way
and stops at the same ops (a tool change included).
Non-motion time: dwells (their seconds), valve switching (the tool's ``valve.switch_s`` per
DispenseOn/Off), tool changes (``process.tool_change_s``), operator pauses (``process.ink_swap_s``),
and ``motion.command_overhead_s`` for every op that becomes a command (all but comments), twice for a
valve op whose valve has a sync command (``M400`` on its own line before it; the stop it asks for is
already there: every valve op stops the machine).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fab.errors import BadInput
from fab.profiles import Motion, Profile, valve_sync_command
from fab.toolpath import (
    Comment,
    DispenseOff,
    DispenseOn,
    Dwell,
    OperatorPause,
    Print,
    ToolChange,
    Toolpath,
    Travel,
)

ZERO_LENGTH_MM = 1e-9  # moves shorter than this take no time and do not form a junction


@dataclass(frozen=True)
class MoveTimes:
    """Per-move results of the motion planner (all arrays of length k, mm and seconds)."""

    time_s: np.ndarray
    length_mm: np.ndarray
    v_start_mm_s: np.ndarray
    v_end_mm_s: np.ndarray
    v_peak_mm_s: np.ndarray  # highest speed reached in the move
    v_max_mm_s: np.ndarray  # cruise limit (feed and axis limits)
    accel_mm_s2: np.ndarray
    from_rest: np.ndarray | None = None  # bool: a real move that starts at rest (first, or after a stop)

    @property
    def total_s(self) -> float:
        return float(self.time_s.sum())


def _axis_limits(unit: np.ndarray, feeds: np.ndarray, motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """Cruise speed and acceleration of each move: the tightest over its axes' projections."""
    au = np.abs(unit)
    v_max = feeds.astype(float).copy()
    accel = np.full(len(feeds), float(motion.max_accel_mm_s2))
    with np.errstate(divide="ignore", over="ignore"):
        for j, ax in enumerate((motion.x, motion.y, motion.z)):
            share = au[:, j]
            lim_v = np.where(share > 0, ax.max_speed_mm_s / np.where(share > 0, share, 1.0), np.inf)
            lim_a = np.where(share > 0, ax.max_accel_mm_s2 / np.where(share > 0, share, 1.0), np.inf)
            v_max = np.minimum(v_max, lim_v)
            accel = np.minimum(accel, lim_a)
    return v_max, accel


def junction_v2(
    unit: np.ndarray, length: np.ndarray, accel: np.ndarray, v_max: np.ndarray, motion: Motion
) -> np.ndarray:
    """Max squared speed at the start of each move from cornering alone (index 0: from rest = 0)."""
    k = len(length)
    out = np.zeros(k)
    if k < 2 or motion.junction == "stop":
        return out
    prev_u, cur_u = unit[:-1], unit[1:]
    # Klipper's sign (-1 straight on, +1 U-turn) and its order of operations: at an exact U-turn a
    # rounding of 1e-16 reaches sin(t/2) through the square root, so the last bits matter
    cos_theta = -(cur_u[:, 0] * prev_u[:, 0] + cur_u[:, 1] * prev_u[:, 1] + cur_u[:, 2] * prev_u[:, 2])
    sin_d2 = np.sqrt(np.maximum(0.5 * (1.0 - cos_theta), 0.0))
    cos_d2 = np.sqrt(np.maximum(0.5 * (1.0 + cos_theta), 0.0))
    one_minus = 1.0 - sin_d2
    bent = (one_minus > 0.0) & (cos_d2 > 0.0)  # straight on: no cornering limit; a U-turn: R_jd = 0
    with np.errstate(divide="ignore", invalid="ignore"):
        r_jd = np.where(bent, sin_d2 / np.where(bent, one_minus, 1.0), 0.0)
        tan_d2 = np.where(bent, sin_d2 / np.where(bent, cos_d2, 1.0), 0.0)
    if motion.junction == "deviation":
        jd = motion.junction_deviation_mm
    else:  # square_corner: Klipper's mapping so a 90-degree corner at full accel runs at scv
        jd = motion.square_corner_velocity_mm_s**2 * (math.sqrt(2.0) - 1.0) / motion.max_accel_mm_s2
    a_prev, a_cur = accel[:-1], accel[1:]
    corner = np.minimum.reduce(
        [
            r_jd * jd * a_cur,
            r_jd * jd * a_prev,
            0.5 * length[1:] * tan_d2 * a_cur,  # the virtual arc touches each move before mid-move
            0.5 * length[:-1] * tan_d2 * a_prev,
        ]
    )
    out[1:] = np.minimum.reduce([np.where(bent, corner, np.inf), v_max[1:] ** 2, v_max[:-1] ** 2])
    return out


def plan_v2(cap_v2: np.ndarray, delta_v2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lookahead: (start_v2, end_v2) per move from the start caps and the per-move reach 2*a*d.

    Backward pass B[i] = min(cap[i], B[i+1] + delta[i]) with B[k] = 0 (stop at the end); forward pass
    F[i+1] = min(B[i+1], F[i] + delta[i]) with F[0] = cap[0]. Unrolled, both are cumulative minima
    over prefix sums S of delta, which numpy evaluates without a Python loop.
    """
    k = len(delta_v2)
    s = np.concatenate(([0.0], np.cumsum(delta_v2)))  # S[i] = sum of delta[:i], length k+1
    cap_ext = np.concatenate((cap_v2, [0.0]))
    back = np.minimum.accumulate((cap_ext + s)[::-1])[::-1] - s
    fwd = np.minimum.accumulate(back - s) + s
    fwd = np.clip(fwd, 0.0, None)
    return fwd[:k], fwd[1:]


def trapezoid_times(
    length: np.ndarray, v_max: np.ndarray, accel: np.ndarray, start_v2: np.ndarray, end_v2: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(time, peak speed) of each move: accelerate, cruise, brake (a triangle when cruise is not reached)."""
    peak2 = np.minimum(v_max**2, 0.5 * (start_v2 + end_v2) + accel * length)
    peak2 = np.maximum(peak2, np.maximum(start_v2, end_v2))
    vp = np.sqrt(peak2)
    v0 = np.sqrt(start_v2)
    v1 = np.sqrt(end_v2)
    accel_d = (peak2 - start_v2) / (2.0 * accel)
    decel_d = (peak2 - end_v2) / (2.0 * accel)
    cruise_d = np.clip(length - accel_d - decel_d, 0.0, None)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (vp - v0) / accel + (vp - v1) / accel + np.where(vp > 0, cruise_d / vp, 0.0)
    return np.where(length > 0, t, 0.0), vp


def cruise_cap_v2(
    cap_v2: np.ndarray,
    length: np.ndarray,
    accel: np.ndarray,
    v_max: np.ndarray,
    ratio: float,
    max_accel_mm_s2: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Klipper's minimum_cruise_ratio: the squared cruise cap of each move (toolhead.py's flush).

    A lookahead at pseudo acceleration a' = min(max_accel (1 - ratio), the move's own a) over the
    same junction caps (Klipper's mcr_delta_v2 after limit_speed); a move that can accelerate in it
    and is not a full acceleration (or that precedes a fully decelerating one) sets the peak
    (s' + e')/2 + a' d; a full-acceleration move takes the next peak, a fully decelerating one the
    previous move's cruise (and never more than the starts of its run). Vectorised.
    """
    k = len(length)
    a_max = float(np.max(accel)) if max_accel_mm_s2 is None else max_accel_mm_s2
    dp = 2.0 * np.minimum(a_max * (1.0 - ratio), accel) * length
    ps, pe = plan_v2(cap_v2, dp)
    reach = pe + dp
    tol = 1e-9 * (reach + 1e-300)
    can_accel = ps < reach - tol
    delayed = ~can_accel
    sets = can_accel & ((ps + dp > pe + tol) | np.concatenate((delayed[1:], [False])))
    raw = 0.5 * (ps + reach)  # Klipper's peak_cruise_v2 (not capped by the setting move's own limit)
    own = np.minimum(v_max**2, raw)  # the setting move's cruise, which a decelerating run inherits
    pos = np.arange(k)
    # full-acceleration moves: the peak of the next peak-setting move (one always follows: the last
    # move ends at rest, so it decelerates); decelerating moves: the previous one (the first move
    # starts at rest, so it can accelerate)
    nxt = np.minimum.accumulate(np.where(sets, pos, k)[::-1])[::-1]
    prv = np.maximum.accumulate(np.where(sets, pos, -1))
    own_ext, raw_ext = np.concatenate((own, [np.inf])), np.concatenate((raw, [np.inf]))
    peak = np.where(sets, own, np.where(delayed, own_ext[prv], raw_ext[np.minimum(nxt, k)]))
    return peak, delayed


def _run_cummin(values: np.ndarray, run: np.ndarray) -> np.ndarray:
    """Cumulative minimum restarting at each new ``run`` id (ids non-decreasing): log2(k) doubling passes."""
    c = values.copy()
    shift = 1
    while shift < len(c):
        same = run[shift:] == run[:-shift]
        c[shift:] = np.where(same, np.minimum(c[shift:], c[:-shift]), c[shift:])
        shift *= 2
    return c


def _klipper_times(length, v_max, accel, s2, e2, cap, ratio, a_max) -> tuple[np.ndarray, ...]:
    """(time, start v^2, end v^2, peak speed) with the minimum_cruise_ratio cruise caps (set_junction)."""
    peak, delayed = cruise_cap_v2(cap, length, accel, v_max, ratio, a_max)
    cruise = np.minimum.reduce([0.5 * (s2 + e2) + accel * length, v_max**2, peak])
    if delayed.any():  # a decelerating run: cruise no faster than any start so far in the run
        j = np.flatnonzero(delayed)
        cruise[j] = np.minimum(peak[j], _run_cummin(s2[j], np.cumsum(~delayed)[j]))
    v0_2, v1_2 = np.minimum(s2, cruise), np.minimum(e2, cruise)
    v0, v1, vc = np.sqrt(v0_2), np.sqrt(v1_2), np.sqrt(cruise)
    accel_d = (cruise - v0_2) / (2.0 * accel)
    decel_d = (cruise - v1_2) / (2.0 * accel)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (
            np.where(vc + v0 > 0, accel_d / (0.5 * (v0 + vc)), 0.0)
            + np.where(vc > 0, (length - accel_d - decel_d) / vc, 0.0)
            + np.where(vc + v1 > 0, decel_d / (0.5 * (v1 + vc)), 0.0)
        )
    return t, v0_2, v1_2, vc


def estimate_moves(
    starts: np.ndarray,
    ends: np.ndarray,
    feeds: np.ndarray,
    motion: Motion,
    stop_before: np.ndarray | None = None,
) -> MoveTimes:
    """Time each move of a path (k,3 starts/ends in mm, k feeds in mm/s), starting and ending at rest.

    ``stop_before[i]`` forces the machine to rest at the start of move i (a dwell or valve op came
    between). Zero-length moves take no time and are skipped for cornering (a stop on one carries to
    the next real move). Raises BadInput for a non-positive or non-finite feed.
    """
    starts = np.asarray(starts, dtype=float).reshape(-1, 3)
    ends = np.asarray(ends, dtype=float).reshape(-1, 3)
    feeds = np.asarray(feeds, dtype=float).reshape(-1)
    k = len(feeds)
    if starts.shape != ends.shape or len(starts) != k:
        raise BadInput(f"estimate_moves: {len(starts)} starts, {len(ends)} ends, {k} feeds")
    bad = ~(np.isfinite(feeds) & (feeds > 0))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise BadInput(f"move {i}: feed_mm_s must be a positive number, got {feeds[i]!r}")
    if not (np.isfinite(starts).all() and np.isfinite(ends).all()):
        raise BadInput("estimate_moves: coordinates must be finite")
    stop = np.zeros(k, dtype=bool) if stop_before is None else np.asarray(stop_before, dtype=bool)
    d = ends - starts
    length = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])  # as Klipper sums
    nz = np.flatnonzero(length >= ZERO_LENGTH_MM)
    time_s = np.zeros(k)
    v0 = np.zeros(k)
    v1 = np.zeros(k)
    vp = np.zeros(k)
    v_max = np.zeros(k)
    acc = np.zeros(k)
    length = np.where(length >= ZERO_LENGTH_MM, length, 0.0)
    if len(nz):
        ln = length[nz]
        unit = d[nz] * (1.0 / ln)[:, None]  # Klipper's axes_r = d * (1 / move_d)
        vm, a = _axis_limits(unit, feeds[nz], motion)
        cap = junction_v2(unit, ln, a, vm, motion)
        # a stop requested before a zero-length move carries over to the next real move
        cs = np.concatenate(([0], np.cumsum(stop)))
        prev_end = np.concatenate(([0], nz[:-1] + 1))
        stop_nz = (cs[nz + 1] - cs[prev_end]) > 0
        cap[stop_nz] = 0.0
        cap[0] = 0.0
        s2, e2 = plan_v2(cap, 2.0 * a * ln)
        if motion.minimum_cruise_ratio > 0:
            r, a_max = motion.minimum_cruise_ratio, motion.max_accel_mm_s2
            t, s2, e2, peak = _klipper_times(ln, vm, a, s2, e2, cap, r, a_max)
        else:
            t, peak = trapezoid_times(ln, vm, a, s2, e2)
        time_s[nz], vp[nz], v_max[nz], acc[nz] = t, peak, vm, a
        v0[nz], v1[nz] = np.sqrt(s2), np.sqrt(e2)
        from_rest = np.zeros(k, dtype=bool)
        from_rest[nz] = stop_nz
        from_rest[nz[0]] = True
    else:
        from_rest = np.zeros(k, dtype=bool)
    return MoveTimes(time_s, length, v0, v1, vp, v_max, acc, from_rest)


@dataclass
class TimeEstimate:
    """Estimated print time of a toolpath with its breakdown (seconds)."""

    total_s: float
    printing_s: float
    travel_s: float
    lifts_s: float
    dwells_s: float
    tool_changes_s: float
    operator_s: float
    valve_s: float
    overhead_s: float
    by_layer_s: dict[str, float]  # "0", "1", ... by provenance layer; "other" for ops without one
    by_layer_breakdown_s: dict[str, dict[str, float]]  # the same, split by category
    moves: int
    stops: int  # junctions where the machine comes to rest because of a non-motion op
    per_op_s: np.ndarray = field(repr=False)  # time of each op, in toolpath order
    sync_delays_s: float = 0.0  # motion.sync_delay_s each time motion starts from rest

    CATEGORIES = (
        "printing_s",
        "travel_s",
        "lifts_s",
        "dwells_s",
        "tool_changes_s",
        "operator_s",
        "valve_s",
        "overhead_s",
        "sync_delays_s",
    )

    def breakdown(self) -> dict[str, float]:
        return {c: getattr(self, c) for c in self.CATEGORIES}

    def to_dict(self) -> dict:
        return {
            "total_s": self.total_s,
            **self.breakdown(),
            "by_layer_s": dict(self.by_layer_s),
            "by_layer_breakdown_s": {k: dict(v) for k, v in self.by_layer_breakdown_s.items()},
            "moves": self.moves,
            "stops": self.stops,
        }


_CAT = {
    1: "printing_s",
    2: "travel_s",
    3: "lifts_s",
    4: "dwells_s",
    5: "tool_changes_s",
    6: "operator_s",
    7: "valve_s",
}


_CODE = {
    Comment: 0,
    Print: 1,
    Travel: 2,
    Dwell: 4,
    ToolChange: 5,
    OperatorPause: 6,
    DispenseOn: 7,
    DispenseOff: 7,
}


def _offset(profile: Profile, tool: int, op_index: int) -> tuple[float, float, float]:
    if not 0 <= tool < len(profile.tools):
        where = "toolpath start_tool" if op_index < 0 else f"op {op_index}"
        raise BadInput(f"{where}: tool {tool} is not in profile {profile.name!r}")
    return tuple(float(c) for c in profile.tools[tool].offset_mm)


def estimate(toolpath: Toolpath, profile: Profile) -> TimeEstimate:
    """Estimate the print time of ``toolpath`` on ``profile``'s machine (see the module docstring)."""
    ops = toolpath.ops
    n = len(ops)
    proc, motion = profile.process, profile.motion
    nt = len(profile.tools)
    offs = np.array([_offset(profile, t, -1) for t in range(nt)], dtype=float).reshape(nt, 3)
    _offset(profile, toolpath.start_tool, -1)
    # a few list comprehensions over the ops, then numpy (a Python loop per op is the slow part)
    types = [type(op) for op in ops]
    if not set(types) <= _CODE.keys():
        i = next(i for i, t in enumerate(types) if t not in _CODE)
        raise BadInput(f"op {i}: unknown op type {types[i].__name__}")
    code = _CODE.get
    cat = np.array([code(t) for t in types], dtype=np.int8).reshape(n)
    layer_of = np.array([op.prov.layer for op in ops], dtype=float).reshape(n)
    layer_of = np.where(np.isnan(layer_of), -1, layer_of).astype(np.int64)
    own = np.zeros(n)
    is_move = (cat == 1) | (cat == 2)
    idx = np.flatnonzero(is_move)
    moves = [op for op, t in zip(ops, types) if t is Travel or t is Print]
    cat[idx[[type(op) is Travel and op.kind in ("lift", "lower") for op in moves]]] = 3
    # dwells
    dw = np.flatnonzero(cat == 4)
    secs = np.array([ops[i].seconds for i in dw.tolist()], dtype=float)
    bad = ~(np.isfinite(secs) & (secs >= 0))
    if bad.any():
        i = int(dw[np.flatnonzero(bad)[0]])
        raise BadInput(f"op {i}: dwell seconds must be >= 0, got {ops[i].seconds!r}")
    own[dw] = secs
    # valves
    vv = np.flatnonzero(cat == 7)
    vtool = np.array([ops[i].tool for i in vv.tolist()], dtype=np.int64)
    bad = (vtool < 0) | (vtool >= nt)
    if bad.any():
        i = int(vv[np.flatnonzero(bad)[0]])
        raise BadInput(f"op {i}: tool {ops[i].tool} is not in profile {profile.name!r}")
    own[vv] = np.array([t.valve.switch_s for t in profile.tools])[vtool] if vv.size else 0.0
    # tool changes and operator pauses
    tc = np.flatnonzero(cat == 5)
    to_tool = [ops[i].to_tool for i in tc.tolist()]
    for i, t in zip(tc.tolist(), to_tool):
        _offset(profile, t, i)
    own[tc] = proc.tool_change_s
    own[cat == 6] = proc.ink_swap_s
    printing = travel = lifts_s = 0.0
    stops = 0
    sync = np.zeros(n)  # motion.sync_delay_s on each move that starts from rest
    if idx.size:
        # the active tool of each move (machine = plate + its offset) and where the machine must stop
        tool_seq = np.array([toolpath.start_tool, *to_tool], dtype=np.int64)
        mtool = tool_seq[np.searchsorted(tc, idx, side="right")]
        ends = np.array([op.to if type(op) is Travel else op.end for op in moves], dtype=float).reshape(-1, 3)
        feeds = np.array([op.feed_mm_s for op in moves], dtype=float)
        mach_end = ends + offs[mtool]
        start0 = np.asarray(toolpath.start, dtype=float) + offs[toolpath.start_tool]
        mach_start = np.vstack([start0[None, :], mach_end[:-1]])
        cs = np.concatenate(([0], np.cumsum(cat >= 4)))  # stopping ops before each op index
        prev = np.concatenate(([0], idx[:-1] + 1))
        stop_before = (cs[idx] - cs[prev]) > 0
        stops = int(stop_before.sum())
        mt = estimate_moves(mach_start, mach_end, feeds, motion, stop_before)
        own[idx] = mt.time_s
        sync[idx[mt.from_rest]] = motion.sync_delay_s
        mc = cat[idx]
        printing = float(mt.time_s[mc == 1].sum())
        travel = float(mt.time_s[mc == 2].sum())
        lifts_s = float(mt.time_s[mc == 3].sum())
    overhead = motion.command_overhead_s
    # commands per op: 1, plus a valve op's sync line (M400, valve.sync_command) -- no extra stop:
    # a valve op already brings the machine to rest
    cmds = (cat != 0).astype(float)
    if vv.size:
        synced = np.array([valve_sync_command(profile, t) is not None for t in range(nt)])
        cmds[vv] += synced[vtool]
    n_cmd = int(cmds.sum())
    per_op = own + overhead * cmds + sync
    dwells = float(own[cat == 4].sum())
    valve = float(own[cat == 7].sum())
    tools = float(own[cat == 5].sum())
    operator = float(own[cat == 6].sum())
    # by layer (provenance), vectorised: -1 collects the ops that have no layer
    present = np.unique(layer_of[per_op > 0])
    order = [int(v) for v in present if v >= 0] + ([-1] if (present < 0).any() else [])
    slot = np.searchsorted(present, layer_of)
    slot = np.clip(slot, 0, max(len(present) - 1, 0))
    by_layer: dict[str, float] = {}
    by_layer_cat: dict[str, dict[str, float]] = {}
    if len(present):
        tot = np.bincount(slot, weights=per_op, minlength=len(present))
        per_cat = {
            c: np.bincount(slot, weights=own * (cat == code), minlength=len(present))
            for code, c in _CAT.items()
        }
        ovh = np.bincount(slot, weights=overhead * cmds, minlength=len(present))
        syn = np.bincount(slot, weights=sync, minlength=len(present))
        for lay in order:
            j = int(np.searchsorted(present, lay))
            key = "other" if lay < 0 else str(lay)
            by_layer[key] = float(tot[j])
            row = {c: float(per_cat[c][j]) for c in _CAT.values()}
            row["overhead_s"] = float(ovh[j])
            row["sync_delays_s"] = float(syn[j])
            by_layer_cat[key] = {c: row[c] for c in TimeEstimate.CATEGORIES}
    return TimeEstimate(
        total_s=float(per_op.sum()),
        printing_s=printing,
        travel_s=travel,
        lifts_s=lifts_s,
        dwells_s=dwells,
        tool_changes_s=tools,
        operator_s=operator,
        valve_s=valve,
        overhead_s=overhead * n_cmd,
        by_layer_s=by_layer,
        by_layer_breakdown_s=by_layer_cat,
        moves=int(idx.size),
        stops=stops,
        per_op_s=per_op,
        sync_delays_s=float(sync.sum()),
    )


def format_duration(seconds: float) -> str:
    """'1 h 02 min 03 s' style, for tables."""
    s = int(round(seconds))
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    if h:
        return f"{h} h {m:02d} min {sec:02d} s"
    if m:
        return f"{m} min {sec:02d} s"
    return f"{seconds:.1f} s"
