"""Toolpath checks: collisions, machine travel, layer heights, coverage and the magnetization audit.

The ops are walked once by the IR replay (fab/replay.py); coverage and the audit are in fab/coverage.py.

Geometry (shapely 2, vectorised): every deposited filament is a footprint (its centreline buffered by
half the filament width, flat caps) with a flat top at its Z. A nozzle is a disc of its outer
diameter at the tip with a cone above it (half angle, height; above the cone a barrel as wide as the
cone's top). At horizontal distance rho from the nozzle axis its lowest point is
``z_tip + g(rho)``, ``g = max(0, rho - R0) / tan(half angle)``; for a path segment the gap to a
footprint is ``min_t z(t) + g(dist(c(t), footprint)) - top`` (convex in t: closed form for horizontal
and vertical moves, ternary search otherwise). Only material deposited *before* a move counts.

Rules:
- ``drag`` (error): a valve-closed move that travels sideways with less than ``process.clearance_mm``
  between the nozzle and material (a vertical lift/lower, and lead-in/out at print height, need only
  not to go below the top: they start or end beside the filament they serve);
- ``plow`` (error): a print move whose nozzle goes below the top of material already there;
- ``idle_nozzle`` (error): an idle nozzle (tip = active tip + active offset - idle offset, plate
  frame) below the top of printed material;
- ``out_of_travel`` (error): any move end, in machine coordinates (plate + active tool offset) outside
  the profile's axis travel;
- ``layer_height`` (error): a beam filament not at Z = (layer + 1) * layer height;
- ``state`` / ``tool_offset`` (error): a print with the valve closed or from a tool that is not active,
  a travel with a valve open, a valve left open at the end, a tool change whose offset or source tool
  disagrees with the profile / the active tool;
- ``coverage`` (info per layer: gap, row overlap, serpentine-turn and outside areas, worst voxel);
  ``coverage_gap`` error when more than 5 % of one voxel's area in a layer is uncovered (warning above
  0.5 %); ``coverage_overlap`` warning when more than 5 % of a voxel's area is deposited twice by rows
  along X (serpentine turns lie over the row ends they join by construction and are not counted);
- ``magnetization`` (error): fab.decode.decode of the toolpath against the design levels; each wrong
  voxel is named.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np
import shapely

from fab.profiles import Profile
from fab.replay import Replay, Violation
from fab.toolpath import (
    BeamPlacement,
    ToolChange,
    Toolpath,
)

Severity = Literal["error", "warning", "info"]
TOL_MM = 1e-6  # geometric tolerance (program text carries 4 decimals: 5e-5 mm rounding)
Z_TOL_MM = 1e-3  # contact tolerance in Z: touching the top of material is not going below it
LAYER_TOL_FRAC = 0.02  # layer_height: allowed |dz| as a fraction of the layer height
GAP_ERROR_FRAC = 0.05  # coverage_gap: uncovered fraction of one voxel's area that is an error
GAP_WARN_FRAC = 0.005
OVERLAP_WARN_FRAC = 0.05
MAX_PER_KIND = 25  # findings of one kind beyond this are folded into one summary finding
_NO_LEAD = ("lead_in", "lead_out")


@dataclass(frozen=True)
class Finding:
    """One check result: what, how bad, where (op, layer, voxel, plate coordinates) and why."""

    kind: str
    severity: Severity
    op_index: int | None
    layer: int | None
    voxel: int | None
    x_mm: float | None
    y_mm: float | None
    z_mm: float | None
    message: str
    beam: int | None = None

    def to_dict(self) -> dict:
        return asdict(self)


def has_errors(findings: Sequence[Finding]) -> bool:
    return any(f.severity == "error" for f in findings)


def counts(findings: Sequence[Finding]) -> dict[str, int]:
    c = {"error": 0, "warning": 0, "info": 0}
    for f in findings:
        c[f.severity] += 1
    return c


# --------------------------------------------------------------------------- walking the ops


@dataclass
class _Walk:
    """Arrays gathered in one pass over the ops (plate frame, active tool per move)."""

    op: np.ndarray  # (k,) op index of each move
    p0: np.ndarray  # (k, 3)
    p1: np.ndarray  # (k, 3)
    tool: np.ndarray  # (k,)
    is_print: np.ndarray  # (k,) bool
    needs_clearance: np.ndarray  # (k,) bool: valve-closed move that must keep clearance_mm
    layer: list  # provenance layer per move (None allowed)
    beam: list
    findings: list


# the replay's violations as findings: code -> (kind, message of (violation, profile), where)
_FINDINGS = {
    "start_tool": ("state", lambda v, p: f"toolpath start_tool {v.tool} is not in the profile", None),
    "travel_valve_open": (
        "state",
        lambda v, p: f"travel with the valve of T{v.other} open (deposits off-path)",
        lambda op: op.to,
    ),
    "print_start": (
        "state",
        lambda v, p: f"print starts at {_fmt(v.op.start)} but the nozzle is at {_fmt(v.pos)}",
        lambda op: op.start,
    ),
    "print_tool_inactive": ("state", lambda v, p: f"print with T{v.op.tool} while T{v.tool} is active", None),
    "print_valve_closed": ("state", lambda v, p: f"print with the valve of T{v.tool} closed", None),
    "ink_not_tool": (
        "state",
        lambda v, p: f"print marked {v.op.ink} ink but T{v.op.tool} carries the other",
        None,
    ),
    "valve_tool_inactive": (
        "state",
        lambda v, p: f"valve of T{v.op.tool} opened while T{v.tool} is active",
        None,
    ),
    "change_valve_open": ("state", lambda v, p: "tool change with a valve open", None),
    "change_from_inactive": (
        "tool_offset",
        lambda v, p: f"tool change from T{v.op.from_tool} but T{v.tool} is active",
        None,
    ),
    "change_offset": (
        "tool_offset",
        lambda v, p: (
            f"tool change to T{v.op.to_tool} carries offset {_fmt(v.op.offset_mm)} but the "
            f"profile {p.name} says {_fmt(v.want)}"
        ),
        None,
    ),
    "end_valve_open": ("state", lambda v, p: f"the toolpath ends with the valve of T{v.other} open", None),
}


def _state_finding(v: Violation, profile: Profile) -> Finding | None:
    """The finding for a replay violation (None for the rules only the emitter enforces)."""
    if v.code == "tool_unknown" and isinstance(v.op, ToolChange):
        return _f("tool_offset", "error", v.op_index, v.op, f"tool change to unknown tool T{v.op.to_tool}")
    entry = _FINDINGS.get(v.code)
    if entry is None:
        return None
    kind, message, at = entry
    return _f(kind, "error", v.op_index, v.op, message(v, profile), at(v.op) if at else None)


def _walk(tp: Toolpath, profile: Profile) -> _Walk:
    """One replay of the ops (fab/replay.py): its violations as findings, and the move arrays."""
    r = Replay(profile, tp.start_tool, tp.start, start_tol_mm=1e-4, record_moves=True)
    violations = list(r.violations)
    steps = r.steps  # one dispatch per op, here rather than in Replay.step (checks walk many ops)
    for i, op in enumerate(tp.ops):
        step = steps.get(type(op))
        found = step(i, op) if step is not None else r.step(i, op)
        if found:
            violations.extend(found)
    violations.extend(r.finish())
    findings = [f for f in (_state_finding(v, profile) for v in violations) if f is not None]
    moves = r.moves or []
    k = len(moves)
    op_i, p0, p1, tl, isp = zip(*moves) if moves else ((), (), (), (), ())
    ops = [tp.ops[i] for i in op_i]
    return _Walk(
        op=np.asarray(op_i, dtype=np.int64),
        p0=np.asarray(p0, dtype=float).reshape(k, 3),
        p1=np.asarray(p1, dtype=float).reshape(k, 3),
        tool=np.asarray(tl, dtype=np.int64),
        is_print=np.asarray(isp, dtype=bool),
        needs_clearance=np.asarray(
            [not pr and op.kind not in _NO_LEAD for op, pr in zip(ops, isp)], dtype=bool
        ),
        layer=[op.prov.layer for op in ops],
        beam=[op.prov.beam for op in ops],
        findings=findings,
    )


def _fmt(p) -> str:
    return "(" + ", ".join(f"{c:.3f}" for c in p) + ")"


def _f(kind, severity, op_index, op, message, at=None, voxel=None, layer=None, beam=None) -> Finding:
    prov = getattr(op, "prov", None)
    if layer is None and prov is not None:
        layer = prov.layer
    if beam is None and prov is not None:
        beam = prov.beam
    if at is None and op is not None:
        at = getattr(op, "to", None) or getattr(op, "end", None)
    x, y, z = (float(c) for c in at) if at is not None else (None, None, None)
    return Finding(kind, severity, op_index, layer, voxel, x, y, z, message, beam)


# --------------------------------------------------------------------------- geometry helpers


def _voxel_at(beams: Sequence[BeamPlacement], x: float, y: float) -> tuple[int | None, int | None]:
    """(beam, voxel) whose footprint holds (x, y), or (None, None)."""
    for b in beams:
        x0, y0 = b.origin_mm
        if x0 - TOL_MM <= x <= x0 + b.length_mm + TOL_MM and y0 - TOL_MM <= y <= y0 + b.width_mm + TOL_MM:
            v = int(min(max((x - x0) // b.voxel_length_mm, 0), len(b.levels) - 1))
            return b.index, v
    return None, None


def _footprints(p0: np.ndarray, p1: np.ndarray, width: float) -> np.ndarray:
    """Flat-capped buffers of the XY centrelines (round dots for zero-length deposits)."""
    lines = shapely.linestrings(np.stack([p0[:, :2], p1[:, :2]], axis=1))
    flat = shapely.buffer(lines, width / 2.0, cap_style="flat")
    short = np.hypot(*(p1[:, :2] - p0[:, :2]).T) < TOL_MM
    if short.any():
        flat[short] = shapely.buffer(shapely.points(p0[short, :2]), width / 2.0)
    return flat


def _path_geoms(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """XY path of each move: a LineString, or a Point for a vertical move."""
    out = shapely.linestrings(np.stack([p0[:, :2], p1[:, :2]], axis=1))
    vert = np.hypot(*(p1[:, :2] - p0[:, :2]).T) < TOL_MM
    if vert.any():
        out[vert] = shapely.points(p0[vert, :2])
    return out


@dataclass(frozen=True)
class _NozzleShape:
    r0: float
    slope: float  # dz per mm of radius on the cone (1/tan); huge for a straight barrel
    r_top: float


def _shape(profile: Profile, tool: int) -> _NozzleShape:
    n = profile.tools[tool].nozzle
    r0 = n.outer_diameter_mm / 2.0
    tan_a = math.tan(math.radians(n.cone_half_angle_deg))
    if tan_a <= 1e-9:
        return _NozzleShape(r0, 1e9, r0)
    return _NozzleShape(r0, 1.0 / tan_a, r0 + n.cone_height_mm * tan_a)


def _gaps(
    m0: np.ndarray, m1: np.ndarray, feet: np.ndarray, tops: np.ndarray, shape: _NozzleShape
) -> tuple[np.ndarray, np.ndarray]:
    """(gap, t at the minimum) between nozzle paths m0->m1 (P,3) and footprints (P) of top ``tops``."""
    dz = m1[:, 2] - m0[:, 2]
    hlen = np.hypot(*(m1[:, :2] - m0[:, :2]).T)

    P = len(tops)
    t_best = np.zeros(P)
    horizontal = np.abs(dz) <= TOL_MM
    vertical = ~horizontal & (hlen < TOL_MM)
    general = ~horizontal & ~vertical
    gap = np.empty(P)
    simple = horizontal | vertical
    if simple.any():
        paths = _path_geoms(m0[simple], m1[simple])
        rho = shapely.distance(paths, feet[simple])
        zmin = np.minimum(m0[simple, 2], m1[simple, 2])
        gap[simple] = zmin + np.maximum(rho - shape.r0, 0.0) * shape.slope - tops[simple]
        t_best[simple] = np.where(m1[simple, 2] < m0[simple, 2], 1.0, 0.0)
        # where along a horizontal path the footprint is nearest (for the finding's coordinates)
        hs = np.flatnonzero(simple)[horizontal[simple]]
        if hs.size:
            near = shapely.shortest_line(paths[horizontal[simple]], feet[hs])
            pts = shapely.get_coordinates(shapely.get_point(near, 0))
            seg = m1[hs, :2] - m0[hs, :2]
            t_best[hs] = np.clip(
                np.einsum("ij,ij->i", pts - m0[hs, :2], seg)
                / np.maximum(np.einsum("ij,ij->i", seg, seg), 1e-30),
                0,
                1,
            )
    if general.any():
        g = np.flatnonzero(general)
        lo, hi = np.zeros(g.size), np.ones(g.size)
        sub0, sub1, sf, st = m0[g], m1[g], feet[g], tops[g]

        def fg(t):
            c = sub0 + (sub1 - sub0) * t[:, None]
            rho = shapely.distance(shapely.points(c[:, :2]), sf)
            return c[:, 2] + np.maximum(rho - shape.r0, 0.0) * shape.slope - st

        for _ in range(60):  # convex in t: ternary search, interval shrinks by (2/3)^60 ~ 3e-11
            a = lo + (hi - lo) / 3.0
            b = hi - (hi - lo) / 3.0
            left = fg(a) <= fg(b)
            hi = np.where(left, b, hi)
            lo = np.where(left, lo, a)
        tm = 0.5 * (lo + hi)
        cand = np.stack([fg(np.zeros(g.size)), fg(np.ones(g.size)), fg(tm)], axis=1)
        which = np.argmin(cand, axis=1)
        gap[g] = cand[np.arange(g.size), which]
        t_best[g] = np.choose(which, [np.zeros(g.size), np.ones(g.size), tm])
    return gap, t_best


# --------------------------------------------------------------------------- checks


def _collisions(
    w: _Walk,
    deposit: np.ndarray,
    feet: np.ndarray,
    tops: np.ndarray,
    tree: shapely.STRtree,
    m0: np.ndarray,
    m1: np.ndarray,
    shape: _NozzleShape,
    required: np.ndarray,
    sel: np.ndarray,
) -> list[tuple[int, int, float, float]]:
    """(move, deposit, gap, t) of every move in ``sel`` whose nozzle comes closer than ``required``."""
    if not sel.any() or len(deposit) == 0:
        return []
    moves = np.flatnonzero(sel)
    zmin = np.minimum(m0[moves, 2], m1[moves, 2])
    # the highest material already there bounds how far out the cone can reach
    dep_op = w.op[deposit]
    run_max = np.maximum.accumulate(tops)
    n_before = np.searchsorted(dep_op, w.op[moves], side="left")
    hmax = np.where(n_before > 0, run_max[np.maximum(n_before - 1, 0)], -np.inf)
    rise = hmax - zmin + required[moves]
    live = rise > Z_TOL_MM
    if not live.any():
        return []
    moves, zmin, rise = moves[live], zmin[live], rise[live]
    reach = np.minimum(shape.r0 + rise / shape.slope, shape.r_top) + TOL_MM
    qi, fi = tree.query(_path_geoms(m0[moves], m1[moves]), predicate="dwithin", distance=reach)
    mv = moves[qi]
    keep = (dep_op[fi] < w.op[mv]) & (tops[fi] > zmin[qi] - required[mv] + Z_TOL_MM)
    mv, fi = mv[keep], fi[keep]
    if mv.size == 0:
        return []
    gap, t = _gaps(m0[mv], m1[mv], feet[fi], tops[fi], shape)
    bad = gap < required[mv] - Z_TOL_MM
    out = []
    worst: dict[int, tuple[int, float, float]] = {}
    for m, f, g, tt in zip(mv[bad].tolist(), fi[bad].tolist(), gap[bad].tolist(), t[bad].tolist()):
        if m not in worst or g < worst[m][1]:
            worst[m] = (f, g, tt)
    for m in sorted(worst):
        f, g, tt = worst[m]
        out.append((m, f, g, tt))
    return out


def run_checks(toolpath: Toolpath, profile: Profile, designs: Sequence | None = None) -> list[Finding]:
    """Run every check on ``toolpath`` for ``profile``; ``designs`` (one per beam) give the levels to audit
    against (default: the levels recorded in the toolpath's beam placements)."""
    w = _walk(toolpath, profile)
    findings = list(w.findings)
    ops = toolpath.ops
    beams = toolpath.beams
    offs = np.array([t.offset_mm for t in profile.tools], dtype=float)
    nt = len(profile.tools)
    valid_tool = (w.tool >= 0) & (w.tool < nt)
    tool_off = offs[np.clip(w.tool, 0, nt - 1)]

    # ---- machine travel (every move end; the start) in machine coordinates
    m = profile.motion
    lo = np.array([m.x.min_mm, m.y.min_mm, m.z.min_mm]) - 1e-6
    hi = np.array([m.x.max_mm, m.y.max_mm, m.z.max_mm]) + 1e-6
    mach = w.p1 + tool_off
    out = np.flatnonzero(valid_tool & np.any((mach < lo) | (mach > hi), axis=1))
    for k in out.tolist():
        ax = int(np.flatnonzero((mach[k] < lo) | (mach[k] > hi))[0])
        i = int(w.op[k])
        b, v = _voxel_at(beams, w.p1[k, 0], w.p1[k, 1])
        findings.append(
            _f(
                "out_of_travel",
                "error",
                i,
                ops[i],
                f"T{int(w.tool[k])} moves to machine {'XYZ'[ax]} = {mach[k, ax]:.3f} mm, outside the travel "
                f"{lo[ax] + 1e-6:g}..{hi[ax] - 1e-6:g} mm of profile {profile.name}",
                w.p1[k],
                voxel=v,
            )
        )

    # ---- layer heights of beam filaments
    for k in np.flatnonzero(w.is_print).tolist():
        i = int(w.op[k])
        op = ops[i]
        b_i, layer = op.prov.beam, op.prov.layer
        if b_i is None or layer is None or not 0 <= b_i < len(beams):
            continue
        h = beams[b_i].layer_height_mm
        want = (layer + 1) * h
        for z in (w.p0[k, 2], w.p1[k, 2]):
            if abs(z - want) > max(LAYER_TOL_FRAC * h, Z_TOL_MM):
                _, v = _voxel_at(beams, w.p1[k, 0], w.p1[k, 1])
                findings.append(
                    _f(
                        "layer_height",
                        "error",
                        i,
                        op,
                        f"beam {b_i} layer {layer} filament at Z = {z:.4f} mm, expected (layer + 1) x "
                        f"{h} = {want:.4f} mm",
                        w.p1[k],
                        voxel=v,
                    )
                )
                break

    # ---- collisions against deposited material
    deposit = np.flatnonzero(w.is_print)
    width = profile.process.filament_width_mm
    if deposit.size:
        feet = _footprints(w.p0[deposit], w.p1[deposit], width)
        tops = np.maximum(w.p0[deposit, 2], w.p1[deposit, 2])
        tree = shapely.STRtree(feet)
        clearance = profile.process.clearance_mm
        hlen = np.hypot(*(w.p1[:, :2] - w.p0[:, :2]).T)
        req_travel = np.where(w.needs_clearance & (hlen >= TOL_MM), clearance, 0.0)
        zero = np.zeros(len(w.op))
        for tool in range(nt):
            shape = _shape(profile, tool)
            active = w.tool == tool
            # the active nozzle: valve-closed moves (drag) and prints (plow)
            for kind, sel, req in (
                ("drag", active & ~w.is_print, req_travel),
                ("plow", active & w.is_print, zero),
            ):
                for mv, f, gap, t in _collisions(w, deposit, feet, tops, tree, w.p0, w.p1, shape, req, sel):
                    findings.append(_collision_finding(kind, w, ops, beams, deposit, mv, f, gap, t, req[mv]))
            # this tool idle while another one works
            for other in range(nt):
                if other == tool:
                    continue
                sel = w.tool == other
                if not sel.any():
                    continue
                shift = offs[other] - offs[tool]
                hits = _collisions(w, deposit, feet, tops, tree, w.p0 + shift, w.p1 + shift, shape, zero, sel)
                for mv, f, gap, t in hits:
                    fd = _collision_finding("idle_nozzle", w, ops, beams, deposit, mv, f, gap, t, 0.0, shift)
                    findings.append(
                        Finding(
                            **{
                                **fd.to_dict(),
                                "message": f"idle T{tool} (while T{other} works) " + fd.message,
                            }
                        )
                    )

    # ---- coverage and the magnetization audit need the beams
    if beams:
        from fab.coverage import audit, coverage

        findings.extend(coverage(w, beams, width))
        findings.extend(audit(toolpath, profile, designs))
    else:
        findings.append(
            _f(
                "coverage",
                "info",
                None,
                None,
                "no beam placements in the toolpath: coverage and magnetization audit skipped",
            )
        )
    return _fold(findings)


def _collision_finding(kind, w, ops, beams, deposit, mv, f, gap, t, required, shift=None) -> Finding:
    i = int(w.op[mv])
    a, b = w.p0[mv], w.p1[mv]
    if shift is not None:
        a, b = a + shift, b + shift
    at = a + (b - a) * t
    dep_i = int(w.op[deposit[f]])
    dep = ops[dep_i]
    bi, v = _voxel_at(beams, at[0], at[1])
    top = float(max(dep.start[2], dep.end[2]))
    what = {
        "drag": f"{getattr(ops[i], 'kind', 'travel')} move drags the nozzle",
        "plow": "print move plows the nozzle",
        "idle_nozzle": "nozzle passes",
    }[kind]
    need = f" (needs {required:.3f} mm clearance)" if required > 0 else ""
    msg = (
        f"{what} {(-gap) if gap < 0 else gap:.3f} mm {'into' if gap < 0 else 'above'} material of op {dep_i}"
        f" (top Z = {top:.3f} mm{', layer ' + str(dep.prov.layer) if dep.prov.layer is not None else ''})"
        f"{need}"
    )
    layer = ops[i].prov.layer if ops[i].prov.layer is not None else dep.prov.layer
    return Finding(kind, "error", i, layer, v, float(at[0]), float(at[1]), float(at[2]), msg, bi)


def _fold(findings: list[Finding]) -> list[Finding]:
    """Keep at most MAX_PER_KIND findings per (kind, severity); fold the rest into one line."""
    seen: dict[tuple[str, str], int] = {}
    out: list[Finding] = []
    for f in findings:
        key = (f.kind, f.severity)
        seen[key] = seen.get(key, 0) + 1
        if seen[key] <= MAX_PER_KIND:
            out.append(f)
    for (kind, sev), n in seen.items():
        if n > MAX_PER_KIND:
            out.append(
                _f(
                    kind,
                    sev,
                    None,
                    None,
                    f"... and {n - MAX_PER_KIND} more {kind} findings",
                )
            )
    return out
