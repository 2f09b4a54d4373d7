"""Rod-model throughput and accuracy, beside scipy solve_bvp, and the paper's quarter-circle design.

    python tools/bench_design.py            # table
    python tools/bench_design.py --json     # JSON for machines
    python tools/bench_design.py --no-search --inchworm-designs 2048   # the inchworm's cost

Cases: random 10-voxel, 3-layer designs (levels -3..3) at the paper's quarter-circle conditions
(50 x 4.8 mm beam, 3 layers x 0.3 mm, G = 300.5 kPa, nu = 0.495, M = 70.7 kA/m, 40 mT at 90 deg).
The batched rod model (design.rod.solve_levels) is timed at P = 100 and 500 (best of --repeats runs
after a warm-up), the scipy reference (design.rod_reference.solve_bvp_design, one design at a time,
with its own load continuation) on the first --bvp-designs of the same designs; the ratio of the
per-design times is measured in the same run, so it holds on a loaded machine, where the absolute
evaluations/s do not. The scipy baseline keeps its default ramp (4 + 2 sqrt(q) steps, ~26 here):
measured, coarser ramps (1, 2 or 4 steps) put solve_bvp on other branches (tips up to 1.2 L away)
and were not faster. Then the quarter-circle search through design.search.search (SearchSettings).
Then the inchworm half model (the paper's 25 mm, 5 x 3, 70 mT case) on random designs, on the roller
and on the ground under its weight, as evaluations/s and as time ratios to the cantilever solve of
the same designs in the same run (``inchworm`` in --json).

Speed against the frozen baseline (``speed`` in --json; ``--speed-only`` runs just this): the rod model
as it was before issue 13 (tools/rod_baseline/, a verbatim copy) and design.rod, on the same designs
in the same run, alternately, best of --repeats: the cantilever on the populations the EA solves
(recorded from a quarter-circle and a parabola search at 40 mT, 10 voxels x 3 layers, N = 101) and
on random designs, and the inchworm half model on the ground and on the roller (random designs, the
paper's 70 mT case); each with the ratio of times, whether the converged flags are identical and the
largest difference of the equilibria where both converged.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from design.designfile import Beam, Field, Material  # noqa: E402
from design.rod import RodProblem, solve, solve_levels  # noqa: E402
from design.rod_reference import solve_bvp_design  # noqa: E402
from tools import rod_baseline  # noqa: E402

TARGET_EVALS_S = 10_000
TARGET_RATIO = 20.0
TARGET_SEARCH_S = 10.0
TARGET_RMS = 0.01
TARGET_SPEED_CANT = 3.0  # issue 13: new / baseline on the cantilever
TARGET_SPEED_GROUND = 5.0  # ... and on the inchworm on the ground


def paper_problem(nodes: int) -> tuple[RodProblem, Beam, Material, Field]:
    beam = Beam(length_mm=50.0, voxel_length_mm=5.0, layers=3, width_mm=4.8, layer_height_mm=0.3)
    mat = Material(shear_modulus_kPa=300.5, poisson=0.495, magnetization_kA_m=70.7)
    fld = Field(magnitude_mT=40.0, angle_deg=90.0)
    pb = RodProblem(
        length_m=beam.length_mm * 1e-3,
        width_m=beam.width_mm * 1e-3,
        thickness_m=beam.thickness_mm * 1e-3,
        youngs_modulus_Pa=mat.youngs_modulus_Pa(),
        magnetization_A_m=mat.magnetization_A_m(beam.voxel_length_mm),
        field_T=fld.magnitude_mT * 1e-3,
        field_angle_rad=math.radians(fld.angle_deg),
        nodes=nodes,
    )
    return pb, beam, mat, fld


def time_rod(pb: RodProblem, levels: np.ndarray, repeats: int) -> dict:
    solve_levels(pb, levels, 3)  # warm-up
    times = []
    sol = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        sol = solve_levels(pb, levels, 3)
        times.append(time.perf_counter() - t0)
    best, med = min(times), statistics.median(times)
    p = levels.shape[0]
    return {
        "P": p,
        "best_s": best,
        "median_s": med,
        "evals_per_s": p / best,
        "evals_per_s_median": p / med,
        "converged": float(np.mean(sol.converged)),
        "iterations_mean": float(np.mean(sol.iterations)),
        "sol": sol,
    }


def time_bvp(pb: RodProblem, levels: np.ndarray, rod_sol, progress=None) -> dict:
    q, phi, L = pb.q_full, pb.field_angle_rad, pb.length_m
    s_nodes = np.linspace(0.0, 1.0, pb.nodes)
    times, tip_err, shape_err, conv = [], [], [], []
    for i, lv in enumerate(levels):
        t0 = time.perf_counter()
        ref = solve_bvp_design(q, phi, lv / 3.0)
        times.append(time.perf_counter() - t0)
        conv.append(ref.converged)
        th, x, y = ref.at(s_nodes)
        tip_err.append(math.hypot(rod_sol.x_m[i, -1] / L - x[-1], rod_sol.y_m[i, -1] / L - y[-1]))
        shape_err.append(float(np.max(np.hypot(rod_sol.x_m[i] / L - x, rod_sol.y_m[i] / L - y))))
        if progress:
            progress()
    return {
        "designs": len(times),
        "per_design_s": statistics.mean(times),
        "per_design_s_median": statistics.median(times),
        "converged": float(np.mean(conv)),
        "max_tip_error_L": max(tip_err),
        "max_shape_error_L": max(shape_err),
    }


def time_inchworm(nodes: int, designs: int, repeats: int, seed: int) -> dict:
    """The paper's inchworm case (25 mm, 5 voxels x 3 layers, 70 mT up) on random designs: the
    cantilever solve of the same designs (the baseline, same run), the half model on the paper's
    roller, and on the ground under its weight (design.designfile.DEFAULT_INK_DENSITY_KG_M3);
    each as best-of-``repeats`` evaluations/s and as a ratio of times to the cantilever's."""
    import dataclasses

    from design.designfile import Design

    beam = Beam(length_mm=25.0, voxel_length_mm=5.0, layers=3, width_mm=4.8, layer_height_mm=0.3)
    mat = Material(shear_modulus_kPa=300.5, poisson=0.495, magnetization_kA_m=70.7)
    d = Design(beam=beam, levels=(0,) * 5, field=Field(70.0, 90.0), material=mat, boundary="inchworm_half")
    ground = RodProblem.from_design(d, nodes=nodes, support="ground")
    roller = RodProblem.from_design(d, nodes=nodes, support="roller")
    cant = dataclasses.replace(roller, boundary="cantilever")
    levels = np.random.default_rng(seed).integers(-3, 4, size=(designs, 5))
    out: dict = {"designs": designs, "nodes": nodes, "q_full": ground.q_full, "q_gravity": ground.q_gravity}
    for name, pb in (("cantilever", cant), ("roller", roller), ("ground", ground)):
        r = time_rod(pb, levels, repeats)
        sol = r.pop("sol")
        if sol.contact_total_N is not None:
            r["touching_ground"] = float(np.mean(sol.contact_total_N > 0))
        out[name] = r
    for name in ("roller", "ground"):
        out[f"{name}_time_ratio"] = out[name]["best_s"] / out["cantilever"]["best_s"]
    return out


def ea_batches(target: str, beam: Beam, mat: Material, fld: Field, nodes: int, seed: int = 0) -> list:
    """The (problem, magnetization) batches one EA search solves, recorded by wrapping the solver
    design.search calls (the search itself is unchanged)."""
    import design.search as ds

    batches: list = []
    real = ds.solve

    def record(problem, m, **kw):
        batches.append((problem, np.array(m, dtype=float)))
        return real(problem, m, **kw)

    ds.solve = record
    try:
        ds.search(target, beam, mat, fld, settings=ds.SearchSettings(seed=seed, nodes=nodes, method="ea"))
    finally:
        ds.solve = real
    return batches


def _compare(batches: list, repeats: int) -> dict:
    """Baseline and new solver on the same batches, alternately, best of ``repeats`` (total over the
    batches); flags identical?, the largest |dtheta| where both converged."""
    tb, tn, cb, cn = [], [], [], []
    sols = None
    for _ in range(repeats + 1):  # the first round warms up
        t0, c0 = time.perf_counter(), time.process_time()
        sb = [rod_baseline.solve(pb, m) for pb, m in batches]
        t1, c1 = time.perf_counter(), time.process_time()
        sn = [solve(pb, m) for pb, m in batches]
        t2, c2 = time.perf_counter(), time.process_time()
        tb.append(t1 - t0)
        tn.append(t2 - t1)
        cb.append(c1 - c0)
        cn.append(c2 - c1)
        sols = (sb, sn)
    tb, tn, cb, cn = tb[1:], tn[1:], cb[1:], cn[1:]
    same, dth, conv, designs = True, 0.0, 0, 0
    for b, n in zip(*sols):
        same &= bool(np.array_equal(b.converged, n.converged))
        both = b.converged & n.converged
        if both.any():
            dth = max(dth, float(np.max(np.abs(b.theta_rad[both] - n.theta_rad[both]))))
        conv += int(n.converged.sum())
        designs += n.converged.size
    return {
        "designs": designs,
        "batches": len(batches),
        "baseline_s": min(tb),
        "new_s": min(tn),
        "ratio": min(tb) / min(tn),
        "ratio_median": statistics.median(tb) / statistics.median(tn),
        "ratio_cpu": min(cb) / min(cn),  # process CPU time (all threads): less sensitive to load
        "flags_identical": same,
        "max_dtheta_rad": dth,
        "converged": conv / max(designs, 1),
    }


def time_speed(nodes: int, repeats: int, seed: int, inchworm_designs: int) -> dict:
    """The speed section (module docstring): ratios baseline / new on the same designs, same run."""
    from design.designfile import Design

    pb, beam, mat, fld = paper_problem(nodes)
    rng = np.random.default_rng(seed)
    out: dict = {"baseline": "tools/rod_baseline (design/rod at c39cb91)"}
    rows: dict = {}
    for target in ("quarter_circle", "parabola"):
        b = ea_batches(target, beam, mat, fld, nodes, seed)
        rows[f"EA {target}"] = {"kind": "cantilever", **_compare(b, repeats)}
    for p in (80, 400):
        lv = rng.integers(-3, 4, size=(p, 10))
        rows[f"random P={p}"] = {"kind": "cantilever", **_compare([(pb, lv / 3.0)], repeats)}
    ib = Beam(length_mm=25.0, voxel_length_mm=5.0, layers=3, width_mm=4.8, layer_height_mm=0.3)
    d = Design(beam=ib, levels=(0,) * 5, field=Field(70.0, 90.0), material=mat, boundary="inchworm_half")
    for sup in ("ground", "roller"):
        ipb = RodProblem.from_design(d, nodes=nodes, support=sup)
        for p in sorted({min(400, inchworm_designs), inchworm_designs}):
            lv = rng.integers(-3, 4, size=(p, 5))
            rows[f"{sup} P={p}"] = {
                "kind": sup,
                **_compare([(ipb, lv / 3.0)], max(1, min(repeats, 3))),
            }
    out["cases"] = rows
    for kind in ("cantilever", "ground", "roller"):
        out[f"{kind}_min_ratio"] = min(r["ratio"] for r in rows.values() if r["kind"] == kind)
        out[f"{kind}_min_ratio_cpu"] = min(r["ratio_cpu"] for r in rows.values() if r["kind"] == kind)
    out["flags_identical"] = all(r["flags_identical"] for r in rows.values())
    out["max_dtheta_rad"] = max(r["max_dtheta_rad"] for r in rows.values())
    return out


def run_quarter_circle(beam: Beam, mat: Material, fld: Field, seeds: list[int], nodes: int) -> dict | None:
    try:
        from design.search import SearchSettings, search
    except ImportError:  # B's search not in this tree yet
        return None
    runs = []
    for seed in seeds:
        t0 = time.perf_counter()
        res = search("quarter_circle", beam, mat, fld, settings=SearchSettings(seed=seed, nodes=nodes))
        wall = time.perf_counter() - t0
        runs.append(
            {
                "seed": seed,
                "wall_s": wall,
                "fitness_rms_L": float(res.fitness),
                "converged": bool(res.converged),
                "evaluations": int(res.evaluations),
                "method": res.method,
                "levels": list(res.levels),
            }
        )
    return {
        "runs": runs,
        "wall_s_max": max(r["wall_s"] for r in runs),
        "fitness_rms_L_max": max(r["fitness_rms_L"] for r in runs),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog="example: python tools/bench_design.py --repeats 7 --bvp-designs 20 --json",
    )
    ap.add_argument("--json", action="store_true", help="print JSON instead of a table")
    ap.add_argument(
        "--repeats", type=int, default=5, help="timed runs per population size (best is reported)"
    )
    ap.add_argument("--bvp-designs", type=int, default=10, help="designs solved with scipy solve_bvp")
    ap.add_argument("--nodes", type=int, default=101, help="rod nodes N (>= 100 for the targets)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random designs")
    ap.add_argument("--search-seeds", type=int, default=3, help="quarter-circle searches (seeds 0..k-1)")
    ap.add_argument("--no-search", action="store_true", help="skip the quarter-circle search")
    ap.add_argument(
        "--inchworm-designs", type=int, default=1024, help="random inchworm designs timed (0: skip)"
    )
    ap.add_argument(
        "--speed-only", action="store_true", help="only the speed ratios against tools/rod_baseline"
    )
    ap.add_argument("--no-speed", action="store_true", help="skip the speed ratios (they run two searches)")
    args = ap.parse_args(argv)
    for name in ("repeats", "bvp_designs", "nodes", "search_seeds"):
        if getattr(args, name) < 1 or (name == "nodes" and args.nodes < 3):
            print(f"bench_design: error: --{name.replace('_', '-')} must be positive", file=sys.stderr)
            return 2
    if args.inchworm_designs < 0:
        print("bench_design: error: --inchworm-designs must be >= 0", file=sys.stderr)
        return 2

    if args.speed_only:
        return _print_speed(
            time_speed(args.nodes, args.repeats, args.seed, args.inchworm_designs or 400), args.json
        )

    pb, beam, mat, fld = paper_problem(args.nodes)
    rng = np.random.default_rng(args.seed)
    levels = rng.integers(-3, 4, size=(500, 10))

    from rich.progress import Progress

    with Progress(transient=True, disable=args.json) as prog:
        task = prog.add_task("rod model", total=2)
        rod = {}
        for p in (100, 500):
            rod[p] = time_rod(pb, levels[:p], args.repeats)
            prog.advance(task)
        btask = prog.add_task("scipy solve_bvp", total=args.bvp_designs)
        bvp = time_bvp(pb, levels[: args.bvp_designs], rod[500]["sol"], lambda: prog.advance(btask))
        inch = None
        if args.inchworm_designs > 0:
            prog.add_task("inchworm: cantilever, roller, ground", total=None)
            inch = time_inchworm(args.nodes, args.inchworm_designs, max(1, min(args.repeats, 3)), args.seed)
        speed = None
        if not args.no_speed:
            prog.add_task("speed against tools/rod_baseline", total=None)
            speed = time_speed(args.nodes, args.repeats, args.seed, args.inchworm_designs or 400)
        search = None
        if not args.no_search:
            prog.add_task("quarter-circle search", total=None)
            search = run_quarter_circle(beam, mat, fld, list(range(args.search_seeds)), args.nodes)

    per_design_rod = rod[500]["best_s"] / 500
    ratio = bvp["per_design_s"] / per_design_rod
    out = {
        "machine": {"cpus": os.cpu_count(), "load_average_1min": os.getloadavg()[0]},
        "conditions": {
            "nodes": pb.nodes,
            "voxels": 10,
            "layers": 3,
            "q_full": pb.q_full,
            "field_mT": 40.0,
            "field_angle_deg": 90.0,
        },
        "rod": {str(p): {k: v for k, v in r.items() if k != "sol"} for p, r in rod.items()},
        "scipy_bvp": bvp,
        "speedup_vs_scipy_per_design": ratio,
        "quarter_circle_search": search,
        "inchworm": inch,
        "speed": speed,
        "targets": {
            "evals_per_s_P500": {"target": TARGET_EVALS_S, "ok": rod[500]["evals_per_s"] >= TARGET_EVALS_S},
            "speedup_vs_scipy": {"target": TARGET_RATIO, "ok": ratio >= TARGET_RATIO},
            "search_wall_s": {
                "target": TARGET_SEARCH_S,
                "ok": None if search is None else search["wall_s_max"] <= TARGET_SEARCH_S,
            },
            "search_rms_L": {
                "target": TARGET_RMS,
                "ok": None if search is None else search["fitness_rms_L_max"] <= TARGET_RMS,
            },
            "speed_cantilever": {
                "target": TARGET_SPEED_CANT,
                "ok": None if speed is None else speed["cantilever_min_ratio"] >= TARGET_SPEED_CANT,
            },
            "speed_ground": {
                "target": TARGET_SPEED_GROUND,
                "ok": None if speed is None else speed["ground_min_ratio"] >= TARGET_SPEED_GROUND,
            },
        },
    }
    if args.json:
        print(json.dumps(out, indent=2))
        return 0

    from rich.console import Console
    from rich.table import Table

    con = Console(width=max(Console().width, 110))

    def mark(ok):
        return "-" if ok is None else ("[green]yes[/]" if ok else "[red]NO[/]")

    t = Table(title=f"rod model, N = {pb.nodes}, m = 10, q_full = {pb.q_full:.1f} (40 mT at 90 deg)")
    for col in ("case", "P", "best s", "evals/s (best)", "evals/s (median)", "iter/design", "converged"):
        t.add_column(col, justify="right")
    for p, r in rod.items():
        t.add_row(
            "batched rod",
            str(p),
            f"{r['best_s']:.4f}",
            f"{r['evals_per_s']:,.0f}",
            f"{r['evals_per_s_median']:,.0f}",
            f"{r['iterations_mean']:.1f}",
            f"{r['converged']:.0%}",
        )
    t.add_row(
        "scipy solve_bvp",
        f"1 x {bvp['designs']}",
        f"{bvp['per_design_s']:.4f}",
        f"{1 / bvp['per_design_s']:,.1f}",
        f"{1 / bvp['per_design_s_median']:,.1f}",
        "-",
        f"{bvp['converged']:.0%}",
    )
    con.print(t)
    con.print(
        f"machine: {os.cpu_count()} cpus, load average {os.getloadavg()[0]:.2f} (absolute rates vary with load)"
    )
    con.print(
        f"per design: rod {per_design_rod * 1e6:.0f} us vs scipy {bvp['per_design_s'] * 1e3:.0f} ms "
        f"-> {ratio:,.0f}x; rod vs scipy on the same designs: max tip error {bvp['max_tip_error_L']:.1e} L, "
        f"max centreline error {bvp['max_shape_error_L']:.1e} L"
    )
    if inch:
        it = Table(
            title=f"inchworm half model (25 mm, 5 x 3, 70 mT, N = {inch['nodes']}, {inch['designs']} random "
            f"designs; q = {inch['q_full']:.1f}, weight q_g = {inch['q_gravity']:.2f})"
        )
        for col in ("model", "evals/s (best)", "time / cantilever", "iter/design", "converged", "touching"):
            it.add_column(col, justify="right")
        for name in ("cantilever", "roller", "ground"):
            r = inch[name]
            it.add_row(
                name,
                f"{r['evals_per_s']:,.0f}",
                "1" if name == "cantilever" else f"{inch[name + '_time_ratio']:.1f}x",
                f"{r['iterations_mean']:.1f}",
                f"{r['converged']:.2%}",
                f"{r['touching_ground']:.0%}" if "touching_ground" in r else "-",
            )
        con.print(it)
    if search:
        s = Table(title="quarter circle (m = 10, n = 3, 40 mT) via design.search.search")
        for col in ("seed", "method", "wall s", "RMS error / L", "evaluations", "levels"):
            s.add_column(col, justify="right")
        for r in search["runs"]:
            s.add_row(
                str(r["seed"]),
                r["method"],
                f"{r['wall_s']:.2f}",
                f"{r['fitness_rms_L']:.4f}",
                f"{r['evaluations']:,}",
                " ".join(map(str, r["levels"])),
            )
        con.print(s)
    if speed is not None:
        _print_speed(speed, False, con)
    g = Table(title="targets")
    for col in ("target", "measured", "goal", "met"):
        g.add_column(col, justify="right")
    tg = out["targets"]
    g.add_row(
        "evals/s at P = 500",
        f"{rod[500]['evals_per_s']:,.0f}",
        f">= {TARGET_EVALS_S:,}",
        mark(tg["evals_per_s_P500"]["ok"]),
    )
    g.add_row(
        "speed-up vs scipy per design",
        f"{ratio:,.0f}x",
        f">= {TARGET_RATIO:.0f}x",
        mark(tg["speedup_vs_scipy"]["ok"]),
    )
    if search:
        g.add_row(
            "quarter-circle wall (max)",
            f"{search['wall_s_max']:.2f} s",
            f"<= {TARGET_SEARCH_S:.0f} s",
            mark(tg["search_wall_s"]["ok"]),
        )
        g.add_row(
            "quarter-circle RMS / L (max)",
            f"{search['fitness_rms_L_max']:.4f}",
            f"<= {TARGET_RMS}",
            mark(tg["search_rms_L"]["ok"]),
        )
    if speed is not None:
        g.add_row(
            "speed-up, cantilever (min)", f"{speed['cantilever_min_ratio']:.2f}x", f">= {TARGET_SPEED_CANT:.0f}x",
            mark(tg["speed_cantilever"]["ok"]),
        )  # fmt: skip
        g.add_row(
            "speed-up, inchworm ground (min)", f"{speed['ground_min_ratio']:.2f}x", f">= {TARGET_SPEED_GROUND:.0f}x",
            mark(tg["speed_ground"]["ok"]),
        )  # fmt: skip
    con.print(g)
    return 0


def _print_speed(speed: dict, as_json: bool, con=None) -> int:
    """The speed section as JSON, or as a table (``con``: a rich Console)."""
    if as_json:
        print(
            json.dumps(
                {
                    "machine": {"cpus": os.cpu_count(), "load_average_1min": os.getloadavg()[0]},
                    "speed": speed,
                },
                indent=2,
            )
        )
        return 0
    from rich.console import Console
    from rich.table import Table

    con = con or Console(width=max(Console().width, 110))
    t = Table(title=f"speed: design.rod against {speed['baseline']}, same designs, same run")
    for col in (
        "case",
        "designs",
        "baseline s",
        "new s",
        "ratio (wall)",
        "ratio (CPU)",
        "flags identical",
        "max |dtheta| rad",
        "converged",
    ):
        t.add_column(col, justify="right")
    for name, r in speed["cases"].items():
        t.add_row(
            name, f"{r['designs']:,}", f"{r['baseline_s']:.3f}", f"{r['new_s']:.3f}", f"{r['ratio']:.2f}x", f"{r['ratio_cpu']:.2f}x",
            "yes" if r["flags_identical"] else "[red]NO[/]", f"{r['max_dtheta_rad']:.1e}", f"{r['converged']:.2%}",
        )  # fmt: skip
    con.print(t)
    con.print(
        f"machine: {os.cpu_count()} cpus, load average {os.getloadavg()[0]:.2f} (ratios measured alternately)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
