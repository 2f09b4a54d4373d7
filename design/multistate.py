"""Multi-state design: one beam, several fields, a goal under each (docs/multistate.md).

``design_states(request, states)`` searches the levels that minimise the weighted sum of the states'
scores with the existing search (design.search: exhaustive when the space is small, the EA
otherwise), through ``StatesEvaluator``, a drop-in for search.Evaluator that solves every state's
rod problem for the whole batch. A target goal scores exactly as today (RMS/L); a constraint scores
0 when met and its shortfall / L when not (a hinge). A one-state design with a target goal is
today's design, through today's code path. ``mirror_warnings`` says when two states are mirror
images under the model, so no design can tell them apart.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from design.designfile import Beam, Design, Field, Material
from design.fitness import NONCONVERGED_FITNESS, choose_mode, fitness
from design.request import (
    DesignRequest,
    DesignResult,
    NotConvergedError,
    RequestError,
    design,
    resolve_quietly,
)
from design.rod import RodProblem, solve
from design.search import Evaluator, ProgressCallback, SearchError, SearchResult, search
from design.states import State
from design.targets import Target


@dataclass(frozen=True)
class StatesBatch:
    """Per-state measures of P designs (arrays (P, S)): score, measured value (mm), met (NaN: no
    pass mark), converged, and the tip (mm)."""

    score: np.ndarray
    measured_mm: np.ndarray
    satisfied: np.ndarray  # float: 1 met, 0 not, NaN no pass mark (a target without max_fitness)
    converged: np.ndarray
    tip_x_mm: np.ndarray
    tip_y_mm: np.ndarray


def _check_goal(st: State, i: int, beam: Beam, boundary: str) -> None:
    g, L = st.goal, beam.length_mm
    where = f"{st.title(i)}: goal {g.label}"
    if g.kind != "target" and boundary != "cantilever":
        raise RequestError(f"{where}: constraint goals need a cantilever (this beam is a {boundary})")
    if g.kind == "clearance" and g.clearance_min_mm > 2 * L:
        raise RequestError(f"{where}: beyond 2 L = {2 * L:g} mm, the most a {L:g} mm beam can retract")
    if g.kind == "tip" and math.hypot(*g.tip_mm) > L + g.tip_tolerance_mm:
        raise RequestError(f"{where}: farther than L = {L:g} mm from the root (the beam does not stretch)")


def resolve_states(
    states: Sequence[State], beam: Beam, boundary: str, base_dir: Path | None = None
) -> tuple[tuple[State, ...], tuple[Target | None, ...], tuple[str, ...]]:
    """Check the states against the beam, resolve their target curves (the stored spec then embeds a
    curve file's points); RequestError naming the state. Returns states, targets, warnings."""
    if not states:
        raise RequestError("states: at least one state is needed")
    if sum(st.weight for st in states) <= 0:
        raise RequestError("states: the weights must not all be 0")
    out, targets, notes = [], [], []
    for i, st in enumerate(states):
        _check_goal(st, i, beam, boundary)
        if st.goal.kind != "target":
            out.append(st)
            targets.append(None)
            continue
        try:
            tgt, w = resolve_quietly(st.goal.target, beam.length_mm, base_dir)
        except RequestError as exc:
            raise RequestError(f"{st.title(i)}: {exc}") from None
        notes += [f"{st.title(i)}: {m}" for m in w]
        out.append(dataclasses.replace(st, goal=dataclasses.replace(st.goal, target=tgt.spec)))
        targets.append(tgt)
    return tuple(out), tuple(targets), tuple(notes)


class StatesEvaluator(Evaluator):
    """Batched, cached weighted-sum score of level designs over several states (search.Evaluator's
    interface: ``_solve``, ``evaluate``, ``cache``, ``solves``). ``solves`` counts designs: each is
    one rod solve per state. A design that fails to converge in any state scores 10 x sum(weights)."""

    def __init__(
        self,
        states: Sequence[State],
        targets: Sequence[Target | None],
        beam: Beam,
        material: Material,
        boundary: str,
        nodes: int,
        support: str | None = None,
        fitness_mode: str = "auto",
    ) -> None:
        self.states, self.targets = tuple(states), tuple(targets)
        self.target, self.beam, self.layers = None, beam, beam.layers
        self.field_max_mT = self.states[0].magnitude_mT
        self.weights = np.array([float(st.weight) for st in self.states])
        self.problems, modes = [], []
        for st, tgt in zip(self.states, self.targets):
            template = Design(
                beam=beam, levels=(0,) * beam.voxels, field=Field(st.magnitude_mT, st.field_angle_deg),
                material=material, boundary=boundary, support=support,  # type: ignore[arg-type]
            )  # fmt: skip
            self.problems.append(RodProblem.from_design(template, nodes=nodes))
            modes.append(st.goal.kind if tgt is None else choose_mode(tgt, beam.length_mm, fitness_mode))  # type: ignore[arg-type]
        self.modes = tuple(modes)
        self.mode = "+".join(modes)
        self.cache: dict[tuple, tuple[float, bool]] = {}
        self.vectors: dict[tuple, tuple[np.ndarray, bool]] = {}
        self.solves = 0

    def measure(self, levels: np.ndarray) -> StatesBatch:
        """Solve every state for levels (P, m) and measure each goal (no cache, not counted)."""
        lv = np.asarray(levels, dtype=int).reshape(-1, self.beam.voxels)
        m = lv.astype(float) / self.layers
        L = self.beam.length_mm
        cols: list[tuple[np.ndarray, ...]] = []
        for st, tgt, problem, mode in zip(self.states, self.targets, self.problems, self.modes):
            sol = solve(problem, m)
            if tgt is not None:  # exactly Evaluator._solve's fitness
                f = fitness(tgt, sol.x_m, sol.y_m, sol.converged, L, mode)
                conv = np.asarray(sol.converged, bool) & (f < NONCONVERGED_FITNESS)
                meas = f * L
                mf = st.goal.max_fitness
                sat = np.full(len(f), np.nan) if mf is None else (f <= mf).astype(float)
                x = (sol.x_m - sol.x_m[:, :1]) * 1e3
                y = (sol.y_m - sol.y_m[:, :1]) * 1e3
            else:
                x = (sol.x_m - sol.x_m[:, :1]) * 1e3
                y = (sol.y_m - sol.y_m[:, :1]) * 1e3
                conv = np.asarray(sol.converged, bool) & np.all(np.isfinite(x) & np.isfinite(y), axis=1)
                f, meas, sat = _constraint(st, x, y, L)
            f = np.where(conv, f, NONCONVERGED_FITNESS)
            meas = np.where(conv, meas, np.nan)
            sat = np.where(conv, sat, 0.0)
            cols.append((f, meas, sat, conv, x[:, -1], y[:, -1]))
        score, meas, sat, conv, tx, ty = (np.stack(c, axis=1) for c in zip(*cols))
        return StatesBatch(score, meas, sat, conv, tx, ty)

    def totals(self, batch: StatesBatch) -> tuple[np.ndarray, np.ndarray]:
        """The weighted sum (P,) and the all-states converged flags (P,)."""
        ok = np.all(batch.converged, axis=1)
        total = np.sum(batch.score * self.weights[None, :], axis=1)
        return np.where(ok, total, NONCONVERGED_FITNESS * float(self.weights.sum())), ok

    def _solve(self, levels: np.ndarray, field_mT: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        if field_mT is not None:
            raise SearchError("co-design of the field is not available for a multi-state design")
        batch = self.measure(levels)
        self.solves += len(batch.score)
        total, ok = self.totals(batch)
        for lv, vec, c in zip(np.asarray(levels, dtype=int).reshape(len(total), -1), batch.score, ok):
            self.vectors.setdefault(tuple(lv.tolist()), (vec.copy(), bool(c)))
        return total, ok


def _constraint(st: State, x: np.ndarray, y: np.ndarray, L: float) -> tuple[np.ndarray, ...]:
    """Score (hinge on the shortfall / L), measured value (mm), met (1/0) of a constraint goal."""
    g = st.goal
    if g.kind in ("clearance", "clearance_max"):
        meas = L - x[:, -1]
        short = g.clearance_min_mm - meas if g.kind == "clearance" else meas - g.clearance_max_mm
    elif g.kind == "flat":
        meas = np.max(np.abs(y), axis=1)
        short = meas - g.flat_max_mm
    else:
        meas = np.hypot(x[:, -1] - g.tip_mm[0], y[:, -1] - g.tip_mm[1])
        short = meas - g.tip_tolerance_mm
    return np.maximum(short, 0.0) / L, meas, (short <= 0).astype(float)


# ------------------------------------------------------------------------------------------------
# the mirror theorem: fields mirrored about the beam axis give mirrored shapes (docs/multistate.md)


def field_relation(a: State, b: State, rtol: float = 1e-9) -> str | None:
    """``same`` (equal field vectors), ``mirror`` (b's field is a's mirrored about the beam axis) or None."""
    (ax, ay), (bx, by) = a.vector_mT, b.vector_mT
    tol = rtol * max(math.hypot(ax, ay), math.hypot(bx, by), 1.0)
    if math.hypot(bx - ax, by - ay) <= tol:
        return "same"
    if math.hypot(bx - ax, by + ay) <= tol:
        return "mirror"
    return None


def _goals_differ(a: State, ta: Target | None, b: State, tb: Target | None, mirrored: bool, L: float) -> bool:
    """Whether goals a and b need the two states' shapes to differ (beyond the mirror when ``mirrored``).
    Two clearances or two flatness bounds do not (the stricter serves both)."""
    ga, gb = a.goal, b.goal
    if ga.kind != gb.kind:
        return True
    if ga.kind in ("clearance", "clearance_max", "flat"):
        return False
    sign = -1.0 if mirrored else 1.0
    if ga.kind == "tip":
        return math.hypot(ga.tip_mm[0] - gb.tip_mm[0], sign * ga.tip_mm[1] - gb.tip_mm[1]) > 1e-9 * L
    u = np.linspace(0.0, 1.0, 201)
    pa = ta.at_arc_length(u * ta.length_mm) * np.array([1.0, sign])
    pb = tb.at_arc_length(u * tb.length_mm)
    return bool(np.max(np.abs(pa - pb)) > 1e-6 * L)


def mirror_pairs(
    states: Sequence[State], targets: Sequence[Target | None], beam: Beam, material: Material, boundary: str
) -> list[tuple[int, int, str]]:
    """(i, j, relation) for the pairs of states the model cannot tell apart and whose goals need them
    to differ. The theorem holds for a cantilever without gravity (magnetization along the beam)."""
    if boundary != "cantilever" or material.gravity:
        return []
    out = []
    for i in range(len(states)):
        for j in range(i + 1, len(states)):
            rel = field_relation(states[i], states[j])
            if rel and _goals_differ(
                states[i], targets[i], states[j], targets[j], rel == "mirror", beam.length_mm
            ):
                out.append((i, j, rel))
    return out


def mirror_warning(states: Sequence[State], i: int, j: int, relation: str) -> str:
    """One line: which states, why, and what it means."""
    a, b = states[i], states[j]
    what = (
        "mirror images under the model (the field mirrored about the beam axis): every design bends them "
        "into mirrored shapes with the same clearance"
        if relation == "mirror"
        else "the same field: every design takes the same shape in both"
    )
    def name(st: State, k: int) -> str:
        return f"state {k + 1} (" + (f"{st.name}: " if st.name else "") + f"{st.field_label})"

    return (
        f"{name(a, i)} and {name(b, j)} are {what}, so no design can "
        f"meet {a.goal.label} and {b.goal.label} by a difference between them without contact "
        f"(for +B against -B, a field at any angle but +-90 deg to the beam breaks the mirror; docs/multistate.md)"
    )


# ------------------------------------------------------------------------------------------------
# design_states(request, states)


@dataclass(frozen=True)
class StateOutcome:
    """One state of the found design: its score, weighted score, pass/fail, measured value, tip."""

    state: State
    fitness: float
    weighted: float
    satisfied: bool | None
    measured_mm: float
    converged: bool
    tip_x_mm: float
    tip_y_mm: float

    def summary(self, index: int) -> dict[str, Any]:
        st = self.state
        return {
            "state": index + 1, "name": st.name, "field_mT": st.field_mT, "angle_deg": st.angle_deg,
            "goal": st.goal.label, "kind": st.goal.kind, "weight": st.weight, "fitness": self.fitness,
            "weighted": self.weighted, "satisfied": self.satisfied, "measured_mm": self.measured_mm,
            "converged": self.converged, "tip_x_mm": self.tip_x_mm, "tip_y_mm": self.tip_y_mm,
        }  # fmt: skip


def outcomes(ev: StatesEvaluator, levels: Sequence[int]) -> tuple[StateOutcome, ...]:
    """The per-state outcome of one design."""
    b = ev.measure(np.array([levels], dtype=int))
    out = []
    for k, st in enumerate(ev.states):
        s = float(b.satisfied[0, k])
        out.append(StateOutcome(
            st, float(b.score[0, k]), float(b.score[0, k] * ev.weights[k]), None if math.isnan(s) else bool(s),
            float(b.measured_mm[0, k]), bool(b.converged[0, k]), float(b.tip_x_mm[0, k]), float(b.tip_y_mm[0, k]),
        ))  # fmt: skip
    return tuple(out)


@dataclass(frozen=True)
class StatesResult(DesignResult):
    """A multi-state design: DesignResult (design file object with ``states``, search record, the shape
    under state 1) plus each state's outcome and the mirror warnings."""

    outcomes: tuple[StateOutcome, ...] = ()
    shapes: tuple[Any, ...] = ()  # design.evaluate.ShapePrediction per state
    notes: tuple[str, ...] = ()  # warnings beyond the request's: resolving the states, the mirror pairs
    mirror: tuple[tuple[int, int, str], ...] = ()
    targets: tuple[Target | None, ...] = ()

    @property
    def warnings(self) -> tuple[str, ...]:
        return self.request.warnings + self.notes

    def shape_png(self) -> bytes:
        """One panel per state: the shape, its field, goal and result (PNG)."""
        from design.plots import figure_png_bytes, states_figure

        d, r = self.design, self.search
        fig = states_figure(
            [(sh.x_mm, sh.y_mm) for sh in self.shapes], d.levels, d.beam.layers, self.outcomes,
            [None if t is None else t.points_mm() for t in self.targets], d.beam.thickness_mm,
            title=f"{d.name}: {r.method}, {d.beam.voxels} voxels x {d.beam.layers} layers, "
            f"weighted score {d.fitness:.4g}",
        )  # fmt: skip
        return figure_png_bytes(fig)

    def score_label(self) -> str:
        return "weighted score"

    def text(self, output: Path | str, plots: list[Path]) -> str:
        d, r = self.design, self.search
        lines = [
            f"{output}: levels {list(d.levels)}  weighted score {d.fitness:.5f}  {r.method}, "
            f"{r.evaluations:,} designs x {len(self.outcomes)} states in {r.wall_s:.1f} s"
        ]
        for i, o in enumerate(self.outcomes):
            verdict = {True: "met", False: "NOT met", None: "scored"}[o.satisfied]
            lines.append(
                f"  {o.state.title(i)}: {o.state.field_label}, {o.state.goal.label}: {verdict}, "
                f"measured {o.measured_mm:.4g} mm, score {o.fitness:.4g} (weight {o.state.weight:g})"
            )
        return "\n".join([*lines, *(f"wrote {p}" for p in plots)])

    def summary(self, output: Path | str, plots: list[Path]) -> dict[str, Any]:
        out = super().summary(output, plots)
        out["target"] = None
        out["states"] = [o.summary(i) for i, o in enumerate(self.outcomes)]
        out["satisfied"] = all(o.satisfied is not False for o in self.outcomes)
        out["mirror_pairs"] = [[i + 1, j + 1, rel] for i, j, rel in self.mirror]
        return out


def states_name(request: DesignRequest, count: int, name: str | None = None) -> str:
    return name or f"{request.name}-{count}states"


def design_states(
    request: DesignRequest,
    states: Sequence[State],
    progress: ProgressCallback | None = None,
    *,
    base_dir: Path | None = None,
    name: str | None = None,
) -> DesignResult:
    """Design ``request``'s beam for ``states``. One state with a target goal is today's design
    (``design(request)`` with that target and field: the same levels, fitness and file); otherwise
    the weighted-sum search, and a StatesResult. Raises RequestError / NotConvergedError."""
    rq = request
    resolved, targets, notes = resolve_states(states, rq.beam, rq.boundary, base_dir)
    if len(resolved) == 1 and targets[0] is not None:
        st = resolved[0]
        one = dataclasses.replace(
            rq, field=Field(st.magnitude_mT, st.field_angle_deg), target=targets[0],
            target_spec=str(st.goal.target.get("name") or st.goal.target.get("file")),
            warnings=rq.warnings + notes,
        )  # fmt: skip
        return design(one, progress)
    ev = _evaluator(rq, resolved, targets)
    try:
        result: SearchResult = search(
            None, rq.beam, rq.material, Field(resolved[0].magnitude_mT, resolved[0].field_angle_deg),  # type: ignore[arg-type]
            rq.boundary, rq.settings, progress, support=rq.support, evaluator=ev,
        )  # fmt: skip
    except (SearchError, ValueError) as exc:
        raise RequestError(str(exc)) from None
    if not result.converged:
        raise NotConvergedError(
            f"no design converged in every state ({result.evaluations} evaluated); nothing written"
        )
    return _states_result(rq, ev, result, notes, states_name(rq, len(resolved), name))


def _evaluator(
    rq: DesignRequest, states: tuple[State, ...], targets: tuple[Target | None, ...]
) -> StatesEvaluator:
    try:
        return StatesEvaluator(
            states,
            targets,
            rq.beam,
            rq.material,
            rq.boundary,
            rq.settings.nodes,
            rq.support,
            rq.settings.fitness_mode,
        )
    except ValueError as exc:
        raise RequestError(f"rod model: {exc}") from None


def _states_result(
    rq: DesignRequest, ev: StatesEvaluator, result: SearchResult, notes: tuple[str, ...], name: str
) -> StatesResult:
    from design.evaluate import predict

    outs = outcomes(ev, result.levels)
    filled = tuple(o.state.with_result(o.fitness, o.satisfied, o.measured_mm) for o in outs)
    st0 = ev.states[0]
    d = Design(
        beam=rq.beam, levels=result.levels, field=Field(st0.magnitude_mT, st0.field_angle_deg), material=rq.material,
        boundary=rq.boundary, support=rq.support,  # type: ignore[arg-type]
        name=name, target=None, fitness=float(result.fitness), converged=True, method=result.method,
        seed=rq.settings.seed, search=result.search_stats(), states=filled, material_file=rq.material_file,
    )  # fmt: skip
    shapes = tuple(predict(d, rq.settings.nodes, st.magnitude_mT, st.field_angle_deg) for st in ev.states)
    pairs = mirror_pairs(ev.states, ev.targets, rq.beam, rq.material, rq.boundary)
    warn = tuple(mirror_warning(ev.states, i, j, rel) for i, j, rel in pairs)
    return StatesResult(
        rq,
        d,
        result,
        shapes[0],
        outcomes=outs,
        shapes=shapes,
        notes=notes + warn,
        mirror=tuple(pairs),
        targets=ev.targets,
    )


def evaluate_states(design_: Design, nodes: int = 101, base_dir: Path | None = None) -> tuple[StateOutcome, ...]:
    """Each state of a multi-state design file measured again (its levels under every state's field):
    what a simulation or a body file reads to know which field lifts which leg. RequestError when the
    design has no states or a state's goal does not resolve."""
    if not design_.states:
        raise RequestError(f"{design_.name}: the design has no states (a one-state design)")
    states, targets, _ = resolve_states(design_.states, design_.beam, design_.boundary, base_dir)
    try:
        ev = StatesEvaluator(
            states, targets, design_.beam, design_.material, design_.boundary, nodes, design_.support
        )
    except ValueError as exc:
        raise RequestError(f"rod model: {exc}") from None
    return outcomes(ev, design_.levels)


__all__ = [
    "StateOutcome",
    "StatesBatch",
    "StatesEvaluator",
    "StatesResult",
    "design_states",
    "evaluate_states",
    "field_relation",
    "mirror_pairs",
    "mirror_warning",
    "outcomes",
    "resolve_states",
]
