"""`voxfab study grid`: jobs stored under the hash of their canonical JSON, a rerun skips every stored
job, a study with results removed (killed) computes only those, a LocalCluster run equals the serial
run bit for bit, bad specs exit 2 with one line and an unreachable scheduler exits 3."""

from __future__ import annotations

import json
import random
import threading

import pytest

from fab.cli import main
from fab.study.grid import SchedulerUnreachable, load_spec, run_grid, run_job
from fab.study.store import ResultStore, canonical_json, job_key

SPEC = """\
targets: [quarter_circle]
voxel_lengths_mm: [10, 25]
layers: [1]
seeds: [0, 1]
method: ea
generations: 2
population: 6
"""


def _spec(tmp_path, text=SPEC, name="s.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_key_is_the_hash_of_the_canonical_json():
    a = {"b": 1, "a": [1.0, None]}
    assert canonical_json(a) == '{"a":[1.0,null],"b":1}'
    assert job_key(a) == job_key({"a": [1.0, None], "b": 1}) != job_key({"a": [1.0, None], "b": 2})
    import hashlib

    assert job_key(a) == hashlib.sha256(b'{"a":[1.0,null],"b":1}').hexdigest()[:24]


def test_spec_is_a_grid_in_a_fixed_order(tmp_path):
    spec = load_spec(_spec(tmp_path))
    jobs = spec.jobs()
    assert spec.size == 4 == len(jobs) == len({job_key(j) for j in jobs})
    assert [(j["voxel_length_mm"], j["seed"]) for j in jobs] == [(10.0, 0), (10.0, 1), (25.0, 0), (25.0, 1)]


@pytest.mark.parametrize(
    "text, message",
    [
        (SPEC + "colour: red\n", "unknown key 'colour'"),
        (SPEC.replace("seeds: [0, 1]", "seeds: []"), "empty grid (seeds: no values)"),
        ("- a\n- b\n", "a study spec is a mapping"),
        ("targets: [quarter_circle]\n", "voxel_lengths_mm: required"),
        (SPEC.replace("[10, 25]", "[10, -1]"), "voxel_lengths_mm: -1 is not a positive number"),
        (SPEC.replace("[10, 25]", "[10, 3]"), "quarter_circle at 3 mm"),
        (SPEC.replace("[quarter_circle]", "[nope]"), "nope"),
        (SPEC.replace("method: ea", "method: magic"), "--method"),
        (
            SPEC.replace("seeds: [0, 1]", f"seeds: {list(range(400))}").replace(
                "layers: [1]", f"layers: {list(range(1, 300))}"
            ),
            "jobs (over 100,000); give --yes",
        ),
        ("targets: [a\n", "not YAML"),
    ],
)
def test_bad_spec_is_one_line_exit_2_and_nothing_written(tmp_path, capsys, text, message):
    store = tmp_path / "store"
    assert main(["study", "grid", str(_spec(tmp_path, text)), "--store", str(store), "--serial"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and "s.yaml" in err, err
    assert not store.exists()


def test_missing_spec_and_store_that_is_a_file(tmp_path, capsys):
    assert main(["study", "grid", str(tmp_path / "none.yaml")]) == 2
    assert "no such file" in capsys.readouterr().err
    f = tmp_path / "f"
    f.write_text("x")
    assert main(["study", "grid", str(_spec(tmp_path)), "--store", str(f), "--serial"]) == 2
    assert "not a folder" in capsys.readouterr().err


def _noisy(call):
    """call() while another thread draws from the random module (as a Dask worker's event loop does)."""
    stop = threading.Event()

    def noise():
        while not stop.wait(0.0001):  # a draw every 0.1 ms, as a loop's timers do (not a GIL hog)
            random.random()

    t = threading.Thread(target=noise)
    t.start()
    try:
        return call()
    finally:
        stop.set()
        t.join()


@pytest.mark.slow
def test_a_job_is_reproducible_while_other_threads_draw_from_random(tmp_path):
    job = {**load_spec(_spec(tmp_path)).jobs()[0], "generations": 4}
    ref = run_job(job)
    for _ in range(2):
        got = _noisy(lambda: run_job(job))
        assert (got["levels"], got["fitness"], got["evaluations"]) == (
            ref["levels"],
            ref["fitness"],
            ref["evaluations"],
        )


@pytest.mark.slow
def test_unreachable_scheduler_is_exit_3_and_nothing_written(tmp_path):
    store = ResultStore(tmp_path / "store")
    with pytest.raises(SchedulerUnreachable, match="--scheduler tcp://127.0.0.1:9") as exc:
        run_grid(load_spec(_spec(tmp_path)), store, scheduler="tcp://127.0.0.1:9", timeout_s=0.5)
    assert exc.value.exit_code == 3 and not store.root.exists()


@pytest.mark.slow
def test_rerun_skips_and_a_killed_study_resumes(tmp_path, capsys):
    spec, store = load_spec(_spec(tmp_path)), ResultStore(tmp_path / "store")
    first = run_grid(spec, store, serial=True)
    assert (first.computed, first.skipped) == (4, 0) and len(store.keys()) == 4
    again = run_grid(spec, store, serial=True)
    assert (again.computed, again.skipped) == (0, 4) and again.rows == first.rows
    # a killed study: one result never written (the others stay); the rerun computes just that one
    lost = job_key(spec.jobs()[2])
    before = {k: store.path(k).stat().st_mtime_ns for k in store.keys() if k != lost}
    store.path(lost).unlink()
    resumed = run_grid(spec, store, serial=True)
    assert (resumed.computed, resumed.skipped) == (1, 3)
    assert {k: store.path(k).stat().st_mtime_ns for k in before} == before  # none done twice
    strip = [(j, {k: v for k, v in r.items() if k != "wall_s"}) for j, r in resumed.rows]
    assert strip == [(j, {k: v for k, v in r.items() if k != "wall_s"}) for j, r in first.rows]
    # each stored result is the job run again from scratch (its seed makes it reproducible)
    job = spec.jobs()[1]
    direct = run_job(job)
    assert direct["levels"] == store.get(job_key(job))["result"]["levels"]
    assert direct["fitness"] == store.get(job_key(job))["result"]["fitness"]


@pytest.mark.slow
def test_local_cluster_equals_serial_and_the_cli_writes_the_summary(tmp_path, capsys):
    spec_path = _spec(tmp_path)
    spec = load_spec(spec_path)
    serial = run_grid(spec, ResultStore(tmp_path / "serial"), serial=True)
    store = tmp_path / "dask"
    assert main(["study", "grid", str(spec_path), "--store", str(store), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["where"] == "local cluster (2 workers)" and (doc["computed"], doc["skipped"]) == (4, 0)

    def same(rows):
        return [(j, r["levels"], r["fitness"], r["evaluations"], r["method"]) for j, r in rows]

    assert same((d["job"], d["result"]) for d in doc["results"]) == same(serial.rows)
    assert main(["study", "grid", str(spec_path), "--store", str(store), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["computed"] == 0  # no cluster started for nothing
    csv_lines = (store / "summary.csv").read_text().splitlines()
    assert len(csv_lines) == 5 and csv_lines[0].startswith("target,")
    assert (store / "summary.png").read_bytes()[:4] == b"\x89PNG"
