"""A print session: preflight, print with a journal and progress, safe stop, resume; one job, end to end.

``PrintSession(ui, options).run(inputs, profile)`` prints design files or a program;
``.resume(journal)`` continues a stopped job. Everything the operator sees or answers goes through
the ``JobUI`` (fab/job/ui.py); the journal (fab/journal.py), the wire log (fab/job/printlog.py), the
simulated machine's plate log (fab/job/platelog.py) and the safe stop are kept here; rebuilding the
machine state for a resume is fab/job/resume.py. Returns a summary dict (what ``--json`` prints).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from fab.emit.dialect import dialect_of
from fab.emit.header import ProgramHeader
from fab.errors import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_INTERRUPTED, BadInput, MachineFault, VoxfabError
from fab.job import resume as rs
from fab.job.platelog import PlateLog, read_plate
from fab.job.printlog import PrintLog, file_error
from fab.job.ui import HeadlessUI, JobUI, ProgressEvent
from fab.journal import JobInfo, Journal, beams_from_json, beams_to_json, read_journal
from fab.printers.safety import ctrl_c_deferred
from fab.profiles import Profile, load_profile, profile_sha256


@dataclass(frozen=True)
class PrintOptions:
    """How to print: where, which files, how strict. Every field has the CLI's default."""

    port: str | None = None  # serial device or URL; None: the simulated printer
    dispenser_port: str | None = None
    program: Path | None = None  # where to write the compiled program
    journal_path: Path | None = None
    log_path: Path | None = None
    policy: str = "auto"
    force: bool = False  # print despite check errors
    realtime: float = 0.0  # simulated printer pace (1 = real time, 0 = fast)
    faults: str | None = None  # simulated faults, e.g. "seed=1,drop_reply=0.05"


@dataclass
class PrintJob:
    """A print resolved from its inputs or its journal: what to send, where its files go."""

    profile: Profile
    lines: list[str]
    header: ProgramHeader
    beams: tuple
    program: Path
    journal_path: Path
    log_path: Path
    port: str | None
    dispenser_port: str | None
    at: int = 0  # the first line to send
    resuming: bool = False
    design: str | None = None  # the design files it was compiled from (for the journal)


@dataclass
class _Run:
    """What the session knows while the program runs."""

    last: int  # the last line the machine confirmed (executed)
    queued: int  # gcode-serial: the last line the printer took (ok), maybe not yet run
    start: int
    t0: float
    layer: str = "-"
    voxel: str = "-"


def _out_paths(program: Path) -> tuple[Path, Path, Path]:
    """(program, journal, log) next to the program."""
    return program, program.with_suffix(program.suffix + ".journal.jsonl"), program.with_suffix(program.suffix + ".log")


def check_writable(path: Path, opt: str) -> None:
    """BadInput naming the option unless ``path`` can be created or appended to."""
    from design.fileio import check_writable as _check
    from design.validate import SchemaError

    try:
        _check(path, opt)
    except SchemaError as exc:
        raise BadInput(str(exc)) from None


def _parse_at(comment: str | None) -> tuple[str, str]:
    """(layer, voxels) from a '; @ beam=0 layer=1 voxels=2-4 filament=0' provenance comment."""
    if not comment:
        return "-", "-"
    parts = dict(p.split("=", 1) for p in comment.split() if "=" in p)
    return parts.get("layer", "-"), parts.get("voxels", "-")


class PrintSession:
    """One print job, fresh (``run``) or continued from its journal (``resume``)."""

    def __init__(self, ui: JobUI | None = None, options: PrintOptions | None = None):
        self.ui = ui or HeadlessUI()
        self.options = options or PrintOptions()
        self._quit = False  # Ctrl-C at a prompt: the operator wants out, ask nothing more

    # ---- resolving the job ------------------------------------------------------------------------

    def _validate(self, profile_name: str | None, resuming: bool):
        from fab.printers.faults import FaultPlan

        o = self.options
        if profile_name is not None and not profile_name.strip():
            raise BadInput("--profile: empty name (shipped: voxfab profiles list)")
        if not (isinstance(o.realtime, (int, float)) and math.isfinite(o.realtime) and o.realtime >= 0):
            raise BadInput(
                f"--realtime: must be a finite number >= 0 (1 = real time, 0 = fast), got {o.realtime!r}"
            )
        plan = FaultPlan.parse(o.faults) if o.faults else None
        if o.dispenser_port is not None and o.port is None and not resuming:
            raise BadInput("--dispenser-port: needs --port (the simulated printer has no dispensers)")
        for path, opt in ((o.journal_path, "--journal"), (o.log_path, "--log"), (o.program, "--program")):
            if path is not None:
                check_writable(path, opt)
        return plan

    def run(self, inputs: Sequence[Path], profile: str | None = None, *, prepared=None) -> dict:
        """Print design files (compiled, checked and timed first) or one program.

        ``prepared``: the ``PreparedJob`` already made from ``inputs`` (``voxfab run`` has one), so
        the job is not compiled, checked and timed a second time."""
        plan = self._validate(profile, resuming=False)
        if not inputs:
            raise BadInput("give a design file or a program (or --resume JOURNAL)")
        job = self._fresh(list(inputs), load_profile(profile or "simulated"), prepared)
        return self._print(job, plan)

    def resume(self, journal: Path, profile: str | None = None, *, inputs: Sequence[Path] = ()) -> dict:
        """Continue the job of ``journal``; ``inputs``: none, or the job's program where it moved to."""
        plan = self._validate(profile, resuming=True)
        st = read_journal(journal)
        prof = load_profile(profile or st.job.profile)
        if len(inputs) > 1:
            raise BadInput(
                f"--resume {journal}: give no input, or the job's program (a .gcode/.pgm), not design files"
            )
        prog = self._journal_program(journal, st, Path(inputs[0]) if inputs else None)
        job = self._from_journal(journal, st, prof, prog)
        if job is None:
            return {"status": "done", "message": "the journal says this job is complete", "program": str(prog)}
        return self._print(job, plan)

    @staticmethod
    def _journal_program(journal: Path, st, program: Path | None) -> Path:
        from fab.job.prepare import is_program_file

        prog = Path(st.job.program)
        if program is not None:  # the program was moved: the operator names it; its hash must match
            if not is_program_file(Path(program)):
                raise BadInput(
                    f"--resume {journal}: give no input, or the job's program (a .gcode/.pgm), not design files"
                )
            prog = Path(program)
        elif not prog.is_absolute():
            prog = (journal.parent / prog).resolve() if not prog.exists() else prog
        if not prog.exists():
            raise BadInput(
                f"--resume {journal}: the job's program {st.job.program} is not there (moved?); "
                f"give it: voxfab print PROGRAM --resume {journal}"
            )
        return prog

    def _from_journal(self, journal: Path, st, profile: Profile, prog: Path) -> PrintJob | None:
        from fab.emit.header import verify_program
        from fab.job.prepare import read_program_lines

        lines = read_program_lines(prog)
        rs.check_job_matches(st.job, lines, profile, str(journal))
        header = verify_program(lines, profile, source=str(prog))
        if st.done:
            return None
        o = self.options
        return PrintJob(
            profile=profile, lines=lines, header=header, beams=beams_from_json(st.job.beams), program=prog,
            journal_path=journal, log_path=o.log_path or prog.with_suffix(prog.suffix + ".log"),
            port=o.port if o.port is not None else st.job.port,
            dispenser_port=o.dispenser_port if o.dispenser_port is not None else st.job.dispenser_port,
            at=st.resume_at, resuming=True, design=st.job.design,
        )  # fmt: skip

    def _fresh(self, inputs: list[Path], profile: Profile, prepared) -> PrintJob:
        from fab.checks import has_errors
        from fab.job.prepare import is_program_file, prepare

        o = self.options
        first = Path(inputs[0])
        is_prog = is_program_file(first)
        prog0, j0, l0 = _out_paths(first if is_prog else o.program or first.with_suffix(dialect_of(profile).suffix))
        journal_path = o.journal_path or j0
        for path, opt in ((None if is_prog else prog0, "--program"), (journal_path, "--journal"),
                          (Path(f"{journal_path}.plate"), "--journal"), (o.log_path or l0, "--log")):  # fmt: skip
            if path is not None:  # the default paths too, before anything is written
                check_writable(path, opt)
        if journal_path.exists() and journal_path.stat().st_size > 0:  # before anything is written
            raise BadInput(
                f"{journal_path}: a journal for an earlier job is there: resume it with "
                f"--resume {journal_path}, or give --journal NEW"
            )
        job = prepared or prepare(inputs, profile, o.policy)
        errors = [f for f in job.findings if f.severity == "error"]
        if has_errors(job.findings):
            if not o.force:
                raise VoxfabError(
                    f"checks found {len(errors)} error(s), first: {errors[0].kind}: {errors[0].message} "
                    "(voxfab check shows all; --force prints anyway)",
                    exit_code=EXIT_FAILED,
                )
            self.ui.note(f"--force: printing despite {len(errors)} check error(s)", "warning")
        prog = job.program_path or prog0
        if not is_prog:
            from fab.emit import write_program

            write_program(prog, job.lines)  # only once the checks have passed (or --force)
        return PrintJob(
            profile=profile, lines=job.lines, header=job.header, beams=job.beams, program=prog,
            journal_path=journal_path, log_path=o.log_path or l0, port=o.port, dispenser_port=o.dispenser_port,
            design=",".join(str(p) for p in inputs),
        )  # fmt: skip

    # ---- printing -----------------------------------------------------------------------------------

    def _print(self, job: PrintJob, plan) -> dict:
        from fab.printers.factory import open_printer

        simulated = job.port is None or job.profile.connection.kind == "simulated"
        plate_path = Path(str(job.journal_path) + ".plate") if simulated else None
        if simulated and job.resuming:  # the machine's own record may be one line ahead of the journal
            job.at = max(job.at, read_plate(plate_path)[0] + 1)
        printer = open_printer(job.profile, job.port, dispenser_port=job.dispenser_port, faults=plan)
        if self.options.realtime and printer.supports_realtime:
            printer.realtime = self.options.realtime
        self.job, self.printer = job, printer
        self.log = PrintLog(job.log_path, job.journal_path)
        self.journal: Journal | None = None  # locked before connecting; a failed connect leaves none
        self.plate = PlateLog(plate_path) if simulated else None
        self.clock = rs.line_clock(job.lines, job.profile)
        printer.log, printer.operator = self.log, self._operator
        printer.notify = lambda text: self.ui.note(text, "warning")  # e.g. the rx window fell back
        self.result = {"program": str(job.program), "journal": str(job.journal_path), "log": str(job.log_path),
                       "profile": job.profile.name}  # fmt: skip
        self.r = _Run(last=job.at - 1, queued=job.at - 1, start=job.at, t0=time.monotonic())
        try:
            self._open_journal()
            with printer:
                self.log.note(f"connected: {printer.kind} port={job.port or 'simulated'}")
                self.journal.begin()
                self.ui.progress(ProgressEvent("start", job.at, len(job.lines),
                                               "printing" if not job.resuming else "resuming", "lines"))  # fmt: skip
                self._print_until_done()
                self.journal.event("done", line=self.r.last)
                st = printer.status()
                self.result.update(status="done", lines=len(job.lines),
                                   estimated_time_s=round(job.header.estimated_time_s, 3))  # fmt: skip
                if "clock_s" in st.extra:
                    self.result["machine_time_s"] = round(st.extra["clock_s"], 3)
        finally:
            self._close_files()
        if self.plate is not None and job.beams:
            self._decode(plate_path)
        return self.result

    def _open_journal(self) -> None:
        """Lock the journal before the port opens: a second print on it (a resume while the job runs,
        or two fresh prints at once) must not reset a machine another one drives. A fresh job's record
        is written only once the printer answers."""
        job = self.job
        if job.resuming:
            self.journal = Journal(job.journal_path)
            return
        info = JobInfo(
            program=str(job.program), content_sha256=job.header.content_sha256, profile=job.profile.name,
            profile_sha256=profile_sha256(job.profile), lines_total=len(job.lines), port=job.port,
            dispenser_port=job.dispenser_port, design=job.design, beams=beams_to_json(job.beams),
        )  # fmt: skip
        self.journal = Journal(job.journal_path, info, defer_job=True)

    def _close_files(self) -> None:
        self.ui.progress(ProgressEvent("end"))
        if self.journal is not None:
            with contextlib.suppress(OSError):  # a full disk must not hide the error that stopped us
                if self.journal.begun:
                    self.journal.close()
                else:  # the printer never answered: no job began, leave no journal behind
                    self.journal.discard()
        self.log.close()
        if self.plate is not None:
            with contextlib.suppress(OSError):
                self.plate.close()

    def _print_until_done(self) -> None:
        """Send the program (after a preamble when resuming); after a safe stop, resume if asked."""
        at, check_machine = self.job.at, self.job.resuming
        while True:
            from_mm = None
            if check_machine:  # the machine may be one line past the journal: ask it
                at, from_mm = self._reconcile(at)
                self.r.last = max(self.r.last, at - 1)
                check_machine = False
            preamble = self._resume_preamble(at, from_mm) if at > 0 else []
            if at == 0:
                self.journal.event("start")
            try:
                self.r.queued = at - 1
                send_program(self.printer, self.job.lines, at=at, preamble=preamble, on_line=self._on_line,
                             plate=self.plate, on_queued=self._on_queued)  # fmt: skip
                return
            except BaseException as exc:  # whatever it is, the machine is stopped safely first
                at = self._after_stop(exc)
                check_machine = True

    def _resume_preamble(self, at: int, from_mm) -> list[str]:
        job = self.job
        mstate, _ = rs.replay(job.lines, job.profile, at)
        if from_mm is not None:  # stopped mid-move: print only the rest of line `at`
            mstate = dataclasses.replace(mstate, position_mm=from_mm)
        self._confirm_inks(at, mstate)
        preamble = rs.resume_preamble(job.profile, mstate)
        reprints = []
        if job.resuming:
            with contextlib.suppress(BadInput):
                reprints = rs.reprints(read_journal(job.journal_path), at, job.lines, job.profile)
        if reprints:
            self.log.note(f"resume prints again: {rs.maybe_note(reprints)}")
            self.result["reprints"] = reprints
            self._confirm_reprints(reprints)
        self.journal.event("resume", at=at, position_mm=list(mstate.position_mm), tool=mstate.tool,
                           valves=list(mstate.open_valves), **({"reprints": reprints} if reprints else {}))  # fmt: skip
        self.log.note(f"resume at line {at + 1}: {len(preamble)} preamble lines")
        return preamble

    def _confirm_inks(self, at: int, mstate) -> None:
        """Before material flows again: the operator confirms which syringe each nozzle holds (a
        swap may have happened before the stop); no (or Ctrl-C) aborts with the valves closed."""
        job = self.job
        loaded = ", ".join(f"T{t} {ink}" for t, ink in enumerate(mstate.tool_inks))
        self.log.note(f"resume at line {at + 1} needs: {loaded}")
        if not self.ui.interactive:
            self.log.note("loaded syringes confirmed (--yes or no terminal)")
            return
        swap = " (after a syringe swap)" if any(
            ink != tool.ink for ink, tool in zip(mstate.tool_inks, job.profile.tools)
        ) else ""
        try:
            ok = self.ui.ask(f"\nResume at line {at + 1} of {len(job.lines)}: the program goes on with "
                             f"{loaded}{swap}.\nIs that the syringe loaded", True)  # fmt: skip
        except KeyboardInterrupt:
            ok = False
        self.log.note(f"operator answered {'loaded' if ok else 'not loaded: abort'}")
        if not ok:
            self._refuse_resume("syringe not confirmed", f"the operator did not confirm {loaded}; load it")

    def _confirm_reprints(self, reprints: list[dict]) -> None:
        """More than one print move may be printed twice (a killed host): the operator decides."""
        if len(reprints) <= 1:
            return
        bound = rs.reprint_bound(self.job.lines, self.job.profile)
        self.log.note(f"the program's re-print bound: {bound.moves} print moves, {bound.deposit_mm:.1f} mm")
        self.ui.note(f"resume: {rs.maybe_note(reprints)}", "warning")
        if not self.ui.interactive:
            self.log.note("re-print confirmed (--yes or no terminal)")
            return
        try:
            ok = self.ui.ask(f"Print these {len(reprints)} moves again", True)
        except KeyboardInterrupt:
            ok = False
        self.log.note(f"operator answered {'print them again' if ok else 'abort'}")
        if not ok:
            self._refuse_resume("re-print refused", f"the operator refused to print {len(reprints)} moves again")

    def _refuse_resume(self, reason: str, why: str) -> None:
        """The operator said no before anything flowed: valves closed, journal says abort, exit 130."""
        with ctrl_c_deferred(self.log.note):
            try:
                self.printer.abort()  # a controller left with a valve open (a killed host) closes it
            except Exception as e:  # noqa: BLE001 - the record comes first
                self.log.note(f"abort raised {type(e).__name__}: {e}")
            self.journal.event("abort", line=self.r.last, reason=reason)
        raise VoxfabError(
            f"resume aborted: {why}; nothing was printed; then: voxfab print --resume {self.job.journal_path}",
            exit_code=EXIT_INTERRUPTED,
        )

    def _reconcile(self, at: int):
        """Ask the machine where it is and move the resume line past what it evidently ran."""
        printer, job = self.printer, self.job
        position = printer.machine_position()
        valves = printer.machine_valves_open()
        rec = rs.reconcile_resume(job.lines, job.profile, at, position)
        self.journal.event(
            "reconcile", journal_at=at, at=rec.at,
            machine_position_mm=list(position) if position is not None else None,
            machine_valves_open=list(valves) if valves is not None else None,
            from_mm=list(rec.position_mm) if rec.position_mm is not None else None, reason=rec.reason,
        )  # fmt: skip
        self.log.note(f"reconcile: {rec.reason}")
        if not rec.recognised:
            self.ui.note(f"resume: {rec.reason}", "warning")
        self.result["reconcile"] = rec.reason
        return rec.at, rec.position_mm

    # ---- what the printer reports -------------------------------------------------------------------

    def _on_queued(self, i: int) -> None:
        """gcode-serial: the printer took (queued) line i; a host killed now: resume names it."""
        self.r.queued = max(self.r.queued, i)
        if rs.is_print_move(self.job.lines[i], self.job.profile):
            try:
                self.journal.queued(i)
            except OSError as exc:
                raise file_error(self.job.journal_path, "the journal", exc, self.job.journal_path) from None

    def _on_line(self, i: int, comment: str | None) -> None:
        """The machine ran line i: journal it (a full journal disk stops the print), show progress."""
        try:
            self.journal.confirmed(i)
        except OSError as exc:  # resume needs the record
            raise file_error(self.job.journal_path, "the journal", exc, self.job.journal_path) from None
        self.r.last = i  # at once: a Ctrl-C landing in the logging below must not lose it
        if not self.printer.logs_lines:  # the simulated printer: no wire, the session logs the lines
            self.log(">", self.job.lines[i])
            self.log("<", "ok")
        r = self.r
        r.last = i
        layer, vox = _parse_at(comment)
        if layer != "-":  # start, park and end lines belong to no layer: keep showing the last one
            r.layer, r.voxel = layer, vox
        clock, total_est = self.clock, (self.clock[-1] if self.clock else 0.0)
        done_est = clock[i] - (clock[r.start - 1] if r.start > 0 else 0.0)
        rate = (time.monotonic() - r.t0) / done_est if done_est > 0 else 0.0
        eta_s = (total_est - clock[i]) * rate if rate else total_est - clock[i]
        self.ui.progress(ProgressEvent("update", i + 1, len(self.job.lines), unit="lines",
                                       detail=f"layer {r.layer} voxel {r.voxel}", eta_s=eta_s))  # fmt: skip

    def _operator(self, message: str) -> bool:
        """An operator pause in the program (an ink swap): confirmed by the operator, or by --yes."""
        self.log.note(f"operator pause: {message}")
        if not self.ui.interactive:
            self.log.note("operator pause confirmed (--yes or no terminal)")
            return True
        try:
            ok = self.ui.ask(f"\nOperator: {message}\nDone? continue printing", True)
        except KeyboardInterrupt:  # Ctrl-C at the prompt: stop safely, exit 130, no more questions
            self._quit = True
            self.log.note("operator pressed Ctrl-C at the prompt: abort")
            return False
        self.log.note(f"operator answered {'continue' if ok else 'abort'}")
        return ok

    # ---- after anything went wrong ------------------------------------------------------------------

    def _after_stop(self, exc: BaseException) -> int:
        """Stop safely and record it; re-raise, or (after Ctrl-C) resume if the operator says so."""
        interrupted = isinstance(exc, KeyboardInterrupt) or (
            isinstance(exc, VoxfabError) and exc.exit_code == EXIT_INTERRUPTED
        )
        job = self.job
        with ctrl_c_deferred(self.log.note):
            if self.journal is not None and self.journal.last_confirmed is not None:
                self.r.last = max(self.r.last, self.journal.last_confirmed)  # what the journal holds
            maybe = rs.maybe_deposited(job.lines, self.r.last, self.r.queued, job.profile)
            self._safe_stop(exc, interrupted, maybe)
        if not interrupted:
            self._offer_acknowledge(exc)
            if isinstance(exc, OSError):  # a job file the session did not name
                raise VoxfabError(
                    f"cannot write a job file ({exc}); the print was stopped safely; "
                    f"resume with: voxfab print --resume {job.journal_path}",
                    exit_code=EXIT_BAD_INPUT,
                ) from None
            raise exc
        choice = "a"
        if self.ui.interactive and not self._quit:  # Ctrl-C at a prompt already said: abort
            self.ui.note(f"\nStopped safely after line {self.r.last + 1} of {len(job.lines)}: "
                         "valves closed, nozzle lifted.", "warning")  # fmt: skip
            try:
                choice = self.ui.choose("Resume or abort?", ("r", "a"), "a")
            except KeyboardInterrupt:
                choice = "a"
        if choice != "r":
            self.journal.event("abort", line=self.r.last)
            raise VoxfabError(
                f"print stopped by the operator after line {self.r.last + 1}; valves closed, "
                f"nozzle lifted; resume with: voxfab print --resume {job.journal_path} "
                f"--profile {job.profile.name}",
                exit_code=EXIT_INTERRUPTED,
            ) from None
        at = self.r.last + 1
        if self.plate is not None:
            at = max(at, read_plate(self.plate.path)[0] + 1)
        return at

    def _safe_stop(self, exc: BaseException, interrupted: bool, maybe: list[dict]) -> None:
        """Abort, then the journal's record; best effort at each step: a driver raising inside abort
        or a full journal disk must not stop the rest (the drivers already stopped safely inside
        run(); this is the second line). ``maybe``: print moves queued but not known executed."""
        log = self.log
        try:
            self.printer.abort()
        except Exception as e:  # noqa: BLE001 - a driver bug must not skip the record
            log.note(f"abort raised {type(e).__name__}: {e}")
        try:
            st = self.printer.status()
            position, valves = (list(st.position_mm) if st.position_mm else None), list(st.valves_open)
        except Exception as e:  # noqa: BLE001
            log.note(f"status raised {type(e).__name__}: {e}")
            position, valves = None, None
        extra = {"maybe_deposited": maybe} if maybe else {}
        try:
            self.journal.event("safe_stop" if interrupted else "fault", line=self.r.last,
                               error=None if interrupted else str(exc), position_mm=position,
                               valves_open=valves, **extra)  # fmt: skip
        except OSError as e:
            log.note(f"journal: cannot record the stop: {e}")
        if maybe:
            log.note(rs.maybe_note(maybe))
            self.ui.note(rs.maybe_note(maybe), "warning")
        log.note(f"safe stop after line {self.r.last + 1}: {exc or 'Ctrl-C'}")

    def _offer_acknowledge(self, exc: BaseException) -> None:
        """After a controller fault: the operator may clear it (ACKNOWLEDGEALL) once the machine is checked."""
        if not isinstance(exc, MachineFault) or not self.printer.acknowledges_faults:
            return
        if not self.ui.interactive:
            self.log.note("controller fault left latched (no operator at a terminal)")
            return
        self.ui.note(f"\nController fault: {exc}\nThe job stopped safely: valves closed, nozzle lifted.", "error")
        try:
            ack = self.ui.ask("Have you checked the machine? Acknowledge the fault on the controller", False)
        except KeyboardInterrupt:
            ack = False
        if ack:
            self.printer.acknowledge_faults()
            self.journal.event("acknowledged")
            self.log.note("operator acknowledged the controller fault (ACKNOWLEDGEALL)")

    def _decode(self, plate_path: Path) -> None:
        """What the simulated machine deposited, decoded back to voxel levels against the design."""
        from fab.decode import DecodeError, decode_filaments

        _, deps = read_plate(plate_path)
        try:
            levels = decode_filaments(deps, self.job.beams, self.job.profile)
        except DecodeError as exc:
            self.result.update(decoded=None, decode_error=str(exc), matches_design=False)
        else:
            want = [list(b.levels) for b in self.job.beams]
            got = [list(v) for v in levels]
            self.result.update(decoded=got, matches_design=got == want)
        self.result["deposits"] = len(deps)


def print_job(
    inputs: Sequence[Path],
    profile: str | None = None,
    *,
    resume: Path | None = None,
    ui: JobUI | None = None,
    prepared=None,
    **options,
) -> dict:
    """Print ``inputs`` (or resume the job of ``resume``) with ``PrintOptions(**options)``; the summary.

    ``ui`` defaults to ``HeadlessUI`` (no operator: pauses confirmed, questions take their defaults).
    """
    session = PrintSession(ui, PrintOptions(**options))
    if resume is not None:
        return session.resume(Path(resume), profile, inputs=[Path(p) for p in inputs])
    return session.run([Path(p) for p in inputs], profile, prepared=prepared)


def send_program(
    printer,
    lines: Sequence[str],
    *,
    at: int,
    preamble: Sequence[str],
    on_line,
    plate: PlateLog | None = None,
    on_queued=None,
) -> None:
    """Send ``preamble`` then ``lines[at:]``; ``on_line(program_index, comment)`` per confirmed line.

    A fresh job (at == 0, no preamble) goes to the printer whole, header included, so a back end that
    verifies the header does; a resumed one goes as preamble + rest with header checks done by us.
    A back end that executes later than it answers (gcode-serial: Marlin's planner; it has
    ``reports_execution``) calls ``on_line`` only for lines known executed, and ``on_queued`` per ``ok``.
    """
    from fab.printers.base import Progress

    if at == 0 and not preamble:
        send, offset, skip = list(lines), 0, 0
    else:
        printer.verify_header = False  # the header was verified by prepare/resume
        send = list(preamble) + list(lines[at:])
        offset, skip = at - len(preamble), len(preamble)

    deferred = printer.reports_execution

    def cb(p: Progress) -> None:
        if p.line_index < skip:
            return
        i = p.line_index + offset
        if plate is not None:
            plate.record(i, printer.deposits)
        if not deferred:
            on_line(i, p.comment)
        elif on_queued is not None:
            on_queued(i)

    def executed(index: int, comment: str | None) -> None:
        if index >= skip:
            on_line(index + offset, comment)

    if deferred:
        printer.on_executed = executed
    try:
        printer.run(send, on_progress=cb, start_at=0)
    finally:
        if deferred:
            printer.on_executed = None
