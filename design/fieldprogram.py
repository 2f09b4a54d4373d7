"""Field programs: the applied field as a time series of (signed) magnitude and angle.

A FieldProgram is a list of breakpoints (t_s, field_mT, angle_deg), times strictly increasing,
joined linearly (``interpolation: linear``) or held until the next breakpoint (``step``: an ideal
square wave). Before the first breakpoint the first value holds, after the last the last. The
magnitude is *signed*: the field vector is field_mT * (cos angle, sin angle), so an alternating
+-B field (paper Fig. 7e) crosses zero linearly during its rise instead of flipping the angle.
File format, shorthands and conventions: docs/dynamics.md.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml

from design.fileio import read_input_text, write_atomic
from design.limits import MAX_FIELD_PROGRAM_BYTES

FORMAT = "voxfab-field-program"
FORMAT_VERSION = 1
MAX_FIELD_MT = 10_000.0  # 10 T: beyond any actuation magnet, as the design file's limit
Interpolation = Literal["linear", "step"]
INTERPOLATIONS = ("linear", "step")
DEFAULT_ANGLE_DEG = 90.0


class FieldProgramError(ValueError):
    """A field program is malformed; the message names the field (key) and the offending value."""


def _number(name: str, value: Any, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise FieldProgramError(f"field program: {name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise FieldProgramError(f"field program: {name} must be finite, got {value!r}")
    if positive and v <= 0:
        raise FieldProgramError(f"field program: {name} must be > 0, got {value!r}")
    if nonneg and v < 0:
        raise FieldProgramError(f"field program: {name} must be >= 0, got {value!r}")
    return v


@dataclass(frozen=True)
class FieldProgram:
    """Breakpoints of the applied field; immutable, validated on construction."""

    times_s: tuple[float, ...]
    field_mT: tuple[float, ...]  # signed: the vector is field_mT * (cos angle, sin angle)
    angle_deg: tuple[float, ...]
    interpolation: Interpolation = "linear"
    period_s: float | None = None  # the period of a periodic program (per-cycle measures use it)
    name: str = "field"

    def __post_init__(self) -> None:
        n = len(self.times_s)
        if n < 1:
            raise FieldProgramError("field program: times_s needs at least one breakpoint, got none")
        for key in ("field_mT", "angle_deg"):
            if len(getattr(self, key)) != n:
                raise FieldProgramError(
                    f"field program: {key} has {len(getattr(self, key))} values but times_s has {n}"
                )
        ts = [_number(f"times_s[{i}]", t, nonneg=True) for i, t in enumerate(self.times_s)]
        for i in range(1, n):
            if ts[i] <= ts[i - 1]:
                raise FieldProgramError(
                    f"field program: times_s must increase strictly, got times_s[{i}] = {ts[i]!r} "
                    f"after {ts[i - 1]!r}"
                )
        bs = [_number(f"field_mT[{i}]", b) for i, b in enumerate(self.field_mT)]
        for i, b in enumerate(bs):
            if abs(b) > MAX_FIELD_MT:
                raise FieldProgramError(f"field program: field_mT[{i}] = {b!r} exceeds +-{MAX_FIELD_MT:g} mT")
        ang = [_number(f"angle_deg[{i}]", a) for i, a in enumerate(self.angle_deg)]
        if self.interpolation not in INTERPOLATIONS:
            raise FieldProgramError(
                f"field program: interpolation must be one of {', '.join(INTERPOLATIONS)}, "
                f"got {self.interpolation!r}"
            )
        if self.period_s is not None:
            object.__setattr__(self, "period_s", _number("period_s", self.period_s, positive=True))
        if not isinstance(self.name, str):
            raise FieldProgramError(f"field program: name must be a string, got {self.name!r}")
        object.__setattr__(self, "times_s", tuple(ts))
        object.__setattr__(self, "field_mT", tuple(bs))
        object.__setattr__(self, "angle_deg", tuple(ang))

    @property
    def duration_s(self) -> float:
        """Time of the last breakpoint (the program holds its last value after it)."""
        return self.times_s[-1]

    @property
    def peak_mT(self) -> float:
        """Largest |field| the program reaches (at a breakpoint, by linearity)."""
        return max(abs(b) for b in self.field_mT)

    @cached_property
    def _arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.asarray(self.times_s), np.asarray(self.field_mT), np.asarray(self.angle_deg)

    def field_at(self, t_s: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(signed magnitude in mT, angle in deg) at time(s) t_s; a scalar in gives 0-d arrays out."""
        t = np.asarray(t_s, dtype=float)
        ts, b, a = self._arrays
        if self.interpolation == "linear":
            return np.interp(t, ts, b), np.interp(t, ts, a)
        i = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, ts.size - 1)
        return b[i], a[i]

    def vector_mT(self, t_s: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Field components (Bx, By) in mT at time(s) t_s."""
        b, a = self.field_at(t_s)
        rad = np.radians(a)
        return b * np.cos(rad), b * np.sin(rad)

    def then_hold(self, hold_s: float) -> FieldProgram:
        """This program with its last value held for hold_s more seconds (one more breakpoint)."""
        h = _number("hold", hold_s, positive=True)
        return FieldProgram(
            self.times_s + (self.times_s[-1] + h,),
            self.field_mT + (self.field_mT[-1],),
            self.angle_deg + (self.angle_deg[-1],),
            self.interpolation,
            self.period_s,
            self.name,
        )


# --- constructors ---------------------------------------------------------------------------------


def ramp(
    field_mT: float, ramp_s: float, *, hold_s: float = 0.0, angle_deg: float = DEFAULT_ANGLE_DEG
) -> FieldProgram:
    """0 -> field_mT linearly over ramp_s, then held for hold_s (0: no hold breakpoint)."""
    b = _number("B", field_mT)
    t = _number("t", ramp_s, positive=True)
    h = _number("hold", hold_s, nonneg=True)
    a = _number("angle", angle_deg)
    ts, bs = [0.0, t], [0.0, b]
    if h > 0:
        ts.append(t + h)
        bs.append(b)
    return FieldProgram(tuple(ts), tuple(bs), (a,) * len(ts), name="ramp")


def triangle(
    field_mT: float, period_s: float, cycles: int, *, angle_deg: float = DEFAULT_ANGLE_DEG
) -> FieldProgram:
    """A periodic triangle 0 -> B -> 0, ``cycles`` times (the inchworm's drive, paper Fig. 6e)."""
    b = _number("B", field_mT)
    p = _number("period", period_s, positive=True)
    n = _cycles(cycles)
    a = _number("angle", angle_deg)
    ts = tuple(0.5 * p * k for k in range(2 * n + 1))
    bs = tuple(b if k % 2 else 0.0 for k in range(2 * n + 1))
    return FieldProgram(ts, bs, (a,) * len(ts), period_s=p, name="triangle")


def square(
    field_mT: float,
    period_s: float,
    cycles: int,
    *,
    rise_s: float = 0.0,
    angle_deg: float = DEFAULT_ANGLE_DEG,
) -> FieldProgram:
    """Alternating +B (first half period) / -B (second half), ``cycles`` times, then 0 (paper Fig. 7e).

    Each transition (0 -> +B at t = 0, the switches at every half period, -B -> 0 at the end) starts
    at its nominal time and takes rise_s; rise_s = 0 (or below 1e-9 period) gives an ideal square wave
    (step interpolation)."""
    b = _number("B", field_mT)
    p = _number("period", period_s, positive=True)
    n = _cycles(cycles)
    r = _number("rise", rise_s, nonneg=True)
    a = _number("angle", angle_deg)
    if r >= 0.5 * p:
        raise FieldProgramError(
            f"field program: rise must be shorter than half the period {0.5 * p:g} s, got {r!r}"
        )
    switches = [0.5 * p * k for k in range(2 * n + 1)]  # the level after switch k: +B, -B, ..., then 0
    levels = [b if k % 2 == 0 else -b for k in range(2 * n)] + [0.0]
    if r < 1e-9 * p:  # below the times' resolution: an ideal square wave
        ts, bs = switches, levels
        interp: Interpolation = "step"
    else:
        ts, bs, prev = [], [], 0.0
        for t, lv in zip(switches, levels):
            if ts:
                ts.append(t)
                bs.append(prev)
            else:
                ts.append(t)
                bs.append(0.0)
            ts.append(t + r)
            bs.append(lv)
            prev = lv
        interp = "linear"
    return FieldProgram(tuple(ts), tuple(bs), (a,) * len(ts), interpolation=interp, period_s=p, name="square")


def _cycles(value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise FieldProgramError(f"field program: cycles must be a positive integer, got {value!r}")
    return int(value)


# --- shorthand ------------------------------------------------------------------------------------

_UNITS = {  # key -> {suffix: factor to the key's unit}
    "B": {"mt": 1.0, "t": 1e3, "": 1.0},
    "t": {"s": 1.0, "ms": 1e-3, "": 1.0},
    "hold": {"s": 1.0, "ms": 1e-3, "": 1.0},
    "period": {"s": 1.0, "ms": 1e-3, "": 1.0},
    "rise": {"s": 1.0, "ms": 1e-3, "": 1.0},
    "angle": {"deg": 1.0, "": 1.0},
    "cycles": {"": 1.0},
}
_UNIT_NAMES = {"mt": "mT", "t": "T", "s": "s", "ms": "ms", "deg": "deg"}
_SHAPES = {
    "ramp": ({"B", "t"}, {"hold", "angle"}),
    "triangle": ({"B", "period", "cycles"}, {"angle"}),
    "square": ({"B", "period", "cycles"}, {"rise", "angle"}),
}
_VALUE = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([A-Za-z]*)\s*$")


def parse_shorthand(text: str) -> FieldProgram:
    """A program from a CLI shorthand, e.g. "triangle:B=150mT,period=2s,cycles=3",
    "square:B=75mT,period=1s,cycles=4,rise=0.05s", "ramp:B=40mT,t=2s[,hold=1s][,angle=90deg]"."""
    if not isinstance(text, str):
        raise FieldProgramError(f"field program: shorthand must be a string, got {text!r}")
    shape, sep, rest = text.strip().partition(":")
    if shape not in _SHAPES:
        raise FieldProgramError(
            f"field program: unknown shape {shape!r} in {text!r} (expected one of {', '.join(_SHAPES)})"
        )
    required, optional = _SHAPES[shape]
    values: dict[str, float] = {}
    for item in filter(None, (s.strip() for s in rest.split(","))) if sep else ():
        key, eq, raw = item.partition("=")
        key = key.strip()
        if not eq:
            raise FieldProgramError(f"field program: {shape}: expected key=value, got {item!r}")
        if key not in required | optional:
            allowed = ", ".join(sorted(required | optional))
            raise FieldProgramError(f"field program: {shape}: unknown key {key!r} (allowed: {allowed})")
        if key in values:
            raise FieldProgramError(f"field program: {shape}: key {key!r} given twice")
        values[key] = _shorthand_value(shape, key, raw)
    missing = sorted(required - values.keys())
    if missing:
        raise FieldProgramError(f"field program: {shape}: missing {', '.join(missing)} in {text!r}")
    angle = values.get("angle", DEFAULT_ANGLE_DEG)
    if shape == "ramp":
        return ramp(values["B"], values["t"], hold_s=values.get("hold", 0.0), angle_deg=angle)
    cycles = values["cycles"]
    if cycles != int(cycles):
        raise FieldProgramError(f"field program: {shape}: cycles must be a positive integer, got {cycles!r}")
    if shape == "triangle":
        return triangle(values["B"], values["period"], int(cycles), angle_deg=angle)
    return square(values["B"], values["period"], int(cycles), rise_s=values.get("rise", 0.0), angle_deg=angle)


def _shorthand_value(shape: str, key: str, raw: str) -> float:
    m = _VALUE.match(raw)
    unit = m.group(2).lower() if m else ""
    if not m or unit not in _UNITS[key]:
        units = ", ".join(_UNIT_NAMES[u] for u in _UNITS[key] if u) or "none"
        raise FieldProgramError(
            f"field program: {shape}: {key} must be a number (units: {units}), got {raw!r}"
        )
    return float(m.group(1)) * _UNITS[key][unit]


# --- file format ----------------------------------------------------------------------------------


def program_to_dict(program: FieldProgram) -> dict[str, Any]:
    return {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "name": program.name,
        "interpolation": program.interpolation,
        "period_s": program.period_s,
        "times_s": list(program.times_s),
        "field_mT": list(program.field_mT),
        "angle_deg": list(program.angle_deg),
    }


def program_from_dict(data: Any, where: str = "<field program>") -> FieldProgram:
    """Validate a parsed YAML mapping; FieldProgramError names ``where`` and the key."""
    if not isinstance(data, dict):
        raise FieldProgramError(f"{where}: expected a mapping, got {type(data).__name__}")
    keys = set(program_to_dict(FieldProgram((0.0,), (0.0,), (0.0,))))
    unknown = sorted(str(k) for k in data if k not in keys)
    if unknown:
        raise FieldProgramError(f"{where}: unknown key {unknown[0]!r}")
    if data.get("format", FORMAT) != FORMAT:
        raise FieldProgramError(f"{where}: format must be {FORMAT!r}, got {data.get('format')!r}")
    if data.get("version", FORMAT_VERSION) != FORMAT_VERSION:
        raise FieldProgramError(f"{where}: version must be {FORMAT_VERSION}, got {data.get('version')!r}")
    cols = {}
    for key in ("times_s", "field_mT", "angle_deg"):
        v = data.get(key)
        if not isinstance(v, list):
            raise FieldProgramError(f"{where}: {key} must be a list of numbers, got {v!r}")
        cols[key] = tuple(v)
    try:
        return FieldProgram(
            cols["times_s"],
            cols["field_mT"],
            cols["angle_deg"],
            interpolation=data.get("interpolation", "linear"),
            period_s=data.get("period_s"),
            name=data.get("name", "field"),
        )
    except FieldProgramError as exc:
        raise FieldProgramError(f"{where}: {str(exc).removeprefix('field program: ')}") from None


def program_to_yaml(program: FieldProgram) -> str:
    header = "# voxfab field program (format: docs/dynamics.md)\n"
    return header + yaml.safe_dump(program_to_dict(program), sort_keys=False, default_flow_style=None)


def save_program(program: FieldProgram, path: str | Path) -> None:
    """Write the program atomically (temp file + rename)."""
    write_atomic(path, program_to_yaml(program))


def load_program(path: str | Path) -> FieldProgram:
    """Read and validate a field program file; FieldProgramError names the file and the key."""
    path = Path(path)
    try:  # a regular file of at most MAX_FIELD_PROGRAM_BYTES (design/limits.py)
        text = read_input_text(path, "a field program", MAX_FIELD_PROGRAM_BYTES, FieldProgramError)
    except FileNotFoundError:
        raise FieldProgramError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FieldProgramError(f"{path}: cannot read: {exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError:
        raise FieldProgramError(f"{path}: not valid YAML") from None
    return program_from_dict(data, str(path))


def resolve_program(spec: str) -> FieldProgram:
    """A CLI --field argument: a shorthand "shape:key=value,..." if it names a shape, else a file."""
    shape = spec.strip().partition(":")[0]
    if shape in _SHAPES:
        return parse_shorthand(spec)
    return load_program(spec)


# --- plot -----------------------------------------------------------------------------------------


def plot_program(
    program: FieldProgram, path: str | Path, *, samples: int = 2000, title: str | None = None
) -> None:
    """PNG of the signed magnitude (mT) and the angle (deg) against time, written atomically."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    t_end = program.duration_s if program.duration_s > 0 else 1.0
    t = np.linspace(0.0, t_end, samples)
    t = np.union1d(t, np.asarray(program.times_s))
    if program.interpolation == "step":  # draw the jumps as vertical edges
        t = np.union1d(t, np.asarray(program.times_s[1:]) - 1e-9 * t_end)
    b, a = program.field_at(t)
    fig = Figure(figsize=(7.0, 4.2))
    ax_b, ax_a = fig.subplots(2, 1, sharex=True)
    ax_b.plot(t, b, color="tab:blue")
    ax_b.axhline(0.0, color="0.7", lw=0.8)
    ax_b.set_ylabel("field (mT)")
    ax_a.plot(t, a, color="tab:orange")
    ax_a.set_ylabel("angle (deg)")
    ax_a.set_xlabel("time (s)")
    ax_b.set_title(title or f"field program: {program.name}")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    write_atomic(path, buf.getvalue())


def sample(program: FieldProgram, times_s: Sequence[float]) -> np.ndarray:
    """(n, 3) array of (t_s, field_mT, angle_deg) at the given times (for tables and JSON)."""
    t = np.asarray(times_s, dtype=float)
    b, a = program.field_at(t)
    return np.stack([t, b, a], axis=1)


__all__ = [
    "FieldProgram",
    "FieldProgramError",
    "load_program",
    "parse_shorthand",
    "plot_program",
    "program_from_dict",
    "program_to_dict",
    "program_to_yaml",
    "ramp",
    "resolve_program",
    "sample",
    "save_program",
    "square",
    "triangle",
]
