"""The G-code serial driver against the virtual Marlin over a real pty: exactly-once streaming under
faults, the receive-buffer window, resets, refusals, aborts and bad ports."""

from __future__ import annotations

import dataclasses
import functools
import operator
import threading
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fab.errors import EXIT_INTERRUPTED, BadInput, MachineFault, PrinterIOError, VoxfabError
from fab.printers.gcode_serial import GcodeSerialPrinter, frame, program_commands
from fab.profiles import load_profile
from fab.virtual.marlin import MarlinFaults, serve_marlin
from fab.virtual.pty import PtyServer

PROTOCOL = {"M105", "M110 N0", "M115"}  # the driver's own: probes, sync, identity


def profile_with(timeout_s: float = 0.1, rx: int = 127, resend_limit: int = 10):
    p = load_profile("simulated")
    conn = dataclasses.replace(
        p.connection, kind="gcode-serial", timeout_s=timeout_s, rx_buffer_bytes=rx, resend_limit=resend_limit
    )
    return dataclasses.replace(p, connection=conn)


def program(n_lines: int) -> list[str]:
    """A G-code program like the emitter's: header comments, start lines, travels and valve-on prints."""
    lines = ["; voxfab program 1", "G21", "G90", "M83", "G28"]
    i = 0
    while len(lines) < n_lines:
        x, y = 20 + i % 60, 20 + (i // 60) % 60
        if i % 5 == 0:
            lines += [f"; @ beam=0 layer=0 voxels={i}-{i} filament={i}", "M42 P4 S255", f"G1 X{x + 1} F300"]
            lines += ["M42 P4 S0"]
        lines.append(f"G0 X{x} Y{y} Z1.3 F1200")
        i += 1
    return lines[:n_lines]


def executed_program(fw) -> list[str]:
    return [c for c in fw.executed if c not in PROTOCOL]


@pytest.fixture
def marlin():
    servers = []

    def make(profile, **kw):
        server, fw = serve_marlin(profile, **kw)
        servers.append(server)
        return server, fw

    yield make
    for s in servers:
        s.close()
    assert not [e for s in servers for e in s.handler_errors]  # the firmware never crashed


def test_frame_is_numbered_and_checksummed():
    assert frame(4, "G92 E0") == b"N4 G92 E0*67\n"  # the RepRap wiki's example
    payload = "N123 G1 X10.5 Y-3 F1200"
    assert (
        frame(123, "G1 X10.5 Y-3 F1200")
        == f"{payload}*{functools.reduce(operator.xor, payload.encode())}\n".encode()
    )


def test_program_commands_strip_comments_and_blanks():
    lines = ["; header", "", "G28 ; home", "  G0 X1  ", "; @ beam=0"]
    assert program_commands(lines) == [("G28", 2), ("G0 X1", 3)]
    assert program_commands(lines, start_at=3) == [("G0 X1", 3)]


@pytest.mark.parametrize(
    ("ok_after_resend", "n_lines", "faults"),
    [
        # 5 % in all: resend requests, corrupted lines, dropped oks (Marlin <= 2.0.x: Resend then ok)
        (True, 10_000, dict(resend=1 / 60, checksum=1 / 60, drop_ok=1 / 60)),
        # Marlin 2.0.9+: Resend without ok, RX drained; plus lost lines and garbled replies
        (False, 3_000, dict(resend=0.01, checksum=0.01, drop_ok=0.01, lose=0.01, garble=0.01)),
    ],
)
@pytest.mark.slow
def test_streaming_under_faults_executes_every_line_once_in_order(marlin, ok_after_resend, n_lines, faults):
    profile = profile_with()
    server, fw = marlin(profile, faults=MarlinFaults(seed=11, **faults), ok_after_resend=ok_after_resend)
    lines = program(n_lines)
    progress = []
    with GcodeSerialPrinter(profile, server.path) as pr:
        pr.run(lines, on_progress=progress.append)
        stats = pr.status().extra
    expected = program_commands(lines)
    assert executed_program(fw)[:-1] == [c for c, _ in expected]
    assert executed_program(fw)[-1] == "M400"
    assert [p.line_index for p in progress] == [i for _, i in expected]
    assert [p.confirmed for p in progress] == list(range(1, len(expected) + 1))
    assert progress[-1].comment is not None and progress[-1].comment.startswith("; @ beam=0")
    # the firmware saw the faults, and never had more bytes than its buffer
    assert sum(fw.injected.values()) > 0.03 * len(expected)
    assert fw.overflow_bytes == 0 and fw.max_fill <= profile.connection.rx_buffer_bytes
    assert stats["max_in_flight_bytes"] <= profile.connection.rx_buffer_bytes
    assert stats["resends"] > 0


@pytest.mark.slow
@pytest.mark.parametrize("seed", [7, 11])
@pytest.mark.parametrize("ok_after_resend", [True, False])
@pytest.mark.parametrize("advanced_ok", [True, False])
def test_a_very_noisy_link_still_executes_every_line_once(marlin, seed, ok_after_resend, advanced_ok):
    """25 % of lines hit by a fault (5 % each kind, garbled replies included): never a line twice,
    never one skipped. (These seeds once broke attribution of a bare ok after garbled replies.)"""
    profile = profile_with()
    faults = MarlinFaults(seed=seed, resend=0.05, checksum=0.05, lose=0.05, drop_ok=0.05, garble=0.05)
    server, fw = marlin(profile, faults=faults, ok_after_resend=ok_after_resend, advanced_ok=advanced_ok)
    lines = program(400)
    with GcodeSerialPrinter(profile, server.path) as pr:
        pr.run(lines)
    assert executed_program(fw)[:-1] == [c for c, _ in program_commands(lines)]
    assert fw.overflow_bytes == 0


@pytest.mark.slow
def test_advanced_ok_makes_lost_oks_free(marlin):
    """Marlin's ADVANCED_OK names the line in each ok: lost oks need no timeout probe."""
    profile = profile_with(timeout_s=0.3)
    server, fw = marlin(profile, faults=MarlinFaults(seed=3, drop_ok=0.05), advanced_ok=True)
    lines = program(3000)
    with GcodeSerialPrinter(profile, server.path) as pr:
        pr.run(lines)
        probes = pr.status().extra["probes"]
    assert fw.injected["drop_ok"] > 100
    assert executed_program(fw)[:-1] == [c for c, _ in program_commands(lines)]
    assert probes <= 1  # only if the very last ok (M400's) is the one lost


def test_window_keeps_several_lines_in_flight(marlin):
    """A window, not stop-and-wait: with no faults the firmware buffer is used up to its size."""
    profile = profile_with(rx=100)
    server, fw = marlin(profile)
    with GcodeSerialPrinter(profile, server.path) as pr:
        pr.run(program(400))
    assert fw.max_fill > 2 * 30  # more than two ~30-byte lines at once
    assert fw.max_fill <= 100 and fw.overflow_bytes == 0


def test_reset_mid_print_stops_safely(marlin):
    profile = profile_with()
    server, fw = marlin(profile, faults=MarlinFaults(reset_at_line=300))
    notes = []
    pr = GcodeSerialPrinter(profile, server.path, log=lambda d, t: notes.append((d, t)))
    pr.connect()
    with pytest.raises(MachineFault) as err:
        pr.run(program(2000))
    msg = str(err.value)
    assert "reset" in msg and "\n" not in msg
    assert fw.resets == 2  # connect + the injected one
    # after the reset the driver re-synchronised and closed every tool's valve
    after = fw.executed[fw.executed.index("M110 N0") + 1 :] if "M110 N0" in fw.executed else fw.executed
    assert "M42 P4 S0" in after and "M42 P5 S0" in after
    assert not fw.machine.open_valves
    assert pr.status().state == "fault"
    assert len(executed_program(fw)) < 2000
    pr.close()


def test_refused_line_stops_with_the_firmware_text_valves_closed_and_lifted(marlin):
    profile = profile_with()
    server, fw = marlin(profile)
    lines = program(200)
    lines[150:150] = ["M42 P4 S255", "G1 X999 F300"]  # valve open, then a move outside the travel
    with GcodeSerialPrinter(profile, server.path) as pr:
        with pytest.raises(MachineFault) as err:
            pr.run(lines)
    assert "X999" in str(err.value) or "travel" in str(err.value).lower()
    assert fw.machine.is_safe()  # every valve closed, nozzle at the safe height
    assert "G1 X999 F300" not in fw.executed


@pytest.mark.slow
def test_abort_from_another_thread_closes_valves_and_lifts(marlin):
    profile = profile_with()
    server, fw = marlin(profile)
    lines = program(1000)
    # a long print: the valve stays open for 400 lines, so the abort lands while it is open
    lines += (
        ["M42 P4 S255"] + [f"G1 X{20 + (i % 100) * 0.5:g} Y80 Z1.3 F300" for i in range(400)] + ["M42 P4 S0"]
    )
    lines += program(1000)[5:]
    pr = GcodeSerialPrinter(profile, server.path)
    pr.connect()
    seen = {"open_at_abort": None}

    def on_progress(p):
        if p.line_index == 1200 and seen["open_at_abort"] is None:
            seen["open_at_abort"] = set(fw.machine.open_valves)
            threading.Thread(target=pr.abort).start()

    with pytest.raises(VoxfabError) as err:
        pr.run(lines, on_progress=on_progress)
    assert err.value.exit_code == EXIT_INTERRUPTED and "\n" not in str(err.value)
    assert seen["open_at_abort"] == {0}
    assert fw.machine.is_safe() and not fw.machine.open_valves
    assert len(executed_program(fw)) < 1300
    assert pr.status().state == "aborted" and pr.status().valves_open == ()
    pr.abort()  # twice is fine
    assert fw.machine.is_safe()
    pr.close()


def test_emergency_stop_closes_valves_then_kills(marlin):
    profile = profile_with()
    server, fw = marlin(profile)
    pr = GcodeSerialPrinter(profile, server.path)
    pr.connect()
    pr.run(["G28", "G0 X20 Y20 Z1", "M42 P4 S255"])
    assert fw.machine.open_valves == {0}
    pr.emergency_stop()
    deadline = time.monotonic() + 2
    while not fw.halted and time.monotonic() < deadline:
        time.sleep(0.01)
    assert fw.halted and not fw.machine.open_valves
    assert fw.executed[-3:] == ["M42 P4 S0", "M42 P5 S0", "M112"]
    pr.close()


@pytest.mark.slow
def test_busy_keepalives_extend_the_timeout(marlin):
    profile = profile_with(timeout_s=0.15)
    server, fw = marlin(profile, time_scale=1.0, keepalive_s=0.05, require_homing=False)
    with GcodeSerialPrinter(profile, server.path) as pr:
        t0 = time.monotonic()
        pr.run(["G4 P600"])
        assert time.monotonic() - t0 >= 0.6
        assert pr.status().extra["probes"] == 0
    assert executed_program(fw) == ["G4 P600", "M400"]


@pytest.mark.slow
def test_without_keepalives_a_timeout_probes_and_recovers(marlin):
    profile = profile_with(timeout_s=0.15)
    server, fw = marlin(profile, time_scale=1.0, keepalive_s=60.0, require_homing=False)
    with GcodeSerialPrinter(profile, server.path) as pr:
        pr.run(["G4 P400"])
        assert pr.status().extra["probes"] >= 1
    assert [c for c in fw.executed if c not in PROTOCOL] == ["G4 P400", "M400"]


@pytest.mark.slow
def test_endless_resends_are_capped(marlin):
    profile = profile_with(resend_limit=4)
    server, fw = marlin(profile, faults=MarlinFaults(resend=1.0))
    with GcodeSerialPrinter(profile, server.path) as pr:
        with pytest.raises(PrinterIOError, match="resent 4 times") as err:
            pr.run(program(50))
    assert "\n" not in str(err.value)
    assert [c for c in executed_program(fw) if c != "M410"] == []  # only the safe stop's quickstop ran


def test_wrong_port_is_one_clear_error():
    pr = GcodeSerialPrinter(profile_with(), "/dev/voxfab-no-such-port")
    with pytest.raises(PrinterIOError) as err:
        pr.connect()
    msg = str(err.value)
    assert "/dev/voxfab-no-such-port" in msg and "\n" not in msg
    assert err.value.exit_code == 3


@pytest.mark.parametrize(
    ("port", "needle"),
    [
        ("/dev/voxfab-missing", "No such file or directory"),
        ("/etc/hostname", "cannot open serial port '/etc/hostname'"),  # a file, not a tty
        ("bogus://x", "protocol 'bogus' not known"),
    ],
)
def test_ports_that_are_no_serial_device(port, needle):
    with pytest.raises(PrinterIOError, match=needle) as err:
        GcodeSerialPrinter(profile_with(), port).connect()
    assert "\n" not in str(err.value)


def test_no_port_configured():
    with pytest.raises(PrinterIOError, match="connection.port"):
        GcodeSerialPrinter(profile_with(), None).connect()


@pytest.mark.slow
def test_silent_port_is_no_answer(marlin):
    profile = profile_with(timeout_s=0.1)
    server, fw = marlin(profile, faults=MarlinFaults(silent=True))
    pr = GcodeSerialPrinter(profile, server.path, max_probes=2)
    t0 = time.monotonic()
    with pytest.raises(PrinterIOError, match="no answer") as err:
        pr.connect()
    assert time.monotonic() - t0 < 2.0
    assert "\n" not in str(err.value) and not fw.machine.open_valves
    assert pr.status().connected is False


class _Garbage:
    """A device that is no printer: it echoes what it gets, backwards, with noise."""

    def __call__(self, data: bytes) -> bytes:
        return b"\xff\xfe" + data[::-1] + b"\n"

    def on_connect(self) -> bytes:
        return b"READY>\n"


@pytest.mark.slow
def test_not_a_printer_pty():
    server = PtyServer(_Garbage())
    try:
        pr = GcodeSerialPrinter(profile_with(timeout_s=0.1), server.start(), max_probes=2)
        with pytest.raises(PrinterIOError, match="not as a Marlin-like printer") as err:
            pr.connect()
        assert "\n" not in str(err.value)
    finally:
        server.close()


def test_loop_url_echo_is_not_a_printer():
    pr = GcodeSerialPrinter(profile_with(timeout_s=0.1), "loop://", max_probes=1)
    with pytest.raises(PrinterIOError, match="not as a Marlin-like printer"):
        pr.connect()


@pytest.mark.slow
def test_pause_holds_new_lines_and_resume_finishes(marlin):
    profile = profile_with()
    server, fw = marlin(profile)
    lines = program(300)
    pr = GcodeSerialPrinter(profile, server.path)
    pr.connect()
    pr.pause()
    worker = threading.Thread(target=pr.run, args=(lines,))
    worker.start()
    time.sleep(0.3)
    assert executed_program(fw) == [] and pr.status().state == "paused"
    pr.resume()
    worker.join(10)
    assert executed_program(fw)[:-1] == [c for c, _ in program_commands(lines)]
    assert pr.status().state == "done"
    pr.close()


def test_log_hook_sees_every_line_both_ways(marlin):
    profile = profile_with()
    server, fw = marlin(profile)
    log = []
    with GcodeSerialPrinter(profile, server.path, log=lambda d, t: log.append((d, t))) as pr:
        pr.run(["G28", "G0 X20 Y20 Z5 F600", "M114"])
        status = pr.status()
    sent = [t for d, t in log if d == ">"]
    received = [t for d, t in log if d == "<"]
    assert sent[:2] == ["N0 M110 N0*125", "M115"]  # synchronise, then ask who it is (unnumbered)
    assert sent[2:] == [
        frame(i, c).decode().strip() for i, c in enumerate(["G28", "G0 X20 Y20 Z5 F600", "M114", "M400"], 1)
    ]
    assert received[0] == "start" and received.count("ok") >= 5
    assert any(r.startswith("X:20.00 Y:20.00 Z:5.00") for r in received)
    assert status.position_mm == (20.0, 20.0, 5.0) and status.state == "done"


def test_line_longer_than_the_buffer_is_refused_before_sending(marlin):
    profile = profile_with(rx=40)
    server, fw = marlin(profile)
    with GcodeSerialPrinter(profile, server.path) as pr:
        with pytest.raises(BadInput, match=r"program line 2: .*rx_buffer_bytes") as err:
            pr.run(["G28", "G0 X10.1234 Y10.1234 Z10.1234 F1200.5"])
        assert err.value.exit_code == 2
        with pytest.raises(BadInput, match="program line 1: 'G1 X1 µ'"):
            pr.run(["G1 X1 µ", "G28"])
    assert fw.executed == ["M115"]  # only the identity query: no half-run program
    profile = profile_with()
    server, fw = marlin(profile)
    with GcodeSerialPrinter(profile, server.path, operator=lambda m: True) as pr:
        pr.run(["G28", "M0 Load the ink (70 µm mesh)", "G4 P0"])
    assert "M0 Load the ink (70 ?m mesh)" in fw.executed


def test_resume_from_a_line_sends_only_the_rest(marlin):
    profile = profile_with()
    server, fw = marlin(profile)
    lines = program(200)
    with GcodeSerialPrinter(profile, server.path) as pr:
        pr.run(lines[:5])  # start lines and G28
        progress = []
        pr.run(lines, on_progress=progress.append, start_at=120)
    rest = program_commands(lines, 120)
    assert executed_program(fw) == [c for c, _ in program_commands(lines[:5])] + ["M400"] + [
        c for c, _ in rest
    ] + ["M400"]
    assert progress[0].line_index == rest[0][1]
    assert progress[0].comment is not None  # the provenance seen before line 120 still labels it


def test_firmware_that_forgets_its_line_number_is_a_reset(marlin):
    """No 'start' was heard (say it was garbled), but the firmware asks for a confirmed line."""
    profile = profile_with()
    server, fw = marlin(profile)
    lines = program(2000)

    def on_progress(p):
        if p.confirmed == 400:
            fw.last_n = 0  # a silent reset of the line counter

    with GcodeSerialPrinter(profile, server.path) as pr:
        with pytest.raises(MachineFault, match="lost its state"):
            pr.run(lines, on_progress=on_progress)
    assert not fw.machine.open_valves
    assert len(executed_program(fw)) < 420


def test_port_vanishing_mid_print_is_a_printer_io_error(marlin):
    profile = profile_with()
    server, fw = marlin(profile)

    def on_progress(p):
        if p.confirmed == 300:
            server.close()

    pr = GcodeSerialPrinter(profile, server.path, max_probes=1)
    pr.connect()
    t0 = time.monotonic()
    with pytest.raises(PrinterIOError) as err:
        pr.run(program(3000), on_progress=on_progress)
    assert "\n" not in str(err.value) and time.monotonic() - t0 < 5
    assert pr.status().state == "fault" and pr.status().last_error
    pr.close()


def _paused_program() -> tuple[list[str], int]:
    lines = program(300)
    at = 150
    lines[at:at] = ["M0 Swap the syringe: load the inactive ink for layer 1, then resume"]
    return lines, at


def test_operator_pause_is_asked_then_released_with_m108(marlin):
    profile = profile_with()
    server, fw = marlin(profile)
    lines, at = _paused_program()
    asked = []

    def operator(message):
        before = executed_program(fw)
        asked.append((message, before[-1] if before else None, len(before)))
        return True

    with GcodeSerialPrinter(profile, server.path, operator=operator) as pr:
        pr.run(lines)
    commands = [c for c, _ in program_commands(lines)]
    done = executed_program(fw)
    assert [c for c in done if c != "M108"][:-1] == commands  # every line once, in order
    assert done[done.index(lines[at]) + 1] == "M108"
    assert len(asked) == 1 and asked[0][0].startswith("Swap the syringe")
    # asked only once the machine had reached the pause, and before anything after it ran
    assert asked[0][1] == lines[at] and asked[0][2] == commands.index(lines[at]) + 1


def test_operator_declining_the_pause_aborts_safely(marlin):
    profile = profile_with()
    server, fw = marlin(profile)
    lines, at = _paused_program()
    with GcodeSerialPrinter(profile, server.path, operator=lambda m: False) as pr:
        with pytest.raises(VoxfabError) as err:
            pr.run(lines)
    assert err.value.exit_code == EXIT_INTERRUPTED
    done = executed_program(fw)
    after = done[done.index(lines[at]) + 1 :]
    # released, then quickstop (the planner's moves dropped), then valves off and the lift
    assert after[:2] == ["M108", "M410"]
    assert set(after[2:]) <= {"M42 P4 S0", "M42 P5 S0", "G0 Z10 F300", "M400"}
    assert fw.machine.is_safe()


def test_pause_message_too_long_for_marlin_is_shortened(marlin):
    profile = profile_with()
    server, fw = marlin(profile)
    long_pause = "M0 " + "please swap the syringe and check the nozzle " * 3
    with GcodeSerialPrinter(profile, server.path, operator=lambda m: True) as pr:
        pr.run(["G28", long_pause.strip(), "G4 P0"])
    shown = [c for c in fw.executed if c.startswith("M0 ")]
    assert len(shown) == 1 and long_pause.strip().startswith(shown[0]) and len(shown[0]) < 90
    assert executed_program(fw)[-2:] == ["G4 P0", "M400"]


@settings(max_examples=6, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    rates=st.lists(st.floats(0.0, 0.06), min_size=5, max_size=5),
    ok_after_resend=st.booleans(),
    advanced_ok=st.booleans(),
)
@pytest.mark.slow
def test_property_exactly_once_for_any_fault_mix(seed, rates, ok_after_resend, advanced_ok):
    profile = profile_with()
    faults = MarlinFaults(seed, *rates)  # resend, checksum, lose, drop_ok, garble
    server, fw = serve_marlin(
        profile, faults=faults, ok_after_resend=ok_after_resend, advanced_ok=advanced_ok
    )
    try:
        lines = program(150)
        progress = []
        with GcodeSerialPrinter(profile, server.path) as pr:
            pr.run(lines, on_progress=progress.append)
        expected = program_commands(lines)
        assert executed_program(fw)[:-1] == [c for c, _ in expected]
        assert [p.line_index for p in progress] == [i for _, i in expected]
        assert fw.overflow_bytes == 0
    finally:
        server.close()


@pytest.mark.slow
def test_a_busy_firmware_fills_its_buffer_but_never_overflows(marlin):
    """Moves take real time: lines queue in the firmware's buffer up to the window, no further."""
    profile = profile_with(timeout_s=0.3)
    server, fw = marlin(profile, time_scale=0.02, keepalive_s=0.05)
    lines = ["G21", "G90", "G28"] + [f"G0 X{20 + (i % 2) * 40} Y20 Z5 F6000" for i in range(60)]
    with GcodeSerialPrinter(profile, server.path) as pr:
        pr.run(lines)
        assert pr.status().extra["probes"] == 0
    assert executed_program(fw) == [*lines, "M400"]
    assert fw.overflow_bytes == 0
    assert 2 * 30 < fw.max_fill <= profile.connection.rx_buffer_bytes


@pytest.mark.slow
@pytest.mark.parametrize("at", [4, 6, 7, 8, 9, 42, 43, 44, 250])
def test_abort_at_any_line_leaves_valves_closed_and_nozzle_lifted(marlin, at):
    profile = profile_with()
    server, fw = marlin(profile)
    lines = program(300)  # lines 5.. open and close the valve every few lines
    with GcodeSerialPrinter(profile, server.path) as pr:

        def on_progress(p):
            if p.line_index == at:
                pr.abort()  # from the progress callback, i.e. the streaming thread itself

        with pytest.raises(VoxfabError) as err:
            pr.run(lines, on_progress=on_progress)
    assert err.value.exit_code == EXIT_INTERRUPTED
    assert fw.machine.is_safe(), (fw.machine.open_valves, fw.machine.position_mm)
