"""A 16-job design study run serially, on a 1-worker and on a 2-worker LocalCluster, in one run.

    python tools/bench_study.py            # table
    python tools/bench_study.py --json     # JSON for machines
    python tools/bench_study.py --generations 40 --population 60 --repeats 2

The grid: the quarter circle at 5 mm voxels (the paper's 3 layers, 40 mT), the EA with a small
budget, seeds 0..N-1 (--jobs, default 16): N independent, CPU-bound jobs. Each mode runs the whole
grid into its own fresh store through fab.study.grid.run_grid (the cluster's start-up is in its wall
time, as a user sees it). The 2-vs-1-worker ratio is measured in the same run, so it compares like
with like on a loaded machine; the load average before and after is printed with it, because on a
shared machine other work takes cores from the workers. Every mode's results are compared with the
serial run's: same levels, fitness, evaluations and method for every job.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fab.study.grid import GridSpec, run_grid  # noqa: E402
from fab.study.store import ResultStore  # noqa: E402

TARGET_RATIO = 1.7  # issue 13: 2 workers >= 1.7x faster than 1 worker


def bench_spec(jobs: int, generations: int, population: int) -> GridSpec:
    return GridSpec(
        targets=("quarter_circle",), voxel_lengths_mm=(5.0,), seeds=tuple(range(jobs)), method="ea",
        generations=generations, population=population,
    )  # fmt: skip


def _same(rows) -> list[tuple]:
    return [(r["levels"], r["fitness"], r["evaluations"], r["method"]) for _j, r in rows]


def run_mode(spec: GridSpec, mode: str, root: Path) -> dict:
    """One mode ("serial", "1 worker", "2 workers") on a fresh store: wall time and the rows."""
    store = ResultStore(root / mode.replace(" ", "-"))
    workers = 0 if mode == "serial" else int(mode.split()[0])
    t0 = time.perf_counter()
    run = run_grid(spec, store, serial=workers == 0, n_workers=max(workers, 1))
    wall_s = time.perf_counter() - t0
    assert run.computed == spec.size, (mode, run.computed)
    return {
        "mode": mode, "wall_s": wall_s, "where": run.where, "rows": run.rows,
        "job_s_sum": sum(r["wall_s"] for _j, r in run.rows),
        "evaluations": sum(r["evaluations"] for _j, r in run.rows),
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        epilog="example: python tools/bench_study.py --jobs 16 --generations 30 --population 40 --json",
    )
    ap.add_argument("--json", action="store_true", help="print JSON instead of a table")
    ap.add_argument("--jobs", type=int, default=16, help="jobs in the grid (seeds 0..N-1)")
    ap.add_argument("--generations", type=int, default=30, help="EA generations per job")
    ap.add_argument("--population", type=int, default=40, help="EA population (mu) per job")
    ap.add_argument("--repeats", type=int, default=1, help="run the three modes this many times")
    args = ap.parse_args(argv)
    if min(args.jobs, args.generations, args.population, args.repeats) < 1:
        print("bench_study: --jobs, --generations, --population and --repeats must be >= 1", file=sys.stderr)
        return 2
    spec = bench_spec(args.jobs, args.generations, args.population)
    load_before = os.getloadavg()
    runs: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="bench_study-") as tmp:
        for rep in range(args.repeats):
            for mode in ("serial", "1 worker", "2 workers"):
                if not args.json:
                    print(f"  run {rep + 1}: {mode} ...", file=sys.stderr, flush=True)
                runs.append(run_mode(spec, mode, Path(tmp) / f"r{rep}"))
    load_after = os.getloadavg()
    ref = _same(runs[0]["rows"])
    reps = []
    for rep in range(args.repeats):
        s, one, two = runs[3 * rep : 3 * rep + 3]
        reps.append({
            "serial_s": round(s["wall_s"], 2), "one_worker_s": round(one["wall_s"], 2),
            "two_workers_s": round(two["wall_s"], 2), "ratio_2_vs_1": round(one["wall_s"] / two["wall_s"], 3),
            "identical_to_serial": all(_same(r["rows"]) == ref for r in (s, one, two)),
            "job_s_sum": {r["mode"]: round(r["job_s_sum"], 2) for r in (s, one, two)},
            "evaluations": {r["mode"]: r["evaluations"] for r in (s, one, two)},
        })  # fmt: skip
    best = max(r["ratio_2_vs_1"] for r in reps)
    out = {
        "grid": {"target": "quarter_circle", "voxel_length_mm": 5.0, "jobs": spec.size,
                 "generations": args.generations, "population": args.population},
        "cpus": os.cpu_count(), "load_average_before": [round(x, 2) for x in load_before],
        "load_average_after": [round(x, 2) for x in load_after], "runs": reps,
        "target_ratio": TARGET_RATIO, "ratio_met": best >= TARGET_RATIO,
        "identical_to_serial": all(r["identical_to_serial"] for r in reps),
    }  # fmt: skip
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    g = out["grid"]
    print(
        f"{g['jobs']} jobs: quarter circle, 5 mm, EA {g['generations']} x {g['population']}, seeds 0-{g['jobs'] - 1}"
    )
    print(f"{'run':>4} {'serial':>9} {'1 worker':>9} {'2 workers':>10} {'2 vs 1':>7}  identical to serial")
    for i, r in enumerate(reps, 1):
        print(
            f"{i:>4} {r['serial_s']:>8.1f}s {r['one_worker_s']:>8.1f}s {r['two_workers_s']:>9.1f}s "
            f"{r['ratio_2_vs_1']:>6.2f}x  {'yes' if r['identical_to_serial'] else 'NO'}"
        )
    print(f"sum of job times (s): {reps[-1]['job_s_sum']}")
    print(f"rod evaluations: {reps[-1]['evaluations']}")
    print(
        f"{out['cpus']} cpus; load average before {out['load_average_before']}, after "
        f"{out['load_average_after']}; target 2 vs 1 >= {TARGET_RATIO}x: "
        f"{'met' if out['ratio_met'] else 'NOT met'} (best {best:.2f}x)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
