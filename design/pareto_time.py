"""Shape error against a second cost (the print time): a multi-objective search with DEAP's NSGA-II.

The second objective reaches the search as a function of the levels (``cost_fn``), so this module
knows nothing of printers: the study layer (fab.study.pareto) passes the estimated print time on a
profile. Fitness is evaluated in one batched rod call per generation (the search's Evaluator); the
cost once per distinct design (cached). The initial population holds the single-objective design
(``design()``, as `voxfab design` finds it) so the front's low-error end is at least that good; the
rest is random, seeded. Survivors by ``selNSGA2``; the front is DEAP's ParetoFront over every
design evaluated. Reproducible by seed (Python's ``random`` seeded and restored, as in search).
"""

from __future__ import annotations

import random
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from deap import algorithms, base, creator, tools

from design.nested import evaluator_for
from design.request import DesignOptions, DesignRequest, NotConvergedError, design

CostFn = Callable[[tuple[int, ...]], float]
BAD = 1e9  # objective value of a design that does not converge (dominated by every converged one)


@dataclass(frozen=True)
class ParetoPoint:
    levels: tuple[int, ...]
    fitness: float  # RMS/L
    cost: float  # the second objective (print time, s)


@dataclass(frozen=True)
class ParetoResult:
    """The non-dominated designs (ascending cost), the single-objective design and the budget used."""

    request: DesignRequest
    front: tuple[ParetoPoint, ...]
    single: ParetoPoint  # the single-objective design, its fitness and cost
    evaluations: int
    generations: int
    population: int

    def pick(self, max_cost: float) -> ParetoPoint | None:
        """The lowest-error point of the front whose cost is within ``max_cost`` (None: none is)."""
        ok = [p for p in self.front if p.cost <= max_cost]
        return min(ok, key=lambda p: (p.fitness, p.cost)) if ok else None


def dominates(a: ParetoPoint, b: ParetoPoint) -> bool:
    """a is no worse than b in both objectives and better in one."""
    return a.fitness <= b.fitness and a.cost <= b.cost and (a.fitness < b.fitness or a.cost < b.cost)


def _classes() -> type:
    if not hasattr(creator, "VoxfabFitnessPareto"):
        creator.create("VoxfabFitnessPareto", base.Fitness, weights=(-1.0, -1.0))
    if not hasattr(creator, "VoxfabParetoIndividual"):
        creator.create("VoxfabParetoIndividual", list, fitness=creator.VoxfabFitnessPareto)
    return creator.VoxfabParetoIndividual


def pareto_search(
    target: str,
    options: DesignOptions,
    cost_fn: CostFn,
    generations: int = 30,
    population: int = 40,
    cxpb: float = 0.5,
    mutpb: float = 0.4,
    progress: Callable[[int, int], None] | None = None,
) -> ParetoResult:
    """NSGA-II over the levels for (fitness, cost_fn(levels)); ``options`` as `voxfab design` (its
    seed seeds this search too; material, gravity as design's; with --robust the error objective is
    the robust one, design.nested.evaluator_for). Raises RequestError, NotConvergedError."""
    rq = DesignRequest.resolve(target, options)
    single = design(rq)
    ev = evaluator_for(rq)
    Individual = _classes()
    n, m = rq.beam.layers, rq.beam.voxels
    costs: dict[tuple[int, ...], float] = {}
    tb = base.Toolbox()
    tb.register("mate", tools.cxTwoPoint)
    tb.register("mutate", tools.mutUniformInt, low=-n, up=n, indpb=min(0.5, max(0.05, 1.5 / m)))
    tb.register("clone", lambda ind: Individual(ind))

    def evaluate(inds: Sequence) -> None:
        todo = [i for i in inds if not i.fitness.valid]
        if not todo:
            return
        f, conv = ev.evaluate(np.array([list(i) for i in todo], dtype=int))
        for ind, fi, ci in zip(todo, f, conv):
            key = tuple(int(v) for v in ind)
            if key not in costs:
                costs[key] = float(cost_fn(key))
            ind.fitness.values = (float(fi) if ci else BAD, costs[key])

    state = random.getstate()
    random.seed(rq.settings.seed)
    try:
        pop = [Individual(list(single.design.levels))]
        pop += [Individual([random.randint(-n, n) for _ in range(m)]) for _ in range(population - 1)]
        evaluate(pop)
        front = tools.ParetoFront()
        front.update(pop)
        pop = tools.selNSGA2(pop, population)
        for gen in range(1, generations + 1):
            kids = algorithms.varOr(pop, tb, population, cxpb, mutpb)  # clones: fitness unset
            evaluate(kids)  # a repeated design comes from the caches
            front.update(kids)
            pop = tools.selNSGA2(pop + kids, population)
            if progress is not None:
                progress(gen, generations)
    finally:
        random.setstate(state)
    pts = {
        tuple(int(v) for v in ind): ParetoPoint(tuple(int(v) for v in ind), *ind.fitness.values)
        for ind in front
        if ind.fitness.values[0] < BAD
    }
    if not pts:
        raise NotConvergedError("no design on the front converged in the rod model")
    lv = tuple(single.design.levels)
    return ParetoResult(
        request=rq, front=tuple(sorted(pts.values(), key=lambda p: (p.cost, p.fitness))),
        single=ParetoPoint(lv, _objective(single), costs.get(lv, float(cost_fn(lv)))),
        evaluations=ev.solves, generations=generations, population=population,
    )  # fmt: skip


def _objective(found) -> float:
    """The single-objective design on the front's error axis: a robust request's objective over its
    samples (what the front minimises too), else its fitness."""
    return float(found.search.fitness if found.request.robust is not None else found.design.fitness)


__all__ = ["ParetoPoint", "ParetoResult", "dominates", "pareto_search"]
