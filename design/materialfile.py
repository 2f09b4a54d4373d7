"""Material files (YAML): the ink a beam is printed with, by name or path, as the design uses it.

A material file holds the ``Material`` of a design file (shear modulus, Poisson, M per filament, M
against filament length, density) plus where each value came from, optionally the layer height and
filament width that ink prints at, and, when ``voxfab calibrate`` wrote it, the fit behind it. The
design file records the material's name and the sha256 of its canonical values. Schema:
docs/material-file.md. Shipped files live in ``materials/`` and are named by their stem.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from design.designfile import Material
from design.fileio import read_yaml, write_atomic
from design.limits import MAX_MATERIAL_FILE_BYTES
from design.validate import SchemaError, from_dict, to_dict

MATERIAL_SCHEMA_VERSION = 1
MATERIAL_DIR = Path(__file__).resolve().parent.parent / "materials"
DEFAULT_MATERIAL = "paper-ink"
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")


class MaterialFileError(SchemaError):
    """A material file is unreadable or breaks the schema; the message names file and key."""


@dataclass(frozen=True)
class FittedValue:
    """One fitted parameter: its value (in the unit its name says), standard error, and whether the
    data identified it (False: the value is the starting guess, kept, and std_error is null)."""

    value: float
    std_error: float | None = None
    identified: bool = True


@dataclass(frozen=True)
class Calibration:
    """What ``voxfab calibrate`` fitted: per parameter its value and standard error, what the data
    could not separate and why, the residuals (mm) and the measurements file's name and sha256."""

    fitted: dict[str, FittedValue]
    not_identified: tuple[str, ...] = ()
    reason: str | None = None  # why the not-identified ones are not (e.g. "M and E enter only as M/E")
    residual_rms_mm: float | None = None
    residuals_mm: tuple[float, ...] | None = None
    samples: int | None = None
    measurements: str | None = None  # file name the fit was made from
    measurements_sha256: str | None = None
    tool_version: str | None = None


@dataclass(frozen=True)
class MaterialFile:
    """A named ink: its Material (gravity is a design choice, not a property: always False here),
    the source of each value, the layer height/width it prints at (optional) and its calibration."""

    name: str
    material: Material
    description: str | None = None
    sources: dict[str, str] | None = None  # Material field -> where the value comes from
    layer_height_mm: float | None = None  # as printed with this ink (a design's default when given)
    width_mm: float | None = None
    calibration: Calibration | None = None
    schema_version: int = MATERIAL_SCHEMA_VERSION

    def __post_init__(self) -> None:
        if not _NAME.match(self.name):
            raise ValueError(f"name must be 1-64 letters, digits, '.', '_' or '-', got {self.name!r}")
        if self.material.gravity:
            raise ValueError("material.gravity: gravity is a design option (voxfab design --gravity), not an ink property")
        for key in ("layer_height_mm", "width_mm"):
            v = getattr(self, key)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ValueError(f"{key} must be a positive number, got {v!r}")
        fields = {f.name for f in dataclasses.fields(Material)}
        for key in self.sources or {}:
            if key not in fields | {"layer_height_mm", "width_mm"}:
                raise ValueError(f"sources.{key}: not a material value (allowed: {', '.join(sorted(fields))})")
        if self.schema_version != MATERIAL_SCHEMA_VERSION:
            raise ValueError(
                f"schema_version {self.schema_version} is not supported (expected {MATERIAL_SCHEMA_VERSION})"
            )

    @property
    def sha256(self) -> str:
        return material_sha256(self.material)


def material_sha256(material: Material) -> str:
    """sha256 (hex) of the material's values as canonical JSON: comments, key order and number
    spelling in the file do not change it; any value that changes a prediction does."""
    canon = json.dumps(to_dict(material), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canon.encode("utf-8")).hexdigest()


def shipped_materials() -> list[str]:
    return sorted(p.stem for p in MATERIAL_DIR.glob("*.yaml"))


def resolve_material_path(name_or_path: str) -> Path:
    """A shipped material's stem (``paper-ink``) or a path to a YAML file."""
    cand = MATERIAL_DIR / f"{name_or_path}.yaml"
    if _NAME.match(name_or_path) and cand.is_file():
        return cand
    path = Path(name_or_path)
    if path.suffix.lower() in (".yaml", ".yml") or path.exists():
        return path
    raise MaterialFileError(
        f"material {name_or_path!r}: no such file, and not a shipped material "
        f"(shipped: {', '.join(shipped_materials()) or 'none'})"
    )


def material_from_dict(data: Any, where: str = "<material>") -> MaterialFile:
    try:
        return from_dict(MaterialFile, data, where)
    except MaterialFileError:
        raise
    except SchemaError as exc:
        raise MaterialFileError(str(exc)) from None


def load_material(name_or_path: str | Path) -> MaterialFile:
    """Read and validate a material file (shipped name or path); MaterialFileError names file and key."""
    path = resolve_material_path(str(name_or_path))
    data, _ = read_yaml(path, "a material file", MAX_MATERIAL_FILE_BYTES, MaterialFileError)
    return material_from_dict(data, str(path))


def _drop_none(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _drop_none(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, list):
        return [_drop_none(v) for v in obj]
    return obj


class _Dumper(yaml.SafeDumper):
    """Block mappings, flow lists of numbers: a file a person reads and edits."""


def _list(dumper: yaml.SafeDumper, value: list) -> yaml.Node:
    flat = all(isinstance(v, (int, float, list)) for v in value)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", value, flow_style=flat)


_Dumper.add_representer(list, _list)


def material_to_yaml(mf: MaterialFile) -> str:
    data = _drop_none(to_dict(mf))
    data["material"].pop("gravity", None)
    order = ("schema_version", "name", "description", "material", "layer_height_mm", "width_mm", "sources")
    data = {k: data[k] for k in order if k in data} | {k: v for k, v in data.items() if k not in order}
    header = "# voxfab material file (schema: docs/material-file.md)\n"
    return header + yaml.dump(data, Dumper=_Dumper, sort_keys=False, width=1000, allow_unicode=True)


def save_material(mf: MaterialFile, path: str | Path) -> None:
    """Write the material file atomically (temp file + rename)."""
    write_atomic(path, material_to_yaml(mf))


__all__ = [
    "Calibration",
    "DEFAULT_MATERIAL",
    "FittedValue",
    "MATERIAL_DIR",
    "MaterialFile",
    "MaterialFileError",
    "load_material",
    "material_from_dict",
    "material_sha256",
    "material_to_yaml",
    "resolve_material_path",
    "save_material",
    "shipped_materials",
]
