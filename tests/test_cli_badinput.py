"""A hostile or careless operator at every `voxfab` command: one error line, the documented exit code.

Every case runs through ``fab.cli.main`` and must print exactly one line ``voxfab: error: ...`` that
names the file, field or value at fault, exit with the README's code (2 bad input, 3 printer I/O,
1 failed checks), print no traceback and leave no new file behind. Positive controls prove that the
same command on good input succeeds, so a case fails because of its bad input and not a broken setup.
A few cases run as real subprocesses, to prove that no traceback reaches the terminal at all.
"""

from __future__ import annotations

import copy
import os
import pty
import random
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import yaml

from fab.cli import main
from fab.profiles import PROFILE_DIR

GOOD_DESIGN = {
    "schema_version": 1,
    "name": "qa-beam",
    "beam": {"length_mm": 20, "voxel_length_mm": 5, "layers": 2},
    "levels": [2, 1, -1, 0],
    "field": {"magnitude_mT": 40, "angle_deg": 90},
}
SIM = yaml.safe_load((PROFILE_DIR / "simulated.yaml").read_text())
MARLIN = yaml.safe_load((PROFILE_DIR / "marlin-pneumatic.yaml").read_text())
A3200 = yaml.safe_load((PROFILE_DIR / "aerotech-a3200-dual.yaml").read_text())


def _set(data: dict, dotted: str, value):
    """A deep copy of ``data`` with the dotted key (list indices as numbers) set to ``value``."""
    out = copy.deepcopy(data)
    cur = out
    keys = dotted.split(".")
    for k in keys[:-1]:
        cur = cur[int(k)] if isinstance(cur, list) else cur[k]
    if isinstance(cur, list):
        cur[int(keys[-1])] = value
    else:
        cur[keys[-1]] = value
    return out


# Profile mutations: (dotted key, bad value, text the message must contain).
PROFILE_MUTATIONS = [
    ("motion.x.max_speed_mm_s", -1.0, "max_speed_mm_s"),
    ("motion.x.max_speed_mm_s", "fast", "motion.x.max_speed_mm_s"),
    ("motion.x.max_speed_mm_s", float("nan"), "finite"),
    ("motion.x.max_speed_mm_s", float("inf"), "finite"),
    ("motion.x.max_speed_mm_s", 1e308, "implausibly large"),
    ("motion.max_accel_mm_s2", 0.0, "max_accel_mm_s2"),
    ("motion.junction", "foo", "motion.junction"),
    ("motion.command_overhead_s", -1.0, "command_overhead_s"),
    ("process.filament_width_mm", 0.0, "filament_width_mm"),
    ("process.filament_width_mm", 1e-6, "filament_width_mm"),  # hung the compiler (4.8e6 rows)
    ("process.filament_width_mm", 1e300, "filament_width_mm"),  # crashed the coverage check (GEOS)
    ("process.layer_height_mm", -1.0, "layer_height_mm"),
    ("process.print_speed_mm_s", 0.0, "print_speed_mm_s"),
    ("process.z_speed_mm_s", -1.0, "z_speed_mm_s"),
    ("process.lift_height_mm", -1.0, "lift_height_mm"),
    ("process.start_dwell_s", -1.0, "start_dwell_s"),
    ("process.start_dwell_s", 1e300, "start_dwell_s"),
    ("process.max_layers", 0, "max_layers"),
    ("process.max_layers", 10**30, "max_layers"),
    ("process.plate_origin_mm", [1.0], "process.plate_origin_mm"),
    ("process.plate_origin_mm", [1e308, 1e308], "plate_origin_mm"),
    ("dialect.decimals", 99, "decimals"),
    ("dialect.pause", "M0", "pause"),
    ("tools", [], "tools"),
    ("tools.0.offset_mm", [0.0, 0.0], "tools[0].offset_mm"),
    ("tools.0.ink", "nope", "nope"),
    ("tools.0.nozzle.inner_diameter_mm", 10.0, "inner_diameter_mm"),
    ("inks.magnetic.direction_sign", 0, "direction_sign"),
    ("inks.magnetic.m_density_kA_m", -1.0, "m_density_kA_m"),
    ("connection.kind", "usb", "connection.kind"),
    ("connection.baudrate", 0, "baudrate"),
    ("connection.timeout_s", 0.0, "timeout_s"),
    ("connection.rx_buffer_bytes", 1, "rx_buffer_bytes"),
    ("connection.resend_limit", -1, "resend_limit"),
    ("name", "", "name"),
    ("name", "two\nlines", "one line"),
    ("description", "two\nlines", "one line"),
]

DESIGN_MUTATIONS = [
    ("beam.length_mm", 0, "length_mm"),
    ("beam.length_mm", -20, "length_mm"),
    ("beam.length_mm", float("nan"), "finite"),
    ("beam.length_mm", float("inf"), "finite"),
    ("beam.length_mm", "20", "beam.length_mm"),
    ("beam.voxel_length_mm", 3, "whole number of voxels"),
    ("beam.layers", 0, "layers"),
    ("beam.layers", 2.0, "beam.layers"),
    ("beam.layers", 9, "max_layers"),
    ("beam.width_mm", 1000, "does not fit"),
    ("beam.layer_height_mm", 10, "layer_height_mm"),
    ("levels", [2, 1], "levels"),
    ("levels", [2, 1, -1, 5], "levels[3]"),
    ("levels", [2, 1, -1, 0.5], "levels[3]"),
    ("levels", "abc", "levels"),
    ("field.magnitude_mT", -1, "magnitude_mT"),
    ("schema_version", 2, "schema_version"),
    ("name", "a\nb", "one line of printable text"),
    ("name", "nul\x00", "one line of printable text"),
]


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    """A folder of good and hostile files; cases name them relative to it."""
    d = tmp_path_factory.mktemp("badinput")
    (d / "good.yaml").write_text(yaml.safe_dump(GOOD_DESIGN))
    (d / "prof.yaml").write_text(yaml.safe_dump(SIM))
    (d / "dsn.gcode").write_text(yaml.safe_dump(GOOD_DESIGN))  # a design file with a program's name
    (d / "adir").mkdir()
    (d / "adir.md").mkdir()
    fine = {**GOOD_DESIGN, "beam": {"length_mm": 20.01, "voxel_length_mm": 0.01, "layers": 3}}  # 2001 voxels
    (d / "fine.yaml").write_text(yaml.safe_dump({**fine, "levels": [i % 7 - 3 for i in range(2001)]}))
    sim_text = (PROFILE_DIR / "simulated.yaml").read_text()
    assert sim_text.count("  print_speed_mm_s: 5.0\n") == 1
    (d / "dup.yaml").write_text(
        sim_text.replace("  print_speed_mm_s: 5.0\n", "  print_speed_mm_s: 5.0\n" * 2)
    )
    (d / "unhashable.yaml").write_text("name: x\n[1, 2]: 3\n")
    (d / "empty.yaml").write_text("")
    (d / "empty.gcode").write_text("")
    rnd = random.Random(1)
    (d / "binary.yaml").write_bytes(bytes(rnd.randrange(256) for _ in range(300)))
    (d / "binary.gcode").write_bytes(bytes(rnd.randrange(256) for _ in range(300)))
    (d / "list.yaml").write_text("- 1\n- 2\n")
    (d / "bad.yaml").write_text("foo: [\n")
    (d / "file").write_text("hello\n")
    os.mkfifo(d / "fifo.gcode")  # reading it would block forever
    for i, (key, value, _) in enumerate(PROFILE_MUTATIONS):
        (d / f"p{i}.yaml").write_text(yaml.safe_dump(_set(SIM, key, value)))
    for i, (key, value, _) in enumerate(DESIGN_MUTATIONS):
        (d / f"d{i}.yaml").write_text(yaml.safe_dump(_set(GOOD_DESIGN, key, value)))
    fast = _set(_set(MARLIN, "connection.timeout_s", 0.2), "connection.port", None)
    (d / "marlin-fast.yaml").write_text(yaml.safe_dump(fast))
    (d / "a3200-fast.yaml").write_text(yaml.safe_dump(_set(A3200, "connection.timeout_s", 0.2)))
    # a real program and damaged copies of it
    cwd = os.getcwd()
    os.chdir(d)
    try:
        assert main(["compile", "good.yaml", "-p", "simulated", "-o", "good.gcode"]) == 0
    finally:
        os.chdir(cwd)
    lines = (d / "good.gcode").read_text().splitlines()
    (d / "trunc.gcode").write_text("\n".join(lines[: len(lines) // 2]) + "\n")
    (d / "edited.gcode").write_text("\n".join(lines[:-1] + ["G1 X999"]) + "\n")
    (d / "hdronly.gcode").write_text("\n".join(lines[:10]) + "\n")
    return d


def _tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def _run(work: Path, argv: list[str], capsys, monkeypatch) -> tuple[int, str, str, set[str]]:
    monkeypatch.chdir(work)
    capsys.readouterr()
    before = _tree(work)
    code = main(argv)
    out, err = capsys.readouterr()
    new = _tree(work) - before
    for p in sorted(new, reverse=True):  # leave the shared folder as it was for the next case
        q = work / p
        q.rmdir() if q.is_dir() else q.unlink()
    return code, out, err, new


def _assert_one_line(code, err, out, new, want_code, want_text):
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == want_code, err
    assert "Traceback" not in err + out
    assert len(lines) == 1, err
    assert lines[0].startswith("voxfab: error: "), lines[0]
    assert want_text.lower() in lines[0].lower(), lines[0]
    assert not new, f"left files behind: {new}"


# --------------------------------------------------------------------------- positive controls


@pytest.mark.slow
def test_good_input_succeeds_for_every_command(work, capsys, monkeypatch):
    """The same commands on good input exit 0 (so the failures below are the bad input's doing)."""
    ok = [
        ["compile", "good.yaml", "-p", "prof.yaml", "-o", "o.gcode", "--plot", "o.png"],
        ["check", "good.yaml", "-p", "simulated"],
        ["check", "good.gcode", "-p", "simulated", "--design", "good.yaml"],
        ["estimate", "good.yaml", "-p", "simulated", "--resample-voxel-length", "5,10", "--report", "r.md"],
        ["estimate", "good.gcode", "-p", "simulated"],
        ["profiles", "validate", "prof.yaml"],
        ["profiles", "show", "prof.yaml", "--json"],
        ["print", "good.yaml", "-y", "--program", "pp.gcode", "--json"],
    ]
    for argv in ok:
        code, out, err, new = _run(work, argv, capsys, monkeypatch)
        assert code == 0, (argv, err)
        assert "Traceback" not in err
    code, _, _, new = _run(work, ok[0], capsys, monkeypatch)
    assert new == {"o.gcode", "o.png"}


# --------------------------------------------------------------------------- the table

PROFILE_FILE_CASES = [
    ("missing.yaml", "missing.yaml"),
    ("adir", "adir"),
    ("empty.yaml", "empty.yaml"),
    ("binary.yaml", "binary.yaml"),
    ("list.yaml", "list.yaml"),
    ("bad.yaml", "not valid YAML"),
    ("good.yaml", "good.yaml"),  # a design file given as the profile
    ("nosuchname", "unknown profile 'nosuchname'"),
    ("file", "file"),
    ("", "profile"),
]

CASES: list[tuple[str, list[str], int, str]] = []
for i, (key, value, text) in enumerate(PROFILE_MUTATIONS):
    CASES.append((f"validate-{key}={value!r}", ["profiles", "validate", f"p{i}.yaml"], 2, text))
for prof, text in PROFILE_FILE_CASES:
    for cmd in (
        ["profiles", "validate", prof],
        ["profiles", "show", prof],
        ["compile", "good.yaml", "-p", prof, "-o", "o.gcode"],
        ["check", "good.yaml", "-p", prof],
        ["estimate", "good.yaml", "-p", prof],
        ["print", "good.yaml", "-y", "-p", prof],
        ["simulator", "serve", "-p", prof],
    ):
        if prof == "" and cmd[0] == "print":
            continue  # a known gap, below
        CASES.append((f"{cmd[0]}-{cmd[1]}-profile={prof!r}", cmd, 2, text))
for i, (key, value, text) in enumerate(DESIGN_MUTATIONS):
    for cmd in ("compile", "check"):  # estimate loads designs through the same load_job as check
        extra = ["-o", "o.gcode"] if cmd == "compile" else []
        CASES.append((f"{cmd}-{key}={value!r}", [cmd, f"d{i}.yaml", "-p", "simulated", *extra], 2, text))
DESIGN_FILE_CASES = [
    ("missing.yaml", "missing.yaml"),
    ("adir", "adir"),
    ("empty.yaml", "empty.yaml"),
    ("binary.yaml", "binary.yaml"),
    ("list.yaml", "list.yaml"),
    ("bad.yaml", "not valid YAML"),
    ("prof.yaml", "prof.yaml"),  # a profile given as the design
    ("binary.gcode", "binary.gcode"),
    ("empty.gcode", "empty.gcode"),
    ("trunc.gcode", "trunc.gcode"),
    ("edited.gcode", "edited.gcode"),
    ("hdronly.gcode", "hdronly.gcode"),
    ("missing.gcode", "missing.gcode"),
]
for path, text in DESIGN_FILE_CASES:
    cmds = [["check", path, "-p", "simulated"], ["estimate", path, "-p", "simulated"], ["print", path, "-y"]]
    if path.endswith(".yaml"):
        cmds.append(["compile", path, "-p", "simulated", "-o", "o.gcode"])
    for cmd in cmds:
        CASES.append((f"{cmd[0]}-input={path}", cmd, 2, text))
C = ["compile", "good.yaml", "-p", "simulated"]
E = ["estimate", "good.yaml", "-p", "simulated"]
CASES += [
    ("compile-out-proc", [*C, "-o", "/proc/x.gcode"], 2, "/proc/x.gcode"),
    ("compile-out-inside-file", [*C, "-o", "file/x.gcode"], 2, "file/x.gcode"),
    ("compile-out-dir", [*C, "-o", "adir"], 2, "adir"),
    ("compile-out-wrong-dialect", [*C, "-o", "x.pgm"], 2, ".pgm"),
    ("compile-out-is-the-design", [*C, "-o", "good.yaml"], 2, "good.yaml"),
    (
        "compile-out-is-its-input",
        ["compile", "dsn.gcode", "-p", "simulated", "-o", "./dsn.gcode"],
        2,
        "an input",
    ),
    (
        "compile-out-is-the-profile",
        ["compile", "good.yaml", "-p", "prof.yaml", "-o", "./prof.yaml"],
        2,
        "prof.yaml",
    ),
    ("compile-plot-is-the-design", [*C, "-o", "o.gcode", "--plot", "good.yaml"], 2, "good.yaml"),
    ("compile-plot-proc", [*C, "-o", "o.gcode", "--plot", "/proc/x.png"], 2, "/proc/x.png"),
    ("compile-plot-inside-file", [*C, "-o", "o.gcode", "--plot", "file/x.png"], 2, "file/x.png"),
    ("compile-plot-dir", [*C, "-o", "o.gcode", "--plot", "adir"], 2, "adir"),
    ("compile-plot-jpg", [*C, "-o", "o.gcode", "--plot", "x.jpg"], 2, "x.jpg"),
    ("compile-policy", [*C, "-o", "o.gcode", "--policy", "foo"], 2, "'foo'"),
    (
        "compile-aerobasic-to-gcode",
        ["compile", "good.yaml", "-p", "aerotech-a3200-dual", "-o", "o.gcode"],
        2,
        ".gcode",
    ),
    ("compile-no-design", ["compile", "-p", "simulated", "-o", "o.gcode"], 2, "designs"),
    ("compile-no-out", ["compile", "good.yaml", "-p", "simulated"], 2, "--out"),
    ("compile-unknown-option", [*C, "-o", "o.gcode", "--bogus"], 2, "--bogus"),
    ("check-policy-program", ["check", "good.gcode", "-p", "simulated", "--policy", "foo"], 2, "'foo'"),
    ("estimate-policy-program", ["estimate", "good.gcode", "-p", "simulated", "--policy", "foo"], 2, "'foo'"),
    ("check-program-other-profile", ["check", "good.gcode", "-p", "marlin-pneumatic"], 2, "good.gcode"),
    ("check-program-other-dialect", ["check", "good.gcode", "-p", "aerotech-a3200-dual"], 2, "good.gcode"),
    (
        "check-two-programs",
        ["check", "good.gcode", "good.gcode", "-p", "simulated"],
        2,
        "exactly one program",
    ),
    ("check-mix", ["check", "good.gcode", "good.yaml", "-p", "simulated"], 2, "not a mix"),
    (
        "check-design-missing",
        ["check", "good.gcode", "-p", "simulated", "--design", "nope.yaml"],
        2,
        "nope.yaml",
    ),
    (
        "check-design-binary",
        ["check", "good.gcode", "-p", "simulated", "--design", "binary.yaml"],
        2,
        "binary.yaml",
    ),
    (
        "check-design-is-profile",
        ["check", "good.gcode", "-p", "simulated", "--design", "prof.yaml"],
        2,
        "prof.yaml",
    ),
    (
        "check-design-for-design",
        ["check", "good.yaml", "-p", "simulated", "--design", "good.yaml"],
        2,
        "--design",
    ),
    ("estimate-report-proc", [*E, "--report", "/proc/x.html"], 2, "/proc/x.html"),
    ("estimate-report-inside-file", [*E, "--report", "file/x.html"], 2, "file/x.html"),
    ("estimate-report-dir", [*E, "--report", "adir"], 2, "adir"),
    ("compile-2001-voxels", ["compile", "fine.yaml", "-p", "simulated", "-o", "o.gcode"], 2, "at most 2000"),
    ("check-2001-voxels", ["check", "fine.yaml", "-p", "simulated"], 2, "2001 voxels"),
    ("validate-duplicate-key", ["profiles", "validate", "dup.yaml"], 2, "'print_speed_mm_s' is given twice"),
    ("validate-unhashable-key", ["profiles", "validate", "unhashable.yaml"], 2, "not valid YAML"),
    ("estimate-report-md-dir", [*E, "--report", "adir.md"], 2, "adir.md"),  # left its PNG charts behind
    ("estimate-report-pdf", [*E, "--report", "x.pdf"], 2, "x.pdf"),
    (
        "estimate-sweep-program",
        ["estimate", "good.gcode", "-p", "simulated", "--resample-voxel-length", "5"],
        2,
        "one design",
    ),
    ("validate-dev-zero", ["profiles", "validate", "/dev/zero"], 2, "not a regular file"),
    (
        "compile-profile-dev-zero",
        ["compile", "good.yaml", "-o", "o.gcode", "-p", "/dev/zero"],
        2,
        "not a regular",
    ),
    ("check-dev-zero", ["check", "/dev/zero", "-p", "simulated"], 2, "not a regular file"),
    ("estimate-fifo", ["estimate", "fifo.gcode", "-p", "simulated"], 2, "not a regular file"),
    (
        "estimate-sweep-two",
        ["estimate", "good.yaml", "good.yaml", "-p", "simulated", "--resample-voxel-length", "5"],
        2,
        "one design",
    ),
]
for v, text in [
    ("a,b", "'a'"),
    ("", "''"),
    (",", "''"),
    ("0", "'0'"),
    ("-1", "'-1'"),
    ("nan", "'nan'"),
    ("inf", "'inf'"),
    ("1e308", "does not divide"),
    ("3", "does not divide"),
    ("1e-9", "at most"),  # 2e10 voxels: hung the sweep
    ("5,,10", "''"),
    ("1;2", "'1;2'"),
]:
    CASES.append((f"estimate-sweep={v!r}", [*E, "--resample-voxel-length", v], 2, text))
S = ["simulator", "serve", "-p", "simulated"]
CASES += [
    ("serve-kind", [*S, "--kind", "foo"], 2, "'foo'"),
    ("serve-faults-garbage", [*S, "--faults", "garbage"], 2, "'garbage'"),
    ("serve-faults-rate", [*S, "--faults", "resend=2"], 2, "resend"),
    ("serve-faults-nan", [*S, "--faults", "resend=nan"], 2, "resend"),
    ("serve-faults-text", [*S, "--faults", "resend=abc"], 2, "'abc'"),
    ("serve-faults-negative-line", [*S, "--faults", "reset_at_line=-5"], 2, "reset_at_line"),
    (
        "serve-faults-a3200",
        ["simulator", "serve", "-p", "aerotech-a3200-dual", "--faults", "garbage"],
        2,
        "'garbage'",
    ),
    ("serve-faults-ultimus", [*S, "--kind", "ultimus", "--faults", "garbage"], 2, "'garbage'"),
    ("serve-time-scale-negative", [*S, "--time-scale", "-1"], 2, "--time-scale"),
    ("serve-time-scale-nan", [*S, "--time-scale", "nan"], 2, "--time-scale"),
    ("serve-time-scale-inf", [*S, "--time-scale", "inf"], 2, "--time-scale"),
    ("serve-transport", [*S, "--transport", "usb"], 2, "'usb'"),
    ("serve-marlin-tcp", [*S, "--transport", "tcp"], 2, "pty"),
    (
        "serve-tcp-port-text",
        [*S, "--kind", "a3200", "--transport", "tcp", "--tcp-port", "abc"],
        2,
        "--tcp-port",
    ),
    ("ports-unknown-option", ["ports", "--bogus"], 2, "--bogus"),
    ("profiles-unknown-command", ["profiles", "bogus"], 2, "bogus"),
    ("unknown-command", ["frobnicate"], 2, "frobnicate"),
]
P = ["print", "good.yaml", "-y"]
CASES += [
    ("print-policy", [*P, "--policy", "foo"], 2, "foo"),
    ("print-realtime-text", [*P, "--realtime", "abc"], 2, "--realtime"),
    ("print-nothing", ["print", "-y"], 2, "design"),
    ("print-resume-missing", ["print", "--resume", "missing.jsonl", "-y"], 2, "missing.jsonl"),
    ("print-resume-binary", ["print", "--resume", "binary.yaml", "-y"], 2, "binary.yaml"),
    ("print-resume-dir", ["print", "--resume", "adir", "-y"], 2, "adir"),
    ("print-resume-empty", ["print", "--resume", "empty.gcode", "-y"], 2, "empty.gcode"),
    ("print-program-proc", [*P, "--program", "/proc/x.gcode"], 2, "/proc/x.gcode"),
    ("print-program-inside-file", [*P, "--program", "file/x.gcode"], 2, "file/x.gcode"),
    ("print-program-dir", [*P, "--program", "adir"], 2, "adir"),
    ("print-journal-dir", [*P, "--program", "pp.gcode", "--journal", "adir"], 2, "adir"),
    ("resume-missing", ["resume", "missing.jsonl", "-y"], 2, "missing.jsonl"),
    ("resume-binary", ["resume", "binary.yaml", "-y"], 2, "binary.yaml"),
    ("resume-dir", ["resume", "adir", "-y"], 2, "adir"),
    ("resume-empty", ["resume", "empty.gcode", "-y"], 2, "empty.gcode"),
    ("resume-nothing", ["resume"], 2, "journal"),
]


@pytest.mark.slow
@pytest.mark.parametrize("argv,code,text", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_with_its_exit_code(work, capsys, monkeypatch, argv, code, text):
    got, out, err, new = _run(work, argv, capsys, monkeypatch)
    _assert_one_line(got, err, out, new, code, text)
    assert yaml.safe_load((work / "good.yaml").read_text()) == GOOD_DESIGN  # no input was overwritten
    assert yaml.safe_load((work / "prof.yaml").read_text()) == SIM


def test_yaml_merge_keys_still_load(tmp_path, capsys):
    """'<<: *anchor' followed by an override is not a duplicate key (the strict loader allows it)."""
    text = (PROFILE_DIR / "simulated.yaml").read_text()
    text = text.replace("motion:\n  x: {", "motion:\n  x: &ax {", 1)
    text = text.replace("  y: {min_mm: 0.0, max_mm: 200.0,", "  y: {<<: *ax, min_mm: 0.0, max_mm: 200.0,", 1)
    assert "<<: *ax" in text
    (tmp_path / "merge.yaml").write_text(text)
    assert main(["profiles", "validate", str(tmp_path / "merge.yaml")]) == 0, capsys.readouterr().err


def test_every_table_file_exists(work):
    """The hostile files the table names are really there (a typo would test 'no such file' only)."""
    for name in [
        "adir",
        "empty.yaml",
        "binary.yaml",
        "list.yaml",
        "bad.yaml",
        "file",
        "prof.yaml",
        "good.gcode",
    ]:
        assert (work / name).exists(), name
    assert (work / "good.gcode").read_text().startswith("; ")


# --------------------------------------------------------------------------- print gaps QA found (fixed)

# Each was a real defect in fab/cli/print.py: validated up front now, before anything is written.
KNOWN = [
    (
        "print-faults-garbage-writes-program",
        [*P, "--program", "pp.gcode", "--faults", "garbage"],
        2,
        "garbage",
    ),
    ("print-realtime-negative", [*P, "--program", "pp.gcode", "--realtime", "-1"], 2, "--realtime"),
    ("print-realtime-nan", [*P, "--program", "pp.gcode", "--realtime", "nan"], 2, "--realtime"),
    ("print-log-proc", [*P, "--program", "pp.gcode", "--log", "/proc/x.log"], 2, "--log"),
    ("print-empty-profile-prints-on-simulated", [*P, "--program", "pp.gcode", "-p", ""], 2, "profile"),
]


@pytest.mark.parametrize("argv,code,text", [c[1:] for c in KNOWN], ids=[c[0] for c in KNOWN])
def test_print_gaps_found_by_qa(work, capsys, monkeypatch, argv, code, text):
    got, out, err, new = _run(work, argv, capsys, monkeypatch)
    _assert_one_line(got, err, out, new, code, text)


# --------------------------------------------------------------------------- ports: printer I/O (exit 3)


class _Pty:
    """A pseudo-terminal whose far end answers every write with random bytes, echoes it, or is silent."""

    def __init__(self, garbage: bool, echo: bool = False):
        self.master, self.slave = pty.openpty()
        self.path = os.ttyname(self.slave)
        self.garbage = garbage
        self.echo = echo
        self.rnd = random.Random(7)
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _loop(self) -> None:
        while True:
            try:
                data = os.read(self.master, 4096)
                if self.echo:
                    os.write(self.master, data)
                elif self.garbage:
                    noise = bytes(self.rnd.randrange(256) for _ in range(40))
                    os.write(self.master, noise + b"\n")
            except OSError:
                return

    def close(self) -> None:
        os.close(self.slave)
        os.close(self.master)


@pytest.fixture
def garbage_pty():
    p = _Pty(garbage=True)
    yield p.path
    p.close()


@pytest.fixture
def echo_pty():
    p = _Pty(garbage=False, echo=True)
    yield p.path
    p.close()


@pytest.fixture
def silent_pty():
    p = _Pty(garbage=False)
    yield p.path
    p.close()


def _print_port(profile: str, port: str, program: str) -> list[str]:
    return ["print", "good.yaml", "-y", "-p", profile, "--program", program, "--port", port]


@pytest.mark.parametrize(
    "profile,port,text",
    [
        ("marlin-fast.yaml", "/dev/nonexistent-voxfab", "/dev/nonexistent-voxfab"),
        ("marlin-fast.yaml", "file", "file"),
        ("marlin-fast.yaml", "adir", "adir"),
        ("a3200-fast.yaml", "socket://127.0.0.1:1", "socket://127.0.0.1:1"),
        ("a3200-fast.yaml", "bogus://x", "bogus://x"),
    ],
)
def test_a_port_that_is_no_printer_is_printer_io(work, capsys, monkeypatch, profile, port, text):
    """Exit 3, one line naming the port. The program and its log stay: they record what was tried."""
    prog = "pm.gcode" if profile.startswith("marlin") else "pa.pgm"
    got, out, err, new = _run(work, _print_port(profile, port, prog), capsys, monkeypatch)
    _assert_one_line(got, err, out, set(), 3, text)
    assert new <= {prog, f"{prog}.log", f"{prog}.journal.jsonl", f"{prog}.journal.jsonl.plate"}


@pytest.mark.slow
def test_a_pty_that_answers_garbage_is_not_a_printer(work, capsys, monkeypatch, garbage_pty):
    for profile, prog, text in [
        ("marlin-fast.yaml", "pm.gcode", "not as a Marlin"),
        ("a3200-fast.yaml", "pa.pgm", "not as an A3200"),
    ]:
        got, out, err, _ = _run(work, _print_port(profile, garbage_pty, prog), capsys, monkeypatch)
        _assert_one_line(got, err, out, set(), 3, text)
        assert garbage_pty in err


@pytest.mark.slow
def test_a_pty_that_echoes_every_command_is_not_a_printer(work, capsys, monkeypatch, echo_pty):
    """A loopback cable or a terminal with echo on: the driver hears its own line, not an answer."""
    for profile, prog, text in [
        ("marlin-fast.yaml", "pm.gcode", "no 'ok' to M110; got 'N0 M110 N0*125'"),  # 125: XOR of 'N0 M110 N0'
        ("a3200-fast.yaml", "pa.pgm", "~VERSION"),
    ]:
        got, out, err, _ = _run(work, _print_port(profile, echo_pty, prog), capsys, monkeypatch)
        _assert_one_line(got, err, out, set(), 3, text)


@pytest.mark.slow
def test_a_pty_that_never_answers_times_out(work, capsys, monkeypatch, silent_pty):
    got, out, err, _ = _run(
        work, _print_port("marlin-fast.yaml", silent_pty, "pm.gcode"), capsys, monkeypatch
    )
    _assert_one_line(got, err, out, set(), 3, "no answer")
    assert silent_pty in err


# --------------------------------------------------------------------------- --help and --json


def _commands() -> list[list[str]]:
    return [
        ["run"],
        ["design"],
        ["evaluate"],
        ["compile"],
        ["check"],
        ["estimate"],
        ["ports"],
        ["print"],
        ["resume"],
        ["profiles"],
        ["profiles", "list"],
        ["profiles", "show"],
        ["profiles", "validate"],
        ["simulator"],
        ["simulator", "serve"],
        ["simulate"],
        ["study"],
        ["study", "voxel-length"],
        ["study", "grid"],
        ["study", "pareto"],
        ["calibrate"],
    ]


def test_every_command_in_the_root_help_is_covered(capsys):
    """The list above is every command `voxfab --help` shows (a new command must be added here)."""
    assert main(["--help"]) == 0
    text = capsys.readouterr().out
    shown = {cmd[0] for cmd in _commands()}
    import re

    listed = set(re.findall(r"^│ (\w+)\s{2,}", text, flags=re.M))
    assert listed == shown, listed ^ shown


@pytest.mark.slow
@pytest.mark.parametrize("cmd", _commands(), ids=lambda c: " ".join(c))
def test_every_help_has_an_example_and_result_commands_have_json(cmd, capsys):
    assert main([*cmd, "--help"]) == 0
    text = capsys.readouterr().out
    assert "Example: voxfab " in text, text
    groups = (["profiles"], ["simulator"], ["study"])
    if list(cmd) not in groups:
        assert "--json" in text, f"{' '.join(cmd)} has no --json"


# --------------------------------------------------------------------------- real subprocesses

SUBPROCESS_CASES = [
    (["compile", "binary.yaml", "-p", "simulated", "-o", "o.gcode"], 2, "binary.yaml"),
    (["compile", "good.yaml", "-p", "simulated", "-o", "o.gcode", "--bogus"], 2, "--bogus"),
    (["print", "good.yaml", "-y", "--program", "pp.gcode", "--journal", "/proc/j.jsonl"], 2, "/proc/j.jsonl"),
    (["estimate", "good.yaml", "-p", "simulated", "--resample-voxel-length", "a,b"], 2, "'a'"),
    (["profiles", "validate", "p0.yaml"], 2, "max_speed_mm_s"),
]


@pytest.mark.slow
def test_no_traceback_reaches_the_terminal(work):
    """As the operator runs it: a separate interpreter, stderr as the terminal sees it."""
    here = Path(__file__).resolve().parent.parent
    env = {**os.environ, "PYTHONPATH": str(here), "COLUMNS": "100"}
    before = _tree(work)
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", "from fab.cli import run; run()", *argv],
            cwd=work,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for argv, _, _ in SUBPROCESS_CASES
    ]
    try:
        for proc, (argv, code, text) in zip(procs, SUBPROCESS_CASES):
            out, err = proc.communicate(timeout=60)
            lines = [ln for ln in err.splitlines() if ln.strip()]
            assert proc.returncode == code, (argv, err)
            assert "Traceback" not in out + err, err
            assert len(lines) == 1 and lines[0].startswith("voxfab: error: "), err
            assert text in lines[0], lines[0]
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
    new = _tree(work) - before
    for p in sorted(new, reverse=True):
        (work / p).unlink()
    # known gap (fab/cli/print.py): print writes its program and log before it opens the journal
    assert not (new - {"pp.gcode", "pp.gcode.log"}), new


def test_print_checks_fail_before_anything_is_written(work, capsys, monkeypatch):
    """A print refused for bad options leaves no program, journal or log behind."""
    for argv, text in (
        ([*P, "--program", "pp.gcode", "--dispenser-port", "/dev/ttyX"], "--dispenser-port"),
        ([*P, "--program", "pp.gcode", "--journal", "/proc/j.jsonl"], "--journal"),
    ):
        got, out, err, new = _run(work, argv, capsys, monkeypatch)
        _assert_one_line(got, err, out, new, 2, text)
