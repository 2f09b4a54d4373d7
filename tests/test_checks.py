"""Path checks: hand-computed geometry, an independent brute-force gap, seeded faults, clean compiles."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from design.designfile import Beam, Design, Field
from fab.checks import _footprints, _gaps, _NozzleShape, _shape, counts, has_errors, run_checks
from fab.compiler import compile_job
from fab.profiles import load_profile, shipped_profiles
from fab.toolpath import (
    BeamPlacement,
    DispenseOff,
    DispenseOn,
    Dwell,
    Print,
    Provenance,
    ToolChange,
    Toolpath,
    Travel,
)

SIM = load_profile("simulated")  # 0.48 mm filaments, 0.72 mm OD nozzle with a 30 deg cone, clearance 0.2


def kinds(findings, severity="error"):
    return {f.kind for f in findings if f.severity == severity}


# ---------------------------------------------------------------- a tiny hand-built toolpath


def hand_path(dirs, lv=2.0, w=0.96, h=0.3, pitch=0.48, origin=(20.0, 20.0), lift=1.0):
    """One beam printed voxel by voxel, row by row with tool 0 (magnetic): dirs[layer][voxel] = +-1.

    Returns (toolpath, beam placement); levels = direction_sign (+1) * sum over layers.
    """
    layers, m = len(dirs), len(dirs[0])
    rows = round(w / pitch)
    levels = tuple(int(sum(dirs[k][v] for k in range(layers))) for v in range(m))
    beam = BeamPlacement(0, "hand", origin, m * lv, w, layers, h, lv, levels)
    ops = []
    pos = (0.0, 0.0, 10.0)
    top = 0.0
    for k in range(layers):
        z = (k + 1) * h
        for v in range(m):
            d = dirs[k][v]
            xa = origin[0] + v * lv
            xb = xa + lv
            if d < 0:
                xa, xb = xb, xa
            for r in range(rows):
                y = origin[1] + (r + 0.5) * pitch
                pv = Provenance(0, k, (v,), r)
                zt = max(top, z) + lift
                ops.append(Travel((pos[0], pos[1], max(zt, pos[2])), 5.0, "lift", pv))
                ops.append(Travel((xa, y, max(zt, pos[2])), 20.0, "travel", pv))
                ops.append(Travel((xa, y, z), 5.0, "lower", pv))
                ops.append(DispenseOn(0, pv))
                ops.append(Dwell(0.2, "start_flow", pv))
                ops.append(Print((xa, y, z), (xb, y, z), 5.0, 0, "magnetic", d, pv))
                ops.append(DispenseOff(0, pv))
                ops.append(Dwell(0.1, "stop_flow", pv))
                pos = (xb, y, z)
                top = max(top, z)
    ops.append(Travel((pos[0], pos[1], 10.0), 5.0, "lift"))
    tp = Toolpath(ops=tuple(ops), profile="simulated", beams=(beam,), start=(0.0, 0.0, 10.0))
    return tp, beam


DIRS = [[1, 1, -1], [1, -1, -1]]  # 3 voxels x 2 layers -> levels (2, 0, -2)


def test_hand_path_is_clean():
    tp, beam = hand_path(DIRS)
    f = run_checks(tp, SIM)
    assert not has_errors(f), [x.message for x in f if x.severity == "error"]
    cov = [x for x in f if x.kind == "coverage"]
    assert len(cov) == 2 and all("gap 0.000 mm2" in x.message for x in cov)
    assert any(x.kind == "magnetization" and x.severity == "info" for x in f)


def replace_op(tp, i, new):
    ops = list(tp.ops)
    if new is None:
        del ops[i]
    else:
        ops[i] = new
    return dataclasses.replace(tp, ops=tuple(ops))


def first(tp, pred):
    return next(i for i, op in enumerate(tp.ops) if pred(op))


# ---------------------------------------------------------------- closed-form geometry


def horizontal_travel(y, z, top):
    """A filament (0,0)->(10,0) with its top at ``top``; then a valve-closed travel along X at (y, z)."""
    pv = Provenance()
    ops = (
        Travel((0, 0, top), 5.0, "lower"),
        DispenseOn(0),
        Print((0, 0, top), (10, 0, top), 5.0, 0, "magnetic", 1),
        DispenseOff(0),
        Travel((10, 0, 5.0), 5.0, "lift", pv),
        Travel((10, y, 5.0), 20.0, "travel", pv),
        Travel((10, y, z), 5.0, "lower", pv),
        Travel((0, y, z), 20.0, "travel", pv),
        Travel((0, y, 5.0), 5.0, "lift", pv),
    )
    return Toolpath(ops=ops, profile="simulated", beams=(), start=(0.0, 0.0, top))


def test_cone_clearance_boundary_closed_form():
    # edge of the footprint at y = 0.24; the cone rises 1/tan(30 deg) per mm beyond R0 = 0.36
    # drag iff z + (y - 0.24 - 0.36) / tan(30) < top + clearance, i.e. y < 0.6 + (top + 0.2 - z) tan 30
    top, z = 0.9, 0.3
    y_crit = 0.6 + (top + 0.2 - z) * math.tan(math.radians(30))  # 1.0619 mm
    hit = run_checks(horizontal_travel(y_crit - 0.01, z, top), SIM)
    miss = run_checks(horizontal_travel(y_crit + 0.01, z, top), SIM)
    drags = [f for f in hit if f.kind == "drag"]
    assert len(drags) == 1 and drags[0].op_index == 7
    gap = z + (y_crit - 0.01 - 0.6) / math.tan(math.radians(30)) - top
    assert f"{gap:.3f} mm above" in drags[0].message
    assert "drag" not in kinds(miss)


def test_travel_right_over_material_needs_clearance():
    # 0.1 mm above the top: closer than clearance 0.2 -> drag; 0.3 mm above -> fine
    assert "drag" in kinds(run_checks(horizontal_travel(0.0, 0.4, 0.3), SIM))
    assert "drag" not in kinds(run_checks(horizontal_travel(0.0, 0.6, 0.3), SIM))


def brute_gap(m0, m1, foot, top, shape, n=4001):
    t = np.linspace(0, 1, n)
    c = m0[None, :] + (m1 - m0)[None, :] * t[:, None]
    rho = shapely.distance(shapely.points(c[:, :2]), foot)  # one point at a time, independent of t
    return float(np.min(c[:, 2] + np.maximum(rho - shape.r0, 0) * shape.slope - top))


@settings(max_examples=30, deadline=None)
@given(
    st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(0, 2)),
    st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(0, 2)),
    st.floats(-2, 2),
    st.floats(0.3, 1.2),
)
def test_gap_matches_brute_force_sampling(a, b, fy, top):
    """The convex minimisation (closed forms and ternary search) against dense sampling of t."""
    shape = _shape(SIM, 0)
    m0, m1 = np.array(a, float), np.array(b, float)
    foot = _footprints(np.array([[-1.0, fy, top]]), np.array([[1.5, fy + 0.3, top]]), 0.48)
    gap, _ = _gaps(m0[None], m1[None], foot, np.array([top]), shape)
    ref = brute_gap(m0, m1, foot[0], top, shape)
    # sampling can only overestimate the minimum, by at most its step times the slope
    step = np.linalg.norm(m1 - m0) / 4000 * (1 + shape.slope)
    assert ref - step - 1e-9 <= gap[0] <= ref + 1e-9


def test_straight_barrel_nozzle():
    shape = _NozzleShape(0.36, 1e9, 0.36)
    foot = _footprints(np.array([[0.0, 0.0, 0.9]]), np.array([[10.0, 0.0, 0.9]]), 0.48)
    m0 = np.array([[5.0, 0.59, 0.3], [5.0, 0.61, 0.3]])
    gap, _ = _gaps(m0, m0 + [1, 0, 0], np.repeat(foot, 2), np.array([0.9, 0.9]), shape)
    assert gap[0] == pytest.approx(-0.6) and gap[1] > 1e6  # 0.59 < 0.24 + 0.36 < 0.61


# ---------------------------------------------------------------- seeded faults (hand-built)


def test_seeded_removed_lift_is_a_drag():
    tp, _ = hand_path(DIRS)
    # the lift after voxel 0 row 0 of layer 0 (op index of the next filament's lift)
    i = [j for j, op in enumerate(tp.ops) if isinstance(op, Travel) and op.kind == "lift"][1]
    bad = replace_op(tp, i, None)
    f = run_checks(bad, SIM)
    drags = [x for x in f if x.kind == "drag"]
    assert drags and drags[0].op_index == i  # the travel that now slides off the filament
    assert drags[0].layer == 0


def test_seeded_wrong_layer_height():
    tp, _ = hand_path(DIRS)
    i = first(tp, lambda op: isinstance(op, Print) and op.prov.layer == 1)
    op = tp.ops[i]
    hi = (op.start[0], op.start[1], 0.75)
    bad = replace_op(tp, i, dataclasses.replace(op, start=hi, end=(op.end[0], op.end[1], 0.75)))
    bad = replace_op(bad, i - 3, dataclasses.replace(bad.ops[i - 3], to=hi))  # the lower lands there
    f = run_checks(bad, SIM)
    lh = [x for x in f if x.kind == "layer_height"]
    assert len(lh) == 1 and lh[0].op_index == i and lh[0].layer == 1 and "0.6000" in lh[0].message


def test_seeded_layer_too_low_plows():
    tp, _ = hand_path(DIRS)
    # print layer 1's last filament down at layer 0's height, through the material of layer 0
    i = max(j for j, op in enumerate(tp.ops) if isinstance(op, Print))
    op = tp.ops[i]
    lo = (op.start[0], op.start[1], 0.15)
    bad = replace_op(tp, i, dataclasses.replace(op, start=lo, end=(op.end[0], op.end[1], 0.15)))
    bad = replace_op(bad, i - 3, dataclasses.replace(bad.ops[i - 3], to=lo))
    f = run_checks(bad, SIM)
    assert "plow" in kinds(f) and "layer_height" in kinds(f)


def test_seeded_wrong_direction_voxel():
    tp, _ = hand_path(DIRS)
    # audit the path against a design whose voxel 1 wants level +2 instead of 0
    beam = tp.beams[0]
    want = dataclasses.replace(beam, levels=(2, 2, -2))
    f = run_checks(dataclasses.replace(tp, beams=(want,)), SIM)
    mag = [x for x in f if x.kind == "magnetization" and x.severity == "error"]
    assert len(mag) == 1 and mag[0].voxel == 1 and "printed level +0" in mag[0].message
    # a path that prints every layer of voxel 0 backwards against a design of (2, 0, -2)
    flipped, _ = hand_path([[-1, 1, -1], [-1, -1, -1]])
    f = run_checks(dataclasses.replace(flipped, beams=(beam,)), SIM)
    mag = [x for x in f if x.kind == "magnetization" and x.severity == "error"]
    assert [x.voxel for x in mag] == [0] and "wrong direction" in mag[0].message


def test_seeded_one_row_reversed_names_the_voxel():
    tp, _ = hand_path(DIRS)
    # rebuild the path with only row 1 of layer 0 voxel 2 reversed: decode sees rows disagree
    i = [
        j
        for j, op in enumerate(tp.ops)
        if isinstance(op, Print) and op.prov.layer == 0 and op.prov.voxels == (2,) and op.prov.filament == 1
    ][0]
    op = tp.ops[i]
    bad = replace_op(tp, i, dataclasses.replace(op, start=op.end, end=op.start, direction=-op.direction))
    bad = replace_op(bad, i - 3, dataclasses.replace(bad.ops[i - 3], to=op.end))
    bad = replace_op(bad, i - 4, dataclasses.replace(bad.ops[i - 4], to=(op.end[0], op.end[1], 1.3)))
    f = run_checks(bad, SIM)
    mag = [x for x in f if x.kind == "magnetization" and x.severity == "error"]
    assert mag and mag[0].voxel == 2 and mag[0].layer == 0


def test_seeded_move_past_travel_limit():
    tp, _ = hand_path(DIRS)
    i = first(tp, lambda op: isinstance(op, Travel) and op.kind == "travel")
    op = tp.ops[i]
    bad = replace_op(tp, i, dataclasses.replace(op, to=(op.to[0], 250.0, op.to[2])))
    f = run_checks(bad, SIM)
    out = [x for x in f if x.kind == "out_of_travel"]
    assert out and out[0].op_index == i and "machine Y = 250.000" in out[0].message


def test_travel_limit_applies_in_machine_coordinates_per_tool():
    # plate X = 180 is inside 0..200, but with T1 (offset +30) the machine is at 210
    ops = (
        ToolChange(0, 1, (30.0, 0.0, 0.0)),
        Travel((180.0, 50.0, 10.0), 20.0, "travel"),
    )
    tp = Toolpath(ops=ops, profile="simulated", beams=(), start=(-30.0, 50.0, 10.0))
    f = run_checks(tp, SIM)
    out = [x for x in f if x.kind == "out_of_travel"]
    assert len(out) == 1 and "T1" in out[0].message and "X = 210.000" in out[0].message
    ok = dataclasses.replace(tp, ops=(ops[0], Travel((160.0, 50.0, 10.0), 20.0, "travel")))
    assert "out_of_travel" not in kinds(run_checks(ok, SIM))


def test_seeded_swapped_tool_offset():
    ops = (
        Travel((0.0, 50.0, 10.0), 20.0, "travel"),
        ToolChange(0, 1, (0.0, 0.0, 0.0)),  # T0's offset where T1's (30, 0, 0) belongs
        Travel((10.0, 50.0, 10.0), 20.0, "travel"),
    )
    tp = Toolpath(ops=ops, profile="simulated", beams=(), start=(0.0, 50.0, 10.0))
    f = run_checks(tp, SIM)
    off = [x for x in f if x.kind == "tool_offset"]
    assert len(off) == 1 and off[0].op_index == 1 and "(30.000, 0.000, 0.000)" in off[0].message
    good = replace_op(tp, 1, ToolChange(0, 1, (30.0, 0.0, 0.0)))
    assert not has_errors(run_checks(good, SIM))


def idle_profile(z_offset):
    t1 = dataclasses.replace(SIM.tools[1], offset_mm=(30.0, 0.0, z_offset))
    return dataclasses.replace(SIM, tools=(SIM.tools[0], t1))


def idle_path():
    """T0 prints a filament at X 0..10 (layer 0), then at X 30..40 on layer 1 (Z 0.6)."""
    ops = (
        Travel((0, 50, 0.3), 5.0, "lower"),
        DispenseOn(0),
        Print((0, 50, 0.3), (10, 50, 0.3), 5.0, 0, "magnetic", 1),
        DispenseOff(0),
        Travel((10, 50, 1.6), 5.0, "lift"),
        Travel((30, 50.3, 1.6), 20.0, "travel"),
        Travel((30, 50.3, 0.6), 5.0, "lower"),
        DispenseOn(0),
        Print((30, 50.3, 0.6), (40, 50.3, 0.6), 5.0, 0, "magnetic", 1),
        DispenseOff(0),
        Travel((40, 50.3, 5.0), 5.0, "lift"),
    )
    return Toolpath(ops=ops, profile="simulated", beams=(), start=(0.0, 50.0, 5.0))


def test_idle_nozzle_hanging_low_is_caught():
    # T1 tip = T0 tip + off0 - off1 = (x - 30, y, z - dz): with dz = 0.5 it comes down (op 6) onto
    # X 0 at Z 0.1, runs along X 0..10 (op 8), 0.2 mm below the layer-0 filament's top, and lifts (op 10)
    f = run_checks(idle_path(), idle_profile(0.5))
    idle = [x for x in f if x.kind == "idle_nozzle"]
    assert [x.op_index for x in idle] == [6, 8, 10] and "idle T1" in idle[0].message
    assert idle[0].x_mm == pytest.approx(0.0) and idle[0].z_mm == pytest.approx(0.1)
    assert "0.200 mm into" in idle[1].message
    assert "idle_nozzle" not in kinds(run_checks(idle_path(), idle_profile(0.0)))


def test_state_walk_catches_open_valve_travel_and_end():
    ops = (DispenseOn(0), Travel((5, 5, 5), 20.0, "travel"))
    f = run_checks(Toolpath(ops=ops, profile="simulated", beams=()), SIM)
    msgs = [x.message for x in f if x.kind == "state"]
    assert any("travel with the valve of T0 open" in m for m in msgs)
    assert any("ends with the valve of T0 open" in m for m in msgs)


def test_coverage_gap_from_a_missing_row():
    tp, _ = hand_path(DIRS)
    i = first(tp, lambda op: isinstance(op, Print) and op.prov.layer == 1 and op.prov.voxels == (1,))
    bad = replace_op(tp, i, None)  # voxel 1 of layer 1 loses row 0 (half its width)
    bad = replace_op(bad, i - 2, None)  # and its valve-open dwell/open, so the state stays clean
    bad = replace_op(bad, i - 2, None)
    bad = replace_op(bad, i - 2, None)
    bad = replace_op(bad, i - 2, None)
    f = run_checks(bad, SIM)
    gaps = [x for x in f if x.kind == "coverage_gap"]
    assert len(gaps) == 1 and gaps[0].severity == "error" and gaps[0].voxel == 1 and gaps[0].layer == 1
    assert "50.0 %" in gaps[0].message


def test_coverage_overlap_from_a_duplicate_row():
    tp, _ = hand_path(DIRS)
    i = first(tp, lambda op: isinstance(op, Print) and op.prov.layer == 0 and op.prov.voxels == (2,))
    op = tp.ops[i]
    ops = list(tp.ops)
    back = Print(op.end, op.start, 5.0, 0, "magnetic", -op.direction, op.prov)
    ops[i + 1 : i + 1] = [back, dataclasses.replace(op)]  # the same row deposited twice more
    f = run_checks(dataclasses.replace(tp, ops=tuple(ops)), SIM)
    ov = [x for x in f if x.kind == "coverage_overlap"]
    assert ov and ov[0].voxel == 2 and "100.0 %" in ov[0].message  # 2 extra passes over half the voxel


# ---------------------------------------------------------------- compiled beams


def design(levels, lv=1.0, layers=3):
    return Design(
        beam=Beam(length_mm=len(levels) * lv, voxel_length_mm=lv, layers=layers),
        levels=tuple(levels),
        field=Field(40),
    )


LEVELS_50 = tuple(int(round(3 * math.cos(math.pi * i / 49))) for i in range(50))  # +3 .. -3 smoothly
RANDOM_50 = tuple(int(v) for v in np.random.default_rng(0).integers(-3, 4, 50))


@pytest.mark.slow
@pytest.mark.parametrize("name", shipped_profiles())
@pytest.mark.parametrize("policy", ["auto", "inactive", "cancel"])
@pytest.mark.parametrize("levels", [LEVELS_50, RANDOM_50], ids=["smooth", "random"])
def test_clean_compile_of_every_shipped_profile_passes(name, policy, levels):
    prof = load_profile(name)
    d = design(levels)
    tp = compile_job([d], prof, policy=policy)
    f = run_checks(tp, prof, [d])
    errs = [x for x in f if x.severity == "error"]
    assert not errs, [x.message for x in errs]
    assert any(x.kind == "magnetization" and x.severity == "info" for x in f)


def test_compiled_seeded_faults_are_caught():
    prof = SIM
    d = design(LEVELS_50)
    tp = compile_job([d], prof, policy="cancel")
    base = kinds(run_checks(tp, prof, [d]))
    # removed lift after a magnetised filament inside the beam
    i = next(
        j
        for j, op in enumerate(tp.ops)
        if isinstance(op, Travel) and op.kind == "lift" and op.prov.layer == 1 and op.prov.filament == 3
    )
    assert "drag" in kinds(run_checks(replace_op(tp, i, None), prof, [d])) - base
    # a voxel printed in the wrong direction: the path of a design with voxel 10 reversed
    wrong = list(LEVELS_50)
    wrong[10] = -wrong[10]
    tp_w = compile_job([design(wrong)], prof, policy="cancel")
    mag = [x for x in run_checks(tp_w, prof, [d]) if x.kind == "magnetization" and x.severity == "error"]
    assert [x.voxel for x in mag] == [10] and "wrong direction" in mag[0].message
    # a wrong layer height: one layer-1 filament (and the lower onto it) 0.1 mm too high
    k = next(
        j
        for j, op in enumerate(tp.ops)
        if isinstance(op, Print) and op.ink == "magnetic" and op.prov.layer == 1 and op.prov.filament == 4
    )
    op = tp.ops[k]
    up = (op.start[0], op.start[1], op.start[2] + 0.1)
    bad = replace_op(tp, k, dataclasses.replace(op, start=up, end=(op.end[0], op.end[1], op.end[2] + 0.1)))
    low = max(j for j in range(k) if isinstance(tp.ops[j], Travel))
    bad = replace_op(bad, low, dataclasses.replace(tp.ops[low], to=up))
    lh = [x for x in run_checks(bad, prof, [d]) if x.kind == "layer_height"]
    assert [x.op_index for x in lh] == [k] and lh[0].layer == 1
    # a move past the travel limit
    j = next(j for j, op in enumerate(tp.ops) if isinstance(op, Travel) and op.kind == "park")
    far = replace_op(tp, j, dataclasses.replace(tp.ops[j], to=(250.0, 0.0, 30.0)))
    assert "out_of_travel" in kinds(run_checks(far, prof, [d]))


def test_checking_the_1mm_beam_is_clean():
    # its speed (<= 1 s) is measured in tools/bench_timing.py, not in a timed test
    d = design(LEVELS_50)
    tp = compile_job([d], SIM, policy="cancel")
    f = run_checks(tp, SIM, [d])
    assert counts(f)["error"] == 0


@pytest.mark.slow
@pytest.mark.parametrize("name", ["aerotech-a3200-dual", "simulated"])
def test_compiled_swapped_tool_offset_is_caught(name):
    prof = load_profile(name)
    d = design(RANDOM_50)
    tp = compile_job([d], prof, policy="inactive")
    assert not has_errors(run_checks(tp, prof, [d]))
    # (a) one tool change carries the other tool's offset
    i = first(tp, lambda op: isinstance(op, ToolChange))
    op = tp.ops[i]
    other = prof.tools[op.from_tool].offset_mm
    f = run_checks(replace_op(tp, i, dataclasses.replace(op, offset_mm=tuple(other))), prof, [d])
    assert [x.op_index for x in f if x.kind == "tool_offset"] == [i]
    # (b) the profile's two offsets swapped: every tool change disagrees with it
    t0, t1 = prof.tools
    swapped = dataclasses.replace(
        prof,
        tools=(
            dataclasses.replace(t0, offset_mm=t1.offset_mm),
            dataclasses.replace(t1, offset_mm=t0.offset_mm),
        ),
    )
    f = run_checks(tp, swapped, [d])
    n_changes = sum(isinstance(o, ToolChange) for o in tp.ops)
    assert len([x for x in f if x.kind == "tool_offset"]) == min(n_changes, 25)


@settings(max_examples=40, deadline=None)
@given(st.floats(0.0, 2.0), st.floats(0.31, 1.5), st.sampled_from([0.3, 0.6, 0.9]))
def test_drag_iff_closed_form(y, z, top):
    """A travel parallel to a filament: drag exactly when the cone comes within clearance of its top."""
    y_edge = 0.24
    tan30 = math.tan(math.radians(30))
    rho = max(y - y_edge, 0.0)
    gap = z + max(rho - 0.36, 0.0) / tan30 - top
    if rho - 0.36 > 5.0 * tan30:  # beyond the cone's top radius nothing can touch
        gap = math.inf
    if abs(gap - 0.2) < 2e-3:
        return  # too close to the boundary to call
    f = run_checks(horizontal_travel(y, z, top), SIM)
    assert ("drag" in kinds(f)) == (gap < 0.2)
