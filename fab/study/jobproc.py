"""One design job under a time limit, in a child process: `python -m fab.study.jobproc` reads the job
(JSON) on stdin and writes its result (JSON) on stdout.

Why a process: a job is numpy-bound Python in a Dask worker's thread, and a thread cannot be stopped
from outside. The child arms SIGALRM once its imports are done, so the limit is the design's own
time (the interpreter's start-up and loading the compiled rod model, ~1-2 s, are not charged); the alarm interrupts the search at its next
Python step and the child reports the job as timed out. The parent kills the child outright if it
has not answered ``STARTUP_ALLOWANCE_S`` after the limit (a native call that never returns).
A timed-out job is a result like a non-converged one: stored, shown in the summary, not retried
unless a later run gives a longer limit (fab.study.grid).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from typing import Any

from fab.errors import VoxfabError

STARTUP_ALLOWANCE_S = 60.0  # the child's imports on a loaded machine, beyond the job's own limit


class JobTimeout(BaseException):
    """Raised in the child by SIGALRM when the job's time is up (a BaseException: no ``except
    Exception`` in the search can swallow it)."""


def timed_out(timeout_s: float, wall_s: float) -> dict[str, Any]:
    return {
        "converged": False, "timed_out": True, "timeout_s": timeout_s, "wall_s": wall_s,
        "error": f"timed out: the design took over {timeout_s:g} s (--job-timeout-s)",
    }  # fmt: skip


def run_limited(job: dict[str, Any], timeout_s: float) -> dict[str, Any]:
    """run_job(job) in a child process, stopped after ``timeout_s`` seconds of designing."""
    cmd = [sys.executable, "-m", "fab.study.jobproc", repr(float(timeout_s))]
    t0 = time.perf_counter()
    with subprocess.Popen(
        cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    ) as proc:
        try:
            out, err = proc.communicate(json.dumps(job), timeout=timeout_s + STARTUP_ALLOWANCE_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
            return timed_out(timeout_s, time.perf_counter() - t0)
    if proc.returncode != 0:
        tail = " ".join(err.split())[-300:]
        raise VoxfabError(f"design job process failed (exit {proc.returncode}): {tail}")
    return json.loads(out)


def _alarm(_signum, _frame) -> None:
    raise JobTimeout


def main(argv: list[str]) -> int:
    import design.request  # noqa: F401  (the search's imports are start-up, not the job's time)
    from design.rod import warmup
    from fab.study.grid import run_job

    warmup.warm()  # so is loading the rod model's compiled kernels (~0.5-1 s from numba's cache)

    timeout_s = float(argv[0])
    job = json.loads(sys.stdin.read())
    signal.signal(signal.SIGALRM, _alarm)
    t0 = time.perf_counter()
    try:
        signal.setitimer(signal.ITIMER_REAL, timeout_s)
        try:
            result = run_job(job)
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0.0)  # an alarm already pending still lands below
    except JobTimeout:
        result = timed_out(timeout_s, time.perf_counter() - t0)
    sys.stdout.write(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
