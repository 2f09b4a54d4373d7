"""The rod problem and its solution: geometry, stiffness, magnetisation, field and mesh of a beam
(RodProblem, wired from a design file), the equilibrium shapes of a population (RodSolution), and the
exact voxel -> node load weights.

The model, its numerics and measured figures: docs/rod-model.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from design.designfile import Design

Boundary = Literal["cantilever", "inchworm_half"]
BOUNDARIES = ("cantilever", "inchworm_half")
Support = Literal["ground", "roller"]
SUPPORTS = ("ground", "roller")  # the inchworm half model's foot (docs/rod-model.md)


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

    x_m: np.ndarray  # (P, N) centreline x; root at (0, 0) (inchworm_half: foot on y = 0, y >= 0)
    y_m: np.ndarray  # (P, N)
    theta_rad: np.ndarray  # (P, N) tangent angle at the nodes
    tip_angle_rad: np.ndarray  # (P,)
    converged: np.ndarray  # (P,) bool: gradient <= tol and Hessian positive definite (stable)
    iterations: np.ndarray  # (P,) int: Newton iterations summed over all continuation steps
    residual: np.ndarray  # (P,) final scaled gradient max_i |g_i / l_i| / (1 + q_full + q_gravity)
    # inchworm_half only (None for the cantilever): the ground contact, see docs/rod-model.md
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
