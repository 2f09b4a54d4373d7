"""`voxfab simulator serve --log DIR`: what the virtual firmware did, written when it stops.

A real print over the real pty of a `voxfab simulator serve` process (the rehearsal an operator
runs), stopped with Ctrl-C (SIGINT) as at a terminal, or with SIGTERM: the folder then holds every
line the firmware took (the program's commands, in order), the deposits with their inks (decoded
here to the design on their own) and the final machine state, as JSON and as text.
"""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from fab.cli import main
from fab.decode import decode_filaments
from fab.job.session import print_job
from fab.journal import beams_from_json, read_journal
from fab.printers.gcode_serial import program_commands
from fab.profiles import load_profile

MARLIN = load_profile("marlin-pneumatic")
DESIGN = """name: qc
beam: {length_mm: 20, voxel_length_mm: 5, layers: 3}
levels: [3, -2, 0, 1]
field: {magnitude_mT: 40}
"""
SERVE = [sys.executable, "-c", "from fab.cli import run; run()", "simulator", "serve", "-p", MARLIN.name]


def _serve(log: Path) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([*SERVE, "--log", str(log)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)  # fmt: skip
    port = proc.stdout.readline().strip()
    assert port.startswith("/dev/"), proc.stderr.read()
    return proc, port


@pytest.mark.slow
def test_a_rehearsal_leaves_every_line_the_deposits_with_ink_and_the_final_state(tmp_path):
    d = tmp_path / "d.yaml"
    d.write_text(DESIGN)
    log = tmp_path / "rehearsal"
    proc, port = _serve(log)
    try:
        res = print_job([d], MARLIN.name, port=port)
        assert res["status"] == "done"
        assert not log.exists() or not (log / "state.json").exists()  # written at exit, not before
    finally:
        proc.send_signal(signal.SIGINT)  # Ctrl-C
        _, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    lines = (tmp_path / "d.gcode").read_text().splitlines()
    sent = [text for text, _ in program_commands(lines)]
    took = (log / "lines.txt").read_text().splitlines()
    it = iter(took)
    assert all(any(t == c for t in it) for c in sent)  # every program command, in order
    extra = len(took) - len(sent)
    assert 0 <= extra <= 3, took[-5:]  # and only the driver's own few (the final M400, a probe)
    state = json.loads((log / "state.json").read_text())
    m = state["machine"]
    assert m["valves_open"] == [] and m["safe"] and m["tool_inks"] == ["inactive"]  # last ink swapped in
    assert state["lines_ran"] == len((log / "ran.txt").read_text().splitlines())
    with open(log / "deposits.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == state["deposits"] > 50
    deps = [((float(r["x0_mm"]), float(r["y0_mm"]), float(r["z0_mm"])),
             (float(r["x1_mm"]), float(r["y1_mm"]), float(r["z1_mm"])), int(r["tool"]), r["ink"]) for r in rows]  # fmt: skip
    beams = beams_from_json(read_journal(tmp_path / "d.gcode.journal.jsonl").job.beams)
    assert decode_filaments(deps, beams, MARLIN) == [(3, -2, 0, 1)]  # the plate is the design
    assert set(state["deposit_mm_by_ink"]) == {"magnetic", "inactive"}
    text = (log / "state.txt").read_text()
    assert "valves: all closed" in text and "safe:" in text and f"deposits: {len(rows)}" in text
    assert not list(log.glob("*.tmp*")) and not list(log.glob(".*"))  # no temp file left behind


@pytest.mark.slow
def test_sigterm_writes_the_record_of_an_idle_firmware(tmp_path):
    log = tmp_path / "idle"
    proc, _ = _serve(log)
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=20)
    assert proc.returncode == 0
    state = json.loads((log / "state.json").read_text())
    assert state["lines_accepted"] == 0 and state["deposits"] == 0 and state["machine"]["valves_open"] == []


def test_a_log_path_that_is_a_file_is_refused_before_serving(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["simulator", "serve", "-p", MARLIN.name, "--log", str(f)]) == 2
    assert "--log" in capsys.readouterr().err and f.read_text() == "x"
