"""The Cosserat check (design/dynamics): PyElastica's slow-ramp steady state against the static model.

The static model (design.rod, 401 nodes: within ~1e-5 L of the closed form) is the independent
reference; the rod's tip must land within 1e-3 L (issue 12). Each case costs ~20k steps (~1.5-2.5 s
of CPU, more on a loaded machine); docs/dynamics.md has the measured errors.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow  # PyElastica runs (and numba's first compile: ~20 s on a fresh install)

pytest.importorskip("elastica", reason="pyelastica (the 'dynamics' extra) is not installed")

from design.designfile import Beam, Design, Field, load_design  # noqa: E402
from design.dynamics.cantilever import (  # noqa: E402
    CosseratBeam,
    CosseratSettings,
    SimulationDiverged,
    simulate_cantilever,
    static_tip_mm,
    steady_state,
)
from design.dynamics.magnetic import element_moments_A_m2  # noqa: E402
from design.fieldprogram import ramp  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
TOL_L = 1e-3
# The fewest elements that meet 1e-3 L on every case with margin (measured worst 6.3e-4 L, q = 60;
# the default 50 elements: 4.0e-4 L); ramp 0.5 s, then on until steady (docs/dynamics.md).
CHECK = CosseratSettings(elements=40)


def uniform(q: float, angle_deg: float) -> Design:
    """A fully magnetised 50 mm, 10 x 3 beam whose field gives the dimensionless load q."""
    d0 = Design(beam=Beam(length_mm=50.0, voxel_length_mm=5.0, layers=3), levels=(3,) * 10, field=Field(1.0))
    cb = CosseratBeam.from_design(d0)
    b_T = q * cb.bending_stiffness_N_m2 / (cb.area_m2 * cb.magnetization_A_m[0] * cb.length_m**2)
    return dataclasses.replace(d0, field=Field(b_T * 1e3, angle_deg))


def tip_error_L(design: Design, settings: CosseratSettings = CHECK) -> float:
    res = steady_state(design, settings)
    assert res.steady, f"not steady at t = {res.time_s} s (max speed {res.max_speed_m_s} m/s)"
    ref = np.array(static_tip_mm(design))
    return float(np.hypot(*(np.array(res.tip_mm) - ref))) / design.beam.length_mm


@pytest.mark.slow
@pytest.mark.parametrize("q, angle", [(5.0, 90.0), (20.0, 90.0), (60.0, 90.0), (20.0, 135.0)])
def test_uniform_cantilever_matches_static_model(q, angle):
    assert tip_error_L(uniform(q, angle)) < TOL_L


@pytest.mark.slow
def test_quarter_circle_design_matches_static_model():
    design = load_design(ROOT / "examples" / "quarter_circle_5mm" / "design.yaml")
    assert tip_error_L(design) < TOL_L


@pytest.mark.slow
def test_small_field_is_linear_beam_theory():
    """q = 0.5 at 90 deg: the tip dead load A M B gives the tip deflection q L / 3 (linear theory),
    and the rod's tip angle ~ q / 2; a coarse mesh and a short ramp suffice at this load."""
    settings = CosseratSettings(elements=20, ramp_s=0.3, hold_s=0.0, max_settle_s=3.0)
    res = steady_state(uniform(0.5, 90.0), settings)
    assert res.steady
    assert res.tip_mm[1] == pytest.approx(0.5 * 50.0 / 3.0, rel=0.04)
    assert math.radians(res.tip_angle_deg) == pytest.approx(0.5 / 2.0, rel=0.04)
    assert res.x_mm[0] == 0.0 and res.y_mm[0] == 0.0 and res.x_mm.shape == (21,)


def test_zero_field_stays_straight_and_steady():
    settings = CosseratSettings(elements=10, ramp_s=0.05, hold_s=0.0, max_settle_s=0.0)
    seen: list[tuple[float, float]] = []
    res = steady_state(
        uniform(5.0, 90.0), settings, field_mT=0.0, progress=lambda t, end: seen.append((t, end))
    )
    assert res.steady and res.tip_mm == pytest.approx((50.0, 0.0), abs=1e-9)
    assert seen and seen[-1][0] == pytest.approx(res.time_s) and seen[-1][1] == pytest.approx(0.05)


def test_moments_integrate_the_voxels_exactly():
    """Element spans cut voxels anywhere; the moments sum to A * sum(M_j * l_v) and each element
    gets the integral of M over its part of [0, L] (the clamp's outer half gets nothing)."""
    length, area = 0.05, 2e-6
    mv = np.array([1.0, -2.0, 0.5, 3.0, 0.0])
    n = 7
    dl = length / (n - 0.5)
    edges = (np.arange(n + 1) - 0.5) * dl
    mom = element_moments_A_m2(edges, mv, length, area)
    assert mom.sum() == pytest.approx(area * mv.sum() * length / mv.size, rel=1e-12)
    s = np.linspace(0.0, length, 200001)
    m_of_s = mv[np.minimum((s / (length / mv.size)).astype(int), mv.size - 1)]
    for k in range(n):
        lo, hi = max(edges[k], 0.0), min(edges[k + 1], length)
        sel = (s >= lo) & (s <= hi)
        assert mom[k] == pytest.approx(area * np.trapezoid(m_of_s[sel], s[sel]), rel=1e-3, abs=1e-12)


@pytest.mark.slow
def test_negated_levels_mirror_the_shape():
    """Negating every level, or the field's angle, mirrors the shape about the beam axis (y -> -y)."""
    design = load_design(ROOT / "examples" / "quarter_circle_5mm" / "design.yaml")
    settings = CosseratSettings(elements=20, ramp_s=0.3, hold_s=0.0, max_settle_s=0.5)
    beam = CosseratBeam.from_design(design)
    neg = dataclasses.replace(beam, magnetization_A_m=tuple(-m for m in beam.magnetization_A_m))
    up, down = (ramp(design.field.magnitude_mT, 0.3, angle_deg=a) for a in (90.0, -90.0))
    a = simulate_cantilever(beam, up, settings)
    for b in (simulate_cantilever(neg, up, settings), simulate_cantilever(beam, down, settings)):
        np.testing.assert_allclose(a.x_mm, b.x_mm, atol=1e-9)
        np.testing.assert_allclose(a.y_mm, -b.y_mm, atol=1e-9)


def test_divergence_is_reported_with_its_time():
    """A time step far past the stable one blows up; the run says when instead of returning a shape."""
    settings = CosseratSettings(elements=10, ramp_s=0.2, dt_factor=50.0, max_settle_s=0.0)
    with pytest.raises(SimulationDiverged) as exc:
        steady_state(uniform(20.0, 90.0), settings)
    assert exc.value.time_s > 0 and "diverged at t =" in str(exc.value)


def test_bad_input():
    with pytest.raises(ValueError, match="elements must be an integer >= 4"):
        CosseratSettings(elements=2)
    with pytest.raises(ValueError, match="damping_per_s must be a positive number"):
        CosseratSettings(damping_per_s=-1.0)
    d = load_design(ROOT / "examples" / "inchworm" / "design.yaml")
    with pytest.raises(ValueError, match="not a cantilever"):
        CosseratBeam.from_design(d)


def test_warmup_runs_both_simulations():
    from design.dynamics.warmup import warm

    assert warm() > 0.0
