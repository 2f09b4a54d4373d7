"""The operator's terminal as a ``JobUI``: a rich progress bar on stderr, prompts, coloured notes.

Questions are asked only with a person at a terminal (not ``--yes``, stdin a tty); Ctrl-C or EOF at
a prompt raises KeyboardInterrupt (click turns both into Abort, which no driver or safe-stop path
expects): the session stops safely and exits 130 without asking anything more.
"""

from __future__ import annotations

import sys

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from fab.job.ui import Level, ProgressEvent

_STYLE = {"info": None, "step": "bold", "warning": "yellow", "error": "bold red"}


class TerminalUI:
    """Progress bar, prompts and notes on the terminal. ``quiet``: no bar (``--json``)."""

    def __init__(self, *, yes: bool = False, quiet: bool = False, console: Console | None = None):
        self.yes, self.quiet = yes, quiet
        self.console = console or Console(stderr=True)
        self._bar: Progress | None = None
        self._task = None

    @property
    def interactive(self) -> bool:
        return not self.yes and sys.stdin.isatty()

    def progress(self, event: ProgressEvent) -> None:
        if self.quiet:
            return
        if event.phase == "start":
            self._bar = Progress(
                TextColumn("[bold]{task.description}"),
                BarColumn(),
                TextColumn("{task.completed}/{task.total} {task.fields[unit]}"),
                TextColumn("{task.fields[detail]}"),
                TimeElapsedColumn(),
                TextColumn("{task.fields[eta]}"),
                console=self.console,
                transient=False,
            )
            self._bar.start()
            self._task = self._bar.add_task(event.description, total=event.total, completed=event.completed,
                                            unit=event.unit, detail=event.detail or "-", eta="")  # fmt: skip
        elif event.phase == "update" and self._bar is not None:
            eta = f"ETA {event.eta_s:,.0f} s" if event.eta_s is not None else ""
            fields = {"description": event.description} if event.description else {}
            self._bar.update(self._task, completed=event.completed, total=event.total, unit=event.unit,
                             detail=event.detail, eta=eta, **fields)  # fmt: skip
        elif event.phase == "end" and self._bar is not None:
            if self._bar.live.is_started:
                self._bar.stop()
            self._bar = None

    def _paused(self, prompt):
        """Run a prompt with the bar stopped; Ctrl-C or EOF at it raises KeyboardInterrupt."""
        live = self._bar is not None and self._bar.live.is_started
        if live:
            self._bar.stop()
        try:
            return prompt()
        except (KeyboardInterrupt, EOFError, typer.Abort):
            self.console.print("")  # the prompt's line ends; the stop's messages follow
            raise KeyboardInterrupt from None
        finally:
            if live:
                self._bar.start()

    def ask(self, question: str, default: bool) -> bool:
        return bool(self._paused(lambda: typer.confirm(question, default=default)))

    def choose(self, question: str, choices: tuple[str, ...], default: str) -> str:
        answer = self._paused(lambda: typer.prompt(f"{question} [{'/'.join(choices)}]", default=default))
        return str(answer).strip().lower()[:1]

    def note(self, text: str, level: Level = "info") -> None:
        self.console.print(text, style=_STYLE[level], markup=False, highlight=False, soft_wrap=True)
