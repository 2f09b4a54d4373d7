"""Other firmwares' error texts, a receive buffer smaller than the profile's, and fault messages that
name the right line: the driver against the virtual Marlin over a real pty, every line once."""

from __future__ import annotations

import dataclasses

import pytest

from fab.errors import MachineFault
from fab.printers.gcode_serial import GcodeSerialPrinter, frame, program_commands
from fab.printers.marlin_link import LinkError, MarlinLink, WindowReduced
from fab.printers.marlin_texts import protocol_error_kind
from fab.profiles import load_profile
from fab.virtual.marlin import ERROR_TEXTS, MarlinFaults, serve_marlin

PROTOCOL = {"M105", "M110 N0", "M115"}


def profile_with(timeout_s: float = 0.2):
    """The simulated machine behind a gcode-serial link with the shipped Marlin profile's buffer."""
    p = load_profile("simulated")
    rx = load_profile("marlin-pneumatic").connection.rx_buffer_bytes  # 127: the default profile's
    conn = dataclasses.replace(p.connection, kind="gcode-serial", timeout_s=timeout_s, rx_buffer_bytes=rx)
    return dataclasses.replace(p, connection=conn)


def program(n: int) -> list[str]:
    lines = ["G21", "G90", "M83", "G28"]
    i = 0
    while len(lines) < n:
        x, y = 20 + i % 60, 20 + (i // 60) % 60
        if i % 5 == 0:
            lines += ["M42 P4 S255", f"G1 X{x + 1} F300", "M42 P4 S0"]
        lines.append(f"G0 X{x} Y{y} Z1.3 F1200")
        i += 1
    return lines[:n]


def run_once(profile, lines, **fw_kwargs):
    server, fw = serve_marlin(profile, **fw_kwargs)
    notes: list[str] = []
    log: list[tuple[str, str]] = []
    try:
        pr = GcodeSerialPrinter(profile, server.path, log=lambda d, t: log.append((d, t)))
        pr.notify = notes.append
        with pr:
            pr.run(lines)
            stats = pr.status().extra
        assert not server.handler_errors
    finally:
        server.close()
    executed = [c for c in fw.executed if c not in PROTOCOL]
    assert executed[:-1] == [c for c, _ in program_commands(lines)]  # every line once, in order
    return fw, stats, notes, log, pr


def test_error_texts_naming_a_checksum_or_a_line_number_are_resend_requests():
    for dialect in ERROR_TEXTS.values():
        for kind in ("line", "checksum", "no_checksum"):
            assert protocol_error_kind(dialect[kind].format(last=4, n=5, got=7)[6:]) is not None
    assert protocol_error_kind("No Line Number with checksum, Last Line: 3") == "linenumber"
    assert protocol_error_kind("Format error") == "checksum"  # Smoothieware
    for fault in ("Printer halted. kill() called!", "MAXTEMP triggered!", "Move outside travel on X"):
        assert protocol_error_kind(fault) is None


@pytest.mark.slow
@pytest.mark.parametrize("texts", ["repetier", "octoprint"])
@pytest.mark.parametrize("ok_after_resend", [True, False])
def test_other_firmwares_error_texts_are_resent_and_every_line_runs_once(texts, ok_after_resend):
    faults = MarlinFaults(seed=5, resend=0.03, checksum=0.03, lose=0.02)
    fw, stats, _, log, _ = run_once(
        profile_with(), program(300), error_texts=texts, faults=faults, ok_after_resend=ok_after_resend
    )
    assert stats["resends"] > 0 and fw.errors_sent > 0
    wording = ERROR_TEXTS[texts]["checksum"]
    assert any(t == wording for d, t in log if d == "<")  # the firmware did speak its own texts


@pytest.mark.slow
@pytest.mark.parametrize("ok_after_resend", [True, False])
def test_a_64_byte_firmware_buffer_with_the_default_profile_completes(ok_after_resend):
    profile = profile_with()
    assert profile.connection.rx_buffer_bytes == 127
    fw, stats, notes, log, pr = run_once(profile, program(300), rx_buffer_bytes=64, ok_after_resend=ok_after_resend)
    assert fw.overflow_bytes > 0  # it did overflow at first ...
    assert stats["window_bytes"] <= 64  # ... and the driver fell back to a window that fits
    assert len(notes) == 2 and "rx_buffer_bytes (127)" in notes[1]  # the identity, then said once
    assert sum("rx_buffer_bytes" in t for d, t in log if d == "!") >= 1


@pytest.mark.slow
def test_a_refusal_names_the_refused_line_not_the_one_after_the_safe_stop():
    lines = program(60)
    lines[39] = "G0 X9999 Y20 Z1.3 F1200"  # program line 40: outside the travel
    profile = profile_with()
    server, fw = serve_marlin(profile)
    try:
        with GcodeSerialPrinter(profile, server.path) as pr:
            with pytest.raises(MachineFault) as err:
                pr.run(lines)
    finally:
        server.close()
    text = str(err.value)
    wire_n = 1 + 39  # the program starts at N1 (M115 goes unnumbered)
    assert f"printer refused program line 40 (wire line N{wire_n}):" in text, text
    assert not any("X9999" in c for c in fw.executed)  # refused as it was parsed: never queued


def test_a_resend_of_a_rewound_line_is_followed_not_called_never_sent():
    link = MarlinLink(127, 10, timeout_s=1.0, max_probes=3, resend_grace_s=0.5)
    link.ok_after_resend = True
    link.start(iter([(f"G0 X{i}", i) for i in range(6)]), 0.0)
    link.next_bytes(sum(len(frame(n, f"G0 X{n - 1}")) for n in range(1, 5)))  # N1..N4 on the wire
    assert link.sent_max == 4
    assert link.receive("Error:checksum mismatch, Last Line: 1", 0.0) is None
    assert link.receive("Resend: 2", 0.0) is None  # rewound: send_n is 2 again
    assert link.receive("ok", 0.0) is None
    # the firmware, authoritative, now asks for N4 (it has N3): N4 was sent before the rewind
    assert not isinstance(link.receive("Resend: 4", 0.0), LinkError)
    assert link.acked == 3 and link.send_n == 4
    event = link.receive("Resend: 9", 0.0)  # truly never sent
    assert isinstance(event, LinkError) and "never sent (sent up to 4)" in event.text


def test_the_window_halves_on_the_overflow_pattern_and_says_so_once():
    link = MarlinLink(127, 10, timeout_s=1.0, max_probes=3, resend_grace_s=0.5)
    link.ok_after_resend = True
    link.start(iter([(f"G0 X{i}.5 Y{i}.5", i) for i in range(200)]), 0.0)
    events = []
    for _ in range(6):  # each burst: its first line ok, the next refused (lost past 64 bytes)
        link.next_bytes()
        first = link._ledger[0].n
        link.receive("ok", 0.0)
        link.receive(f"Error:Line Number is not Last Line Number+1, Last Line: {first}", 0.0)
        events.append(link.receive(f"Resend: {first + 1}", 0.0))
        link.receive("ok", 0.0)
    reduced = [e for e in events if isinstance(e, WindowReduced)]
    assert reduced and reduced[0].old_bytes == 127 and reduced[0].new_bytes == 63
    assert [e.first for e in reduced] == [True] + [False] * (len(reduced) - 1)
    assert "connection.rx_buffer_bytes (127)" in reduced[0].text


@pytest.mark.slow  # the CLI's first import
def test_a_profile_whose_longest_line_cannot_fit_its_buffer_is_refused(tmp_path):
    from fab.cli import main
    from fab.profiles import check_line_fit, longest_wire_line, resolve_profile_path

    text = resolve_profile_path("marlin-pneumatic").read_text()
    assert "rx_buffer_bytes: 127" in text
    bad = tmp_path / "tiny.yaml"
    bad.write_text(text.replace("rx_buffer_bytes: 127", "rx_buffer_bytes: 40"))
    profile = load_profile(str(bad))
    size, cmd = longest_wire_line(profile)
    # hand count: the far corner at the fastest feed, with a 6-digit number and a 3-digit checksum
    assert cmd == "G1 X-220.000 Y-220.000 Z-200.000 F9000.000"
    assert size == len("N999999 ") + len(cmd) + len("*255\n") == 55
    with pytest.raises(Exception, match=r"profile 'marlin-pneumatic': connection.rx_buffer_bytes 40 .* 55 bytes"):
        check_line_fit(profile)
    check_line_fit(load_profile("marlin-pneumatic"))  # the shipped one fits
    assert main(["profiles", "validate", str(bad)]) == 2
    assert main(["profiles", "validate", "marlin-pneumatic"]) == 0
    # compile refuses it too, before writing anything: the program's own longest line does not fit
    d = tmp_path / "d.yaml"
    d.write_text("name: qc\nbeam: {length_mm: 20, voxel_length_mm: 5, layers: 3}\nlevels: [3, -2, 0, 1]\n"
                 "field: {magnitude_mT: 40}\n")  # fmt: skip
    out = tmp_path / "beam.gcode"
    assert main(["compile", str(d), "-p", str(bad), "-o", str(out)]) == 2
    assert not out.exists()


def test_the_paced_wire_takes_the_bytes_time_and_the_firmware_its_latency():
    import time

    from fab.virtual.pacing import Paced

    wire = Paced(lambda data: b"ok\n", 1000, latency_s=(0.01, 0.01))  # 100 bytes/s each way
    before = time.monotonic()
    assert wire(b"N1 G28*18\nN2 G28*17\n") == b""
    t0 = wire._rx_free - 0.2  # when the write reached the wire (20 bytes take 0.2 s)
    assert t0 >= before
    # line 1: 10 bytes in at t0+0.1, done +0.01, its 3-byte ok back by t0+0.14; line 2 in at t0+0.2
    # (the wire is busy with line 1 first), done at +0.21, ok back at +0.24
    assert wire.tick(t0 + 0.135) == b""
    assert wire.tick(t0 + 0.145) == b"ok\n"
    assert wire.tick(t0 + 0.235) == b""
    assert wire.tick(t0 + 0.245) == b"ok\n"
