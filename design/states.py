"""The states of a multi-state design: a field (signed magnitude, angle) and a goal each, with a weight.

A goal is a target curve (a paper target or a curve file, scored by RMS/L as today) or a constraint:
clearance >= h mm (the tip's retraction along the beam axis, L - tip_x: how far a hanging leg lifts
its foot), clearance <= h mm (the foot stays down), flat <= d mm (max |y| of the centreline), tip at (x, y) mm within a tolerance. Read from a
states file (YAML) or from `--state` shorthands; format, scoring and the mirror theorem:
docs/multistate.md. A bad value raises StatesError, one line naming the file or option and the value.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import yaml

from design.fileio import read_yaml
from design.limits import MAX_DESIGN_FILE_BYTES
from design.validate import SchemaError, from_dict

STATES_FORMAT = "voxfab-states"
STATES_VERSION = 1
DEFAULT_TIP_TOLERANCE_MM = 0.5
MAX_STATE_FIELD_MT = 10_000.0  # as designfile.MAX_FIELD_MT: beyond any magnet (a typo)
RESULT_KEYS = ("fitness", "satisfied", "measured_mm")
GOAL_KEYS = ("target", "clearance_min_mm", "clearance_max_mm", "flat_max_mm", "tip_mm")


class StatesError(ValueError):
    """A bad states file or --state value; the message is one line naming where and the value."""


@dataclass(frozen=True)
class Goal:
    """One of: ``target`` (a paper target name or curve file, or their spec mapping as the design file
    stores it; ``max_fitness`` an optional RMS/L pass mark), ``clearance_min_mm``, ``clearance_max_mm``,
    ``flat_max_mm``,
    ``tip_mm`` (x, y) with ``tip_tolerance_mm`` (default 0.5 mm)."""

    target: dict[str, Any] | str | None = None
    max_fitness: float | None = None
    clearance_min_mm: float | None = None
    clearance_max_mm: float | None = None
    flat_max_mm: float | None = None
    tip_mm: tuple[float, float] | None = None
    tip_tolerance_mm: float | None = None

    def __post_init__(self) -> None:
        given = [k for k in GOAL_KEYS if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(
                f"a goal is exactly one of {', '.join(GOAL_KEYS)}; got " + (", ".join(given) or "none")
            )
        if isinstance(self.target, str):
            object.__setattr__(self, "target", _target_spec(self.target))
        if self.max_fitness is not None and (self.target is None or not self.max_fitness > 0):
            raise ValueError(
                f"max_fitness must be a positive RMS/L for a target goal, got {self.max_fitness!r}"
            )
        for name in ("clearance_min_mm", "clearance_max_mm", "flat_max_mm", "tip_tolerance_mm"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a number >= 0, got {v!r}")
        if self.tip_mm is not None:
            if not all(math.isfinite(v) for v in self.tip_mm):
                raise ValueError(f"tip_mm must be two finite numbers, got {self.tip_mm!r}")
            object.__setattr__(self, "tip_mm", (float(self.tip_mm[0]), float(self.tip_mm[1])))
            if self.tip_tolerance_mm is None:
                object.__setattr__(self, "tip_tolerance_mm", DEFAULT_TIP_TOLERANCE_MM)
        elif self.tip_tolerance_mm is not None:
            raise ValueError("tip_tolerance_mm applies to a tip_mm goal only")

    @property
    def kind(self) -> str:
        """target | clearance | clearance_max | flat | tip."""
        if self.target is not None:
            return "target"
        if self.clearance_min_mm is not None:
            return "clearance"
        if self.clearance_max_mm is not None:
            return "clearance_max"
        return "flat" if self.flat_max_mm is not None else "tip"

    @property
    def label(self) -> str:
        """The goal as the shorthand writes it: ``clearance>=1mm``, ``flat<=0.3mm``, ``tip(15,5)mm``."""
        if self.kind == "target":
            t = self.target or {}
            name = t.get("name") or t.get("file") or "curve"
            return f"target:{name}" + (f"<={self.max_fitness:g}" if self.max_fitness is not None else "")
        if self.kind == "clearance":
            return f"clearance>={self.clearance_min_mm:g}mm"
        if self.kind == "clearance_max":
            return f"clearance<={self.clearance_max_mm:g}mm"
        if self.kind == "flat":
            return f"flat<={self.flat_max_mm:g}mm"
        x, y = self.tip_mm  # type: ignore[misc]
        return f"tip({x:g},{y:g})mm+-{self.tip_tolerance_mm:g}mm"

    def to_data(self) -> dict[str, Any]:
        """The goal for a file: only the keys that are set."""
        out: dict[str, Any] = {}
        for k in ("target", "max_fitness", *GOAL_KEYS[1:], "tip_tolerance_mm"):
            v = getattr(self, k)
            if v is not None:
                out[k] = list(v) if isinstance(v, tuple) else v
        return out


def _target_spec(text: str) -> dict[str, Any]:
    from design.targets import PAPER_TARGETS

    return {"name": text} if text in PAPER_TARGETS else {"file": text}


@dataclass(frozen=True)
class State:
    """A field and what the beam must do under it. ``field_mT`` is signed: the field vector is
    field_mT (cos angle, sin angle), angle from the beam axis (+X, root -> tip) counter-clockwise, as
    in a field program. ``fitness``/``satisfied``/``measured_mm`` are results, written by the design."""

    field_mT: float
    goal: Goal
    angle_deg: float = 90.0
    weight: float = 1.0
    name: str | None = None
    fitness: float | None = None
    satisfied: bool | None = None
    measured_mm: float | None = None

    def __post_init__(self) -> None:
        for k in ("field_mT", "angle_deg", "weight"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{k} must be a finite number, got {v!r}")
        if abs(self.field_mT) > MAX_STATE_FIELD_MT:
            raise ValueError(f"field_mT {self.field_mT:g} is beyond {MAX_STATE_FIELD_MT:g} mT (10 T)")
        if self.weight < 0:
            raise ValueError(f"weight must be >= 0, got {self.weight:g}")

    @property
    def magnitude_mT(self) -> float:
        return abs(float(self.field_mT))

    @property
    def field_angle_deg(self) -> float:
        """The angle of the field vector: ``angle_deg``, turned by 180 deg for a negative field_mT
        (folded into (-180, 180])."""
        if self.field_mT >= 0:
            return float(self.angle_deg)
        a = (float(self.angle_deg) + 180.0) % 360.0
        return a - 360.0 if a > 180.0 else a

    @property
    def vector_mT(self) -> tuple[float, float]:
        a = math.radians(self.angle_deg)
        return (self.field_mT * math.cos(a), self.field_mT * math.sin(a))

    @property
    def field_label(self) -> str:
        return f"{self.field_mT:+g} mT at {self.angle_deg:g} deg"

    def title(self, index: int) -> str:
        """``state 1 (lift)`` or ``state 2``."""
        return f"state {index + 1}" + (f" ({self.name})" if self.name else "")

    def with_result(self, fitness: float, satisfied: bool | None, measured_mm: float) -> State:
        return replace(self, fitness=fitness, satisfied=satisfied, measured_mm=measured_mm)

    def to_data(self) -> dict[str, Any]:
        """The state for a file, in reading order; results only when set."""
        out: dict[str, Any] = {} if self.name is None else {"name": self.name}
        out.update(field_mT=float(self.field_mT), angle_deg=float(self.angle_deg), goal=self.goal.to_data())
        out["weight"] = float(self.weight)
        for k in RESULT_KEYS:
            if getattr(self, k) is not None:
                out[k] = getattr(self, k)
        return out


@dataclass(frozen=True)
class StatesFile:
    """A states file: ``format: voxfab-states``, ``version: 1``, optional ``name``, the ``states``."""

    states: tuple[State, ...]
    format: str = STATES_FORMAT
    version: int = STATES_VERSION
    name: str | None = None

    def __post_init__(self) -> None:
        if self.format != STATES_FORMAT:
            raise ValueError(f"format must be {STATES_FORMAT!r}, got {self.format!r}")
        if self.version != STATES_VERSION:
            raise ValueError(f"version {self.version} is not supported (expected {STATES_VERSION})")
        if not self.states:
            raise ValueError("states: at least one state is needed")


def load_states(path: str | Path) -> StatesFile:
    """Read a states file strictly (unknown, missing, ill-typed keys name the file and key)."""
    path = Path(path)
    data, _ = read_yaml(path, "a states file", MAX_DESIGN_FILE_BYTES, StatesError)
    try:
        sf = from_dict(StatesFile, data, str(path))
    except SchemaError as exc:
        raise StatesError(str(exc)) from None
    for i, st in enumerate(sf.states):
        for k in RESULT_KEYS:
            if getattr(st, k) is not None:
                raise StatesError(f"{path}: states[{i}].{k}: a result written by voxfab design, not an input")
    return sf


def states_to_yaml(states: tuple[State, ...], name: str | None = None) -> str:
    """A states file's text (what load_states reads back)."""
    data: dict[str, Any] = {"format": STATES_FORMAT, "version": STATES_VERSION}
    if name is not None:
        data["name"] = name
    data["states"] = [s.to_data() for s in states]
    return "# voxfab states file (format: docs/multistate.md)\n" + yaml.safe_dump(
        data, sort_keys=False, default_flow_style=None
    )


# ------------------------------------------------------------------------------------------------
# the --state shorthand: field=75mT,angle=90deg,goal=clearance>=1mm[,weight=1][,name=lift]

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_GOALS = (
    (re.compile(rf"clearance\s*>=\s*({_NUM})\s*(mm)?"), "clearance"),
    (re.compile(rf"clearance\s*<=\s*({_NUM})\s*(mm)?"), "clearance_max"),
    (re.compile(rf"flat\s*<=\s*({_NUM})\s*(mm)?"), "flat"),
    (re.compile(rf"tip\s*\(\s*({_NUM})\s*,\s*({_NUM})\s*\)\s*(mm)?"), "tip"),
    (re.compile(rf"target(?::(.+?))?(?:\s*<=\s*({_NUM}))?"), "target"),
)
GOAL_HELP = "clearance>=H[mm], clearance<=H[mm], flat<=D[mm], tip(X,Y)[mm] (tol=T), target[:NAME|FILE][<=F]"


def _split_top(text: str) -> list[str]:
    """Split on commas outside parentheses (``tip(15,5)mm`` is one item)."""
    parts, depth, cur = [], 0, ""
    for ch in text:
        depth += (ch == "(") - (ch == ")")
        if ch == "," and depth == 0:
            parts.append(cur)
            cur = ""
        else:
            cur += ch
    parts.append(cur)
    return [p.strip() for p in parts]


def _quantity(text: str, units: dict[str, float], what: str) -> float:
    m = re.fullmatch(rf"\s*({_NUM})\s*([A-Za-z]*)\s*", text)
    if not m or (m.group(2) and m.group(2) not in units):
        raise ValueError(f"{what}: expected a number in {'/'.join(u for u in units if u)}, got {text!r}")
    v = float(m.group(1)) * units.get(m.group(2), 1.0)
    if not math.isfinite(v):
        raise ValueError(f"{what}: expected a finite number, got {text!r}")
    return v


def _goal(text: str, tol_mm: float | None, default_target: str | None) -> Goal:
    for rx, kind in _GOALS:
        m = rx.fullmatch(text.strip())
        if not m:
            continue
        if kind == "clearance":
            return Goal(clearance_min_mm=float(m.group(1)))
        if kind == "clearance_max":
            return Goal(clearance_max_mm=float(m.group(1)))
        if kind == "flat":
            return Goal(flat_max_mm=float(m.group(1)))
        if kind == "tip":
            return Goal(tip_mm=(float(m.group(1)), float(m.group(2))), tip_tolerance_mm=tol_mm)
        name = m.group(1) or default_target
        if not name:
            raise ValueError("goal=target needs a name (target:NAME) when the design has no TARGET")
        return Goal(target=name.strip(), max_fitness=None if m.group(2) is None else float(m.group(2)))
    raise ValueError(f"goal: expected {GOAL_HELP}, got {text!r}")


def parse_state(spec: str, option: str = "--state", default_target: str | None = None) -> State:
    """One ``--state`` value -> State; StatesError ``--state 'spec': what is wrong``."""
    try:
        items: dict[str, str] = {}
        for part in _split_top(spec):
            key, sep, value = part.partition("=")
            key = key.strip().lower()
            if not sep or not key:
                raise ValueError(f"expected key=value items, got {part!r}")
            if key not in ("field", "angle", "goal", "weight", "name", "tol"):
                raise ValueError(f"unknown key {key!r} (allowed: field, angle, goal, weight, name, tol)")
            if key in items:
                raise ValueError(f"{key} is given twice")
            items[key] = value.strip()
        for need in ("field", "goal"):
            if need not in items:
                raise ValueError(f"{need}= is required")
        b = _quantity(items["field"], {"": 1.0, "mT": 1.0, "T": 1000.0}, "field")
        ang = _quantity(items.get("angle", "90"), {"": 1.0, "deg": 1.0}, "angle")
        w = _quantity(items.get("weight", "1"), {"": 1.0}, "weight")
        tol = _quantity(items["tol"], {"": 1.0, "mm": 1.0}, "tol") if "tol" in items else None
        goal = _goal(items["goal"], tol, default_target)
        if tol is not None and goal.kind != "tip":
            raise ValueError("tol= applies to a tip goal only")
        return State(field_mT=b, angle_deg=ang, goal=goal, weight=w, name=items.get("name") or None)
    except ValueError as exc:
        raise StatesError(f"{option} {spec!r}: {exc}") from None


__all__ = [
    "DEFAULT_TIP_TOLERANCE_MM",
    "GOAL_HELP",
    "Goal",
    "State",
    "StatesError",
    "StatesFile",
    "load_states",
    "parse_state",
    "states_to_yaml",
]
