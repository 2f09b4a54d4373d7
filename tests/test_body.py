"""Body files (design/body.py): the frames' angle mapping (hand-computed cases and a projection
property), the shipped bodies, mirrored/copied/negated designs, and every refusal as one line."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from design.body import (
    ORIENTATIONS,
    BodyFileError,
    beam_field_angle_deg,
    body_to_sim,
    full_body_levels,
    is_body_file,
    load_body,
    world_field_angle_deg,
)
from design.designfile import load_design

ROOT = Path(__file__).resolve().parents[1]
INCHWORM = ROOT / "examples" / "inchworm" / "body.yaml"
DOG = ROOT / "examples" / "dog_trot" / "body.yaml"
DOG_DIR = DOG.parent
# the four legs of examples/dog_trot/*.yaml, read off the files by hand
LEGS = {
    "front_right": (1, 0, -1, 2, -2, 2),
    "front_left": (-1, 0, 1, -2, 2, -2),
    "rear_right": (-1, 1, 0, -1, 2, -1),
    "rear_left": (1, -1, 0, 1, -2, 1),
}


# --------------------------------------------------------------------------- frames


@pytest.mark.parametrize(
    "world, axis, beam",
    [
        (0.0, -90.0, 90.0),  # a leg hanging down sees the forward field (+X) as its +90 deg ("up")
        (180.0, -90.0, -90.0),  # ... and the backward field as -90 deg
        (90.0, -90.0, 180.0),  # the upward field points from its tip to its root
        (-90.0, -90.0, 0.0),  # the downward field runs along it, root -> tip
        (0.0, 0.0, 0.0),  # a beam along +X (the inchworm): the identity
        (37.0, 0.0, 37.0),
        (0.0, 180.0, 180.0),  # a beam pointing backward: +X runs tip -> root
        (90.0, 180.0, -90.0),  # ... and up is its -90 deg
        (45.0, 90.0, -45.0),  # a mast (up): a field up and forward is 45 deg to its right
        (-170.0, 30.0, 160.0),  # wrapped into (-180, 180]
    ],
)
def test_beam_field_angle_hand_cases(world, axis, beam):
    assert beam_field_angle_deg(world, axis) == pytest.approx(beam, abs=1e-12)
    assert world_field_angle_deg(beam, axis) == pytest.approx(math.remainder(world, 360.0), abs=1e-12)


def test_down_leg_beam_plus_90_is_world_plus_x():
    assert ORIENTATIONS["down"] == -90.0
    assert world_field_angle_deg(90.0, ORIENTATIONS["down"]) == 0.0


@settings(max_examples=60)
@given(
    world=st.floats(-720, 720, allow_nan=False),
    axis=st.floats(-360, 360, allow_nan=False),
)
def test_beam_angle_is_the_fields_projection_on_the_beam_axes(world, axis):
    """Independent of the subtraction: project the world field vector on the beam's axes e_x (root ->
    tip) and e_y = e_x turned +90 deg about +Z; its angle there is the beam-frame angle."""
    w, a = math.radians(world), math.radians(axis)
    b = (math.cos(w), math.sin(w))
    ex, ey = (math.cos(a), math.sin(a)), (-math.sin(a), math.cos(a))
    expect = math.degrees(math.atan2(b[0] * ey[0] + b[1] * ey[1], b[0] * ex[0] + b[1] * ex[1]))
    got = beam_field_angle_deg(world, axis)
    assert -180.0 < got <= 180.0
    assert math.remainder(got - expect, 360.0) == pytest.approx(0.0, abs=1e-9)
    assert math.remainder(world_field_angle_deg(got, axis) - world, 360.0) == pytest.approx(0.0, abs=1e-9)


# --------------------------------------------------------------------------- the shipped bodies


def test_inchworm_body_prints_the_full_50mm_beam():
    body = load_body(INCHWORM)
    assert body.kind == "soft" and body.rigid is None
    ((bb, half),) = body.beam_designs()
    assert (
        half.boundary == "inchworm_half"
        and half.levels == load_design(INCHWORM.parent / "design.yaml").levels
    )
    (full,) = body.print_designs()
    assert full.levels == (0, -1, 1, 1, 2, -2, -1, -1, 1, 0)  # the full inchworm, by hand
    assert full.beam.length_mm == 50.0 and full.beam.voxels == 10 and full.beam.layers == 3
    assert full.boundary == "cantilever" and full.name == "inchworm-full" and full.target is None
    assert full_body_levels(half.levels) == full.levels
    sim = body_to_sim(body)
    assert sim.kind == "soft" and sim.mass_g is None and sim.length_mm == 50.0
    (sb,) = sim.beams
    assert sb.design == half and sb.print_design == full
    assert sb.root_mm == (-25.0, 0.0, 0.0) and (sb.x_mm, sb.z_mm) == (0.0, 0.0)
    assert sb.beam_field_angle_deg(90.0) == 90.0


def test_dog_body_four_legs_at_their_places():
    body = load_body(DOG)
    assert body.kind == "rigid"
    rb = body.rigid
    assert (rb.mass_g, rb.length_mm, rb.width_mm, rb.thickness_mm) == (0.15, 30.0, 15.0, 0.4)
    got = {b.name: (b.x_mm, b.z_mm, b.axis_angle_deg, d.levels) for b, d in body.beam_designs()}
    assert got == {
        "front_right": (10.5, 5.0, -90.0, LEGS["front_right"]),
        "front_left": (10.5, -5.0, -90.0, LEGS["front_left"]),
        "rear_right": (-10.5, 5.0, -90.0, LEGS["rear_right"]),
        "rear_left": (-10.5, -5.0, -90.0, LEGS["rear_left"]),
    }
    front = [b for b in body.beams if b.name.startswith("front")][0]
    rear = [b for b in body.beams if b.name.startswith("rear")][0]
    assert front.x_mm - rear.x_mm == 21.0  # the paper's spacing
    assert [d.levels for d in body.print_designs()] == list(LEGS.values())
    sim = body_to_sim(body)
    assert sim.mass_g == 0.15 and len(sim.beams) == 4
    fr = sim.beams[0]
    assert fr.root_mm == (10.5, -0.2, 5.0)  # glued under the 0.4 mm body
    assert fr.beam_field_angle_deg(0.0) == 90.0  # +X is the right legs' design field
    fl = sim.beams[1]
    assert fl.beam_field_angle_deg(180.0) == fl.design.field.angle_deg == -90.0  # -X the left legs'


def test_sniff():
    assert is_body_file(INCHWORM) and is_body_file(DOG)
    assert not is_body_file(INCHWORM.parent / "design.yaml")
    assert not is_body_file(ROOT / "no-such-file.yaml")


# --------------------------------------------------------------------------- derived designs


def dog_body(tmp_path, beams, body=None, **top):
    """A body file in tmp_path beside copies of the dog's leg designs."""
    for name in LEGS:
        shutil.copy(DOG_DIR / f"{name}.yaml", tmp_path / f"{name}.yaml")
    data = {
        "format": "voxfab-body",
        "version": 1,
        "name": "t",
        "body": body
        or {"type": "rigid", "mass_g": 0.15, "length_mm": 30, "width_mm": 15, "thickness_mm": 0.4},
        "beams": beams,
        **top,
    }
    path = tmp_path / "body.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def leg(name, x, z, **src):
    return {"name": name, "x_mm": x, "z_mm": z, "orientation": "down", **(src or {"design": f"{name}.yaml"})}


def test_copy_negated_is_the_left_leg_designed_for_the_reversed_field(tmp_path):
    path = dog_body(
        tmp_path,
        [leg("front_right", 10.5, 5), leg("fl", 10.5, -5, copy_of="front_right", negate=True)],
    )
    (_, fr), (_, fl) = load_body(path).beam_designs()
    ref = load_design(DOG_DIR / "front_left.yaml")
    assert fl.levels == ref.levels == LEGS["front_left"]
    assert fl.field == ref.field  # 75 mT at -90 deg: the same couple as the right leg's at +90
    assert fl.target == fr.target and fl.fitness == fr.fitness and fl.name == "fl"


def test_mirror_reverses_and_chains(tmp_path):
    path = dog_body(
        tmp_path,
        [
            leg("c", -10.5, 5, mirror_of="b", negate=True),  # forward reference: c <- b <- a
            leg("a", 10.5, 5, design="front_right.yaml"),
            leg("b", 10.5, -5, mirror_of="a"),
        ],
    )
    d = {b.name: d for b, d in load_body(path).beam_designs()}
    assert d["a"].levels == (1, 0, -1, 2, -2, 2)
    assert d["b"].levels == (2, -2, 2, -1, 0, 1)  # reversed by hand
    assert d["c"].levels == (-1, 0, 1, -2, 2, -2)  # reversed back and negated
    assert d["b"].target is None and d["b"].fitness is None and d["b"].method == "manual"
    assert d["b"].field == d["a"].field and d["c"].field.angle_deg == -90.0


def test_soft_body_negated(tmp_path):
    shutil.copy(INCHWORM.parent / "design.yaml", tmp_path / "half.yaml")
    path = tmp_path / "worm.yaml"
    path.write_text(
        "format: voxfab-body\nversion: 1\nbody: {type: soft}\nbeams: [{name: w, design: half.yaml, negate: true}]\n"
    )
    body = load_body(path)
    assert body.name == "worm"  # the file's stem
    assert body.print_designs()[0].levels == (0, 1, -1, -1, -2, 2, 1, 1, -1, 0)
    assert body.print_designs()[0].name == "worm-full"


# --------------------------------------------------------------------------- refusals

RIGHT = leg("front_right", 10.5, 5)
LEFT = leg("front_left", 10.5, -5)


@pytest.mark.parametrize(
    "beams, body, top, key, value",
    [
        ([RIGHT], None, {"colour": "red"}, "colour", "unknown key"),
        ([RIGHT], None, {"format": "voxfab-design"}, "format", "'voxfab-design'"),
        ([RIGHT], None, {"version": 2}, "version", "got 2"),
        ([RIGHT], None, {"version": True}, "version", "True"),
        ([{**RIGHT, "colour": 1}], None, {}, "beams[0].colour", "unknown key"),
        ([{**RIGHT, "x_mm": "abc"}], None, {}, "beams[0] (front_right).x_mm", "'abc'"),
        ([{**RIGHT, "z_mm": float("nan")}], None, {}, "beams[0] (front_right).z_mm", "nan"),
        (
            [{**RIGHT, "orientation": "sideways"}],
            None,
            {},
            "beams[0] (front_right).orientation",
            "'sideways'",
        ),
        ([{**RIGHT, "negate": "yes"}], None, {}, "beams[0] (front_right).negate", "'yes'"),
        ([{**RIGHT, "design": "nope.yaml"}], None, {}, "beams[0] (front_right).design", "nope.yaml"),
        ([{**RIGHT, "mirror_of": "x"}], None, {}, "beams[0] (front_right)", "design, mirror_of"),
        (
            [{k: v for k, v in RIGHT.items() if k != "x_mm"}],
            None,
            {},
            "beams[0] (front_right).x_mm",
            "missing",
        ),
        ([RIGHT, leg("l", 10.5, -5, mirror_of="ghost")], None, {}, "beams[1] (l).mirror_of", "'ghost'"),
        ([leg("a", 10.5, 5, mirror_of="a")], None, {}, "beams[0] (a).mirror_of", "itself"),
        (
            [leg("a", 10.5, 5, mirror_of="b"), leg("b", 10.5, -5, copy_of="a")],
            None,
            {},
            "beams[1] (b).copy_of",
            "a -> b -> a",
        ),  # fmt: skip
        ([RIGHT, {**RIGHT, "z_mm": -5}], None, {}, "beams[1].name", "'front_right'"),
        (
            [RIGHT, {**LEFT, "z_mm": 1.0}],
            None,
            {},
            "beams[1] (front_left)",
            "overlaps beams[0] (front_right)",
        ),
        ([RIGHT, {**LEFT, "z_mm": 5.0, "x_mm": 10.9}], None, {}, "beams[1] (front_left)", "x_mm = 10.9"),
        ([{**RIGHT, "x_mm": 14.9}], None, {}, "beams[0] (front_right)", "leaves the body"),
        ([{**RIGHT, "z_mm": 5.2}], None, {}, "beams[0] (front_right)", "z_mm = 5.2"),
        (
            [RIGHT],
            {"type": "rigid", "mass_g": -0.1, "length_mm": 30, "width_mm": 15, "thickness_mm": 0.4},
            {},
            "body.mass_g",
            "-0.1",
        ),  # fmt: skip
        (
            [RIGHT],
            {"type": "rigid", "mass_g": 0.1, "length_mm": "long", "width_mm": 15, "thickness_mm": 0.4},
            {},
            "body.length_mm",
            "'long'",
        ),  # fmt: skip
        (
            [RIGHT],
            {"type": "rigid", "mass_g": 0.1, "length_mm": 30, "width_mm": 15},
            {},
            "body.thickness_mm",
            "missing",
        ),  # fmt: skip
        ([RIGHT], {"type": "jelly"}, {}, "body.type", "'jelly'"),
        ([RIGHT], {"type": "soft", "mass_g": 1}, {}, "body.mass_g", "unknown key"),
        ([RIGHT], {"type": "soft"}, {}, "beams[0] (front_right).x_mm", "10.5"),
        (
            [{"name": "w", "design": "front_right.yaml"}],
            {"type": "soft"},
            {},
            "beams[0] (w).design",
            "'cantilever'",
        ),  # fmt: skip
        (
            [{"name": "a", "design": "x.yaml"}, {"name": "b", "design": "y.yaml"}],
            {"type": "soft"},
            {},
            "beams",
            "got 2",
        ),  # fmt: skip
        ([], None, {}, "beams", "[]"),
        ([{**RIGHT, "name": "a\nb"}], None, {}, "beams[0].name", "'a\\nb'"),
    ],
)
def test_refusals_name_file_key_and_value(tmp_path, beams, body, top, key, value):
    path = dog_body(tmp_path, beams, body, **top)
    with pytest.raises(BodyFileError) as exc:
        load_body(path)
    msg = str(exc.value)
    assert isinstance(exc.value, ValueError)
    assert "\n" not in msg and msg.startswith(f"{path}: {key}"), msg
    assert value in msg, msg


def test_rigid_body_refuses_an_inchworm_half(tmp_path):
    shutil.copy(INCHWORM.parent / "design.yaml", tmp_path / "half.yaml")
    path = dog_body(tmp_path, [leg("a", 0, 0, design="half.yaml")])
    with pytest.raises(BodyFileError, match=r"beams\[0\] \(a\)\.design: a rigid body's beam is a cantilever"):
        load_body(path)


def test_bad_design_file_inside_is_named(tmp_path):
    path = dog_body(tmp_path, [leg("a", 0, 0, design="bad.yaml")])
    (tmp_path / "bad.yaml").write_text("levels: [1, 2]\n")
    with pytest.raises(BodyFileError) as exc:
        load_body(path)
    assert str(exc.value).startswith(f"{path}: beams[0] (a).design: {tmp_path / 'bad.yaml'}")


@pytest.mark.parametrize(
    "text, what",
    [
        ("format: voxfab-body\nversion: 1\nversion: 1\n", "version"),  # a key given twice
        ("format: voxfab-body\nbeams: [\n", "not valid YAML (line"),
        ("- just\n- a list\n", "expected a mapping"),
    ],
)
def test_unreadable_files(tmp_path, text, what):
    path = tmp_path / "b.yaml"
    path.write_text(text)
    with pytest.raises(BodyFileError, match=str(path)) as exc:
        load_body(path)
    assert what in str(exc.value)
    with pytest.raises(BodyFileError, match="no such file"):
        load_body(tmp_path / "missing.yaml")
    with pytest.raises(BodyFileError, match="not a regular file"):
        load_body(tmp_path)


# --------------------------------------------------------------------------- edges, frames, junk


@pytest.mark.parametrize(
    "second, ok",
    [
        ({"x_mm": 10.5, "z_mm": 5.0 - 4.8}, True),  # widths 4.8 mm: sharing an edge along Z is fine
        ({"x_mm": 10.5, "z_mm": 5.0 - 4.79}, False),  # 0.01 mm of overlap
        ({"x_mm": 10.5 - 0.6, "z_mm": 5.0}, True),  # thickness 0.6 mm: sharing an edge along X
        ({"x_mm": 10.5 - 0.59, "z_mm": 5.0}, False),
        ({"x_mm": 15.0 - 0.3, "z_mm": -5.0}, True),  # flush with the front edge (body 30 mm long)
        ({"x_mm": 15.0 - 0.29, "z_mm": -5.0}, False),
        ({"x_mm": 0.0, "z_mm": -7.5 + 2.4}, True),  # flush with the left edge (body 15 mm wide)
        ({"x_mm": 0.0, "z_mm": -7.5 + 2.39}, False),
    ],
)
def test_footprint_edges_by_hand(tmp_path, second, ok):
    path = dog_body(tmp_path, [RIGHT, {**LEFT, **second}])
    if ok:
        assert len(load_body(path).beams) == 2
    else:
        with pytest.raises(BodyFileError, match=r"beams\[1\] \(front_left\): x_mm"):
            load_body(path)


def test_sim_roots_and_mappings_for_other_orientations(tmp_path):
    path = dog_body(
        tmp_path,
        [
            {**leg("mast", 0.0, 0.0, design="rear_right.yaml"), "orientation": "up"},
            {**leg("tail", -14.7, 0.0, copy_of="mast"), "orientation": "backward"},
            {**leg("tilted", 10.0, 0.0, copy_of="mast"), "orientation": -135},
        ],
    )
    sim = {b.name: b for b in body_to_sim(load_body(path)).beams}
    assert sim["mast"].root_mm == (0.0, 0.2, 0.0) and sim["mast"].axis_angle_deg == 90.0
    assert sim["tail"].root_mm == (-14.7, 0.0, 0.0) and sim["tail"].axis_angle_deg == 180.0
    assert sim["tilted"].root_mm == (10.0, -0.2, 0.0)
    assert sim["mast"].beam_field_angle_deg(0.0) == -90.0  # forward is a mast's right-hand side
    assert sim["tail"].beam_field_angle_deg(0.0) == 180.0
    assert sim["tilted"].beam_field_angle_deg(0.0) == 135.0


_JUNK = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-5, 5),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=6),
    st.lists(st.integers(), max_size=2),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)


@pytest.mark.slow
@settings(max_examples=30, deadline=None)
@given(where=st.integers(0, 40), junk=_JUNK)
def test_any_junk_value_is_one_body_file_error_or_a_body(tmp_path_factory, where, junk):
    """Replace one value of the dog's body by junk: a Body or a BodyFileError line, never anything else."""
    tmp = tmp_path_factory.mktemp("junk")
    data = yaml.safe_load(DOG.read_text())
    slots = [(data, k) for k in data] + [(data["body"], k) for k in data["body"]]
    slots += [(b, k) for b in data["beams"] for k in b]
    parent, key = slots[where % len(slots)]
    parent[key] = junk
    path = dog_body(tmp, data["beams"], data["body"], **{k: data[k] for k in ("format", "version", "name")})
    try:
        load_body(path)
    except BodyFileError as exc:
        assert "\n" not in str(exc) and str(exc).startswith(str(path))
