"""print.log: every line sent and received, with a timestamp, flushed as it goes.

The file is created at the first line written, so a port that never opened (nothing was sent or
heard) leaves no log behind."""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

from design.fileio import open_append
from fab.errors import EXIT_BAD_INPUT, VoxfabError


def file_error(path: Path, what: str, exc: OSError, journal: Path) -> VoxfabError:
    """A job file that cannot be written mid-print: the print stops (exit 2), naming the file."""
    return VoxfabError(
        f"{path}: cannot write {what} ({exc.strerror or exc}); the print was stopped safely (valves "
        f"closed, nozzle lifted); free the disk, then: voxfab print --resume {journal}",
        exit_code=EXIT_BAD_INPUT,
    )


class PrintLog:
    """The job's wire log. A write that fails (full disk) raises once, naming the log, and the log
    goes quiet after it, so the safe stop that follows is not cut short by its own notes. Opened
    (appending: a resume continues the job's log) at the first line, not before."""

    def __init__(self, path: Path, journal: Path):
        self.path, self.journal = path, journal
        self._fh = _OpenedOnWrite(path)
        self.t0 = time.monotonic()
        self.failed: OSError | None = None

    def __call__(self, direction: str, text: str) -> None:
        if self.failed is not None:
            return
        try:
            self._fh.write(f"{time.monotonic() - self.t0:10.3f} {direction} {text}\n")
            self._fh.flush()
        except OSError as exc:
            self.failed = exc
            raise file_error(self.path, "the print log", exc, self.journal) from None

    def note(self, text: str) -> None:
        """A note that never raises (used on the way to and during a safe stop)."""
        with contextlib.suppress(VoxfabError):
            self("#", text)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._fh.close()


class _OpenedOnWrite:
    """A text file (appending: a resume continues the job's log) created at its first write."""

    def __init__(self, path: Path):
        self.path = path
        self._fh = None

    def write(self, text: str) -> int:
        if self._fh is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = open_append(self.path)  # a regular file only (design.fileio); open for the job
        return self._fh.write(text)

    def flush(self) -> None:
        if self._fh is not None:
            self._fh.flush()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
