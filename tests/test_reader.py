"""The strict reader: hand-written programs, golden files, header checks, strictness, round trips."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib.util
import random
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fab.compiler as compiler
from fab.emit import emit_program
from fab.emit.header import verify_program
from fab.emit.reader import read_program
from fab.errors import BadInput
from fab.profiles import load_profile, profile_sha256
from fab.toolpath import (
    NO_PROV,
    Comment,
    DispenseOff,
    DispenseOn,
    Dwell,
    OperatorPause,
    Print,
    Provenance,
    ToolChange,
    Toolpath,
    Travel,
)

GOLDEN = Path(__file__).parent / "golden"
_spec = importlib.util.spec_from_file_location("handbuilt_toolpaths", GOLDEN / "handbuilt_toolpaths.py")
hb = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(hb)


def program(profile, body, design="hand"):
    """A program around ``body`` with a header built here by hand (hashlib), not by fab.emit.header."""
    c = "//" if profile.dialect.name == "aerobasic" else ";"
    head = [
        f"{c} voxfab program 1",
        f"{c} design: {design}",
        f"{c} profile: {profile.name}",
        f"{c} profile_sha256: {profile_sha256(profile)}",
        f"{c} dialect: {profile.dialect.name}",
        f"{c} tool_version: 0.1.0",
        f"{c} estimated_time_s: 1.000",
        f"{c} body_lines: {len(body)}",
        f"{c} content_sha256: {hashlib.sha256(chr(10).join(body).encode('utf-8', 'surrogatepass')).hexdigest()}",
    ]
    return head + list(body)


SIM = load_profile("simulated")
AERO = load_profile("aerotech-a3200-dual")
MARLIN = load_profile("marlin-pneumatic")


def test_hand_written_gcode_program():
    body = ["G21", "G90", "M83", "G28"]
    body += [
        "; @ beam=2 layer=1 voxels=3-5 filament=7",
        "G0 X40 Y25 Z1 F600",
        "; tool T0 -> T1",
        "G0 X60 Y25 Z1 F600",
        "G0 Z0.3 F300",
        "M42 P5 S255",
        "G4 P250",
        "G1 X50 F300",
        "M42 P5 S0",
        "; @",
        "G0 Z1.3 F120",
        "M0 hello there",
        "; just a note",
        "M84",
    ]
    tp = read_program(program(SIM, body), SIM)
    p = Provenance(beam=2, layer=1, voxels=(3, 4, 5), filament=7)
    assert tp.ops == (
        Travel((40.0, 25.0, 1.0), 10.0, "travel", p),
        ToolChange(0, 1, (30.0, 0.0, 0.0), p),
        Travel((30.0, 25.0, 1.0), 10.0, "travel", p),  # machine X60 - 30 mm offset of T1
        Travel((30.0, 25.0, 0.3), 5.0, "lower", p),
        DispenseOn(1, p),
        Dwell(0.25, "start_flow", p),
        Print((30.0, 25.0, 0.3), (20.0, 25.0, 0.3), 5.0, 1, "inactive", 0, p),
        DispenseOff(1, p),
        Travel((20.0, 25.0, 1.3), 2.0, "lift", NO_PROV),
        OperatorPause("hello there", None, NO_PROV),
        Comment("just a note", NO_PROV),
    )
    assert tp.start_tool == 0 and tp.start == (0.0, 0.0, 100.0) and tp.profile == "simulated"  # homed: z max


def test_hand_written_aerobasic_program():
    body = ["ENABLE X Y Z", "HOME X Y Z", "G71", "G76", "G90"]
    body += [
        "G1 X70 Y20 Z5 F40",  # T1 is active from the start: its valve is the first one opened
        "// @ beam=0 layer=2 voxels=1,4 filament=3",
        "G1 Z0.9 F10",
        "$DO[1].X = 1",
        "DWELL 0.3",
        "G1 X72.5 F5",
        "$DO[1].X = 0",
        "DWELL 0.125",
        "// tool T1 -> T0",
        "G1 X22.5 Y20 Z5 F40",
        "$DO[0].X = 1",
        "G1 X20 F4.5",
        "$DO[0].X = 0",
        "// ink T0 inactive",
        'MSGPAUSE 0, "load the inactive syringe"',
        "DISABLE X Y Z",
    ]
    tp = read_program(program(AERO, body), AERO)
    p = Provenance(beam=0, layer=2, voxels=(1, 4), filament=3)
    assert tp.start_tool == 1 and tp.start == (-50.0, 0.0, 100.0)  # home (x, y min, z max), seen from T1
    assert tp.ops == (
        Travel((20.0, 20.0, 5.0), 40.0, "travel", NO_PROV),
        Travel((20.0, 20.0, 0.9), 10.0, "lower", p),
        DispenseOn(1, p),
        Dwell(0.3, "start_flow", p),
        Print((20.0, 20.0, 0.9), (22.5, 20.0, 0.9), 5.0, 1, "inactive", 0, p),
        DispenseOff(1, p),
        Dwell(0.125, "stop_flow", p),
        ToolChange(1, 0, (0.0, 0.0, 0.0), p),
        Travel((22.5, 20.0, 5.0), 40.0, "travel", p),  # from T0 tip at plate X72.5
        DispenseOn(0, p),
        Print((22.5, 20.0, 5.0), (20.0, 20.0, 5.0), 4.5, 0, "magnetic", -1, p),
        DispenseOff(0, p),
        OperatorPause("load the inactive syringe", "inactive", p),
    )


def test_ink_annotation_changes_the_ink_of_later_prints():
    body = ["G21", "G90", "M83", "G28", "G0 X1 Y1 Z0.3 F60", "; ink T0 inactive", "M400", "M42 P6 S255"]
    body += ["G1 X3 F60", "M400", "M42 P6 S0", "M84"]  # M400: marlin-pneumatic's valve.sync_command
    tp = read_program(program(MARLIN, body), MARLIN)
    assert tp.prints()[0].ink == "inactive" and tp.prints()[0].direction == 0


# -- golden files ---------------------------------------------------------------------------------
GOLDENS = {
    "handbuilt.gcode": ("golden-gcode.yaml", {"two_tools": True, "t1_offset": (30.0, 0.0, 0.0)}),
    "handbuilt.pgm": ("golden-aerobasic.yaml", {"two_tools": True, "t1_offset": (50.0, 0.0, 0.0)}),
    "handbuilt-swap.gcode": ("golden-swap.yaml", {"two_tools": False}),
}


def golden(name):
    profile, lines, tp = _golden(name)
    return profile, list(lines), tp


@functools.cache
def _golden(name):
    prof_file, kw = GOLDENS[name]
    profile = load_profile(str(GOLDEN / prof_file))
    lines = (GOLDEN / name).read_text().splitlines()
    # the profile hash depends on the schema's defaults: pin it to today's (the body is verbatim)
    lines = [
        f"{ln.split(':')[0]}: {profile_sha256(profile)}" if "profile_sha256:" in ln else ln for ln in lines
    ]
    return profile, tuple(lines), hb.handbuilt(profile.name, **kw)


def assert_same_ops(original: Toolpath, read: Toolpath, decimals: int, dwell_quantum_s: float):
    """read reproduces original's motion, valve, dwell, tool, pause and comment ops within precision."""
    tol = 0.5 * 10.0**-decimals + 1e-9
    a, b = list(original.ops), list(read.ops)
    assert len(a) == len(b), (len(a), len(b))
    for i, (x, y) in enumerate(zip(a, b)):
        assert type(x) is type(y), (i, x, y)
        assert x.prov == y.prov, (i, x.prov, y.prov)
        if isinstance(x, Travel):
            assert max(abs(u - v) for u, v in zip(x.to, y.to)) <= tol, (i, x, y)
            assert abs(x.feed_mm_s - y.feed_mm_s) <= tol, (i, x, y)
        elif isinstance(x, Print):
            assert max(abs(u - v) for u, v in zip(x.start + x.end, y.start + y.end)) <= 2 * tol, (i, x, y)
            assert abs(x.feed_mm_s - y.feed_mm_s) <= tol and (x.tool, x.ink) == (y.tool, y.ink), (i, x, y)
            if x.ink == "magnetic" and abs(x.end[0] - x.start[0]) > 2 * tol:
                assert y.direction == (1 if x.end[0] > x.start[0] else -1), (i, x, y)
        elif isinstance(x, Dwell):
            assert abs(x.seconds - y.seconds) <= dwell_quantum_s / 2 + 1e-12, (i, x, y)
        elif isinstance(x, ToolChange):
            assert (x.from_tool, x.to_tool) == (y.from_tool, y.to_tool)
            assert max(abs(u - v) for u, v in zip(x.offset_mm, y.offset_mm)) <= 1e-9
        else:
            assert x == y, (i, x, y)


@pytest.mark.parametrize("name", sorted(GOLDENS))
def test_golden_files_read_back_to_the_hand_built_toolpath(name):
    profile, lines, tp = golden(name)
    read = read_program(lines, profile, source=name)
    quantum = 1e-3 if profile.dialect.name == "gcode" else 10.0**-profile.dialect.decimals
    assert_same_ops(tp, read, profile.dialect.decimals, quantum)
    # what the text cannot carry is inferred: lifts and lowers from pure Z moves
    assert [op.kind for op in read.ops if isinstance(op, Travel)] == [
        "travel" if op.kind in ("travel", "park") else op.kind for op in tp.ops if isinstance(op, Travel)
    ]
    assert read.meta["header"].design == "golden"


# -- the header ----------------------------------------------------------------------------------
def test_one_character_edit_is_caught():
    profile, lines, _ = golden("handbuilt.gcode")
    i = lines.index("G1 X22 F300")
    edited = lines[:i] + ["G1 X23 F300"] + lines[i + 1 :]
    with pytest.raises(BadInput, match="edited or corrupted"):
        read_program(edited, profile)
    # every single-character change anywhere in the body is caught (sampled positions)
    rng = random.Random(3)
    for _ in range(30):
        j = rng.randrange(9, len(lines))
        k = rng.randrange(len(lines[j]))
        ch = "7" if lines[j][k] != "7" else "8"
        bad = list(lines)
        bad[j] = lines[j][:k] + ch + lines[j][k + 1 :]
        with pytest.raises(BadInput):
            verify_program(bad, profile)


def test_truncation_and_extension_are_caught():
    profile, lines, _ = golden("handbuilt.pgm")
    for cut in (1, 10, len(lines) - 9):
        with pytest.raises(BadInput, match="truncated or extended"):
            read_program(lines[:-cut], profile)
    with pytest.raises(BadInput, match="truncated or extended"):
        read_program(lines + ["G1 X1 F1"], profile)
    with pytest.raises(BadInput, match="truncated header"):
        read_program(lines[:5], profile)


def test_other_profile_is_refused():
    profile, lines, _ = golden("handbuilt.gcode")
    with pytest.raises(BadInput, match="compiled for profile 'golden-gcode', not 'simulated'"):
        read_program(lines, SIM, source="beam.gcode")
    faster = dataclasses.replace(profile, process=dataclasses.replace(profile.process, print_speed_mm_s=6.0))
    with pytest.raises(BadInput, match="different version of profile 'golden-gcode'"):
        verify_program(lines, faster)


def test_not_a_voxfab_program():
    with pytest.raises(BadInput, match=r"beam.gcode: not a voxfab program"):
        read_program(["G21", "G90", "G0 X1 F1"], SIM, source="beam.gcode")
    with pytest.raises(BadInput, match="empty file"):
        read_program([], SIM)
    lines = program(SIM, ["G21", "G90", "M83", "G28", "M84"])
    bad = list(lines)
    bad[3] = "; profile_sha256: nothex"
    with pytest.raises(BadInput, match="not a sha256"):
        read_program(bad, SIM)
    bad = list(lines)
    bad[2], bad[3] = bad[3], bad[2]
    with pytest.raises(BadInput, match="line 3: expected '; profile:"):
        read_program(bad, SIM)


def test_crlf_line_endings_are_named():
    profile, lines, _ = golden("handbuilt.gcode")
    with pytest.raises(BadInput, match="CRLF line endings"):
        read_program("\r\n".join(lines) + "\r\n", profile)


def test_reads_text_and_lines_with_newlines():
    profile, lines, _ = golden("handbuilt.pgm")
    a = read_program("\n".join(lines) + "\n", profile)
    b = read_program([ln + "\n" for ln in lines], profile)
    assert a.ops == b.ops == read_program(lines, profile).ops


# -- strictness ------------------------------------------------------------------------------------
SIM_START = ["G21", "G90", "M83", "G28"]


@pytest.mark.parametrize(
    "middle,match",
    [
        (["G99"], "unknown command 'G99'"),
        (["G0 X1.50 Y1 Z1 F60"], "unknown command"),  # trailing zero
        (["G0 X+1 Y1 Z1 F60"], "unknown command"),
        (["G0 X1e1 Y1 Z1 F60"], "unknown command"),
        (["G0 X01 Y1 Z1 F60"], "unknown command"),
        (["G0 X-0 Y1 Z1 F60"], "bad number '-0'"),
        (["G0 X1.12345 Y1 Z1 F60"], "more than 4 decimals"),
        (["G0 Y1 X1 Z1 F60"], "unknown command"),  # axis order
        (["G0 X1 Y1 Z1"], "unknown command"),  # no feed
        (["G0 X1 Y1 Z1 F0"], "feed F0 must be positive"),
        (["G0 X1 F60"], "must give X, Y and Z"),
        (["G0 X1 Y1 Z1 F60", "G0 F60"], "move without any axis"),
        (["G0 X1 Y1 Z1 F60", "M42 P4 S255", "G0 X2 F60"], "G0 travel with the valve of T0 open"),
        (["G0 X1 Y1 Z1 F60", "G1 X2 F60"], "G1 print move with the valve of T0 closed"),
        (["M42 P9 S255"], "unknown command"),
        (["M42 P4 S255", "M42 P4 S0", "M42 P5 S255"], "valve of T1 opened while T0 is the active nozzle"),
        (["G0 X1 Y1 Z1 F60", "M42 P4 S255", "; tool T0 -> T1"], "tool change with a valve open"),
        (["; tool T0 -> T5"], "T5 is not a tool"),
        (["; tool T0 -> T1", "; tool T0 -> T1"], "tool change from T0, but T1 is active"),
        (["; tool T0->T1"], "malformed annotation"),
        (["; @ beam=x"], "malformed provenance"),
        (["; @ voxels=5-2"], "runs backwards"),
        (["; @ layer=1 beam=0"], "malformed provenance"),
        (["G4 P1.5"], "unknown command"),
        (["G4 S1"], "unknown command"),
        ([""], "blank line"),
        (["G0 X1 Y1 Z1 F60 "], "stray whitespace"),
        (["G0 X1 Y1 Z1 F60 ; lift"], "unknown command"),
        ([";no space"], "malformed comment"),
        (["M0 swap; now"], "forbidden character"),
        (["G0 X1 Y1 Z1 F60", "M42 P4 S255"], "ends with the valve of T0 open"),
    ],
)
def test_strict_gcode(middle, match):
    with pytest.raises(BadInput, match=match):
        read_program(program(SIM, SIM_START + middle + ["M84"]), SIM, source="p.gcode")


def test_error_names_file_and_line():
    with pytest.raises(BadInput, match=r"^p.gcode: line 15: unknown command 'G99'"):
        read_program(program(SIM, SIM_START + ["G0 X1 Y1 Z1 F60", "G99", "M84"]), SIM, source="p.gcode")


def test_start_and_end_lines_must_be_the_profiles():
    with pytest.raises(BadInput, match="begin with the profile's start lines"):
        read_program(program(SIM, ["G21", "G90", "G28", "M84"]), SIM)
    with pytest.raises(BadInput, match="end with the profile's end lines"):
        read_program(program(SIM, SIM_START + ["G0 X1 Y1 Z1 F60"]), SIM)


AERO_START = ["ENABLE X Y Z", "HOME X Y Z", "G71", "G76", "G90"]


@pytest.mark.parametrize(
    "middle,match",
    [
        (["G0 X1 Y1 Z1 F60"], "AeroBasic programs move with G1"),
        (["$DO[7].X = 1"], "digital output 7 is no tool's valve"),
        (["$DO[0].Y = 1"], "unknown command"),
        (["$DO[0].X=1"], "unknown command"),
        (["DWELL 1.0"], "unknown command"),
        (["G4 P100"], "unknown command"),
        (["M42 P4 S255"], "unknown command"),
        (["; comment"], "unknown command"),
        (["MSGPAUSE 0, swap"], "unknown command"),
    ],
)
def test_strict_aerobasic(middle, match):
    with pytest.raises(BadInput, match=match):
        read_program(program(AERO, AERO_START + middle + ["DISABLE X Y Z"]), AERO)


# -- round trips -------------------------------------------------------------------------------------
def random_toolpath(profile, seed: int) -> Toolpath:
    """A random but valid toolpath: filaments, travels, tool changes, pauses, comments, provenance."""
    rng = random.Random(seed)
    ntools = len(profile.tools)
    ops: list = []
    tool = first_tool = rng.randrange(ntools)
    pos = (rng.uniform(0, 50), rng.uniform(0, 50), rng.uniform(1, 10))

    def r(v):
        return round(v, rng.choice((1, 3, 6)))

    def prov():
        if rng.random() < 0.2:
            return NO_PROV
        a = rng.randrange(0, 8)
        vox = tuple(range(a, a + rng.randrange(1, 4))) if rng.random() < 0.8 else (a, a + 2, a + 5)
        return Provenance(
            beam=rng.choice((None, 0, 1, 12)),
            layer=rng.choice((None, 0, 3)),
            voxels=vox if rng.random() < 0.9 else (),
            filament=rng.choice((None, rng.randrange(100))),
        )

    def point():
        return (r(rng.uniform(0, 60)), r(rng.uniform(0, 60)), r(rng.uniform(0.3, 5)))

    ops.append(Travel(pos, r(rng.uniform(1, 50)), "travel", prov()))
    for _ in range(rng.randrange(1, 12)):
        k = rng.random()
        p = prov()
        if k < 0.5:
            start = point()
            ops.append(Travel(start, r(rng.uniform(1, 50)), "travel", p))
            ops.append(DispenseOn(tool, p))
            ops.append(Dwell(round(rng.uniform(0, 1), 3), "start_flow", p))
            cur = start
            for _seg in range(rng.randrange(1, 4)):
                end = (r(rng.uniform(0, 60)), cur[1] if rng.random() < 0.7 else r(rng.uniform(0, 60)), cur[2])
                ink = rng.choice(("magnetic", "inactive"))
                direction = 0 if ink == "inactive" else (1 if end[0] > cur[0] else -1)
                ops.append(Print(cur, end, r(rng.uniform(1.0, 20)), tool, ink, direction, p))
                cur = end
            ops.append(DispenseOff(tool, p))
            ops.append(Dwell(round(rng.uniform(0, 1), 3), "stop_flow", p))
            ops.append(Travel((cur[0], cur[1], cur[2] + 1.0), 5.0, "lift", p))
        elif k < 0.65 and ntools > 1:
            new = (tool + 1) % ntools
            ops.append(ToolChange(tool, new, profile.tools[new].offset_mm, p))
            tool = new
            ops.append(Travel(point(), 20.0, "travel", p))
        elif k < 0.8 and profile.dialect.pause:
            ops.append(
                OperatorPause(
                    rng.choice(("swap the syringe", "check the nozzle")),
                    rng.choice((None, "inactive", "magnetic")),
                    p,
                )
            )
        elif k < 0.9:
            ops.append(Comment(rng.choice(("layer done", "x = 1, y = 2", "")), p))
        else:
            ops.append(Travel(point(), r(rng.uniform(1, 50)), "travel", p))
    ops.append(DispenseOff(0))
    if not any(isinstance(op, (DispenseOn, ToolChange)) for op in ops):
        # nothing in such a program says which nozzle is active: the reader takes T0 (documented)
        first_tool = 0
    return Toolpath(tuple(ops), profile.name, (), start=(0.0, 0.0, 0.0), start_tool=first_tool)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    which=st.sampled_from(["simulated", "aerotech-a3200-dual", "marlin-pneumatic"]),
    decimals=st.sampled_from([None, 0, 1, 2, 6]),
)
@pytest.mark.slow
def test_round_trip_random_toolpaths(seed, which, decimals):
    profile = load_profile(which)
    if decimals is not None:  # the precision claim holds for every dialect.decimals
        profile = dataclasses.replace(
            profile, dialect=dataclasses.replace(profile.dialect, decimals=decimals)
        )
    tp = random_toolpath(profile, seed)
    lines = emit_program(tp, profile, design_name=f"random {seed}")
    read = read_program(lines, profile)
    quantum = 1e-3 if profile.dialect.name == "gcode" else 10.0**-profile.dialect.decimals
    assert_same_ops(tp, read, profile.dialect.decimals, quantum)
    # the read toolpath emits to the same program text (the reader's output is a fixed point)
    assert emit_program(read, profile, design_name=f"random {seed}") == lines




@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    data=st.data(),
    which=st.sampled_from(["simulated", "aerotech-a3200-dual", "marlin-pneumatic"]),
    policy=st.sampled_from(["inactive", "cancel", "auto"]),
)
@pytest.mark.slow
def test_round_trip_compiled_beams(data, which, policy):
    from design.designfile import Beam, Design, Field

    n = data.draw(st.integers(1, 4), label="layers")
    m = data.draw(st.integers(1, 10), label="voxels")
    levels = tuple(data.draw(st.lists(st.integers(-n, n), min_size=m, max_size=m), label="levels"))
    profile = load_profile(which)
    design = Design(
        beam=Beam(length_mm=2.0 * m, voxel_length_mm=2.0, layers=n), levels=levels, field=Field(40.0)
    )
    tp = compiler.compile_job([design], profile, policy=policy)
    lines = emit_program(tp, profile, design_name=design.name)
    read = read_program(lines, profile)
    quantum = 1e-3 if profile.dialect.name == "gcode" else 10.0**-profile.dialect.decimals
    assert_same_ops(tp, read, profile.dialect.decimals, quantum)
    assert read.start_tool == tp.start_tool


@pytest.mark.parametrize("which", ["simulated", "aerotech-a3200-dual", "marlin-pneumatic"])
def test_program_time_estimate_equals_the_toolpaths(which):
    """E's estimator gives the same time for the compiled toolpath and for the program read back."""
    import fab.timing as timing
    from design.designfile import Beam, Design, Field

    profile = load_profile(which)
    design = Design(
        beam=Beam(length_mm=20.0, voxel_length_mm=2.0, layers=3),
        levels=(3, 2, 1, 0, -1, -2, -3, 3, 0, 1),
        field=Field(40.0),
    )
    tp = compiler.compile_job([design], profile)
    read = read_program(emit_program(tp, profile, design_name="t"), profile)
    a, b = timing.estimate(tp, profile).total_s, timing.estimate(read, profile).total_s
    assert a > 10 and abs(a - b) <= 1e-3 * a, (a, b)


_LINE_ALPHABET = (
    st.sampled_from(list("GMXYZFPST0123456789.-+ ;/@=$[]DOWELtoiknamgcv>\"'e,")) | st.characters()
)


@settings(max_examples=100, deadline=None)
@given(
    which=st.sampled_from(["golden-gcode.yaml", "golden-aerobasic.yaml"]),
    index=st.integers(0, 10_000),
    text=st.text(_LINE_ALPHABET, max_size=40),
)
@pytest.mark.slow
def test_any_edited_line_is_refused_cleanly_or_read(which, index, text):
    """Replace one body line by arbitrary text (and re-hash it): BadInput or a toolpath, never a crash."""
    name = "handbuilt.gcode" if which == "golden-gcode.yaml" else "handbuilt.pgm"
    profile, lines, _ = golden(name)
    body = lines[9:]
    body[index % len(body)] = text
    try:
        tp = read_program(program(profile, body), profile)
    except BadInput as exc:
        assert str(exc).startswith("program: ")
    else:
        assert isinstance(tp, Toolpath)


@settings(max_examples=150, deadline=None)
@given(index=st.integers(0, 8), text=st.text(_LINE_ALPHABET, max_size=80))
def test_any_edited_header_line_is_refused_cleanly(index, text):
    """A header line replaced by arbitrary text: BadInput (or, for the free-text design/tool_version, accepted)."""
    profile, lines, _ = golden("handbuilt.gcode")
    bad = list(lines)
    bad[index] = text
    try:
        header = verify_program(bad, profile)
    except BadInput:
        return
    # design name and tool version are free text; the estimate may be any number of seconds
    assert index in (1, 5) or bad == lines or (index == 6 and text.startswith("; estimated_time_s: ")), (
        index,
        text,
    )
    assert header.body_lines == len(lines) - 9


@pytest.mark.parametrize(
    "key,value",
    [("estimated_time_s", "nan"), ("estimated_time_s", "-1.0"), ("body_lines", "5_0"), ("body_lines", " 50")],
)
def test_header_numbers_are_strict(key, value):
    profile, lines, _ = golden("handbuilt.gcode")
    bad = [f"; {key}: {value}" if ln.startswith(f"; {key}: ") else ln for ln in lines]
    with pytest.raises(BadInput, match=f"header: {key} is not"):
        verify_program(bad, profile)


@pytest.mark.slow
@pytest.mark.parametrize("which", ["simulated", "aerotech-a3200-dual", "marlin-pneumatic"])
@pytest.mark.parametrize("naive", [False, True])
def test_round_trip_a_plate_of_beams(which, naive):
    """Three beams on one plate (as the dog legs), optimised and naive layouts: every op read back."""
    from design.designfile import Beam, Design, Field

    profile = load_profile(which)
    designs = [
        Design(
            beam=Beam(length_mm=10.0, voxel_length_mm=2.0, layers=2),
            levels=lv,
            field=Field(40.0),
            name=f"leg{i}",
        )
        for i, lv in enumerate([(2, 1, 0, -1, -2), (0, 0, 1, 1, 2), (-2, -2, 2, 2, 0)])
    ]
    tp = compiler.compile_job(designs, profile, naive=naive)
    read = read_program(emit_program(tp, profile, design_name="legs"), profile)
    quantum = 1e-3 if profile.dialect.name == "gcode" else 10.0**-profile.dialect.decimals
    assert_same_ops(tp, read, profile.dialect.decimals, quantum)
    assert {op.prov.beam for op in read.ops if isinstance(op, Print)} >= {0, 1, 2}
    assert read.counts()["filaments"] == tp.counts()["filaments"]
    assert read.counts()["tool_changes"] == tp.counts()["tool_changes"]


def test_lead_moves_are_recognised_so_a_read_program_checks_like_its_toolpath():
    """A lead-in/out runs at print height straight into/out of a filament: the reader must call it one."""
    from design.designfile import Beam, Design, Field
    from fab.checks import has_errors, run_checks
    from fab.compiler import compile_job
    from fab.emit import emit_program
    from fab.emit.reader import read_program
    from fab.profiles import load_profile
    from fab.toolpath import Travel

    profile = load_profile("aerotech-a3200-dual")
    design = Design(beam=Beam(20.0, 20.0 / 6, 2), levels=(2, -1, 0, 1, -2, 2), field=Field(75.0))
    tp = compile_job([design, design], profile)
    back = read_program(emit_program(tp, profile, design_name="legs"), profile)
    kinds = [op.kind for op in tp.ops if isinstance(op, Travel) and op.kind in ("lead_in", "lead_out")]
    back_kinds = [op.kind for op in back.ops if isinstance(op, Travel) and op.kind in ("lead_in", "lead_out")]
    assert kinds and back_kinds == kinds
    assert not has_errors(run_checks(back, profile, None))


@pytest.mark.parametrize("which", ["handbuilt.gcode", "handbuilt.pgm"])
@pytest.mark.parametrize("text", ["\ud800", "G1 X\udcff", "; \udfff comment"])
def test_a_lone_surrogate_in_a_body_line_is_refused_or_read_never_a_crash(which, text):
    """Found by hypothesis in CI: a lone surrogate (no UTF-8 file holds one) used to crash the hashing."""
    profile, lines, _ = golden(which)
    body = lines[9:]
    body[0] = text
    try:
        tp = read_program(program(profile, body), profile)
    except BadInput as exc:
        assert str(exc).startswith("program: ")
    else:
        assert isinstance(tp, Toolpath)
