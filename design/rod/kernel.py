"""Compiled kernels of the free beam (numba): the damped Newton of free.py for a whole population in
lockstep, SIMD across designs, and the centreline.

Arrays are node-major, (n, P): every inner loop runs over the designs, contiguous and branch-free, so
LLVM vectorises it (8 float32 or 4 float64 lanes with AVX2); sin and cos are polynomials (fdlibm's
kernels after a Cody-Waite reduction) for the same reason. Converged designs leave the working
arrays (the last active one takes their place). The algorithm, its constants and its decisions are
free._newton's (docs/rod-model.md); only the order of round-off differs.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from design.rod.free import _ARMIJO, _KICK_RAD, _MAX_BACKTRACK, _TRUST_RAD

_OPTIONS = {"nogil": True, "error_model": "numpy", "fastmath": {"contract"}}


def _jit(fn):
    """njit with numba's on-disk cache; where no cache location is writable (a read-only install and
    home), compiled in each process instead of refusing to import."""
    try:
        return njit(cache=True, **_OPTIONS)(fn)
    except RuntimeError:  # numba: "cannot cache function ...: no locator available"
        return njit(**_OPTIONS)(fn)

# Cody-Waite splits of pi/2 (each head times a small integer is exact in its precision)
_PIO2_32 = (1.5703125, 4.837512969970703125e-4, 7.54978995489188216e-8)
_PIO2_64 = (1.57079632673412561417e00, 6.07710050630396597660e-11, 2.02226624879595063154e-21)


@_jit
def _sincos(x, c1, c2, c3):
    """(sin x, cos x) for |x| up to ~1e5: k = round(2x/pi), r = x - k pi/2 by Cody-Waite, fdlibm's
    __kernel_sin / __kernel_cos polynomials on |r| <= pi/4 and the quadrant by k mod 4; all in the
    precision of x (c1, c2, c3: the split of pi/2 in it). Branch-free, so loops over it vectorise."""
    F = type(x)
    k = np.floor(x * F(0.6366197723675814) + F(0.5))
    r = ((x - k * c1) - k * c2) - k * c3
    z = r * r
    if F(16777217.0) == F(16777216.0):  # single precision (folded at compile time): Cephes' sinf, cosf
        sn = r + (z * r) * (F(-1.6666654611e-1) + z * (F(8.3321608736e-3) + z * F(-1.9515295891e-4)))
        cs = (F(1.0) - F(0.5) * z) + (z * z) * (
            F(4.166664568298827e-2) + z * (F(-1.388731625493765e-3) + z * F(2.443315711809948e-5))
        )
    else:
        ps = F(8.33333333332248946124e-03) + z * (
            F(-1.98412698298579493134e-04)
            + z
            * (
                F(2.75573137070700676789e-06)
                + z * (F(-2.50507602534068634195e-08) + z * F(1.58969099521155010221e-10))
            )
        )
        sn = r + (z * r) * (F(-1.66666666666666324348e-01) + z * ps)
        pc = z * (
            F(4.16666666666666019037e-02)
            + z
            * (
                F(-1.38888888888741095749e-03)
                + z
                * (
                    F(2.48015872894767294178e-05)
                    + z
                    * (
                        F(-2.75573143513906633035e-07)
                        + z * (F(2.08757232129817482790e-09) + z * F(-1.13596475577881948265e-11))
                    )
                )
            )
        )
        hz = F(0.5) * z
        w = F(1.0) - hz
        cs = w + (((F(1.0) - w) - hz) + z * pc)
    q = np.int32(k) & 3
    s_ = cs if (q & 1) else sn
    c_ = sn if (q & 1) else cs
    s_ = -s_ if (q & 2) else s_
    c_ = -c_ if ((q + 1) & 2) else c_
    return s_, c_


@_jit
def _split(a):
    """The split of pi/2 for the precision of the array a."""
    F = a.dtype.type
    if a.itemsize == 4:
        return F(_PIO2_32[0]), F(_PIO2_32[1]), F(_PIO2_32[2])
    return F(_PIO2_64[0]), F(_PIO2_64[1]), F(_PIO2_64[2])


@_jit
def sincos_shifted(th, phi, s, c):
    """s, c = sin(th - phi), cos(th - phi) elementwise (2-D, any layout of the same shape)."""
    F = th.dtype.type
    c1, c2, c3 = _split(th)
    ph = F(phi)
    n, p = th.shape
    for i in range(n):
        for j in range(p):
            s[i, j], c[i, j] = _sincos(th[i, j] - ph, c1, c2, c3)


@_jit
def _energy_lanes(T, C, S, W, wg, has_g, cphi, sphi, qt, half_invh, na, out):
    """out[j] = the discrete energy of lane j < na (elastic - magnetic + gravity), as _Mesh.energy."""
    n = T.shape[0]
    for j in range(na):
        d = T[0, j]
        out[j] = d * d * half_invh - qt * W[0, j] * C[0, j]
    if has_g:
        for j in range(na):
            out[j] += wg[0] * (S[0, j] * cphi + C[0, j] * sphi)
    for i in range(1, n):
        for j in range(na):
            d = T[i, j] - T[i - 1, j]
            out[j] += d * d * half_invh - qt * W[i, j] * C[i, j]
        if has_g:
            g = wg[i]
            for j in range(na):
                out[j] += g * (S[i, j] * cphi + C[i, j] * sphi)


@_jit
def _pd_lanes(kdiag, MAG, e2, na, flag, ok, piv, lo_scratch):
    """ok[j] for lanes with flag[j]: is kdiag + MAG[:, j] with off-diagonal e (e^2 = e2) positive
    definite (Sylvester: every L D L^T pivot > 0)? piv, lo_scratch: (na,) scratch."""
    n = MAG.shape[0]
    lo = lo_scratch
    for j in range(na):
        piv[j] = kdiag[0] + MAG[0, j]
        lo[j] = piv[j]
    for i in range(1, n):
        k = kdiag[i]
        for j in range(na):
            pv = k + MAG[i, j] - e2 / piv[j]
            piv[j] = pv
            lo[j] = np.minimum(lo[j], pv)
    for j in range(na):
        ok[j] = (lo[j] > 0) & flag[j]


@_jit
def _back_row(x_, iv_, ll_, na, xn, smax):
    """One row of the back substitution: x = x iv - l x_next, smax = max(smax, |x|)."""
    for j in range(na):
        x = x_[j] * iv_[j] - ll_[j] * xn[j]
        xn[j] = x
        x_[j] = x
        smax[j] = np.maximum(smax[j], abs(x))


@_jit
def _solve_lanes(kdiag, MAG, MU, G, invh, na, X, IV, LL, ok, smax, carry):
    """The damped Newton step of every lane: ((1 + MU) K + diag(MAG)) X = -G by L D L^T (one division
    per node, the reciprocal pivots kept in IV, the multipliers in LL); ok[j]: every pivot > 0;
    smax[j] = max |X[:, j]|; lanes not ok get X = 0. The recurrences run in ``carry`` (3, P), not in
    the previous row, so that LLVM sees no dependence between rows and vectorises across lanes."""
    n = MAG.shape[0]
    F = MAG.dtype.type
    one = F(1.0)
    ivp, xp, lo = carry[0], carry[1], carry[2]
    for j in range(na):
        d = (one + MU[j]) * kdiag[0] + MAG[0, j]
        lo[j] = d
        ivp[j] = one / d
        IV[0, j] = ivp[j]
        xp[j] = -G[0, j]
        X[0, j] = xp[j]
    for i in range(1, n):
        k = kdiag[i]
        for j in range(na):
            onep = one + MU[j]
            e = -onep * invh
            lm = e * ivp[j]
            d = onep * k + MAG[i, j] - lm * e
            lo[j] = np.minimum(lo[j], d)  # np.minimum / np.maximum vectorise (a ternary does not)
            iv = one / d
            ivp[j] = iv
            IV[i, j] = iv
            LL[i, j] = lm
            x = -G[i, j] - lm * xp[j]
            xp[j] = x
            X[i, j] = x
    xn = xp
    for j in range(na):
        ok[j] = lo[j] > 0
        x = X[n - 1, j] * IV[n - 1, j]
        X[n - 1, j] = x
        xn[j] = x
        smax[j] = abs(x)
    for i in range(n - 2, -1, -1):  # one row at a time: with the 2-D indexing LLVM does not vectorise it
        _back_row(X[i], IV[i], LL[i + 1], na, xn, smax)
    for j in range(na):
        if not ok[j]:
            smax[j] = F(0.0)
            for i in range(n):
                X[i, j] = F(0.0)


@_jit
def _negative_curvature_lane(kdiag, MAG, j, invh, vec):
    """The lowest mode v = vec[0] of the pencil (H, K) of lane j by inverse iteration with H + mu K
    made positive definite, max |v| = 1, the tip turning counter-clockwise (vec[1:]: scratch)."""
    n = kdiag.size
    F = kdiag.dtype.type
    v, diag0, diag, rhs, iv = vec[0], vec[1], vec[2], vec[3], vec[4]
    for i in range(n):
        diag0[i] = kdiag[i] + MAG[i, j]
    mu = F(0.5)
    for _ in range(40):
        mu *= F(2.0)
        e = -(F(1.0) + mu) * invh
        piv = diag0[0] + mu * kdiag[0]
        good = piv > 0
        for i in range(1, n):
            piv = diag0[i] + mu * kdiag[i] - e * e / piv
            good = good & (piv > 0)
        if good:
            break
    e = -(F(1.0) + mu) * invh
    for i in range(n):
        diag[i] = diag0[i] + mu * kdiag[i]
        v[i] = F(1.0) / n + (F(1.0) - F(1.0) / n) * i / max(n - 1, 1)
    for _ in range(6):
        for i in range(n):  # K v
            a = v[i] - (v[i - 1] if i > 0 else F(0.0))
            b = (v[i + 1] - v[i]) if i < n - 1 else F(0.0)
            rhs[i] = (a - b) * invh
        d = diag[0]
        iv[0] = F(1.0) / d
        for i in range(1, n):
            lm = e * iv[i - 1]
            d = diag[i] - lm * e
            iv[i] = F(1.0) / d
            rhs[i] -= lm * rhs[i - 1]
        v[n - 1] = rhs[n - 1] * iv[n - 1]
        for i in range(n - 2, -1, -1):
            v[i] = rhs[i] * iv[i] - e * iv[i] * v[i + 1]
        vmax = F(0.0)
        for i in range(n):
            vmax = max(vmax, abs(v[i]))
        vmax = max(vmax, F(1e-30))
        for i in range(n):
            v[i] /= vmax
    if v[n - 1] < 0:
        for i in range(n):
            v[i] = -v[i]


@_jit
def _gradient_lanes(T, S, C, W, wg, has_g, cphi, sphi, qt, invh, inv_lump, na, G, MAG, r):
    """G = K theta + qt W sin + gravity, MAG = the load's part of the Hessian diagonal, and the scaled
    residual r[j] = max_i |G[i, j]| inv_lump[i] (NaN if any is), for the lanes j < na."""
    n = T.shape[0]
    zero = T.dtype.type(0.0)
    for j in range(na):
        r[j] = zero
    for i in range(n):
        last = i == n - 1
        k_inv = inv_lump[i]
        g_w = wg[i]
        for j in range(na):
            th = T[i, j]
            a = th - (T[i - 1, j] if i > 0 else zero)
            b = zero if last else T[i + 1, j] - th
            qw = qt * W[i, j]
            g = (a - b) * invh + qw * S[i, j]
            mg = qw * C[i, j]
            if has_g:
                g += g_w * (C[i, j] * cphi - S[i, j] * sphi)
                mg -= g_w * (S[i, j] * cphi + C[i, j] * sphi)
            G[i, j] = g
            MAG[i, j] = mg
            v = abs(g) * k_inv
            r[j] = np.maximum(r[j], v)  # NaN wins, as in np.max


@_jit
def _trial_lanes(T, X, a, ph, na, sel, TT, ST, CT):
    """TT = T + a X and (ST, CT) = (sin, cos)(TT - phi) on the lanes j < na with sel[j]."""
    c1, c2, c3 = _split(T)
    n = T.shape[0]
    for i in range(n):
        for j in range(na):
            if sel[j]:
                t = T[i, j] + a * X[i, j]
                TT[i, j] = t
                ST[i, j], CT[i, j] = _sincos(t - ph, c1, c2, c3)


@_jit
def _full_trial(T, X, G, fac, ph, na, slope, TT, ST, CT):
    """X *= fac (the trust limit), slope = G . X, TT = T + X, (ST, CT) = (sin, cos)(TT - phi)."""
    c1, c2, c3 = _split(T)
    for i in range(T.shape[0]):
        for j in range(na):
            d = fac[j] * X[i, j]
            X[i, j] = d
            slope[j] += G[i, j] * d
            t = T[i, j] + d
            TT[i, j] = t
            ST[i, j], CT[i, j] = _sincos(t - ph, c1, c2, c3)


@_jit
def _kick_lane(T, S, C, G, MAG, kdiag, invh, ph, j, vec):
    """Lane j is stationary but unstable: move it _KICK_RAD along the lowest mode of (H, K)."""
    F = T.dtype.type
    c1, c2, c3 = _split(T)
    _negative_curvature_lane(kdiag, MAG, j, invh, vec)
    v = vec[0]
    for i in range(T.shape[0]):
        T[i, j] += F(_KICK_RAD) * v[i]
        S[i, j], C[i, j] = _sincos(T[i, j] - ph, c1, c2, c3)
        G[i, j] = F(0.0)  # no Newton step from the stale gradient this iteration


@_jit
def _lane_out(T, S, C, j, th_out, s_out, c_out, o):
    for i in range(T.shape[0]):
        th_out[i, o], s_out[i, o], c_out[i, o] = T[i, j], S[i, j], C[i, j]


@_jit
def _drop_lane(j, na, T, S, C, W, G, MAG, idx, MU, E, EV):
    """Lane j leaves the working arrays: the last active lane (na - 1) takes its place."""
    last = na - 1
    if j != last:
        for i in range(T.shape[0]):
            T[i, j], S[i, j], C[i, j], W[i, j] = T[i, last], S[i, last], C[i, last], W[i, last]
            G[i, j], MAG[i, j] = G[i, last], MAG[i, last]
        idx[j], MU[j], E[j], EV[j] = idx[last], MU[last], E[last], EV[last]


@_jit
def newton_lockstep(
    th_out, s_out, c_out, w, kdiag, inv_lump, wg, has_g, cphi, sphi, qt, phi, h, tol, max_iter, eps,
    conv, res, iters, work, lanes, flags, idx, vec,
):  # fmt: skip
    """free._newton for P designs in lockstep: th_out, s_out, c_out (n, P) hold the start, theta and
    sin / cos of theta - phi, and receive the end; w (n, P) the load weights; conv, res (P,) are set,
    iters (P,) counts the Newton steps. Precision: that of th_out (float32 or float64). Scratch,
    allocated by the caller (no array is created here: each would be one more compiled function):
    work (12, n, P), lanes (11, P), vec (5, n) of that precision, flags (7, P) bool, idx (P,) int64."""
    n, p = th_out.shape
    F = th_out.dtype.type
    zero, one, quarter, four = F(0.0), F(1.0), F(0.25), F(4.0)
    qt, ph, invh, half_invh = F(qt), F(phi), F(1.0 / h), F(0.5 / h)
    cphi, sphi = F(cphi), F(sphi)
    trust, tiny, armijo, slack0 = F(_TRUST_RAD), F(1e7 * eps), F(_ARMIJO), F(500.0 * eps)
    tiny_f = F(1.1754943508222875e-38) if th_out.itemsize == 4 else F(2.2250738585072014e-308)
    T, S, C, W = work[0], work[1], work[2], work[3]
    G, MAG, X, IV, LL, TT, ST, CT = work[4], work[5], work[6], work[7], work[8], work[9], work[10], work[11]
    MU, E, ET, r, smax, fac, slope, piv = (
        lanes[0],
        lanes[1],
        lanes[2],
        lanes[3],
        lanes[4],
        lanes[5],
        lanes[6],
        lanes[7],
    )
    carry = lanes[8:11]
    EV, small, ok, good, full, test, pend = (
        flags[0],
        flags[1],
        flags[2],
        flags[3],
        flags[4],
        flags[5],
        flags[6],
    )
    for i in range(n):
        for j in range(p):
            T[i, j], S[i, j], C[i, j], W[i, j] = th_out[i, j], s_out[i, j], c_out[i, j], w[i, j]
    for j in range(p):
        conv[j], res[j], idx[j], MU[j], EV[j] = False, np.inf, j, zero, False
    na = p
    for it in range(max_iter + 1):
        _gradient_lanes(T, S, C, W, wg, has_g, cphi, sphi, qt, invh, inv_lump, na, G, MAG, r)
        any_small = False
        for j in range(na):
            res[idx[j]] = r[j]
            small[j] = r[j] <= tol
            any_small = any_small or small[j]
        if any_small:
            _pd_lanes(kdiag, MAG, invh * invh, na, small, ok, piv, ET)
            for j in range(na):
                if small[j] and not ok[j] and it < max_iter:  # a saddle: leave along negative curvature
                    _kick_lane(T, S, C, G, MAG, kdiag, invh, ph, j, vec)
                    EV[j] = False
            for j in range(na - 1, -1, -1):  # converged: out (descending, so the last lane is active)
                if small[j] and ok[j]:
                    o = idx[j]
                    conv[o] = True
                    _lane_out(T, S, C, j, th_out, s_out, c_out, o)
                    _drop_lane(j, na, T, S, C, W, G, MAG, idx, MU, E, EV)
                    na -= 1
        if it == max_iter or na == 0:
            break
        for j in range(na):
            iters[idx[j]] += 1
        # the damped Newton direction; indefinite lanes raise their damping and solve again (the
        # others keep their MU, so solving them again gives the same step)
        _solve_lanes(kdiag, MAG, MU, G, invh, na, X, IV, LL, ok, smax, carry)
        for _ in range(30):
            all_ok = True
            for j in range(na):
                if not ok[j]:
                    all_ok = False
                    MU[j] = max(four * MU[j], one)
            if all_ok:
                break
            _solve_lanes(kdiag, MAG, MU, G, invh, na, X, IV, LL, ok, smax, carry)
        # the trust limit, the slope, the full step
        for j in range(na):
            f = min(one, trust / max(smax[j], tiny_f)) if smax[j] > trust else one
            fac[j] = f
            smax[j] *= f
            slope[j] = zero
            pend[j] = True
        _full_trial(T, X, G, fac, ph, na, slope, TT, ST, CT)
        # Armijo with a round-off slack, where the step is above the round-off floor
        any_test = False
        for j in range(na):
            test[j] = not (smax[j] < tiny)
            any_test = any_test or test[j]
            good[j] = not test[j]
        if any_test:
            _energy_lanes(T, C, S, W, wg, has_g, cphi, sphi, qt, half_invh, na, piv)
            _energy_lanes(TT, CT, ST, W, wg, has_g, cphi, sphi, qt, half_invh, na, ET)
            for j in range(na):
                if not EV[j]:
                    E[j] = piv[j]
                    EV[j] = True
                if test[j]:
                    good[j] = ET[j] <= E[j] + armijo * slope[j] + slack0 * (one + abs(E[j]))
        npend = 0
        for j in range(na):
            full[j] = good[j]
            pend[j] = not good[j]
            npend += pend[j]
        a = one
        for _bt in range(_MAX_BACKTRACK):
            if npend == 0:
                break
            a *= quarter
            _trial_lanes(T, X, a, ph, na, pend, TT, ST, CT)
            _energy_lanes(TT, CT, ST, W, wg, has_g, cphi, sphi, qt, half_invh, na, ET)
            for j in range(na):
                if pend[j] and (
                    ET[j] <= E[j] + armijo * a * slope[j] + slack0 * (one + abs(E[j])) or a * smax[j] < tiny
                ):
                    good[j], test[j], pend[j] = True, True, False
                    npend -= 1
        if npend == 0:  # every lane moves: swap the buffers
            T, TT, S, ST, C, CT = TT, T, ST, S, CT, C
        else:
            for i in range(n):
                for j in range(na):
                    if good[j]:
                        T[i, j], S[i, j], C[i, j] = TT[i, j], ST[i, j], CT[i, j]
        for j in range(na):
            if good[j]:
                E[j], EV[j] = ET[j], test[j]
            if full[j]:
                MU[j] *= quarter
            if MU[j] < F(1e-3):
                MU[j] = zero
            if not good[j]:
                MU[j] = max(four * MU[j], one)
    for j in range(na):
        _lane_out(T, S, C, j, th_out, s_out, c_out, idx[j])


@_jit
def centreline(theta_t, h, x_t, y_t):
    """x_t, y_t (N, P) of the piecewise-linear tangent angles theta_t (N, P), the root at 0: each
    segment's (cos, sin) integrated exactly, h cos(mid) sinc(d / 2), as free._centreline."""
    nn, p = theta_t.shape
    c1, c2, c3 = _split(theta_t)
    for j in range(p):
        x_t[0, j] = 0.0
        y_t[0, j] = 0.0
    for i in range(1, nn):
        for j in range(p):
            a, b = theta_t[i - 1, j], theta_t[i, j]
            u = 0.5 * (b - a)
            su, _cu = _sincos(u, c1, c2, c3)
            sinc = su / u if u != 0.0 else 1.0
            sm, cm = _sincos(0.5 * (a + b), c1, c2, c3)
            x_t[i, j] = x_t[i - 1, j] + h * cm * sinc
            y_t[i, j] = y_t[i - 1, j] + h * sm * sinc
