"""The job journal stays readable whatever moment the writer dies at."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from fab.errors import BadInput
from fab.journal import JobInfo, Journal, read_journal

JOB = JobInfo(
    program="p.gcode",
    content_sha256="ab" * 32,
    profile="simulated",
    profile_sha256="cd" * 32,
    lines_total=100,
)


def test_replay_counts_confirmed_lines_and_events(tmp_path):
    p = tmp_path / "j.jsonl"
    with Journal(p, JOB) as j:
        for i in range(10):
            j.confirmed(i)
        j.event("safe_stop", line=9, reason="operator")
    st = read_journal(p)
    assert st.job == JOB and st.last_confirmed == 9 and st.resume_at == 10
    assert [e["type"] for e in st.events] == ["safe_stop"] and not st.done
    with Journal(p) as j:  # reopened for resume: appends
        j.event("resume", at=10)
        for i in range(10, 100):
            j.confirmed(i)
        j.event("done")
    st = read_journal(p)
    assert st.done and st.last_confirmed == 99


def test_torn_tail_is_ignored_and_repaired(tmp_path):
    p = tmp_path / "j.jsonl"
    with Journal(p, JOB) as j:
        j.confirmed(0)
        j.confirmed(1)
    with open(p, "ab") as fh:
        fh.write(b'{"type":"ok","li')  # the process died mid-write
    st = read_journal(p)
    assert st.torn_tail and st.last_confirmed == 1
    with Journal(p) as j:
        j.confirmed(2)
    st = read_journal(p)
    assert not st.torn_tail and st.last_confirmed == 2


def test_not_a_journal(tmp_path):
    p = tmp_path / "x.jsonl"
    p.write_text('{"type":"ok","line":3}\n')
    with pytest.raises(BadInput, match="not a voxfab job journal"):
        read_journal(p)
    p.write_text("hello\n")
    with pytest.raises(BadInput, match="not a journal record"):
        read_journal(p)
    with pytest.raises(BadInput, match="no such journal"):
        read_journal(tmp_path / "missing.jsonl")


WRITER = """
import sys
from fab.journal import JobInfo, Journal
job = JobInfo(program="p", content_sha256="0", profile="simulated", profile_sha256="0", lines_total=10**9)
j = Journal(sys.argv[1], job, fsync_every=10**9)
print("ready", flush=True)
i = 0
while True:
    j.confirmed(i)
    i += 1
"""


@pytest.mark.slow
@pytest.mark.parametrize("delay_s", [0.05, 0.13, 0.31])
def test_killed_writer_leaves_a_readable_journal(tmp_path, delay_s):
    p = tmp_path / "j.jsonl"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(p)], stdout=subprocess.PIPE)
    assert proc.stdout.readline().strip() == b"ready"
    time.sleep(delay_s)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    st = read_journal(p)
    assert st.last_confirmed >= 0
    lines = [ln for ln in p.read_bytes().split(b"\n")[1:] if ln]
    complete = len(lines) - (1 if st.torn_tail else 0)
    assert st.last_confirmed == complete - 1  # every complete record counted, in order


def test_deferred_job_record_is_written_at_begin_and_discard_gives_the_file_back(tmp_path):
    """A print reserves (locks) its journal before connecting; the job record waits for the printer."""
    from fab.journal import JobInfo, Journal

    info = JobInfo(
        program="p.gcode",
        content_sha256="a" * 64,
        profile="simulated",
        profile_sha256="b" * 64,
        lines_total=3,
        port=None,
        dispenser_port=None,
        design=None,
        beams=[],
    )
    path = tmp_path / "new.jsonl"
    j = Journal(path, info, defer_job=True)
    assert path.exists() and path.stat().st_size == 0 and not j.begun
    j.discard()  # the connection failed: the file this writer created goes away
    assert not path.exists()

    j = Journal(path, info, defer_job=True)
    j.begin()
    j.confirmed(0)
    j.close()
    st = read_journal(path)
    assert st.job.program == "p.gcode" and st.last_confirmed == 0

    kept = tmp_path / "empty.jsonl"
    kept.write_text("")  # an empty file the operator made: not ours to delete
    j = Journal(kept, info, defer_job=True)
    j.discard()
    assert kept.exists()
