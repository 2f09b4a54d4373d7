"""`voxfab print` and `voxfab run`: the operator's print workflow at the printer."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from fab.errors import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_INTERRUPTED, BadInput, VoxfabError
from fab.journal import JobInfo, Journal, read_journal
from fab.printers.safety import ctrl_c_deferred
from fab.profiles import Profile, load_profile, profile_sha256

err = Console(stderr=True)


def _out_paths(job_program: Path | None, first_input: Path, profile: Profile, program: Path | None):
    ext = ".pgm" if profile.dialect.name == "aerobasic" else ".gcode"
    prog = program or job_program or first_input.with_suffix(ext)
    return prog, prog.with_suffix(prog.suffix + ".journal.jsonl"), prog.with_suffix(prog.suffix + ".log")


def _check_writable(path: Path, opt: str) -> None:
    """BadInput naming the option unless ``path`` can be created or appended to."""
    from design.fileio import check_writable
    from design.validate import SchemaError

    try:
        check_writable(path, opt)
    except SchemaError as exc:
        raise BadInput(str(exc)) from None


def _file_error(path: Path, what: str, exc: OSError, journal: Path) -> VoxfabError:
    """A job file that cannot be written mid-print: the print stops (exit 2), naming the file."""
    return VoxfabError(
        f"{path}: cannot write {what} ({exc.strerror or exc}); the print was stopped safely (valves "
        f"closed, nozzle lifted); free the disk, then: voxfab print --resume {journal}",
        exit_code=EXIT_BAD_INPUT,
    )


class _Log:
    """print.log: every line sent and received, with a timestamp; flushed as it goes.

    A write that fails (full disk) raises once, naming the log, and the log goes quiet after it,
    so the safe stop that follows is not cut short by its own notes."""

    def __init__(self, path: Path, journal: Path):
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path, self.journal = path, journal
        self._fh = open(path, "a", encoding="utf-8")  # noqa: SIM115 - open for the job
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
            raise _file_error(self.path, "the print log", exc, self.journal) from None

    def note(self, text: str) -> None:
        """A note that never raises (used on the way to and during a safe stop)."""
        with contextlib.suppress(VoxfabError):
            self("#", text)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._fh.close()


def _parse_at(comment: str | None) -> tuple[str, str]:
    """(layer, voxels) from a '; @ beam=0 layer=1 voxels=2-4 filament=0' provenance comment."""
    if not comment:
        return "-", "-"
    parts = dict(p.split("=", 1) for p in comment.split() if "=" in p)
    return parts.get("layer", "-"), parts.get("voxels", "-")


def _operator(yes: bool, log: _Log, progress: Progress | None):
    def ask(message: str) -> bool:
        log.note(f"operator pause: {message}")
        if yes or not sys.stdin.isatty():
            log.note("operator pause confirmed (--yes or no terminal)")
            return True
        if progress is not None:
            progress.stop()
        try:
            ok = typer.confirm(f"\nOperator: {message}\nDone? continue printing", default=True)
        except (KeyboardInterrupt, EOFError, typer.Abort):  # Ctrl-C at the prompt: stop, safely
            ok = False  # click turns Ctrl-C into Abort, which no driver or safe-stop path expects
        finally:
            if progress is not None:
                progress.start()
        log.note(f"operator answered {'continue' if ok else 'abort'}")
        return ok

    return ask


def _offer_acknowledge(printer, exc: Exception, yes: bool, log: _Log, journal: Journal, progress) -> None:
    """After a controller fault: the operator may clear it (ACKNOWLEDGEALL) once the machine is checked."""
    from fab.errors import MachineFault

    if not isinstance(exc, MachineFault) or not hasattr(printer, "acknowledge_faults"):
        return
    if yes or not sys.stdin.isatty():
        log.note("controller fault left latched (no operator at a terminal)")
        return
    if progress is not None:
        progress.stop()
    err.print(
        f"\n[bold red]Controller fault[/]: {exc}\nThe job stopped safely: valves closed, nozzle lifted."
    )
    try:
        ok = typer.confirm(
            "Have you checked the machine? Acknowledge the fault on the controller", default=False
        )
    except (KeyboardInterrupt, EOFError, typer.Abort):
        ok = False
    if ok:
        printer.acknowledge_faults()
        journal.event("acknowledged")
        log.note("operator acknowledged the controller fault (ACKNOWLEDGEALL)")


def _maybe_note(maybe: list[dict]) -> str:
    """One line naming the print moves that may be partly deposited (Marlin's planner)."""
    what = "; ".join(f"program line {m['line'] + 1} ({m['at'] or 'no provenance'})" for m in maybe[:4])
    more = f" and {len(maybe) - 4} more" if len(maybe) > 4 else ""
    return (
        f"{len(maybe)} print move(s) were queued on the printer but not known to have run: {what}{more}; "
        "they may be partly deposited, and a resume prints them again"
    )


def _stop_and_record(
    printer,
    journal: Journal,
    log: _Log,
    last: int,
    exc: BaseException,
    interrupted: bool,
    maybe: list[dict] | None = None,
):
    """The workflow's safe stop after anything went wrong: abort, then the journal's record.

    Best effort at each step: a driver raising inside abort or a journal disk that is full must not
    stop the rest (the drivers have already stopped safely inside run(); this is the second line).
    ``maybe``: print moves queued but not known executed (fab.workflow.maybe_deposited), recorded
    with the stop so the operator (and a later resume) can check those filaments.
    """
    try:
        printer.abort()
    except Exception as e:  # noqa: BLE001 - a driver bug must not skip the record
        log.note(f"abort raised {type(e).__name__}: {e}")
    try:
        st = printer.status()
        position, valves = (list(st.position_mm) if st.position_mm else None), list(st.valves_open)
    except Exception as e:  # noqa: BLE001
        log.note(f"status raised {type(e).__name__}: {e}")
        position, valves = None, None
    extra = {"maybe_deposited": maybe} if maybe else {}
    try:
        journal.event(
            "safe_stop" if interrupted else "fault",
            line=last,
            error=None if interrupted else str(exc),
            position_mm=position,
            valves_open=valves,
            **extra,
        )
    except OSError as e:
        log.note(f"journal: cannot record the stop: {e}")
    if maybe:
        log.note(_maybe_note(maybe))
        err.print(f"[yellow]{_maybe_note(maybe)}[/]")
    log.note(f"safe stop after line {last + 1}: {exc or 'Ctrl-C'}")


def _reprints(journal_path: Path, at: int, lines, profile: Profile) -> list[dict]:
    """The print moves that may already be (partly) deposited and that this resume prints again.

    From the last stop's record (``maybe_deposited``: the driver knew what was queued); after a
    host that died without a stop record, from the journal's ``queued`` records plus what may have
    been on the wire (``connection.rx_buffer_bytes``)."""
    from fab import workflow

    try:
        st = read_journal(journal_path)
    except BadInput:
        return []
    marks = [e for e in st.events if e.get("type") in ("start", "resume", "fault", "safe_stop")]
    if marks and marks[-1]["type"] in ("fault", "safe_stop"):
        return [m for m in marks[-1].get("maybe_deposited") or [] if m.get("line", -1) >= at]
    if profile.connection.kind != "gcode-serial":
        return []
    window = profile.connection.rx_buffer_bytes
    return workflow.maybe_deposited(lines, at - 1, st.last_queued, profile, window_bytes=window)


def _reconcile(printer, lines, profile, at, journal: Journal, log: _Log, result: dict):
    """Ask the machine where it is and move the resume line past what it evidently ran."""
    from fab import workflow

    ask = getattr(printer, "machine_position", None)
    position = ask() if ask is not None else None
    valves = printer.machine_valves_open() if hasattr(printer, "machine_valves_open") else None
    rec = workflow.reconcile_resume(lines, profile, at, position)
    journal.event(
        "reconcile",
        journal_at=at,
        at=rec.at,
        machine_position_mm=list(position) if position is not None else None,
        machine_valves_open=list(valves) if valves is not None else None,
        from_mm=list(rec.position_mm) if rec.position_mm is not None else None,
        reason=rec.reason,
    )
    log.note(f"reconcile: {rec.reason}")
    if not rec.recognised:
        err.print(f"[yellow]resume: {rec.reason}[/]")
    result["reconcile"] = rec.reason
    return rec.at, rec.position_mm


def print_job(
    inputs: list[Path],
    profile_name: str | None,
    *,
    port: str | None = None,
    dispenser_port: str | None = None,
    yes: bool = False,
    resume: Path | None = None,
    program: Path | None = None,
    journal_path: Path | None = None,
    log_path: Path | None = None,
    policy: str = "auto",
    force: bool = False,
    realtime: float = 0.0,
    faults: str | None = None,
    quiet: bool = False,
    prepared=None,
) -> dict:
    """Preflight, print with a journal and progress, resume after a stop; returns a summary dict.

    ``prepared``: a ``workflow.PreparedJob`` already compiled from ``inputs`` (``voxfab run`` has
    one), so the job is not compiled, checked and timed a second time.
    """
    from fab import workflow
    from fab.checks import has_errors
    from fab.emit.header import verify_program
    from fab.printers.factory import open_printer
    from fab.printers.faults import FaultPlan
    from fab.printers.simulated import SimulatedPrinter

    if profile_name is not None and not profile_name.strip():
        raise BadInput("--profile: empty name (shipped: voxfab profiles list)")
    if not (isinstance(realtime, (int, float)) and math.isfinite(realtime) and realtime >= 0):
        raise BadInput(
            f"--realtime: must be a finite number >= 0 (1 = real time, 0 = fast), got {realtime!r}"
        )
    plan = FaultPlan.parse(faults) if faults else None
    if dispenser_port is not None and port is None and resume is None:
        raise BadInput("--dispenser-port: needs --port (the simulated printer has no dispensers)")
    for path, opt in ((journal_path, "--journal"), (log_path, "--log"), (program, "--program")):
        if path is not None:
            _check_writable(path, opt)
    at = 0
    st = read_journal(resume) if resume is not None else None
    profile = load_profile(profile_name or (st.job.profile if st is not None else "simulated"))
    if st is not None:
        prog_path = Path(st.job.program)
        if inputs:  # the program was moved: the operator names it; its hash must be the journal's
            if len(inputs) != 1 or not workflow.is_program_file(Path(inputs[0])):
                raise BadInput(
                    f"--resume {resume}: give no input, or the job's program (a .gcode/.pgm), "
                    "not design files"
                )
            prog_path = Path(inputs[0])
        elif not prog_path.is_absolute():
            prog_path = (resume.parent / prog_path).resolve() if not prog_path.exists() else prog_path
        if not prog_path.exists():
            raise BadInput(
                f"--resume {resume}: the job's program {st.job.program} is not there (moved?); "
                f"give it: voxfab print PROGRAM --resume {resume}"
            )
        lines = workflow.read_program_lines(prog_path)
        workflow.check_job_matches(st.job, lines, profile, str(resume))
        header = verify_program(lines, profile, source=str(prog_path))
        if st.done:
            return {
                "status": "done",
                "message": "the journal says this job is complete",
                "program": str(prog_path),
            }
        port = port if port is not None else st.job.port
        dispenser_port = dispenser_port if dispenser_port is not None else st.job.dispenser_port
        beams = workflow.beams_from_json(st.job.beams)
        at = st.resume_at
        journal_path, prog = resume, prog_path
        log_path = log_path or prog.with_suffix(prog.suffix + ".log")
        findings = []
    else:
        if not inputs:
            raise BadInput("give a design file or a program (or --resume JOURNAL)")
        first = Path(inputs[0])
        prog0, j0, l0 = _out_paths(None, first, profile, program)
        is_prog = workflow.is_program_file(first)
        if is_prog:
            prog0, j0, l0 = _out_paths(first, first, profile, None)
        journal_path = journal_path or j0
        if journal_path.exists() and journal_path.stat().st_size > 0:  # before anything is written
            raise BadInput(
                f"{journal_path}: a journal for an earlier job is there: resume it with "
                f"--resume {journal_path}, or give --journal NEW"
            )
        job = prepared or workflow.prepare(inputs, profile, policy=policy, program_out=None)
        prog = job.program_path or prog0
        lines, header, beams = job.lines, job.header, job.beams
        findings = job.findings
        log_path = log_path or l0
        errors = [f for f in findings if f.severity == "error"]
        if has_errors(findings):
            if not force:
                first_err = errors[0]
                raise VoxfabError(
                    f"checks found {len(errors)} error(s), first: {first_err.kind}: {first_err.message} "
                    "(voxfab check shows all; --force prints anyway)",
                    exit_code=EXIT_FAILED,
                )
            err.print(f"[yellow]--force: printing despite {len(errors)} check error(s)[/]")
        if not is_prog:
            from fab.emit import write_program

            write_program(prog, lines)  # only once the checks have passed (or --force)
    simulated = port is None or profile.connection.kind == "simulated"
    plate_path = Path(str(journal_path) + ".plate") if simulated else None
    if simulated and resume is not None:
        plate_last, _ = workflow.read_plate(plate_path)
        at = max(at, plate_last + 1)  # the machine's own record may be one line ahead of the journal
    printer = open_printer(profile, port, dispenser_port=dispenser_port, faults=plan)
    if isinstance(printer, SimulatedPrinter) and realtime:
        printer.realtime = realtime
    log = _Log(log_path, journal_path)
    journal: Journal | None = None  # locked before connecting; a failed connect leaves none
    plate = workflow.PlateLog(plate_path) if simulated else None
    clock = workflow.line_clock(lines, profile)
    total_est = clock[-1] if clock else 0.0
    progress = None
    if not quiet:
        progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            TextColumn("{task.completed}/{task.total} lines"),
            TextColumn("layer {task.fields[layer]} voxel {task.fields[voxel]}"),
            TimeElapsedColumn(),
            TextColumn("ETA {task.fields[eta]}"),
            console=err,
            transient=False,
        )
    operator = _operator(yes, log, progress)
    workflow.attach_io(printer, log=log, operator=operator)
    result = {
        "program": str(prog),
        "journal": str(journal_path),
        "log": str(log_path),
        "profile": profile.name,
    }
    state = {"last": at - 1, "t0": time.monotonic(), "start": at, "queued": at - 1}

    def on_queued(i: int) -> None:  # gcode-serial: the printer took (queued) line i; not yet run
        state["queued"] = max(state["queued"], i)
        if workflow.is_print_move(lines[i], profile):  # a host killed now: resume names it
            try:
                journal.queued(i)
            except OSError as exc:
                raise _file_error(journal_path, "the journal", exc, journal_path) from None

    log_lines = isinstance(printer, SimulatedPrinter)  # real drivers log through their own hook

    def on_line(i: int, comment: str | None) -> None:
        try:
            journal.confirmed(i)
        except OSError as exc:  # a full or vanished journal disk: stop now, resume needs the record
            raise _file_error(journal_path, "the journal", exc, journal_path) from None
        if log_lines:
            log(">", lines[i])
            log("<", "ok")
        state["last"] = i
        if progress is not None:
            layer, vox = _parse_at(comment)
            if layer == "-":  # start, park and end lines belong to no layer: keep showing the last one
                layer, vox = state.get("layer", "-"), state.get("voxel", "-")
            state["layer"], state["voxel"] = layer, vox
            done_est = clock[i] - (clock[state["start"] - 1] if state["start"] > 0 else 0.0)
            wall = time.monotonic() - state["t0"]
            rate = wall / done_est if done_est > 0 else 0.0
            eta_s = (total_est - clock[i]) * rate if rate else total_est - clock[i]
            progress.update(task, completed=i + 1, layer=layer, voxel=vox, eta=f"{eta_s:,.0f} s")

    task = None
    try:
        # The journal is locked before the port is opened: a second print on it (a resume while the
        # job runs, or two fresh prints started at once) must not reset or talk to a machine another
        # one drives. A fresh job's record is written only once the printer answers.
        if resume is not None:
            journal = Journal(journal_path)
        else:
            journal = Journal(
                journal_path,
                JobInfo(
                    program=str(prog),
                    content_sha256=header.content_sha256,
                    profile=profile.name,
                    profile_sha256=profile_sha256(profile),
                    lines_total=len(lines),
                    port=port,
                    dispenser_port=dispenser_port,
                    design=",".join(str(p) for p in inputs) if inputs else None,
                    beams=workflow.beams_to_json(beams),
                ),
                defer_job=True,
            )
        with printer:
            log.note(f"connected: {type(printer).__name__} port={port or 'simulated'}")
            journal.begin()
            if progress is not None:
                progress.start()
                task = progress.add_task(
                    "printing" if resume is None else "resuming",
                    total=len(lines),
                    completed=at,
                    layer="-",
                    voxel="-",
                    eta="-",
                )
            check_machine = resume is not None
            while True:
                preamble: list[str] = []
                from_mm = None
                if check_machine:  # the machine may be one line past the journal: ask it
                    at, from_mm = _reconcile(printer, lines, profile, at, journal, log, result)
                    state["last"] = max(state["last"], at - 1)
                    check_machine = False
                if at > 0:
                    mstate, _ = workflow.replay(lines, profile, at)
                    if from_mm is not None:  # stopped mid-move: print only the rest of line `at`
                        mstate = dataclasses.replace(mstate, position_mm=from_mm)
                    preamble = workflow.resume_preamble(profile, mstate)
                    reprints = _reprints(journal_path, at, lines, profile) if resume is not None else []
                    journal.event(
                        "resume",
                        at=at,
                        position_mm=list(mstate.position_mm),
                        tool=mstate.tool,
                        valves=list(mstate.open_valves),
                        **({"reprints": reprints} if reprints else {}),
                    )
                    if reprints:
                        log.note(f"resume prints again: {_maybe_note(reprints)}")
                        result["reprints"] = reprints
                    log.note(f"resume at line {at + 1}: {len(preamble)} preamble lines")
                else:
                    journal.event("start")
                try:
                    state["queued"] = at - 1
                    workflow.run_lines(
                        printer,
                        lines,
                        at=at,
                        preamble=preamble,
                        on_line=on_line,
                        plate=plate,
                        on_queued=on_queued,
                    )
                    break
                except BaseException as exc:  # whatever it is, the machine is stopped safely first
                    interrupted = isinstance(exc, (KeyboardInterrupt, typer.Abort)) or (
                        isinstance(exc, VoxfabError) and exc.exit_code == EXIT_INTERRUPTED
                    )
                    with ctrl_c_deferred(log.note):
                        maybe = workflow.maybe_deposited(lines, state["last"], state["queued"], profile)
                        _stop_and_record(printer, journal, log, state["last"], exc, interrupted, maybe)
                    if not interrupted:
                        _offer_acknowledge(printer, exc, yes, log, journal, progress)
                        if isinstance(exc, OSError):  # a job file the workflow did not name
                            raise VoxfabError(
                                f"cannot write a job file ({exc}); the print was stopped safely; "
                                f"resume with: voxfab print --resume {journal_path}",
                                exit_code=EXIT_BAD_INPUT,
                            ) from None
                        raise
                    if progress is not None:
                        progress.stop()
                    choice = "a"
                    if not yes and sys.stdin.isatty():
                        err.print(
                            f"\n[bold yellow]Stopped safely[/] after line {state['last'] + 1} of {len(lines)}: "
                            "valves closed, nozzle lifted."
                        )
                        try:
                            choice = typer.prompt("Resume or abort? [r/a]", default="a").strip().lower()[:1]
                        except (KeyboardInterrupt, EOFError, typer.Abort):
                            choice = "a"
                    if choice != "r":
                        journal.event("abort", line=state["last"])
                        raise VoxfabError(
                            f"print stopped by the operator after line {state['last'] + 1}; valves closed, "
                            f"nozzle lifted; resume with: voxfab print --resume {journal_path} "
                            f"--profile {profile.name}",
                            exit_code=EXIT_INTERRUPTED,
                        ) from None
                    at = state["last"] + 1
                    if plate is not None:
                        at = max(at, workflow.read_plate(plate_path)[0] + 1)
                    check_machine = True
                    if progress is not None:
                        progress.start()
            journal.event("done", line=state["last"])
            st = printer.status()
            result.update(status="done", lines=len(lines), estimated_time_s=round(header.estimated_time_s, 3))
            if "clock_s" in st.extra:
                result["machine_time_s"] = round(st.extra["clock_s"], 3)
    finally:
        if progress is not None and progress.live.is_started:
            progress.stop()
        if journal is not None:
            with contextlib.suppress(OSError):  # a full disk must not hide the error that stopped us
                if journal.begun:
                    journal.close()
                else:  # the printer never answered: no job began, leave no journal behind
                    journal.discard()
        log.close()
        if plate is not None:
            with contextlib.suppress(OSError):
                plate.close()
    if plate is not None and beams:
        from fab.decode import DecodeError, decode_filaments

        _, deps = workflow.read_plate(plate_path)
        try:
            levels = decode_filaments(deps, beams, profile)
        except DecodeError as exc:
            result.update(decoded=None, decode_error=str(exc), matches_design=False)
        else:
            want = [list(b.levels) for b in beams]
            result.update(decoded=[list(v) for v in levels], matches_design=[list(v) for v in levels] == want)
        result["deposits"] = len(deps)
    return result


def register(app: typer.Typer) -> None:
    """Add `print` (and `run`) to the voxfab app."""

    @app.command("print")
    def print_cmd(
        inputs: list[Path] = typer.Argument(
            None, help="Design file(s) (.yaml) or one program (.gcode/.pgm)."
        ),
        profile: str = typer.Option(
            None,
            "--profile",
            "-p",
            help="Printer profile name or YAML path (default: simulated; on --resume the journal's).",
        ),
        port: str = typer.Option(
            None, "--port", help="Serial device or URL (socket://host:8000). None: simulated."
        ),
        dispenser_port: str = typer.Option(None, "--dispenser-port", help="Ultimus dispenser serial port."),
        yes: bool = typer.Option(
            False, "--yes", "-y", help="Do not ask: confirm operator pauses, abort on Ctrl-C."
        ),
        resume: Path = typer.Option(None, "--resume", help="Continue the job of this journal."),
        program: Path = typer.Option(None, "--program", help="Where to write the compiled program."),
        journal: Path = typer.Option(
            None, "--journal", help="Journal path (default: PROGRAM.journal.jsonl)."
        ),
        log: Path = typer.Option(
            None, "--log", help="Log of every line sent and received (default: PROGRAM.log)."
        ),
        policy: str = typer.Option("auto", "--policy", help="Layer-stack policy: inactive, cancel or auto."),
        force: bool = typer.Option(False, "--force", help="Print even if the checks find errors."),
        realtime: float = typer.Option(
            0.0, "--realtime", help="Simulated printer pace (1 = real time; 0 = fast)."
        ),
        faults: str = typer.Option(None, "--faults", help="Simulated faults, e.g. 'seed=1,drop_reply=0.05'."),
        as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
    ) -> None:
        """Print a design or program: preflight checks, live progress, journal, safe stop on Ctrl-C.

        Example: voxfab print design.yaml --profile simulated --yes
        Resume:  voxfab print --resume design.gcode.journal.jsonl   (profile and ports from the journal)
        Moved:   voxfab print moved/design.gcode --resume design.gcode.journal.jsonl
        """
        result = print_job(
            list(inputs or []),
            profile,
            port=port,
            dispenser_port=dispenser_port,
            yes=yes,
            resume=resume,
            program=program,
            journal_path=journal,
            log_path=log,
            policy=policy,
            force=force,
            realtime=realtime,
            faults=faults,
            quiet=as_json,
        )
        _show_print_result(result, as_json, "print")

    @app.command("resume")
    def resume_cmd(
        journal: Path = typer.Argument(..., help="The journal of the stopped job (PROGRAM.journal.jsonl)."),
        program: Path = typer.Argument(
            None, help="The program, if it moved since the job started (default: the journal's path)."
        ),
        profile: str = typer.Option(
            None, "--profile", "-p", help="Printer profile name or YAML path (default: the journal's)."
        ),
        port: str = typer.Option(None, "--port", help="Serial device or URL (default: the journal's)."),
        dispenser_port: str = typer.Option(None, "--dispenser-port", help="Ultimus dispenser serial port."),
        yes: bool = typer.Option(
            False, "--yes", "-y", help="Do not ask: confirm operator pauses, abort on Ctrl-C."
        ),
        log: Path = typer.Option(None, "--log", help="Log of every line sent and received."),
        realtime: float = typer.Option(
            0.0, "--realtime", help="Simulated printer pace (1 = real time; 0 = fast)."
        ),
        as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
    ) -> None:
        """Continue a stopped print from the last line the machine confirmed (same as print --resume).

        First re-establishes position, tool and valve state (lift, move over, lower, open), then goes on.

        Example: voxfab resume run/print.journal.jsonl
        Moved:   voxfab resume old/beam.gcode.journal.jsonl new/beam.gcode --port /dev/ttyUSB0
        """
        result = print_job(
            [program] if program is not None else [],
            profile,
            port=port,
            dispenser_port=dispenser_port,
            yes=yes,
            resume=journal,
            log_path=log,
            realtime=realtime,
            quiet=as_json,
        )
        _show_print_result(result, as_json, "resume")

    @app.command("run")
    def run_cmd(
        target: str = typer.Argument(
            ..., help="Paper target (quarter_circle, parabola, ...) or a curve file."
        ),
        out: Path = typer.Option(
            Path("voxfab-run"), "--out", "-o", help="Folder for everything the job makes."
        ),
        profile: str = typer.Option(
            "simulated", "--profile", "-p", help="Printer profile name or YAML path."
        ),
        port: str = typer.Option(None, "--port", help="Printer port or URL; none: the simulated printer."),
        dispenser_port: str = typer.Option(None, "--dispenser-port", help="Ultimus dispenser port(s)."),
        voxels: str = typer.Option(
            None, "--voxels", "-m", help="Number of voxels (default: the paper case)."
        ),
        voxel_length_mm: str = typer.Option(None, "--voxel-length-mm", help="Voxel length (mm)."),
        layers: str = typer.Option(None, "--layers", "-n", help="Layers per voxel."),
        field_mT: str = typer.Option(None, "--field-mT", help="Field magnitude (mT)."),
        field_angle_deg: str = typer.Option(None, "--field-angle-deg", help="Field angle from +X (deg)."),
        method: str = typer.Option("auto", "--method", help="auto | ea | exhaustive."),
        seed: str = typer.Option("0", "--seed", help="Random seed."),
        generations: str = typer.Option(None, "--generations", help="EA generations."),
        population: str = typer.Option(None, "--population", help="EA population."),
        policy: str = typer.Option("auto", "--policy", help="Layer-stack policy: inactive, cancel or auto."),
        ask: bool = typer.Option(
            False, "--ask", help="Ask at operator pauses and on Ctrl-C (default: --yes)."
        ),
        force: bool = typer.Option(False, "--force", help="Print even if the checks find errors."),
        as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
    ) -> None:
        """The main job in one command: design, compile, check, estimate and print.

        Leaves in OUT: design.yaml, shape.png, fitness.png, beam.gcode (or .pgm), toolpath.png,
        report.html, print.log and the print journal.

        Example: voxfab run quarter_circle --out run/
        Example: voxfab run dog_front --profile aerotech-a3200-dual --out legs/ --json
        """
        result = run_job(
            target, out, profile_name=profile, port=port, dispenser_port=dispenser_port,
            design_options={
                "voxels": voxels, "voxel_length_mm": voxel_length_mm, "layers": layers, "field_mT": field_mT,
                "field_angle_deg": field_angle_deg, "method": method, "seed": seed,
                "generations": generations, "population": population,
            },
            policy=policy, yes=not ask, force=force, quiet=as_json,
        )  # fmt: skip
        if as_json:
            typer.echo(json.dumps(result, indent=2))
            return
        t = Table(title=f"voxfab run {target}", show_header=False)
        for k in ("out", "design", "program", "report", "log", "levels"):
            t.add_row(k, str(result[k]))
        t.add_row("fitness (RMS / L)", f"{result['fitness']:.5f}")
        t.add_row("estimated print time", f"{result['estimated_time_s']:.1f} s")
        c, n = result["compiled"], result["naive"]
        t.add_row("filaments / lifts / ink switches", f"{c['filaments']} / {c['lifts']} / {c['ink_switches']}"
                  f"   (naive {n['filaments']} / {n['lifts']} / {n['ink_switches']})")  # fmt: skip
        p = result["print"]
        t.add_row("printed", f"{p.get('status')}: decoded {p.get('decoded')} "
                  f"{'matches the design' if p.get('matches_design') else 'DOES NOT MATCH'}")  # fmt: skip
        Console().print(t)
        if p.get("matches_design") is False:
            raise typer.Exit(EXIT_FAILED)


def _show_print_result(result: dict, as_json: bool, title: str) -> None:
    """The result of a print as JSON or a table; exit 1 when the deposits do not decode to the design."""
    if as_json:
        typer.echo(json.dumps(result, indent=2))
    else:
        t = Table(title=title, show_header=False)
        for k, v in result.items():
            t.add_row(k, str(v))
        Console().print(t)
    if result.get("matches_design") is False:
        raise typer.Exit(EXIT_FAILED)


def run_job(
    target: str,
    out: Path,
    *,
    profile_name: str = "simulated",
    port: str | None = None,
    dispenser_port: str | None = None,
    design_options: dict | None = None,
    policy: str = "auto",
    yes: bool = True,
    force: bool = False,
    quiet: bool = False,
) -> dict:
    """The main job: design -> compile -> check -> estimate -> print, everything left in ``out``."""
    from fab import workflow
    from fab.cli.check import Job as CheckJob
    from fab.cli.check import build_report
    from fab.cli.design import design_cmd
    from fab.compiler import compile_job, summary
    from fab.plot_toolpath import render_png
    from fab.report import Chart, Table, Text, write_report
    from fab.voxel import POLICIES

    if policy not in POLICIES:  # before the design step, so a typo costs nothing and writes nothing
        raise BadInput(f"--policy: must be one of {', '.join(POLICIES)}, got {policy!r}")
    if out.exists() and not out.is_dir():
        raise BadInput(f"--out {out}: exists and is not a directory")
    try:
        _check_writable(out / "design.yaml", "--out")
    except BadInput:
        raise BadInput(f"--out {out}: cannot write there") from None
    if out.exists() and any(out.glob("*.journal.jsonl")):
        raise BadInput(
            f"--out {out}: holds an earlier job's journal; resume it with voxfab print --resume, or pick a new --out"
        )
    profile = load_profile(profile_name)  # files are written atomically, folders made as needed
    opts = {
        "voxels": None, "voxel_length_mm": None, "layers": None, "field_mT": None, "field_angle_deg": None,
        "length_mm": None, "boundary": None, "method": "auto", "seed": "0", "generations": None,
        "population": None, "co_design_field": False, "field_min_mT": None, "field_max_mT": None,
        "nodes": "101",
    }  # fmt: skip
    opts.update({k: v for k, v in (design_options or {}).items() if v is not None})
    design_path, shape_png, history_png = out / "design.yaml", out / "shape.png", out / "fitness.png"
    err.print(f"[bold]1/5 design[/] {target}")
    with contextlib.redirect_stdout(sys.stderr):  # stdout stays for run's own result (--json)
        design_cmd(
            target=target,
            output=design_path,
            plot=shape_png,
            history_plot=history_png,
            json_out=False,
            **opts,
        )
    designs = workflow.load_designs([design_path])
    err.print("[bold]2/5 compile[/]")
    ext = ".pgm" if profile.dialect.name == "aerobasic" else ".gcode"
    program = out / f"beam{ext}"
    job = workflow.prepare([design_path], profile, policy=policy, program_out=None)
    naive = compile_job(designs, profile, policy=policy, naive=True)
    comp, comp_naive = summary(job.toolpath, profile), summary(naive, profile)
    toolpath_png = render_png(job.toolpath, profile, title=f"{designs[0].name} on {profile.name}")
    err.print("[bold]3/5 check[/]")
    errors = [f for f in job.findings if f.severity == "error"]
    if errors and not force:
        raise VoxfabError(
            f"checks found {len(errors)} error(s), first: {errors[0].kind}: {errors[0].message}; "
            f"see voxfab check {design_path} --profile {profile.name}",
            exit_code=EXIT_FAILED,
        )
    from design.fileio import write_atomic

    write_atomic(out / "toolpath.png", toolpath_png)
    err.print("[bold]4/5 estimate[/]")
    est = job.estimate
    rep = build_report(CheckJob(job.toolpath, designs, "design", str(design_path)), profile, est, None)
    d = designs[0]
    rep.title = f"voxfab run: {target} on {profile.name}"
    intro = [
        Text(
            f"Design {d.name}: {d.beam.voxels} voxels of {d.beam.voxel_length_mm:g} mm x {d.beam.layers} layers, "
            f"{d.beam.length_mm:g} x {d.beam.width_mm:g} mm, field {d.field.magnitude_mT:g} mT at "
            f"{d.field.angle_deg:g} deg. Levels (root first): {list(d.levels)}. Fitness (RMS distance / L): "
            f"{d.fitness:.5f}; method {d.method}, seed {d.seed}."
        ),
        Chart("Predicted shape against the target", shape_png.read_bytes(), "shape"),
        Chart("Search history", history_png.read_bytes(), "fitness"),
        Chart("Toolpath: filaments per layer", toolpath_png, "toolpath"),
        Table(
            "Compiled layout against the naive one-voxel-at-a-time layout",
            ["", "voxfab", "naive"],
            [[k, comp[k], comp_naive[k]] for k in ("filaments", "lifts", "tool_changes", "operator_pauses",
                                                    "print_length_mm", "travel_length_mm", "ops")],
        ),
        Table(
            "Checks",
            ["severity", "kind", "message"],
            [[f.severity, f.kind, f.message] for f in job.findings] or [["-", "-", "no findings"]],
        ),
    ]  # fmt: skip
    rep.sections[:0] = intro
    err.print(f"[bold]5/5 print[/] on {'the simulated printer' if port is None else port}")
    printed = print_job(
        [design_path], profile.name, port=port, dispenser_port=dispenser_port, yes=yes, force=force, program=program,
        journal_path=out / "print.journal.jsonl", log_path=out / "print.log", quiet=quiet, prepared=job,
    )  # fmt: skip
    rep.add(
        Table(
            "Print",
            ["", ""],
            [[k, v] for k, v in printed.items() if k not in ("program", "journal", "log")],
        )
    )
    report = out / "report.html"
    write_report(rep, report)
    return {
        "out": str(out),
        "design": str(design_path),
        "program": str(program),
        "report": str(report),
        "log": str(out / "print.log"),
        "levels": list(d.levels),
        "fitness": d.fitness,
        "estimated_time_s": round(est.total_s, 2),
        "compiled": comp,
        "naive": comp_naive,
        "check_errors": len(errors),
        "print": printed,
    }
