"""Compile the rod model's numba kernels once (``python -m design.rod.warmup``).

numba compiles design/rod/kernel.py on the first solve and ground_kernel.py on the first inchworm
on the ground (about 15 s and 11 s on a quiet 2-core machine), and caches them beside the package (or in the user's cache when that is not writable); an install step
(.ci/run, through design.dynamics.warmup) pays it here instead of the first test or design.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from design.rod import RodProblem, solve


def warm() -> float:
    """Solve two tiny cantilevers (float32 ramp, float64 polish, centreline) and the same as an
    inchworm half on the ground (the contact kernel); the wall time in s."""
    t0 = time.perf_counter()
    pb = RodProblem(0.05, 4.8e-3, 0.9e-3, 9e5, 7e4, 0.04, 1.5, nodes=11)
    m = np.array([[1.0, -1.0], [0.5, 0.0]])
    solve(pb, m)
    ground = dataclasses.replace(
        pb, boundary="inchworm_half", support="ground", gravity_m_s2=9.80665, density_kg_m3=2400.0
    )
    solve(ground, m)
    return time.perf_counter() - t0


if __name__ == "__main__":
    print(f"rod model kernels compiled or loaded from cache in {warm():.1f} s")
