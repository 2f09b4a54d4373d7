"""A study really killed: `voxfab study grid` on a LocalCluster as a subprocess, one worker SIGKILLed
mid-run (the nanny restarts it, the scheduler reruns its job), then the client's whole process group
SIGKILLed (client, forkserver and workers) once some but not all results are stored. The rerun
computes exactly the missing jobs, rewrites none of the stored files (same inode and mtime) and ends
with the serial run's results. And a torn result file counts as missing: it is computed again."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import psutil
import pytest

from fab.study.grid import load_spec, run_grid
from fab.study.store import ResultStore, job_key

SPEC = """\
targets: [quarter_circle]
voxel_lengths_mm: [5]
seeds: [0, 1, 2, 3, 4, 5, 6, 7]
method: ea
generations: 12
population: 24
"""
CLI = [sys.executable, "-m", "fab.cli", "study", "grid"]


def _results(root) -> dict[str, tuple[int, int]]:
    """Stored result files (whole ones only) -> (inode, mtime_ns)."""
    store = ResultStore(root)
    return {
        k: (store.path(k).stat().st_ino, store.path(k).stat().st_mtime_ns)
        for k in store.keys()
        if store.has(k)
    }


def _workers(client_pid: int) -> list[psutil.Process]:
    """The live Dask worker processes under the client: forked by its forkserver, or spawned by a
    nanny that restarts a killed one (not the forkserver itself, not the resource tracker)."""
    try:
        tree = psutil.Process(client_pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []
    out = []
    for p in tree:
        try:
            if p.status() == psutil.STATUS_ZOMBIE:
                continue  # a killed worker not reaped yet
            cmd = " ".join(p.cmdline())
            if "resource_tracker" in cmd or ("forkserver" in cmd and p.ppid() == client_pid):
                continue
            out.append(p)
        except psutil.Error:  # ended while we looked
            continue
    return out


def _wait(cond, timeout_s: float, what: str):
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        got = cond()
        if got:
            return got
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def _group_gone(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return True
    return False


def _same(rows) -> list[tuple]:
    return [(j, r["levels"], r["fitness"], r["evaluations"], r["method"]) for j, r in rows]


@pytest.mark.slow
def test_killed_worker_and_client_resume_with_no_job_twice_and_none_lost(tmp_path):
    spec_path = tmp_path / "s.yaml"
    spec_path.write_text(SPEC)
    spec = load_spec(spec_path)
    keys = {job_key(j) for j in spec.jobs()}
    store = tmp_path / "store"
    proc = subprocess.Popen(
        [*CLI, str(spec_path), "--store", str(store), "--json"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    try:
        # a worker killed while both compute: its nanny starts a new one and its job runs again
        victim = _wait(lambda: len(_workers(proc.pid)) == 2 and _workers(proc.pid)[0], 60, "2 workers")
        _wait(lambda: len(_results(store)) >= 1, 60, "a first result")
        victim.send_signal(signal.SIGKILL)
        victim.wait(10)
        _wait(lambda: victim.pid not in {w.pid for w in _workers(proc.pid)} and len(_workers(proc.pid)) == 2,
              60, "the nanny's new worker")  # fmt: skip
        _wait(lambda: len(_results(store)) >= 3, 60, "3 results")
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the client, its forkserver and its workers
        proc.wait(10)
        _wait(lambda: _group_gone(proc.pid), 10, "the process group to end")
    before = _results(store)
    print(f"stored when killed: {len(before)} of {len(keys)}")
    assert 3 <= len(before) < len(keys), "the study finished before it was killed: make the jobs longer"
    assert set(before) <= keys
    assert all(ResultStore(store).has(k) for k in ResultStore(store).keys())  # every file whole

    out = subprocess.run(
        [*CLI, str(spec_path), "--store", str(store), "--json"], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert (doc["computed"], doc["skipped"]) == (len(keys) - len(before), len(before))  # exactly the missing
    after = _results(store)
    assert set(after) == keys  # none lost
    assert {k: after[k] for k in before} == before  # none written twice
    serial = run_grid(spec, ResultStore(tmp_path / "serial"), serial=True)
    assert _same((d["job"], d["result"]) for d in doc["results"]) == _same(serial.rows)


@pytest.mark.slow
def test_a_torn_result_file_is_missing_and_computed_again(tmp_path):
    spec_path = tmp_path / "s.yaml"
    spec_path.write_text(SPEC.replace("[0, 1, 2, 3, 4, 5, 6, 7]", "[0, 1]").replace("12", "3"))
    spec, store = load_spec(spec_path), ResultStore(tmp_path / "store")
    first = run_grid(spec, store, serial=True)
    torn, whole = (job_key(j) for j in spec.jobs())
    text = store.path(torn).read_text()
    kept = store.path(whole).stat().st_mtime_ns
    for cut in (text[: len(text) // 2], "", json.dumps({"key": torn, "job": {}})):  # cut, empty, no result
        store.path(torn).write_text(cut)
        assert not store.has(torn) and store.has(whole)
        with pytest.raises(KeyError, match="no whole result"):
            store.get(torn)
        again = run_grid(spec, store, serial=True)
        assert (again.computed, again.skipped) == (1, 1)
        assert _same(again.rows) == _same(first.rows) and store.get(torn)["key"] == torn
        assert store.path(whole).stat().st_mtime_ns == kept
    store.path(torn).write_bytes(b"\xff\xfe{")  # not UTF-8
    assert not store.has(torn)
