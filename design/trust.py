"""How far to trust one prediction: the mesh's discretisation error and a fold in the field ramp.

``assess(problem, magnetization)`` solves the design again on 2N - 1 nodes (every node of the N-node
mesh is a node of the fine one, so the two centrelines are compared node for node, no interpolation)
and reports max |r_N - r_2N-1| / L; past ``DISCRETISATION_WARN_L`` (1e-3 L) it warns. It also runs
``design.rod.branch_sensitive`` (default against a fine ramp of the field) and warns when the shape
depends on how the field is ramped. Run on one final design, never inside a search; measured
figures in docs/rod-model.md ("How far to trust a prediction").
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

DISCRETISATION_WARN_L = 1e-3  # warn when the N against 2N - 1 estimate exceeds this fraction of L


@dataclass(frozen=True)
class Trust:
    """The discretisation estimate (None: a mesh did not converge), the fold check, their warnings."""

    nodes: int
    fine_nodes: int
    discretisation_L: float | None  # max centreline distance N vs 2N - 1 nodes, over L
    branch_sensitive: bool
    seconds: float  # wall time of both checks
    warnings: tuple[str, ...]

    def to_dict(self, wall_time: bool = True) -> dict[str, Any]:
        """Plain data for JSON and the design file's ``trust`` entry (``wall_time`` False: without the
        one non-reproducible field, for a report that must print the same twice)."""
        d = self.discretisation_L
        out = {
            "nodes": self.nodes,
            "fine_nodes": self.fine_nodes,
            "discretisation_L": None if d is None else float(f"{d:.4g}"),
            "discretisation_warn_L": DISCRETISATION_WARN_L,
            "branch_sensitive": self.branch_sensitive,
            "warnings": list(self.warnings),
        }
        return {**out, "wall_s": round(self.seconds, 4)} if wall_time else out


def summary_line(trust: dict[str, Any] | None) -> str:
    """One line for a text report from ``Trust.to_dict()`` (or "" when there is none)."""
    if not trust:
        return ""
    d = trust["discretisation_L"]
    est = "not estimated (no convergence)" if d is None else f"{trust['nodes']} against {trust['fine_nodes']} nodes differ by {d:.2g} L"
    fold = "near a fold (shape depends on the field ramp)" if trust["branch_sensitive"] else "no fold nearby"
    return f"trust: {est} (warns past {trust['discretisation_warn_L']:g} L); {fold}"


def discretisation_L(problem: Any, magnetization: np.ndarray) -> tuple[float | None, int]:
    """(max node distance between the N- and (2N - 1)-node centrelines / L, 2N - 1); None when
    either mesh did not converge. ``problem`` is a design.rod.RodProblem, magnetization (m,)."""
    import dataclasses

    from design import rod

    fine_n = 2 * problem.nodes - 1
    m = np.asarray(magnetization, dtype=float).reshape(1, -1)
    coarse = rod.solve(problem, m)
    fine = rod.solve(dataclasses.replace(problem, nodes=fine_n), m)
    if not (coarse.converged[0] and fine.converged[0]):
        return None, fine_n
    dx = coarse.x_m[0] - fine.x_m[0, ::2]
    dy = coarse.y_m[0] - fine.y_m[0, ::2]
    return float(np.max(np.hypot(dx, dy)) / problem.length_m), fine_n


def assess(problem: Any, magnetization: np.ndarray) -> Trust:
    """Both checks on one design (``problem``: a RodProblem; ``magnetization``: (m,) fractions)."""
    from design import rod

    t0 = time.perf_counter()
    err, fine_n = discretisation_L(problem, magnetization)
    folded = bool(rod.branch_sensitive(problem, np.asarray(magnetization, dtype=float).reshape(1, -1))[0])
    warnings = []
    if err is None:
        warnings.append(
            f"trust: no discretisation estimate: the rod model did not converge on {problem.nodes} or "
            f"{fine_n} nodes"
        )
    elif err > DISCRETISATION_WARN_L:
        warnings.append(
            f"trust: the mesh of {problem.nodes} nodes is coarse for this load (q = {problem.q_full:.4g}): "
            f"{problem.nodes} against {fine_n} nodes differ by {err:.2g} L (> {DISCRETISATION_WARN_L:g} L); "
            f"use more --nodes"
        )
    if folded:
        warnings.append(
            "trust: the design sits near a fold: a slower ramp of the field ends on another shape "
            "(design.rod.branch_sensitive), so the shape depends on how the field is applied"
        )
    return Trust(problem.nodes, fine_n, err, folded, time.perf_counter() - t0, tuple(warnings))


def assess_levels(problem: Any, levels: Any, layers: int) -> Trust:
    """``assess`` for integer voxel levels in -layers..layers."""
    return assess(problem, np.asarray(levels, dtype=float) / layers)


__all__ = ["DISCRETISATION_WARN_L", "Trust", "assess", "assess_levels", "discretisation_L", "summary_line"]
