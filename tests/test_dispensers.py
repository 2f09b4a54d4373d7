"""Ultimus V protocol: hand-computed packets, checksum properties, driver <-> virtual unit over a real pty."""

from __future__ import annotations

import time

import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st

from fab.errors import BadInput, PrinterIOError
from fab.printers import dispensers as d
from fab.virtual.ultimus import UltimusFaults, VirtualUltimus, serve, serve_pty

# ---- packets computed by hand ---------------------------------------------------------------------
# ASCII: '0'=48 '2'=50 '3'=51 '4'=52 '6'=54 '8'=56 'A'=65 'D'=68 'E'=69 'I'=73 'M'=77 'P'=80 'S'=83
# 'T'=84 ' '=32. checksum = (-sum) mod 256.
HAND = [
    # "08PS  0300": 48+56+80+83+32+32+48+51+48+48 = 526; 768-526 = 242 = F2
    (("PS", "0300"), b"\x0208PS  0300F2\x03"),
    # "08PS  0500": 48+56+80+83+32+32+48+53+48+48 = 528 -> 240 = F0 (the Ultimus manual's / CERN's example)
    (("PS", "0500"), b"\x0208PS  0500F0\x03"),
    # "04DI  ": 48+52+68+73+32+32 = 305; 512-305 = 207 = CF
    (("DI", ""), b"\x0204DI  CF\x03"),
    # "04MT  ": 48+52+77+84+32+32 = 325; 512-325 = 187 = BB
    (("MT", ""), b"\x0204MT  BB\x03"),
    # "06E6  00": 48+54+69+54+32+32+48+48 = 385; 512-385 = 127 = 7F
    (("E6", "00"), b"\x0206E6  007F\x03"),
]
A0 = b"\x0202A02D\x03"  # "02A0": 48+50+65+48 = 211; 256-211 = 45 = 2D
A2 = b"\x0202A22B\x03"  # "02A2": 48+50+65+50 = 213; 256-213 = 43 = 2B


@pytest.mark.parametrize(("args", "packet"), HAND)
def test_command_packets_byte_exact(args, packet):
    assert d.frame(*args) == packet
    assert d.decode_frame(packet) == args[0].ljust(4) + args[1]


def test_answer_packets_byte_exact():
    assert d.encode_payload("A0") == A0
    assert d.encode_payload("A2") == A2


def test_length_field_counts_cmd_plus_data_in_hex():
    # 4 + 8 = 12 characters -> "0C" (two hex digits, as the manual's byte count)
    assert d.frame("XX", "12345678")[1:3] == b"0C"
    assert d.frame("PS", "0300")[1:3] == b"08"


def test_pressure_data_is_psi_times_ten_in_four_digits():
    assert d.pressure_data(30.0) == "0300"
    assert d.pressure_data(25.04) == "0250"
    assert d.pressure_data(0.1) == "0001"
    assert d.pressure_data(100) == "1000"
    for bad in (-1.0, 100.1, float("nan"), "30"):
        with pytest.raises(BadInput, match="pressure_psi"):
            d.pressure_data(bad)


printable = st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=126), max_size=60)


@settings(max_examples=200, deadline=None)
@given(printable)
def test_checksum_makes_the_byte_sum_zero_mod_256(payload):
    packet = d.encode_payload(payload)
    body, cs = packet[1:-3], int(packet[-3:-1], 16)
    assert (sum(body) + cs) % 256 == 0
    assert d.decode_frame(packet) == payload


@pytest.mark.slow
@settings(max_examples=200, deadline=None)
@given(printable.filter(bool), st.data())
def test_any_single_character_change_is_detected(payload, data):
    packet = bytearray(d.encode_payload(payload))
    i = data.draw(st.integers(3, 2 + len(payload)))  # a payload character
    new = data.draw(st.integers(32, 126).filter(lambda c: c != packet[i]))
    packet[i] = new
    with pytest.raises(d.FrameError):
        d.decode_frame(bytes(packet))


def test_decode_rejects_bad_frames():
    good = d.frame("PS", "0300")
    for bad in (good[1:], good[:-1], good[:-3] + b"00" + good[-1:], b"\x0209PS  0300F2\x03", b"\x02zz\x03"):
        with pytest.raises(d.FrameError):
            d.decode_frame(bad)


# ---- virtual unit, byte level ---------------------------------------------------------------------
def test_virtual_unit_speaks_the_protocol():
    u = VirtualUltimus()
    assert u.feed(bytes([d.ENQ])) == bytes([d.ACK])
    assert u.feed(d.frame("E6", "00")) == A0
    assert u.feed(bytes([d.EOT])) == b""
    # split arbitrarily across reads
    pkt = bytes([d.ENQ]) + d.frame("PS", "0300") + bytes([d.EOT])
    out = b"".join(u.feed(pkt[i : i + 1]) for i in range(len(pkt)))
    assert out == bytes([d.ACK]) + A0
    assert u.state.pressure_psi == 30.0 and u.state.commands == ["E6  00", "PS  0300"]
    assert u.eots == 2


def test_virtual_unit_answers_a2_to_a_bad_checksum_and_keeps_state():
    u = VirtualUltimus()
    u.feed(bytes([d.ENQ]) + d.frame("PS", "0250") + bytes([d.EOT]))
    bad = d.frame("PS", "0300")[:-3] + b"00\x03"
    assert u.feed(bytes([d.ENQ]) + bad) == bytes([d.ACK]) + A2
    assert u.state.pressure_psi == 25.0  # unchanged
    assert u.state.rejected and "PS  0300" in u.state.rejected[0]


@pytest.mark.parametrize(
    "payload",
    ["PS  1001", "PS  030", "PS  03a0", "E6  09", "MT  x", "ZZ  ", "DI  1"],
)
def test_virtual_unit_refuses_invalid_commands(payload):
    u = VirtualUltimus()
    assert u.feed(bytes([d.ENQ]) + d.encode_payload(payload)) == bytes([d.ACK]) + A2
    assert u.state.rejected == [payload]


def test_virtual_unit_units_scale_the_pressure():
    u = VirtualUltimus()
    u.feed(bytes([d.ENQ]) + d.frame("E6", "01") + bytes([d.EOT]))  # bar: counts are bar x 1000
    u.feed(bytes([d.ENQ]) + d.frame("PS", "2068") + bytes([d.EOT]))  # 2.068 bar = 29.99 psi
    assert u.state.pressure_psi == pytest.approx(2.068 * 14.5037738, abs=1e-3)


# ---- driver over a real pty and over TCP ----------------------------------------------------------
@pytest.fixture
def unit_pty():
    server, path = serve_pty(unit := VirtualUltimus())
    yield path, unit
    server.close()


def test_driver_sets_units_mode_pressure_over_a_pty(unit_pty):
    path, unit = unit_pty
    with d.UltimusDispenser(path, timeout_s=1.0) as u:
        u.set_units_psi()
        u.set_steady_mode()
        u.set_pressure_psi(30.0)
        u.dispense_toggle()
        assert [h.answer for h in u.history] == ["A0"] * 4
        assert u.history[2].payload == "\x0208PS  0300F2\x03"
    s = unit.state
    assert (s.units, s.mode, s.pressure_psi, s.dispensing) == ("00", "steady", 30.0, True)
    deadline = time.monotonic() + 2.0  # the last EOT is written after the last answer: let it arrive
    while unit.eots < 4 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert unit.eots == 4 and unit.junk_bytes == 0


def test_driver_over_tcp():
    server, url, unit = serve(transport="tcp")
    try:
        with d.UltimusDispenser(url, timeout_s=1.0) as u:
            u.set_pressure_psi(12.3)
        assert unit.state.pressure_counts == 123
    finally:
        server.close()


def test_driver_reports_a2_as_printer_io_error(unit_pty):
    path, unit = unit_pty
    unit.faults = UltimusFaults(fail_at=1)
    with d.UltimusDispenser(path, timeout_s=1.0, name="ultimus0") as u:
        u.set_units_psi()
        with pytest.raises(PrinterIOError, match=r"ultimus0: .*refused 'PS  0300' \(A2\)"):
            u.set_pressure_psi(30.0)


def test_driver_refuses_out_of_range_pressure_before_sending(unit_pty):
    path, unit = unit_pty
    with d.UltimusDispenser(path, timeout_s=1.0) as u:
        with pytest.raises(BadInput, match="150"):
            u.set_pressure_psi(150.0)
    assert unit.packets == 0


def test_silent_unit_and_wrong_port_raise_printer_io_error():
    server, path, _ = serve(transport="pty", faults=UltimusFaults(silent=True))
    try:
        with pytest.raises(PrinterIOError, match="no answer to ENQ"):
            with d.UltimusDispenser(path, timeout_s=0.2) as u:
                u.set_units_psi()
    finally:
        server.close()
    with pytest.raises(PrinterIOError, match="cannot open Ultimus port /dev/no-such-ultimus"):
        d.UltimusDispenser("/dev/no-such-ultimus").connect()


def test_garbled_answer_raises_printer_io_error():
    server, path, _ = serve(transport="pty", faults=UltimusFaults(seed=3, garble=1.0))
    try:
        with pytest.raises(PrinterIOError, match="garbled answer"):
            with d.UltimusDispenser(path, timeout_s=0.5) as u:
                u.set_units_psi()
    finally:
        server.close()


def test_a_port_that_is_no_dispenser():
    # A pty that answers ENQ with text (a modem, a printer console) is not an Ultimus.
    from fab.virtual.pty import PtyServer

    server = PtyServer(lambda data: b"ok\n")
    path = server.start()
    try:
        with pytest.raises(PrinterIOError, match="instead of ACK"):
            with d.UltimusDispenser(path, timeout_s=0.3) as u:
                u.set_units_psi()
    finally:
        server.close()


def test_raw_pyserial_sees_exact_bytes(unit_pty):
    path, _ = unit_pty
    with serial.serial_for_url(path, timeout=1.0) as ser:
        ser.write(bytes([d.ENQ]))
        assert ser.read(1) == bytes([d.ACK])
        ser.write(b"\x0208PS  0300F2\x03")
        assert ser.read(len(A0)) == A0
        ser.write(bytes([d.EOT, d.ENQ]))
        assert ser.read(1) == bytes([d.ACK])
        ser.write(b"\x0208PS  030000\x03")  # wrong checksum
        assert ser.read(len(A2)) == A2


def test_set_points_are_retried_after_a_garbled_answer_but_a_toggle_is_not():
    # seed 1, garble 0.3: answers 1, 4, 9, 10 ... are corrupted; set-points get through on a retry
    server, path, unit = serve(transport="pty", faults=UltimusFaults(seed=1, garble=0.3))
    try:
        with d.UltimusDispenser(path, timeout_s=0.5, retries=5) as u:
            u.set_units_psi()
            u.set_steady_mode()
            for psi in (10.0, 20.0, 30.0):
                u.set_pressure_psi(psi)
            assert unit.state.pressure_psi == 30.0 and unit.state.mode == "steady"
            assert unit.packets > 5  # some were sent twice
            toggles_before = unit.packets
            unit.faults.garble = 1.0
            with pytest.raises(PrinterIOError, match=r"garbled answer .* to 'DI'"):
                u.dispense_toggle()
            assert unit.packets == toggles_before + 1  # sent once: a second DI would toggle back
            assert unit.state.dispensing is True
    finally:
        server.close()
