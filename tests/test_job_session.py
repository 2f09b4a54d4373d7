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
