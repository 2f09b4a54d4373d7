"""Design-side bad input QA found: each is one line, exit 2, and nothing written."""

from __future__ import annotations

import os
import stat

import pytest

from design.designfile import DesignFileError, load_design
from design.fileio import write_atomic
from fab.cli import main

GOOD = (
    "beam: {length_mm: 20, voxel_length_mm: 5, layers: 2}\nlevels: [1, 2, -1, 0]\nfield: {magnitude_mT: 50}\n"
)


def test_key_given_twice_is_an_error_naming_it(tmp_path):
    p = tmp_path / "d.yaml"
    p.write_text(GOOD + "levels: [2, 2, 2, 2]\n")
    with pytest.raises(DesignFileError, match="'levels' is given twice"):
        load_design(p)


def test_a_device_is_not_read_forever():
    with pytest.raises(DesignFileError, match="not a regular file"):
        load_design("/dev/zero")


def test_atomic_writes_get_ordinary_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        write_atomic(tmp_path / "x.txt", "hi")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "x.txt").stat().st_mode) == 0o644


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["evaluate", "d.yaml", "--field-mT", "1e308"], "--field-mT"),
        (["evaluate", "d.yaml", "--plot", "shape.jpg"], ".png"),
        (["design", "quarter_circle", "-o", "o.yaml", "--plot", "/proc/x.png"], "--plot /proc/x.png"),
        (["compile", "/dev/zero", "--profile", "simulated", "-o", "z.gcode"], "not a regular file"),
    ],
)
def test_cli_one_line_exit_2_nothing_written(tmp_path, monkeypatch, capsys, argv, needle):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "d.yaml").write_text(GOOD)
    before = set(os.listdir(tmp_path))
    assert main(argv) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and needle in err[0] and err[0].startswith("voxfab: error:")
    assert set(os.listdir(tmp_path)) == before
