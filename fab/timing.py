"""Print-time estimation: trapezoidal motion with junction speeds and lookahead, plus every non-motion op.

Motion model (after Klipper's ``toolhead.py``, written independently here, vectorised with numpy):

- each move cruises at most at ``min(feed, axis max speed / |axis share|)`` over the axes it moves, and
  accelerates at ``min(path accel, axis max accel / |axis share|)`` (so a Z lift is held to Z's limits);
- the speed at the junction of two moves is limited by junction deviation (Marlin/Klipper: the speed
  of a virtual arc of deviation ``junction_deviation_mm``, and that arc must touch each move no
  further than mid-move), or by square-corner velocity (Klipper's mapping onto a deviation), or is 0
  (``junction: stop``); a full reversal always stops;
- lookahead: a backward pass makes every junction speed reachable when braking to a stop at the end
  (or before any dwell, valve, tool change or pause op, which all stop the machine) and a forward pass
  caps it by what acceleration from the previous junction can reach. Both passes are min-plus
  recurrences, evaluated exactly as reversed/forward cumulative minima over prefix sums (no Python
  loop), so 10^6 moves take well under a second;
- each move is then a trapezoid (or a triangle when it cannot reach cruise speed).

Klipper's "smoothed" accel-to-decel limit is not modelled (the profiles do not carry it).
Non-motion time: dwells (their seconds), valve switching (the tool's ``valve.switch_s`` per
DispenseOn/Off), tool changes (``process.tool_change_s``), operator pauses (``process.ink_swap_s``),
and ``motion.command_overhead_s`` for every op that becomes a command (all but comments).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fab.errors import BadInput
from fab.profiles import Motion, Profile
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
REVERSAL_COS = 0.999999  # Klipper's threshold: a junction this close to a U-turn stops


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
    cos_theta = -np.einsum("ij,ij->i", prev_u, cur_u)  # Klipper's sign: -1 straight on, +1 reversal
    reversal = cos_theta > REVERSAL_COS
    cos_theta = np.clip(cos_theta, -REVERSAL_COS, REVERSAL_COS)
    sin_d2 = np.sqrt(0.5 * (1.0 - cos_theta))
    r_jd = sin_d2 / (1.0 - sin_d2)
    tan_d2 = sin_d2 / np.sqrt(0.5 * (1.0 + cos_theta))
    if motion.junction == "deviation":
        jd = motion.junction_deviation_mm
    else:  # square_corner: Klipper's mapping so a 90-degree corner at full accel runs at scv
        jd = motion.square_corner_velocity_mm_s**2 * (math.sqrt(2.0) - 1.0) / motion.max_accel_mm_s2
    a_prev, a_cur = accel[:-1], accel[1:]
    lim = np.minimum.reduce(
        [
            r_jd * jd * a_cur,
            r_jd * jd * a_prev,
            0.5 * length[1:] * tan_d2 * a_cur,  # the virtual arc touches each move before mid-move
            0.5 * length[:-1] * tan_d2 * a_prev,
            v_max[1:] ** 2,
            v_max[:-1] ** 2,
        ]
    )
    out[1:] = np.where(reversal, 0.0, lim)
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
    length = np.sqrt(np.einsum("ij,ij->i", d, d))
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
        unit = d[nz] / ln[:, None]
        vm, a = _axis_limits(unit, feeds[nz], motion)
        cap = junction_v2(unit, ln, a, vm, motion)
        # a stop requested before a zero-length move carries over to the next real move
        cs = np.concatenate(([0], np.cumsum(stop)))
        prev_end = np.concatenate(([0], nz[:-1] + 1))
        stop_nz = (cs[nz + 1] - cs[prev_end]) > 0
        cap[stop_nz] = 0.0
        cap[0] = 0.0
        s2, e2 = plan_v2(cap, 2.0 * a * ln)
        t, peak = trapezoid_times(ln, vm, a, s2, e2)
        time_s[nz], vp[nz], v_max[nz], acc[nz] = t, peak, vm, a
        v0[nz], v1[nz] = np.sqrt(s2), np.sqrt(e2)
    return MoveTimes(time_s, length, v0, v1, vp, v_max, acc)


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
    moves: int
    stops: int  # junctions where the machine comes to rest because of a non-motion op
    per_op_s: np.ndarray = field(repr=False)  # time of each op, in toolpath order

    CATEGORIES = (
        "printing_s",
        "travel_s",
        "lifts_s",
        "dwells_s",
        "tool_changes_s",
        "operator_s",
        "valve_s",
        "overhead_s",
    )

    def breakdown(self) -> dict[str, float]:
        return {c: getattr(self, c) for c in self.CATEGORIES}

    def to_dict(self) -> dict:
        return {
            "total_s": self.total_s,
            **self.breakdown(),
            "by_layer_s": dict(self.by_layer_s),
            "moves": self.moves,
            "stops": self.stops,
        }


def _offset(profile: Profile, tool: int, op_index: int) -> tuple[float, float, float]:
    if not 0 <= tool < len(profile.tools):
        where = "toolpath start_tool" if op_index < 0 else f"op {op_index}"
        raise BadInput(f"{where}: tool {tool} is not in profile {profile.name!r}")
    return tuple(float(c) for c in profile.tools[tool].offset_mm)


def estimate(toolpath: Toolpath, profile: Profile) -> TimeEstimate:
    """Estimate the print time of ``toolpath`` on ``profile``'s machine (see the module docstring)."""
    n = len(toolpath.ops)
    proc, motion = profile.process, profile.motion
    per_op = np.zeros(n)
    move_idx: list[int] = []
    starts: list[tuple] = []
    ends: list[tuple] = []
    feeds: list[float] = []
    stop_flags: list[bool] = []
    cat = np.zeros(n, dtype=np.int8)  # 0 other, 1 printing, 2 travel, 3 lifts
    dwells = valve = tools = operator = 0.0
    pending_stop = False
    # moves are timed in machine coordinates (plate + active tool's offset): a tool change does not
    # move the machine even though the active nozzle tip jumps in the plate frame
    tool = toolpath.start_tool
    off = _offset(profile, tool, -1)
    pos = tuple(toolpath.start[j] + off[j] for j in range(3))
    overhead = motion.command_overhead_s
    n_cmd = 0
    for i, op in enumerate(toolpath.ops):
        if isinstance(op, Travel):
            move_idx.append(i)
            to = (op.to[0] + off[0], op.to[1] + off[1], op.to[2] + off[2])
            starts.append(pos)
            ends.append(to)
            feeds.append(op.feed_mm_s)
            stop_flags.append(pending_stop)
            pending_stop = False
            cat[i] = 3 if op.kind in ("lift", "lower") else 2
            pos = to
        elif isinstance(op, Print):
            move_idx.append(i)
            to = (op.end[0] + off[0], op.end[1] + off[1], op.end[2] + off[2])
            starts.append(pos)
            ends.append(to)
            feeds.append(op.feed_mm_s)
            stop_flags.append(pending_stop)
            pending_stop = False
            cat[i] = 1
            pos = to
        elif isinstance(op, Comment):
            continue
        else:
            pending_stop = True
            if isinstance(op, Dwell):
                if not (math.isfinite(op.seconds) and op.seconds >= 0):
                    raise BadInput(f"op {i}: dwell seconds must be >= 0, got {op.seconds!r}")
                t = op.seconds
                dwells += t
            elif isinstance(op, (DispenseOn, DispenseOff)):
                if not 0 <= op.tool < len(profile.tools):
                    raise BadInput(f"op {i}: tool {op.tool} is not in profile {profile.name!r}")
                t = profile.tools[op.tool].valve.switch_s
                valve += t
            elif isinstance(op, ToolChange):
                t = proc.tool_change_s
                tools += t
                off = _offset(profile, op.to_tool, i)
            elif isinstance(op, OperatorPause):
                t = proc.ink_swap_s
                operator += t
            else:  # pragma: no cover - the IR has no other op types
                raise BadInput(f"op {i}: unknown op type {type(op).__name__}")
            per_op[i] += t
        n_cmd += 1
        per_op[i] += overhead
    if move_idx:
        mt = estimate_moves(
            np.asarray(starts, dtype=float),
            np.asarray(ends, dtype=float),
            np.asarray(feeds, dtype=float),
            motion,
            np.asarray(stop_flags, dtype=bool),
        )
        idx = np.asarray(move_idx)
        per_op[idx] += mt.time_s
        move_t = np.zeros(n)
        move_t[idx] = mt.time_s
        printing = float(move_t[cat == 1].sum())
        travel = float(move_t[cat == 2].sum())
        lifts = float(move_t[cat == 3].sum())
    else:
        printing = travel = lifts = 0.0
    by_layer: dict[str, float] = {}
    for i, op in enumerate(toolpath.ops):
        if per_op[i]:
            layer = op.prov.layer
            key = "other" if layer is None else str(layer)
            by_layer[key] = by_layer.get(key, 0.0) + float(per_op[i])
    by_layer = dict(
        sorted(by_layer.items(), key=lambda kv: (kv[0] == "other", int(kv[0]) if kv[0].isdigit() else 0))
    )
    stops = int(sum(stop_flags))
    return TimeEstimate(
        total_s=float(per_op.sum()),
        printing_s=printing,
        travel_s=travel,
        lifts_s=lifts,
        dwells_s=dwells,
        tool_changes_s=tools,
        operator_s=operator,
        valve_s=valve,
        overhead_s=overhead * n_cmd,
        by_layer_s=by_layer,
        moves=len(move_idx),
        stops=stops,
        per_op_s=per_op,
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
