"""The virtual A3200: ASCII-interface replies byte-exact, strict AeroBasic, faults, over a real pty and TCP."""

from __future__ import annotations

import itertools
import re

import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st

from fab.profiles import load_profile
from fab.virtual.a3200 import (
    AXISFAULT_CW_SOFTWARE_LIMIT,
    DRIVESTATUS_ENABLED,
    A3200Faults,
    VirtualA3200,
    serve,
)

PROFILE = load_profile("aerotech-a3200-dual")
START = ["ENABLE X Y Z", "HOME X Y Z", "G71", "G76", "G90"]


def ctl(**faults) -> VirtualA3200:
    return VirtualA3200(PROFILE, A3200Faults(**faults) if faults else None)


def run(c: VirtualA3200, lines: list[str]) -> list[str | None]:
    return [c.handle_line(ln) for ln in lines]


# ---- reply codes -------------------------------------------------------------------------------------
def test_every_reply_is_one_line_starting_with_a_code():
    c = ctl()
    out = c.feed(b"~VERSION\nENABLE X Y Z\nG99\nG1 X500 F5\n~LASTERROR\n")
    lines = out.split(b"\n")
    assert lines[-1] == b"" and len(lines) == 6
    assert re.fullmatch(rb"%\d+\.\d+\.\d+\.\d+", lines[0])  # MAJOR.MINOR.REVISION.BUILD
    assert lines[1] == b"%"
    assert lines[2] == b"!"  # unknown command: CommandInvalidCharacter
    assert lines[3] == b"#"  # X out of travel (and not homed): CommandFaultCharacter
    assert lines[4].startswith(b"%")


@pytest.mark.parametrize(
    "line",
    ["G99", "FOO X1", "G1 X1..2 F5", "G1 Q5 F5", "DWELL", "ENABLE W", "$DO[0].X = 2", "ACKNOWLEDGEALL X"],
)
def test_invalid_lines_answer_bang(line):
    c = ctl()
    run(c, START)
    assert c.handle_line(line) == "!"
    assert not c.state.faulted  # a syntax error does not fault the controller


def test_out_of_travel_is_a_fault_with_the_controllers_text():
    c = ctl()
    run(c, START)
    assert c.handle_line("G1 X20 Y20 Z1 F40") == "%"
    assert c.handle_line("G1 X300.5 F40") == "#"
    err = c.handle_line("~LASTERROR")
    assert err == "%X axis: CW software limit fault (target 300.5 mm, travel 0..300 mm)"
    fault_x, fault_y = c.handle_line("~STATUS (X, AxisFault) (Y, AxisFault)")[1:].split()
    assert int(fault_x) & AXISFAULT_CW_SOFTWARE_LIMIT and fault_y == "0"
    assert c.handle_line("~STATUS (1, TaskState)") == "%8"  # TASKSTATE_Error
    assert c.machine.position_mm == (20.0, 20.0, 1.0)  # the faulting move was not made
    assert c.handle_line("G1 Z-1 F10") == "#"
    assert "CCW software limit" not in c.state.fault_text  # the first fault stays latched


def test_faulted_controller_only_accepts_a_safe_stop_until_acknowledged():
    c = ctl()
    run(c, START + ["G1 X20 Y20 Z0.3 F40", "$DO[0].X = 1", "G1 X400 F5"])
    assert c.state.faulted and c.valves_open == {0}
    # printing on is refused
    for line in ("G1 X30 F5", "$DO[1].X = 1", "G1 Z0.1 F10", "DWELL 1", "G91"):
        assert c.handle_line(line) == "#", line
    assert "acknowledge with ACKNOWLEDGEALL" in c.handle_line("~LASTERROR")
    # a safe stop is accepted: outputs off, ABORT, a lift straight up
    for line in ("$DO[0].X = 0", "$DO[1].X = 0", "ABORT X Y Z", "G90", "G1 Z10 F10"):
        assert c.handle_line(line) == "%", line
    assert c.is_safe()
    assert c.handle_line("ACKNOWLEDGEALL") == "%"
    assert c.handle_line("~STATUS (X, AxisFault)") == "%0"
    assert c.handle_line("G1 X30 F5") == "%"
    assert c.state.acknowledged == 1


def test_status_reports_positions_and_drive_bits():
    c = ctl()
    assert int(c.handle_line("~STATUS (X, DriveStatus)")[1:]) & DRIVESTATUS_ENABLED == 0
    run(c, START + ["G1 X12.5 Y7.25 Z3 F40", "$DO[1].X = 1"])
    reply = c.handle_line(
        "~STATUS (X, ProgramPositionCommand) (Y, ProgramPositionFeedback) (Z, PositionCommand)"
    )
    assert [float(v) for v in reply[1:].split()] == [12.5, 7.25, 3.0]
    assert int(c.handle_line("~STATUS (Z, DriveStatus)")[1:]) & DRIVESTATUS_ENABLED
    assert c.handle_line("~STATUS (X, DigitalOutput)") == "%2"  # bit 1 set
    assert c.handle_line("~STATUS (X, Bogus)") == "!"
    assert c.handle_line("~STATUS X, AxisFault") == "!"


def test_interface_commands():
    c = ctl()
    assert run(c, ["~INITQUEUE 1", "~TASK 1", "~STOPTASK", "~TASK 99", "~TASK", "~NOPE"]) == [
        "%",
        "%",
        "%",
        "!",
        "!",
        "!",
    ]
    run(c, START + ["G1 X500 F5"])
    assert c.state.faulted
    assert c.handle_line("~RESETCONTROLLER") == "%"
    assert not c.state.faulted and c.machine.position_mm == c.machine.home_mm


def test_deposits_are_recorded_in_plate_coordinates():
    # T1 sits 50 mm to +X: a machine move X60 -> X70 with T1's valve open is plate X10 -> X20.
    c = ctl()
    run(
        c,
        START
        + ["G1 X60 Y20 Z0.3 F40", "$DO[1].X = 1", "DWELL 0.2", "G1 X70 F5", "$DO[1].X = 0", "G1 Z10 F10"],
    )
    (dep,) = c.machine.deposits
    assert (
        dep.tool == 1 and dep.start_xyz_plate == (10.0, 20.0, 0.3) and dep.end_xyz_plate == (20.0, 20.0, 0.3)
    )
    assert c.is_safe()


def test_msgpause_is_confirmed_by_the_virtual_operator():
    c = ctl()
    run(c, START)
    assert c.handle_line('MSGPAUSE 0, "load the inactive ink"') == "%"
    assert c.handle_line("G1 X1 F5") == "%"


# ---- fault injection ---------------------------------------------------------------------------------
def test_fault_at_line_k():
    c = ctl(fault_at=6, fault_text="X axis: Position Error fault")
    replies = run(c, START + ["G1 X10 Y10 Z5 F40", "G1 X20 F5", "G1 X30 F5"])
    assert replies == ["%"] * 6 + ["#", "#"]
    assert c.handle_line("~LASTERROR").startswith("%Task 1: command refused")
    assert c.state.fault_text == "X axis: Position Error fault"
    assert c.machine.position_mm == (10.0, 10.0, 5.0)


def test_timeout_and_silence_and_garble():
    c = ctl(timeout_at=1)
    assert run(c, ["ENABLE X Y Z", "HOME X Y Z", "G71"]) == ["%", "$", "%"]
    c = ctl(silent_from=2)
    assert run(c, ["ENABLE X Y Z", "G71", "G76", "~VERSION"]) == ["%", "%", None, None]
    c = ctl(garble_at=1, seed=5)
    r = run(c, ["ENABLE X Y Z", "G71", "G76"])
    assert r[0] == "%" and r[2] == "%" and r[1][0] not in "%!#$"


def test_seeded_garble_is_reproducible():
    lines = START + ["G1 X1 F5"] * 20
    a, b = run(ctl(garble=0.3, seed=11), lines), run(ctl(garble=0.3, seed=11), lines)
    assert a == b and any(r[0] not in "%!#$" for r in a) and any(r == "%" for r in a)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.integers(1, 40), min_size=1, max_size=30))
def test_byte_stream_split_anywhere_gives_the_same_replies(cuts):
    stream = (
        "\n".join(START + ["G1 X10 Y10 Z5 F40", "G99", "~STATUS (X, ProgramPositionCommand)", "G1 X400 F5"])
        + "\n"
    ).encode()
    whole = ctl().feed(stream)
    c, out, i = ctl(), b"", 0
    for n in itertools.cycle(cuts):
        if i >= len(stream):
            break
        out += c.feed(stream[i : i + n])
        i += n
    assert out == whole


# ---- real transports: pyserial over a pty and over TCP -------------------------------------------------
@pytest.mark.parametrize("transport", ["pty", "tcp"])
def test_pyserial_over_real_transports(transport):
    server, address, c = serve(PROFILE, transport=transport)
    try:
        if transport == "tcp":
            assert address.startswith("socket://127.0.0.1:")
        else:
            assert address.startswith("/dev/")
        with serial.serial_for_url(address, timeout=1.0) as ser:
            for line, want in [
                ("ENABLE X Y Z", b"%\n"),
                ("HOME X Y Z", b"%\n"),
                ("G99", b"!\n"),
                ("G1 X-1 F5", b"#\n"),
            ]:
                ser.write(line.encode() + b"\n")
                assert ser.read_until(b"\n") == want
            ser.write(b"~LASTERROR\n")
            assert (
                ser.read_until(b"\n")
                == b"%X axis: CCW software limit fault (target -1 mm, travel 0..300 mm)\n"
            )
        assert c.state.received[:3] == ["ENABLE X Y Z", "HOME X Y Z", "G99"]
    finally:
        server.close()


def test_dropped_connection_over_tcp_and_pty():
    for transport in ("tcp", "pty"):
        server, address, c = serve(PROFILE, transport=transport, faults=A3200Faults(drop_at=1))
        try:
            with serial.serial_for_url(address, timeout=1.0) as ser:
                ser.write(b"ENABLE X Y Z\n")
                assert ser.read_until(b"\n") == b"%\n"
                ser.write(b"G1 X10 F40\n")
                with pytest.raises(serial.SerialException):
                    ser.read_until(b"\n")
            assert c.machine.position_mm == c.machine.home_mm  # the dropped command was not executed
        finally:
            server.close()


def test_silent_controller_over_a_pty_times_out():
    server, address, _ = serve(PROFILE, transport="pty", faults=A3200Faults(silent=True))
    try:
        with serial.serial_for_url(address, timeout=0.2) as ser:
            ser.write(b"~VERSION\n")
            assert ser.read_until(b"\n") == b""
    finally:
        server.close()


def test_time_scale_holds_the_reply_for_the_machine_time():
    import time

    c = VirtualA3200(PROFILE, time_scale=0.1)
    c.feed(b"ENABLE X Y Z\n")
    t0 = time.monotonic()
    assert c.feed(b"DWELL 2\n") == b"%\n"
    assert 0.18 <= time.monotonic() - t0 < 1.5  # 2 s of machine time x 0.1
    from fab.errors import BadInput

    with pytest.raises(BadInput, match="time_scale"):
        VirtualA3200(PROFILE, time_scale=-1)


@pytest.mark.slow
def test_each_tcp_client_has_its_own_line_buffer():
    server, address, c = serve(PROFILE, transport="tcp")
    try:
        with (
            serial.serial_for_url(address, timeout=1.0) as a,
            serial.serial_for_url(address, timeout=1.0) as b,
        ):
            a.write(b"ENABLE X")  # half a line on one link
            b.write(b"~VERSION\n")  # a whole command on the other is not glued to it
            assert b.read_until(b"\n").startswith(b"%4.")
            a.write(b" Y Z\n")
            assert a.read_until(b"\n") == b"%\n"
        assert "ENABLE X Y Z" in c.state.received
    finally:
        server.close()


def test_a_real_host_poll_parses():
    # The EPICS motor driver (drvA3200Asyn.cc) polls each axis with this ~STATUS and parses the
    # reply after the code character with sscanf("%d %d %d %lf %lf %lf").
    c = ctl()
    run(c, START + ["G1 X1.5 Y2 Z3 F40"])
    reply = c.handle_line(
        "~STATUS (X, AxisStatus) (X, DriveStatus) (X, AxisFault) (X, ProgramPositionFeedback) "
        "(X, ProgramPositionCommand) (X, ProgramVelocityFeedback)"
    )
    assert reply[0] == "%"
    m = re.fullmatch(r"(-?\d+) (-?\d+) (-?\d+) (\S+) (\S+) (\S+)", reply[1:])
    assert m
    axis_status, drive_status, axis_fault = (int(m.group(i)) for i in (1, 2, 3))
    pfbk, pcmd, vfbk = (float(m.group(i)) for i in (4, 5, 6))
    assert drive_status & DRIVESTATUS_ENABLED and axis_fault == 0 and axis_status & 1
    assert (pfbk, pcmd, vfbk) == (1.5, 1.5, 0.0)
