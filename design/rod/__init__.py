"""Batched planar hard-magnetic elastica: a whole population of beam designs solved at once.

``solve`` (and ``solve_levels``) takes a RodProblem and P magnetisation patterns and returns their
equilibrium shapes: the free beam (free.py), then for the inchworm half model its ground contact on
the roller (roller.py) or on the ground (ground.py).

The model, its numerics and measured figures: docs/rod-model.md.
"""

from __future__ import annotations

import math

import numpy as np

from design.rod.contact import CONTACT_TOL
from design.rod.free import _centreline, default_steps, free_shapes, hessian_tridiagonal  # noqa: F401
from design.rod.ground import on_the_ground
from design.rod.problem import (
    BOUNDARIES,
    SUPPORTS,
    Boundary,
    RodProblem,
    RodSolution,
    Support,
    _as_batch,
    voxel_load_weights,
)
from design.rod.roller import on_the_roller


def solve(
    problem: RodProblem,
    magnetization: np.ndarray,
    *,
    steps: int | None = None,
    tol: float = 1e-10,
    max_iter: int = 50,
) -> RodSolution:
    """Equilibrium shapes for P designs at once.

    magnetization: (P, m) or (m,) signed fraction of M per voxel in [-1, 1] (level/n), root first;
    voxels are equal length L/m. ``steps``: load-continuation steps (default ``default_steps``);
    ``max_iter``: Newton iterations allowed per continuation step (and again for the final float64
    polish); ``tol``: on the scaled gradient (see RodSolution.residual), raised to the round-off
    floor 50 eps (N-1)^2 / (1 + q) when smaller (matters only for N in the thousands). Raises
    ValueError on bad input; NotImplementedError for the inchworm half model on the roller with
    gravity (on the ground the weight is part of the model)."""
    q_g = problem.q_gravity
    ground = problem.boundary == "inchworm_half" and problem.support == "ground"
    if q_g != 0.0 and problem.boundary == "inchworm_half" and not ground:
        raise NotImplementedError(
            "rod model: the inchworm half model on the roller with gravity is not implemented (the "
            "roller would carry the weight); set gravity off or use the ground support"
        )
    q_weight, q_g = (q_g, 0.0) if ground else (0.0, q_g)  # on the ground: the free shape first
    m = _as_batch(magnetization)
    if steps is not None and (
        isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1
    ):
        raise ValueError(f"steps must be a positive integer, got {steps!r}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ValueError(f"max_iter must be a positive integer, got {max_iter!r}")
    if not (isinstance(tol, (int, float)) and tol > 0 and math.isfinite(tol)):
        raise ValueError(f"tol must be a positive number, got {tol!r}")
    p, nvox = m.shape
    if p == 0:  # an empty population: empty arrays of the right shapes
        z = np.zeros((0, problem.nodes))
        e = np.zeros(0)
        if problem.boundary == "inchworm_half":
            return RodSolution(
                z, z.copy(), z.copy(), e, e.astype(bool), e.astype(int), e.copy(),
                z.astype(bool), z.copy(), e.copy(), e.copy(),
            )  # fmt: skip
        return RodSolution(z, z.copy(), z.copy(), e, e.astype(bool), e.astype(int), e.copy())
    theta, conv, res, iters, w, tol64 = free_shapes(problem, m, q_g, steps, tol, max_iter)
    if problem.boundary != "inchworm_half":
        x, y = _centreline(theta, problem.length_m)
        return RodSolution(
            x_m=x,
            y_m=y,
            theta_rad=theta,
            tip_angle_rad=theta[:, -1].copy(),
            converged=conv,
            iterations=iters,
            residual=res,
        )
    if ground:
        return on_the_ground(problem, w, theta, conv, res, iters, q_weight, tol64)
    return on_the_roller(problem, w, theta, conv, res, iters, tol64)


def solve_levels(problem: RodProblem, levels: np.ndarray, layers: int, **kw) -> RodSolution:
    """Integer voxel levels (P, m) or (m,) in -layers..layers -> solve(levels / layers)."""
    if isinstance(layers, bool) or not isinstance(layers, (int, np.integer)) or layers < 1:
        raise ValueError(f"layers must be a positive integer, got {layers!r}")
    lv = np.asarray(levels)
    if lv.size and not np.issubdtype(lv.dtype, np.integer):
        if not np.all(np.isfinite(lv)) or np.any(lv != np.round(lv)):
            raise ValueError("levels must be integers")
    if lv.size and np.max(np.abs(lv)) > layers:
        raise ValueError(f"levels must lie in -{layers}..{layers}, got max |level| = {np.max(np.abs(lv))}")
    return solve(problem, lv.astype(float) / layers, **kw)


def branch_sensitive(
    problem: RodProblem, magnetization: np.ndarray, *, fine_steps: int | None = None, atol_rad: float = 1e-6
) -> np.ndarray:
    """(P,) bool: True where the default ramp and a fine ramp of the field (``fine_steps``, default
    max(20, 8 x default)) end on different equilibria, or either did not converge: designs near a
    fold whose shape depends on how the field is applied. Costs about 5x a plain solve. Measured: none
    of 2000 random 10-voxel designs at the paper's 40 mT; about 0.5 % at 100-200 mT."""
    m = _as_batch(magnetization)
    coarse = solve(problem, m)
    q_eff = problem.q_full * (float(np.max(np.abs(m))) if m.size else 0.0)
    fine = solve(problem, m, steps=fine_steps or max(20, 8 * default_steps(q_eff)))
    differ = np.max(np.abs(coarse.theta_rad - fine.theta_rad), axis=1, initial=0.0) > atol_rad
    return differ | ~coarse.converged | ~fine.converged


__all__ = [
    "BOUNDARIES",
    "Boundary",
    "CONTACT_TOL",
    "Support",
    "RodProblem",
    "RodSolution",
    "SUPPORTS",
    "branch_sensitive",
    "default_steps",
    "hessian_tridiagonal",
    "solve",
    "solve_levels",
    "voxel_load_weights",
]
