"""The operator's print workflow: end to end, resume after a kill or a cut link, Ctrl-C, bad input."""

from __future__ import annotations

import json
import os
import random
import select
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from fab.cli import main
from fab.job.platelog import read_plate
from fab.journal import read_journal

DESIGN = """name: qc
beam: {length_mm: 20, voxel_length_mm: 5, layers: 3}
levels: [3, -2, 0, 1]
field: {magnitude_mT: 40}
"""
DESIGN_2L = """name: leg
beam: {length_mm: 20, voxel_length_mm: 5, layers: 2}
levels: [2, -1, 0, 1]
field: {magnitude_mT: 75}
"""
VOXFAB = [sys.executable, "-c", "from fab.cli import run; run()"]


def _design(tmp_path: Path, text: str = DESIGN, name: str = "d.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _run_json(args: list[str], capsys) -> tuple[int, dict]:
    code = main([*args, "--json"])
    out = capsys.readouterr().out
    return code, (json.loads(out) if out.strip().startswith("{") else {})


def _deposits(journal: Path) -> Counter:
    _, deps = read_plate(str(journal) + ".plate")
    return Counter(
        (tuple(round(v, 4) for v in s), tuple(round(v, 4) for v in e), t, ink) for s, e, t, ink in deps
    )


@pytest.mark.slow
@pytest.mark.parametrize("profile", ["simulated", "aerotech-a3200-dual", "marlin-pneumatic"])
def test_design_prints_and_decodes_on_the_simulated_printer(tmp_path, capsys, profile):
    d = _design(tmp_path)
    code, res = _run_json(["print", str(d), "--profile", profile, "--yes"], capsys)
    assert code == 0, res
    assert res["status"] == "done" and res["matches_design"] is True
    assert res["decoded"] == [[3, -2, 0, 1]]
    st = read_journal(res["journal"])
    assert st.done and st.last_confirmed == res["lines"] - 1
    log = Path(res["log"]).read_text()
    assert "> G" in log or "> $DO" in log  # every line sent is logged


@pytest.mark.slow
def test_program_file_prints_and_foreign_journal_is_refused(tmp_path, capsys):
    d = _design(tmp_path)
    code, res = _run_json(["print", str(d), "--yes"], capsys)
    assert code == 0
    prog = Path(res["program"])
    code, res2 = _run_json(["print", str(prog), "--yes", "--journal", str(tmp_path / "j2.jsonl")], capsys)
    assert code == 0 and res2["status"] == "done"
    # a journal of another job: a different design compiled to another program
    other = _design(tmp_path, DESIGN.replace("[3, -2, 0, 1]", "[1, 1, 1, 1]"), "o.yaml")
    code, res3 = _run_json(
        ["print", str(other), "--yes", "--program", str(prog.with_name("o.gcode"))], capsys
    )
    assert code == 0
    j = Path(res3["journal"])
    # point the other job's journal at our program: refused, nothing printed
    rec = [json.loads(x) for x in j.read_text().splitlines()]
    rec[0]["program"] = str(prog)
    j.write_text("".join(json.dumps(r) + "\n" for r in rec))
    code = main(["print", "--resume", str(j)])
    assert code == 2
    assert "another job" in capsys.readouterr().err


def test_existing_journal_is_not_overwritten(tmp_path, capsys):
    d = _design(tmp_path)
    assert main(["print", str(d), "--yes", "--json"]) == 0
    capsys.readouterr()
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert main(["print", str(d), "--yes"]) == 2
    assert "--resume" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before  # nothing lost or rewritten


@pytest.mark.parametrize(
    "args, needle",
    [
        (["print", "missing.yaml"], "no such file"),
        (["print", "--resume", "missing.jsonl"], "no such journal"),
    ],
)
@pytest.mark.slow
def test_bad_input_one_line_exit_2(tmp_path, capsys, args, needle, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]


def test_design_with_more_layers_than_the_profile_allows(tmp_path, capsys):
    d = _design(tmp_path, DESIGN.replace("layers: 3", "layers: 9").replace("[3, -2, 0, 1]", "[9, -2, 0, 1]"))
    assert main(["print", str(d), "--yes"]) == 2
    err = capsys.readouterr().err
    assert "layer" in err and "Traceback" not in err
    assert not list(tmp_path.glob("*.gcode"))


def _uninterrupted(tmp_path: Path, capsys, profile: str = "simulated") -> Counter:
    ref = tmp_path / "ref"
    ref.mkdir()
    d = _design(ref)
    code, res = _run_json(["print", str(d), "--profile", profile, "--yes"], capsys)
    assert code == 0 and res["matches_design"]
    return _deposits(Path(res["journal"]))


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2])
def test_process_killed_at_random_point_then_resumed_prints_identically(tmp_path, capsys, seed):
    want = _uninterrupted(tmp_path, capsys)
    run = tmp_path / "run"
    run.mkdir()
    d = _design(run)
    proc = subprocess.Popen(
        [*VOXFAB, "print", str(d), "--yes", "--json", "--realtime", "400"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    journal = run / "d.gcode.journal.jsonl"
    deadline = time.monotonic() + 20
    target = random.Random(seed).randint(20, 200)  # lines confirmed before the kill
    while time.monotonic() < deadline:
        if journal.exists() and journal.read_text().count('"ok"') >= target:
            break
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    st = read_journal(journal)
    assert not st.done and st.last_confirmed >= target - 1
    code, res = _run_json(["print", "--resume", str(journal), "--yes"], capsys)
    assert code == 0 and res["status"] == "done" and res["matches_design"] is True
    got = _deposits(journal)
    assert got == want  # no filament missing, none doubled
    assert max(got.values()) == 1


@pytest.mark.slow
def test_connection_cut_then_resumed_prints_identically(tmp_path, capsys):
    want = _uninterrupted(tmp_path, capsys)
    run = tmp_path / "run"
    run.mkdir()
    d = _design(run)
    code = main(["print", str(d), "--yes", "--faults", "seed=3,disconnect_at=150"])
    assert code == 3  # printer I/O: the link dropped
    err = capsys.readouterr().err
    assert "disconnected" in err
    journal = run / "d.gcode.journal.jsonl"
    st = read_journal(journal)
    assert st.events[-1]["type"] == "fault" and st.events[-1]["valves_open"] == []
    code, res = _run_json(["print", "--resume", str(journal), "--yes"], capsys)
    assert code == 0 and res["matches_design"]
    assert _deposits(journal) == want


def _read_until(fd: int, needle: bytes, timeout_s: float) -> bytes:
    buf = b""
    end = time.monotonic() + timeout_s
    while needle not in buf and time.monotonic() < end:
        r, _, _ = select.select([fd], [], [], 0.1)
        if r:
            try:
                chunk = os.read(fd, 4096)
            except OSError:
                break
            if not chunk:
                break
            buf += chunk
    return buf


@pytest.mark.slow
def test_ctrl_c_in_a_real_terminal_stops_safely_and_journals_where(tmp_path):
    d = _design(tmp_path)
    pid, fd = os.forkpty()
    if pid == 0:  # child: voxfab print in a terminal, paced so Ctrl-C lands mid-print
        os.chdir(tmp_path)
        os.execv(sys.executable, [*VOXFAB, "print", str(d), "--realtime", "50"])
    try:
        out = _read_until(fd, b"lines", 30)
        assert b"lines" in out, out[-500:]
        time.sleep(0.5)
        os.write(fd, b"\x03")  # Ctrl-C typed at the terminal
        out = _read_until(fd, b"Resume or abort", 20)
        assert b"Stopped safely" in out and b"valves closed" in out, out[-800:]
        os.write(fd, b"a\r")
        _read_until(fd, b"resume with", 20)
    finally:
        _, status = os.waitpid(pid, 0)
        os.close(fd)
    assert os.waitstatus_to_exitcode(status) == 130
    st = read_journal(tmp_path / "d.gcode.journal.jsonl")
    kinds = [e["type"] for e in st.events]
    assert "safe_stop" in kinds and kinds[-1] == "abort"
    stop = next(e for e in st.events if e["type"] == "safe_stop")
    assert stop["valves_open"] == [] and stop["line"] == st.last_confirmed
    assert stop["position_mm"][2] >= 10.0 - 1e-6  # lifted to the profile's safe Z


def test_controller_fault_stops_safely_with_its_text_exit_4(tmp_path, capsys):
    d = _design(tmp_path)
    code = main(
        ["print", str(d), "--yes", "--faults", "fault_at=120,fault_text=Position error fault on axis Y"]
    )
    assert code == 4
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("voxfab:")]
    assert len(err) == 1 and "Position error fault on axis Y" in err[0]  # one line, the controller's text
    st = read_journal(tmp_path / "d.gcode.journal.jsonl")
    fault = st.events[-1]
    assert fault["type"] == "fault" and fault["valves_open"] == [] and fault["position_mm"][2] >= 10.0 - 1e-6
    assert st.last_confirmed < 120


def test_wrong_port_exit_3_leaves_no_journal_so_the_same_command_can_be_rerun(tmp_path, capsys):
    d = _design(tmp_path)
    for _ in range(2):
        assert (
            main(
                [
                    "print",
                    str(d),
                    "--profile",
                    "marlin-pneumatic",
                    "--port",
                    str(tmp_path / "ttyNOPE"),
                    "--yes",
                ]
            )
            == 3
        )
        err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        assert len(err) == 1 and "ttyNOPE" in err[0]
    assert not list(tmp_path.glob("*.journal.jsonl"))


def test_a_second_fresh_print_on_a_journal_being_started_is_refused_before_it_opens_the_port(
    tmp_path, capsys
):
    """Print A holds the new journal while it connects; print B on the same journal must not touch the port.

    B's port does not exist: had B opened it before the journal, it would fail with exit 3 naming the
    port; it must instead be refused at once (exit 2, 'in use') and leave A's journal alone.
    """
    from fab.journal import JobInfo, Journal

    d = _design(tmp_path)
    journal = tmp_path / "job.journal.jsonl"
    info = JobInfo(
        program="a.gcode",
        content_sha256="0" * 64,
        profile="marlin-pneumatic",
        profile_sha256="0" * 64,
        lines_total=1,
        port="/dev/ttyA",
        dispenser_port=None,
        design=None,
        beams=[],
    )
    a = Journal(journal, info, defer_job=True)  # A: locked, connecting, no job record yet
    try:
        code = main(
            [
                "print",
                str(d),
                "--profile",
                "marlin-pneumatic",
                "--port",
                str(tmp_path / "ttyNOPE"),
                "--journal",
                str(journal),
                "--yes",
            ]
        )
        err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("voxfab:")]
        assert code == 2 and len(err) == 1 and "in use" in err[0] and "ttyNOPE" not in err[0]
        assert journal.exists()  # B did not remove A's journal
        a.begin()  # A's printer answered
    finally:
        a.close()
    assert read_journal(journal).job.port == "/dev/ttyA"


@pytest.mark.slow
def test_resume_command_continues_a_cut_print_from_its_journal(tmp_path, capsys):
    """`voxfab resume JOURNAL` (the operator's verb) does what `print --resume` does: nothing missing or doubled."""
    want = _uninterrupted(tmp_path, capsys)
    run = tmp_path / "run"
    run.mkdir()
    d = _design(run)
    assert main(["print", str(d), "--yes", "--faults", "seed=5,disconnect_at=90"]) == 3
    capsys.readouterr()
    journal = run / "d.gcode.journal.jsonl"
    code, res = _run_json(["resume", str(journal), "--yes"], capsys)
    assert code == 0 and res["status"] == "done" and res["matches_design"] is True
    assert _deposits(journal) == want
    assert main(["resume", str(tmp_path / "nope.jsonl"), "--yes"]) == 2  # one line, exit 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "nope.jsonl" in err[0]
