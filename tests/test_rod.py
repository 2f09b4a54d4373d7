"""Rod model behaviour: limits with hand-computed answers, buckling, symmetry properties, stability,
continuation, the design-file wiring and bad input. (Agreement with the references:
tests/test_rod_reference.py.)"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad
from scipy.linalg import eigh_tridiagonal
from scipy.optimize import brentq

from design.designfile import Beam, Design, Field, Material
from design.rod import (
    RodProblem,
    RodSolution,
    hessian_tridiagonal,
    solve,
    solve_levels,
    voxel_load_weights,
)
from design.rod_reference import elastica_tip_load

E_PAPER = 2 * 300.5e3 * (1 + 0.495)


def problem_for(q: float, phi: float, nodes: int = 101, boundary: str = "cantilever") -> RodProblem:
    base = RodProblem(0.05, 4.8e-3, 0.9e-3, E_PAPER, 70.7e3, 1.0, phi, boundary=boundary, nodes=nodes)
    return dataclasses.replace(base, field_T=q / base.q_full)


PAPER = RodProblem(0.05, 4.8e-3, 0.9e-3, E_PAPER, 70.7e3, 0.040, math.pi / 2)


# --- hand-computed limits -------------------------------------------------------------------------


def test_q_full_by_hand():
    # q = 12 M B L^2 / (E t^2) for the paper's quarter-circle beam
    e = 2 * 300.5e3 * 1.495
    assert PAPER.q_full == pytest.approx(12 * 70.7e3 * 0.040 * 0.05**2 / (e * 0.9e-3**2), rel=1e-12)
    assert PAPER.q_full == pytest.approx(116.57, abs=0.01)


def test_linear_small_load_uniform_couple():
    # a uniform distributed couple c = A M B: tip slope c L^2/(2EI) = q/2, deflection q L/3
    q = 1e-4
    sol = solve(problem_for(q, math.pi / 2), np.ones(7))
    assert sol.converged[0]
    assert sol.tip_angle_rad[0] == pytest.approx(q / 2, rel=1e-3)
    assert sol.y_m[0, -1] == pytest.approx(q / 3 * 0.05, rel=1e-3)


def test_linear_small_load_half_magnetised():
    # couple only on the root half: theta' = q (1/2 - s) there, 0 beyond -> theta_L = q/8, y_L = 5q/48
    q = 1e-4
    sol = solve(problem_for(q, math.pi / 2), np.array([1.0, 0.0]))
    assert sol.tip_angle_rad[0] == pytest.approx(q / 8, rel=1e-3)
    assert sol.y_m[0, -1] == pytest.approx(5 * q / 48 * 0.05, rel=1e-3)
    # the unmagnetised half stays straight: constant angle beyond s = L/2
    assert np.ptp(sol.theta_rad[0, 50:]) < 1e-12


def test_zero_field_is_straight():
    pb = dataclasses.replace(PAPER, field_T=0.0)
    sol = solve_levels(pb, np.array([[3, -3, 1, 2]]), 3)
    assert sol.converged.all() and np.all(sol.theta_rad == 0.0)
    assert np.allclose(sol.x_m[0], np.linspace(0, 0.05, pb.nodes)) and np.all(sol.y_m == 0)


# --- buckling in an antiparallel field ------------------------------------------------------------


def test_critical_load_from_smallest_hessian_eigenvalue():
    # straight beam, field against M: H(q) = K - q W; its smallest eigenvalue crosses 0 at pi^2/4
    pb0 = problem_for(1.0, math.pi)
    straight = np.zeros((1, pb0.nodes))

    def lam_min(q):
        d, e = hessian_tridiagonal(problem_for(q, math.pi), np.ones(4), straight)
        return eigh_tridiagonal(d[0], e, eigvals_only=True, select="i", select_range=(0, 0))[0]

    q_cr = brentq(lam_min, 1.0, 4.0, xtol=1e-12)
    assert q_cr == pytest.approx(math.pi**2 / 4, rel=1e-4)


def test_buckling_below_straight_above_buckled():
    q_cr = math.pi**2 / 4
    below = solve(problem_for(0.97 * q_cr, math.pi), np.ones(5))
    assert below.converged[0] and np.max(np.abs(below.theta_rad)) < 1e-9
    q = 1.1 * q_cr
    above = solve(problem_for(q, math.pi, nodes=201), np.ones(5))
    assert above.converged[0]
    e = elastica_tip_load(q, math.pi)  # sqrt(q) = K(sin(theta_L / 2))
    assert e.tip_angle_rad > 0.4
    # the straight equilibrium is unstable: the solver leaves it (counter-clockwise by convention)
    assert above.tip_angle_rad[0] == pytest.approx(e.tip_angle_rad, rel=5e-3)
    assert above.x_m[0, -1] / 0.05 == pytest.approx(e.x, abs=1e-3)
    assert above.y_m[0, -1] / 0.05 == pytest.approx(e.y, abs=1e-3)


def test_buckled_state_reached_through_continuation_is_the_same():
    q = 2.0 * math.pi**2 / 4
    a = solve(problem_for(q, math.pi), np.ones(5), steps=1)
    b = solve(problem_for(q, math.pi), np.ones(5), steps=10)
    assert a.converged[0] and b.converged[0]
    assert np.max(np.abs(a.theta_rad - b.theta_rad)) < 1e-8


# --- symmetry properties (hypothesis) --------------------------------------------------------------

levels_st = st.lists(st.integers(-3, 3), min_size=1, max_size=6)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(levels=levels_st, phi_deg=st.floats(20, 160), q=st.floats(0.5, 40))
def test_reversed_magnetization_and_mirrored_field_mirror_the_shape(levels, phi_deg, q):
    # (M, phi) -> (-M, pi - phi) maps theta -> -theta: the shape mirrors about the beam axis
    mag = np.array(levels) / 3
    phi = math.radians(phi_deg)
    a = solve(problem_for(q, phi, nodes=61), mag)
    b = solve(problem_for(q, math.pi - phi, nodes=61), -mag)
    assert a.converged[0] == b.converged[0]
    if a.converged[0]:
        assert np.allclose(b.theta_rad, -a.theta_rad, atol=1e-8)
        assert np.allclose(b.x_m, a.x_m, atol=1e-11) and np.allclose(b.y_m, -a.y_m, atol=1e-11)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(levels=levels_st, phi_deg=st.floats(20, 160), q=st.floats(0.5, 40))
def test_field_mirrored_about_the_axis_mirrors_the_shape(levels, phi_deg, q):
    mag = np.array(levels) / 3
    a = solve(problem_for(q, math.radians(phi_deg), nodes=61), mag)
    b = solve(problem_for(q, -math.radians(phi_deg), nodes=61), mag)
    if a.converged[0]:
        assert b.converged[0]
        assert np.allclose(b.theta_rad, -a.theta_rad, atol=1e-8)


@settings(max_examples=20, deadline=None, derandomize=True)
@given(
    levels=st.lists(st.lists(st.integers(-3, 3), min_size=5, max_size=5), min_size=2, max_size=6),
    seed=st.integers(0, 10),
)
def test_batch_rows_are_independent(levels, seed):
    # a design's shape must not depend on which other designs share its batch
    lv = np.array(levels)
    order = np.random.default_rng(seed).permutation(len(lv))
    pb = problem_for(80.0, math.radians(120), nodes=51)
    full = solve_levels(pb, lv, 3)
    perm = solve_levels(pb, lv[order], 3)
    one = solve_levels(pb, lv[:1], 3)
    assert np.array_equal(full.converged[order], perm.converged)
    ok = full.converged[order]
    assert np.allclose(full.theta_rad[order][ok], perm.theta_rad[ok], atol=1e-9)
    if full.converged[0]:
        assert np.allclose(full.theta_rad[0], one.theta_rad[0], atol=1e-9)


# --- stability and honesty ---------------------------------------------------------------------------


def _continuous_energy(
    theta_nodes: np.ndarray, mag: np.ndarray, q: float, phi: float, q_g: float = 0.0
) -> float:
    """U = int theta'^2/2 - q m cos(theta - phi) + q_g y ds of the piecewise-linear theta (y from the
    exact integral of sin theta), by 10-point Gauss-Legendre on every piece between nodes and voxel
    edges (independent of the solver's nodal interpolation of the load terms)."""
    s = np.linspace(0, 1, theta_nodes.size)
    slope = np.diff(theta_nodes) / np.diff(s)
    elastic = 0.5 * float(np.sum(slope**2 * np.diff(s)))
    m = mag.size
    brk = np.unique(np.concatenate([s, np.linspace(0, 1, m + 1)]))
    gx, gw = np.polynomial.legendre.leggauss(10)
    a, b = brk[:-1, None], brk[1:, None]
    x = 0.5 * (a + b) + 0.5 * (b - a) * gx
    mx = mag[np.minimum((0.5 * (a + b) * m).astype(int), m - 1)]
    thx = np.interp(x, s, theta_nodes)
    vals = -q * mx * np.cos(thx - phi)
    magnetic = float(np.sum(0.5 * (b - a) * gw * vals))
    if q_g:  # weight: q_g int y ds with y(s) = int_0^s sin(theta), integrated on the same pieces
        y_piece = np.sum(0.5 * (b - a) * gw * np.sin(thx), axis=1)
        y_left = np.concatenate([[0.0], np.cumsum(y_piece)[:-1]])
        # int over a piece of y = y_left * len + int_a^b (b - t) sin(theta(t)) dt
        inner = np.sum(0.5 * (b - a) * gw * (b - x) * np.sin(thx), axis=1)
        magnetic += q_g * float(np.sum(y_left * (b - a)[:, 0] + inner))
    return elastic + magnetic


def test_converged_shapes_are_energy_minima():
    rng = np.random.default_rng(7)
    mag = rng.integers(-3, 4, size=(3, 6)) / 3
    q, phi = 50.0, math.radians(110)
    sol = solve(problem_for(q, phi, nodes=81), mag)
    s = np.linspace(0, 1, 81)
    for row in range(3):
        assert sol.converged[row]
        u0 = _continuous_energy(sol.theta_rad[row], mag[row], q, phi)
        for k in (1, 2, 3):
            for sign in (1, -1):
                pert = sign * 0.05 * np.sin((k - 0.5) * math.pi * s)  # admissible: 0 at the root
                assert _continuous_energy(sol.theta_rad[row] + pert, mag[row], q, phi) > u0


def test_unconverged_is_flagged_not_returned_as_shape():
    sol = solve(PAPER, np.ones(10), max_iter=2, steps=1)
    assert not sol.converged[0]
    assert sol.residual[0] > 1e-10


def test_saddle_is_not_reported_converged():
    # straight beam above the Euler load with too few iterations to leave the saddle: not converged
    sol = solve(problem_for(4.0, math.pi), np.ones(3), max_iter=1, steps=1)
    assert not sol.converged[0]


def test_default_continuation_lands_where_a_fine_ramp_does():
    # random designs at the paper's quarter-circle conditions: the default (2 steps at q ~ 117)
    # against a 40-step ramp of the field
    lv = np.random.default_rng(11).integers(-3, 4, size=(80, 10))
    coarse = solve_levels(PAPER, lv, 3)
    fine = solve_levels(PAPER, lv, 3, steps=40)
    assert coarse.converged.all() and fine.converged.all()
    assert np.max(np.abs(coarse.theta_rad - fine.theta_rad)) < 1e-7
    assert coarse.residual.max() <= 1e-10


def test_iterations_and_residual_reported():
    sol = solve_levels(PAPER, np.array([[3] * 10, [0] * 10]), 3)
    assert isinstance(sol, RodSolution)
    assert sol.iterations.dtype.kind == "i" and sol.iterations[0] >= 3
    assert sol.residual.shape == (2,) and np.all(sol.residual <= 1e-10)
    assert sol.x_m.shape == sol.y_m.shape == sol.theta_rad.shape == (2, 101)
    assert sol.tip_angle_rad[0] == sol.theta_rad[0, -1]


# --- inchworm half model -------------------------------------------------------------------------


def test_inchworm_half_is_the_cantilever_translated_onto_the_ground():
    # designs whose translated cantilever shape stays above the ground line (no contact; the
    # ground contact of the others is tested in tests/test_inchworm_contact.py)
    lv = np.array([[-3, -2, -1, 0, 0], [-1, -1, -2, -2, -3]])
    pb = dataclasses.replace(PAPER, field_T=0.07)
    cant = solve_levels(pb, lv, 3)
    assert np.all(cant.y_m - cant.y_m[:, -1:] >= 0.0)
    inch = solve_levels(dataclasses.replace(pb, boundary="inchworm_half"), lv, 3)
    assert np.array_equal(cant.converged, inch.converged)
    assert np.all(inch.contact_total_N == 0.0)
    assert np.allclose(inch.theta_rad, cant.theta_rad) and np.allclose(inch.x_m, cant.x_m)
    assert np.allclose(inch.y_m[:, -1], 0.0, atol=1e-15)  # the foot on the ground line
    assert np.allclose(inch.y_m - cant.y_m, -cant.y_m[:, -1:])  # a rigid vertical translation


# --- exact load weights ----------------------------------------------------------------------------


@pytest.mark.parametrize("voxels, nodes", [(10, 101), (3, 21), (7, 12), (1, 5)])
def test_voxel_load_weights_integrate_hat_functions_exactly(voxels, nodes):
    q = voxel_load_weights(voxels, nodes)
    assert q.shape == (voxels, nodes)
    assert np.allclose(q.sum(axis=1), 1.0 / voxels)  # partition of unity
    xs = np.linspace(0, 1, nodes)
    h = xs[1] - xs[0]
    for j in range(voxels):
        for i in (0, nodes // 2, nodes - 1):
            a, b = j / voxels, (j + 1) / voxels
            kinks = [p for p in (xs[i] - h, xs[i], xs[i] + h) if a < p < b]
            ref = quad(
                lambda x, i=i: max(0.0, 1 - abs(x - xs[i]) / h), a, b, points=kinks or None, epsabs=1e-15
            )[0]
            assert q[j, i] == pytest.approx(ref, abs=1e-13)


# --- design file wiring -------------------------------------------------------------------------------


def _design(**material) -> Design:
    return Design(
        beam=Beam(length_mm=50, voxel_length_mm=5, layers=3),
        levels=(3, 3, 2, 2, 2, 1, 1, 1, 0, 0),
        field=Field(magnitude_mT=40, angle_deg=90),
        material=Material(**material),
    )


def test_from_design_uses_paper_values():
    pb = RodProblem.from_design(_design())
    assert pb.length_m == pytest.approx(0.05) and pb.width_m == pytest.approx(4.8e-3)
    assert pb.thickness_m == pytest.approx(0.9e-3)
    assert pb.youngs_modulus_Pa == pytest.approx(2 * 300.5e3 * 1.495)
    assert pb.magnetization_A_m == pytest.approx(70.7e3)
    assert pb.field_T == pytest.approx(0.04) and pb.field_angle_rad == pytest.approx(math.pi / 2)
    assert pb.q_full == pytest.approx(PAPER.q_full)
    assert pb.boundary == "cantilever" and pb.nodes == 101


def test_from_design_options():
    ps = RodProblem.from_design(_design(stiffness="plane_strain"))
    assert ps.youngs_modulus_Pa == pytest.approx(2 * 300.5e3 * 1.495 / (1 - 0.495**2))
    cal = RodProblem.from_design(
        dataclasses.replace(
            _design(m_calibration=((1.0, 40.8), (5.0, 70.7))), beam=Beam(50, 2, 3), levels=(0,) * 25
        )
    )
    assert cal.magnetization_A_m == pytest.approx((40.8 + (70.7 - 40.8) / 4) * 1e3)
    over = RodProblem.from_design(_design(), nodes=201, field_mT=20, field_angle_deg=45)
    assert over.nodes == 201 and over.field_T == pytest.approx(0.02)
    assert over.field_angle_rad == pytest.approx(math.pi / 4)
    sol = solve_levels(over, np.array(_design().levels), 3)
    assert sol.converged[0] and sol.x_m.shape == (1, 201)


def test_gravity_from_design_and_its_limits():
    pb = RodProblem.from_design(_design(gravity=True, density_kg_m3=1500.0))
    assert pb.gravity_m_s2 == pytest.approx(9.80665) and pb.density_kg_m3 == 1500.0
    # rho A g L^3 / EI by hand: 12 rho g L^3 / (E t^2)
    assert pb.q_gravity == pytest.approx(12 * 1500 * 9.80665 * 0.05**3 / (E_PAPER * 0.9e-3**2), rel=1e-12)
    with pytest.raises(ValueError, match="density_kg_m3"):
        RodProblem.from_design(_design(gravity=True))
    with pytest.raises(NotImplementedError, match="gravity"):
        solve(dataclasses.replace(pb, boundary="inchworm_half"), np.ones(10))


def test_gravity_small_weight_is_linear_beam_theory():
    # own weight w per length on a horizontal cantilever: tip slope -w L^3/(6EI), deflection -w L^4/(8EI)
    pb = dataclasses.replace(PAPER, field_T=0.0, gravity_m_s2=9.80665, density_kg_m3=1.0)
    pb = dataclasses.replace(pb, density_kg_m3=1e-4 / pb.q_gravity)
    sol = solve(pb, np.ones(4))
    assert sol.converged[0]
    assert sol.tip_angle_rad[0] == pytest.approx(-1e-4 / 6, rel=1e-3)
    assert sol.y_m[0, -1] == pytest.approx(-1e-4 / 8 * 0.05, rel=1e-3)


@pytest.mark.slow
@pytest.mark.parametrize("field_mT, angle_deg", [(0.0, 90.0), (40.0, 90.0), (20.0, 45.0)])
def test_gravity_large_deflection_matches_solve_bvp(field_mT, angle_deg):
    from design.rod_reference import solve_bvp_design

    pb = dataclasses.replace(
        PAPER,
        field_T=field_mT * 1e-3,
        field_angle_rad=math.radians(angle_deg),
        gravity_m_s2=9.80665,
        density_kg_m3=1500.0,
    )
    assert pb.q_gravity > 25  # a soft 50 mm beam droops under its own weight
    mag = np.array([1, -1, 2, 3, 0]) / 3
    sol = solve(pb, mag)
    ref = solve_bvp_design(pb.q_full, pb.field_angle_rad, mag, q_gravity=pb.q_gravity)
    assert sol.converged[0] and ref.converged
    th, x, y = ref.at(np.linspace(0, 1, pb.nodes))
    assert np.max(np.abs(sol.theta_rad[0] - th)) < 2e-3
    assert abs(sol.x_m[0, -1] / 0.05 - x[-1]) < 1e-3 and abs(sol.y_m[0, -1] / 0.05 - y[-1]) < 1e-3


# --- bad input ----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("length_m", -0.05, "length_m"),
        ("thickness_m", 0.0, "thickness_m"),
        ("youngs_modulus_Pa", float("nan"), "youngs_modulus_Pa"),
        ("field_T", -0.01, "field_T"),
        ("field_angle_rad", float("inf"), "field_angle_rad"),
        ("boundary", "pinned", "boundary"),
        ("nodes", 2, "nodes"),
        ("nodes", 10.5, "nodes"),
    ],
)
def test_bad_problem_is_one_clear_error(field, value, match):
    with pytest.raises(ValueError, match=match):
        dataclasses.replace(PAPER, **{field: value})


@pytest.mark.parametrize(
    "mag, match",
    [
        (np.array([0.5, 1.5]), r"\[-1, 1\]"),
        (np.array([0.5, np.nan]), "non-finite"),
        (np.zeros((2, 2, 2)), "shape"),
        (np.zeros((3, 0)), "shape"),
    ],
)
def test_bad_magnetization_is_rejected(mag, match):
    with pytest.raises(ValueError, match=match):
        solve(PAPER, mag)


def test_bad_levels_and_options_are_rejected():
    with pytest.raises(ValueError, match="levels"):
        solve_levels(PAPER, np.array([4, 0]), 3)
    with pytest.raises(ValueError, match="integers"):
        solve_levels(PAPER, np.array([1.5, 0]), 3)
    with pytest.raises(ValueError, match="layers"):
        solve_levels(PAPER, np.array([1, 0]), 0)
    with pytest.raises(ValueError, match="steps"):
        solve(PAPER, np.ones(3), steps=0)
    with pytest.raises(ValueError, match="max_iter"):
        solve(PAPER, np.ones(3), max_iter=0)
    with pytest.raises(ValueError, match="tol"):
        solve(PAPER, np.ones(3), tol=-1.0)
    with pytest.raises(ValueError, match="field_angle_deg"):
        RodProblem.from_design(_design(), field_angle_deg=float("nan"))


# --- the continuous equations hold on the discrete solution -------------------------------------


@pytest.mark.parametrize("seed", [0, 1])
def test_moment_balance_of_the_continuous_rod(seed):
    # EI theta'(s) = int_s^L A M B sin(phi - theta): the bending moment equals the magnetic couple
    # carried from the free end, checked at segment midpoints with Gauss quadrature of the exact
    # piecewise-constant M (independent of the solver's lumped load weights)
    mag = np.random.default_rng(seed).integers(-3, 4, size=8) / 3
    q, phi, nn = 60.0, math.radians(80), 201
    sol = solve(problem_for(q, phi, nodes=nn), mag)
    assert sol.converged[0]
    th = sol.theta_rad[0]
    s = np.linspace(0, 1, nn)
    mid = 0.5 * (s[1:] + s[:-1])
    slope = np.diff(th) / np.diff(s)  # theta' at the midpoints, O(h^2)
    brk = np.unique(np.concatenate([s, np.linspace(0, 1, mag.size + 1), mid]))
    gx, gw = np.polynomial.legendre.leggauss(6)
    a, b = brk[:-1, None], brk[1:, None]
    x = 0.5 * (a + b) + 0.5 * (b - a) * gx
    mx = mag[np.minimum((0.5 * (a + b) * mag.size).astype(int), mag.size - 1)]
    piece = np.sum(0.5 * (b - a) * gw * q * mx * np.sin(phi - np.interp(x, s, th)), axis=1)
    tail = np.concatenate([np.cumsum(piece[::-1])[::-1], [0.0]])  # int_{brk_k}^1
    couple = np.interp(mid, brk, tail)
    err = np.max(np.abs(slope - couple))
    assert err < 1e-3 * max(1.0, np.max(np.abs(slope)))  # O(h^2): about 1e-4 of the peak at N = 201


def test_empty_population_and_large_mesh():
    empty = solve(PAPER, np.zeros((0, 10)))
    assert empty.x_m.shape == (0, 101) and empty.converged.shape == (0,)
    fine = solve(dataclasses.replace(PAPER, nodes=1001), np.ones(10))
    assert fine.converged[0]
    e = elastica_tip_load(PAPER.q_full, math.pi / 2)
    assert abs(fine.tip_angle_rad[0] - e.tip_angle_rad) < 1e-5


# --- the benchmark tool runs and reports ------------------------------------------------------------


@pytest.mark.slow
def test_bench_design_json(capsys):
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
    import bench_design

    argv = ["--json", "--repeats", "1", "--bvp-designs", "1", "--no-search", "--no-speed", "--inchworm-designs", "64"]
    assert bench_design.main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["inchworm"] is not None  # the inchworm section runs (its figures live in the benchmark)
    assert out["rod"]["500"]["converged"] == 1.0 and out["rod"]["100"]["P"] == 100
    assert out["scipy_bvp"]["designs"] == 1 and out["scipy_bvp"]["max_tip_error_L"] < 2e-3
    assert out["speedup_vs_scipy_per_design"] > 1.0
    assert out["quarter_circle_search"] is None
    assert bench_design.main(["--repeats", "0"]) == 2


# --- numerical kernels against dense numpy ----------------------------------------------------------


@pytest.mark.parametrize("n_bad", [0, 1, 3, 9])
def test_stacked_tridiagonal_definiteness_matches_dense(n_bad):
    from design.rod.banded import _tri_pd

    rng = np.random.default_rng(n_bad)
    p, n = 12, 9
    off = -rng.uniform(0.5, 2.0, (p, n - 1))
    diag = rng.uniform(4.5, 6.0, (p, n))  # diagonally dominant: positive definite
    bad = rng.choice(p, n_bad, replace=False)
    diag[bad, rng.integers(0, n, n_bad)] = -3.0  # a negative pivot: indefinite
    ok = _tri_pd(diag, off)
    for i in range(p):
        dense = np.diag(diag[i]) + np.diag(off[i], 1) + np.diag(off[i], -1)
        assert ok[i] == (np.linalg.eigvalsh(dense)[0] > 0)
    assert (~ok).sum() == n_bad


# --- robustness over the whole input space ---------------------------------------------------------


@settings(max_examples=40, deadline=None, derandomize=True)
@given(
    levels=st.lists(st.lists(st.integers(-3, 3), min_size=4, max_size=4), min_size=1, max_size=5),
    q=st.floats(0.0, 600.0),
    phi=st.floats(-math.pi, math.pi),
    nodes=st.integers(5, 150),
)
def test_any_design_converges_to_a_stable_shape_or_is_flagged(levels, q, phi, nodes):
    import warnings

    pb = problem_for(q, phi, nodes=nodes)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow / invalid-value warnings anywhere
        sol = solve_levels(pb, np.array(levels), 3)
    assert sol.converged.dtype == bool and sol.iterations.min() >= 0
    for row in np.flatnonzero(sol.converged):
        assert np.all(np.isfinite(sol.theta_rad[row])) and sol.residual[row] <= 1e-10
        d, e = hessian_tridiagonal(pb, np.array(levels[row]) / 3, sol.theta_rad[row : row + 1])
        lam = eigh_tridiagonal(d[0], e, eigvals_only=True, select="i", select_range=(0, 0))[0]
        assert lam > -1e-9 * np.max(np.abs(d))  # a stable equilibrium, not a saddle
        # inextensible: each segment is an arc of length h turning by d theta, chord h sin(d/2)/(d/2)
        chord = np.hypot(np.diff(sol.x_m[row]), np.diff(sol.y_m[row]))
        dth = np.diff(sol.theta_rad[row])
        h = 0.05 / (nodes - 1)
        assert np.allclose(chord, h * np.sinc(dth / (2 * np.pi)), rtol=1e-9, atol=1e-15)


def test_branch_sensitivity_is_reported():
    from design.rod import branch_sensitive

    # at 100 mT, 30 deg this design ends on another equilibrium when the field is ramped finely
    pb = dataclasses.replace(PAPER, field_T=0.1, field_angle_rad=math.radians(30))
    lv = np.array([[-2, 0, 2, 3, 2, 3, -2, 3, 1, -1], [3] * 10])
    flags = branch_sensitive(pb, lv / 3)
    assert flags.tolist() == [True, False]
    a, b = solve_levels(pb, lv[:1], 3), solve_levels(pb, lv[:1], 3, steps=40)
    assert a.converged[0] and b.converged[0]  # both are honest stable shapes, just different ones
    assert abs(a.tip_angle_rad[0] - b.tip_angle_rad[0]) > 0.5


def test_hessian_with_gravity_matches_finite_differences_of_the_continuous_energy():
    pb = dataclasses.replace(
        PAPER,
        field_T=0.02,
        field_angle_rad=math.radians(60),
        gravity_m_s2=9.80665,
        density_kg_m3=1500.0,
        nodes=41,
    )
    mag = np.array([1.0, -0.5, 1 / 3])
    sol = solve(pb, mag)
    assert sol.converged[0]
    d, e = hessian_tridiagonal(pb, mag, sol.theta_rad)
    lam = eigh_tridiagonal(d[0], e, eigvals_only=True)[:3]
    th0 = sol.theta_rad[0]
    n = th0.size - 1
    eps = 1e-4
    hfd = np.zeros((n, n))

    def u(t):
        return _continuous_energy(t, mag, pb.q_full, pb.field_angle_rad, pb.q_gravity)

    for i in range(n):
        for j in range(max(0, i - 1), min(n, i + 2)):
            tt = []
            for si, sj in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
                t = th0.copy()
                t[i + 1] += si * eps
                t[j + 1] += sj * eps
                tt.append(u(t))
            hfd[i, j] = (tt[0] - tt[1] - tt[2] + tt[3]) / (4 * eps * eps)
    lam_fd = np.linalg.eigvalsh(0.5 * (hfd + hfd.T))[:3]
    # same operator up to the O(h^2) quadrature of the load terms
    assert np.allclose(lam, lam_fd, rtol=5e-3), (lam, lam_fd)  # measured 4e-4
    assert lam[0] > 0
