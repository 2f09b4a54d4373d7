"""What callers may ask every Printer (fab/printers/base.py): the defaults, and each back end's
answers, so nothing outside fab/printers/ needs to ask which printer it has."""

from __future__ import annotations

import dataclasses

import pytest

from fab.printers.aerotech import AerotechPrinter
from fab.printers.base import Printer, Status
from fab.printers.factory import open_printer
from fab.printers.gcode_serial import GcodeSerialPrinter
from fab.printers.machine import Machine
from fab.printers.safety import safe_z_mm
from fab.printers.simulated import SimulatedPrinter
from fab.profiles import load_profile

MARLIN = load_profile("marlin-pneumatic")
A3200 = load_profile("aerotech-a3200-dual")
SIM = load_profile("simulated")


class Bare(Printer):
    """The least a back end implements."""

    def connect(self) -> None: ...

    def run(self, lines, on_progress=None, start_at=0) -> None: ...

    def pause(self) -> None: ...

    def resume(self) -> None: ...

    def abort(self) -> None: ...

    def status(self) -> Status:
        return Status(connected=False, state="idle")

    def close(self) -> None: ...


def test_the_defaults_describe_a_printer_that_answers_once_a_line_has_run():
    p = Bare()
    assert p.log is None and p.operator is None
    assert not p.reports_execution and not p.logs_lines and not p.verify_header
    assert not p.acknowledges_faults and not p.supports_realtime and p.realtime == 0.0
    assert p.kind == "Bare"
    assert p.machine_position() is None and p.machine_valves_open() is None


def test_hooks_that_would_never_be_called_do_not_exist():
    p = Bare()
    assert not hasattr(p, "on_executed") and not hasattr(p, "acknowledge_faults")
    with pytest.raises(AttributeError, match="reports_execution"):
        p.on_executed = lambda index, comment: None
    with pytest.raises(AttributeError, match="acknowledges_faults"):
        p.acknowledge_faults()
    p.log = lambda direction, text: None  # the settable hooks are
    p.operator = lambda message: True


def test_simulated_answers():
    p = SimulatedPrinter(SIM)
    assert p.kind == "SimulatedPrinter"
    assert not p.reports_execution and not p.logs_lines  # its caller logs the confirmed lines
    assert p.verify_header and p.acknowledges_faults and p.supports_realtime
    assert callable(p.acknowledge_faults) and not hasattr(p, "on_executed")
    p.realtime = 5.0
    assert p.realtime == 5.0
    assert not SimulatedPrinter(SIM, verify_header=False).verify_header


def test_gcode_serial_answers():
    p = GcodeSerialPrinter(MARLIN, "loop://")
    assert p.kind == "GcodeSerialPrinter"
    assert p.reports_execution and p.logs_lines  # ok = queued; the wire goes to its log hook
    assert not p.verify_header and not p.acknowledges_faults and not p.supports_realtime
    assert p.on_executed is None and not hasattr(p, "acknowledge_faults")
    seen = []
    p.on_executed = lambda index, comment: seen.append(index)
    p.on_executed(3, None)
    assert seen == [3]
    assert p.machine_position() is None  # Marlin resets when the port opens: it cannot know


def test_aerotech_answers():
    p = AerotechPrinter(A3200, "socket://127.0.0.1:9", dispenser_port="none")
    assert p.kind == "AerotechPrinter"
    assert not p.reports_execution and p.logs_lines and p.acknowledges_faults
    assert p.verify_header  # a program without a header is refused
    assert not AerotechPrinter(A3200, "socket://127.0.0.1:9", "none", verify_header=False).verify_header
    assert not p.supports_realtime and not hasattr(p, "on_executed")


def test_aerotech_log_takes_either_hook_form():
    p = AerotechPrinter(A3200, "socket://127.0.0.1:9", dispenser_port="none")
    pairs, texts = [], []
    p.log = lambda direction, text: pairs.append((direction, text))
    p._line_log("> G1 X1")
    p.log = texts.append
    p._line_log("< %")
    assert pairs == [(">", "G1 X1")] and texts == ["< %"]


def test_aerotech_operator_becomes_the_pause_answer():
    p = AerotechPrinter(A3200, "socket://127.0.0.1:9", dispenser_port="none")
    assert p._pause_hook() is None
    older = []
    p.on_operator_pause = older.append
    assert p._pause_hook() == older.append
    p.operator = lambda message: False
    with pytest.raises(KeyboardInterrupt):
        p._pause_hook()("swap")


def test_open_printer_gives_each_kind():
    assert open_printer(SIM).kind == "SimulatedPrinter"
    assert open_printer(MARLIN).kind == "SimulatedPrinter"  # no port: a dry run
    assert open_printer(MARLIN, "loop://").kind == "GcodeSerialPrinter"
    assert open_printer(A3200, "socket://127.0.0.1:9", dispenser_port="none").kind == "AerotechPrinter"


@pytest.mark.parametrize("profile", [SIM, MARLIN, A3200])
def test_one_safe_z_for_every_back_end(profile):
    z = safe_z_mm(profile)
    assert z == Machine(profile).safe_z_mm
    assert z == min(
        profile.motion.z.max_mm,
        profile.process.safe_z_mm + max(0.0, *(t.offset_mm[2] for t in profile.tools)),
    )
    if profile is A3200:
        assert AerotechPrinter(profile, "socket://127.0.0.1:9", dispenser_port="none").safe_z_mm == z


def test_safe_z_counts_the_lowest_nozzle_and_stops_at_the_top_of_travel():
    tools = tuple(dataclasses.replace(t, offset_mm=(0.0, 0.0, 2.5)) for t in MARLIN.tools)
    raised = dataclasses.replace(MARLIN, tools=tools)
    assert safe_z_mm(raised) == min(MARLIN.motion.z.max_mm, MARLIN.process.safe_z_mm + 2.5)
    high = dataclasses.replace(
        MARLIN, process=dataclasses.replace(MARLIN.process, safe_z_mm=MARLIN.motion.z.max_mm + 50.0)
    )
    assert safe_z_mm(high) == MARLIN.motion.z.max_mm
