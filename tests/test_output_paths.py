"""No output path of any command replaces or writes through a special file (issue 10, item 7).

Every output option of every command is tried against a FIFO and a symlink made here (one to a
regular file, one dangling) and against /dev/null: one line ``voxfab: error: ...`` naming the path,
exit 2, and the special file is as it was (still a FIFO, still the same symlink, its target's bytes
unchanged, nothing created through a dangling link). /dev/null is only ever refused: before a
command is given it, the check itself is asserted to refuse it, so a broken check cannot make a
test (run as root here) replace the machine's /dev/null.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest
import yaml

from design.fileio import OutputPathError, check_output_path, open_append, write_atomic
from fab.cli import main

GOOD_DESIGN = {
    "schema_version": 1,
    "name": "op-beam",
    "beam": {"length_mm": 20, "voxel_length_mm": 5, "layers": 2},
    "levels": [2, 1, -1, 0],
    "field": {"magnitude_mT": 40, "angle_deg": 90},
}
TARGET_BYTES = b"the symlink's target: must stay exactly this\n"

# (name, argv with {OUT} where the output path goes, the suffix that output needs)
OPTIONS = [
    ("design -o", ["design", "dog_front", "--voxels", "2", "-o", "{OUT}"], ".yaml"),
    ("design --plot", ["design", "dog_front", "--voxels", "2", "-o", "d2.yaml", "--plot", "{OUT}"], ".png"),
    (
        "design --history-plot",
        ["design", "dog_front", "--voxels", "2", "-o", "d2.yaml", "--history-plot", "{OUT}"],
        ".png",
    ),
    ("evaluate --plot", ["evaluate", "good.yaml", "--plot", "{OUT}"], ".png"),
    ("compile -o", ["compile", "good.yaml", "-p", "simulated", "-o", "{OUT}"], ".gcode"),
    (
        "compile --plot",
        ["compile", "good.yaml", "-p", "simulated", "-o", "c.gcode", "--plot", "{OUT}"],
        ".png",
    ),
    ("estimate --report html", ["estimate", "good.yaml", "-p", "simulated", "--report", "{OUT}"], ".html"),
    ("estimate --report md", ["estimate", "good.yaml", "-p", "simulated", "--report", "{OUT}"], ".md"),
    ("print --program", ["print", "good.yaml", "-y", "--program", "{OUT}"], ".gcode"),
    ("print --journal", ["print", "good.yaml", "-y", "--program", "p.gcode", "--journal", "{OUT}"], ".jsonl"),
    ("print --log", ["print", "good.yaml", "-y", "--program", "p.gcode", "--log", "{OUT}"], ".log"),
    ("resume --log", ["resume", "some.journal.jsonl", "-y", "--log", "{OUT}"], ".log"),
    ("run --out", ["run", "dog_front", "--voxels", "2", "--out", "{OUT}"], ""),
]
# outputs a command writes without an option naming them: (name, argv, the file made special)
DEFAULT_OUTPUTS = [
    pytest.param(["print", "good.yaml", "-y"], "good.gcode", id="print: PROGRAM (design.gcode)"),
    pytest.param(
        ["print", "good.yaml", "-y", "--program", "p.gcode"], "p.gcode.log", id="print: PROGRAM.log"
    ),
    pytest.param(
        ["print", "good.yaml", "-y", "--program", "p.gcode"], "p.gcode.journal.jsonl", id="print: the journal"
    ),
    pytest.param(
        ["print", "good.yaml", "-y", "--program", "p.gcode"],
        "p.gcode.journal.jsonl.plate",
        id="print: plate log",
    ),
    pytest.param(  # refused once the estimate is made (the charts' names come with the report)
        ["estimate", "good.yaml", "-p", "simulated", "--report", "r.md"],
        "r_per_layer.png",
        id="estimate --report md: its chart",
        marks=pytest.mark.slow,
    ),  # fmt: skip
    *(
        pytest.param(
            ["run", "dog_front", "--voxels", "2", "--out", "runout"], f"runout/{n}", id=f"run: out/{n}"
        )
        for n in ("design.yaml", "print.log", "report.html")
    ),
]
# the FIFO (the one that would block) in the quick set; the symlinks with the slow tests (0.1 s a call)
KINDS = (
    "fifo",
    pytest.param("symlink", marks=pytest.mark.slow),
    pytest.param("dangling-symlink", marks=pytest.mark.slow),
)


def _make(kind: str, path: Path) -> dict:
    """Make the special file ``kind`` at ``path``; returns what must still hold afterwards."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if kind == "fifo":
        os.mkfifo(path)
        return {}
    target = path.parent / f"target-of-{path.name}"
    if kind == "symlink":
        target.write_bytes(TARGET_BYTES)
    os.symlink(target, path)
    return {"target": target}


def _unchanged(kind: str, path: Path, info: dict) -> None:
    st = os.lstat(path)
    if kind == "fifo":
        assert stat.S_ISFIFO(st.st_mode), f"{path} is no longer a FIFO"
        return
    assert stat.S_ISLNK(st.st_mode), f"{path} is no longer a symlink"
    assert os.readlink(path) == str(info["target"])
    if kind == "symlink":
        assert info["target"].read_bytes() == TARGET_BYTES
    else:
        assert not info["target"].exists(), "a file was created through the dangling symlink"


def _setup(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "good.yaml").write_text(yaml.safe_dump(GOOD_DESIGN))


def _one_line(code: int, err: str, out: str, needle: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2, err
    assert "Traceback" not in err + out
    assert len(lines) == 1 and lines[0].startswith("voxfab: error: "), err
    assert needle in lines[0], lines[0]
    return lines[0]


def _stray(tmp_path: Path) -> list[str]:
    """Temp files or outputs a refused command left behind."""
    return sorted(
        str(p.relative_to(tmp_path))
        for p in tmp_path.rglob("*")
        if p.name.endswith(".tmp")
        or p.suffix in (".gcode", ".png", ".html")
        and not p.name.startswith("target-of-")
    )


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("argv,suffix", [o[1:] for o in OPTIONS], ids=[o[0] for o in OPTIONS])
def test_every_output_option_refuses_a_special_file(tmp_path, monkeypatch, capsys, argv, suffix, kind):
    _setup(tmp_path, monkeypatch)
    out = tmp_path / f"special{suffix}"
    info = _make(kind, out)
    before = _stray(tmp_path)
    code = main([a.replace("{OUT}", str(out)) for a in argv])
    o, err = capsys.readouterr()
    line = _one_line(code, err, o, str(out))
    want = "FIFO" if kind == "fifo" else "symlink"
    if argv[0] != "run":  # run --out is a folder: "exists and is not a directory"
        assert want in line, line
    _unchanged(kind, out, info)
    assert _stray(tmp_path) == before


@pytest.mark.parametrize("kind", ("fifo", "symlink"))
@pytest.mark.slow
@pytest.mark.parametrize("argv,name", DEFAULT_OUTPUTS)
def test_default_output_paths_refuse_a_special_file(tmp_path, monkeypatch, capsys, argv, name, kind):
    """The files a command names itself (PROGRAM.log, the journal, a report's charts, run's folder)."""
    _setup(tmp_path, monkeypatch)
    out = tmp_path / name
    info = _make(kind, out)
    code = main(argv)
    o, err = capsys.readouterr()
    line = _one_line(code, err, o, name)
    assert ("FIFO" if kind == "fifo" else "symlink") in line, line
    _unchanged(kind, out, info)


def test_dev_null_is_refused_by_the_check_itself():
    with pytest.raises(OutputPathError, match="character device"):
        check_output_path("/dev/null", "-o")
    with pytest.raises(OutputPathError, match="character device"):
        write_atomic("/dev/null", "x")  # refused before any temp file is made in /dev
    with pytest.raises(OutputPathError, match="character device"):
        open_append("/dev/null")


DEV_NULL_OPTIONS = [o for o in OPTIONS if o[0] != "run --out"]


@pytest.mark.slow
@pytest.mark.parametrize("argv", [o[1] for o in DEV_NULL_OPTIONS], ids=[o[0] for o in DEV_NULL_OPTIONS])
def test_every_output_option_refuses_dev_null(tmp_path, monkeypatch, capsys, argv):
    """Only the refusal is checked: the check is first asserted to refuse, so nothing can write."""
    with pytest.raises(OutputPathError):
        check_output_path("/dev/null", "-o")
    _setup(tmp_path, monkeypatch)
    code = main([a.replace("{OUT}", "/dev/null") for a in argv])
    o, err = capsys.readouterr()
    _one_line(code, err, o, "/dev/null")
    assert stat.S_ISCHR(os.lstat("/dev/null").st_mode)
    assert not list(Path("/dev").glob(".null.*.tmp"))


@pytest.mark.slow
def test_run_out_dev_null(tmp_path, monkeypatch, capsys):
    """run --out names a folder: a device there is refused as not a folder."""
    with pytest.raises(OutputPathError):
        check_output_path("/dev/null", "-o")
    _setup(tmp_path, monkeypatch)
    code = main(["run", "dog_front", "--voxels", "2", "--out", "/dev/null"])
    o, err = capsys.readouterr()
    _one_line(code, err, o, "/dev/null")
    assert stat.S_ISCHR(os.lstat("/dev/null").st_mode)


def test_regular_files_are_still_replaced_and_appended(tmp_path):
    """The positive control: an existing regular file is replaced (atomically) or appended to."""
    p = tmp_path / "x.txt"
    p.write_text("old")
    check_output_path(p, "-o")
    write_atomic(p, "new")
    assert p.read_text() == "new"
    with open_append(p) as fh:
        fh.write("+more")
    assert p.read_text() == "new+more"
    assert stat.S_ISREG(os.lstat(p).st_mode)


def test_a_symlinked_folder_is_still_a_folder(tmp_path):
    """Only the output file itself may not be special: a folder reached through a symlink is fine."""
    real = tmp_path / "real"
    real.mkdir()
    (tmp_path / "via").symlink_to(real)
    check_output_path(tmp_path / "via" / "x.gcode", "-o")
    write_atomic(tmp_path / "via" / "x.gcode", "G0\n")
    assert (real / "x.gcode").read_text() == "G0\n"
