"""Fit an ink's parameters to measured beam shapes (``voxfab calibrate``): least squares on the batched
rod model, standard errors from the Jacobian, and an honest account of what the data can separate.

Parameters are fitted in log space relative to the starting material (x = log(p / p0)), so every
Jacobian column is a relative sensitivity and a degeneracy such as "only M / G matters" is exactly a
linear dependence between columns. Method, identifiability and measured figures: docs/calibration.md.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from design import __version__
from design.calibrate_io import CalibrationError, LoadedMeasurements, LoadedSample, count_data
from design.designfile import Material
from design.materialfile import _NAME, Calibration, FittedValue, MaterialFile
from design.rod import RodProblem, default_steps, solve

G_EARTH = 9.80665
FD_STEP = 1e-4  # central-difference step in log p: truncation ~1e-8, the solver's noise ~1e-6 relative
IDENT_TOL = 1e-3  # a column within this (relative) of the span of the others is not identified
BOUND = math.log(10.0)  # a fit may move each parameter by at most x10 from its start


@dataclass(frozen=True)
class Parameter:
    """A fittable parameter: the material-file key it writes and what it means."""

    name: str
    key: str
    help: str


PARAMETERS = {
    p.name: p
    for p in (
        Parameter("magnetization", "magnetization_kA_m", "M of one filament (kA/m); m_calibration scales with it"),
        Parameter("shear_modulus", "shear_modulus_kPa", "shear modulus G (kPa); E = 2G(1 + nu)"),
        Parameter("youngs_modulus", "shear_modulus_kPa", "the same stiffness fitted as E (nu fixed); written as G"),
        Parameter("layer_height", "layer_height_mm", "printed layer height (mm): every sample's thickness = layers x it"),
        Parameter("density", "density_kg_m3", "density (kg/m^3): seen only by samples under gravity"),
    )
}


def parse_fit(names: str | Sequence[str]) -> tuple[Parameter, ...]:
    """``magnetization,layer_height`` -> the parameters, in order; CalibrationError on a bad list."""
    items = [n.strip() for n in names.split(",")] if isinstance(names, str) else [n.strip() for n in names]
    items = [n for n in items if n]
    if not items:
        raise CalibrationError(f"--fit: name at least one parameter ({', '.join(PARAMETERS)})")
    out: list[Parameter] = []
    for n in items:
        if n not in PARAMETERS:
            raise CalibrationError(f"--fit: unknown parameter {n!r} (known: {', '.join(PARAMETERS)})")
        p = PARAMETERS[n]
        if any(q.key == p.key for q in out):
            raise CalibrationError(f"--fit: {n!r} fits {p.key} twice (shear_modulus and youngs_modulus are one)")
        out.append(p)
    return tuple(out)


def material_name(output: str | Path, name: str | None = None) -> str:
    """The calibrated material's name: ``name`` (checked) or the output file's stem made valid."""
    if name is not None:
        if not _NAME.match(name):
            raise CalibrationError(f"--name {name!r}: 1-64 letters, digits, '.', '_' or '-'")
        return name
    stem = re.sub(r"[^A-Za-z0-9._-]", "-", Path(output).stem).lstrip("._-")[:64]
    return stem or "calibrated"


# --------------------------------------------------------------------------- the model's prediction


@dataclass(frozen=True)
class Params:
    """The physical values one prediction uses: the material and the layer height (None: each sample's)."""

    material: Material
    layer_height_mm: float | None


def start_params(lm: LoadedMeasurements, fit: Sequence[Parameter]) -> Params:
    mat = lm.start.material
    if any(p.name == "density" for p in fit) and not mat.density_kg_m3:
        raise CalibrationError(f"--fit density: the material {lm.start.name!r} has no density_kg_m3 to start from")
    fit_h = any(p.name == "layer_height" for p in fit)
    return Params(mat, (lm.start.layer_height_mm or 0.3) if fit_h else None)


def apply(start: Params, fit: Sequence[Parameter], x: np.ndarray) -> Params:
    """The values at log offsets x (one per fitted parameter) from ``start``."""
    mat, h = start.material, start.layer_height_mm
    changes: dict = {}
    for p, xi in zip(fit, x):
        f = math.exp(float(xi))
        if p.name == "magnetization":
            changes["magnetization_kA_m"] = mat.magnetization_kA_m * f
            if mat.m_calibration is not None:
                changes["m_calibration"] = tuple((lv, m * f) for lv, m in mat.m_calibration)
        elif p.key == "shear_modulus_kPa":
            changes["shear_modulus_kPa"] = mat.shear_modulus_kPa * f
        elif p.name == "density":
            changes["density_kg_m3"] = float(mat.density_kg_m3 or 0.0) * f
        elif p.name == "layer_height":
            h = float(h) * f
    return Params(dataclasses.replace(mat, **changes), h)


def _problem(s: LoadedSample, par: Params, nodes: int) -> RodProblem:
    b, mat = s.beam, par.material
    h = par.layer_height_mm if par.layer_height_mm is not None else b.layer_height_mm
    sign = s.sample.gravity_sign
    angle = math.radians(s.sample.field_angle_deg)
    return RodProblem(
        length_m=b.length_mm * 1e-3,
        width_m=b.width_mm * 1e-3,
        thickness_m=b.layers * h * 1e-3,
        youngs_modulus_Pa=mat.youngs_modulus_Pa(),
        magnetization_A_m=mat.magnetization_A_m(b.voxel_length_mm),
        field_T=s.sample.field_mT * 1e-3,
        field_angle_rad=-angle if sign > 0 else angle,  # gravity up: the mirror image of gravity down
        nodes=nodes,
        gravity_m_s2=G_EARTH if sign else 0.0,
        density_kg_m3=float(mat.density_kg_m3 or 0.0) if sign else 0.0,
    )


def predict(
    samples: Sequence[LoadedSample], param_sets: Sequence[Params], nodes: int = 101, steps: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Centrelines (mm) of every sample under every parameter set: xy (S, P, N, 2) and converged (S, P).

    Batched: jobs with the same length, field angle and gravity load share one solve, the load of each
    carried by its magnetization fractions scaled by q_i / q_max (q multiplies m in the energy)."""
    jobs = [(i, k, _problem(s, par, nodes)) for k, par in enumerate(param_sets) for i, s in enumerate(samples)]
    groups: dict[tuple, list] = {}
    for i, k, pr in jobs:
        key = (pr.length_m, pr.field_angle_rad, float(f"{pr.q_gravity:.12g}"))
        groups.setdefault(key, []).append((i, k, pr))
    xy = np.zeros((len(samples), len(param_sets), nodes, 2))
    conv = np.zeros((len(samples), len(param_sets)), dtype=bool)
    for members in groups.values():
        nvox = math.lcm(*(len(samples[i].beam.fractions) for i, _, _ in members))
        base = max(members, key=lambda m: m[2].q_full)[2]
        rows = [
            np.repeat(samples[i].beam.fractions, nvox // len(samples[i].beam.fractions))
            * (pr.q_full / base.q_full if base.q_full > 0 else 0.0)
            for i, _, pr in members
        ]
        try:
            sol = solve(base, np.array(rows), steps=steps)
        except (ValueError, NotImplementedError) as exc:
            raise CalibrationError(f"rod model: {exc}") from None
        for r, (i, k, _) in enumerate(members):
            y = sol.y_m[r] * (-1.0 if samples[i].sample.gravity_sign > 0 else 1.0)
            xy[i, k, :, 0], xy[i, k, :, 1] = sol.x_m[r] * 1e3, y * 1e3
            conv[i, k] = bool(sol.converged[r])
    return xy, conv


# --------------------------------------------------------------------------- residuals


def point_to_curve(points: np.ndarray, curve: np.ndarray) -> np.ndarray:
    """Signed distance (mm) of each point (k, 2) from the polyline ``curve`` (N, 2): to the nearest point
    on any segment, positive on the left of the curve's direction (root -> tip)."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    a, d = curve[:-1], np.diff(curve, axis=0)
    dd = np.einsum("ij,ij->i", d, d)
    rel = pts[:, None, :] - a[None, :, :]
    t = np.clip(np.einsum("kij,ij->ki", rel, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    off = rel - t[..., None] * d[None]
    dist2 = np.einsum("kij,kij->ki", off, off)
    j = np.argmin(dist2, axis=1)
    k = np.arange(len(pts))
    o, dj = off[k, j], d[j]
    cross = dj[:, 0] * o[:, 1] - dj[:, 1] * o[:, 0]
    return np.where(cross < 0, -1.0, 1.0) * np.sqrt(dist2[k, j])


def residuals_mm(s: LoadedSample, curve: np.ndarray) -> np.ndarray:
    """The sample's residuals (mm): each point's distance from the curve, then tip x and y errors."""
    r = [point_to_curve(s.points, curve)] if len(s.points) else []
    if s.tip is not None:
        r.append(curve[-1] - s.tip)
    return np.concatenate(r) if r else np.zeros(0)


def _sigmas(s: LoadedSample) -> np.ndarray:
    return np.concatenate([s.points_sigma, np.full(2 if s.tip is not None else 0, s.tip_sigma)])


# --------------------------------------------------------------------------- identifiability


@dataclass(frozen=True)
class Combination:
    """A combination of parameters the data determine when the parameters themselves are not separated."""

    expression: str  # e.g. "magnetization_kA_m / shear_modulus_kPa"
    value: float
    std_error: float | None


def _exponent_text(key: str, e: float) -> str:
    if abs(e - round(2 * e) / 2) < 0.02:
        e = round(2 * e) / 2
    if abs(e) < 0.02:
        return ""
    op, a = ("/", -e) if e < 0 else ("*", e)
    return f" {op} {key}" + ("" if a == 1 else f"^{a:g}")


def identify(jac: np.ndarray, fit: Sequence[Parameter]) -> tuple[list[int], dict[int, np.ndarray | None]]:
    """Which parameters the data identify: in --fit order, each whose Jacobian column is not (to
    IDENT_TOL) in the span of those kept before it. Returns (kept, dropped: index -> its column's
    coefficients over the kept ones, or None when it changes no predicted point)."""
    norms = np.linalg.norm(jac, axis=0)
    scale = float(norms.max()) if norms.size else 0.0
    kept: list[int] = []
    dropped: dict[int, np.ndarray | None] = {}
    for j in range(len(fit)):
        if not norms[j] > 1e-9 * scale:
            dropped[j] = None
            continue
        if kept:
            coef, *_ = np.linalg.lstsq(jac[:, kept], jac[:, j], rcond=None)
            if np.linalg.norm(jac[:, j] - jac[:, kept] @ coef) < IDENT_TOL * norms[j]:
                dropped[j] = coef
                continue
        kept.append(j)
    return kept, dropped


def _hint(keys: set[str], gravity: bool) -> str:
    """Why these parameters cannot be told apart, and what data would (docs/calibration.md)."""
    out = []
    if "density_kg_m3" in keys and not gravity:
        out.append("density acts only under gravity: add samples with gravity_angle_deg")
    elif gravity and "density_kg_m3" in keys and len(keys) >= 3:
        out.append(
            "every load is relative to the stiffness: q ~ M / (G h^2), q_g ~ rho / (G h^2), so shapes fix only "
            "M / rho and G h^2 / rho; give one of them (e.g. a weighed density) and fit the rest"
        )
    if not gravity and "magnetization_kA_m" in keys and keys & {"shear_modulus_kPa", "layer_height_mm"}:
        out.append(
            "with magnetic loads only, M, G and h enter only through q = 12 M B L^2 / (E t^2); samples under "
            "gravity (known density) separate M from G h^2"
        )
    if {"shear_modulus_kPa", "layer_height_mm"} <= keys:
        out.append(
            "G and the layer height h enter every load of the rod model only as G h^2 (q = 12 M B L^2 / (E t^2), "
            "q_g = 12 rho g L^3 / (E t^2)): no shape separates them; measure the thickness and fix layer_height"
        )
    return "; ".join(out) or "the samples do not load the beam in ways that tell them apart"


# --------------------------------------------------------------------------- the fit


@dataclass
class SampleFit:
    label: str
    rms_mm: float
    tip_error_mm: float | None
    converged: bool


@dataclass
class CalibrationResult:
    """What a fit found: per parameter its value, standard error and whether it is identified; the
    combinations the data determine instead; residuals; shapes at the start and at the fit."""

    fit: tuple[Parameter, ...]
    start_values: list[float]
    values: list[float]
    std_errors: list[float | None]
    identified: list[bool]
    combinations: list[Combination]
    reason: str | None
    converged: bool
    message: str
    evaluations: int
    data: int
    dof: int
    residuals_mm: np.ndarray
    rms_mm: float
    per_sample: list[SampleFit]
    shapes_start: np.ndarray  # (S, N, 2) mm
    shapes_fit: np.ndarray
    params: Params
    condition: float

    @property
    def not_identified(self) -> tuple[str, ...]:
        return tuple(p.key for p, ok in zip(self.fit, self.identified) if not ok)

    def table(self) -> list[dict]:
        """One row per parameter (value, std error, relative error, identified)."""
        rows = []
        for p, v0, v, se, ok in zip(self.fit, self.start_values, self.values, self.std_errors, self.identified):
            rows.append({
                "parameter": p.name, "key": p.key, "start": v0, "value": v, "std_error": se,
                "relative_std_error": None if se is None else se / v, "identified": ok,
            })  # fmt: skip
        return rows

    def to_dict(self) -> dict:
        return {
            "converged": self.converged,
            "message": self.message,
            "evaluations": self.evaluations,  # parameter sets solved (steps and Jacobians)
            "data": self.data,
            "dof": self.dof,
            "parameters": self.table(),
            "not_identified": list(self.not_identified),
            "reason": self.reason,
            "combinations": [dataclasses.asdict(c) for c in self.combinations],
            "residual_rms_mm": self.rms_mm,
            "samples": [dataclasses.asdict(s) for s in self.per_sample],
            "jacobian_condition": self.condition if math.isfinite(self.condition) else None,
        }

    def material_file(self, lm: LoadedMeasurements, name: str) -> MaterialFile:
        """The starting material with the fitted values, their sources and the calibration record."""
        st = lm.start
        fitted = {}
        sources = dict(st.sources or {})
        tag = f"voxfab calibrate: fitted to {lm.path.name} ({len(lm.samples)} samples)"
        for row in self.table():
            se = None if row["std_error"] is None else _sig(row["std_error"], 3)
            fitted[row["key"]] = FittedValue(_sig(row["value"], 6), se, row["identified"])
            if row["identified"]:
                sources[row["key"]] = f"{tag}: {row['value']:.5g} +- {se:.2g}"
                if row["key"] == "magnetization_kA_m" and st.material.m_calibration is not None:
                    sources["m_calibration"] = f"{tag}: {st.name}'s scaled by the fitted M"
        cal = Calibration(
            fitted=fitted,
            not_identified=self.not_identified,
            reason=self.reason,
            residual_rms_mm=round(self.rms_mm, 6),
            residuals_mm=tuple(round(float(r), 5) for r in self.residuals_mm),
            samples=len(lm.samples),
            measurements=lm.path.name,
            measurements_sha256=lm.sha256,
            tool_version=__version__,
        )
        mat = self.params.material
        mat = dataclasses.replace(
            mat,
            shear_modulus_kPa=_sig(mat.shear_modulus_kPa, 6),
            magnetization_kA_m=_sig(mat.magnetization_kA_m, 6),
            m_calibration=None if mat.m_calibration is None else tuple((a, _sig(b, 6)) for a, b in mat.m_calibration),
            density_kg_m3=None if mat.density_kg_m3 is None else _sig(mat.density_kg_m3, 6),
        )
        h = self.params.layer_height_mm if self.params.layer_height_mm is not None else st.layer_height_mm
        return MaterialFile(
            name=name,
            material=mat,
            description=f"{st.name} calibrated by voxfab calibrate from {lm.path.name}",
            sources=sources,
            layer_height_mm=None if h is None else _sig(h, 6),
            width_mm=st.width_mm,
            calibration=cal,
        )


def _sig(v: float, digits: int) -> float:
    """``v`` to ``digits`` significant digits (far below any standard error: a file a person reads)."""
    return float(f"{v:.{digits}g}")


def _value(par: Params, p: Parameter) -> float:
    if p.name == "layer_height":
        return float(par.layer_height_mm)  # type: ignore[arg-type]
    return float(getattr(par.material, p.key))


def calibrate(
    lm: LoadedMeasurements,
    fit: str | Sequence[str],
    *,
    nodes: int = 101,
    max_evaluations: int = 100,
    on_evaluation: Callable[[int], None] | None = None,
) -> CalibrationResult:
    """Fit the parameters named in ``fit`` to the measured shapes. CalibrationError when the fit
    cannot be posed (no more data than parameters, nothing identified); a fit that ran out of
    evaluations or whose shapes did not converge comes back with ``converged`` False."""
    params = parse_fit(fit)
    samples = lm.samples
    n = count_data(samples)
    if n <= len(params):
        raise CalibrationError(
            f"{lm.path}: {n} measured values for {len(params)} parameters: a fit needs more data than "
            "parameters (each point gives one value, each tip two)"
        )
    start = start_params(lm, params)
    sig = np.concatenate([_sigmas(s) for s in samples])
    xy0, _ = predict(samples, [start], nodes)
    q_eff = max(_problem(s, start, nodes).q_full * float(np.max(np.abs(s.beam.fractions))) for s in samples)
    steps = max(2, default_steps(3.0 * q_eff))  # one ramp for every evaluation: no branch hopping
    count = [0]

    def weighted(xs: Sequence[np.ndarray], which: Sequence[Parameter]) -> tuple[np.ndarray, np.ndarray]:
        sets = [apply(start, which, x) for x in xs]
        xy, conv = predict(samples, sets, nodes, steps)
        count[0] += len(sets)
        if on_evaluation is not None:
            on_evaluation(count[0])
        res = np.stack([np.concatenate([residuals_mm(s, xy[i, k]) for i, s in enumerate(samples)]) for k in range(len(sets))])
        # a shape that did not converge is its last iterate (flagged); never a NaN for least_squares
        return np.nan_to_num(res / sig, nan=1e6, posinf=1e6, neginf=-1e6), conv

    def jacobian(x: np.ndarray, which: Sequence[Parameter]) -> np.ndarray:
        xs = [x + d * FD_STEP * e for e in np.eye(len(x)) for d in (1.0, -1.0)]
        r, _ = weighted(xs, which)
        return ((r[0::2] - r[1::2]) / (2.0 * FD_STEP)).T

    kept, dropped = identify(jacobian(np.zeros(len(params)), params), params)
    if not kept:
        raise CalibrationError(
            f"{lm.path}: none of {', '.join(p.name for p in params)} changes a predicted shape of these samples"
        )
    which = [params[j] for j in kept]
    sol = least_squares(
        lambda x: weighted([x], which)[0][0],
        np.zeros(len(which)),
        jac=lambda x: jacobian(x, which),
        bounds=(-BOUND, BOUND),
        max_nfev=max_evaluations,
        x_scale=1.0,
    )
    r, conv = weighted([sol.x], which)
    r = r[0]
    jac = jacobian(sol.x, which)
    dof = n - len(which)
    s2 = float(r @ r) / dof
    sv = np.linalg.svd(jac, compute_uv=False)
    condition = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    try:
        cov = np.linalg.inv(jac.T @ jac) * s2
    except np.linalg.LinAlgError:
        cov = np.full((len(which), len(which)), np.nan)
    rel_se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    fitted = apply(start, which, sol.x)
    at_bound = np.abs(sol.x) > BOUND * (1 - 1e-6)
    ok = bool(sol.status > 0 and conv.all() and not at_bound.any() and np.all(np.isfinite(rel_se)))
    if sol.status <= 0:
        message = f"least_squares stopped after {sol.nfev} steps without converging ({sol.message})"
    elif not conv.all():
        bad = [samples[i].label for i in np.flatnonzero(~conv[:, 0])]
        message = f"the rod model did not converge for {', '.join(bad)} at the fitted values"
    elif at_bound.any():
        message = f"{', '.join(which[j].name for j in np.flatnonzero(at_bound))} reached x10 of the start: check units"
    else:
        message = f"converged after {sol.nfev} least-squares steps ({sol.message})"
    values, ses, ident = [], [], []
    for j, p in enumerate(params):
        v0 = _value(start, p)
        if j in kept:
            v = _value(fitted, p)
            values.append(v)
            ses.append(float(v * rel_se[kept.index(j)]))
            ident.append(True)
        else:
            values.append(v0)
            ses.append(None)
            ident.append(False)
    combos, reasons = _combinations(params, kept, dropped, start, fitted, rel_se, lm.has_gravity)
    res_mm = r * sig
    per, off = [], 0
    for i, s in enumerate(samples):
        k = len(s.points) + (2 if s.tip is not None else 0)
        rs = res_mm[off : off + k]
        off += k
        tip = float(np.hypot(*rs[-2:])) if s.tip is not None else None
        per.append(SampleFit(s.label, float(np.sqrt(np.mean(rs**2))), tip, bool(conv[i, 0])))
    xy1, _ = predict(samples, [fitted], nodes, steps)
    return CalibrationResult(
        fit=params, start_values=[_value(start, p) for p in params], values=values, std_errors=ses,
        identified=ident, combinations=combos, reason="; ".join(reasons) or None, converged=ok,
        message=message, evaluations=count[0], data=n, dof=dof, residuals_mm=res_mm,
        rms_mm=float(np.sqrt(np.mean(res_mm**2))), per_sample=per, shapes_start=xy0[:, 0],
        shapes_fit=xy1[:, 0], params=fitted, condition=condition,
    )  # fmt: skip


def _combinations(params, kept, dropped, start, fitted, rel_se, gravity) -> tuple[list[Combination], list[str]]:
    """For the parameters the data do not identify: the combinations they determine instead (near the
    start the shapes depend on x_k + sum_j C_kj x_j, i.e. on p_k * prod_j p_j^C_kj), and why."""
    combos: list[Combination] = []
    reasons: list[str] = []
    lin = [j for j, c in dropped.items() if c is not None]
    for r, k in enumerate(kept):
        expr, val = params[k].key, _value(fitted, params[k])
        for j in lin:
            c = float(dropped[j][r])  # type: ignore[index]
            term = _exponent_text(params[j].key, c)
            if term:
                expr += term
                val *= _value(start, params[j]) ** c
        if expr != params[k].key:
            combos.append(Combination(expr, val, float(abs(val) * rel_se[r])))
    for j, coef in dropped.items():
        if coef is None:
            key = params[j].key
            reasons.append(f"{key} changes no predicted point of these samples ({_hint({key}, gravity)})")
    if lin:
        names = [params[j].key for j in lin]
        keys = set(names) | {params[k].key for k in kept}
        found = ", ".join(f"{c.expression} = {c.value:.5g}" for c in combos) or "the fitted parameters"
        reasons.append(
            f"{', '.join(names)} {'is' if len(names) == 1 else 'are'} not identified (kept at the start): "
            f"these data determine only {found}; {_hint(keys, gravity)}"
        )
    return combos, reasons


__all__ = [
    "CalibrationResult",
    "Combination",
    "PARAMETERS",
    "Parameter",
    "Params",
    "SampleFit",
    "apply",
    "calibrate",
    "identify",
    "material_name",
    "parse_fit",
    "point_to_curve",
    "predict",
    "residuals_mm",
]
