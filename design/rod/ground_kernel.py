"""The ground model's active-set Newton compiled (numba), design by design: the iteration of
``ground._ground_active_set`` (same tests, same steps, same order of operations where it matters), run
as one loop per design instead of one numpy pass per iteration over the batch, whose cost on the few
designs of the polish and the weight ramp was per-call overhead. ``AVAILABLE`` is False without numba
(or with NUMBA_DISABLE_JIT): ground.py then runs its numpy iteration. One difference by design: an
exactly singular Schur system sends only its own design to the banded step (numpy: the whole batch).

The model, its numerics and measured figures: docs/rod-model.md (Speed).
"""

from __future__ import annotations

import math

import numpy as np

from design.rod.banded import _KL  # half bandwidth of the interleaved KKT system
from design.rod.contact import _AS_LOOSE, _SCHUR_MAX, CONTACT_TOL
from design.rod.free import _TRUST_RAD
from design.rod.ground import _FORCE_ROUNDOFF

try:  # numba is a dependency; without it (or with the JIT disabled) ground.py uses numpy
    import numba
    from numba.core import config as _nb_config

    AVAILABLE = not _nb_config.DISABLE_JIT
except ImportError:  # pragma: no cover - numba is installed with voxfab
    numba = None
    AVAILABLE = False

_LDAB = 3 * _KL + 1  # band storage rows with LU fill-in (LAPACK dgbtrf: 2 kl + ku + 1)


def _jit(fn):
    """njit with an on-disk cache; without a writable cache location, compiled per process."""
    if not AVAILABLE:
        return fn
    try:
        return numba.njit(cache=True, error_model="numpy")(fn)
    except RuntimeError:  # pragma: no cover - no cache locator (read-only tree and home)
        return numba.njit(error_model="numpy")(fn)


@_jit
def _pairwise_sum(a, n):  # pragma: no cover - compiled
    """sum(a[:n]) in numpy's order up to 128 terms (np.sum's eight partial sums: the same round-off);
    longer ones with the same eight partial sums (numpy splits them in halves first: round-off)."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[i]
        return res
    r0, r1, r2, r3, r4, r5, r6, r7 = a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7]
    i = 8
    while i < n - (n % 8):
        r0 += a[i]
        r1 += a[i + 1]
        r2 += a[i + 2]
        r3 += a[i + 3]
        r4 += a[i + 4]
        r5 += a[i + 5]
        r6 += a[i + 6]
        r7 += a[i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[i]
        i += 1
    return res


@_jit
def _segments(th, h, F, Fa, Fb, Faa, Fbb, Fab):  # pragma: no cover - compiled
    """contact._Segments of (0, th): each segment's rise and its derivatives (the same formulas)."""
    for k in range(th.size):
        a = 0.0 if k == 0 else th[k - 1]
        b = th[k]
        m = 0.5 * (a + b)
        d = 0.5 * (b - a)
        if abs(d) < 0.05:
            z = d * d
            S = 1.0 + z * (-1.0 / 6.0 + z * (1.0 / 120.0 - z * (1.0 / 5040.0)))
            S1 = d * (-1.0 / 3.0 + z * (1.0 / 30.0 + z * (-1.0 / 840.0 + z * (1.0 / 45360.0))))
            S2 = -1.0 / 3.0 + z * (1.0 / 10.0 + z * (-1.0 / 168.0 + z * (1.0 / 6480.0)))
        else:
            sn, cd = math.sin(d), math.cos(d)
            S = sn / d
            S1 = (d * cd - sn) / (d * d)
            S2 = -S - 2.0 * S1 / d
        sm, cm = math.sin(m), math.cos(m)
        cs, ss1, ss = cm * S, sm * S1, sm * S
        F[k] = h * ss
        Fa[k] = (0.5 * h) * (cs - ss1)
        Fb[k] = (0.5 * h) * (cs + ss1)
        t = sm * S2 - ss
        u = cm * S1 * 2.0
        Faa[k] = (0.25 * h) * (t - u)
        Fbb[k] = (0.25 * h) * (t + u)
        Fab[k] = (-0.25 * h) * (ss + sm * S2)


@_jit
def _lagrangian(th, L, wt, Fa, Fb, Faa, Fbb, Fab, g0, d0, h, inv_lump, G, diag, off, cum):  # pragma: no cover
    """contact._ContactProblem.lagrangian with the net forces L - wt: gradient G, Hessian (diag, off);
    returns the scaled max norm of G."""
    n = th.size
    c = 0.0
    for k in range(n):
        c += L[k] - wt[k]
        cum[k] = c
    r = 0.0
    for k in range(n):
        gk = cum[k] * Fb[k]
        dk = cum[k] * Fbb[k]
        if k < n - 1:
            gk += cum[k + 1] * Fa[k + 1]
            dk += cum[k + 1] * Faa[k + 1]
            off[k] = cum[k + 1] * Fab[k + 1] - 1.0 / h
        G[k] = g0[k] + gk
        diag[k] = d0[k] + dk
        v = abs(G[k]) * inv_lump[k]
        if v > r or v != v:  # (np.max: NaN sticks)
            r = v
    return r


@_jit
def _tri_factor(diag, off, d, e):  # pragma: no cover - compiled
    """LAPACK dpttrf's L D L^T of the tridiagonal (diag, off) into (d, e); False if not positive
    definite (a pivot <= 0, as dpttrf tests)."""
    n = diag.size
    for i in range(n):
        d[i] = diag[i]
    for i in range(n - 1):
        e[i] = off[i]
    for i in range(n - 1):
        if d[i] <= 0.0:
            return False
        ei = e[i]
        e[i] = ei / d[i]
        d[i + 1] = d[i + 1] - e[i] * ei
    return not d[n - 1] <= 0.0


@_jit
def _tri_solve(d, e, B, c):  # pragma: no cover - compiled
    """LAPACK dptts2 on the rows B[:c] at once: each solves L D L^T x = b in place, with dptts2's
    operations (the same values); the rows side by side, so their division chains overlap."""
    n = d.size
    for i in range(1, n):
        for j in range(c):
            B[j, i] = B[j, i] - B[j, i - 1] * e[i - 1]
    for j in range(c):
        B[j, n - 1] = B[j, n - 1] / d[n - 1]
    for i in range(n - 2, -1, -1):
        for j in range(c):
            B[j, i] = B[j, i] / d[i] - B[j, i + 1] * e[i]


@_jit
def _dense_solve(S, b, m):  # pragma: no cover - compiled
    """Gaussian elimination with partial pivoting on S[:m, :m] x = b[:m], in place (b <- x); False
    if a pivot is exactly zero (numpy.linalg.solve's LinAlgError)."""
    for j in range(m):
        p = j
        best = abs(S[j, j])
        for i in range(j + 1, m):
            if abs(S[i, j]) > best:
                best, p = abs(S[i, j]), i
        if best == 0.0:
            return False
        if p != j:
            for c in range(m):
                S[j, c], S[p, c] = S[p, c], S[j, c]
            b[j], b[p] = b[p], b[j]
        for i in range(j + 1, m):
            f = S[i, j] / S[j, j]
            if f != 0.0:
                for c in range(j + 1, m):
                    S[i, c] -= f * S[j, c]
                b[i] -= f * b[j]
    for j in range(m - 1, -1, -1):
        s = b[j]
        for c in range(j + 1, m):
            s -= S[j, c] * b[c]
        b[j] = s / S[j, j]
    return True


@_jit
def _schur_step(dd, ee, G, Fa, Fb, AA, Y, rY, dth, dl, U, X, S, bs, order):  # pragma: no cover
    """ground._schur_step_ground for one design, T's factorisation (dd, ee) known: U = d Y_A / d theta
    (the foot's column zero), X = T^{-1} [-g, U], then [U^T X_U, 1; 1^T, 0] [dlam_A; dY_foot] =
    [-Y_A - U^T X_g; rY]. Fills dth (n), dl (N); returns (ok, dY_foot), ok False where
    numpy.linalg.solve would raise (an exactly singular system)."""
    n = G.size
    k = 0
    for i in range(n + 1):
        if AA[i]:
            order[k] = i
            k += 1
    for j in range(n):
        X[0, j] = -G[j]
    for a in range(k):
        i = order[a]
        for j in range(n):
            if j + 1 > i:
                U[a, j] = -(Fb[j] + Fa[j + 1]) if j < n - 1 else -Fb[j]
            else:
                U[a, j] = 0.0
        if 0 < i < n:
            U[a, i - 1] = -Fa[i]
        for j in range(n):
            X[a + 1, j] = U[a, j]
    _tri_solve(dd, ee, X, k + 1)
    for a in range(k):
        for b in range(k):
            s = 0.0
            for j in range(n):
                s += U[a, j] * X[b + 1, j]
            S[a, b] = s
        S[a, k] = 1.0  # d Y_i / d y_foot = 1
        S[k, a] = 1.0  # the sum of the force changes
        s = 0.0
        for j in range(n):
            s += U[a, j] * X[0, j]
        bs[a] = -Y[order[a]] - s
    S[k, k] = 0.0
    bs[k] = rY
    if not _dense_solve(S, bs, k + 1):
        return False, 0.0
    for j in range(n):
        s = 0.0
        for a in range(k):
            s += X[a + 1, j] * bs[a]
        dth[j] = X[0, j] + s
    for i in range(n + 1):
        dl[i] = 0.0
    for a in range(k):
        dl[order[a]] = bs[a]
    return True, bs[k]


@_jit
def _band_lu_solve(ab, b, ipiv, m):  # pragma: no cover - compiled
    """LAPACK dgbtf2 + dgbtrs (kl = ku = _KL, partial pivoting) on the band ab (m, _LDAB), column j's
    A(i, j) at ab[j, 2 kl + i - j]; b <- the solution. False if a pivot is exactly zero (dgbsv's
    info > 0)."""
    kl = _KL
    ku = _KL
    kv = ku + kl
    ju = 0
    ok = True
    for j in range(m):
        km = min(kl, m - 1 - j)
        jp = 0
        best = abs(ab[j, kv])
        for t in range(1, km + 1):
            if abs(ab[j, kv + t]) > best:
                best = abs(ab[j, kv + t])
                jp = t
        ipiv[j] = j + jp
        if ab[j, kv + jp] != 0.0:
            ju = max(ju, min(j + ku + jp, m - 1))
            if jp != 0:
                for c in range(j, ju + 1):
                    r0, r1 = kv + j - c, kv + j + jp - c
                    ab[c, r0], ab[c, r1] = ab[c, r1], ab[c, r0]
            if km > 0:
                rp = 1.0 / ab[j, kv]
                for t in range(1, km + 1):
                    ab[j, kv + t] *= rp
                for c in range(j + 1, ju + 1):
                    y = ab[c, kv + j - c]
                    if y != 0.0:
                        for t in range(1, km + 1):
                            ab[c, kv + j + t - c] -= ab[j, kv + t] * y
        else:
            ok = False
    if not ok:
        return False
    for j in range(m - 1):
        lm = min(kl, m - 1 - j)
        piv = ipiv[j]
        if piv != j:
            b[piv], b[j] = b[j], b[piv]
        bj = b[j]
        if bj != 0.0:
            for t in range(1, lm + 1):
                b[j + t] -= ab[j, kv + t] * bj
    for j in range(m - 1, -1, -1):
        if b[j] != 0.0:
            b[j] = b[j] / ab[j, kv]
            temp = b[j]
            for i in range(j - 1, max(0, j - kv) - 1, -1):
                b[i] -= temp * ab[j, kv + i - j]
    return True


@_jit
def _band_step(diag, off, Fa, Fb, G, AA, Y, rY, dth, dl, ab, rhs, ipiv):  # pragma: no cover
    """banded._kkt_step_ground for one design: the interleaved (dy_k, V_k, dth_{k+1}) KKT system and
    the foot's row (banded._kkt_band's entries), solved by banded LU. Fills dth, dl; returns dY_foot."""
    n = G.size
    m = 3 * n + 1
    kv = 2 * _KL
    ab[:m, :] = 0.0
    for k in range(n):
        cy = 1.0 if AA[k] else 0.0
        cv = 1.0 - cy
        ab[3 * k, kv] = cy  # node row 3k: cy dy_k + cv V_k - cv V_{k-1} = ry_k
        ab[3 * k + 1, kv - 1] = cv
        if k >= 1:
            ab[3 * k - 2, kv + 2] = -cv
        rhs[3 * k] = -Y[k] if AA[k] else 0.0
        ab[3 * k, kv + 1] = 1.0  # segment row 3k+1: dy_k - dy_{k+1} + Fa_k dth_k + Fb_k dth_{k+1}
        ab[3 * k + 3, kv - 2] = -1.0
        if k >= 1:
            ab[3 * k - 1, kv + 2] = Fa[k]
        ab[3 * k + 2, kv - 1] = Fb[k]
        ab[3 * k + 2, kv] = diag[k]  # theta row 3k+2: T dth + Fa_{k+1} V_{k+1} + Fb_k V_k = -g
        if k >= 1:
            ab[3 * k - 1, kv + 3] = off[k - 1]
        if k <= n - 2:
            ab[3 * k + 5, kv - 3] = off[k]
            ab[3 * k + 4, kv - 2] = Fa[k + 1]
        ab[3 * k + 1, kv + 1] = Fb[k]
        rhs[3 * k + 1] = 0.0
        rhs[3 * k + 2] = -G[k]
    foot = AA[n]
    ab[3 * n, kv] = 1.0 if foot else 0.0  # the foot: loaded, dy_n = -Y_n; lifted, -V_{n-1} = -rY
    ab[3 * n - 2, kv + 2] = 0.0 if foot else -1.0
    rhs[3 * n] = -Y[n] if foot else -rY
    if not _band_lu_solve(ab, rhs, ipiv, m):
        for i in range(m):
            rhs[i] = np.nan
    prev = 0.0
    for k in range(n):
        v = rhs[3 * k + 1]
        dth[k] = rhs[3 * k + 2]
        dl[k] = v - prev if AA[k] else 0.0
        prev = v
    dl[n] = rY - prev if foot else 0.0
    return rhs[3 * n]


# rows of the per-design float workspaces (active_set_rows allocates them once per call): wk (., n)
# over the free angles, wN (., N) over the nodes
_F, _FA, _FB, _FAA, _FBB, _FAB, _G0, _D0, _G, _DIAG, _OFF, _CUM, _DD, _EE, _DTH = range(15)
_Y, _DL, _WT = range(3)


@_jit
def _state(T, YF, L, AA, w, wt, q_g, q, phi, h, kdiag, inv_lump, wk, Y):  # pragma: no cover
    """ground._ground_state for one design into the workspace wk (segments, heights, force-free
    terms, gradient, Hessian): returns (scaled max norm of the gradient, rY)."""
    n = T.size
    g0, d0 = wk[_G0], wk[_D0]
    _segments(T, h, wk[_F], wk[_FA], wk[_FB], wk[_FAA], wk[_FBB], wk[_FAB])
    c = 0.0
    for i in range(n - 1, -1, -1):
        c += wk[_F, i]
        Y[i] = -c + YF
    Y[n] = 0.0 + YF
    L[n] = q_g - _pairwise_sum(L, n) if AA[n] else 0.0
    inv_h = 1.0 / h
    for i in range(n):
        di = T[i] - (T[i - 1] if i > 0 else 0.0)
        kg = di - (T[i + 1] - T[i]) if i < n - 1 else di
        qw = q * w[i]
        g0[i] = kg * inv_h + qw * math.sin(T[i] - phi)
        d0[i] = kdiag[i] + qw * math.cos(T[i] - phi)
    r = _lagrangian(
        T, L, wt, wk[_FA], wk[_FB], wk[_FAA], wk[_FBB], wk[_FAB], wk[_G0], wk[_D0], h, inv_lump,
        wk[_G], wk[_DIAG], wk[_OFF], wk[_CUM],
    )  # fmt: skip
    return r, q_g - _pairwise_sum(L, n + 1)


@_jit
def _finite(x, big):  # pragma: no cover - compiled
    """numpy.nan_to_num of one value."""
    if x != x:
        return 0.0
    if x > big:
        return big
    if x < -big:
        return -big
    return x


def workspace(n: int) -> tuple:
    """The buffers ``active_set_rows`` works in, for n free nodes (allocated by the caller: numba then
    compiles no allocation)."""
    nn, m, k = n + 1, 3 * n + 1, _SCHUR_MAX
    return (
        np.zeros((_DTH + 1, n)), np.zeros((_WT + 1, nn)), np.zeros((2, nn), np.bool_),  # (added, dropped)
        np.zeros((k, n)), np.zeros((k + 1, n)), np.zeros((k + 1, k + 1)),  # Schur: U, T^-1 [-g, U], S
        np.zeros((m, _LDAB)), np.zeros(m), np.zeros((2, m), np.int64),  # band; loaded nodes' order, pivots
    )  # fmt: skip


@_jit
def active_set_rows(w, th, yf, lam, act, tau, q_g, steps, q, phi, h, kdiag, inv_lump, tol, every_node, maxit, iters, ws):
    # pragma: no cover - compiled
    """Each design (row) through ``steps`` weight steps q_g k / steps, each by ground._ground_active_set's
    iteration (ground._ground_solve's loop), in place on th (P, n), yf (P,), lam (P, N), act (P, N);
    the steps taken added to iters (P,). ws: ``workspace(n)``. (One function, not one per design:
    numba re-optimises a callee in every caller, so each level of calls adds to the compile time.)"""
    wk, wN, flags, U, X, S, ab, bm, iw = ws
    n = th.shape[1]
    nn = n + 1
    G, diag, off, dth = wk[_G], wk[_DIAG], wk[_OFF], wk[_DTH]
    Y, dl, wt = wN[_Y], wN[_DL], wN[_WT]
    add, drop = flags[0], flags[1]
    big = 1.7976931348623157e308  # numpy.nan_to_num's stand-in for inf
    for row in range(th.shape[0]):
        T, L, AA, wr = th[row], lam[row], act[row], w[row]
        YF = yf[row]
        for kstep in range(1, steps + 1):
            qk = q_g * kstep / steps
            for i in range(nn):
                wt[i] = qk * tau[i]
            qa = abs(q)
            scale = (1.0 + qa) / (1.0 + qa + qk)
            ftol = _FORCE_ROUNDOFF * (1.0 + qa + qk)
            for i in range(nn):
                drop[i] = False
            taken = 0
            for _it in range(maxit * (3 if every_node else 1)):
                r, rY = _state(T, YF, L, AA, wr, wt, qk, q, phi, h, kdiag, inv_lump, wk, Y)
                r = r * scale
                rys = abs(rY) / (1.0 + qa + qk)
                yerr = 0.0
                nact = 0
                for i in range(nn):
                    if AA[i]:
                        nact += 1
                        yerr = max(yerr, abs(Y[i]))
                settled = (r <= _AS_LOOSE) and (yerr <= _AS_LOOSE) and (rys <= _AS_LOOSE)
                worst = -1
                if settled and nact > 1:  # the most negative force (the first of equals)
                    for i in range(nn):
                        if AA[i] and L[i] < -ftol and (worst < 0 or L[i] < L[worst]):
                            worst = i
                has_neg = worst >= 0
                any_add = False
                cyc = False
                for i in range(nn):
                    a_i = False
                    if settled and not has_neg and not AA[i]:
                        if every_node:
                            a_i = Y[i] < -CONTACT_TOL
                        else:  # the lowest node of a dip below the ground (the loaded ones at 0)
                            yl = np.inf if i == 0 else (0.0 if AA[i - 1] else Y[i - 1])
                            yr = np.inf if i == nn - 1 else (0.0 if AA[i + 1] else Y[i + 1])
                            a_i = (Y[i] < -CONTACT_TOL) and (Y[i] <= yl) and (Y[i] <= yr)
                        if 0 < i < nn - 1 and not drop[i] and Y[i] <= CONTACT_TOL and AA[i - 1] and AA[i + 1]:
                            a_i = True  # on the ground between two loaded nodes: a flat stretch
                    add[i] = a_i
                    any_add |= a_i
                    cyc |= a_i and drop[i]
                change = has_neg or any_add
                done = (r <= tol) and (yerr <= 0.1 * CONTACT_TOL) and (rys <= tol) and not change
                finite = True
                for i in range(n):
                    finite &= math.isfinite(T[i])
                if done or (cyc and not every_node) or not finite:
                    break
                if has_neg:
                    AA[worst] = False
                    drop[worst] = True
                    L[worst] = 0.0
                for i in range(nn):
                    AA[i] |= add[i]
                if change:  # the forces changed (the heights did not)
                    L[n] = qk - _pairwise_sum(L, n) if AA[n] else 0.0
                    _lagrangian(
                        T, L, wt, wk[_FA], wk[_FB], wk[_FAA], wk[_FBB], wk[_FAB], wk[_G0], wk[_D0], h, inv_lump,
                        G, diag, off, wk[_CUM],
                    )  # fmt: skip
                    rY = qk - _pairwise_sum(L, nn)
                taken += 1
                nact = 0
                for i in range(nn):
                    nact += AA[i]
                ok = False
                dyf = 0.0
                if _tri_factor(diag, off, wk[_DD], wk[_EE]) and 0 < nact <= _SCHUR_MAX:
                    ok, dyf = _schur_step(
                        wk[_DD], wk[_EE], G, wk[_FA], wk[_FB], AA, Y, rY, dth, dl, U, X, S, bm, iw[0]
                    )
                if not ok:
                    dyf = _band_step(diag, off, wk[_FA], wk[_FB], G, AA, Y, rY, dth, dl, ab, bm, iw[1])
                smax = 0.0  # the trust limit (contact._trust_scale; NaN propagates as np.max's)
                isnan = False
                for j in range(n):
                    v = abs(dth[j])
                    if v != v:
                        isnan = True
                    elif v > smax:
                        smax = v
                a = np.nan if isnan else min(1.0, _TRUST_RAD / max(smax, 1e-300))
                for j in range(n):
                    T[j] += _finite(a * dth[j], big)
                YF += _finite(a * dyf, big)
                for i in range(nn):
                    L[i] += _finite(a * dl[i], big)
            yf[row] = YF
            iters[row] += taken


@_jit
def kkt_rows(w, th, yf, lam, act, tau, q_g, q, phi, h, kdiag, inv_lump, tol, ws, res, ok, pd):
    # pragma: no cover - compiled
    """ground._ground_kkt's test per design under the weight q_g (its state written into lam's foot
    column, as _ground_kkt's copy): residual into res, the first-order tests into ok, and into pd
    whether the tridiagonal Hessian is positive definite (where it is not, the dense second-order
    test decides: ground.py runs it). NaN fails every test, as in numpy."""
    wk, wN = ws[0], ws[1]
    n = th.shape[1]
    nn = n + 1
    Y, wt = wN[_Y], wN[_WT]
    for i in range(nn):
        wt[i] = q_g * tau[i]
    qa = abs(q)
    s = 1.0 + qa + q_g
    for row in range(th.shape[0]):
        T, L, AA = th[row], lam[row], act[row]
        r, rY = _state(T, yf[row], L, AA, w[row], wt, q_g, q, phi, h, kdiag, inv_lump, wk, Y)
        r = r * (1.0 + qa) / s
        ry = abs(rY) / s
        rr = r if (r != r or r >= ry) else ry  # np.maximum: NaN wins
        res[row] = ry if ry != ry else rr
        good = res[row] <= tol
        lowest = np.inf
        lifted = 0.0
        loaded = False
        for i in range(nn):
            good &= L[i] >= -_FORCE_ROUNDOFF * s
            if not Y[i] >= lowest:  # (NaN sticks)
                lowest = Y[i]
            if AA[i] and L[i] > 0.0:
                loaded = True
                lifted = max(lifted, abs(Y[i]))
        good &= (-lowest <= CONTACT_TOL) and (lifted <= CONTACT_TOL) and loaded
        for i in range(n):
            good &= math.isfinite(T[i])
        ok[row] = good
        pd[row] = _tri_factor(wk[_DIAG], wk[_OFF], wk[_DD], wk[_EE])
