"""Shape error against print time: design.pareto_time's NSGA-II with the estimated print time on a
profile as its second objective (a function of the levels made here: design/ never imports fab/),
its front as a table, a PNG and a CSV, and the pick within a time budget (``--max-print-time``)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np

from design.designfile import Design
from design.pareto_time import ParetoPoint, ParetoResult, pareto_search
from design.request import DesignOptions, DesignRequest
from fab.errors import BadInput
from fab.profiles import Profile


def print_time_fn(
    rq: DesignRequest, profile: Profile, policy: str = "auto"
) -> Callable[[tuple[int, ...]], float]:
    """levels -> estimated print time (s) of that design on ``profile``, merged (voxfab's compiler)."""
    from fab.compiler import compile_job
    from fab.job.prepare import check_policy
    from fab.timing import estimate

    check_policy(policy)
    template = Design(
        beam=rq.beam, levels=(0,) * rq.beam.voxels, field=rq.field, material=rq.material,
        boundary=rq.boundary, support=rq.support, name=rq.name,  # type: ignore[arg-type]
    )  # fmt: skip

    def cost(levels: tuple[int, ...]) -> float:
        d = dataclasses.replace(template, levels=tuple(levels))
        return estimate(compile_job([d], profile, policy=policy), profile).total_s

    return cost


def run_pareto(
    target: str,
    options: DesignOptions,
    profile: Profile,
    policy: str = "auto",
    generations: int = 30,
    population: int = 40,
    progress: Callable[[int, int], None] | None = None,
) -> ParetoResult:
    """The front of (fitness, print time on ``profile``) for ``target``."""
    rq = DesignRequest.resolve(target, options)
    return pareto_search(
        target, options, print_time_fn(rq, profile, policy), generations, population, progress=progress
    )


def pick(result: ParetoResult, max_print_time_s: float | None) -> ParetoPoint | None:
    """The front's lowest-error point within the budget; BadInput when no point is that fast."""
    if max_print_time_s is None:
        return None
    p = result.pick(max_print_time_s)
    if p is None:
        raise BadInput(
            f"--max-print-time {max_print_time_s:g} s: the fastest design on the front takes "
            f"{result.front[0].cost:.0f} s"
        )
    return p


COLUMNS = ["print time (s)", "fitness (% RMS/L)", "levels"]


def columns(result: ParetoResult) -> list[str]:
    """COLUMNS; with --robust the error axis is the robust objective, and the header says so."""
    rb = result.request.robust
    return COLUMNS if rb is None else [COLUMNS[0], f"robust {rb.objective} (% RMS/L)", COLUMNS[2]]


def rows(result: ParetoResult) -> list[list]:
    return [[round(p.cost, 1), f"{100 * p.fitness:.3f}", " ".join(map(str, p.levels))] for p in result.front]


def front_png(result: ParetoResult, chosen: ParetoPoint | None, profile: str) -> bytes:
    import matplotlib.pyplot as plt

    from fab.report import _png

    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    ax.plot(
        [p.cost / 60 for p in result.front],
        [100 * p.fitness for p in result.front],
        "o-",
        label="Pareto front",
    )
    s = result.single
    ax.plot([s.cost / 60], [100 * s.fitness], "k*", ms=12, label="single-objective design")
    if chosen is not None:
        ax.plot([chosen.cost / 60], [100 * chosen.fitness], "rs", ms=10, mfc="none", label="picked (budget)")
    ax.set(xlabel=f"estimated print time on {profile} (min)", ylabel=columns(result)[1], yscale="log",
           title=f"{result.request.name}: shape error against print time (NSGA-II)")  # fmt: skip
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _png(fig)


def to_json(result: ParetoResult, chosen: ParetoPoint | None, written: list[Path]) -> dict:
    def pt(p: ParetoPoint) -> dict:
        return {"levels": list(p.levels), "fitness": p.fitness, "print_time_s": p.cost}

    from fab.study.voxel_length import inputs_of

    return {
        "design": result.request.name, **(inputs_of(result.request) or {}),
        "front": [pt(p) for p in result.front], "single": pt(result.single),
        "picked": None if chosen is None else pt(chosen), "evaluations": result.evaluations,
        "generations": result.generations, "population": result.population, "written": [str(p) for p in written],
    }  # fmt: skip


def picked_design(result: ParetoResult, chosen: ParetoPoint) -> Design:
    """The picked point as a design file: its fitness the nominal one (a robust front's error axis is
    the robust objective: that goes in the search entry), with the material file and gravity."""
    from design.nested import evaluator_for

    rq, search = result.request, None
    fitness = chosen.fitness
    if rq.robust is not None:
        f, _c = evaluator_for(rq, nominal=True).evaluate(np.array([chosen.levels]))
        fitness, search = float(f[0]), {"robust_objective": rq.robust.objective, "robust_fitness": chosen.fitness}
    return Design(
        beam=rq.beam, levels=chosen.levels, field=rq.field, material=rq.material,
        boundary=rq.boundary, support=rq.support, name=rq.name, target=rq.target.spec,  # type: ignore[arg-type]
        fitness=fitness, converged=True, method="nsga2", seed=rq.settings.seed, search=search,
        material_file=rq.material_file, gravity_direction="up" if rq.gravity == "up" else None,
    )  # fmt: skip


def write_outputs(
    result: ParetoResult, chosen: ParetoPoint | None, out_dir: Path, profile: str
) -> list[Path]:
    """pareto.png, pareto.csv and (with a pick) the picked design file, each atomically."""
    import csv
    import io

    from design.designfile import save_design
    from design.fileio import write_atomic
    from fab.study.voxel_length import check_out_dir

    png = front_png(result, chosen, profile)
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(columns(result))
    w.writerows(rows(result))
    check_out_dir(out_dir)
    out = [Path(out_dir) / "pareto.png", Path(out_dir) / "pareto.csv"]
    try:
        write_atomic(out[0], png)
        write_atomic(out[1], buf.getvalue())
        if chosen is not None:
            d = picked_design(result, chosen)
            out.append(Path(out_dir) / f"{result.request.name}-pareto.yaml")
            save_design(d, out[-1])
    except OSError as exc:
        raise BadInput(f"--out {out_dir}: cannot write: {exc.strerror or exc}") from None
    return out
