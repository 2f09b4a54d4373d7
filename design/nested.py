"""Designs at several voxel lengths that respect nesting: a finer design is never worse than a coarser
one whose voxel length is an integer multiple of its own.

``design_lengths`` designs the coarsest length first, as `voxfab design` does (``design()``: EA or
exhaustive search). At each finer length it then copies every coarser result whose voxel length is
k times this one exactly into this length (each coarse voxel becomes k equal voxels: the same
magnetization profile, so the same shape up to the rod mesh) and evaluates those seeds with the same
batched Evaluator as the search. It climbs from the search's result and from every seed to a local
optimum under single-voxel changes and level transfers between adjacent voxels (the moves of
search._neighbours, reimplemented here: steepest descent, one batched rod call per step for all
climbers) and keeps the best, so the result is never worse than a seed. Optionally it also climbs
the search's runners-up (``runner_ups``) and ``restarts`` random starts (seeded): on a rugged small
space (quarter circle, 5 voxels x 2 layers) 8 restarts take a small EA from 4 to 20 of 20 seeds
reaching the exhaustive optimum. The same seed gives the same results.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from design.designfile import Design
from design.request import DesignOptions, DesignRequest, DesignResult, NotConvergedError, RequestError, design
from design.search import Evaluator

MAX_CLIMB_STEPS = 10_000  # a bound, never reached in practice (each step strictly lowers the fitness)
IMPROVE_TOL = 1e-12
RUNNER_UPS = 0  # hall-of-fame runners-up climbed too: a poor EA's runners-up climb long for little


@dataclass(frozen=True)
class NestedResult:
    """One voxel length's final design and where it came from.

    ``search_fitness``: the search's own result at this length (None if nothing converged);
    ``seed_fitness``: each coarser length copied in (mm -> fitness of the copy at this length);
    ``start``: "ea", "exhaustive", "runner-up", "restart" or "seeded from N mm" (the start of the best
    climb); ``climb_steps`` and ``climb_evaluations``: the hill climb from that start. With --robust
    everything above is on the robust objective (``objective``); the design's fitness is nominal.
    """

    voxel_length_mm: float
    result: DesignResult  # its design has the climbed levels and fitness
    search_method: str
    search_fitness: float | None
    seed_fitness: dict[float, float]
    start: str
    start_fitness: float
    climb_steps: int
    climb_evaluations: int
    objective: float | None = None  # what was minimised: the fitness, or a robust request's objective

    @property
    def design(self) -> Design:
        return self.result.design

    @property
    def fitness(self) -> float:
        return float(self.result.design.fitness)

    @property
    def origin(self) -> str:
        """Where the design came from, in words: ``ea, seeded from 10 mm, climbed 3 steps``."""
        parts = [self.search_method]
        if self.start != self.search_method:
            parts.append(self.start)
        parts.append(f"climbed {self.climb_steps} step{'s' if self.climb_steps != 1 else ''}")
        return ", ".join(parts)

    def to_dict(self) -> dict:
        return {
            "voxel_length_mm": self.voxel_length_mm,
            "voxels": self.design.beam.voxels,
            "levels": list(self.design.levels),
            "fitness": self.fitness,
            "search_method": self.search_method,
            "search_fitness": self.search_fitness,
            "seed_fitness": {f"{k:g}": v for k, v in self.seed_fitness.items()},
            "start": self.start,
            "start_fitness": self.start_fitness,
            "climb_steps": self.climb_steps,
            "climb_evaluations": self.climb_evaluations,
            "origin": self.origin,
            **self._robust(),
        }

    def _robust(self) -> dict:
        """A robust request's objective (what nesting guarantees never worse; ``fitness`` is nominal)."""
        rb = self.result.request.robust
        return {} if rb is None else {"robust_objective": rb.objective, "robust_fitness": self.objective}


def refine_levels(levels: Sequence[int], k: int) -> tuple[int, ...]:
    """Each voxel becomes ``k`` equal voxels (the same magnetization profile at k times the count)."""
    return tuple(int(v) for v in np.repeat(np.asarray(levels, dtype=int), k))


def divides(fine_mm: float, coarse_mm: float) -> int | None:
    """k when ``coarse_mm`` = k * ``fine_mm`` for an integer k >= 2, else None."""
    k = coarse_mm / fine_mm
    r = round(k)
    return r if r >= 2 and abs(k - r) <= 1e-9 * max(1.0, k) else None


def neighbours(levels: Sequence[int], n: int) -> np.ndarray:
    """Every one-voxel change and every transfer (voxel i up by d, voxel i+1 down by d) of ``levels``
    in -n..n: the moves that change one voxel or one tail sum of the levels alone."""
    base = np.asarray(levels, dtype=int)
    m = len(base)
    out = []
    for i in range(m):
        for v in range(-n, n + 1):
            if v != base[i]:
                g = base.copy()
                g[i] = v
                out.append(g)
    for i in range(m - 1):
        for d in range(-2 * n, 2 * n + 1):
            a, b = base[i] + d, base[i + 1] - d
            if d and -n <= a <= n and -n <= b <= n:
                g = base.copy()
                g[i], g[i + 1] = a, b
                out.append(g)
    return np.array(out, dtype=int).reshape(-1, m)


def climb_many(
    ev: Evaluator, starts: Sequence[Sequence[int]], fitness: Sequence[float], max_steps: int = MAX_CLIMB_STEPS
) -> list[tuple[tuple[int, ...], float, int]]:
    """Steepest descent from each start, in lockstep: each step evaluates the neighbours of every
    climber still moving in ONE batched call, and each moves to its best neighbour if that lowers its
    fitness; a climber stops at a local optimum. Returns (levels, fitness, steps) per start. Ties go
    to the first neighbour in ``neighbours`` order (deterministic)."""
    state = [[tuple(int(v) for v in lv), float(f), 0, True] for lv, f in zip(starts, fitness)]
    for _ in range(max_steps):
        active = [st for st in state if st[3]]
        if not active:
            break
        cands = [neighbours(st[0], ev.layers) for st in active]
        sizes = [len(c) for c in cands]
        f, conv = ev.evaluate(np.concatenate(cands)) if sum(sizes) else (np.empty(0), np.empty(0, bool))
        f = np.where(conv, f, np.inf)
        at = 0
        for st, cand, k in zip(active, cands, sizes):
            fi = f[at : at + k]
            at += k
            j = int(np.argmin(fi)) if k else -1
            if k and fi[j] < st[1] - IMPROVE_TOL:
                st[0], st[1], st[2] = tuple(int(v) for v in cand[j]), float(fi[j]), st[2] + 1
            else:
                st[3] = False
    return [(lv, f, steps) for lv, f, steps, _ in state]


def climb(
    ev: Evaluator, levels: Sequence[int], fitness: float, max_steps: int = MAX_CLIMB_STEPS
) -> tuple[tuple[int, ...], float, int]:
    """Steepest descent from one start (climb_many with one climber): (levels, fitness, steps)."""
    return climb_many(ev, [levels], [fitness], max_steps)[0]


def evaluator_for(rq: DesignRequest, nominal: bool = False) -> Evaluator:
    """The batched Evaluator the search uses for this request (same target, beam, material, field,
    mesh, mode): a robust request's objective over its samples (design.robust) unless ``nominal``;
    gravity up against the mirrored target at the mirrored field, as design() searches it
    (design/inputs.py: the same fitness as the real beam's)."""
    if rq.robust is not None and not nominal:
        from design.robust import robust_evaluator

        return robust_evaluator(rq)
    from design.inputs import mirror_field, mirror_target

    up = rq.gravity == "up"
    tgt, fld = (mirror_target(rq.target), mirror_field(rq.field)) if up else (rq.target, rq.field)
    return Evaluator(
        tgt, rq.beam, rq.material, fld, rq.boundary, rq.settings.nodes,
        fitness_mode=rq.settings.fitness_mode, support=rq.support,
    )  # fmt: skip


ProgressFn = Callable[[float, str], None]  # (voxel length, step: "search" | "climb" | "done")


def design_lengths(
    target: str,
    lengths_mm: Sequence[float],
    options: DesignOptions | None = None,
    seed: int | None = None,
    progress: ProgressFn | None = None,
    runner_ups: int = RUNNER_UPS,
    restarts: int = 0,
) -> list[NestedResult]:
    """Design ``target`` at each voxel length (coarsest first), each never worse than the coarser
    designs it nests (see the module docstring). ``options``: as `voxfab design` (voxel length and
    voxel count are set per length); ``seed`` overrides options.seed. Raises RequestError for a bad
    option or length, NotConvergedError when nothing converges at a length. ``runner_ups``: the
    search's runners-up climbed too; ``restarts``: random starts climbed too (seeded by the seed)."""
    o = options if options is not None else DesignOptions()
    if o.co_design_field:
        raise RequestError("--co-design-field: not with nested voxel lengths (the seeds share one field)")
    if seed is not None:
        o = dataclasses.replace(o, seed=seed)
    lengths = sorted({float(v) for v in lengths_mm}, reverse=True)
    if not lengths or not all(math.isfinite(v) and v > 0 for v in lengths):
        raise RequestError(f"--lengths: give positive voxel lengths in mm, got {list(lengths_mm)!r}")
    done: list[NestedResult] = []
    for vl in lengths:
        rq = DesignRequest.resolve(target, dataclasses.replace(o, voxel_length_mm=vl, voxels=None))
        done.append(_one_length(rq, done, progress, runner_ups, restarts))
    return done


def _one_length(
    rq: DesignRequest,
    coarser: list[NestedResult],
    progress: ProgressFn | None,
    runner_ups: int,
    restarts: int,
) -> NestedResult:
    from design.evaluate import predict

    vl = rq.beam.voxel_length_mm
    if progress is not None:
        progress(vl, "search")
    try:
        found: DesignResult | None = design(rq)
    except NotConvergedError:
        found = None
    ev = evaluator_for(rq)
    method = rq.settings.chosen_method(rq.beam)
    starts: list[tuple[str, tuple[int, ...], float | None]] = []  # (label, levels, coarse length)
    if found is not None:
        starts.append((method, tuple(found.design.levels), None))
        for lv, _f, _b in found.search.hall_of_fame:  # the search's runners-up
            if tuple(lv) != starts[0][1]:
                starts.append(("runner-up", tuple(lv), None))
    rng = np.random.default_rng([rq.settings.seed, round(vl * 1e6)])  # reproducible by seed
    n = rq.beam.layers
    for _ in range(restarts):
        starts.append(("restart", tuple(int(v) for v in rng.integers(-n, n + 1, rq.beam.voxels)), None))
    for c in coarser:
        k = divides(vl, c.voxel_length_mm)
        if k is not None:
            label = f"seeded from {c.voxel_length_mm:g} mm"
            starts.append((label, refine_levels(c.design.levels, k), c.voxel_length_mm))
    if not starts:
        raise NotConvergedError(f"{vl:g} mm: no design converged in the rod model; nothing written")
    f, conv = ev.evaluate(np.array([s[1] for s in starts]))
    f = np.where(conv, f, np.inf)
    seed_fitness = {s[2]: float(fi) for s, fi in zip(starts, f) if s[2] is not None}
    order = sorted(range(len(starts)), key=lambda i: (f[i], i))  # ties: the search's, then coarsest
    if not math.isfinite(f[order[0]]):
        raise NotConvergedError(f"{vl:g} mm: no design converged in the rod model; nothing written")
    if progress is not None:
        progress(vl, "climb")
    before = ev.solves
    ok = [i for i in order if math.isfinite(f[i])]
    # climbed: the search's result, every coarse seed (a copy may climb lower than the search's own
    # optimum: quarter circle at 2 mm, 0.171 % from the 10 mm copy against 0.185 % from the EA's),
    # the best ``runner_ups`` runners-up and every random restart
    runners = [i for i in ok if starts[i][0] == "runner-up"][:runner_ups]
    picked = [i for i in ok if starts[i][0] != "runner-up" or i in runners]
    climbed = climb_many(ev, [starts[i][1] for i in picked], [float(f[i]) for i in picked])
    best = min(range(len(picked)), key=lambda r: (climbed[r][1], r))  # ties: the better start
    j = picked[best]
    levels, fit, steps = climbed[best]
    start = starts[j][0]
    base = found.design if found is not None else None
    stats = dict(found.search.search_stats()) if found is not None else {"method": method}
    stats.update(
        start=start, start_fitness=float(f[j]), climb_steps=steps, climb_evaluations=ev.solves - before
    )
    nominal = fit
    if rq.robust is not None:  # the design file's fitness is the nominal one (as design() records it)
        fn, _c = evaluator_for(rq, nominal=True).evaluate(np.array([levels]))
        nominal = float(fn[0])
        stats.update(robust_objective=rq.robust.objective, robust_fitness=fit)
    d = Design(
        beam=rq.beam, levels=levels, field=rq.field, material=rq.material,
        boundary=rq.boundary,  # type: ignore[arg-type]
        support=rq.support,  # type: ignore[arg-type]
        name=rq.name, target=rq.target.spec, fitness=nominal, converged=True,
        method=base.method if base is not None else method, seed=rq.settings.seed, search=stats,
        material_file=rq.material_file, gravity_direction="up" if rq.gravity == "up" else None,
    )  # fmt: skip
    shape = predict(d, rq.settings.nodes)
    result = DesignResult(rq, d, found.search if found is not None else None, shape)  # type: ignore[arg-type]
    if progress is not None:
        progress(vl, "done")
    return NestedResult(
        voxel_length_mm=vl, result=result, search_method=method,
        search_fitness=None if found is None else _searched(found), seed_fitness=seed_fitness,
        start=start, start_fitness=float(f[j]), climb_steps=steps, climb_evaluations=ev.solves - before,
        objective=fit,
    )  # fmt: skip


def _searched(found: DesignResult) -> float:
    """The search's own result on what was minimised (a robust design's fitness is its nominal one)."""
    return float(found.search.fitness if found.request.robust is not None else found.design.fitness)


__all__ = ["NestedResult", "climb", "design_lengths", "divides", "neighbours", "refine_levels"]
