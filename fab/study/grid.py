"""A grid of design jobs (targets x voxel lengths x layers x fields x seeds) on dask.distributed.

By default a LocalCluster on this machine (worker processes, ``n_workers`` 2, one thread each: the
rod model is numpy-bound and the GIL would serialise threads), or an existing cluster by its
scheduler address. Each job's result is stored under a key made from its inputs (fab.study.store)
by the client as it arrives, so a rerun skips what is done and a killed study resumes; workers
need no shared folder. Each job is `voxfab design` with its seed, so a Dask run gives the same
results as ``serial=True``.

The spec (YAML)::

    targets: [quarter_circle]        # paper target names or curve files (relative to the spec)
    voxel_lengths_mm: [5, 10]
    layers: [3]                      # optional: the paper case's
    fields_mT: [40]                  # optional: the paper case's
    seeds: [0, 1]                    # optional: [0]
    method: auto                     # optional: auto | ea | exhaustive
    generations: 20                  # optional: EA budget (default 60)
    population: 30                   # optional: EA mu (default 80)
    job_timeout_s: 600               # optional: a job designing longer is recorded as timed out

A timed-out job (fab.study.jobproc: each job then runs in a child process) is stored like any
result, so the study goes on and a rerun skips it; a rerun with a longer limit, or none, runs it
again. The limit is not part of a job's key: it decides whether a result exists, not what it is.
"""

from __future__ import annotations

import itertools
import math
import random
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from fab.errors import EXIT_PRINTER, BadInput, VoxfabError
from fab.study.store import ResultStore, job_key

JOB_VERSION = 1  # in every job's key: bump when a job's meaning changes, so old results are not reused
MAX_JOBS = 100_000  # above this a grid needs yes=True (--yes): hours of work from a typo
LIST_KEYS = ("targets", "voxel_lengths_mm", "layers", "fields_mT", "seeds")
SCALAR_KEYS = ("method", "generations", "population", "job_timeout_s")
SCHEDULER_TIMEOUT_S = 5.0
# a worker killed mid-run: dask reruns its job, but as_completed was seen to report another job twice
# and never report the lost one (distributed 2026.11); the missing jobs are then submitted again
DASK_ROUNDS = 3

GridProgress = Callable[[int, int], None]  # (jobs done, jobs to do)


class SchedulerUnreachable(VoxfabError):
    """The --scheduler address did not answer. Exit code 3 (I/O with an outside machine)."""

    exit_code = EXIT_PRINTER


@dataclass(frozen=True)
class GridSpec:
    """A checked study spec: the lists to cross and the search settings shared by every job."""

    targets: tuple[str, ...]
    voxel_lengths_mm: tuple[float, ...]
    layers: tuple[int | None, ...] = (None,)
    fields_mT: tuple[float | None, ...] = (None,)
    seeds: tuple[int, ...] = (0,)
    method: str = "auto"
    generations: int | None = None
    population: int | None = None
    job_timeout_s: float | None = None  # not in the jobs: see the module docstring

    @property
    def size(self) -> int:
        return math.prod(len(getattr(self, k)) for k in LIST_KEYS)

    def jobs(self) -> list[dict[str, Any]]:
        """Every job as plain data (its key is the hash of this dict), in a fixed order."""
        return [
            {
                "version": JOB_VERSION, "target": t, "voxel_length_mm": float(v), "layers": n,
                "field_mT": None if b is None else float(b), "seed": s, "method": self.method,
                "generations": self.generations, "population": self.population,
            }
            for t, v, n, b, s in itertools.product(
                self.targets, self.voxel_lengths_mm, self.layers, self.fields_mT, self.seeds
            )
        ]  # fmt: skip


def _list(doc: dict, key: str, where: str, kind: type, default: Any) -> tuple:
    if key not in doc:
        return default
    v = doc[key]
    if not isinstance(v, list):
        v = [v]
    out = []
    for x in v:
        ok = isinstance(x, kind) and not isinstance(x, bool) or (kind is float and isinstance(x, int))
        if not ok or (kind is float and not (math.isfinite(x) and x > 0)):
            raise BadInput(
                f"{where}: {key}: {x!r} is not a {'positive number' if kind is float else kind.__name__}"
            )
        out.append(x)
    return tuple(out)


def load_spec(path: Path, *, yes: bool = False) -> GridSpec:
    """Read and check a spec file; BadInput (one line naming the file and key) for a bad one."""
    path = Path(path)
    if not path.is_file():
        raise BadInput(f"{path}: no such file" if not path.exists() else f"{path}: not a regular file")
    try:
        doc = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise BadInput(f"{path}: not YAML ({' '.join(str(exc).split())[:120]})") from None
    if not isinstance(doc, dict):
        raise BadInput(f"{path}: a study spec is a mapping (targets:, voxel_lengths_mm:, ...)")
    unknown = sorted(set(map(str, doc)) - set(LIST_KEYS) - set(SCALAR_KEYS))
    if unknown:
        raise BadInput(f"{path}: unknown key {unknown[0]!r} (known: {', '.join(LIST_KEYS + SCALAR_KEYS)})")
    for key in ("targets", "voxel_lengths_mm"):
        if key not in doc:
            raise BadInput(f"{path}: {key}: required")
    targets = tuple(
        str(t) for t in (doc["targets"] if isinstance(doc["targets"], list) else [doc["targets"]])
    )
    targets = tuple(t if Path(t).suffix == "" else str((path.parent / t).resolve()) for t in targets)
    spec = GridSpec(
        targets=targets,
        voxel_lengths_mm=tuple(float(v) for v in _list(doc, "voxel_lengths_mm", str(path), float, ())),
        layers=_list(doc, "layers", str(path), int, (None,)),
        fields_mT=tuple(
            None if b is None else float(b) for b in _list(doc, "fields_mT", str(path), float, (None,))
        ),
        seeds=_list(doc, "seeds", str(path), int, (0,)),
        method=str(doc.get("method", "auto")),
        generations=doc.get("generations"),
        population=doc.get("population"),
        job_timeout_s=check_timeout(doc.get("job_timeout_s"), f"{path}: job_timeout_s"),
    )
    if spec.size == 0:
        empty = [k for k in LIST_KEYS if not getattr(spec, k)]
        raise BadInput(f"{path}: empty grid ({', '.join(empty)}: no values)")
    if spec.size > MAX_JOBS and not yes:
        raise BadInput(f"{path}: {spec.size:,} jobs (over {MAX_JOBS:,}); give --yes to run them")
    _check_jobs(spec, str(path))
    return spec


def check_timeout(value: Any, where: str) -> float | None:
    """A job time limit: None, or a positive finite number of seconds (BadInput naming ``where``)."""
    if value is None:
        return None
    ok = (
        isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value > 0
    )
    if not ok:
        raise BadInput(f"{where}: {value!r} is not a positive number of seconds")
    return float(value)


def _check_jobs(spec: GridSpec, where: str) -> None:
    """Resolve a job for every (target, length) pair, every layer count and every field: a bad target,
    length or setting is refused before any work (each list's values are checked once)."""
    t0, v0, n0, b0 = spec.targets[0], spec.voxel_lengths_mm[0], spec.layers[0], spec.fields_mT[0]
    combos = [(t, v, n0, b0) for t in spec.targets for v in spec.voxel_lengths_mm]
    combos += [(t0, v0, n, b0) for n in spec.layers] + [(t0, v0, n0, b) for b in spec.fields_mT]
    base = spec.jobs()[0]
    for t, v, n, b in combos:
        _request({**base, "target": t, "voxel_length_mm": v, "layers": n, "field_mT": b}, where)


def _request(job: dict[str, Any], where: str | None = None):
    from design.request import DesignOptions, DesignRequest, RequestError

    try:
        opts = DesignOptions(
            voxel_length_mm=job["voxel_length_mm"], layers=job["layers"], field_mT=job["field_mT"],
            seed=job["seed"], method=job["method"], generations=job["generations"],
            population=job["population"],
        )  # fmt: skip
        return DesignRequest.resolve(job["target"], opts)
    except RequestError as exc:
        prefix = f"{where}: {job['target']} at {job['voxel_length_mm']:g} mm: " if where else ""
        raise BadInput(f"{prefix}{exc}") from None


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

    rq = _request(job)
    _thread_private_random()
    _LOCAL.rng = random.Random()
    t0 = time.perf_counter()
    try:
        r = design(rq)
    except NotConvergedError as exc:
        return {"converged": False, "error": str(exc), "wall_s": time.perf_counter() - t0}
    finally:
        _LOCAL.rng = None
    return {
        "converged": True, "levels": list(r.design.levels), "fitness": r.design.fitness,
        "method": r.search.method, "evaluations": r.search.evaluations, "voxels": rq.beam.voxels,
        "layers": rq.beam.layers, "field_mT": rq.field.magnitude_mT, "wall_s": time.perf_counter() - t0,
    }  # fmt: skip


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


def summary_rows(run: GridRun) -> list[list]:
    out = []
    for job, r in run.rows:
        fit = f"{100 * r['fitness']:.3f}" if r.get("converged") else "not converged"
        fit = f"timed out ({r['timeout_s']:g} s)" if r.get("timed_out") else fit
        out.append([
            Path(job["target"]).name, f"{job['voxel_length_mm']:g}", r.get("layers", job["layers"]),
            r.get("field_mT", job["field_mT"]), job["seed"], fit, r.get("method", ""), r.get("evaluations", ""),
        ])  # fmt: skip
    return out


def summary_png(run: GridRun) -> bytes:
    """Fitness against voxel length: one line per (target, layers, field), each seed a point."""
    import matplotlib.pyplot as plt

    from fab.report import _png

    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    groups: dict[tuple, list[tuple[float, float]]] = {}
    for job, r in run.rows:
        if r.get("converged"):
            g = (Path(job["target"]).name, r.get("layers"), r.get("field_mT"))
            groups.setdefault(g, []).append((job["voxel_length_mm"], 100 * r["fitness"]))
    for (t, n, b), pts in sorted(groups.items(), key=str):
        xs = sorted({x for x, _ in pts})
        best = [min(y for x, y in pts if x == v) for v in xs]
        line = ax.plot(xs, best, "o-", label=f"{t}, {n} layers, {b:g} mT (best seed)")[0]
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
    w.writerow([*SUMMARY_COLUMNS, "levels", "key"])
    for (job, r), row in zip(run.rows, summary_rows(run)):
        w.writerow([*row, " ".join(map(str, r.get("levels", []))), job_key(job)])
    write_atomic(store.root / "summary.csv", buf.getvalue())
    write_atomic(store.root / "summary.png", png)
    return [store.root / "summary.csv", store.root / "summary.png"]
