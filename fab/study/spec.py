"""A grid study's spec (YAML) and its jobs: what `voxfab study grid` crosses, checked before any work.

The spec::

    targets: [quarter_circle]        # paper target names or curve files (relative to the spec)
    voxel_lengths_mm: [5, 10]
    layers: [3]                      # optional: the paper case's
    fields_mT: [40]                  # optional: the paper case's
    materials: [paper-ink, ink.yaml] # optional: shipped names or material files (relative to the spec)
    gravity: [off, down]             # optional: off | down | up ([off])
    states: [lift.yaml]              # optional: multi-state designs, states files (relative to the spec)
    seeds: [0, 1]                    # optional: [0]
    method: auto                     # optional: auto | ea | exhaustive
    generations: 20                  # optional: EA budget (default 60; 20 with robust)
    population: 30                   # optional: EA mu (default 80)
    robust: "layer_height=10%"       # optional: tolerance-aware design (docs/robust.md), every job
    robust_objective: worst          # optional: mean | worst (with robust)
    robust_samples: 16               # optional: K (with robust)
    profile: marlin-pneumatic        # optional: design for the beam this printer prints and its ink
    job_timeout_s: 600               # optional: a job designing longer is recorded as timed out

Each job is a plain dict; its key (fab.study.store) is the hash of that dict. A key appears in a job
only when the spec gives it a value other than the default (gravity off, no material, no robust, no
profile), so the jobs of a spec that does not use them are the dicts, hence the keys, they were
before these keys existed (JOB_VERSION unchanged), and their stored results are reused. A material
is in the job by its values (name, sha256 of its values, layer height and width, the values
themselves: a worker needs no file), not by its path: an edited file makes new keys, the same file
reached by another path the same ones. A profile is in the job only by what it changes (the layer
height, width and the ink's material or M, fab.job.mainjob.for_profile), so two profiles printing
the same beam with the same ink share results.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from fab.errors import BadInput

JOB_VERSION = 1  # in every job's key: bump when a job's meaning changes, so old results are not reused
MAX_JOBS = 100_000  # above this a grid needs yes=True (--yes): hours of work from a typo
LIST_KEYS = ("targets", "voxel_lengths_mm", "layers", "fields_mT", "materials", "gravity", "states", "seeds")
SCALAR_KEYS = (
    "method", "generations", "population", "robust", "robust_objective", "robust_samples", "profile",
    "job_timeout_s",
)  # fmt: skip
# `voxfab design`'s option in a refusal, and the spec key it is here (the rest of the line is design's)
_OPTION_KEYS = {
    "--robust-objective": "robust_objective", "--robust-samples": "robust_samples", "--robust": "robust",
    "--material": "materials", "--gravity": "gravity",
}  # fmt: skip


@dataclass(frozen=True)
class GridSpec:
    """A checked study spec: the lists to cross and the settings shared by every job. ``inks`` is each
    material's part of a job (with the profile's beam and ink), computed by ``load_spec``."""

    targets: tuple[str, ...]
    voxel_lengths_mm: tuple[float, ...]
    layers: tuple[int | None, ...] = (None,)
    fields_mT: tuple[float | None, ...] = (None,)
    seeds: tuple[int, ...] = (0,)
    method: str = "auto"
    generations: int | None = None
    population: int | None = None
    job_timeout_s: float | None = None  # not in the jobs: it decides whether a result exists, not what it is
    materials: tuple[str | None, ...] = (None,)  # as given (names, or paths resolved against the spec)
    gravity: tuple[str, ...] = ("off",)
    robust: dict[str, Any] | None = None  # {"tolerances": canonical text, "objective", "samples"}
    profile: str | None = None
    inks: tuple[dict[str, Any], ...] | None = None  # per material: the job's material/beam keys
    states: tuple[str | None, ...] = (None,)  # states files (paths resolved against the spec); None: one state
    state_sets: tuple[dict[str, Any] | None, ...] | None = None  # per states file: the job's states entry

    def __post_init__(self) -> None:
        if self.inks is None or len(self.inks) != len(self.materials):
            object.__setattr__(self, "inks", resolve_inks(self.materials, self.profile, "spec"))
        if self.state_sets is None or len(self.state_sets) != len(self.states):
            object.__setattr__(self, "state_sets", tuple(None if f is None else states_entry(f, "spec") for f in self.states))

    @property
    def size(self) -> int:
        return math.prod(len(getattr(self, k)) for k in LIST_KEYS)

    def jobs(self) -> list[dict[str, Any]]:
        """Every job as plain data (its key is the hash of this dict), in a fixed order."""
        out = []
        for t, v, n, b, ink, g, st, s in itertools.product(
            self.targets, self.voxel_lengths_mm, self.layers, self.fields_mT, self.inks, self.gravity,
            self.state_sets, self.seeds,
        ):  # fmt: skip
            job = {
                "version": JOB_VERSION, "target": t, "voxel_length_mm": float(v), "layers": n,
                "field_mT": None if b is None else float(b), "seed": s, "method": self.method,
                "generations": self.generations, "population": self.population, **ink,
            }  # fmt: skip
            if g != "off":
                job["gravity"] = g
            if self.robust is not None:
                job["robust"] = dict(self.robust)
            if st is not None:
                job["states"] = st
            out.append(job)
        return out


def _list(doc: dict, key: str, where: str, kind: type, default: Any) -> tuple:
    if key not in doc:
        return default
    v = doc[key]
    if not isinstance(v, list):
        v = [v]
    out = []
    for x in v:
        ok = isinstance(x, kind) and not isinstance(x, bool) or (kind is float and isinstance(x, int))
        if not ok or (kind is float and not (math.isfinite(x) and x > 0)):
            raise BadInput(
                f"{where}: {key}: {x!r} is not a {'positive number' if kind is float else kind.__name__}"
            )
        out.append(x)
    return tuple(out)


def _strings(doc: dict, key: str, where: str, default: tuple) -> tuple:
    """A list key of words or file names (one value alone is a list of one)."""
    if key not in doc:
        return default
    v = doc[key] if isinstance(doc[key], list) else [doc[key]]
    for x in v:
        if isinstance(x, bool) and key == "gravity":  # YAML 1.1 reads a bare off as false
            continue
        if not isinstance(x, str) or not x.strip():
            raise BadInput(f"{where}: {key}: {x!r} is not a name or a file name")
    return tuple("off" if x is False else "on" if x is True else x for x in v)


def _beside(path: Path, name: str) -> str:
    """A file name relative to the spec's folder (a name without a suffix is a shipped one)."""
    return name if Path(name).suffix == "" else str((path.parent / name).resolve())


def _as_key(message: str, where: str) -> str:
    """design's refusal with its option named as the spec key (``--gravity:`` -> ``gravity:``)."""
    for option, key in _OPTION_KEYS.items():
        if message.startswith(option):
            return f"{where}: {key}{message[len(option):]}"
    return f"{where}: {message}"


def load_spec(path: Path, *, yes: bool = False) -> GridSpec:
    """Read and check a spec file; BadInput (one line naming the file and key) for a bad one."""
    path = Path(path)
    if not path.is_file():
        raise BadInput(f"{path}: no such file" if not path.exists() else f"{path}: not a regular file")
    try:
        doc = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise BadInput(f"{path}: not YAML ({' '.join(str(exc).split())[:120]})") from None
    if not isinstance(doc, dict):
        raise BadInput(f"{path}: a study spec is a mapping (targets:, voxel_lengths_mm:, ...)")
    unknown = sorted(set(map(str, doc)) - set(LIST_KEYS) - set(SCALAR_KEYS))
    if unknown:
        raise BadInput(f"{path}: unknown key {unknown[0]!r} (known: {', '.join(LIST_KEYS + SCALAR_KEYS)})")
    for key in ("targets", "voxel_lengths_mm"):
        if key not in doc:
            raise BadInput(f"{path}: {key}: required")
    where = str(path)
    targets = tuple(
        str(t) for t in (doc["targets"] if isinstance(doc["targets"], list) else [doc["targets"]])
    )
    materials = tuple(_beside(path, m) for m in _strings(doc, "materials", where, ()))
    profile = doc.get("profile")
    if profile is not None and (not isinstance(profile, str) or not profile.strip()):
        raise BadInput(f"{where}: profile: {profile!r} is not a profile name or file")
    profile = None if profile is None else _beside(path, profile)
    gravity = _strings(doc, "gravity", where, ("off",))
    for g in gravity:
        _gravity_word(g, where)
    mats: tuple[str | None, ...] = materials if "materials" in doc else (None,)
    states = tuple(_beside(path, f) for f in _strings(doc, "states", where, ())) if "states" in doc else (None,)
    spec = GridSpec(
        targets=tuple(_beside(path, t) for t in targets),
        voxel_lengths_mm=tuple(float(v) for v in _list(doc, "voxel_lengths_mm", where, float, ())),
        layers=_list(doc, "layers", where, int, (None,)),
        fields_mT=tuple(None if b is None else float(b) for b in _list(doc, "fields_mT", where, float, (None,))),
        seeds=_list(doc, "seeds", where, int, (0,)),
        method=str(doc.get("method", "auto")),
        generations=doc.get("generations"),
        population=doc.get("population"),
        job_timeout_s=check_timeout(doc.get("job_timeout_s"), f"{path}: job_timeout_s"),
        materials=mats, gravity=gravity,
        robust=_robust(doc, where), profile=profile,
        inks=resolve_inks(mats, profile, where) if mats else (),
        states=states, state_sets=tuple(None if f is None else states_entry(f, where) for f in states),
    )  # fmt: skip
    if spec.size == 0:
        empty = [k for k in LIST_KEYS if not getattr(spec, k)]
        raise BadInput(f"{path}: empty grid ({', '.join(empty)}: no values)")
    if spec.size > MAX_JOBS and not yes:
        raise BadInput(f"{path}: {spec.size:,} jobs (over {MAX_JOBS:,}); give --yes to run them")
    _check_jobs(spec, where)
    return spec


def _gravity_word(g: str, where: str) -> None:
    from design.inputs import GRAVITY_CHOICES
    from design.request import RequestError, parse_choice

    try:
        parse_choice(g, "--gravity", GRAVITY_CHOICES)
    except RequestError as exc:
        raise BadInput(_as_key(str(exc), where)) from None


def _robust(doc: dict, where: str) -> dict[str, Any] | None:
    """robust, robust_objective, robust_samples -> the job's canonical robust entry (design.robust's
    parse: the tolerances in canonical order, the defaults filled in), or None."""
    from design.robust import robust_spec
    from design.tolerance import ToleranceError

    try:
        rs = robust_spec(doc.get("robust"), doc.get("robust_objective"), doc.get("robust_samples"))
    except ToleranceError as exc:
        raise BadInput(_as_key(str(exc), where)) from None
    return None if rs is None else {"tolerances": rs.spec, "objective": rs.objective, "samples": rs.samples}


def material_entry(mf: Any) -> dict[str, Any]:
    """A material file as a job holds it: its name, the sha256 of its values (what a design file
    records), the layer height and width it prints at, and the values (so a worker needs no file)."""
    from design.validate import to_dict

    beam = {k: v for k in ("layer_height_mm", "width_mm") if (v := getattr(mf, k)) is not None}
    return {"name": mf.name, "sha256": mf.sha256, "material": to_dict(mf.material), **beam}


def material_of(entry: dict[str, Any]) -> Any:
    """The MaterialFile of a job's material entry (checked against its sha256)."""
    from design.materialfile import material_from_dict

    mf = material_from_dict({k: v for k, v in entry.items() if k != "sha256"}, "job material")
    if mf.sha256 != entry["sha256"]:
        raise BadInput(f"job material {entry['name']}: its values do not hash to its sha256")
    return mf


def resolve_inks(materials: tuple[str | None, ...], profile: str | None, where: str) -> tuple[dict, ...]:
    """Each material's part of a job: with a profile, the beam it prints and its ink where not given
    (fab.job.mainjob.for_profile, as `voxfab design --profile` designs; a material must agree with the
    profile's ink); the material file read and held by value (material_entry)."""
    from design.inputs import load_material_option
    from design.request import RequestError

    prof = None
    if profile is not None:
        from fab.profiles import load_profile

        try:
            prof = load_profile(profile)
        except BadInput as exc:
            raise BadInput(f"{where}: profile: {exc}") from None
    out = []
    for m in materials:
        opts: dict[str, Any] = {} if m is None else {"material": m}
        if prof is not None:
            from fab.job.mainjob import for_profile

            try:
                opts = for_profile(prof, profile, opts)
            except BadInput as exc:
                raise BadInput(_as_key(str(exc), where)) from None
        ink: dict[str, Any] = {}
        if opts.get("material") is not None:
            try:
                ink["material"] = material_entry(load_material_option(opts["material"]))
            except RequestError as exc:
                raise BadInput(_as_key(str(exc), where)) from None
        ink.update({k: float(opts[k]) for k in ("layer_height_mm", "width_mm", "magnetization_kA_m") if opts.get(k) is not None})
        out.append(ink)
    return tuple(out)


def states_entry(path: str, where: str) -> dict[str, Any]:
    """A states file as a job holds it: its name and states by value (design.states' to_data), a
    target goal's curve file by its absolute path (as a curve target of the grid is)."""
    from design.states import StatesError, load_states

    try:
        sf = load_states(path)
    except StatesError as exc:
        raise BadInput(f"{where}: states: {exc}") from None
    data = []
    for st in sf.states:
        d = st.to_data()
        tgt = d["goal"].get("target")
        if isinstance(tgt, dict) and "file" in tgt:
            d["goal"]["target"] = {**tgt, "file": str((Path(path).parent / tgt["file"]).resolve())}
        data.append(d)
    return {"name": sf.name, "states": data}


def states_of(entry: dict[str, Any]) -> tuple[Any, ...]:
    """The State objects of a job's states entry."""
    from design.states import STATES_FORMAT, STATES_VERSION, StatesFile
    from design.validate import from_dict

    doc = {"format": STATES_FORMAT, "version": STATES_VERSION, "name": entry["name"], "states": entry["states"]}
    return from_dict(StatesFile, doc, "job states").states


def check_timeout(value: Any, where: str) -> float | None:
    """A job time limit: None, or a positive finite number of seconds (BadInput naming ``where``)."""
    if value is None:
        return None
    ok = (
        isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value > 0
    )
    if not ok:
        raise BadInput(f"{where}: {value!r} is not a positive number of seconds")
    return float(value)


def _check_jobs(spec: GridSpec, where: str) -> None:
    """Resolve a job for every (target, length, material, gravity, states) and every layer count and field:
    a bad target, length, setting or combination (gravity on the inchworm, robust with gravity) is
    refused before any work (layers and fields, checked once each with the first of the others)."""
    jobs = spec.jobs()
    base = jobs[0]
    seen = set()
    for job in jobs:  # every distinct (target, length, material, gravity), the first layers, field, seed
        k = (job["target"], job["voxel_length_mm"], job["layers"], job["field_mT"], job["seed"],
             job.get("material", {}).get("sha256"), job.get("gravity"), (job.get("states") or {}).get("name"),
             str(job.get("states")))  # fmt: skip
        if (job["layers"], job["field_mT"], job["seed"]) == (base["layers"], base["field_mT"], base["seed"]):
            if k not in seen:
                seen.add(k)
                request_of(job, where)
    for n in spec.layers:
        request_of({**base, "layers": n}, where)
    for b in spec.fields_mT:
        request_of({**base, "field_mT": None if b is None else float(b)}, where)


def design_options(job: dict[str, Any]) -> Any:
    """The job's DesignOptions: exactly what `voxfab design` with the same options builds."""
    from design.request import DesignOptions

    rb = job.get("robust") or {}
    extra = {k: job[k] for k in ("gravity", "layer_height_mm", "width_mm", "magnetization_kA_m") if k in job}
    if "material" in job:
        extra["material"] = material_of(job["material"])
    if rb:
        extra.update(robust=rb["tolerances"], robust_objective=rb["objective"], robust_samples=rb["samples"])
    return DesignOptions(
        voxel_length_mm=job["voxel_length_mm"], layers=job["layers"], field_mT=job["field_mT"],
        seed=job["seed"], method=job["method"], generations=job["generations"],
        population=job["population"], **extra,
    )  # fmt: skip


def request_of(job: dict[str, Any], where: str | None = None) -> Any:
    """The job's DesignRequest; BadInput (with ``where``: naming the spec, target and length)."""
    from design.request import DesignRequest, RequestError
    from design.robust import check_load_only
    from design.tolerance import ToleranceError

    try:
        rq = DesignRequest.resolve(job["target"], design_options(job))
        if "states" in job:
            _check_states(rq, job["states"])
        elif rq.robust is not None:  # refused by design() itself, after the search's set-up: here before any work
            try:
                check_load_only(rq.material, rq.boundary)
            except ToleranceError as exc:
                raise RequestError(str(exc)) from None
        return rq
    except RequestError as exc:
        prefix = f"{where}: {job['target']} at {job['voxel_length_mm']:g} mm: " if where else ""
        raise BadInput(f"{prefix}{exc}") from None


def _check_states(rq: Any, entry: dict[str, Any]) -> None:
    """`voxfab design --states`'s refusals (the same lines) and the states checked against the beam."""
    from design.multistate import resolve_states
    from design.request import RequestError

    if rq.gravity == "up":
        raise RequestError("--gravity up: not with --state/--states (multi-state designs take gravity down only)")
    if rq.robust is not None:
        raise RequestError("--robust: not with --state/--states (a robust design has one target)")
    resolve_states(states_of(entry), rq.beam, rq.boundary)


__all__ = [
    "JOB_VERSION", "GridSpec", "check_timeout", "design_options", "load_spec", "material_entry",
    "request_of", "resolve_inks",
]  # fmt: skip
