"""Compile the rod model's numba kernels once (``python -m design.rod.warmup``).

numba compiles design/rod/kernel.py on the first solve (about 15 s on a quiet 2-core machine) and
caches it beside the package (or in the user's cache when that is not writable); an install step
(.ci/run, through design.dynamics.warmup) pays it here instead of the first test or design.
"""

from __future__ import annotations

import time

import numpy as np

from design.rod import RodProblem, solve


def warm() -> float:
    """Solve two tiny cantilevers (float32 ramp, float64 polish, centreline); the wall time in s."""
    t0 = time.perf_counter()
    pb = RodProblem(0.05, 4.8e-3, 0.9e-3, 9e5, 7e4, 0.04, 1.5, nodes=11)
    solve(pb, np.array([[1.0, -1.0], [0.5, 0.0]]))
    return time.perf_counter() - t0


if __name__ == "__main__":
    print(f"rod model kernels compiled or loaded from cache in {warm():.1f} s")
