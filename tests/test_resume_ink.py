"""A resume after a syringe swap prints with the swapped ink, and the operator confirms the syringe.

The one-nozzle Marlin profile pauses (M0) for the operator to swap syringes between inks; the
firmware learns the ink only from the program's ``M117 ink T0 <ink>`` line (comments never reach
it). A host killed after the first swap and resumed must restate the ink as a command: the virtual
Marlin's own record (every deposit with the ink loaded when it ran, kept across its resets) is
compared with an uninterrupted print, deposit by deposit, and decoded to the design independently.
"""

from __future__ import annotations

import os
import signal
import time
from collections import Counter
from pathlib import Path

import pytest

from fab.decode import decode_filaments
from fab.errors import EXIT_INTERRUPTED, VoxfabError
from fab.job.session import PrintSession, print_job
from fab.journal import read_journal
from fab.profiles import load_profile
from fab.virtual.marlin import VirtualMarlin
from fab.virtual.pty import PtyServer
from tests.test_job_session import ScriptedUI
from tests.test_resume_reprint import fork_host as _host

MARLIN = load_profile("marlin-pneumatic")
DESIGN = """name: qc
beam: {length_mm: 20, voxel_length_mm: 5, layers: 3}
levels: [3, -2, 0, 1]
field: {magnitude_mT: 40}
"""


def _key(d) -> tuple:
    return tuple(round(v, 4) for v in d.start_xyz_plate), tuple(round(v, 4) for v in d.end_xyz_plate)


class KillAfterSwap(VirtualMarlin):
    """SIGKILLs the host at the ``after``-th print move queued after the first operator pause (M0)."""

    def __init__(self, profile, after: int, **kw):
        super().__init__(profile, **kw)
        self.after, self.host, self.swapped, self.killed = after, None, 0, False

    def _execute(self, text, n):
        out = super()._execute(text, n)
        if text.startswith("M0 "):
            self.swapped += 1
        elif self.swapped and text.startswith("G1 ") and self.host is not None and not self.killed:
            self.after -= 1
            if self.after <= 0:
                self.killed = True
                os.kill(self.host, signal.SIGKILL)
        return out


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted print on the virtual Marlin: deposit -> ink."""
    d = tmp_path_factory.mktemp("ref") / "d.yaml"
    d.write_text(DESIGN)
    fw = VirtualMarlin(MARLIN)
    server = PtyServer(fw)
    server.start()
    try:
        assert print_job([d], MARLIN.name, port=server.path)["status"] == "done"
    finally:
        server.close()
    inks = {}
    for dep in fw.plate:
        assert inks.setdefault(_key(dep), dep.ink) == dep.ink
    return inks, Counter(dep.ink for dep in fw.plate)


def _killed_after_swap(tmp_path: Path, after: int):
    d = tmp_path / "d.yaml"
    d.write_text(DESIGN)
    fw = KillAfterSwap(MARLIN, after)
    server = PtyServer(fw)
    server.start()
    fw.host = _host(d, server.path)  # `voxfab print --yes` in a forked copy of this process
    _, status = os.waitpid(fw.host, 0)
    assert os.waitstatus_to_exitcode(status) == -signal.SIGKILL and fw.killed
    for _ in range(100):  # the board, left alone, runs what it had queued
        if not fw.planner:
            break
        time.sleep(0.02)
    return server, fw, tmp_path / "d.gcode.journal.jsonl"


@pytest.mark.slow
def test_resume_after_a_swap_prints_with_the_swapped_ink_and_asks_for_the_syringe(tmp_path, reference):
    inks, counts = reference
    server, fw, journal = _killed_after_swap(tmp_path, after=3)
    try:
        ui = ScriptedUI()
        res = PrintSession(ui).resume(journal)
    finally:
        server.close()
    assert res["status"] == "done"
    asked = [q for q in ui.asked if "Is that the syringe loaded" in q]
    assert len(asked) == 1 and "T0 inactive" in asked[0]  # the ink loaded at the first swap
    # every deposit on the firmware's plate has the ink the uninterrupted print gave it
    wrong = [(k, dep.ink, inks.get(k)) for dep in fw.plate if inks.get(k := _key(dep)) != dep.ink]
    assert not wrong, wrong[:3]
    assert set(map(_key, fw.plate)) == set(inks)  # none missing (a queued move may be doubled)
    unique = {_key(dep): dep for dep in fw.plate}
    assert Counter(dep.ink for dep in unique.values()) == counts
    # and decoded on its own (one deposit per filament segment), the plate is the design
    st = read_journal(journal)
    from fab.journal import beams_from_json

    beams = beams_from_json(st.job.beams)
    deps = [(d.start_xyz_plate, d.end_xyz_plate, d.tool, d.ink) for d in unique.values()]
    assert decode_filaments(deps, beams, MARLIN) == [(3, -2, 0, 1)]


@pytest.mark.slow
def test_a_no_to_the_syringe_question_aborts_before_anything_flows(tmp_path):
    server, fw, journal = _killed_after_swap(tmp_path, after=2)
    try:
        before = len(fw.plate)
        with pytest.raises(VoxfabError) as ei:
            PrintSession(ScriptedUI(asks=[False])).resume(journal)
        assert ei.value.exit_code == EXIT_INTERRUPTED and "did not confirm T0 inactive" in str(ei.value)
        assert len(fw.plate) == before and not fw.machine.open_valves  # nothing deposited
        assert read_journal(journal).events[-1]["type"] == "abort"
        res = PrintSession(ScriptedUI(asks=[True])).resume(journal)  # loaded now: it finishes
        assert res["status"] == "done"
    finally:
        server.close()
