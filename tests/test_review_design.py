"""Review of the design side and the compiler: each test pins a defect found in review, checked
against something independent of the code under test (geometry decode, hand counts, closed forms)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from design.designfile import Beam, Design, Field, Material
from design.fitness import NONCONVERGED_FITNESS, fitness_from_points
from design.search import SearchError, run_search
from design.targets import TargetError, TargetWarning, curve_target
from fab.compiler import compile_job
from fab.decode import decode
from fab.profiles import load_profile
from fab.toolpath import OperatorPause, Print
from fab.voxel import count_switches, stacks_to_codes


def _design(levels, n, voxel_mm=1.0, width_mm=0.96):
    beam = Beam(length_mm=len(levels) * voxel_mm, voxel_length_mm=voxel_mm, layers=n, width_mm=width_mm)
    return Design(beam=beam, levels=tuple(levels), field=Field(40.0), name="b")


def _inactive_first(sign: int):
    """The one-nozzle Marlin profile with the inactive syringe loaded at the start."""
    prof = load_profile("marlin-pneumatic")
    tools = (dataclasses.replace(prof.tools[0], ink="inactive"),)
    inks = dict(prof.inks)
    inks["magnetic"] = dataclasses.replace(inks["magnetic"], direction_sign=sign)
    return dataclasses.replace(prof, tools=tools, inks=inks)


@pytest.mark.parametrize("sign", [1, -1])
def test_manual_swap_starting_with_inactive_ink_compiles_and_encodes_levels(sign):
    # Defect: beam_codes looked the ink calibration up through the tool carrying magnetised ink; a
    # one-nozzle profile whose syringe starts with inactive ink has none, and compile crashed
    # (TypeError, a traceback). The levels must come back from the deposits' geometry (decode).
    prof = _inactive_first(sign)
    levels = (3, -2, 0, 1, -3, 2)
    tp = compile_job([_design(levels, 3)], prof, policy="inactive")
    assert decode(tp, prof) == [levels]
    # hand count: voxel 0 (level +3) is printed in all three layers toward sign * (+X)
    v0 = [op for op in tp.ops if isinstance(op, Print) and op.prov.beam == 0 and 0 in op.prov.voxels]
    assert {op.prov.layer for op in v0} == {0, 1, 2}
    assert all(op.ink == "magnetic" and (op.end[0] - op.start[0]) * sign > 0 for op in v0)
    # the operator is asked for the magnetic ink before the first magnetised deposit
    first_mag = next(i for i, op in enumerate(tp.ops) if isinstance(op, Print) and op.ink == "magnetic")
    pauses = [i for i, op in enumerate(tp.ops) if isinstance(op, OperatorPause) and op.ink == "magnetic"]
    assert pauses and pauses[0] < first_mag


@given(
    st.lists(st.lists(st.sampled_from("ILR"), min_size=3, max_size=3), min_size=1, max_size=8),
    st.booleans(),
)
@pytest.mark.slow
@settings(max_examples=200, deadline=None)
def test_count_switches_against_a_direct_layer_walk(stacks, start_magnetised):
    # independent count: per layer the inks present; the one in hand goes first, each other costs one
    held = start_magnetised
    want = 0
    for j in range(3):
        inks = {s[j] != "I" for s in stacks}
        want += len(inks) - (held in inks)
        held = (not held) if len(inks) == 2 else next(iter(inks))  # both: ends on the other ink
    assert count_switches(stacks_to_codes(stacks), start_magnetised) == want


def test_closest_point_fitness_bound_and_overlong_targets():
    # Hand case: a straight (unloaded) beam of length L along +X against a straight target of length
    # T = k L along -X. Beam points (s, 0) are s from the target; target points (-u, 0) are u from
    # the beam: f = sqrt((L^2/3 + T^2/3) / 2) / L = sqrt((1 + k^2) / 6). For k = 7.5 that is 3.1: a
    # converged shape can score above 2 in closest-point mode, so the bound is 1 + T/L, not 2.
    L = 10.0
    for k in (3.0, 7.5):
        with pytest.warns(TargetWarning):  # it points back along -X and is k times the beam
            tgt = curve_target(np.array([[0.0, 0.0], [-k * L, 0.0]]), "line", L)
        pred = np.column_stack([np.linspace(0, L, 101), np.zeros(101)])
        f = fitness_from_points(tgt, pred, L)[0]
        assert f == pytest.approx(np.sqrt((1 + k * k) / 6), rel=1e-3)
        assert f < NONCONVERGED_FITNESS


def test_target_too_long_for_the_nonconverged_marker_is_refused():
    # Defect: a curve 30x the beam (e.g. a file in um for a mm beam) scores converged shapes above
    # NONCONVERGED_FITNESS = 10, so every design was reported as not converged ("no design converged
    # in the rod model"), a wrong diagnosis. Now the target is refused, naming both lengths.
    beam = Beam(length_mm=10.0, voxel_length_mm=5.0, layers=1)
    pts = np.array([[0.0, 0.0], [300.0, 0.0]])
    with pytest.raises(TargetError, match=r"300.*10"):
        curve_target(pts, "long", beam.length_mm)
    with pytest.raises(TargetError):
        run_search({"points_mm": pts.tolist()}, beam, Material(), Field(10.0), method="exhaustive")
    # just inside the bound (1 + T/L < 10) it is still a usable, converged search
    ok = np.array([[0.0, 0.0], [80.0, 0.0]])
    with pytest.warns(TargetWarning):  # 8x the beam: warned, still searched
        res = run_search({"points_mm": ok.tolist()}, beam, Material(), Field(10.0), method="exhaustive")
    assert res.converged and res.fitness < NONCONVERGED_FITNESS


@pytest.mark.parametrize(
    "setting",
    [
        {"tournament_size": 0},
        {"tournament_size": 1.5},
        {"elite": -1},
        {"elite": 5},  # more elites than the population of 4
        {"hall_of_fame_size": 0},
        {"local_search": -1},
        {"stall_generations": 0},
    ],
)
def test_ea_settings_out_of_range_are_refused_by_name(setting):
    # Defect: tournament_size 0 and hall_of_fame_size 0 crashed inside DEAP (ValueError / IndexError
    # without naming the setting); elite -1 ran and let the population grow (selBest(pool, -1) keeps
    # all but one of mu + lambda). Each is now a SearchError naming the setting.
    beam = Beam(length_mm=10.0, voxel_length_mm=5.0, layers=1)
    name = next(iter(setting))
    with pytest.raises(SearchError, match=name):
        run_search(
            "quarter_circle",
            beam,
            Material(),
            Field(10.0),
            method="ea",
            generations=2,
            population=4,
            **setting,
        )


def _synthetic_deposits(levels, n, lv_mm, width_mm, pitch, h, x0=10.0, y0=5.0):
    """Deposits laid by hand, one per (voxel, layer, row): the first |k| layers toward sign(k) X,
    the rest inactive; direction_sign +1 so a +X deposit of magnetised ink is +1."""
    rows = int(np.ceil(width_mm / pitch - 1e-9))
    ys = y0 + width_mm / 2 + (np.arange(rows) - (rows - 1) / 2) * pitch
    out = []
    for v, k in enumerate(levels):
        a, b = x0 + v * lv_mm, x0 + (v + 1) * lv_mm
        for layer in range(n):
            z = (layer + 1) * h
            for y in ys:
                if layer < abs(k):
                    s, e = ((a, y, z), (b, y, z)) if k > 0 else ((b, y, z), (a, y, z))
                    out.append((s, e, 0, "magnetic"))
                else:
                    out.append(((a, y, z), (b, y, z), 0, "inactive"))
    return out


@pytest.mark.slow
def test_decode_is_linear_in_the_voxel_count():
    # Defect: decode built a (deposits x voxels) overlap matrix: O(m^2) time and memory in checks
    # (a 2000-voxel beam, the compiler's limit, needed ~1.7 GB). Hand-laid deposits decode to the
    # levels they were laid for, and 8x the voxels needs far less than the 64x memory of a quadratic.
    # Measured as peak memory (tracemalloc sees numpy's buffers), not time: deterministic on a busy box.
    import random
    import tracemalloc

    from fab.decode import decode_filaments
    from fab.toolpath import BeamPlacement

    prof = load_profile("simulated")
    pitch = prof.process.filament_width_mm

    def run(m):
        rnd = random.Random(m)
        levels = tuple(rnd.randint(-2, 2) for _ in range(m))
        lv = 0.5
        beam = BeamPlacement(0, "b", (10.0, 5.0), m * lv, 1.2, 2, 0.3, lv, levels)
        dep = _synthetic_deposits(levels, 2, lv, 1.2, pitch, 0.3)
        tracemalloc.start()
        try:
            got = decode_filaments(dep, [beam], prof)
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        assert got == [levels]
        return peak

    run(50)  # warm up
    small, big = run(200), run(1600)
    assert big / small < 16.0, (small, big)  # linear: ~8x; a deposits x voxels matrix is ~64x
