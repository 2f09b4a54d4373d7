"""Decode: hand-built deposits, the compile round trip (hypothesis), and seeded faults."""

from __future__ import annotations

import dataclasses

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from design.designfile import Beam, Design, Field
from fab.compiler import compile_job
from fab.decode import DecodeError, decode, decode_filaments
from fab.profiles import load_profile
from fab.toolpath import BeamPlacement, Print

SIM = load_profile("simulated")
MARLIN = load_profile("marlin-pneumatic")


def placement(levels, layers, voxel_mm=2.0, width_mm=0.48, origin=(10.0, 10.0), h=0.3):
    return BeamPlacement(
        index=0,
        name="hand",
        origin_mm=origin,
        length_mm=len(levels) * voxel_mm,
        width_mm=width_mm,
        layers=layers,
        layer_height_mm=h,
        voxel_length_mm=voxel_mm,
        levels=tuple(levels),
    )


def test_hand_built_single_row():
    # 2 voxels of 2 mm, 2 layers, one row (W = pitch): layer 0 one R filament over both voxels,
    # layer 1 L over voxel 0 and inactive over voxel 1 -> levels (0, 1)
    b = placement([0, 1], 2)
    y = 10.24
    fil = [
        ((10.0, y, 0.3), (14.0, y, 0.3), 0),
        ((12.0, y, 0.6), (10.0, y, 0.6), 0),
        ((12.0, y, 0.6), (14.0, y, 0.6), 1),  # T1 carries inactive ink in the simulated profile
        ((0.0, y, 0.3), (5.0, y, 0.3), 0),  # a prime line before the root: ignored
    ]
    assert decode_filaments(fil, [b], SIM) == [(0, 1)]
    # with the other ink calibration the same path reads negated
    inks = dict(SIM.inks)
    inks["magnetic"] = dataclasses.replace(inks["magnetic"], direction_sign=-1)
    assert decode_filaments(fil, [b], dataclasses.replace(SIM, inks=inks)) == [(0, -1)]


def test_disagreeing_rows_name_the_voxel():
    b = placement([2], 1, width_mm=0.96)  # two rows
    fil = [((10.0, 10.24, 0.3), (12.0, 10.24, 0.3), 0), ((12.0, 10.72, 0.3), (10.0, 10.72, 0.3), 0)]
    with pytest.raises(DecodeError, match="beam 0 layer 0 voxel 0: filament rows disagree") as ei:
        decode_filaments(fil, [b], SIM)
    assert (ei.value.beam, ei.value.layer, ei.value.voxel) == (0, 0, 0)


def test_overlapping_deposits_that_disagree():
    b = placement([1], 1)
    fil = [((10.0, 10.24, 0.3), (12.0, 10.24, 0.3), 0), ((10.0, 10.24, 0.3), (12.0, 10.24, 0.3), 1)]
    with pytest.raises(DecodeError, match="voxel 0: deposits disagree"):
        decode_filaments(fil, [b], SIM)


def test_missing_row_and_missing_layer():
    b = placement([1, 1], 2)
    one_layer = [((10.0, 10.24, 0.3), (14.0, 10.24, 0.3), 0)]
    with pytest.raises(DecodeError, match="beam 0 layer 1 voxel 0: missing deposit") as ei:
        decode_filaments(one_layer, [b], SIM)
    assert ei.value.layer == 1
    short = [((10.0, 10.24, 0.3), (12.5, 10.24, 0.3), 0), ((10.0, 10.24, 0.6), (14.0, 10.24, 0.6), 0)]
    # 0.5 mm of voxel 1 (2 mm) is under COVER_FRACTION: missing
    with pytest.raises(DecodeError, match="layer 0 voxel 1: missing"):
        decode_filaments(short, [b], SIM)


def test_stray_height_is_an_error():
    b = placement([1], 1)
    fil = [((10.0, 10.24, 0.3), (12.0, 10.24, 0.3), 0), ((10.0, 10.24, 0.45), (12.0, 10.24, 0.45), 0)]
    with pytest.raises(DecodeError, match=r"z=0.450 mm .* is on no layer"):
        decode_filaments(fil, [b], SIM)


def test_ink_named_by_profile_key_or_kind():
    b = placement([1, 0], 1)
    y = 10.24
    fil = [((10.0, y, 0.3), (12.0, y, 0.3), 0, "magnetic"), ((12.0, y, 0.3), (14.0, y, 0.3), 0, "inactive")]
    assert decode_filaments(fil, [b], MARLIN) == [(1, 0)]
    with pytest.raises(DecodeError, match="ink 'glitter'"):
        decode_filaments([((10.0, y, 0.3), (12.0, y, 0.3), 0, "glitter")], [b], MARLIN)


def test_bad_filament_tuples():
    b = placement([1], 1)
    with pytest.raises(DecodeError, match=r"filaments\[0\]: expected"):
        decode_filaments([((10.0, 10.24, 0.3), (12.0, 10.24, 0.3))], [b], SIM)
    with pytest.raises(DecodeError, match="tool 5"):
        decode_filaments([((10.0, 10.24, 0.3), (12.0, 10.24, 0.3), 5)], [b], SIM)


def design(levels, n, voxel_mm, width_mm):
    beam = Beam(length_mm=len(levels) * voxel_mm, voxel_length_mm=voxel_mm, layers=n, width_mm=width_mm)
    return Design(beam=beam, levels=tuple(levels), field=Field(40.0))


@st.composite
def genotypes(draw):
    n = draw(st.integers(1, 5))
    m = draw(st.integers(1, 50))
    levels = draw(st.lists(st.integers(-n, n), min_size=m, max_size=m))
    voxel = draw(st.sampled_from([1.0, 2.0]))
    width = draw(st.sampled_from([0.96, 1.5]))
    return n, levels, voxel, width


@pytest.mark.slow
@settings(max_examples=30, deadline=None)
@given(genotypes(), st.sampled_from(["inactive", "cancel", "auto"]), st.booleans())
def test_round_trip_decode_compile(g, policy, naive):
    n, levels, voxel, width = g
    d = design(levels, n, voxel, width)
    tp = compile_job([d], SIM, policy=policy, naive=naive)
    assert decode(tp, SIM) == [tuple(levels)]
    # the same from raw deposits, each filament cut into two pieces (decode does not rely on ops)
    pieces = []
    for op in tp.prints():
        mid = tuple((a + b) / 2 for a, b in zip(op.start, op.end))
        pieces += [(op.start, mid, op.tool), (mid, op.end, op.tool)]
    assert decode_filaments(pieces, tp.beams, SIM) == [tuple(levels)]


@settings(max_examples=10, deadline=None)
@given(
    st.lists(
        st.integers(1, 4).flatmap(
            lambda n: st.tuples(st.just(n), st.lists(st.integers(-n, n), min_size=1, max_size=12))
        ),
        min_size=1,
        max_size=4,
    ),
    st.sampled_from(["inactive", "cancel", "auto"]),
)
def test_round_trip_plate(beams, policy):
    ds = [design(levels, n, 1.5, 0.96) for n, levels in beams]
    tp = compile_job(ds, MARLIN, policy=policy)
    assert decode(tp, MARLIN) == [tuple(levels) for _, levels in beams]


@pytest.mark.slow
@pytest.mark.parametrize("policy", ["inactive", "cancel", "auto"])
def test_round_trip_full_width_50_voxels(policy):
    levels = [(i * 5 + 2) % 7 - 3 for i in range(50)]
    d = design(levels, 3, 1.0, 4.8)
    for profile in (SIM, MARLIN, load_profile("aerotech-a3200-dual")):
        assert decode(compile_job([d], profile, policy=policy), profile) == [tuple(levels)]


def test_manual_swap_needs_the_ink_per_deposit():
    d = design([1, 0, -1], 2, 2.0, 0.96)
    tp = compile_job([d], MARLIN, policy="inactive")
    with_ink = [(op.start, op.end, op.tool, op.ink) for op in tp.prints()]
    assert decode_filaments(with_ink, tp.beams, MARLIN) == [(1, 0, -1)]
    # without the ink, every deposit of the one nozzle reads as its loaded magnetic ink: rows clash
    without = [(op.start, op.end, op.tool) for op in tp.prints()]
    with pytest.raises(DecodeError):
        decode_filaments(without, tp.beams, MARLIN)


def test_seeded_faults_in_a_compiled_path():
    d = design([2, -1, 0], 2, 2.0, 0.96)
    tp = compile_job([d], SIM, policy="auto")
    ops = list(tp.ops)
    mag = [
        i for i, op in enumerate(ops) if isinstance(op, Print) and op.ink == "magnetic" and op.prov.beam == 0
    ]
    # one row reversed: that voxel layer disagrees
    i = mag[0]
    op = ops[i]
    rev = dataclasses.replace(op, start=op.end, end=op.start, direction=-op.direction)
    bad = dataclasses.replace(tp, ops=tuple(ops[:i] + [rev] + ops[i + 1 :]))
    with pytest.raises(DecodeError, match=f"layer {op.prov.layer} voxel {op.prov.voxels[0]}"):
        decode(bad, SIM)
    # every row of voxel 0's layers reversed: level +2 reads -2, no error
    flipped = [
        dataclasses.replace(o, start=o.end, end=o.start, direction=-o.direction)
        if isinstance(o, Print) and o.prov.beam == 0 and o.prov.voxels == (0,)
        else o
        for o in ops
    ]
    assert decode(dataclasses.replace(tp, ops=tuple(flipped)), SIM) == [(-2, -1, 0)]
    # a row removed: missing
    dropped = tuple(o for j, o in enumerate(ops) if j != mag[-1])
    with pytest.raises(DecodeError, match="missing deposit"):
        decode(dataclasses.replace(tp, ops=dropped), SIM)
