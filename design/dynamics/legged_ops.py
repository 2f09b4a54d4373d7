"""The dog's parts written for PyElastica 1.0 (design/dynamics/legged.py uses them): the root joint
that clamps a leg to the rigid body at an offset point, the node-wise ground under a leg, the body's
weight and its corners on the ground, and the field switched on after the settling time.

numba kernels, one call per system per step; docs/dynamics.md has the model and its parameters.
"""

from __future__ import annotations

import math

import numpy as np

from design.dynamics import require_elastica
from design.dynamics.magnetic import MagneticTorques
from design.fieldprogram import FieldProgram

ea = require_elastica()
import numba  # noqa: E402  (a dependency of pyelastica)

# --- kernels ---------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _joint_kernel(
    bx, bv, bq, bw, bf, bt, lx, lv, lq, lw, lf, lt, r_loc, rest, k, nu, kt, nut
):  # pragma: no cover
    """Spring-damper clamp of leg nodes 0, 1 to body points r_loc (body frame) and of the leg's first
    directors to rest @ Q_body; reactions (with their moment arms) onto the body."""
    # body: Q rows are its directors in lab coordinates; lab = Q^T local
    wlab = np.zeros(3)
    for a in range(3):
        wlab[a] = bq[0, a, 0] * bw[0, 0] + bq[1, a, 0] * bw[1, 0] + bq[2, a, 0] * bw[2, 0]
    tb = np.zeros(3)
    for i in range(2):
        r = np.zeros(3)
        for a in range(3):
            r[a] = bq[0, a, 0] * r_loc[0, i] + bq[1, a, 0] * r_loc[1, i] + bq[2, a, 0] * r_loc[2, i]
        vp0 = bv[0, 0] + wlab[1] * r[2] - wlab[2] * r[1]
        vp1 = bv[1, 0] + wlab[2] * r[0] - wlab[0] * r[2]
        vp2 = bv[2, 0] + wlab[0] * r[1] - wlab[1] * r[0]
        f0 = k * (bx[0, 0] + r[0] - lx[0, i]) + nu * (vp0 - lv[0, i])
        f1 = k * (bx[1, 0] + r[1] - lx[1, i]) + nu * (vp1 - lv[1, i])
        f2 = k * (bx[2, 0] + r[2] - lx[2, i]) + nu * (vp2 - lv[2, i])
        lf[0, i] += f0
        lf[1, i] += f1
        lf[2, i] += f2
        bf[0, 0] -= f0
        bf[1, 0] -= f1
        bf[2, 0] -= f2
        tb[0] -= r[1] * f2 - r[2] * f1
        tb[1] -= r[2] * f0 - r[0] * f2
        tb[2] -= r[0] * f1 - r[1] * f0
    # rotation: target leg directors D* = rest @ Qb; torque on the leg (lab) = kt/2 sum_j d_j x d*_j
    tl = np.zeros(3)
    for j in range(3):
        d = np.zeros(3)
        for a in range(3):
            d[a] = rest[j, 0] * bq[0, a, 0] + rest[j, 1] * bq[1, a, 0] + rest[j, 2] * bq[2, a, 0]
        c0 = lq[j, 1, 0] * d[2] - lq[j, 2, 0] * d[1]
        c1 = lq[j, 2, 0] * d[0] - lq[j, 0, 0] * d[2]
        c2 = lq[j, 0, 0] * d[1] - lq[j, 1, 0] * d[0]
        tl[0] += 0.5 * kt * c0
        tl[1] += 0.5 * kt * c1
        tl[2] += 0.5 * kt * c2
    wl = np.zeros(3)
    for a in range(3):
        wl[a] = lq[0, a, 0] * lw[0, 0] + lq[1, a, 0] * lw[1, 0] + lq[2, a, 0] * lw[2, 0]
    for a in range(3):
        tl[a] -= nut * (wl[a] - wlab[a])
        tb[a] -= tl[a]
    for j in range(3):
        lt[j, 0] += lq[j, 0, 0] * tl[0] + lq[j, 1, 0] * tl[1] + lq[j, 2, 0] * tl[2]
        bt[j, 0] += bq[j, 0, 0] * tb[0] + bq[j, 1, 0] * tb[1] + bq[j, 2, 0] * tb[2]


@numba.njit(cache=True)
def _ground_kernel(x, v, m, f, r_c, k, c, mu_f, mu_b, mu_s, v_tol, dt, normal):  # pragma: no cover
    """Node-wise ground y = 0: N = k depth - c v_y (>= 0), friction -mu N v_t / max(|v_t|, v_tol) per
    axis (mu_f sliding +X, mu_b -X, mu_s along Z), capped so one step cannot reverse the sliding."""
    for i in range(x.shape[1]):
        depth = r_c - x[1, i]
        if depth <= 0.0:
            normal[i] = 0.0
            continue
        n = k * depth - c * v[1, i]
        if n < 0.0:
            n = 0.0
        normal[i] = n
        vx = v[0, i]
        vz = v[2, i]
        s = math.sqrt(vx * vx + vz * vz)
        if s < v_tol:
            s = v_tol
        mux = mu_f if vx > 0.0 else mu_b
        cap = m[i] / dt
        gx = min(mux * n / s, cap)
        gz = min(mu_s * n / s, cap)
        f[0, i] -= gx * vx
        f[1, i] += n
        f[2, i] -= gz * vz


@numba.njit(cache=True)
def _body_kernel(x, v, q, w, f, t, mass, g, corners, k, c, mu_f, mu_b, mu_s, v_tol, dt):  # pragma: no cover
    """The body's weight, and the ground under its eight corners (as _ground_kernel, per corner)."""
    f[1, 0] -= mass * g
    wl = np.zeros(3)
    for a in range(3):
        wl[a] = q[0, a, 0] * w[0, 0] + q[1, a, 0] * w[1, 0] + q[2, a, 0] * w[2, 0]
    cap = mass / corners.shape[1] / dt
    for i in range(corners.shape[1]):
        r = np.zeros(3)
        for a in range(3):
            r[a] = q[0, a, 0] * corners[0, i] + q[1, a, 0] * corners[1, i] + q[2, a, 0] * corners[2, i]
        depth = -(x[1, 0] + r[1])
        if depth <= 0.0:
            continue
        vx = v[0, 0] + wl[1] * r[2] - wl[2] * r[1]
        vy = v[1, 0] + wl[2] * r[0] - wl[0] * r[2]
        vz = v[2, 0] + wl[0] * r[1] - wl[1] * r[0]
        n = k * depth - c * vy
        if n < 0.0:
            n = 0.0
        s = math.sqrt(vx * vx + vz * vz)
        if s < v_tol:
            s = v_tol
        mux = mu_f if vx > 0.0 else mu_b
        fx = -min(mux * n / s, cap) * vx
        fz = -min(mu_s * n / s, cap) * vz
        f[0, 0] += fx
        f[1, 0] += n
        f[2, 0] += fz
        tx = r[1] * fz - r[2] * n
        ty = r[2] * fx - r[0] * fz
        tz = r[0] * n - r[1] * fx
        for j in range(3):
            t[j, 0] += q[j, 0, 0] * tx + q[j, 1, 0] * ty + q[j, 2, 0] * tz


# --- PyElastica operators ----------------------------------------------------------------------------


class _RootJoint(ea.FixedJoint):
    """The leg's first element held to the body (module doc); system_one the body, two the leg."""

    def __init__(self, k, nu, kt, nut, r_local, rest) -> None:
        super().__init__(k, nu, kt, nut)
        self.r_local = np.ascontiguousarray(r_local, dtype=float)  # (3, 2) body-frame points of nodes 0, 1
        self.rest = np.ascontiguousarray(rest, dtype=float)  # leg directors in the body frame

    def apply_forces(self, system_one, index_one, system_two, index_two, time=np.float64(0.0)) -> None:
        b, leg = system_one, system_two
        _joint_kernel(
            b.position_collection, b.velocity_collection, b.director_collection, b.omega_collection,
            b.external_forces, b.external_torques, leg.position_collection, leg.velocity_collection,
            leg.director_collection, leg.omega_collection, leg.external_forces, leg.external_torques,
            self.r_local, self.rest, self.k, self.nu, self.kt, self.nut,
        )  # fmt: skip

    def apply_torques(self, system_one, index_one, system_two, index_two, time=np.float64(0.0)) -> None:
        pass  # forces and torques in one kernel (apply_forces)


class _FootGround(ea.NoForces):
    """The ground under one leg's nodes (_ground_kernel); keeps the last normal forces per node."""

    def __init__(self, r_c, k, c, mu, v_tol, dt, registry: list) -> None:
        super().__init__()
        registry.append(self)  # PyElastica builds the instance at finalize; the run reads its forces
        self.r_c, self.k, self.c, self.v_tol, self.dt = (
            float(r_c),
            float(k),
            float(c),
            float(v_tol),
            float(dt),
        )
        self.mu = tuple(float(u) for u in mu)
        self.normal: np.ndarray | None = None

    def apply_forces(self, system, time: np.float64 = np.float64(0.0)) -> None:
        if self.normal is None:
            self.normal = np.zeros(system.position_collection.shape[1])
        _ground_kernel(
            system.position_collection, system.velocity_collection, system.mass, system.external_forces,
            self.r_c, self.k, self.c, self.mu[0], self.mu[1], self.mu[2], self.v_tol, self.dt, self.normal,
        )  # fmt: skip


class _BodyLoads(ea.NoForces):
    """The body's weight (g may be 0) and the ground under its corners (body-frame points, (3, 8))."""

    def __init__(self, g, corners, k, c, mu, v_tol, dt) -> None:
        super().__init__()
        self.g, self.k, self.c, self.v_tol, self.dt = float(g), float(k), float(c), float(v_tol), float(dt)
        self.corners = np.ascontiguousarray(corners, dtype=float)
        self.mu = tuple(float(u) for u in mu)

    def apply_forces(self, system, time: np.float64 = np.float64(0.0)) -> None:
        _body_kernel(
            system.position_collection, system.velocity_collection, system.director_collection,
            system.omega_collection, system.external_forces, system.external_torques,
            float(np.ravel(system.mass)[0]), self.g, self.corners, self.k, self.c, self.mu[0], self.mu[1],
            self.mu[2], self.v_tol, self.dt,
        )  # fmt: skip


class _DelayedField(MagneticTorques):
    """The program's field ``delay_s`` late (off before): the settling time comes first."""

    def __init__(self, program: FieldProgram, moments_material_A_m2: np.ndarray, delay_s: float) -> None:
        super().__init__(program, moments_material_A_m2)
        self.delay_s = float(delay_s)

    def field_T(self, time: float) -> tuple[float, float]:
        if time < self.delay_s:
            return 0.0, 0.0
        return super().field_T(time - self.delay_s)


__all__ = ["_BodyLoads", "_DelayedField", "_FootGround", "_RootJoint"]
