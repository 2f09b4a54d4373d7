"""Compile PyElastica's and our numba kernels once (``python -m design.dynamics.warmup``): the
simulations' and the rod model's (design.rod.warmup).

numba compiles a kernel on its first call and caches it beside the package; on a fresh install
that costs about a minute, which an install step (.ci/run) pays here instead of the first test or
the first ``simulate``. One tiny cantilever, one tiny body on the ground and a tiny two-legged body, a few steps each, call
every kernel the simulations use with the same argument types, so later runs load them from cache.
"""

from __future__ import annotations

import time

from design.dynamics.cantilever import CosseratBeam, CosseratSettings, simulate_cantilever
from design.dynamics.ground import GroundSettings, simulate_ground
from design.dynamics.legged import LeggedSettings, LegMount, RigidBodySpec, simulate_legged
from design.fieldprogram import ramp, triangle
from design.rod import warmup as rod_warmup

_BEAM = CosseratBeam(
    length_m=0.02, width_m=0.004, thickness_m=0.0009, youngs_modulus_Pa=9e5, density_kg_m3=2400.0,
    magnetization_A_m=(7e4, -7e4, 7e4, -7e4),
)  # fmt: skip


def warm() -> float:
    """Run the tiny simulations and the rod model's warm-up; the wall time in seconds."""
    t0 = time.perf_counter()
    rod_warmup.warm()
    simulate_cantilever(_BEAM, ramp(5.0, 0.005), CosseratSettings(elements=4, ramp_s=0.005, max_settle_s=0.0))
    simulate_ground(_BEAM, triangle(5.0, 0.01, 1), GroundSettings(elements=4), duration_s=0.01)
    body, legs = (
        RigidBodySpec(0.1, 20.0, 10.0, 0.5),
        [LegMount("FR", _BEAM, 5.0, 2.5), LegMount("RL", _BEAM, -5.0, -2.5)],
    )
    simulate_legged(
        body, legs, triangle(5.0, 0.01, 1), LeggedSettings(elements=4, settle_s=0.001), duration_s=0.002
    )
    return time.perf_counter() - t0


if __name__ == "__main__":
    print(f"numba kernels compiled or loaded from cache in {warm():.1f} s")
