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
LogHook = Callable[[str, str], None]  # (direction: ">" sent | "<" received | "!" note, text)
OperatorHook = Callable[[str], bool]  # an operator pause's message -> True: go on, False: abort
NotifyHook = Callable[[str], None]  # a line the operator should see now (not a question)
ExecutedHook = Callable[[int, "str | None"], None]  # (program index, latest "@" comment)


class _OnlyWhere:
    """A member that exists only on back ends where the flag ``flag`` is True.

    Elsewhere reading it raises AttributeError (so ``hasattr`` says False) and setting it too: a
    caller asks the flag (``printer.reports_execution``), and a hook set where it would never be
    called is an error, not a silent no-op. ``method``: the member is a method the back end
    defines; the base has none to offer (``acknowledge_faults`` where no fault latches).
    """

    def __init__(self, flag: str, *, method: bool = False):
        self.flag, self.method = flag, method

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def _absent(self, obj: object) -> AttributeError:
        return AttributeError(f"{type(obj).__name__} has no {self.name} ({self.flag} is False)")

    def __get__(self, obj: object, objtype: type | None = None):
        if obj is None:
            return self
        if self.method or not getattr(obj, self.flag):
            raise self._absent(obj)
        return obj.__dict__.get(f"_{self.name}_hook")

    def __set__(self, obj: object, value: object) -> None:
        if self.method or not getattr(obj, self.flag):
            raise self._absent(obj)
        obj.__dict__[f"_{self.name}_hook"] = value


class Printer(abc.ABC):
    """Connect, run a program with progress callbacks, pause, resume, abort safely, report, close.

    ``run`` takes the program as lines (the emitter's output) and an optional start index (for
    resume). It returns when the program has finished or raises a VoxfabError subclass; in every
    case the valves are closed and the nozzle lifted before it returns or raises.

    What a caller needs to know about a back end is asked here, never by its class: the members
    below have defaults for a printer that answers each line once it has run it, logs nothing
    itself, checks no header and has no latched faults; each back end overrides what applies.
    """

    #: settable hooks: ``log(direction, text)`` sees the wire (when ``logs_lines``); ``operator``
    #: answers an operator pause (None: the pause is ended on the machine itself)
    log: LogHook | None = None
    operator: OperatorHook | None = None
    #: ``notify(text)``: something the operator should see while the job goes on (the driver
    #: changed how it streams); also logged. None: the log only
    notify: NotifyHook | None = None
    #: ``on_executed(index, comment)``: called per executed line; only where ``reports_execution``
    on_executed = _OnlyWhere("reports_execution")
    #: True: ``on_progress`` means acknowledged (queued), not executed; what has run comes through
    #: ``on_executed`` (Marlin: an ``ok`` means queued in the planner)
    reports_execution: bool = False
    #: True: the driver logs every line it sends and receives through ``log``; False: the caller
    #: logs the lines it is told were confirmed
    logs_lines: bool = False
    #: True: ``run`` checks the program header against the profile and refuses a program without
    #: one; a caller that verified the header itself (a resume's preamble + rest) sets it False
    verify_header: bool = False
    #: True: a controller fault stays latched until ``acknowledge_faults()`` is called
    acknowledges_faults: bool = False
    #: True: ``realtime`` (a speed-up factor, 0 = as fast as possible) paces ``run`` (rehearsals)
    supports_realtime: bool = False
    realtime: float = 0.0

    @property
    def kind(self) -> str:
        """What the log line ``connected: <kind> port=...`` calls this back end (its class name)."""
        return type(self).__name__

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
        (fab.job.resume.reconcile_resume). None (the default) = the back end cannot know: the
        journal alone decides. gcode-serial answers None on purpose: Marlin resets when the port
        opens (DTR), so after a reconnect M114 reports the power-on position, not the job's.
        """
        return None

    def machine_valves_open(self) -> tuple[int, ...] | None:
        """Tools whose valve output the machine reports open, or None when it cannot say."""
        return None

    #: ``acknowledge_faults()``: clear a latched controller fault once the operator has checked the
    #: machine; defined by the back ends with ``acknowledges_faults`` (elsewhere: AttributeError)
    acknowledge_faults = _OnlyWhere("acknowledges_faults", method=True)

    def __enter__(self) -> Printer:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
