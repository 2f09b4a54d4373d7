"""A design's sensitivity to its tolerances: the fitness with each parameter at its - and + tolerance
(the others nominal), the mean and worst over the tolerance sample set, and the sample shapes the
plot draws as an envelope. Every `voxfab design` reports it (default tolerances: the issue's
layer height 10 %, magnetization 15 %, field 5 %; a robust design: its own). docs/robust.md.

A cantilever without gravity is solved as scaled loads in one rod call (design.robust); anything
else (gravity, the inchworm) honestly, one RodProblem per row built with the changed parameters.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from design.designfile import Design
from design.fitness import NONCONVERGED_FITNESS, fitness
from design.rod import RodProblem, solve
from design.targets import Target
from design.tolerance import (
    DEFAULT_SAMPLES,
    DEFAULT_SPEC,
    SampleSet,
    SensitivityRecord,
    SensitivityRow,
    Tolerance,
    draw_samples,
    load_factor,
    parse_tolerances,
    realise,
    spec_text,
)

DEFAULT_TOLERANCES = parse_tolerances(DEFAULT_SPEC)


@dataclass(frozen=True)
class Sensitivity:
    """The record (for the design file and JSON) and the sample shapes (mm) behind it."""

    record: SensitivityRecord
    samples: SampleSet
    x_mm: np.ndarray  # (K, N) centreline of each sample
    y_mm: np.ndarray
    converged: np.ndarray  # (K,)
    fitness: np.ndarray  # (K,)

    def envelope(self) -> tuple[np.ndarray, np.ndarray]:
        """The converged sample shapes ordered by load factor (K', N) each: neighbours in this order
        are neighbours in shape, so the strips between them fill the envelope (design.plots)."""
        order = np.argsort(self.samples.load_factor, kind="stable")
        order = order[self.converged[order]]
        return self.x_mm[order], self.y_mm[order]

    def to_data(self) -> dict[str, Any]:
        from design.validate import to_dict

        return to_dict(self.record)

    def lines(self) -> list[str]:
        """The report's table: one line per parameter, then the sample set's mean and worst."""
        r = self.record

        def f(v: float | None) -> str:
            return "n/c" if v is None else f"{v:.5f}"

        head = f"sensitivity (fitness RMS/L; nominal {f(r.nominal)}; one parameter at a time):"
        rows = [
            f"  {row.parameter:<14}{_pm(row):<12} -: {f(row.minus)}  +: {f(row.plus)}" for row in r.rows
        ]
        kinds = self.samples.kinds
        drawn = sum(k == "drawn" for k in kinds)
        corners = len(kinds) - 1 - drawn
        tail = (
            f"  over {r.samples} samples (nominal, {corners} corners, {drawn} drawn; seed {r.seed}): "
            f"mean {f(r.mean)}  worst {f(r.worst)}"
            + ("" if r.converged_samples == r.samples else f"  ({r.samples - r.converged_samples} not converged)")
            + (f"  [robust objective: {r.objective}]" if r.objective else "")
        )
        return [head, *rows, tail]


SENSITIVITY_COLUMNS = ["parameter", "tolerance", "fitness at -", "fitness at +"]


def record_rows(record: SensitivityRecord | None) -> list[list[str]]:
    """A design file's sensitivity record as table rows (SENSITIVITY_COLUMNS): one per parameter, then
    the nominal point and the sample set's mean and worst (a report's table; [] without a record)."""
    if record is None:
        return []

    def f(v: float | None) -> str:
        return "n/c" if v is None else f"{v:.5f}"

    rows = [[r.parameter, _pm(r), f(r.minus), f(r.plus)] for r in record.rows]
    obj = f" (robust objective: {record.objective})" if record.objective else ""
    return rows + [
        ["nominal", "-", f(record.nominal), f(record.nominal)],
        [f"{record.samples} samples, seed {record.seed}{obj}", "mean / worst", f(record.mean), f(record.worst)],
    ]


def _pm(row: SensitivityRow) -> str:
    return f"+-{row.tolerance_pct:g} %" if row.distribution == "uniform" else f"sigma {row.tolerance_pct:g} %"


def _none(v: float) -> float | None:
    return None if v >= NONCONVERGED_FITNESS else float(v)


def _fast(design: Design, factors: np.ndarray, nodes: int) -> Any:
    """All rows as scaled loads in one rod call (cantilever, no gravity)."""
    problem = RodProblem.from_design(design, nodes=nodes)
    fmax = float(np.max(factors))
    problem = dataclasses.replace(problem, magnetization_A_m=problem.magnetization_A_m * fmax)
    m = np.asarray(design.levels, float) / design.beam.layers
    return solve(problem, m[None, :] * (factors / fmax)[:, None])


def _direct(design: Design, tolerances: tuple[Tolerance, ...], deltas: np.ndarray, nodes: int) -> Any:
    """One RodProblem per row, built from the design with the changed parameters (gravity up: mirrored,
    as design.inputs.solve_design solves it)."""
    from design.inputs import solve_design

    return _stack([solve_design(realise(design, tolerances, d), nodes, None, None, None)[1] for d in deltas])


def _stack(sols: list) -> Any:
    @dataclass
    class Rows:
        x_m: np.ndarray
        y_m: np.ndarray
        converged: np.ndarray

    return Rows(
        np.vstack([s.x_m for s in sols]),
        np.vstack([s.y_m for s in sols]),
        np.concatenate([s.converged for s in sols]),
    )


def load_only(design: Design) -> bool:
    """Whether the tolerances act on this design as a scaled load (a cantilever without gravity)."""
    return design.boundary == "cantilever" and not design.material.gravity


def sensitivity_of(
    design: Design,
    target: Target,
    tolerances: tuple[Tolerance, ...] = DEFAULT_TOLERANCES,
    *,
    samples: int = DEFAULT_SAMPLES,
    seed: int = 0,
    nodes: int = 101,
    objective: str | None = None,
    fitness_mode: str = "auto",
) -> Sensitivity:
    """The sensitivity of ``design`` against ``target``: 1 + 2d one-at-a-time rows and the K samples
    (design.tolerance.draw_samples(tolerances, samples, seed)), solved together."""
    ss = draw_samples(tolerances, samples, seed)
    d = len(tolerances)
    one = np.zeros((2 * d, d))
    for i, t in enumerate(tolerances):
        one[2 * i, i], one[2 * i + 1, i] = -t.percent / 100.0, t.percent / 100.0
    deltas = np.vstack([np.zeros((1, d)), one, ss.deltas])
    if load_only(design):
        sol = _fast(design, load_factor(tolerances, deltas), nodes)
    else:
        sol = _direct(design, tolerances, deltas, nodes)
    fit = fitness(target, sol.x_m, sol.y_m, sol.converged, design.beam.length_mm, fitness_mode)
    conv = np.asarray(sol.converged, bool) & (fit < NONCONVERGED_FITNESS)
    k0 = 1 + 2 * d
    sf, sc = fit[k0:], conv[k0:]
    rows = tuple(
        SensitivityRow(t.parameter, t.percent, t.distribution, _none(fit[1 + 2 * i]), _none(fit[2 + 2 * i]))
        for i, t in enumerate(tolerances)
    )
    good = sf[sc]
    record = SensitivityRecord(
        tolerances=spec_text(tolerances), nominal=_none(fit[0]), rows=rows, samples=ss.size, seed=int(seed),
        mean=float(np.mean(good)) if good.size else None,
        worst=float(np.max(sf)) if sc.all() else None,
        converged_samples=int(sc.sum()), objective=objective,  # type: ignore[arg-type]
    )  # fmt: skip
    return Sensitivity(record, ss, sol.x_m[k0:] * 1e3, sol.y_m[k0:] * 1e3, sc, sf)


def design_sensitivity(request: Any, design: Design) -> Sensitivity:
    """The sensitivity `voxfab design` reports for a found design: the request's robust tolerances,
    objective and sample count, else the defaults; the samples are drawn from the design's seed."""
    spec, st = getattr(request, "robust", None), request.settings
    return sensitivity_of(
        design, request.target, DEFAULT_TOLERANCES if spec is None else spec.tolerances,
        samples=DEFAULT_SAMPLES if spec is None else spec.samples, seed=st.seed, nodes=st.nodes,
        objective=None if spec is None else spec.objective, fitness_mode=st.fitness_mode,
    )  # fmt: skip


__all__ = ["DEFAULT_TOLERANCES", "SENSITIVITY_COLUMNS", "Sensitivity", "record_rows", "design_sensitivity", "load_only", "sensitivity_of"]
