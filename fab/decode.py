"""Decode per-voxel levels back from deposited filaments, by geometry alone.

Independent of how the compiler laid the beam out: each X-running deposit is assigned to the beam
whose footprint holds its Y, to the layer whose Z = (k + 1) * h it sits at, and to every voxel whose
X-interval it covers. Its magnetization along X is ``direction_sign * sign(end.x - start.x)`` for a
magnetised ink and 0 for inactive ink. Every (voxel, layer) must be covered, in every filament row
across the width, over at least ``COVER_FRACTION`` of the voxel length, and all deposits covering it
must agree; the voxel's level is the sum over its layers (level > 0 = magnetization along +X).
Deposits running along Y (serpentine turns) and deposits outside every footprint (prime lines) are
ignored.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fab.errors import VoxfabError
from fab.profiles import Profile
from fab.toolpath import BeamPlacement, Print, ToolChange, Toolpath
from fab.voxel import filament_rows

COVER_FRACTION = 0.5  # a deposit covers a voxel row if it spans at least this fraction of the voxel
_XEPS = 1e-6


class DecodeError(VoxfabError):
    """A voxel layer's deposits disagree or are missing; names beam, layer and voxel."""

    def __init__(
        self, message: str, beam: int | None = None, layer: int | None = None, voxel: int | None = None
    ):
        super().__init__(message)
        self.beam, self.layer, self.voxel = beam, layer, voxel


def magnetised_sign(profile: Profile, tool: int, ink: str | None) -> int:
    """Magnetization sign per +X print direction for a deposit of ``tool`` (0 for inactive ink)."""
    if not 0 <= tool < len(profile.tools):
        raise DecodeError(
            f"deposit with tool {tool}: the profile {profile.name} has {len(profile.tools)} tools"
        )
    tool_ink = profile.inks[profile.tools[tool].ink]
    if ink is None:
        magnetised = tool_ink.magnetised
    elif ink in ("magnetic", "inactive"):
        magnetised = ink == "magnetic"
    elif ink in profile.inks:  # an ink named by its profile key
        magnetised = profile.inks[ink].magnetised
    else:
        raise DecodeError(
            f"deposit with ink {ink!r}: expected 'magnetic', 'inactive' or an ink of the profile"
        )
    if not magnetised:
        return 0
    if tool_ink.magnetised:
        return tool_ink.direction_sign
    mag = next(i for i in profile.inks.values() if i.magnetised)  # swapped in by hand
    return mag.direction_sign


def decode_filaments(
    filaments: Sequence[tuple], beams: Sequence[BeamPlacement], profile: Profile
) -> list[tuple[int, ...]]:
    """Levels per beam from deposits ``(start_xyz, end_xyz, tool[, ink])`` in plate coordinates.

    ``ink`` ("magnetic"/"inactive", or an ink key of the profile) is needed only where one nozzle's
    syringe was swapped by hand; without it a deposit carries the ink of its tool in the profile.
    """
    n = len(filaments)
    s = np.zeros((n, 3))
    e = np.zeros((n, 3))
    sign = np.zeros(n, dtype=np.int64)
    for i, f in enumerate(filaments):
        if len(f) not in (3, 4):
            raise DecodeError(f"filaments[{i}]: expected (start, end, tool[, ink]), got {len(f)} items")
        s[i], e[i] = f[0], f[1]
        sign[i] = magnetised_sign(profile, int(f[2]), f[3] if len(f) == 4 else None)
    pitch = profile.process.filament_width_mm
    along_x = np.abs(e[:, 0] - s[:, 0]) > _XEPS
    direction = np.sign(e[:, 0] - s[:, 0]).astype(np.int64)
    mag = sign * direction  # +1 / -1 magnetization along X, 0 inactive
    x_lo, x_hi = np.minimum(s[:, 0], e[:, 0]), np.maximum(s[:, 0], e[:, 0])
    y = 0.5 * (s[:, 1] + e[:, 1])
    z = 0.5 * (s[:, 2] + e[:, 2])
    out: list[tuple[int, ...]] = []
    for b in beams:
        out.append(_decode_beam(b, pitch, along_x, x_lo, x_hi, y, z, s, e, mag))
    return out


def _decode_beam(b: BeamPlacement, pitch, along_x, x_lo, x_hi, y, z, s, e, mag) -> tuple[int, ...]:
    x0, y0 = b.origin_mm
    m = len(b.levels)
    lv = b.voxel_length_mm
    rows = filament_rows(b.width_mm, pitch)
    h = b.layer_height_mm
    inside = (
        along_x
        & (y > y0 - 1e-6)
        & (y < y0 + b.width_mm + 1e-6)
        & (x_hi > x0 + _XEPS)
        & (x_lo < x0 + b.length_mm - _XEPS)
    )
    idx = np.flatnonzero(inside)
    if idx.size and np.any(np.abs(s[idx, 2] - e[idx, 2]) > 0.25 * h):
        bad = int(idx[np.argmax(np.abs(s[idx, 2] - e[idx, 2]))])
        raise DecodeError(
            f"beam {b.index}: a deposit climbs from z={s[bad, 2]:.3f} to z={e[bad, 2]:.3f} mm", b.index
        )
    k = np.rint(z[idx] / h - 1.0).astype(np.int64)
    off = np.abs(z[idx] - (k + 1) * h)
    stray = (off > 0.25 * h) | (k < 0) | (k >= b.layers)
    if np.any(stray):
        j = int(idx[np.flatnonzero(stray)[0]])
        raise DecodeError(
            f"beam {b.index}: a deposit at z={z[j]:.3f} mm (x {x_lo[j]:.3f}..{x_hi[j]:.3f}) is on no layer "
            f"(layer height {h} mm, {b.layers} layers)",
            b.index,
        )
    row_y0 = y0 + b.width_mm / 2.0 - (rows - 1) / 2.0 * pitch
    row = np.rint((y[idx] - row_y0) / pitch).astype(np.int64)
    row = np.clip(row, 0, rows - 1)
    first, last = _covered_voxels(x_lo[idx], x_hi[idx], x0, lv, m)
    levels = []
    # per (layer, voxel): magnetization seen per row; -9 = none yet, +-1/0 otherwise
    seen = np.full((b.layers, m, rows), -9, dtype=np.int64)
    for d_i, (kk, rr, v_a, v_b) in enumerate(zip(k.tolist(), row.tolist(), first.tolist(), last.tolist())):
        if v_a > v_b:
            continue
        val = int(mag[idx[d_i]])
        cur = seen[kk, v_a : v_b + 1, rr]
        clash = (cur != -9) & (cur != val)
        if np.any(clash):
            v = v_a + int(np.flatnonzero(clash)[0])
            raise DecodeError(
                f"beam {b.index} layer {kk} voxel {v}: deposits disagree ({_name(int(seen[kk, v, rr]))} and "
                f"{_name(val)} in filament row {rr})",
                b.index,
                kk,
                v,
            )
        seen[kk, v_a : v_b + 1, rr] = val
    for v in range(m):
        total = 0
        for kk in range(b.layers):
            cell = seen[kk, v]
            if np.any(cell == -9):
                r = int(np.flatnonzero(cell == -9)[0])
                raise DecodeError(
                    f"beam {b.index} layer {kk} voxel {v}: missing deposit (filament row {r} of {rows} not covered)",
                    b.index,
                    kk,
                    v,
                )
            if np.any(cell != cell[0]):
                raise DecodeError(
                    f"beam {b.index} layer {kk} voxel {v}: filament rows disagree "
                    f"({', '.join(sorted({_name(int(c)) for c in cell}))})",
                    b.index,
                    kk,
                    v,
                )
            total += int(cell[0])
        levels.append(total)
    return tuple(levels)


def _covered_voxels(
    x_lo: np.ndarray, x_hi: np.ndarray, x0: float, lv: float, m: int
) -> tuple[np.ndarray, np.ndarray]:
    """(first, last) voxel each deposit [x_lo, x_hi] covers over at least COVER_FRACTION of its length
    (first > last: none). The covered voxels are contiguous: every voxel strictly inside the span is
    covered whole, so only the two end voxels need their overlap tested (O(deposits), not x voxels)."""

    def overlap(v: np.ndarray) -> np.ndarray:
        return np.clip(np.minimum(x_hi, x0 + (v + 1) * lv) - np.maximum(x_lo, x0 + v * lv), 0.0, None)

    need = COVER_FRACTION * lv - 1e-9
    lo = np.clip(np.floor((x_lo - x0) / lv), 0, m - 1).astype(np.int64)
    hi = np.clip(np.ceil((x_hi - x0) / lv) - 1, 0, m - 1).astype(np.int64)
    lo = lo + (overlap(lo) < need)
    hi = hi - (overlap(hi) < need)
    return lo, hi


def _name(val: int) -> str:
    return {1: "+X magnetised", -1: "-X magnetised", 0: "inactive"}.get(val, str(val))


def decode(toolpath: Toolpath, profile: Profile) -> list[tuple[int, ...]]:
    """Levels per beam of a toolpath, from the geometry, tools and inks of its Print ops."""
    fil = [(op.start, op.end, op.tool, op.ink) for op in toolpath.ops if isinstance(op, Print)]
    for op in toolpath.ops:
        if isinstance(op, ToolChange) and not 0 <= op.to_tool < len(profile.tools):
            raise DecodeError(
                f"tool change to tool {op.to_tool}: profile {profile.name} has {len(profile.tools)}"
            )
    return decode_filaments(fil, toolpath.beams, profile)
