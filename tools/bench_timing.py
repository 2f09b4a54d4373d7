"""Benchmark: print-time estimation of 10^6 moves and checking the 1 mm-voxel 50 x 4.8 mm beam.

Each figure stands beside a naive per-move Python baseline measured in the same run, so the ratio
means something on a busy machine:
- timing: fab.timing.estimate_moves (numpy lookahead as cumulative minima) against a plain-Python
  Klipper-style planner (per-move limits, junction deviation, backward and forward pass, trapezoids),
  run on the first ``--baseline-moves`` moves and scaled linearly to the full count (it is O(k)); the
  two totals on those moves must agree (printed);
- checks: fab.checks.run_checks on the compiled beam against a naive per-move loop that measures the
  nozzle path to every earlier deposit (no STRtree, no prefilter), run on a sample of moves and scaled.

Targets: estimate 10^6 moves <= 5 s; check the beam <= 1 s.

Example: python tools/bench_timing.py --json
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from design.designfile import Beam, Design, Field  # noqa: E402
from fab.checks import run_checks  # noqa: E402
from fab.compiler import compile_job  # noqa: E402
from fab.profiles import load_profile  # noqa: E402
from fab.timing import estimate, estimate_moves  # noqa: E402
from fab.toolpath import Print, Travel  # noqa: E402

TARGET_TIMING_S = 5.0
TARGET_CHECK_S = 1.0


def random_path(k: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A random walk of k moves mixing short prints, longer travels and Z lifts."""
    rng = np.random.default_rng(seed)
    steps = rng.normal(size=(k, 3)) * np.array([5.0, 5.0, 0.3])
    pts = np.vstack([[100.0, 100.0, 5.0], 100.0 + np.cumsum(steps, axis=0)])
    feeds = rng.choice([5.0, 20.0, 60.0], size=k)
    return pts[:-1], pts[1:], feeds


def naive_estimate(starts, ends, feeds, motion) -> float:
    """Per-move plain-Python planner (the baseline): same physics, one Python iteration per move."""
    axes = (motion.x, motion.y, motion.z)
    k = len(feeds)
    length, unit, vmax2, accel = [], [], [], []
    for i in range(k):
        d = [ends[i][j] - starts[i][j] for j in range(3)]
        dist = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        u = [c / dist for c in d]
        v, a = feeds[i], motion.max_accel_mm_s2
        for j, ax in enumerate(axes):
            if u[j] != 0.0:
                v = min(v, ax.max_speed_mm_s / abs(u[j]))
                a = min(a, ax.max_accel_mm_s2 / abs(u[j]))
        length.append(dist)
        unit.append(u)
        vmax2.append(v * v)
        accel.append(a)
    jd = motion.junction_deviation_mm
    cap = [0.0] * (k + 1)
    for i in range(1, k):
        u0, u1 = unit[i - 1], unit[i]
        cos_t = -(u0[0] * u1[0] + u0[1] * u1[1] + u0[2] * u1[2])
        sd2 = math.sqrt(max(0.5 * (1.0 - cos_t), 0.0))  # Klipper since 847331260: no 0.999999 clamps
        cd2 = math.sqrt(max(0.5 * (1.0 + cos_t), 0.0))
        cap[i] = min(vmax2[i], vmax2[i - 1])
        if 1.0 - sd2 > 0.0 and cd2 > 0.0:
            r, td2 = sd2 / (1.0 - sd2), sd2 / cd2
            cap[i] = min(
                cap[i],
                r * jd * accel[i],
                r * jd * accel[i - 1],
                0.5 * length[i] * td2 * accel[i],
                0.5 * length[i - 1] * td2 * accel[i - 1],
            )
    start = [0.0] * (k + 1)
    nxt = 0.0
    for i in range(k - 1, -1, -1):  # backward pass
        start[i] = min(cap[i], nxt + 2.0 * accel[i] * length[i])
        nxt = start[i]
    total = 0.0
    v0 = 0.0
    for i in range(k):  # forward pass and trapezoids
        v1 = min(start[i + 1], v0 + 2.0 * accel[i] * length[i])
        a, d = accel[i], length[i]
        peak = min(vmax2[i], 0.5 * (v0 + v1) + a * d)
        peak = max(peak, v0, v1)
        vp, s0, s1 = math.sqrt(peak), math.sqrt(v0), math.sqrt(v1)
        cruise = max(d - (peak - v0) / (2 * a) - (peak - v1) / (2 * a), 0.0)
        total += (vp - s0) / a + (vp - s1) / a + cruise / vp
        v0 = v1
    return total


def naive_check_per_move(tp, profile, sample: int) -> tuple[float, int]:
    """Seconds per move of a brute-force nozzle-vs-every-earlier-deposit check, on ``sample`` moves."""
    import shapely

    op_i, p0, p1 = tp.motion_arrays()[0], tp.motion_arrays()[1], tp.motion_arrays()[2]
    is_print = np.array([isinstance(tp.ops[i], Print) for i in op_i])
    w = profile.process.filament_width_mm / 2
    dep = [
        (
            int(op_i[j]),
            shapely.buffer(shapely.LineString([p0[j, :2], p1[j, :2]]), w, cap_style="flat"),
            p1[j, 2],
        )
        for j in np.flatnonzero(is_print)
    ]
    moves = [j for j in range(len(op_i)) if isinstance(tp.ops[op_i[j]], Travel)]
    pick = moves[:: max(1, len(moves) // sample)][:sample]
    t0 = time.perf_counter()
    for j in pick:
        seg = (
            shapely.LineString([p0[j, :2], p1[j, :2]])
            if np.any(p0[j, :2] != p1[j, :2])
            else shapely.Point(p0[j, :2])
        )
        for op, foot, top in dep:
            if op >= op_i[j]:
                break
            if top > min(p0[j, 2], p1[j, 2]) - profile.process.clearance_mm:
                shapely.distance(seg, foot)
    return (time.perf_counter() - t0) / max(len(pick), 1), len(op_i)


def best_of(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--moves", type=int, default=1_000_000, help="moves to estimate (default 10^6)")
    ap.add_argument("--baseline-moves", type=int, default=100_000, help="moves for the Python baseline")
    ap.add_argument("--check-sample", type=int, default=150, help="moves timed in the naive check baseline")
    ap.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = ap.parse_args(argv)
    if args.moves < 2 or args.baseline_moves < 2:
        ap.error("--moves and --baseline-moves must be at least 2")
    prof = load_profile("simulated")
    m = prof.motion
    s, e, f = random_path(args.moves)
    t_vec = best_of(lambda: estimate_moves(s, e, f, m), 2)
    nb = min(args.baseline_moves, args.moves)
    sl, el, fl = s[:nb].tolist(), e[:nb].tolist(), f[:nb].tolist()
    t0 = time.perf_counter()
    naive_total = naive_estimate(sl, el, fl, m)
    t_naive = (time.perf_counter() - t0) * args.moves / nb
    vec_total = estimate_moves(s[:nb], e[:nb], f[:nb], m).total_s
    agree = abs(naive_total - vec_total) / naive_total

    rows = [
        {
            "case": f"estimate {args.moves:,} moves",
            "seconds": t_vec,
            "baseline_s": t_naive,
            "speedup": t_naive / t_vec,
            "target_s": TARGET_TIMING_S,
            "ok": t_vec <= TARGET_TIMING_S,
            "note": f"Python baseline run on {nb:,} moves and scaled; totals agree to {agree:.1e}",
        }
    ]
    # the same moves as a toolpath IR (alternating travels and prints): the estimate() path of the CLI
    from fab.toolpath import Provenance

    pv = [Provenance(0, k, (0,), 0) for k in range(3)]
    el = e.tolist()
    ops = tuple(
        Print(
            tuple(el[i - 1]) if i else (100.0, 100.0, 5.0),
            tuple(el[i]),
            float(f[i]),
            0,
            "magnetic",
            1,
            pv[i % 3],
        )
        if i % 2
        else Travel(tuple(el[i]), float(f[i]), "travel", pv[i % 3])
        for i in range(len(el))
    )
    from fab.toolpath import Toolpath

    big = Toolpath(ops=ops, profile=prof.name, beams=(), start=(100.0, 100.0, 5.0))
    t_big = best_of(lambda: estimate(big, prof), 1)
    rows.append(
        {
            "case": f"estimate(toolpath) of {len(ops):,} ops",
            "seconds": t_big,
            "baseline_s": t_naive,
            "speedup": t_naive / t_big,
            "target_s": TARGET_TIMING_S,
            "ok": t_big <= TARGET_TIMING_S,
            "note": "op extraction from the IR + planner; baseline as above (planner only)",
        }
    )
    # the 1 mm-voxel 50 x 4.8 mm three-layer beam: random levels (many short runs), merged and naive layouts
    levels = tuple(int(v) for v in np.random.default_rng(0).integers(-3, 4, 50))
    d = Design(beam=Beam(length_mm=50, voxel_length_mm=1, layers=3), levels=levels, field=Field(40))
    for naive in (False, True):
        tp = compile_job([d], prof, naive=naive)
        found = run_checks(tp, prof, [d])
        t_check = statistics.median(best_of(lambda tp=tp: run_checks(tp, prof, [d]), 1) for _ in range(3))
        per_move, n_moves = naive_check_per_move(tp, prof, args.check_sample)
        t_base = per_move * n_moves
        errors = sum(1 for x in found if x.severity == "error")
        layout = "voxel by voxel" if naive else "merged runs"
        rows.append(
            {
                "case": f"check 1 mm beam, {layout} ({len(tp.ops):,} ops)",
                "seconds": t_check,
                "baseline_s": t_base,
                "speedup": t_base / t_check,
                "target_s": TARGET_CHECK_S,
                "ok": t_check <= TARGET_CHECK_S and errors == 0,
                "note": f"all checks, {errors} errors; baseline = brute-force collision pass only "
                f"(each travel against every earlier deposit), {args.check_sample} travels timed, scaled",
            }
        )
        t_est_tp = best_of(lambda tp=tp: estimate(tp, prof), 3)
        rows.append(
            {
                "case": f"estimate(toolpath), {layout}",
                "seconds": t_est_tp,
                "baseline_s": None,
                "speedup": None,
                "target_s": None,
                "ok": True,
                "note": "the CLI path: op extraction + planner",
            }
        )
    if args.json:
        print(json.dumps({"rows": rows, "baseline_agreement": agree}, indent=2))
    else:
        from rich.console import Console
        from rich.table import Table

        t = Table(title="voxfab timing/check benchmark")
        for c in ("case", "seconds", "naive baseline (s)", "speedup", "target (s)", "ok"):
            t.add_column(c)
        for r in rows:
            t.add_row(
                r["case"],
                f"{r['seconds']:.3f}",
                "" if r["baseline_s"] is None else f"{r['baseline_s']:.2f}",
                "" if r["speedup"] is None else f"{r['speedup']:.0f}x",
                "" if r["target_s"] is None else f"{r['target_s']:g}",
                "yes" if r["ok"] else "NO",
            )
        con = Console()
        con.print(t)
        for r in rows:
            con.print(f"- {r['case']}: {r['note']}")
    return 0 if all(r["ok"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
