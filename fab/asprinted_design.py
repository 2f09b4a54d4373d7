"""`voxfab design --as-printed --profile P`: the searched design climbed on its as-printed fitness.

The search (design.request.design) assumes the M of the voxel length. Here the found levels are
climbed (best single-voxel +-1 step per round, all neighbours solved in one batched rod call) on
the fitness of the shape *as printed* on P: the compiler's stacks for the candidate
(fab.compiler.beam_codes, the same call compile_job makes), each layer's runs of one symbol as the
filaments (fab/compiler.py merges exactly those), each filament's M by its length
(fab/asprinted.py). ``printed_m_kA_m`` is that fast path; tests check it against the full compile
read back by geometry (fab.asprinted.as_printed). docs/as-printed.md.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from design.designfile import Design
from design.request import DesignResult, RequestError
from fab.asprinted import filament_m_kA_m
from fab.errors import BadInput
from fab.profiles import Profile

MAX_CLIMB_STEPS = 100  # rounds of the climb (each: every single-voxel +-1 neighbour, one rod call)


def printed_m_kA_m(design: Design, profile: Profile, policy: str = "auto") -> np.ndarray:
    """(voxels,) signed as-printed M of ``design`` on ``profile`` from its stacks' runs (no compile)."""
    from fab.compiler import beam_codes, magnetised_direction_sign

    codes = beam_codes(design, profile, policy)  # (m, n): 0 = I, 1 = L (toward -X), 2 = R (toward +X)
    sign = magnetised_direction_sign(profile)
    b, mat = design.beam, design.material
    m, n = codes.shape
    out = np.zeros(m)
    for k in range(n):
        col = codes[:, k]
        i = 0
        while i < m:
            j = i
            while j + 1 < m and col[j + 1] == col[i]:
                j += 1
            if col[i] != 0:
                run_m = filament_m_kA_m(mat, (j - i + 1) * b.voxel_length_mm)
                out[i : j + 1] += (sign if col[i] == 2 else -sign) * run_m
            i = j + 1
    return out / n


@dataclass(frozen=True)
class _Step:
    """What the progress bar reads (as the search's state): round, best fitness, evaluations."""

    gen: int
    best: float
    evals: int


def check_printable(request: Any, profile: Profile) -> None:
    """BadInput now, before a long search, if ``profile`` cannot print the requested beam (a layer
    height off the profile's, too long for its travel ...). ``request``: a DesignRequest."""
    from fab.asprinted import compile_in_memory

    beam = request.beam
    blank = Design(beam=beam, levels=(0,) * beam.voxels, field=request.field, material=request.material, name=request.name)
    compile_in_memory(blank, profile)


def climb_as_printed(
    design: Design,
    target: Any,
    profile: Profile,
    *,
    nodes: int = 101,
    max_steps: int = MAX_CLIMB_STEPS,
    progress: Callable[[Any, int], None] | None = None,
) -> tuple[tuple[int, ...], dict[str, Any]]:
    """Climb ``design``'s levels on the as-printed fitness against ``target`` (a design.targets.Target);
    returns the levels and the record (start and final as-printed fitness, rounds, evaluations)."""
    from design import rod
    from design.fitness import fitness

    t0 = time.perf_counter()
    b, mat = design.beam, design.material
    cal = [p[1] for p in mat.m_calibration] if mat.m_calibration else [mat.magnetization_kA_m]
    ref = max(cal)
    problem = dataclasses.replace(rod.RodProblem.from_design(design, nodes), magnetization_A_m=ref * 1e3)

    def score(cands: list[tuple[int, ...]]) -> np.ndarray:
        mm = np.stack([printed_m_kA_m(dataclasses.replace(design, levels=c), profile) for c in cands])
        sol = rod.solve(problem, np.clip(mm / ref, -1.0, 1.0))
        return fitness(target, sol.x_m, sol.y_m, sol.converged, b.length_mm)

    cur = tuple(design.levels)
    f_cur = start = float(score([cur])[0])
    evals, rounds = 1, 0
    for rounds in range(1, max_steps + 1):
        cands = [
            cur[:i] + (cur[i] + d,) + cur[i + 1 :]
            for i in range(b.voxels) for d in (-1, 1) if abs(cur[i] + d) <= b.layers
        ]  # fmt: skip
        f = score(cands)
        evals += len(cands)
        k = int(np.argmin(f))
        if progress is not None:
            progress(_Step(rounds, min(f_cur, float(f[k])), evals), max_steps)
        if not f[k] < f_cur - 1e-12:
            break
        cur, f_cur = cands[k], float(f[k])
    record = {
        "profile": profile.name, "start_levels": list(design.levels), "start_fitness": start,
        "fitness": f_cur, "rounds": rounds, "evaluations": evals, "wall_s": round(time.perf_counter() - t0, 3),
    }  # fmt: skip
    return cur, record


@dataclass(frozen=True)
class AsPrintedDesignResult(DesignResult):
    """A design climbed on its as-printed fitness: DesignResult plus the climb's record."""

    as_printed: dict[str, Any] | None = None

    def text(self, output: Path | str, plots: list[Path]) -> str:
        a = self.as_printed or {}
        line = (
            f"as printed on {a.get('profile')}: fitness {a.get('start_fitness', float('nan')):.5f} -> "
            f"{a.get('fitness', float('nan')):.5f} (RMS/L) in {a.get('rounds')} rounds, "
            f"{a.get('evaluations', 0):,} evaluations, {a.get('wall_s', 0):.1f} s"
        )
        first, *rest = super().text(output, plots).split("\n")
        return "\n".join([first, line, *rest])

    def summary(self, output: Path | str, plots: list[Path]) -> dict[str, Any]:
        return {**super().summary(output, plots), "as_printed": self.as_printed}


def design_as_printed(
    result: DesignResult, profile: Profile, progress: Callable[[Any, int], None] | None = None
) -> AsPrintedDesignResult:
    """The searched ``result`` climbed as printed on ``profile``; its design file's ``fitness`` stays
    the design model's (what ``voxfab evaluate`` reproduces), ``search.as_printed`` holds the climb."""
    from design.evaluate import predict
    from design.fitness import fitness
    from design.sensitivity import design_sensitivity
    from design.trust import assess_levels

    d, rq = result.design, result.request
    try:
        levels, record = climb_as_printed(d, rq.target, profile, nodes=rq.settings.nodes, progress=progress)
    except BadInput:  # a ValueError too: the compiler's refusal stays the CLI's bad input
        raise
    except ValueError as exc:
        raise RequestError(f"as printed: {exc}") from None
    d = dataclasses.replace(d, levels=levels)
    shape = predict(d, rq.settings.nodes)
    sol = shape.solution
    fit = float(fitness(rq.target, sol.x_m, sol.y_m, sol.converged, d.beam.length_mm)[0])
    trust = assess_levels(shape.problem, levels, d.beam.layers)
    search = {**(d.search or {}), "trust": trust.to_dict(), "as_printed": record}
    d = dataclasses.replace(d, fitness=fit, search=search)
    sens = design_sensitivity(rq, d)  # of the climbed levels, not the found ones
    d = dataclasses.replace(d, sensitivity=sens.record)
    notes = trust.warnings
    if d.material.m_calibration is None:
        notes += ("as printed: the material has no m_calibration (one M for every filament length), so printing "
                  "changes nothing and the climb kept the found design",)  # fmt: skip
    return AsPrintedDesignResult(rq, d, result.search, shape, sens, notes, as_printed=record)


__all__ = [
    "AsPrintedDesignResult",
    "MAX_CLIMB_STEPS",
    "check_printable",
    "climb_as_printed",
    "design_as_printed",
    "printed_m_kA_m",
]
