"""Target centrelines: the paper's shapes by name, and user curves from CSV or YAML files.

Every target is a planar curve in the beam frame: it starts at the clamped root (0, 0) tangent to +X
(the undeformed beam direction) and is sampled uniformly along its arc length, so sample i sits at
arc length s_i = i * length / (K - 1). The paper's targets are built with exactly the beam's length L;
a user curve keeps its own length, and a mismatch with the beam is reported as a warning.

The paper's shapes (paper Figs. 4-7; the paper shows them only as pictures, so these are our
documented choices). Each is scaled so that its arc length is L. With u in [0, 1] and X the
horizontal extent that gives arc length L:

- ``quarter_circle``: arc of radius R = 2L/pi bending up (counter-clockwise):
  x = R sin(s/R), y = R (1 - cos(s/R)); the tip points straight up. Paper: 40 mT upward.
- ``half_circle``: arc of radius R = L/pi: same formula, the tip points back along -X. 35 mT, with
  the field along -X (180 deg), where the tip must point: at 90 deg the best 10 x 3 design found
  reaches only ~10 % RMS/L, at 180 deg under 1 %.
- ``parabola``: y = x^2 / X for x in [0, X]: the tip sits at (X, X), tip slope 2 (63.4 deg). 20 mT.
- ``cosine``: one full period of a raised cosine, y = X/(4 pi) (1 - cos(2 pi x/X)): rises to a crest
  of height X/(2 pi) at x = X/2 and comes back down to y = 0 tangent to +X; peak slope 1/2. 30 mT.
- ``inchworm_half``: the right half of the inchworm body in its own frame: root = the mid-plane of the
  arch (horizontal tangent), descending as a half raised cosine over the first 60 % of the horizontal
  extent, y = -(H/2)(1 - cos(pi x / a)) with a = 0.6 X and H = 2a/pi (peak slope 1, 45 deg), then a
  flat foot y = -H to the end (roller support). 25 mm beam, 70 mT.
- ``dog_front``: the trot front leg, parabolic: y = 0.5 x^2 / X (tip slope 1, 45 deg). 20 mm beam,
  6 voxels x 2 layers, 75 mT.
- ``dog_rear``: the trot rear leg, sigmoidal (a smooth step, tangent to +X at both ends):
  y = (X/4)(x/X - sin(2 pi x/X)/(2 pi)): a step of height X/4, peak slope 1/2. 20 mm beam, 75 mT.

All other fields are at 90 deg (perpendicular to the undeformed beam, "upward") in the beam frame;
for the dog legs, which hang down from the body in a horizontal field, that is the same geometry.
"""

from __future__ import annotations

import csv
import math
import re
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from design.fileio import read_input_text
from design.limits import MAX_CURVE_FILE_BYTES, MAX_CURVE_POINTS

DEFAULT_SAMPLES = 401  # target samples along the arc (fitness interpolates between them)
LENGTH_TOLERANCE = (
    0.01  # relative length mismatch above which a target is flagged (and matched by closest point)
)
MIN_LENGTH_MM = 1e-6  # a curve shorter than this has no usable shape
# A converged shape's closest-point fitness is at most 1 + T/L (every point of either curve is within
# its own length of the root); it must stay below the non-converged marker (10), so a target longer
# than this many beam lengths is refused (it is a unit slip, e.g. a curve in um for a mm beam).
MAX_LENGTH_RATIO = 8.0
_DENSE = 20001  # dense evaluation of y = f(x) shapes before arc-length resampling


class TargetError(ValueError):
    """An unknown target name or an unreadable / malformed curve file; the message names it."""


class TargetWarning(UserWarning):
    """A target is usable but suspicious (its length differs from the beam's, it was moved to the root)."""


@dataclass(frozen=True)
class PaperCase:
    """The paper's conditions for one target: beam, layers, field (used as CLI defaults)."""

    length_mm: float
    voxel_length_mm: float
    layers: int
    field_mT: float
    field_angle_deg: float = 90.0
    boundary: str = "cantilever"
    figure: str = ""

    @property
    def voxels(self) -> int:
        return int(round(self.length_mm / self.voxel_length_mm))


PAPER_CASES: dict[str, PaperCase] = {
    "quarter_circle": PaperCase(50.0, 5.0, 3, 40.0, 90.0, figure="Fig. 4"),
    "parabola": PaperCase(50.0, 5.0, 3, 20.0, 90.0, figure="Fig. 5a,d,g"),
    "cosine": PaperCase(50.0, 5.0, 3, 30.0, 90.0, figure="Fig. 5b,e,h"),
    "half_circle": PaperCase(50.0, 5.0, 3, 35.0, 180.0, figure="Fig. 5c,f,i"),
    "inchworm_half": PaperCase(25.0, 5.0, 3, 70.0, 90.0, boundary="inchworm_half", figure="Fig. 6"),
    "dog_front": PaperCase(20.0, 20.0 / 6.0, 2, 75.0, 90.0, figure="Fig. 7"),
    "dog_rear": PaperCase(20.0, 20.0 / 6.0, 2, 75.0, 90.0, figure="Fig. 7"),
}


@dataclass(frozen=True)
class Target:
    """A target centreline sampled uniformly along its arc length (mm, beam frame, root at 0,0)."""

    name: str
    x_mm: np.ndarray  # (K,)
    y_mm: np.ndarray  # (K,)
    length_mm: float  # arc length of the curve
    formula: str = ""
    spec: dict[str, Any] = field(default_factory=dict)  # what the design file stores as `target`
    warnings: tuple[str, ...] = ()

    @property
    def s_mm(self) -> np.ndarray:
        """Arc length at each sample (uniform)."""
        return np.linspace(0.0, self.length_mm, len(self.x_mm))

    def points_mm(self) -> np.ndarray:
        return np.column_stack([self.x_mm, self.y_mm])

    def at_arc_length(self, s_mm: np.ndarray) -> np.ndarray:
        """Points (len(s), 2) at the given arc lengths, linear between samples (clamped to the ends)."""
        s = np.clip(np.asarray(s_mm, dtype=float), 0.0, self.length_mm)
        grid = self.s_mm
        return np.column_stack([np.interp(s, grid, self.x_mm), np.interp(s, grid, self.y_mm)])


# ----------------------------------------------------------------------------------------------
# Geometry helpers


def resample_by_arc_length(points: np.ndarray, samples: int = DEFAULT_SAMPLES) -> tuple[np.ndarray, float]:
    """Resample a polyline (K, 2) at ``samples`` points uniformly spaced along its length.

    Returns (points (samples, 2), length). Repeated points are dropped; a zero-length curve raises.
    """
    pts = np.asarray(points, dtype=float)
    seg = np.hypot(*np.diff(pts, axis=0).T)
    keep = np.concatenate([[True], seg > 0])
    pts = pts[keep]
    if len(pts) < 2:
        raise TargetError("the curve has no length (fewer than two distinct points)")
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    length = float(cum[-1])
    if length < MIN_LENGTH_MM:
        raise TargetError(f"the curve has no length ({length:.3g} mm)")
    s = np.linspace(0.0, length, samples)
    out = np.column_stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])])
    return out, length


def _graph_shape(f: Callable[[np.ndarray], np.ndarray], length_mm: float, samples: int) -> np.ndarray:
    """Points of y = f(u), u in [0, 1], scaled uniformly so the arc length is ``length_mm``."""
    u = np.linspace(0.0, 1.0, _DENSE)
    pts = np.column_stack([u, f(u)])
    unit, unit_length = resample_by_arc_length(pts, samples)
    return unit * (length_mm / unit_length)


def _arc(radius_mm: float, length_mm: float, samples: int) -> np.ndarray:
    s = np.linspace(0.0, length_mm, samples)
    return np.column_stack([radius_mm * np.sin(s / radius_mm), radius_mm * (1.0 - np.cos(s / radius_mm))])


def _inchworm(u: np.ndarray) -> np.ndarray:
    a = 0.6
    h = 2.0 * a / math.pi
    return np.where(u < a, -0.5 * h * (1.0 - np.cos(math.pi * np.minimum(u, a) / a)), -h)


_SHAPES: dict[str, tuple[str, Callable[[float, int], np.ndarray]]] = {
    "quarter_circle": (
        "arc of radius 2L/pi: x = R sin(s/R), y = R(1 - cos(s/R))",
        lambda L, k: _arc(2.0 * L / math.pi, L, k),
    ),
    "half_circle": (
        "arc of radius L/pi: x = R sin(s/R), y = R(1 - cos(s/R))",
        lambda L, k: _arc(L / math.pi, L, k),
    ),
    "parabola": ("y = x^2 / X, x in [0, X]", lambda L, k: _graph_shape(lambda u: u**2, L, k)),
    "cosine": (
        "y = X/(4 pi) (1 - cos(2 pi x/X)), x in [0, X] (one raised-cosine period)",
        lambda L, k: _graph_shape(lambda u: (1.0 - np.cos(2.0 * math.pi * u)) / (4.0 * math.pi), L, k),
    ),
    "inchworm_half": (
        "y = -(H/2)(1 - cos(pi x/a)) for x < a = 0.6X, H = 2a/pi; then flat y = -H (foot)",
        lambda L, k: _graph_shape(_inchworm, L, k),
    ),
    "dog_front": ("y = x^2 / (2X), x in [0, X]", lambda L, k: _graph_shape(lambda u: 0.5 * u**2, L, k)),
    "dog_rear": (
        "y = (X/4)(x/X - sin(2 pi x/X)/(2 pi)), x in [0, X] (smooth step)",
        lambda L, k: _graph_shape(lambda u: 0.25 * (u - np.sin(2.0 * math.pi * u) / (2.0 * math.pi)), L, k),
    ),
}

PAPER_TARGETS: tuple[str, ...] = tuple(_SHAPES)


def paper_name(name: Any) -> str | None:
    """The paper target ``name`` stands for, '-' and '_' alike (``quarter-circle`` is
    ``quarter_circle``), or None when it names none. Every place that takes a target name asks this."""
    if not isinstance(name, str):
        return None
    key = name.strip().replace("-", "_")
    return key if key in _SHAPES else None


def paper_target(name: str, length_mm: float, samples: int = DEFAULT_SAMPLES) -> Target:
    """The paper's target ``name`` (or its spelling with '-') with arc length ``length_mm`` (see the
    module docstring)."""
    name = paper_name(name) or name
    if name not in _SHAPES:
        raise TargetError(
            f"unknown target {name!r} (known: {', '.join(PAPER_TARGETS)}; or a .csv/.yaml curve file)"
        )
    if not (isinstance(length_mm, (int, float)) and math.isfinite(length_mm) and length_mm > 0):
        raise TargetError(f"target {name}: length_mm must be a positive number, got {length_mm!r}")
    if samples < 2:
        raise TargetError(f"target {name}: samples must be >= 2, got {samples}")
    formula, build = _SHAPES[name]
    pts = build(float(length_mm), samples)
    return Target(name, pts[:, 0].copy(), pts[:, 1].copy(), float(length_mm), formula, {"name": name})


# ----------------------------------------------------------------------------------------------
# User curves


def _parse_csv(path: Path, text: str) -> np.ndarray:
    rows: list[tuple[int, list[str]]] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        if "," in line:
            cells = [c.strip() for c in next(csv.reader([line]))]
        else:  # whitespace- or semicolon-separated exports
            cells = [c for c in re.split(r"[;\s]+", line.strip()) if c]
        rows.append((lineno, cells))
    if not rows:
        raise TargetError(f"{path}: no points")
    xi, yi = 0, 1
    header = [c.lower() for c in rows[0][1]]
    if not _is_number(header[0]):
        for xn, yn in (("x_mm", "y_mm"), ("x", "y")):
            if xn in header and yn in header:
                xi, yi = header.index(xn), header.index(yn)
                break
        else:
            raise TargetError(f"{path}: line {rows[0][0]}: header {rows[0][1]} has no x_mm,y_mm columns")
        rows = rows[1:]
    pts = []
    for lineno, cells in rows:
        if len(cells) <= max(xi, yi):
            raise TargetError(f"{path}: line {lineno}: expected x_mm,y_mm, got {','.join(cells)!r}")
        try:
            pts.append((float(cells[xi]), float(cells[yi])))
        except ValueError:
            raise TargetError(f"{path}: line {lineno}: not a number in {','.join(cells)!r}") from None
    return np.array(pts, dtype=float).reshape(-1, 2)


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _parse_yaml(path: Path, text: str) -> np.ndarray:
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError:
        raise TargetError(f"{path}: not valid YAML") from None
    return points_from_data(data, str(path))


def points_from_data(data: Any, where: str) -> np.ndarray:
    """Points from YAML-like data: a list of [x, y] or a mapping {x_mm: [...], y_mm: [...]}."""
    if isinstance(data, dict):
        if set(data) - {"x_mm", "y_mm"} or not {"x_mm", "y_mm"} <= set(data):
            raise TargetError(f"{where}: expected keys x_mm and y_mm, got {sorted(data)}")
        xs, ys = data["x_mm"], data["y_mm"]
        if not isinstance(xs, list) or not isinstance(ys, list) or len(xs) != len(ys):
            raise TargetError(f"{where}: x_mm and y_mm must be lists of equal length")
        data = list(zip(xs, ys))
    if not isinstance(data, list):
        raise TargetError(f"{where}: expected a list of [x_mm, y_mm] points or {{x_mm: [...], y_mm: [...]}}")
    pts = []
    for i, p in enumerate(data):
        if not (isinstance(p, (list, tuple)) and len(p) == 2):
            raise TargetError(f"{where}: point {i}: expected [x_mm, y_mm], got {p!r}")
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p):
            raise TargetError(f"{where}: point {i}: not a number in {p!r}")
        pts.append((float(p[0]), float(p[1])))
    return np.array(pts, dtype=float).reshape(-1, 2)


def curve_target(
    points_mm: np.ndarray,
    name: str,
    beam_length_mm: float | None = None,
    samples: int = DEFAULT_SAMPLES,
    spec: dict[str, Any] | None = None,
) -> Target:
    """A target from user points (mm): moved so it starts at the root (0,0), resampled by arc length.

    Warns (TargetWarning, and in ``Target.warnings``) when the curve had to be moved, when its start
    is not tangent to +X within 10 deg, and when its length differs from ``beam_length_mm`` by more
    than 1 %.
    """
    pts = np.asarray(points_mm, dtype=float).reshape(-1, 2)
    if len(pts) > MAX_CURVE_POINTS:
        raise TargetError(
            f"{name}: {len(pts):,} points; a target curve may have at most {MAX_CURVE_POINTS:,} "
            f"(it is resampled to {samples}; docs/limits.md)"
        )
    if not np.all(np.isfinite(pts)):
        raise TargetError(f"{name}: points must be finite numbers")
    if len(pts) < 2:
        raise TargetError(f"{name}: need at least two points, got {len(pts)}")
    notes: list[str] = []
    try:
        resampled, length = resample_by_arc_length(pts, samples)
    except TargetError as exc:
        raise TargetError(f"{name}: {exc}") from None
    origin = resampled[0].copy()
    if np.hypot(*origin) > 1e-9 * max(length, 1.0):
        notes.append(
            f"target {name} starts at ({origin[0]:g}, {origin[1]:g}) mm, not at the root (0, 0): moved to the root"
        )
        resampled = resampled - origin
    d = resampled[1] - resampled[0]
    start_deg = math.degrees(math.atan2(d[1], d[0]))
    if abs(start_deg) > 10.0:
        notes.append(
            f"target {name} starts at {start_deg:.1f} deg from +X; a clamped beam starts along +X (0 deg)"
        )
    if beam_length_mm is not None:
        if length > MAX_LENGTH_RATIO * beam_length_mm:
            raise TargetError(
                f"target {name} is {length:.6g} mm long but the beam is {beam_length_mm:.6g} mm: more than "
                f"{MAX_LENGTH_RATIO:g} beam lengths (are the curve's units mm?)"
            )
        rel = (length - beam_length_mm) / beam_length_mm
        if abs(rel) > LENGTH_TOLERANCE:
            notes.append(
                f"target {name} is {length:.3f} mm long but the beam is {beam_length_mm:.3f} mm "
                f"({length - beam_length_mm:+.3f} mm, {100 * rel:+.1f} %): fitness uses closest-point distances"
            )
    for n in notes:
        warnings.warn(n, TargetWarning, stacklevel=3)
    return Target(
        name,
        resampled[:, 0].copy(),
        resampled[:, 1].copy(),
        float(length),
        "user curve (resampled by arc length)",
        spec if spec is not None else {"name": name},
        tuple(notes),
    )


_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


def _check_point_count(path: Path, text: str, suffix: str) -> None:
    """TargetError for more than MAX_CURVE_POINTS points, counted before parsing (parsing a 1 MB YAML
    curve takes seconds): CSV data lines, or half the numbers in a YAML file."""
    if suffix in (".yaml", ".yml"):
        n = len(_NUMBER.findall(text)) // 2
    else:
        n = sum(1 for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")) - 1
    if n > MAX_CURVE_POINTS:
        raise TargetError(
            f"{path}: about {n:,} points; a target curve may have at most {MAX_CURVE_POINTS:,} "
            "(it is resampled to 401; docs/limits.md)"
        )


def load_curve(path: str | Path) -> np.ndarray:
    """Raw points (K, 2) in mm from a CSV (x_mm,y_mm columns, header optional; whitespace- or
    semicolon-separated also read) or YAML file."""
    path = Path(path)
    try:  # a regular file of at most MAX_CURVE_FILE_BYTES: /dev/zero never ends, a FIFO blocks forever
        text = read_input_text(path, "a target curve file", MAX_CURVE_FILE_BYTES, TargetError)
    except FileNotFoundError:
        raise TargetError(f"{path}: no such target file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise TargetError(f"{path}: cannot read target file: {exc}") from None
    suffix = path.suffix.lower()
    _check_point_count(path, text, suffix)
    if suffix == ".csv" or suffix == ".txt":
        pts = _parse_csv(path, text)
    elif suffix in (".yaml", ".yml"):
        pts = _parse_yaml(path, text)
    else:
        raise TargetError(f"{path}: unknown target file type {suffix!r} (use .csv or .yaml)")
    if len(pts) < 2:
        raise TargetError(f"{path}: need at least two points, got {len(pts)}")
    if not np.all(np.isfinite(pts)):
        raise TargetError(f"{path}: points must be finite numbers")
    return pts


def resolve_target(
    spec: str | Path | dict[str, Any],
    beam_length_mm: float | None,
    samples: int = DEFAULT_SAMPLES,
    base_dir: str | Path | None = None,
) -> Target:
    """A target from a paper name, a curve file path, or a design file's ``target`` mapping.

    ``beam_length_mm`` None reads a curve without comparing it with a beam (to learn its length).
    Mappings: ``{name: quarter_circle}``, ``{file: curve.csv}`` (relative to ``base_dir`` when not
    found as given) or ``{file: ..., points_mm: [[x, y], ...]}`` (the points win: self-contained).
    """
    if isinstance(spec, dict):
        if "points_mm" in spec:
            pts = points_from_data(spec["points_mm"], "target.points_mm")
            label = str(spec.get("file") or spec.get("name") or "curve")
            return curve_target(pts, label, beam_length_mm, samples, dict(spec))
        if "file" in spec:
            return _file_target(Path(str(spec["file"])), beam_length_mm, samples, base_dir)
        if "name" in spec:
            return paper_target(str(spec["name"]), beam_length_mm, samples)
        raise TargetError(f"target: expected a 'name', 'file' or 'points_mm' key, got {sorted(spec)}")
    text = str(spec)
    if paper_name(text) is not None:
        return paper_target(text, beam_length_mm, samples)
    p = Path(text)
    if p.suffix.lower() in (".csv", ".txt", ".yaml", ".yml") or p.exists():
        return _file_target(p, beam_length_mm, samples, base_dir)
    raise TargetError(
        f"unknown target {text!r} (known: {', '.join(PAPER_TARGETS)}; or a .csv/.yaml curve file)"
    )


def _file_target(
    path: Path, beam_length_mm: float | None, samples: int, base_dir: str | Path | None
) -> Target:
    if not path.exists() and base_dir is not None and not path.is_absolute():
        alt = Path(base_dir) / path
        if alt.exists():
            path = alt
    pts = load_curve(path)
    spec = {"file": str(path), "points_mm": [[float(x), float(y)] for x, y in pts]}
    return curve_target(pts, str(path), beam_length_mm, samples, spec)


__all__ = [
    "DEFAULT_SAMPLES",
    "LENGTH_TOLERANCE",
    "MAX_LENGTH_RATIO",
    "PAPER_CASES",
    "PAPER_TARGETS",
    "PaperCase",
    "Target",
    "TargetError",
    "TargetWarning",
    "curve_target",
    "load_curve",
    "paper_name",
    "paper_target",
    "points_from_data",
    "resample_by_arc_length",
    "resolve_target",
]
