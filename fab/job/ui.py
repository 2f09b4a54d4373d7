"""What a print session needs from whoever watches it: progress, questions, choices, notes.

The session never prints or prompts itself; a terminal (fab/terminal.py), a test or another program
implements ``JobUI``. ``HeadlessUI`` is the one with no operator: it confirms operator pauses (as
``--yes`` does), answers every other question with its default, and writes notes to stderr.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Literal, Protocol

Level = Literal["info", "step", "warning", "error"]  # step: a stage of a job (design, compile, ...)


@dataclass(frozen=True)
class ProgressEvent:
    """One step of a job's progress: ``start`` (a bar appears), ``update``, ``end`` (it goes)."""

    phase: Literal["start", "update", "end"]
    completed: int = 0  # e.g. program lines the machine has run, generations searched
    total: int | None = None  # None: not known yet
    description: str = ""  # "printing" | "resuming" | "generations" ...
    unit: str = ""  # "lines"
    detail: str = ""  # e.g. "layer 2 voxel 0-9", "best 0.00472"
    eta_s: float | None = None


class JobUI(Protocol):
    """The operator's side of a print session."""

    @property
    def interactive(self) -> bool:
        """True when a person is there to answer: otherwise questions take their defaults."""
        ...

    def progress(self, event: ProgressEvent) -> None: ...

    def ask(self, question: str, default: bool) -> bool:
        """A yes/no question (an operator pause, the loaded syringe on a resume, acknowledging a
        fault). Ctrl-C at it raises KeyboardInterrupt: the session stops safely, asks nothing more."""
        ...

    def choose(self, question: str, choices: tuple[str, ...], default: str) -> str:
        """One of ``choices`` (e.g. resume or abort after a safe stop)."""
        ...

    def note(self, text: str, level: Level = "info") -> None:
        """Something the operator should read (a warning, where a stop left the machine)."""
        ...


class HeadlessUI:
    """No operator: operator pauses are confirmed, every other question takes its default."""

    interactive = False

    def __init__(self, stream=None):
        self._stream = stream

    def progress(self, event: ProgressEvent) -> None:
        pass

    def ask(self, question: str, default: bool) -> bool:
        return default

    def choose(self, question: str, choices: tuple[str, ...], default: str) -> str:
        return default

    def note(self, text: str, level: Level = "info") -> None:
        stream = self._stream or sys.stderr
        stream.write(text + "\n")
        stream.flush()
