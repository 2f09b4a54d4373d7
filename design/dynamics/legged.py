"""A rigid body on magnetic legs on the ground (the paper's dog, Fig. 7) on PyElastica.

World frame: X forward (the paper's "right" in its side view), Y up, Z to the right; the ground is
y = 0, gravity -Y. The body is a PyElastica rigid body (a Cylinder whose mass and inertia are set to
those of the body's box) and every leg a Cosserat rod hanging from the body's underside at
(x_mm, z_mm) from its centre, root -> foot along world -Y (tilted by ``tilt_deg`` toward +X). Its
first element straddles the underside, centred on the root, and both its nodes and its directors are
held to the body by a stiff spring-damper joint written here (``_RootJoint``; PyElastica's
FixedJoint pulls a rod's node to the rigid body's *centre* and applies no moment arm), so the leg is
clamped at its root as design.dynamics.cantilever clamps it (the parts: design.dynamics.legged_ops). Each leg carries its design's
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
from design.dynamics.legged_ops import _BodyLoads, _DelayedField, _FootGround, _RootJoint
from design.dynamics.magnetic import element_moments_A_m2
from design.fieldprogram import FieldProgram

ea = require_elastica()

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
        pair, held = None, 0  # both pairs may qualify (the old pair lands after a reversal): the longer wins
        for p in ("FR+RL", "FL+RR"):
            mine = [j for j, d in enumerate(diagonals) if d == p]
            other = [j for j, d in enumerate(diagonals) if d != p]
            if not mine or not other:
                continue
            ok = np.all(clearance[np.ix_(sel, mine)] >= s.lift_clearance_mm, axis=1) & np.all(
                contact[np.ix_(sel, other)], axis=1
            )
            if np.count_nonzero(ok) > held:
                pair, held = p, int(np.count_nonzero(ok))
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
