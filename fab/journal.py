"""The job journal: an append-only, flushed JSON-lines record of a print, readable after any crash.

The first record names the job (program hash, profile, line count); later records say which program
lines the machine confirmed and what happened (pauses, safe stops, faults, completion). A torn last
line (the process died mid-write) is ignored on read, so a journal is always readable. Resume starts
after the last line the machine confirmed. Over gcode-serial "confirmed" means EXECUTED: Marlin
answers a move once it is queued, so a line is recorded only once a synchronising command after it
was answered (fab/printers/gcode_serial.py); a stop's ``maybe_deposited`` names the print moves
queued but not known to have run, which the resume (``reprints``) prints again.
"""

from __future__ import annotations

import contextlib
import json
import os

try:
    import fcntl
except ImportError:  # pragma: no cover - not on Windows: no lock, one print per journal by convention
    fcntl = None  # type: ignore[assignment]
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from design.fileio import open_append, read_input
from design.limits import MAX_JOURNAL_FILE_BYTES
from fab.errors import BadInput
from fab.toolpath import BeamPlacement

JOURNAL_VERSION = 1


@dataclass(frozen=True)
class JobInfo:
    """What identifies a job: the program, its hash and the profile it was compiled for."""

    program: str  # path of the program file
    content_sha256: str
    profile: str
    profile_sha256: str
    lines_total: int
    port: str | None = None
    dispenser_port: str | None = None
    design: str | None = None
    beams: list[dict[str, Any]] = field(default_factory=list)  # BeamPlacements, for decoding deposits


@dataclass
class JournalState:
    """What a journal says about its job after replay."""

    job: JobInfo
    last_confirmed: int = -1  # index of the last program line the machine confirmed (-1: none)
    last_queued: int = -1  # gcode-serial: the last print move the printer took (ok) but maybe not ran
    events: list[dict[str, Any]] = field(default_factory=list)
    done: bool = False
    aborted: bool = False
    torn_tail: bool = False

    @property
    def resume_at(self) -> int:
        return self.last_confirmed + 1


class Journal:
    """Append-only writer. Every record is one JSON line, flushed; fsync on milestones.

    One print at a time: the file is locked (flock) while open, so a second ``voxfab print`` on the
    same journal (a resume started while the job still runs) is refused instead of interleaving
    its records. A new job (``job`` given) needs an empty or missing file.

    ``defer_job=True`` takes the lock (and the file) now but writes the job record only at
    ``begin()``: a print reserves its journal before it opens the port, so two prints started at
    once on one new journal cannot both talk to the machine; ``discard()`` gives the file back
    (removed if this writer created it and nothing was written) when the connection fails.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        job: JobInfo | None = None,
        *,
        fsync_every: int = 200,
        defer_job: bool = False,
    ):
        self.path = Path(path)
        self.last_confirmed: int | None = None  # the last line this process journaled as confirmed
        self._fsync_every = fsync_every
        self._since_sync = 0
        self._job: JobInfo | None = None
        if job is None and not (self.path.exists() and self.path.stat().st_size > 0):
            raise BadInput(f"{self.path}: no such journal")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        created = not self.path.exists()
        self._fh = open_append(self.path)  # a regular file only (design.fileio); kept open for the job
        self._lock()
        exists = os.fstat(self._fh.fileno()).st_size > 0  # decided under the lock
        self._created = created and not exists
        if job is not None and exists:
            self._fh.close()
            raise BadInput(
                f"{self.path}: already holds a job: resume it with --resume {self.path}, "
                "or give --journal NEW"
            )
        if exists:
            self._repair_tail()
        if job is not None and not exists:
            self._job = job
            if not defer_job:
                self.begin()

    @property
    def begun(self) -> bool:
        """True once the job record is on disk (always, for a journal opened to resume)."""
        return self._job is None

    def begin(self) -> None:
        """Write the deferred job record (a no-op when it is already written)."""
        if self._job is not None:
            job, self._job = self._job, None
            self._write({"type": "job", "version": JOURNAL_VERSION, **job.__dict__}, sync=True)

    def discard(self) -> None:
        """Close a journal whose job never began; remove the file if this writer created it empty."""
        if self.begun:
            self.close()
            return
        empty = os.fstat(self._fh.fileno()).st_size == 0
        if self._created and empty:
            with contextlib.suppress(OSError):
                self.path.unlink()  # unlinked under the lock: a waiting print finds no file, not ours
        self._fh.close()

    def _lock(self) -> None:
        if fcntl is None:
            return
        try:
            fcntl.flock(self._fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._fh.close()
            raise BadInput(
                f"{self.path}: in use by another voxfab print (one print per journal; "
                "let it finish or stop it first)"
            ) from None

    def _repair_tail(self) -> None:
        """A torn last line (crash mid-write) is cut off before appending, so the file stays valid.

        Cut through the open (locked) descriptor: reopening the file would drop the lock."""
        data = self.path.read_bytes()
        if data and not data.endswith(b"\n"):
            self._fh.flush()
            os.ftruncate(self._fh.fileno(), data.rfind(b"\n") + 1)

    def _write(self, record: dict[str, Any], *, sync: bool = False) -> None:
        record.setdefault("t", round(time.time(), 3))
        self._fh.write(json.dumps(record, separators=(",", ":")) + "\n")
        self._fh.flush()
        self._since_sync += 1
        if sync or self._since_sync >= self._fsync_every:
            os.fsync(self._fh.fileno())
            self._since_sync = 0

    def confirmed(self, line_index: int) -> None:
        """The machine confirmed program line ``line_index`` (0-based)."""
        self._write({"type": "ok", "line": line_index})
        self.last_confirmed = line_index

    def queued(self, line_index: int) -> None:
        """gcode-serial: the printer took (ok'd, queued in its planner) print move ``line_index``,
        not yet known to have run; a resume after a killed host names it as maybe deposited."""
        self._write({"type": "queued", "line": line_index})

    def event(self, kind: str, **data: Any) -> None:
        """A milestone (pause, resume, safe_stop, fault, abort, done ...): always fsynced."""
        self._write({"type": kind, **data}, sync=True)

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_journal(path: str | os.PathLike) -> JournalState:
    """Replay a journal; raises BadInput for a file that is not a voxfab journal."""
    path = Path(path)
    try:  # a regular file only: a FIFO would block, /dev/zero never end
        raw = read_input(path, "a journal", MAX_JOURNAL_FILE_BYTES, BadInput)
    except FileNotFoundError:
        raise BadInput(f"{path}: no such journal") from None
    except OSError as exc:
        raise BadInput(f"{path}: cannot read journal: {exc}") from None
    lines = raw.split(b"\n")
    torn = bool(lines and lines[-1])
    if torn:
        lines = lines[:-1]
    records = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            records.append(json.loads(line))
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise BadInput(f"{path}: line {i + 1} is not a journal record") from None
    if not records or records[0].get("type") != "job":
        raise BadInput(f"{path}: not a voxfab job journal")
    head = {k: v for k, v in records[0].items() if k not in ("type", "version", "t")}
    try:
        job = JobInfo(**head)
    except TypeError:
        raise BadInput(f"{path}: journal header is not a voxfab job") from None
    state = JournalState(job=job, torn_tail=torn)
    for rec in records[1:]:
        kind = rec.get("type")
        if kind == "ok":
            state.last_confirmed = max(state.last_confirmed, int(rec["line"]))
        elif kind == "queued":
            state.last_queued = max(state.last_queued, int(rec["line"]))
        else:
            state.events.append(rec)
            if kind == "done":
                state.done = True
            elif kind == "abort":
                state.aborted = True
            elif kind == "resume":
                state.aborted = False
    return state


def beams_to_json(beams: Sequence[BeamPlacement]) -> list[dict]:
    """The job record's beams (for decoding the deposits after the print)."""
    from design.validate import to_dict

    return [to_dict(b) for b in beams]


def beams_from_json(data: Sequence[dict]) -> tuple[BeamPlacement, ...]:
    """The beams of a job record, as the compiler placed them."""
    out = []
    for b in data:
        b = dict(b)
        b["origin_mm"] = tuple(b["origin_mm"])
        b["levels"] = tuple(b["levels"])
        out.append(BeamPlacement(**b))
    return tuple(out)


