"""The simulated machine's plate log: every executed line and what it deposited (JSON lines)."""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

from design.fileio import open_append, read_input
from design.limits import MAX_JOURNAL_FILE_BYTES
from fab.errors import BadInput


class PlateLog:
    """The simulated machine's persistent memory: every executed line and what it deposited.

    Written before the journal records the line, so after a crash the plate log is at least as far
    as the journal; resume then starts after the later of the two. Append-only, flushed JSON lines.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open_append(self.path)  # a regular file only; kept open for the job
        self._seen = 0

    def record(self, line_index: int, deposits: Sequence) -> None:
        new = deposits[self._seen :]
        self._seen = len(deposits)
        rec = {
            "line": line_index,
            "deposits": [[list(d.start_xyz_plate), list(d.end_xyz_plate), d.tool, d.ink] for d in new],
        }
        self._fh.write(json.dumps(rec, separators=(",", ":")) + "\n")
        self._fh.flush()

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()


def read_plate(path: str | os.PathLike) -> tuple[int, list[tuple]]:
    """(last executed program line or -1, deposits as (start, end, tool, ink)) from a plate log."""
    last, deps = -1, []
    try:  # a regular file only (a FIFO would block)
        raw = read_input(path, "a plate log", MAX_JOURNAL_FILE_BYTES, BadInput)
    except FileNotFoundError:
        return last, deps
    for line in raw.split(b"\n"):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError):
            continue  # a torn last line
        last = max(last, int(rec["line"]))
        deps += [(tuple(s), tuple(e), int(t), ink) for s, e, t, ink in rec["deposits"]]
    return last, deps


