"""Measurements files (YAML) for ``voxfab calibrate``: the ink to start from and the samples, each a
beam (a design file or a uniform level), the field it was under, gravity, and its measured shape.

Read strictly (design/validate.py): unknown, missing, non-numeric, negative or oversize values are
refused in one line naming the file and the key. Schema: docs/calibration.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from design.designfile import MAX_FIELD_MT, DesignFileError, load_design
from design.fileio import read_yaml
from design.limits import MAX_LAYERS, MAX_VOXELS, MiB, beam_size_problem
from design.materialfile import (
    MATERIAL_DIR,
    MaterialFile,
    MaterialFileError,
    load_material,
    resolve_material_path,
)
from design.validate import SchemaError, from_dict

MEASUREMENTS_SCHEMA_VERSION = 1
MAX_MEASUREMENTS_FILE_BYTES = 4 * MiB  # 200 samples of 2000 digitised points are ~2 MB
MAX_SAMPLES = 200
MAX_POINTS_PER_SAMPLE = 2000
GRAVITY_ANGLES_DEG = (-90.0, 90.0)  # the rod model's gravity lies across the undeformed beam


class CalibrationError(SchemaError):
    """Bad measurements or a fit that cannot be posed; the message names the file and the key."""


@dataclass(frozen=True)
class UniformBeam:
    """A calibration beam of one level everywhere (e.g. a fully magnetised strip)."""

    length_mm: float
    voxel_length_mm: float
    layers: int
    level: int
    width_mm: float | None = None  # default: the material's, else 4.8
    layer_height_mm: float | None = None  # default: the material's, else 0.3
    boundary: Literal["cantilever"] = "cantilever"

    def __post_init__(self) -> None:
        for key in ("length_mm", "voxel_length_mm", "width_mm", "layer_height_mm"):
            v = getattr(self, key)
            if v is not None and not v > 0:
                raise ValueError(f"{key} must be a positive number, got {v!r}")
        if not 1 <= self.layers <= MAX_LAYERS:
            raise ValueError(f"layers must be 1..{MAX_LAYERS}, got {self.layers}")
        if not -self.layers <= self.level <= self.layers or self.level == 0:
            raise ValueError(f"level must be a non-zero integer in -{self.layers}..{self.layers}, got {self.level}")
        m = self.length_mm / self.voxel_length_mm
        if abs(m - round(m)) > 1e-6 or not 1 <= round(m) <= MAX_VOXELS:
            raise ValueError(
                f"length_mm {self.length_mm} must be 1..{MAX_VOXELS} whole voxels of {self.voxel_length_mm} mm"
            )


@dataclass(frozen=True)
class Sample:
    """One photographed shape: the beam, the field, gravity's direction (null: gravity acts across
    the bending plane, e.g. the beam lies on a table) and the measured tip and/or centreline (mm)."""

    field_mT: float
    field_angle_deg: float = 90.0
    name: str | None = None
    design: str | None = None  # a design file, relative to the measurements file
    beam: UniformBeam | None = None
    gravity_angle_deg: float | None = None  # -90: down (the field's 90 deg is up); 90: up; null: off
    tip_mm: tuple[float, ...] | None = None  # [x, y] or [x, y, sigma]
    points_mm: tuple[tuple[float, ...], ...] | None = None  # [[x, y], ...] or [[x, y, sigma], ...]
    sigma_mm: float | None = None  # uncertainty of every point without its own (default 1: unweighted)

    def __post_init__(self) -> None:
        if (self.design is None) == (self.beam is None):
            raise ValueError("give exactly one of design (a design file) and beam (a uniform beam)")
        if not 0 <= self.field_mT <= MAX_FIELD_MT:
            raise ValueError(f"field_mT must be in 0..{MAX_FIELD_MT:g}, got {self.field_mT}")
        g = self.gravity_angle_deg
        if g is not None and g not in GRAVITY_ANGLES_DEG and g != 270.0:
            raise ValueError(
                f"gravity_angle_deg must be -90 (down), 90 (up) or null (off), got {g}: the rod model's "
                "gravity acts across the undeformed beam"
            )
        if self.tip_mm is None and not self.points_mm:
            raise ValueError("give the measured shape: tip_mm and/or points_mm")
        if self.sigma_mm is not None and not self.sigma_mm > 0:
            raise ValueError(f"sigma_mm must be positive, got {self.sigma_mm}")
        if self.tip_mm is not None:
            _check_point(self.tip_mm, "tip_mm")
        if self.points_mm is not None:
            if len(self.points_mm) > MAX_POINTS_PER_SAMPLE:
                raise ValueError(f"points_mm: {len(self.points_mm)} points, at most {MAX_POINTS_PER_SAMPLE}")
            for i, p in enumerate(self.points_mm):
                _check_point(p, f"points_mm[{i}]")

    @property
    def gravity_sign(self) -> int:
        """-1: gravity along -Y, +1: along +Y, 0: off."""
        g = self.gravity_angle_deg
        return 0 if g is None else (-1 if g in (-90.0, 270.0) else 1)


def _check_point(p: tuple[float, ...], key: str) -> None:
    if len(p) not in (2, 3):
        raise ValueError(f"{key}: expected [x, y] or [x, y, sigma] (mm), got {len(p)} numbers")
    if len(p) == 3 and not p[2] > 0:
        raise ValueError(f"{key}: sigma must be positive, got {p[2]}")


@dataclass(frozen=True)
class Measurements:
    """A measurements file: the material to start from (shipped name or path) and the samples."""

    material: str
    samples: tuple[Sample, ...]
    description: str | None = None
    schema_version: int = MEASUREMENTS_SCHEMA_VERSION

    def __post_init__(self) -> None:
        if not self.samples:
            raise ValueError("samples: at least one sample is needed")
        if len(self.samples) > MAX_SAMPLES:
            raise ValueError(f"samples: {len(self.samples)} samples, at most {MAX_SAMPLES}")
        if self.schema_version != MEASUREMENTS_SCHEMA_VERSION:
            raise ValueError(f"schema_version {self.schema_version} is not supported (expected 1)")


@dataclass(frozen=True)
class SampleBeam:
    """A sample's beam as the fit uses it: geometry (mm), magnetization fractions, voxel length."""

    length_mm: float
    voxel_length_mm: float
    layers: int
    width_mm: float
    layer_height_mm: float
    fractions: np.ndarray  # (voxels,) level / layers, root first


@dataclass(frozen=True)
class LoadedSample:
    """A sample with its beam resolved and its measurements as arrays (mm; sigma per value)."""

    index: int
    label: str
    sample: Sample
    beam: SampleBeam
    points: np.ndarray  # (k, 2)
    points_sigma: np.ndarray  # (k,)
    tip: np.ndarray | None  # (2,)
    tip_sigma: float


@dataclass(frozen=True)
class LoadedMeasurements:
    path: Path
    sha256: str
    measurements: Measurements
    start: MaterialFile
    samples: tuple[LoadedSample, ...]
    material_path: Path | None = None  # the start material's file
    design_paths: tuple[Path, ...] = ()

    def input_files(self) -> list[Path]:
        """Every file the fit reads (an output must not overwrite one)."""
        return [self.path, *([self.material_path] if self.material_path else []), *self.design_paths]

    @property
    def has_gravity(self) -> bool:
        return any(s.sample.gravity_sign != 0 for s in self.samples)


def measurements_from_dict(data: object, where: str = "<measurements>") -> Measurements:
    try:
        return from_dict(Measurements, data, where)
    except CalibrationError:
        raise
    except SchemaError as exc:
        raise CalibrationError(str(exc)) from None


def _resolve_beam(s: Sample, i: int, base: Path, start: MaterialFile, where: str) -> SampleBeam:
    width0 = start.width_mm or 4.8
    height0 = start.layer_height_mm or 0.3
    if s.beam is not None:
        b = s.beam
        fr = np.full(int(round(b.length_mm / b.voxel_length_mm)), b.level / b.layers)
        return SampleBeam(
            b.length_mm, b.voxel_length_mm, b.layers, b.width_mm or width0, b.layer_height_mm or height0, fr
        )
    path = Path(s.design)  # type: ignore[arg-type]
    path = path if path.is_absolute() else base / path
    try:
        d = load_design(path)
    except DesignFileError as exc:
        raise CalibrationError(f"{where}: samples[{i}].design: {exc}") from None
    if d.boundary != "cantilever":
        raise CalibrationError(
            f"{where}: samples[{i}].design: {path} is a {d.boundary} design; calibration fits cantilevers "
            "(root clamped, tip free)"
        )
    b = d.beam
    fr = np.asarray(d.levels, dtype=float) / b.layers
    return SampleBeam(b.length_mm, b.voxel_length_mm, b.layers, b.width_mm, b.layer_height_mm, fr)


def load_sample(s: Sample, i: int, base: Path, start: MaterialFile, where: str) -> LoadedSample:
    beam = _resolve_beam(s, i, base, start, where)
    too_big = beam_size_problem(len(beam.fractions), beam.layers)
    if too_big is not None:
        raise CalibrationError(f"{where}: samples[{i}]: {too_big}")
    default_sigma = s.sigma_mm or 1.0
    pts = np.array([p[:2] for p in s.points_mm or ()], dtype=float).reshape(-1, 2)
    psig = np.array([p[2] if len(p) == 3 else default_sigma for p in s.points_mm or ()], dtype=float)
    tip = None if s.tip_mm is None else np.array(s.tip_mm[:2], dtype=float)
    tip_sigma = s.tip_mm[2] if s.tip_mm is not None and len(s.tip_mm) == 3 else default_sigma
    reach = 2.0 * beam.length_mm  # a point further than this from the root is a unit or frame mistake
    for key, arr in (("points_mm", pts), ("tip_mm", tip if tip is not None else np.zeros((0, 2)))):
        far = np.flatnonzero(np.hypot(*np.atleast_2d(arr).T) > reach) if np.size(arr) else []
        if len(far):
            raise CalibrationError(
                f"{where}: samples[{i}].{key}: a point {np.atleast_2d(arr)[far[0]].tolist()} mm is further "
                f"than twice the beam's length ({beam.length_mm:g} mm) from the root (mm? root at 0, 0?)"
            )
    if s.gravity_sign and start.material.density_kg_m3 is None:
        raise CalibrationError(
            f"{where}: samples[{i}].gravity_angle_deg: gravity is on but the material "
            f"{start.name!r} has no density_kg_m3"
        )
    label = s.name or (Path(s.design).stem if s.design else f"uniform {beam.length_mm:g} mm") + f" @ {s.field_mT:g} mT"
    return LoadedSample(i, label, s, beam, pts, psig, tip, float(tip_sigma))


def load_measurements(path: str | Path) -> LoadedMeasurements:
    """Read and validate a measurements file, its material and its design files (CalibrationError)."""
    import hashlib

    path = Path(path)
    where = str(path)
    data, text = read_yaml(path, "a measurements file", MAX_MEASUREMENTS_FILE_BYTES, CalibrationError)
    meas = measurements_from_dict(data, where)
    base = path.resolve().parent
    mat_ref = meas.material
    try:
        resolved = resolve_material_path(mat_ref)
        if resolved.parent != MATERIAL_DIR and not resolved.is_absolute():
            resolved = base / mat_ref  # a path: relative to the measurements file, as the designs are
        start = load_material(resolved)
    except MaterialFileError as exc:
        raise CalibrationError(f"{where}: material: {exc}") from None
    samples = tuple(load_sample(s, i, base, start, where) for i, s in enumerate(meas.samples))
    sha = hashlib.sha256(text.encode("utf-8")).hexdigest()
    designs = tuple(dict.fromkeys(base / s.design for s in meas.samples if s.design is not None))
    return LoadedMeasurements(path, sha, meas, start, samples, resolved, designs)


def count_data(samples: tuple[LoadedSample, ...]) -> int:
    """Residuals the samples give: one per centreline point, two per tip."""
    return sum(len(s.points) + (2 if s.tip is not None else 0) for s in samples)


__all__ = [
    "CalibrationError",
    "GRAVITY_ANGLES_DEG",
    "LoadedMeasurements",
    "LoadedSample",
    "MAX_MEASUREMENTS_FILE_BYTES",
    "MAX_POINTS_PER_SAMPLE",
    "MAX_SAMPLES",
    "Measurements",
    "Sample",
    "SampleBeam",
    "UniformBeam",
    "count_data",
    "load_measurements",
    "load_sample",
    "measurements_from_dict",
]
