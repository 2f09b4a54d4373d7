"""The dog (design/dynamics/legged.py): a rigid body on four magnetic Cosserat legs on the ground.

Physical oracles on coarse meshes (a few s of CPU each): with the field off the body stands still and
the ground carries exactly the weight; left-right symmetric legs keep the roll at zero; on a test
stand (body fixed, no gravity, no ground) a leg's slow-ramp steady shape is the static model's
(design.rod) and its mirror design under the same field is its mirror image. docs/dynamics.md has
the measured gait.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("elastica", reason="pyelastica (the 'dynamics' extra) is not installed")

from design.designfile import load_design  # noqa: E402
from design.dynamics.cantilever import CosseratBeam  # noqa: E402
from design.dynamics.legged import (  # noqa: E402
    PAPER_DOG_BODY,
    LeggedSettings,
    LegMount,
    RigidBodySpec,
    _half_cycles,
    alternating_field,
    dog_legs,
    leg_field_angle_deg,
    simulate_legged,
)
from design.fieldprogram import ramp  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
DOG = ROOT / "examples" / "dog_trot"
COARSE = LeggedSettings(elements=8, settle_s=0.1)


def beam(name: str) -> CosseratBeam:
    return CosseratBeam.from_design(load_design(DOG / f"{name}.yaml"))


@pytest.mark.slow
def test_field_off_the_dog_stands_and_the_ground_carries_its_weight():
    legs = dog_legs(beam("front_right"), beam("front_left"), beam("rear_right"), beam("rear_left"))
    res = simulate_legged(PAPER_DOG_BODY, legs, ramp(0.0, 0.1), COARSE, duration_s=0.15)
    leg_mass_kg = sum(leg.beam.density_kg_m3 * leg.beam.area_m2 * leg.beam.length_m for leg in legs)
    # the rod is n dl = L n / (n - 1/2) long: its first half element sits inside the body
    weight = (PAPER_DOG_BODY.mass_g * 1e-3 + leg_mass_kg * 8 / 7.5) * 9.80665  # independent of the simulator
    assert res.total_weight_N == pytest.approx(weight, rel=1e-9)
    assert res.normal_N[-1].sum() == pytest.approx(res.total_weight_N, rel=0.02)
    assert np.all(res.contact[-1]) and np.all(res.normal_N[-1] > 0)
    assert abs(res.roll_deg[-1]) < 1e-6 and abs(res.pitch_deg[-1]) < 1e-3
    assert abs(res.body_mm[-1, 1] - res.body_mm[0, 1]) < 0.05  # standing still, not sinking


@pytest.mark.slow
def test_left_right_symmetric_legs_keep_the_roll_at_zero():
    """The same (not mirrored) beam on both sides: the motion is mirror-symmetric about z = 0."""
    fr, rr = beam("front_right"), beam("rear_right")
    legs = dog_legs(fr, fr, rr, rr)
    res = simulate_legged(PAPER_DOG_BODY, legs, ramp(20.0, 0.1, angle_deg=0.0), COARSE, duration_s=0.15)
    assert np.max(np.abs(res.foot_mm[:, 0, 0] - 10.5)) > 0.5  # the legs did bend
    assert np.max(np.abs(res.roll_deg)) < 1e-6
    assert np.max(np.abs(res.body_mm[:, 2])) < 1e-9
    np.testing.assert_allclose(res.foot_mm[:, 0, 2], -res.foot_mm[:, 1, 2], atol=1e-9)


@pytest.mark.slow
def test_test_stand_mirror_design_under_the_same_field_is_the_mirror_image():
    """Body held, no gravity, no ground: a ramp to 75 mT at world 0 deg (the right leg's design field,
    leg frame +90 deg). The left leg (levels negated) is the right leg's mirror image at every check:
    the free legs cannot tell +B from -B (docs/dynamics.md: the static comparison at these meshes)."""
    legs = (LegMount("FR", beam("front_right"), 10.5, 5.6), LegMount("FL", beam("front_left"), 10.5, -5.6))
    stand = LeggedSettings(elements=8, damping_per_s=20.0, settle_s=0.0, gravity=False, ground=False,
                           hold_body=True)  # fmt: skip
    res = simulate_legged(PAPER_DOG_BODY, legs, ramp(75.0, 0.2, angle_deg=0.0), stand, duration_s=0.25)
    fr, fl = res.foot_mm[:, 0], res.foot_mm[:, 1]
    assert np.max(fr[:, 0]) - 10.5 > 5.0  # the right foot swung forward (world +X, leg frame +y)
    np.testing.assert_allclose(fl[:, 0] - 10.5, -(fr[:, 0] - 10.5), atol=1e-9)
    np.testing.assert_allclose(fl[:, 1], fr[:, 1], atol=1e-9)
    assert leg_field_angle_deg(0.0) == 90.0


def test_half_cycle_timeline_finds_the_lifted_diagonal_pair():
    """Synthetic clearances: FR + RL up in the first half (others down), FL + RR in the second."""
    ts = np.linspace(0.0, 1.0, 101)
    names, diags = ("FR", "FL", "RR", "RL"), ("FR+RL", "FL+RR", "FL+RR", "FR+RL")
    clr = np.zeros((ts.size, 4))
    first = (ts > 0.2) & (ts < 0.45)
    second = (ts > 0.7) & (ts < 0.95)
    clr[first, 0] = clr[first, 3] = 2.0
    clr[second, 1] = clr[second, 2] = 1.5
    contact = clr < 0.05
    halves = _half_cycles(ts, names, diags, clr, contact, alternating_field(75.0, 1.0, 1), LeggedSettings())
    assert [h.pair_lifted for h in halves] == ["FR+RL", "FL+RR"]
    assert [h.field_sign for h in halves] == [1, -1]
    assert halves[0].lifted == ("FR", "RL") and halves[0].lift_s["FR"] == pytest.approx(0.21)
    assert halves[0].strike_s["RL"] == pytest.approx(0.45)
    clr[second, 2] = 0.5  # RR under 1 mm: no pair in the second half
    halves = _half_cycles(
        ts, names, diags, clr, clr < 0.05, alternating_field(75.0, 1.0, 1), LeggedSettings()
    )
    assert [h.pair_lifted for h in halves] == ["FR+RL", None]


def test_half_cycle_reports_the_pair_that_held_longer():
    """After a reversal the old pair may still be up for a moment while the new one touches: the half
    cycle's pair is the one that was up (the other pair down) for the longer time, not the last checked."""
    ts = np.linspace(0.0, 1.0, 101)
    names, diags = ("FR", "FL", "RR", "RL"), ("FR+RL", "FL+RR", "FL+RR", "FR+RL")
    clr = np.zeros((ts.size, 4))
    clr[(ts > 0.5) & (ts < 0.55), 1] = clr[(ts > 0.5) & (ts < 0.55), 2] = 3.0  # FL + RR still landing
    late = (ts > 0.6) & (ts < 0.98)
    clr[late, 0] = clr[late, 3] = 3.0  # FR + RL up for most of the second half
    halves = _half_cycles(ts, names, diags, clr, clr < 0.05, alternating_field(75.0, 1.0, 1), LeggedSettings())
    assert [h.pair_lifted for h in halves] == [None, "FR+RL"]


def test_frames_and_bad_input():
    assert leg_field_angle_deg(0.0) == 90.0 and leg_field_angle_deg(180.0) == 270.0
    assert leg_field_angle_deg(0.0, tilt_deg=30.0) == 60.0
    b = beam("front_right")
    with pytest.raises(ValueError, match="mass_g must be a positive"):
        RigidBodySpec(0.0, 30.0, 16.0, 0.5)
    with pytest.raises(ValueError, match="x_mm must be a finite number"):
        LegMount("FR", b, float("nan"), 0.0)
    with pytest.raises(ValueError, match="elements must be an integer >= 4"):
        LeggedSettings(elements=2)
    with pytest.raises(ValueError, match="mu_forward must be a number >= 0"):
        LeggedSettings(mu_forward=-1.0)
    prog = ramp(0.0, 0.1)
    with pytest.raises(ValueError, match="FR and FL overlap"):
        simulate_legged(PAPER_DOG_BODY, [LegMount("FR", b, 10.5, 1.0), LegMount("FL", b, 10.5, -1.0)], prog)
    with pytest.raises(ValueError, match="lies outside the body"):
        simulate_legged(PAPER_DOG_BODY, [LegMount("FR", b, 20.0, 0.0)], prog)
    with pytest.raises(ValueError, match="names must be unique"):
        simulate_legged(PAPER_DOG_BODY, [LegMount("A", b, 5.0, 0.0), LegMount("A", b, -5.0, 0.0)], prog)
    assert dataclasses.replace(COARSE, ground=False).ground is False
