"""The inchworm half model on the paper's roller (support "roller"): the foot pinned to the ground line,
every node above it (unilateral contact: active-set Newton, augmented Lagrangian as the fallback).

The model, its numerics and measured figures: docs/rod-model.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .banded import _kkt_step, _tri_pd
from .contact import (
    _AS_LOOSE,
    _CONTACT_CHUNK,
    _RHO,
    _SCHUR_MAX,
    CONTACT_TOL,
    _active_set_step,
    _contact_solution,
    _ContactProblem,
    _dip_bottoms,
    _full,
    _release_worst,
    _schur_columns,
    _seg_rows,
    _Segments,
    _stable,
    _trust_scale,
)
from .free import _ARMIJO, _TRUST_RAD, _centreline, _Mesh
from .problem import RodProblem, RodSolution

_AL_OUTER = 3  # multiplier updates at most (phase 1)
_AL_TOL = 1e-7  # scaled-gradient tolerance of the phase-1 inner solves
_AL_MAXIT = 40  # Newton iterations per inner solve at most
_AS_MAXIT = 60  # Newton iterations of the active-set phase at most


def _al_phase(
    cp: _ContactProblem, w: np.ndarray, th: np.ndarray, iters: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Phase 1, globalised: augmented-Lagrangian outer loop (mu <- max(0, mu - rho y)) around an
    LM-damped Newton with Armijo backtracking on Phi. Its Hessian, tridiagonal T plus the dense
    rho J_A^T J_A of the penalised nodes, is never formed: ``_kkt_step`` solves the equivalent banded
    system. Ends near the solution with the right loaded set; returns (th, lam)."""
    mesh = cp.mesh
    h = mesh.h
    p = th.shape[0]
    th = th.copy()
    mu = np.zeros((p, mesh.n))
    for _outer in range(_AL_OUTER):
        idx = np.arange(p)
        TH, W, MU = th, w, mu
        LM = np.zeros(p)
        E, seg, y, lam = cp.al(TH, W, MU)
        for _it in range(_AL_MAXIT):
            G, diag, off, r = cp.lagrangian(TH, W, seg, lam)
            keep = r > _AL_TOL
            if not keep.all():
                th[idx[~keep]] = TH[~keep]
                TH, W, MU, LM, E, lam, y, G, diag, off, idx = (
                    a[keep] for a in (TH, W, MU, LM, E, lam, y, G, diag, off, idx)
                )
                seg = _Segments(_full(TH), h)
            if idx.size == 0:
                break
            iters[idx] += 1
            pd = _tri_pd(diag + LM[:, None] * mesh.kdiag, off - LM[:, None] / h)
            for _lm in range(30):
                if pd.all():
                    break
                LM[~pd] = np.maximum(4.0 * LM[~pd], 1.0)
                bad = ~pd
                pd[bad] = _tri_pd(diag[bad] + LM[bad, None] * mesh.kdiag, off[bad] - LM[bad, None] / h)
            pen = lam > 0.0
            step, _v = _kkt_step(
                diag + LM[:, None] * mesh.kdiag, off - LM[:, None] / h, seg, G,
                pen.astype(float), np.where(pen, 1.0 / _RHO, 1.0), np.zeros_like(y),
            )  # fmt: skip
            step = np.nan_to_num(step)
            smax = np.max(np.abs(step), axis=1)
            step *= np.minimum(1.0, _TRUST_RAD / np.maximum(smax, 1e-300))[:, None]
            slope = np.einsum("ij,ij->i", G, step)
            a = 1.0
            good = np.zeros(idx.size, dtype=bool)
            pend = np.arange(idx.size)
            TT = TH.copy()
            for _bt in range(10):
                tt = TH[pend] + a * step[pend]
                et = cp.al(tt, W[pend], MU[pend], False)[0]
                ok = et <= E[pend] + _ARMIJO * a * slope[pend] + 1e-13 * (1.0 + np.abs(E[pend]))
                TT[pend[ok]], E[pend[ok]] = tt[ok], et[ok]
                good[pend[ok]] = True
                if a == 1.0:
                    LM[pend[ok]] *= 0.25
                pend = pend[~ok]
                if pend.size == 0:
                    break
                a *= 0.25
            LM[LM < 1e-3] = 0.0
            LM[~good] = np.maximum(4.0 * LM[~good], 1.0)
            TH = TT
            E, seg, y, lam = cp.al(TH, W, MU)
        th[idx] = TH
        _e, seg, y, lam = cp.al(th, w, mu)
        mu = lam
        pen_max = np.maximum(0.0, -np.min(y, axis=1))
        if np.all(pen_max <= 1e-6):
            break
    _e, seg, y, lam = cp.al(th, w, mu)
    return th, lam


def _active_set_phase(
    cp: _ContactProblem,
    w: np.ndarray,
    th: np.ndarray,
    lam: np.ndarray,
    tol: float,
    iters: np.ndarray,
    every_node: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Exact primal-dual active-set Newton on the KKT conditions: y_i = 0 is enforced on the loaded
    set A (rho = infinity; the same banded system). Newton runs until the equations of the current A
    hold to a loose tolerance, then A changes: the node pulled down hardest leaves it (one per round:
    releasing all at once cycles, the forces of a flat stretch alternate in sign until A is right),
    else the lowest node of every dip still below the ground joins it; with A unchanged Newton
    polishes to ``tol``. Starts from lam > 0, or from the dip bottoms when lam = 0. Rows leave the
    working arrays as they converge, or when a released node is wanted back (a cycle: left to the
    globalised path), except with ``every_node``: then every node below the ground joins A (slower,
    but it settles the short flat stretches whose nodal forces alternate). Returns (th, lam)."""
    mesh = cp.mesh
    th, lam = th.copy(), lam.copy()
    A = lam > 0.0
    lam[~A] = 0.0
    y = _Segments(_full(th), mesh.h, False).heights()
    A |= ~A.any(axis=1, keepdims=True) & _dip_bottoms(y)
    idx = np.arange(th.shape[0])
    T, W, L, AA = th, w, lam, A
    DROP = np.zeros_like(A)  # nodes released so far: one wanted back means a cycle
    for _it in range(_AS_MAXIT):
        seg = _Segments(_full(T), mesh.h)
        y = seg.heights()
        G, diag, off, r = cp.lagrangian(T, W, seg, L)
        yerr = np.max(np.where(AA, np.abs(y), 0.0), axis=1)
        settled = (r <= _AS_LOOSE) & (yerr <= _AS_LOOSE)  # this A's equations hold, roughly
        neg = AA & (L < 0.0) & settled[:, None]
        has_neg = neg.any(axis=1)
        below = (y < -CONTACT_TOL) & ~AA if every_node else _dip_bottoms(np.where(AA, 0.0, y))
        add = below & (settled & ~has_neg)[:, None]
        change = has_neg | add.any(axis=1)
        done = (r <= tol) & (yerr <= 0.1 * CONTACT_TOL) & ~change
        cycle = (add & DROP).any(axis=1) & (not every_node)  # to the globalised path
        if done.any() or cycle.any():
            out = done | cycle
            th[idx[out]], lam[idx[out]] = T[out], L[out]
            keep = ~out
            T, W, L, AA, DROP, y, G, diag, off, neg, has_neg, add, change, idx = (
                a_[keep] for a_ in (T, W, L, AA, DROP, y, G, diag, off, neg, has_neg, add, change, idx)
            )
            seg = _seg_rows(seg, keep)
        if idx.size == 0:
            break
        rows = _release_worst(AA, DROP, L, neg, has_neg)
        AA |= add
        if rows.size:  # the released force changes the gradient and the Hessian
            G, diag, off, r = cp.lagrangian(T, W, seg, L)
        iters[idx] += 1
        dth, dlam = _active_set_step(diag, off, seg, AA, (G, AA, y), (T, L), _schur_step, _kkt_step_roller)
        a = _trust_scale(dth)[:, None]
        T = T + np.nan_to_num(a * dth)
        L = L + np.nan_to_num(a * dlam)
    th[idx], lam[idx] = T, L
    return th, lam


def _kkt_step_roller(diag, off, seg: _Segments, g, act, y) -> tuple[np.ndarray, np.ndarray]:
    """The active-set step by the banded KKT solve: loaded nodes exact (y_i + dy_i = 0), the others
    free; returns (dtheta, dlam)."""
    d_, v = _kkt_step(diag, off, seg, g, act.astype(float), np.where(act, 0.0, 1.0), np.where(act, -y, 0.0))
    return d_, np.diff(v, axis=1, prepend=0.0)


def _schur_step(
    diag: np.ndarray, off: np.ndarray, seg: _Segments, g: np.ndarray, act: np.ndarray, y: np.ndarray
) -> tuple[np.ndarray, np.ndarray] | None:
    """The active-set Newton step of ``_kkt_step`` (exact constraints y_A + J_A dth = 0) by the Schur
    complement, when every tridiagonal T is positive definite and the sets are small (the common
    case): Z = T^{-1} [g, J_A^T] in one multi-right-hand-side dptsv, then the k x k system
    J_A Z dlam = -y_A + J_A T^{-1} g. Cheaper than the banded solve; None when it does not apply.
    Returns (dtheta (P, n), dlam (P, N-1))."""
    p, n = g.shape
    k = int(act.sum(axis=1).max())
    if k > _SCHUR_MAX:
        return None
    cols = _schur_columns(diag, off, seg, g, act, k)
    if cols is None:
        return None
    order, use, U, yv, z = cols
    s = np.einsum("pnk,pnl->pkl", U, z)
    s[~use] = 0.0
    diag_k = np.arange(k)
    s[:, diag_k, diag_k] += np.where(use, 0.0, 1.0)  # padding: dlam = 0 there
    ya = np.take_along_axis(y, order, axis=1)
    b = np.where(use, -ya - np.einsum("pnk,pn->pk", U, yv), 0.0)
    try:
        dl = np.linalg.solve(s, b[:, :, None])[:, :, 0]
    except np.linalg.LinAlgError:
        return None
    dth = yv + np.einsum("pnk,pk->pn", z, dl)
    dlam = np.zeros_like(y)
    np.put_along_axis(dlam, order, np.where(use, dl, 0.0), axis=1)
    return dth, dlam


@dataclass(frozen=True)
class _Contact:
    theta: np.ndarray  # (P, N)
    lam: np.ndarray  # (P, N) nodal ground forces, dimensionless (EI/L^2); 0 at the foot (the roller)
    converged: np.ndarray  # (P,) KKT met and the reduced Hessian positive definite
    residual: np.ndarray  # (P,) scaled gradient of the Lagrangian


def _contact_solve(
    w: np.ndarray, q: float, phi: float, theta0: np.ndarray, tol: float, iters: np.ndarray
) -> _Contact:
    """Minimise U(theta) subject to y_i(theta) >= 0 (i = 0..N-2; y_{N-1} = 0 is the roller) for every
    row, from the uncontacted equilibria theta0 (P, N): phase 1 (augmented Lagrangian, globalised)
    then phase 2 (exact active set), then the KKT test. w: (P, n) load weights."""
    mesh = _Mesh(theta0.shape[1] - 1)
    cp = _ContactProblem(mesh, q, phi)
    th0 = theta0[:, 1:]
    # fast path: the active-set Newton straight from the free shape, loading the bottom of each dip
    th, lam = _active_set_phase(cp, w, th0, np.zeros((th0.shape[0], mesh.n)), tol, iters)
    out = _contact_kkt(cp, w, th, lam, tol)
    retry = np.flatnonzero(~out.converged)
    if retry.size:  # the globalised path for the rest: augmented Lagrangian, then the active set
        it_r = np.zeros(retry.size, dtype=int)
        t1, l1 = _al_phase(cp, w[retry], th0[retry], it_r)
        t1, l1 = _active_set_phase(cp, w[retry], t1, l1, tol, it_r, every_node=True)
        iters[retry] += it_r
        o2 = _contact_kkt(cp, w[retry], t1, l1, tol)
        for name in ("theta", "lam", "converged", "residual"):
            getattr(out, name)[retry] = getattr(o2, name)
    return out


def _contact_kkt(cp: _ContactProblem, w: np.ndarray, th: np.ndarray, lam: np.ndarray, tol: float) -> _Contact:
    """The constrained-equilibrium test at the final iterate (float64): every force lam_i >= 0; the
    scaled gradient of the Lagrangian U - lam.y is <= tol; no node is below the ground by more than
    CONTACT_TOL L; every loaded node (lam_i > 0) is within CONTACT_TOL L of it (complementarity); and
    the Hessian of the Lagrangian is positive definite on the tangent space of the loaded nodes'
    constraints (the reduced Hessian: the tridiagonal Hessian being positive definite suffices; where
    it is not, Z^T H Z is tested densely, Z a null-space basis of the loaded nodes' height gradients)."""
    seg = _Segments(_full(th), cp.mesh.h)
    y = seg.heights()
    g, diag, off, res = cp.lagrangian(th, w, seg, lam)
    pen = np.maximum(0.0, -np.min(y, axis=1))
    lifted = np.max(np.where(lam > 0.0, np.abs(y), 0.0), axis=1)
    ok = (res <= tol) & (pen <= CONTACT_TOL) & (lifted <= CONTACT_TOL) & np.all(lam >= 0.0, axis=1)
    ok &= np.all(np.isfinite(th), axis=1)
    ok = _stable(seg, lam > 0.0, diag, off, ok, foot=False)
    lam_n = np.concatenate([np.maximum(lam, 0.0), np.zeros((lam.shape[0], 1))], axis=1)
    return _Contact(theta=_full(th), lam=lam_n, converged=ok, residual=res)


def on_the_roller(
    problem: RodProblem,
    w: np.ndarray,
    theta: np.ndarray,
    conv: np.ndarray,
    res: np.ndarray,
    iters: np.ndarray,
    tol: float,
) -> RodSolution:
    """The inchworm half body with its foot on the roller (support "roller"), from its free shapes
    theta (P, N): translated so the foot is on y = 0; those that would dip below the ground get the
    unilateral contact solve (the others are already constrained equilibria, with no force)."""
    p, nn = theta.shape
    L = problem.length_m
    q, phi = problem.q_full, problem.field_angle_rad
    x, y = _centreline(theta, L)
    y = y - y[:, -1:]
    lam = np.zeros((p, nn))
    touch = np.flatnonzero(conv & (np.min(y, axis=1) < -CONTACT_TOL * L))
    for c0 in range(0, touch.size, _CONTACT_CHUNK):
        rows = touch[c0 : c0 + _CONTACT_CHUNK]
        it_c = np.zeros(rows.size, dtype=int)
        ct = _contact_solve(w[rows], q, phi, theta[rows], tol, it_c)
        theta[rows], lam[rows] = ct.theta, ct.lam
        conv[rows], res[rows] = ct.converged, ct.residual
        iters[rows] += it_c
    if touch.size:
        x[touch], y[touch] = _centreline(theta[touch], L)
        y[touch] -= y[touch, -1:]
    ground = y <= CONTACT_TOL * L
    ground[:, -1] = True  # the foot stands on the roller
    return _contact_solution(problem, x, y, theta, lam, conv, iters, res, ground)
