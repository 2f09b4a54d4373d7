"""AerotechPrinter against the virtual A3200 and virtual Ultimus units, over real ptys and TCP loopback."""

from __future__ import annotations

import threading
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fab.emit.header import make_header
from fab.errors import (
    EXIT_FAULT,
    EXIT_INTERRUPTED,
    EXIT_PRINTER,
    BadInput,
    MachineFault,
    PrinterIOError,
    VoxfabError,
)
from fab.printers.aerotech import AerotechPrinter
from fab.profiles import load_profile
from fab.virtual import a3200, ultimus
from fab.virtual.a3200 import A3200Faults
from fab.virtual.pty import PtyServer
from fab.virtual.ultimus import UltimusFaults

PROFILE = load_profile("aerotech-a3200-dual")
T = 0.3  # link timeout for tests (s)

BODY = [
    "ENABLE X Y Z",  # command 0
    "HOME X Y Z",
    "G71",
    "G76",
    "G90",
    "// @ beam=0 layer=0 voxels=0-0 filament=0",
    "G1 X20 Y20 Z0.3 F40",  # 5
    "$DO[0].X = 1",  # 6
    "DWELL 0.25",  # 7
    "G1 X30 F5",  # 8
    "$DO[0].X = 0",  # 9
    "DWELL 0.15",
    "G1 Z1.3 F10",
    "// tool T0 -> T1",
    "// @ beam=0 layer=0 voxels=0-0 filament=1",
    "G1 X70 Y20.48 Z1.3 F40",  # T1 sits 50 mm to +X: plate X20
    "G1 Z0.3 F10",
    "$DO[1].X = 1",
    "G1 X80 F5",
    "$DO[1].X = 0",
    "G1 Z10 F10",
    "G1 X0 Y0 Z30 F40",
    "DISABLE X Y Z",
]
COMMANDS = [ln for ln in BODY if not ln.startswith("//")]
EXPECTED_DEPOSITS = [  # hand-computed, plate frame: (start, end, tool)
    ((20.0, 20.0, 0.3), (30.0, 20.0, 0.3), 0),
    ((20.0, 20.48, 0.3), (30.0, 20.48, 0.3), 1),
]


def program(body=BODY, profile=PROFILE):
    return make_header(body, profile, design_name="test") + list(body)


class Rig:
    """A virtual A3200 and two virtual Ultimus units, served on ptys (or TCP)."""

    def __init__(self, transport="pty", faults=None, unit_faults=None, units=True):
        self.server, self.address, self.ctl = a3200.serve(PROFILE, transport=transport, faults=faults)
        self.units = {}
        self._servers = [self.server]
        for name in ("ultimus0", "ultimus1") if units else ():
            srv, addr, unit = ultimus.serve(transport="pty", faults=(unit_faults or {}).get(name))
            self._servers.append(srv)
            self.units[name] = (addr, unit)
        self.printers = []

    def printer(self, **kw):
        kw.setdefault("timeout_s", T)
        ports = kw.pop("dispenser_port", {n: a for n, (a, _) in self.units.items()})
        pr = AerotechPrinter(PROFILE, self.address, ports, **kw)
        self.printers.append(pr)
        return pr

    def deposits(self):
        return [(d.start_xyz_plate, d.end_xyz_plate, d.tool) for d in self.ctl.machine.deposits]

    def close(self):
        for pr in self.printers:
            pr.close()
        for s in self._servers:
            s.close()


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


# ---- a job ----------------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("transport", ["pty", "tcp"])
def test_job_runs_sets_pressures_and_deposits(transport):
    r = Rig(transport)
    try:
        pr = r.printer()
        seen = []
        pr.run(program(), on_progress=seen.append)
        # the controller executed exactly the program's commands, in order, and nothing else
        cmds = [ln for ln in r.ctl.state.received if not ln.startswith("~")]
        assert cmds == COMMANDS
        assert r.deposits() == EXPECTED_DEPOSITS
        assert r.ctl.is_safe() and r.ctl.state.acknowledged == 0
        # pressures: each unit in psi, steady mode, at its ink's pressure (profile: 30 and 25 psi)
        for name, psi in (("ultimus0", 30.0), ("ultimus1", 25.0)):
            s = r.units[name][1].state
            assert (s.units, s.mode, s.pressure_psi) == ("00", "steady", psi)
            assert s.commands == ["E6  00", "MT  ", f"PS  {int(psi * 10):04d}"]
        st = pr.status()
        assert st.state == "done" and st.valves_open == () and st.position_mm == (0.0, 0.0, 30.0)
        assert st.extra["pressures_psi"] == {"ultimus0": 30.0, "ultimus1": 25.0}
        # progress: one report per confirmed command, in order, with the latest provenance line
        assert [p.confirmed for p in seen] == list(range(1, len(COMMANDS) + 1))
        assert [program()[p.line_index] for p in seen] == COMMANDS
        assert seen[-1].comment == "// @ beam=0 layer=0 voxels=0-0 filament=1" and seen[0].comment is None
    finally:
        r.close()


def test_pressures_are_set_before_any_motion(rig):
    order = []  # (unit, AeroBasic commands the controller had received) when a unit got a packet end
    for name, (_, unit) in rig.units.items():
        feed = unit.feed

        def spy(data, feed=feed, name=name):
            if b"\x03" in data:
                order.append((name, rig.ctl.state.commands))
            return feed(data)

        unit.feed = spy
    rig.printer().run(program())
    assert [n for n, _ in order] == ["ultimus0"] * 3 + ["ultimus1"] * 3
    assert all(n_ctl == 0 for _, n_ctl in order)


def test_compiled_job_through_the_driver_decodes_to_the_design_levels(rig):
    import fab.compiler as compiler
    import fab.decode as decode
    from design.designfile import Beam, Design, Field
    from fab.emit import emit_program

    designs = [
        Design(
            beam=Beam(10, 2, 3, width_mm=1.44), levels=(3, -2, 1, 0, -3), field=Field(40.0, 90.0), name="a"
        ),
        Design(beam=Beam(8, 2, 2, width_mm=0.96), levels=(-2, 2, 1, -1), field=Field(40.0, 90.0), name="b"),
    ]
    tp = compiler.compile_job(designs, PROFILE)
    lines = emit_program(tp, PROFILE, design_name="ab")
    rig.printer().run(lines)
    fil = [(d.start_xyz_plate, d.end_xyz_plate, d.tool, d.ink) for d in rig.ctl.machine.deposits]
    assert decode.decode_filaments(fil, tp.beams, PROFILE) == [d.levels for d in designs]
    assert rig.ctl.is_safe()


# ---- faults ----------------------------------------------------------------------------------------
def test_controller_fault_mid_program_stops_safely_with_the_controllers_text():
    text = "X axis: Position Error fault (position error exceeded PositionErrorThreshold)"
    r = Rig(faults=A3200Faults(fault_at=8, fault_text=text))  # command 8: the first print move
    try:
        pr = r.printer()
        with pytest.raises(MachineFault) as ei:
            pr.run(program())
        assert ei.value.exit_code == EXIT_FAULT
        msg = str(ei.value)
        assert text in msg and "'G1 X30 F5'" in msg and "valves closed, nozzle lifted" in msg
        # the virtual controller is really safe: every valve closed, nozzle at the safe Z
        assert r.ctl.valves_open == set() and r.ctl.is_safe()
        assert r.ctl.machine.position_mm[2] == pytest.approx(PROFILE.process.safe_z_mm)
        # it stays faulted: never acknowledged behind the operator's back
        assert "ACKNOWLEDGEALL" not in r.ctl.state.received and r.ctl.state.faulted
        assert pr.status().state == "fault" and text in pr.status().last_error
        assert "~LASTERROR" in r.ctl.state.received
        # the next job is refused before anything is sent
        n = len(r.ctl.state.received)
        with pytest.raises(MachineFault, match="unacknowledged fault"):
            pr.run(program())
        assert len(r.ctl.state.received) == n
        # only when the operator confirms: exactly one ACKNOWLEDGEALL, then printing works again
        pr.acknowledge_faults()
        assert r.ctl.state.received.count("ACKNOWLEDGEALL") == 1 and not r.ctl.state.faulted
        r.ctl.faults.fault_at = None
        pr.run(program())
        assert pr.status().state == "done"
    finally:
        r.close()


def test_a_fresh_driver_sees_an_already_faulted_controller(rig):
    rig.ctl.handle_line("ENABLE X Y Z")
    rig.ctl.handle_line("G1 X999 F5")
    pr = rig.printer()
    pr.connect()
    assert pr.status().state == "fault" and "CW software limit fault" in pr.status().last_error
    with pytest.raises(MachineFault, match="CW software limit fault"):
        pr.run(program())
    assert "ACKNOWLEDGEALL" not in rig.ctl.state.received


def test_out_of_travel_line_is_a_fault_with_the_limit_text(rig):
    body = BODY[:9] + ["G1 X310 F5"] + BODY[9:]
    pr = rig.printer()
    with pytest.raises(
        MachineFault, match=r"X axis: CW software limit fault \(target 310 mm, travel 0..300 mm\)"
    ):
        pr.run(program(body))
    assert rig.ctl.is_safe()


def test_unknown_command_is_refused_and_named(rig):
    body = BODY[:9] + ["G99 X1"] + BODY[9:]
    with pytest.raises(MachineFault, match=r"rejected program line 19 \('G99 X1'\) as an invalid command"):
        rig.printer().run(program(body))
    assert rig.ctl.is_safe() and not rig.ctl.state.faulted


@pytest.mark.parametrize(
    ("faults", "match"),
    [
        (A3200Faults(garble_at=8, seed=2), "garbled reply"),
        (A3200Faults(timeout_at=8), r"timed out executing it \('\$'\)"),
    ],
)
def test_garbled_or_timed_out_reply_is_an_io_error_and_stops_safely(faults, match):
    r = Rig(faults=faults)
    try:
        with pytest.raises(PrinterIOError, match=match) as ei:
            r.printer().run(program())
        assert ei.value.exit_code == EXIT_PRINTER and "stopped safely" in str(ei.value)
        assert r.ctl.is_safe()
    finally:
        r.close()


@pytest.mark.slow
def test_controller_going_silent_mid_program(rig):
    rig.ctl.faults.silent_from = 6  # "$DO[0].X = 1" is never answered, nor is the probe
    t0 = time.monotonic()
    with pytest.raises(PrinterIOError, match="does not answer the probe: valve state unknown"):
        rig.printer().run(program())
    assert time.monotonic() - t0 < 10 * T


@pytest.mark.slow
def test_dropped_tcp_link_reconnects_to_stop_safely():
    r = Rig("tcp", faults=A3200Faults(drop_at=8))
    try:
        with pytest.raises(PrinterIOError, match=r"lost: .*stopped safely: valves closed") as ei:
            r.printer().run(program())
        assert ei.value.exit_code == EXIT_PRINTER
        assert r.server.drops == 1 and r.ctl.is_safe()
    finally:
        r.close()


def test_dropped_pty_link_reports_unknown_valve_state():
    r = Rig("pty", faults=A3200Faults(drop_at=8))
    try:
        with pytest.raises(PrinterIOError, match="valve state unknown, check the machine"):
            r.printer().run(program())
    finally:
        r.close()


# ---- bad ports ----------------------------------------------------------------------------------------
@pytest.mark.slow
def test_silent_controller_wrong_port_and_not_a_printer():
    r = Rig(faults=A3200Faults(silent=True))
    try:
        with pytest.raises(PrinterIOError, match="no A3200 answering") as ei:
            r.printer().connect()
        assert ei.value.exit_code == EXIT_PRINTER
    finally:
        r.close()
    with pytest.raises(PrinterIOError, match="cannot open A3200 port /dev/no-such-a3200"):
        AerotechPrinter(PROFILE, "/dev/no-such-a3200", "none", timeout_s=T).connect()
    free = a3200.TcpServer(lambda data: b"")
    port = free.port
    free.close()  # nobody listens there now
    with pytest.raises(PrinterIOError, match="cannot open A3200 port socket://127.0.0.1"):
        AerotechPrinter(PROFILE, f"socket://127.0.0.1:{port}", "none", timeout_s=T).connect()
    for answer in (b"hello?\n", None):  # a chatty device, and one that echoes what it gets
        srv = PtyServer((lambda data, a=answer: a) if answer else (lambda data: data))
        try:
            with pytest.raises(PrinterIOError, match="answers, but not as an A3200"):
                AerotechPrinter(PROFILE, srv.start(), "none", timeout_s=T).connect()
        finally:
            srv.close()


@pytest.mark.slow
def test_silent_dispenser_fails_the_job_before_any_motion():
    r = Rig(unit_faults={"ultimus1": UltimusFaults(silent=True)})
    try:
        with pytest.raises(PrinterIOError, match="ultimus1: .*no answer to ENQ"):
            r.printer().run(program())
        assert r.ctl.state.commands == 0  # no AeroBasic command reached the controller
    finally:
        r.close()


# ---- abort, pause, operator --------------------------------------------------------------------------
@pytest.mark.slow
def test_abort_at_every_line_leaves_the_controller_safe():
    lines = program()
    indices = [i for i, ln in enumerate(lines) if ln in COMMANDS]
    for k in indices:
        r = Rig(units=False)
        try:
            pr = r.printer(dispenser_port="none")

            def hook(p, k=k, pr=pr):
                if p.line_index == k:
                    pr.abort()

            with pytest.raises(VoxfabError) as ei:
                pr.run(lines, on_progress=hook)
            assert ei.value.exit_code == EXIT_INTERRUPTED, k
            assert r.ctl.is_safe(), (k, r.ctl.valves_open, r.ctl.machine.position_mm)
            assert pr.status().state == "aborted"
            executed = [ln for ln in r.ctl.state.received if ln in COMMANDS]
            assert executed[: COMMANDS.index(lines[k]) + 1] == COMMANDS[: COMMANDS.index(lines[k]) + 1]
        finally:
            r.close()


def test_abort_from_another_thread_during_a_long_job(rig):
    body = BODY[:7] + ["$DO[0].X = 1"] + [f"G1 X{20 + (i % 2):d} F5" for i in range(3000)] + ["$DO[0].X = 0"]
    pr = rig.printer(dispenser_port="none")
    started = threading.Event()
    errors = []

    def job():
        try:
            pr.run(program(body), on_progress=lambda p: started.set())
        except VoxfabError as exc:
            errors.append(exc)

    t = threading.Thread(target=job)
    t.start()
    assert started.wait(5)
    pr.abort()
    t.join(10)
    assert errors and errors[0].exit_code == EXIT_INTERRUPTED
    assert rig.ctl.is_safe()
    assert len([ln for ln in rig.ctl.state.received if ln.startswith("G1 X2")]) < 3000


def test_pause_holds_between_filaments_and_resume_finishes(rig):
    pr = rig.printer(dispenser_port="none")
    snapshot = {}
    lines = program()
    on_index = lines.index("$DO[0].X = 1")

    def hook(p):
        if p.line_index == on_index:
            pr.pause()  # a valve is open: the driver goes on to the end of the filament

            def later():
                time.sleep(0.3)
                snapshot.update(
                    state=pr.status().state, last=rig.ctl.state.received[-1], valves=set(rig.ctl.valves_open)
                )
                pr.resume()

            threading.Thread(target=later).start()

    pr.run(lines, on_progress=hook)
    assert snapshot == {"state": "paused", "last": "$DO[0].X = 0", "valves": set()}
    assert pr.status().state == "done" and rig.deposits() == EXPECTED_DEPOSITS


def test_operator_pause_callback_replaces_the_controller_pause(rig):
    body = BODY[:12] + ['MSGPAUSE 0, "swap to the inactive ink"'] + BODY[12:]
    asked = []
    first = rig.printer(on_operator_pause=asked.append)
    first.run(program(body))
    first.close()  # ports are opened exclusively: one driver at a time
    assert asked == ["swap to the inactive ink"]
    assert not any(ln.startswith("MSGPAUSE") for ln in rig.ctl.state.received)
    # without a callback the pause goes to the controller (which waits for its operator)
    rig.ctl.handle_line("~RESETCONTROLLER")
    rig.printer().run(program(body))
    assert any(ln.startswith("MSGPAUSE") for ln in rig.ctl.state.received)


def test_the_printer_operator_hook_answers_the_pause_and_false_stops_safely(rig):
    """``operator`` (the Printer interface's hook) as ``on_operator_pause``: True goes on, False is
    an interrupt (exit 130) after a safe stop."""
    body = BODY[:12] + ['MSGPAUSE 0, "swap to the inactive ink"'] + BODY[12:]
    asked = []
    pr = rig.printer()
    pr.operator = lambda message: asked.append(message) or True
    pr.run(program(body))
    pr.close()
    assert asked == ["swap to the inactive ink"] and pr.status().state == "done"
    assert not any(ln.startswith("MSGPAUSE") for ln in rig.ctl.state.received)
    no = rig.printer()
    no.operator = lambda message: False
    with pytest.raises(VoxfabError) as ei:
        no.run(program(body))
    assert ei.value.exit_code == EXIT_INTERRUPTED and rig.ctl.is_safe()


def test_the_log_hook_takes_the_printer_form_direction_and_text(rig):
    log = []
    pr = rig.printer(dispenser_port="none")
    pr.log = lambda direction, text: log.append((direction, text))
    pr.run(program())
    assert [t for d, t in log if d == ">"] == rig.ctl.state.received
    assert [t for d, t in log if d == "<"] == rig.ctl.state.replies


def test_program_left_open_is_closed_and_lifted_at_the_end(rig):
    body = BODY[:9]  # ends printing: valve 0 open, nozzle at Z0.3
    pr = rig.printer(dispenser_port="none")
    pr.run(program(body))
    assert rig.ctl.is_safe() and pr.status().valves_open == ()


# ---- bad input -----------------------------------------------------------------------------------------
def test_header_must_match_the_profile_and_the_body(rig):
    other = load_profile("simulated")
    pr = rig.printer(dispenser_port="none")
    with pytest.raises(BadInput):
        pr.run(make_header(BODY, other, design_name="x") + BODY)
    edited = program()
    edited[-2] = "G1 X0 Y0 Z20 F40"
    with pytest.raises(BadInput, match="content_sha256"):
        pr.run(edited)
    with pytest.raises(BadInput, match="no voxfab header"):
        pr.run(BODY)
    assert rig.ctl.state.received == []  # nothing reached the controller


def test_dispenser_port_forms(rig):
    a0, a1 = rig.units["ultimus0"][0], rig.units["ultimus1"][0]
    pr = AerotechPrinter(PROFILE, rig.address, f"ultimus0={a0},ultimus1={a1}")
    assert pr.dispenser_ports == {"ultimus0": a0, "ultimus1": a1}
    assert AerotechPrinter(PROFILE, rig.address, "none").dispenser_ports == {}
    # default: the profile's ports
    assert AerotechPrinter(PROFILE, rig.address).dispenser_ports == {
        "ultimus0": "/dev/ttyUSB0",
        "ultimus1": "/dev/ttyUSB1",
    }
    for bad, match in [
        (a0, "give name=port,name=port"),
        ("ultimus9=/dev/x", "unknown dispenser 'ultimus9'"),
        ("ultimus0=", "expected name=port"),
    ]:
        with pytest.raises(BadInput, match=match):
            AerotechPrinter(PROFILE, rig.address, bad)
    with pytest.raises(BadInput, match="dialect is 'gcode'"):
        AerotechPrinter(load_profile("simulated"), rig.address)


FAULT_KINDS = {
    "fault": (lambda k: A3200Faults(fault_at=k), MachineFault, EXIT_FAULT),
    "garble": (lambda k: A3200Faults(garble_at=k, seed=k), PrinterIOError, EXIT_PRINTER),
    "timeout": (lambda k: A3200Faults(timeout_at=k), PrinterIOError, EXIT_PRINTER),
}


@pytest.mark.slow
@settings(max_examples=15, deadline=None)
@given(k=st.integers(0, len(COMMANDS) - 1), kind=st.sampled_from(sorted(FAULT_KINDS)))
def test_any_fault_at_any_line_ends_safe_with_the_documented_exit_code(k, kind):
    make, error, code = FAULT_KINDS[kind]
    r = Rig(faults=make(k), units=False)
    try:
        pr = r.printer(dispenser_port="none")
        with pytest.raises(error) as ei:
            pr.run(program())
        assert ei.value.exit_code == code
        assert r.ctl.is_safe(), (kind, k, r.ctl.valves_open, r.ctl.machine.position_mm)
        assert "ACKNOWLEDGEALL" not in r.ctl.state.received
        assert "\n" not in str(ei.value)  # one line for the CLI
    finally:
        r.close()


@pytest.mark.slow
def test_abort_during_a_long_move_uses_a_second_tcp_link():
    # the controller answers a move when it is done: G1 X300 F5 takes 56 s, here x0.25 = 14 s
    server, address, ctl = a3200.serve(PROFILE, transport="tcp", time_scale=0.25)
    body = BODY[:7] + ["$DO[0].X = 1", "G1 X300 F5", "$DO[0].X = 0", "G1 Z10 F10"]
    pr = AerotechPrinter(PROFILE, address, "none", timeout_s=T)
    errors = []
    try:
        t = threading.Thread(target=lambda: _run_catching(pr, program(body), errors))
        t.start()
        deadline = time.monotonic() + 10
        while (
            not ctl.state.received or ctl.state.received[-1] != "G1 X300 F5"
        ) and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.2)  # the move is under way
        t0 = time.monotonic()
        pr.abort()
        t.join(10)
        assert time.monotonic() - t0 < 3.0  # not the 14 s the move would take
        assert errors and errors[0].exit_code == EXIT_INTERRUPTED
        assert server.connections == 2 and ctl.state.aborts >= 1
        assert ctl.is_safe() and "ACKNOWLEDGEALL" not in ctl.state.received
    finally:
        pr.close()
        server.close()


def _run_catching(pr, lines, errors):
    try:
        pr.run(lines)
    except VoxfabError as exc:
        errors.append(exc)


def test_one_dispenser_cannot_hold_two_pressures(rig):
    import dataclasses

    tools = tuple(dataclasses.replace(t, dispenser="ultimus0") for t in PROFILE.tools)
    shared = dataclasses.replace(PROFILE, tools=tools)
    pr = AerotechPrinter(shared, rig.address, rig.units["ultimus0"][0], timeout_s=T)
    with pytest.raises(BadInput, match="dispenser ultimus0: tools need 30 and 25 psi"):
        pr.run(make_header(BODY, shared, design_name="x") + BODY)
    assert rig.ctl.state.commands == 0
    assert pr.status().state == "aborted"
    pr.close()


def test_a_task_error_without_axis_fault_is_seen_at_connect(rig):
    rig.ctl.handle_line("G1 X10 F5")  # axes not enabled: a task error, no axis fault bit
    assert rig.ctl.state.faulted and not any(rig.ctl.state.axis_fault.values())
    pr = rig.printer()
    pr.connect()
    assert pr.status().state == "fault" and "ENABLE X first" in pr.status().last_error


def test_log_hook_sees_every_line_both_ways(rig):
    log = []
    pr = rig.printer(dispenser_port="none", log=log.append)
    pr.run(program())
    sent = [t[2:] for t in log if t.startswith("> ")]
    got = [t[2:] for t in log if t.startswith("< ")]
    assert sent == rig.ctl.state.received  # every command, queries and safe-stop lines included
    assert got == rig.ctl.state.replies
    assert [s for s in sent if not s.startswith("~")] == COMMANDS


def test_a_pty_that_vanishes_after_connect_is_a_printer_io_error():
    # the device goes away (USB cable pulled): writes fail with EIO or tcdrain with termios.error
    server, address, ctl = a3200.serve(PROFILE, transport="pty")
    pr = AerotechPrinter(PROFILE, address, "none", timeout_s=T)
    try:
        pr.connect()
        server.close()
        with pytest.raises(PrinterIOError, match="lost") as ei:
            pr.run(program())
        assert ei.value.exit_code == EXIT_PRINTER and "valve state unknown" in str(ei.value)
    finally:
        pr.close()
        server.close()
