"""`voxfab study grid --job-timeout-s` / the spec's job_timeout_s: a job designing past the limit is
stopped in its child process and stored as timed out, the study goes on, the summary names it, a
rerun skips it and a rerun with a longer limit runs it again. On a real 2-worker LocalCluster."""

from __future__ import annotations

import json

import pytest

from fab.cli import main
from fab.errors import BadInput
from fab.study.grid import _done, load_spec, run_grid
from fab.study.store import ResultStore, job_key

# 10 mm, 1 layer: 3^5 = 243 designs, exhaustive in ~0.1 s; 1 mm: 3^50, the EA's 5000 generations
# run for minutes: with a 1.5 s limit the first finishes and the second times out, on any machine
SPEC = """\
targets: [quarter_circle]
voxel_lengths_mm: [10, 1]
layers: [1]
generations: 5000
"""


def _spec(tmp_path, extra=""):
    p = tmp_path / "t.yaml"
    p.write_text(SPEC + extra)
    return p


def test_done_counts_a_timeout_as_done_only_under_no_longer_limit():
    ok = {"result": {"converged": True}}
    late = {"result": {"converged": False, "timed_out": True, "timeout_s": 2.0}}
    assert not _done(None, None) and _done(ok, None) and _done(ok, 1.0)
    assert _done(late, 2.0) and _done(late, 1.0)  # the same or a shorter limit: skip it
    assert not _done(late, 3.0) and not _done(late, None)  # longer, or none: run it again


@pytest.mark.parametrize(
    ("extra", "args", "message"),
    [
        ("job_timeout_s: -1\n", [], "t.yaml: job_timeout_s: -1 is not a positive number of seconds"),
        ("job_timeout_s: soon\n", [], "t.yaml: job_timeout_s: 'soon' is not a positive number"),
        ("job_timeout_s: .inf\n", [], "job_timeout_s: inf is not a positive number"),
        ("", ["--job-timeout-s", "0"], "--job-timeout-s: 0.0 is not a positive number of seconds"),
    ],
)
def test_bad_limit_is_one_line_exit_2_and_nothing_written(tmp_path, capsys, extra, args, message):
    store = tmp_path / "store"
    assert main(["study", "grid", str(_spec(tmp_path, extra)), "--store", str(store), "--serial", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
    assert not store.exists()


@pytest.mark.slow
def test_a_job_past_its_limit_on_a_local_cluster_is_stored_as_timed_out(tmp_path, capsys):
    spec_path, store = _spec(tmp_path), tmp_path / "store"
    args = ["study", "grid", str(spec_path), "--store", str(store), "--job-timeout-s", "1.5"]
    assert main([*args, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["where"] == "local cluster (2 workers)" and doc["computed"] == 2
    quick, slow = (r for r in doc["results"])
    assert quick["result"]["converged"] and quick["result"]["evaluations"] == 243
    late = slow["result"]
    assert late["timed_out"] and late["timeout_s"] == 1.5 and not late["converged"]
    assert 1.5 <= late["wall_s"] < 1.5 + 30  # stopped by its alarm, not left to run for minutes
    assert doc["timed_out"] == [job_key(slow["job"])]
    assert "timed out (1.5 s)" in (store / "summary.csv").read_text()
    # the terminal summary names it; a rerun under the same limit skips both jobs
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "0 computed" in out and "1 timed out: quarter_circle 1 mm seed 0 (1.5 s)" in out
    # a longer limit runs just the timed-out job again (serially here: the same child process path)
    spec = load_spec(spec_path)
    again = run_grid(
        spec.__class__(**{**spec.__dict__, "job_timeout_s": 2.0}), ResultStore(store), serial=True
    )
    assert (again.computed, again.skipped) == (1, 1)
    assert again.rows[1][1]["timed_out"] and again.rows[1][1]["timeout_s"] == 2.0
    assert again.rows[0][1] == quick["result"]


@pytest.mark.slow
def test_unreachable_scheduler_from_the_cli_is_one_line_exit_3_and_nothing_written(
    tmp_path, capsys, monkeypatch
):
    import fab.study.grid as grid

    monkeypatch.setattr(grid, "SCHEDULER_TIMEOUT_S", 0.5)
    store = tmp_path / "store"
    args = ["study", "grid", str(_spec(tmp_path)), "--store", str(store), "--scheduler", "tcp://127.0.0.1:9"]
    assert main(args) == 3
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--scheduler tcp://127.0.0.1:9: no scheduler answers" in err, err
    assert not store.exists()


@pytest.mark.slow
def test_a_grid_over_the_limit_runs_with_yes(tmp_path):
    """--yes lifts the 10^5-job guard (the spec is checked, nothing is run here)."""
    grid = "seeds: " + str(list(range(400))) + "\nfields_mT: " + str(list(range(1, 151))) + "\n"
    p = _spec(tmp_path, grid)  # 2 lengths x 400 seeds x 150 fields = 120,000 jobs
    with pytest.raises(BadInput, match="120,000 jobs \\(over 100,000\\); give --yes"):
        load_spec(p)
    assert load_spec(p, yes=True).size == 120_000
