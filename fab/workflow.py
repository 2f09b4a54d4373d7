"""Prepare a job: design files or a program -> a checked, timed program (superseded by fab/job/prepare.py)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from design.designfile import Design, DesignFileError, load_design
from fab.emit.header import MARKERS, ProgramHeader, parse_header, verify_program
from fab.errors import BadInput
from fab.profiles import Profile
from fab.toolpath import BeamPlacement, Toolpath

PROGRAM_MAGIC_PREFIXES = tuple(f"{m} voxfab program" for m in MARKERS.values())


@dataclass
class PreparedJob:
    """A program ready to print, with what it was made from and what was found about it."""

    lines: list[str]
    header: ProgramHeader
    profile: Profile
    toolpath: Toolpath | None
    designs: list[Design] = field(default_factory=list)
    findings: list = field(default_factory=list)
    estimated_time_s: float = 0.0
    program_path: Path | None = None
    estimate: object | None = None  # fab.timing.TimeEstimate, when the job was compiled here

    @property
    def beams(self) -> tuple[BeamPlacement, ...]:
        return self.toolpath.beams if self.toolpath is not None else ()


def is_program_file(path: Path) -> bool:
    """True when the file starts with a voxfab program header (either dialect)."""
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            first = fh.readline().strip()
    except OSError:
        return False
    return first.startswith(PROGRAM_MAGIC_PREFIXES)


def read_program_lines(path: Path) -> list[str]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise BadInput(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise BadInput(f"{path}: cannot read: {exc}") from None
    return text.split("\n")[:-1] if text.endswith("\n") else text.split("\n")


def load_designs(paths: Sequence[Path]) -> list[Design]:
    designs = []
    for p in paths:
        if not Path(p).exists():
            raise BadInput(f"{p}: no such file")
        try:
            designs.append(load_design(p))
        except DesignFileError as exc:
            raise BadInput(str(exc)) from None
    return designs


def prepare(
    inputs: Sequence[Path],
    profile: Profile,
    *,
    policy: str = "auto",
    program_out: Path | None = None,
    run_checks: bool = True,
) -> PreparedJob:
    """Design files -> compiled, checked, timed program (written to ``program_out``), or a program file.

    A program file is verified against the profile (header, hashes) and read back into a toolpath
    for the checks. Raises BadInput for bad input; check findings are returned, not raised.
    """
    from fab import checks, timing
    from fab.emit import emit_program, write_program

    inputs = [Path(p) for p in inputs]
    if not inputs:
        raise BadInput("no input: give a design file (design.yaml) or a program")
    for p in inputs:
        if not p.exists():
            raise BadInput(f"{p}: no such file")
    if len(inputs) == 1 and is_program_file(inputs[0]):
        from fab.emit.reader import read_program

        lines = read_program_lines(inputs[0])
        header = verify_program(lines, profile, source=str(inputs[0]))
        toolpath = read_program(lines, profile, source=str(inputs[0]))
        findings = checks.run_checks(toolpath, profile, None) if run_checks else []
        return PreparedJob(
            lines=lines,
            header=header,
            profile=profile,
            toolpath=toolpath,
            findings=findings,
            estimated_time_s=header.estimated_time_s,
            program_path=inputs[0],
        )
    if any(is_program_file(p) for p in inputs):
        raise BadInput("give either one program or one or more design files, not a mix")
    from fab.compiler import compile_job

    designs = load_designs(inputs)
    toolpath = compile_job(designs, profile, policy=policy)
    findings = checks.run_checks(toolpath, profile, designs) if run_checks else []
    est = timing.estimate(toolpath, profile)
    name = "+".join(d.name for d in designs)
    lines = emit_program(toolpath, profile, design_name=name, estimated_time_s=est.total_s)
    header, _ = parse_header(lines)
    if program_out is not None:
        write_program(program_out, lines)
    return PreparedJob(
        lines=lines,
        header=header,
        profile=profile,
        toolpath=toolpath,
        designs=designs,
        findings=findings,
        estimated_time_s=est.total_s,
        program_path=program_out,
        estimate=est,
    )
