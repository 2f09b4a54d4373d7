"""The compiler: hand-counted layouts, valve walk, directions, heights, placement, bad input."""

from __future__ import annotations

import dataclasses
import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from design.designfile import Beam, Design, Field
from fab.compiler import LAYER_HEIGHT_TOLERANCE, compile_job, summary
from fab.decode import decode
from fab.errors import BadInput
from fab.profiles import load_profile
from fab.toolpath import (
    DispenseOff,
    DispenseOn,
    OperatorPause,
    Print,
    Provenance,
    ToolChange,
    Travel,
)

SIM = load_profile("simulated")
PROFILES = {name: load_profile(name) for name in ("simulated", "aerotech-a3200-dual", "marlin-pneumatic")}


def design(levels, n, voxel_mm=1.0, width_mm=0.96, name="b", layer_height_mm=0.3):
    beam = Beam(
        length_mm=len(levels) * voxel_mm,
        voxel_length_mm=voxel_mm,
        layers=n,
        width_mm=width_mm,
        layer_height_mm=layer_height_mm,
    )
    return Design(beam=beam, levels=tuple(levels), field=Field(40.0), name=name)


def walk(tp, profile):
    """Independent state walk: valves, active tool, deposits only with the active valve open."""
    active = tp.start_tool
    open_ = set()
    for i, op in enumerate(tp.ops):
        assert isinstance(op.prov, Provenance), i
        if isinstance(op, DispenseOn):
            assert op.tool == active and not open_, i
            open_.add(op.tool)
        elif isinstance(op, DispenseOff):
            assert op.tool in open_, i
            open_.discard(op.tool)
        elif isinstance(op, Travel):
            assert not open_, f"op {i}: travel with valve open"
        elif isinstance(op, Print):
            assert op.tool == active and active in open_, f"op {i}: print without the valve"
        elif isinstance(op, ToolChange):
            assert not open_ and op.from_tool == active, i
            assert op.offset_mm == tuple(profile.tools[op.to_tool].offset_mm)
            active = op.to_tool
    assert not open_, "a valve is left open at the end"
    return active


def beam_prints(tp):
    return [op for op in tp.ops if isinstance(op, Print) and op.prov.beam is not None]


def test_hand_counted_magnetised_only():
    # 3 voxels x 2 layers, width 0.96 mm = 2 rows; stacks RR RR LL: per layer 2 runs x 2 rows
    d = design([2, 2, -2], 2)
    tp = compile_job([d], SIM, policy="auto")
    s = summary(tp, SIM)
    assert tp.meta["stacks"] == [["RR", "RR", "LL"]]
    assert s["filaments"] == 8
    # lifts: prime 1, one per filament 8, end 1 (none at the start: homing leaves the nozzle up)
    assert s["lifts"] == 10
    assert s["tool_changes"] == 0 and s["operator_pauses"] == 0
    # printed: 4 rows of 2 mm + 4 rows of 1 mm + the 5 mm prime line
    assert s["print_length_mm"] == pytest.approx(4 * 2 + 4 * 1 + SIM.process.prime_length_mm)
    n = summary(compile_job([d], SIM, policy="auto", naive=True), SIM)
    assert n["filaments"] == 12 and n["lifts"] == 14  # prime 1, 12 filaments, end 1 and n["tool_changes"] == 0


def test_hand_counted_with_inactive_ink():
    # levels 1 0 -1, 2 layers, inactive policy: RI II LI (the Is share layer 1) -> 1 tool change
    d = design([1, 0, -1], 2)
    tp = compile_job([d], SIM, policy="inactive")
    walk(tp, SIM)
    s = summary(tp, SIM)
    assert tp.meta["stacks"] == [["RI", "II", "LI"]]
    # layer 0: R 2 rows, L 2 rows, I serpentine 2 rows (+1 turn); layer 1: one I run of 2 rows (+1 turn)
    assert s["filaments"] == 8
    assert s["print_moves"] == 8 + 2 + 2  # + turns + two prime lines (T0, T1)
    assert s["tool_changes"] == 1
    # lifts: prime T0, 4 magnetised rows, to safe Z for the change, prime T1, 2 serpentines, end
    # (none at the start: homing leaves the nozzle up)
    assert s["lifts"] == 1 + 4 + 1 + 1 + 2 + 1
    n = summary(compile_job([d], SIM, policy="inactive", naive=True), SIM)
    # naive: layer 0 R | I | L switches twice, layer 1 starts with I: one more
    assert n["tool_changes"] == 3 and n["filaments"] == 12 and n["lifts"] == 14


@pytest.mark.parametrize("profile_name", list(PROFILES))
@pytest.mark.parametrize("policy", ["inactive", "cancel", "auto"])
def test_valves_directions_heights(profile_name, policy):
    profile = PROFILES[profile_name]
    rng = random.Random(7)
    d = design([rng.randint(-3, 3) for _ in range(12)], 3, voxel_mm=2.0, width_mm=1.5)
    tp = compile_job([d], profile, policy=policy)
    walk(tp, profile)
    rows = math.ceil(1.5 / profile.process.filament_width_mm)
    (b,) = tp.beams
    x0, y0 = b.origin_mm
    direction_of = {}
    ys = set()
    for op in beam_prints(tp):
        k = op.prov.layer
        assert op.start[2] == pytest.approx((k + 1) * 0.3) and op.end[2] == pytest.approx((k + 1) * 0.3)
        dx = op.end[0] - op.start[0]
        if abs(dx) < 1e-9:  # serpentine turn: inactive only
            assert op.ink == "inactive"
            continue
        ys.add(round(op.start[1], 6))
        # provenance voxels are exactly the voxels the x-range spans
        lo, hi = sorted((op.start[0], op.end[0]))
        span = tuple(range(round((lo - x0) / 2.0), round((hi - x0) / 2.0)))
        assert op.prov.voxels == span
        if op.ink == "magnetic":
            assert op.direction == (1 if dx > 0 else -1)
            for v in span:  # every filament of a voxel layer runs in that layer's direction
                assert direction_of.setdefault((k, v), op.direction) == op.direction
        else:
            assert op.direction == 0
    # rows centred across the width at the filament pitch
    pitch = profile.process.filament_width_mm
    want = {round(y0 + 0.75 + (f - (rows - 1) / 2) * pitch, 6) for f in range(rows)}
    assert ys == want
    assert decode(tp, profile) == [d.levels]


@pytest.mark.parametrize("profile_name", list(PROFILES))
def test_lifts_travel_heights_and_end_state(profile_name):
    profile = PROFILES[profile_name]
    p = profile.process
    d = design([3, 1, -2, 0, 0, 2, -3, 1], 3, voxel_mm=2.0, width_mm=1.5)
    tp = compile_job([d], profile, policy="inactive")
    top = 0.0
    pos = tp.start
    last_mag_end = None
    for i, op in enumerate(tp.ops):
        if isinstance(op, Print):
            if op.ink == "magnetic" and op.prov.beam is not None and last_mag_end is not None:
                # no serpentine: between two magnetised rows the nozzle went up and came down
                between = tp.ops[last_mag_end + 1 : i]
                kinds = [o.kind for o in between if isinstance(o, Travel)]
                assert "lift" in kinds and "lower" in kinds, i
            if op.ink == "magnetic" and op.prov.beam is not None:
                last_mag_end = i
            top = max(top, op.end[2])
            pos = op.end
        elif isinstance(op, Travel):
            if op.kind == "travel":
                # horizontal travel at lift height above everything printed so far
                assert op.to[2] >= top + p.lift_height_mm - 1e-9, i
                assert op.to[2] == pytest.approx(pos[2]), i
            pos = op.to
        elif isinstance(op, ToolChange | OperatorPause):
            assert pos[2] >= p.safe_z_mm - 1e-9, f"op {i}: ink switch below safe Z"
    last = tp.ops[-1]
    assert isinstance(last, Travel) and last.kind == "park"
    assert last.to[2] >= p.safe_z_mm


def test_after_a_tool_change_the_first_move_is_at_safe_z():
    d = design([3, 0, -1, 2], 3, voxel_mm=2.0)
    tp = compile_job([d], SIM, policy="inactive")
    changes = [i for i, op in enumerate(tp.ops) if isinstance(op, ToolChange)]
    assert changes
    for i in changes:
        nxt = tp.ops[i + 1]
        assert isinstance(nxt, Travel) and nxt.to[2] >= SIM.process.safe_z_mm - 1e-9


def test_lead_in_and_out_only_beyond_the_beam_ends():
    from fab.checks import run_checks

    proc = dataclasses.replace(SIM.process, lead_in_mm=0.4, lead_out_mm=0.5)
    prof = dataclasses.replace(SIM, process=proc)
    d = design([2, 2, -1, 0, -2, 1], 2, voxel_mm=2.0, width_mm=1.5)
    tp = compile_job([d], prof, policy="auto")
    walk(tp, prof)
    (b,) = tp.beams
    x0, x1 = b.origin_mm[0], b.origin_mm[0] + b.length_mm
    leads = [op for op in tp.ops if isinstance(op, Travel) and op.kind in ("lead_in", "lead_out")]
    assert {op.kind for op in leads} == {"lead_in", "lead_out"}
    pos = tp.start
    for op in tp.ops:
        if isinstance(op, Travel) and op.kind in ("lead_in", "lead_out"):
            seg = sorted((pos[0], op.to[0]))
            # the whole lead move lies outside the footprint (touching a beam end at most)
            assert seg[1] <= x0 + 1e-9 or seg[0] >= x1 - 1e-9, (op.kind, seg)
            assert op.to[2] == pytest.approx(pos[2])  # at print height
            length = seg[1] - seg[0]
            assert length == pytest.approx(0.4 if op.kind == "lead_in" else 0.5)
        if isinstance(op, Travel):
            pos = op.to
        elif isinstance(op, Print):
            pos = op.end
    assert decode(tp, prof) == [d.levels]
    assert not [f for f in run_checks(tp, prof, [d]) if f.severity == "error"]


def test_tool_order_alternates_layer_to_layer():
    # RRR next to III: every layer holds both inks: T0 T1 | T1 T0 | T0 T1 -> 3 changes (naive: 5)
    d = design([3, 0], 3, voxel_mm=2.0)
    tp = compile_job([d], SIM, policy="inactive")
    assert tp.meta["stacks"] == [["RRR", "III"]]
    changes = [op for op in tp.ops if isinstance(op, ToolChange)]
    assert [(c.from_tool, c.to_tool) for c in changes] == [(0, 1), (1, 0), (0, 1)]
    layer_tools = []
    for op in beam_prints(tp):
        if not layer_tools or layer_tools[-1] != (op.prov.layer, op.tool):
            layer_tools.append((op.prov.layer, op.tool))
    assert layer_tools == [(0, 0), (0, 1), (1, 1), (1, 0), (2, 0), (2, 1)]
    naive = compile_job([d], SIM, policy="inactive", naive=True)
    assert summary(naive, SIM)["tool_changes"] == 5


def test_manual_swap_profile_pauses_for_the_operator():
    marlin = PROFILES["marlin-pneumatic"]
    d = design([1, 0, -1], 2)
    tp = compile_job([d], marlin, policy="inactive")
    walk(tp, marlin)
    assert not any(isinstance(op, ToolChange) for op in tp.ops)
    pauses = [op for op in tp.ops if isinstance(op, OperatorPause)]
    assert [p.ink for p in pauses] == ["inactive"]
    for p in pauses:
        assert not any(bad in p.message for bad in (";", "*", '"', "//", "\n"))
    ink = "magnetic"
    for op in tp.ops:  # prints carry the ink the operator was last asked to load
        if isinstance(op, OperatorPause):
            ink = op.ink
        elif isinstance(op, Print):
            assert op.ink == ink and op.tool == 0
    assert decode(tp, marlin) == [d.levels]


@pytest.mark.slow
def test_merging_and_ordering_beat_the_naive_layout():
    rng = random.Random(3)
    for profile in PROFILES.values():
        for policy in ("inactive", "cancel", "auto"):
            d = design([rng.randint(-3, 3) for _ in range(50)], 3, voxel_mm=1.0, width_mm=4.8)
            opt = summary(compile_job([d], profile, policy=policy), profile)
            naive = summary(compile_job([d], profile, policy=policy, naive=True), profile)
            assert opt["lifts"] < naive["lifts"]
            assert opt["filaments"] < naive["filaments"]
            assert opt["ink_switches"] <= naive["ink_switches"]
            assert opt["ink_switches"] <= 2 * 3  # at most one per layer plus one per layer change


@settings(max_examples=25, deadline=None)
@given(
    st.integers(1, 4).flatmap(
        lambda n: st.tuples(st.just(n), st.lists(st.integers(-n, n), min_size=1, max_size=30))
    ),
    st.sampled_from(["inactive", "cancel", "auto"]),
)
def test_optimised_never_worse_than_naive(g, policy):
    n, levels = g
    d = design(levels, n, voxel_mm=1.0, width_mm=0.96)
    opt = compile_job([d], SIM, policy=policy)
    naive = compile_job([d], SIM, policy=policy, naive=True)
    walk(opt, SIM)
    walk(naive, SIM)
    so, sn = summary(opt, SIM), summary(naive, SIM)
    assert so["lifts"] <= sn["lifts"] and so["tool_changes"] <= sn["tool_changes"]
    assert decode(naive, SIM) == decode(opt, SIM) == [tuple(levels)]


def test_four_dog_legs_on_one_plate():
    legs = [design([2, 1, 0, -1, -2, 2], 2, voxel_mm=20 / 6, width_mm=4.8, name=f"leg{i}") for i in range(4)]
    tp = compile_job(legs, SIM, policy="auto")
    walk(tp, SIM)
    spacing = SIM.process.beam_spacing_mm
    x0, y0 = SIM.process.plate_origin_mm
    for i, b in enumerate(tp.beams):
        assert b.origin_mm == pytest.approx((x0, y0 + i * (4.8 + spacing)))
    for a, b in zip(tp.beams, tp.beams[1:]):
        assert b.origin_mm[1] - (a.origin_mm[1] + a.width_mm) == pytest.approx(spacing)
    # every deposit of beam i lies inside beam i's footprint
    for op in beam_prints(tp):
        b = tp.beams[op.prov.beam]
        for pt in (op.start, op.end):
            assert b.origin_mm[0] - 1e-9 <= pt[0] <= b.origin_mm[0] + b.length_mm + 1e-9
            assert b.origin_mm[1] < pt[1] < b.origin_mm[1] + b.width_mm
    # prime lines are off every footprint, for the active and for the idle nozzle
    primes = [op for op in tp.ops if isinstance(op, Print) and op.prov.beam is None]
    assert {op.tool for op in primes} == {0, 1}
    for op in primes:
        for tool in SIM.tools:
            d = [a - b for a, b in zip(SIM.tools[op.tool].offset_mm, tool.offset_mm)]
            for b in tp.beams:
                lo, hi = sorted((op.start[0] + d[0], op.end[0] + d[0]))
                y = op.start[1] + d[1]
                inside_y = b.origin_mm[1] - spacing / 2 < y < b.origin_mm[1] + b.width_mm + spacing / 2
                inside_x = lo < b.origin_mm[0] + b.length_mm and hi > b.origin_mm[0]
                assert not (inside_x and inside_y)
    assert decode(tp, SIM) == [leg.levels for leg in legs]
    # one plate: at most one ink switch per layer for the whole plate
    assert summary(tp, SIM)["tool_changes"] <= 2


def test_plate_of_beams_with_different_layers_and_heights():
    a = design([3, -3, 1], 3, voxel_mm=2.0, name="three")
    b = design([2, -1, 0, 1], 2, voxel_mm=1.5, name="two", layer_height_mm=0.32)
    c = design([1], 1, voxel_mm=4.0, name="one")
    tp = compile_job([a, b, c], SIM, policy="auto")
    walk(tp, SIM)
    assert decode(tp, SIM) == [a.levels, b.levels, c.levels]
    heights = {0: 0.3, 1: 0.32, 2: 0.3}
    last_layer = -1
    for op in beam_prints(tp):
        assert op.start[2] == pytest.approx((op.prov.layer + 1) * heights[op.prov.beam])
        assert op.prov.layer < tp.beams[op.prov.beam].layers
        assert op.prov.layer >= last_layer  # the plate is printed layer by layer
        last_layer = op.prov.layer


def test_direction_sign_minus_one_prints_against_magnetization():
    inks = dict(SIM.inks)
    inks["magnetic"] = dataclasses.replace(inks["magnetic"], direction_sign=-1)
    flipped = dataclasses.replace(SIM, inks=inks)
    d = design([2, -2], 2)
    tp = compile_job([d], flipped, policy="auto")
    dirs = {op.prov.voxels: op.direction for op in beam_prints(tp) if op.ink == "magnetic"}
    assert dirs == {(0,): -1, (1,): 1}  # +X magnetization printed toward -X
    assert decode(tp, flipped) == [(2, -2)]
    assert decode(tp, SIM) == [(-2, 2)]  # the same path read with the other calibration


def test_deterministic():
    d = design([3, -1, 0, 2, -3, 1, 1], 3, voxel_mm=2.0)
    a, b = compile_job([d], SIM), compile_job([d], SIM)
    assert a.ops == b.ops and a.beams == b.beams


@pytest.mark.parametrize("profile_name", list(PROFILES))
def test_independent_checks_find_no_errors(profile_name):
    """fab.checks (collisions with nozzle cone and idle nozzle, travel, coverage, audit) on compiled
    beams of every shipped profile, both layouts: no errors."""
    from fab.checks import run_checks

    profile = PROFILES[profile_name]
    rng = random.Random(11)
    legs = [
        design([rng.randint(-2, 2) for _ in range(6)], 2, voxel_mm=20 / 6, width_mm=1.5) for _ in range(2)
    ]
    for naive in (False, True):
        tp = compile_job(legs, profile, policy="auto", naive=naive)
        errors = [f for f in run_checks(tp, profile, legs) if f.severity == "error"]
        assert not errors, errors[0].message


@pytest.mark.parametrize("profile_name", list(PROFILES))
def test_auto_is_never_slower_than_the_fixed_policies(profile_name):
    """Timed by fab.timing (an independent estimator with acceleration and junctions): the auto
    stacks print no slower than the inactive or cancel stacks, within 1 % (auto's cost model counts
    runs, switches and travel back, not the exact travel between runs)."""
    from fab.timing import estimate

    profile = PROFILES[profile_name]
    rng = random.Random(5)
    for _ in range(3):
        n = rng.randint(2, 4)
        d = design([rng.randint(-n, n) for _ in range(20)], n, voxel_mm=2.0, width_mm=2.4)
        t = {
            p: estimate(compile_job([d], profile, policy=p), profile).total_s
            for p in ("inactive", "cancel", "auto")
        }
        assert t["auto"] <= min(t["inactive"], t["cancel"]) * 1.01, t


@pytest.mark.parametrize("n", [6, 7, 8])
def test_many_layers_up_to_max_layers(n):
    rng = random.Random(n)
    d = design([rng.randint(-n, n) for _ in range(15)], n, voxel_mm=2.0)
    for policy in ("inactive", "cancel", "auto"):
        tp = compile_job([d], SIM, policy=policy)
        walk(tp, SIM)
        assert decode(tp, SIM) == [d.levels]


# --- bad input -------------------------------------------------------------------------------------


def test_layers_beyond_profile_max():
    d = design([1, 0], SIM.process.max_layers + 1)
    with pytest.raises(BadInput, match=r"beam.layers = 9 is beyond the profile's process.max_layers = 8"):
        compile_job([d], SIM)


def test_levels_beyond_layer_count():
    d = design([1, 0], 2)
    object.__setattr__(d, "levels", (3, 0))  # bypass the design file's own validation
    with pytest.raises(BadInput, match=r"levels\[0\] = 3 is beyond the beam's 2 layers"):
        compile_job([d], SIM)


def test_layer_height_tolerance():
    ok = design([1], 1, layer_height_mm=0.3 * (1 + LAYER_HEIGHT_TOLERANCE * 0.9))
    compile_job([ok], SIM)
    bad = design([1], 1, layer_height_mm=0.4)
    with pytest.raises(BadInput, match=r"layer_height_mm = 0.4 differs from the profile's"):
        compile_job([bad], SIM)


def test_beam_too_long_for_the_second_tool():
    # x travel 0..200, root at 20, T1 offset +30: a 160 mm beam fits T0 (180) but not T1 (210)
    d = design([1] * 16, 1, voxel_mm=10.0)
    with pytest.raises(BadInput, match=r"beam 0 \(b\) does not fit the machine travel for tool 1 \(T1\)"):
        compile_job([d], SIM)
    fits = design([1] * 14, 1, voxel_mm=10.0)
    compile_job([fits], SIM)


def test_too_many_beams_for_the_plate_y_travel():
    # Y 20..200 holds 7 beams 20 mm wide (the last ends at 20 + 6 x 25 + 20 = 190): beam 7 wraps to a
    # second column at X = 20 + 5 + 5 (tests/test_plate_layout.py has the layout rules)
    beams = [design([1], 1, voxel_mm=5.0, width_mm=20.0, name=f"w{i}") for i in range(8)]
    assert compile_job(beams, SIM).beams[7].origin_mm == (30.0, 20.0)
    # 80 mm long: the second column (X 105..185) leaves T1's plate X (<= 170): one line, 7 fit
    long = [design([1], 1, voxel_mm=80.0, width_mm=20.0, name=f"w{i}") for i in range(8)]
    with pytest.raises(
        BadInput, match=r"plate of 8 beams does not fit the machine travel .*: the first 7 fit"
    ):
        compile_job(long, SIM)


def test_bad_policy_and_no_design():
    with pytest.raises(BadInput, match="policy: must be one of"):
        compile_job([design([1], 1)], SIM, policy="fastest")
    with pytest.raises(BadInput, match="no design"):
        compile_job([], SIM)


def test_no_inactive_tool_and_odd_parity():
    tools = (SIM.tools[0], dataclasses.replace(SIM.tools[1], ink="magnetic"))
    mag_only = dataclasses.replace(SIM, tools=tools)
    with pytest.raises(BadInput, match=r"needs an inactive layer"):
        compile_job([design([1, 0], 2)], mag_only, policy="auto")
    tp = compile_job([design([2, 0], 2)], mag_only, policy="auto")
    assert decode(tp, mag_only) == [(2, 0)]
