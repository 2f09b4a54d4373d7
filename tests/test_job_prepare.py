"""fab.job.prepare: the one "design(s) or program -> checked program" pipeline, on real files and the
shipped profiles."""

from __future__ import annotations

import math
import os
from pathlib import Path

import pytest

from design.designfile import Beam, Design, Field, save_design
from fab.checks import run_checks
from fab.compiler import compile_job
from fab.emit import emit_program, write_program
from fab.errors import BadInput
from fab.job.prepare import PreparedJob, prepare, write_outputs
from fab.profiles import load_profile
from fab.timing import estimate

SIM = load_profile("simulated")
MARLIN = load_profile("marlin-pneumatic")
AEROTECH = load_profile("aerotech-a3200-dual")
LEVELS = tuple(int(round(3 * math.cos(math.pi * i / 9))) for i in range(10))


def _design(tmp_path: Path, name: str = "beam", levels=LEVELS, voxel_mm: float = 5.0) -> tuple[Design, Path]:
    d = Design(
        beam=Beam(length_mm=len(levels) * voxel_mm, voxel_length_mm=voxel_mm, layers=3),
        levels=tuple(levels),
        field=Field(40),
        name=name,
    )
    path = tmp_path / f"{name}.yaml"
    save_design(d, path)
    return d, path


def _program(tmp_path: Path, d: Design, profile=SIM, name: str = "beam.gcode") -> tuple[Path, list[str]]:
    tp = compile_job([d], profile)
    lines = emit_program(tp, profile, design_name=d.name, estimated_time_s=estimate(tp, profile).total_s)
    path = tmp_path / name
    write_program(path, lines)
    return path, lines


# --------------------------------------------------------------------------- design input


@pytest.mark.parametrize("profile", [SIM, MARLIN, AEROTECH], ids=lambda p: p.name)
def test_design_input_is_compiled_checked_timed_and_emitted(tmp_path, profile):
    d, path = _design(tmp_path)
    job = prepare([path], profile)
    assert isinstance(job, PreparedJob) and job.kind == "design" and job.source == str(path)
    assert job.designs == [d] and job.program_path is None
    tp = compile_job([d], profile)
    assert job.toolpath == tp
    est = estimate(tp, profile)
    assert job.estimate.total_s == est.total_s == job.estimated_time_s
    assert job.lines == emit_program(tp, profile, design_name=d.name, estimated_time_s=est.total_s)
    assert job.header.profile == profile.name and job.header.design == d.name
    assert job.findings == run_checks(tp, profile, [d])
    assert job.naive is None and job.naive_estimate is None


def test_design_input_options_naive_no_emit_no_checks_and_program_out(tmp_path):
    d, path = _design(tmp_path)
    job = prepare([path], SIM, emit=False, run_checks=False)
    assert job.lines == [] and job.header is None and job.findings == [] and job.estimate is None
    timed = prepare([path], SIM, emit=False, timing=True)
    assert timed.lines == [] and timed.estimate.total_s == estimate(compile_job([d], SIM), SIM).total_s
    naive = prepare([path], SIM, naive=True)
    assert naive.naive == compile_job([d], SIM, naive=True)
    assert naive.naive_estimate.total_s == estimate(naive.naive, SIM).total_s
    out = tmp_path / "sub" / "beam.gcode"
    written = prepare([path], SIM, program_out=out)
    assert written.program_path == out and out.read_text() == "".join(f"{ln}\n" for ln in written.lines)


def test_steps_are_reported_in_order(tmp_path):
    _, path = _design(tmp_path)
    steps: list[str] = []
    prepare([path], SIM, naive=True, on_step=steps.append)
    assert steps == ["naive layout", "checks", "timing", "emitting"]


def test_a_plate_of_several_designs_is_one_program(tmp_path):
    a, pa = _design(tmp_path, "front")
    b, pb = _design(tmp_path, "rear", levels=tuple(-v for v in LEVELS))
    job = prepare([pa, pb], AEROTECH)
    assert [bp.name for bp in job.beams] == ["front", "rear"] and job.designs == [a, b]
    assert job.design_name == "front+rear" and job.header.design == "front+rear"
    assert job.source == f"{pa}, {pb}"
    assert job.lines == emit_program(
        compile_job([a, b], AEROTECH),
        AEROTECH,
        design_name="front+rear",
        estimated_time_s=job.estimated_time_s,
    )


# --------------------------------------------------------------------------- program input


@pytest.mark.parametrize("profile", [SIM, MARLIN, AEROTECH], ids=lambda p: p.name)
def test_program_input_is_verified_and_read_back(tmp_path, profile):
    d, _ = _design(tmp_path)
    suffix = ".pgm" if profile.dialect.name == "aerobasic" else ".gcode"
    path, lines = _program(tmp_path, d, profile, "beam" + suffix)
    job = prepare([path], profile)
    assert job.kind == "program" and job.source == str(path) and job.program_path == path
    assert job.lines == lines and job.designs == [] and job.beams == ()
    assert job.header.estimated_time_s == pytest.approx(job.estimated_time_s)
    assert job.estimate is None  # timed only when asked: the header carries the estimate
    assert job.findings == run_checks(job.toolpath, profile, None)
    timed = prepare([path], profile, timing=True)
    assert timed.estimate.total_s == pytest.approx(estimate(job.toolpath, profile).total_s)


def test_program_input_takes_its_beams_from_design_files(tmp_path):
    d, dpath = _design(tmp_path)
    path, _ = _program(tmp_path, d)
    job = prepare([path], SIM, design_files=[dpath])
    assert job.designs == [d] and [b.name for b in job.beams] == ["beam"]
    assert job.findings == run_checks(job.toolpath, SIM, [d])


def test_a_program_named_yaml_is_still_a_program(tmp_path):
    d, _ = _design(tmp_path)
    path, lines = _program(tmp_path, d, name="odd.yaml")
    assert prepare([path], SIM).kind == "program"


def test_header_for_another_profile_or_an_edited_body_is_refused(tmp_path):
    d, _ = _design(tmp_path)
    path, lines = _program(tmp_path, d)
    with pytest.raises(BadInput, match=r"compiled for profile 'simulated', not 'marlin-pneumatic'"):
        prepare([path], MARLIN)
    edited = tmp_path / "edited.gcode"
    write_program(edited, [*lines[:-2], lines[-2] + " ", lines[-1]])
    with pytest.raises(BadInput, match="edited or corrupted"):
        prepare([edited], SIM)


# --------------------------------------------------------------------------- refusals


def _refusals(tmp_path: Path) -> dict[str, tuple[list, dict, str]]:
    d, dpath = _design(tmp_path)
    prog, _ = _program(tmp_path, d)
    (tmp_path / "adir").mkdir()
    os.mkfifo(tmp_path / "fifo.gcode")
    (tmp_path / "garbage.gcode").write_text("hello\n")
    (tmp_path / "bin.gcode").write_bytes(b"\xff\xfe\x00bin")
    big, bpath = _design(tmp_path, "big", levels=(1,) * 2001, voxel_mm=0.01)
    return {
        "empty": ([], {}, "no input: give a design file"),
        "missing": ([tmp_path / "nope.yaml"], {}, "nope.yaml: no such file"),
        "directory": ([tmp_path / "adir"], {}, "adir: is a directory, not a design or program file"),
        "fifo": (
            [tmp_path / "fifo.gcode"],
            {},
            "fifo.gcode: not a regular file, not a design or program file",
        ),
        "device": ([Path("/dev/zero")], {}, "/dev/zero: not a regular file"),
        "mix": ([prog, dpath], {}, r"give design files \(.yaml\) or exactly one program file, not a mix"),
        "two programs": ([prog, prog], {}, "not a mix"),
        "not a program": ([tmp_path / "garbage.gcode"], {}, "garbage.gcode: not a voxfab program"),
        "not text": ([tmp_path / "bin.gcode"], {}, r"bin.gcode: not a voxfab program \(not text\)"),
        "policy": ([dpath], {"policy": "fast"}, "--policy: must be one of"),
        "policy for a program": ([prog], {"policy": "fast"}, "--policy: must be one of"),
        "design for designs": ([dpath], {"design_files": [dpath]}, "--design is only for program input"),
        "missing --design": ([prog], {"design_files": [tmp_path / "nope.yaml"]}, "nope.yaml: no such file"),
        "too many voxels": ([bpath], {}, "voxfab compiles at most 2000"),
        "designs only": ([prog], {"designs_only": True}, r"beam.gcode: not valid YAML"),
    }


IDS = [
    "empty", "missing", "directory", "fifo", "device", "mix", "two programs", "not a program", "not text",
    "policy", "policy for a program", "design for designs", "missing --design", "too many voxels", "designs only",
]  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("case", IDS)
def test_each_refusal_is_one_bad_input(tmp_path, case):
    inputs, kw, message = _refusals(tmp_path)[case]
    with pytest.raises(BadInput, match=message):
        prepare(inputs, SIM, **kw)


def test_write_outputs_leaves_no_plot_without_its_program(tmp_path):
    plot = tmp_path / "p.png"
    (tmp_path / "blocked").write_text("a file, not a folder")
    with pytest.raises(BadInput, match="cannot write"):
        write_outputs(tmp_path / "blocked" / "x.gcode", ["; x"], plot, b"\x89PNG\r\n\x1a\n")
    assert not plot.exists()
    write_outputs(tmp_path / "x.gcode", ["; a", "G0"], plot, b"\x89PNG\r\n\x1a\n")
    assert (tmp_path / "x.gcode").read_text() == "; a\nG0\n" and plot.read_bytes().startswith(b"\x89PNG")
