"""`voxfab estimate --resample-voxel-length`: ONE design's levels resampled to several voxel lengths and
recompiled, and the ratio of print times. This is not the paper's Fig. 4f, where each length is
designed anew: that is `voxfab study voxel-length` (fab.study.voxel_length).

The beam's levels are resampled to each new voxel count by *nearest* sampling (a new voxel takes the
level of the old voxel that holds its centre), so a coarse sweep point is not an optimised design,
just the same magnetization profile at that resolution.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from design.designfile import Design
from fab.compiler import MAX_VOXELS_PER_BEAM
from fab.errors import BadInput
from fab.profiles import Profile
from fab.timing import TimeEstimate, estimate
from fab.toolpath import Toolpath

PAPER_FIG4F_RATIO = 11.0  # paper, Fig. 4f: 1 mm voxels print ~11x slower than 10 mm ones


def resample_levels(levels: Sequence[int], length_mm: float, new_voxel_mm: float) -> tuple[int, ...]:
    """Nearest resampling: new voxel j takes the level of the old voxel holding its centre."""
    m_old = len(levels)
    m_new = voxel_count(length_mm, new_voxel_mm)
    old_lv = length_mm / m_old
    return tuple(
        int(levels[min(m_old - 1, int(math.floor((j + 0.5) * new_voxel_mm / old_lv)))]) for j in range(m_new)
    )


MAX_SWEEP_VOXELS = MAX_VOXELS_PER_BEAM  # what the compiler accepts: a typo (1e-9 mm) must not hang


def voxel_count(length_mm: float, voxel_mm: float) -> int:
    if not (math.isfinite(voxel_mm) and voxel_mm > 0):
        raise BadInput(f"--resample-voxel-length: {voxel_mm!r} must be a positive number of mm")
    m = length_mm / voxel_mm
    if m > MAX_SWEEP_VOXELS:
        raise BadInput(
            f"--resample-voxel-length: {voxel_mm:g} mm makes {m:.0f} voxels of the {length_mm:g} mm beam "
            f"(at most {MAX_SWEEP_VOXELS})"
        )
    if abs(m - round(m)) > 1e-6 or round(m) < 1:
        raise BadInput(
            f"--resample-voxel-length: {voxel_mm:g} mm does not divide the beam length {length_mm:g} mm"
        )
    return int(round(m))


def parse_lengths(text: str) -> list[float]:
    out = []
    for part in text.split(","):
        part = part.strip()
        try:
            v = float(part)
        except ValueError:
            raise BadInput(f"--resample-voxel-length: {part!r} is not a number (example: 1,2,5,10)") from None
        if not (math.isfinite(v) and v > 0):
            raise BadInput(f"--resample-voxel-length: {part!r} must be a positive number of mm")
        out.append(v)
    if not out:
        raise BadInput("--resample-voxel-length: give at least one voxel length (example: 1,2,5,10)")
    return sorted(set(out))


@dataclass
class SweepPoint:
    voxel_length_mm: float
    voxels: int
    estimate: TimeEstimate
    naive: TimeEstimate
    filaments: int
    lifts: int
    naive_filaments: int
    naive_lifts: int

    def to_dict(self) -> dict:
        return {
            "voxel_length_mm": self.voxel_length_mm,
            "voxels": self.voxels,
            "total_s": self.estimate.total_s,
            "naive_total_s": self.naive.total_s,
            "filaments": self.filaments,
            "lifts": self.lifts,
            "naive_filaments": self.naive_filaments,
            "naive_lifts": self.naive_lifts,
            "breakdown": self.estimate.breakdown(),
            "naive_breakdown": self.naive.breakdown(),
        }


def rows_printed(tp: Toolpath) -> int:
    """Filament rows along X inside beams (the segments a non-serpentine raster starts and stops)."""
    from fab.toolpath import Print

    return sum(
        1
        for op in tp.ops
        if isinstance(op, Print) and op.prov.beam is not None and abs(op.end[0] - op.start[0]) > 1e-6
    )


def sweep(
    design: Design,
    profile: Profile,
    lengths: Sequence[float],
    policy: str,
    on_point: Callable[[], None] | None = None,
) -> list[SweepPoint]:
    """Recompile ``design`` at each voxel length (levels resampled, nearest) and estimate merged + naive;
    ``on_point`` is called after each length (a progress bar)."""
    from fab.compiler import compile_job

    for lv in lengths:
        voxel_count(design.beam.length_mm, lv)
    out = []
    for lv in lengths:
        levels = resample_levels(design.levels, design.beam.length_mm, lv)
        d = dataclasses.replace(
            design, beam=dataclasses.replace(design.beam, voxel_length_mm=lv), levels=levels
        )
        tp = compile_job([d], profile, policy=policy)
        tn = compile_job([d], profile, policy=policy, naive=True)
        out.append(
            SweepPoint(
                lv,
                len(levels),
                estimate(tp, profile),
                estimate(tn, profile),
                rows_printed(tp),
                tp.counts()["lifts"],
                rows_printed(tn),
                tn.counts()["lifts"],
            )
        )
        if on_point is not None:
            on_point()
    return out


def ratio_note(points: Sequence[SweepPoint], design: Design, profile: Profile) -> tuple[dict, str]:
    """The 1 mm / 10 mm time ratio beside the paper's ~11x, and where the difference comes from."""
    by = {p.voxel_length_mm: p for p in points}
    lo, hi = min(by), max(by)
    a, b = by[lo], by[hi]
    r = a.estimate.total_s / b.estimate.total_s
    rn = a.naive.total_s / b.naive.total_s
    ok_case = (
        math.isclose(design.beam.length_mm, 50)
        and math.isclose(design.beam.width_mm, 4.8)
        and design.beam.layers == 3
        and math.isclose(lo, 1.0)
        and math.isclose(hi, 10.0)
    )
    pr = profile.process
    # cost of one extra non-serpentine filament segment in this profile (valve, dwells, lift/lower)
    seg_s = (
        pr.start_dwell_s
        + pr.stop_dwell_s
        + 2 * profile.tools[0].valve.switch_s
        + 2 * pr.lift_height_mm / pr.z_speed_mm_s
    )
    dep_s = a.naive.printing_s
    data = {
        "short_mm": lo,
        "long_mm": hi,
        "ratio": r,
        "naive_ratio": rn,
        "paper_ratio": PAPER_FIG4F_RATIO if ok_case else None,
        "voxel_ratio": hi / lo,
    }
    head = (
        f"Print time with {lo:g} mm voxels / {hi:g} mm voxels: {r:.1f}x with voxfab's layout (adjacent voxels "
        f"of the same direction merged into one filament), {rn:.1f}x printing voxel by voxel (naive)."
    )
    if ok_case:
        head += f" The paper (Fig. 4f, 50 x 4.8 mm three-layer beam) reports ~{PAPER_FIG4F_RATIO:.0f}x."
    why = (
        f"Where the difference comes from: the deposited length is the same at every voxel length "
        f"({dep_s:.0f} s of printing here), while the number of filament segments, each paying a fixed "
        f"start/stop cost (valve switching, {pr.start_dwell_s:g} s + {pr.stop_dwell_s:g} s flow dwells, a "
        f"{pr.lift_height_mm:g} mm lift and lower at {pr.z_speed_mm_s:g} mm/s, the travel back: about "
        f"{seg_s:.2f} s plus travel per segment in this profile), grows with the voxel count. Voxel by voxel "
        f"there are {a.naive_filaments} segments at {lo:g} mm against {b.naive_filaments} at {hi:g} mm "
        f"({a.naive_filaments / max(b.naive_filaments, 1):.0f}x), so the ratio is bounded by that segment ratio "
        f"plus extra ink switches, and approaches it only when the per-segment cost dominates the printing. "
        f"Merging same-direction neighbours removes segments ({a.filaments} vs {a.naive_filaments} at "
        f"{lo:g} mm), which lowers the ratio further, by an amount that depends on the design's levels."
    )
    if ok_case:
        why += (
            f" The paper's ~{PAPER_FIG4F_RATIO:.0f}x is above the {hi / lo:.0f}x segment ratio, so its per-voxel "
            f"cost must also grow for short voxels (slower moves and settling, pressure re-equilibration, "
            f"operator handling), none of which the paper quantifies; our model charges only the profile's "
            f"stated dwells, speeds and accelerations. The resampled designs are the same levels "
            f"(nearest), not re-optimised designs as in the paper: see voxfab study voxel-length."
        )
    return data, head + "\n\n" + why
