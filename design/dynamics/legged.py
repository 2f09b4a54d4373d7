"""A rigid body on magnetic legs on the ground (the paper's dog, Fig. 7) on PyElastica.

World frame: X forward (the paper's "right" in its side view), Y up, Z to the right; the ground is
y = 0, gravity -Y. The body is a PyElastica rigid body (a Cylinder whose mass and inertia are set to
those of the body's box) and every leg a Cosserat rod hanging from the body's underside at
(x_mm, z_mm) from its centre, root -> foot along world -Y (tilted by ``tilt_deg`` toward +X). Its
first element straddles the underside, centred on the root, and both its nodes and its directors are
held to the body by a stiff spring-damper joint written here (``_RootJoint``; PyElastica's
FixedJoint pulls a rod's node to the rigid body's *centre* and applies no moment arm), so the leg is
clamped at its root as design.dynamics.cantilever clamps it. Each leg carries its design's
magnetization as a body couple (design.dynamics.magnetic), gravity, uniform damping, and a node-wise
ground contact with Coulomb friction (``_FootGround``: a spring-damper normal force and a
regularised, anisotropic friction: forward = +X, backward, sideways = Z). docs/dynamics.md has the
assumptions, the frames and the measured gait.

Field angles are world angles (0 deg = +X = "right", 90 deg = up). In a leg's design frame (its x
axis the leg root -> foot) the same field is at ``world + 90 - tilt`` degrees: a right leg designed
for +90 deg is driven by a world 0 deg field, a left leg designed for -90 deg by world 180 deg.
"""

from __future__ import annotations

import math
import time as _time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from design.dynamics import require_elastica
from design.dynamics.cantilever import CosseratBeam, SimulationDiverged
from design.dynamics.magnetic import MagneticTorques, element_moments_A_m2
from design.fieldprogram import FieldProgram

ea = require_elastica()
import numba  # noqa: E402  (a dependency of pyelastica)

GRAVITY_M_S2 = 9.80665


@dataclass(frozen=True)
class RigidBodySpec:
    """The rigid body (a box): mass and size; legs hang from its underside."""

    mass_g: float
    length_mm: float  # along X
    width_mm: float  # along Z
    thickness_mm: float  # along Y

    def __post_init__(self) -> None:
        for name in ("mass_g", "length_mm", "width_mm", "thickness_mm"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"rigid body: {name} must be a positive finite number, got {v!r}")


@dataclass(frozen=True)
class LegMount:
    """A leg (its beam: levels root -> foot as CosseratBeam.from_design) under the body at (x, z) mm
    from the body's centre; ``tilt_deg`` swings the leg axis from -Y toward +X."""

    name: str
    beam: CosseratBeam
    x_mm: float
    z_mm: float
    tilt_deg: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"leg mount: name must be a non-empty string, got {self.name!r}")
        if not isinstance(self.beam, CosseratBeam):
            raise ValueError(
                f"leg mount {self.name}: beam must be a CosseratBeam, got {type(self.beam).__name__}"
            )
        for key in ("x_mm", "z_mm", "tilt_deg"):
            v = getattr(self, key)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f"leg mount {self.name}: {key} must be a finite number, got {v!r}")
        if abs(self.tilt_deg) >= 80.0:
            raise ValueError(
                f"leg mount {self.name}: tilt_deg must lie within +-80 deg, got {self.tilt_deg!r}"
            )

    @property
    def diagonal(self) -> str:
        """'FR+RL' for front-right and rear-left (x z > 0), 'FL+RR' for the other diagonal."""
        return "FR+RL" if self.x_mm * self.z_mm > 0 else "FL+RR"


@dataclass(frozen=True)
class LeggedSettings:
    """Numerics and the assumed ground (the paper gives no friction; its feet are Teflon-taped).

    Assumptions: Coulomb friction with static = kinetic, regularised below ``slip_velocity_m_s``
    (a viscous creep there, not true sticking); the ground spring sinks a foot ``penetration_m``
    under a quarter of the total weight; the contact radius is the leg's half thickness."""

    elements: int = 16  # per leg
    damping_per_s: float = 5.0  # uniform damping rate (legs and body): air and internal losses
    dt_factor: float = 0.4  # dt = dt_factor x min(dl, t sqrt(inertia_scale)) / sqrt(E / rho)
    inertia_scale: float = 25.0  # rotary inertia x this (as design.dynamics.ground: the thin section)
    mu_forward: float = 0.15  # Teflon-taped feet: slippery; sliding toward +X
    mu_backward: float = 0.15  # sliding toward -X
    mu_sideways: float = 0.15  # sliding along Z
    slip_velocity_m_s: float = 1e-3
    penetration_m: float = 2e-5
    contact_gap_mm: float = 0.05  # a foot "touches" when its lowest node is within this of the ground
    lift_clearance_mm: float = 1.0  # a pair "lifts" when both its feet clear the ground by this
    joint_stiffness_scale: float = 1.0  # root joint spring = this x E A / dl (and its rotation likewise)
    settle_s: float = 0.2  # field off for this long first: the dog settles on its feet (not reported)
    check_every_s: float = 0.005
    gravity: bool = True
    ground: bool = True
    hold_body: bool = False  # a test stand: the body fixed in space, each leg clamped at its root

    def __post_init__(self) -> None:
        if isinstance(self.elements, bool) or not isinstance(self.elements, int) or self.elements < 4:
            raise ValueError(f"legged settings: elements must be an integer >= 4, got {self.elements!r}")
        for name in ("damping_per_s", "dt_factor", "inertia_scale", "slip_velocity_m_s", "penetration_m",
                     "contact_gap_mm", "lift_clearance_mm", "joint_stiffness_scale", "check_every_s"):  # fmt: skip
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"legged settings: {name} must be a positive number, got {v!r}")
        for name in ("mu_forward", "mu_backward", "mu_sideways", "settle_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"legged settings: {name} must be a number >= 0, got {v!r}")


@dataclass(frozen=True)
class HalfCycle:
    """One half period of a periodic program: which feet lifted, when, and which diagonal pair."""

    index: int
    start_s: float
    end_s: float
    field_sign: int  # sign of the field at the half cycle's middle (0: off)
    lifted: tuple[str, ...]  # feet that lost contact at some time in the half cycle
    lift_s: dict[str, float]  # first loss of contact
    strike_s: dict[str, float]  # first contact again after the lift (absent: still up at the end)
    max_clearance_mm: dict[str, float]
    pair_lifted: str | None  # a diagonal pair both >= lift_clearance_mm while the other pair touched


@dataclass(frozen=True)
class LeggedResult:
    """Time series at every check (program time: 0 = the field program's start) and gait measures."""

    times_s: np.ndarray  # (k,)
    leg_names: tuple[str, ...]
    body_mm: np.ndarray  # (k, 3): centre x, y, z
    pitch_deg: np.ndarray  # (k,) nose (+X end) up positive
    roll_deg: np.ndarray  # (k,) right (+Z) side down positive
    foot_mm: np.ndarray  # (k, legs, 3): each leg's last node
    clearance_mm: np.ndarray  # (k, legs): lowest node of the leg above the ground (minus contact radius)
    normal_N: np.ndarray  # (k, legs): the ground's normal force on the leg
    contact: np.ndarray  # (k, legs) bool: clearance < contact_gap_mm or normal force > 0
    nodes_mm: np.ndarray  # (k, legs, 3, n + 1): every leg's centreline (the animation)
    half_cycles: tuple[HalfCycle, ...]
    delta_mm: tuple[float, ...]  # body X displacement over each field period
    total_weight_N: float
    body: RigidBodySpec
    steps: int
    dt_s: float
    wall_s: float

    @property
    def delta_per_cycle_mm(self) -> float:
        return float(np.mean(self.delta_mm)) if self.delta_mm else 0.0

    @property
    def alternates(self) -> bool:
        """Every half cycle lifted a diagonal pair and consecutive half cycles lifted different ones."""
        pairs = [h.pair_lifted for h in self.half_cycles]
        return bool(pairs) and all(pairs) and all(a != b for a, b in zip(pairs, pairs[1:]))


# The paper's dog (Fig. 7): a thick-paper body (assumed 30 x 16 x 0.5 mm, ~300 g/m^2: 0.15 g), legs
# 21 mm apart front to rear, 11.2 mm apart left to right (the 4.8 mm legs with a 6.4 mm gap: assumed).
PAPER_DOG_BODY = RigidBodySpec(mass_g=0.15, length_mm=30.0, width_mm=16.0, thickness_mm=0.5)


def dog_legs(
    front_right: CosseratBeam,
    front_left: CosseratBeam,
    rear_right: CosseratBeam,
    rear_left: CosseratBeam,
    *,
    spacing_mm: float = 21.0,
    track_mm: float = 11.2,
    tilt_deg: tuple[float, float] = (0.0, 0.0),
) -> tuple[LegMount, ...]:
    """Four legs FR, FL, RR, RL at x = +-spacing/2, z = +-track/2 (right = +Z); ``tilt_deg`` (front,
    rear) swings the legs' axes toward +X."""
    fx, rx, hz = 0.5 * spacing_mm, -0.5 * spacing_mm, 0.5 * track_mm
    return (
        LegMount("FR", front_right, fx, hz, tilt_deg[0]), LegMount("FL", front_left, fx, -hz, tilt_deg[0]),
        LegMount("RR", rear_right, rx, hz, tilt_deg[1]), LegMount("RL", rear_left, rx, -hz, tilt_deg[1]),
    )  # fmt: skip


def alternating_field(
    field_mT: float = 75.0,
    period_s: float = 1.0,
    cycles: int = 1,
    *,
    angle_deg: float = 0.0,
    rise_s: float = 0.05,
) -> FieldProgram:
    """The paper's alternating +-B square field (Fig. 7e) along a world angle (0 deg = "right")."""
    from dataclasses import replace

    from design.fieldprogram import square

    p = square(field_mT, period_s, cycles, rise_s=rise_s)
    return replace(
        p, angle_deg=tuple(float(angle_deg) for _ in p.angle_deg), name=f"{p.name}@{angle_deg:g}deg"
    )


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


class _Simulator(ea.BaseSystemCollection, ea.Constraints, ea.Connections, ea.Forcing, ea.Damping):
    pass


# --- building ----------------------------------------------------------------------------------------


def leg_directors(tilt_deg: float) -> np.ndarray:
    """Rows d1 (the design's y), d2 (+Z, the width), d3 (root -> foot) in world coordinates."""
    a = math.radians(tilt_deg)
    d3 = np.array([math.sin(a), -math.cos(a), 0.0])
    d1 = np.array([math.cos(a), math.sin(a), 0.0])
    return np.stack([d1, np.cross(d3, d1), d3])


def leg_field_angle_deg(world_angle_deg: float, tilt_deg: float = 0.0) -> float:
    """The world field angle in the leg's design frame (its x axis root -> foot)."""
    return world_angle_deg + 90.0 - tilt_deg


def _leg_rod(beam: CosseratBeam, n: int, root: np.ndarray, dirs: np.ndarray, inertia_scale: float):
    """The leg as a rod whose first element is centred on the root (as the cantilever's clamp)."""
    dl = beam.length_m / (n - 0.5)
    e, w, t, rho = beam.youngs_modulus_Pa, beam.width_m, beam.thickness_m, beam.density_kg_m3
    radius = math.sqrt(beam.area_m2 / math.pi)  # the section's area (mass, moment volume)
    rod = ea.CosseratRod.straight_rod(
        n, root - 0.5 * dl * dirs[2], dirs[2], dirs[0], n * dl, radius, rho,
        youngs_modulus=e, shear_modulus=e / 3.0,
    )  # fmt: skip
    i_in, i_out = w * t**3 / 12.0, t * w**3 / 12.0  # about d2 (in the X-Y plane) and about d1 (sideways)
    j_tor = w * t**3 / 3.0 * (1.0 - 0.63 * t / w)  # a thin strip's torsion constant
    rod.bend_matrix[0, 0, :] = e * i_out
    rod.bend_matrix[1, 1, :] = e * i_in
    rod.bend_matrix[2, 2, :] = e / 3.0 * j_tor
    for k, v in enumerate(np.array([i_out, i_in, i_in + i_out]) * rho * dl * inertia_scale):
        rod.mass_second_moment_of_inertia[k, k, :] = v
        rod.inv_mass_second_moment_of_inertia[k, k, :] = 1.0 / v
    return rod, dl


def _body(spec: RigidBodySpec, centre: np.ndarray):
    """A Cylinder along X carrying the box's mass and inertia (d1 = Y, d2 = Z, d3 = X)."""
    length, w, t = spec.length_mm * 1e-3, spec.width_mm * 1e-3, spec.thickness_mm * 1e-3
    mass = spec.mass_g * 1e-3
    radius = 0.5 * math.sqrt(w * t)
    volume = math.pi * radius**2 * length
    body = ea.Cylinder(
        centre - np.array([0.5 * length, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]),
        length, radius, mass / volume,
    )  # fmt: skip
    j = np.diag([mass * (length**2 + w**2), mass * (length**2 + t**2), mass * (w**2 + t**2)]) / 12.0
    body.mass_second_moment_of_inertia[:, :, 0] = j
    body.inv_mass_second_moment_of_inertia[:, :, 0] = np.linalg.inv(j)
    return body


def _check_layout(body: RigidBodySpec, legs: Sequence[LegMount]) -> None:
    if not legs:
        raise ValueError("legged body: at least one leg is needed")
    names = [leg.name for leg in legs]
    if len(set(names)) != len(names):
        raise ValueError(f"legged body: leg names must be unique, got {names}")
    for leg in legs:
        if abs(leg.x_mm) > 0.5 * body.length_mm or abs(leg.z_mm) > 0.5 * body.width_mm:
            raise ValueError(
                f"leg mount {leg.name}: ({leg.x_mm:g}, {leg.z_mm:g}) mm lies outside the body "
                f"({body.length_mm:g} x {body.width_mm:g} mm)"
            )
    for i, a in enumerate(legs):
        for b in legs[i + 1 :]:
            if (
                abs(a.x_mm - b.x_mm) < 0.5 * (a.beam.thickness_m + b.beam.thickness_m) * 1e3
                and abs(a.z_mm - b.z_mm) < 0.5 * (a.beam.width_m + b.beam.width_m) * 1e3
            ):
                raise ValueError(f"leg mounts {a.name} and {b.name} overlap")


# --- the run -----------------------------------------------------------------------------------------


def simulate_legged(
    body: RigidBodySpec,
    legs: Sequence[LegMount],
    program: FieldProgram,
    settings: LeggedSettings = LeggedSettings(),
    *,
    duration_s: float | None = None,
    progress: Callable[[float, float], None] | None = None,
) -> LeggedResult:
    """Settle (field off, ``settle_s``), then run ``program`` for ``duration_s`` (default its own).

    ``progress(t_s, total_s)`` at every check, in program time. Raises SimulationDiverged (with the
    program time reached) if the state turns non-finite or leaves any plausible range."""
    wall0 = _time.perf_counter()
    legs = tuple(legs)
    _check_layout(body, legs)
    n, s = settings.elements, settings
    leg_len = max(leg.beam.length_m for leg in legs)
    r_c = 0.5 * min(leg.beam.thickness_m for leg in legs)
    t_body = body.thickness_mm * 1e-3
    y_under = leg_len + r_c if s.ground else leg_len  # the body's underside: straight legs just touch
    centre = np.array([0.0, y_under + 0.5 * t_body, 0.0])
    sim = _Simulator()
    rb = None
    if not s.hold_body:
        rb = _body(body, centre)
        sim.append(rb)
    rods, grounds, dts = [], [], []
    leg_mass = 0.0
    for leg in legs:
        dirs = leg_directors(leg.tilt_deg)
        root = np.array([leg.x_mm * 1e-3, y_under, leg.z_mm * 1e-3])
        rod, dl = _leg_rod(leg.beam, n, root, dirs, s.inertia_scale)
        sim.append(rod)
        rods.append((rod, dl, root, dirs))
        leg_mass += float(rod.mass.sum())
        c = math.sqrt(leg.beam.youngs_modulus_Pa / leg.beam.density_kg_m3)
        dts.append(s.dt_factor * min(dl, leg.beam.thickness_m * math.sqrt(s.inertia_scale)) / c)
    dt = min(dts)
    weight = (leg_mass + (0.0 if s.hold_body else body.mass_g * 1e-3)) * GRAVITY_M_S2
    k_ground = max(weight, 1e-6) / len(legs) / s.penetration_m
    for leg, (rod, dl, root, dirs) in zip(legs, rods):
        beam = leg.beam
        moments = element_moments_A_m2(
            (np.arange(n + 1) - 0.5) * dl, np.asarray(beam.magnetization_A_m), beam.length_m, beam.area_m2
        )
        sim.add_forcing_to(rod).using(_DelayedField, program=program, moments_material_A_m2=moments,
                                      delay_s=s.settle_s)  # fmt: skip
        if s.gravity:
            sim.add_forcing_to(rod).using(ea.GravityForces, acc_gravity=np.array([0.0, -GRAVITY_M_S2, 0.0]))
        if s.ground:
            m_end = float(rod.mass[-1])
            sim.add_forcing_to(rod).using(
                _FootGround, r_c=r_c, k=k_ground, c=2.0 * math.sqrt(k_ground * m_end),
                mu=(s.mu_forward, s.mu_backward, s.mu_sideways), v_tol=s.slip_velocity_m_s, dt=dt,
                registry=grounds,
            )  # fmt: skip
        sim.dampen(rod).using(
            ea.AnalyticalLinearDamper, uniform_damping_constant=s.damping_per_s, time_step=dt
        )
        if rb is None:
            sim.constrain(rod).using(ea.FixedConstraint, constrained_position_idx=(0, 1),
                                     constrained_director_idx=(0,))  # fmt: skip
            continue
        ea_k = s.joint_stiffness_scale * beam.youngs_modulus_Pa * beam.area_m2 / dl
        m0 = float(rod.mass[0])
        j0 = float(np.min(np.diagonal(rod.mass_second_moment_of_inertia[:, :, 0])))
        # the rotation spring: as stiff as the node springs' couple (k dl^2), but its frequency held
        # under 0.5 / dt; both dampers at most one step's rate (explicit stability on coarse meshes)
        kt = min(ea_k * dl * dl, 0.25 * j0 / (dt * dt))
        nu = min(2.0 * math.sqrt(ea_k * m0), 0.5 * m0 / dt)
        nut = min(2.0 * math.sqrt(kt * j0), 0.5 * j0 / dt)
        r_local = rb.director_collection[:, :, 0] @ (
            np.stack([root + 0.5 * dl * dirs[2], root - 0.5 * dl * dirs[2]], axis=1) - centre[:, None]
        )
        rest = dirs @ rb.director_collection[:, :, 0].T  # leg directors in the body frame
        sim.connect(rb, rod, 0, 0).using(
            _RootJoint, k=ea_k, nu=nu, kt=kt, nut=nut,
            r_local=r_local, rest=rest,
        )  # fmt: skip
    if rb is not None:
        half = 0.5e-3 * np.array([body.length_mm, body.thickness_mm, body.width_mm])
        signs = np.array([[i, j, kk] for i in (-1, 1) for j in (-1, 1) for kk in (-1, 1)], dtype=float).T
        corners = rb.director_collection[:, :, 0] @ (signs * half[:, None])  # lab offsets -> body frame
        m_b = body.mass_g * 1e-3
        k_b = (m_b * GRAVITY_M_S2 / 4.0 / s.penetration_m) if s.ground else 0.0
        sim.add_forcing_to(rb).using(
            _BodyLoads, g=GRAVITY_M_S2 if s.gravity else 0.0, corners=corners, k=k_b,
            c=2.0 * math.sqrt(k_b * m_b / 4.0), mu=(s.mu_forward, s.mu_backward, s.mu_sideways),
            v_tol=s.slip_velocity_m_s, dt=dt,
        )  # fmt: skip
        sim.dampen(rb).using(
            ea.AnalyticalLinearDamper, uniform_damping_constant=s.damping_per_s, time_step=dt
        )
    sim.finalize()
    return _run(sim, rb, rods, grounds, legs, body, program, settings, dt, weight, r_c, duration_s,
                progress, wall0)  # fmt: skip


def _run(sim, rb, rods, grounds, legs, body, program, s, dt, weight, r_c, duration_s, progress, wall0):
    stepper = ea.PositionVerlet()
    t_prog = program.duration_s if duration_s is None else float(duration_s)
    if not (math.isfinite(t_prog) and t_prog > 0):
        raise ValueError(f"legged simulation: duration_s must be a positive number, got {duration_s!r}")
    t_end = s.settle_s + t_prog
    chunk = max(1, int(round(s.check_every_s / dt)))
    rec: dict[str, list] = {k: [] for k in ("t", "body", "pitch", "roll", "nodes", "normal")}
    t, steps = np.float64(0.0), 0
    scale = 10.0 * max(leg.beam.length_m for leg in legs) + 1e-3 * body.length_mm

    def record() -> None:
        if rb is not None:
            q = rb.director_collection[:, :, 0]
            rec["body"].append(rb.position_collection[:, 0].copy())
            rec["pitch"].append(math.degrees(math.atan2(q[2, 1], q[2, 0])))
            rec["roll"].append(math.degrees(math.atan2(-q[1, 1], q[1, 2])))
        else:
            rec["body"].append(np.full(3, np.nan))
            rec["pitch"].append(0.0)
            rec["roll"].append(0.0)
        rec["t"].append(float(t) - s.settle_s)
        rec["nodes"].append(np.stack([rod.position_collection.copy() for rod, *_ in rods]))
        rec["normal"].append(
            [float(g.normal.sum()) if g.normal is not None else 0.0 for g in grounds] or [0.0] * len(rods)
        )

    while t < t_end - 0.5 * dt:
        for _ in range(min(chunk, int(math.ceil((t_end - t) / dt)))):
            t = stepper.step(sim, t, np.float64(dt))
            steps += 1
        for rod, *_ in rods:
            pos = rod.position_collection
            if not np.all(np.isfinite(pos)) or np.max(np.abs(pos)) > scale:
                t_reached = float(t) - s.settle_s
                raise SimulationDiverged(f"legged simulation diverged at t = {t_reached:.4g} s", t_reached)
        if t >= s.settle_s - 0.5 * dt:
            record()
        if progress is not None:
            progress(max(0.0, float(t) - s.settle_s), t_prog)
    return _result(rec, legs, body, program, s, dt, weight, r_c, steps, wall0)


def _result(rec, legs, body, program, s, dt, weight, r_c, steps, wall0) -> LeggedResult:
    ts = np.asarray(rec["t"])
    nodes = np.asarray(rec["nodes"]) * 1e3  # (k, legs, 3, n + 1)
    body_mm = np.asarray(rec["body"]) * 1e3
    clearance = nodes[:, :, 1, :].min(axis=2) - r_c * 1e3
    normal = np.asarray(rec["normal"], dtype=float).reshape(len(ts), len(legs))
    contact = (clearance < s.contact_gap_mm) | (normal > 0.0) if s.ground else np.zeros_like(clearance, bool)
    names = tuple(leg.name for leg in legs)
    halves = _half_cycles(ts, names, [leg.diagonal for leg in legs], clearance, contact, program, s)
    delta: tuple[float, ...] = ()
    if program.period_s and not s.hold_body:
        marks = np.arange(0.0, ts[-1] + 1e-9, program.period_s)
        delta = tuple(float(d) for d in np.diff(np.interp(marks, ts, body_mm[:, 0])))
    return LeggedResult(
        times_s=ts, leg_names=names, body_mm=body_mm, pitch_deg=np.asarray(rec["pitch"]),
        roll_deg=np.asarray(rec["roll"]), foot_mm=nodes[:, :, :, -1], clearance_mm=clearance,
        normal_N=normal, contact=contact, nodes_mm=nodes, half_cycles=halves, delta_mm=delta,
        total_weight_N=weight, body=body, steps=steps, dt_s=dt, wall_s=_time.perf_counter() - wall0,
    )  # fmt: skip


def _half_cycles(ts, names, diagonals, clearance, contact, program, s) -> tuple[HalfCycle, ...]:
    """Per half period of a periodic program (Fig. 7f): lifts, strikes and the lifted diagonal pair."""
    if not program.period_s or ts.size < 2:
        return ()
    half = 0.5 * program.period_s
    out = []
    for i in range(int(math.floor(ts[-1] / half + 1e-9))):
        a, b = i * half, (i + 1) * half
        sel = np.nonzero((ts > a) & (ts <= b + 1e-12))[0]
        if sel.size == 0:
            continue
        sign = int(np.sign(float(program.field_at(0.5 * (a + b))[0])))
        lifted, lift_s, strike_s, cmax = [], {}, {}, {}
        for j, name in enumerate(names):
            c = contact[sel, j]
            cmax[name] = float(clearance[sel, j].max())
            up = np.nonzero(~c)[0]
            if up.size:
                lifted.append(name)
                lift_s[name] = float(ts[sel[up[0]]])
                down = np.nonzero(c[up[0] :])[0]
                if down.size:
                    strike_s[name] = float(ts[sel[up[0] + down[0]]])
        pair = None
        for p in ("FR+RL", "FL+RR"):
            mine = [j for j, d in enumerate(diagonals) if d == p]
            other = [j for j, d in enumerate(diagonals) if d != p]
            if not mine or not other:
                continue
            ok = np.all(clearance[np.ix_(sel, mine)] >= s.lift_clearance_mm, axis=1) & np.all(
                contact[np.ix_(sel, other)], axis=1
            )
            if np.any(ok):
                pair = p
        out.append(HalfCycle(i, a, b, sign, tuple(lifted), lift_s, strike_s, cmax, pair))
    return tuple(out)


__all__ = [
    "PAPER_DOG_BODY",
    "alternating_field",
    "dog_legs",
    "HalfCycle",
    "LegMount",
    "LeggedResult",
    "LeggedSettings",
    "RigidBodySpec",
    "leg_directors",
    "leg_field_angle_deg",
    "simulate_legged",
]
