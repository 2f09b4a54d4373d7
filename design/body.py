"""Body files (YAML, ``format: voxfab-body``): beams attached to a body, the input of a robot's print
and of its simulation.

A body is ``rigid`` (mass and size, e.g. the dog's thick-paper body, with legs glued under it) or
``soft`` (the inchworm: the body is one beam whose two halves mirror each other). Each beam has a
name, a position on the body, an orientation and a design: a design file, or another beam's levels
reversed (``mirror_of``) or copied (``copy_of``), either optionally negated. Frames, keys and checks
are documented in docs/body-file.md. Errors are one ``BodyFileError`` line naming the file, the key
and the value. design/ never imports fab/.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from design.designfile import Beam, Design, DesignFileError, Field, load_design
from design.fileio import read_yaml
from design.limits import MAX_DESIGN_FILE_BYTES
from design.validate import SchemaError

BODY_FORMAT = "voxfab-body"
BODY_VERSION = 1
# Beam axis (root -> tip) as an angle in the world X-Y plane from +X (forward), counter-clockwise
# seen from +Z (the body's right side): the names a body file may give instead of a number.
ORIENTATIONS = {"forward": 0.0, "up": 90.0, "backward": 180.0, "down": -90.0}
_TOL_MM = 1e-9
_TOP_KEYS = ("format", "version", "name", "body", "beams")
_RIGID_KEYS = ("type", "mass_g", "length_mm", "width_mm", "thickness_mm")
_BEAM_KEYS = ("name", "x_mm", "z_mm", "orientation", "design", "mirror_of", "copy_of", "negate")
_SOURCES = ("design", "mirror_of", "copy_of")
_SNIFF = re.compile(r"^['\"]?format['\"]?:\s*['\"]?voxfab-body['\"]?\s*(#.*)?$", re.MULTILINE)


class BodyFileError(SchemaError):
    """A body file is unreadable or breaks the format; the message names the file, the key and the value."""


# --------------------------------------------------------------------------- frames


def wrap_deg(angle_deg: float) -> float:
    """The angle in (-180, 180]."""
    a = math.fmod(float(angle_deg), 360.0)
    if a <= -180.0:
        a += 360.0
    elif a > 180.0:
        a -= 360.0
    return a


def beam_field_angle_deg(world_angle_deg: float, axis_angle_deg: float) -> float:
    """A world field angle (from +X, counter-clockwise seen from +Z) as the field angle of a beam whose
    axis (root -> tip) points at ``axis_angle_deg``: the beam frame is the world frame turned by the
    axis angle, so the beam angle is the difference, in (-180, 180]. A leg hanging down (-90 deg) sees
    the world +X field (0 deg) at +90 deg."""
    return wrap_deg(world_angle_deg - axis_angle_deg)


def world_field_angle_deg(beam_angle_deg: float, axis_angle_deg: float) -> float:
    """The inverse of beam_field_angle_deg: a beam-frame field angle in the world, in (-180, 180]."""
    return wrap_deg(beam_angle_deg + axis_angle_deg)


# --------------------------------------------------------------------------- the model


@dataclass(frozen=True)
class RigidBody:
    """The rigid body: its own mass (beams excluded) and size; centred on the origin, X forward,
    Y up, Z right; the beams are glued to its underside (down) or top (up)."""

    mass_g: float
    length_mm: float  # along X
    width_mm: float  # along Z
    thickness_mm: float  # along Y


@dataclass(frozen=True)
class BodyBeam:
    """One beam of a body: where it sits (its root for a rigid body, its centre for the soft one), where
    its axis points, and where its design comes from (exactly one of design_file, mirror_of, copy_of)."""

    name: str
    x_mm: float  # along the body, forward +X from the body centre
    z_mm: float  # across the body, right +Z
    axis_angle_deg: float  # the beam axis root -> tip: 0 forward, -90 down (ORIENTATIONS)
    design_file: Path | None = None  # resolved against the body file's folder
    mirror_of: str | None = None  # another beam's levels in reverse order
    copy_of: str | None = None  # another beam's levels as they are
    negate: bool = False  # every level's sign flipped (and the design field turned by 180 deg)

    def beam_field_angle_deg(self, world_angle_deg: float) -> float:
        """The world field angle in this beam's frame (see beam_field_angle_deg)."""
        return beam_field_angle_deg(world_angle_deg, self.axis_angle_deg)

    def footprint_mm(self, design: Design) -> tuple[float, float, float, float]:
        """(x_lo, x_hi, z_lo, z_hi): the root's cross-section on the body, thickness along X, width along Z."""
        t, w = design.beam.thickness_mm, design.beam.width_mm
        return (self.x_mm - t / 2, self.x_mm + t / 2, self.z_mm - w / 2, self.z_mm + w / 2)


@dataclass(frozen=True)
class Body:
    """A loaded, validated body: its beams with their designs resolved (mirrors, copies, negations)."""

    name: str
    kind: Literal["rigid", "soft"]
    beams: tuple[BodyBeam, ...]
    designs: tuple[Design, ...]  # one per beam, as the beam uses it (soft: the half design)
    rigid: RigidBody | None = None  # None for the soft body
    path: Path | None = None

    def beam_designs(self) -> list[tuple[BodyBeam, Design]]:
        """Each beam with its design (named after the beam), mirrors and negations resolved."""
        return list(zip(self.beams, self.designs))

    def print_designs(self) -> list[Design]:
        """The designs to print: the soft body's full beam as one design, or each beam's design."""
        if self.kind == "soft":
            return [full_body_design(self.designs[0], f"{self.name}-full")]
        return list(self.designs)


def full_body_levels(half_levels: tuple[int, ...]) -> tuple[int, ...]:
    """The full body's levels (left foot -> right foot) from the half model's (mid -> foot)."""
    return tuple(-k for k in reversed(half_levels)) + tuple(half_levels)


def full_body_design(half: Design, name: str) -> Design:
    """The inchworm half design (boundary inchworm_half) as the full beam to print: twice as long,
    levels mirrored (full_body_levels), boundary cantilever (printing does not care), no target."""
    b = half.beam
    beam = Beam(2.0 * b.length_mm, b.voxel_length_mm, b.layers, b.width_mm, b.layer_height_mm)
    return Design(
        beam=beam, levels=full_body_levels(half.levels), field=half.field, material=half.material,
        boundary="cantilever", support=None, name=name, method="manual",
    )  # fmt: skip


# --------------------------------------------------------------------------- for the simulation


@dataclass(frozen=True)
class SimBeam:
    """A beam as the dynamics use it: its design, its place and axis in the world, and the mapping of a
    world field angle to the design's (beam-frame) field angle."""

    name: str
    design: Design  # as designed (soft: the half, boundary inchworm_half)
    print_design: Design  # as printed (soft: the full beam)
    x_mm: float  # rigid: the root; soft: the beam's centre (the body centre)
    z_mm: float
    root_mm: tuple[float, float, float]  # the root in the world (x, y, z); y on the body's face
    axis_angle_deg: float  # root -> tip in the X-Y plane, from +X counter-clockwise seen from +Z

    def beam_field_angle_deg(self, world_angle_deg: float) -> float:
        return beam_field_angle_deg(world_angle_deg, self.axis_angle_deg)


@dataclass(frozen=True)
class SimBody:
    """The body as plain data for a simulation: the rigid part (None for the soft body) and its beams."""

    name: str
    kind: Literal["rigid", "soft"]
    mass_g: float | None  # the rigid body's own mass; None for the soft body (the beam is the body)
    length_mm: float  # rigid: the body's size; soft: the full beam's
    width_mm: float
    thickness_mm: float
    beams: tuple[SimBeam, ...]


def body_to_sim(body: Body) -> SimBody:
    """The body as plain data a simulation can use (see docs/body-file.md, "For the simulation")."""
    if body.kind == "soft":
        half = body.designs[0]
        full = body.print_designs()[0]
        bb = body.beams[0]
        length = full.beam.length_mm
        beam = SimBeam(bb.name, half, full, 0.0, 0.0, (-length / 2, 0.0, 0.0), bb.axis_angle_deg)
        return SimBody(body.name, "soft", None, length, full.beam.width_mm, full.beam.thickness_mm, (beam,))
    rb = body.rigid
    assert rb is not None
    beams = []
    for bb, d in body.beam_designs():
        s = math.sin(math.radians(bb.axis_angle_deg))
        y = math.copysign(rb.thickness_mm / 2, s) if abs(s) > 1e-12 else 0.0  # under (down) or on top (up)
        beams.append(SimBeam(bb.name, d, d, bb.x_mm, bb.z_mm, (bb.x_mm, y, bb.z_mm), bb.axis_angle_deg))
    return SimBody(body.name, "rigid", rb.mass_g, rb.length_mm, rb.width_mm, rb.thickness_mm, tuple(beams))


# --------------------------------------------------------------------------- reading


def is_body_file(path: str | Path) -> bool:
    """True when the file says ``format: voxfab-body`` at its top level (a cheap sniff, no parse)."""
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            text = fh.read(1 << 20)
    except OSError:
        return False
    return _SNIFF.search(text) is not None


class _Reader:
    """Validation helpers that name the file and the key in every message."""

    def __init__(self, path: Path):
        self.path = path

    def fail(self, key: str, msg: str) -> BodyFileError:
        return BodyFileError(f"{self.path}: {key}: {msg}" if key else f"{self.path}: {msg}")

    def mapping(self, data: Any, key: str, allowed: tuple[str, ...], required: tuple[str, ...]) -> dict:
        if not isinstance(data, dict):
            raise self.fail(key, f"expected a mapping, got {data!r}")
        for k in data:
            if k not in allowed:
                raise self.fail(
                    f"{key}.{k}" if key else str(k), f"unknown key (allowed: {', '.join(allowed)})"
                )
        for k in required:
            if k not in data:
                raise self.fail(f"{key}.{k}" if key else k, "missing key")
        return data

    def number(self, value: Any, key: str, *, positive: bool = False, nonneg: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"must be a number, got {value!r}")
        v = float(value)
        if not math.isfinite(v):
            raise self.fail(key, f"must be finite, got {value!r}")
        if positive and v <= 0:
            raise self.fail(key, f"must be > 0, got {value!r}")
        if nonneg and v < 0:
            raise self.fail(key, f"must be >= 0, got {value!r}")
        return v

    def text(self, value: Any, key: str) -> str:
        if (
            not isinstance(value, str)
            or not value.strip()
            or any(ord(c) < 32 or ord(c) == 127 for c in value)
        ):
            raise self.fail(key, f"must be a non-empty line of text, got {value!r}")
        return value

    def orientation(self, value: Any, key: str) -> float:
        if isinstance(value, str):
            if value not in ORIENTATIONS:
                raise self.fail(
                    key, f"must be one of {', '.join(ORIENTATIONS)} or an angle in deg, got {value!r}"
                )
            return ORIENTATIONS[value]
        return wrap_deg(self.number(value, key))


def _read_yaml(path: Path) -> Any:
    return read_yaml(path, "a body file", MAX_DESIGN_FILE_BYTES, BodyFileError)[0]


def _read_beam(r: _Reader, raw: Any, key: str, kind: str, folder: Path) -> BodyBeam:
    r.mapping(raw, key, _BEAM_KEYS, ("name",))
    name = r.text(raw["name"], f"{key}.name")
    key = f"{key} ({name})"
    sources = [k for k in _SOURCES if k in raw]
    if len(sources) != 1:
        got = ", ".join(sources) or "none"
        raise r.fail(key, f"give exactly one of design, mirror_of, copy_of (got {got})")
    src = sources[0]
    negate = raw.get("negate", False)
    if not isinstance(negate, bool):
        raise r.fail(f"{key}.negate", f"must be true or false, got {negate!r}")
    if kind == "soft":
        x = r.number(raw.get("x_mm", 0.0), f"{key}.x_mm")
        z = r.number(raw.get("z_mm", 0.0), f"{key}.z_mm")
        axis = r.orientation(raw.get("orientation", "forward"), f"{key}.orientation")
        for k, v, want in (("x_mm", x, 0.0), ("z_mm", z, 0.0), ("orientation", axis, 0.0)):
            if abs(v - want) > _TOL_MM:
                raise r.fail(
                    f"{key}.{k}", f"the soft body's beam is the body (centred, forward), got {raw[k]!r}"
                )
    else:
        for k in ("x_mm", "z_mm", "orientation"):
            if k not in raw:
                raise r.fail(f"{key}.{k}", "missing key")
        x = r.number(raw["x_mm"], f"{key}.x_mm")
        z = r.number(raw["z_mm"], f"{key}.z_mm")
        axis = r.orientation(raw["orientation"], f"{key}.orientation")
    design_file = None
    if src == "design":
        rel = r.text(raw["design"], f"{key}.design")
        design_file = Path(rel) if Path(rel).is_absolute() else folder / rel
    else:
        r.text(raw[src], f"{key}.{src}")
    return BodyBeam(
        name, x, z, axis, design_file=design_file, mirror_of=raw.get("mirror_of"), copy_of=raw.get("copy_of"),
        negate=negate,
    )  # fmt: skip


def _transformed(d: Design, name: str, reverse: bool, negate: bool) -> Design:
    """``d`` with its levels reversed and/or negated, named ``name``. Negated levels under the field
    turned by 180 deg give the same couple everywhere, so the target and fitness still hold; reversed
    levels are another beam (no target, no fitness)."""
    levels = tuple(reversed(d.levels)) if reverse else d.levels
    changes: dict[str, Any] = {"name": name}
    if negate:
        levels = tuple(-k for k in levels)
        changes["field"] = Field(d.field.magnitude_mT, wrap_deg(d.field.angle_deg + 180.0))
    if reverse:
        changes.update(target=None, fitness=None, converged=None, method="manual", seed=None, search=None)
    return dataclasses.replace(d, levels=levels, **changes)


def _resolve(r: _Reader, beams: list[BodyBeam]) -> list[Design]:
    """Each beam's design: files loaded once, mirrors and copies followed (a missing beam or a cycle
    is an error naming the key)."""
    index = {b.name: i for i, b in enumerate(beams)}
    done: dict[int, Design] = {}

    def key(i: int, field: str) -> str:
        return f"beams[{i}] ({beams[i].name}).{field}"

    def get(i: int, chain: tuple[int, ...]) -> Design:
        if i in done:
            return done[i]
        b = beams[i]
        if b.design_file is not None:
            if not b.design_file.exists():
                raise r.fail(key(i, "design"), f"no such file {str(b.design_file)!r}")
            try:
                d = load_design(b.design_file)
            except DesignFileError as exc:
                raise r.fail(key(i, "design"), str(exc)) from None
            d = _transformed(d, b.name, False, b.negate)
        else:
            field, other = ("mirror_of", b.mirror_of) if b.mirror_of is not None else ("copy_of", b.copy_of)
            if other not in index:
                raise r.fail(key(i, field), f"no beam named {other!r} (beams: {', '.join(index)})")
            j = index[other]
            if j == i:
                raise r.fail(key(i, field), f"{other!r} is the beam itself")
            if j in chain:
                loop = " -> ".join(beams[k].name for k in (*chain[chain.index(j) :], i, j))
                raise r.fail(key(i, field), f"{other!r} makes a cycle ({loop})")
            d = _transformed(get(j, (*chain, i)), b.name, field == "mirror_of", b.negate)
        done[i] = d
        return d

    return [get(i, ()) for i in range(len(beams))]


def _check_soft(r: _Reader, beams: list[BodyBeam], designs: list[Design]) -> None:
    if designs[0].boundary != "inchworm_half":
        raise r.fail(
            f"beams[0] ({beams[0].name}).design",
            f"a soft body's design is its half (boundary inchworm_half), got boundary {designs[0].boundary!r}",
        )


def _check_rigid(r: _Reader, rb: RigidBody, beams: list[BodyBeam], designs: list[Design]) -> None:
    """Every beam's footprint inside the body and no two footprints overlapping (touching is fine)."""
    boxes = [b.footprint_mm(d) for b, d in zip(beams, designs)]
    hx, hz = rb.length_mm / 2, rb.width_mm / 2
    for i, (b, d, (x0, x1, z0, z1)) in enumerate(zip(beams, designs, boxes)):
        if d.boundary != "cantilever":
            raise r.fail(
                f"beams[{i}] ({b.name}).design",
                f"a rigid body's beam is a cantilever, got boundary {d.boundary!r}",
            )
        if x0 < -hx - _TOL_MM or x1 > hx + _TOL_MM or z0 < -hz - _TOL_MM or z1 > hz + _TOL_MM:
            raise r.fail(
                f"beams[{i}] ({b.name})",
                f"x_mm = {b.x_mm:g}, z_mm = {b.z_mm:g}: the footprint x {x0:g}..{x1:g} mm, z {z0:g}..{z1:g} mm "
                f"leaves the body (x {-hx:g}..{hx:g} mm, z {-hz:g}..{hz:g} mm)",
            )
        for j in range(i):
            a0, a1, c0, c1 = boxes[j]
            if min(x1, a1) - max(x0, a0) > _TOL_MM and min(z1, c1) - max(z0, c0) > _TOL_MM:
                raise r.fail(
                    f"beams[{i}] ({b.name})",
                    f"x_mm = {b.x_mm:g}, z_mm = {b.z_mm:g}: its footprint (x {x0:g}..{x1:g} mm, z {z0:g}..{z1:g} mm) "
                    f"overlaps beams[{j}] ({beams[j].name})'s (x {a0:g}..{a1:g} mm, z {c0:g}..{c1:g} mm)",
                )


def body_from_dict(data: Any, path: Path) -> Body:
    """Validate a parsed body file; ``path`` names it in messages and anchors relative design paths."""
    r = _Reader(path)
    r.mapping(data, "", _TOP_KEYS, ("format", "version", "body", "beams"))
    if data["format"] != BODY_FORMAT:
        raise r.fail("format", f"must be {BODY_FORMAT!r}, got {data['format']!r}")
    if isinstance(data["version"], bool) or data["version"] != BODY_VERSION:
        raise r.fail("version", f"must be {BODY_VERSION}, got {data['version']!r}")
    name = r.text(data.get("name", path.stem), "name")
    raw_body = data["body"]
    if not isinstance(raw_body, dict) or "type" not in raw_body:
        raise r.fail("body.type", f"missing (rigid or soft), body is {raw_body!r}")
    kind = raw_body["type"]
    if kind not in ("rigid", "soft"):
        raise r.fail("body.type", f"must be rigid or soft, got {kind!r}")
    rigid = None
    if kind == "rigid":
        r.mapping(raw_body, "body", _RIGID_KEYS, _RIGID_KEYS)
        rigid = RigidBody(
            mass_g=r.number(raw_body["mass_g"], "body.mass_g", nonneg=True),
            **{k: r.number(raw_body[k], f"body.{k}", positive=True) for k in _RIGID_KEYS[2:]},
        )
    else:
        r.mapping(raw_body, "body", ("type",), ("type",))
    raw_beams = data["beams"]
    if not isinstance(raw_beams, list) or not raw_beams:
        raise r.fail("beams", f"must be a non-empty list of beams, got {raw_beams!r}")
    if kind == "soft" and len(raw_beams) != 1:
        raise r.fail("beams", f"a soft body is one beam (its halves mirror each other), got {len(raw_beams)}")
    beams = [_read_beam(r, b, f"beams[{i}]", kind, path.parent) for i, b in enumerate(raw_beams)]
    seen: dict[str, int] = {}
    for i, b in enumerate(beams):
        if b.name in seen:
            raise r.fail(f"beams[{i}].name", f"{b.name!r} is already the name of beams[{seen[b.name]}]")
        seen[b.name] = i
    designs = _resolve(r, beams)
    if kind == "soft":
        _check_soft(r, beams, designs)
    else:
        _check_rigid(r, rigid, beams, designs)
    return Body(name, kind, tuple(beams), tuple(designs), rigid, path)


def load_body(path: str | Path) -> Body:
    """Read and validate a body file; BodyFileError (a ValueError) naming the file, the key and the value."""
    path = Path(path)
    return body_from_dict(_read_yaml(path), path)


__all__ = [
    "BODY_FORMAT",
    "wrap_deg",
    "Body",
    "BodyBeam",
    "BodyFileError",
    "ORIENTATIONS",
    "RigidBody",
    "SimBeam",
    "SimBody",
    "beam_field_angle_deg",
    "body_from_dict",
    "body_to_sim",
    "full_body_design",
    "full_body_levels",
    "is_body_file",
    "load_body",
    "world_field_angle_deg",
]
