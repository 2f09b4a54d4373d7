"""End to end over real serial devices: design -> compile -> check -> print through the real drivers
to the virtual firmwares on pseudo-terminals (and TCP) -> the filaments the firmware deposited decode
to the design's levels."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from fab.decode import decode_filaments
from fab.job.session import print_job
from fab.journal import beams_from_json, read_journal
from fab.profiles import PROFILE_DIR, load_profile
from fab.virtual import a3200, ultimus
from fab.virtual.marlin import serve_marlin

DESIGN = """name: qc
beam: {length_mm: 20, voxel_length_mm: 5, layers: 3}
levels: [3, -2, 0, 1]
field: {magnitude_mT: 40}
"""


def _decoded(journal: str, machine, profile) -> list[tuple[int, ...]]:
    beams = beams_from_json(read_journal(journal).job.beams)
    fil = [(d.start_xyz_plate, d.end_xyz_plate, d.tool, d.ink) for d in machine.deposits]
    return decode_filaments(fil, beams, profile)


@pytest.mark.slow
@pytest.mark.parametrize("transport", ["pty", "tcp"])
def test_aerotech_dialect_through_virtual_a3200_and_ultimus(tmp_path, transport):
    profile = load_profile("aerotech-a3200-dual")
    d = tmp_path / "d.yaml"
    d.write_text(DESIGN)
    server, address, controller = a3200.serve(profile, transport=transport)
    disp = [ultimus.serve(transport="pty") for _ in range(2)]
    try:
        ports = ",".join(f"ultimus{i}={addr}" for i, (_, addr, _) in enumerate(disp))
        res = print_job([d], profile.name, port=address, dispenser_port=ports)
        assert res["status"] == "done"
        assert _decoded(res["journal"], controller.machine, profile) == [(3, -2, 0, 1)]
        assert controller.machine.is_safe()
        # the pressure of each ink was set at job start, on the dispenser of its tool
        assert [u.state.pressure_psi for _, _, u in disp] == [30.0, 25.0]
        log = Path(res["log"]).read_text()
        assert "> $DO[" in log and "< %" in log  # sent and received lines are both logged
    finally:
        server.close()
        for s, _, _ in disp:
            s.close()


@pytest.mark.slow
def test_gcode_dialect_through_virtual_marlin(tmp_path):
    # the shipped two-nozzle G-code machine, reached through the real serial driver
    data = yaml.safe_load((PROFILE_DIR / "simulated.yaml").read_text())
    data["name"] = "dual-marlin"
    data["connection"] = {"kind": "gcode-serial", "baudrate": 115200, "rx_buffer_bytes": 127}
    prof_path = tmp_path / "dual-marlin.yaml"
    prof_path.write_text(yaml.safe_dump(data))
    profile = load_profile(str(prof_path))
    d = tmp_path / "d.yaml"
    d.write_text(DESIGN)
    server, fw = serve_marlin(profile)
    try:
        res = print_job([d], str(prof_path), port=server.path)
        assert res["status"] == "done"
        assert _decoded(res["journal"], fw.machine, profile) == [(3, -2, 0, 1)]
        assert fw.machine.is_safe() or not fw.machine.open_valves
        assert fw.max_fill <= profile.connection.rx_buffer_bytes
    finally:
        server.close()


@pytest.mark.slow
def test_one_nozzle_manual_swap_through_virtual_marlin(tmp_path):
    """marlin-pneumatic: the operator swaps syringes at M0 pauses; the firmware learns each ink from the
    program's M117 note, so what it deposits decodes to the design, inactive layers included."""
    profile = load_profile("marlin-pneumatic")
    d = tmp_path / "d.yaml"
    d.write_text(DESIGN)
    server, fw = serve_marlin(profile)
    try:
        res = print_job([d], profile.name, port=server.path)
        assert res["status"] == "done"
        inks = {dep.ink for dep in fw.machine.deposits}
        assert inks == {"magnetic", "inactive"}
        assert _decoded(res["journal"], fw.machine, profile) == [(3, -2, 0, 1)]
        assert "operator pause" in Path(res["log"]).read_text()
    finally:
        server.close()


def test_a_port_in_use_is_refused_with_one_line_exit_3(tmp_path, capsys):
    import serial

    from fab.cli import main

    profile = load_profile("marlin-pneumatic")
    d = tmp_path / "d.yaml"
    d.write_text(DESIGN)
    server, fw = serve_marlin(profile)
    holder = serial.Serial(server.path, exclusive=True)  # another program has the printer open
    try:
        assert main(["print", str(d), "--profile", profile.name, "--port", server.path, "--yes"]) == 3
        err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        assert len(err) == 1 and "in use" in err[0]
        assert fw.executed == []  # nothing reached the printer
        assert not list(tmp_path.glob("*.journal.jsonl"))
    finally:
        holder.close()
        server.close()
