"""The library call behind `voxfab evaluate`: a design file's predicted shape under its field (or
another one), its tip, load q, inchworm ground contact and fitness against its target."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from design.designfile import Design, DesignFileError
from design.fitness import fitness as centreline_fitness
from design.request import RequestError, check_support, resolve_quietly
from design.targets import Target


@dataclass(frozen=True)
class ShapePrediction:
    """One design solved by the rod model: the problem, the solution (P = 1) and its centreline (mm)."""

    problem: Any  # design.rod.RodProblem
    solution: Any  # design.rod.RodSolution

    @property
    def converged(self) -> bool:
        return bool(self.solution.converged[0])

    @property
    def x_mm(self) -> np.ndarray:
        return self.solution.x_m[0] * 1e3

    @property
    def y_mm(self) -> np.ndarray:
        return self.solution.y_m[0] * 1e3

    @property
    def ground_nodes(self) -> np.ndarray | None:
        return None if self.solution.ground_nodes is None else self.solution.ground_nodes[0]

    @property
    def contact(self) -> dict[str, Any] | None:
        """The inchworm's ground contact: nodes on the ground, their length, the forces; on the ground
        the forces sum to the weight, on the roller the roller pulls the foot down by their sum."""
        sol, problem = self.solution, self.problem
        if sol.contact_total_N is None:
            return None
        f = sol.contact_force_N[0]
        x_mm = self.x_mm
        loaded = np.flatnonzero(f > 0)
        ground = problem.support == "ground"
        return {
            "support": problem.support,
            "nodes": [int(i) for i in np.flatnonzero(sol.ground_nodes[0])],
            "length_mm": float(sol.contact_length_m[0] * 1e3),
            "total_force_N": float(sol.contact_total_N[0]),
            "weight_N": float(self.weight_N) if ground else 0.0,  # of the half body
            "foot_lifted": bool(ground and not sol.ground_nodes[0, -1]),
            "roller_force_N": 0.0 if ground else -float(sol.contact_total_N[0]),
            "loaded": [{"node": int(i), "x_mm": float(x_mm[i]), "force_N": float(f[i])} for i in loaded],
        }

    @property
    def weight_N(self) -> float:
        p = self.problem
        return p.density_kg_m3 * p.area_m2 * p.gravity_m_s2 * p.length_m

    def support_note(self) -> str:
        """The inchworm's support for a plot subtitle ("" for a cantilever)."""
        if self.problem.boundary != "inchworm_half":
            return ""
        if self.problem.support == "roller":
            return ", foot on a roller (paper's FEM)"
        return f", on the ground (half-body weight {self.weight_N * 1e3:.2g} mN)"

    def root_label(self) -> str:
        return "mid-plane (symmetry)" if self.problem.boundary == "inchworm_half" else "root (clamped)"


def predict(
    design: Design,
    nodes: int = 101,
    field_mT: float | None = None,
    field_angle_deg: float | None = None,
    support: str | None = None,
) -> ShapePrediction:
    """Solve one design (its field unless overridden); RequestError ("rod model: ...") if refused."""
    from design.inputs import solve_design  # gravity up: solved mirrored

    try:
        problem, sol = solve_design(design, nodes, field_mT, field_angle_deg, support)
    except (ValueError, NotImplementedError) as exc:
        raise RequestError(f"rod model: {exc}") from None
    return ShapePrediction(problem, sol)


def _trust(design: Design, problem: Any, out: dict[str, Any]) -> list[str]:
    """How far to trust the shape (design/trust.py): ``out["trust"]`` and its warnings."""
    from design.trust import assess_levels

    trust = assess_levels(problem, design.levels, design.beam.layers)
    out["trust"] = trust.to_dict(wall_time=False)
    return list(trust.warnings)


@dataclass(frozen=True)
class Evaluation:
    """`voxfab evaluate`'s result: the prediction, the target (if the design has one), the report."""

    design: Design
    shape: ShapePrediction
    target: Target | None
    report: dict[str, Any]  # `voxfab evaluate --json`
    warnings: tuple[str, ...]

    @property
    def converged(self) -> bool:
        return self.shape.converged

    def shape_png(self) -> bytes:
        """The predicted (and target) shape (PNG); converged designs only."""
        from design.plots import figure_png_bytes, shape_figure

        d, sh, out = self.design, self.shape, self.report
        tgt = self.target
        fig = shape_figure(
            sh.x_mm, sh.y_mm, d.levels, d.beam.layers, None if tgt is None else tgt.points_mm(),
            title=f"{d.name}: prediction", field_mT=out["field_mT"], field_angle_deg=out["field_angle_deg"],
            thickness_mm=d.beam.thickness_mm,
            subtitle=(f"fitness {out['fitness']:.4f} (RMS/L), " if tgt is not None else "") + f"q = {sh.problem.q_full:.3g}"
            + sh.support_note(),
            root_label=sh.root_label(), ground=sh.ground_nodes,
        )  # fmt: skip
        return figure_png_bytes(fig)


def evaluate(
    design: Design,
    design_file: Path | str,
    *,
    field_mT: float | None = None,
    field_angle_deg: float | None = None,
    nodes: int = 101,
    support: str | None = None,
) -> Evaluation:
    """Predict ``design`` (read from ``design_file``: named in the report; its folder is where a
    relative target curve is found). Raises RequestError for a bad option or a problem the rod model
    refuses, DesignFileError for an unreadable target; a shape that did not converge is reported
    (``converged`` False), not raised."""
    from design.inputs import gravity_notes, inputs_report

    design_file = Path(design_file)
    sup = check_support(support, design.boundary)
    shape = predict(design, nodes, field_mT, field_angle_deg, sup)
    problem, sol = shape.problem, shape.solution
    tgt, notes = None, []
    if design.target is not None:
        try:
            tgt, notes = resolve_quietly(design.target, design.beam.length_mm, base_dir=design_file.parent)
        except RequestError as exc:
            raise DesignFileError(f"{design_file}: target: {exc}") from None
    out: dict[str, Any] = {
        "design": str(design_file), "name": design.name, "levels": list(design.levels),
        "layers": design.beam.layers, "boundary": design.boundary,
        "support": problem.support if design.boundary == "inchworm_half" else None,
        "field_mT": design.field.magnitude_mT if field_mT is None else field_mT,
        "field_angle_deg": design.field.angle_deg if field_angle_deg is None else field_angle_deg,
        "q": problem.q_full, "converged": shape.converged, "iterations": int(sol.iterations[0]),
        "residual": float(sol.residual[0]),
    }  # fmt: skip
    if shape.converged:
        x_mm, y_mm = shape.x_mm, shape.y_mm
        out.update(
            tip_x_mm=float(x_mm[-1]),
            tip_y_mm=float(y_mm[-1]),
            tip_angle_deg=math.degrees(float(sol.tip_angle_rad[0])),
            nodes_mm=[[float(a), float(b)] for a, b in zip(x_mm, y_mm)],
        )
        if shape.contact is not None:
            out["contact"] = shape.contact
        notes = notes + _trust(design, problem, out)
    else:
        out.update(tip_x_mm=None, tip_y_mm=None, tip_angle_deg=None, nodes_mm=None)
    if tgt is not None:
        f = centreline_fitness(tgt, sol.x_m, sol.y_m, sol.converged, design.beam.length_mm)[0]
        out["target"] = tgt.spec.get("name") or tgt.spec.get("file")
        out["fitness"] = float(f) if shape.converged else None
    notes += gravity_notes(design, problem)  # gravity off, and the weight is not negligible
    if design.states and field_mT is None and field_angle_deg is None:  # every state, not only the first
        out["states"] = _states_report(design, nodes, design_file.parent)
    out.update(inputs_report(design))
    out["warnings"] = notes
    return Evaluation(design, shape, tgt, out, tuple(notes))


def _states_report(design: Design, nodes: int, base_dir: Path) -> list[dict[str, Any]]:
    """A multi-state design's levels measured again under each of its states (design.multistate)."""
    from design.multistate import evaluate_states

    return [o.summary(i) for i, o in enumerate(evaluate_states(design, nodes, base_dir))]


__all__ = ["Evaluation", "ShapePrediction", "evaluate", "predict"]
