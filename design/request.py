"""The library entry for a design: options -> DesignRequest (the paper case's defaults filled in) ->
``design(request)`` -> DesignResult (the design file object, its predicted shape, the search record).

This is what `voxfab design` and `voxfab run` call. A bad value raises RequestError whose message names
the command-line option (``--voxels: must be >= 1, got 0``), the same line the CLI prints.
"""

from __future__ import annotations

import dataclasses
import math
import re
import warnings
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

from design.designfile import MAX_FIELD_MT, Beam, Design, Field, Material, save_design, support_of
from design.limits import MAX_GENERATIONS, MAX_LAYERS, MAX_NODES, MAX_POPULATION, MAX_SEARCH_SIZE, MAX_VOXELS
from design.search import METHODS, ProgressCallback, SearchError, SearchResult, SearchSettings, search
from design.targets import PAPER_CASES, Target, TargetError, TargetWarning, paper_name, resolve_target

if TYPE_CHECKING:  # pragma: no cover
    from design.designfile import MaterialRef

BOUNDARY_CHOICES = ("cantilever", "inchworm_half")
_WHY_VOXELS = " voxels per beam, the most the compiler prints"
# --layer-height-mm and --width-mm: 10 um (a profile's finest filament) .. 10 mm / 1 m; beyond them
# a typo (1e-9 mm layers: q ~ 1e19) would only break the rod model after a long search.
LAYER_HEIGHT_RANGE_MM = (0.01, 10.0)
WIDTH_RANGE_MM = (0.01, 1000.0)
SUPPORT_CHOICES = ("ground", "roller")


class RequestError(ValueError):
    """A bad design or evaluate option; the message names it (one line, as the CLI prints it)."""


class NotConvergedError(RuntimeError):
    """No design (or the evaluated one) reached a stable equilibrium in the rod model."""


# ------------------------------------------------------------------------------------------------
# option values: typed, or strings from a command line; one clear line per bad value


def parse_number(value: Any, option: str, *, positive: bool = False, nonneg: bool = False) -> float | None:
    """A finite float (None stays None); ``positive``/``nonneg`` bound it."""
    if value is None:
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise RequestError(f"{option}: expected a number, got {value!r}") from None
    if not math.isfinite(v):
        raise RequestError(f"{option}: expected a finite number, got {value!r}")
    if positive and v <= 0:
        raise RequestError(f"{option}: must be positive, got {v}")
    if nonneg and v < 0:
        raise RequestError(f"{option}: must be >= 0, got {v}")
    return v


def parse_int(
    value: Any, option: str, *, minimum: int | None = None, maximum: int | None = None, why: str = ""
) -> int | None:
    """An integer (None stays None; a string must spell one: "1.5" is refused), >= ``minimum``,
    <= ``maximum`` (a size limit of design/limits.py; ``why`` says what it protects)."""
    if value is None:
        return None
    if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
        raise RequestError(f"{option}: expected an integer, got {value!r}")
    try:
        v = int(value)
    except (TypeError, ValueError):
        raise RequestError(f"{option}: expected an integer, got {value!r}") from None
    if minimum is not None and v < minimum:
        raise RequestError(f"{option}: must be >= {minimum}, got {v}")
    if maximum is not None and v > maximum:
        raise RequestError(f"{option}: {v} is more than the limit of {maximum}{why} (docs/limits.md)")
    return v


def parse_field_mT(value: Any) -> float | None:
    """--field-mT: a number in 0..MAX_FIELD_MT (a typo such as 1e308 would overflow the model)."""
    b = parse_number(value, "--field-mT", nonneg=True)
    if b is not None and b > MAX_FIELD_MT:
        raise RequestError(f"--field-mT: {b:g} mT is beyond {MAX_FIELD_MT:g} mT (10 T)")
    return b


def parse_range_mm(value: Any, option: str, bounds: tuple[float, float]) -> float | None:
    """A positive length in mm within ``bounds`` (None stays None): --layer-height-mm, --width-mm."""
    v = parse_number(value, option, positive=True)
    lo, hi = bounds
    if v is not None and not lo <= v <= hi:
        raise RequestError(f"{option}: must be within {lo:g}..{hi:g} mm, got {v:g}")
    return v


def parse_layer_height_mm(value: Any) -> float | None:
    """--layer-height-mm: the printed layer's height (the beam's thickness is layers x it)."""
    return parse_range_mm(value, "--layer-height-mm", LAYER_HEIGHT_RANGE_MM)


def parse_width_mm(value: Any) -> float | None:
    """--width-mm: the beam's width (across the bending plane)."""
    return parse_range_mm(value, "--width-mm", WIDTH_RANGE_MM)


def parse_choice(value: Any, option: str, choices: tuple[str, ...]) -> str | None:
    """One of ``choices`` (None stays None)."""
    if value is None or value in choices:
        return value
    listed = " or ".join(choices) if len(choices) == 2 else f"one of {', '.join(choices)}"
    raise RequestError(f"{option}: must be {listed}, got {value!r}")


def check_support(value: str | None, boundary: str) -> str | None:
    """--support: ground | roller, for the inchworm half model only (None: the design's / default)."""
    if value is None:
        return None
    parse_choice(value, "--support", SUPPORT_CHOICES)
    if boundary != "inchworm_half":
        raise RequestError(
            f"--support: only the inchworm half model (target inchworm_half) stands on a support; "
            f"this beam is a {boundary} (clamped root, free tip)"
        )
    return value


def _robust_option(o: Any) -> Any:
    """--robust/--robust-objective/--robust-samples -> a design.robust.RobustSpec or None."""
    from design.robust import RobustSpec, robust_spec
    from design.tolerance import ToleranceError

    if isinstance(o.robust, RobustSpec):
        return o.robust
    try:
        return robust_spec(o.robust, o.robust_objective, o.robust_samples)
    except ToleranceError as exc:
        raise RequestError(str(exc)) from None


@dataclass(frozen=True)
class DesignOptions:
    """The options of `voxfab design`, checked (strings from a command line are parsed). None: the
    paper case's value (or the curve's length), else the default noted."""

    voxels: int | None = None
    voxel_length_mm: float | None = None
    layers: int | None = None
    field_mT: float | None = None
    field_angle_deg: float | None = None  # default: the paper case's, else 90 (up)
    length_mm: float | None = None
    boundary: str | None = None  # default: the paper case's, else cantilever
    method: str = "auto"
    seed: int = 0
    generations: int | None = None  # EA; default 60
    population: int | None = None  # EA mu; default 80
    co_design_field: bool = False
    field_min_mT: float | None = None  # co-design; default 0.5 B
    field_max_mT: float | None = None  # co-design; default 1.5 B
    nodes: int = 101
    support: str | None = None  # inchworm_half only; default ground
    layer_height_mm: float | None = None  # default: designfile.DEFAULT_LAYER_HEIGHT_MM (0.3)
    width_mm: float | None = None  # default: designfile.DEFAULT_WIDTH_MM (4.8)
    material: Any = None  # --material: a shipped material name, a material file, or a MaterialFile
    gravity: str | None = None  # --gravity off | down | up (design/inputs.py); default off
    magnetization_kA_m: float | None = None  # M of one filament without a material (voxfab run: the ink's)
    robust: Any = None  # --robust "layer_height=10%,...": parsed to a design.robust.RobustSpec (docs/robust.md)
    robust_objective: str | None = None  # mean | worst (default worst); only with robust
    robust_samples: int | None = None  # K (default 16); only with robust

    def __post_init__(self) -> None:
        checked = {
            "voxels": parse_int(self.voxels, "--voxels", minimum=1, maximum=MAX_VOXELS, why=_WHY_VOXELS),
            "voxel_length_mm": parse_number(self.voxel_length_mm, "--voxel-length-mm", positive=True),
            "layers": parse_int(self.layers, "--layers", minimum=1, maximum=MAX_LAYERS, why=" layers"),
            "field_mT": parse_field_mT(self.field_mT),
            "field_angle_deg": parse_number(self.field_angle_deg, "--field-angle-deg"),
            "length_mm": parse_number(self.length_mm, "--length-mm", positive=True),
            "seed": parse_int(self.seed, "--seed"),
            "generations": parse_int(self.generations, "--generations", minimum=0, maximum=MAX_GENERATIONS),
            "population": parse_int(self.population, "--population", minimum=2, maximum=MAX_POPULATION),
            "nodes": parse_int(self.nodes, "--nodes", minimum=3, maximum=MAX_NODES, why=" rod-model nodes"),
            "field_min_mT": parse_number(self.field_min_mT, "--field-min-mT", nonneg=True),
            "field_max_mT": parse_number(self.field_max_mT, "--field-max-mT", positive=True),
            "method": parse_choice(self.method, "--method", METHODS),
            "boundary": parse_choice(self.boundary, "--boundary", BOUNDARY_CHOICES),
            "layer_height_mm": parse_layer_height_mm(self.layer_height_mm),
            "width_mm": parse_width_mm(self.width_mm),
            **_parse_inputs(self),
        }
        for name, value in checked.items():
            object.__setattr__(self, name, value)
        object.__setattr__(self, "robust", _robust_option(self))

    @classmethod
    def of(cls, **options: Any) -> DesignOptions:
        """From keyword options where None means "not given" (as `voxfab run` passes them)."""
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in options.items() if k in known and v is not None})


def _parse_inputs(o: DesignOptions) -> dict[str, Any]:
    """--gravity and the library's magnetization_kA_m checked (the material file is read by resolve)."""
    from design.inputs import GRAVITY_CHOICES

    if o.material is not None and isinstance(o.material, (str, Path)) and not str(o.material).strip():
        raise RequestError("--material: expected a shipped material name or a material file, got ''")
    return {
        "gravity": parse_choice(o.gravity, "--gravity", GRAVITY_CHOICES),
        "magnetization_kA_m": parse_number(o.magnetization_kA_m, "magnetization_kA_m", positive=True),
    }


def _ink_and_gravity(o: DesignOptions, boundary: str) -> tuple[DesignOptions, Material, MaterialRef | None, str]:
    """--material (its Material, and its layer height and width where --layer-height-mm / --width-mm
    are not given), or the library's magnetization_kA_m, then --gravity on it: (options with the
    material's beam, material, its record, gravity)."""
    from design.inputs import check_gravity, load_material_option, material_ref, material_with_gravity

    check_gravity(o.gravity, boundary, o.co_design_field)
    material, ref = Material(), None
    if o.material is not None:
        if o.magnetization_kA_m is not None:
            raise RequestError("magnetization_kA_m: not with --material (the material file gives M)")
        mf = load_material_option(o.material)
        material, ref = mf.material, material_ref(mf)
        beam = {k: v for k in ("layer_height_mm", "width_mm") if getattr(o, k) is None and (v := getattr(mf, k))}
        try:
            o = dataclasses.replace(o, **beam)
        except RequestError as exc:
            raise RequestError(f"--material {mf.name}: {exc}") from None
    elif o.magnetization_kA_m is not None:
        material = Material(magnetization_kA_m=o.magnetization_kA_m)
    gravity = o.gravity or "off"
    return o, material_with_gravity(material, gravity) if gravity != "off" else material, ref, gravity


def resolve_quietly(
    spec: Any, length_mm: float | None, base_dir: Path | None = None
) -> tuple[Target, list[str]]:
    """resolve_target, its TargetWarnings collected as messages, a TargetError as RequestError."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", TargetWarning)
        try:
            tgt = resolve_target(spec, length_mm, base_dir=base_dir)
        except TargetError as exc:
            raise RequestError(str(exc)) from None
    return tgt, [str(w.message) for w in caught if issubclass(w.category, TargetWarning)]


def _safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", Path(text).stem if ("/" in text or "." in text) else text).strip(
        "-"
    )


@dataclass(frozen=True, kw_only=True)
class DesignRequest:
    """A resolved design job: the target, the beam, material, field, boundary and support, and how to
    search; built by ``resolve`` from a target name or curve file and DesignOptions."""

    target_spec: str  # as given: a paper target name or a curve file
    target: Target = field(compare=False)  # resolved from target_spec (holds arrays: not compared)
    beam: Beam
    field: Field
    boundary: str
    support: str | None
    settings: SearchSettings
    material: Material = field(default_factory=Material)
    warnings: tuple[str, ...] = ()
    material_file: MaterialRef | None = None  # --material: recorded in the design file
    gravity: str = "off"  # --gravity: off | down | up (design/inputs.py)
    robust: Any = None  # design.robust.RobustSpec: score designs over tolerance samples (docs/robust.md)

    @property
    def name(self) -> str:
        """The design's name: the target's and the voxel length (``quarter_circle-5mm``)."""
        return f"{_safe_name(self.target_spec)}-{self.beam.voxel_length_mm:g}mm"

    @property
    def progress_unit(self) -> str:
        """What one progress step is: an EA generation or an exhaustive batch."""
        return "generation" if self.settings.chosen_method(self.beam) == "ea" else "batch"

    @classmethod
    def resolve(cls, target: str, options: DesignOptions | None = None, **kw: Any) -> DesignRequest:
        """The paper case's beam, layers, field and boundary for a paper target (a curve file: its
        length; layers, field and voxels must be given), each overridden by ``options`` (or the same
        as keywords). Raises RequestError naming the option."""
        o = options if options is not None else DesignOptions(**kw)
        target = paper_name(target) or target  # quarter-circle is quarter_circle
        case = PAPER_CASES.get(target)
        length = o.length_mm
        if case is None and length is None:  # a curve file's length is the default beam length
            length = resolve_quietly(target, None)[0].length_mm
        if length is None:
            length = case.length_mm
        tgt, notes = resolve_quietly(target, length)
        bnd = o.boundary or (case.boundary if case is not None else "cantilever")
        o, material, material_file, gravity = _ink_and_gravity(o, bnd)
        beam = _beam(o, case, length)
        b_mT = o.field_mT if o.field_mT is not None else _paper(case, "field_mT", "--field-mT")
        ang = o.field_angle_deg if o.field_angle_deg is not None else (case.field_angle_deg if case else 90.0)
        sup = check_support(o.support, bnd)
        if bnd == "inchworm_half" and sup is None:
            sup = support_of(Design(beam=beam, levels=(0,) * beam.voxels, field=Field(b_mT), boundary=bnd))
        frange = None
        if o.co_design_field:
            lo, hi = o.field_min_mT, o.field_max_mT
            frange = (0.5 * b_mT if lo is None else lo, 1.5 * b_mT if hi is None else hi)
        elif o.field_min_mT is not None or o.field_max_mT is not None:
            raise RequestError("--field-min-mT/--field-max-mT: only with --co-design-field")
        settings = SearchSettings(
            method=o.method, seed=o.seed, generations=o.generations, population=o.population,
            co_design_field=o.co_design_field, nodes=o.nodes, field_range_mT=frange,
        )  # fmt: skip
        fld = Field(magnitude_mT=b_mT, angle_deg=ang)
        settings = _robust_settings(o, settings, bnd)
        return cls(
            target_spec=target, target=tgt, beam=beam, field=fld, boundary=bnd, support=sup,
            settings=settings, warnings=tuple(notes), material=material, material_file=material_file,
            gravity=gravity, robust=o.robust,
        )  # fmt: skip


def _robust_settings(o: DesignOptions, settings: SearchSettings, boundary: str) -> SearchSettings:
    """A robust request's search budget (design.robust.robust_settings); refused with co-design or
    on a beam whose samples are not scaled loads."""
    if o.robust is None:
        return settings
    from design.robust import check_load_only, robust_settings
    from design.tolerance import ToleranceError

    if o.co_design_field:
        raise RequestError("--robust: not with --co-design-field (the field is a toleranced parameter)")
    try:
        check_load_only(Material(), boundary)
    except ToleranceError as exc:
        raise RequestError(str(exc)) from None
    return robust_settings(settings, o.robust, o.generations is not None)


def _paper(case: Any, attr: str, option: str) -> Any:
    if case is None:
        raise RequestError(f"{option}: required for a curve target (no paper default)")
    return getattr(case, attr)


def _check_size(voxels: float, layers: int, option: str) -> None:
    """RequestError, before anything is allocated, for a beam of more than MAX_VOXELS voxels (a
    --voxel-length-mm of 1e-9 asks for 5e10) or a search larger than MAX_SEARCH_SIZE (design/limits.py)."""
    if voxels > MAX_VOXELS + 1e-6:
        raise RequestError(
            f"{option}: the beam would have {voxels:.6g} voxels, more than the limit of {MAX_VOXELS}"
            f"{_WHY_VOXELS} (docs/limits.md)"
        )
    m = round(voxels)
    if m * m * layers > MAX_SEARCH_SIZE:
        raise RequestError(
            f"--voxels {m} x --layers {layers}: too large a search (voxels^2 x layers = {m * m * layers:,} > "
            f"{MAX_SEARCH_SIZE:,}: its neighbourhood step would hold over half a GB; docs/limits.md)"
        )


def _beam(o: DesignOptions, case: Any, length: float) -> Beam:
    """The beam: length, voxel length (from --voxels, the paper case's, or its voxel count), layers,
    and the layer height and width when given (else the design file's defaults)."""
    n = o.layers if o.layers is not None else _paper(case, "layers", "--layers")
    if o.field_mT is None:
        _paper(case, "field_mT", "--field-mT")  # reported before the voxels, as the CLI always did
    m, vl = o.voxels, o.voxel_length_mm
    if m is not None and vl is not None and abs(m * vl - length) > 1e-6 * length:
        raise RequestError(
            f"--voxels {m} x --voxel-length-mm {vl} = {m * vl:g} mm, but the beam is {length:g} mm"
        )
    if vl is None:
        if m is not None:
            vl = length / m
        elif case is not None and abs(length - case.length_mm) < 1e-9:
            vl = case.voxel_length_mm
        elif case is not None:
            vl = length / case.voxels
        else:
            raise RequestError("--voxels or --voxel-length-mm: one is required for a curve target")
    _check_size(length / vl, n, "--voxels" if o.voxels is not None else "--voxel-length-mm")
    try:
        given = {k: v for k in ("layer_height_mm", "width_mm") if (v := getattr(o, k)) is not None}
        return Beam(length_mm=length, voxel_length_mm=vl, layers=n, **given)
    except ValueError as exc:
        raise RequestError(f"beam: {exc}") from None


# ------------------------------------------------------------------------------------------------
# design(request)


@dataclass(frozen=True)
class DesignResult:
    """A found design and what a caller reports and plots: the search record (history, evaluations,
    timing), the predicted shape (ShapePrediction), the warnings."""

    request: DesignRequest
    design: Design
    search: SearchResult
    shape: Any  # design.evaluate.ShapePrediction of the design at its field
    sensitivity: Any = None  # design.sensitivity.Sensitivity: the table, the sample shapes
    trust_warnings: tuple[str, ...] = ()  # design/trust.py on the final design

    @property
    def warnings(self) -> tuple[str, ...]:
        """The request's, (gravity off) the warning that the beam's weight is not negligible, then the
        final design's trust checks."""
        from design.inputs import gravity_notes

        return self.request.warnings + tuple(gravity_notes(self.design, self.shape.problem)) + self.trust_warnings

    @property
    def wall_s(self) -> float:
        """Search time (s)."""
        return self.search.wall_s

    def shape_png(self) -> bytes:
        """The predicted against the target shape (PNG)."""
        from design.plots import figure_png_bytes, shape_figure

        d, r, sh = self.design, self.search, self.shape
        fig = shape_figure(
            sh.x_mm, sh.y_mm, d.levels, d.beam.layers, self.request.target.points_mm(),
            title=f"{d.name}: {r.method}, {d.beam.voxels} voxels x {d.beam.layers} layers",
            field_mT=d.field.magnitude_mT, field_angle_deg=d.field.angle_deg, thickness_mm=d.beam.thickness_mm,
            subtitle=f"fitness {d.fitness:.4f} (RMS/L), B = {d.field.magnitude_mT:.4g} mT" + sh.support_note(),
            root_label=sh.root_label(), ground=sh.ground_nodes, **_envelope(self.sensitivity),
        )  # fmt: skip
        return figure_png_bytes(fig)

    def history_png(self) -> bytes:
        """The best and mean fitness per generation or batch (PNG)."""
        from design.plots import figure_png_bytes, history_figure

        h, d = self.search.search_stats()["history"], self.design
        ylabel = self.score_label()
        fig = history_figure(
            h["gen"], h["best"], h["mean"], h["evals"], title=f"{d.name}: {self.search.method} seed {d.seed}",
            xlabel="generation" if self.search.method == "ea" else "batch", **({"ylabel": ylabel} if ylabel else {}),
        )  # fmt: skip
        return figure_png_bytes(fig)

    def score_label(self) -> str | None:
        """What the search minimised, for the history plot's axis (None: the plain fitness)."""
        rb = self.request.robust
        return None if rb is None else f"{rb.objective} fitness over {rb.samples} samples"

    def write(self, output: Path, plot: Path | None = None, history_plot: Path | None = None) -> list[Path]:
        """Render the pictures first, then write the design file and them, each atomically (nothing
        is written if a picture fails); returns the pictures written."""
        from design.fileio import write_atomic

        images = [
            (p, f()) for p, f in ((plot, self.shape_png), (history_plot, self.history_png)) if p is not None
        ]
        save_design(self.design, output)
        for path, data in images:
            write_atomic(path, data)
        return [p for p, _ in images]

    def text(self, output: Path | str, plots: list[Path]) -> str:
        """`voxfab design`'s report without --json: the result line, then a line per picture written."""
        d, r = self.design, self.search
        line = (
            f"{output}: levels {list(d.levels)}  fitness {d.fitness:.5f} (RMS/L)  "
            f"{r.method}, {r.evaluations:,} evaluations in {r.wall_s:.1f} s  "
            f"B = {d.field.magnitude_mT:.4g} mT at {d.field.angle_deg:g} deg"
        ) + _inputs_text(self.request)
        from design.trust import summary_line

        sens = [] if self.sensitivity is None else self.sensitivity.lines()
        trust = summary_line((d.search or {}).get("trust"))
        return "\n".join([line, *sens, *([trust] if trust else []), *(f"wrote {p}" for p in plots)])

    def summary(self, output: Path | str, plots: list[Path]) -> dict[str, Any]:
        """`voxfab design --json`."""
        d, r, b, sh = self.design, self.search, self.design.beam, self.shape
        tgt = self.request.target.spec
        return {
            "output": str(output), "target": tgt.get("name") or tgt.get("file"), "levels": list(d.levels),
            "fitness": d.fitness, "converged": True, "method": r.method, "seed": d.seed,
            "evaluations": r.evaluations, "space_size": r.space_size, "wall_s": round(r.wall_s, 3),
            "field_mT": d.field.magnitude_mT, "field_angle_deg": d.field.angle_deg, "length_mm": b.length_mm,
            "voxels": b.voxels, "voxel_length_mm": b.voxel_length_mm, "layers": b.layers,
            "layer_height_mm": b.layer_height_mm, "width_mm": b.width_mm, "thickness_mm": b.thickness_mm,
            "boundary": d.boundary, "support": d.support, "q": sh.problem.q_full,
            "tip_x_mm": float(sh.x_mm[-1]), "tip_y_mm": float(sh.y_mm[-1]),
            **({} if sh.contact is None else {"contact": sh.contact}),
            **_inputs_summary(d, sh.problem), "trust": (d.search or {}).get("trust"),
            "plots": [str(p) for p in plots], "warnings": list(self.warnings),
            **({} if self.sensitivity is None else {"sensitivity": self.sensitivity.to_data()}),
        }  # fmt: skip


def _inputs_text(rq: DesignRequest) -> str:
    """The report line's material and gravity, when given ("" for today's defaults)."""
    mf = f"  material {rq.material_file.name}" if rq.material_file is not None else ""
    return mf + (f"  gravity {rq.gravity}" if rq.gravity != "off" else "")


def _inputs_summary(d: Design, problem: Any) -> dict[str, Any]:
    """The JSON's material file, gravity and the weight-to-magnetic-load ratio (design/inputs.py)."""
    from design.inputs import gravity_load_ratio, inputs_report

    return {**inputs_report(d), "gravity_load_ratio": gravity_load_ratio(d, problem)}


def _oriented_search(rq: DesignRequest, progress: ProgressCallback | None, evaluator: Any = None) -> SearchResult:
    """The search (with ``evaluator``, e.g. the robust one, when given); gravity up: against the mirrored target at the mirrored field (the model's gravity is
    -Y; design/inputs.py), its field mirrored back."""
    from design.inputs import mirror_field, mirror_target

    up = rq.gravity == "up"
    tgt, fld = (mirror_target(rq.target), mirror_field(rq.field)) if up else (rq.target, rq.field)
    result = search(
        tgt, rq.beam, rq.material, fld, rq.boundary, rq.settings, progress, support=rq.support, evaluator=evaluator
    )
    if up:
        result = dataclasses.replace(result, field=Field(result.field.magnitude_mT, rq.field.angle_deg))
    return result


def _envelope(sens: Any) -> dict[str, Any]:
    """shape_figure's envelope keywords: the sample shapes of the sensitivity, if any."""
    if sens is None or sens.converged.sum() < 2:
        return {}
    r = sens.record
    worst = "" if r.worst is None else f", worst {r.worst:.4f}"
    return {"envelope": sens.envelope(), "envelope_label": f"{r.samples} samples of {r.tolerances}{worst}"}


def design(request: DesignRequest, progress: ProgressCallback | None = None) -> DesignResult:
    """Search the design, build its design file object and predict its shape. Raises RequestError
    (a setting the search or the rod model refuses) or NotConvergedError (nothing converged)."""
    from design.evaluate import predict

    rq = request
    try:
        ev = _robust_evaluator(rq)
        result = _oriented_search(rq, progress, ev)
    except (SearchError, ValueError) as exc:
        raise RequestError(str(exc)) from None
    if not result.converged:
        raise NotConvergedError(
            f"no design converged in the rod model ({result.evaluations} evaluated); nothing written"
        )
    d = Design(
        beam=rq.beam, levels=result.levels, field=result.field, material=rq.material,
        boundary=rq.boundary,  # type: ignore[arg-type]
        support=rq.support,  # type: ignore[arg-type]
        name=rq.name, target=rq.target.spec, fitness=float(result.fitness), converged=True,
        method=result.method, seed=rq.settings.seed, search=result.search_stats(),
        material_file=rq.material_file, gravity_direction="up" if rq.gravity == "up" else None,
    )  # fmt: skip
    d, sens = _with_sensitivity(rq, d, ev)
    shape = predict(d, rq.settings.nodes)
    d, trust_notes = _with_trust(d, shape)
    return DesignResult(rq, d, result, shape, sens, trust_notes)


def _robust_evaluator(rq: DesignRequest) -> Any:
    """The robust request's evaluator (design.robust), else None (the search builds the nominal one)."""
    if rq.robust is None:
        return None
    from design.robust import robust_evaluator

    return robust_evaluator(rq)


def _with_sensitivity(rq: DesignRequest, d: Design, ev: Any) -> tuple[Design, Any]:
    """The design with its sensitivity record (design.sensitivity); a robust design's ``fitness`` is
    the nominal one (the search's was the robust objective) and its search entry names the samples."""
    from design.sensitivity import design_sensitivity

    try:
        sens = design_sensitivity(rq, d)
    except (ValueError, NotImplementedError) as exc:
        raise RequestError(f"rod model: {exc}") from None
    changes: dict[str, Any] = {"sensitivity": sens.record}
    if rq.robust is not None and sens.record.nominal is not None:
        from design.robust import robust_stats

        changes.update(fitness=sens.record.nominal, search={**(d.search or {}), **robust_stats(ev, rq.robust)})
    return dataclasses.replace(d, **changes), sens


def _with_trust(d: Design, shape: Any) -> tuple[Design, tuple[str, ...]]:
    """The final design's trust checks (design/trust.py) in its search block, and their warnings."""
    from design.trust import assess_levels

    trust = assess_levels(shape.problem, d.levels, d.beam.layers)
    return dataclasses.replace(d, search={**(d.search or {}), "trust": trust.to_dict()}), trust.warnings


__all__ = [
    "DesignOptions",
    "DesignRequest",
    "DesignResult",
    "NotConvergedError",
    "RequestError",
    "design",
]
