"""Safety review: valves closed and nozzle lifted whatever happens at a printer.

Each test drives a real driver against a virtual firmware over a real pty (or the simulated printer)
and makes something go wrong that the happy path never sees: a progress callback that raises (a full
journal disk, Ctrl-C, click's Abort from a prompt), Ctrl-C at an operator prompt, two prints on one
journal. The firmware's own machine model is the judge of the safe state.
"""

from __future__ import annotations

import contextlib
import errno

import pytest
import typer

from fab.errors import BadInput
from fab.printers.aerotech import AerotechPrinter
from fab.printers.gcode_serial import GcodeSerialPrinter
from fab.virtual.marlin import serve_marlin
from tests.test_aerotech import Rig
from tests.test_aerotech import program as a3200_program
from tests.test_gcode_serial import profile_with
from tests.test_gcode_serial import program as gcode_program

# what a progress callback (journal write, progress bar, prompt) can raise in the streaming thread
CALLBACK_ERRORS = {
    "disk-full": lambda: OSError(errno.ENOSPC, "No space left on device"),
    "ctrl-c": KeyboardInterrupt,
    "click-abort": typer.Abort,  # what click turns Ctrl-C / EOF at a prompt into
    "bad-input": lambda: BadInput("journal: something the workflow refused"),
}


def _valve_open_index(lines: list[str], on: str) -> int:
    """Index of the first command after ``on`` (a valve-on), while the valve is still open."""
    i = lines.index(on) + 1
    while lines[i].lstrip().startswith((";", "//")):
        i += 1
    return i


@pytest.mark.slow
@pytest.mark.parametrize("kind", sorted(CALLBACK_ERRORS))
def test_gcode_serial_callback_raising_with_a_valve_open_still_stops_safely(kind):
    profile = profile_with()
    server, fw = serve_marlin(profile)
    try:
        lines = gcode_program(60)  # a long filament: the valve stays open for 300 lines
        lines += ["M42 P4 S255"] + [f"G1 X{20 + (i % 100) * 0.5:g} Y80 Z1.3 F300" for i in range(300)]
        lines += ["M42 P4 S0", "G0 Z10 F600"]
        k = len(lines) - 250
        seen = {}

        def on_progress(p):
            if p.line_index == k:
                seen["open"] = set(fw.machine.open_valves)
                raise CALLBACK_ERRORS[kind]()

        pr = GcodeSerialPrinter(profile, server.path)
        pr.connect()
        with pytest.raises((OSError, KeyboardInterrupt, typer.Abort, BadInput)):
            pr.run(lines, on_progress=on_progress)
        assert seen["open"] == {0}  # the callback really raised while the valve was open
        # the driver stopped safely before the exception left run(): not only at close()
        assert not fw.machine.open_valves, fw.machine.open_valves
        assert fw.machine.is_safe(), fw.machine.position_mm
        assert pr.status().state in ("aborted", "fault") and pr.status().valves_open == ()
        pr.close()
    finally:
        server.close()
    assert not server.handler_errors


@pytest.mark.parametrize("kind", sorted(CALLBACK_ERRORS))
def test_a3200_callback_raising_with_a_valve_open_still_stops_safely(kind):
    r = Rig(units=False)
    try:
        lines = a3200_program()
        k = _valve_open_index(lines, "$DO[0].X = 1")
        seen = {}

        def on_progress(p):
            if p.line_index == k:
                seen["open"] = set(r.ctl.valves_open)
                raise CALLBACK_ERRORS[kind]()

        pr: AerotechPrinter = r.printer(dispenser_port="none")
        with pytest.raises(Exception) as ei:  # noqa: PT011 - any of the kinds, checked below
            pr.run(lines, on_progress=on_progress)
        assert seen["open"] == {0}
        assert r.ctl.is_safe(), (kind, r.ctl.valves_open, r.ctl.machine.position_mm)
        assert ei.value is not None
    finally:
        r.close()


# ---- voxfab print: Ctrl-C at an operator prompt ---------------------------------------------------
DESIGN = """name: qc
beam: {length_mm: 20, voxel_length_mm: 5, layers: 3}
levels: [3, -2, 0, 1]
field: {magnitude_mT: 40}
"""


def _ctrl_c_at_prompts(monkeypatch):
    """A terminal where the operator presses Ctrl-C at every prompt (click turns it into Abort)."""
    import importlib
    import sys

    def interrupted(prompt=""):
        raise KeyboardInterrupt

    monkeypatch.setattr(sys.stdin, "isatty", lambda: True)
    termui = importlib.import_module(typer.confirm.__module__)  # typer may vendor its own click
    monkeypatch.setattr(termui, "visible_prompt_func", interrupted)


def _events(journal) -> list[str]:
    from fab.journal import read_journal

    return [e["type"] for e in read_journal(journal).events]


@pytest.mark.slow
def test_ctrl_c_at_an_operator_prompt_is_a_safe_stop_exit_130(tmp_path, monkeypatch):
    from fab.errors import EXIT_INTERRUPTED, VoxfabError
    from fab.job.session import print_job
    from fab.profiles import load_profile
    from fab.terminal import TerminalUI

    profile = load_profile("marlin-pneumatic")  # one nozzle: M0 pauses for the syringe swap
    d = tmp_path / "d.yaml"
    d.write_text(DESIGN)
    server, fw = serve_marlin(profile)
    _ctrl_c_at_prompts(monkeypatch)
    try:
        with pytest.raises(VoxfabError) as ei:
            print_job([d], profile.name, port=server.path, ui=TerminalUI(quiet=True))
    finally:
        server.close()
    assert ei.value.exit_code == EXIT_INTERRUPTED and "--resume" in str(ei.value)
    journal = tmp_path / "d.gcode.journal.jsonl"
    assert _events(journal)[-2:] == ["safe_stop", "abort"]  # recorded where it stopped
    assert not fw.machine.open_valves and fw.machine.is_safe()
    assert "operator pause" in (tmp_path / "d.gcode.log").read_text()


# ---- Ctrl-C twice: a second Ctrl-C must not cut the safe stop short ------------------------------
def test_second_ctrl_c_during_the_gcode_safe_stop_does_not_cut_it_short():
    import os
    import signal
    import threading

    assert threading.current_thread() is threading.main_thread()
    profile = profile_with()
    server, fw = serve_marlin(profile)
    armed = {"stop": False, "sent": 0}

    def log(direction, text):  # the operator presses Ctrl-C again as the safe stop starts talking
        if armed["stop"] and direction == ">" and "M110" in text and not armed["sent"]:
            armed["sent"] += 1
            os.kill(os.getpid(), signal.SIGINT)

    try:
        lines = gcode_program(60)
        lines += ["M42 P4 S255"] + [f"G1 X{20 + (i % 100) * 0.5:g} Y80 Z1.3 F300" for i in range(300)]
        lines += ["M42 P4 S0", "G0 Z10 F600"]
        k = len(lines) - 250

        def on_progress(p):
            if p.line_index == k:
                armed["stop"] = True
                raise KeyboardInterrupt  # the first Ctrl-C

        pr = GcodeSerialPrinter(profile, server.path, log=log)
        pr.connect()
        with pytest.raises(KeyboardInterrupt):
            pr.run(lines, on_progress=on_progress)
        assert armed["sent"] == 1  # the second Ctrl-C really came during the safe stop
        assert not fw.machine.open_valves and fw.machine.is_safe(), fw.machine.open_valves
        pr.close()
    finally:
        server.close()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # handler restored


def test_second_ctrl_c_during_the_a3200_safe_stop_does_not_cut_it_short():
    import os
    import signal

    r = Rig(units=False)
    armed = {"stop": False, "sent": 0, "notes": []}

    def log(text):  # Ctrl-C again as the safe stop sends its first valve-off
        if text.startswith("!"):
            armed["notes"].append(text)
        if armed["stop"] and text.startswith("> $DO[") and text.endswith("= 0") and not armed["sent"]:
            armed["sent"] += 1
            os.kill(os.getpid(), signal.SIGINT)

    try:
        lines = a3200_program()
        k = _valve_open_index(lines, "$DO[0].X = 1")

        def on_progress(p):
            if p.line_index == k:
                armed["stop"] = True
                raise KeyboardInterrupt

        pr = r.printer(dispenser_port="none", log=log)
        with pytest.raises(Exception) as ei:  # noqa: PT011 - the driver turns Ctrl-C into exit 130
            pr.run(lines, on_progress=on_progress)
        assert getattr(ei.value, "exit_code", None) == 130
        assert armed["sent"] == 1 and any("Ctrl-C during the safe stop" in n for n in armed["notes"])
        assert r.ctl.is_safe(), (r.ctl.valves_open, r.ctl.machine.position_mm)
    finally:
        r.close()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_third_ctrl_c_gives_up_the_shield():
    import os
    import signal

    from fab.printers.safety import GIVE_UP_AFTER, ctrl_c_deferred

    notes = []
    with pytest.raises(KeyboardInterrupt), ctrl_c_deferred(notes.append):
        for _ in range(GIVE_UP_AFTER):
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):  # let the handler run (it runs between bytecodes)
                pass
    assert len(notes) == GIVE_UP_AFTER
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


@contextlib.contextmanager
def _ctrl_c_at_line(monkeypatch, line: int):
    """Ctrl-C right after the journal records program line ``line`` (or the first one past it)."""
    from fab.journal import Journal

    real = Journal.confirmed

    def confirmed(self, line_index):
        real(self, line_index)
        if line_index >= line:
            raise KeyboardInterrupt

    monkeypatch.setattr(Journal, "confirmed", confirmed)
    try:
        yield
    finally:
        monkeypatch.setattr(Journal, "confirmed", real)


# ---- voxfab print: a full journal disk, a driver whose abort raises ------------------------------
def _capture_printer(monkeypatch) -> list:
    import fab.printers.factory as factory

    made = []
    real = factory.open_printer

    def opener(*a, **kw):
        made.append(real(*a, **kw))
        return made[-1]

    monkeypatch.setattr(factory, "open_printer", opener)
    return made


def test_journal_disk_full_mid_print_stops_safely_with_one_line_naming_the_journal(tmp_path, monkeypatch):
    from fab.errors import VoxfabError
    from fab.job.session import print_job
    from fab.journal import Journal

    d = tmp_path / "d.yaml"
    d.write_text(DESIGN)
    made = _capture_printer(monkeypatch)
    real_confirmed, calls = Journal.confirmed, {"n": 0}

    def confirmed(self, line_index):
        calls["n"] += 1
        if calls["n"] > 40:
            raise OSError(errno.ENOSPC, "No space left on device")
        real_confirmed(self, line_index)

    monkeypatch.setattr(Journal, "confirmed", confirmed)
    with pytest.raises(VoxfabError) as ei:
        print_job([d], "simulated")
    msg = str(ei.value)
    assert ei.value.exit_code == 2 and "\n" not in msg
    assert "d.gcode.journal.jsonl" in msg and "No space left" in msg and "stopped safely" in msg
    pr = made[0]
    assert pr.machine.is_safe() and not pr.machine.open_valves
    assert 0 < len(pr.machine.executed) < 300  # it stopped, it did not print on without a journal
    assert "safe stop" in (tmp_path / "d.gcode.log").read_text()


def test_a_driver_raising_inside_abort_still_records_the_safe_stop(tmp_path, monkeypatch):
    from fab.errors import EXIT_INTERRUPTED, VoxfabError
    from fab.job.session import print_job
    from fab.printers.simulated import SimulatedPrinter

    d = tmp_path / "d.yaml"
    d.write_text(DESIGN)
    real_abort = SimulatedPrinter.abort

    def abort(self):
        real_abort(self)
        raise RuntimeError("driver bug inside abort")

    monkeypatch.setattr(SimulatedPrinter, "abort", abort)
    with _ctrl_c_at_line(monkeypatch, 60), pytest.raises(VoxfabError) as ei:
        print_job([d], "simulated")
    assert ei.value.exit_code == EXIT_INTERRUPTED
    journal = tmp_path / "d.gcode.journal.jsonl"
    assert _events(journal)[-2:] == ["safe_stop", "abort"]
    assert "driver bug inside abort" in (tmp_path / "d.gcode.log").read_text()


# ---- the journal: one print at a time ------------------------------------------------------------
HOLDER = """
import sys, time
from fab.journal import JobInfo, Journal
job = JobInfo(program="p.gcode", content_sha256="ab" * 32, profile="simulated",
              profile_sha256="cd" * 32, lines_total=10)
j = Journal(sys.argv[1], job if sys.argv[2] == "new" else None)
j.confirmed(0)
print("holding", flush=True)
sys.stdin.readline()  # until the test lets go
j.close()
"""


def _hold_journal(path, mode: str):
    import subprocess
    import sys

    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(path), mode],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout.readline().strip() == "holding"
    return proc


def test_a_second_print_on_a_journal_in_use_is_refused_and_writes_nothing(tmp_path):
    from fab.journal import JobInfo, Journal, read_journal

    p = tmp_path / "j.jsonl"
    proc = _hold_journal(p, "new")  # another voxfab print is running this job
    try:
        before = p.read_bytes()
        with pytest.raises(BadInput, match="in use by another voxfab print"):
            Journal(p)  # a resume of the same journal, at the same time
        job = JobInfo(
            program="q.gcode", content_sha256="ef" * 32, profile="simulated", profile_sha256="cd" * 32,
            lines_total=5,
        )  # fmt: skip
        with pytest.raises(BadInput, match="in use by another voxfab print"):
            Journal(p, job)
        assert p.read_bytes() == before  # nothing appended by the refused ones
    finally:
        proc.communicate("\n", timeout=10)
    assert proc.returncode == 0
    with Journal(p) as j:  # once the first print has ended, a resume opens it
        j.confirmed(1)
    assert read_journal(p).last_confirmed == 1


def test_a_new_job_on_a_journal_that_already_holds_one_is_refused(tmp_path):
    from fab.journal import JobInfo, Journal, read_journal

    p = tmp_path / "j.jsonl"
    proc = _hold_journal(p, "new")
    proc.communicate("\n", timeout=10)
    before = p.read_bytes()
    job = JobInfo(
        program="q.gcode", content_sha256="ef" * 32, profile="simulated", profile_sha256="cd" * 32,
        lines_total=5,
    )  # fmt: skip
    with pytest.raises(BadInput, match="already holds a job"):
        Journal(p, job)  # would have appended this job's lines under the other job's header
    assert p.read_bytes() == before and read_journal(p).job.content_sha256 == "ab" * 32


# ---- resume: a program that was moved or edited --------------------------------------------------
def _interrupted_print(tmp_path, monkeypatch, at_line: int = 60):
    """A simulated print stopped by Ctrl-C after ``at_line``; returns (program, journal)."""
    from fab.errors import VoxfabError
    from fab.job.session import print_job

    d = tmp_path / "d.yaml"
    d.write_text(DESIGN)
    with _ctrl_c_at_line(monkeypatch, at_line), pytest.raises(VoxfabError):
        print_job([d], "simulated")
    return tmp_path / "d.gcode", tmp_path / "d.gcode.journal.jsonl"


def test_resume_with_the_program_moved_names_it_and_takes_it_as_argument(tmp_path, monkeypatch):
    from fab.job.session import print_job

    prog, journal = _interrupted_print(tmp_path, monkeypatch)
    moved = tmp_path / "elsewhere" / "beam.gcode"
    moved.parent.mkdir()
    prog.rename(moved)
    with pytest.raises(BadInput, match=r"d\.gcode.*(moved|not there).*voxfab print PROGRAM --resume"):
        print_job([], None, resume=journal)
    res = print_job([moved], None, resume=journal)
    assert res["status"] == "done" and res["matches_design"] is True, res


def test_resume_with_an_edited_program_is_refused_before_anything_moves(tmp_path, monkeypatch):
    from fab.job.session import print_job

    prog, journal = _interrupted_print(tmp_path, monkeypatch)
    edited = tmp_path / "edited.gcode"
    edited.write_text(prog.read_text().replace("G1 ", "G1  ", 1))
    before = journal.read_bytes()
    with pytest.raises(BadInput, match="another job|edited or corrupted"):
        print_job([edited], None, resume=journal)
    prog.write_text(prog.read_text().replace("G1 ", "G1  ", 1))  # edited in place
    with pytest.raises(BadInput, match="another job|edited or corrupted"):
        print_job([], None, resume=journal)
    assert journal.read_bytes() == before


def test_a_resume_after_a_resume_deposits_exactly_the_uninterrupted_print(tmp_path, monkeypatch):
    from fab.errors import VoxfabError
    from fab.job import platelog
    from fab.job.session import print_job

    ref_dir = tmp_path / "ref"
    ref_dir.mkdir()
    (ref_dir / "d.yaml").write_text(DESIGN)
    ref = print_job([ref_dir / "d.yaml"], "simulated")
    _, want = platelog.read_plate(ref["journal"] + ".plate")

    _, journal = _interrupted_print(tmp_path, monkeypatch, at_line=60)
    with _ctrl_c_at_line(monkeypatch, 150), pytest.raises(VoxfabError):
        print_job([], None, resume=journal)  # the first resume, stopped again
    res = print_job([], None, resume=journal)
    assert res["status"] == "done" and res["matches_design"] is True
    _, got = platelog.read_plate(str(journal) + ".plate")

    def rounded(deps):
        return sorted(
            (tuple(round(v, 6) for v in s), tuple(round(v, 6) for v in e), t, k) for s, e, t, k in deps
        )

    assert rounded(got) == rounded(want)  # none missing, none doubled
    assert [e for e in _events(journal) if e in ("resume", "safe_stop", "abort", "done")] == [
        "safe_stop", "abort", "resume", "safe_stop", "abort", "resume", "done",
    ]  # fmt: skip


# ---- Ctrl-C during connect ------------------------------------------------------------------------
def test_ctrl_c_during_the_gcode_handshake_leaves_no_half_open_printer():
    profile = profile_with()
    server, fw = serve_marlin(profile)
    state = {"armed": True}

    def log(direction, text):
        if state["armed"] and direction == ">" and "M110" in text:
            state["armed"] = False
            raise KeyboardInterrupt  # Ctrl-C as the driver synchronises line numbers

    try:
        pr = GcodeSerialPrinter(profile, server.path, log=log)
        with pytest.raises(KeyboardInterrupt):
            pr.connect()
        assert not pr.status().connected  # the port was closed, not left half open
        pr.connect()  # a second connect does the whole handshake again
        pr.run(gcode_program(40))
        assert not fw.machine.open_valves and pr.status().state == "done"
        pr.close()
    finally:
        server.close()


def test_ctrl_c_during_the_a3200_probe_leaves_no_half_open_printer():
    r = Rig(units=False)
    state = {"armed": True}

    def log(text):
        if state["armed"] and text.startswith(">"):
            state["armed"] = False
            raise KeyboardInterrupt

    try:
        pr = r.printer(dispenser_port="none", log=log)
        with pytest.raises(KeyboardInterrupt):
            pr.connect()
        assert not pr.status().connected
        pr.connect()
        assert pr.version  # the probe ran this time: the controller is known
        pr.run(a3200_program())
        assert r.ctl.is_safe()
    finally:
        r.close()


@pytest.mark.slow
def test_a_second_resume_on_a_busy_journal_never_talks_to_the_printer(tmp_path, monkeypatch):
    """Two `voxfab print --resume J` at once: the second must be refused before it opens the port
    (its handshake and resume preamble -- homing! -- would land in the middle of the first print)."""
    from fab.errors import VoxfabError
    from fab.job.session import print_job
    from fab.profiles import load_profile

    profile = load_profile("marlin-pneumatic")
    d = tmp_path / "d.yaml"
    d.write_text(DESIGN)
    server, fw = serve_marlin(profile)
    try:
        with _ctrl_c_at_line(monkeypatch, 60), pytest.raises(VoxfabError):
            print_job([d], profile.name, port=server.path)
        journal = tmp_path / "d.gcode.journal.jsonl"
        proc = _hold_journal(journal, "resume")  # the first resume is running
        try:
            heard = len(fw.received) if hasattr(fw, "received") else None
            executed = list(fw.executed)
            resets = fw.resets
            with pytest.raises(BadInput, match="in use by another voxfab print"):
                print_job([], None, resume=journal)
            assert fw.resets == resets  # the port was never opened (opening it resets the board)
            assert fw.executed == executed  # not one line reached the firmware
            if heard is not None:
                assert len(fw.received) == heard
        finally:
            proc.communicate("\n", timeout=10)
    finally:
        server.close()


@pytest.mark.parametrize("kind", sorted(CALLBACK_ERRORS))
def test_simulated_callback_raising_with_a_valve_open_still_stops_safely(kind, tmp_path):
    from design.designfile import load_design
    from fab.compiler import compile_job
    from fab.emit import emit_program
    from fab.printers.simulated import SimulatedPrinter
    from fab.profiles import load_profile

    profile = load_profile("simulated")
    d = tmp_path / "d.yaml"
    d.write_text(DESIGN)
    lines = emit_program(compile_job([load_design(d)], profile), profile, design_name="qc")
    pr = SimulatedPrinter(profile)
    seen = {}

    def on_progress(p):
        if pr.machine.open_valves and "open" not in seen:
            seen["open"] = set(pr.machine.open_valves)
            raise CALLBACK_ERRORS[kind]()

    with pytest.raises((OSError, KeyboardInterrupt, typer.Abort, BadInput)):
        pr.run(lines, on_progress=on_progress)
    assert seen["open"]
    assert pr.machine.is_safe() and not pr.machine.open_valves


@pytest.mark.slow
def test_log_disk_full_mid_print_on_marlin_stops_safely_naming_the_log(tmp_path, monkeypatch):
    from fab.errors import VoxfabError
    from fab.job import printlog
    from fab.job.session import print_job
    from fab.journal import read_journal
    from fab.profiles import load_profile

    class FullDisk:  # the log file: writes fail once the disk is full
        def __init__(self, fh, after):
            self.fh, self.left = fh, after

        def write(self, text):
            self.left -= 1
            if self.left < 0:
                raise OSError(errno.ENOSPC, "No space left on device")
            return self.fh.write(text)

        def flush(self):
            self.fh.flush()

        def close(self):
            self.fh.close()

    real_init = printlog.PrintLog.__init__

    def init(self, path, journal):
        real_init(self, path, journal)
        self._fh = FullDisk(self._fh, after=300)

    monkeypatch.setattr(printlog.PrintLog, "__init__", init)
    profile = load_profile("marlin-pneumatic")
    d = tmp_path / "d.yaml"
    d.write_text(DESIGN)
    server, fw = serve_marlin(profile)
    try:
        with pytest.raises(VoxfabError) as ei:
            print_job([d], profile.name, port=server.path)
    finally:
        server.close()
    msg = str(ei.value)
    assert ei.value.exit_code == 2 and "d.gcode.log" in msg and "No space left" in msg, msg
    assert not fw.machine.open_valves and fw.machine.is_safe(), fw.machine.position_mm
    st = read_journal(tmp_path / "d.gcode.journal.jsonl")
    assert [e["type"] for e in st.events][-1] == "fault" and 0 < st.last_confirmed < 200
