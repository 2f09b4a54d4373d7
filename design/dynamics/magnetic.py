"""The magnetic body couple on a PyElastica Cosserat rod, driven by a FieldProgram.

Each element k carries a magnetic moment m_k = M(s) V_k m-hat fixed in its material frame (the
magnetization rotates with the material). In a uniform field B the couple on it is m_k x B; PyElastica
takes external torques in the material frame, where it reads m_k x (Q_k B) with Q_k the element's
director matrix (rows d1, d2, d3 in lab coordinates). This is the torque MagnetoPyElastica's
MagneticForces applies ((M V m) x (Q B)); written here for PyElastica 1.0 with a numba kernel.
No net force: a uniform field exerts none on a dipole.
"""

from __future__ import annotations

import numpy as np

from design.dynamics import require_elastica
from design.fieldprogram import FieldProgram

ea = require_elastica()
import numba  # noqa: E402  (a dependency of pyelastica)


@numba.njit(cache=True)
def _add_magnetic_torque(torques, moments, directors, bx, by, bz):  # pragma: no cover - numba
    """torques[:, k] += moments[:, k] x (Q_k B), all in the material frame of element k."""
    for k in range(moments.shape[1]):
        b0 = directors[0, 0, k] * bx + directors[0, 1, k] * by + directors[0, 2, k] * bz
        b1 = directors[1, 0, k] * bx + directors[1, 1, k] * by + directors[1, 2, k] * bz
        b2 = directors[2, 0, k] * bx + directors[2, 1, k] * by + directors[2, 2, k] * bz
        m0 = moments[0, k]
        m1 = moments[1, k]
        m2 = moments[2, k]
        torques[0, k] += m1 * b2 - m2 * b1
        torques[1, k] += m2 * b0 - m0 * b2
        torques[2, k] += m0 * b1 - m1 * b0


def element_moments_A_m2(
    element_edges_m: np.ndarray, voxel_magnetization_A_m: np.ndarray, length_m: float, area_m2: float
) -> np.ndarray:
    """Signed moment along the tangent of each element: A * integral of M(s) over the element's span
    clipped to the beam [0, L]; M is piecewise constant on equal voxels (exact, any mesh)."""
    mv = np.asarray(voxel_magnetization_A_m, dtype=float)
    vox_edges = np.linspace(0.0, length_m, mv.size + 1)
    cum = np.concatenate([[0.0], np.cumsum(mv * np.diff(vox_edges))])  # integral of M from 0
    e = np.clip(np.asarray(element_edges_m, dtype=float), 0.0, length_m)
    return area_m2 * np.diff(np.interp(e, vox_edges, cum))


class MagneticTorques(ea.NoForces):
    """Body couple (M V m) x (Q B(t)) on every element; B(t) from a FieldProgram (mT, deg)."""

    def __init__(self, program: FieldProgram, moments_material_A_m2: np.ndarray) -> None:
        super().__init__()
        m = np.asarray(moments_material_A_m2, dtype=float)
        if m.ndim == 1:  # along the tangent d3
            m = np.stack([np.zeros_like(m), np.zeros_like(m), m])
        if m.ndim != 2 or m.shape[0] != 3:
            raise ValueError(f"moments must have shape (n,) or (3, n), got {np.shape(moments_material_A_m2)}")
        self.program = program
        self.moments = np.ascontiguousarray(m)

    def field_T(self, time: float) -> tuple[float, float]:
        bx, by = self.program.vector_mT(time)
        return float(bx) * 1e-3, float(by) * 1e-3

    def apply_torques(self, system, time: np.float64 = np.float64(0.0)) -> None:
        bx, by = self.field_T(float(time))
        _add_magnetic_torque(system.external_torques, self.moments, system.director_collection, bx, by, 0.0)


__all__ = ["MagneticTorques", "element_moments_A_m2"]
