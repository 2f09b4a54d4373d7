"""Firmware identity at connect (M115) and unrequested oks: a port that floods ``ok`` is no printer."""

from __future__ import annotations

import dataclasses

import pytest

from fab.errors import PrinterIOError
from fab.printers.gcode_serial import GcodeSerialPrinter
from fab.printers.marlin_link import LinkError, MarlinLink, Note
from fab.printers.marlin_texts import parse_m115
from fab.profiles import load_profile
from fab.virtual.marlin import serve_marlin
from fab.virtual.okflood import OkFlood
from fab.virtual.pty import PtyServer


def profile_with(timeout_s: float = 0.2):
    p = load_profile("simulated")
    conn = dataclasses.replace(p.connection, kind="gcode-serial", timeout_s=timeout_s)
    return dataclasses.replace(p, connection=conn)


def test_parse_m115_reads_marlins_klippers_and_octoprints_answers():
    marlin = parse_m115(
        [
            "FIRMWARE_NAME:Marlin 2.1.2.1 (Jun 11 2023 12:00:00) SOURCE_CODE_URL:github.com/MarlinFirmware/Marlin "
            "PROTOCOL_VERSION:1.0 MACHINE_TYPE:Ender-3 V2 EXTRUDER_COUNT:1 UUID:cede2a2f-41a2-4748-9b12-c55c62f367ff",
            "Cap:EMERGENCY_PARSER:1",
            "Cap:ADVANCED_OK:0",
        ]
    )
    assert marlin.name == "Marlin 2.1.2.1 (Jun 11 2023 12:00:00)"
    assert marlin.fields["MACHINE_TYPE"] == "Ender-3 V2" and marlin.fields["EXTRUDER_COUNT"] == "1"
    assert marlin.capabilities == {"EMERGENCY_PARSER": True, "ADVANCED_OK": False}
    assert "EMERGENCY_PARSER on" in marlin.describe()
    klipper = parse_m115(["FIRMWARE_NAME:Klipper FIRMWARE_VERSION:v0.12.0-85-gd785b396"])
    assert klipper.name == "Klipper" and klipper.fields["FIRMWARE_VERSION"] == "v0.12.0-85-gd785b396"
    octo = parse_m115(["FIRMWARE_NAME:Virtual Marlin 1.0 PROTOCOL_VERSION:1.0", "Cap:EMERGENCY_PARSER:0"])
    assert octo.name == "Virtual Marlin 1.0" and "EMERGENCY_PARSER OFF" in octo.describe()
    assert parse_m115(["ok", "echo:Unknown command: \"M115\""]) is None


@pytest.mark.parametrize("flood_s", [0.0, 0.01])
def test_an_ok_flooding_port_is_refused_at_connect_with_one_line(flood_s):
    server = PtyServer(OkFlood(flood_s))
    server.start()
    try:
        pr = GcodeSerialPrinter(profile_with(timeout_s=0.1), server.path)
        with pytest.raises(PrinterIOError, match="does not identify itself: no FIRMWARE_NAME") as err:
            pr.connect()
        assert err.value.exit_code == 3 and "\n" not in str(err.value)
        assert "only 'ok'" in str(err.value)
        assert pr.status().connected is False  # the port was let go
    finally:
        server.close()


def test_the_virtual_marlin_is_identified_and_logged():
    profile = profile_with()
    server, fw = serve_marlin(profile)
    log, notes = [], []
    try:
        pr = GcodeSerialPrinter(profile, server.path, log=lambda d, t: log.append((d, t)))
        pr.notify = notes.append
        with pr:
            assert pr.identity is not None and pr.identity.name.startswith("Marlin 2.1.2")
            assert pr.identity.capabilities["EMERGENCY_PARSER"] is True
            assert pr.kind.startswith("GcodeSerialPrinter (Marlin 2.1.2")  # the "connected:" log line
            pr.run(["G28", "G0 X10 Y10 Z5 F600"])
        assert ("!", f"firmware: {pr.identity.describe()}") in log
        assert notes == [f"firmware: {pr.identity.describe()}"]
        assert fw.executed[0] == "M115"
    finally:
        server.close()


def test_unrequested_oks_are_ignored_then_a_protocol_fault():
    link = MarlinLink(127, 10, timeout_s=1.0, max_probes=3, resend_grace_s=0.5)
    link.start(iter([("G28", 0)]), 0.0)
    link.next_bytes()
    assert link.receive("ok", 0.0) is None and link.acked == 1  # the answer to N1
    # nothing is outstanding now: further oks answer nothing, and never settle a line
    assert link.receive("ok", 0.0) == Note("'ok' with no line outstanding ignored")
    assert link.receive("ok", 0.0) == Note("'ok' with no line outstanding ignored")
    event = link.receive("ok", 0.0)
    assert isinstance(event, LinkError) and "3 times with no line outstanding" in event.text
    assert link.acked == 1


def test_the_a3200_path_names_what_the_controller_answered_to_version():
    from fab.printers.aerotech import AerotechPrinter
    from fab.virtual import a3200

    profile = load_profile("aerotech-a3200-dual")
    server, address, _ = a3200.serve(profile, transport="pty")
    try:
        pr = AerotechPrinter(profile, address, "none", timeout_s=0.5)
        assert pr.kind == "AerotechPrinter"  # nothing known before it answers
        pr.connect()
        assert pr.kind == f"AerotechPrinter (A3200 ~VERSION: {a3200.VERSION})"
        pr.close()
    finally:
        server.close()


DESIGN = """name: qc
beam: {length_mm: 20, voxel_length_mm: 5, layers: 3}
levels: [3, -2, 0, 1]
field: {magnitude_mT: 40}
"""


@pytest.mark.slow
def test_voxfab_print_to_an_ok_flooding_port_exits_3_with_one_line(tmp_path, capsys):
    from fab.cli import main

    d = tmp_path / "d.yaml"
    d.write_text(DESIGN)
    flood = OkFlood()
    server = PtyServer(flood)
    server.start()
    try:
        code = main(["print", str(d), "-p", "marlin-pneumatic", "--port", server.path, "-y"])
    finally:
        server.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 3
    lines = [t for t in err if "FIRMWARE_NAME" in t]
    assert len(lines) == 1 and "does not identify itself" in lines[0] and "Traceback" not in "\n".join(err)
    assert flood.lines_in == 2  # M110 and M115: not one program line was sent


@pytest.mark.slow
def test_a_print_log_names_the_firmware_found(tmp_path):
    from pathlib import Path

    from fab.job.session import print_job

    profile = load_profile("marlin-pneumatic")
    d = tmp_path / "d.yaml"
    d.write_text(DESIGN)
    server, fw = serve_marlin(profile)
    try:
        res = print_job([d], profile.name, port=server.path)
    finally:
        server.close()
    assert res["status"] == "done"
    log = Path(res["log"]).read_text()
    assert "connected: GcodeSerialPrinter (Marlin 2.1.2 (voxfab virtual)" in log
    assert "firmware: Marlin 2.1.2 (voxfab virtual)" in log
