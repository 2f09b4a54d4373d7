"""The print session behind its JobUI: what the operator is asked, told and shown, and what a stop,
a resume-on-the-spot and a later resume leave on the plate (decoded independently of the session)."""

from __future__ import annotations

import pytest

from fab.errors import EXIT_INTERRUPTED, VoxfabError
from fab.job.session import PrintOptions, PrintSession
from fab.job.ui import HeadlessUI, ProgressEvent
from fab.journal import read_journal

# two inks on a one-nozzle profile: the program pauses for the operator at every syringe swap
DESIGN = """name: qc
beam: {length_mm: 20, voxel_length_mm: 5, layers: 3}
levels: [3, -2, 0, 1]
field: {magnitude_mT: 40}
"""
PROFILE = "marlin-pneumatic"


class ScriptedUI:
    """A JobUI with an operator who answers from a script and whose every call is recorded."""

    interactive = True

    def __init__(self, asks=(), choices=()):
        self.asks, self.choices = list(asks), list(choices)
        self.asked: list[str] = []
        self.chosen: list[str] = []
        self.notes: list[tuple[str, str]] = []
        self.events: list[ProgressEvent] = []

    def progress(self, event):
        self.events.append(event)

    def ask(self, question, default):
        self.asked.append(question)
        return self.asks.pop(0) if self.asks else default

    def choose(self, question, choices, default):
        self.chosen.append(question)
        assert default in choices
        return self.choices.pop(0) if self.choices else default

    def note(self, text, level="info"):
        self.notes.append((level, text))


@pytest.fixture
def design(tmp_path):
    d = tmp_path / "d.yaml"
    d.write_text(DESIGN)
    return d


def _types(journal) -> list[str]:
    return [e["type"] for e in read_journal(journal).events]


def test_the_operator_is_asked_at_every_swap_and_sees_progress_to_the_end(design):
    ui = ScriptedUI()
    res = PrintSession(ui).run([design], PROFILE)
    assert res["status"] == "done" and res["matches_design"] is True
    assert res["decoded"] == [[3, -2, 0, 1]]
    lines = design.with_suffix(".gcode").read_text().splitlines()
    pauses = [ln for ln in lines if ln.startswith("M0 ")]
    assert len(ui.asked) == len(pauses) > 0 and all("Done? continue printing" in q for q in ui.asked)
    phases = [e.phase for e in ui.events]
    assert phases[0] == "start" and phases[-1] == "end" and set(phases[1:-1]) == {"update"}
    done = [e.completed for e in ui.events if e.phase == "update"]
    assert done == sorted(done) and done[-1] == ui.events[0].total == len(lines)
    assert all(e.eta_s is not None and e.eta_s >= 0 for e in ui.events if e.phase == "update")


def test_without_an_operator_pauses_are_confirmed_and_logged(design, capsys):
    res = PrintSession(HeadlessUI()).run([design], PROFILE)
    assert res["matches_design"] is True
    log = design.with_suffix(".gcode.log").read_text()
    assert "operator pause confirmed (--yes or no terminal)" in log
    assert capsys.readouterr().out == ""  # the session never writes to stdout


def test_a_no_at_a_pause_stops_safely_and_resume_on_the_spot_finishes_the_beam(design):
    ui = ScriptedUI(asks=[False], choices=["r"])
    res = PrintSession(ui).run([design], PROFILE)
    assert ui.chosen == ["Resume or abort?"]
    assert any(level == "warning" and "Stopped safely" in text for level, text in ui.notes)
    types = _types(design.with_suffix(".gcode.journal.jsonl"))
    assert types.index("safe_stop") < types.index("resume") < types.index("done")
    assert res["matches_design"] is True and res["decoded"] == [[3, -2, 0, 1]]


@pytest.mark.slow
def test_abort_then_a_later_resume_from_the_journal_finishes_the_beam(design):
    with pytest.raises(VoxfabError) as ei:
        PrintSession(ScriptedUI(asks=[False], choices=["a"])).run([design], PROFILE)
    assert ei.value.exit_code == EXIT_INTERRUPTED and "--resume" in str(ei.value)
    journal = design.with_suffix(".gcode.journal.jsonl")
    assert _types(journal)[-2:] == ["safe_stop", "abort"]
    res = PrintSession(HeadlessUI()).resume(journal)
    assert res["status"] == "done" and res["matches_design"] is True
    again = PrintSession(HeadlessUI()).resume(journal)
    assert again["status"] == "done" and "complete" in again["message"]


def test_options_are_checked_before_anything_is_written(design, tmp_path):
    from fab.errors import BadInput

    with pytest.raises(BadInput, match="--realtime"):
        PrintSession(options=PrintOptions(realtime=-1)).run([design], PROFILE)
    with pytest.raises(BadInput, match="--dispenser-port: needs --port"):
        PrintSession(options=PrintOptions(dispenser_port="/dev/null")).run([design], PROFILE)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.yaml"]


class CtrlCAtPromptUI(ScriptedUI):
    """An operator who presses Ctrl-C at the first question (the terminal raises KeyboardInterrupt)."""

    def ask(self, question, default):
        self.asked.append(question)
        raise KeyboardInterrupt


def test_ctrl_c_at_the_swap_prompt_stops_safely_and_exits_130_without_another_question(design):
    ui = CtrlCAtPromptUI()
    with pytest.raises(VoxfabError) as ei:
        PrintSession(ui).run([design], PROFILE)
    assert ei.value.exit_code == EXIT_INTERRUPTED and "--resume" in str(ei.value)
    assert len(ui.asked) == 1 and "Swap the syringe" in ui.asked[0]
    assert ui.chosen == []  # not "Resume or abort?" again
    journal = design.with_suffix(".gcode.journal.jsonl")
    assert _types(journal)[-2:] == ["safe_stop", "abort"]
    stop = [e for e in read_journal(journal).events if e["type"] == "safe_stop"][-1]
    assert stop["valves_open"] == []  # the safe stop ran: valves closed


def test_a_port_that_does_not_open_leaves_no_log_and_no_journal(design, tmp_path):
    from fab.errors import VoxfabError as VE

    with pytest.raises(VE) as ei:
        PrintSession(ScriptedUI(), PrintOptions(port=str(tmp_path / "no-such-tty"))).run([design], PROFILE)
    assert ei.value.exit_code == 3
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == ["d.gcode", "d.yaml"], left  # the program, no d.gcode.log, no journal


@pytest.mark.slow
def test_ctrl_c_typed_at_the_swap_prompt_in_a_real_terminal_exits_130_at_once(design):
    import os
    import select
    import sys
    import time

    pid, fd = os.forkpty()
    if pid == 0:  # child: voxfab print in a terminal; the one-nozzle profile stops at the first swap
        os.execv(sys.executable, [sys.executable, "-c", "from fab.cli import run; run()", "print",
                                  str(design), "--profile", PROFILE])  # fmt: skip
    out, status = b"", None
    try:
        end = time.monotonic() + 30
        while b"continue printing" not in out and time.monotonic() < end:
            if select.select([fd], [], [], 0.1)[0]:
                out += os.read(fd, 4096)
        assert b"continue printing" in out, out[-500:]
        os.write(fd, b"\x03")  # Ctrl-C typed at the prompt
        end = time.monotonic() + 15
        while status is None and time.monotonic() < end:
            if select.select([fd], [], [], 0.1)[0]:
                try:
                    out += os.read(fd, 4096)
                except OSError:
                    pass
            done, st = os.waitpid(pid, os.WNOHANG)
            status = st if done else None
    finally:
        if status is None:
            os.kill(pid, 9)
            _, status = os.waitpid(pid, 0)
        os.close(fd)
    assert os.waitstatus_to_exitcode(status) == 130, out[-800:]
    assert b"Resume or abort" not in out and b"resume with" in out
    assert _types(design.with_suffix(".gcode.journal.jsonl"))[-2:] == ["safe_stop", "abort"]
