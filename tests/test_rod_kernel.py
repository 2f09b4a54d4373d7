"""The compiled free-beam kernel (design/rod/kernel.py) against independent references: its sin and cos
against libm (numpy), its centreline against the frozen numpy one, its Newton against the frozen numpy
solver (tools/rod_baseline) where the equivalence tests do not reach: the saddle kick, one design,
fewer designs than nodes, designs that stop at the iteration limit; and the buckled beam it kicks to
against the closed-form elastica's energy ordering."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # tools/ is not installed: the baseline is imported from the tree
    sys.path.insert(0, str(ROOT))

from design.rod import RodProblem, kernel, solve  # noqa: E402
from tools import rod_baseline  # noqa: E402


def _problem(q: float, phi: float, nodes: int = 101) -> RodProblem:
    """A cantilever with the dimensionless load q = A M B L^2 / EI at field angle phi."""
    L, w, t, E, M = 0.05, 5e-3, 1e-3, 1e6, 1e5
    ei = E * w * t**3 / 12.0
    return RodProblem(L, w, t, E, M, q * ei / (w * t * M * L**2), phi, nodes=nodes)


def _same(pb: RodProblem, m: np.ndarray, **kw) -> None:
    new, old = solve(pb, m, **kw), rod_baseline.solve(pb, m, **kw)
    assert np.array_equal(new.converged, old.converged)
    assert np.array_equal(new.iterations, old.iterations)
    both = new.converged & old.converged
    np.testing.assert_allclose(new.theta_rad[both], old.theta_rad[both], rtol=0, atol=1e-8)


def test_sincos_on_many_arguments():
    """2 x 10^4 random arguments up to 1e4 rad: float64 within an ulp of the reduced argument, float32
    within its precision (against numpy's libm in float64)."""
    x = np.random.default_rng(0).uniform(-1e4, 1e4, size=(100, 200))
    x[0, :6] = [0.0, -0.0, 1e-300, math.pi / 4, 3 * math.pi / 4, 1e4]
    s, c = np.empty_like(x), np.empty_like(x)
    kernel.sincos_shifted(x, 0.0, s, c)
    tol = np.maximum(1.0, np.abs(x)) * 2.3e-16
    assert np.all(np.abs(s - np.sin(x)) <= tol) and np.all(np.abs(c - np.cos(x)) <= tol)
    x32 = (x / 100.0).astype(np.float32)
    s32, c32 = np.empty_like(x32), np.empty_like(x32)
    kernel.sincos_shifted(x32, 0.0, s32, c32)
    ref = x32.astype(np.float64)
    assert np.max(np.abs(s32 - np.sin(ref))) <= 2.5e-7 and np.max(np.abs(c32 - np.cos(ref))) <= 2.5e-7


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(st.floats(-1e4, 1e4, allow_nan=False), st.floats(-4.0, 4.0, allow_nan=False))
def test_sincos_float64_is_libm_to_an_ulp(x, phi):
    th = np.array([[x, -x], [0.5 * x, x + 1e-9]])
    s, c = np.empty_like(th), np.empty_like(th)
    kernel.sincos_shifted(th, phi, s, c)
    ref = th - phi
    scale = np.maximum(1.0, np.abs(ref)) * 2.3e-16  # an ulp of the reduced argument, at most
    assert np.all(np.abs(s - np.sin(ref)) <= scale) and np.all(np.abs(c - np.cos(ref)) <= scale)


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(st.floats(-100.0, 100.0, allow_nan=False, width=32))
def test_sincos_float32_is_libm_to_float32_accuracy(x):
    th = np.array([[x, -x]], dtype=np.float32)
    s, c = np.empty_like(th), np.empty_like(th)
    kernel.sincos_shifted(th, 0.0, s, c)
    ref = th.astype(np.float64)  # the float32 argument, exactly
    assert np.all(np.abs(s - np.sin(ref)) <= 2.5e-7) and np.all(np.abs(c - np.cos(ref)) <= 2.5e-7)


def test_sincos_quadrants_by_hand():
    th = np.array([[0.0, math.pi / 2, math.pi, 1.5 * math.pi, -math.pi / 2, 2 * math.pi]])
    s, c = np.empty_like(th), np.empty_like(th)
    kernel.sincos_shifted(th, 0.0, s, c)
    np.testing.assert_allclose(s, [[0, 1, 0, -1, -1, 0]], atol=3e-16)
    np.testing.assert_allclose(c, [[1, 0, -1, 0, 0, 1]], atol=3e-16)


def test_centreline_equals_the_numpy_one():
    rng = np.random.default_rng(3)
    theta = np.cumsum(rng.normal(0.0, 0.2, size=(7, 41)), axis=1)
    theta[:, 0] = 0.0
    theta[2] = 0.0  # straight: sinc(0) = 1
    from design.rod.free import _centreline

    x, y = _centreline(theta, 0.05)
    xb, yb = rod_baseline.free._centreline(theta, 0.05)
    np.testing.assert_allclose(x, xb, rtol=0, atol=1e-16)
    np.testing.assert_allclose(y, yb, rtol=0, atol=1e-16)
    np.testing.assert_allclose(x[2], np.linspace(0, 0.05, 41), rtol=0, atol=1e-16)


def test_saddle_kick_buckles_the_beam_as_the_baseline_does():
    """A straight beam against the field (phi = pi) above the first buckling load (pi^2 / 4) is a
    saddle: the kernel must leave it along the lowest mode, to the buckled beam the numpy solver finds,
    whose energy is below the straight one's."""
    pb = _problem(4.0, math.pi)
    new = solve(pb, np.ones((1, 3)))
    old = rod_baseline.solve(pb, np.ones((1, 3)))
    assert new.converged[0] and old.converged[0]
    assert abs(new.tip_angle_rad[0]) > 0.5  # buckled, not straight
    np.testing.assert_allclose(new.theta_rad, old.theta_rad, rtol=0, atol=1e-8)
    th = new.theta_rad[0]
    h = 1.0 / (th.size - 1)
    bent = 0.5 * np.sum(np.diff(th) ** 2) / h - 4.0 * np.trapezoid(np.cos(th - math.pi), dx=h)
    assert bent < -4.0 * math.cos(-math.pi)  # the straight beam's energy: -q cos(0 - pi) = q


@pytest.mark.parametrize("p", [1, 3, 150])
def test_batch_sizes_and_fewer_designs_than_nodes(p):
    m = np.random.default_rng(p).integers(-3, 4, size=(p, 10)) / 3.0
    _same(_problem(60.0, math.pi / 2), m)


def test_iteration_limit_stops_as_the_baseline_does():
    m = np.random.default_rng(5).integers(-3, 4, size=(40, 10)) / 3.0
    _same(_problem(117.0, math.pi / 2), m, max_iter=2)
    _same(_problem(117.0, math.pi / 2), m, max_iter=3, steps=1)


def test_field_angles_and_coarse_meshes():
    m = np.random.default_rng(8).integers(-3, 4, size=(60, 5)) / 3.0
    for phi in (0.3, 2.0, -1.2, math.pi):
        _same(_problem(40.0, phi, nodes=21), m)


@pytest.mark.slow
def test_imports_where_no_cache_location_is_writable():
    """A read-only install and home: numba has no cache locator, so the kernels compile in each process
    instead of failing at import (numba raises RuntimeError at decoration with cache=True)."""
    import subprocess

    code = (
        "import numba.core.caching as c\n"
        "for L in c.CacheImpl._locator_classes:\n"
        "    L.from_function = classmethod(lambda cls, f, p: None)\n"
        "import design.rod.kernel as k, design.rod.ground_kernel as g\n"
        "print(k.newton_lockstep.__class__.__name__, g.AVAILABLE)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-500:]
    assert out.stdout.split() == ["CPUDispatcher", "True"]
