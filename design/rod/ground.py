"""The inchworm half model on the ground (support "ground", the default): the body under its weight on
a one-sided ground, the foot one more contact node and its height one more unknown.

The model, its numerics and measured figures: docs/rod-model.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from design.rod.banded import _kkt_step_ground
from design.rod.contact import (
    _AS_LOOSE,
    _CONTACT_CHUNK,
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
from design.rod.free import _centreline, _Mesh
from design.rod.problem import RodProblem, RodSolution

_GROUND_STEPS = 1  # weight steps of the ground solve (each from the previous equilibrium)


def on_the_ground(
    problem: RodProblem,
    w: np.ndarray,
    theta: np.ndarray,
    conv: np.ndarray,
    res: np.ndarray,
    iters: np.ndarray,
    q_weight: float,
    tol: float,
) -> RodSolution:
    """The inchworm half body on the ground (support "ground"), from its free shapes theta (P, N):
    without weight each rests on its lowest node, unchanged and unloaded; with weight the converged
    ones get the ground solve. Heights are above the ground, the mid-plane at x = 0."""
    p, nn = theta.shape
    L = problem.length_m
    lam = np.zeros((p, nn))
    if q_weight > 0.0:
        free = theta.copy()
        q, phi = problem.q_full, problem.field_angle_rad
        # the weight at once for all, those not settled then polished letting every node join; the
        # rest in small steps (each retry one batch for all of them). (The first version solved the
        # unsettled ones' first step twice, once without the polish: the same iterates.)
        passes = (
            (_GROUND_STEPS, True, _GROUND_MAXIT),
            (_GROUND_RETRY_STEPS, True, 2 * _GROUND_MAXIT),
        )
        rows = np.flatnonzero(conv)
        for steps, polish, maxit in passes:
            for c0 in range(0, rows.size, _CONTACT_CHUNK):
                r = rows[c0 : c0 + _CONTACT_CHUNK]
                it_c = np.zeros(r.size, dtype=np.int64)
                gs = _ground_solve(w[r], q, phi, q_weight, free[r], tol, it_c, steps, polish, maxit)
                theta[r], lam[r], conv[r], res[r] = gs.theta, gs.lam, gs.converged, gs.residual
                iters[r] += it_c
            rows = rows[~conv[rows]]
            if rows.size == 0:
                break
    x, y = _centreline(theta, L)
    y -= np.min(y, axis=1, keepdims=True)  # resting on the lowest node (the loaded ones are at 0)
    ground = y <= CONTACT_TOL * L
    return _contact_solution(problem, x, y, theta, lam, conv, iters, res, ground)


_FORCE_ROUNDOFF = 1e-12  # nodal forces down to -this x (1 + q + q_g) count as zero (round-off)
_GROUND_MAXIT = 30  # active-set Newton iterations of one weight step at most (x 3 letting every node join)
_GROUND_RETRY_STEPS = 12  # weight steps for the designs the one-step solve does not settle


def _ground_weights(nodes: int) -> np.ndarray:
    """(N,) trapezoid weights tau_i of the nodal heights: the weight's potential is q_g sum tau_i Y_i
    (rho A g int y ds by the trapezoid rule on the exact nodal heights, so a flat beam carries exactly
    q_g tau_i on node i; tau sums to 1)."""
    tau = np.full(nodes, 1.0 / (nodes - 1))
    tau[[0, -1]] *= 0.5
    return tau


def _ground_state(cp: _ContactProblem, w, th, yf, lam, act, wt, q_g):
    """Segments, heights Y (P, N), the loaded foot's force closing the balance, the Lagrangian's
    gradient / Hessian (net nodal forces lam - q_g tau) and the residuals (theta, balance)."""
    n = cp.mesh.n
    seg = _Segments(_full(th), cp.mesh.h)
    Y = np.concatenate([seg.heights(), np.zeros((th.shape[0], 1))], axis=1) + yf[:, None]
    lam[:, n] = np.where(act[:, n], q_g - lam[:, :n].sum(axis=1), 0.0)
    terms = cp.energy_terms(th, w)
    g, diag, off, r = cp.lagrangian(th, w, seg, lam[:, :n] - wt[:n], terms)
    rY = q_g - lam.sum(axis=1)
    return seg, Y, g, diag, off, r, rY, terms


def _ground_lagrangian(cp: _ContactProblem, w, th, seg: _Segments, lam, act, wt, q_g, terms=None):
    """``_ground_state`` after a change of the forces only: (gradient, diag, off, rY); ``terms``: the
    force-free parts ``_ground_state`` returned for these rows."""
    n = cp.mesh.n
    lam[:, n] = np.where(act[:, n], q_g - lam[:, :n].sum(axis=1), 0.0)
    g, diag, off, _r = cp.lagrangian(th, w, seg, lam[:, :n] - wt[:n], terms)
    return g, diag, off, q_g - lam.sum(axis=1)


def _schur_step_ground(
    diag: np.ndarray,
    off: np.ndarray,
    seg: _Segments,
    g: np.ndarray,
    act: np.ndarray,
    Y: np.ndarray,
    rY: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """``_kkt_step_ground``'s step by the Schur complement, when every tridiagonal T is positive
    definite and the loaded sets small: with U = d Y_A / d theta (the foot's column is zero),
    Z = T^{-1} [-g, U] in one multi-right-hand-side dptsv, then the (k+1) x (k+1) system
    [U^T Z_U, 1; 1^T, 0] [dlam_A; dY_foot] = [-Y_A - U^T Z_g; rY] (the loaded heights to zero, the
    forces' change closing the balance with the weight). None when it does not apply."""
    p, n = g.shape
    k = int(act.sum(axis=1).max())
    if k > _SCHUR_MAX or k == 0:
        return None
    cols = _schur_columns(diag, off, seg, g, act, k)
    if cols is None:
        return None
    order, use, U, yv, z = cols
    S = np.zeros((p, k + 1, k + 1))
    S[:, :k, :k] = np.einsum("pnk,pnl->pkl", U, z)
    S[:, :k, k] = use  # d Y_i / d y_foot = 1
    S[:, k, :k] = use  # sum of the force changes
    pad = ~use
    S[:, :k, :k][pad] = 0.0
    dk = np.arange(k)
    S[:, dk, dk] += np.where(use, 0.0, 1.0)  # padding: dlam = 0 there
    ya = np.take_along_axis(Y, order, axis=1)
    b = np.zeros((p, k + 1))
    b[:, :k] = np.where(use, -ya - np.einsum("pnk,pn->pk", U, yv), 0.0)
    b[:, k] = rY
    try:
        sol = np.linalg.solve(S, b[:, :, None])[:, :, 0]
    except np.linalg.LinAlgError:
        return None
    dl = np.where(use, sol[:, :k], 0.0)
    dth = yv + np.einsum("pnk,pk->pn", z, dl)
    dlam = np.zeros((p, n + 1))
    np.put_along_axis(dlam, order, dl, axis=1)
    return dth, sol[:, k], dlam


def _ground_active_set(cp, w, th, yf, lam, act, wt, q_g, tol, iters, every_node=False, maxit=_GROUND_MAXIT):
    """Primal-dual active-set Newton of the ground model (as ``_active_set_phase``, the foot one more
    node, the free height one more unknown). Returns (th, yf, lam, act); rows whose set cycles are
    returned as they are (the caller's KKT test decides)."""
    th, yf, lam, act = th.copy(), yf.copy(), lam.copy(), act.copy()
    scale = (1.0 + abs(cp.q)) / (1.0 + abs(cp.q) + q_g)  # cp's residual is scaled by 1 + q only
    ftol = _FORCE_ROUNDOFF * (1.0 + abs(cp.q) + q_g)  # smaller forces are round-off zeros
    idx = np.arange(th.shape[0])
    T, W, YF, L, AA = th, w, yf, lam, act
    DROP = np.zeros_like(AA)
    for _it in range(maxit * (3 if every_node else 1)):  # a fast pass, a slower every-node one
        seg, Y, G, diag, off, r, rY, (G0, D0) = _ground_state(cp, W, T, YF, L, AA, wt, q_g)
        r = r * scale
        rys = np.abs(rY) / (1.0 + abs(cp.q) + q_g)
        yerr = np.max(np.where(AA, np.abs(Y), 0.0), axis=1)
        settled = (r <= _AS_LOOSE) & (yerr <= _AS_LOOSE) & (rys <= _AS_LOOSE)
        neg = AA & (L < -ftol) & settled[:, None] & (AA.sum(axis=1) > 1)[:, None]
        has_neg = neg.any(axis=1)
        below = (
            (Y < -CONTACT_TOL) & ~AA if every_node else _dip_bottoms(np.where(AA, 0.0, Y), foot_height=np.inf)
        )
        gap = ~AA & ~DROP & (Y <= CONTACT_TOL)  # on the ground between two loaded nodes: a flat stretch
        gap[:, 1:-1] &= AA[:, :-2] & AA[:, 2:]
        gap[:, [0, -1]] = False
        add = (below | gap) & (settled & ~has_neg)[:, None]
        change = has_neg | add.any(axis=1)
        done = (r <= tol) & (yerr <= 0.1 * CONTACT_TOL) & (rys <= tol) & ~change
        cycle = (add & DROP).any(axis=1) & (not every_node)
        out = done | cycle | ~np.all(np.isfinite(T), axis=1)
        if out.any():
            th[idx[out]], yf[idx[out]], lam[idx[out]], act[idx[out]] = T[out], YF[out], L[out], AA[out]
            k = ~out
            T, W, YF, L, AA, DROP, Y, G, diag, off, neg, has_neg, add, rY, idx, G0, D0 = (
                a_[k] for a_ in (T, W, YF, L, AA, DROP, Y, G, diag, off, neg, has_neg, add, rY, idx, G0, D0)
            )
            seg = _seg_rows(seg, k)
        if idx.size == 0:
            break
        rows = _release_worst(AA, DROP, L, neg, has_neg)
        AA |= add
        if rows.size or add.any():  # the forces changed (the heights did not)
            G, diag, off, rY = _ground_lagrangian(cp, W, T, seg, L, AA, wt, q_g, (G0, D0))
        iters[idx] += 1
        dth, dyf, dl = _active_set_step(
            diag, off, seg, AA, (G, AA, Y, rY), (T, YF, L), _schur_step_ground, _kkt_step_ground
        )
        a = _trust_scale(dth)
        dth, dyf, dl = a[:, None] * dth, a * dyf, a[:, None] * dl
        if not (np.isfinite(dth).all() and np.isfinite(dyf).all() and np.isfinite(dl).all()):
            dth, dyf, dl = np.nan_to_num(dth), np.nan_to_num(dyf), np.nan_to_num(dl)
        T = T + dth
        YF = YF + dyf
        L = L + dl
    th[idx], yf[idx], lam[idx], act[idx] = T, YF, L, AA
    return th, yf, lam, act


@dataclass(frozen=True)
class _Ground:
    theta: np.ndarray  # (P, N)
    y_foot: np.ndarray  # (P,) foot height above the ground (/ L)
    lam: np.ndarray  # (P, N) nodal ground forces (EI / L^2), foot included; sum = q_g
    converged: np.ndarray  # (P,)
    residual: np.ndarray  # (P,)


def _ground_solve(
    w: np.ndarray,
    q: float,
    phi: float,
    q_g: float,
    theta0: np.ndarray,
    tol: float,
    iters: np.ndarray,
    steps: int = 1,
    polish: bool = False,
    maxit: int = _GROUND_MAXIT,
) -> _Ground:
    """The body on the ground under its weight q_g (> 0), from the free shapes theta0 (P, N) resting
    on their lowest node(s): the weight ramped over ``steps``, each step by the active-set Newton
    (``maxit`` iterations at most); with ``polish`` a design not settled then is retried letting every
    node below the ground join; then the KKT test."""
    p, nn = theta0.shape
    mesh = _Mesh(nn - 1)
    cp = _ContactProblem(mesh, q, phi)
    tau = _ground_weights(nn)
    th = theta0[:, 1:].copy()
    y = np.concatenate([_Segments(theta0, mesh.h, False).heights(), np.zeros((p, 1))], axis=1)
    yf = -np.min(y, axis=1)
    act = y + yf[:, None] <= CONTACT_TOL  # the lowest node(s): a flat stretch all at once
    lam = np.zeros((p, nn))
    th, yf, lam, act = _active_set(cp, w, th, yf, lam, act, tau, q_g, steps, tol, iters, False, maxit)
    out = _kkt(cp, w, th, yf, lam, act, tau, q_g, tol)
    bad = np.flatnonzero(~out.converged)
    if bad.size and polish:
        it_b = np.zeros(bad.size, dtype=np.int64)
        t1, y1, l1, a1 = _active_set(cp, w[bad], th[bad], yf[bad], lam[bad], act[bad], tau, q_g, 1, tol, it_b, True, maxit)
        iters[bad] += it_b
        o2 = _kkt(cp, w[bad], t1, y1, l1, a1, tau, q_g, tol)
        for name in ("theta", "y_foot", "lam", "converged", "residual"):
            getattr(out, name)[bad] = getattr(o2, name)
    return out


_USE_KERNEL = True  # the compiled iteration when numba is there (tests switch it off to compare)


def _active_set(cp: _ContactProblem, w, th, yf, lam, act, tau, q_g, steps, tol, iters, every_node, maxit):
    """The weight ramped over ``steps`` (q_g k / steps), each step by ``_ground_active_set`` from the
    previous one's end: by the compiled per-design iteration (ground_kernel) when available, the same
    iteration as the numpy one. Returns new (th, yf, lam, act); ``iters`` (int64) gets the steps."""
    from design.rod import ground_kernel  # numba: imported on the first ground solve

    if ground_kernel.AVAILABLE and _USE_KERNEL:
        f64 = np.float64
        th, yf, lam = (np.ascontiguousarray(a, dtype=f64) for a in (th, yf, lam))  # in place: the
        act = np.ascontiguousarray(act, dtype=np.bool_)  # callers' arrays are their own (fresh or indexed)
        ground_kernel.active_set_rows(
            np.ascontiguousarray(w, dtype=f64), th, yf, lam, act, np.ascontiguousarray(tau, dtype=f64),
            float(q_g), int(steps), float(cp.q), float(cp.phi), float(cp.mesh.h),
            np.ascontiguousarray(cp.mesh.kdiag, dtype=f64), np.ascontiguousarray(cp.inv_lump, dtype=f64),
            float(tol), bool(every_node), int(maxit), iters, ground_kernel.workspace(th.shape[1]),
        )  # fmt: skip
        return th, yf, lam, act
    for k in range(1, steps + 1):
        qk = q_g * k / steps
        th, yf, lam, act = _ground_active_set(cp, w, th, yf, lam, act, qk * tau, qk, tol, iters, every_node, maxit)
    return th, yf, lam, act


def _kkt(cp: _ContactProblem, w, th, yf, lam, act, tau, q_g, tol) -> _Ground:
    """``_ground_kkt`` under the weight q_g: its first-order tests and the tridiagonal one compiled
    (ground_kernel.kkt_rows; lam's foot column set as _ground_kkt sets its copy's) when available,
    the designs that need the dense second-order test then by ``_ground_kkt`` itself."""
    from design.rod import ground_kernel

    if not (ground_kernel.AVAILABLE and _USE_KERNEL):
        return _ground_kkt(cp, w, th, yf, lam, act, q_g * tau, q_g, tol)
    p = th.shape[0]
    res, ok, pd = np.empty(p), np.empty(p, dtype=np.bool_), np.empty(p, dtype=np.bool_)
    ground_kernel.kkt_rows(
        np.ascontiguousarray(w, dtype=np.float64), th, yf, lam, act, np.ascontiguousarray(tau, dtype=np.float64),
        float(q_g), float(cp.q), float(cp.phi), float(cp.mesh.h), cp.mesh.kdiag, cp.inv_lump, float(tol),
        ground_kernel.workspace(th.shape[1]), res, ok, pd,
    )  # fmt: skip
    out = _Ground(
        theta=_full(th), y_foot=yf, lam=np.where(act, np.maximum(lam, 0.0), 0.0), converged=ok & pd, residual=res
    )
    dense = np.flatnonzero(ok & ~pd)
    if dense.size:
        o2 = _ground_kkt(cp, w[dense], th[dense], yf[dense], lam[dense], act[dense], q_g * tau, q_g, tol)
        out.converged[dense], out.residual[dense] = o2.converged, o2.residual
    return out


def _ground_kkt(cp, w, th, yf, lam, act, wt, q_g, tol) -> _Ground:
    """The constrained-equilibrium test of the ground model (float64): forces >= 0 (the loaded foot's
    to round-off, as it closes the balance), total ground force = weight, the scaled gradient of the
    Lagrangian <= tol, no node below the ground and every loaded node on it (CONTACT_TOL), and the
    Hessian positive definite on the tangent space of the loaded constraints (``_contact_kkt``)."""
    lam = lam.copy()
    seg, Y, g, diag, off, r, rY, _terms = _ground_state(cp, w, th, yf, lam, act, wt, q_g)
    s = 1.0 + abs(cp.q) + q_g
    r = r * (1.0 + abs(cp.q)) / s
    res = np.maximum(r, np.abs(rY) / s)
    force_ok = np.all(lam >= -_FORCE_ROUNDOFF * s, axis=1)
    lam = np.maximum(lam, 0.0)
    loaded = act & (lam > 0.0)
    pen = np.maximum(0.0, -np.min(Y, axis=1))
    lifted = np.max(np.where(loaded, np.abs(Y), 0.0), axis=1)
    ok = (res <= tol) & (pen <= CONTACT_TOL) & (lifted <= CONTACT_TOL) & force_ok
    ok &= np.all(np.isfinite(th), axis=1) & loaded.any(axis=1)
    ok = _stable(seg, loaded, diag, off, ok, foot=True)
    return _Ground(theta=_full(th), y_foot=yf, lam=np.where(act, lam, 0.0), converged=ok, residual=res)
