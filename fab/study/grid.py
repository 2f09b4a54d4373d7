"""A grid of design jobs (targets x voxel lengths x layers x fields x materials x gravity x seeds) on
dask.distributed; the spec and the jobs are fab.study.spec's.

By default a LocalCluster on this machine (worker processes, ``n_workers`` 2, one thread each: the
rod model is numpy-bound and the GIL would serialise threads), or an existing cluster by its
scheduler address. Each job's result is stored under a key made from its inputs (fab.study.store)
by the client as it arrives, so a rerun skips what is done and a killed study resumes; workers
need no shared folder. Each job is `voxfab design` with its seed, so a Dask run gives the same
results as ``serial=True``.

A timed-out job (fab.study.jobproc: each job then runs in a child process) is stored like any
result, so the study goes on and a rerun skips it; a rerun with a longer limit, or none, runs it
again. The limit is not part of a job's key: it decides whether a result exists, not what it is.
"""

from __future__ import annotations

import random
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fab.errors import EXIT_PRINTER, VoxfabError
from fab.study.spec import JOB_VERSION, MAX_JOBS, GridSpec, check_timeout, load_spec, request_of
from fab.study.store import ResultStore, job_key

SCHEDULER_TIMEOUT_S = 5.0
# a worker killed mid-run: dask reruns its job, but as_completed was seen to report another job twice
# and never report the lost one (distributed 2026.11); the missing jobs are then submitted again
DASK_ROUNDS = 3

GridProgress = Callable[[int, int], None]  # (jobs done, jobs to do)


class SchedulerUnreachable(VoxfabError):
    """The --scheduler address did not answer. Exit code 3 (I/O with an outside machine)."""

    exit_code = EXIT_PRINTER


_LOCAL = threading.local()
_RANDOM_FUNCS = (
    "random", "randint", "randrange", "choice", "choices", "sample", "shuffle", "uniform", "gauss",
    "normalvariate", "getrandbits", "seed", "getstate", "setstate",
)  # fmt: skip


def _thread_private_random() -> None:
    """Make the ``random`` module's functions use a per-thread generator where one is set.

    The EA (DEAP) draws from the ``random`` module's one global generator, seeded per search. In a
    Dask worker the task runs in a thread beside the worker's event loop, which draws from the same
    generator (jittered periodic callbacks, random peer choice): a job then consumed a perturbed
    stream and evaluated 71 designs where the serial run evaluated 73. With this dispatch the job's
    thread has its own generator and every other thread keeps the global one. Installed once.
    """
    if getattr(random, "_voxfab_private", False):
        return
    shared = random._inst  # type: ignore[attr-defined]

    def dispatch(name: str) -> Callable[..., Any]:
        def call(*args: Any, **kw: Any) -> Any:
            return getattr(getattr(_LOCAL, "rng", None) or shared, name)(*args, **kw)

        return call

    for name in _RANDOM_FUNCS:
        setattr(random, name, dispatch(name))
    random._voxfab_private = True  # type: ignore[attr-defined]


def run_job(job: dict[str, Any]) -> dict[str, Any]:
    """One design job (on a worker): the search's result as plain data; a design that does not
    converge is a result too (converged False), so it is stored and not retried. The search draws
    from a generator private to this thread (see _thread_private_random)."""
    from design.request import NotConvergedError, design

    rq = request_of(job)
    _thread_private_random()
    _LOCAL.rng = random.Random()
    t0 = time.perf_counter()
    try:
        r = design(rq) if "states" not in job else _design_states(rq, job["states"])
    except NotConvergedError as exc:
        return {"converged": False, "error": str(exc), "wall_s": time.perf_counter() - t0}
    finally:
        _LOCAL.rng = None
    return {
        "converged": True, "levels": list(r.design.levels), "fitness": r.design.fitness,
        "method": r.search.method, "evaluations": r.search.evaluations, "voxels": rq.beam.voxels,
        "layers": rq.beam.layers, "field_mT": rq.field.magnitude_mT, "wall_s": time.perf_counter() - t0,
        **_robust_result(rq, r), **_states_result(r),
    }  # fmt: skip


def _design_states(rq: Any, entry: dict[str, Any]) -> Any:
    """A multi-state job: design.multistate.design_states, as `voxfab design --states FILE`."""
    from design.multistate import design_states
    from fab.study.spec import states_of

    return design_states(rq, states_of(entry), name=entry["name"])


def _states_result(r: Any) -> dict[str, Any]:
    """A multi-state job's per-state verdicts (met, not met, or null: scored); nothing otherwise."""
    outcomes = getattr(r, "outcomes", ())
    return {"states_satisfied": [o.satisfied for o in outcomes]} if outcomes else {}


def _robust_result(rq: Any, r: Any) -> dict[str, Any]:
    """A robust job's objective over its samples (its ``fitness`` is the nominal one, as in the
    design file); nothing for a plain job, so its result is what it always was."""
    if rq.robust is None or r.sensitivity is None:
        return {}
    rec = r.sensitivity.record
    return {"robust_objective": rq.robust.objective, "robust_fitness": getattr(rec, rq.robust.objective)}


@dataclass(frozen=True)
class GridRun:
    """What a run did: every job with its stored result, and how many were computed now."""

    rows: tuple[tuple[dict[str, Any], dict[str, Any]], ...]  # (job, result) in spec order
    computed: int
    skipped: int
    wall_s: float
    where: str  # "serial", "local cluster (2 workers)" or the scheduler address

    @property
    def timed_out(self) -> list[dict[str, Any]]:
        """The jobs whose stored result is a timeout, in spec order."""
        return [j for j, r in self.rows if r.get("timed_out")]


def _dask_client(scheduler: str | None, n_workers: int, timeout_s: float):
    import logging

    import dask
    from dask.distributed import Client, LocalCluster

    if scheduler is None:
        # forkserver: workers start in ~3 s instead of ~7 s (spawn) on this 2-core machine; the
        # dashboard on a free port (":0"), so a second study never collides with the first; the
        # worker's sampling profiler off: it cost 40 % here (8 jobs on 1 worker: 29.5 s -> 21.1 s)
        # and one BLAS thread per worker whatever dask's defaults (a worker is one job at a time)
        cfg = {
            "distributed.worker.multiprocessing-method": "forkserver",
            "distributed.worker.profile.enabled": False,
            **{f"distributed.nanny.pre-spawn-environ.{v}_NUM_THREADS": 1 for v in ("OMP", "OPENBLAS", "MKL")},
        }
        with dask.config.set(cfg):
            cluster = LocalCluster(
                n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                silence_logs=logging.ERROR,
            )  # fmt: skip
        return Client(cluster), cluster, f"local cluster ({n_workers} workers)"
    try:
        client = Client(scheduler, timeout=f"{timeout_s}s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise SchedulerUnreachable(f"--scheduler {scheduler}: no scheduler answers ({exc})") from None
    return client, None, f"scheduler {scheduler}"


def run_grid(
    spec: GridSpec,
    store: ResultStore,
    *,
    scheduler: str | None = None,
    serial: bool = False,
    n_workers: int = 2,
    progress: GridProgress | None = None,
    timeout_s: float | None = None,
    client: Any = None,
) -> GridRun:
    """Run every job not in ``store`` (serially, on a LocalCluster, on ``scheduler``, or on a
    ``client`` the caller made), storing each result as it arrives; a job already stored is skipped
    (not even a cluster is started for none), except a timeout under a shorter limit than
    ``spec.job_timeout_s``. Raises SchedulerUnreachable (exit 3) when ``scheduler`` does not answer
    within ``timeout_s`` (default SCHEDULER_TIMEOUT_S)."""
    t0 = time.perf_counter()
    jobs = spec.jobs()
    keys = [job_key(j) for j in jobs]
    todo = [(k, j) for k, j in zip(keys, jobs) if not _done(store.load(k), spec.job_timeout_s)]
    todo = list(dict(todo).items())  # a job listed twice is computed once
    tick = progress or (lambda _d, _t: None)
    tick(0, len(todo))
    where = "serial"
    limit = spec.job_timeout_s
    if todo and serial:
        for i, (k, j) in enumerate(todo, 1):
            store.put(k, j, run_job_within(j, limit))
            tick(i, len(todo))
    elif todo:
        wait_s = SCHEDULER_TIMEOUT_S if timeout_s is None else timeout_s
        where = _run_dask(todo, store, scheduler, n_workers, tick, wait_s, limit, client)
    rows = tuple((j, store.get(k)["result"]) for k, j in zip(keys, jobs))
    return GridRun(rows, len(todo), len(jobs) - len(todo), time.perf_counter() - t0, where)


def _done(stored: dict[str, Any] | None, limit_s: float | None) -> bool:
    """A stored result counts as done unless it timed out and this run allows the job longer."""
    if stored is None:
        return False
    r = stored["result"]
    return not r.get("timed_out") or (limit_s is not None and limit_s <= r.get("timeout_s", 0.0))


def run_job_within(job: dict[str, Any], limit_s: float | None) -> dict[str, Any]:
    """run_job, or with a limit the same job in a child process that stops it (fab.study.jobproc)."""
    if limit_s is None:
        return run_job(job)
    from fab.study.jobproc import run_limited

    return run_limited(job, limit_s)


def _run_dask(
    todo: list,
    store: ResultStore,
    scheduler: str | None,
    n_workers: int,
    tick: GridProgress,
    timeout_s: float,
    limit_s: float | None = None,
    given: Any = None,
) -> str:
    from dask.distributed import as_completed

    if given is not None:
        client, cluster, where = given, None, f"client {given.scheduler.address}"
    else:
        client, cluster, where = _dask_client(scheduler, n_workers, timeout_s)
    pending = dict(todo)
    try:
        for attempt in range(DASK_ROUNDS):
            futures = [
                client.submit(run_job_within, j, limit_s, key=f"voxfab-job-{k}-{attempt}", pure=False)
                for k, j in pending.items()
            ]
            for fut, result in as_completed(futures, with_results=True):
                k = fut.key.split("-")[2]
                if k not in pending or not isinstance(result, dict):
                    continue  # a duplicate report, or a job lost with its worker: submitted again below
                store.put(k, pending.pop(k), result)
                tick(len(todo) - len(pending), len(todo))
                if not pending:
                    break
            if not pending:
                break
    finally:
        if given is None:
            client.close()
        if cluster is not None:
            cluster.close()
    if pending:
        raise VoxfabError(f"{len(pending)} jobs lost {DASK_ROUNDS} times (workers dying?); rerun to resume")
    return where


SUMMARY_COLUMNS = [
    "target",
    "voxel (mm)",
    "layers",
    "field (mT)",
    "seed",
    "fitness (% RMS/L)",
    "method",
    "evals",
]
ROBUST_COLUMN = "robust {objective} (% RMS/L)"


def _material_name(job: dict[str, Any]) -> str:
    m = job.get("material")
    return "default" if m is None else m["name"]


def varying(run: GridRun) -> dict[str, bool]:
    """Which of the new axes the summary shows: material, gravity, states where they vary over the jobs,
    the robust objective where the jobs are robust (else the summary is what it always was)."""
    jobs = [j for j, _r in run.rows]
    return {
        "material": len({_material_name(j) + str(j.get("material", {}).get("sha256")) for j in jobs}) > 1,
        "gravity": len({j.get("gravity", "off") for j in jobs}) > 1,
        "robust": any("robust" in j for j in jobs),
        "states": len({_states_name(j) for j in jobs}) > 1,
    }


def _states_name(job: dict[str, Any]) -> str:
    st = job.get("states")
    return "-" if st is None else st["name"] or f"{len(st['states'])} states"


def axes(run: GridRun) -> dict[str, list]:
    """The new axes that vary over the jobs and their values in spec order (material names, gravity
    words, states names), and the robust setting of robust jobs: ``--json``'s ``axes`` ({} for a spec
    without them, whose JSON then is what it was)."""
    v, jobs = varying(run), [j for j, _r in run.rows]
    out: dict[str, list] = {}
    for axis, of in (("material", _material_name), ("gravity", lambda j: j.get("gravity", "off")),
                     ("states", _states_name)):  # fmt: skip
        if v[axis]:
            out[axis] = list(dict.fromkeys(of(j) for j in jobs))
    if v["robust"]:
        out["robust"] = [next(j["robust"] for j in jobs if "robust" in j)]
    return out


def summary_columns(run: GridRun) -> list[str]:
    """SUMMARY_COLUMNS with a material, a gravity and a states column after the field where they vary,
    and the robust objective after the fitness for robust jobs (a multi-state job's fitness is its
    weighted score, as in its design file)."""
    v, cols = varying(run), list(SUMMARY_COLUMNS)
    extra = [c for c, on in (("material", v["material"]), ("gravity", v["gravity"]), ("states", v["states"])) if on]
    cols[4:4] = extra
    if v["robust"]:
        obj = next(j["robust"]["objective"] for j, _r in run.rows if "robust" in j)
        cols.insert(cols.index("fitness (% RMS/L)") + 1, ROBUST_COLUMN.format(objective=obj))
    return cols


def summary_rows(run: GridRun) -> list[list]:
    v = varying(run)
    out = []
    for job, r in run.rows:
        fit = f"{100 * r['fitness']:.3f}" if r.get("converged") else "not converged"
        fit = f"timed out ({r['timeout_s']:g} s)" if r.get("timed_out") else fit
        extra = [
            x for x, on in ((_material_name(job), v["material"]), (job.get("gravity", "off"), v["gravity"]),
                            (_states_name(job), v["states"])) if on
        ]  # fmt: skip
        robust = [f"{100 * r['robust_fitness']:.3f}" if r.get("robust_fitness") is not None else ""] if v["robust"] else []
        out.append([
            Path(job["target"]).name, f"{job['voxel_length_mm']:g}", r.get("layers", job["layers"]),
            r.get("field_mT", job["field_mT"]), *extra, job["seed"], fit, *robust, r.get("method", ""),
            r.get("evaluations", ""),
        ])  # fmt: skip
    return out


def summary_png(run: GridRun) -> bytes:
    """Fitness against voxel length: one line per (target, layers, field[, material][, gravity][,
    states]), each seed a point."""
    import matplotlib.pyplot as plt

    from fab.report import _png

    v = varying(run)
    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    groups: dict[tuple, list[tuple[float, float]]] = {}
    for job, r in run.rows:
        if r.get("converged"):
            g = (Path(job["target"]).name, r.get("layers"), r.get("field_mT"),
                 _material_name(job) if v["material"] else "", job.get("gravity", "off") if v["gravity"] else "",
                 _states_name(job) if v["states"] else "")  # fmt: skip
            groups.setdefault(g, []).append((job["voxel_length_mm"], 100 * r["fitness"]))
    for (t, n, b, m, g, st), pts in sorted(groups.items(), key=str):
        xs = sorted({x for x, _ in pts})
        best = [min(y for x, y in pts if x == vl) for vl in xs]
        label = f"{t}, {n} layers, {b:g} mT" + (f", {m}" if m else "") + (f", gravity {g}" if g else "")
        label += f", states {st}" if st else ""
        line = ax.plot(xs, best, "o-", label=f"{label} (best seed)")[0]
        ax.scatter([x for x, _ in pts], [y for _, y in pts], s=12, color=line.get_color(), alpha=0.5)
    ax.set(xlabel="voxel length (mm)", ylabel="fitness (% RMS/L)", title="Design study: fitness per job")
    ax.grid(alpha=0.3)
    if groups:
        ax.legend(fontsize=8)
    return _png(fig)


def write_summary(run: GridRun, store: ResultStore) -> list[Path]:
    """summary.csv and summary.png in the store folder (atomically)."""
    import csv
    import io

    from design.fileio import write_atomic

    png = summary_png(run)
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow([*summary_columns(run), "levels", "key"])
    for (job, r), row in zip(run.rows, summary_rows(run)):
        w.writerow([*row, " ".join(map(str, r.get("levels", []))), job_key(job)])
    write_atomic(store.root / "summary.csv", buf.getvalue())
    write_atomic(store.root / "summary.png", png)
    return [store.root / "summary.csv", store.root / "summary.png"]


__all__ = [
    "JOB_VERSION", "MAX_JOBS", "GridRun", "GridSpec", "SchedulerUnreachable", "check_timeout", "load_spec",
    "axes", "run_grid", "run_job", "summary_columns", "summary_rows", "write_summary",
]  # fmt: skip
