"""What the inchworm's two contact solvers (roller.py, ground.py) share: the exact segment rises and
their derivatives, the Lagrangian, the active-set bookkeeping and the solution's contact fields.

The model, its numerics and measured figures: docs/rod-model.md.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

from design.rod.banded import _stack_offv, _tri_pd
from design.rod.free import _TRUST_RAD, _Mesh
from design.rod.problem import RodProblem, RodSolution

CONTACT_TOL = 1e-9  # penetration, and height of a loaded node, allowed at a contact solution (/ L)
_RHO = 1e6  # augmented-Lagrangian penalty (dimensionless: EI/L^3 per unit of y/L)
_AS_LOOSE = 1e-5  # gradient and |y_A| at which the active set is updated
_SCHUR_MAX = 8  # active sets up to this size take the Schur-complement step (else the banded one)
_CONTACT_CHUNK = 512  # designs per contact batch (bounds the (P, n, k) Schur arrays)


def _sinc_and_derivatives(d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """S(d) = sin d / d and its first two derivatives; Taylor series where |d| is small (no 0/0)."""
    small = np.abs(d) < 0.05
    z = d * d
    s_s = 1.0 + z * (-1.0 / 6.0 + z * (1.0 / 120.0 - z * (1.0 / 5040.0)))  # Horner
    s1_s = d * (-1.0 / 3.0 + z * (1.0 / 30.0 + z * (-1.0 / 840.0 + z * (1.0 / 45360.0))))
    s2_s = -1.0 / 3.0 + z * (1.0 / 10.0 + z * (-1.0 / 168.0 + z * (1.0 / 6480.0)))
    if small.all():  # the common case on a fine mesh: the series only (the same values)
        return s_s, s1_s, s2_s
    ds = np.where(small, 1.0, d)
    sn, cs = np.sin(ds), np.cos(ds)
    s_c = sn / ds
    s1_c = (ds * cs - sn) / (ds * ds)
    s2_c = -s_c - 2.0 * s1_c / ds  # from (d S)'' = -d S
    return np.where(small, s_s, s_c), np.where(small, s1_s, s1_c), np.where(small, s2_s, s2_c)


class _Segments:
    """Per segment k (nodes k, k+1) of a piecewise-linear theta (P, N), theta_0 = 0: its rise
    F_k = h int_0^1 sin(theta_k + t (theta_{k+1} - theta_k)) dt = h sin(mid) sinc(half difference)
    (exact: the integral ``_centreline`` sums) and its derivatives in (a, b) = (theta_k, theta_{k+1})."""

    def __init__(self, theta: np.ndarray, h: float, derivatives: bool = True) -> None:
        a, b = theta[:, :-1], theta[:, 1:]
        m = 0.5 * (a + b)
        if not derivatives:  # the rises only (heights), as ``_centreline`` integrates them
            self.F = h * np.sin(m) * np.sinc((b - a) / (2.0 * np.pi))
            return
        S, S1, S2 = _sinc_and_derivatives(0.5 * (b - a))
        sm, cm = np.sin(m), np.cos(m)
        cs, ss1 = cm * S, sm * S1  # the products each derivative shares, formed once
        ss = sm * S
        self.F = h * ss
        self.Fa = (0.5 * h) * (cs - ss1)
        self.Fb = (0.5 * h) * (cs + ss1)
        t = sm * S2
        t -= ss  # sm (S2 - S)
        u = cm * S1
        u *= 2.0
        self.Faa = (0.25 * h) * (t - u)
        self.Fbb = (0.25 * h) * (t + u)
        self.Fab = (-0.25 * h) * (ss + sm * S2)

    def heights(self) -> np.ndarray:
        """(P, N-1) heights of nodes 0..N-2 above the foot: y_i = -sum_{k >= i} F_k (y_{N-1} = 0)."""
        return -np.cumsum(self.F[:, ::-1], axis=1)[:, ::-1]

    def lagrangian_terms(self, lam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Gradient (P, n), Hessian diagonal (P, n) and off-diagonal (P, n-1) over the free nodes of
        -sum_i lam_i y_i = sum_k Lam_k F_k, Lam_k = sum_{i <= k} lam_i: tridiagonal in theta."""
        cum = np.cumsum(lam, axis=1)  # Lam_k (the shear force), segments k = 0..N-2
        grad = cum * self.Fb
        grad[:, :-1] += cum[:, 1:] * self.Fa[:, 1:]
        diag = cum * self.Fbb
        diag[:, :-1] += cum[:, 1:] * self.Faa[:, 1:]
        return grad, diag, cum[:, 1:] * self.Fab[:, 1:]


def _full(t: np.ndarray) -> np.ndarray:
    return np.concatenate([np.zeros((t.shape[0], 1), dtype=t.dtype), t], axis=1)


class _ContactProblem:
    """Energy, heights, gradient and tridiagonal Hessian of the inchworm's contact problem; the
    augmented Lagrangian Phi = U + 1/(2 rho) sum_i (max(0, mu_i - rho y_i)^2 - mu_i^2) of phase 1."""

    def __init__(self, mesh: _Mesh, q: float, phi: float) -> None:
        self.mesh, self.q, self.phi = mesh, q, phi
        self.inv_lump = (1.0 / mesh.lump) / (1.0 + abs(q))

    def al(self, th: np.ndarray, w: np.ndarray, mu: np.ndarray, derivatives: bool = True):
        """(Phi, segments, heights, multipliers max(0, mu - rho y)) at the free angles th (P, n)."""
        seg = _Segments(_full(th), self.mesh.h, derivatives)
        y = seg.heights()
        lam = np.maximum(0.0, mu - _RHO * y)
        e = self.mesh.energy(th, w, self.q, np.sin(th - self.phi), np.cos(th - self.phi))
        e += (np.einsum("ij,ij->i", lam, lam) - np.einsum("ij,ij->i", mu, mu)) / (2.0 * _RHO)
        return e, seg, y, lam

    def energy_terms(self, th: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The parts of the Lagrangian's gradient and Hessian diagonal that do not depend on the
        forces (elastic + magnetic): kept while only the forces change (the same sums, in order)."""
        return (
            self.mesh.kmul(th) + self.q * w * np.sin(th - self.phi),
            self.mesh.kdiag + self.q * w * np.cos(th - self.phi),
        )

    def lagrangian(self, th: np.ndarray, w: np.ndarray, seg: _Segments, lam: np.ndarray, terms=None):
        """Gradient of U - lam.y, the tridiagonal Hessian of it (diag, off) and its scaled max norm;
        ``terms``: ``energy_terms(th, w)`` if known."""
        gl, dl, ol = seg.lagrangian_terms(lam)
        g0, d0 = self.energy_terms(th, w) if terms is None else terms
        g = g0 + gl
        diag = d0 + dl
        return g, diag, ol - 1.0 / self.mesh.h, np.max(np.abs(g) * self.inv_lump, axis=1)


def _release_worst(
    active: np.ndarray, dropped: np.ndarray, lam: np.ndarray, neg: np.ndarray, has_neg: np.ndarray
) -> np.ndarray:
    """Active-set step, in place: in each design with a negative contact force release the most
    negative one (out of the set, marked dropped, force 0); returns those designs' rows."""
    rows = np.flatnonzero(has_neg)
    worst = np.argmin(np.where(neg[rows], lam[rows], np.inf), axis=1)
    active[rows, worst] = False
    dropped[rows, worst] = True
    lam[rows, worst] = 0.0
    return rows


def _contact_solution(
    problem: RodProblem,
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    lam: np.ndarray,
    conv: np.ndarray,
    iters: np.ndarray,
    res: np.ndarray,
    ground: np.ndarray,
) -> RodSolution:
    """An inchworm RodSolution with its contact fields: nodes on the ground, forces in N from the
    dimensionless multipliers ``lam``, and the length of the segments lying on the ground."""
    L, nn = problem.length_m, theta.shape[1]
    seg_on = ground[:, 1:] & ground[:, :-1]
    force = lam * (problem.bending_stiffness_N_m2 / L**2)
    return RodSolution(
        x_m=x,
        y_m=y,
        theta_rad=theta,
        tip_angle_rad=theta[:, -1].copy(),
        converged=conv,
        iterations=iters,
        residual=res,
        ground_nodes=ground,
        contact_force_N=force,
        contact_length_m=seg_on.sum(axis=1) * (L / (nn - 1)),
        contact_total_N=force.sum(axis=1),
    )


def _seg_rows(seg: _Segments, rows: np.ndarray) -> _Segments:
    out = _Segments.__new__(_Segments)
    for name in ("F", "Fa", "Fb", "Faa", "Fbb", "Fab"):
        setattr(out, name, getattr(seg, name)[rows])
    return out


def _schur_columns(
    diag: np.ndarray, off: np.ndarray, seg: _Segments, g: np.ndarray, act: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """The shared half of the Schur-complement steps (roller and ground): the loaded nodes of ``act``
    (P, n) or, with the foot, (P, n + 1), first and padded to k (order, use); U (P, n, k) their height
    gradients d y_i / d theta (the foot's column is zero); and T^{-1} [-g, U] in one multi-right-hand-side
    dptsv, as (T^{-1} (-g) (P, n), T^{-1} U (P, n, k)). None when T is not positive definite."""
    p, n = g.shape
    order = np.argsort(~act, axis=1, kind="stable")[:, :k]  # the loaded nodes first, padded
    use = np.arange(k)[None, :] < act.sum(axis=1)[:, None]  # (the loaded ones come first)
    gj = seg.Fb.copy()  # d(sum of rises from node i on)/d theta_j for j > i: Fa_j + Fb_{j-1}
    gj[:, :-1] += seg.Fa[:, 1:]
    rhs = np.empty((p, n, k + 1))
    rhs[:, :, 0] = -g
    U = rhs[:, :, 1:]  # (P, n, k): columns d y_i / d theta, written in place
    below = np.arange(1, n + 1)[None, :, None] > order[:, None, :]
    np.multiply(-gj[:, :, None], below & use[:, None, :], out=U)
    pp, aa = np.nonzero(use & (order > 0) & (order < n))  # d y_i / d theta_i (the foot has none)
    ii = order[pp, aa]
    U[pp, ii - 1, aa] = -seg.Fa[pp, ii]
    _d, _e, x, info = lapack.dptsv(diag.ravel(), _stack_offv(off), rhs.reshape(p * n, k + 1))
    if info != 0:
        return None
    x = x.reshape(p, n, k + 1)
    return order, use, U, x[:, :, 0], x[:, :, 1:]


def _dip_bottoms(y: np.ndarray, foot_height: float = 0.0) -> np.ndarray:
    """(P, K) bool: nodes below the ground (by more than CONTACT_TOL) that are the lowest of their dip
    (a local minimum of y). The roller's y (P, N-1) stops before the foot, at 0 on the roller
    (``foot_height`` 0); the ground's (P, N) includes the foot (``foot_height`` inf: nothing beyond)."""
    ext = np.concatenate([np.full((y.shape[0], 1), np.inf), y, np.full((y.shape[0], 1), foot_height)], axis=1)
    return (y < -CONTACT_TOL) & (y <= ext[:, :-2]) & (y <= ext[:, 2:])


def _trust_scale(dth: np.ndarray) -> np.ndarray:
    """(P,) factors <= 1 that cap each design's step at max |dtheta| = _TRUST_RAD."""
    smax = np.max(np.abs(dth), axis=1)
    return np.minimum(1.0, _TRUST_RAD / np.maximum(smax, 1e-300))


def _active_set_step(
    diag, off, seg: _Segments, act: np.ndarray, args: tuple, like: tuple, schur, banded
) -> tuple:
    """The active-set Newton step of every design, as arrays shaped like ``like``: by the Schur
    complement, ``schur(diag, off, segments, *args)`` on those rows (None: not applicable), where the
    tridiagonal T is positive definite and the loaded set small, else by the banded KKT solve,
    ``banded(...)`` with the same arguments on the other rows (``args``: per-design arrays)."""
    sc = _tri_pd(diag, off) & (act.sum(axis=1) <= _SCHUR_MAX)
    if sc.all():  # every row by the Schur complement: no row copies
        step = schur(diag, off, seg, *args)
        if step is not None:
            return tuple(step)
    out = tuple(np.zeros_like(a) for a in like)
    step = None
    if sc.any() and not sc.all():  # (all of them: just failed)
        step = schur(diag[sc], off[sc], _seg_rows(seg, sc), *(a[sc] for a in args))
    if step is None:
        sc[:] = False
    else:
        for o, s in zip(out, step):
            o[sc] = s
    bd = ~sc
    if bd.any():
        for o, s in zip(out, banded(diag[bd], off[bd], _seg_rows(seg, bd), *(a[bd] for a in args))):
            o[bd] = s
    return out


def _stable(seg: _Segments, loaded: np.ndarray, diag, off, ok: np.ndarray, foot: bool) -> np.ndarray:
    """``ok`` where the Hessian of the Lagrangian is positive definite on the tangent space of the
    loaded constraints: the tridiagonal Hessian being positive definite suffices; where it is not,
    the reduced Hessian is tested densely (``_reduced_hessian_pd``)."""
    pd = _tri_pd(diag, off)
    for r in np.flatnonzero(ok & ~pd):
        pd[r] = _reduced_hessian_pd(seg, loaded[r], diag[r], off[r], r, foot)
    return ok & pd


def _reduced_hessian_pd(seg: _Segments, loaded: np.ndarray, diag, off, r: int, foot: bool) -> bool:
    """Dense second-order test for design r: Z^T H Z positive definite, Z an orthonormal basis of the
    null space of the loaded nodes' constraint gradients. Roller: the unknowns theta_1..n, the
    constraints y_i(theta) = 0; ground (``foot``): the foot height one more unknown (no curvature),
    the constraints Y_i = y_foot + y_i(theta) = 0. Z from the Householder QR of J^T (its reflectors
    applied to H elementwise), the test a Cholesky factorisation: no level-3 BLAS, whose threads cost
    30-500x on these 100 x 100 matrices on a loaded machine (docs/rod-model.md, Speed); the SVD and
    eigenvalues of the first version remain for a rank-deficient J."""
    n = diag.size
    size = n + 1 if foot else n
    H = np.zeros((size, size))
    k_ = np.arange(n)
    H[k_, k_] = diag
    H[k_[:-1], k_[1:]] = off
    H[k_[1:], k_[:-1]] = off
    nodes = np.flatnonzero(loaded)
    if nodes.size == 0:  # the roller's unloaded design: the whole space
        return _chol_pd(H)
    g = seg.Fb[r].copy()
    g[:-1] += seg.Fa[r, 1:]
    j = np.arange(1, n + 1)[None, :]
    J = np.zeros((nodes.size, size))
    J[:, :n] = np.where(j > nodes[:, None], -g[None, :], 0.0)
    inner = (nodes > 0) & (nodes < n)
    J[np.flatnonzero(inner), nodes[inner] - 1] = -seg.Fa[r, nodes[inner]]
    if foot:
        J[:, n] = 1.0
    k = nodes.size
    if k < size:
        hq, tau = np.linalg.qr(J.T, mode="raw")  # LAPACK geqrf: unblocked for these few columns
        rdiag = np.abs(np.diagonal(hq))  # |R_jj| (hq is R^T below... stored transposed)
        if np.all(rdiag > 1e-10 * max(1.0, float(rdiag.max()))):
            for c in range(k):  # H <- (I - tau v v^T) H (I - tau v v^T), v the c-th reflector
                v = np.zeros(size)
                v[c] = 1.0
                v[c + 1 :] = hq[c, c + 1 :]
                hv = (H * v).sum(axis=1) * tau[c]
                vhv = float(v @ hv)
                H -= np.multiply.outer(v, hv) + np.multiply.outer(hv, v) - (tau[c] * vhv) * np.multiply.outer(v, v)
            return _chol_pd(H[k:, k:])
    _u, sv, vt = np.linalg.svd(J, full_matrices=True)  # rank-deficient J (or no null space)
    rank = int(np.sum(sv > 1e-12 * max(1.0, sv[0])))
    Z = vt[rank:].T
    return Z.shape[1] == 0 or bool(np.linalg.eigvalsh(Z.T @ H @ Z)[0] > 0.0)


def _chol_pd(a: np.ndarray) -> bool:
    """Is the symmetric matrix a positive definite (its Cholesky factorisation exists)?"""
    if a.size == 0:
        return True
    try:
        np.linalg.cholesky(a)
    except np.linalg.LinAlgError:
        return False
    return True
