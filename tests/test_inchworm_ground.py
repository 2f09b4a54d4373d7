"""The inchworm half model on the ground (design/rod.py, support "ground"): the body's weight, one-sided
contact at every node including the foot, the mid-plane height free.

Checked against things the solver does not share: scipy SLSQP on the same discrete energy (written
out again here, heights by Gauss quadrature, the foot height an unknown), the free (cantilever)
solution for zero weight, closed forms (a straight unmagnetised beam lies flat carrying rho A g per
length; a uniformly magnetised one in an upward field rests on its mid-plane node and has the shape of
a cantilever under its weight, from scipy solve_bvp), and the search and CLI end to end.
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

from design.designfile import (
    DEFAULT_INK_DENSITY_KG_M3,
    Beam,
    Design,
    Field,
    Material,
    load_design,
    save_design,
)
from design.rod import CONTACT_TOL, RodProblem, solve, solve_levels, voxel_load_weights
from design.rod_reference import solve_bvp_design
from design.search import run_search
from fab.cli import main

BEAM = Beam(length_mm=25.0, voxel_length_mm=5.0, layers=3, width_mm=4.8, layer_height_mm=0.3)
MAT = Material(shear_modulus_kPa=300.5, poisson=0.495, magnetization_kA_m=70.7)
G0 = 9.80665


def problem(nodes=101, field_mT=70.0, angle_deg=90.0, density=DEFAULT_INK_DENSITY_KG_M3, gravity=G0):
    return RodProblem(
        length_m=BEAM.length_mm * 1e-3,
        width_m=BEAM.width_mm * 1e-3,
        thickness_m=BEAM.thickness_mm * 1e-3,
        youngs_modulus_Pa=MAT.youngs_modulus_Pa(),
        magnetization_A_m=MAT.magnetization_A_m(BEAM.voxel_length_mm),
        field_T=field_mT * 1e-3,
        field_angle_rad=math.radians(angle_deg),
        boundary="inchworm_half",
        nodes=nodes,
        support="ground",
        gravity_m_s2=gravity,
        density_kg_m3=density,
    )


def weight_N(pb: RodProblem) -> float:
    return pb.density_kg_m3 * pb.area_m2 * pb.gravity_m_s2 * pb.length_m


# --- an independent discretisation for SLSQP: unknowns theta_1..theta_n and the foot height ------

_GX, _GW = np.polynomial.legendre.leggauss(12)
_GT, _GW = 0.5 * (_GX + 1.0), 0.5 * _GW


def _rises(th: np.ndarray, h: float):
    """Rise of each segment (theta linear on it; Gauss quadrature) and its derivatives in its ends."""
    t = np.concatenate([[0.0], th])
    a, b = t[:-1, None], t[1:, None]
    ang = a + (b - a) * _GT[None, :]
    return h * (np.sin(ang) @ _GW), h * (np.cos(ang) * (1.0 - _GT)) @ _GW, h * (np.cos(ang) * _GT) @ _GW


def _heights(x: np.ndarray, h: float):
    """Y_i = y_foot - sum_{k >= i} rise_k (i = 0..N-1) and the Jacobian over (theta_1..theta_n, y_foot)."""
    th, yf = x[:-1], x[-1]
    rise, da, db = _rises(th, h)
    n = th.size
    y = np.append(yf - np.cumsum(rise[::-1])[::-1], yf)
    jac = np.zeros((n + 1, n + 2))
    upper = np.triu(np.ones((n, n)))
    jac[:n, :n] -= upper * da[None, :]
    jac[:n, 1 : n + 1] -= upper * db[None, :]
    jac = np.delete(jac, 0, axis=1)  # theta_0 = 0 is the mid-plane's
    jac[:, -1] = 1.0
    return y, jac


def _energy(x, w, q, phi, qg, h):
    th = x[:-1]
    t = np.concatenate([[0.0], th])
    d = np.diff(t)
    tau = np.full(th.size + 1, h)
    tau[[0, -1]] *= 0.5
    y, jac = _heights(x, h)
    e = 0.5 * d @ d / h - q * w @ np.cos(th - phi) + qg * tau @ y
    g = np.zeros_like(x)
    g[:-1] += d / h
    g[:-2] -= d[1:] / h
    g[:-1] += q * w * np.sin(th - phi)
    g += qg * tau @ jac
    return float(e), g


def slsqp_ground(pb: RodProblem, levels):
    nn = pb.nodes
    h = 1.0 / (nn - 1)
    w = (np.asarray(levels, float)[None, :] / 3.0 @ voxel_load_weights(len(levels), nn))[0, 1:]
    q, phi, qg = pb.q_full, pb.field_angle_rad, pb.q_gravity
    res = minimize(
        lambda x: _energy(x, w, q, phi, qg, h),
        np.zeros(nn),
        jac=True,
        method="SLSQP",
        constraints=[
            {"type": "ineq", "fun": lambda x: _heights(x, h)[0], "jac": lambda x: _heights(x, h)[1]}
        ],
        options={"ftol": 1e-15, "maxiter": 2000},
    )
    assert res.status in (0, 8), res.message
    y, _j = _heights(res.x, h)
    assert y.min() >= -1e-10
    return res.x, y, np.asarray(res.multipliers), float(res.fun), w


def ground_energy(pb: RodProblem, levels, sol, i: int = 0) -> float:
    nn = pb.nodes
    w = (np.asarray(levels, float)[None, :] / 3.0 @ voxel_load_weights(len(levels), nn))[0, 1:]
    x = np.append(sol.theta_rad[i, 1:], sol.y_m[i, -1] / pb.length_m)
    return _energy(x, w, pb.q_full, pb.field_angle_rad, pb.q_gravity, 1.0 / (nn - 1))[0]


CASES = [
    (41, 70.0, [-2, -1, -1, 3, 3]),  # the roller's old optimum: on the ground it tips onto one node
    (41, 70.0, [-3, 0, -1, 1, 0]),
    (41, 30.0, [-1, -3, 0, -1, 3]),
    (41, 40.0, [-2, -3, -3, -3, -2]),  # rests on its foot alone
    (41, 150.0, [1, 2, -1, 1, 3]),
    (61, 20.0, [0, 0, 0, 0, 0]),  # flat
]


@pytest.mark.slow
@pytest.mark.parametrize("nodes, field_mT, levels", CASES)
def test_ground_solution_matches_slsqp_nodes_forces_energy(nodes, field_mT, levels):
    pb = problem(nodes=nodes, field_mT=field_mT)
    sol = solve_levels(pb, np.array([levels]), 3)
    assert sol.converged[0]
    x, y_ref, mult, e_ref, _w = slsqp_ground(pb, levels)
    L = pb.length_m
    assert np.max(np.abs(sol.y_m[0] / L - y_ref)) < 1e-7
    assert np.max(np.abs(sol.theta_rad[0, 1:] - x[:-1])) < 1e-6
    assert ground_energy(pb, levels, sol) <= e_ref + 1e-10
    f = sol.contact_force_N[0]
    f_ref = mult * pb.bending_stiffness_N_m2 / L**2
    W = weight_N(pb)
    assert np.all(f >= 0) and sol.contact_total_N[0] == pytest.approx(W, rel=1e-9)
    assert f_ref.sum() == pytest.approx(W, rel=1e-6)
    assert np.max(np.abs(f - f_ref)) < 1e-6 * W
    assert sol.y_m[0].min() >= -CONTACT_TOL * L
    assert not np.any((f > 0) & ~sol.ground_nodes[0])


@pytest.mark.parametrize("levels", [[-2, -1, -1, 3, 3], [3, 3, 3, 3, 3], [-3, 0, -1, 1, 0], [0, 0, 0, 0, 0]])
def test_zero_gravity_gives_the_free_shape_resting_on_its_lowest_point(levels):
    pb = problem(gravity=0.0)
    lv = np.array([levels])
    sol = solve_levels(pb, lv, 3)
    free = solve_levels(dataclasses.replace(pb, boundary="cantilever"), lv, 3)
    assert sol.converged[0] and free.converged[0]
    assert np.array_equal(sol.theta_rad, free.theta_rad) and np.array_equal(sol.x_m, free.x_m)
    assert np.allclose(sol.y_m, free.y_m - free.y_m.min(axis=1, keepdims=True), rtol=0, atol=1e-15)
    assert np.all(sol.contact_force_N == 0.0) and sol.contact_total_N[0] == 0.0
    assert sol.ground_nodes[0, np.argmin(free.y_m[0])]


def test_unmagnetised_beam_lies_flat_carrying_rho_A_g_per_length():
    pb = problem(nodes=81, field_mT=40.0)
    sol = solve(pb, np.zeros((1, 5)))
    assert sol.converged[0] and sol.ground_nodes[0].all()
    assert np.max(np.abs(sol.theta_rad)) < 1e-12 and np.max(np.abs(sol.y_m)) < 1e-15
    h = pb.length_m / (pb.nodes - 1)
    per_length = pb.density_kg_m3 * pb.area_m2 * pb.gravity_m_s2
    f = sol.contact_force_N[0]
    assert f[1:-1] == pytest.approx(np.full(pb.nodes - 2, per_length * h), rel=1e-9)  # uniform
    assert f[[0, -1]] == pytest.approx([per_length * h / 2] * 2, rel=1e-9)  # half a segment each end
    assert sol.contact_total_N[0] == pytest.approx(weight_N(pb), rel=1e-12)
    assert sol.contact_length_m[0] == pytest.approx(pb.length_m)


@pytest.mark.parametrize("field_mT", [40.0, 70.0])
def test_uniform_beam_in_an_upward_field_rests_on_its_mid_plane_as_a_hanging_cantilever(field_mT):
    # m = 1 everywhere: the body couple is a tip force A M B up at the foot and as much down at the
    # mid-plane (no net force), so with the foot lifted the only contact is the mid-plane node, which
    # carries the whole weight, and the half body is a cantilever from it under the tip force and its
    # weight: scipy solve_bvp's cantilever with q_gravity (second order: ~1e-4 L at N = 101)
    pb = problem(nodes=101, field_mT=field_mT)
    sol = solve(pb, np.ones((1, 5)))
    assert sol.converged[0]
    f = sol.contact_force_N[0]
    assert f[0] == pytest.approx(weight_N(pb), rel=1e-9) and np.all(f[1:] == 0.0)
    assert sol.y_m[0, 0] == 0.0 and sol.y_m[0, 1:].min() > 0  # only the mid-plane on the ground
    ref = solve_bvp_design(pb.q_full, pb.field_angle_rad, np.ones(5), q_gravity=pb.q_gravity)
    assert ref.converged
    _th, xr, yr = ref.at(np.linspace(0.0, 1.0, pb.nodes))
    L = pb.length_m
    assert np.max(np.hypot(sol.x_m[0] / L - xr, sol.y_m[0] / L - yr)) < 5e-4


def test_heavier_ink_loads_the_ground_more_and_random_designs_balance():
    rng = np.random.default_rng(3)
    lv = rng.integers(-3, 4, size=(64, 5))
    for density in (1200.0, 2400.0):
        pb = problem(nodes=61, density=density)
        sol = solve_levels(pb, lv, 3)
        c = sol.converged
        assert c.mean() > 0.95
        assert np.allclose(sol.contact_total_N[c], weight_N(pb), rtol=1e-9, atol=0)
        assert np.all(sol.contact_force_N[c] >= 0) and np.all(sol.y_m[c] >= -CONTACT_TOL * pb.length_m)
        assert not np.any((sol.contact_force_N[c] > 0) & ~sol.ground_nodes[c])


def test_from_design_default_support_is_ground_with_the_default_density():
    d = Design(beam=BEAM, levels=(0,) * 5, field=Field(70.0), material=MAT, boundary="inchworm_half")
    pb = RodProblem.from_design(d)
    assert pb.support == "ground" and pb.density_kg_m3 == DEFAULT_INK_DENSITY_KG_M3 and pb.gravity_m_s2 == G0
    d2 = dataclasses.replace(d, material=dataclasses.replace(MAT, density_kg_m3=1500.0))
    assert RodProblem.from_design(d2).density_kg_m3 == 1500.0
    pr = RodProblem.from_design(d, support="roller")
    assert pr.support == "roller" and pr.q_gravity == 0.0
    with pytest.raises(ValueError, match="support"):
        RodProblem.from_design(d, support="glue")
    with pytest.raises(ValueError, match="inchworm_half only"):
        Design(beam=BEAM, levels=(0,) * 5, field=Field(70.0), support="ground")


def test_search_on_the_ground_runs_and_its_best_is_a_ground_equilibrium():
    res = run_search(
        "inchworm_half", BEAM, MAT, Field(70.0), "inchworm_half", method="ea", generations=2, population=12,
        nodes=41, seed=1,
    )  # fmt: skip
    assert res.converged and res.fitness < 0.3
    d = Design(beam=BEAM, levels=res.levels, field=Field(70.0), material=MAT, boundary="inchworm_half")
    sol = solve_levels(RodProblem.from_design(d, nodes=41), np.array([res.levels]), 3)
    assert sol.converged[0]
    assert sol.contact_total_N[0] == pytest.approx(weight_N(RodProblem.from_design(d, nodes=41)), rel=1e-9)


def test_cli_support_option_and_bad_values(tmp_path, capsys):
    d = Design(
        beam=BEAM, levels=(-2, -1, -1, 3, 3), field=Field(70.0), material=MAT, boundary="inchworm_half"
    )
    f = tmp_path / "iw.yaml"
    save_design(d, f)
    assert main(["evaluate", str(f), "--json", "--nodes", "41"]) == 0
    g = json.loads(capsys.readouterr().out)
    assert g["support"] == "ground" and g["contact"]["total_force_N"] == pytest.approx(
        g["contact"]["weight_N"]
    )
    assert main(["evaluate", str(f), "--json", "--nodes", "41", "--support", "roller"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["support"] == "roller" and r["contact"]["roller_force_N"] == -r["contact"]["total_force_N"]
    assert r["nodes_mm"] != g["nodes_mm"]
    for args, needle in (
        (["evaluate", str(f), "--support", "glue"], "--support"),
        (["design", "inchworm_half", "--support", "floor", "-o", str(tmp_path / "x.yaml")], "--support"),
        (
            ["design", "quarter_circle", "--support", "ground", "-o", str(tmp_path / "y.yaml")],
            "only the inchworm half model",
        ),
    ):
        assert main(args) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("voxfab: error: ") and needle in err[0]
    assert not (tmp_path / "x.yaml").exists() and not (tmp_path / "y.yaml").exists()
    bad = tmp_path / "bad.yaml"
    bad.write_text(f.read_text().replace("support: null", "support: glue"))
    assert main(["evaluate", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "support" in err[0]


def test_examples_inchworm_is_designed_on_the_ground():
    d = load_design("examples/inchworm/design.yaml")
    assert d.support == "ground"
    sol = solve_levels(RodProblem.from_design(d), np.array([d.levels]), 3)
    assert sol.converged[0] and sol.contact_total_N[0] > 0


@pytest.mark.parametrize("levels", [[-2, -1, -1, 1, 0], [-3, 0, -1, 1, 0]])
def test_ground_shape_converges_with_the_mesh(levels):
    # a single contact point sits at a node, so the error falls irregularly, about first order
    # (measured against N = 801: <= 2e-3 L at N = 51 and 101, 2.2e-4 L at 201)
    u = np.linspace(0.0, 1.0, 51)

    def shape(n):
        sol = solve_levels(problem(nodes=n), np.array([levels]), 3)
        assert sol.converged[0]
        s = np.linspace(0.0, 1.0, n)
        return np.interp(u, s, sol.x_m[0]), np.interp(u, s, sol.y_m[0])

    xf, yf = shape(801)
    L = BEAM.length_mm * 1e-3
    for n, bound in ((51, 3e-3), (101, 3e-3), (201, 5e-4)):
        x, y = shape(n)
        assert max(np.abs(x - xf).max(), np.abs(y - yf).max()) < bound * L


@settings(max_examples=10, deadline=None, derandomize=True)
@given(
    levels=st.lists(st.lists(st.integers(-3, 3), min_size=5, max_size=5), min_size=1, max_size=8),
    field_mT=st.floats(10.0, 200.0),
    density=st.floats(500.0, 4000.0),
)
def test_property_ground_equilibria_balance_the_weight(levels, field_mT, density):
    pb = problem(nodes=61, field_mT=field_mT, density=density)
    sol = solve_levels(pb, np.array(levels), 3)
    c = sol.converged
    L, W = pb.length_m, weight_N(pb)
    assert np.all(sol.y_m[c] >= -CONTACT_TOL * L) and np.all(sol.y_m[c].min(axis=1) == 0.0)
    assert np.all(sol.contact_force_N[c] >= 0.0)
    assert np.allclose(sol.contact_total_N[c], W, rtol=1e-9, atol=0.0)
    assert not np.any((sol.contact_force_N[c] > 0) & ~sol.ground_nodes[c])  # complementarity
    # the mid-plane stays at x = 0 (symmetry)
    assert np.all(sol.x_m[:, 0] == 0.0)
    assert c.sum() >= len(levels) - 1  # measured ~99.9 % converge over random designs
