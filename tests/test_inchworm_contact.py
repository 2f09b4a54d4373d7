"""Ground contact of the inchworm half model (design/rod.py): y(s) >= 0, foot on a roller at y = 0.

Checked against things the solver does not share: a direct constrained minimisation of the same
discretised energy by scipy SLSQP (energy and heights written out again here, the heights by Gauss
quadrature of sin(theta) on each segment), closed forms for a uniformly magnetised beam, the
uncontacted (translated cantilever) solution where the beam does not reach the ground, and the
CLI / EA end to end.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from design.designfile import Beam, Field, Material, load_design
from design.plots import PNG_SIGNATURE
from design.rod import CONTACT_TOL, RodProblem, solve, solve_levels, voxel_load_weights
from fab.cli import main

# the paper's inchworm case: 25 mm beam, 5 voxels x 3 layers (0.3 mm), 70 mT up
BEAM = Beam(length_mm=25.0, voxel_length_mm=5.0, layers=3, width_mm=4.8, layer_height_mm=0.3)
MAT = Material(shear_modulus_kPa=300.5, poisson=0.495, magnetization_kA_m=70.7)


def problem(nodes: int = 101, field_mT: float = 70.0, angle_deg: float = 90.0, boundary="inchworm_half"):
    """The paper's inchworm case on the roller (support "roller", RodProblem's default)."""
    return RodProblem(
        length_m=BEAM.length_mm * 1e-3,
        width_m=BEAM.width_mm * 1e-3,
        thickness_m=BEAM.thickness_mm * 1e-3,
        youngs_modulus_Pa=MAT.youngs_modulus_Pa(),
        magnetization_A_m=MAT.magnetization_A_m(BEAM.voxel_length_mm),
        field_T=field_mT * 1e-3,
        field_angle_rad=math.radians(angle_deg),
        boundary=boundary,
        nodes=nodes,
    )


def free_shape(pb: RodProblem, levels: np.ndarray):
    """The uncontacted solution: the cantilever's, translated so the foot is on y = 0."""
    sol = solve_levels(dataclasses.replace(pb, boundary="cantilever"), levels, 3)
    return sol, sol.y_m - sol.y_m[:, -1:]


# --- an independent discretisation of the same problem, for SLSQP ----------------------------------

_GX, _GW = np.polynomial.legendre.leggauss(12)
_GT, _GW = 0.5 * (_GX + 1.0), 0.5 * _GW  # Gauss-Legendre on [0, 1]


def _energy(th: np.ndarray, w: np.ndarray, q: float, phi: float, h: float) -> tuple[float, np.ndarray]:
    """U = sum (dtheta)^2 / (2h) - q sum_i W_i cos(theta_i - phi) over the free nodes, and its gradient."""
    t = np.concatenate([[0.0], th])
    d = np.diff(t)
    e = 0.5 * np.dot(d, d) / h - q * np.dot(w, np.cos(th - phi))
    g = np.zeros_like(th)
    g += d / h
    g[:-1] -= d[1:] / h
    g += q * w * np.sin(th - phi)
    return float(e), g


def _heights(th: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """y_i = -int_{s_i}^L sin(theta) for nodes 0..N-2 (theta linear per segment; Gauss quadrature),
    and the Jacobian d y_i / d theta_j over the free nodes."""
    t = np.concatenate([[0.0], th])
    a, b = t[:-1, None], t[1:, None]
    ang = a + (b - a) * _GT[None, :]
    rise = h * (np.sin(ang) @ _GW)
    da = h * (np.cos(ang) * (1.0 - _GT)) @ _GW
    db = h * (np.cos(ang) * _GT) @ _GW
    n = th.size
    y = -np.cumsum(rise[::-1])[::-1]
    jac = np.zeros((n, n + 1))  # over theta_0..theta_n, then drop theta_0 (clamped)
    upper = np.triu(np.ones((n, n)))  # y_i sums the segments k >= i
    jac[:, :-1] -= upper * da[None, :]
    jac[:, 1:] -= upper * db[None, :]
    return y, jac[:, 1:]


def slsqp_contact(pb: RodProblem, levels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """min U s.t. y_i >= 0 by scipy SLSQP from the flat beam (theta = 0, feasible); returns theta (N,)
    and the multipliers of the N-1 constraints (dimensionless forces).
    (From the penetrating free shape SLSQP loses itself on some designs, e.g. the uniform beam.)"""
    nn = pb.nodes
    h = 1.0 / (nn - 1)
    w = (np.asarray(levels, float)[None, :] / 3.0 @ voxel_load_weights(len(levels), nn))[0, 1:]
    q, phi = pb.q_full, pb.field_angle_rad
    res = minimize(
        lambda x: _energy(x, w, q, phi, h),
        np.zeros(nn - 1),
        jac=True,
        method="SLSQP",
        constraints=[
            {"type": "ineq", "fun": lambda x: _heights(x, h)[0], "jac": lambda x: _heights(x, h)[1]}
        ],
        options={"ftol": 1e-15, "maxiter": 1000},
    )
    # status 8 ("positive directional derivative in line search") is SLSQP stalling at round-off
    assert res.status in (0, 8), res.message
    assert _heights(res.x, h)[0].min() >= -1e-10  # feasible
    return np.concatenate([[0.0], res.x]), np.asarray(res.multipliers)


def energy_of(pb: RodProblem, levels, theta: np.ndarray) -> float:
    nn = pb.nodes
    w = (np.asarray(levels, float)[None, :] / 3.0 @ voxel_load_weights(len(levels), nn))[0, 1:]
    return _energy(theta[1:], w, pb.q_full, pb.field_angle_rad, 1.0 / (nn - 1))[0]


def positions(theta: np.ndarray, length_m: float) -> np.ndarray:
    """Nodes (N, 2) from theta by the same Gauss quadrature, the foot at y = 0, the mid-plane at x = 0."""
    nn = theta.size
    h = length_m / (nn - 1)
    a, b = theta[:-1, None], theta[1:, None]
    ang = a + (b - a) * _GT[None, :]
    dx, dy = h * (np.cos(ang) @ _GW), h * (np.sin(ang) @ _GW)
    p = np.zeros((nn, 2))
    p[1:, 0], p[1:, 1] = np.cumsum(dx), np.cumsum(dy)
    p[:, 1] -= p[-1, 1]
    return p


# designs that dip below the ground without contact (checked in the test): the paper's design, random
# ones with 1 to 4 loaded nodes (a dip 2-21 mm deep), the uniform beam, which lies flat, and at N = 101
# two whose contact is a short flat stretch (nodal forces alternate in sign until the set is right)
PENETRATING = [
    (41, 70.0, [-3, 0, -1, 1, 0]),
    (41, 70.0, [-3, -1, 0, 2, 1]),
    (41, 70.0, [-2, 2, -2, 1, 3]),
    (41, 70.0, [3, -3, -3, 3, 3]),
    (41, 70.0, [1, 2, -1, 1, 3]),
    (41, 70.0, [3, 3, 3, 3, 3]),
    (101, 300.0, [0, -1, 3, -3, 1]),
    (101, 20.0, [-1, -3, 0, -1, 3]),
]


@pytest.mark.slow
@pytest.mark.parametrize("nodes, field_mT, levels", PENETRATING)
def test_contact_solution_matches_a_direct_slsqp_minimisation(nodes, field_mT, levels):
    pb = problem(nodes=nodes, field_mT=field_mT)
    lv = np.array([levels])
    free, y_free = free_shape(pb, lv)
    assert free.converged[0] and y_free.min() < -1e-4 * pb.length_m  # it would penetrate
    sol = solve_levels(pb, lv, 3)
    assert sol.converged[0]
    ref, mult = slsqp_contact(pb, levels)
    p_ref = positions(ref, pb.length_m)
    p_sol = np.column_stack([sol.x_m[0], sol.y_m[0]])
    assert np.max(np.abs(p_sol - p_ref)) < 1e-7 * pb.length_m  # measured: <= 3e-9 L
    assert np.max(np.abs(p_sol - positions(sol.theta_rad[0], pb.length_m))) < 1e-14  # same heights
    assert energy_of(pb, levels, sol.theta_rad[0]) <= energy_of(pb, levels, ref) + 1e-10
    assert sol.y_m[0].min() >= -CONTACT_TOL * pb.length_m
    # the ground forces are SLSQP's Lagrange multipliers (times EI/L^2); measured: within 6e-9 N
    f_ref = mult * pb.bending_stiffness_N_m2 / pb.length_m**2
    f = sol.contact_force_N[0]
    assert np.all(f >= 0) and f[-1] == 0.0  # the foot's reaction is the roller's, not the ground's
    assert np.max(np.abs(f[:-1] - f_ref)) < 1e-7 * max(1.0, sol.contact_total_N[0] / 1e-2)
    assert sol.contact_total_N[0] == pytest.approx(f_ref.sum(), rel=1e-6)


def test_paper_design_lies_on_the_ground_between_arch_and_foot():
    # the roller model's exhaustive optimum (examples/inchworm before the ground support, 0.67 %)
    pb = problem()
    lv = np.array([[-2, -1, -1, 3, 3]])
    free, y_free = free_shape(pb, lv)
    sol = solve_levels(pb, lv, 3)
    assert y_free.min() < -0.4e-3  # the uncontacted shape dipped by ~0.42 mm
    assert sol.converged[0] and sol.y_m.min() >= -CONTACT_TOL * pb.length_m
    assert sol.contact_total_N[0] > 0
    # forces act only on nodes on the ground, and the arch (the mid-plane) stays up
    f = sol.contact_force_N[0]
    assert np.all(sol.ground_nodes[0][f > 0])
    assert sol.y_m[0, 0] > 5e-3


@pytest.mark.parametrize("angle_deg", [90.0, 60.0, 30.0])
def test_uniform_beam_lies_flat_and_the_ground_carries_AMB_sin_phi_at_the_mid_plane(angle_deg):
    # a uniformly magnetised beam: U_mag = -q int cos(theta - phi) = -q cos(phi) x_L + q sin(phi) y_0
    # (y(L) = 0), so with y_0 >= 0 and x_L <= L the flat beam on the ground is the minimum for
    # cos(phi) >= 0; moment balance then puts the whole ground force, A M B sin(phi), on the
    # mid-plane node (the roller pulls the foot down by as much) and none elsewhere
    pb = problem(angle_deg=angle_deg)
    sol = solve(pb, np.ones((1, 5)))
    assert sol.converged[0]
    assert np.max(np.abs(sol.theta_rad)) < 1e-9 and np.max(np.abs(sol.y_m)) < 1e-12
    amb = pb.area_m2 * pb.magnetization_A_m * pb.field_T * math.sin(pb.field_angle_rad)
    assert sol.contact_total_N[0] == pytest.approx(amb, rel=1e-9)
    assert sol.contact_force_N[0, 0] == pytest.approx(amb, rel=1e-9)
    assert np.all(sol.contact_force_N[0, 1:] < 1e-12 * amb)  # the force vanishes off the mid-plane
    assert sol.contact_length_m[0] == pytest.approx(pb.length_m)
    assert sol.ground_nodes[0].all()


@pytest.mark.parametrize("levels", [[-3, 0, -1, 1, 0], [-2, -1, -1, 3, 3], [-3, -1, 0, 2, 1]])
def test_contact_shape_converges_with_the_mesh(levels):
    # the contact points can only sit at nodes, so the order in h drops to about one (the free
    # cantilever is second order); measured against N = 801: <= 1.1e-3 L at N = 51, 8.6e-4 L at 101
    u = np.linspace(0.0, 1.0, 51)

    def shape(n):
        sol = solve_levels(problem(nodes=n), np.array([levels]), 3)
        assert sol.converged[0]
        s = np.linspace(0.0, 1.0, n)
        return np.interp(u, s, sol.x_m[0]), np.interp(u, s, sol.y_m[0]), sol.contact_total_N[0]

    xf, yf, ff = shape(801)
    for n, bound, rel in ((51, 2e-3, 0.06), (201, 5e-4, 0.01)):  # force: measured 3.8 % and 0.4 %
        x, y, f = shape(n)
        assert max(np.abs(x - xf).max(), np.abs(y - yf).max()) < bound * 0.025
        assert f == pytest.approx(ff, rel=rel)


def test_uniform_beam_bending_away_from_the_ground_is_unchanged():
    # level -3 everywhere in an upward field: theta < 0, the foot is the lowest point, no contact
    pb = problem()
    lv = np.full((1, 5), -3)
    free, y_free = free_shape(pb, lv)
    assert y_free[0, :-1].min() > 0
    sol = solve_levels(pb, lv, 3)
    assert np.array_equal(sol.theta_rad, free.theta_rad) and np.array_equal(sol.y_m, y_free)
    assert sol.contact_total_N[0] == 0.0 and sol.contact_length_m[0] == 0.0
    assert np.flatnonzero(sol.ground_nodes[0]).tolist() == [pb.nodes - 1]  # only the foot


def test_empty_inchworm_population_has_empty_contact_fields():
    sol = solve(problem(), np.zeros((0, 5)))
    assert sol.contact_force_N.shape == (0, 101) and sol.contact_total_N.shape == (0,)


def test_cantilever_solutions_carry_no_contact_fields():
    sol = solve_levels(problem(boundary="cantilever"), np.array([[1, 2, 3, 0, -1]]), 3)
    assert sol.contact_force_N is None and sol.ground_nodes is None and sol.contact_total_N is None


@settings(max_examples=12, deadline=None, derandomize=True)
@given(
    levels=st.lists(st.lists(st.integers(-3, 3), min_size=5, max_size=5), min_size=1, max_size=8),
    field_mT=st.floats(10.0, 150.0),
)
@pytest.mark.slow
def test_property_never_below_ground_and_untouched_designs_unchanged(levels, field_mT):
    pb = problem(nodes=61, field_mT=field_mT)
    lv = np.array(levels)
    free, y_free = free_shape(pb, lv)
    sol = solve_levels(pb, lv, 3)
    c = sol.converged
    L = pb.length_m
    assert np.all(sol.y_m[c] >= -CONTACT_TOL * L)
    assert np.all(sol.contact_force_N[c] >= 0.0)
    # forces only where the beam is on the ground (complementarity)
    assert not np.any((sol.contact_force_N[c] > 0) & ~sol.ground_nodes[c])
    untouched = free.converged & (y_free.min(axis=1) >= -CONTACT_TOL * L)
    assert np.array_equal(sol.theta_rad[untouched], free.theta_rad[untouched])
    assert np.array_equal(sol.y_m[untouched], y_free[untouched])
    assert np.all(sol.contact_total_N[untouched] == 0.0)
    assert np.array_equal(sol.converged[untouched], free.converged[untouched])
    # contact only raises the beam where the free shape dipped: the energy cannot fall below it
    for i in np.flatnonzero(c & ~untouched):
        assert energy_of(pb, lv[i], sol.theta_rad[i]) >= energy_of(pb, lv[i], free.theta_rad[i]) - 1e-12


# --- CLI and EA ----------------------------------------------------------------------------------


@pytest.mark.slow
def test_evaluate_json_and_plot_show_the_contact(tmp_path, capsys):
    png = tmp_path / "shape.png"
    from design.designfile import Design, save_design

    d = Design(
        beam=BEAM, levels=(-2, -1, -1, 3, 3), field=Field(70.0), material=MAT, boundary="inchworm_half",
        support="roller",
    )  # fmt: skip
    f = tmp_path / "iw.yaml"
    save_design(d, f)
    code = main(["evaluate", str(f), "--json", "--plot", str(png)])
    out, err = capsys.readouterr()
    assert code == 0, err
    data = json.loads(out)
    c = data["contact"]
    assert c["total_force_N"] > 0 and c["length_mm"] >= 0
    assert c["nodes"] and max(c["nodes"]) == len(data["nodes_mm"]) - 1
    assert min(y for _x, y in data["nodes_mm"]) >= -CONTACT_TOL * 25.0
    assert png.read_bytes().startswith(PNG_SIGNATURE)


def test_examples_inchworm_design_reproduces_its_stored_fitness(capsys):
    # examples/inchworm/design.yaml was made by `voxfab run inchworm_half` (examples/make.sh) with
    # the ground support: re-evaluating its levels gives the fitness it stores
    d = load_design("examples/inchworm/design.yaml")
    code = main(["evaluate", "examples/inchworm/design.yaml", "--json"])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert json.loads(out)["fitness"] == pytest.approx(d.fitness, rel=1e-9)


def test_evaluate_cantilever_has_no_contact_block(tmp_path, capsys):
    from design.designfile import Design, save_design

    d = Design(
        beam=BEAM, levels=(1, 2, 3, 0, -1), field=Field(magnitude_mT=40.0, angle_deg=90.0), material=MAT
    )
    f = tmp_path / "c.yaml"
    save_design(d, f)
    code = main(["evaluate", str(f), "--json", "--nodes", "41"])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "contact" not in json.loads(out)


@pytest.mark.slow
def test_design_inchworm_runs_the_ea_with_contact(tmp_path, capsys):
    out = tmp_path / "iw.yaml"
    code = main(
        ["design", "inchworm_half", "--method", "ea", "--generations", "3", "--population", "16",
         "--nodes", "41", "--support", "roller", "-o", str(out), "--json"]
    )  # fmt: skip
    stdout, err = capsys.readouterr()
    assert code == 0, err
    res = json.loads(stdout)
    assert res["boundary"] == "inchworm_half" and res["converged"] and res["fitness"] < 0.2
    assert res["contact"]["total_force_N"] >= 0 and res["contact"]["nodes"][-1] == 40  # the foot
    d = load_design(out)
    sol = solve_levels(RodProblem.from_design(d, nodes=41), np.array([d.levels]), 3)
    assert sol.converged[0] and sol.y_m.min() >= -CONTACT_TOL * 0.025
