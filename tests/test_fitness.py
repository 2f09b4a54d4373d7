"""Fitness: hand-computed cases, an independent quadrature, penalties and batching."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from design.fitness import (
    NONCONVERGED_FITNESS,
    choose_mode,
    fitness,
    fitness_from_points,
    point_to_polyline_distance,
)
from design.targets import PAPER_TARGETS, Target, curve_target, paper_target

L = 50.0


def _line(angle_rad: float, n: int, length: float = L, offset=(0.0, 0.0)) -> np.ndarray:
    s = np.linspace(0.0, length, n)
    return np.column_stack([offset[0] + s * math.cos(angle_rad), offset[1] + s * math.sin(angle_rad)])


def _target_from(points: np.ndarray, name: str = "t") -> Target:
    """A Target built directly (no move to the root), for hand-made cases."""
    seg = np.hypot(*np.diff(points, axis=0).T)
    return Target(name, points[:, 0].copy(), points[:, 1].copy(), float(seg.sum()))


def test_identical_shape_scores_zero():
    t = paper_target("quarter_circle", L, samples=401)
    pred = t.at_arc_length(np.linspace(0, L, 101))
    assert fitness_from_points(t, pred, L)[0] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("alpha_deg", [10.0, 90.0, 180.0])
def test_straight_beam_against_rotated_line_by_hand(alpha_deg):
    # |p(s) - t(s)| = 2 s sin(alpha/2); the trapezoid rule on s^2 over N nodes gives L^3/3 + h^2 L/6,
    # so f^2 = 4 sin^2(alpha/2) (1/3 + h^2 / (6 L^2)) exactly.
    N = 21
    h = L / (N - 1)
    t = _target_from(_line(math.radians(alpha_deg), 401))
    f = fitness_from_points(t, _line(0.0, N), L)[0]
    exact = 2 * math.sin(math.radians(alpha_deg) / 2) * math.sqrt(1 / 3 + h**2 / (6 * L**2))
    assert f == pytest.approx(exact, rel=1e-12)


def test_parallel_offset_line_both_modes():
    # target y = d for x in [0, L] (not through the root): every distance is d, so f = d / L
    d = 3.0
    t = _target_from(_line(0.0, 201, offset=(0.0, d)))
    pred = _line(0.0, 101)
    for mode in ("arc_length", "closest_point"):
        assert fitness_from_points(t, pred, L, mode=mode)[0] == pytest.approx(d / L, rel=1e-12)


def test_closest_point_half_covered_target_by_hand():
    # target = the first half of the beam's straight line: beam -> target distances are 0 then
    # s - L/2; target -> beam all 0. f^2 = (1/2)(1/L) int_{L/2}^{L} (s - L/2)^2 ds / L^2 = 1/48.
    t = _target_from(_line(0.0, 101, length=L / 2))
    assert choose_mode(t, L) == "closest_point"
    f = fitness_from_points(t, _line(0.0, 401), L)[0]
    assert f == pytest.approx(1 / math.sqrt(48), rel=1e-4)


def test_quarter_circle_vs_straight_beam_against_quadrature():
    R = 2 * L / math.pi

    def d2(s):
        return (s - R * math.sin(s / R)) ** 2 + (R * (1 - math.cos(s / R))) ** 2

    exact = math.sqrt(quad(d2, 0, L, epsabs=1e-12)[0] / L) / L
    t = paper_target("quarter_circle", L)
    f = fitness_from_points(t, _line(0.0, 201), L)[0]
    assert f == pytest.approx(exact, rel=1e-4)


def test_metres_interface_and_root_translation():
    t = paper_target("quarter_circle", L)
    pts = t.at_arc_length(np.linspace(0, L, 101)) * 1e-3  # metres
    x, y = pts[:, 0] + 0.01, pts[:, 1] - 0.02  # shifted: compared relative to the root node
    f = fitness(t, x[None], y[None], np.array([True]), L)
    assert f.shape == (1,) and f[0] == pytest.approx(0.0, abs=1e-12)


def test_nonconverged_and_nan_get_the_penalty_and_are_never_best():
    t = paper_target("parabola", L)
    good = _line(0.0, 101)
    bad = t.at_arc_length(np.linspace(0, L, 101))  # a perfect shape, but flagged non-converged
    nan = good.copy()
    nan[5, 1] = np.nan
    pred = np.stack([good, bad, nan])
    f = fitness_from_points(t, pred, L, converged=np.array([True, False, True]))
    assert f[1] == NONCONVERGED_FITNESS and f[2] == NONCONVERGED_FITNESS
    assert 0 < f[0] < 2 < NONCONVERGED_FITNESS and int(np.argmin(f)) == 0


def test_batched_equals_one_by_one():
    rng = np.random.default_rng(3)
    t = paper_target("cosine", L)
    preds = [_random_shape(rng, 101) for _ in range(7)]
    batch = fitness_from_points(t, np.stack(preds), L)
    single = [fitness_from_points(t, p, L)[0] for p in preds]
    assert np.allclose(batch, single, rtol=0, atol=1e-14)
    short = curve_target(np.array([[0, 0], [30, 0], [30, 5]]), "short", None)
    batch = fitness_from_points(short, np.stack(preds), L)
    single = [fitness_from_points(short, p, L)[0] for p in preds]
    assert np.allclose(batch, single, rtol=0, atol=1e-14)


def _random_shape(rng, n: int, length: float = L) -> np.ndarray:
    """An inextensible centreline from a random smooth tangent angle profile, root at 0 tangent +X."""
    s = np.linspace(0, length, n)
    c = rng.normal(0, 1.5, 4)
    theta = sum(ci * (s / length) ** (i + 1) for i, ci in enumerate(c))
    h = length / (n - 1)
    mid = 0.5 * (theta[1:] + theta[:-1])
    x = np.concatenate([[0], np.cumsum(h * np.cos(mid))])
    y = np.concatenate([[0], np.cumsum(h * np.sin(mid))])
    return np.column_stack([x, y])


@pytest.mark.slow
@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from(PAPER_TARGETS))
def test_fitness_is_between_0_and_2_for_any_converged_shape(seed, name):
    rng = np.random.default_rng(seed)
    t = paper_target(name, L)
    pred = np.stack([_random_shape(rng, 81) for _ in range(3)])
    for mode in ("arc_length", "closest_point"):
        f = fitness_from_points(t, pred, L, mode=mode)
        assert np.all((f >= 0) & (f <= 2.0))


@pytest.mark.slow
@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000))
def test_closest_point_never_exceeds_matched_points(seed):
    # each closest-point distance is <= the distance to the matched point, in both directions
    rng = np.random.default_rng(seed)
    t = paper_target("quarter_circle", L, samples=401)
    pred = _random_shape(rng, 401)
    a = fitness_from_points(t, pred, L, mode="arc_length")[0]
    b = fitness_from_points(t, pred, L, mode="closest_point")[0]
    assert b <= a * (1 + 1e-6) + 1e-9


def test_point_to_polyline_distance_by_hand():
    poly = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    pts = np.array([[5.0, 3.0], [-4.0, 3.0], [12.0, 5.0], [13.0, 14.0]])
    assert np.allclose(point_to_polyline_distance(pts, poly), [3.0, 5.0, 2.0, 5.0])


def test_bad_mode():
    with pytest.raises(ValueError, match="fitness mode"):
        choose_mode(paper_target("cosine", L), L, "banana")  # type: ignore[arg-type]


@settings(max_examples=25, deadline=None)
@given(
    st.integers(0, 10_000), st.sampled_from(PAPER_TARGETS), st.sampled_from(["arc_length", "closest_point"])
)
def test_mirroring_both_curves_keeps_the_fitness(seed, name, mode):
    # reflection y -> -y is an isometry: distances, arc lengths and so the fitness are unchanged
    rng = np.random.default_rng(seed)
    t = paper_target(name, L)
    m = Target(t.name, t.x_mm, -t.y_mm, t.length_mm)
    pred = _random_shape(rng, 61)
    flip = pred * np.array([1.0, -1.0])
    a = fitness_from_points(t, pred, L, mode=mode)[0]
    b = fitness_from_points(m, flip, L, mode=mode)[0]
    assert a == pytest.approx(b, rel=1e-12, abs=1e-15)


def test_scaling_both_curves_keeps_the_normalised_fitness():
    # f is RMS / L: scaling beam and target by k leaves it unchanged
    rng = np.random.default_rng(11)
    pred = _random_shape(rng, 101, length=L)
    a = fitness_from_points(paper_target("cosine", L), pred, L)[0]
    b = fitness_from_points(paper_target("cosine", 3 * L), 3 * pred, 3 * L)[0]
    assert a == pytest.approx(b, rel=1e-9)
