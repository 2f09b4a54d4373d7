"""The virtual Marlin answers as Marlin 2.x does: texts byte-exact against Marlin's source strings.

Expected replies are written out by hand from MarlinFirmware/Marlin (language.h, queue.cpp
gcode_line_error / flush_and_request_resend, MarlinCore.cpp setup), not taken from the module.
Checksums here are computed by the test's own XOR.
"""

from __future__ import annotations

import functools
import operator
import re
import time

import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st

from fab.profiles import load_profile
from fab.virtual.marlin import MarlinFaults, VirtualMarlin, checksum, serve_marlin


def cs(payload: str) -> int:
    return functools.reduce(operator.xor, payload.encode(), 0)


def L(n: int, cmd: str) -> bytes:
    payload = f"N{n} {cmd}"
    return f"{payload}*{cs(payload)}\n".encode()


@pytest.fixture(scope="module")
def profile():
    return load_profile("simulated")


@pytest.fixture
def fw(profile):
    f = VirtualMarlin(profile)
    f.reset()
    assert f(L(0, "M110 N0")) == b"ok\n"
    return f


def test_checksum_matches_the_reprap_wiki_example():
    assert checksum("N4 G92 E0") == 67 == cs("N4 G92 E0")


def test_reset_prints_start_first(profile):
    out = VirtualMarlin(profile).reset()
    assert out.split(b"\n")[0] == b"start"


def test_numbered_lines_in_sequence_get_ok(fw):
    assert fw(L(1, "G28")) == b"ok\n"
    assert fw(L(2, "G0 X10 Y10 Z5 F600")) == b"ok\n"
    assert fw.executed == ["G28", "G0 X10 Y10 Z5 F600"]
    assert fw.last_n == 2


def test_line_number_error_text(fw):
    fw(L(1, "G28"))
    assert fw(L(3, "G28")) == (b"Error:Line Number is not Last Line Number+1, Last Line: 1\nResend: 2\nok\n")
    assert fw.executed == ["G28"]


def test_checksum_mismatch_text(fw):
    payload = "N1 G28"
    bad = (cs(payload) + 1) % 256
    assert fw(f"{payload}*{bad}\n".encode()) == b"Error:checksum mismatch, Last Line: 0\nResend: 1\nok\n"
    assert fw.executed == []


def test_no_checksum_text(fw):
    assert fw(b"N1 G28\n") == b"Error:No Checksum with line number, Last Line: 0\nResend: 1\nok\n"


def test_line_number_is_checked_before_the_checksum(fw):
    # queue.cpp: the gcode_N test comes first, so a wrong number with a wrong checksum is a line error
    assert fw(b"N5 G28*0\n").startswith(b"Error:Line Number is not Last Line Number+1")


def test_m110_sets_the_line_number_from_its_second_n(fw):
    assert fw(L(7, "M110 N100")) == b"ok\n"
    assert fw.last_n == 100
    assert fw(L(101, "G28")) == b"ok\n"


def test_resend_without_ok_drains_the_rx_buffer(profile):
    f = VirtualMarlin(profile, ok_after_resend=False)
    f.reset()
    f(L(0, "M110 N0"))
    # Marlin 2.0.9+: the error, Resend, no ok; the rest of the RX buffer is thrown away
    out = f(L(2, "G28") + L(1, "G28"))
    assert out == b"Error:Line Number is not Last Line Number+1, Last Line: 0\nResend: 1\n"
    assert f.executed == []


def test_advanced_ok_format(profile):
    # queue.cpp ok_to_send(): "ok", then " N<n>" for a numbered line, then " P<planner> B<queue>"
    f = VirtualMarlin(profile, advanced_ok=True)
    f.reset()
    assert f(L(0, "M110 N0")) == b"ok N0 P15 B3\n"
    assert f(L(1, "G28")) == b"ok N1 P15 B3\n"
    assert f(b"G28\n") == b"ok P15 B3\n"


def test_unnumbered_lines_run_unchecked(fw):
    assert fw(b"G28\n") == b"ok\n"
    assert fw.last_n == 0


def test_comment_and_empty_lines(fw):
    assert fw(b"\n\r\n") == b""
    assert fw(b"; just a comment\n") == b""
    # ';' cuts the line before '*': Marlin then finds no checksum
    assert fw(b"N1 G28 ; home*12\n").startswith(b"Error:No Checksum with line number")


def test_unknown_command_echo(fw):
    assert fw(L(1, "G99")) == b'echo:Unknown command: "G99"\nok\n'


def test_refused_move_is_an_error_then_ok(fw):
    fw(L(1, "G28"))
    out = fw(L(2, "G0 X999")).decode()
    first, second, _ = out.split("\n")
    assert first.startswith("Error:") and "X" in first
    assert second == "ok"


def test_m114_and_m105_formats(fw):
    fw(L(1, "G28"))
    fw(L(2, "G0 X12.5 Y20 Z3"))
    report, ok, _ = fw(L(3, "M114")).decode().split("\n")
    m = re.fullmatch(r"X:(\S+) Y:(\S+) Z:(\S+) E:(\S+) Count X:(-?\d+) Y:(-?\d+) Z:(-?\d+)", report)
    assert m and [float(v) for v in m.groups()[:3]] == [12.5, 20.0, 3.0]
    assert ok == "ok"
    assert fw(L(4, "M105")).decode().startswith("ok T:")


def test_m112_kills_until_reset(fw):
    fw(L(1, "G28"))
    fw(L(2, "G0 X20 Y20 Z1"))
    fw(L(3, "M42 P4 S255"))
    assert fw.machine.open_valves == {0}
    assert fw(L(4, "M112")) == b"Error:Printer halted. kill() called!\n"
    assert fw(L(5, "G28")) == b"" and fw(b"M105\n") == b""
    assert fw.halted and not fw.machine.open_valves
    assert fw.reset().startswith(b"start\n")
    assert fw(L(0, "M110 N0")) == b"ok\n"


def test_rx_overflow_loses_bytes(profile):
    f = VirtualMarlin(profile, rx_buffer_bytes=64)
    f.reset()
    chunk = b"".join(L(i, "G4 P0") for i in range(1, 10))  # 9 x 13 = 117 bytes at once
    assert len(chunk) == 117
    out = f(chunk)
    assert f.overflow_bytes == 117 - 64
    assert f.max_fill == 64
    kept = chunk[:64]
    assert f.executed == ["G4 P0"] * kept.count(b"\n")
    assert out.count(b"ok\n") == kept.count(b"\n")
    strict = VirtualMarlin(profile, rx_buffer_bytes=64, strict_buffer=True)
    with pytest.raises(AssertionError, match="overflowed the 64-byte receive buffer"):
        strict(chunk)


def test_busy_keepalive_during_a_long_dwell(profile):
    f = VirtualMarlin(profile, time_scale=1.0, keepalive_s=0.2, require_homing=False)
    f.reset()
    f(L(0, "M110 N0"))
    assert f(L(1, "G4 P1000")) == b""  # busy for 1 s of machine time
    assert f(L(2, "G4 P0")) == b""  # waits in the RX buffer meanwhile
    t0 = time.monotonic()
    assert f.tick(t0 + 0.25) == b"echo:busy: processing\n"
    assert f.tick(t0 + 0.3) == b""  # next keepalive only after keepalive_s
    assert f.tick(t0 + 0.5) == b"echo:busy: processing\n"
    assert f.tick(t0 + 1.1) == b"ok\nok\n"
    assert f.executed == ["G4 P1000", "G4 P0"]


def test_start_on_every_connect_over_a_pty(profile):
    server, f = serve_marlin(profile)
    try:
        for _ in range(2):
            with serial.serial_for_url(server.path, baudrate=115200, timeout=1.0) as ser:
                assert ser.readline() == b"start\n"
                ser.readline()  # the echo boot line
                ser.write(L(0, "M110 N0") + L(1, "G28"))
                assert ser.readline() == b"ok\n" and ser.readline() == b"ok\n"
            time.sleep(0.1)
        assert f.resets == 2
    finally:
        server.close()


def test_reset_fault_restarts_line_numbers(profile):
    f = VirtualMarlin(profile, faults=MarlinFaults(reset_at_line=3))
    f.reset()
    f(L(0, "M110 N0"))
    f(L(1, "G28"))
    f(L(2, "G4 P0"))
    assert f(L(3, "G4 P0")).startswith(b"start\n")
    assert f(L(4, "G4 P0")).startswith(b"Error:Line Number is not Last Line Number+1, Last Line: 0\n")


def test_silent_firmware_never_answers(profile):
    f = VirtualMarlin(profile, faults=MarlinFaults(silent=True))
    assert f.on_connect() == b"" and f(L(0, "M110 N0")) == b""


def test_faults_are_seeded_and_counted(profile):
    def run(seed):
        f = VirtualMarlin(
            profile, faults=MarlinFaults(seed=seed, drop_ok=0.3, garble=0.2), require_homing=False
        )
        f.reset()
        f(L(0, "M110 N0"))
        return b"".join(f(L(i, "G4 P0")) for i in range(1, 200)), dict(f.injected)

    a, b = run(5), run(5)
    assert a == b and run(6) != a
    out, counts = a
    assert counts["drop_ok"] > 20 and counts["garble"] > 10
    assert out.count(b"ok\n") < 199


def test_fault_spec_parsing():
    f = MarlinFaults.parse("resend=0.02, checksum=0.01,drop-ok=0.5,seed=3,silent")
    assert (f.resend, f.checksum, f.drop_ok, f.seed, f.silent) == (0.02, 0.01, 0.5, 3, True)
    with pytest.raises(ValueError, match="unknown fault 'bogus'"):
        MarlinFaults.parse("bogus=1")
    with pytest.raises(ValueError, match="resend"):
        MarlinFaults.parse("resend=2")


_CMD = (
    st.text(alphabet="GMXYZFPS0123456789. ", min_size=1, max_size=30)
    .map(str.strip)
    .filter(bool)
    .filter(lambda c: not re.match(r"M *112(?![0-9])", c))  # M112 kills, by design
)


@settings(max_examples=150, deadline=None)
@given(
    cmd=_CMD,
    pos=st.integers(min_value=1, max_value=200),
    repl=st.characters(min_codepoint=32, max_codepoint=126),
)
def test_any_single_byte_corruption_is_refused(profile, cmd, pos, repl):
    """Whatever byte after the leading N is changed, the line is not executed and is asked again."""
    f = VirtualMarlin(profile, require_homing=False)
    f.reset()
    f(L(0, "M110 N9"))
    line = L(10, cmd)[:-1].decode()
    i = pos % len(line)
    if i == 0 or line[i] == repl:
        return
    if line.endswith("*0") and i == len(line) - 1 and not repl.isdigit():
        # Marlin's own blind spot: strtol("*x") is 0, so a checksum of 0 whose digit is hit by
        # a non-digit still matches (queue.cpp parses the checksum with strtol)
        return
    corrupted = line[:i] + repl + line[i + 1 :]
    if re.match(r" *(N[-0-9 ]*)?M *112(?![0-9])", corrupted):
        return  # noise that spells M112 meets the emergency parser first, as on a real board
    out = f(corrupted.encode() + b"\n").decode()
    assert f.executed == []
    assert "Resend: 10\n" in out


@settings(max_examples=100, deadline=None)
@given(cmd=_CMD)
def test_any_well_framed_line_passes_the_protocol_layer(profile, cmd):
    f = VirtualMarlin(profile, require_homing=False)
    f.reset()
    f(L(0, "M110 N0"))
    out = f(L(1, cmd))
    assert b"Resend" not in out and f.last_n == 1


def test_m0_waits_for_m108_with_paused_for_user_keepalives(profile):
    f = VirtualMarlin(profile, keepalive_s=0.2)
    f.reset()
    f(L(0, "M110 N0"))
    f(L(1, "G28"))
    assert f(L(2, "M0 swap the syringe")) == b""  # blocks: its ok comes after the operator
    assert f(L(3, "G4 P0")) == b""  # queued behind the M0
    t0 = time.monotonic()
    assert f.tick(t0 + 0.25) == b"echo:busy: paused for user\n"
    # EMERGENCY_PARSER: M108 acts on arrival, even numbered; then it is queued and answered too
    assert f(L(4, "M108")) == b"ok\nok\nok\n"
    assert f.executed == ["G28", "M0 swap the syringe", "G4 P0", "M108"]


def test_emergency_parser_m112_overtakes_queued_lines(profile):
    f = VirtualMarlin(profile, keepalive_s=0.2, require_homing=False)
    f.reset()
    f(L(0, "M110 N0"))
    f(L(1, "M0 wait"))
    assert f(L(2, "G4 P0") + b"M112\n") == b"Error:Printer halted. kill() called!\n"
    assert f.halted and "G4 P0" not in f.executed


def test_line_longer_than_max_cmd_size_loses_its_checksum(fw):
    long_cmd = "M117 " + "x" * 100
    assert fw(L(1, long_cmd)).startswith(b"Error:No Checksum with line number, Last Line: 0\n")


class _Echo:
    """A handler with every optional hook, to see what PtyServer calls and when."""

    def __init__(self):
        self.events = []

    def __call__(self, data: bytes) -> bytes:
        if b"boom" in data:
            raise RuntimeError("handler bug")
        return data.upper()

    def on_connect(self) -> bytes:
        self.events.append("connect")
        return b"hello\n"

    def on_disconnect(self) -> None:
        self.events.append("disconnect")


def test_pty_server_hooks_and_a_crashing_handler():
    from fab.virtual.pty import PtyServer

    h = _Echo()
    with PtyServer(h) as server:
        with serial.serial_for_url(server.path, timeout=1.0) as ser:
            assert ser.readline() == b"hello\n"
            ser.write(b"boom\n")
            time.sleep(0.1)  # a separate read, so only this chunk is lost
            ser.write(b"abc\n")
            assert ser.readline() == b"ABC\n"  # still serving after the handler raised
        deadline = time.monotonic() + 2
        while "disconnect" not in h.events and time.monotonic() < deadline:
            time.sleep(0.01)
        assert h.events == ["connect", "disconnect"]
        assert len(server.handler_errors) == 1
    assert server._master is None  # closed
