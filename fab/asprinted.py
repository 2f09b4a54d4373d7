"""The beam as printed: the M each voxel really gets from the filaments of a compiled toolpath.

The design assumes every voxel's M is the calibration (Material.m_calibration, paper Fig. 4h) at
the *voxel* length. The compiler merges neighbouring same-direction voxels of a layer into one long
filament (fab/compiler.py), and M depends on the length of the filament deposited. Here, by
geometry alone (as fab/decode.py): a filament is one continuous deposit (valve on -> valve off of
one tool); its M is the calibration at its deposited length (0 for inactive ink), signed by the
ink's direction sign times its print direction along X. Each (layer, voxel, filament row) cell gets
the M of the filament covering it (weighted by the fraction of the voxel it covers); a voxel layer
is the mean over its rows, a voxel the sum over layers / layers, as the rod model's level / layers.

``evaluate_as_printed`` solves both: the design's levels with the voxel-length M, and the as-printed
per-voxel M (design.rod.solve with fractions of a reference M, the calibration's largest), and
reports them side by side. docs/as-printed.md.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from design.designfile import Design, Material
from fab.decode import magnetised_sign
from fab.errors import BadInput
from fab.profiles import Profile
from fab.toolpath import BeamPlacement, DispenseOff, DispenseOn, Print, Toolpath, Vec3
from fab.voxel import filament_rows

_XEPS = 1e-6


@dataclass(frozen=True)
class Filament:
    """One continuous deposit: its tool, ink sign (+-1 magnetised per +X travel, 0 inactive), the
    path length deposited (mm) and its straight pieces (start, end) in plate mm."""

    tool: int
    sign: int
    length_mm: float
    segments: tuple[tuple[Vec3, Vec3], ...]


def filaments(toolpath: Toolpath, profile: Profile) -> list[Filament]:
    """Every continuous deposit of ``toolpath``, in order: the Print ops of one tool between its
    valve on and valve off (a sync dwell inside a deposit does not split it)."""
    out: list[Filament] = []
    open_: dict[int, list[Print]] = {}

    def close(tool: int) -> None:
        prints = open_.pop(tool, [])
        if prints:
            sign = magnetised_sign(profile, prints[0].tool, prints[0].ink)
            segs = tuple((p.start, p.end) for p in prints)
            out.append(Filament(prints[0].tool, sign, sum(math.dist(a, b) for a, b in segs), segs))

    for op in toolpath.ops:
        if isinstance(op, DispenseOn):
            close(op.tool)
            open_[op.tool] = []
        elif isinstance(op, DispenseOff):
            close(op.tool)
        elif isinstance(op, Print):
            if op.tool in open_:
                open_[op.tool].append(op)
            else:  # a deposit with no valve line (not written by the compiler): its own filament
                open_[op.tool] = [op]
                close(op.tool)
    for tool in list(open_):
        close(tool)
    return out


def filament_m_kA_m(material: Material, length_mm: float) -> float:
    """M of one magnetised filament of this length: the calibration at its length (clamped to the
    calibrated range, as Material.magnetization_A_m), else the material's one M."""
    return material.magnetization_A_m(length_mm) / 1e3


@dataclass(frozen=True)
class PrintedRun:
    """The filaments of one (layer, voxels first..last) of the beam: how many rows, length, M."""

    layer: int
    first: int
    last: int
    rows: int
    length_mm: float
    m_kA_m: float  # signed: + along +X

    def to_dict(self) -> dict[str, Any]:
        return {"layer": self.layer, "voxels": [self.first, self.last], "rows": self.rows,
                "length_mm": round(self.length_mm, 6), "M_kA_m": round(self.m_kA_m, 6)}  # fmt: skip


@dataclass(frozen=True)
class AsPrinted:
    """The M one beam of a toolpath really gets: per (layer, voxel) and per voxel (kA/m, signed)."""

    beam: BeamPlacement
    layer_m_kA_m: np.ndarray  # (layers, voxels): mean over the filament rows
    voxel_m_kA_m: np.ndarray  # (voxels,): sum over layers / layers
    runs: tuple[PrintedRun, ...]
    uncovered: tuple[tuple[int, int], ...]  # (layer, voxel) cells no filament row covers half of


def as_printed(toolpath: Toolpath, profile: Profile, beam: int, material: Material) -> AsPrinted:
    """The as-printed M of beam ``beam`` of ``toolpath`` (its placement gives the voxel grid)."""
    if not 0 <= beam < len(toolpath.beams):
        raise BadInput(f"beam {beam}: the toolpath has {len(toolpath.beams)} beam(s)")
    b = toolpath.beams[beam]
    pitch = profile.process.filament_width_mm
    nrows, m, lv, h = filament_rows(b.width_mm, pitch), len(b.levels), b.voxel_length_mm, b.layer_height_mm
    x0, y0 = b.origin_mm
    row_y0 = y0 + b.width_mm / 2 - (nrows - 1) / 2 * pitch  # as fab.compiler.beam_rows_y
    cell = np.zeros((b.layers, m, nrows))
    cover = np.zeros((b.layers, m, nrows))
    runs: dict[tuple[int, int, int, float, float], int] = {}
    for f in filaments(toolpath, profile):
        mf = filament_m_kA_m(material, f.length_mm) if f.sign else 0.0
        for s, e in f.segments:
            lo, hi = min(s[0], e[0]), max(s[0], e[0])
            y, z = 0.5 * (s[1] + e[1]), 0.5 * (s[2] + e[2])
            if hi - lo <= _XEPS or not (y0 - 1e-6 < y < y0 + b.width_mm + 1e-6):
                continue  # a serpentine turn along Y, or another beam's row
            if hi <= x0 + _XEPS or lo >= x0 + b.length_mm - _XEPS:
                continue  # a prime line before the root or after the tip
            k = int(round(z / h - 1.0))
            if not 0 <= k < b.layers or abs(z - (k + 1) * h) > 0.25 * h:
                continue  # not on a layer of this beam
            row = min(max(int(round((y - row_y0) / pitch)), 0), nrows - 1)
            val = f.sign * (1 if e[0] > s[0] else -1) * mf
            v = np.arange(m)
            frac = np.clip(np.minimum(hi, x0 + (v + 1) * lv) - np.maximum(lo, x0 + v * lv), 0.0, None) / lv
            cell[k, :, row] += val * frac
            cover[k, :, row] += frac
            hit = np.flatnonzero(frac >= 0.5)
            if hit.size:
                key = (k, int(hit[0]), int(hit[-1]), round(f.length_mm, 9), round(val, 9))
                runs[key] = runs.get(key, 0) + 1
    layer_m = cell.mean(axis=2)
    uncovered = tuple((int(k), int(v)) for k, v in zip(*np.nonzero(np.any(cover < 0.5, axis=2))))
    printed = tuple(PrintedRun(k, a, c, n, ln, val) for (k, a, c, ln, val), n in sorted(runs.items()))
    return AsPrinted(b, layer_m, layer_m.sum(axis=0) / b.layers, printed, uncovered)


def reference_m_kA_m(material: Material, printed: AsPrinted) -> float:
    """The M the as-printed fractions are of: the largest the material can give (so |fraction| <= 1)."""
    cal = [p[1] for p in material.m_calibration] if material.m_calibration else [material.magnetization_kA_m]
    return max(max(cal), float(np.max(np.abs(printed.voxel_m_kA_m), initial=0.0)))


def design_m_kA_m(design: Design) -> np.ndarray:
    """(voxels,) the M the design assumes per voxel: level / layers x the calibration at the voxel length."""
    b = design.beam
    return np.asarray(design.levels, float) / b.layers * design.material.magnetization_A_m(b.voxel_length_mm) / 1e3


def compile_in_memory(design: Design, profile: Profile, policy: str = "auto") -> Toolpath:
    """The toolpath ``voxfab compile`` would print for this one design (nothing written)."""
    from fab.compiler import compile_job

    return compile_job([design], profile, policy=policy)


# ------------------------------------------------------------------------------------------------
# the two predictions side by side


@dataclass(frozen=True)
class AsPrintedEvaluation:
    """The design's prediction (its evaluate()) and the as-printed one, their difference, the report."""

    designed: Any  # design.evaluate.Evaluation
    printed: AsPrinted
    shape: Any  # design.evaluate.ShapePrediction of the as-printed M
    reference_m_kA_m: float
    report: dict[str, Any]  # `voxfab evaluate --as-printed --json`
    warnings: tuple[str, ...]

    @property
    def converged(self) -> bool:
        return self.designed.converged and self.shape.converged

    def rows(self) -> list[list[str]]:
        """The per-voxel table: voxel, level, design M, as-printed M, per-layer as-printed M."""
        return [
            [str(v["voxel"]), str(v["level"]), f"{v['design_M_kA_m']:.2f}", f"{v['as_printed_M_kA_m']:.2f}",
             " ".join(f"{x:.1f}" for x in v["layers_M_kA_m"])]
            for v in self.report["voxels"]
        ]  # fmt: skip

    def text(self) -> str:
        """The summary lines (the CLI prints the per-voxel table after them); converged results only."""
        r, a, p = self.report, self.report["as_designed"], self.report["as_printed"]

        def side(d: dict[str, Any]) -> str:
            fit = f", fitness {d['fitness']:.5f} (RMS/L)" if d.get("fitness") is not None else ""
            return f"tip ({d['tip_x_mm']:.3f}, {d['tip_y_mm']:.3f}) mm at {d['tip_angle_deg']:.2f} deg{fit}"

        from design.trust import summary_line

        return "\n".join([
            f"{r['input']} on {r['profile']} (beam {r['beam']}):",
            f"  as designed  {side(a)}",
            f"  as printed   {side(p)}  (M per filament length, relative to {self.reference_m_kA_m:g} kA/m)",
            f"  max centreline distance {r['max_centreline_distance_mm']:.3f} mm "
            f"({r['max_centreline_distance_L']:.2%} of L); tips {r['tip_distance_mm']:.3f} mm apart",
            f"  as designed {summary_line(a.get('trust'))}",
            f"  as printed  {summary_line(p.get('trust'))}",
        ])  # fmt: skip

    def shape_png(self) -> bytes:
        """Both centrelines (and the target) over the beam, and design against as-printed M per voxel."""
        from matplotlib.figure import Figure

        from design.plots import figure_png_bytes

        ev, sh, r = self.designed, self.shape, self.report
        fig = Figure(figsize=(7.2, 6.4), dpi=120, layout="constrained")
        ax, bars = fig.subplots(2, 1, height_ratios=[3.0, 1.4])
        if ev.target is not None:
            t = ev.target.points_mm()
            ax.plot(t[:, 0], t[:, 1], color="#9a9a9a", lw=2.5, alpha=0.7, label="target")
        ax.plot(ev.shape.x_mm, ev.shape.y_mm, color="#1f77b4", ls="--", lw=1.6, label="as designed")
        ax.plot(sh.x_mm, sh.y_mm, color="#d62728", lw=1.6, label="as printed")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.legend(loc="best", fontsize=8)
        ax.set_title(
            f"{ev.design.name}: as designed against as printed ({r['profile']})\n"
            f"max centreline distance {r['max_centreline_distance_mm']:.2f} mm "
            f"({r['max_centreline_distance_L']:.2%} of L)", fontsize=9,
        )  # fmt: skip
        v = np.arange(len(r["voxels"]))
        bars.bar(v - 0.2, [x["design_M_kA_m"] for x in r["voxels"]], 0.4, color="#1f77b4", label="design M")
        bars.bar(v + 0.2, [x["as_printed_M_kA_m"] for x in r["voxels"]], 0.4, color="#d62728", label="as printed M")
        bars.axhline(0.0, color="#505050", lw=0.6)
        bars.set_xlabel("voxel (root first)")
        bars.set_ylabel("M (kA/m)")
        bars.legend(loc="best", fontsize=7)
        return figure_png_bytes(fig)


def _side(shape: Any, fitness: float | None) -> dict[str, Any]:
    if not shape.converged:
        return {"converged": False, "tip_x_mm": None, "tip_y_mm": None, "tip_angle_deg": None, "fitness": None}
    sol = shape.solution
    return {
        "converged": True, "tip_x_mm": float(shape.x_mm[-1]), "tip_y_mm": float(shape.y_mm[-1]),
        "tip_angle_deg": math.degrees(float(sol.tip_angle_rad[0])), "fitness": fitness,
        "nodes_mm": [[float(a), float(b)] for a, b in zip(shape.x_mm, shape.y_mm)],
    }  # fmt: skip


def _notes(design: Design, printed: AsPrinted, decoded: Any) -> list[str]:
    notes = []
    if design.material.m_calibration is None:
        notes.append(
            "the design's material has no m_calibration (one M for every filament length): as printed "
            "equals as designed; give the material its M-against-length calibration (materials/paper-ink.yaml)"
        )
    if printed.uncovered:
        k, v = printed.uncovered[0]
        notes.append(
            f"{len(printed.uncovered)} voxel layer(s) not covered by the program's filaments (first: layer {k} "
            f"voxel {v}); their M counts as 0"
        )
    if isinstance(decoded, str):
        notes.append(f"the program does not decode: {decoded}")
    elif decoded is not None and tuple(decoded) != tuple(design.levels):
        notes.append(
            f"the program prints levels {list(decoded)}, the design file has {list(design.levels)}: "
            "'as designed' is the design file's"
        )
    return notes


def evaluate_as_printed(
    design: Design,
    design_file: Path | str,
    printed: AsPrinted,
    *,
    source: str,
    profile: str,
    decoded: Any = None,
    nodes: int = 101,
    field_mT: float | None = None,
    field_angle_deg: float | None = None,
    support: str | None = None,
) -> AsPrintedEvaluation:
    """Solve the design as designed (design.evaluate.evaluate) and as printed (``printed``'s per-voxel
    M); compare. ``decoded``: the program's levels (fab.decode), or a decode error's message, or None.
    RequestError for what the rod model refuses."""
    from design import rod
    from design.evaluate import ShapePrediction, evaluate
    from design.fitness import fitness
    from design.request import RequestError
    from design.trust import assess

    ev = evaluate(design, design_file, field_mT=field_mT, field_angle_deg=field_angle_deg, nodes=nodes, support=support)
    ref = reference_m_kA_m(design.material, printed)
    frac = np.clip(printed.voxel_m_kA_m / ref, -1.0, 1.0)
    try:
        problem = dataclasses.replace(ev.shape.problem, magnetization_A_m=ref * 1e3)
        shape = ShapePrediction(problem, rod.solve(problem, frac[None, :]))
    except (ValueError, NotImplementedError) as exc:
        raise RequestError(f"rod model: {exc}") from None
    length = design.beam.length_mm
    fit = None
    if ev.target is not None and shape.converged:
        sol = shape.solution
        fit = float(fitness(ev.target, sol.x_m, sol.y_m, sol.converged, length)[0])
    printed_side = _side(shape, fit)
    printed_side.update(reference_M_kA_m=ref, q_reference=problem.q_full)
    trust = assess(problem, frac) if shape.converged else None
    if trust is not None:
        printed_side["trust"] = trust.to_dict(wall_time=False)
    dist = tip = None
    if ev.converged and shape.converged:
        d = np.hypot(ev.shape.x_mm - shape.x_mm, ev.shape.y_mm - shape.y_mm)
        dist, tip = float(np.max(d)), float(d[-1])
    dm = design_m_kA_m(design)
    notes = _notes(design, printed, decoded) + [
        w.replace("trust:", "trust (as printed):") for w in (trust.warnings if trust else ())
    ]
    report = {
        "input": source, "profile": profile, "design": str(design_file), "beam": printed.beam.index,
        "as_designed": ev.report, "as_printed": printed_side,
        "max_centreline_distance_mm": dist, "tip_distance_mm": tip,
        "max_centreline_distance_L": None if dist is None else dist / length,
        "voxels": [
            {"voxel": i, "level": int(lv), "design_M_kA_m": float(dm[i]),
             "as_printed_M_kA_m": float(printed.voxel_m_kA_m[i]),
             "layers_M_kA_m": [float(x) for x in printed.layer_m_kA_m[:, i]]}
            for i, lv in enumerate(design.levels)
        ],
        "runs": [r.to_dict() for r in printed.runs],
        "warnings": list(ev.warnings) + notes,
    }  # fmt: skip
    return AsPrintedEvaluation(ev, printed, shape, ref, report, tuple(ev.warnings) + tuple(notes))


def _program_job(program: Path, profile: Profile, design_file: Path | None) -> tuple[Toolpath, Any]:
    """A program read back strictly (fab.job.prepare) with its beam placed from ``design_file``, and
    its decoded levels (or the decode error's message)."""
    from fab.decode import DecodeError, decode
    from fab.job.prepare import prepare

    if design_file is None:
        raise BadInput(
            f"{program}: a program carries no material, field or target; give --design, the design file it "
            "was compiled from"
        )
    job = prepare([program], profile, design_files=[design_file], run_checks=False)
    if len(job.designs) != 1:
        raise BadInput(f"--design {design_file}: as printed takes one beam, the file gives {len(job.designs)}")
    if job.header is not None and job.header.design != job.designs[0].name:
        raise BadInput(
            f"{program}: compiled from design {job.header.design!r} (its header), --design {design_file} is "
            f"{job.designs[0].name!r}; as printed takes a one-beam program and the design it was compiled from"
        )
    try:
        decoded: Any = decode(job.toolpath, profile)[0]
    except DecodeError as exc:
        decoded = str(exc)
    return job.toolpath, decoded


def evaluate_source(
    source: Path,
    profile: Profile,
    *,
    design_file: Path | None = None,
    beam_changes: dict[str, float] | None = None,
    **solve: Any,
) -> AsPrintedEvaluation:
    """`voxfab evaluate SOURCE --profile P` as printed: SOURCE a program (with ``design_file``, the
    design it was compiled from) or a design file (compiled in memory for ``profile``, after
    ``beam_changes`` such as layer_height_mm). ``solve``: nodes, field_mT, field_angle_deg, support.
    BadInput / DesignFileError for bad input, RequestError for what the rod model refuses."""
    from design.designfile import load_design
    from fab.job.prepare import check_input_file, input_kind

    source = Path(source)
    check_input_file(source)
    if input_kind([source]) == "program":
        if beam_changes:
            raise BadInput(f"{source}: --{next(iter(beam_changes)).replace('_', '-')}: a program fixes its beam")
        toolpath, decoded = _program_job(source, profile, design_file)
        design, dfile = load_design(design_file), design_file
    else:
        if design_file is not None:
            raise BadInput(f"--design {design_file}: only for a program input (SOURCE is a design file)")
        design, dfile, decoded = load_design(source), source, None
        if beam_changes:
            design = dataclasses.replace(design, beam=dataclasses.replace(design.beam, **beam_changes))
        toolpath = compile_in_memory(design, profile)
    printed = as_printed(toolpath, profile, 0, design.material)
    return evaluate_as_printed(design, dfile, printed, source=str(source), profile=profile.name, decoded=decoded, **solve)


__all__ = [
    "AsPrinted",
    "AsPrintedEvaluation",
    "Filament",
    "PrintedRun",
    "as_printed",
    "compile_in_memory",
    "design_m_kA_m",
    "evaluate_as_printed",
    "evaluate_source",
    "filament_m_kA_m",
    "filaments",
    "reference_m_kA_m",
]
