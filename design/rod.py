"""Batched planar hard-magnetic elastica: a whole population of beam designs solved at once.

Model (DESIGN.md section 3): an inextensible, unshearable Kirchhoff rod of length L, tangent angle
theta(s), bending stiffness EI and cross-section A, magnetised along its axis with signed density
M(s) (piecewise constant per voxel, positive = along +s, i.e. root -> tip), in a uniform field B at
angle phi from +X (counter-clockwise):

    EI theta'' + A M(s) B sin(phi - theta) = 0,   theta(0) = 0 (clamped),  theta'(L) = 0 (free tip).

Numerics. In the dimensionless arc length sigma = s/L the equilibria are the stationary points of

    U(theta) = integral( theta'^2 / 2 - q m(sigma) cos(theta - phi) ) dsigma,   q = A M B L^2 / (EI),

with m = M(s)/M in [-1, 1] the per-voxel fraction. theta is linear between N equally spaced nodes
(linear finite elements: the elastic term is exact) and cos(theta - phi) is replaced by its nodal
interpolant, so the magnetic term is sum_i W_i cos(theta_i - phi) with W_i = integral(m N_i), the
hat function N_i integrated *exactly* against the piecewise-constant m. Voxel interfaces therefore
need not fall on nodes and the scheme stays second order in h for piecewise designs.

The Hessian is tridiagonal; the P systems of a population are stacked into one block-diagonal
tridiagonal system and solved by a single LAPACK call (``dptsv``: L D L^T, positive definite), so
a Newton iteration costs a few numpy passes over a (P, N) array and no Python loop over designs.

Robustness and honesty:
- load continuation: the field is ramped, B_k = B * k/steps, as in an experiment; each step starts
  from a secant (second-order) predictor and is corrected by Newton;
- each Newton step is a descent step with a backtracking (Armijo) line search on U and a trust
  limit on max |delta theta|; where the Hessian is not positive definite (past a buckling or
  snap-through point) it is shifted to H + mu I with mu = -min(magnetic diagonal), which makes it
  positive definite (the elastic part alone is), and a saddle (gradient zero, Hessian indefinite,
  e.g. a straight beam in an antiparallel field above the Euler load) is left along the direction
  of negative curvature, oriented so the tip turns counter-clockwise (a documented, deterministic
  choice of the imperfection);
- a design is ``converged`` only if its final scaled gradient is below ``tol`` *and* its Hessian is
  positive definite there (a stable equilibrium, i.e. a shape an experiment can show). Anything
  else is flagged ``converged = False``; its arrays hold the last iterate for diagnosis only.

Inchworm half model: the body is symmetric about its mid-plane (s = 0: theta = 0, clamp-like) and
stands on a roller at the foot (s = L). In a uniform field with no gravity a uniform field exerts
no net force, so the roller reaction vanishes and the shape is exactly the cantilever's; it is
reported translated vertically so the foot sits on the ground line y = 0 (x unchanged: the
mid-plane stays at x = 0), i.e. y_inchworm(s) = y_cantilever(s) - y_cantilever(L).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np
from scipy.linalg import lapack

if TYPE_CHECKING:  # pragma: no cover
    from design.designfile import Design

Boundary = Literal["cantilever", "inchworm_half"]
BOUNDARIES = ("cantilever", "inchworm_half")

_TRUST_RAD = 0.6  # largest |delta theta| of one Newton step (rad): a trust limit on the quadratic model
_ARMIJO = 1e-4
_MAX_BACKTRACK = 12


def _positive(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"rod problem: {name} must be a positive finite number, got {value!r}")


@dataclass(frozen=True)
class RodProblem:
    """Everything but the magnetization pattern (SI units): geometry, stiffness, M, field, mesh."""

    length_m: float
    width_m: float
    thickness_m: float
    youngs_modulus_Pa: float
    magnetization_A_m: float  # M of one filament: a voxel with fraction 1 (level n of n) has M
    field_T: float
    field_angle_rad: float
    boundary: Boundary = "cantilever"
    nodes: int = 101  # N nodes along the centreline (N - 1 equal segments)
    gravity_m_s2: float = 0.0  # room for gravity; solve() raises NotImplementedError if != 0
    density_kg_m3: float = 0.0

    def __post_init__(self) -> None:
        for name in ("length_m", "width_m", "thickness_m", "youngs_modulus_Pa", "magnetization_A_m"):
            _positive(name, getattr(self, name))
        for name in ("field_T", "field_angle_rad", "gravity_m_s2", "density_kg_m3"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f"rod problem: {name} must be a finite number, got {v!r}")
        if self.field_T < 0:
            raise ValueError(f"rod problem: field_T must be >= 0, got {self.field_T!r}")
        if self.density_kg_m3 < 0:
            raise ValueError(f"rod problem: density_kg_m3 must be >= 0, got {self.density_kg_m3!r}")
        if self.boundary not in BOUNDARIES:
            raise ValueError(
                f"rod problem: boundary must be one of {', '.join(BOUNDARIES)}, got {self.boundary!r}"
            )
        if isinstance(self.nodes, bool) or not isinstance(self.nodes, (int, np.integer)) or self.nodes < 3:
            raise ValueError(f"rod problem: nodes must be an integer >= 3, got {self.nodes!r}")

    @property
    def area_m2(self) -> float:
        return self.width_m * self.thickness_m

    @property
    def bending_stiffness_N_m2(self) -> float:
        """EI of the rectangular section, I = w t^3 / 12."""
        return self.youngs_modulus_Pa * self.width_m * self.thickness_m**3 / 12.0

    @property
    def q_full(self) -> float:
        """Dimensionless load A*M*B*L^2/(EI) of a fully magnetised voxel (= 12 M B L^2 / (E t^2))."""
        return (
            self.area_m2
            * self.magnetization_A_m
            * self.field_T
            * self.length_m**2
            / self.bending_stiffness_N_m2
        )

    @classmethod
    def from_design(
        cls,
        design: Design,
        nodes: int = 101,
        field_mT: float | None = None,
        field_angle_deg: float | None = None,
    ) -> RodProblem:
        """Wire a design file in: mm -> m, E from G and nu (material.stiffness), M calibrated at the
        design's voxel length (Material.magnetization_A_m), the design's field unless overridden."""
        beam, mat = design.beam, design.material
        b_mT = design.field.magnitude_mT if field_mT is None else field_mT
        ang = design.field.angle_deg if field_angle_deg is None else field_angle_deg
        for name, v in (("field_mT", b_mT), ("field_angle_deg", ang)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"rod problem: {name} must be a finite number, got {v!r}")
        gravity = 9.80665 if mat.gravity else 0.0
        return cls(
            length_m=beam.length_mm * 1e-3,
            width_m=beam.width_mm * 1e-3,
            thickness_m=beam.thickness_mm * 1e-3,
            youngs_modulus_Pa=mat.youngs_modulus_Pa(),
            magnetization_A_m=mat.magnetization_A_m(beam.voxel_length_mm),
            field_T=float(b_mT) * 1e-3,
            field_angle_rad=math.radians(float(ang)),
            boundary=design.boundary,
            nodes=int(nodes),
            gravity_m_s2=gravity,
            density_kg_m3=float(mat.density_kg_m3 or 0.0),
        )


@dataclass(frozen=True)
class RodSolution:
    """Equilibrium shapes of P designs on N nodes; rows with ``converged`` False are not shapes."""

    x_m: np.ndarray  # (P, N) centreline x; root at (0, 0) (inchworm_half: foot on y = 0, see module doc)
    y_m: np.ndarray  # (P, N)
    theta_rad: np.ndarray  # (P, N) tangent angle at the nodes
    tip_angle_rad: np.ndarray  # (P,)
    converged: np.ndarray  # (P,) bool: gradient <= tol and Hessian positive definite (stable)
    iterations: np.ndarray  # (P,) int: Newton iterations summed over all continuation steps
    residual: np.ndarray  # (P,) final scaled gradient max_i |g_i / l_i| / (1 + q_full)


def voxel_load_weights(voxels: int, nodes: int) -> np.ndarray:
    """(voxels, nodes) matrix Q with Q[j, i] = integral over voxel j of the hat function of node i
    (dimensionless arc length in [0, 1]); so W = m @ Q integrates piecewise-constant m exactly."""
    if voxels < 1 or nodes < 2:
        raise ValueError(f"need voxels >= 1 and nodes >= 2, got {voxels}, {nodes}")
    h = 1.0 / (nodes - 1)
    centres = np.arange(nodes) * h
    edges = np.linspace(0.0, 1.0, voxels + 1)

    def g(z: np.ndarray) -> np.ndarray:  # antiderivative of the unit hat max(0, 1 - |z|)
        z = np.clip(z, -1.0, 1.0)
        return np.where(z <= 0.0, 0.5 * (1.0 + z) ** 2, 1.0 - 0.5 * (1.0 - z) ** 2)

    ga = g((edges[:-1, None] - centres[None, :]) / h)
    gb = g((edges[1:, None] - centres[None, :]) / h)
    return h * (gb - ga)


def _as_batch(magnetization: np.ndarray) -> np.ndarray:
    m = np.asarray(magnetization, dtype=float)
    if m.ndim == 1:
        m = m[None, :]
    if m.ndim != 2 or m.shape[1] < 1:
        raise ValueError(f"magnetization must have shape (P, m) or (m,), got {np.shape(magnetization)}")
    if not np.all(np.isfinite(m)):
        raise ValueError("magnetization contains a non-finite value")
    if m.size and np.max(np.abs(m)) > 1.0 + 1e-12:
        raise ValueError(f"magnetization fractions must lie in [-1, 1], got max |m| = {np.max(np.abs(m)):g}")
    return m


class _Batch:
    """Discrete energy, gradient and Hessian for a batch: unknowns theta_1..theta_{N-1} (theta_0 = 0)."""

    def __init__(self, weights: np.ndarray, q: float, phi: float, nodes: int) -> None:
        self.w = weights  # (P, n) exact load weights of the free nodes
        self.q = q
        self.phi = phi
        self.h = 1.0 / (nodes - 1)
        self.n = nodes - 1
        # lumped length of each free node (interior h, tip h/2): g_i / l_i is the discrete ODE residual
        self.lump = np.full(self.n, self.h)
        self.lump[-1] = 0.5 * self.h

    def elastic_grad(self, th: np.ndarray) -> np.ndarray:
        d = np.diff(th, axis=1, prepend=0.0)  # theta_i - theta_{i-1}, theta_0 = 0
        g = d.copy()
        g[:, :-1] -= d[:, 1:]
        return g / self.h

    def energy(self, th: np.ndarray, t: float, cos_: np.ndarray) -> np.ndarray:
        d = np.diff(th, axis=1, prepend=0.0)
        return np.einsum("ij,ij->i", d, d) / (2.0 * self.h) - (t * self.q) * np.einsum(
            "ij,ij->i", self.w, cos_
        )

    def grad(self, th: np.ndarray, t: float, sin_: np.ndarray) -> np.ndarray:
        return self.elastic_grad(th) + (t * self.q) * self.w * sin_

    def hess_diag(self, t: float, cos_: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Main diagonal of the elastic part plus the magnetic diagonal q t W cos(theta - phi)."""
        mag = (t * self.q) * self.w * cos_
        ediag = np.full(self.n, 2.0 / self.h)
        ediag[-1] = 1.0 / self.h
        return ediag[None, :] + mag, mag

    def scaled_residual(self, g: np.ndarray) -> np.ndarray:
        return np.max(np.abs(g) / self.lump, axis=1) / (1.0 + abs(self.q))


def _offdiag(p: int, n: int, h: float) -> np.ndarray:
    e = np.full((p, n), -1.0 / h)
    e[:, -1] = 0.0  # no coupling between stacked designs
    return e.ravel()[:-1]


def _pd_pivots_ok(diag: np.ndarray, h: float) -> np.ndarray:
    """Per design: is the tridiagonal (diag, -1/h) positive definite? (Sylvester: all L D L^T pivots > 0)."""
    e2 = 1.0 / (h * h)
    piv = diag[:, 0].copy()
    ok = piv > 0
    for i in range(1, diag.shape[1]):
        with np.errstate(divide="ignore", invalid="ignore"):
            piv = diag[:, i] - e2 / piv
        ok &= piv > 0
    return ok


def _solve_pd(diag: np.ndarray, rhs: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Solve the stacked tridiagonal systems (diag, -1/h) x = rhs; returns (x, positive_definite).

    One LAPACK dptsv call for the whole batch when every block is positive definite (the common
    case); otherwise the indefinite blocks are found and reported, and only the others are solved."""
    p, n = diag.shape
    d_, e_, x, info = lapack.dptsv(diag.ravel(), _offdiag(p, n, h), rhs.reshape(-1, 1))
    if info == 0:
        return x.reshape(p, n), np.ones(p, dtype=bool)
    if info < 0:  # pragma: no cover - argument error, cannot happen with our shapes
        raise RuntimeError(f"LAPACK dptsv argument error {info}")
    ok = _pd_pivots_ok(diag, h)
    out = np.zeros((p, n))
    if ok.any():
        k = int(ok.sum())
        d_, e_, xs, info = lapack.dptsv(diag[ok].ravel(), _offdiag(k, n, h), rhs[ok].reshape(-1, 1))
        if info != 0:  # pragma: no cover - pivots said PD; guard against round-off disagreement
            bad = np.flatnonzero(ok)
            ok[bad] = False
            return out, ok
        out[ok] = xs.reshape(k, n)
    return out, ok


def _newton(
    b: _Batch,
    th: np.ndarray,
    t: float,
    tol: float,
    max_iter: int,
    iters: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Damped Newton at load fraction t for all designs; returns (theta, converged, residual).

    Works on the shrinking set of unconverged designs only."""
    p = th.shape[0]
    th = th.copy()
    conv = np.zeros(p, dtype=bool)
    res = np.full(p, np.inf)
    act = np.arange(p)
    bw = _Batch(b.w, b.q, b.phi, b.n + 1)
    ang = th - b.phi
    sin_, cos_ = np.sin(ang), np.cos(ang)
    for _ in range(max_iter + 1):
        if act.size == 0:
            break
        bw.w = b.w[act]
        tha = th[act]
        sa, ca = sin_[act], cos_[act]
        g = bw.grad(tha, t, sa)
        r = bw.scaled_residual(g)
        diag, mag = bw.hess_diag(t, ca)
        res[act] = r
        small = r <= tol
        if small.any():
            pd = _pd_pivots_ok(diag[small], bw.h)
            idx = np.flatnonzero(small)
            done = idx[pd]
            conv[act[done]] = True
            keep = np.ones(act.size, dtype=bool)
            keep[done] = False
            act, tha, sa, ca, g, diag, mag = (a[keep] for a in (act, tha, sa, ca, g, diag, mag))
            bw.w = b.w[act]
            if act.size == 0:
                break
        if _ == max_iter:
            break
        iters[act] += 1
        step, pd = _solve_pd(diag, -g, bw.h)
        if not pd.all():
            bad = ~pd
            shift = np.maximum(0.0, -mag[bad].min(axis=1)) * 1.01 + 1e-12
            sd, _ok = _solve_pd(diag[bad] + shift[:, None], -g[bad], bw.h)
            # at (near) a saddle the gradient vanishes: add the negative-curvature direction
            gn = np.max(np.abs(g[bad]), axis=1)
            v = _negative_curvature(diag[bad], shift, bw.h)
            scale = np.where(gn < 1e-8, 0.1, 0.0)
            step[bad] = sd + scale[:, None] * v
        # trust limit
        smax = np.max(np.abs(step), axis=1)
        fac = np.minimum(1.0, _TRUST_RAD / np.maximum(smax, 1e-300))
        step *= fac[:, None]
        e0 = bw.energy(tha, t, ca)
        slope = np.einsum("ij,ij->i", g, step)
        alpha = np.ones(act.size)
        pending = np.arange(act.size)
        new_th = tha.copy()
        new_s, new_c = sa.copy(), ca.copy()
        for _bt in range(_MAX_BACKTRACK):
            trial = tha[pending] + alpha[pending, None] * step[pending]
            angt = trial - b.phi
            st, ct = np.sin(angt), np.cos(angt)
            bsub = _Batch(bw.w[pending], b.q, b.phi, b.n + 1)
            et = bsub.energy(trial, t, ct)
            okk = et <= e0[pending] + _ARMIJO * alpha[pending] * np.minimum(slope[pending], 0.0) + 1e-14 * (
                1.0 + np.abs(e0[pending])
            )
            acc = pending[okk]
            new_th[acc], new_s[acc], new_c[acc] = trial[okk], st[okk], ct[okk]
            pending = pending[~okk]
            if pending.size == 0:
                break
            alpha[pending] *= 0.5
        if pending.size:  # no decrease found: take the smallest trial step anyway (flagged by residual)
            trial = tha[pending] + alpha[pending, None] * step[pending]
            new_th[pending] = trial
            new_s[pending], new_c[pending] = np.sin(trial - b.phi), np.cos(trial - b.phi)
        th[act], sin_[act], cos_[act] = new_th, new_s, new_c
    return th, conv, res


def _negative_curvature(diag: np.ndarray, shift: np.ndarray, h: float) -> np.ndarray:
    """Approximate lowest eigenvector of H (a few inverse iterations with the PD shifted matrix),
    normalised to max 1 and oriented so the tip turns counter-clockwise (positive theta)."""
    p, n = diag.shape
    v = np.tile(np.linspace(1.0 / n, 1.0, n), (p, 1))
    for _ in range(4):
        v, _ok = _solve_pd(diag + shift[:, None], v, h)
        v /= np.maximum(np.max(np.abs(v), axis=1, keepdims=True), 1e-300)
    sign = np.where(v[:, -1] < 0, -1.0, 1.0)
    return v * sign[:, None]


def default_steps(q_eff: float) -> int:
    """Continuation steps for an effective load q_eff = q_full * max|m| (a few for small loads)."""
    if q_eff <= 1.0:
        return 1
    return int(min(40, math.ceil(1.5 * math.sqrt(q_eff))))


def solve(
    problem: RodProblem,
    magnetization: np.ndarray,
    *,
    steps: int | None = None,
    tol: float = 1e-10,
    max_iter: int = 50,
) -> RodSolution:
    """Equilibrium shapes for P designs at once.

    magnetization: (P, m) or (m,) signed fraction of M per voxel in [-1, 1] (level/n), root first;
    voxels are equal length L/m. ``steps``: load-continuation steps (default from q); ``max_iter``:
    Newton iterations allowed per continuation step; ``tol``: on the scaled gradient (RodSolution)."""
    if problem.gravity_m_s2 != 0.0:
        raise NotImplementedError("rod model: gravity is not implemented yet (set gravity off)")
    m = _as_batch(magnetization)
    if steps is not None and (isinstance(steps, bool) or int(steps) != steps or steps < 1):
        raise ValueError(f"steps must be a positive integer, got {steps!r}")
    if not (isinstance(max_iter, int) and max_iter >= 1):
        raise ValueError(f"max_iter must be a positive integer, got {max_iter!r}")
    if not (tol > 0 and math.isfinite(tol)):
        raise ValueError(f"tol must be positive, got {tol!r}")
    p, nvox = m.shape
    nn = problem.nodes
    q = problem.q_full
    phi = problem.field_angle_rad
    w = (m @ voxel_load_weights(nvox, nn))[:, 1:].copy()
    b = _Batch(w, q, phi, nn)
    q_eff = q * (float(np.max(np.abs(m))) if m.size else 0.0)
    nsteps = default_steps(q_eff) if steps is None else int(steps)
    iters = np.zeros(p, dtype=int)
    th = np.zeros((p, nn - 1))
    prev = th.copy()
    t_prev = 0.0
    tol_mid = max(tol, 1e-5)
    conv = np.ones(p, dtype=bool)
    res = np.zeros(p)
    for k in range(1, nsteps + 1):
        t = k / nsteps
        if k >= 2:  # secant predictor from the last two converged loads
            pred = th + (t - t_prev) / (t_prev - (k - 2) / nsteps) * (th - prev)
        else:
            pred = th
        prev, t_prev = th, t
        last = k == nsteps
        th, conv_k, res = _newton(b, pred, t, tol if last else tol_mid, max_iter, iters)
        if not last:
            conv &= conv_k | (res < 1e-2)
    conv &= conv_k
    theta = np.concatenate([np.zeros((p, 1)), th], axis=1)
    x, y = _centreline(theta, problem.length_m)
    if problem.boundary == "inchworm_half":
        y = y - y[:, -1:]
    return RodSolution(
        x_m=x,
        y_m=y,
        theta_rad=theta,
        tip_angle_rad=theta[:, -1].copy(),
        converged=conv,
        iterations=iters,
        residual=res,
    )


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


def solve_levels(problem: RodProblem, levels: np.ndarray, layers: int, **kw) -> RodSolution:
    """Integer voxel levels (P, m) or (m,) in -layers..layers -> solve(levels / layers)."""
    if isinstance(layers, bool) or not isinstance(layers, (int, np.integer)) or layers < 1:
        raise ValueError(f"layers must be a positive integer, got {layers!r}")
    lv = np.asarray(levels)
    if lv.size and not np.issubdtype(lv.dtype, np.integer):
        if not np.all(np.isfinite(lv)) or np.any(lv != np.round(lv)):
            raise ValueError("levels must be integers")
    if lv.size and np.max(np.abs(lv)) > layers:
        raise ValueError(f"levels must lie in -{layers}..{layers}, got max |level| = {np.max(np.abs(lv))}")
    return solve(problem, lv.astype(float) / layers, **kw)


def hessian_tridiagonal(problem: RodProblem, magnetization: np.ndarray, theta_rad: np.ndarray):
    """Main and off diagonal of the discrete Hessian at nodal angles theta (P, N) for the full field
    (free nodes only): the stability of a shape is the sign of its smallest eigenvalue."""
    m = _as_batch(magnetization)
    nn = problem.nodes
    w = (m @ voxel_load_weights(m.shape[1], nn))[:, 1:]
    b = _Batch(w, problem.q_full, problem.field_angle_rad, nn)
    th = np.atleast_2d(np.asarray(theta_rad, dtype=float))[:, 1:]
    diag, _mag = b.hess_diag(1.0, np.cos(th - problem.field_angle_rad))
    return diag, np.full(nn - 2, -1.0 / b.h)


__all__ = [
    "RodProblem",
    "RodSolution",
    "default_steps",
    "hessian_tridiagonal",
    "solve",
    "solve_levels",
    "voxel_load_weights",
]
