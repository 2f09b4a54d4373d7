"""Plates that wrap into columns (fab.compiler.place_beams): the paper's plate of 20 on `simulated`
compiled, checked, printed on the simulated printer and decoded; placement properties (shipped
profiles and random variants: tool offsets in X and Y, lead-in/out, spacing, origin); hand-computed
wraps and refusals; prime lines clear of every column; the CLI; the plot; Z order on a wrapped plate
of mixed layer heights (the idle nozzle passes over the neighbouring column)."""

from __future__ import annotations

import dataclasses
import json
import random
import re

import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from design.designfile import Beam, Design, Field, save_design
from fab.checks import run_checks
from fab.cli import main
from fab.compiler import _check_travel, compile_job, place_beams
from fab.decode import decode_filaments
from fab.errors import BadInput
from fab.printers.simulated import SimulatedPrinter
from fab.profiles import load_profile
from fab.toolpath import BeamPlacement, Print

SIM = load_profile("simulated")
AERO = load_profile("aerotech-a3200-dual")
MARLIN = load_profile("marlin-pneumatic")
PROFILES = (SIM, AERO, MARLIN)
PLATE_MSG = re.compile(
    r"plate of (\d+) beams does not fit the machine travel of profile \S+: the first (\d+) fit \("
)


def paper_beam(seed: int, name: str, voxel_mm: float = 1.0) -> Design:
    """The paper's 50 x 4.8 mm beam: 50 voxels of 1 mm (or 50/voxel_mm voxels), 3 layers, random levels."""
    rng = random.Random(seed)
    levels = tuple(rng.randint(-3, 3) for _ in range(round(50 / voxel_mm)))
    return Design(
        beam=Beam(length_mm=50.0, voxel_length_mm=voxel_mm, layers=3),
        levels=levels,
        field=Field(40.0),
        name=name,
    )


def block(length_mm, width_mm, name="b", voxel_mm=None, layers=1, layer_height_mm=0.3, seed=0) -> Design:
    """A beam of any size (one voxel unless ``voxel_mm``) with seeded random levels."""
    voxel_mm = voxel_mm or length_mm
    n = round(length_mm / voxel_mm)
    rng = random.Random(seed)
    beam = Beam(length_mm, voxel_mm, layers, width_mm=width_mm, layer_height_mm=layer_height_mm)
    return Design(
        beam=beam, levels=tuple(rng.randint(-layers, layers) for _ in range(n)), field=Field(40.0), name=name
    )


def errors(findings):
    return [f"{f.kind}: {f.message}" for f in findings if f.severity == "error"]


def lead(profile) -> float:
    return max(profile.process.lead_in_mm, profile.process.lead_out_mm)


def window(profile) -> tuple[float, float, float, float]:
    """Plate X/Y every tool reaches, by hand from the axes and offsets."""
    m, offs = profile.motion, [t.offset_mm for t in profile.tools]
    return (
        max(m.x.min_mm - o[0] for o in offs),
        min(m.x.max_mm - o[0] for o in offs),
        max(m.y.min_mm - o[1] for o in offs),
        min(m.y.max_mm - o[1] for o in offs),
    )


def assert_primes_clear(tp, profile):
    """Every prime line (a print of no beam): each nozzle's disc, active or idle (shifted by the offsets),
    clear of every footprint, and the active machine position inside the travel."""
    primes = [op for op in tp.ops if isinstance(op, Print) and op.prov.beam is None]
    assert primes
    feet = [shapely.box(x, y, x + b.length_mm, y + b.width_mm) for b in tp.beams for x, y in [b.origin_mm]]
    mo = profile.motion
    for op in primes:
        act = profile.tools[op.tool].offset_mm
        for pt in (op.start, op.end):
            assert (
                mo.x.min_mm <= pt[0] + act[0] <= mo.x.max_mm and mo.y.min_mm <= pt[1] + act[1] <= mo.y.max_mm
            )
        for tool in profile.tools:
            dx, dy = act[0] - tool.offset_mm[0], act[1] - tool.offset_mm[1]
            seg = shapely.LineString([(op.start[0] + dx, op.start[1] + dy), (op.end[0] + dx, op.end[1] + dy)])
            r = tool.nozzle.outer_diameter_mm / 2 + profile.process.filament_width_mm / 2
            for i, foot in enumerate(feet):
                assert shapely.distance(seg, foot) > r, f"prime of T{op.tool}: {tool.name} over beam {i}"


# --------------------------------------------------------------------------- hand-computed layouts


@pytest.mark.slow
def test_three_beams_two_fit_in_y_the_third_starts_a_column():
    # simulated: Y travel 0..200 (no Y offsets), origin (20, 20), spacing 5, no lead-in/out.
    # beam 0 y 20..100, beam 1 y 105..185; beam 2 would span 190..270 > 200: it wraps to
    # X = 20 + longest (40) + 2 x 0 + 5 = 65, Y = 20.
    ds = [block(30.0, 80.0, "a", 10.0), block(40.0, 80.0, "b", 10.0), block(10.0, 80.0, "c", 10.0)]
    beams = place_beams(ds, SIM)
    assert [b.origin_mm for b in beams] == [(20.0, 20.0), (20.0, 105.0), (65.0, 20.0)]
    assert [b.index for b in beams] == [0, 1, 2] and [b.name for b in beams] == ["a", "b", "c"]
    tp = compile_job(ds, SIM)
    assert errors(run_checks(tp, SIM, ds)) == []
    assert_primes_clear(tp, SIM)
    fil = [(op.start, op.end, op.tool, op.ink) for op in tp.ops if isinstance(op, Print)]
    assert decode_filaments(fil, beams, SIM) == [d.levels for d in ds]


@pytest.mark.slow
def test_prime_line_goes_after_the_tips_when_below_above_and_before_are_taken():
    # origin y = 2: no room below; two 95 mm beams fill Y to 197: no room above; before the roots
    # (X 10..15) T1 would put the idle T0 (+30 mm) at X 40..45, against column 2 (X 45..65).
    # T0 primes before the roots, T1 after the tips of column 2: X 65 + 5 = 70..75.
    prof = dataclasses.replace(SIM, process=dataclasses.replace(SIM.process, plate_origin_mm=(20.0, 2.0)))
    ds = [block(20.0, 95.0, f"t{i}", 10.0, layers=2, seed=i) for i in range(3)]
    tp = compile_job(ds, prof)
    assert [b.origin_mm for b in tp.beams] == [(20.0, 2.0), (20.0, 102.0), (45.0, 2.0)]
    primes = {
        op.tool: (op.start[0], op.end[0]) for op in tp.ops if isinstance(op, Print) and op.prov.beam is None
    }
    assert primes == {0: (10.0, 15.0), 1: (70.0, 75.0)}
    assert_primes_clear(tp, prof)
    assert errors(run_checks(tp, prof, ds)) == []


def test_prime_line_keeps_a_nozzle_clear_even_with_a_tight_beam_spacing():
    # beam_spacing_mm 0.5: a prime line 0.5 mm below the plate (filament 0.24 mm either side) would be
    # touched by the 0.72 mm nozzle printing the bottom row (centre 0.02 mm inside the beam); with
    # 0.28 mm design layers under a prime at the profile's 0.3 mm, it would plow. The prime keeps
    # half a filament + the nozzle radius + 0.05 = 0.65 mm, plus half a filament: y = 20 - 0.89, and
    # is printed at the plate's lowest layer Z (0.28 mm).
    prof = dataclasses.replace(SIM, process=dataclasses.replace(SIM.process, beam_spacing_mm=0.5))
    ds = [block(2.0, 1.0, f"s{i}", layer_height_mm=0.28, seed=i) for i in range(2)]
    tp = compile_job(ds, prof)
    primes = [op for op in tp.ops if isinstance(op, Print) and op.prov.beam is None]
    assert primes[0].start == (20.0, pytest.approx(20.0 - 0.89), pytest.approx(0.28))
    assert_primes_clear(tp, prof)
    assert errors(run_checks(tp, prof, ds)) == []


def test_no_room_for_a_prime_line_is_one_line_bad_input():
    # one nozzle (T0, syringe swapped by hand: the inactive ink of level 0 is primed after the swap),
    # two 95 mm beams from (9, 2), X travel 0..36: below (y -3) and above (y 202) are outside Y,
    # before the roots (X -1..4) and after the tips (X 34..39) outside X
    m = SIM.motion
    tight = dataclasses.replace(
        SIM,
        tools=SIM.tools[:1],
        motion=dataclasses.replace(m, x=dataclasses.replace(m.x, max_mm=36.0)),
        process=dataclasses.replace(SIM.process, plate_origin_mm=(9.0, 2.0)),
    )
    ds = [dataclasses.replace(block(20.0, 95.0, f"t{i}", 10.0), levels=(0, 0)) for i in range(2)]
    with pytest.raises(BadInput, match=r"no room for prime line 1 .*process.prime_length_mm: 0") as exc:
        compile_job(ds, tight)
    assert "\n" not in str(exc.value)
    compile_job(
        ds, dataclasses.replace(tight, process=dataclasses.replace(tight.process, prime_length_mm=0.0))
    )


def test_a_y_offset_tool_wraps_the_column_earlier_and_checks_clean():
    # T1 mounted 10 mm to -Y (machine = plate + (30, 10, 0)): plate Y <= 190 for both nozzles, so a
    # column holds 4.8 mm beams while 20 + 9.8 i + 4.8 <= 190: i <= 16, 17 of them; beam 17 wraps.
    tools = (SIM.tools[0], dataclasses.replace(SIM.tools[1], offset_mm=(30.0, 10.0, 0.0)))
    prof = dataclasses.replace(SIM, tools=tools)
    ds = [block(10.0, 4.8, f"y{i}", 5.0, layers=2, seed=i) for i in range(18)]
    tp = compile_job(ds, prof)
    assert tp.beams[16].origin_mm == (20.0, pytest.approx(20.0 + 16 * 9.8))
    assert tp.beams[17].origin_mm == (35.0, 20.0)
    assert errors(run_checks(tp, prof, ds)) == []
    assert_primes_clear(tp, prof)


def test_a_beam_wider_than_the_y_travel_names_itself():
    # wrapping cannot help a beam wider than the travel: it gets a column of its own and the per-beam
    # travel message, not a plate message
    with pytest.raises(
        BadInput, match=r"beam 1 \(wide\) does not fit the machine travel for tool 0 \(T0\): y"
    ):
        compile_job([block(10.0, 4.8, "a"), block(10.0, 250.0, "wide")], SIM)


@pytest.mark.slow
def test_plot_draws_a_wrapped_plate_as_it_lies(tmp_path):
    # levels strip: one row per place in a column (beam 2 opens column 2: row 0, beside beam 0)
    from fab.plot_toolpath import render_png, strip_rows

    ds = [block(30.0, 80.0, "a", 10.0), block(40.0, 80.0, "b", 10.0), block(10.0, 80.0, "c", 10.0)]
    tp = compile_job(ds, SIM)
    assert strip_rows(tp.beams) == [0, 1, 0]
    assert strip_rows(place_beams([paper_beam(i, f"p{i}") for i in range(20)], SIM)) == [*range(18), 0, 1]
    png = tmp_path / "plate.png"
    png.write_bytes(render_png(tp, SIM))
    import matplotlib.image

    img = matplotlib.image.imread(png)
    assert img.shape[0] > 300 and img.shape[1] > 600


def test_wrap_pitch_counts_the_lead_out_at_both_ends():
    # marlin: Y 0..220, origin (30, 30), lead-out 0.5: beams of 90 mm at y 30..120 and 125..215;
    # the third (220..310) wraps to X = 30 + 40 + 2 x 0.5 + 5 = 76.
    ds = [block(30.0, 90.0, "a"), block(40.0, 90.0, "b"), block(10.0, 90.0, "c")]
    assert [b.origin_mm for b in place_beams(ds, MARLIN)] == [(30.0, 30.0), (30.0, 125.0), (76.0, 30.0)]


def test_paper_plate_of_19_on_simulated_is_18_plus_one():
    # 4.8 mm beams every 9.8 mm from y = 20: beam 17 ends at 20 + 17 x 9.8 + 4.8 = 191.4 <= 200,
    # beam 18 would end at 201.2: it opens column 2 at X = 20 + 50 + 5 = 75.
    beams = place_beams([paper_beam(i, f"p{i}") for i in range(19)], SIM)
    for i, b in enumerate(beams[:18]):
        assert b.origin_mm == (20.0, pytest.approx(20.0 + i * 9.8))
    assert beams[18].origin_mm == (75.0, 20.0)


def test_one_column_is_the_old_layout():
    # what fits one column is placed exactly as before wrapping existed: y += width + spacing from the origin
    ds = [block(20.0, w, f"w{i}") for i, w in enumerate((1.0, 7.5, 3.25, 10.0))]
    y, want = 20.0, []
    for d in ds:
        want.append((20.0, y))
        y += d.beam.width_mm + 5.0
    assert [b.origin_mm for b in place_beams(ds, SIM)] == want


def test_columns_run_out_of_x_one_line_refusal():
    # 80 mm wide: two per column; columns at X 20, 75, 130; the third ends at 180 but T1 (+30 mm)
    # limits plate X to 200 - 30 = 170. Four beams fit.
    ds = [block(50.0, 80.0, f"w{i}") for i in range(5)]
    with pytest.raises(BadInput) as exc:
        place_beams(ds, SIM)
    msg = str(exc.value)
    assert "\n" not in msg
    assert msg.startswith(
        "plate of 5 beams does not fit the machine travel of profile simulated: the first 4 fit (2 columns of up to 2"
    )
    assert "need 3 columns over plate X 20.000..180.000 mm" in msg
    assert "allows plate X 0.000..170.000 mm" in msg
    place_beams(ds[:4], SIM)  # the four that fit do
    # a short beam opening the third column still fits (X 130..160 <= 170); the long one after it not
    ds = [*ds[:4], block(30.0, 80.0, "short"), block(50.0, 80.0, "long")]
    assert place_beams(ds[:5], SIM)[4].origin_mm == (130.0, 20.0)
    with pytest.raises(BadInput, match=r"the first 5 fit \(2 columns of up to 2 along Y and 1 in column 3\)"):
        place_beams(ds, SIM)


def test_a_beam_too_long_alone_still_names_itself():
    # no wrapping can help a single beam longer than the travel: the per-beam message of _check_travel
    with pytest.raises(BadInput, match=r"beam 0 \(b\) does not fit the machine travel for tool 1 \(T1\)"):
        compile_job([block(160.0, 4.8, "b", 10.0)], SIM)


# --------------------------------------------------------------------------- property


@st.composite
def plates(draw):
    n = draw(st.integers(1, 30))
    ws = draw(st.lists(st.floats(1.0, 10.0), min_size=n, max_size=n))
    ls = draw(st.lists(st.floats(5.0, 80.0), min_size=n, max_size=n))
    return [block(length, w, f"r{i}") for i, (w, length) in enumerate(zip(ws, ls))]


@st.composite
def variants(draw):
    """The simulated profile with another T1 offset (X and Y), lead-in/out, spacing and plate origin."""
    off = (draw(st.floats(-40.0, 60.0)), draw(st.floats(-20.0, 20.0)), 0.0)
    pr = dataclasses.replace(
        SIM.process,
        lead_in_mm=draw(st.sampled_from([0.0, 0.5, 2.0])),
        lead_out_mm=draw(st.sampled_from([0.0, 0.7, 1.5])),
        beam_spacing_mm=draw(st.floats(0.5, 10.0)),
        plate_origin_mm=(draw(st.floats(0.0, 60.0)), draw(st.floats(0.0, 60.0))),
    )
    return dataclasses.replace(
        SIM, process=pr, tools=(SIM.tools[0], dataclasses.replace(SIM.tools[1], offset_mm=off))
    )


def in_travel(b: BeamPlacement, profile) -> bool:
    """The footprint with its lead-in/out, for every tool (machine = plate + offset), inside the travel."""
    mo, ld = profile.motion, lead(profile)
    x, y = b.origin_mm
    for t in profile.tools:
        ox, oy, _ = t.offset_mm
        if not (mo.x.min_mm - 1e-6 <= x - ld + ox and x + b.length_mm + ld + ox <= mo.x.max_mm + 1e-6):
            return False
        if not (mo.y.min_mm - 1e-6 <= y + oy and y + b.width_mm + oy <= mo.y.max_mm + 1e-6):
            return False
    return True


def layout_or_refusal(ds, profile):
    """The placement stage of compile_job (place_beams, then its per-beam travel check): the beams, or
    after asserting the refusal is one line that is right about what fits, None."""
    try:
        beams = place_beams(ds, profile)
        _check_travel(beams, profile)
        return beams
    except BadInput as exc:
        msg = str(exc)
    assert "\n" not in msg
    m = PLATE_MSG.match(msg)
    if m:  # the columns ran out of X: exactly the first k (column-major) fit
        n, k = int(m.group(1)), int(m.group(2))
        assert n == len(ds) and 0 < k < n
        assert all(in_travel(b, profile) for b in place_beams(ds[:k], profile))
        with pytest.raises(BadInput, match="does not fit"):
            place_beams(ds[: k + 1], profile)
        return None
    one = re.match(r"beam (\d+) \(r\d+\) does not fit the machine travel for tool \d", msg)
    assert one, msg
    i = int(one.group(1))  # that beam, where the layout of the first i + 1 puts it, is really outside
    assert not in_travel(place_beams(ds[: i + 1], profile)[i], profile)
    return None


def assert_layout_rules(ds, beams, profile):
    """Spacing, travel and column-major order of a placement, each from the rule, by hand."""
    p = profile.process
    assert [b.index for b in beams] == list(range(len(ds)))
    assert [(b.length_mm, b.width_mm) for b in beams] == [(d.beam.length_mm, d.beam.width_mm) for d in ds]
    # every pair of footprints at least beam_spacing_mm apart (Euclidean, shapely)
    boxes = [shapely.box(x, y, x + b.length_mm, y + b.width_mm) for b in beams for x, y in [b.origin_mm]]
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            assert shapely.distance(boxes[i], boxes[j]) >= p.beam_spacing_mm - 1e-6, (i, j)
    assert all(in_travel(b, profile) for b in beams)
    # column-major: down a column Y grows by width + spacing; a new column starts at the origin's Y,
    # only when the next beam would have left the Y travel, one pitch further along X
    x0, y0 = p.plate_origin_mm
    y_top = window(profile)[3]
    ld = lead(profile)
    col_start = 0
    assert beams[0].origin_mm == (x0, y0)
    for i in range(1, len(beams)):
        a, b = beams[i - 1], beams[i]
        next_y = a.origin_mm[1] + a.width_mm + p.beam_spacing_mm
        if b.origin_mm[0] == a.origin_mm[0]:
            assert b.origin_mm[1] == pytest.approx(next_y)
        else:
            assert next_y + b.width_mm > y_top + 1e-6  # it did not fit under the column
            longest = max(c.length_mm for c in beams[col_start:i])
            assert b.origin_mm == (pytest.approx(a.origin_mm[0] + longest + 2 * ld + p.beam_spacing_mm), y0)
            col_start = i


@pytest.mark.slow
@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ds=plates(), profile=st.sampled_from(PROFILES))
def test_random_plates_fit_spaced_column_major_or_refuse_in_one_line(ds, profile):
    beams = layout_or_refusal(ds, profile)
    if beams is not None:
        assert_layout_rules(ds, beams, profile)


@pytest.mark.slow
@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ds=plates(), profile=variants())
def test_random_plates_on_profile_variants_y_offsets_and_leads(ds, profile):
    beams = layout_or_refusal(ds, profile)
    if beams is not None:
        assert_layout_rules(ds, beams, profile)


@st.composite
def small_plates(draw):
    """2-12 short beams (1-4 voxels of 2 or 5 mm, 1-3 layers of 0.28/0.3/0.32 mm, 1-4.8 mm wide)."""
    out = []
    for i in range(draw(st.integers(2, 12))):
        vox = draw(st.sampled_from([2.0, 5.0]))
        out.append(
            block(
                vox * draw(st.integers(1, 4)),
                draw(st.sampled_from([1.0, 2.4, 4.8])),
                f"r{i}",
                vox,
                layers=draw(st.integers(1, 3)),
                layer_height_mm=draw(st.sampled_from([0.28, 0.3, 0.32])),
                seed=draw(st.integers(0, 99)),
            )
        )
    return out


@pytest.mark.slow
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ds=small_plates(), profile=variants(), y_max=st.sampled_from([40.0, 60.0, 200.0]))
def test_random_wrapped_plates_compile_clean_or_refuse(ds, profile, y_max):
    # short Y travel wraps the plate; random T1 X/Y offsets put the idle nozzle over other columns;
    # mixed layer heights: every compiled plate passes every check, or the compile is one BadInput line
    mo = profile.motion
    profile = dataclasses.replace(
        profile, motion=dataclasses.replace(mo, y=dataclasses.replace(mo.y, max_mm=y_max))
    )
    try:
        tp = compile_job(ds, profile)
    except BadInput as exc:
        msg = str(exc)
        assert "\n" not in msg and ("does not fit" in msg or "no room for prime line" in msg), msg
        return
    assert errors(run_checks(tp, profile, ds)) == []
    assert_primes_clear(tp, profile)


# --------------------------------------------------------------------------- Z order, idle nozzle


def test_wrapped_plate_of_mixed_layer_heights_prints_upward_and_checks_clean():
    # Y travel cut to 60 mm: four 4.8 mm beams per column, beam 4 opens column 2 in beam 0's Y band.
    # T1 sits 30 mm from T0 in X, so while one nozzle works on a column the idle one passes over the
    # other; beam 0 (0.33 mm layers) and beam 4 (0.27 mm) are 8 layers high: by layer index, beam 0's
    # layer 4 (1.65 mm) would stand above the idle nozzle printing beam 4's layer 5 (1.62 mm).
    short = dataclasses.replace(
        SIM, motion=dataclasses.replace(SIM.motion, y=dataclasses.replace(SIM.motion.y, max_mm=60.0))
    )
    hs = {0: 0.33, 4: 0.27}
    ds = [block(30.0, 4.8, f"m{i}", 10.0, layers=8, layer_height_mm=hs.get(i, 0.3), seed=i) for i in range(5)]
    tp = compile_job(ds, short)
    assert [b.origin_mm for b in tp.beams][3:] == [(20.0, pytest.approx(49.4)), (55.0, 20.0)]
    top = 0.0
    for op in tp.ops:
        if isinstance(op, Print) and op.prov.beam is not None:  # prime lines lie off the plate
            z = max(op.start[2], op.end[2])
            assert z >= top - 1e-9, "printed below material already on the plate"
            top = max(top, z)
    assert errors(run_checks(tp, short, ds)) == []
    assert_primes_clear(tp, short)


# --------------------------------------------------------------------------- the paper plate of 20


@pytest.mark.slow
@pytest.mark.parametrize("profile", [AERO, MARLIN], ids=lambda p: p.name)
def test_paper_plate_of_20_checks_clean_on_other_profiles(profile):
    ds = [paper_beam(i, f"p{i}") for i in range(20)]
    tp = compile_job(ds, profile)
    columns = sorted({b.origin_mm[0] for b in tp.beams})
    # aerotech: Y 0..300 holds all 20 in one column; marlin: Y 0..220 from 30 holds 19, then 30 + 50 + 1 + 5
    assert columns == {AERO.name: [20.0], MARLIN.name: [30.0, 86.0]}[profile.name]
    assert errors(run_checks(tp, profile, ds)) == []
    assert_primes_clear(tp, profile)


def _write_plate(tmp_path, n, voxel_mm=1.0):
    paths = []
    for i in range(n):
        path = tmp_path / f"p{i:02d}.yaml"
        save_design(paper_beam(i, f"p{i:02d}", voxel_mm), path)
        paths.append(path)
    return paths


@pytest.mark.slow
def test_cli_compiles_prints_and_decodes_the_paper_plate_of_20(tmp_path, capsys):
    """The paper's beam with its 5 mm voxels (the 1 mm-voxel plate of 20 is checked through the API
    above and timed in tools/bench_compile.py; its 117k-line print would dominate the suite)."""
    paths = _write_plate(tmp_path, 20, voxel_mm=5.0)
    out = tmp_path / "plate.gcode"
    code = main(["compile", *map(str, paths), "--profile", "simulated", "-o", str(out), "--json"])
    stdout, err = capsys.readouterr()
    assert code == 0, err
    rep = json.loads(stdout)
    assert rep["checks"]["error"] == 0  # the CLI ran fab.checks on the compiled plate
    origins = [tuple(b["origin_mm"]) for b in rep["beams"]]
    assert origins[:18] == [(20.0, pytest.approx(20.0 + i * 9.8)) for i in range(18)]
    assert origins[18:] == [(75.0, 20.0), (75.0, pytest.approx(29.8))]
    # the program text, run on the simulated printer, deposits each beam's levels
    designs = [paper_beam(i, f"p{i:02d}", 5.0) for i in range(20)]
    beams = [
        BeamPlacement(i, d.name, o, 50.0, 4.8, 3, 0.3, 5.0, d.levels)
        for i, (d, o) in enumerate(zip(designs, origins))
    ]
    pr = SimulatedPrinter(SIM)
    pr.run(out.read_text().splitlines())
    assert decode_filaments(pr.filaments(), beams, SIM) == [d.levels for d in designs]
    assert pr.machine.is_safe()


def test_cli_plate_that_cannot_fit_is_one_line_exit_2_nothing_written(tmp_path, capsys):
    paths = _write_plate(tmp_path, 37)  # simulated holds 2 columns of 18
    out = tmp_path / "plate.gcode"
    code = main(["compile", *map(str, paths), "--profile", "simulated", "-o", str(out)])
    stdout, err = capsys.readouterr()
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert (
        "plate of 37 beams does not fit the machine travel of profile simulated: the first 36 fit" in lines[0]
    )
    assert not out.exists() and list(tmp_path.glob("*.gcode*")) == []
