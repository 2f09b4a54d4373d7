"""The free beam (the cantilever, and every inchworm's start): damped Newton on the discrete energy
with load continuation and mixed precision, for the whole population at once.

The model, its numerics and measured figures: docs/rod-model.md.
"""

from __future__ import annotations

import math

import numpy as np

from .banded import _pd_blocks, _solve_pd
from .problem import RodProblem, _as_batch, voxel_load_weights

_TRUST_RAD = 0.6  # largest |delta theta| of one Newton step (rad): a trust limit on the quadratic model
_ARMIJO = 1e-4
_MAX_BACKTRACK = 6  # step halvings (x 1/4 each) before the damping mu is raised instead
_TOL_RAMP = 1e-3  # scaled-gradient tolerance on the intermediate load steps
_TOL_F32 = 3e-4  # float32 phase of the last load step stops here; float64 Newton polishes
_KICK_RAD = 0.1  # size of the step off a saddle along its negative-curvature mode (rad)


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

    def gravity_sc(self, s_: np.ndarray, c_: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(sin theta, cos theta) from (sin, cos) of theta - phi."""
        return s_ * self.cphi + c_ * self.sphi, c_ * self.cphi - s_ * self.sphi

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


def _negative_curvature(mesh: _Mesh, diag0: np.ndarray) -> np.ndarray:
    """Lowest mode of the pencil (H, K) by inverse iteration with H + mu K made positive definite;
    normalised to max |v| = 1 and oriented so the tip turns counter-clockwise (theta > 0)."""
    p, n = diag0.shape
    mu = np.full(p, 0.5, dtype=diag0.dtype)
    ok = np.zeros(p, dtype=bool)
    for _ in range(40):
        need = ~ok
        if not need.any():
            break
        mu[need] *= 2.0
        ok[need] = _pd_blocks(diag0[need] + mu[need, None] * mesh.kdiag, -(1.0 + mu[need]) / mesh.h)
    diag = diag0 + mu[:, None] * mesh.kdiag
    eblk = -(1.0 + mu) / mesh.h
    v = np.tile(np.linspace(1.0 / n, 1.0, n, dtype=diag0.dtype), (p, 1))
    for _ in range(6):
        v, _ok = _solve_pd(diag, eblk, mesh.kmul(v.copy()))
        v /= np.maximum(np.max(np.abs(v), axis=1, keepdims=True), np.finfo(v.dtype).tiny)
    return v * np.where(v[:, -1] < 0, -1.0, 1.0)[:, None]


def _newton(
    mesh: _Mesh,
    w: np.ndarray,
    qt: float,
    qscale: float,
    phi: float,
    th: np.ndarray,
    tol: float,
    max_iter: int,
    iters: np.ndarray,
    sc: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """Levenberg-Marquardt-damped Newton on the energy at load qt for every design at once.

    The damping is in the elastic metric, H + mu K (still tridiagonal): mu = 0 is pure Newton, large mu
    a K-preconditioned gradient step; mu grows when H + mu K is indefinite or the Armijo backtracking
    fails, and shrinks after full steps. Converged designs leave the working arrays (compaction).
    ``sc``: (sin, cos) of theta - phi if known. Returns (theta, converged, residual, sc)."""
    p = th.shape[0]
    h = mesh.h
    th_out = th.copy()
    conv = np.zeros(p, dtype=bool)
    res = np.full(p, np.inf)
    idx = np.arange(p)
    TH = th.copy()
    W = w
    S, C = (np.sin(TH - phi), np.cos(TH - phi)) if sc is None else (sc[0].copy(), sc[1].copy())
    s_out, c_out = S.copy(), C.copy()
    MU = np.zeros(p, dtype=TH.dtype)
    E = mesh.energy(TH, W, qt, S, C)
    inv_lump = (1.0 / mesh.lump) / (1.0 + abs(qscale))
    for it in range(max_iter + 1):
        G = mesh.kmul(TH)
        G += qt * (W * S)
        MAG = W * C  # the load's part of the Hessian diagonal
        MAG *= qt
        if mesh.wg is not None:  # gravity: gradient q_g w cos(theta), Hessian -q_g w sin(theta)
            sg, cg = mesh.gravity_sc(S, C)
            G += mesh.wg * cg
            MAG -= mesh.wg * sg
        r = np.max(np.abs(G) * inv_lump, axis=1)
        res[idx] = r
        small = r <= tol
        if small.any():
            sel = np.flatnonzero(small)
            pd = _pd_blocks(mesh.kdiag + MAG[sel], np.full(sel.size, -1.0 / h, dtype=TH.dtype))
            done = sel[pd]
            conv[idx[done]] = True
            th_out[idx[done]] = TH[done]
            s_out[idx[done]], c_out[idx[done]] = S[done], C[done]
            sad = sel[~pd]
            if sad.size and it < max_iter:  # stationary but unstable: leave along negative curvature
                kick = _KICK_RAD * _negative_curvature(mesh, mesh.kdiag + MAG[sad])
                TH[sad] += kick
                S[sad], C[sad] = _rotate(S[sad], C[sad], kick)
                E[sad] = mesh.energy(TH[sad], W[sad], qt, S[sad], C[sad])
                G[sad] = 0.0  # no Newton step from the stale gradient this iteration
            if done.size:
                keep = np.ones(idx.size, dtype=bool)
                keep[done] = False
                TH, S, C, W, MU, E, G, MAG, idx = (a[keep] for a in (TH, S, C, W, MU, E, G, MAG, idx))
        if it == max_iter or idx.size == 0:
            break
        iters[idx] += 1
        # damped Newton direction
        onepmu = 1.0 + MU
        DI = onepmu[:, None] * mesh.kdiag
        DI += MAG
        step, ok = _solve_pd(DI, -onepmu / h, -G)
        for _ in range(30):
            if ok.all():
                break
            bad = np.flatnonzero(~ok)
            MU[bad] = np.maximum(4.0 * MU[bad], 1.0)
            d2 = (1.0 + MU[bad])[:, None] * mesh.kdiag + MAG[bad]
            step[bad], ok[bad] = _solve_pd(d2, -(1.0 + MU[bad]) / h, -G[bad])
        smax = np.max(np.abs(step), axis=1)
        if smax.max() > _TRUST_RAD:  # trust limit on the quadratic model
            fac = np.minimum(1.0, _TRUST_RAD / np.maximum(smax, np.finfo(smax.dtype).tiny))
            step *= fac[:, None]
            smax *= fac
        slope = np.einsum("ij,ij->i", G, step)
        # Armijo backtracking, vectorised: the full step for all, then only the rejected ones
        TT = TH + step
        ST, CT = _rotate(S, C, step, TT - phi)
        ET = mesh.energy(TT, W, qt, ST, CT)
        slack = (500.0 * mesh.eps) * (1.0 + np.abs(E))  # round-off in the energy
        tiny = 1e7 * mesh.eps  # steps this small are taken without a test (round-off floor)
        good = (ET <= E + _ARMIJO * slope + slack) | (smax < tiny)
        full = good.copy()
        pend = np.flatnonzero(~good)
        a = 1.0
        for _bt in range(_MAX_BACKTRACK):
            if pend.size == 0:
                break
            a *= 0.25
            d = a * step[pend]
            tt = TH[pend] + d
            st, ct = _rotate(S[pend], C[pend], d, tt - phi)
            et = mesh.energy(tt, W[pend], qt, st, ct)
            ok2 = (et <= E[pend] + _ARMIJO * a * slope[pend] + slack[pend]) | (a * smax[pend] < tiny)
            acc = pend[ok2]
            TT[acc], ST[acc], CT[acc], ET[acc] = tt[ok2], st[ok2], ct[ok2], et[ok2]
            good[acc] = True
            pend = pend[~ok2]
        if good.all():
            TH, S, C, E = TT, ST, CT, ET
        else:
            TH[good], S[good], C[good], E[good] = TT[good], ST[good], CT[good], ET[good]
        MU[full] *= 0.25
        MU[MU < 1e-3] = 0.0
        MU[~good] = np.maximum(4.0 * MU[~good], 1.0)
    th_out[idx], s_out[idx], c_out[idx] = TH, S, C
    return th_out, conv, res, (s_out, c_out)


def _rotate(
    s: np.ndarray, c: np.ndarray, d: np.ndarray, x: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(sin, cos) of an angle moved by d, from (s, c) = (sin, cos) of the old angle, by the addition
    theorem with sin d and cos d from their Taylor series cut where the next term is below 1e-17:
    cheaper than np.sin + np.cos for the small steps of Newton's endgame. ``x`` (the new angle) lets
    large steps use the library functions instead."""
    dmax = float(np.max(np.abs(d))) if d.size else 0.0
    cut = 0.1 * float(np.finfo(d.dtype).eps)
    k = 1  # number of series terms beyond the first
    term = dmax
    while k < 12:
        term = term * dmax * dmax / ((2 * k) * (2 * k + 1))
        if term < cut:
            break
        k += 1
    if k > 3 and x is not None:  # large steps: the library functions are cheaper than a long series
        return np.sin(x), np.cos(x)
    z = d * d
    sd = np.ones_like(d)  # sin d / d, Horner from the highest term
    cd = np.ones_like(d)  # cos d
    for j in range(k, 0, -1):
        sd *= z * (-1.0 / ((2 * j) * (2 * j + 1)))
        sd += 1.0
        cd *= z * (-1.0 / ((2 * j - 1) * (2 * j)))
        cd += 1.0
    sd *= d
    return s * cd + c * sd, c * cd - s * sd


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
    iters = np.zeros(p, dtype=int)
    # Mixed precision: the continuation and the approach run in float32 (twice the throughput: SIMD
    # trigonometry, half the memory traffic) down to a scaled gradient of _TOL_F32; Newton then
    # polishes every design in float64 to ``tol``, and only float64 decides ``converged``.
    mesh32 = _Mesh(nn - 1, np.float32)
    mesh32.set_gravity(q_g, phi)
    w32 = w.astype(np.float32)
    th = np.zeros((p, nn - 1), dtype=np.float32)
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
    th, conv, res, _sc = _newton(mesh64, w, q, qs, phi, th.astype(np.float64), tol64, max_iter, iters)
    theta = np.concatenate([np.zeros((p, 1)), th], axis=1)
    return theta, conv, res, iters, w, tol64


def _centreline(theta: np.ndarray, length_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Integrate (cos, sin) of a piecewise-linear theta exactly over each segment."""
    p, nn = theta.shape
    h = length_m / (nn - 1)
    mid = 0.5 * (theta[:, 1:] + theta[:, :-1])
    sinc = np.sinc(np.diff(theta, axis=1) / (2.0 * np.pi))  # sin(d/2)/(d/2)
    x = np.zeros((p, nn))
    y = np.zeros((p, nn))
    np.cumsum(h * np.cos(mid) * sinc, axis=1, out=x[:, 1:])
    np.cumsum(h * np.sin(mid) * sinc, axis=1, out=y[:, 1:])
    return x, y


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
