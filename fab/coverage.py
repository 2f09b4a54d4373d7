"""Coverage and the magnetization audit: the checks that need the beams (fab/checks.py runs them).

Coverage: per beam and layer, the area left uncovered and deposited twice against the voxel
rectangles (``coverage`` info, ``coverage_gap`` / ``coverage_overlap`` findings). Audit: fab.decode
of the toolpath against the design levels, voxel by voxel (``magnetization``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely

from fab.checks import (
    GAP_ERROR_FRAC,
    GAP_WARN_FRAC,
    OVERLAP_WARN_FRAC,
    TOL_MM,
    Finding,
    Severity,
    _f,
    _footprints,
    _Walk,
)
from fab.profiles import Profile
from fab.toolpath import BeamPlacement, Toolpath


def _area_per_voxel(feet: np.ndarray, vx: np.ndarray, y_lo: float, y_hi: float) -> np.ndarray:
    """Sum over footprints of their area inside each voxel strip [vx[v], vx[v+1]] x [y_lo, y_hi].

    Axis-aligned rectangles (every row along X) are done in closed form from their bounds; any other
    footprint is clipped by shapely.
    """
    m = len(vx) - 1
    bx = shapely.bounds(feet)
    rect = np.abs(shapely.area(feet) - (bx[:, 2] - bx[:, 0]) * (bx[:, 3] - bx[:, 1])) < 1e-9
    out = np.zeros(m)
    r = bx[rect]
    if r.size:
        dy = np.clip(np.minimum(r[:, 3], y_hi) - np.maximum(r[:, 1], y_lo), 0.0, None)
        dx = np.clip(
            np.minimum(r[:, 2, None], vx[None, 1:]) - np.maximum(r[:, 0, None], vx[None, :-1]), 0.0, None
        )
        out += (dx * dy[:, None]).sum(axis=0)
    for f in feet[~rect]:
        out += [shapely.area(shapely.clip_by_rect(f, vx[v], y_lo, vx[v + 1], y_hi)) for v in range(m)]
    return out


def coverage(w: _Walk, beams: Sequence[BeamPlacement], width: float) -> list[Finding]:
    """Per beam and layer: uncovered and double-deposited area against the voxel rectangles.

    Gaps count every deposit of the layer; overlap counts the rows along X only, since serpentine turns
    (deposits along Y at run ends) necessarily lay over the row ends they join (their area is
    reported in the info line).
    """
    out: list[Finding] = []
    deposit = np.flatnonzero(w.is_print)
    if deposit.size == 0:
        return out
    p0, p1 = w.p0[deposit], w.p1[deposit]
    feet = _footprints(p0, p1, width)
    zc = 0.5 * (p0[:, 2] + p1[:, 2])
    along_x = np.abs(p1[:, 0] - p0[:, 0]) >= np.abs(p1[:, 1] - p0[:, 1])
    bx = shapely.bounds(feet)
    for b in beams:
        x0, y0 = b.origin_mm
        rect = shapely.box(x0, y0, x0 + b.length_mm, y0 + b.width_mm)
        lv = b.voxel_length_mm
        m = len(b.levels)
        vox = shapely.box(x0 + np.arange(m) * lv, y0, x0 + (np.arange(m) + 1) * lv, y0 + b.width_mm)
        vox_area = lv * b.width_mm
        area = b.length_mm * b.width_mm
        h = b.layer_height_mm
        near = (bx[:, 2] > x0 + TOL_MM) & (bx[:, 0] < x0 + b.length_mm - TOL_MM)
        near &= (bx[:, 3] > y0 + TOL_MM) & (bx[:, 1] < y0 + b.width_mm - TOL_MM)
        for k in range(b.layers):
            sel = near & (np.abs(zc - (k + 1) * h) <= 0.25 * h)
            fk = feet[sel]
            fx = along_x[sel]
            # one union per layer, clipped to each voxel rectangle (clip_by_rect is the fast path)
            union = shapely.union_all(fk) if fk.size else shapely.Polygon()
            vx = x0 + np.arange(m + 1) * lv
            covered_v = np.array(
                [
                    shapely.area(shapely.clip_by_rect(union, vx[v], y0, vx[v + 1], y0 + b.width_mm))
                    for v in range(m)
                ]
            )
            rows = fk[fx]
            over_vox = np.zeros(m)
            if rows.size > 1:
                union_rows = union if fx.all() else shapely.union_all(rows)
                once = np.array(
                    [
                        shapely.area(shapely.clip_by_rect(union_rows, vx[v], y0, vx[v + 1], y0 + b.width_mm))
                        for v in range(m)
                    ]
                )
                over_vox = np.clip(_area_per_voxel(rows, vx, y0, y0 + b.width_mm) - once, 0.0, None)
            per_vox = np.clip(vox_area - covered_v, 0.0, None) / vox_area
            gap_area = float((per_vox * vox_area).sum())
            outside = (
                fk[
                    (shapely.bounds(fk)[:, 0] < x0 - TOL_MM)
                    | (shapely.bounds(fk)[:, 2] > x0 + b.length_mm + TOL_MM)
                    | (shapely.bounds(fk)[:, 1] < y0 - TOL_MM)
                    | (shapely.bounds(fk)[:, 3] > y0 + b.width_mm + TOL_MM)
                ]
                if fk.size
                else fk
            )
            spill = (
                float(shapely.area(shapely.union_all(shapely.difference(outside, rect))))
                if outside.size
                else 0.0
            )
            turns = fk[~fx]
            turn_area = (
                float(shapely.area(shapely.intersection(shapely.union_all(turns), rect)))
                if turns.size
                else 0.0
            )
            overlap = float(over_vox.sum())
            worst = int(np.argmax(per_vox))
            wf = float(per_vox[worst])
            spot = (None, None, None)
            if wf > 1e-9:
                hole = shapely.difference(vox[worst], union)
                if not shapely.is_empty(hole):  # the closed-form area and GEOS can disagree at the margin
                    rp = shapely.point_on_surface(hole)
                    spot = (float(shapely.get_x(rp)), float(shapely.get_y(rp)), (k + 1) * h)
            msg = (
                f"beam {b.index} layer {k}: gap {gap_area:.3f} mm2 ({100 * gap_area / area:.2f} %), row overlap "
                f"{overlap:.3f} mm2, serpentine turns {turn_area:.3f} mm2, outside the beam {spill:.3f} mm2; "
                f"worst voxel {worst} {100 * wf:.2f} % uncovered"
            )
            out.append(Finding("coverage", "info", None, k, worst, *spot, msg, b.index))
            if wf > GAP_WARN_FRAC:
                sev: Severity = "error" if wf > GAP_ERROR_FRAC else "warning"
                out.append(
                    Finding(
                        "coverage_gap",
                        sev,
                        None,
                        k,
                        worst,
                        *spot,
                        f"beam {b.index} layer {k} voxel {worst}: {100 * wf:.1f} % of the voxel is not covered "
                        f"by filament",
                        b.index,
                    )
                )
            wo = int(np.argmax(over_vox))
            if over_vox[wo] > OVERLAP_WARN_FRAC * vox_area:
                out.append(
                    Finding(
                        "coverage_overlap",
                        "warning",
                        None,
                        k,
                        wo,
                        x0 + (wo + 0.5) * lv,
                        y0 + b.width_mm / 2,
                        (k + 1) * h,
                        f"beam {b.index} layer {k} voxel {wo}: {100 * over_vox[wo] / vox_area:.1f} % of the "
                        f"voxel deposited twice ({overlap:.3f} mm2 in the layer)",
                        b.index,
                    )
                )
    return out


def audit(tp: Toolpath, profile: Profile, designs: Sequence | None) -> list[Finding]:
    """Decode the levels the path really prints and compare them with the design, voxel by voxel."""
    from fab.decode import DecodeError, decode

    want = [tuple(b.levels) for b in tp.beams]
    if designs is not None:
        if len(designs) != len(tp.beams):
            return [
                _f(
                    "magnetization",
                    "error",
                    None,
                    None,
                    f"{len(designs)} designs given for a toolpath of {len(tp.beams)} beams",
                )
            ]
        want = [tuple(d.levels) for d in designs]
    try:
        got = decode(tp, profile)
    except DecodeError as exc:
        b = getattr(exc, "beam", None)
        v = getattr(exc, "voxel", None)
        x = y = None
        if b is not None and v is not None and 0 <= b < len(tp.beams):
            bp = tp.beams[b]
            x = bp.origin_mm[0] + (v + 0.5) * bp.voxel_length_mm
            y = bp.origin_mm[1] + bp.width_mm / 2
        return [
            Finding(
                "magnetization",
                "error",
                None,
                getattr(exc, "layer", None),
                v,
                x,
                y,
                None,
                f"decode failed: {exc}",
                b,
            )
        ]
    out = []
    for bi, (g, e) in enumerate(zip(got, want)):
        bp = tp.beams[bi]
        if len(g) != len(e):
            out.append(
                _f(
                    "magnetization",
                    "error",
                    None,
                    None,
                    f"beam {bi}: {len(g)} voxels printed, the design has {len(e)}",
                    beam=bi,
                )
            )
            continue
        for v, (gv, ev) in enumerate(zip(g, e)):
            if gv != ev:
                wrong_dir = gv * ev < 0
                out.append(
                    Finding(
                        "magnetization",
                        "error",
                        None,
                        None,
                        v,
                        bp.origin_mm[0] + (v + 0.5) * bp.voxel_length_mm,
                        bp.origin_mm[1] + bp.width_mm / 2,
                        None,
                        f"beam {bi} voxel {v}: printed level {gv:+d}, the design says {ev:+d}"
                        + (" (printed in the wrong direction)" if wrong_dir else ""),
                        bi,
                    )
                )
    if not out:
        out.append(
            _f(
                "magnetization",
                "info",
                None,
                None,
                f"decoded levels match the design for {len(want)} beam(s)",
            )
        )
    return out
