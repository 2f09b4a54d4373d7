"""Independent reference solutions of the hard-magnetic elastica, for tests and benchmarks only.

Nothing here shares code with design/rod/: different formulation (first-order ODE boundary value
problem or closed form instead of discrete energy minimisation), different library routines.

- ``solve_bvp_design``: scipy.integrate.solve_bvp on one design, each voxel its own sub-interval
  (so the right-hand side is smooth on every piece and M jumps exactly at the interfaces), with
  natural-parameter continuation in the load q from the straight beam.
- ``elastica_tip_load``: the classical elastica of a cantilever under a tip dead load F in direction
  phi, in closed form through incomplete elliptic integrals (a uniformly magnetised cantilever is
  exactly that, with F = A M B, q = F L^2 / EI).
- ``shoot_design``: shooting from the free tip (scipy solve_ivp, piecewise over the voxels) with
  brentq on the tip angle so that theta(0) = 0.

Everything is dimensionless (arc length s/L in [0, 1], positions / L) unless named otherwise.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_bvp, solve_ivp
from scipy.optimize import brentq
from scipy.special import ellipeinc, ellipkinc, ellipkm1

__all__ = [
    "BvpSolution",
    "ElasticaTip",
    "elastica_tip_load",
    "shoot_design",
    "solve_bvp_design",
]


@dataclass(frozen=True)
class BvpSolution:
    """A solve_bvp solution: dimensionless arc length, angle and position (all / L)."""

    s: np.ndarray
    theta_rad: np.ndarray
    x: np.ndarray
    y: np.ndarray
    converged: bool
    steps: int  # continuation steps used
    wall_s: float
    sol: object = None  # callable s -> (theta, kappa, x, y), for sampling at any s

    @property
    def tip_angle_rad(self) -> float:
        return float(self.theta_rad[-1])

    def at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(theta, x, y) at dimensionless arc lengths s in [0, 1] (x, y linearly interpolated on a
        grid of 400 points per voxel: for exact node values use the grid s itself)."""
        return self.sol(np.asarray(s, dtype=float))


def solve_bvp_design(
    q: float,
    phi: float,
    magnetization: np.ndarray,
    *,
    steps: int | None = None,
    tol: float = 1e-7,
    mesh_per_voxel: int = 10,
    max_nodes: int = 20000,
    q_gravity: float = 0.0,
) -> BvpSolution:
    """Cantilever theta(0) = 0, theta'(1) = 0 with theta'' + q m(s) sin(phi - theta) = 0, m piecewise
    constant on equal voxels; with ``q_gravity`` = rho A g L^3 / EI the own weight along -Y adds
    -q_g (1 - s) cos(theta) (the moment of the weight beyond s), ramped in with the field. Unknowns (theta_j, kappa_j) on each voxel mapped to tau in [0, 1], with
    continuity at the interfaces; analytic Jacobians. Continuation q_k = q k/steps from the straight
    beam, each step from the previous solution (default steps: 4 + 2 sqrt(q_eff)); a failed step is
    split in two (at most 8 times). Positions by Simpson quadrature of the dense solution."""
    t0 = time.perf_counter()
    mag = np.asarray(magnetization, dtype=float).ravel()
    m = mag.size
    ell = 1.0 / m
    if steps is None:
        q_eff = abs(q) * float(np.max(np.abs(mag))) + abs(q_gravity)
        steps = int(4 + math.ceil(2.0 * math.sqrt(q_eff)))
    qbox = [0.0, 0.0]  # field load, gravity load of the current step

    def arm(tau):  # 1 - s on every voxel, (m, k)
        return 1.0 - (np.arange(m)[:, None] + np.asarray(tau)[None, :]) / m

    def fun(tau, yv):
        th, ka = yv[0::2], yv[1::2]
        out = np.empty_like(yv)
        out[0::2] = ell * ka
        out[1::2] = (-ell * qbox[0]) * mag[:, None] * np.sin(phi - th)
        if qbox[1]:
            out[1::2] += ell * qbox[1] * arm(tau) * np.cos(th)
        return out

    def fun_jac(tau, yv):
        th = yv[0::2]
        k = yv.shape[1]
        jac = np.zeros((2 * m, 2 * m, k))
        j = np.arange(m)
        jac[2 * j, 2 * j + 1, :] = ell
        jac[2 * j + 1, 2 * j, :] = (ell * qbox[0]) * mag[:, None] * np.cos(phi - th)
        if qbox[1]:
            jac[2 * j + 1, 2 * j, :] -= ell * qbox[1] * arm(tau) * np.sin(th)
        return jac

    def bc(ya, yb):
        r = np.empty(2 * m)
        r[0] = ya[0]  # theta(0) = 0
        r[1] = yb[2 * m - 1]  # kappa(1) = 0
        r[2:] = ya[2:] - yb[:-2]  # continuity of theta and kappa across the voxel interfaces
        return r

    def bc_jac(_ya, _yb):
        ja = np.zeros((2 * m, 2 * m))
        jb = np.zeros((2 * m, 2 * m))
        ja[0, 0] = 1.0
        jb[1, 2 * m - 1] = 1.0
        i = np.arange(2, 2 * m)
        ja[i, i] = 1.0
        jb[i, i - 2] = -1.0
        return ja, jb

    tau = np.linspace(0.0, 1.0, mesh_per_voxel + 1)
    y0 = np.zeros((2 * m, tau.size))
    ok = True
    q_done = 0.0
    dq = 1.0 / steps  # load fraction
    nsteps = 0
    sol = None
    splits = 0
    while (q != 0.0 or q_gravity != 0.0) and q_done < 1.0 - 1e-12:
        q_try = min(1.0, q_done + dq)
        qbox[0], qbox[1] = q * q_try, q_gravity * q_try
        res = solve_bvp(fun, bc, tau, y0, tol=tol, max_nodes=max_nodes, fun_jac=fun_jac, bc_jac=bc_jac)
        nsteps += 1
        if res.status == 0:
            sol, tau, y0, q_done = res, res.x, res.y, q_try
        else:
            splits += 1
            dq *= 0.5
            if splits > 8:
                ok = False
                break

    def theta_at(s: np.ndarray) -> np.ndarray:
        s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
        if sol is None:
            return np.zeros_like(s)
        j = np.minimum((s * m).astype(int), m - 1)
        yv = sol.sol(s * m - j)
        return yv[2 * j, np.arange(s.size)]

    # positions: composite Simpson on a fine grid (2 * 200 panels per voxel), exact at the nodes
    fine = np.linspace(0.0, 1.0, 400 * m + 1)
    thf = theta_at(fine)
    hf = fine[1] - fine[0]

    def cum_simpson(v: np.ndarray) -> np.ndarray:
        out = np.zeros(v.size)
        pair = (v[0:-2:2] + 4 * v[1:-1:2] + v[2::2]) * (hf / 3)
        out[2::2] = np.cumsum(pair)
        out[1::2] = out[0:-2:2] + (5 * v[0:-2:2] + 8 * v[1:-1:2] - v[2::2]) * (hf / 12)
        return out

    xf, yf = cum_simpson(np.cos(thf)), cum_simpson(np.sin(thf))

    def sample(s):
        s = np.atleast_1d(np.asarray(s, dtype=float))
        return theta_at(s), np.interp(s, fine, xf), np.interp(s, fine, yf)

    return BvpSolution(
        s=fine,
        theta_rad=thf,
        x=xf,
        y=yf,
        converged=ok,
        steps=nsteps,
        wall_s=time.perf_counter() - t0,
        sol=sample,
    )


@dataclass(frozen=True)
class ElasticaTip:
    """Tip of the classical elastica (dimensionless: positions / L)."""

    tip_angle_rad: float
    x: float
    y: float


def elastica_tip_load(q: float, phi: float) -> ElasticaTip:
    """Closed-form primary branch of a clamped-free elastica under a tip dead load of magnitude
    q EI/L^2 pointing at angle phi in (0, pi] from the undeformed axis (the primary branch bends toward
    the load, without inflection).

    With u = theta - phi + pi the equation theta'' = q sin(theta - phi) becomes the pendulum
    u'' = -q sin u; u runs from u0 = pi - phi at the root to its turning point uL at the free tip.
    With p = sin(uL/2) and sin(u/2) = p sin(psi): sqrt(q) = K(p) - F(psi0, p), and
    integral(cos u) = (2E - F)|psi0..pi/2 / sqrt(q), integral(sin u) = 2 p cos(psi0) / sqrt(q)."""
    if not (0.0 < phi <= math.pi):
        raise ValueError(f"phi must lie in (0, pi], got {phi}")
    if q < 0:
        raise ValueError("q must be >= 0")
    k = math.sqrt(q)
    u0 = math.pi - phi
    if q == 0.0 or (u0 == 0.0 and k <= math.pi / 2):
        return ElasticaTip(0.0, 1.0, 0.0)  # straight (below the Euler load when phi = pi)

    def parts(ul: float) -> tuple[float, float, float]:
        p = math.sin(ul / 2)
        mpar = p * p
        psi0 = math.asin(min(1.0, math.sin(u0 / 2) / p))
        kk = float(ellipkm1(math.cos(ul / 2) ** 2))  # K(m) with 1 - m given, accurate as m -> 1
        return p, psi0, kk - float(ellipkinc(psi0, mpar))

    def f(ul: float) -> float:
        return parts(ul)[2] - k

    lo = u0 + 1e-15 if u0 > 0 else 1e-12
    hi = math.pi - 1e-15
    # f(lo) <= 0 (no length needed for no rotation); f -> +inf as uL -> pi
    while f(hi) < 0:
        hi = 0.5 * (hi + math.pi)
        if math.pi - hi < 1e-300:
            break
    ul = brentq(f, lo, hi, xtol=1e-15, rtol=4 * np.finfo(float).eps, maxiter=500)
    p, psi0, _ = parts(ul)
    mpar = p * p
    e_full = float(ellipeinc(math.pi / 2, mpar))
    f_full = float(ellipkm1(math.cos(ul / 2) ** 2))
    xu = (2 * (e_full - float(ellipeinc(psi0, mpar))) - (f_full - float(ellipkinc(psi0, mpar)))) / k
    yu = 2 * p * math.cos(psi0) / k
    theta_l = ul + phi - math.pi
    x = -math.cos(phi) * xu + math.sin(phi) * yu
    y = -math.sin(phi) * xu - math.cos(phi) * yu
    return ElasticaTip(theta_l, x, y)


def shoot_design(
    q: float,
    phi: float,
    magnetization: np.ndarray,
    bracket: tuple[float, float],
    *,
    rtol: float = 1e-11,
) -> ElasticaTip:
    """Shooting from the free tip: for a trial tip angle a, integrate theta'' = -q m sin(phi - theta)
    from s = 1 (theta = a, theta' = 0) back to s = 0 voxel by voxel, and find a in ``bracket`` with
    theta(0) = 0 by brentq. Returns the tip angle and the tip position (integrated with the shape)."""
    mag = np.asarray(magnetization, dtype=float).ravel()
    m = mag.size

    def run(a: float) -> np.ndarray:
        state = np.array([a, 0.0, 0.0, 0.0])  # theta, theta', X, Y with X, Y = int_s^1 (cos, sin)
        for j in range(m - 1, -1, -1):
            mj = mag[j]

            def rhs(_s, z, mj=mj):
                return [z[1], -q * mj * math.sin(phi - z[0]), -math.cos(z[0]), -math.sin(z[0])]

            sol = solve_ivp(rhs, ((j + 1) / m, j / m), state, method="DOP853", rtol=rtol, atol=1e-13)
            state = sol.y[:, -1]
        return state

    a = brentq(lambda a: run(a)[0], bracket[0], bracket[1], xtol=1e-14, rtol=1e-14, maxiter=200)
    st = run(a)
    return ElasticaTip(a, float(st[2]), float(st[3]))
