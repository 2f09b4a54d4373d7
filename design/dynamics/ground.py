"""The free inchworm on the ground: the full body as one Cosserat rod under a periodic field.

The body is the design's half model mirrored about its mid-plane: for a half design with levels
k_0 (mid) .. k_{m-1} (foot) the full beam, from the left foot to the right, has levels
-k_{m-1} .. -k_0, k_0 .. k_{m-1}. The sign flip keeps the magnetic couple antisymmetric, so a
uniform field exerts no net torque and the body arches symmetrically (docs/dynamics.md). It lies on
the plane y = 0 (PyElastica's RodPlaneContactWithAnisotropicFriction: a spring-damper normal force
and Coulomb friction whose coefficient depends on the direction of sliding along the body: forward
= +X, the tangent from the left foot to the right), under gravity along -Y and the magnetic body
couple of a FieldProgram. Inertia, shear and stretch are physical here (no scaling: contact and
weight load the rod). Reported: the centroid's displacement per field cycle (delta) and the peak
height of the body above its flat rest (h), paper Fig. 6f.
"""

from __future__ import annotations

import math
import time as _time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from design.body import full_body_levels
from design.designfile import DEFAULT_INK_DENSITY_KG_M3, Design
from design.dynamics import require_elastica
from design.dynamics.cantilever import CosseratBeam, SimulationDiverged
from design.dynamics.magnetic import MagneticTorques, element_moments_A_m2
from design.fieldprogram import FieldProgram

ea = require_elastica()

GRAVITY_M_S2 = 9.80665


@dataclass(frozen=True)
class GroundSettings:
    """Numerics and the ground (friction coefficients are assumptions: the paper gives none)."""

    elements: int = 40  # even: the mid-plane on a node
    damping_per_s: float = 2.0  # uniform damping rate (air, internal losses): light
    dt_factor: float = 0.4  # dt = dt_factor x min(dl, t sqrt(inertia_scale)) / sqrt(E / rho)
    # Rotary inertia x this: the shear-rotation mode of a thin section (frequency ~ sqrt(12 G / rho) / t)
    # would set dt by the thickness; 25 x lets the axial wave set it and changes the bending modes by
    # < 1 % (rotary inertia is ~t^2 / 12 / (L / pi)^2 of the translational).
    inertia_scale: float = 25.0
    mu_forward: float = 0.1  # kinetic = static, sliding toward +X (the easy direction)
    mu_backward: float = 0.3  # sliding toward -X
    mu_sideways: float = 0.3
    slip_velocity_tol_m_s: float = 1e-4
    penetration_m: float = 5e-6  # the contact spring sinks a flat element this far under its weight
    check_every_s: float = 0.01

    def __post_init__(self) -> None:
        if isinstance(self.elements, bool) or not isinstance(self.elements, int) or self.elements < 4:
            raise ValueError(f"ground settings: elements must be an integer >= 4, got {self.elements!r}")
        if self.elements % 2:
            raise ValueError(
                f"ground settings: elements must be even (mid-plane on a node), got {self.elements}"
            )
        for name in ("damping_per_s", "dt_factor", "inertia_scale", "slip_velocity_tol_m_s", "penetration_m",
                     "check_every_s"):  # fmt: skip
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"ground settings: {name} must be a positive number, got {v!r}")
        for name in ("mu_forward", "mu_backward", "mu_sideways"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"ground settings: {name} must be a number >= 0, got {v!r}")


@dataclass(frozen=True)
class GroundResult:
    """Time series at every check and the gait measures."""

    times_s: np.ndarray  # (k,)
    centroid_x_mm: np.ndarray  # (k,) mass centre along X
    height_mm: np.ndarray  # (k,) highest node above the flat rest height
    delta_mm: tuple[float, ...]  # centroid displacement over each full field cycle
    peak_height_mm: float  # h: the largest height_mm
    x_mm: np.ndarray  # (n + 1,) final centreline
    y_mm: np.ndarray
    steps: int
    dt_s: float
    wall_s: float
    nodes_mm: np.ndarray | None = None  # (k, 2, n + 1): centreline (x, y above flat rest) per check

    @property
    def delta_per_cycle_mm(self) -> float:
        return float(np.mean(self.delta_mm)) if self.delta_mm else 0.0


def full_body_beam(design: Design, density_kg_m3: float | None = None) -> CosseratBeam:
    """The half design (boundary inchworm_half) as the full body: twice as long, levels mirrored."""
    if design.boundary != "inchworm_half":
        raise ValueError(f"inchworm body: boundary must be inchworm_half, got {design.boundary!r}")
    beam, mat = design.beam, design.material
    m = mat.magnetization_A_m(beam.voxel_length_mm)
    rho = density_kg_m3 or mat.density_kg_m3 or DEFAULT_INK_DENSITY_KG_M3
    return CosseratBeam(
        length_m=2.0 * beam.length_mm * 1e-3,
        width_m=beam.width_mm * 1e-3,
        thickness_m=beam.thickness_mm * 1e-3,
        youngs_modulus_Pa=mat.youngs_modulus_Pa(),
        density_kg_m3=float(rho),
        magnetization_A_m=tuple(lv / beam.layers * m for lv in full_body_levels(design.levels)),
    )


class _Simulator(ea.BaseSystemCollection, ea.Forcing, ea.Damping, ea.Contact):
    pass


def _body_rod(beam: CosseratBeam, n: int, inertia_scale: float) -> object:
    """A straight rod from x = -L/2 to L/2 resting on y = 0 (centre at the contact radius)."""
    e, w, t, rho = beam.youngs_modulus_Pa, beam.width_m, beam.thickness_m, beam.density_kg_m3
    radius = math.sqrt(beam.area_m2 / math.pi)  # same area; PyElastica's contact uses it as the offset
    rod = ea.CosseratRod.straight_rod(
        n,
        np.array([-0.5 * beam.length_m, radius, 0.0]),
        np.array([1.0, 0.0, 0.0]),
        np.array([0.0, 1.0, 0.0]),
        beam.length_m,
        radius,
        rho,
        youngs_modulus=e,
        shear_modulus=e / 3.0,
    )
    i_in = w * t**3 / 12.0  # planar motion: out of plane and torsion take the in-plane I (as cantilever)
    rod.bend_matrix[0, 0, :] = e * i_in
    rod.bend_matrix[1, 1, :] = e * i_in
    rod.bend_matrix[2, 2, :] = e / 3.0 * 2.0 * i_in
    dl = beam.length_m / n
    for k, v in enumerate(np.array([i_in, i_in, 2.0 * i_in]) * rho * dl * inertia_scale):
        rod.mass_second_moment_of_inertia[k, k, :] = v
        rod.inv_mass_second_moment_of_inertia[k, k, :] = 1.0 / v
    return rod


def simulate_ground(
    beam: CosseratBeam,
    program: FieldProgram,
    settings: GroundSettings = GroundSettings(),
    *,
    duration_s: float | None = None,
    progress: Callable[[float, float], None] | None = None,
) -> GroundResult:
    """Run the body on the ground through ``program`` (and ``duration_s`` in all, default the
    program's). delta per cycle needs program.period_s; SimulationDiverged if the state blows up."""
    wall0 = _time.perf_counter()
    n = settings.elements
    rod = _body_rod(beam, n, settings.inertia_scale)
    radius = float(rod.radius[0])
    dl = beam.length_m / n
    moments = element_moments_A_m2(
        np.arange(n + 1) * dl, np.asarray(beam.magnetization_A_m), beam.length_m, beam.area_m2
    )
    sim = _Simulator()
    sim.append(rod)
    plane = ea.Plane(plane_origin=np.zeros(3), plane_normal=np.array([0.0, 1.0, 0.0]))
    sim.append(plane)
    m_elem = beam.density_kg_m3 * beam.area_m2 * dl
    k = m_elem * GRAVITY_M_S2 / settings.penetration_m
    mu = np.array([settings.mu_forward, settings.mu_backward, settings.mu_sideways])
    sim.detect_contact_between(rod, plane).using(
        ea.RodPlaneContactWithAnisotropicFriction,
        k=k,
        nu=2.0 * math.sqrt(k * m_elem),  # about critical for one element on its spring
        slip_velocity_tol=settings.slip_velocity_tol_m_s,
        static_mu_array=mu,
        kinetic_mu_array=mu,
    )
    sim.add_forcing_to(rod).using(ea.GravityForces, acc_gravity=np.array([0.0, -GRAVITY_M_S2, 0.0]))
    sim.add_forcing_to(rod).using(MagneticTorques, program=program, moments_material_A_m2=moments)
    c = math.sqrt(beam.youngs_modulus_Pa / beam.density_kg_m3)
    dt = settings.dt_factor * min(dl, beam.thickness_m * math.sqrt(settings.inertia_scale)) / c
    sim.dampen(rod).using(
        ea.AnalyticalLinearDamper, uniform_damping_constant=settings.damping_per_s, time_step=dt
    )
    sim.finalize()
    stepper = ea.PositionVerlet()
    t_end = program.duration_s if duration_s is None else float(duration_s)
    chunk = max(1, int(round(settings.check_every_s / dt)))
    mass = rod.mass / rod.mass.sum()
    times, cx, hy = [0.0], [float(mass @ rod.position_collection[0])], [0.0]
    shapes = [rod.position_collection[:2].copy()]
    t, steps = np.float64(0.0), 0
    while t < t_end - 0.5 * dt:
        for _ in range(min(chunk, int(math.ceil((t_end - t) / dt)))):
            t = stepper.step(sim, t, np.float64(dt))
            steps += 1
        pos = rod.position_collection
        if not np.all(np.isfinite(pos)) or np.max(np.abs(pos)) > 100 * beam.length_m:
            raise SimulationDiverged(f"inchworm on the ground diverged at t = {float(t):.4g} s", float(t))
        times.append(float(t))
        cx.append(float(mass @ pos[0]))
        hy.append(float(np.max(pos[1]) - radius))
        shapes.append(pos[:2].copy())
        if progress is not None:
            progress(float(t), t_end)
    ts, cxa = np.asarray(times), np.asarray(cx)
    delta: tuple[float, ...] = ()
    if program.period_s:
        marks = np.arange(0.0, ts[-1] + 1e-9, program.period_s)
        at = np.interp(marks, ts, cxa)
        delta = tuple(float(d) * 1e3 for d in np.diff(at))
    return GroundResult(
        times_s=ts,
        centroid_x_mm=cxa * 1e3,
        height_mm=np.asarray(hy) * 1e3,
        delta_mm=delta,
        peak_height_mm=float(np.max(hy)) * 1e3,
        x_mm=rod.position_collection[0].copy() * 1e3,
        y_mm=(rod.position_collection[1] - radius) * 1e3,
        steps=steps,
        dt_s=dt,
        wall_s=_time.perf_counter() - wall0,
        nodes_mm=(np.asarray(shapes) - np.array([0.0, radius])[None, :, None]) * 1e3,
    )


__all__ = ["GroundResult", "GroundSettings", "full_body_beam", "full_body_levels", "simulate_ground"]
