"""The one Printer interface every back end (simulated, gcode-serial, aerotech) implements."""

from __future__ import annotations

import abc
from collections.abc import Callable
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Progress:
    """Reported after each program line the machine has acknowledged.

    Over G-code serial an acknowledgement (``ok``) means queued, not executed (Marlin's planner);
    what the journal records as executed comes from ``GcodeSerialPrinter.on_executed``.
    """

    line_index: int  # 0-based index into the program's lines
    lines_total: int
    confirmed: int  # lines the machine has acknowledged so far
    comment: str | None = None  # latest provenance comment seen (layer/voxel), if any


@dataclass
class Status:
    """What a printer says about itself."""

    connected: bool
    state: str  # idle | running | paused | aborted | fault | done
    position_mm: tuple[float, float, float] | None = None
    tool: int | None = None
    valves_open: tuple[int, ...] = ()
    last_error: str | None = None
    extra: dict = field(default_factory=dict)


ProgressCallback = Callable[[Progress], None]


class Printer(abc.ABC):
    """Connect, run a program with progress callbacks, pause, resume, abort safely, report, close.

    ``run`` takes the program as lines (the emitter's output) and an optional start index (for
    resume). It returns when the program has finished or raises a VoxfabError subclass; in every
    case the valves are closed and the nozzle lifted before it returns or raises.
    """

    @abc.abstractmethod
    def connect(self) -> None: ...

    @abc.abstractmethod
    def run(
        self, lines: list[str], on_progress: ProgressCallback | None = None, start_at: int = 0
    ) -> None: ...

    @abc.abstractmethod
    def pause(self) -> None: ...

    @abc.abstractmethod
    def resume(self) -> None: ...

    @abc.abstractmethod
    def abort(self) -> None:
        """Stop motion, close every valve, lift the nozzle. Safe to call at any time, twice."""

    @abc.abstractmethod
    def status(self) -> Status: ...

    @abc.abstractmethod
    def close(self) -> None: ...

    def machine_position(self) -> tuple[float, float, float] | None:
        """Where the machine itself says it is (machine coordinates, mm), asked after (re)connecting.

        Resume uses it to tell whether the line in flight when the host died was executed
        (fab.workflow.reconcile_resume). None (the default) = the back end cannot know: the
        journal alone decides. gcode-serial answers None on purpose: Marlin resets when the port
        opens (DTR), so after a reconnect M114 reports the power-on position, not the job's.
        """
        return None

    def machine_valves_open(self) -> tuple[int, ...] | None:
        """Tools whose valve output the machine reports open, or None when it cannot say."""
        return None

    def __enter__(self) -> Printer:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
