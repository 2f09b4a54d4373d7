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
tridiagonal system and solved by a single LAPACK call (``ptsv``: L D L^T, positive definite), so
a Newton iteration costs a few numpy passes over a (P, N) array and no Python loop over designs.

Robustness and honesty:
- load continuation: the field is ramped, B_k = B k/steps, as in an experiment; each step starts
  from the previous equilibrium and relaxes to the new one (no extrapolating predictor: it can
  jump across an energy barrier onto another branch). Default steps: ``default_steps``; designs
  whose equilibrium depends on the ramp (near a fold) are found by ``branch_sensitive``;
- each Newton step is a descent step: Levenberg-Marquardt damping in the elastic metric, H + mu K
  (positive definite for mu large enough, since K is), raised where H + mu K is indefinite (past a
  buckling or snap-through point) or the Armijo backtracking on U fails, lowered after full steps;
  plus a trust limit on max |delta theta|;
- a saddle (gradient zero, Hessian indefinite, e.g. a straight beam in an antiparallel field above
  the Euler load) is left along its lowest (negative-curvature) mode, oriented so the tip turns
  counter-clockwise: a documented, deterministic choice of the imperfection;
- mixed precision: the ramp and the approach run in float32 (about twice the throughput), then
  Newton polishes every design in float64 to ``tol``; only the float64 state decides convergence;
- a design is ``converged`` only if its final scaled gradient is below ``tol`` *and* its Hessian is
  positive definite there (a stable equilibrium, i.e. a shape an experiment can show). Anything
  else is flagged ``converged = False``; its arrays hold the last iterate for diagnosis only.

Accuracy (tests/test_rod_reference.py): second order in h = L/(N-1); at N = 101 the tip of a
uniform cantilever is within 1e-4 L of the closed-form elastica for q <= 100, and random 10-voxel
3-layer designs at the paper's q ~ 117 are within 1.5e-3 L of scipy solve_bvp (error / 4 per
doubling of N).

Gravity (optional, off by default): the own weight rho A g per length along -Y adds
q_g int (1 - sigma) sin(theta) dsigma to U (rho A g int y ds, integrated by parts; q_g =
rho A g L^3 / EI), which is local in theta, so the Hessian stays tridiagonal. The beam first sags
under its weight, then the field ramps. For the inchworm half model the weight belongs to its
ground support (below); the roller refuses gravity (it would carry the weight).

Inchworm half model, two supports (RodProblem.support; the design file's default is "ground").

Support "ground" (physical): the body is symmetric about its mid-plane (s = 0: theta = 0, height free,
no shear), rests on a frictionless one-sided ground under its weight (rho A g per length, q_g =
rho A g L^3 / EI), and every node, the foot included, has Y_i >= 0. A uniform field exerts no net force
on the mirror-symmetric body, so the ground forces sum to the weight. Discretely: unknowns theta_1..n
and the foot height Y_f, Y_i = Y_f + y_i(theta) (y_i the exact rises summed to the foot, as below),
the weight's potential q_g sum tau_i Y_i (trapezoid weights on the exact nodal heights, so a flat
beam carries exactly q_g tau_i per node: rho A g per length), and

    min U(theta) + q_g sum_i tau_i Y_i   subject to  Y_i >= 0,  i = 0..N-1.

KKT: lam_i >= 0, complementarity, stationarity in theta (the net nodal forces lam_i - q_g tau_i enter
the shear exactly as lam does below) and in Y_f: sum_i lam_i = q_g (ground force = weight). With
zero weight the minimisers are the free (cantilever) shape at any height with no node below the
ground: it is returned resting on its lowest node with all forces 0, exactly. With weight every
converged free shape is the start (resting on its lowest node or nodes): the active-set Newton of the
roller model below with the foot one more candidate node and Y_f one more unknown (the banded system
grows by one row: loaded foot, dY_f = -Y_f; lifted, the balance sum lam = q_g), the loaded set's
step by a (k+1) x (k+1) Schur complement where the tridiagonal Hessian is positive definite; nodes
between two loaded ones that are on the ground join (a flat stretch carries its weight evenly); a
design the one-step solve does not settle is solved again letting every node below the ground join,
then with the weight in 12 steps (each retry one batch for all the unsettled designs). The
KKT test is the roller's plus sum lam = q_g and forces >= -1e-12 (1 + q + q_g) (round-off, then 0).
Measured (2 x 2048 random paper-inchworm designs, N = 101, 2400 kg/m^3, q_g = 6.1): converged
99.95-100 % at 20 mT (where the weight dominates; 99.6 % at N = 201), 100 % at 70, 150 and 300 mT;
the rest are flagged, not returned as shapes.
Cost: ~14-18x the cantilever's solve at 70 mT (4-6x at 150-300 mT, ~30x at 20 mT, where the weight
dominates), versus ~14-25x for the roller model (tools/bench_design.py prints both); the paper
case's exhaustive search (16,807 designs): ~13-16 s on the ground, ~20 s on the roller, 1.1 s for
the cantilever. Accuracy: a contact point sits at a node, so the shape converges about first
order in h (~1e-3 L at N = 101 against N = 801; second order where the mid-plane node carries it). Tests:
tests/test_inchworm_ground.py (SLSQP with the foot height free, zero weight, the flat and uniform
closed forms, the search and the CLI).

Support "roller" (the paper's FEM boundary condition, kept for comparison with the paper): the body
is symmetric about its mid-plane (s = 0: theta = 0, clamp-like, height free, x = 0) and its foot
(s = L) stands on a frictionless roller on the ground line: y(L) = 0, x(L) free, no weight. Reported in that frame, y(s) = -int_s^L sin(theta). The ground is unilateral: y(s) >= 0 at every
node. Without contact a uniform field exerts no net force and the shape is the cantilever's,
translated so the foot is on y = 0; designs whose translated shape stays above the ground (to
CONTACT_TOL) are returned exactly so. The others would dip through the ground between the arch and
the foot, and are solved again with the contact:

    min U(theta)  subject to  y_i(theta) >= 0,  i = 0..N-2,

with y_i summed from the exact rise of each linear segment (the integral ``_centreline`` sums, so the
reported nodes satisfy it). The multipliers lam_i >= 0 are the nodal ground forces (times EI/L^2 in
newtons); the roller, being bilateral as in the paper's FEM boundary condition, pulls the foot down by
their sum (no weight, no net magnetic force). Caveat: a real crawler's foot is held down only by its
weight, and the search does exploit the bilateral roller (the paper case's exhaustive optimum lays two
+3 foot voxels flat with ~21 mN on the roller, ~8x the half body's weight at 2400 kg/m^3); hence the
"ground" support above, the default. Why keep the unilateral ground here at all: without it ~60 % of
random designs pass through the ground, a shape no experiment shows. The heights are non-local in
theta, so a penalty adds a
dense rank-k term to the tridiagonal Hessian; instead each Newton step solves the equivalent banded
system in (dy_k, V_k, dtheta_{k+1}) per node (V_k: the shear force, the multiplier of the segment
rise; lam_i = V_i - V_{i-1}): symmetric, bandwidth 3, O(N) per design, the whole batch in one LAPACK
dgbsv (where the tridiagonal Hessian is positive definite and at most 8 nodes are loaded, the
cheaper Schur complement on the loaded nodes' constraints gives the same step). Fast path: exact
primal-dual active-set Newton from the free shape, starting with the bottom of every dip loaded; a
design it does not settle (a cycling set) goes through the globalised path, an augmented Lagrangian
(rho = 1e6, LM-damped Newton with Armijo on Phi) then the active set again, now letting every node
below the ground join. Measured: 12,000 random designs at 20-300 mT, N = 41-201, all converged.
``converged`` for a contacted design means a stable constrained equilibrium, tested in float64: all
forces lam_i >= 0; the scaled gradient of the Lagrangian U - lam.y <= tol; no node more than
CONTACT_TOL L below the ground; every loaded node within CONTACT_TOL L of it (complementarity); and
the Hessian of the Lagrangian positive definite on the tangent space of the loaded constraints
(reduced Hessian: implied when the tridiagonal Hessian is positive definite, else tested densely).
RodSolution then also carries ground_nodes, contact_force_N (per node), contact_length_m and
contact_total_N. Tests: tests/test_inchworm_contact.py (scipy SLSQP on the same discrete problem
agrees to 1e-9 L; a uniform beam lies flat with the ground force A M B sin(phi) at the mid-plane).
Accuracy: the contact points sit at nodes, so the contacted shape converges about first order in h
(at N = 101 within ~1e-3 L of N = 801; the free cantilever is second order). Cost: 12-26x (noisy machine) the cantilever's solve of the same 2048 random designs, of which ~60 %
touch the ground (the paper's inchworm case, ~700-800 evaluations/s); the cantilever path is
untouched (its throughput measured equal to before, ratio 0.99-1.02).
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
Support = Literal["ground", "roller"]
SUPPORTS = ("ground", "roller")  # the inchworm half model's foot (module docstring)

_TRUST_RAD = 0.6  # largest |delta theta| of one Newton step (rad): a trust limit on the quadratic model
_ARMIJO = 1e-4
_MAX_BACKTRACK = 6  # step halvings (x 1/4 each) before the damping mu is raised instead
_TOL_RAMP = 1e-3  # scaled-gradient tolerance on the intermediate load steps
_TOL_F32 = 3e-4  # float32 phase of the last load step stops here; float64 Newton polishes
_KICK_RAD = 0.1  # size of the step off a saddle along its negative-curvature mode (rad)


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
    gravity_m_s2: float = 0.0  # g along -Y (the field's 90 deg is "up"); 0 = off. With density:
    density_kg_m3: float = 0.0  # own weight rho A g per length (cantilever; inchworm on the ground)
    support: Support = "roller"  # inchworm_half only: "roller" (the paper's FEM) or "ground" (physical)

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
        if self.support not in SUPPORTS:
            raise ValueError(
                f"rod problem: support must be one of {', '.join(SUPPORTS)}, got {self.support!r}"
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
    def q_gravity(self) -> float:
        """Dimensionless weight rho A g L^3 / (EI) (gravity along -Y); 0 when gravity is off."""
        return (
            self.density_kg_m3
            * self.area_m2
            * self.gravity_m_s2
            * self.length_m**3
            / self.bending_stiffness_N_m2
        )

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
        support: str | None = None,
    ) -> RodProblem:
        """Wire a design file in: mm -> m, E from G and nu (material.stiffness), M calibrated at the
        design's voxel length (Material.magnetization_A_m), the design's field unless overridden;
        the inchworm's support (``support`` overrides the design's): on the ground the body carries
        its weight, with material.density_kg_m3 or DEFAULT_INK_DENSITY_KG_M3 (material.gravity is
        the cantilever's switch; the roller refuses it)."""
        from design.designfile import DEFAULT_INK_DENSITY_KG_M3, support_of

        beam, mat = design.beam, design.material
        sup = support_of(design) if support is None else support
        if design.boundary != "inchworm_half":
            if support is not None:
                raise ValueError(f"support {support!r} applies to boundary inchworm_half only")
            sup = "roller"  # unused by the cantilever
        elif sup not in SUPPORTS:
            raise ValueError(f"support must be one of {', '.join(SUPPORTS)}, got {sup!r}")
        b_mT = design.field.magnitude_mT if field_mT is None else field_mT
        ang = design.field.angle_deg if field_angle_deg is None else field_angle_deg
        for name, v in (("field_mT", b_mT), ("field_angle_deg", ang)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"rod problem: {name} must be a finite number, got {v!r}")
        gravity = 9.80665 if mat.gravity else 0.0
        density = float(mat.density_kg_m3 or 0.0)
        if design.boundary == "inchworm_half" and mat.gravity:
            raise ValueError(
                "rod problem: the inchworm half model with gravity: its weight comes with support ground "
                "(the default; density from material.density_kg_m3), the roller has none; set "
                "material.gravity false"
            )
        if sup == "ground":
            gravity = 9.80665
            density = density if density > 0 else DEFAULT_INK_DENSITY_KG_M3
        elif mat.gravity and not (mat.density_kg_m3 and mat.density_kg_m3 > 0):
            raise ValueError("rod problem: material.gravity is on but material.density_kg_m3 is not set")
        return cls(
            length_m=beam.length_mm * 1e-3,
            width_m=beam.width_mm * 1e-3,
            thickness_m=beam.thickness_mm * 1e-3,
            youngs_modulus_Pa=mat.youngs_modulus_Pa(),
            magnetization_A_m=mat.magnetization_A_m(beam.voxel_length_mm),
            field_T=float(b_mT) * 1e-3,
            field_angle_rad=math.radians(float(ang)),
            boundary=design.boundary,
            nodes=nodes,
            gravity_m_s2=gravity,
            density_kg_m3=density,
            support=sup,  # type: ignore[arg-type]
        )


@dataclass(frozen=True)
class RodSolution:
    """Equilibrium shapes of P designs on N nodes; rows with ``converged`` False are not shapes."""

    x_m: np.ndarray  # (P, N) centreline x; root at (0, 0) (inchworm_half: foot on y = 0, y >= 0; module doc)
    y_m: np.ndarray  # (P, N)
    theta_rad: np.ndarray  # (P, N) tangent angle at the nodes
    tip_angle_rad: np.ndarray  # (P,)
    converged: np.ndarray  # (P,) bool: gradient <= tol and Hessian positive definite (stable)
    iterations: np.ndarray  # (P,) int: Newton iterations summed over all continuation steps
    residual: np.ndarray  # (P,) final scaled gradient max_i |g_i / l_i| / (1 + q_full + q_gravity)
    # inchworm_half only (None for the cantilever): the ground contact, see the module docstring
    ground_nodes: np.ndarray | None = None  # (P, N) bool: node on the ground line (y <= CONTACT_TOL L)
    contact_force_N: np.ndarray | None = None  # (P, N) upward ground force on each node (N), >= 0
    contact_length_m: np.ndarray | None = None  # (P,) length of the segments lying on the ground
    contact_total_N: np.ndarray | None = None  # (P,) total ground force (the roller pulls as much down)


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


def _stack_off(eblk: np.ndarray, n: int) -> np.ndarray:
    """Off-diagonal of P stacked n x n blocks with per-block constant coupling eblk (P,)."""
    e = np.repeat(eblk, n)
    e[n - 1 :: n] = 0.0  # no coupling between stacked designs
    return e[:-1]


def _pd_pivots(diag: np.ndarray, eblk: np.ndarray) -> np.ndarray:
    """Per block: is the tridiagonal (diag, eblk) positive definite? (Sylvester: all L D L^T pivots > 0)."""
    e2 = eblk * eblk
    piv = diag[:, 0].copy()
    ok = piv > 0
    for i in range(1, diag.shape[1]):
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            piv = diag[:, i] - e2 / piv
        ok &= piv > 0
    return ok


def _pd_blocks(diag: np.ndarray, eblk: np.ndarray, info: int | None = None) -> np.ndarray:
    """Positive definiteness of each stacked block. LAPACK dpttrf factors block after block and stops
    at the first failing one, so the blocks before it are positive definite; the rest go to the
    vectorised pivot recursion. ``info``: a dptsv/dpttrf result already known for these blocks."""
    p, n = diag.shape
    pttrf = lapack.spttrf if diag.dtype == np.float32 else lapack.dpttrf
    if info is None:
        _d, _e, info = pttrf(diag.ravel(), _stack_off(eblk, n))
    ok = np.ones(p, dtype=bool)
    start = 0
    for _ in range(8):  # a few failing blocks: LAPACK again on the blocks after each
        if info == 0:
            return ok
        bad = start + (info - 1) // n
        ok[bad] = False
        start = bad + 1
        if start >= p:
            return ok
        _d, _e, info = pttrf(diag[start:].ravel(), _stack_off(eblk[start:], n))
    if info != 0:  # many: the vectorised pivot recursion for the rest
        ok[start:] = _pd_pivots(diag[start:], eblk[start:])
    return ok


def _solve_pd(diag: np.ndarray, eblk: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Solve the stacked tridiagonal systems (diag, eblk) x = rhs; returns (x, positive_definite).

    One LAPACK dptsv call (L D L^T) for the whole batch when every block is positive definite (the
    common case); otherwise the indefinite blocks are found and only the others are solved."""
    p, n = diag.shape
    ptsv = lapack.sptsv if diag.dtype == np.float32 else lapack.dptsv
    _d, _e, x, info = ptsv(diag.ravel(), _stack_off(eblk, n), rhs.reshape(-1, 1))
    if info == 0:
        return x.reshape(p, n), np.ones(p, dtype=bool)
    ok = _pd_blocks(diag, eblk, info)
    out = np.zeros((p, n), dtype=diag.dtype)
    if ok.any():
        k = int(ok.sum())
        _d, _e, xs, info = ptsv(diag[ok].ravel(), _stack_off(eblk[ok], n), rhs[ok].reshape(-1, 1))
        if info == 0:
            out[ok] = xs.reshape(k, n)
        else:  # pragma: no cover - round-off disagreement between the two tests: report as indefinite
            ok[:] = False
    return out, ok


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
    voxels are equal length L/m. ``steps``: load-continuation steps (default ``default_steps``);
    ``max_iter``: Newton iterations allowed per continuation step (and again for the final float64
    polish); ``tol``: on the scaled gradient (see RodSolution.residual), raised to the round-off
    floor 50 eps (N-1)^2 / (1 + q) when smaller (matters only for N in the thousands). Raises
    ValueError on bad input; NotImplementedError for the inchworm half model on the roller with
    gravity (on the ground the weight is part of the model)."""
    q_g = problem.q_gravity
    ground = problem.boundary == "inchworm_half" and problem.support == "ground"
    if q_g != 0.0 and problem.boundary == "inchworm_half" and not ground:
        raise NotImplementedError(
            "rod model: the inchworm half model on the roller with gravity is not implemented (the "
            "roller would carry the weight); set gravity off or use the ground support"
        )
    q_weight, q_g = (q_g, 0.0) if ground else (0.0, q_g)  # on the ground: the free shape first
    m = _as_batch(magnetization)
    if steps is not None and (
        isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1
    ):
        raise ValueError(f"steps must be a positive integer, got {steps!r}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ValueError(f"max_iter must be a positive integer, got {max_iter!r}")
    if not (isinstance(tol, (int, float)) and tol > 0 and math.isfinite(tol)):
        raise ValueError(f"tol must be a positive number, got {tol!r}")
    p, nvox = m.shape
    if p == 0:  # an empty population: empty arrays of the right shapes
        z = np.zeros((0, problem.nodes))
        e = np.zeros(0)
        if problem.boundary == "inchworm_half":
            return RodSolution(
                z, z.copy(), z.copy(), e, e.astype(bool), e.astype(int), e.copy(),
                z.astype(bool), z.copy(), e.copy(), e.copy(),
            )  # fmt: skip
        return RodSolution(z, z.copy(), z.copy(), e, e.astype(bool), e.astype(int), e.copy())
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
    x, y = _centreline(theta, problem.length_m)
    if problem.boundary != "inchworm_half":
        return RodSolution(
            x_m=x,
            y_m=y,
            theta_rad=theta,
            tip_angle_rad=theta[:, -1].copy(),
            converged=conv,
            iterations=iters,
            residual=res,
        )
    L = problem.length_m
    if ground:
        return _on_the_ground(problem, w, theta, conv, res, iters, q_weight, tol64)
    # inchworm half model: the foot on the ground line; designs that would dip below it get the
    # unilateral contact solve (the others are already constrained equilibria, with no force)
    y = y - y[:, -1:]
    lam = np.zeros((p, nn))
    touch = np.flatnonzero(conv & (np.min(y, axis=1) < -CONTACT_TOL * L))
    for c0 in range(0, touch.size, _CONTACT_CHUNK):
        rows = touch[c0 : c0 + _CONTACT_CHUNK]
        it_c = np.zeros(rows.size, dtype=int)
        ct = _contact_solve(w[rows], q, phi, theta[rows], tol64, it_c)
        theta[rows], lam[rows] = ct.theta, ct.lam
        conv[rows], res[rows] = ct.converged, ct.residual
        iters[rows] += it_c
    if touch.size:
        x[touch], y[touch] = _centreline(theta[touch], L)
        y[touch] -= y[touch, -1:]
    ground = y <= CONTACT_TOL * L
    ground[:, -1] = True  # the foot stands on the roller
    return _contact_solution(problem, x, y, theta, lam, conv, iters, res, ground)


_GROUND_STEPS = 1  # weight steps of the ground solve (each from the previous equilibrium)


def _on_the_ground(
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
        # the weight at once for all; for those not settled again with the every-node set, then in
        # small steps (each retry one batch for all of them)
        passes = (
            (_GROUND_STEPS, False, _GROUND_MAXIT),
            (_GROUND_STEPS, True, _GROUND_MAXIT),
            (_GROUND_RETRY_STEPS, True, 2 * _GROUND_MAXIT),
        )
        rows = np.flatnonzero(conv)
        for steps, polish, maxit in passes:
            for c0 in range(0, rows.size, _CONTACT_CHUNK):
                r = rows[c0 : c0 + _CONTACT_CHUNK]
                it_c = np.zeros(r.size, dtype=int)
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


# --- inchworm half model: unilateral ground contact ----------------------------------------------

CONTACT_TOL = 1e-9  # penetration, and height of a loaded node, allowed at a contact solution (/ L)
_RHO = 1e6  # augmented-Lagrangian penalty (dimensionless: EI/L^3 per unit of y/L)
_AL_OUTER = 3  # multiplier updates at most (phase 1)
_AL_TOL = 1e-7  # scaled-gradient tolerance of the phase-1 inner solves
_AL_MAXIT = 40  # Newton iterations per inner solve at most
_AS_MAXIT = 60  # Newton iterations of the active-set phase at most
_AS_LOOSE = 1e-5  # gradient and |y_A| at which the active set is updated
_SCHUR_MAX = 8  # active sets up to this size take the Schur-complement step (else the banded one)
_CONTACT_CHUNK = 512  # designs per contact batch (bounds the (P, n, k) Schur arrays)
_KL = 3  # half bandwidth of the interleaved (dy_k, V_k, dtheta_{k+1}) KKT system


def _sinc_and_derivatives(d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """S(d) = sin d / d and its first two derivatives; Taylor series where |d| is small (no 0/0)."""
    small = np.abs(d) < 0.05
    z = d * d
    s_s = 1.0 - z / 6.0 + z * z / 120.0 - z**3 / 5040.0
    s1_s = d * (-1.0 / 3.0 + z / 30.0 - z * z / 840.0 + z**3 / 45360.0)
    s2_s = -1.0 / 3.0 + z / 10.0 - z * z / 168.0 + z**3 / 6480.0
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
        self.F = h * sm * S
        self.Fa = 0.5 * h * (cm * S - sm * S1)
        self.Fb = 0.5 * h * (cm * S + sm * S1)
        self.Faa = 0.25 * h * (-sm * S - 2.0 * cm * S1 + sm * S2)
        self.Fbb = 0.25 * h * (-sm * S + 2.0 * cm * S1 + sm * S2)
        self.Fab = -0.25 * h * sm * (S + S2)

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


def _stack_offv(off: np.ndarray) -> np.ndarray:
    """Off-diagonal of P stacked tridiagonal blocks with per-entry couplings off (P, n-1)."""
    p, k = off.shape
    e = np.zeros((p, k + 1))
    e[:, :k] = off
    return e.ravel()[:-1]


def _tri_pd(diag: np.ndarray, off: np.ndarray) -> np.ndarray:
    """(P,) bool: is each tridiagonal block (diag (P, n), off (P, n-1)) positive definite?"""
    p, n = diag.shape
    ok = np.ones(p, dtype=bool)
    start = 0
    _d, _e, info = lapack.dpttrf(diag.ravel(), _stack_offv(off))
    for _ in range(8):  # LAPACK stops at the first failing block: restart after it, a few times
        if info == 0:
            return ok
        bad = start + (info - 1) // n
        ok[bad] = False
        start = bad + 1
        if start >= p:
            return ok
        _d, _e, info = lapack.dpttrf(diag[start:].ravel(), _stack_offv(off[start:]))
    if info == 0:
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


def _kkt_step(
    diag: np.ndarray,
    off: np.ndarray,
    seg: _Segments,
    g: np.ndarray,
    cy: np.ndarray,
    cv: np.ndarray,
    ry: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Newton step of the contact problem for all rows at once, in O(N) per design: the heights'
    increments dy_k and the shear multipliers V_k (of dy_k - dy_{k+1} + Fa_k dth_k + Fb_k dth_{k+1}
    = 0, the linearised rise of segment k) join dtheta, interleaved per node as (dy_k, V_k, dth_{k+1}),
    so the symmetric indefinite KKT matrix is banded (3 + 3) and the whole batch is one LAPACK dgbsv.
    Rows: theta_j: T dth + Fa_j V_j + Fb_{j-1} V_{j-1} = -g_j (T tridiagonal: diag, off);
    node i: cy_i dy_i + cv_i (V_i - V_{i-1}) = ry_i (penalty: cy = 1, cv = 1/rho, ry = 0 on the
    penalised nodes; exact contact: cy = 1, cv = 0, ry = -y_i; free: cy = 0, cv = 1, ry = 0).
    Returns (dtheta (P, n), V (P, n)); V is the change of the shear Lam (so of the forces, by jumps)."""
    p, n = g.shape
    m = 3 * n
    abt = np.zeros((p, m, 3 * _KL + 1))  # the band storage, transposed: Fortran order for LAPACK
    rhs = np.zeros((p, m))

    def put(r0: int, c0: int, k0: int, k1: int, val: np.ndarray) -> None:
        """A[r0 + 3k, c0 + 3k] = val[:, k - k0] for k in k0..k1-1 (one band, strided)."""
        abt[:, c0 + 3 * k0 : c0 + 3 * k1 : 3, 2 * _KL + r0 - c0] = val

    # node rows (dy_k): cy dy_k + cv V_k - cv V_{k-1}
    put(0, 0, 0, n, cy)
    put(0, 1, 0, n, cv)
    put(0, -2, 1, n, -cv[:, 1:])
    rhs[:, 0::3] = ry
    # segment rows (V_k): dy_k - dy_{k+1} + Fa_k dth_k + Fb_k dth_{k+1}
    put(1, 0, 0, n, 1.0)
    put(1, 3, 0, n - 1, -1.0)
    put(1, -1, 1, n, seg.Fa[:, 1:])
    put(1, 2, 0, n, seg.Fb)
    # theta rows (dth_{k+1}): tridiagonal T plus Fa_{k+1} V_{k+1} + Fb_k V_k
    put(2, 2, 0, n, diag)
    put(2, -1, 1, n, off)
    put(2, 5, 0, n - 1, off)
    put(2, 1, 0, n, seg.Fb)
    put(2, 4, 0, n - 1, seg.Fa[:, 1:])
    rhs[:, 2::3] = -g
    _lu, _piv, x, info = lapack.dgbsv(
        _KL, _KL, abt.reshape(p * m, 3 * _KL + 1).T, rhs.reshape(-1, 1), overwrite_ab=1, overwrite_b=1
    )
    if info != 0:  # pragma: no cover - singular only for degenerate active sets (dependent rows)
        x = np.full((p * m, 1), np.nan)
    x = x.reshape(p, m)
    return x[:, 2::3], x[:, 1::3]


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

    def lagrangian(self, th: np.ndarray, w: np.ndarray, seg: _Segments, lam: np.ndarray):
        """Gradient of U - lam.y, the tridiagonal Hessian of it (diag, off) and its scaled max norm."""
        gl, dl, ol = seg.lagrangian_terms(lam)
        g = self.mesh.kmul(th) + self.q * w * np.sin(th - self.phi) + gl
        diag = self.mesh.kdiag + self.q * w * np.cos(th - self.phi) + dl
        return g, diag, ol - 1.0 / self.mesh.h, np.max(np.abs(g) * self.inv_lump, axis=1)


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
        # the Schur-complement step where T is positive definite and A small, else the banded one
        sc = _tri_pd(diag, off) & (AA.sum(axis=1) <= _SCHUR_MAX)
        dth, dlam = np.zeros_like(T), np.zeros_like(L)
        step = _schur_step(diag[sc], off[sc], _seg_rows(seg, sc), G[sc], AA[sc], y[sc]) if sc.any() else None
        if step is None:
            sc[:] = False
        else:
            dth[sc], dlam[sc] = step
        bd = ~sc
        if bd.any():
            d_, v = _kkt_step(
                diag[bd], off[bd], _seg_rows(seg, bd), G[bd], AA[bd].astype(float),
                np.where(AA[bd], 0.0, 1.0), np.where(AA[bd], -y[bd], 0.0),
            )  # fmt: skip
            dth[bd], dlam[bd] = d_, np.diff(v, axis=1, prepend=0.0)
        smax = np.max(np.abs(dth), axis=1)
        a = np.minimum(1.0, _TRUST_RAD / np.maximum(smax, 1e-300))[:, None]
        T = T + np.nan_to_num(a * dth)
        L = L + np.nan_to_num(a * dlam)
    th[idx], lam[idx] = T, L
    return th, lam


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
    order = np.argsort(~act, axis=1, kind="stable")[:, :k]  # the active nodes first, padded
    use = np.take_along_axis(act, order, axis=1)
    gj = seg.Fb.copy()  # d(sum of rises from node i on)/d theta_j for j > i: Fa_j + Fb_{j-1}
    gj[:, :-1] += seg.Fa[:, 1:]
    j = np.arange(1, n + 1)[None, :, None]
    i = order[:, None, :]
    U = np.where(j > i, -gj[:, :, None], 0.0)  # (P, n, k): columns d y_i / d theta
    fa_i = np.take_along_axis(seg.Fa, order, axis=1)
    U = np.where((j == i) & (i > 0), -fa_i[:, None, :], U)
    U *= use[:, None, :]
    rhs = np.concatenate([-g[:, :, None], U], axis=2)
    _d, _e, x, info = lapack.dptsv(diag.ravel(), _stack_offv(off), rhs.reshape(p * n, k + 1))
    if info != 0:
        return None
    x = x.reshape(p, n, k + 1)
    yv, z = x[:, :, 0], x[:, :, 1:]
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


def _dip_bottoms(y: np.ndarray) -> np.ndarray:
    """(P, N-1) bool: nodes below the ground (by more than CONTACT_TOL) that are the lowest of their
    dip (a local minimum of y; node N-1, the foot, is at 0)."""
    ext = np.concatenate([np.full((y.shape[0], 1), np.inf), y, np.zeros((y.shape[0], 1))], axis=1)
    return (y < -CONTACT_TOL) & (y <= ext[:, :-2]) & (y <= ext[:, 2:])


def _seg_rows(seg: _Segments, rows: np.ndarray) -> _Segments:
    out = _Segments.__new__(_Segments)
    for name in ("F", "Fa", "Fb", "Faa", "Fbb", "Fab"):
        setattr(out, name, getattr(seg, name)[rows])
    return out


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
    pd = _tri_pd(diag, off)
    for r in np.flatnonzero(ok & ~pd):
        pd[r] = _reduced_hessian_pd(seg, lam[r], diag[r], off[r], r)
    lam_n = np.concatenate([np.maximum(lam, 0.0), np.zeros((lam.shape[0], 1))], axis=1)
    return _Contact(theta=_full(th), lam=lam_n, converged=ok & pd, residual=res)


def _reduced_hessian_pd(seg: _Segments, lam: np.ndarray, diag: np.ndarray, off: np.ndarray, r: int) -> bool:
    """Dense second-order test for one design: Z^T H Z positive definite, Z an orthonormal basis of
    the null space of the loaded nodes' height gradients d y_i / d theta (i with lam_i > 0)."""
    H = np.diag(diag) + np.diag(off, 1) + np.diag(off, -1)
    nodes = np.flatnonzero(lam > 0.0)
    n = diag.size
    if nodes.size:
        g = seg.Fb[r].copy()
        g[:-1] += seg.Fa[r, 1:]
        j = np.arange(1, n + 1)[None, :]
        J = np.where(j > nodes[:, None], -g[None, :], 0.0)
        inner = nodes[nodes > 0]
        J[np.flatnonzero(nodes > 0), inner - 1] = -seg.Fa[r, inner]
        _u, s, vt = np.linalg.svd(J, full_matrices=True)
        rank = int(np.sum(s > 1e-12 * max(1.0, s[0])))
        Z = vt[rank:].T
    else:
        Z = np.eye(n)
    return Z.shape[1] == 0 or bool(np.linalg.eigvalsh(Z.T @ H @ Z)[0] > 0.0)


# --- inchworm half model on the ground: the weight and a one-sided foot ----------------------------

_GROUND_MAXIT = 30  # active-set Newton iterations of one weight step at most (x 3 letting every node join)
_FORCE_ROUNDOFF = 1e-12  # nodal forces down to -this x (1 + q + q_g) count as zero (round-off)
_GROUND_RETRY_STEPS = 12  # weight steps for the designs the one-step solve does not settle


def _ground_weights(nodes: int) -> np.ndarray:
    """(N,) trapezoid weights tau_i of the nodal heights: the weight's potential is q_g sum tau_i Y_i
    (rho A g int y ds by the trapezoid rule on the exact nodal heights, so a flat beam carries exactly
    q_g tau_i on node i; tau sums to 1)."""
    tau = np.full(nodes, 1.0 / (nodes - 1))
    tau[[0, -1]] *= 0.5
    return tau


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
    with one more unknown, the foot's height increment dy_n (after (dy_k, V_k, dth_{k+1}), k < n), tied
    to the last segment's rise. Its row: loaded foot, dy_n = -Y_n; lifted foot, the balance of the
    free height, -V_{n-1} = -rY (rY = q_g - sum lam: total ground force = weight). act (P, N) loaded
    nodes, Y (P, N) heights above the ground. Returns (dtheta (P, n), dY_foot (P,), dlam (P, N))."""
    p, n = g.shape
    m = 3 * n + 1
    abt = np.zeros((p, m, 3 * _KL + 1))
    rhs = np.zeros((p, m))

    def put(r0: int, c0: int, k0: int, k1: int, val) -> None:
        abt[:, c0 + 3 * k0 : c0 + 3 * k1 : 3, 2 * _KL + r0 - c0] = val

    cy = act[:, :n].astype(float)
    cv = 1.0 - cy
    put(0, 0, 0, n, cy)
    put(0, 1, 0, n, cv)
    put(0, -2, 1, n, -cv[:, 1:])
    rhs[:, 0 : 3 * n : 3] = np.where(act[:, :n], -Y[:, :n], 0.0)
    put(1, 0, 0, n, 1.0)
    put(1, 3, 0, n, -1.0)  # the last segment's rise moves the foot too
    put(1, -1, 1, n, seg.Fa[:, 1:])
    put(1, 2, 0, n, seg.Fb)
    put(2, 2, 0, n, diag)
    put(2, -1, 1, n, off)
    put(2, 5, 0, n - 1, off)
    put(2, 1, 0, n, seg.Fb)
    put(2, 4, 0, n - 1, seg.Fa[:, 1:])
    rhs[:, 2 : 3 * n : 3] = -g
    foot = act[:, n]
    abt[:, 3 * n, 2 * _KL] = foot.astype(float)  # A[3n, 3n]
    abt[:, 3 * n - 2, 2 * _KL + 2] = np.where(foot, 0.0, -1.0)  # A[3n, 3n - 2]
    rhs[:, 3 * n] = np.where(foot, -Y[:, n], -rY)
    _lu, _piv, x, info = lapack.dgbsv(
        _KL, _KL, abt.reshape(p * m, 3 * _KL + 1).T, rhs.reshape(-1, 1), overwrite_ab=1, overwrite_b=1
    )
    if info != 0:  # pragma: no cover - singular only for degenerate active sets
        x = np.full((p * m, 1), np.nan)
    x = x.reshape(p, m)
    v = x[:, 1 : 3 * n : 3]
    dlam = np.zeros((p, n + 1))
    dlam[:, :n] = np.where(act[:, :n], np.diff(v, axis=1, prepend=0.0), 0.0)
    dlam[:, n] = np.where(foot, rY - v[:, -1], 0.0)
    return x[:, 2 : 3 * n : 3], x[:, 3 * n], dlam


def _ground_state(cp: _ContactProblem, w, th, yf, lam, act, wt, q_g):
    """Segments, heights Y (P, N), the loaded foot's force closing the balance, the Lagrangian's
    gradient / Hessian (net nodal forces lam - q_g tau) and the residuals (theta, balance)."""
    n = cp.mesh.n
    seg = _Segments(_full(th), cp.mesh.h)
    Y = np.concatenate([seg.heights(), np.zeros((th.shape[0], 1))], axis=1) + yf[:, None]
    lam[:, n] = np.where(act[:, n], q_g - lam[:, :n].sum(axis=1), 0.0)
    g, diag, off, _r = cp.lagrangian(th, w, seg, lam[:, :n] - wt[:n])
    r = np.max(np.abs(g) * cp.inv_lump, axis=1)
    rY = q_g - lam.sum(axis=1)
    return seg, Y, g, diag, off, r, rY


def _ground_lagrangian(cp: _ContactProblem, w, th, seg: _Segments, lam, act, wt, q_g):
    """``_ground_state`` after a change of the forces only: (gradient, diag, off, rY)."""
    n = cp.mesh.n
    lam[:, n] = np.where(act[:, n], q_g - lam[:, :n].sum(axis=1), 0.0)
    g, diag, off, _r = cp.lagrangian(th, w, seg, lam[:, :n] - wt[:n])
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
    order = np.argsort(~act, axis=1, kind="stable")[:, :k]  # loaded nodes first, padded
    use = np.take_along_axis(act, order, axis=1)
    gj = seg.Fb.copy()
    gj[:, :-1] += seg.Fa[:, 1:]
    j = np.arange(1, n + 1)[None, :, None]
    i = order[:, None, :]
    U = np.where(j > i, -gj[:, :, None], 0.0)  # (P, n, k): d Y_i / d theta_j
    fa = np.concatenate([seg.Fa, np.zeros((p, 1))], axis=1)  # the foot (node n) has no segment after it
    fa_i = np.take_along_axis(fa, order, axis=1)
    U = np.where((j == i) & (i > 0), -fa_i[:, None, :], U)
    U *= use[:, None, :]
    rhs = np.concatenate([-g[:, :, None], U], axis=2)
    _d, _e, x, info = lapack.dptsv(diag.ravel(), _stack_offv(off), rhs.reshape(p * n, k + 1))
    if info != 0:
        return None
    x = x.reshape(p, n, k + 1)
    yv, z = x[:, :, 0], x[:, :, 1:]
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


def _ground_bottoms(Y: np.ndarray) -> np.ndarray:
    """(P, N) bool: nodes below the ground (by more than CONTACT_TOL) lowest in their dip."""
    inf = np.full((Y.shape[0], 1), np.inf)
    ext = np.concatenate([inf, Y, inf], axis=1)
    return (Y < -CONTACT_TOL) & (Y <= ext[:, :-2]) & (Y <= ext[:, 2:])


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
        seg, Y, G, diag, off, r, rY = _ground_state(cp, W, T, YF, L, AA, wt, q_g)
        r = r * scale
        rys = np.abs(rY) / (1.0 + abs(cp.q) + q_g)
        yerr = np.max(np.where(AA, np.abs(Y), 0.0), axis=1)
        settled = (r <= _AS_LOOSE) & (yerr <= _AS_LOOSE) & (rys <= _AS_LOOSE)
        neg = AA & (L < -ftol) & settled[:, None] & (AA.sum(axis=1) > 1)[:, None]
        has_neg = neg.any(axis=1)
        below = (Y < -CONTACT_TOL) & ~AA if every_node else _ground_bottoms(np.where(AA, 0.0, Y))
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
            T, W, YF, L, AA, DROP, Y, G, diag, off, neg, has_neg, add, rY, idx = (
                a_[k] for a_ in (T, W, YF, L, AA, DROP, Y, G, diag, off, neg, has_neg, add, rY, idx)
            )
            seg = _seg_rows(seg, k)
        if idx.size == 0:
            break
        rows = _release_worst(AA, DROP, L, neg, has_neg)
        AA |= add
        if rows.size or add.any():  # the forces changed (the heights did not)
            G, diag, off, rY = _ground_lagrangian(cp, W, T, seg, L, AA, wt, q_g)
        iters[idx] += 1
        # the Schur-complement step where T is positive definite and the set small, else the banded one
        sc = _tri_pd(diag, off) & (AA.sum(axis=1) <= _SCHUR_MAX)
        dth, dyf, dl = np.zeros_like(T), np.zeros_like(YF), np.zeros_like(L)
        step = (
            _schur_step_ground(diag[sc], off[sc], _seg_rows(seg, sc), G[sc], AA[sc], Y[sc], rY[sc])
            if sc.any()
            else None
        )
        if step is None:
            sc[:] = False
        else:
            dth[sc], dyf[sc], dl[sc] = step
        bd = ~sc
        if bd.any():
            dth[bd], dyf[bd], dl[bd] = _kkt_step_ground(
                diag[bd], off[bd], _seg_rows(seg, bd), G[bd], AA[bd], Y[bd], rY[bd]
            )
        smax = np.max(np.abs(dth), axis=1)
        a = np.minimum(1.0, _TRUST_RAD / np.maximum(smax, 1e-300))
        T = T + np.nan_to_num(a[:, None] * dth)
        YF = YF + np.nan_to_num(a * dyf)
        L = L + np.nan_to_num(a[:, None] * dl)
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
    for k in range(1, steps + 1):
        qk = q_g * k / steps
        th, yf, lam, act = _ground_active_set(cp, w, th, yf, lam, act, qk * tau, qk, tol, iters, False, maxit)
    out = _ground_kkt(cp, w, th, yf, lam, act, q_g * tau, q_g, tol)
    bad = np.flatnonzero(~out.converged)
    if bad.size and polish:
        it_b = np.zeros(bad.size, dtype=int)
        t1, y1, l1, a1 = _ground_active_set(
            cp, w[bad], th[bad], yf[bad], lam[bad], act[bad], q_g * tau, q_g, tol, it_b, True, maxit
        )
        iters[bad] += it_b
        o2 = _ground_kkt(cp, w[bad], t1, y1, l1, a1, q_g * tau, q_g, tol)
        for name in ("theta", "y_foot", "lam", "converged", "residual"):
            getattr(out, name)[bad] = getattr(o2, name)
    return out


def _ground_kkt(cp, w, th, yf, lam, act, wt, q_g, tol) -> _Ground:
    """The constrained-equilibrium test of the ground model (float64): forces >= 0 (the loaded foot's
    to round-off, as it closes the balance), total ground force = weight, the scaled gradient of the
    Lagrangian <= tol, no node below the ground and every loaded node on it (CONTACT_TOL), and the
    Hessian positive definite on the tangent space of the loaded constraints (``_contact_kkt``)."""
    lam = lam.copy()
    seg, Y, g, diag, off, r, rY = _ground_state(cp, w, th, yf, lam, act, wt, q_g)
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
    pd = _tri_pd(diag, off)
    for rr in np.flatnonzero(ok & ~pd):
        pd[rr] = _reduced_hessian_pd_ground(seg, loaded[rr], diag[rr], off[rr], rr)
    return _Ground(theta=_full(th), y_foot=yf, lam=np.where(act, lam, 0.0), converged=ok & pd, residual=res)


def _reduced_hessian_pd_ground(seg: _Segments, loaded: np.ndarray, diag, off, r: int) -> bool:
    """Dense second-order test for one design of the ground model: the unknowns are theta_1..theta_n
    and the foot height (no curvature), the loaded constraints Y_i = y_foot + y_i(theta) = 0."""
    n = diag.size
    H = np.zeros((n + 1, n + 1))
    H[:n, :n] = np.diag(diag) + np.diag(off, 1) + np.diag(off, -1)
    nodes = np.flatnonzero(loaded)
    g = seg.Fb[r].copy()
    g[:-1] += seg.Fa[r, 1:]
    j = np.arange(1, n + 1)[None, :]
    J = np.zeros((nodes.size, n + 1))
    J[:, :n] = np.where(j > nodes[:, None], -g[None, :], 0.0)
    inner = (nodes > 0) & (nodes < n)
    J[np.flatnonzero(inner), nodes[inner] - 1] = -seg.Fa[r, nodes[inner]]
    J[:, n] = 1.0
    _u, sv, vt = np.linalg.svd(J, full_matrices=True)
    rank = int(np.sum(sv > 1e-12 * max(1.0, sv[0])))
    Z = vt[rank:].T
    return Z.shape[1] == 0 or bool(np.linalg.eigvalsh(Z.T @ H @ Z)[0] > 0.0)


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


def branch_sensitive(
    problem: RodProblem, magnetization: np.ndarray, *, fine_steps: int | None = None, atol_rad: float = 1e-6
) -> np.ndarray:
    """(P,) bool: True where the default ramp and a fine ramp of the field (``fine_steps``, default
    max(20, 8 x default)) end on different equilibria, or either did not converge: designs near a
    fold whose shape depends on how the field is applied. Costs about 5x a plain solve. Measured: none
    of 2000 random 10-voxel designs at the paper's 40 mT; about 0.5 % at 100-200 mT."""
    m = _as_batch(magnetization)
    coarse = solve(problem, m)
    q_eff = problem.q_full * (float(np.max(np.abs(m))) if m.size else 0.0)
    fine = solve(problem, m, steps=fine_steps or max(20, 8 * default_steps(q_eff)))
    differ = np.max(np.abs(coarse.theta_rad - fine.theta_rad), axis=1, initial=0.0) > atol_rad
    return differ | ~coarse.converged | ~fine.converged


def hessian_tridiagonal(
    problem: RodProblem, magnetization: np.ndarray, theta_rad: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Main (P, N-1) and off (N-2,) diagonal of the dimensionless discrete Hessian at nodal angles
    theta (P, N), full field and gravity, free nodes only: a shape is stable iff it is positive definite.
    (Of the energy alone: for an inchworm design in ground contact stability is the reduced Hessian
    of the Lagrangian, which ``solve`` tests; see the module docstring.)"""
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


__all__ = [
    "CONTACT_TOL",
    "RodProblem",
    "RodSolution",
    "SUPPORTS",
    "branch_sensitive",
    "default_steps",
    "hessian_tridiagonal",
    "solve",
    "solve_levels",
    "voxel_load_weights",
]
