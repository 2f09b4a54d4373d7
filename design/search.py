"""Search for voxel levels whose predicted shape matches a target: DEAP EA or exhaustive enumeration.

- ``exhaustive``: every one of the (2n+1)^m designs, in batches of one rod call each; exact. ``auto``
  picks it when (2n+1)^m <= ``EXHAUSTIVE_LIMIT`` (200,000: about 20 s at the rod's rate on a
  loaded 2-core machine) and no continuous gene is searched.
- ``ea``: a (mu + lambda) evolutionary algorithm in the style of DEAP's ``eaMuPlusLambda``, written
  out so each generation's new individuals are evaluated in ONE batched rod call and progress is
  reported per generation: offspring by ``varOr`` (``cxTwoPoint`` crossover, ``mutUniformInt``
  mutation), survivors by ``selTournament`` over parents + offspring with the best ``elite`` kept,
  a ``HallOfFame`` and ``Statistics``/``Logbook``. Fitness values are cached per genotype, so a
  genotype is solved once (``evaluations`` counts rod solves); offspring that repeat a solved
  genotype are mutated again. A memetic step adds, each generation, the unsolved neighbours
  (one-voxel changes and level transfers between adjacent voxels) of the ``local_search`` best
  distinct individuals to the same batch. At strong fields the landscape is rugged (the dog leg at
  75 mT has 395 local minima under one-voxel moves, 67 with transfers, and its optimum's basin is
  0.2 % of the space); with the memetic step the EA finds the exhaustive optimum of that 5^6 space
  on 15 of 20 seeds with mu = 30 for 30 generations (~4,300 rod solves, 27 % of the space) and on
  20 of 20 with the defaults (~9,200), and a quarter circle (7^10 designs) to ~0.5 % RMS/L in ~3 s.
  Where the space is this small, ``auto`` enumerates it instead: exact and cheaper.
- co-design of the field (the paper's stated future work): one extra continuous gene, the field
  magnitude in a bounded range, mutated by a clipped Gaussian. Without gravity the body couple is
  A*M*B, so a design at field B is solved in the same batch as magnetization levels/n * B/B_max at
  B_max: one rod call still serves the whole generation.

Reproducible: DEAP draws from Python's ``random`` module; it is seeded with ``seed`` for the run and
its previous state restored afterwards, so the same seed gives the identical result.
"""

from __future__ import annotations

import math
import random
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from deap import algorithms, base, creator, tools

from design.designfile import Beam, Design, Field, Material
from design.fitness import NONCONVERGED_FITNESS, choose_mode, fitness
from design.rod import RodProblem, solve
from design.targets import Target, resolve_target

EXHAUSTIVE_LIMIT = 200_000
EXHAUSTIVE_MAX = 5_000_000  # an explicit method="exhaustive" beyond this is refused (hours of work)
DEFAULT_GENERATIONS = 60
DEFAULT_POPULATION = 80
DEFAULT_BATCH = 2048  # designs per rod call in the exhaustive search
METHODS = ("auto", "ea", "exhaustive")


class SearchError(ValueError):
    """Bad search settings (method, sizes, field range); the message names the setting."""


@dataclass(frozen=True)
class GenerationStats:
    """One generation (EA) or batch (exhaustive): best so far, mean of the converged, rod solves so far."""

    gen: int
    best: float
    mean: float
    evals: int
    nonconverged: int = 0
    elapsed_s: float = 0.0


ProgressCallback = Callable[[GenerationStats, int], None]  # (stats, total generations or batches)


@dataclass(frozen=True)
class SearchResult:
    """The best design found and how the search got there."""

    levels: tuple[int, ...]
    fitness: float
    converged: bool
    field: Field
    history: tuple[GenerationStats, ...]
    evaluations: int
    wall_s: float
    method: str
    seed: int
    space_size: int
    fitness_mode: str
    generations: int | None = None
    population: int | None = None
    hall_of_fame: tuple[tuple[tuple[int, ...], float, float], ...] = ()  # (levels, fitness, field_mT)
    settings: dict[str, Any] = field(default_factory=dict)

    def search_stats(self) -> dict[str, Any]:
        """Plain-data run statistics for the design file's ``search`` entry (docs/design-file.md)."""
        return {
            "method": self.method,
            "space_size": self.space_size,
            "evaluations": self.evaluations,
            "wall_s": round(self.wall_s, 3),
            "generations": self.generations,
            "population": self.population,
            "fitness_mode": self.fitness_mode,
            **self.settings,
            "history": {
                "gen": [h.gen for h in self.history],
                "best": [float(f"{h.best:.6g}") for h in self.history],
                "mean": [float(f"{h.mean:.6g}") for h in self.history],
                "evals": [h.evals for h in self.history],
            },
        }


class Evaluator:
    """Batched, cached fitness of integer level designs (and optional field magnitudes) for one target."""

    def __init__(
        self,
        target: Target,
        beam: Beam,
        material: Material,
        field_: Field,
        boundary: str,
        nodes: int,
        field_max_mT: float | None = None,
        fitness_mode: str = "auto",
        support: str | None = None,
    ) -> None:
        self.target, self.beam, self.layers = target, beam, beam.layers
        self.field_max_mT = field_.magnitude_mT if field_max_mT is None else field_max_mT
        template = Design(
            beam=beam,
            levels=(0,) * beam.voxels,
            field=field_,
            material=material,
            boundary=boundary,  # type: ignore[arg-type]
            support=support,  # type: ignore[arg-type]
        )
        self.problem = RodProblem.from_design(template, nodes=nodes, field_mT=self.field_max_mT)
        self.mode = choose_mode(target, beam.length_mm, fitness_mode)  # type: ignore[arg-type]
        self.cache: dict[tuple, tuple[float, bool]] = {}
        self.solves = 0

    def _solve(self, levels: np.ndarray, field_mT: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        m = levels.astype(float) / self.layers
        if field_mT is not None:
            scale = field_mT / self.field_max_mT if self.field_max_mT > 0 else np.zeros_like(field_mT)
            m = m * scale[:, None]
        sol = solve(self.problem, m)
        self.solves += len(levels)
        f = fitness(self.target, sol.x_m, sol.y_m, sol.converged, self.beam.length_mm, self.mode)
        return f, np.asarray(sol.converged, bool) & (f < NONCONVERGED_FITNESS)

    def evaluate(
        self, levels: np.ndarray, field_mT: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Fitness and converged flags (P,) for levels (P, m); genotypes seen before come from the cache."""
        levels = np.asarray(levels, dtype=int).reshape(-1, self.beam.voxels)
        fm = None if field_mT is None else np.asarray(field_mT, dtype=float).reshape(-1)
        keys = [tuple(lv.tolist()) + (() if fm is None else (float(fm[i]),)) for i, lv in enumerate(levels)]
        missing: dict[tuple, int] = {}
        for i, k in enumerate(keys):
            if k not in self.cache and k not in missing:
                missing[k] = i
        if missing:
            idx = list(missing.values())
            f, c = self._solve(levels[idx], None if fm is None else fm[idx])
            for k, fi, ci in zip(missing, f, c):
                self.cache[k] = (float(fi), bool(ci))
        out_f = np.array([self.cache[k][0] for k in keys])
        out_c = np.array([self.cache[k][1] for k in keys], dtype=bool)
        return out_f, out_c


def _stats_of(fit: np.ndarray, conv: np.ndarray) -> tuple[float, int]:
    good = fit[conv]
    return (float(np.mean(good)) if good.size else float("nan")), int((~conv).sum())


def exhaustive_search(
    ev: Evaluator,
    batch_size: int = DEFAULT_BATCH,
    progress: ProgressCallback | None = None,
    hall_of_fame_size: int = 5,
) -> tuple[tuple[int, ...], float, bool, list[GenerationStats], list[tuple[tuple[int, ...], float, float]]]:
    """Evaluate all (2n+1)^m designs; ties go to the first in enumeration order (root = most significant)."""
    n, m = ev.layers, ev.beam.voxels
    base_ = 2 * n + 1
    total = base_**m
    weights = base_ ** np.arange(m - 1, -1, -1, dtype=np.int64)
    nbatches = math.ceil(total / batch_size)
    best_f, best_i, best_c = math.inf, -1, False
    hof: list[tuple[float, int]] = []
    history: list[GenerationStats] = []
    t0 = time.perf_counter()
    for b in range(nbatches):
        idx = np.arange(b * batch_size, min(total, (b + 1) * batch_size), dtype=np.int64)
        levels = (idx[:, None] // weights[None, :]) % base_ - n
        f, c = ev._solve(levels, None)
        j = int(np.argmin(f))
        if f[j] < best_f:
            best_f, best_i, best_c = float(f[j]), int(idx[j]), bool(c[j])
        k = min(hall_of_fame_size, len(f))
        top = np.argsort(f, kind="stable")[:k]
        hof = sorted(hof + [(float(f[t]), int(idx[t])) for t in top])[:hall_of_fame_size]
        mean, nonconv = _stats_of(f, c)
        st = GenerationStats(b + 1, best_f, mean, ev.solves, nonconv, time.perf_counter() - t0)
        history.append(st)
        if progress is not None:
            progress(st, nbatches)

    def decode(i: int) -> tuple[int, ...]:
        return tuple(int(v) for v in (i // weights) % base_ - n)

    fame = [(decode(i), f, ev.field_max_mT) for f, i in hof]
    return decode(best_i), best_f, best_c, history, fame


def _deap_classes() -> tuple[type, type]:
    if not hasattr(creator, "VoxfabFitnessMin"):
        creator.create("VoxfabFitnessMin", base.Fitness, weights=(-1.0,))
    if not hasattr(creator, "VoxfabIndividual"):
        creator.create("VoxfabIndividual", list, fitness=creator.VoxfabFitnessMin)
    return creator.VoxfabFitnessMin, creator.VoxfabIndividual


def ea_search(
    ev: Evaluator,
    generations: int,
    population: int,
    offspring: int,
    cxpb: float,
    mutpb: float,
    indpb: float,
    tournament_size: int,
    elite: int,
    field_range_mT: tuple[float, float] | None,
    progress: ProgressCallback | None,
    hall_of_fame_size: int,
    stop_fitness: float,
    stall_generations: int | None,
    local_search: int = 5,
):
    """The (mu + lambda) loop; the caller seeds ``random``. Returns best, history, hall of fame, gens run."""
    _, Individual = _deap_classes()
    n, m = ev.layers, ev.beam.voxels
    co = field_range_mT is not None
    tb = base.Toolbox()

    def make() -> Any:
        genes: list[Any] = [random.randint(-n, n) for _ in range(m)]
        if co:
            lo, hi = field_range_mT
            genes.append(random.uniform(lo, hi))
        return Individual(genes)

    def mutate(ind: Any) -> tuple[Any]:
        ints = list(ind[:m])
        tools.mutUniformInt(ints, low=-n, up=n, indpb=indpb)
        ind[:m] = ints
        if co and random.random() < max(indpb, 0.2):
            lo, hi = field_range_mT
            ind[m] = min(hi, max(lo, ind[m] + random.gauss(0.0, 0.1 * (hi - lo))))
        return (ind,)

    def mate(a: Any, b: Any) -> tuple[Any, Any]:
        if len(a) >= 2:
            tools.cxTwoPoint(a, b)
        return a, b

    def clone(ind: Any) -> Any:  # a flat list of numbers: much cheaper than DEAP's default deepcopy
        new = Individual(ind)
        if ind.fitness.valid:
            new.fitness.values = ind.fitness.values
        new.converged = getattr(ind, "converged", False)
        return new

    tb.register("clone", clone)
    tb.register("individual", make)
    tb.register("mate", mate)
    tb.register("mutate", mutate)

    def select(pool: list, k: int) -> list:
        keep = tools.selBest(pool, min(elite, k))
        return keep + tools.selTournament(pool, k - len(keep), tournsize=tournament_size)

    def evaluate(inds: list) -> None:
        todo = [ind for ind in inds if not ind.fitness.valid]
        if not todo:
            return
        lv = np.array([ind[:m] for ind in todo], dtype=int)
        fm = np.array([ind[m] for ind in todo]) if co else None
        f, c = ev.evaluate(lv, fm)
        for ind, fi, ci in zip(todo, f, c):
            ind.fitness.values = (float(fi),)
            ind.converged = bool(ci)

    stats = tools.Statistics(lambda ind: ind.fitness.values[0])
    stats.register("min", np.min)
    stats.register("mean", lambda v: float(np.mean([x for x in v if x < NONCONVERGED_FITNESS] or [np.nan])))
    stats.register("nonconverged", lambda v: int(sum(x >= NONCONVERGED_FITNESS for x in v)))
    logbook = tools.Logbook()
    hof = tools.HallOfFame(hall_of_fame_size)
    history: list[GenerationStats] = []
    t0 = time.perf_counter()

    def record(gen: int, pop: list) -> GenerationStats:
        rec = stats.compile(pop)
        logbook.record(gen=gen, evals=ev.solves, **rec)
        st = GenerationStats(
            gen,
            float(hof[0].fitness.values[0]),
            rec["mean"],
            ev.solves,
            rec["nonconverged"],
            time.perf_counter() - t0,
        )
        history.append(st)
        if progress is not None:
            progress(st, generations)
        return st

    pop = [tb.individual() for _ in range(population)]
    evaluate(pop)
    hof.update(pop)
    record(0, pop)
    best_seen, stall = hof[0].fitness.values[0], 0
    gens_run = 0
    for gen in range(1, generations + 1):
        if hof[0].fitness.values[0] <= stop_fitness:
            break
        # varOr's reproduction branch returns parents themselves: clone so re-mutation cannot touch them
        parents = {id(p) for p in pop}
        kids = [
            tb.clone(k) if id(k) in parents else k for k in algorithms.varOr(pop, tb, offspring, cxpb, mutpb)
        ]
        _freshen(kids, tb, ev, m, co)
        kids += _climb(pop, hof, ev, m, n, co, Individual, local_search, offspring)
        evaluate(kids)
        hof.update(kids)
        pop[:] = select(pop + kids, population)
        record(gen, pop)
        gens_run = gen
        now = hof[0].fitness.values[0]
        stall = 0 if now < best_seen else stall + 1
        best_seen = min(best_seen, now)
        if stall_generations is not None and stall >= stall_generations:
            break
    best = hof[0]
    field_mT = float(best[m]) if co else ev.field_max_mT
    fame = [
        (tuple(int(v) for v in h[:m]), float(h.fitness.values[0]), float(h[m]) if co else field_mT)
        for h in hof
    ]
    return (
        tuple(int(v) for v in best[:m]),
        float(best.fitness.values[0]),
        getattr(best, "converged", False),
        field_mT,
        history,
        fame,
        gens_run,
    )


def _freshen(kids: list, tb: base.Toolbox, ev: Evaluator, m: int, co: bool, tries: int = 4) -> None:
    """Mutate again any offspring whose genotype was already solved or repeats in this brood.

    A converged population breeds many clones; re-mutating them spends each generation's rod call on
    new designs (more search per second) without changing the selection scheme.
    """
    seen: set[tuple] = set()
    for kid in kids:
        for _ in range(tries):
            key = tuple(kid[:m]) + ((float(kid[m]),) if co else ())
            if key not in ev.cache and key not in seen:
                break
            tb.mutate(kid)
            del kid.fitness.values
        seen.add(tuple(kid[:m]) + ((float(kid[m]),) if co else ()))


def _neighbours(
    best: Any, ev: Evaluator, m: int, n: int, co: bool, Individual: type, cap: int, ring2: bool = True
) -> list:
    """Not-yet-solved designs near ``best``: a memetic hill-climbing step added to the generation's batch.

    Ring 1: every one-voxel change, and every transfer (level i up by d, level i+1 down by d). The
    curvature at s is driven by the magnetization beyond s (EI theta'(s) = int_s^L A M B sin(phi -
    theta)), i.e. by tail sums of the levels; a transfer moves one tail sum alone. In the level space
    the landscape is rugged (dog leg at 75 mT: 395 local minima under one-voxel moves); with transfers
    it is far smoother (67). Ring 2, once ring 1 is all solved: two-voxel changes, a seeded random
    subset. At most ``cap`` designs per call.
    """
    tail = [best[m]] if co else []
    base_genes = list(best[:m])

    def fresh(cands: list[list[int]]) -> list[list[int]]:
        return [g for g in cands if tuple(g) + ((float(best[m]),) if co else ()) not in ev.cache]

    ring1 = []
    for i in range(m):
        for v in range(-n, n + 1):
            if v != base_genes[i]:
                g = list(base_genes)
                g[i] = v
                ring1.append(g)
    for i in range(m - 1):  # transfers: level i up by d, level i+1 down by d (one tail sum moves)
        for d in range(-2 * n, 2 * n + 1):
            a, b = base_genes[i] + d, base_genes[i + 1] - d
            if d and -n <= a <= n and -n <= b <= n:
                g = list(base_genes)
                g[i], g[i + 1] = a, b
                ring1.append(g)
    out = fresh(ring1)
    if not out and ring2:
        ring2 = []
        for i in range(m):
            for j in range(i + 1, m):
                for vi in range(-n, n + 1):
                    for vj in range(-n, n + 1):
                        if vi != base_genes[i] and vj != base_genes[j]:
                            g = list(base_genes)
                            g[i], g[j] = vi, vj
                            ring2.append(g)
        out = fresh(ring2)
        if len(out) > cap:
            out = random.sample(out, cap)
    return [Individual(g + tail) for g in out[: max(cap, 0) or len(out)]]


def _climb(
    pop: list, hof: Any, ev: Evaluator, m: int, n: int, co: bool, Individual: type, k: int, cap: int
) -> list:
    """Hill-climbing candidates around the best ``k`` distinct individuals whose ring 1 is not solved yet.

    Climbing from the best members with unexplored neighbourhoods (not only the champion) walks
    several basins at once; when all of them are explored, the champion's ring 2 is sampled.
    """
    if k <= 0:
        return []
    out: list = []
    seen: set[tuple] = set()
    ranked = sorted(list(hof) + list(pop), key=lambda ind: ind.fitness.values[0])
    starts = 0
    for ind in ranked:
        key = tuple(ind)
        if key in seen:
            continue
        seen.add(key)
        ring = _neighbours(ind, ev, m, n, co, Individual, cap, ring2=False)
        if ring:
            out += ring
            starts += 1
            if starts >= k:
                break
    if not out:
        out = _neighbours(hof[0], ev, m, n, co, Individual, cap)
    return out


def _check_ea_settings(
    mu: int,
    tournament_size: int,
    elite: int,
    hall_of_fame_size: int,
    local_search: int,
    stall_generations: int | None,
) -> None:
    """SearchError naming the first out-of-range selection setting (DEAP would crash or, for a negative
    elite, silently let the population grow)."""

    def is_int(v: Any) -> bool:
        return isinstance(v, int) and not isinstance(v, bool)

    for name, v, lo, hi in (
        ("tournament_size", tournament_size, 1, None),
        ("elite", elite, 0, mu),
        ("hall_of_fame_size", hall_of_fame_size, 1, None),
        ("local_search", local_search, 0, None),
        ("stall_generations", stall_generations, 1, None),
    ):
        if v is None and name == "stall_generations":
            continue
        if not is_int(v) or v < lo or (hi is not None and v > hi):
            bound = f">= {lo}" if hi is None else f"in {lo}..{hi} (the population)"
            raise SearchError(f"{name} must be an integer {bound}, got {v!r}")


def space_size(beam: Beam) -> int:
    """Number of distinct designs, (2n + 1)^m."""
    return (2 * beam.layers + 1) ** beam.voxels


@dataclass(frozen=True)
class SearchSettings:
    """How to search (``search``): the method and seed, the EA's budget and operators, the rod mesh and
    the exhaustive search's batch. ``generations``/``population`` (mu) default to 60/80; ``offspring``
    (lambda) to mu; ``indpb`` (per-gene mutation probability) to 1.5/m clipped to [0.05, 0.5];
    ``field_range_mT`` (co-design) to [0.5 B, 1.5 B]. The EA stops early when the best fitness reaches
    ``stop_fitness`` or has not improved for ``stall_generations`` generations."""

    method: str = "auto"
    seed: int = 0
    generations: int | None = None
    population: int | None = None
    co_design_field: bool = False
    nodes: int = 101
    offspring: int | None = None
    cxpb: float = 0.5
    mutpb: float = 0.4
    indpb: float | None = None
    tournament_size: int = 3
    elite: int = 2
    field_range_mT: tuple[float, float] | None = None
    exhaustive_limit: int = EXHAUSTIVE_LIMIT
    batch_size: int = DEFAULT_BATCH
    hall_of_fame_size: int = 5
    stop_fitness: float = 0.0
    stall_generations: int | None = None
    fitness_mode: str = "auto"
    local_search: int = 5

    def chosen_method(self, beam: Beam) -> str:
        """The method ``auto`` resolves to for this beam: exhaustive when the space is small and no
        continuous gene is searched, else ea."""
        if self.method != "auto":
            return self.method
        small = space_size(beam) <= self.exhaustive_limit and not self.co_design_field
        return "exhaustive" if small else "ea"


def run_search(
    target: Target | str | dict[str, Any],
    beam: Beam,
    material: Material,
    field: Field,
    boundary: str = "cantilever",
    method: str = "auto",
    seed: int = 0,
    generations: int | None = None,
    population: int | None = None,
    co_design_field: bool = False,
    progress: ProgressCallback | None = None,
    *,
    support: str | None = None,
    **settings: Any,
) -> SearchResult:
    """``search`` with the settings as keyword arguments (SearchSettings' fields), as before."""
    st = SearchSettings(
        method=method, seed=seed, generations=generations, population=population,
        co_design_field=co_design_field, **settings,
    )  # fmt: skip
    return search(target, beam, material, field, boundary, st, progress, support=support)


def search(
    target: Target | str | dict[str, Any],
    beam: Beam,
    material: Material,
    field: Field,
    boundary: str = "cantilever",
    settings: SearchSettings | None = None,
    progress: ProgressCallback | None = None,
    *,
    support: str | None = None,
    evaluator: Evaluator | None = None,
) -> SearchResult:
    """Find the voxel levels that best reach ``target`` under ``field``; see the module docstring and
    SearchSettings. ``support``: the inchworm's foot (``ground`` or ``roller``; None:
    design.designfile.DEFAULT_INCHWORM_SUPPORT), for boundary inchworm_half only. ``progress`` is
    called after each generation (EA) or batch (exhaustive) with (stats, total). ``evaluator``: an
    Evaluator (or subclass, e.g. design.multistate.StatesEvaluator) that scores the designs instead
    of one built from ``target`` and ``field`` (then ``target`` is ignored; no field co-design)."""
    st = SearchSettings() if settings is None else settings
    if st.method not in METHODS:
        raise SearchError(f"method must be one of {', '.join(METHODS)}, got {st.method!r}")
    if not isinstance(st.seed, int) or isinstance(st.seed, bool):
        raise SearchError(f"seed must be an integer, got {st.seed!r}")
    gens = DEFAULT_GENERATIONS if st.generations is None else st.generations
    mu = DEFAULT_POPULATION if st.population is None else st.population
    if not isinstance(gens, int) or gens < 0:
        raise SearchError(f"generations must be a non-negative integer, got {st.generations!r}")
    if not isinstance(mu, int) or mu < 2:
        raise SearchError(f"population must be an integer >= 2, got {st.population!r}")
    lam = mu if st.offspring is None else st.offspring
    if not isinstance(lam, int) or lam < 1:
        raise SearchError(f"offspring must be a positive integer, got {st.offspring!r}")
    if not (0 <= st.cxpb and 0 <= st.mutpb and st.cxpb + st.mutpb <= 1):
        raise SearchError(f"cxpb and mutpb must be >= 0 with cxpb + mutpb <= 1, got {st.cxpb}, {st.mutpb}")
    if not (isinstance(st.batch_size, int) and st.batch_size >= 1):
        raise SearchError(f"batch_size must be a positive integer, got {st.batch_size!r}")
    _check_ea_settings(
        mu, st.tournament_size, st.elite, st.hall_of_fame_size, st.local_search, st.stall_generations
    )
    m = beam.voxels
    pm = min(0.5, max(0.05, 1.5 / m)) if st.indpb is None else st.indpb
    if not 0 < pm <= 1:
        raise SearchError(f"indpb must be in (0, 1], got {st.indpb!r}")
    size = space_size(beam)
    if st.co_design_field:
        if st.method == "exhaustive":
            raise SearchError("method exhaustive cannot search a continuous field gene (use ea or auto)")
        if material.gravity:
            raise SearchError(
                "co-design of the field needs gravity off (it solves B as a scaled magnetization)"
            )
        lo, hi = (
            st.field_range_mT
            if st.field_range_mT is not None
            else (0.5 * field.magnitude_mT, 1.5 * field.magnitude_mT)
        )
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo < hi):
            raise SearchError(f"field range must satisfy 0 <= low < high (mT), got [{lo}, {hi}]")
        field_range: tuple[float, float] | None = (float(lo), float(hi))
    else:
        field_range = None
    if st.method == "exhaustive" and size > max(st.exhaustive_limit, EXHAUSTIVE_MAX):
        raise SearchError(
            f"exhaustive search over {size:,} designs ((2*{beam.layers}+1)^{m}) is too large "
            f"(at most {max(st.exhaustive_limit, EXHAUSTIVE_MAX):,}); use method ea"
        )
    use = st.method
    if st.method == "auto":
        use = "exhaustive" if (size <= st.exhaustive_limit and not st.co_design_field) else "ea"
    if evaluator is None:
        tgt = target if isinstance(target, Target) else resolve_target(target, beam.length_mm)
    if support is not None and support not in ("ground", "roller"):
        raise SearchError(f"support must be ground or roller, got {support!r}")
    if evaluator is not None:
        if field_range is not None:
            raise SearchError("co-design of the field is not available with a custom evaluator (multi-state)")
        ev = evaluator
    else:
        try:
            ev = Evaluator(
                tgt, beam, material, field, boundary, st.nodes, field_range[1] if field_range else None,
                st.fitness_mode, support,
            )  # fmt: skip
        except ValueError as exc:
            raise SearchError(str(exc)) from None
    t0 = time.perf_counter()
    used: dict[str, Any] = {"nodes": st.nodes}
    if use == "exhaustive":
        lv, f, conv, hist, fame = exhaustive_search(ev, st.batch_size, progress, st.hall_of_fame_size)
        field_mT, g_run, pop_out = field.magnitude_mT, None, None
        used["batch_size"] = st.batch_size
    else:
        state = random.getstate()
        random.seed(st.seed)
        try:
            lv, f, conv, field_mT, hist, fame, g_run = ea_search(
                ev, gens, mu, lam, st.cxpb, st.mutpb, pm, st.tournament_size, st.elite, field_range, progress,
                st.hall_of_fame_size, st.stop_fitness, st.stall_generations, st.local_search,
            )  # fmt: skip
        finally:
            random.setstate(state)
        pop_out = mu
        used.update(
            offspring=lam,
            local_search=st.local_search,
            cxpb=st.cxpb,
            mutpb=st.mutpb,
            indpb=pm,
            tournament_size=st.tournament_size,
            elite=st.elite,
        )
        if field_range is not None:
            used["field_range_mT"] = list(field_range)
    wall = time.perf_counter() - t0
    return SearchResult(
        levels=lv,
        fitness=f,
        converged=bool(conv),
        field=Field(magnitude_mT=float(field_mT), angle_deg=field.angle_deg),
        history=tuple(hist),
        evaluations=ev.solves,
        wall_s=wall,
        method=use,
        seed=st.seed,
        space_size=size,
        fitness_mode=ev.mode,
        generations=g_run,
        population=pop_out,
        hall_of_fame=tuple(fame),
        settings=used,
    )


__all__ = [
    "DEFAULT_GENERATIONS",
    "DEFAULT_POPULATION",
    "EXHAUSTIVE_LIMIT",
    "Evaluator",
    "GenerationStats",
    "SearchError",
    "SearchResult",
    "SearchSettings",
    "run_search",
    "search",
    "space_size",
]
