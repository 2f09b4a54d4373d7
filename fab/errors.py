"""Error types with documented exit codes, so the CLI prints one line and exits cleanly."""

from __future__ import annotations

# Documented exit codes (README "Exit codes").
EXIT_OK = 0
EXIT_FAILED = 1  # the job ran and found problems (failed checks, design not converged)
EXIT_BAD_INPUT = 2  # bad input: file, field or value
EXIT_PRINTER = 3  # printer/dispenser I/O: wrong port, no answer, not a printer, protocol error
EXIT_FAULT = 4  # the machine reported a fault; the job was stopped safely
EXIT_INTERRUPTED = 130  # operator interrupt (Ctrl-C) after a safe stop


class VoxfabError(Exception):
    """An error the CLI reports as one line with an exit code."""

    exit_code = EXIT_FAILED

    def __init__(self, message: str, exit_code: int | None = None):
        super().__init__(message)
        if exit_code is not None:
            self.exit_code = exit_code


class BadInput(VoxfabError):
    """Bad input: names the file, field or value. Exit code 2."""

    exit_code = EXIT_BAD_INPUT


class PrinterIOError(VoxfabError):
    """Could not talk to a printer or dispenser. Exit code 3."""

    exit_code = EXIT_PRINTER


class MachineFault(VoxfabError):
    """The machine reported a fault and the job was stopped safely. Exit code 4."""

    exit_code = EXIT_FAULT
