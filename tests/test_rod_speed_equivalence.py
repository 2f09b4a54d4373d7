"""The faster design.rod against the frozen copy of the solver it replaced (tools/rod_baseline/, issue 13):
on random designs the same equilibria (to 1e-8 rad where both converge) and identical converged flags,
on the cantilever (with and without gravity), the inchworm on the ground and on the roller."""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # tools/ is not installed: the baseline is imported from the tree
    sys.path.insert(0, str(ROOT))

from design.rod import RodProblem, solve  # noqa: E402
from tools import rod_baseline  # noqa: E402

PAPER = RodProblem(
    length_m=0.05,
    width_m=4.8e-3,
    thickness_m=0.9e-3,
    youngs_modulus_Pa=3 * 300.5e3 * (1 + 0.495) / 1.5,  # any stiffness of the paper's order
    magnetization_A_m=70.7e3,
    field_T=0.040,
    field_angle_rad=math.pi / 2,
)
INCHWORM = dataclasses.replace(
    PAPER, length_m=0.025, field_T=0.070, boundary="inchworm_half", support="ground", gravity_m_s2=9.80665,
    density_kg_m3=2400.0,
)  # fmt: skip


def _designs(seed: int, p: int, voxels: int, layers: int = 3) -> np.ndarray:
    return np.random.default_rng(seed).integers(-layers, layers + 1, size=(p, voxels)) / layers


def _same(pb: RodProblem, m: np.ndarray) -> None:
    new, old = solve(pb, m), rod_baseline.solve(pb, m)
    assert np.array_equal(new.converged, old.converged)
    both = new.converged & old.converged
    assert both.mean() > 0.9  # the comparison is about converged shapes
    np.testing.assert_allclose(new.theta_rad[both], old.theta_rad[both], rtol=0, atol=1e-8)
    np.testing.assert_allclose(new.x_m[both], old.x_m[both], rtol=0, atol=1e-8 * pb.length_m)
    np.testing.assert_allclose(new.y_m[both], old.y_m[both], rtol=0, atol=1e-8 * pb.length_m)
    if old.contact_force_N is not None:
        np.testing.assert_array_equal(new.ground_nodes[both], old.ground_nodes[both])
        scale = pb.bending_stiffness_N_m2 / pb.length_m**2
        np.testing.assert_allclose(
            new.contact_force_N[both], old.contact_force_N[both], rtol=0, atol=1e-7 * scale
        )


def test_baseline_is_the_frozen_copy():
    """The baseline is a package of its own (not design.rod re-exported) and says it is frozen."""
    assert rod_baseline.solve is not solve
    assert rod_baseline.__file__.startswith(str(ROOT / "tools" / "rod_baseline"))
    assert "Frozen copy of design/rod/" in rod_baseline.__doc__.splitlines()[0]


@pytest.mark.parametrize(
    ("field_T", "seed"), [(0.040, 0), (0.020, 1), (0.150, 2)], ids=["40mT", "20mT", "150mT"]
)
def test_cantilever_matches_the_baseline(field_T, seed):
    _same(dataclasses.replace(PAPER, field_T=field_T), _designs(seed, 40, 10))


def test_cantilever_with_gravity_matches_the_baseline():
    pb = dataclasses.replace(PAPER, gravity_m_s2=9.80665, density_kg_m3=2400.0, field_angle_rad=0.3)
    _same(pb, _designs(3, 40, 10))


@pytest.mark.slow
@pytest.mark.parametrize(("field_T", "seed"), [(0.070, 4), (0.020, 5)], ids=["70mT", "20mT"])
def test_inchworm_on_the_ground_matches_the_baseline(field_T, seed):
    _same(dataclasses.replace(INCHWORM, field_T=field_T), _designs(seed, 64, 5))


@pytest.mark.slow
def test_inchworm_on_the_roller_matches_the_baseline():
    pb = dataclasses.replace(INCHWORM, support="roller", gravity_m_s2=0.0, density_kg_m3=0.0)
    _same(pb, _designs(6, 64, 5))


@pytest.mark.slow
def test_reduced_hessian_test_decides_as_the_baseline():
    """The dense second-order test (QR + Cholesky now, SVD + eigenvalues before) on random contact
    configurations, roller and ground: the same decision, both outcomes well represented. (N = 31:
    the baseline's threaded level-3 BLAS is slow on a loaded machine at N = 101.)"""
    from design.rod.contact import _reduced_hessian_pd, _Segments
    from tools.rod_baseline.contact import _reduced_hessian_pd as baseline_test

    rng = np.random.default_rng(1)
    n = 30
    decisions = []
    for t in range(160):
        th = np.cumsum(rng.normal(0.0, 0.05, (1, n + 1)), axis=1)
        th[:, 0] = 0.0
        seg = _Segments(th, 1.0 / n)
        foot = bool(t % 2)
        loaded = np.zeros(n + 1 if foot else n, dtype=bool)
        loaded[rng.choice(loaded.size, rng.integers(0, 10), replace=False)] = True
        diag = np.full(n, 2.0 * n)
        diag[-1] = n
        diag -= rng.uniform(0, 0.2) * n * (rng.random(n) < 0.5) + rng.uniform(0, 3) * np.exp(
            -np.arange(n) / 10
        )
        off = np.full(n - 1, -float(n))
        new = _reduced_hessian_pd(seg, loaded, diag, off, 0, foot)
        assert new == baseline_test(seg, loaded, diag, off, 0, foot)
        decisions.append(new)
    assert 0.2 < np.mean(decisions) < 0.8
