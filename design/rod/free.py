"""The free beam (the cantilever, and every inchworm's start): damped Newton on the discrete energy
with load continuation and mixed precision, for the whole population at once.

The model, its numerics and measured figures: docs/rod-model.md.
"""

from __future__ import annotations

import math

import numpy as np

from design.rod.problem import RodProblem, _as_batch, voxel_load_weights

# the damped Newton's constants (design.rod.kernel runs it; roller.py and contact.py share them)
_TRUST_RAD = 0.6  # largest |delta theta| of one Newton step (rad): a trust limit on the quadratic model
_ARMIJO = 1e-4
_MAX_BACKTRACK = 6  # step halvings (x 1/4 each) before the damping mu is raised instead
_KICK_RAD = 0.1  # size of the step off a saddle along its negative-curvature mode (rad)

_TOL_RAMP = 1e-3  # scaled-gradient tolerance on the intermediate load steps
_TOL_F32 = 3e-4  # float32 phase of the last load step stops here; float64 Newton polishes


class _Mesh:
    """The fixed parts of the discrete problem on n = N - 1 free nodes (theta_0 = 0 is clamped)."""

    def __init__(self, n: int, dtype: type = np.float64) -> None:
        self.n = n
        self.h = 1.0 / n
        self.dtype = np.dtype(dtype)
        self.eps = float(np.finfo(dtype).eps)
        self.kdiag = np.full(n, 2.0 / self.h, dtype=dtype)  # K = (1/h) tridiag(-1, 2, -1), tip 1
        self.kdiag[-1] = 1.0 / self.h
        self.lump = np.full(n, self.h, dtype=dtype)  # lumped length: g_i / lump_i is the ODE residual
        self.lump[-1] = 0.5 * self.h
        self.wg: np.ndarray | None = None  # gravity weights q_g int (1 - s) N_i (None: gravity off)
        self.cphi = self.sphi = 0.0

    def set_gravity(self, q_g: float, phi: float) -> None:
        """Gravity along -Y: U_g = q_g int (1 - s) sin(theta) ds (= rho A g int y ds, by parts), local
        in theta, so the Hessian stays tridiagonal. Weights exact for the hat functions."""
        if q_g == 0.0:
            self.wg = None
            return
        s = np.arange(1, self.n + 1) * self.h
        wg = (1.0 - s) * self.h
        wg[-1] = self.h**2 / 6.0
        self.wg = (q_g * wg).astype(self.dtype)
        self.cphi, self.sphi = math.cos(phi), math.sin(phi)

    @staticmethod
    def _diff(th: np.ndarray) -> np.ndarray:
        """theta_i - theta_{i-1} with theta_0 = 0 (the clamp)."""
        d = np.empty_like(th)
        d[:, 0] = th[:, 0]
        np.subtract(th[:, 1:], th[:, :-1], out=d[:, 1:])
        return d

    def kmul(self, th: np.ndarray) -> np.ndarray:
        """K @ theta for each row (the elastic gradient)."""
        g = self._diff(th)
        g[:, :-1] -= g[:, 1:].copy()
        g *= 1.0 / self.h
        return g

    def energy(
        self, th: np.ndarray, w: np.ndarray, qt: float, sin_: np.ndarray, cos_: np.ndarray
    ) -> np.ndarray:
        d = self._diff(th)
        e = np.einsum("ij,ij->i", d, d) * (0.5 / self.h) - qt * np.einsum("ij,ij->i", w, cos_)
        if self.wg is not None:
            e += (sin_ * self.cphi + cos_ * self.sphi) @ self.wg
        return e


def _newton(
    mesh: _Mesh,
    w_t: np.ndarray,
    qt: float,
    qscale: float,
    phi: float,
    th_t: np.ndarray,
    tol: float,
    max_iter: int,
    iters: np.ndarray,
    sc_t: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """Levenberg-Marquardt-damped Newton on the energy at load qt for every design at once, node-major
    (th_t, w_t (n, P) in the mesh's precision; design.rod.kernel.newton_lockstep, compiled).

    The damping is in the elastic metric, H + mu K (still tridiagonal): mu = 0 is pure Newton, large mu
    a K-preconditioned gradient step; mu grows when H + mu K is indefinite or the Armijo backtracking
    fails, and shrinks after full steps; a trust limit caps each step at _TRUST_RAD; a stationary but
    unstable design leaves its saddle along the lowest mode of (H, K). ``sc_t``: (sin, cos) of
    theta - phi if known. Returns (theta_t, converged, residual, sc_t)."""
    from design.rod import kernel  # numba: imported on the first solve, not by every voxfab command
    n, p = th_t.shape
    th = np.array(th_t, dtype=mesh.dtype, order="C")
    if sc_t is None:
        s, c = np.empty_like(th), np.empty_like(th)
        kernel.sincos_shifted(th, phi, s, c)
    else:
        s, c = np.array(sc_t[0], order="C"), np.array(sc_t[1], order="C")
    conv = np.zeros(p, dtype=bool)
    res = np.full(p, np.inf)
    inv_lump = ((1.0 / mesh.lump) / (1.0 + abs(qscale))).astype(mesh.dtype)
    wg = np.zeros(n, dtype=mesh.dtype) if mesh.wg is None else mesh.wg
    dt = mesh.dtype
    kernel.newton_lockstep(
        th, s, c, w_t, mesh.kdiag, inv_lump, wg, mesh.wg is not None, mesh.cphi, mesh.sphi, qt, phi,
        mesh.h, tol, max_iter, mesh.eps, conv, res, iters, np.empty((12, n, p), dt),
        np.empty((11, p), dt), np.empty((7, p), bool), np.empty(p, np.int64), np.empty((5, n), dt),
    )  # fmt: skip
    return th, conv, res, (s, c)


def _roundoff_floor(dtype: type, nodes: int, q: float) -> float:
    """Smallest scaled gradient that round-off lets us resolve: the elastic term K theta / lump is
    a second difference, so its error grows like eps (N - 1)^2 (about 1e-12 at N = 101 in float64)."""
    return 50.0 * float(np.finfo(dtype).eps) * (nodes - 1) ** 2 / (1.0 + abs(q))


def default_steps(q_eff: float) -> int:
    """Load-continuation steps for an effective load q_eff = q_full * max|m|: one per 60 of q (the
    paper's quarter circle, q ~ 117: 2 steps). Measured: with relaxation steps this coarse, 2000
    random 10-voxel designs at the paper's 40 mT land on the same equilibrium as a 40-step ramp
    (tests/test_rod.py checks 80); at 100-200 mT about 0.5 % differ (see ``branch_sensitive``)."""
    if not q_eff > 0:
        return 1
    return int(min(40, max(1, math.ceil(q_eff / 60.0))))


def free_shapes(
    problem: RodProblem, m: np.ndarray, q_g: float, steps: int | None, tol: float, max_iter: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """The free equilibria of the P designs m (P, m) (validated by ``solve``) with gravity q_g:
    (theta (P, N), converged, residual, iterations, load weights w (P, N-1), float64 tolerance)."""
    p, nvox = m.shape
    nn = problem.nodes
    q = problem.q_full
    phi = problem.field_angle_rad
    w = np.ascontiguousarray((m @ voxel_load_weights(nvox, nn))[:, 1:])
    q_eff = q * (float(np.max(np.abs(m))) if m.size else 0.0)
    nsteps = default_steps(q_eff) if steps is None else int(steps)
    iters = np.zeros(p, dtype=np.int64)
    # Mixed precision: the continuation and the approach run in float32 (twice the SIMD lanes, half
    # the memory traffic) down to a scaled gradient of _TOL_F32; Newton then polishes every design in
    # float64 to ``tol``, and only float64 decides ``converged``. Node-major (n, P) for the kernel.
    w_t = np.ascontiguousarray(w.T)
    mesh32 = _Mesh(nn - 1, np.float32)
    mesh32.set_gravity(q_g, phi)
    w32 = w_t.astype(np.float32)
    th = np.zeros((nn - 1, p), dtype=np.float32)
    sc = (np.full_like(th, math.sin(-phi)), np.full_like(th, math.cos(-phi)))
    qs = q + abs(q_g)  # load scale of the residual
    # with gravity the beam first sags under its weight (step 0, no field), then the field ramps
    for k in range(0 if q_g != 0.0 else 1, nsteps + 1):
        # relaxation continuation: each load step starts from the previous equilibrium, as the beam
        # does when the field is ramped (no extrapolating predictor: it can jump across a barrier)
        tol_k = max(_TOL_F32 if k == nsteps else _TOL_RAMP, _roundoff_floor(np.float32, nn, qs))
        th, conv, res, sc = _newton(mesh32, w32, q * k / nsteps, qs, phi, th, tol_k, max_iter, iters, sc)
    mesh64 = _Mesh(nn - 1)
    mesh64.set_gravity(q_g, phi)
    tol64 = max(tol, _roundoff_floor(np.float64, nn, qs))
    th, conv, res, _sc = _newton(mesh64, w_t, q, qs, phi, th.astype(np.float64), tol64, max_iter, iters)
    theta = np.zeros((p, nn))
    theta[:, 1:] = th.T
    return theta, conv, res, iters, w, tol64


def _centreline(theta: np.ndarray, length_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Integrate (cos, sin) of a piecewise-linear theta (P, N) exactly over each segment (compiled)."""
    from design.rod import kernel
    p, nn = theta.shape
    th_t = np.ascontiguousarray(theta.T, dtype=np.float64)
    x_t, y_t = np.empty_like(th_t), np.empty_like(th_t)
    kernel.centreline(th_t, length_m / (nn - 1), x_t, y_t)
    return np.ascontiguousarray(x_t.T), np.ascontiguousarray(y_t.T)


def hessian_tridiagonal(
    problem: RodProblem, magnetization: np.ndarray, theta_rad: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Main (P, N-1) and off (N-2,) diagonal of the dimensionless discrete Hessian at nodal angles
    theta (P, N), full field and gravity, free nodes only: a shape is stable iff it is positive definite.
    (Of the energy alone: for an inchworm design in ground contact stability is the reduced Hessian
    of the Lagrangian, which ``solve`` tests; see docs/rod-model.md.)"""
    m = _as_batch(magnetization)
    nn = problem.nodes
    w = (m @ voxel_load_weights(m.shape[1], nn))[:, 1:]
    mesh = _Mesh(nn - 1)
    mesh.set_gravity(problem.q_gravity, problem.field_angle_rad)
    th = np.atleast_2d(np.asarray(theta_rad, dtype=float))[:, 1:]
    diag = mesh.kdiag + problem.q_full * w * np.cos(th - problem.field_angle_rad)
    if mesh.wg is not None:
        diag -= mesh.wg * np.sin(th)
    return diag, np.full(nn - 2, -1.0 / mesh.h)
