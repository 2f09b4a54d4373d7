"""Huge inputs are refused with one line, exit 2, in well under a second (issue 10, item 8).

Before the limits (design/limits.py, docs/limits.md): ``--voxels 1000000`` and ``--layers 1000000``
ended in numpy's _ArrayMemoryError, a 10^6-voxel design file in a MemoryError after 32 s, and a
target curve from /dev/zero or a FIFO was read forever (the FIFO blocked). Every case here is timed
in-process (the CLI's import time aside) against a generous 5 s bound; the figures are printed (run
with ``-s``). A FIFO case that blocked would hang the suite, so each call runs in a thread and a
blocked FIFO is released by opening its write end, which fails the test instead.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import pytest
import yaml

from design.designfile import DesignFileError, load_design
from design.fieldprogram import FieldProgramError, load_program
from design.fileio import read_input
from design.limits import (
    MAX_CURVE_POINTS,
    MAX_DESIGN_FILE_BYTES,
    MAX_LAYERS,
    MAX_PROFILE_FILE_BYTES,
    MAX_VOXELS,
)
from design.targets import TargetError, load_curve, resolve_target
from fab.cli import main
from fab.errors import BadInput
from fab.profiles import PROFILE_DIR, load_profile

BOUND_S = 5.0  # generous: every refusal measured here takes milliseconds
FIGURES: dict[str, float] = {}
GOOD_DESIGN = {
    "schema_version": 1,
    "name": "lim",
    "beam": {"length_mm": 20, "voxel_length_mm": 5, "layers": 2},
    "levels": [2, 1, -1, 0],
    "field": {"magnitude_mT": 40, "angle_deg": 90},
}


def _timed(call, fifos: list[Path] = ()):
    """(seconds, result or raised exception) of ``call()`` in a thread; a FIFO still blocking after
    the bound is released (its write end opened and closed) and the case fails."""
    box: dict = {}

    def run() -> None:
        try:
            box["result"] = call()
        except BaseException as exc:  # noqa: BLE001 - SystemExit too: it is the result under test
            box["result"] = exc

    t = threading.Thread(target=run, daemon=True)
    t0 = time.perf_counter()
    t.start()
    t.join(BOUND_S)
    elapsed = time.perf_counter() - t0
    if t.is_alive():
        for f in fifos:
            fd = os.open(f, os.O_WRONLY | os.O_NONBLOCK)
            os.close(fd)
        t.join(5)
        pytest.fail(f"still running after {BOUND_S} s (blocked on a FIFO or allocating)")
    return elapsed, box["result"]


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("limits")
    (d / "good.yaml").write_text(yaml.safe_dump(GOOD_DESIGN))
    # a 10^6-voxel design file, written as text (save_design takes 20 s for it): 2.9 MB
    (d / "million.yaml").write_text(
        "schema_version: 1\nname: big\nbeam: {length_mm: 500000, voxel_length_mm: 0.5, layers: 3}\n"
        "field: {magnitude_mT: 40}\nlevels: [" + "1, " * (10**6 - 1) + "1]\n"
    )
    over = {**GOOD_DESIGN, "beam": {"length_mm": (MAX_VOXELS + 1) * 0.5, "voxel_length_mm": 0.5, "layers": 2}}
    (d / "over-voxels.yaml").write_text(yaml.safe_dump({**over, "levels": [1] * (MAX_VOXELS + 1)}))
    deep = {**GOOD_DESIGN, "beam": {"length_mm": 20, "voxel_length_mm": 5, "layers": MAX_LAYERS + 1}}
    (d / "over-layers.yaml").write_text(yaml.safe_dump(deep))
    (d / "padded.yaml").write_text(yaml.safe_dump(GOOD_DESIGN) + "#" * MAX_DESIGN_FILE_BYTES + "\n")
    n = 4 * MAX_CURVE_POINTS
    (d / "many.csv").write_text("x_mm,y_mm\n" + "".join(f"{i * 1e-3:.3f},0\n" for i in range(n)))
    (d / "many.yaml").write_text("".join(f"- [{i * 1e-3:.3f}, 0.0]\n" for i in range(n)))  # 0.7 MB
    (d / "huge.csv").write_text("x_mm,y_mm\n" + "0,0\n1,0\n" * 300_000)  # 2.4 MB
    sim = (PROFILE_DIR / "simulated.yaml").read_text()
    (d / "padded-profile.yaml").write_text(sim + ("# padding\n" * (MAX_PROFILE_FILE_BYTES // 10 + 1)))
    for name in ("curve.csv", "design.yaml", "profile.yaml", "journal.jsonl", "field.yaml", "prog.gcode"):
        os.mkfifo(d / f"fifo-{name}")
    return d


def _one_line(capsys, result, needle: str) -> str:
    out, err = capsys.readouterr()
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("1/5 design")]
    assert result == 2, err
    assert "Traceback" not in out + err
    assert len(lines) == 1 and lines[0].startswith("voxfab: error: "), err
    assert needle.lower() in lines[0].lower(), lines[0]
    return lines[0]


D = ["design", "quarter_circle", "-o", "out.yaml"]
CLI_CASES = [
    ("--voxels 1000000", [*D, "--voxels", "1000000"], "--voxels: 1000000 is more than the limit of 2000"),
    ("run --voxels 1000000", ["run", "quarter_circle", "--voxels", "1000000", "--out", "r"], "limit of 2000"),
    ("--layers 1000000", [*D, "--layers", "1000000"], "--layers: 1000000 is more than the limit of 1000"),
    ("run --layers 1000000", ["run", "quarter_circle", "--layers", "1000000", "--out", "r"], "limit of 1000"),
    ("--voxel-length-mm 1e-9", [*D, "--voxel-length-mm", "1e-9"], "5e+10 voxels"),
    ("search too large", [*D, "--voxels", "2000", "--layers", "10"], "too large a search"),
    ("--nodes 10^8", [*D, "--nodes", "100000000"], "--nodes: 100000000 is more than the limit"),
    ("evaluate --nodes 10^8", ["evaluate", "good.yaml", "--nodes", "100000000"], "--nodes"),
    ("--population 10^8", [*D, "--population", "100000000"], "--population"),
    ("--generations 10^9", [*D, "--generations", "1000000000"], "--generations"),
    ("10^6-voxel design: evaluate", ["evaluate", "million.yaml"], "a design file may be at most 1 MB"),
    ("10^6-voxel design: compile", ["compile", "million.yaml", "-p", "simulated", "-o", "m.gcode"], "at most 1 MB"),
    ("10^6-voxel design: check", ["check", "million.yaml", "-p", "simulated"], "at most 1 MB"),
    ("2001-voxel design", ["evaluate", "over-voxels.yaml"], "2001 voxels: voxfab compiles at most 2000"),
    ("1001-layer design", ["evaluate", "over-layers.yaml"], "1001 layers: at most 1000"),
    ("padded design file", ["evaluate", "padded.yaml"], "padded.yaml: 1 MB"),
    ("design file from /dev/zero", ["evaluate", "/dev/zero"], "not a regular file (a character device)"),
    ("design file from a FIFO", ["evaluate", "fifo-design.yaml"], "not a regular file (a FIFO)"),
    ("curve from /dev/zero", ["design", "/dev/zero", "-o", "o.yaml"], "/dev/zero: not a regular file"),
    ("curve from a FIFO", ["design", "fifo-curve.csv", "-o", "o.yaml"], "fifo-curve.csv: not a regular file (a FIFO)"),
    ("curve of 2.4 MB", ["design", "huge.csv", "-o", "o.yaml"], "a target curve file may be at most 1 MB"),
    ("curve of 40,000 points", ["design", "many.csv", "-o", "o.yaml"], "may have at most 10,000"),
    ("YAML curve of 40,000 points", ["design", "many.yaml", "-o", "o.yaml"], "may have at most 10,000"),
    ("profile from /dev/zero", ["compile", "good.yaml", "-p", "/dev/zero", "-o", "o.gcode"], "not a regular file"),
    ("profile from a FIFO", ["profiles", "validate", "fifo-profile.yaml"], "not a regular file (a FIFO)"),
    ("padded profile", ["profiles", "validate", "padded-profile.yaml"], "a profile file may be at most 256 KB"),
    ("journal from /dev/zero", ["resume", "/dev/zero", "-y"], "not a regular file"),
    ("journal from a FIFO", ["resume", "fifo-journal.jsonl", "-y"], "not a regular file (a FIFO), not a journal"),
]


@pytest.mark.parametrize("argv,needle", [c[1:] for c in CLI_CASES], ids=[c[0] for c in CLI_CASES])
def test_huge_input_refused_fast(work, monkeypatch, capsys, argv, needle, request):
    monkeypatch.chdir(work)
    fifos = [work / a for a in argv if a.startswith("fifo-")]
    elapsed, result = _timed(lambda: main(argv), fifos)
    _one_line(capsys, result, needle)
    FIGURES[request.node.callspec.id] = elapsed
    print(f"\n{request.node.callspec.id}: refused in {elapsed * 1e3:.1f} ms")
    assert elapsed < BOUND_S
    assert not (work / "out.yaml").exists() and not (work / "r").exists()


LIBRARY_CASES = [
    ("load_curve /dev/zero", lambda d: load_curve("/dev/zero"), TargetError, "not a regular file"),
    ("load_curve FIFO", lambda d: load_curve(d / "fifo-curve.csv"), TargetError, "a FIFO"),
    ("resolve_target FIFO", lambda d: resolve_target(str(d / "fifo-curve.csv"), 50.0), TargetError, "a FIFO"),
    ("load_design FIFO", lambda d: load_design(d / "fifo-design.yaml"), DesignFileError, "a FIFO"),
    ("load_design 10^6 voxels", lambda d: load_design(d / "million.yaml"), DesignFileError, "at most 1 MB"),
    ("load_profile FIFO", lambda d: load_profile(str(d / "fifo-profile.yaml")), BadInput, "a FIFO"),
    ("load_program FIFO", lambda d: load_program(d / "fifo-field.yaml"), FieldProgramError, "a FIFO"),
    ("load_program /dev/zero", lambda d: load_program("/dev/zero"), FieldProgramError, "not a regular file"),
    ("read_program_lines FIFO", lambda d: _read_program(d / "fifo-prog.gcode"), BadInput, "a FIFO"),
]


def _read_program(path: Path):
    from fab.job.prepare import read_program_lines

    return read_program_lines(path)


@pytest.mark.parametrize("call,error,needle", [c[1:] for c in LIBRARY_CASES], ids=[c[0] for c in LIBRARY_CASES])
def test_every_loader_refuses_special_and_huge_files(work, call, error, needle):
    fifos = sorted(work.glob("fifo-*"))
    elapsed, result = _timed(lambda: call(work), fifos)
    assert isinstance(result, error), repr(result)
    assert needle in str(result), str(result)
    assert elapsed < BOUND_S


def test_field_program_size_limit(tmp_path):
    f = tmp_path / "f.yaml"
    f.write_text("#" * (2 * 1024 * 1024))
    with pytest.raises(FieldProgramError, match="a field program may be at most 1 MB"):
        load_program(f)


def test_a_growing_file_is_not_read_past_its_limit(tmp_path):
    """The size is checked again while reading (a file can grow after its stat): /proc files say 0."""
    f = tmp_path / "x"
    f.write_bytes(b"a" * 100)
    assert read_input(f, "x", 100) == b"a" * 100
    with pytest.raises(ValueError, match="at most 99 bytes"):
        read_input(f, "x", 99)
    status = read_input("/proc/self/status", "a status file", 1 << 20)  # st_size 0, content read
    assert b"Name:" in status


@pytest.mark.slow
def test_inputs_at_the_limits_still_load(tmp_path):
    """Positive controls: a 2000-voxel design, a 1000-layer one and a 10,000-point curve load."""
    big = {**GOOD_DESIGN, "beam": {"length_mm": MAX_VOXELS * 0.5, "voxel_length_mm": 0.5, "layers": 2}}
    (tmp_path / "d.yaml").write_text(yaml.safe_dump({**big, "levels": [1] * MAX_VOXELS}))
    assert load_design(tmp_path / "d.yaml").beam.voxels == MAX_VOXELS
    deep = {**GOOD_DESIGN, "beam": {"length_mm": 20, "voxel_length_mm": 5, "layers": MAX_LAYERS}}
    (tmp_path / "l.yaml").write_text(yaml.safe_dump(deep))
    assert load_design(tmp_path / "l.yaml").beam.layers == MAX_LAYERS
    pts = "".join(f"{i * 5e-3:.3f},0\n" for i in range(MAX_CURVE_POINTS))
    (tmp_path / "c.csv").write_text(pts)
    assert len(load_curve(tmp_path / "c.csv")) == MAX_CURVE_POINTS
    assert resolve_target(str(tmp_path / "c.csv"), 50.0).length_mm == pytest.approx(49.995)
