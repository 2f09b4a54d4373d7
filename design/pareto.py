"""The Pareto front of a multi-state design over its states' scores (`voxfab design --pareto`).

NSGA-II (DEAP's ``selNSGA2`` survivor selection, (mu + lambda), the weighted-sum EA's operators:
two-point crossover, uniform-integer mutation), or every design when the space is small (the same
``auto`` rule as the weighted-sum search). The front returned is the non-dominated set of every
design the search evaluated (an archive, so a member NSGA-II later dropped is kept), one design per
distinct score vector, designs that failed to converge in any state left out. docs/multistate.md.
"""

from __future__ import annotations

import json
import math
import random
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from deap import algorithms, base, creator, tools

from design.request import DesignRequest, NotConvergedError, RequestError
from design.search import (
    DEFAULT_BATCH,
    DEFAULT_GENERATIONS,
    DEFAULT_POPULATION,
    GenerationStats,
    ProgressCallback,
    space_size,
)
from design.states import State


def dominates(a: Sequence[float], b: Sequence[float], tol: float = 0.0) -> bool:
    """a is no worse than b in every score and better in one (minimisation), by more than ``tol``.
    (The rod model's round-off depends on the batch a design is solved in, ~1e-15: compare designs
    solved in different batches with a small ``tol``.)"""
    return all(x <= y + tol for x, y in zip(a, b)) and any(x < y - tol for x, y in zip(a, b))


def nondominated(scores: np.ndarray) -> np.ndarray:
    """Indices of the non-dominated rows of ``scores`` (P, S), one per distinct vector (the first),
    in lexicographic order of the scores. A dominating row sorts before the rows it dominates, so one
    pass against the front so far decides each row."""
    s = np.asarray(scores, float)
    if len(s) == 0:
        return np.zeros(0, dtype=int)
    order = np.lexsort(s.T[::-1])
    front: list[int] = []
    fv = np.empty((0, s.shape[1]))
    for i in order:
        v = s[i]
        if len(front) and np.any(np.all(fv <= v, axis=1)):  # dominated, or equal to a member
            continue
        front.append(int(i))
        fv = np.vstack([fv, v])
    return np.array(front, dtype=int)


@dataclass(frozen=True)
class FrontResult:
    """A Pareto front: each member's levels, per-state outcomes and weighted score; every converged
    design evaluated (its score vector), for the picture; the search record."""

    request: DesignRequest
    states: tuple[State, ...]
    members: tuple[tuple[tuple[int, ...], tuple[Any, ...], float], ...]  # levels, StateOutcome per state, weighted
    evaluated: np.ndarray  # (Q, S) score vectors of every converged design evaluated
    method: str
    evaluations: int
    space_size: int
    wall_s: float
    generations: int | None
    warnings: tuple[str, ...]
    mirror: tuple[tuple[int, int, str], ...]

    @property
    def labels(self) -> list[str]:
        return [st.title(i) for i, st in enumerate(self.states)]

    def summary(self, output: Path | str | None, plots: list[Path]) -> dict[str, Any]:
        """The front file and `voxfab design --pareto --json`."""
        b = self.request.beam
        return {
            "output": None if output is None else str(output), "pareto": True, "method": self.method,
            "evaluations": self.evaluations, "space_size": self.space_size, "generations": self.generations,
            "wall_s": round(self.wall_s, 3), "length_mm": b.length_mm, "voxels": b.voxels, "layers": b.layers,
            "boundary": self.request.boundary, "seed": self.request.settings.seed,
            "states": [st.to_data() for st in self.states],
            "front": [
                {"levels": list(lv), "weighted": w, "states": [o.summary(i) for i, o in enumerate(outs)]}
                for lv, outs, w in self.members
            ],
            "mirror_pairs": [[i + 1, j + 1, rel] for i, j, rel in self.mirror],
            "plots": [str(p) for p in plots], "warnings": list(self.warnings),
        }  # fmt: skip

    def rows(self) -> list[list[str]]:
        """The front table: member, levels, each state's score (met or not), the weighted score."""
        out = []
        for k, (lv, outs, w) in enumerate(self.members):
            cells = [f"{o.fitness:.4g}" + {True: " ok", False: " NO", None: ""}[o.satisfied] for o in outs]
            out.append([str(k + 1), " ".join(f"{v:+d}" for v in lv), *cells, f"{w:.4g}"])
        return out

    def front_png(self) -> bytes:
        """Two states: every evaluated design's scores and the front (PNG)."""
        from design.plots import figure_png_bytes, front_figure

        f = np.array([[o.fitness for o in outs] for _, outs, _ in self.members])
        fig = front_figure(
            self.evaluated, f, [f"{lab}: {st.goal.label}" for lab, st in zip(self.labels, self.states)],
            title=f"Pareto front: {self.method}, {self.evaluations:,} designs",
        )  # fmt: skip
        return figure_png_bytes(fig)

    def write(self, output: Path, plot: Path | None = None) -> list[Path]:
        """The front as JSON (and the picture), each atomically, the picture rendered first."""
        from design.fileio import write_atomic

        image = self.front_png() if plot is not None else None
        plots = [] if plot is None else [plot]
        write_atomic(output, json.dumps(self.summary(output, plots), indent=2) + "\n")
        if image is not None:
            write_atomic(plot, image)
        return plots


def _classes(k: int) -> tuple[type, type]:
    fit, ind = f"VoxfabFitnessMin{k}", f"VoxfabParetoIndividual{k}"
    if not hasattr(creator, fit):
        creator.create(fit, base.Fitness, weights=(-1.0,) * k)
    if not hasattr(creator, ind):
        creator.create(ind, list, fitness=getattr(creator, fit))
    return getattr(creator, fit), getattr(creator, ind)


def _enumerate(ev: Any, progress: ProgressCallback | None, batch: int = DEFAULT_BATCH) -> list[GenerationStats]:
    """Every design, in batches (one rod call per state each)."""
    n, m = ev.layers, ev.beam.voxels
    total = (2 * n + 1) ** m
    weights = (2 * n + 1) ** np.arange(m - 1, -1, -1, dtype=np.int64)
    nb, hist, t0, best = math.ceil(total / batch), [], time.perf_counter(), math.inf
    for b in range(nb):
        idx = np.arange(b * batch, min(total, (b + 1) * batch), dtype=np.int64)
        f, c = ev._solve((idx[:, None] // weights[None, :]) % (2 * n + 1) - n, None)
        best = min(best, float(np.min(f)))
        good = f[c]
        st = GenerationStats(b + 1, best, float(np.mean(good)) if good.size else math.nan, ev.solves,
                             int((~c).sum()), time.perf_counter() - t0)  # fmt: skip
        hist.append(st)
        if progress is not None:
            progress(st, nb)
    return hist


def nsga2(ev: Any, generations: int, mu: int, cxpb: float, mutpb: float, indpb: float,
          progress: ProgressCallback | None) -> list[GenerationStats]:  # fmt: skip
    """(mu + mu) NSGA-II over the levels; the caller seeds ``random``. Fills ``ev.vectors``."""
    k, n, m = len(ev.states), ev.layers, ev.beam.voxels
    _, Individual = _classes(k)
    tb = base.Toolbox()
    tb.register("mate", lambda a, b: tools.cxTwoPoint(a, b) if len(a) >= 2 else (a, b))
    tb.register("mutate", tools.mutUniformInt, low=-n, up=n, indpb=indpb)
    tb.register("clone", lambda ind: _clone(ind, Individual))
    hist: list[GenerationStats] = []
    t0 = time.perf_counter()

    def evaluate(inds: list) -> None:
        todo = [i for i in inds if not i.fitness.valid]
        if todo:
            ev.evaluate(np.array(todo, dtype=int))
        for ind in todo:
            ind.fitness.values = tuple(float(v) for v in ev.vectors[tuple(int(g) for g in ind)][0])

    def record(gen: int) -> None:
        tot = [float(np.dot(ev.weights, v)) for v, ok in ev.vectors.values() if ok]
        st = GenerationStats(gen, min(tot, default=math.nan), float(np.mean(tot)) if tot else math.nan,
                             ev.solves, sum(not ok for _, ok in ev.vectors.values()), time.perf_counter() - t0)  # fmt: skip
        hist.append(st)
        if progress is not None:
            progress(st, generations)

    pop = [Individual(random.randint(-n, n) for _ in range(m)) for _ in range(mu)]
    evaluate(pop)
    pop = tools.selNSGA2(pop, mu)
    record(0)
    for gen in range(1, generations + 1):
        kids = [tb.clone(c) for c in algorithms.varOr(pop, tb, mu, cxpb, mutpb)]
        evaluate(kids)
        pop = tools.selNSGA2(pop + kids, mu)
        record(gen)
    return hist


def _clone(ind: Any, Individual: type) -> Any:
    new = Individual(ind)
    if ind.fitness.valid:
        new.fitness.values = ind.fitness.values
    return new


def pareto_front(
    request: DesignRequest,
    states: Sequence[State],
    progress: ProgressCallback | None = None,
    *,
    base_dir: Path | None = None,
) -> FrontResult:
    """The Pareto front of ``request``'s beam over ``states`` (at least two). RequestError for bad
    input, NotConvergedError when no design converged in every state."""
    from design.multistate import _evaluator, mirror_pairs, mirror_warning, outcomes, resolve_states

    rq, st = request, request.settings
    resolved, targets, notes = resolve_states(states, rq.beam, rq.boundary, base_dir)
    if len(resolved) < 2:
        raise RequestError("--pareto: a front needs at least two states")
    if st.co_design_field:
        raise RequestError("--pareto: co-design of the field is not available for a front")
    ev = _evaluator(rq, resolved, targets)
    use = st.chosen_method(rq.beam)
    size = space_size(rq.beam)
    t0 = time.perf_counter()
    gens = None
    if use == "exhaustive":
        _enumerate(ev, progress, st.batch_size)
    else:
        gens = DEFAULT_GENERATIONS if st.generations is None else st.generations
        mu = DEFAULT_POPULATION if st.population is None else st.population
        pm = min(0.5, max(0.05, 1.5 / rq.beam.voxels)) if st.indpb is None else st.indpb
        saved = random.getstate()
        random.seed(st.seed)
        try:
            nsga2(ev, gens, mu, st.cxpb, st.mutpb, pm, progress)
        finally:
            random.setstate(saved)
    wall = time.perf_counter() - t0
    keys = [k for k, (_, ok) in ev.vectors.items() if ok]
    if not keys:
        raise NotConvergedError(f"no design converged in every state ({ev.solves} evaluated); nothing written")
    vec = np.array([ev.vectors[k][0] for k in keys])
    idx = nondominated(vec)
    levels = [keys[i] for i in idx]
    members = []
    for lv in levels:
        outs = outcomes(ev, lv)
        members.append((tuple(lv), outs, float(sum(o.weighted for o in outs))))
    pairs = mirror_pairs(ev.states, ev.targets, rq.beam, rq.material, rq.boundary)
    warn = tuple(mirror_warning(ev.states, i, j, rel) for i, j, rel in pairs)
    return FrontResult(
        rq, ev.states, tuple(members), vec, use, ev.solves, size, wall, gens, rq.warnings + notes + warn, tuple(pairs)
    )


__all__ = ["FrontResult", "dominates", "nondominated", "nsga2", "pareto_front"]
