"""Tolerance-aware (robust) design: the search's objective is the mean or the worst fitness over a
fixed set of tolerance samples (design.tolerance) instead of the nominal fitness.

``RobustEvaluator`` is a drop-in for design.search.Evaluator (as design.multistate.StatesEvaluator
is): each batch of P designs becomes P x K rows of ONE rod call. Without gravity a sample changes the
cantilever's load only by a factor f (design.tolerance), and the shape at load f q of a design m is
the shape at load q of the design f m; so the problem is built once at f_max q and row (p, k) is
levels_p / n x f_k / f_max (fractions stay within [-1, 1]). Exact, not an approximation:
tests/test_robust.py checks it against RodProblems built with the changed thickness, M, B and E.
Gravity (q_gravity has its own dependence on t and none on M, B) and the inchworm's contact are
refused with one line rather than scored wrongly. Budget and figures: docs/robust.md.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from design.designfile import Beam, Field, Material
from design.fitness import NONCONVERGED_FITNESS, fitness
from design.rod import solve
from design.search import DEFAULT_BATCH, EXHAUSTIVE_LIMIT, Evaluator, SearchError, SearchSettings
from design.targets import Target
from design.tolerance import (
    DEFAULT_SAMPLES,
    SampleSet,
    Tolerance,
    ToleranceError,
    check_samples,
    draw_samples,
    parse_tolerances,
    spec_text,
)

OBJECTIVES = ("mean", "worst")
DEFAULT_OBJECTIVE = "worst"
# The EA's generations when --robust is given and --generations is not: each design costs K rows, so
# 20 generations (plus the memetic step) cost about 3x the nominal 60 at K = 16 (docs/robust.md).
ROBUST_GENERATIONS = 20
# worst objective: a design is first solved at the nominal point and the two extreme-load corners; the
# worst of those is a lower bound on its worst over all K, and only a design whose bound beats the
# SCREEN_KEEP-th best exact worst found so far is solved at the other K - 3 (docs/robust.md)
SCREEN_KEEP = 100


@dataclass(frozen=True)
class RobustSpec:
    """What a robust design is scored on: tolerances, objective (mean | worst), K samples and the seed
    they are drawn from (the design's seed)."""

    tolerances: tuple[Tolerance, ...]
    objective: str = DEFAULT_OBJECTIVE
    samples: int = DEFAULT_SAMPLES

    @property
    def spec(self) -> str:
        return spec_text(self.tolerances)

    def sample_set(self, seed: int) -> SampleSet:
        return draw_samples(self.tolerances, self.samples, seed)


def robust_spec(text: Any, objective: Any = None, samples: Any = None) -> RobustSpec | None:
    """--robust, --robust-objective, --robust-samples -> a RobustSpec (None without --robust).
    Raises ToleranceError naming the option."""
    if text is None:
        if objective is not None or samples is not None:
            which = "--robust-objective" if objective is not None else "--robust-samples"
            raise ToleranceError(f"{which}: only with --robust (e.g. --robust layer_height=10%)")
        return None
    tols = parse_tolerances(text)
    obj = DEFAULT_OBJECTIVE if objective is None else objective
    if obj not in OBJECTIVES:
        raise ToleranceError(f"--robust-objective: must be mean or worst, got {obj!r}")
    k = DEFAULT_SAMPLES if samples is None else check_samples(samples)
    return RobustSpec(tols, obj, k)


def check_load_only(material: Material, boundary: str, option: str = "--robust") -> None:
    """ToleranceError unless the samples are scaled loads: a cantilever without gravity."""
    if boundary != "cantilever":
        raise ToleranceError(
            f"{option}: robust design is for a cantilever (this beam is {boundary}): the inchworm's ground "
            "contact and weight do not scale with the magnetic load"
        )
    if material.gravity:
        raise ToleranceError(
            f"{option}: not with gravity on: the weight does not scale with M and B as the magnetic load "
            "does, so the samples would need a rod problem each (docs/robust.md)"
        )


def robust_settings(settings: SearchSettings, spec: RobustSpec, generations_given: bool) -> SearchSettings:
    """The search settings for K-sample designs: ROBUST_GENERATIONS unless --generations was given; the
    exhaustive limit and batch divided by K, so ``auto`` enumerates only spaces it can afford."""
    k = spec.samples
    return dataclasses.replace(
        settings,
        generations=settings.generations if generations_given else ROBUST_GENERATIONS,
        exhaustive_limit=max(1, EXHAUSTIVE_LIMIT // k),
        batch_size=max(1, DEFAULT_BATCH // k),
    )


class RobustEvaluator(Evaluator):
    """Batched, cached robust fitness: the mean or worst over ``samples`` of each design's fitness,
    all P x K rows in one rod call (see the module docstring)."""

    def __init__(
        self,
        target: Target,
        beam: Beam,
        material: Material,
        field_: Field,
        samples: SampleSet,
        objective: str = DEFAULT_OBJECTIVE,
        *,
        nodes: int = 101,
        fitness_mode: str = "auto",
    ) -> None:
        check_load_only(material, "cantilever")
        if objective not in OBJECTIVES:
            raise ToleranceError(f"--robust-objective: must be mean or worst, got {objective!r}")
        super().__init__(target, beam, material, field_, "cantilever", nodes, None, fitness_mode)
        f = samples.load_factor
        self.samples, self.objective = samples, objective
        self.f_max = float(np.max(f))
        self.row_scale = f / self.f_max
        base = self.problem  # at the nominal field (field_max_mT stays the nominal: no co-design)
        self.problem = dataclasses.replace(base, magnetization_A_m=base.magnetization_A_m * self.f_max)
        self.rod_rows = 0
        corners = [i for i, kind in enumerate(samples.kinds) if kind != "drawn"]
        self.screen = objective == "worst" and samples.size > len(corners) >= 2
        self.first = np.array(corners, dtype=int)
        self.rest = np.array([i for i in range(samples.size) if i not in corners], dtype=int)
        self.exact: list[float] = []  # the exact worst of every fully solved, converged design
        self.screened_out = 0

    def measure(self, levels: np.ndarray, which: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Fitness and converged flags (P, K') of levels (P, m) at the samples ``which`` (default all
        K), in one rod call."""
        lv = np.asarray(levels, dtype=int).reshape(-1, self.beam.voxels)
        scale = self.row_scale if which is None else self.row_scale[which]
        p, k = len(lv), len(scale)
        rows = (lv.astype(float)[:, None, :] / self.layers) * scale[None, :, None]
        sol = solve(self.problem, rows.reshape(p * k, -1))
        self.rod_rows += p * k
        f = fitness(self.target, sol.x_m, sol.y_m, sol.converged, self.beam.length_mm, self.mode)
        conv = np.asarray(sol.converged, bool) & (f < NONCONVERGED_FITNESS)
        return f.reshape(p, k), conv.reshape(p, k)

    def objective_of(self, fit: np.ndarray, conv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(P,) mean or worst of fit (P, K); a design is converged when every sample is."""
        ok = np.all(conv, axis=1)
        val = np.max(fit, axis=1) if self.objective == "worst" else np.mean(fit, axis=1)
        return np.where(ok, val, NONCONVERGED_FITNESS), ok

    def _solve(self, levels: np.ndarray, field_mT: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        if field_mT is not None:
            raise SearchError("co-design of the field is not available for a robust design")
        if not self.screen:
            fit, conv = self.measure(levels)
            self.solves += len(fit)
            return self.objective_of(fit, conv)
        lv = np.asarray(levels, dtype=int).reshape(-1, self.beam.voxels)
        self.solves += len(lv)
        bound, ok = self.objective_of(*self.measure(lv, self.first))
        full = ok & (bound < self._threshold())
        self.screened_out += int(np.sum(ok & ~full))
        if full.any():
            fr, cr = self.measure(lv[full], self.rest)
            okf = np.all(cr, axis=1)
            val = np.where(okf, np.maximum(bound[full], np.max(fr, axis=1)), NONCONVERGED_FITNESS)
            bound[full], ok[full] = val, okf
            self.exact.extend(float(v) for v in val[okf])
        return bound, ok

    def _threshold(self) -> float:
        """The SCREEN_KEEP-th best exact worst so far (inf before there are that many): a design whose
        lower bound is no better can neither be the optimum nor enter the hall of fame."""
        if len(self.exact) < SCREEN_KEEP:
            return float("inf")
        ex = np.asarray(self.exact)
        kth = float(np.partition(ex, SCREEN_KEEP - 1)[SCREEN_KEEP - 1])
        self.exact = sorted(self.exact)[: 4 * SCREEN_KEEP] if len(self.exact) > 16 * SCREEN_KEEP else self.exact
        return kth


def robust_evaluator(request: Any) -> RobustEvaluator:
    """The evaluator for a DesignRequest with ``robust`` set (samples drawn from its seed)."""
    rq, spec = request, request.robust
    check_load_only(rq.material, rq.boundary)
    return RobustEvaluator(
        rq.target, rq.beam, rq.material, rq.field, spec.sample_set(rq.settings.seed), spec.objective,
        nodes=rq.settings.nodes, fitness_mode=rq.settings.fitness_mode,
    )  # fmt: skip


def robust_stats(ev: RobustEvaluator, spec: RobustSpec) -> dict[str, Any]:
    """What the design file's ``search`` entry adds for a robust search."""
    return {
        "robust": {
            "tolerances": spec.spec,
            "objective": spec.objective,
            "samples": spec.samples,
            "rod_rows": ev.rod_rows,
            "screened_out": ev.screened_out,
        }
    }


__all__ = [
    "DEFAULT_OBJECTIVE",
    "OBJECTIVES",
    "ROBUST_GENERATIONS",
    "RobustEvaluator",
    "RobustSpec",
    "check_load_only",
    "robust_evaluator",
    "robust_settings",
    "robust_spec",
    "robust_stats",
]
