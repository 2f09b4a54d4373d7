"""The compiled ground iteration (design/rod/ground_kernel.py) against the numpy one it replaces
(design.rod.ground with ``_USE_KERNEL`` off) and its building blocks against independent solvers:
numpy/scipy dense and banded solves, eigenvalues for positive definiteness, contact._Segments, np.sum."""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.linalg import solve_banded

import design.rod.ground as ground
from design.rod import RodProblem, solve
from design.rod import ground_kernel as K
from design.rod.contact import CONTACT_TOL, _Segments

pytestmark = pytest.mark.skipif(not K.AVAILABLE, reason="numba not available (the numpy path runs)")

INCHWORM = RodProblem(
    length_m=0.025,
    width_m=4.8e-3,
    thickness_m=0.9e-3,
    youngs_modulus_Pa=3 * 300.5e3 * (1 + 0.495) / 1.5,
    magnetization_A_m=70.7e3,
    field_T=0.070,
    field_angle_rad=math.pi / 2,
    boundary="inchworm_half",
    support="ground",
    gravity_m_s2=9.80665,
    density_kg_m3=2400.0,
)


def _both(pb: RodProblem, m: np.ndarray, monkeypatch):
    new = solve(pb, m)
    monkeypatch.setattr(ground, "_USE_KERNEL", False)
    ref = solve(pb, m)
    monkeypatch.setattr(ground, "_USE_KERNEL", True)
    return new, ref


def _assert_same(new, ref, pb: RodProblem) -> None:
    """Identical flags, iteration counts and contact nodes; equilibria and forces to round-off."""
    assert np.array_equal(new.converged, ref.converged)
    assert np.array_equal(new.iterations, ref.iterations)
    both = new.converged & ref.converged
    np.testing.assert_allclose(new.theta_rad[both], ref.theta_rad[both], rtol=0, atol=1e-8)
    np.testing.assert_array_equal(new.ground_nodes[both], ref.ground_nodes[both])
    scale = pb.bending_stiffness_N_m2 / pb.length_m**2
    np.testing.assert_allclose(new.contact_force_N[both], ref.contact_force_N[both], rtol=0, atol=1e-7 * scale)


@pytest.mark.slow
@pytest.mark.parametrize(("field_T", "seed"), [(0.070, 11), (0.150, 25), (0.020, 29)], ids=["70mT", "150mT", "20mT"])
def test_kernel_matches_the_numpy_iteration(field_T, seed, monkeypatch):
    """Random 5-voxel designs: the compiled and the numpy iteration take the same steps. The seeds are
    chosen so the every-node polish and the weight ramp run (and its polish, at 150 and 20 mT), and at
    20 mT one design does not converge with either."""
    pb = dataclasses.replace(INCHWORM, field_T=field_T)
    m = np.random.default_rng(seed).integers(-3, 4, size=(96, 5)) / 3.0
    new, ref = _both(pb, m, monkeypatch)
    assert new.converged.mean() > 0.9
    _assert_same(new, ref, pb)


@pytest.mark.slow
@settings(max_examples=12, deadline=None)
@given(
    levels=st.lists(st.integers(-3, 3), min_size=4, max_size=6),
    field_mT=st.floats(10.0, 150.0),
    angle_deg=st.floats(45.0, 135.0),
    nodes=st.sampled_from([41, 101]),
)
@example(levels=[0, 0, 0, 1], field_mT=10.0, angle_deg=45.0, nodes=41)  # a degenerate contact, below
@example(levels=[0, -3, 2, 3, 1], field_mT=25.84375, angle_deg=119.92896926575376, nodes=101)  # (CI)
def test_kernel_matches_the_numpy_iteration_on_any_design(levels, field_mT, angle_deg, nodes):
    """Any design: the same converged flag and, to round-off, the same shape and total ground force.
    Not the same steps everywhere: where a flat stretch lies on the ground, a node within CONTACT_TOL
    of it may carry a force of round-off size or none (the example: node 0 at y = 2.5e-11 L carries
    7e-8 N with the numpy iteration and 0 with the compiled one, which here equals the frozen
    baseline to 1e-16 rad); the shapes then differ by ~1e-8 rad and the loaded sets by that node.
    The seeded test above holds the steps identical."""
    pb = dataclasses.replace(
        INCHWORM, field_T=field_mT * 1e-3, field_angle_rad=math.radians(angle_deg), nodes=nodes
    )
    m = np.array([levels]) / 3.0
    new = solve(pb, m)
    ground._USE_KERNEL = False
    try:
        ref = solve(pb, m)
    finally:
        ground._USE_KERNEL = True
    assert np.array_equal(new.converged, ref.converged)
    both = new.converged & ref.converged
    # degenerate contacts agree to the contact tolerance (the second example: dy 9.9e-10 L, dtheta
    # 1.4e-7 rad, the compiled result equal to the frozen baseline's to 8e-15 rad, the numpy one not)
    np.testing.assert_allclose(new.theta_rad[both], ref.theta_rad[both], rtol=0, atol=1e-6)
    np.testing.assert_allclose(new.y_m[both], ref.y_m[both], rtol=0, atol=2 * CONTACT_TOL * pb.length_m)
    np.testing.assert_allclose(new.x_m[both], ref.x_m[both], rtol=0, atol=2 * CONTACT_TOL * pb.length_m)
    np.testing.assert_allclose(new.contact_total_N[both], ref.contact_total_N[both], rtol=1e-9)


def _band(rng: np.random.Generator, m: int, kl: int, weak_diag: bool) -> np.ndarray:
    a = np.zeros((m, m))
    for d in range(-kl, kl + 1):
        idx = np.arange(max(0, -d), min(m, m - d))
        a[idx, idx + d] = rng.normal(size=idx.size)
    if weak_diag:  # pivoting needed: small or zero diagonal entries
        a[np.arange(m), np.arange(m)] *= rng.random(m) < 0.3
    return a


@given(seed=st.integers(0, 10_000), m=st.integers(1, 40), weak=st.booleans())
@settings(max_examples=40, deadline=None)
def test_band_lu_solves_as_a_dense_solver(seed, m, weak):
    rng = np.random.default_rng(seed)
    kl = K._KL
    a = _band(rng, m, kl, weak)
    b = rng.normal(size=m)
    ab = np.zeros((m, K._LDAB))  # column j's A(i, j) at ab[j, 2 kl + i - j]
    for j in range(m):
        for i in range(max(0, j - kl), min(m, j + kl + 1)):
            ab[j, 2 * kl + i - j] = a[i, j]
    x = b.copy()
    ok = K._band_lu_solve(ab, x, np.zeros(m, np.int64), m)
    if np.linalg.matrix_rank(a) < m:
        return  # singular: no claim on x (the solver may or may not hit an exact zero pivot)
    assert ok
    cond = np.linalg.cond(a)
    band = np.zeros((2 * kl + 1, m))  # scipy's layout: band[kl + i - j, j] = A(i, j)
    for j in range(m):
        for i in range(max(0, j - kl), min(m, j + kl + 1)):
            band[kl + i - j, j] = a[i, j]
    ref = solve_banded((kl, kl), band, b)
    np.testing.assert_allclose(x, ref, rtol=0, atol=1e-12 * cond * max(1.0, np.abs(ref).max()))


def test_band_lu_reports_a_zero_pivot():
    m = 7
    ab = np.zeros((m, K._LDAB))
    ab[:, 2 * K._KL] = 1.0
    ab[3, 2 * K._KL] = 0.0  # a zero column: singular whatever the pivoting
    assert not K._band_lu_solve(ab, np.ones(m), np.zeros(m, np.int64), m)


@given(seed=st.integers(0, 10_000), k=st.integers(2, 9))
@settings(max_examples=40, deadline=None)
def test_dense_solve_as_numpy(seed, k):
    rng = np.random.default_rng(seed)
    s = rng.normal(size=(k, k))
    s[-1, -1] = 0.0  # the Schur system's zero corner: pivoting needed
    b = rng.normal(size=k)
    ref = np.linalg.solve(s, b)
    x = b.copy()
    assert K._dense_solve(s.copy(), x, k)
    np.testing.assert_allclose(x, ref, rtol=0, atol=1e-11 * np.linalg.cond(s) * max(1.0, np.abs(ref).max()))
    assert not K._dense_solve(np.zeros((k, k)), b.copy(), k)


@given(seed=st.integers(0, 10_000), n=st.integers(2, 60), shift=st.floats(-3.0, 3.0))
@settings(max_examples=40, deadline=None)
def test_tridiagonal_factor_and_solve(seed, n, shift):
    rng = np.random.default_rng(seed)
    diag = 2.0 + shift + rng.normal(0.0, 0.5, n)
    off = -1.0 + rng.normal(0.0, 0.3, n - 1)
    t = np.diag(diag) + np.diag(off, 1) + np.diag(off, -1)
    lam = np.linalg.eigvalsh(t)
    d, e = np.empty(n), np.empty(n)
    pd = K._tri_factor(diag, off, d, e)
    if abs(lam[0]) > 1e-9 * max(1.0, abs(lam[-1])):  # not on the edge: the decision is Sylvester's
        assert pd == (lam[0] > 0)
    if pd:
        b = rng.normal(size=(3, n))
        x = b.copy()
        K._tri_solve(d, e, x, 2)  # the first two rows, the third untouched
        np.testing.assert_allclose(x[:2] @ t, b[:2], rtol=0, atol=1e-9 * np.linalg.cond(t) * max(1.0, np.abs(b).max()))
        assert np.array_equal(x[2], b[2])


def test_segments_as_numpy():
    """contact._Segments' rises and derivatives, the series (|d| < 0.05) and the closed form."""
    rng = np.random.default_rng(3)
    n = 50
    th = np.cumsum(rng.normal(0.0, 0.08, n))  # mixed small and large half-differences
    ref = _Segments(np.concatenate([[0.0], th])[None, :], 1.0 / n)
    out = [np.empty(n) for _ in range(6)]
    K._segments(th, 1.0 / n, *out)
    for name, o in zip(("F", "Fa", "Fb", "Faa", "Fbb", "Fab"), out):
        np.testing.assert_allclose(o, getattr(ref, name)[0], rtol=1e-13, atol=1e-16)


@given(a=st.lists(st.floats(-1e6, 1e6), min_size=0, max_size=128))
@settings(max_examples=60, deadline=None)
def test_pairwise_sum_is_numpys(a):
    x = np.array(a, dtype=np.float64)
    assert K._pairwise_sum(x, x.size) == np.sum(x)  # bit for bit up to 128 terms


@pytest.mark.slow
def test_without_the_jit_the_numpy_path_runs():
    """NUMBA_DISABLE_JIT: the kernel reports itself unavailable and ground.py solves with numpy."""
    code = (
        "import math, numpy as np, design.rod.ground_kernel as k; assert not k.AVAILABLE;"
        "from design.rod import RodProblem, solve;"
        f"pb = RodProblem(**{dataclasses.asdict(INCHWORM)!r});"
        "s = solve(pb, np.array([[1, -1, 0, 1, -1]]) / 3); assert s.converged.all(); print('ok')"
    )
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=root, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_kkt_test_decides_as_numpy():
    """ground._kkt (compiled first-order and tridiagonal tests, the dense one by numpy) against
    ground._ground_kkt on settled states of random designs and on states spoilt in each of the ways
    the test checks: a residual, a negative force, a loaded node lifted, a node below the ground."""
    from design.rod.contact import _ContactProblem
    from design.rod.free import _Mesh, free_shapes

    pb = INCHWORM
    m = np.random.default_rng(7).integers(-3, 4, size=(40, 5)) / 3.0
    q_g = pb.q_gravity
    theta, _conv, _res, _it, w, tol = free_shapes(pb, m, 0.0, None, 1e-10, 50)
    nn = theta.shape[1]
    cp = _ContactProblem(_Mesh(nn - 1), pb.q_full, pb.field_angle_rad)
    tau = ground._ground_weights(nn)
    gs = ground._ground_solve(w, pb.q_full, pb.field_angle_rad, q_g, theta, tol, np.zeros(40, np.int64))
    th, lam = gs.theta[:, 1:].copy(), gs.lam.copy()
    act = lam > 0
    yf = gs.y_foot.copy()
    rng = np.random.default_rng(8)
    th[5:10] += rng.normal(0.0, 1e-7, (5, nn - 1))  # residual
    lam[10:15, np.argmax(act[10:15], axis=1)] = -1e-3  # a negative force
    yf[15:20] += 1e-6  # every loaded node lifted (the foot height is free)
    yf[20:25] -= 1e-6  # below the ground
    th[25, 3] = np.nan
    new = ground._kkt(cp, w, th.copy(), yf.copy(), lam.copy(), act.copy(), tau, q_g, tol)
    ref = ground._ground_kkt(cp, w, th, yf, lam, act, q_g * tau, q_g, tol)
    assert np.array_equal(new.converged, ref.converged)
    assert 0.2 < new.converged.mean() < 0.8
    np.testing.assert_allclose(new.residual, ref.residual, rtol=1e-12, atol=1e-300)
    np.testing.assert_array_equal(new.lam, ref.lam)
