"""`voxfab simulator serve` as a real subprocess a host can open and drive; `voxfab ports`; bad input."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys

import pytest
import serial

from fab.errors import BadInput
from fab.printers.gcode_serial import GcodeSerialPrinter, frame
from fab.profiles import load_profile
from fab.virtual.faultspec import parse_faults
from fab.virtual.marlin import MarlinFaults

VOXFAB = [sys.executable, "-m", "fab.cli"]


def _serve(*args: str) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(
        [*VOXFAB, "simulator", "serve", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    line = proc.stdout.readline().strip()
    if not line:
        proc.kill()
        raise AssertionError(f"serve printed no address: {proc.stderr.read()}")
    return proc, line


def _stop(proc: subprocess.Popen) -> tuple[int, str]:
    proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    return proc.returncode, err


@pytest.mark.slow
def test_serve_prints_a_path_pyserial_can_open_and_talk_to():
    proc, path = _serve("--profile", "simulated")
    try:
        assert path.startswith("/dev/")
        with serial.serial_for_url(path, baudrate=115200, timeout=2.0) as ser:
            assert ser.readline() == b"start\n"
            ser.readline()
            ser.write(frame(0, "M110 N0") + frame(1, "G28") + frame(3, "G28"))
            assert ser.readline() == b"ok\n"
            assert ser.readline() == b"ok\n"
            assert ser.readline() == b"Error:Line Number is not Last Line Number+1, Last Line: 1\n"
            assert ser.readline() == b"Resend: 2\n"
    finally:
        code, err = _stop(proc)
    assert code == 0 and "stopped" in err and "Traceback" not in err


@pytest.mark.slow
def test_driver_prints_through_a_separate_simulator_process():
    proc, path = _serve("--profile", "simulated", "--faults", "resend=0.03,checksum=0.03,seed=4")
    try:
        profile = load_profile("simulated")
        conn = dataclasses.replace(profile.connection, kind="gcode-serial", timeout_s=0.5)
        profile = dataclasses.replace(profile, connection=conn)
        lines = ["G21", "G90", "G28"] + [f"G0 X{20 + i % 30} Y{20 + i // 30} Z2 F1200" for i in range(600)]
        progress = []
        with GcodeSerialPrinter(profile, path) as pr:
            pr.run(lines, on_progress=progress.append)
            stats = pr.status().extra
        assert [p.line_index for p in progress] == list(range(len(lines)))
        assert stats["resends"] > 0
    finally:
        code, _ = _stop(proc)
    assert code == 0


@pytest.mark.slow
def test_serve_json_and_resend_without_ok():
    proc, line = _serve("--profile", "simulated", "--json", "--resend-without-ok")
    try:
        info = json.loads(line)
        assert info["kind"] == "marlin" and info["profile"] == "simulated"
        with serial.serial_for_url(info["address"], baudrate=115200, timeout=0.5) as ser:
            ser.readline()
            ser.readline()
            ser.write(frame(0, "M110 N0") + frame(2, "G28"))
            assert ser.readline() == b"ok\n"
            assert ser.readline() == b"Error:Line Number is not Last Line Number+1, Last Line: 0\n"
            assert ser.readline() == b"Resend: 1\n"
            assert ser.readline() == b""  # no ok after the Resend
    finally:
        proc.terminate()  # SIGTERM stops it as cleanly as Ctrl-C
        _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0 and "stopped" in err


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--profile", "simulated", "--faults", "bogus=1"], "--faults: unknown fault 'bogus'"),
        (["--profile", "simulated", "--faults", "resend=7"], "--faults: fault resend: bad value '7'"),
        (["--profile", "simulated", "--kind", "grbl"], "--kind: 'grbl' is not one of"),
        (["--profile", "simulated", "--time-scale", "-1"], "--time-scale: must be >= 0"),
        (["--profile", "no-such-profile"], "unknown profile 'no-such-profile'"),
        (["--profile", "aerotech-a3200-dual", "--kind", "marlin"], "--kind marlin: profile"),
        (["--profile", "simulated", "--transport", "tcp"], "served on a pty only"),
    ],
)
def test_bad_input_is_one_line_exit_2(capsys, args, needle):
    from fab.cli import main

    assert main(["simulator", "serve", *args]) == 2
    out, err = capsys.readouterr()
    assert err.strip().count("\n") == 0 and needle in err and out == ""
    assert err.startswith("voxfab: error: ")


def test_ports_json_lists_what_pyserial_lists(capsys):
    from serial.tools import list_ports

    from fab.cli import main

    assert main(["ports", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert sorted(row["device"] for row in rows) == sorted(p.device for p in list_ports.comports())
    assert all(set(row) == {"device", "description", "hwid"} for row in rows)


def test_parse_faults_types():
    f = parse_faults(MarlinFaults, "resend=0.1,seed=9,reset_at_line=40,silent")
    assert (f.resend, f.seed, f.reset_at_line, f.silent) == (0.1, 9, 40, True)
    assert parse_faults(MarlinFaults, None) == MarlinFaults()
    with pytest.raises(BadInput, match="seed"):
        parse_faults(MarlinFaults, "seed=x")


@pytest.mark.slow
def test_serve_a3200_over_tcp_answers_the_ascii_interface():
    proc, address = _serve("--profile", "aerotech-a3200-dual", "--transport", "tcp")
    try:
        assert address.startswith("socket://127.0.0.1:")
        with serial.serial_for_url(address, timeout=2.0) as link:
            link.write(b"G90\n")
            assert link.read(1) == b"%"  # the A3200 success code
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0 and "virtual a3200" in err
