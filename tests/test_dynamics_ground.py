"""The free inchworm on the ground (design/dynamics/ground.py): symmetry, direction, the static height.

Runs use 20 elements and short field cycles (a few s of CPU each); docs/dynamics.md has the
measured delta and h at 20 and 40 elements and slower cycles.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow  # PyElastica runs (and numba's first compile: ~20 s on a fresh install)

pytest.importorskip("elastica", reason="pyelastica (the 'dynamics' extra) is not installed")

from design.designfile import load_design  # noqa: E402
from design.dynamics.ground import (  # noqa: E402
    GroundSettings,
    full_body_beam,
    full_body_levels,
    simulate_ground,
)
from design.fieldprogram import ramp, triangle  # noqa: E402
from design.rod import RodProblem, solve_levels  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
INCHWORM = ROOT / "examples" / "inchworm" / "design.yaml"
FAST = GroundSettings(elements=20)


def test_full_body_mirrors_the_half_levels():
    assert full_body_levels((-2, -1, -1, 1, 0)) == (0, -1, 1, 1, 2, -2, -1, -1, 1, 0)
    design = load_design(INCHWORM)
    beam = full_body_beam(design)
    assert beam.length_m == pytest.approx(0.05) and len(beam.magnetization_A_m) == 10
    m = np.asarray(beam.magnetization_A_m)
    np.testing.assert_allclose(m, -m[::-1])  # antisymmetric: no net couple in a uniform field


@pytest.mark.slow
def test_isotropic_friction_gives_no_net_motion():
    """Mirror symmetry: with the same friction both ways the body arches and relaxes in place."""
    beam = full_body_beam(load_design(INCHWORM))
    iso = dataclasses.replace(FAST, mu_forward=0.3, mu_backward=0.3)
    res = simulate_ground(beam, triangle(150.0, 0.5, 1), iso)
    assert res.peak_height_mm > 5.0  # it did arch
    assert abs(res.delta_per_cycle_mm) < 1e-6
    assert np.max(np.abs(res.centroid_x_mm)) < 1e-6


@pytest.mark.slow
def test_anisotropic_friction_crawls_the_easy_way():
    """Less friction forward (+X) -> delta > 0; the friction swapped is the mirror image -> -delta."""
    beam = full_body_beam(load_design(INCHWORM))
    fwd = simulate_ground(beam, triangle(150.0, 0.5, 1), FAST)
    back = simulate_ground(
        beam, triangle(150.0, 0.5, 1), dataclasses.replace(FAST, mu_forward=0.3, mu_backward=0.1)
    )
    assert fwd.delta_per_cycle_mm > 1.0
    assert back.delta_per_cycle_mm == pytest.approx(-fwd.delta_per_cycle_mm, rel=1e-6)
    assert fwd.height_mm[-1] < 0.2  # flat again at the end of the cycle


@pytest.mark.slow
def test_frictionless_steady_height_matches_static_ground_model():
    """A slow ramp to 150 mT on a frictionless ground lands on the static model's height (its ground
    support is frictionless too) within 5 % (issue 12)."""
    design = load_design(INCHWORM)
    prob = RodProblem.from_design(design, nodes=201, field_mT=150.0)
    static = solve_levels(prob, np.asarray(design.levels), design.beam.layers)
    h_static = float(static.y_m.max()) * 1e3
    slick = dataclasses.replace(FAST, mu_forward=0.0, mu_backward=0.0, mu_sideways=0.0, damping_per_s=20.0)
    res = simulate_ground(full_body_beam(design), ramp(150.0, 0.5, hold_s=1.0), slick)
    assert res.height_mm[-1] == pytest.approx(h_static, rel=0.05)


def test_bad_settings_and_design():
    with pytest.raises(ValueError, match="elements must be even"):
        GroundSettings(elements=21)
    with pytest.raises(ValueError, match="mu_forward must be a number >= 0"):
        GroundSettings(mu_forward=-0.1)
    with pytest.raises(ValueError, match="boundary must be inchworm_half"):
        full_body_beam(load_design(ROOT / "examples" / "quarter_circle_5mm" / "design.yaml"))
