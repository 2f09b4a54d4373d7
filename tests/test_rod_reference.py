"""The batched rod model against independent references: the closed-form elliptic elastica, a tip
shooting solution (solve_ivp + brentq) and a multi-region scipy solve_bvp solution."""

from __future__ import annotations

import math

import numpy as np
import pytest

from design.rod import RodProblem, solve, solve_levels
from design.rod_reference import elastica_tip_load, shoot_design, solve_bvp_design

E_PAPER = 2 * 300.5e3 * (1 + 0.495)  # uniaxial E from the paper's G and nu


def problem_for(q: float, phi: float, nodes: int = 101, boundary: str = "cantilever") -> RodProblem:
    """The paper's beam section (50 x 4.8 x 0.9 mm, E, M = 70.7 kA/m) with the field set so q_full = q."""
    base = RodProblem(0.05, 4.8e-3, 0.9e-3, E_PAPER, 70.7e3, 1.0, phi, boundary=boundary, nodes=nodes)
    return RodProblem(
        0.05, 4.8e-3, 0.9e-3, E_PAPER, 70.7e3, q / base.q_full, phi, boundary=boundary, nodes=nodes
    )


# --- the references agree with each other (so a failure below is the rod model's) ------------------


@pytest.mark.parametrize("phi_deg", [45, 90, 135])
@pytest.mark.parametrize("q", [0.5, 5.0, 30.0])
def test_elliptic_closed_form_matches_shooting(q, phi_deg):
    phi = math.radians(phi_deg)
    e = elastica_tip_load(q, phi)
    s = shoot_design(q, phi, np.ones(1), (1e-9, phi - 1e-12))
    assert abs(e.tip_angle_rad - s.tip_angle_rad) < 1e-9
    assert abs(e.x - s.x) < 1e-9 and abs(e.y - s.y) < 1e-9


def test_elliptic_small_load_is_linear_beam_theory():
    # uniformly distributed couple q (EI/L^2) at phi = 90 deg: tip slope q/2, tip deflection q/3 (L = 1)
    q = 1e-4
    e = elastica_tip_load(q, math.pi / 2)
    assert e.tip_angle_rad == pytest.approx(q / 2, rel=1e-6)
    assert e.y == pytest.approx(q / 3, rel=1e-6)


# --- uniform cantilever == classical elastica under a tip dead load ------------------------------


@pytest.mark.parametrize("phi_deg", [45, 90, 135])
@pytest.mark.parametrize("q", [1.0, 10.0, 30.0, 100.0])
def test_uniform_cantilever_matches_elliptic_elastica(q, phi_deg):
    phi = math.radians(phi_deg)
    pb = problem_for(q, phi)
    sol = solve(pb, np.ones(10))
    e = elastica_tip_load(q, phi)
    assert sol.converged[0]
    L = pb.length_m
    assert abs(sol.tip_angle_rad[0] - e.tip_angle_rad) < 1e-3
    assert abs(sol.x_m[0, -1] - e.x * L) < 1e-3 * L
    assert abs(sol.y_m[0, -1] - e.y * L) < 1e-3 * L


def test_batch_of_uniform_levels_matches_elliptic_at_each_density():
    # one batch, seven densities -3..3 of a 3-layer beam: level k is a uniform beam of q = k/3 q_full
    phi = math.radians(90)
    pb = problem_for(60.0, phi)
    levels = np.repeat(np.arange(-3, 4)[:, None], 5, axis=1)
    sol = solve_levels(pb, levels, 3)
    assert sol.converged.all()
    for row, k in enumerate(range(-3, 4)):
        if k == 0:
            assert np.allclose(sol.theta_rad[row], 0.0) and abs(sol.y_m[row, -1]) < 1e-15
            continue
        # negative magnetization in an upward field bends down: the mirror image of phi -> -phi,
        # i.e. of the load at pi - ... handled by mirror symmetry y -> -y
        e = elastica_tip_load(abs(k) / 3 * 60.0, phi)
        sgn = 1 if k > 0 else -1
        assert abs(sol.tip_angle_rad[row] - sgn * e.tip_angle_rad) < 1e-3
        assert abs(sol.y_m[row, -1] - sgn * e.y * pb.length_m) < 1e-3 * pb.length_m


# --- second-order convergence in N ---------------------------------------------------------------


def _orders(errors: list[float]) -> np.ndarray:
    e = np.asarray(errors)
    return e[:-1] / e[1:]


def test_second_order_convergence_uniform():
    q, phi = 10.0, math.pi / 2
    e = elastica_tip_load(q, phi)
    err_a, err_y = [], []
    for n_seg in (20, 40, 80, 160):
        s = solve(problem_for(q, phi, nodes=n_seg + 1), np.ones(4))
        err_a.append(abs(s.tip_angle_rad[0] - e.tip_angle_rad))
        err_y.append(abs(s.y_m[0, -1] / 0.05 - e.y))
    assert np.all((_orders(err_a) > 3.6) & (_orders(err_a) < 4.4)), err_a
    assert np.all((_orders(err_y) > 3.6) & (_orders(err_y) < 4.4)), err_y


@pytest.mark.parametrize(
    "mag, segments, ratio",
    [
        (np.array([1.0, -0.5, 0.75, 0.25]), (20, 40, 80, 160), 4.0),  # interfaces on nodes
        # interfaces inside segments (at 1/3, 2/3); h / 4 keeps their place within a segment, so the
        # error constant is the same and the ratio is 4^2
        (np.array([1.0, -1.0, 0.5]), (40, 160, 640), 16.0),
    ],
)
@pytest.mark.slow
def test_second_order_convergence_piecewise(mag, segments, ratio):
    q, phi = 20.0, math.radians(70)
    ref = solve_bvp_design(q, phi, mag, tol=1e-10)
    assert ref.converged
    ref_tip = ref.tip_angle_rad
    ref_y = ref.y[-1]
    err_a, err_y = [], []
    for n_seg in segments:
        s = solve(problem_for(q, phi, nodes=n_seg + 1), mag)
        assert s.converged[0]
        err_a.append(abs(s.tip_angle_rad[0] - ref_tip))
        err_y.append(abs(s.y_m[0, -1] / 0.05 - ref_y))
    assert np.all(np.abs(_orders(err_a) / ratio - 1) < 0.15), err_a
    assert np.all(np.abs(_orders(err_y) / ratio - 1) < 0.15), err_y


# --- random piecewise designs against solve_bvp --------------------------------------------------


@pytest.mark.parametrize(
    "q, phi_deg, seed",
    [(116.57, 90, 1), (40.0, 135, 2), (60.0, 45, 3)],
)
@pytest.mark.slow
def test_random_piecewise_designs_match_solve_bvp(q, phi_deg, seed):
    rng = np.random.default_rng(seed)
    levels = rng.integers(-3, 4, size=(3, 10))
    phi = math.radians(phi_deg)
    pb = problem_for(q, phi)
    sol = solve_levels(pb, levels, 3)
    assert sol.converged.all()
    s_nodes = np.linspace(0.0, 1.0, pb.nodes)
    for row in range(levels.shape[0]):
        ref = solve_bvp_design(q, phi, levels[row] / 3)
        assert ref.converged
        th_ref, x_ref, y_ref = ref.at(s_nodes)
        assert np.max(np.abs(sol.theta_rad[row] - th_ref)) < 2e-3
        assert np.max(np.abs(sol.x_m[row] / pb.length_m - x_ref)) < 1e-3
        assert np.max(np.abs(sol.y_m[row] / pb.length_m - y_ref)) < 1e-3


def test_piecewise_design_matches_tip_shooting():
    # a third, fully independent path: shooting from the tip, voxel by voxel
    mag = np.array([1.0, 2 / 3, -1 / 3, 1.0, 0.0])
    q, phi = 8.0, math.radians(100)
    sol = solve(problem_for(q, phi, nodes=201), mag)
    ref = solve_bvp_design(q, phi, mag)
    sh = shoot_design(q, phi, mag, (ref.tip_angle_rad - 0.2, ref.tip_angle_rad + 0.2))
    assert abs(sh.tip_angle_rad - ref.tip_angle_rad) < 1e-7
    assert abs(sol.tip_angle_rad[0] - sh.tip_angle_rad) < 1e-4
    assert abs(sol.x_m[0, -1] / 0.05 - sh.x) < 1e-4 and abs(sol.y_m[0, -1] / 0.05 - sh.y) < 1e-4
