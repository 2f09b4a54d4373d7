"""The ink and gravity a design is made and evaluated with (issue 11, items 1 and 4).

``--material NAME|FILE`` loads a material file (design/materialfile.py) into the design's Material and
records it (``Design.material_file``: name and sha256). ``--gravity off|down|up`` says how the beam
lies relative to gravity, in the beam's frame (X root to tip, Y the bending direction; the field's 90
deg is +Y): ``down`` is gravity along -Y (the beam horizontal, bending up against its weight when the
field points up: the rod model's own gravity), ``up`` along +Y (the same beam upside down). The rod
model has gravity along -Y only; ``up`` is solved mirrored (mirror theorem: reflecting y -> -y maps a
cantilever whose magnetization lies along X under field angle phi and gravity +Y onto the same
cantilever under -phi and gravity -Y; the shape comes back with y and theta negated).

With gravity off, a one-line warning says when the beam's own weight would be more than 10 % of its
magnetic load: the ratio q_gravity / (q_full * max|m|), q_gravity = rho A g L^3 / (EI) and q_full =
A M B L^2 / (EI) as in RodProblem, max|m| the largest |level| / layers. It reduces to
rho g L / (M B max|m|): independent of the thickness and width. docs/design-file.md.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from design.designfile import DEFAULT_INK_DENSITY_KG_M3, Design, Field, Material, MaterialRef
from design.request import RequestError

GRAVITY_CHOICES = ("off", "down", "up")
STANDARD_GRAVITY_M_S2 = 9.80665
GRAVITY_WARN_RATIO = 0.10  # warn (gravity off) when the weight is more than 10 % of the magnetic load


InputError = RequestError  # a bad --material or --gravity, or a conflict with another option: one line


# ------------------------------------------------------------------------------------------------
# material files


def load_material_option(value: Any, option: str = "--material") -> Any:
    """A MaterialFile from a shipped name, a path, or a MaterialFile; InputError names the option."""
    from design.materialfile import MaterialFile, MaterialFileError, load_material

    if isinstance(value, MaterialFile):
        return value
    if not isinstance(value, (str, Path)) or not str(value).strip():
        raise InputError(f"{option}: expected a shipped material name or a material file, got {value!r}")
    try:
        return load_material(value)
    except MaterialFileError as exc:
        raise InputError(f"{option}: {exc}") from None


def material_ref(mf: Any) -> MaterialRef:
    """What a design file records of a material file: its name and the sha256 of its values."""
    return MaterialRef(name=mf.name, sha256=mf.sha256)


# ------------------------------------------------------------------------------------------------
# gravity


def gravity_of(design: Design) -> str:
    """off | down | up: the design's gravity (material.gravity and gravity_direction)."""
    if not design.material.gravity:
        return "off"
    return design.gravity_direction or "down"


def check_gravity(gravity: str | None, boundary: str, co_design_field: bool = False) -> None:
    """InputError for --gravity where the model cannot take it: the inchworm half model (its weight
    comes with --support ground) and field co-design (it scales the magnetic load alone)."""
    if gravity is None:
        return
    if boundary == "inchworm_half":
        raise InputError(
            f"--gravity {gravity}: the inchworm half model's weight comes with --support (ground: on, "
            "roller: none), not --gravity"
        )
    if co_design_field and gravity != "off":
        raise InputError(f"--gravity {gravity}: not with --co-design-field (it scales the magnetic load alone)")


def material_with_gravity(material: Material, gravity: str) -> Material:
    """The material with gravity on (down, up: density from the material, else 2400 kg/m^3 assumed)
    or off."""
    if gravity == "off":
        return dataclasses.replace(material, gravity=False)
    return dataclasses.replace(
        material, gravity=True, density_kg_m3=material.density_kg_m3 or DEFAULT_INK_DENSITY_KG_M3
    )


def with_gravity(design: Design, gravity: str) -> Design:
    """The design with gravity ``gravity`` (off | down | up)."""
    return dataclasses.replace(
        design,
        material=material_with_gravity(design.material, gravity),
        gravity_direction="up" if gravity == "up" else None,
    )


def mirror_field(field: Field) -> Field:
    return Field(magnitude_mT=field.magnitude_mT, angle_deg=-field.angle_deg)


def mirror_target(target: Any) -> Any:
    """The target reflected y -> -y (what an "up" design is searched against, mirrored)."""
    return dataclasses.replace(target, y_mm=-np.asarray(target.y_mm))


def mirror_solution(sol: Any) -> Any:
    """A cantilever RodSolution reflected y -> -y (theta and the tip angle negated)."""
    return dataclasses.replace(sol, y_m=-sol.y_m, theta_rad=-sol.theta_rad, tip_angle_rad=-sol.tip_angle_rad)


def solve_design(design: Design, nodes: int, field_mT: float | None, field_angle_deg: float | None,
                 support: str | None) -> tuple[Any, Any]:  # fmt: skip
    """(RodProblem, RodSolution) of one design. Gravity up: solved at the mirrored field angle with the
    model's gravity (-Y) and reflected back; the problem returned is the real one, gravity_m_s2 < 0
    (gravity along +Y). Raises ValueError as RodProblem.from_design and solve_levels do."""
    from design import rod

    problem = rod.RodProblem.from_design(design, nodes, field_mT, field_angle_deg, support)
    levels = np.array([design.levels], dtype=int)
    if gravity_of(design) != "up":
        return problem, rod.solve_levels(problem, levels, design.beam.layers)
    mirrored = dataclasses.replace(problem, field_angle_rad=-problem.field_angle_rad)
    sol = rod.solve_levels(mirrored, levels, design.beam.layers)
    return dataclasses.replace(problem, gravity_m_s2=-problem.gravity_m_s2), mirror_solution(sol)


def gravity_load_ratio(design: Design, problem: Any) -> float | None:
    """q_gravity / (q_full * max|m|) at the problem's field, q_gravity as if gravity were on (density
    from the material, else 2400 kg/m^3); None when there is no magnetic load to compare with."""
    m_max = max((abs(v) for v in design.levels), default=0) / design.beam.layers
    q_mag = problem.q_full * m_max
    if not q_mag > 0:
        return None
    rho = design.material.density_kg_m3 or DEFAULT_INK_DENSITY_KG_M3
    q_g = rho * problem.area_m2 * STANDARD_GRAVITY_M_S2 * problem.length_m**3 / problem.bending_stiffness_N_m2
    return q_g / q_mag


def gravity_notes(design: Design, problem: Any) -> list[str]:
    """The warning (a list of at most one line) when gravity is off on a cantilever whose weight is
    more than GRAVITY_WARN_RATIO of its magnetic load."""
    if design.boundary != "cantilever" or design.material.gravity:
        return []
    ratio = gravity_load_ratio(design, problem)
    if ratio is None or ratio <= GRAVITY_WARN_RATIO:
        return []
    rho = design.material.density_kg_m3
    dens = f"{rho:g} kg/m^3" if rho else f"{DEFAULT_INK_DENSITY_KG_M3:g} kg/m^3, assumed"
    m_max = max(abs(v) for v in design.levels) / design.beam.layers
    return [
        f"gravity is off, but the beam's own weight is {ratio:.0%} of its magnetic load (more than "
        f"{GRAVITY_WARN_RATIO:.0%}: q_gravity {ratio * problem.q_full * m_max:.3g} / (q {problem.q_full:.3g} x "
        f"max|m| {m_max:.2g}), density {dens}); the shape under gravity differs: --gravity down or up includes it"
    ]


# ------------------------------------------------------------------------------------------------
# evaluate with another ink or gravity


def with_inputs(design: Design, material: Any = None, gravity: str | None = None) -> tuple[Design, dict[str, Any]]:
    """The design with another material file and/or gravity (None: the design's), and what the report
    adds: the material it was made with and the one it is evaluated with, the gravity, notes."""
    check_gravity(gravity, design.boundary)
    made = design.material_file
    extra: dict[str, Any] = {}
    d = design
    if material is not None:
        mf = load_material_option(material)
        d = dataclasses.replace(d, material=mf.material, material_file=material_ref(mf), gravity_direction=None)
        what = f"material {made.name}" if made is not None else "the design file's material block"
        extra["repredicted"] = f"re-predicted with material {mf.name} (the design was made with {what})"
        extra["design_material_file"] = None if made is None else dataclasses.asdict(made)
        beam = d.beam
        for key, label in (("layer_height_mm", "layers"), ("width_mm", "width")):
            v = getattr(mf, key)
            if v is not None and abs(v - getattr(beam, key)) > 1e-9:
                extra.setdefault("notes", []).append(
                    f"--material {mf.name}: prints at {v:g} mm {label}, the design's beam has "
                    f"{getattr(beam, key):g} mm; evaluated on the design's (--{key.replace('_', '-')} {v:g} for the material's)"
                )
    if gravity is not None or (material is not None and design.material.gravity):  # else the file's, as read
        d = with_gravity(d, gravity if gravity is not None else gravity_of(design))
    return d, extra


def inputs_report(design: Design) -> dict[str, Any]:
    """The report's material and gravity keys (design and evaluate --json)."""
    mf = design.material_file
    return {"material_file": None if mf is None else dataclasses.asdict(mf), "gravity": gravity_of(design)}


def evaluate_with_inputs(design: Design, design_file: Path | str, *, material: Any = None,
                         gravity: str | None = None, **kw: Any) -> Any:  # fmt: skip
    """design.evaluate.evaluate on the design with ``material`` and ``gravity`` (None: the design's);
    the report says which material it was made and evaluated with."""
    from design.evaluate import evaluate

    d, extra = with_inputs(design, material, gravity)
    ev = evaluate(d, design_file, **kw)
    notes = tuple(extra.pop("notes", ()))
    ev.report.update(extra)
    ev.report["warnings"] = [*notes, *ev.report["warnings"]]
    return dataclasses.replace(ev, warnings=notes + ev.warnings)


__all__ = [
    "GRAVITY_CHOICES",
    "GRAVITY_WARN_RATIO",
    "InputError",
    "STANDARD_GRAVITY_M_S2",
    "check_gravity",
    "evaluate_with_inputs",
    "gravity_load_ratio",
    "gravity_notes",
    "gravity_of",
    "inputs_report",
    "load_material_option",
    "material_ref",
    "material_with_gravity",
    "mirror_field",
    "mirror_solution",
    "mirror_target",
    "solve_design",
    "with_gravity",
    "with_inputs",
]
