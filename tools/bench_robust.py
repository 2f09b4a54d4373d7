"""Robust design of the parabola against layer height +-10 %: worst case and cost beside the nominal
design, measured in the same run (issue 11, "Robust design, in the benchmark").

    python tools/bench_robust.py              # table
    python tools/bench_robust.py --json       # JSON for machines
    python tools/bench_robust.py --seeds 5 --grid 81

For each seed: the nominal design (``voxfab design parabola``: the paper's 50 mm, 10 voxels x 3 layers
of 0.3 mm, 20 mT) and the robust one (``--robust layer_height=10% --robust-samples 16``, objective
worst), each through design.request.design (search, sensitivity, prediction), run one after the
other so machine load falls on both alike. The worst case of each design is measured independently of
the robust search's load scaling: the same levels re-solved on --grid layer heights across
0.27..0.33 mm, each its own RodProblem. Wall and CPU-time ratios robust / nominal are per seed and
over all seeds. Goals: worst <= 1.5 % of L for every seed, wall ratio <= 5.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from design.fitness import fitness  # noqa: E402
from design.request import DesignOptions, DesignRequest, design  # noqa: E402
from design.rod import RodProblem, solve_levels  # noqa: E402

TARGET_WORST = 0.015
TARGET_RATIO = 5.0
SPEC = "layer_height=10%"


def worst_over_layer_height(result, grid: int, nodes: int) -> dict:
    """The design's fitness on ``grid`` layer heights across +-10 %, each its own rod problem."""
    d, target = result.design, result.request.target
    heights = d.beam.layer_height_mm * np.linspace(0.9, 1.1, grid)
    fits = []
    for h in heights:
        dd = dataclasses.replace(d, beam=dataclasses.replace(d.beam, layer_height_mm=float(h)))
        sol = solve_levels(RodProblem.from_design(dd, nodes=nodes), np.array([d.levels]), d.beam.layers)
        fits.append(float(fitness(target, sol.x_m, sol.y_m, sol.converged, d.beam.length_mm)[0]))
    k = int(np.argmax(fits))
    return {
        "worst": fits[k],
        "worst_at_layer_height_mm": float(heights[k]),
        "at_minus_10pct": fits[0],
        "at_plus_10pct": fits[-1],
        "nominal": float(d.fitness),
    }


def timed(options: DesignOptions):
    w0, c0 = time.perf_counter(), time.process_time()
    res = design(DesignRequest.resolve("parabola", options))
    return res, time.perf_counter() - w0, time.process_time() - c0


def run(seeds: list[int], samples: int, grid: int, progress=None, objective: str = "worst") -> dict:
    rows = []
    for s in seeds:
        nom, nw, nc = timed(DesignOptions(seed=s))
        if progress:
            progress()
        rob, rw, rc = timed(DesignOptions(seed=s, robust=SPEC, robust_samples=samples, robust_objective=objective))
        if progress:
            progress()
        rows.append({
            "seed": s,
            "nominal": {"levels": list(nom.design.levels), "wall_s": nw, "cpu_s": nc,
                        "evaluations": nom.search.evaluations, **worst_over_layer_height(nom, grid, 101)},
            "robust": {"levels": list(rob.design.levels), "wall_s": rw, "cpu_s": rc,
                       "evaluations": rob.search.evaluations, "generations": rob.search.generations,
                       "objective_over_samples": getattr(rob.design.sensitivity, objective),
                       "rod_rows": rob.design.search["robust"]["rod_rows"],
                       "screened_out": rob.design.search["robust"]["screened_out"],
                       **worst_over_layer_height(rob, grid, 101)},
            "wall_ratio": rw / nw,
            "cpu_ratio": rc / nc,
        })  # fmt: skip
    wall_ratio = sum(r["robust"]["wall_s"] for r in rows) / sum(r["nominal"]["wall_s"] for r in rows)
    cpu_ratio = sum(r["robust"]["cpu_s"] for r in rows) / sum(r["nominal"]["cpu_s"] for r in rows)
    worst = max(r["robust"]["worst"] for r in rows)
    return {
        "machine": {"cpus": os.cpu_count(), "load_average_1min": os.getloadavg()[0]},
        "conditions": {"target": "parabola", "tolerances": SPEC, "samples": samples, "objective": objective,
                       "grid": grid, "nodes": 101},  # fmt: skip
        "runs": rows,
        "wall_ratio_all_seeds": wall_ratio,
        "cpu_ratio_all_seeds": cpu_ratio,
        "robust_worst_max": worst,
        "nominal_worst_max": max(r["nominal"]["worst"] for r in rows),
        "targets": {
            "robust_worst_L": {"target": TARGET_WORST, "ok": worst <= TARGET_WORST},
            "wall_ratio": {"target": TARGET_RATIO, "ok": wall_ratio <= TARGET_RATIO},
        },
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], epilog="example: python tools/bench_robust.py --seeds 3 --json"
    )
    ap.add_argument("--json", action="store_true", help="print JSON instead of a table")
    ap.add_argument("--seeds", type=int, default=3, help="seeds 0..k-1 (each: a nominal and a robust design)")
    ap.add_argument("--samples", type=int, default=16, help="robust samples K")
    ap.add_argument("--grid", type=int, default=41, help="layer heights across +-10 %% for the worst case")
    ap.add_argument("--objective", choices=("worst", "mean"), default="worst", help="the robust objective")
    args = ap.parse_args(argv)
    for name in ("seeds", "samples", "grid"):
        if getattr(args, name) < (2 if name == "grid" else 1):
            print(f"bench_robust: error: --{name} is too small", file=sys.stderr)
            return 2
    from rich.progress import Progress

    with Progress(transient=True, disable=args.json) as prog:
        task = prog.add_task("nominal and robust designs", total=2 * args.seeds)
        out = run(list(range(args.seeds)), args.samples, args.grid, lambda: prog.advance(task), args.objective)
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    from rich.console import Console
    from rich.table import Table

    con = Console(width=max(Console().width, 120))
    t = Table(title=f"parabola, worst case over layer height +-10 % ({args.grid} heights), K = {args.samples}, "
              f"robust objective {args.objective}")
    for col in ("seed", "design", "levels", "nominal", "-10 %", "+10 %", "worst / L", "wall s", "cpu s", "ratio"):
        t.add_column(col, justify="right")
    for r in out["runs"]:
        for kind in ("nominal", "robust"):
            v = r[kind]
            t.add_row(
                str(r["seed"]), kind, " ".join(f"{x:+d}" for x in v["levels"]), f"{v['nominal']:.4f}",
                f"{v['at_minus_10pct']:.4f}", f"{v['at_plus_10pct']:.4f}", f"{v['worst']:.4f}",
                f"{v['wall_s']:.2f}", f"{v['cpu_s']:.2f}",
                f"{r['wall_ratio']:.2f}x wall, {r['cpu_ratio']:.2f}x cpu" if kind == "robust" else "",
            )  # fmt: skip
    con.print(t)
    m = out["machine"]
    con.print(f"machine: {m['cpus']} cpus, load average {m['load_average_1min']:.2f}")
    ok = out["targets"]
    con.print(
        f"robust worst (max over seeds) {out['robust_worst_max']:.4f} L (goal <= {TARGET_WORST}: "
        f"{'met' if ok['robust_worst_L']['ok'] else 'NOT met'}); nominal {out['nominal_worst_max']:.4f} L; "
        f"time robust / nominal {out['wall_ratio_all_seeds']:.2f}x wall, {out['cpu_ratio_all_seeds']:.2f}x cpu "
        f"(goal <= {TARGET_RATIO:g}x: {'met' if ok['wall_ratio']['ok'] else 'NOT met'})"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
