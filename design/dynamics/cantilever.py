"""A design's cantilever as a PyElastica Cosserat rod under a field program: the static model's check.

The beam (length, width, thickness = layers x layer height, E from the material) is a straight rod
along +X with the design's per-voxel magnetization along its tangent, loaded only by the magnetic
body couple (design.dynamics.magnetic), damped, and clamped so that the held element's *centre* sits
on the root: the rod starts at x = -dl/2 with dl = L / (n - 1/2), the clamp holds its first two
nodes and first director, and the free tip is at s = L. (PyElastica's usual clamp of the first
element of a rod starting at 0 clamps at s = dl/2 and shortens the beam by dl/2: 0.35-0.9 % of L.)

With body couples only and a free tip the internal force vanishes at equilibrium, so the stretch and
shear stiffness and the inertia do not change the steady shape. The check uses that: it softens
shear/stretch (``shear_scale``) and raises the rotational inertia (``inertia_scale``) so that the
stable time step is set by bending alone (a few times larger), a documented numerical choice for the
steady state only; a dynamic (gait) simulation must keep both at 1. docs/dynamics.md has the numbers.
"""

from __future__ import annotations

import math
import time as _time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from design.designfile import DEFAULT_INK_DENSITY_KG_M3, Design
from design.dynamics import require_elastica
from design.dynamics.magnetic import MagneticTorques, element_moments_A_m2
from design.fieldprogram import FieldProgram, ramp

ea = require_elastica()


class SimulationDiverged(RuntimeError):
    """The rod's state became non-finite or left any plausible range; ``time_s`` is where."""

    def __init__(self, message: str, time_s: float) -> None:
        super().__init__(message)
        self.time_s = time_s


@dataclass(frozen=True)
class CosseratBeam:
    """What the Cosserat rod needs of a beam (SI): geometry, stiffness, density, M per voxel."""

    length_m: float
    width_m: float
    thickness_m: float
    youngs_modulus_Pa: float
    density_kg_m3: float
    magnetization_A_m: tuple[float, ...]  # signed, along +s (root -> tip), one per equal voxel

    def __post_init__(self) -> None:
        for name in ("length_m", "width_m", "thickness_m", "youngs_modulus_Pa", "density_kg_m3"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"cosserat beam: {name} must be a positive finite number, got {v!r}")
        if not self.magnetization_A_m or not all(math.isfinite(float(m)) for m in self.magnetization_A_m):
            raise ValueError(
                f"cosserat beam: magnetization_A_m must be finite numbers, got {self.magnetization_A_m!r}"
            )

    @property
    def area_m2(self) -> float:
        return self.width_m * self.thickness_m

    @property
    def bending_stiffness_N_m2(self) -> float:
        """In-plane EI (bending about the width axis, Z): E w t^3 / 12, as design.rod."""
        return self.youngs_modulus_Pa * self.width_m * self.thickness_m**3 / 12.0

    @classmethod
    def from_design(cls, design: Design, density_kg_m3: float | None = None) -> CosseratBeam:
        """mm -> m; E and M as design.rod.RodProblem.from_design; M(s) = level / layers * M."""
        beam, mat = design.beam, design.material
        if design.boundary != "cantilever":
            raise ValueError(f"cosserat cantilever: boundary {design.boundary!r} is not a cantilever")
        if mat.gravity:
            raise NotImplementedError("cosserat cantilever: gravity is not modelled in the static check yet")
        rho = density_kg_m3 or mat.density_kg_m3 or DEFAULT_INK_DENSITY_KG_M3
        m = mat.magnetization_A_m(beam.voxel_length_mm)
        return cls(
            length_m=beam.length_mm * 1e-3,
            width_m=beam.width_mm * 1e-3,
            thickness_m=beam.thickness_mm * 1e-3,
            youngs_modulus_Pa=mat.youngs_modulus_Pa(),
            density_kg_m3=float(rho),
            magnetization_A_m=tuple(lv / beam.layers * m for lv in design.levels),
        )


@dataclass(frozen=True)
class CosseratSettings:
    """Numerics of the steady-state run (defaults meet 1e-3 L on the check cases: docs/dynamics.md)."""

    elements: int = 50
    ramp_s: float = 0.5  # the default program: 0 -> B over ramp_s, then held for hold_s
    hold_s: float = 0.0
    damping_per_s: float = 14.0  # uniform (mass-proportional) damping rate: ~ critical for the first mode
    dt_factor: float = 0.38  # dt = dt_factor x the bending (and axial) stability scale
    shear_scale: float = 0.01  # shear/stretch stiffness x this (steady shape unchanged: module doc)
    inertia_scale: float = 500.0  # rotational inertia x this (steady shape unchanged)
    steady_residual_L: float = 1e-4  # steady when the estimated distance to equilibrium is below this x L
    max_settle_s: float = 4.0  # after the program, wait at most this long for the steady state
    check_every_s: float = 0.02  # divergence / steady checks (and progress callbacks) this often

    def __post_init__(self) -> None:
        if isinstance(self.elements, bool) or not isinstance(self.elements, int) or self.elements < 4:
            raise ValueError(f"cosserat settings: elements must be an integer >= 4, got {self.elements!r}")
        for name in ("ramp_s", "damping_per_s", "dt_factor", "shear_scale", "inertia_scale",
                     "steady_residual_L", "check_every_s"):  # fmt: skip
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"cosserat settings: {name} must be a positive number, got {v!r}")
        for name in ("hold_s", "max_settle_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"cosserat settings: {name} must be a number >= 0, got {v!r}")


@dataclass(frozen=True)
class CantileverResult:
    """The rod's final centreline from the root (s = 0) to the tip, and how the run went."""

    x_mm: np.ndarray  # (n + 1,): the root (0, 0), then nodes 1..n (node 1 at s = dl/2, node n the tip)
    y_mm: np.ndarray
    tip_mm: tuple[float, float]
    tip_angle_deg: float  # of the last element's tangent d3, from +X counter-clockwise
    steady: bool  # residual_L < steady_residual_L when the run stopped
    residual_L: float  # distance to equilibrium estimated as (max |a| / w1^2 + max |v| / w1) / L
    max_speed_m_s: float
    time_s: float  # simulated time reached
    steps: int
    dt_s: float
    elements: int
    wall_s: float


class _Simulator(ea.BaseSystemCollection, ea.Constraints, ea.Forcing, ea.Damping):
    pass


def build_rod(beam: CosseratBeam, settings: CosseratSettings) -> tuple[object, float]:
    """(rod, dl): the straight rod along +X, start at -dl/2, material properties set (module doc)."""
    n = settings.elements
    dl = beam.length_m / (n - 0.5)
    e, rho, w, t = beam.youngs_modulus_Pa, beam.density_kg_m3, beam.width_m, beam.thickness_m
    radius = math.sqrt(beam.area_m2 / math.pi)  # same area (mass, moment volume); stiffness set below
    rod = ea.CosseratRod.straight_rod(
        n,
        np.array([-0.5 * dl, 0.0, 0.0]),
        np.array([1.0, 0.0, 0.0]),  # d3, the tangent
        np.array([0.0, 1.0, 0.0]),  # d1, the thickness direction; d2 = d3 x d1 = +Z (the width)
        n * dl,
        radius,
        rho,
        youngs_modulus=e,
        shear_modulus=e / 3.0,
    )
    # In plane: bending about d2 (Z) with I = w t^3 / 12. Out of plane and in torsion the planar check
    # carries no load, so they take the same I (the true out-of-plane I is (w/t)^2 ~ 28x larger and
    # would cut the stable step ~5x for nothing).
    i_in = w * t**3 / 12.0
    rod.bend_matrix[0, 0, :] = e * i_in
    rod.bend_matrix[1, 1, :] = e * i_in
    rod.bend_matrix[2, 2, :] = e / 3.0 * 2.0 * i_in
    rod.shear_matrix[:] *= settings.shear_scale
    mass_j = np.array([i_in, i_in, 2.0 * i_in]) * rho * dl * settings.inertia_scale
    for k, v in enumerate(mass_j):
        rod.mass_second_moment_of_inertia[k, k, :] = v
        rod.inv_mass_second_moment_of_inertia[k, k, :] = 1.0 / v
    return rod, dl


def time_step_s(beam: CosseratBeam, settings: CosseratSettings) -> float:
    """Stable step: dt_factor x min(bending dl^2 sqrt(rho A / EI), axial dl / sqrt(k E / rho))."""
    dl = beam.length_m / (settings.elements - 0.5)
    bend = dl * dl * math.sqrt(beam.density_kg_m3 * beam.area_m2 / beam.bending_stiffness_N_m2)
    axial = dl / math.sqrt(settings.shear_scale * beam.youngs_modulus_Pa / beam.density_kg_m3)
    return settings.dt_factor * min(bend, axial)


def first_mode_rad_s(beam: CosseratBeam) -> float:
    """The unloaded cantilever's first bending frequency 3.516 sqrt(EI / (rho A L^4)); a field only
    stiffens the beam, so this is the slowest mode the steady-state estimate must allow for."""
    rho_a = beam.density_kg_m3 * beam.area_m2
    return 3.516 * math.sqrt(beam.bending_stiffness_N_m2 / (rho_a * beam.length_m**4))


def _residual_m(rod, w1: float) -> float:
    """Distance to equilibrium of the slowest mode: its unbalanced force (acceleration / w1^2, not
    zero at a turning point of the motion) plus its motion (speed / w1); the clamped nodes excluded."""
    acc = float(np.max(np.linalg.norm(rod.acceleration_collection[:, 2:], axis=0)))
    vel = float(np.max(np.linalg.norm(rod.velocity_collection[:, 2:], axis=0)))
    return acc / (w1 * w1) + vel / w1


def simulate_cantilever(
    beam: CosseratBeam,
    program: FieldProgram,
    settings: CosseratSettings = CosseratSettings(),
    *,
    progress: Callable[[float, float], None] | None = None,
) -> CantileverResult:
    """Run the clamped rod through ``program`` and on until steady (at most max_settle_s more).

    ``progress(time_s, end_s)`` is called at every check. Raises SimulationDiverged (with the time it
    reached) if the state becomes non-finite or a node leaves 10 L of the root."""
    wall0 = _time.perf_counter()
    rod, dl = build_rod(beam, settings)
    n = settings.elements
    edges = (np.arange(n + 1) - 0.5) * dl  # element k spans s in [(k - 1/2) dl, (k + 1/2) dl]
    moments = element_moments_A_m2(edges, np.asarray(beam.magnetization_A_m), beam.length_m, beam.area_m2)
    sim = _Simulator()
    sim.append(rod)
    sim.constrain(rod).using(
        ea.FixedConstraint, constrained_position_idx=(0, 1), constrained_director_idx=(0,)
    )
    sim.add_forcing_to(rod).using(MagneticTorques, program=program, moments_material_A_m2=moments)
    dt = time_step_s(beam, settings)
    sim.dampen(rod).using(
        ea.AnalyticalLinearDamper, uniform_damping_constant=settings.damping_per_s, time_step=dt
    )
    sim.finalize()
    stepper = ea.PositionVerlet()
    chunk = max(1, int(round(settings.check_every_s / dt)))
    t, steps = np.float64(0.0), 0
    t_program = program.duration_s
    t_end = t_program + settings.max_settle_s
    w1 = first_mode_rad_s(beam)
    r_tol = settings.steady_residual_L * beam.length_m
    residual = math.inf
    while True:
        for _ in range(chunk):
            t = stepper.step(sim, t, np.float64(dt))
        steps += chunk
        pos, vel = rod.position_collection, rod.velocity_collection
        if (
            not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel)))
            or np.max(np.abs(pos)) > 10 * beam.length_m
        ):
            raise SimulationDiverged(f"cosserat cantilever diverged at t = {float(t):.4g} s", float(t))
        residual = _residual_m(rod, w1)
        if progress is not None:
            progress(float(t), t_end)
        if t >= t_program and (residual <= r_tol or t >= t_end):
            break
    x = np.concatenate([[0.0], rod.position_collection[0, 1:]]) * 1e3
    y = np.concatenate([[0.0], rod.position_collection[1, 1:]]) * 1e3
    d3 = rod.director_collection[2, :, -1]
    return CantileverResult(
        x_mm=x,
        y_mm=y,
        tip_mm=(float(x[-1]), float(y[-1])),
        tip_angle_deg=math.degrees(math.atan2(d3[1], d3[0])),
        steady=residual <= r_tol,
        residual_L=residual / beam.length_m,
        max_speed_m_s=float(np.max(np.linalg.norm(rod.velocity_collection, axis=0))),
        time_s=float(t),
        steps=steps,
        dt_s=dt,
        elements=n,
        wall_s=_time.perf_counter() - wall0,
    )


def steady_state(
    design: Design,
    settings: CosseratSettings = CosseratSettings(),
    *,
    field_mT: float | None = None,
    field_angle_deg: float | None = None,
    progress: Callable[[float, float], None] | None = None,
) -> CantileverResult:
    """The design's cantilever under a slow ramp to its field (or the one given), held to steady state."""
    b = design.field.magnitude_mT if field_mT is None else field_mT
    a = design.field.angle_deg if field_angle_deg is None else field_angle_deg
    program = ramp(b, settings.ramp_s, hold_s=settings.hold_s, angle_deg=a)
    return simulate_cantilever(CosseratBeam.from_design(design), program, settings, progress=progress)


def static_tip_mm(
    design: Design, *, nodes: int = 401, field_mT: float | None = None, field_angle_deg: float | None = None
) -> tuple[float, float]:
    """The static model's (design.rod) tip at the design's field: the reference of the check."""
    from design.rod import RodProblem, solve_levels

    problem = RodProblem.from_design(design, nodes=nodes, field_mT=field_mT, field_angle_deg=field_angle_deg)
    sol = solve_levels(problem, np.asarray(design.levels), design.beam.layers)
    if not bool(sol.converged[0]):
        raise RuntimeError("static model did not converge for this design")
    return float(sol.x_m[0, -1]) * 1e3, float(sol.y_m[0, -1]) * 1e3


__all__ = [
    "CantileverResult",
    "CosseratBeam",
    "CosseratSettings",
    "SimulationDiverged",
    "build_rod",
    "simulate_cantilever",
    "first_mode_rad_s",
    "static_tip_mm",
    "steady_state",
    "time_step_s",
]
