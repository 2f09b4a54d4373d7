"""The design file (YAML): the contract between design and fabrication.

Conventions (documented in docs/design-file.md):
- X runs along the undeformed beam from root (x = 0, clamped) to tip (x = L).
- ``levels``: one integer per voxel, root first, in -layers..layers. Level k means the voxel's
  magnetization is |k|/layers * M, pointing along +X (root -> tip) for k > 0 and along -X for k < 0.
  Which print direction makes which sign is the ink calibration of the printer profile, not here.
- The field angle is measured from +X, counter-clockwise (90 deg = "upward").
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import yaml

from design import __version__
from design.fileio import read_yaml, write_atomic
from design.limits import MAX_DESIGN_FILE_BYTES, beam_size_problem
from design.states import State
from design.tolerance import SensitivityRecord
from design.validate import SchemaError, from_dict, to_dict

SCHEMA_VERSION = 1

# Defaults from the paper (Fig. 4h, Methods) and our documented assumptions.
DEFAULT_SHEAR_MODULUS_KPA = 300.5
DEFAULT_POISSON = 0.495
DEFAULT_MAGNETIZATION_KA_M = 70.7  # plateau M-density of one printed filament, voxels >= 5 mm
DEFAULT_WIDTH_MM = 4.8
DEFAULT_LAYER_HEIGHT_MM = 0.3  # ASSUMPTION: the paper gives no layer height (410 um nozzle)
# Paper Fig. 4h: measured M-density against voxel length (1 mm: 40.8 kA/m; >= 5 mm: 70.7 kA/m).
PAPER_M_CALIBRATION = ((1.0, 40.8), (5.0, 70.7), (10.0, 70.7))
# ASSUMPTION (the paper gives no density): 20 vol% NdFeB (paper, Methods; ~7600 kg/m^3) in the
# SE1700 / Ecoflex 00-30 matrix (~1070 kg/m^3): 0.2 x 7600 + 0.8 x 1070 ~ 2400 kg/m^3. Used for the
# inchworm's weight on the ground when material.density_kg_m3 is not set.
DEFAULT_INK_DENSITY_KG_M3 = 2400.0
# The inchworm half model's foot: "ground" (weight, one-sided contact everywhere, physical) or
# "roller" (the paper's FEM boundary condition: the foot pinned to the ground line, no weight).
SUPPORTS = ("ground", "roller")
DEFAULT_INCHWORM_SUPPORT = "ground"
MAX_FIELD_MT = 10_000.0  # 10 T: beyond any actuation magnet; larger is a typo (and overflows the model)


class DesignFileError(SchemaError):
    """A design file is unreadable or breaks the schema; the message names file and key."""


@dataclass(frozen=True)
class Beam:
    """Beam geometry: length, width, number of layers and their height, voxel length (all mm)."""

    length_mm: float
    voxel_length_mm: float
    layers: int
    width_mm: float = DEFAULT_WIDTH_MM
    layer_height_mm: float = DEFAULT_LAYER_HEIGHT_MM

    def __post_init__(self) -> None:
        for name in ("length_mm", "voxel_length_mm", "width_mm", "layer_height_mm"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        if not isinstance(self.layers, int) or self.layers < 1:
            raise ValueError(f"layers must be a positive integer, got {self.layers!r}")
        m = self.length_mm / self.voxel_length_mm
        if abs(m - round(m)) > 1e-6 or round(m) < 1:
            raise ValueError(
                f"length_mm {self.length_mm} is not a whole number of voxels of {self.voxel_length_mm} mm"
            )

    @property
    def voxels(self) -> int:
        return int(round(self.length_mm / self.voxel_length_mm))

    @property
    def thickness_mm(self) -> float:
        return self.layers * self.layer_height_mm


@dataclass(frozen=True)
class Material:
    """Elastic and magnetic properties; E from G and nu (uniaxial by default, plane strain optional)."""

    shear_modulus_kPa: float = DEFAULT_SHEAR_MODULUS_KPA
    poisson: float = DEFAULT_POISSON
    stiffness: Literal["uniaxial", "plane_strain"] = "uniaxial"
    magnetization_kA_m: float = DEFAULT_MAGNETIZATION_KA_M
    # Optional M-density calibration against voxel length: ((voxel_length_mm, M_kA_m), ...);
    # when given, M is interpolated at the beam's voxel length (paper Fig. 4h).
    m_calibration: tuple[tuple[float, float], ...] | None = None
    density_kg_m3: float | None = None  # gravity's; the inchworm on the ground: default 2400 (assumed)
    gravity: bool = False

    def __post_init__(self) -> None:
        if not self.shear_modulus_kPa > 0:
            raise ValueError(f"shear_modulus_kPa must be positive, got {self.shear_modulus_kPa}")
        if not -1.0 < self.poisson < 0.5:
            raise ValueError(f"poisson must be in (-1, 0.5), got {self.poisson}")
        if not self.magnetization_kA_m > 0:
            raise ValueError(f"magnetization_kA_m must be positive, got {self.magnetization_kA_m}")
        if self.m_calibration is not None:
            xs = [p[0] for p in self.m_calibration]
            if (
                len(xs) < 1
                or any(b <= a for a, b in zip(xs, xs[1:]))
                or any(p[1] <= 0 for p in self.m_calibration)
            ):
                raise ValueError(
                    "m_calibration must be (voxel_length_mm, M_kA_m) pairs, increasing, positive"
                )

    def youngs_modulus_Pa(self) -> float:
        e = 2.0 * self.shear_modulus_kPa * 1e3 * (1.0 + self.poisson)
        return e / (1.0 - self.poisson**2) if self.stiffness == "plane_strain" else e

    def magnetization_A_m(self, voxel_length_mm: float) -> float:
        """M of one filament (A/m), from the calibration at this voxel length when one is given."""
        if self.m_calibration is None:
            return self.magnetization_kA_m * 1e3
        import numpy as np

        xs, ys = zip(*self.m_calibration)
        return float(np.interp(voxel_length_mm, xs, ys)) * 1e3


@dataclass(frozen=True)
class Field:
    """Uniform applied field: magnitude (mT) and angle from +X, counter-clockwise (deg)."""

    magnitude_mT: float
    angle_deg: float = 90.0

    def __post_init__(self) -> None:
        if not 0 <= self.magnitude_mT <= MAX_FIELD_MT:
            raise ValueError(f"magnitude_mT must be in 0..{MAX_FIELD_MT:g}, got {self.magnitude_mT}")


@dataclass(frozen=True)
class MaterialRef:
    """Which material file a design was made with: its name and the sha256 of its values
    (design.materialfile.material_sha256), so a design says which ink it is for."""

    name: str
    sha256: str

    def __post_init__(self) -> None:
        if not (len(self.sha256) == 64 and all(c in "0123456789abcdef" for c in self.sha256)):
            raise ValueError(f"sha256 must be 64 lowercase hex digits, got {self.sha256!r}")


@dataclass(frozen=True)
class Design:
    """A complete design: what to print (beam, levels) and what it should do (field, target)."""

    beam: Beam
    levels: tuple[int, ...]
    field: Field
    material: Material = dataclasses.field(default_factory=Material)
    boundary: Literal["cantilever", "inchworm_half"] = "cantilever"
    # inchworm_half only: how the foot meets the ground; null = DEFAULT_INCHWORM_SUPPORT
    support: Literal["ground", "roller"] | None = None
    name: str = "beam"
    target: dict[str, Any] | None = None  # e.g. {name: quarter_circle} or {file: curve.csv}
    fitness: float | None = None  # RMS centreline distance / L at the design field
    converged: bool | None = None
    method: str | None = None  # ea | exhaustive | manual
    seed: int | None = None
    search: dict[str, Any] | None = None  # generations, population, evaluations, wall_s ...
    tool_version: str = __version__
    schema_version: int = SCHEMA_VERSION
    # a multi-state design (docs/multistate.md): each state's field, goal, weight and result; None
    # (a one-state design, as every file before it) is not written, so such a file is today's
    states: tuple[State, ...] | None = None
    # the material file the design was made with (None: the material block alone; not written)
    material_file: MaterialRef | None = None
    # with material.gravity: gravity along -Y ("down", also when None) or +Y ("up": the beam upside
    # down); the rod model has -Y only, "up" is solved mirrored (design/inputs.py). None: not written
    gravity_direction: Literal["down", "up"] | None = None
    # the fitness under the tolerances (docs/design-file.md, docs/robust.md); None is not written
    sensitivity: SensitivityRecord | None = None

    def __post_init__(self) -> None:
        if len(self.levels) != self.beam.voxels:
            raise ValueError(
                f"levels has {len(self.levels)} entries but the beam has {self.beam.voxels} voxels "
                f"({self.beam.length_mm} mm / {self.beam.voxel_length_mm} mm)"
            )
        n = self.beam.layers
        for i, lv in enumerate(self.levels):
            if not -n <= lv <= n:
                raise ValueError(f"levels[{i}] = {lv} is out of range -{n}..{n} for {n} layers")
        if self.support is not None and self.boundary != "inchworm_half":
            raise ValueError(f"support {self.support!r} applies to boundary inchworm_half only (set it null)")
        if self.schema_version != SCHEMA_VERSION:
            raise ValueError(
                f"schema_version {self.schema_version} is not supported (expected {SCHEMA_VERSION})"
            )
        if self.gravity_direction is not None and not self.material.gravity:
            raise ValueError("gravity_direction applies with material.gravity true only (set it null)")


def support_of(design: Design) -> str | None:
    """The inchworm's support in effect (the design's, else the default); None for a cantilever."""
    if design.boundary != "inchworm_half":
        return None
    return design.support or DEFAULT_INCHWORM_SUPPORT


def design_from_dict(data: Any, where: str = "<design>") -> Design:
    try:
        return from_dict(Design, data, where)
    except DesignFileError:
        raise
    except SchemaError as exc:
        raise DesignFileError(str(exc)) from None


def load_design(path: str | Path) -> Design:
    """Read and validate a design file; raises DesignFileError naming the file and the key."""
    path = Path(path)  # a regular file of at most MAX_DESIGN_FILE_BYTES (a device or FIFO: never ends)
    data, _ = read_yaml(path, "a design file", MAX_DESIGN_FILE_BYTES, DesignFileError)
    design = design_from_dict(data, str(path))
    too_big = beam_size_problem(design.beam.voxels, design.beam.layers)
    if too_big is not None:  # before any model or compiler allocates for it
        raise DesignFileError(f"{path}: beam: {too_big}")
    return design


def design_to_yaml(design: Design) -> str:
    data = to_dict(design)
    for key in ("material_file", "gravity_direction", "states", "sensitivity"):  # optional: absent, the
        if data[key] is None:  # file is as before them
            del data[key]
    if design.states is not None:
        data["states"] = [st.to_data() for st in design.states]
    header = "# voxfab design file (schema: docs/design-file.md)\n"
    return header + yaml.safe_dump(data, sort_keys=False, default_flow_style=None)


def save_design(design: Design, path: str | Path) -> None:
    """Write the design atomically (temp file + rename)."""
    write_atomic(path, design_to_yaml(design))


def replace(design: Design, **changes: Any) -> Design:
    return dataclasses.replace(design, **changes)


__all__ = [
    "Beam",
    "DEFAULT_INCHWORM_SUPPORT",
    "DEFAULT_INK_DENSITY_KG_M3",
    "Design",
    "DesignFileError",
    "Field",
    "Material",
    "MaterialRef",
    "PAPER_M_CALIBRATION",
    "design_from_dict",
    "design_to_yaml",
    "load_design",
    "save_design",
    "support_of",
]
