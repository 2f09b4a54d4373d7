"""Design(s) + printer profile -> toolpath IR (fab/toolpath.py): placement, raster, stacks, ordering.

Layout rules (DESIGN.md section 5; docs in each helper):
- Beams sit side by side in Y from ``process.plate_origin_mm`` (root corner of the first beam), with
  exactly ``process.beam_spacing_mm`` between footprints; roots of one column share one X. When the
  next beam would leave the Y travel of some tool (plate Y + tool offset, as ``_check_travel``), the
  plate wraps: a new column starts at the origin's Y, at X = the last column's root X + its longest
  beam + max(lead-in, lead-out) at both ends + beam_spacing_mm. Beams are numbered column-major. A
  plate whose columns run out of X travel is refused in one line (how many beams fit, how much X the
  plate needs against what the travel allows). One column is exactly the old single-column layout.
- A voxel layer is ``ceil(W / filament_width)`` filament rows across Y, centred in the width; layer k
  of a beam is printed at Z = (k + 1) * the design's layer height. The design's layer height must be
  within ``LAYER_HEIGHT_TOLERANCE`` (relative) of the profile's: the nozzle stand-off and filament
  width are tuned for the profile's height, so a bigger mismatch would starve or smear the filament.
- The whole plate is printed layer by layer, strictly upward: all (beam, layer) pairs at one Z, lowest
  Z first (beams of different layer heights are separate levels), so nothing printed stands above the
  tips; an idle nozzle, at the active tip's height and offset by the tool offsets, may then pass over
  a neighbouring column of a wrapped plate without touching it. In a layer, adjacent voxels of one
  beam with the same symbol merge into one continuous run (provenance voxels = i..j). Runs are
  grouped by ink and the group with the ink already in hand goes first, so the tool order alternates
  layer to layer.
- A magnetised run prints every row in its layer's direction: valve on, start dwell, print, valve off,
  stop dwell, lift, travel back, lower. An inactive run is one serpentine: its rows are joined by
  depositing turns along Y at the run's ends (no lifts inside).
- Lead-in/out are valve-closed moves at print height along the row, applied only at the beam's ends
  (outside the footprint): inside the beam they would drag through material of the same layer.
- Lifts go to lift_height above the top of printed material; tool changes and syringe swaps at
  safe Z. Start: lift to safe Z, prime line at each first use of a tool (and after each manual syringe
  swap): below the plate in Y, else above it, before the roots or after the tips, wherever every
  nozzle (active and idle) stays off every footprint of every column and inside the travel; BadInput
  when no such spot exists. End: every valve closed, lift to safe Z, park.
- ``naive=True``: voxel by voxel in each layer (no merging), switching ink whenever the next voxel
  needs the other one: the baseline the summary compares against.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from design.designfile import Design
from fab.errors import BadInput
from fab.profiles import Profile, home_position_mm
from fab.sync import insert_syncs
from fab.toolpath import (
    NO_PROV,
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
    Vec3,
)
from fab.voxel import POLICIES, StackCosts, codes_to_stacks, filament_rows, levels_to_codes

LAYER_HEIGHT_TOLERANCE = 0.10  # |design - profile| / profile layer height allowed
_EPS = 1e-9
_MAG, _INA = 1, 0  # ink classes


@dataclass(frozen=True)
class Run:
    """A continuous stretch of one layer of one beam printed with one symbol (I, L or R)."""

    beam: int
    layer: int
    first: int  # first voxel
    last: int  # last voxel (inclusive)
    symbol: str


def beam_rows_y(origin_y: float, width_mm: float, pitch_mm: float) -> np.ndarray:
    """Y of each filament row's centreline, centred in the beam's width."""
    rows = filament_rows(width_mm, pitch_mm)
    centre = origin_y + width_mm / 2.0
    return centre + (np.arange(rows) - (rows - 1) / 2.0) * pitch_mm


def layer_z(layer: int, layer_height_mm: float) -> float:
    """Z of layer k's filaments above the substrate: (k + 1) * h."""
    return (layer + 1) * layer_height_mm


def _lead_mm(profile: Profile) -> float:
    """How far a valve-closed lead-in/out can reach past a beam's root or tip (as _check_travel)."""
    return max(profile.process.lead_in_mm, profile.process.lead_out_mm)


def _plate_window(profile: Profile) -> tuple[float, float, float, float]:
    """(x_lo, x_hi, y_lo, y_hi) of the plate frame that every tool's nozzle can reach (travel - offset)."""
    m, offs = profile.motion, [t.offset_mm for t in profile.tools]
    return (
        max(m.x.min_mm - o[0] for o in offs),
        min(m.x.max_mm - o[0] for o in offs),
        max(m.y.min_mm - o[1] for o in offs),
        min(m.y.max_mm - o[1] for o in offs),
    )


def place_beams(designs: Sequence[Design], profile: Profile) -> tuple[BeamPlacement, ...]:
    """Footprints in columns: up Y from the plate origin with beam_spacing_mm between them; when the next
    beam would leave the Y travel of some tool, a new column starts at the origin's Y, one column
    pitch (longest beam of the column + lead-in/out at both ends + beam_spacing_mm) further along X.

    Beams are numbered column-major. A plate whose columns run out of X travel is refused (BadInput,
    one line: how many beams fit and how much X the plate needs against the travel).
    """
    p = profile.process
    x0, y_start = p.plate_origin_mm
    lead = _lead_mm(profile)
    _, _, _, y_top = _plate_window(profile)
    # columns: lists of design indices, filled in Y; the Y of each beam
    columns: list[list[int]] = [[]]
    ys: list[float] = []
    y = y_start
    for i, d in enumerate(designs):
        w = d.beam.width_mm
        if columns[-1] and y + w > y_top + 1e-6:
            columns.append([])
            y = y_start
        columns[-1].append(i)
        ys.append(float(y))
        y += w + p.beam_spacing_mm
    col_x = [float(x0)]
    for col in columns[:-1]:
        longest = max(designs[i].beam.length_mm for i in col)
        col_x.append(col_x[-1] + longest + 2.0 * lead + p.beam_spacing_mm)
    out = []
    for c, col in enumerate(columns):
        for i in col:
            b = designs[i].beam
            out.append(
                BeamPlacement(
                    index=i,
                    name=designs[i].name,
                    origin_mm=(col_x[c], ys[i]),
                    length_mm=float(b.length_mm),
                    width_mm=float(b.width_mm),
                    layers=int(b.layers),
                    layer_height_mm=float(b.layer_height_mm),
                    voxel_length_mm=float(b.voxel_length_mm),
                    levels=tuple(int(v) for v in designs[i].levels),
                )
            )
    if len(columns) > 1:
        _check_columns_fit_x(out, columns, col_x, profile)
    check_spacing(out, p.beam_spacing_mm)
    return tuple(out)


def _check_columns_fit_x(
    beams: Sequence[BeamPlacement], columns: Sequence[Sequence[int]], col_x: Sequence[float], profile: Profile
) -> None:
    """BadInput (one line) if a wrapped column leaves the X travel of some tool."""
    lead = _lead_mm(profile)
    x_lo, x_hi, _, _ = _plate_window(profile)
    ends = [col_x[c] + max(beams[i].length_mm for i in col) + lead for c, col in enumerate(columns)]
    bad = next(
        (c for c in range(1, len(columns)) if col_x[c] - lead < x_lo - 1e-6 or ends[c] > x_hi + 1e-6), None
    )
    if bad is None:
        return
    # the beams that fit are a prefix (column-major): the full columns before ``bad`` and the first
    # beams of ``bad`` while its longest beam so far stays inside the travel
    fits = [beams[i] for col in columns[:bad] for i in col]
    longest = 0.0
    for i in columns[bad]:
        longest = max(longest, beams[i].length_mm)
        if col_x[bad] - lead < x_lo - 1e-6 or col_x[bad] + longest + lead > x_hi + 1e-6:
            break
        fits.append(beams[i])
    _check_travel(fits, profile)  # a beam of those that fit in X names itself more precisely
    m = profile.motion
    per_col = max(len(col) for col in columns[:bad])
    cols = f"{bad} column{'s' if bad > 1 else ''} of up to {per_col} along Y"
    part = len(fits) - sum(len(col) for col in columns[:bad])
    if part:
        cols += f" and {part} in column {bad + 1}"
    raise BadInput(
        f"plate of {len(beams)} beams does not fit the machine travel of profile {profile.name}: "
        f"the first {len(fits)} fit ({cols}); all {len(beams)} need {len(columns)} columns over plate X "
        f"{col_x[0] - lead:.3f}..{max(ends):.3f} mm ({max(ends) - col_x[0] + lead:.3f} mm with lead-in/out), "
        f"but motion.x {m.x.min_mm}..{m.x.max_mm} with every tool's offset allows plate X "
        f"{x_lo:.3f}..{x_hi:.3f} mm"
    )


def check_spacing(beams: Sequence[BeamPlacement], spacing_mm: float) -> None:
    """Every pair of footprints is at least ``spacing_mm`` apart (in X or in Y); BadInput otherwise."""
    for a in range(len(beams)):
        for b in range(a + 1, len(beams)):
            p, q = beams[a], beams[b]
            gap_x = max(
                q.origin_mm[0] - (p.origin_mm[0] + p.length_mm),
                p.origin_mm[0] - (q.origin_mm[0] + q.length_mm),
            )
            gap_y = max(
                q.origin_mm[1] - (p.origin_mm[1] + p.width_mm), p.origin_mm[1] - (q.origin_mm[1] + q.width_mm)
            )
            if max(gap_x, gap_y) < spacing_mm - 1e-6:
                raise BadInput(
                    f"beams {p.index} ({p.name}) and {q.index} ({q.name}) are {max(gap_x, gap_y):.3f} mm apart; "
                    f"process.beam_spacing_mm needs {spacing_mm} mm"
                )


MAX_VOXELS_PER_BEAM = 2000  # 40x the paper's finest beam (50 x 1 mm); 15,000 voxels took minutes


def _validate(designs: Sequence[Design], profile: Profile, policy: str) -> None:
    if policy not in POLICIES:
        raise BadInput(f"policy: must be one of {', '.join(POLICIES)}, got {policy!r}")
    if not designs:
        raise BadInput("no design to compile")
    p = profile.process
    for i, d in enumerate(designs):
        b = d.beam
        if any(ord(ch) < 32 or ord(ch) == 127 for ch in d.name):  # line breaks, NUL, tab, ESC
            raise BadInput(
                f"design {i} ({d.name!r}): name must be one line of printable text (it goes into the program)"
            )
        if b.voxels > MAX_VOXELS_PER_BEAM:
            raise BadInput(
                f"design {i} ({d.name}): {b.voxels} voxels of {b.voxel_length_mm:g} mm; voxfab compiles at most "
                f"{MAX_VOXELS_PER_BEAM} per beam (the filament is {p.filament_width_mm:g} mm wide)"
            )
        if b.layers > p.max_layers:
            raise BadInput(
                f"design {i} ({d.name}): beam.layers = {b.layers} is beyond the profile's "
                f"process.max_layers = {p.max_layers}"
            )
        if len(d.levels) != b.voxels:
            raise BadInput(f"design {i} ({d.name}): {len(d.levels)} levels for {b.voxels} voxels")
        for j, lv in enumerate(d.levels):
            if abs(lv) > b.layers:
                raise BadInput(
                    f"design {i} ({d.name}): levels[{j}] = {lv} is beyond the beam's {b.layers} layers"
                )
        rel = abs(b.layer_height_mm - p.layer_height_mm) / p.layer_height_mm
        if rel > LAYER_HEIGHT_TOLERANCE + 1e-12:
            raise BadInput(
                f"design {i} ({d.name}): beam.layer_height_mm = {b.layer_height_mm} differs from the "
                f"profile's process.layer_height_mm = {p.layer_height_mm} by more than "
                f"{LAYER_HEIGHT_TOLERANCE:.0%}"
            )


def _check_travel(beams: Sequence[BeamPlacement], profile: Profile) -> None:
    """Each beam's footprint (with lead-in/out) and heights fit the travel of every tool."""
    p, m = profile.process, profile.motion
    lead = max(p.lead_in_mm, p.lead_out_mm)
    for b in beams:
        x0, y0 = b.origin_mm
        top = layer_z(b.layers - 1, b.layer_height_mm) + p.lift_height_mm
        box = ((x0 - lead, x0 + b.length_mm + lead), (y0, y0 + b.width_mm), (0.0, max(top, p.safe_z_mm)))
        for t, tool in enumerate(profile.tools):
            for axis, (lo, hi), ax in zip("xyz", box, (m.x, m.y, m.z)):
                off = tool.offset_mm["xyz".index(axis)]
                if lo + off < ax.min_mm - 1e-6 or hi + off > ax.max_mm + 1e-6:
                    raise BadInput(
                        f"beam {b.index} ({b.name}) does not fit the machine travel for tool {t} "
                        f"({tool.name}): {axis} spans {lo + off:.3f}..{hi + off:.3f} mm (machine) but "
                        f"motion.{axis} allows {ax.min_mm}..{ax.max_mm}"
                    )


def _runs(codes: np.ndarray, beam: int, layer: int, merge: bool) -> list[Run]:
    col = codes[:, layer]
    sym = "ILR"
    out = []
    i = 0
    m = len(col)
    while i < m:
        j = i
        if merge:
            while j + 1 < m and col[j + 1] == col[i]:
                j += 1
        out.append(Run(beam, layer, i, j, sym[int(col[i])]))
        i = j + 1
    return out


def swap_message(ink: str, layer: int) -> str:
    """The operator's syringe-swap message. No 'p'/'s' right before a number: Marlin's M0 would read
    that as a timeout and go on without the operator (fab/emit/marlin_args.py)."""
    return f"Swap the syringe: load the {ink} ink for layer {layer}, then resume"


class _Builder:
    """Accumulates ops while tracking position, active tool, loaded ink, open valves and material top."""

    def __init__(self, profile: Profile, beams: Sequence[BeamPlacement]):
        self.pr = profile
        self.p = profile.process
        self.beams = beams
        self.ops: list = []
        self.tool = 0
        # the program starts where homing leaves the machine (the machine model's home, too)
        home = home_position_mm(profile.motion)
        self.pos: Vec3 = tuple(float(home[i] - profile.tools[0].offset_mm[i]) for i in range(3))
        self.start: Vec3 = self.pos
        self.loaded = {t: profile.inks[tool.ink].magnetised for t, tool in enumerate(profile.tools)}
        self.top_z = 0.0
        self.primed: set[tuple[int, bool]] = set()
        self.primes = 0
        self.open: set[int] = set()
        self.prov_cache: dict[tuple, Provenance] = {}
        self.rows_y: dict[int, np.ndarray] = {}
        self.x_min = min(b.origin_mm[0] for b in beams)
        self.y_min = min(b.origin_mm[1] for b in beams)
        self.y_max = max(b.origin_mm[1] + b.width_mm for b in beams)
        self.prime_margin_mm = self._prime_margins()

    # -- helpers ---------------------------------------------------------------------------------
    def prov(self, beam=None, layer=None, voxels=(), filament=None) -> Provenance:
        key = (beam, layer, voxels, filament)
        pv = self.prov_cache.get(key)
        if pv is None:
            pv = self.prov_cache[key] = Provenance(beam, layer, voxels, filament)
        return pv

    def move(self, to: Vec3, kind: str, prov: Provenance) -> None:
        if to == self.pos:
            return
        feed = self.p.z_speed_mm_s if kind in ("lift", "lower") else self.p.travel_speed_mm_s
        self.ops.append(Travel(to, feed, kind, prov))
        self.pos = to

    def lift_to(self, z: float, prov: Provenance) -> None:
        if self.pos[2] < z - _EPS:
            self.move((self.pos[0], self.pos[1], z), "lift", prov)

    def go(self, x: float, y: float, z: float, prov: Provenance) -> None:
        """Valve-closed move to (x, y, z) above/at material: lift, travel at height, lower."""
        z_travel = max(self.top_z + self.p.lift_height_mm, z)
        self.lift_to(z_travel, prov)
        hz = max(self.pos[2], z_travel)
        self.move((x, y, hz), "travel", prov)
        if hz > z + _EPS:
            self.move((x, y, z), "lower", prov)

    def valve_on(self, prov: Provenance) -> None:
        self.ops.append(DispenseOn(self.tool, prov))
        self.open.add(self.tool)
        if self.p.start_dwell_s > 0:
            self.ops.append(Dwell(self.p.start_dwell_s, "start_flow", prov))

    def valve_off(self, prov: Provenance) -> None:
        self.ops.append(DispenseOff(self.tool, prov))
        self.open.discard(self.tool)
        if self.p.stop_dwell_s > 0:
            self.ops.append(Dwell(self.p.stop_dwell_s, "stop_flow", prov))

    def deposit(self, to: Vec3, magnetised: bool, direction: int, prov: Provenance) -> None:
        self.ops.append(
            Print(
                self.pos,
                to,
                self.p.print_speed_mm_s,
                self.tool,
                "magnetic" if magnetised else "inactive",
                direction,
                prov,
            )
        )
        self.pos = to
        if to[2] > self.top_z:
            self.top_z = to[2]

    # -- ink switching ---------------------------------------------------------------------------
    def ensure_ink(self, magnetised: bool, layer: int) -> None:
        """Make the active nozzle carry the wanted ink: tool change, or operator syringe swap."""
        pr = self.pr
        prov = self.prov(layer=layer)
        if pr.manual_swap:
            if self.loaded[self.tool] == magnetised:
                if (self.tool, magnetised) not in self.primed:  # the syringe loaded at the start
                    self._prime(prov)
                return
            self._park(prov)
            ink = "magnetic" if magnetised else "inactive"
            self.ops.append(OperatorPause(swap_message(ink, layer), ink, prov))
            self.loaded[self.tool] = magnetised
            self.primed.discard((self.tool, magnetised))
            self._prime(prov)
            return
        want = pr.tool_for_ink(magnetised)
        if want is None:
            raise BadInput(
                f"profile {pr.name}: no tool carries {'magnetised' if magnetised else 'inactive'} ink"
            )
        if want != self.tool:
            self.lift_to(max(self.p.safe_z_mm, self.top_z + self.p.lift_height_mm), prov)
            old = pr.tools[self.tool].offset_mm
            new = pr.tools[want].offset_mm
            self.ops.append(ToolChange(self.tool, want, tuple(float(c) for c in new), prov))
            # the machine does not move: the new nozzle's tip is where the offsets put it
            self.pos = tuple(self.pos[i] + old[i] - new[i] for i in range(3))
            self.tool = want
        if (self.tool, magnetised) not in self.primed:
            self._prime(prov)

    def _prime(self, prov: Provenance) -> None:
        """A prime line off the part to start the ink flowing (one fresh row per prime).

        Placed in the first free row below the beams (in Y), above them, before the roots or after the
        tips, where neither the active nozzle nor any idle one (offset by the tool offsets) comes near
        a footprint and the machine stays inside its travel. Printed at the plate's lowest first-layer
        Z (the profile's layer height unless a design's is lower), so that it never stands above a
        nozzle tip printing a beam.
        """
        self.primed.add((self.tool, self.loaded[self.tool]))
        if self.p.prime_length_mm <= 0:
            return
        x0, x1, y = self._prime_row()
        z = min(layer_z(0, b.layer_height_mm) for b in self.beams)
        pv = NO_PROV
        self.go(x0, y, z, pv)
        self.valve_on(pv)
        self.deposit((x1, y, z), self.loaded[self.tool], 1 if self.loaded[self.tool] else 0, pv)
        self.valve_off(pv)
        self.lift_to(self.top_z + self.p.lift_height_mm, pv)

    def _prime_row(self) -> tuple[float, float, float]:
        """(x0, x1, y) of the next prime line: below the plate (in Y), above it, before the roots, after
        the tips; the first spot where _prime_ok holds. BadInput when there is none (never on a part)."""
        p, pitch, j = self.p, self.p.filament_width_mm, self.primes
        self.primes += 1
        gap = max(p.beam_spacing_mm, max(self.prime_margin_mm) + pitch / 2)
        xr = self.x_min
        xt = max(b.origin_mm[0] + b.length_mm for b in self.beams) + max(p.lead_in_mm, p.lead_out_mm)
        y_along = self.y_min + (j * 2 * pitch) % max(self.y_max - self.y_min, pitch)
        cands = [
            (xr, xr + p.prime_length_mm, self.y_min - gap - j * 2 * pitch),
            (xr, xr + p.prime_length_mm, self.y_max + gap + j * 2 * pitch),
            (xr - gap - p.prime_length_mm, xr - gap, y_along),
            (xt + gap, xt + gap + p.prime_length_mm, y_along),
        ]
        for c in cands:
            if self._prime_ok(*c):
                return c
        raise BadInput(
            f"profile {self.pr.name}: no room for prime line {j + 1} ({p.prime_length_mm:g} mm) below, above, "
            f"before or after the plate of {len(self.beams)} beams inside the machine travel with every nozzle "
            f"off the beams; move process.plate_origin_mm, or set process.prime_length_mm: 0"
        )

    def _prime_ok(self, x0: float, x1: float, y: float) -> bool:
        off = self.pr.tools[self.tool].offset_mm
        m = self.pr.motion
        for x in (x0, x1):
            if not (m.x.min_mm <= x + off[0] <= m.x.max_mm and m.y.min_mm <= y + off[1] <= m.y.max_mm):
                return False
        mx, my = self.prime_margin_mm
        for other in self.pr.tools:
            dx, dy = off[0] - other.offset_mm[0], off[1] - other.offset_mm[1]
            for b in self.beams:
                bx, by = b.origin_mm
                if (
                    x0 + dx < bx + b.length_mm + mx
                    and x1 + dx > bx - mx
                    and by - my < y + dy < by + b.width_mm + my
                ):
                    return False
        return True

    def _prime_margins(self) -> tuple[float, float]:
        """(along X, along Y) distance a prime line's centreline keeps from every footprint: half the beam
        spacing, and at least what a nozzle needs: half the filament, the widest nozzle disc, its cone
        out to the plate's top (a nozzle over a beam, or idle while priming) and, along X, the
        lead-in/out that runs past a beam's ends."""
        p = self.p
        top = max(layer_z(b.layers - 1, b.layer_height_mm) for b in self.beams)
        low = min(layer_z(0, b.layer_height_mm) for b in self.beams)
        reach = max(
            t.nozzle.outer_diameter_mm / 2
            + (top - low) * math.tan(math.radians(t.nozzle.cone_half_angle_deg))
            for t in self.pr.tools
        )
        clear = p.filament_width_mm / 2 + reach + 0.05
        lead = max(p.lead_in_mm, p.lead_out_mm)
        return max(p.beam_spacing_mm / 2, clear + lead), max(p.beam_spacing_mm / 2, clear)

    def _park(self, prov: Provenance) -> None:
        """Move the machine to where tool 0's nozzle would be at park_mm (same place for every tool).

        Lifts first to the highest of park Z, safe Z and lift height above the material.
        """
        off0 = self.pr.tools[0].offset_mm
        off = self.pr.tools[self.tool].offset_mm
        px, py, pz = (self.p.park_mm[i] + off0[i] - off[i] for i in range(3))
        z = max(pz, self.pos[2], self.p.safe_z_mm, self.top_z + self.p.lift_height_mm)
        self.lift_to(z, prov)
        self.move((px, py, z), "park", prov)
        if pz < z - _EPS:
            self.move((px, py, pz), "park", prov)

    # -- runs -------------------------------------------------------------------------------------
    def run(self, run: Run) -> None:
        b = self.beams[run.beam]
        x0, y0 = b.origin_mm
        xs = x0 + run.first * b.voxel_length_mm
        xe = x0 + (run.last + 1) * b.voxel_length_mm
        at_root, at_tip = run.first == 0, run.last == len(b.levels) - 1
        ys = self.rows_y.get(run.beam)
        if ys is None:
            ys = self.rows_y[run.beam] = beam_rows_y(y0, b.width_mm, self.p.filament_width_mm)
        z = layer_z(run.layer, b.layer_height_mm)
        voxels = tuple(range(run.first, run.last + 1))
        if run.symbol == "I":
            self._serpentine(run, b, xs, xe, ys, z, voxels, at_root, at_tip)
            return
        d = 1 if run.symbol == "R" else -1
        xa, xb = (xs, xe) if d > 0 else (xe, xs)
        lead_in = self.p.lead_in_mm if (at_root if d > 0 else at_tip) else 0.0
        lead_out = self.p.lead_out_mm if (at_tip if d > 0 else at_root) else 0.0
        for f, y in enumerate(ys.tolist()):
            pv = self.prov(run.beam, run.layer, voxels, f)
            self.go(xa - d * lead_in, y, z, pv)
            if lead_in > 0:
                self.move((xa, y, z), "lead_in", pv)
            self.valve_on(pv)
            self.deposit((xb, y, z), True, d, pv)
            self.valve_off(pv)
            if lead_out > 0:
                self.move((xb + d * lead_out, y, z), "lead_out", pv)
            self.lift_to(self.top_z + self.p.lift_height_mm, pv)

    def _serpentine(self, run, b, xs, xe, ys, z, voxels, at_root, at_tip) -> None:
        d = 1 if abs(self.pos[0] - xs) <= abs(self.pos[0] - xe) else -1
        xa = xs if d > 0 else xe
        lead_in = self.p.lead_in_mm if (at_root if d > 0 else at_tip) else 0.0
        pv = self.prov(run.beam, run.layer, voxels, 0)
        self.go(xa - d * lead_in, float(ys[0]), z, pv)
        if lead_in > 0:
            self.move((xa, float(ys[0]), z), "lead_in", pv)
        self.valve_on(pv)
        rows = ys.tolist()
        for f, y in enumerate(rows):
            pv = self.prov(run.beam, run.layer, voxels, f)
            xb = xe if d > 0 else xs
            self.deposit((xb, y, z), False, 0, pv)
            if f + 1 < len(rows):
                self.deposit((xb, rows[f + 1], z), False, 0, pv)  # the serpentine turn
                d = -d
        self.valve_off(pv)
        end_at_tip = d > 0
        lead_out = self.p.lead_out_mm if (at_tip if end_at_tip else at_root) else 0.0
        if lead_out > 0:
            self.move((self.pos[0] + d * lead_out, self.pos[1], z), "lead_out", pv)
        self.lift_to(self.top_z + self.p.lift_height_mm, pv)

    def finish(self) -> None:
        for t in sorted(self.open):
            self.ops.append(DispenseOff(t, NO_PROV))
        self.open.clear()
        self._park(NO_PROV)


def can_print_inactive(profile: Profile) -> bool:
    """A tool carries inactive ink, or the one nozzle can be swapped to an inactive ink."""
    if profile.manual_swap:
        return any(not ink.magnetised for ink in profile.inks.values())
    return profile.tool_for_ink(False) is not None


def magnetised_direction_sign(profile: Profile) -> int:
    """The magnetised ink's calibration: that of the tool carrying it, else (one nozzle whose syringe
    starts with inactive ink and is swapped by hand) that of the profile's first magnetised ink."""
    mag_tool = profile.tool_for_ink(True)
    if mag_tool is not None:
        return profile.inks[profile.tools[mag_tool].ink].direction_sign
    return next(ink.direction_sign for ink in profile.inks.values() if ink.magnetised)


def beam_codes(design: Design, profile: Profile, policy: str) -> np.ndarray:
    """The (m, n) stack codes of one beam under ``policy`` for this profile (ink calibration, costs)."""
    sign = magnetised_direction_sign(profile)
    has_inactive = can_print_inactive(profile)
    costs = StackCosts.from_profile(profile, design.beam.width_mm, design.beam.voxel_length_mm)
    return levels_to_codes(
        design.levels,
        design.beam.layers,
        policy=policy,
        direction_sign=sign,
        costs=costs,
        allow_inactive=has_inactive,
        start_magnetised=profile.inks[profile.tools[0].ink].magnetised,
    )


def _z_levels(beams: Sequence[BeamPlacement]) -> list[list[tuple[int, int]]]:
    """Every (beam, layer) of the plate grouped by the layer's Z, lowest first (beam order inside a group).

    With one layer height these are the plate's layers. With several, printing strictly upward keeps
    everything already printed at or below the nozzle tips: an idle nozzle rides at the active tip's
    height, offset in X/Y, so on a wrapped plate it passes over a neighbouring column, whose layers
    of another height would otherwise stand above it.
    """
    by_z: dict[float, list[tuple[int, int]]] = {}
    for bi, b in enumerate(beams):
        for k in range(b.layers):
            by_z.setdefault(layer_z(k, b.layer_height_mm), []).append((bi, k))
    return [sorted(by_z[z], key=lambda m: (m[1], m[0])) for z in sorted(by_z)]


def compile_job(
    designs: Sequence[Design], profile: Profile, *, policy: str = "auto", naive: bool = False, syncs: bool = True
) -> Toolpath:
    """Compile one or more beams onto one plate into a toolpath; BadInput for what cannot be printed.

    ``syncs``: synchronising points inside long deposits where the machine queues moves
    (fab/sync.py); False only to measure what they cost."""
    designs = list(designs)
    _validate(designs, profile, policy)
    beams = place_beams(designs, profile)
    _check_travel(beams, profile)
    codes = [beam_codes(d, profile, policy) for d in designs]
    bld = _Builder(profile, beams)
    names = ", ".join(d.name for d in designs)
    bld.ops.append(Comment(f"voxfab compile: {names}; policy {policy}{' (naive)' if naive else ''}"))
    # First a pure Z move to safe Z where homing left the machine: a lift if it homed Z onto the bed,
    # a descent if it homed up; never a diagonal that starts at the bed or a travel at the top of Z.
    x0, y0, z0 = bld.pos
    safe = profile.process.safe_z_mm
    if abs(z0 - safe) > _EPS:
        bld.move((x0, y0, safe), "lift" if safe > z0 else "lower", NO_PROV)
    for level in _z_levels(beams):
        runs: list[Run] = []
        for bi, k in level:
            runs.extend(_runs(codes[bi], bi, k, merge=not naive))
        if naive:
            for r in runs:
                bld.ensure_ink(r.symbol != "I", r.layer)
                bld.run(r)
            continue
        held = bld.loaded[bld.tool]
        groups = sorted({r.symbol != "I" for r in runs}, key=lambda mag: mag != held)
        for mag in groups:
            mine = [r for r in runs if (r.symbol != "I") == mag]
            bld.ensure_ink(mag, mine[0].layer)
            for r in mine:
                bld.run(r)
    bld.finish()
    tp = Toolpath(
        ops=tuple(insert_syncs(bld.ops, profile) if syncs else bld.ops),
        profile=profile.name,
        beams=beams,
        start=bld.start,
        start_tool=0,
        meta={
            "policy": policy,
            "naive": naive,
            "stacks": [["".join(s) for s in codes_to_stacks(c)] for c in codes],
            "filament_rows": [filament_rows(b.width_mm, profile.process.filament_width_mm) for b in beams],
        },
    )
    check_machine_travel(tp, profile)
    return tp


def check_machine_travel(tp: Toolpath, profile: Profile) -> None:
    """Every move end (machine = plate + active tool offset) lies inside the machine travel."""
    m = profile.motion
    tool = tp.start_tool
    pts, tools, idx = [], [], []
    for i, op in enumerate(tp.ops):
        t = type(op)
        if t is Travel:
            pts.append(op.to)
        elif t is Print:
            pts.append(op.end)
        else:
            if t is ToolChange:
                tool = op.to_tool
            continue
        tools.append(tool)
        idx.append(i)
    if not pts:
        return
    offsets = np.asarray([t.offset_mm for t in profile.tools], float)
    mach = np.asarray(pts, float) + offsets[np.asarray(tools)]
    lo = np.array([m.x.min_mm, m.y.min_mm, m.z.min_mm]) - 1e-6
    hi = np.array([m.x.max_mm, m.y.max_mm, m.z.max_mm]) + 1e-6
    bad = np.flatnonzero(((mach < lo) | (mach > hi)).any(axis=1))
    if bad.size == 0:
        return
    k = int(bad[0])
    op, tool, pt = tp.ops[idx[k]], tools[k], pts[k]
    a = int(np.flatnonzero((mach[k] < lo) | (mach[k] > hi))[0])
    ax = (m.x, m.y, m.z)[a]
    what = f"beam {op.prov.beam}" if op.prov.beam is not None else getattr(op, "kind", "print")
    raise BadInput(
        f"{what} move to plate {tuple(round(c, 3) for c in pt)} is outside the machine travel "
        f"for tool {tool} ({profile.tools[tool].name}): {'xyz'[a]} = {mach[k, a]:.3f} mm, "
        f"motion.{'xyz'[a]} allows {ax.min_mm}..{ax.max_mm}"
    )


def path_lengths(tp: Toolpath, profile: Profile | None = None) -> tuple[float, float]:
    """(print, travel) path lengths in mm of the active nozzle; tool changes move the reference point."""
    pos = np.asarray(tp.start, float)
    printed = travel = 0.0
    for op in tp.ops:
        if isinstance(op, Print):
            end = np.asarray(op.end, float)
            printed += float(np.linalg.norm(end - pos))
            pos = end
        elif isinstance(op, Travel):
            end = np.asarray(op.to, float)
            travel += float(np.linalg.norm(end - pos))
            pos = end
        elif isinstance(op, ToolChange) and profile is not None:
            old = np.asarray(profile.tools[op.from_tool].offset_mm, float)
            pos = pos + old - np.asarray(op.offset_mm, float)
    return printed, travel


def summary(tp: Toolpath, profile: Profile | None = None) -> dict:
    """Counts for the compile summary: filament rows printed, lifts, switches, pauses, path lengths."""
    filaments = sum(
        1
        for op in tp.ops
        if isinstance(op, Print) and op.prov.beam is not None and abs(op.end[0] - op.start[0]) > _EPS
    )
    c = tp.counts()
    printed, travel = path_lengths(tp, profile)
    return {
        "filaments": filaments,
        "print_moves": c.get("Print", 0),
        "lifts": c["lifts"],
        "tool_changes": c["tool_changes"],
        "operator_pauses": c["operator_pauses"],
        "ink_switches": c["tool_changes"] + c["operator_pauses"],
        "valve_cycles": c.get("DispenseOn", 0),
        "print_length_mm": round(printed, 4),
        "travel_length_mm": round(travel, 4),
        "ops": len(tp.ops),
    }
