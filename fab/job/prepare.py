"""Design or body file(s) or one program -> a checked (and timed, emitted) program: the one pipeline behind
`voxfab compile`, `check`, `estimate`, `print` and `run`.

Each refusal is made here once: no input, a missing file, a directory, a FIFO or device (which
would be read forever), mixed inputs, an unreadable program, a program whose header was compiled
for another profile or whose body was edited (fab.emit.reader verifies both), a bad policy, and
whatever the compiler refuses (too many voxels, a plate that does not fit). Check findings are
returned, never raised: the caller decides what an error costs.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

from design.body import BodyFileError, is_body_file, load_body
from design.designfile import Design, DesignFileError, load_design
from design.fileio import read_input_text
from design.limits import MAX_PROGRAM_FILE_BYTES
from fab.emit.header import MARKERS, ProgramHeader, parse_header
from fab.errors import BadInput
from fab.profiles import Profile, check_line_fit
from fab.toolpath import BeamPlacement, Toolpath

if TYPE_CHECKING:
    from fab.checks import Finding
    from fab.timing import TimeEstimate

DESIGN_SUFFIXES = (".yaml", ".yml")
PROGRAM_MAGIC_PREFIXES = tuple(f"{m} voxfab program" for m in MARKERS.values())
StepFn = Callable[[str], None]  # called with the name of the step about to start (progress bars)


@dataclass
class PreparedJob:
    """A program ready to check, time, write or print, with what it was made from and what was found.

    ``kind`` is "design" (compiled here from ``designs``) or "program" (read back from a file;
    ``designs`` are then the ``--design`` files given for it, else empty). ``lines`` and ``header``
    are empty/None only for design input prepared with ``emit=False``; ``estimate`` is None unless
    the job was timed (design input that was emitted, or ``timing=True``); ``naive`` (the one-voxel-
    at-a-time layout) and its estimate only with ``naive=True``.
    """

    lines: list[str]
    header: ProgramHeader | None
    profile: Profile
    toolpath: Toolpath
    designs: list[Design] = field(default_factory=list)
    findings: list[Finding] = field(default_factory=list)
    estimated_time_s: float = 0.0
    program_path: Path | None = None
    estimate: TimeEstimate | None = None
    kind: str = "design"
    source: str = ""
    policy: str = "auto"
    naive: Toolpath | None = None
    naive_estimate: TimeEstimate | None = None  # of ``naive``

    @property
    def beams(self) -> tuple[BeamPlacement, ...]:
        return self.toolpath.beams if self.toolpath is not None else ()

    @property
    def design_name(self) -> str:
        """The name a compiled program carries in its header: the designs' names joined by '+'."""
        return "+".join(d.name for d in self.designs)


# --------------------------------------------------------------------------- inputs


def is_design_path(path: Path) -> bool:
    """True for a design file name (.yaml/.yml)."""
    return Path(path).suffix.lower() in DESIGN_SUFFIXES


def is_program_file(path: Path) -> bool:
    """True when the file starts with a voxfab program header (either dialect)."""
    if not Path(path).is_file():  # a FIFO would block the first read
        return False
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            first = fh.readline().strip()
    except OSError:
        return False
    return first.startswith(PROGRAM_MAGIC_PREFIXES)


def check_input_file(path: Path) -> None:
    """BadInput unless ``path`` is an existing regular file (a FIFO or /dev/zero would be read forever)."""
    if not path.exists():
        raise BadInput(f"{path}: no such file")
    if path.is_dir():
        raise BadInput(f"{path}: is a directory, not a design or program file")
    if not path.is_file():
        raise BadInput(f"{path}: not a regular file, not a design or program file")


def input_kind(inputs: Sequence[Path]) -> str:
    """ "design" or "program" for checked inputs: one file with a program header or a non-design name
    is a program; design files (.yaml/.yml) are designs; anything else is a mix (BadInput)."""
    programs = [p for p in inputs if not is_design_path(p) or is_program_file(p)]
    if not programs:
        return "design"
    if len(inputs) == 1:
        return "program"
    raise BadInput("give design files (.yaml) or exactly one program file, not a mix")


def read_program_lines(path: Path) -> list[str]:
    """The program's lines without their newlines; BadInput when it cannot be read as text."""
    try:  # a regular file only (a FIFO blocks, /dev/zero never ends), of at most MAX_PROGRAM_FILE_BYTES
        text = read_input_text(path, "a voxfab program", MAX_PROGRAM_FILE_BYTES, BadInput)
    except FileNotFoundError:
        raise BadInput(f"{path}: no such file") from None
    except UnicodeDecodeError:
        raise BadInput(f"{path}: not a voxfab program (not text)") from None
    except OSError as exc:
        raise BadInput(f"{path}: cannot read: {exc.strerror or exc}") from None
    return text.split("\n")[:-1] if text.endswith("\n") else text.split("\n")


def load_designs(paths: Sequence[Path]) -> list[Design]:
    """Load design files and body files (docs/body-file.md: a body adds the designs it prints, in its
    order); BadInput naming the file (and the key) for a missing or invalid one."""
    designs = []
    for p in paths:
        if not Path(p).exists():
            raise BadInput(f"{p}: no such file")
        try:
            if is_body_file(p):
                designs.extend(load_body(p).print_designs())
            else:
                designs.append(load_design(p))
        except (DesignFileError, BodyFileError) as exc:
            raise BadInput(str(exc)) from None
    return designs


def check_policy(policy: str) -> None:
    """BadInput unless ``policy`` is a stack policy (refused for program input too, not ignored)."""
    from fab.voxel import POLICIES

    if policy not in POLICIES:
        raise BadInput(f"--policy: must be one of {', '.join(POLICIES)}, got {policy!r}")


# --------------------------------------------------------------------------- the pipeline


def prepare(
    inputs: Sequence[Path],
    profile: Profile,
    policy: str = "auto",
    *,
    design_files: Sequence[Path] = (),
    designs_only: bool = False,
    run_checks: bool = True,
    emit: bool = True,
    timing: bool = False,
    naive: bool = False,
    program_out: Path | None = None,
    on_step: StepFn | None = None,
) -> PreparedJob:
    """Design files -> compiled, checked, timed program; or one program file -> verified and read back.

    ``design_files``: the designs a program input was compiled from (its beams, for the coverage
    check and the magnetization audit). ``designs_only``: every input is a design file (compile:
    no sniffing; the design loader refuses what is not one). ``emit=False`` skips the program text
    of design input; ``timing=True`` also times program input (design input is timed whenever it is
    emitted: the header carries the estimate). ``program_out``: write the compiled program there.
    Raises BadInput for bad input; check findings are returned, not raised.
    """
    check_policy(policy)
    inputs = [Path(p) for p in inputs]
    if not inputs:
        raise BadInput("no input: give a design file (design.yaml) or a program")
    if designs_only:
        kind = "design"
    else:
        for p in inputs:
            check_input_file(p)
        kind = input_kind(inputs)
    if kind == "program":
        return _prepare_program(inputs[0], profile, policy, design_files, run_checks, timing)
    if design_files:
        raise BadInput("--design is only for program input (design files are compiled directly)")
    step = on_step or (lambda _name: None)
    job = _compile_designs(load_designs(inputs), profile, policy, naive, run_checks, emit or timing, step)
    job.source = ", ".join(map(str, inputs))
    if emit:
        step("emitting")
        from fab.emit import emit_program

        job.lines = emit_program(
            job.toolpath, profile, design_name=job.design_name, estimated_time_s=job.estimated_time_s
        )
        job.header, _ = parse_header(job.lines)
        check_line_fit(profile, job.lines)  # its longest line must fit the profile's receive buffer
    if program_out is not None:
        from fab.emit import write_program

        write_program(program_out, job.lines)
        job.program_path = program_out
    return job


def _compile_designs(
    designs: list[Design], profile: Profile, policy: str, naive: bool, checks: bool, timed: bool, step: StepFn
) -> PreparedJob:
    """Compile (and the naive layout), check and time ``designs``; the program text is not made here."""
    from fab import timing
    from fab.compiler import compile_job

    toolpath = compile_job(designs, profile, policy=policy)
    job = PreparedJob([], None, profile, toolpath, designs=designs, kind="design", policy=policy)
    if naive:
        step("naive layout")
        job.naive = compile_job(designs, profile, policy=policy, naive=True)
    if checks:
        step("checks")
        from fab.checks import run_checks

        job.findings = run_checks(toolpath, profile, designs)
    if timed:
        step("timing")
        job.estimate = timing.estimate(toolpath, profile)
        job.estimated_time_s = job.estimate.total_s
        if job.naive is not None:
            job.naive_estimate = timing.estimate(job.naive, profile)
    return job


def _prepare_program(
    path: Path, profile: Profile, policy: str, design_files: Sequence[Path], checks: bool, timed: bool
) -> PreparedJob:
    """Read one program back strictly (header verified against ``profile`` and its body hash)."""
    from fab.compiler import place_beams
    from fab.emit.reader import read_program

    lines = read_program_lines(path)
    toolpath = read_program(lines, profile, source=str(path))
    header = toolpath.meta["header"]
    designs = load_designs(design_files) if design_files else []
    if designs:
        toolpath = replace(toolpath, beams=place_beams(designs, profile))
    job = PreparedJob(
        lines, header, profile, toolpath, designs=designs, estimated_time_s=header.estimated_time_s,
        program_path=path, kind="program", source=str(path), policy=policy,
    )  # fmt: skip
    if checks:
        from fab.checks import run_checks

        job.findings = run_checks(toolpath, profile, designs or None)
    if timed:
        from fab import timing

        job.estimate = timing.estimate(toolpath, profile)
    return job


# --------------------------------------------------------------------------- outputs


def write_outputs(
    out: Path, lines: Sequence[str], plot: Path | None = None, png: bytes | None = None
) -> None:
    """Write the plot, then the program, each atomically (temp file + rename); on failure remove what
    this call wrote, so a failed compile leaves no plot without its program."""
    from design.fileio import write_atomic
    from fab.emit import write_program

    wrote_plot = False
    try:
        if png is not None:
            write_atomic(plot, png)
            wrote_plot = True
        write_program(out, list(lines))
    except BadInput:  # write_program's own refusal (its folder is a file, ...): the plot goes too
        if wrote_plot:
            plot.unlink(missing_ok=True)
        raise
    except OSError as exc:
        if wrote_plot:
            plot.unlink(missing_ok=True)
        where = out if wrote_plot or png is None else plot
        raise BadInput(f"{where}: cannot write: {exc.strerror or exc}") from None
