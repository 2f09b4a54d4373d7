"""Manufacturing tolerances of a beam (layer height, magnetization, field, modulus), the fixed sample
set a robust design is scored over, and the sensitivity record a design file keeps.

Without gravity the cantilever feels these parameters only through the dimensionless load
q = A M B L^2 / (E I) = 12 M B L^2 / (E t^2) (design/rod/problem.py ``q_full``), so every sample is
one scalar load factor f = prod (1 + delta_i)^e_i (e: layer height -2, magnetization +1, field +1,
modulus -1). Syntax, sample set and figures: docs/robust.md.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

# canonical parameter -> exponent of (1 + delta) in the load q; the order fixes the random columns
LOAD_EXPONENTS = {"layer_height": -2, "magnetization": 1, "field": 1, "modulus": -1}
ALIASES = {
    "thickness": "layer_height",
    "m": "magnetization",
    "b": "field",
    "youngs_modulus": "modulus",
    "shear_modulus": "modulus",
    "e": "modulus",
}
REFUSED = {
    "field_angle": "a field-angle change is not a scaled load (each sample would need its own rod problem); "
    "try the angle with voxfab evaluate --field-angle-deg",
    "angle": "a field-angle change is not a scaled load; try voxfab evaluate --field-angle-deg",
    "width": "the load q = 12 M B L^2 / (E t^2) does not depend on the width: no tolerance to design for",
    "poisson": "Poisson's ratio enters only E = 2G(1 + nu) (nu = 0.495): give modulus=PERCENT% instead",
    "length": "the beam length scales the target too: it is not a load tolerance",
    "gravity": "gravity is not a tolerance; gravity itself breaks the load scaling (docs/robust.md)",
    "density": "density matters only with gravity, which --robust does not support",
}
DISTRIBUTIONS = ("uniform", "normal")
Distribution = Literal["uniform", "normal"]
MAX_UNIFORM_PCT = 50.0  # +-50 %: layer height 0.5 t gives q x 4; beyond it is a typo, not a tolerance
NORMAL_CLIP_SIGMA = 3.0  # normal draws are clipped at +-3 sigma, which must stay within +-50 %
CORNER_SIGMA = 2.0  # a normal parameter sits at +-2 sigma in the extreme-load corners
DEFAULT_SAMPLES = 16
MAX_SAMPLES = 256
DEFAULT_SPEC = "layer_height=10%,magnetization=15%,field=5%"  # the tolerances (docs/robust.md)


class ToleranceError(ValueError):
    """A bad --robust string or setting; the message is one line naming the option and the item."""


@dataclass(frozen=True)
class Tolerance:
    """One parameter's relative tolerance: +-``percent`` % uniform, or sigma = ``percent`` % normal."""

    parameter: str
    percent: float
    distribution: Distribution = "uniform"

    @property
    def exponent(self) -> int:
        return LOAD_EXPONENTS[self.parameter]

    @property
    def label(self) -> str:
        """``layer_height=10%`` (uniform) or ``layer_height=10%:normal``: the syntax it was given in."""
        tail = "" if self.distribution == "uniform" else ":normal"
        return f"{self.parameter}={self.percent:g}%{tail}"

    @property
    def plus_minus(self) -> str:
        return f"+-{self.percent:g} %" if self.distribution == "uniform" else f"sigma {self.percent:g} %"


def spec_text(tolerances: tuple[Tolerance, ...]) -> str:
    """The canonical --robust string of ``tolerances`` (parse_tolerances reads it back)."""
    return ",".join(t.label for t in tolerances)


def parse_tolerances(text: Any, option: str = "--robust") -> tuple[Tolerance, ...]:
    """``layer_height=10%,magnetization=15%:normal,...`` (or ``default``) -> tolerances in canonical
    order. Raises ToleranceError naming ``option`` and the item at fault."""
    if not isinstance(text, str) or not text.strip():
        raise ToleranceError(f"{option}: empty; give e.g. {DEFAULT_SPEC}")
    if text.strip().lower() == "default":
        text = DEFAULT_SPEC
    found: dict[str, Tolerance] = {}
    for raw in text.split(","):
        item = raw.strip()
        tol = _parse_item(item, option)
        if tol.parameter in found:
            raise ToleranceError(f"{option}: {tol.parameter} is given twice ({item!r})")
        found[tol.parameter] = tol
    return tuple(found[p] for p in LOAD_EXPONENTS if p in found)


def _parse_item(item: str, option: str) -> Tolerance:
    if "=" not in item:
        raise ToleranceError(f"{option}: {item!r}: expected NAME=PERCENT% (e.g. layer_height=10%)")
    name, _, value = (s.strip() for s in item.partition("="))
    key = name.lower()
    if key in REFUSED:
        raise ToleranceError(f"{option}: {name}: not supported: {REFUSED[key]}")
    key = ALIASES.get(key, key)
    if key not in LOAD_EXPONENTS:
        raise ToleranceError(f"{option}: unknown parameter {name!r} (known: {', '.join(LOAD_EXPONENTS)})")
    number, _, dist = (s.strip() for s in value.partition(":"))
    dist = dist.lower() or "uniform"
    if dist not in DISTRIBUTIONS:
        raise ToleranceError(f"{option}: {item}: distribution must be uniform or normal, got {dist!r}")
    if not number.endswith("%"):
        raise ToleranceError(f"{option}: {item}: give the tolerance in percent, e.g. {key}=10%")
    try:
        pct = float(number[:-1])
    except ValueError:
        raise ToleranceError(f"{option}: {item}: {number!r} is not a percentage") from None
    if not math.isfinite(pct) or pct <= 0:
        raise ToleranceError(f"{option}: {item}: the tolerance must be a positive percentage, got {number}")
    limit = MAX_UNIFORM_PCT if dist == "uniform" else MAX_UNIFORM_PCT / NORMAL_CLIP_SIGMA
    if pct > limit + 1e-12:
        why = "" if dist == "uniform" else f" (draws are clipped at {NORMAL_CLIP_SIGMA:g} sigma, within 50 %)"
        raise ToleranceError(f"{option}: {item}: at most {limit:.4g} % for a {dist} tolerance{why}")
    return Tolerance(key, pct, dist)  # type: ignore[arg-type]


def check_samples(value: Any, option: str = "--robust-samples") -> int:
    """The sample count: an integer in 1..MAX_SAMPLES (1 is the nominal point alone)."""
    if isinstance(value, bool) or not isinstance(value, (int, str, float)):
        raise ToleranceError(f"{option}: expected an integer, got {value!r}")
    try:
        k = int(value) if not isinstance(value, float) or value.is_integer() else None
    except ValueError:
        k = None
    if k is None:
        raise ToleranceError(f"{option}: expected an integer, got {value!r}")
    if not 1 <= k <= MAX_SAMPLES:
        raise ToleranceError(f"{option}: must be within 1..{MAX_SAMPLES}, got {k}")
    return k


@dataclass(frozen=True)
class SampleSet:
    """K tolerance samples, drawn once from a seed (common random numbers: every design of a search is
    scored on the same K): ``deltas`` (K, d) relative deviations, one column per tolerance; row 0 is
    the nominal point, rows 1 and 2 (K >= 3) the lowest- and highest-load corners, the rest drawn."""

    tolerances: tuple[Tolerance, ...]
    deltas: np.ndarray
    kinds: tuple[str, ...]
    seed: int

    @property
    def size(self) -> int:
        return len(self.kinds)

    @property
    def load_factor(self) -> np.ndarray:
        """(K,) q at each sample over the nominal q."""
        return load_factor(self.tolerances, self.deltas)


def load_factor(tolerances: tuple[Tolerance, ...], deltas: np.ndarray) -> np.ndarray:
    """(K,) prod_i (1 + delta_i)^e_i: how much each row of ``deltas`` (K, d) scales the load."""
    d = np.atleast_2d(np.asarray(deltas, float))
    e = np.array([t.exponent for t in tolerances], float)
    return np.prod((1.0 + d) ** e[None, :], axis=1) if len(tolerances) else np.ones(len(d))


def _ndtri(u: np.ndarray) -> np.ndarray:
    from scipy.special import ndtri

    return ndtri(u)


def draw_samples(tolerances: tuple[Tolerance, ...], k: int = DEFAULT_SAMPLES, seed: int = 0) -> SampleSet:
    """The fixed sample set: nominal, the two extreme-load corners (uniform: the ends of each range;
    normal: 2 sigma), then K - 3 draws. One uniform number per draw and parameter, in canonical
    parameter order, from ``numpy.random.default_rng(seed)``; a normal parameter maps it through the
    inverse normal CDF (clipped at 3 sigma), so a seed gives the same set whatever the item order."""
    k = check_samples(k)
    frac = np.array([t.percent / 100.0 for t in tolerances])
    rows = [np.zeros(len(tolerances))]
    kinds = ["nominal"]
    if k >= 3 and tolerances:
        reach = np.array([CORNER_SIGMA if t.distribution == "normal" else 1.0 for t in tolerances]) * frac
        down = -np.sign([t.exponent for t in tolerances]) * reach
        rows += [down, -down]
        kinds += ["lowest load", "highest load"]
    n_draw = k - len(rows)
    u = np.random.default_rng(seed).random((max(n_draw, 0), len(tolerances)))
    draws = np.empty_like(u)
    for j, t in enumerate(tolerances):
        if t.distribution == "uniform":
            draws[:, j] = (2.0 * u[:, j] - 1.0) * frac[j]
        else:
            z = np.clip(_ndtri(np.clip(u[:, j], 1e-12, 1 - 1e-12)), -NORMAL_CLIP_SIGMA, NORMAL_CLIP_SIGMA)
            draws[:, j] = z * frac[j]
    deltas = np.vstack(rows + [draws]) if len(tolerances) else np.zeros((k, 0))
    return SampleSet(tuple(tolerances), deltas[:k], tuple(kinds + ["drawn"] * n_draw)[:k], int(seed))


def realise(design: Any, tolerances: tuple[Tolerance, ...], delta: np.ndarray) -> Any:
    """The design with each toleranced parameter changed by its relative ``delta`` (d,): layer height,
    M (and the M calibration), field magnitude, shear modulus (E is proportional to it). The direct
    check of the load scaling, and the way a sample is solved when the scaling does not hold."""
    b, mat, fld = design.beam, design.material, design.field
    for t, dv in zip(tolerances, np.asarray(delta, float)):
        s = 1.0 + float(dv)
        if t.parameter == "layer_height":
            b = dataclasses.replace(b, layer_height_mm=b.layer_height_mm * s)
        elif t.parameter == "magnetization":
            cal = None if mat.m_calibration is None else tuple((x, y * s) for x, y in mat.m_calibration)
            mat = dataclasses.replace(mat, magnetization_kA_m=mat.magnetization_kA_m * s, m_calibration=cal)
        elif t.parameter == "field":
            fld = dataclasses.replace(fld, magnitude_mT=fld.magnitude_mT * s)
        else:
            mat = dataclasses.replace(mat, shear_modulus_kPa=mat.shear_modulus_kPa * s)
    return dataclasses.replace(design, beam=b, material=mat, field=fld)


# ------------------------------------------------------------------------------------------------
# the record a design file keeps (design.designfile.Design.sensitivity; docs/design-file.md)


@dataclass(frozen=True)
class SensitivityRow:
    """Fitness (RMS/L) with one parameter at its - and + tolerance (sigma for a normal one), the
    others nominal; null where the rod model did not converge."""

    parameter: str
    tolerance_pct: float
    distribution: Distribution
    minus: float | None
    plus: float | None


@dataclass(frozen=True)
class SensitivityRecord:
    """A design's fitness under its tolerances: the one-at-a-time table, and the mean and worst over
    the sample set; ``objective`` is the robust design's (mean or worst), null for a plain design."""

    tolerances: str
    nominal: float | None
    rows: tuple[SensitivityRow, ...]
    samples: int
    seed: int
    mean: float | None
    worst: float | None
    converged_samples: int
    objective: Literal["mean", "worst"] | None = None


__all__ = [
    "DEFAULT_SAMPLES",
    "DEFAULT_SPEC",
    "LOAD_EXPONENTS",
    "SampleSet",
    "SensitivityRecord",
    "SensitivityRow",
    "Tolerance",
    "ToleranceError",
    "check_samples",
    "draw_samples",
    "load_factor",
    "parse_tolerances",
    "realise",
    "spec_text",
]
