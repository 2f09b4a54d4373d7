"""Benchmark the compiler: the paper's 50-voxel x 3-layer beam of 1 mm voxels, and a plate of 20.

Targets (issue 3): one beam <= 0.2 s, a plate of 20 beams <= 2 s, both on the shipped simulated
profile (its 200 mm of Y hold 18 of the 4.8 mm beams: the plate wraps into a second column, the
"columns" of the table). On a shared, noisy machine the absolute numbers wander, so each is also
given as a ratio to a baseline measured in the same run
(allocating the same number of plain toolpath ops in a Python loop: what any compiler must at least do),
and as CPU time of this process. The target is judged on CPU time (wall time on a machine shared by
many processes mostly measures the others); both are reported.

    python tools/bench_compile.py [--repeats 5] [--json]
"""

from __future__ import annotations

import argparse
import json
import random
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from design.designfile import Beam, Design, Field  # noqa: E402
from fab.compiler import compile_job, summary  # noqa: E402
from fab.decode import decode  # noqa: E402
from fab.profiles import load_profile  # noqa: E402
from fab.toolpath import Print, Provenance, Travel  # noqa: E402

TARGET_BEAM_S = 0.2
TARGET_PLATE_S = 2.0


def beam(seed: int, name: str = "b1mm") -> Design:
    rng = random.Random(seed)
    levels = tuple(rng.randint(-3, 3) for _ in range(50))
    return Design(
        beam=Beam(length_mm=50.0, voxel_length_mm=1.0, layers=3), levels=levels, field=Field(40.0), name=name
    )


def timed(fn, repeats: int) -> tuple[float, object, float]:
    """(median wall s, last result, median CPU s of this process)."""
    times, cpu, out = [], [], None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return statistics.median(times), out, statistics.median(cpu)


def baseline(n_ops: int, repeats: int) -> float:
    """Median time to allocate n_ops plain ops (half Travel, half Print) in a loop."""

    def work():
        pv = Provenance(0, 0, (0,), 0)
        ops = []
        for i in range(n_ops // 2):
            x = float(i)
            ops.append(Travel((x, 0.0, 1.0), 20.0, "travel", pv))
            ops.append(Print((x, 0.0, 0.3), (x + 1.0, 0.0, 0.3), 5.0, 0, "magnetic", 1, pv))
        return ops

    return timed(work, repeats)[0]  # wall, like compile_s


def run(repeats: int) -> dict:
    sim = load_profile("simulated")
    one = beam(1)
    plate = [beam(100 + i, f"b{i}") for i in range(20)]
    rows = []
    for label, designs, prof, target in (
        ("50x1mm x3 beam", [one], sim, TARGET_BEAM_S),
        ("plate of 20", plate, sim, TARGET_PLATE_S),
    ):
        compile_job(designs, prof)  # warm caches and imports
        t, tp, cpu = timed(lambda d=designs, p=prof: compile_job(d, p, policy="auto"), repeats)
        t_naive, tpn, _ = timed(lambda d=designs, p=prof: compile_job(d, p, naive=True), repeats)
        t_dec, levels, _ = timed(lambda tp=tp, p=prof: decode(tp, p), repeats)
        assert levels == [d.levels for d in designs], "decode(compile(levels)) != levels"
        base = baseline(len(tp.ops), repeats)
        s, sn = summary(tp, prof), summary(tpn, prof)
        rows.append(
            {
                "case": label,
                "beams": len(designs),
                "columns": len({b.origin_mm[0] for b in tp.beams}),
                "ops": len(tp.ops),
                "compile_s": t,
                "compile_cpu_s": cpu,
                "target_s": target,
                "meets_target": cpu <= target,
                "wall_meets_target": t <= target,
                "baseline_alloc_s": base,
                "ratio_to_baseline": t / base if base > 0 else None,
                "naive_compile_s": t_naive,
                "decode_s": t_dec,
                "lifts": s["lifts"],
                "naive_lifts": sn["lifts"],
                "tool_changes": s["tool_changes"],
                "naive_tool_changes": sn["tool_changes"],
                "filaments": s["filaments"],
                "naive_filaments": sn["filaments"],
            }
        )
    return {"repeats": repeats, "python": sys.version.split()[0], "results": rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="timed repeats per case (median reported)")
    ap.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error("--repeats must be >= 1")
    res = run(args.repeats)
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"compile benchmark (median of {args.repeats})")
    for col in (
        "case",
        "columns",
        "ops",
        "wall s",
        "CPU s",
        "target s",
        "ok (CPU)",
        "wall / alloc baseline",
        "naive s",
        "decode s",
        "lifts (naive)",
        "switches (naive)",
    ):
        table.add_column(col, justify="left" if col == "case" else "right")
    for r in res["results"]:
        table.add_row(
            r["case"],
            str(r["columns"]),
            str(r["ops"]),
            f"{r['compile_s']:.3f}",
            f"{r['compile_cpu_s']:.3f}",
            f"{r['target_s']:.1f}",
            "yes" if r["meets_target"] else "NO",
            f"{r['ratio_to_baseline']:.1f}",
            f"{r['naive_compile_s']:.3f}",
            f"{r['decode_s']:.3f}",
            f"{r['lifts']} ({r['naive_lifts']})",
            f"{r['tool_changes']} ({r['naive_tool_changes']})",
        )
    Console(width=160).print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
