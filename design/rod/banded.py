"""Stacked linear algebra for a population: P tridiagonal systems tested for positive definiteness
in one LAPACK call, and the banded KKT systems of the contact solves (one dgbsv). (The free beam's
tridiagonal solves are in the compiled kernel, design/rod/kernel.py.)

The model, its numerics and measured figures: docs/rod-model.md.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.linalg import lapack

if TYPE_CHECKING:  # pragma: no cover
    from design.rod.contact import _Segments

_KL = 3  # half bandwidth of the interleaved (dy_k, V_k, dtheta_{k+1}) KKT system


def _lapack_pd(p: int, n: int, factor, info: int | None = None) -> tuple[np.ndarray, int]:
    """(ok, start): LAPACK's dpttrf (``factor(k)`` on blocks k.. -> info) stops at the first failing
    block, so it is restarted after each, a few times; blocks from ``start`` on are still undecided
    (start == p: all decided)."""
    ok = np.ones(p, dtype=bool)
    start = 0
    info = factor(0) if info is None else info
    for _ in range(8):
        if info == 0:
            return ok, p
        bad = start + (info - 1) // n
        ok[bad] = False
        start = bad + 1
        if start >= p:
            return ok, p
        info = factor(start)
    return ok, (p if info == 0 else start)


def _stack_offv(off: np.ndarray) -> np.ndarray:
    """Off-diagonal of P stacked tridiagonal blocks with per-entry couplings off (P, n-1)."""
    p, k = off.shape
    e = np.zeros((p, k + 1))
    e[:, :k] = off
    return e.ravel()[:-1]


def _tri_pd(diag: np.ndarray, off: np.ndarray) -> np.ndarray:
    """(P,) bool: is each tridiagonal block (diag (P, n), off (P, n-1)) positive definite?"""
    p, n = diag.shape
    ok, start = _lapack_pd(p, n, lambda k: lapack.dpttrf(diag[k:].ravel(), _stack_offv(off[k:]))[2])
    if start >= p:
        return ok
    diag, off = diag[start:], off[start:]
    piv = diag[:, 0].copy()
    good = piv > 0
    for i in range(1, diag.shape[1]):
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            piv = diag[:, i] - off[:, i - 1] ** 2 / piv
        good &= piv > 0
    ok[start:] = good
    return ok


def _kkt_band(
    diag: np.ndarray,
    off: np.ndarray,
    seg: _Segments,
    g: np.ndarray,
    cy: np.ndarray,
    cv: np.ndarray,
    ry: np.ndarray,
    foot: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """The band storage (transposed: Fortran order for LAPACK) and right-hand side of the contact
    Newton step interleaved per node as (dy_k, V_k, dth_{k+1}), k < n: the roller's whole system, the
    ground's but for its last row (``foot``: one more unknown, the foot's height, after them, which
    the last segment's rise moves too). Rows: theta_j: T dth + Fa_j V_j + Fb_{j-1} V_{j-1} = -g_j
    (T tridiagonal: diag, off); node i: cy_i dy_i + cv_i (V_i - V_{i-1}) = ry_i; segment k:
    dy_k - dy_{k+1} + Fa_k dth_k + Fb_k dth_{k+1} = 0 (the linearised rise)."""
    p, n = g.shape
    m = 3 * n + (1 if foot else 0)
    abt = np.zeros((p, m, 3 * _KL + 1))
    rhs = np.zeros((p, m))

    def put(r0: int, c0: int, k0: int, k1: int, val) -> None:
        """A[r0 + 3k, c0 + 3k] = val[:, k - k0] for k in k0..k1-1 (one band, strided)."""
        abt[:, c0 + 3 * k0 : c0 + 3 * k1 : 3, 2 * _KL + r0 - c0] = val

    # node rows (dy_k): cy dy_k + cv V_k - cv V_{k-1}
    put(0, 0, 0, n, cy)
    put(0, 1, 0, n, cv)
    put(0, -2, 1, n, -cv[:, 1:])
    rhs[:, 0 : 3 * n : 3] = ry
    # segment rows (V_k): dy_k - dy_{k+1} + Fa_k dth_k + Fb_k dth_{k+1}
    put(1, 0, 0, n, 1.0)
    put(1, 3, 0, n if foot else n - 1, -1.0)
    put(1, -1, 1, n, seg.Fa[:, 1:])
    put(1, 2, 0, n, seg.Fb)
    # theta rows (dth_{k+1}): tridiagonal T plus Fa_{k+1} V_{k+1} + Fb_k V_k
    put(2, 2, 0, n, diag)
    put(2, -1, 1, n, off)
    put(2, 5, 0, n - 1, off)
    put(2, 1, 0, n, seg.Fb)
    put(2, 4, 0, n - 1, seg.Fa[:, 1:])
    rhs[:, 2 : 3 * n : 3] = -g
    return abt, rhs


def _band_solve(abt: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """The whole batch of banded systems in one LAPACK dgbsv; (P, m) solutions (NaN if singular)."""
    p, m = rhs.shape
    _lu, _piv, x, info = lapack.dgbsv(
        _KL, _KL, abt.reshape(p * m, 3 * _KL + 1).T, rhs.reshape(-1, 1), overwrite_ab=1, overwrite_b=1
    )
    if info != 0:  # pragma: no cover - singular only for degenerate active sets (dependent rows)
        x = np.full((p * m, 1), np.nan)
    return x.reshape(p, m)


def _kkt_step(
    diag: np.ndarray,
    off: np.ndarray,
    seg: _Segments,
    g: np.ndarray,
    cy: np.ndarray,
    cv: np.ndarray,
    ry: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Newton step of the roller's contact problem for all rows at once, in O(N) per design: the
    heights' increments dy_k and the shear multipliers V_k join dtheta, so the symmetric indefinite
    KKT matrix is banded (3 + 3) and the whole batch is one LAPACK dgbsv (``_kkt_band``). Node rows:
    penalty: cy = 1, cv = 1/rho, ry = 0 on the penalised nodes; exact contact: cy = 1, cv = 0,
    ry = -y_i; free: cy = 0, cv = 1, ry = 0. Returns (dtheta (P, n), V (P, n)); V is the change of
    the shear Lam (so of the forces, by jumps)."""
    x = _band_solve(*_kkt_band(diag, off, seg, g, cy, cv, ry, foot=False))
    return x[:, 2::3], x[:, 1::3]


def _kkt_step_ground(
    diag: np.ndarray,
    off: np.ndarray,
    seg: _Segments,
    g: np.ndarray,
    act: np.ndarray,
    Y: np.ndarray,
    rY: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The active-set Newton step of the ground model, all rows at once: ``_kkt_step``'s banded system
    with one more unknown, the foot's height increment dy_n. Its row: loaded foot, dy_n = -Y_n; lifted
    foot, the balance of the free height, -V_{n-1} = -rY (rY = q_g - sum lam: total ground force =
    weight). act (P, N) loaded nodes, Y (P, N) heights above the ground. Returns (dtheta (P, n),
    dY_foot (P,), dlam (P, N))."""
    p, n = g.shape
    cy = act[:, :n].astype(float)
    abt, rhs = _kkt_band(diag, off, seg, g, cy, 1.0 - cy, np.where(act[:, :n], -Y[:, :n], 0.0), foot=True)
    foot = act[:, n]
    abt[:, 3 * n, 2 * _KL] = foot.astype(float)  # A[3n, 3n]
    abt[:, 3 * n - 2, 2 * _KL + 2] = np.where(foot, 0.0, -1.0)  # A[3n, 3n - 2]
    rhs[:, 3 * n] = np.where(foot, -Y[:, n], -rY)
    x = _band_solve(abt, rhs)
    v = x[:, 1 : 3 * n : 3]
    dlam = np.zeros((p, n + 1))
    dlam[:, :n] = np.where(act[:, :n], np.diff(v, axis=1, prepend=0.0), 0.0)
    dlam[:, n] = np.where(foot, rY - v[:, -1], 0.0)
    return x[:, 2 : 3 * n : 3], x[:, 3 * n], dlam
