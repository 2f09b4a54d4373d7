"""`voxfab check` / `voxfab estimate`: exit codes 0/1/2, JSON shape, report files with real PNGs."""

from __future__ import annotations

import base64
import json
import math
import re

import matplotlib.pyplot as plt
import pytest

from design.designfile import Beam, Design, Field, save_design
from fab.cli import main
from fab.compiler import compile_job
from fab.emit import emit_program, write_program
from fab.profiles import load_profile
from fab.report import PNG_MAGIC
from fab.sweep import resample_levels
from fab.timing import estimate

LEVELS = tuple(int(round(3 * math.cos(math.pi * i / 49))) for i in range(50))


def make_design(tmp_path, levels=LEVELS, lv=1.0, name="beam"):
    d = Design(
        beam=Beam(length_mm=len(levels) * lv, voxel_length_mm=lv, layers=3),
        levels=tuple(levels),
        field=Field(40),
        name=name,
    )
    path = tmp_path / f"{name}.yaml"
    save_design(d, path)
    return d, path


def make_program(tmp_path, d, profile="simulated", name="beam.gcode"):
    prof = load_profile(profile)
    tp = compile_job([d], prof)
    lines = emit_program(tp, prof, design_name=d.name, estimated_time_s=estimate(tp, prof).total_s)
    path = tmp_path / name
    write_program(path, lines)
    return path, lines


def run(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def one_error_line(err):
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("voxfab: error: "), err
    assert "Traceback" not in err
    return lines[0]


# ---------------------------------------------------------------- check


def test_check_design_clean_exit_0_and_json_shape(tmp_path, capsys):
    _, path = make_design(tmp_path)
    code, out, _ = run(capsys, "check", str(path), "--profile", "simulated", "--json")
    assert code == 0
    doc = json.loads(out)
    assert set(doc) == {"input", "kind", "profile", "ok", "counts", "findings"}
    assert doc["ok"] is True and doc["kind"] == "design" and doc["profile"] == "simulated"
    assert doc["counts"]["error"] == 0
    keys = {"kind", "severity", "op_index", "layer", "voxel", "x_mm", "y_mm", "z_mm", "message", "beam"}
    assert doc["findings"] and all(set(f) == keys for f in doc["findings"])
    assert any(f["kind"] == "magnetization" for f in doc["findings"])
    code, out, _ = run(capsys, "check", str(path), "--profile", "simulated")
    assert code == 0 and "0 errors" in out


def test_check_program_with_and_without_design(tmp_path, capsys):
    d, dpath = make_design(tmp_path)
    prog, _ = make_program(tmp_path, d)
    code, out, _ = run(capsys, "check", str(prog), "--profile", "simulated", "--json")
    doc = json.loads(out)
    assert code == 0 and doc["kind"] == "program"
    assert any("audit skipped" in f["message"] for f in doc["findings"])
    code, out, _ = run(capsys, "check", str(prog), "--profile", "simulated", "--design", str(dpath), "--json")
    doc = json.loads(out)
    assert code == 0
    assert any(f["kind"] == "magnetization" and f["severity"] == "info" for f in doc["findings"])


def test_check_finds_errors_exit_1(tmp_path, capsys):
    d, _ = make_design(tmp_path)
    prog, _ = make_program(tmp_path, d)
    wrong = list(LEVELS)
    wrong[7] = -wrong[7]
    _, wpath = make_design(tmp_path, wrong, name="wrong")
    # the program prints LEVELS; audited against a design whose voxel 7 points the other way
    code, out, _ = run(capsys, "check", str(prog), "--profile", "simulated", "--design", str(wpath), "--json")
    assert code == 1
    doc = json.loads(out)
    errs = [f for f in doc["findings"] if f["severity"] == "error"]
    assert doc["ok"] is False and [f["voxel"] for f in errs] == [7] and errs[0]["kind"] == "magnetization"
    code, out, _ = run(capsys, "check", str(prog), "--profile", "simulated", "--design", str(wpath))
    assert code == 1 and "magnetization" in out and "1 errors" in out


@pytest.mark.parametrize("case", ["not_voxfab", "truncated", "other_profile", "missing", "binary"])
def test_check_bad_program_exit_2(tmp_path, capsys, case):
    d, _ = make_design(tmp_path)
    prog, lines = make_program(tmp_path, d)
    profile = "simulated"
    if case == "not_voxfab":
        prog.write_text("G28\nG1 X10 Y10 F600\n")
    elif case == "truncated":
        prog.write_text("\n".join(lines[: len(lines) // 2]) + "\n")
    elif case == "other_profile":
        profile = "marlin-pneumatic"
    elif case == "missing":
        prog = tmp_path / "nope.gcode"
    else:
        prog.write_bytes(b"\xff\xfe\x00\x01binary")
    code, _, err = run(capsys, "check", str(prog), "--profile", profile)
    assert code == 2
    line = one_error_line(err)
    assert str(prog) in line or "profile" in line


@pytest.mark.parametrize(
    "argv",
    [
        ["--profile", "no-such-profile"],
        ["--profile", "simulated", "--policy", "sideways"],
    ],
)
def test_check_bad_options_exit_2(tmp_path, capsys, argv):
    _, path = make_design(tmp_path)
    code, _, err = run(capsys, "check", str(path), *argv)
    assert code == 2
    one_error_line(err)


def test_check_broken_design_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "beam: {length_mm: 10, voxel_length_mm: 3, layers: 3}\nlevels: [1]\nfield: {magnitude_mT: 4}\n"
    )
    code, _, err = run(capsys, "check", str(bad), "--profile", "simulated")
    assert code == 2 and "bad.yaml" in one_error_line(err)


# ---------------------------------------------------------------- estimate


def test_estimate_json_matches_the_estimator(tmp_path, capsys):
    d, path = make_design(tmp_path)
    code, out, _ = run(capsys, "estimate", str(path), "--profile", "simulated", "--json")
    assert code == 0
    doc = json.loads(out)
    prof = load_profile("simulated")
    want = estimate(compile_job([d], prof), prof)
    assert doc["estimate"]["total_s"] == pytest.approx(want.total_s)
    assert set(doc["estimate"]) >= {"total_s", "printing_s", "lifts_s", "by_layer_s", "by_layer_breakdown_s"}
    assert doc["sweep"] is None and doc["report"] == []


def test_estimate_program_equals_design_estimate(tmp_path, capsys):
    d, path = make_design(tmp_path)
    prog, _ = make_program(tmp_path, d)
    _, out_d, _ = run(capsys, "estimate", str(path), "--profile", "simulated", "--json")
    code, out_p, _ = run(capsys, "estimate", str(prog), "--profile", "simulated", "--json")
    assert code == 0
    # the program text carries 4 decimals; the reader starts at the first move's target
    assert json.loads(out_p)["estimate"]["printing_s"] == pytest.approx(
        json.loads(out_d)["estimate"]["printing_s"], rel=1e-3
    )


def _pngs_in_html(text):
    return [base64.b64decode(m) for m in re.findall(r"data:image/png;base64,([A-Za-z0-9+/=]+)", text)]


@pytest.mark.slow
def test_estimate_sweep_html_report(tmp_path, capsys):
    _, path = make_design(tmp_path)
    out_html = tmp_path / "r.html"
    code, out, _ = run(
        capsys,
        "estimate",
        str(path),
        "--profile",
        "simulated",
        "--resample-voxel-length",
        "1,2,5,10",
        "--report",
        str(out_html),
        "--json",
    )
    assert code == 0
    doc = json.loads(out)
    assert [p["voxel_length_mm"] for p in doc["sweep"]] == [1, 2, 5, 10]
    assert [p["voxels"] for p in doc["sweep"]] == [50, 25, 10, 5]
    r = doc["ratio"]
    assert r["paper_ratio"] == 11.0 and r["ratio"] == pytest.approx(
        doc["sweep"][0]["total_s"] / doc["sweep"][-1]["total_s"]
    )
    # voxel by voxel, 1 mm voxels print 10x the filament segments of 10 mm ones
    assert doc["sweep"][0]["naive_filaments"] == 10 * doc["sweep"][-1]["naive_filaments"]
    assert r["naive_ratio"] > r["ratio"] >= 0.9
    text = out_html.read_text()
    pngs = _pngs_in_html(text)
    assert len(pngs) == 2 and all(p.startswith(PNG_MAGIC) for p in pngs)
    assert "11x" in text and "Where the difference comes from" in text
    assert list(tmp_path.glob(".*tmp")) == []


def test_estimate_markdown_report_with_pngs_beside(tmp_path, capsys):
    _, path = make_design(tmp_path)
    md = tmp_path / "out" / "r.md"
    code, out, _ = run(capsys, "estimate", str(path), "--profile", "marlin-pneumatic", "--report", str(md))
    assert code == 0 and "wrote" in out
    text = md.read_text()
    names = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert names == ["r_per_layer.png"]
    png = md.parent / names[0]
    assert png.read_bytes().startswith(PNG_MAGIC)
    img = plt.imread(png)
    assert img.shape[0] > 100 and img.shape[1] > 100
    assert "| printing |" in text


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--resample-voxel-length", "1,x"], "'x' is not a number"),
        (["--resample-voxel-length", "3"], "does not divide"),
        (["--resample-voxel-length", "-1"], "positive"),
        (["--report", "r.txt"], ".html or .md"),
    ],
)
def test_estimate_bad_options_exit_2_nothing_written(tmp_path, capsys, extra, needle):
    _, path = make_design(tmp_path)
    extra = [str(tmp_path / e) if e.endswith(".txt") else e for e in extra]
    code, _, err = run(
        capsys, "estimate", str(path), "--profile", "simulated", "--report", str(tmp_path / "r.html"), *extra
    )
    assert code == 2 and needle in one_error_line(err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["beam.yaml"]


def test_estimate_sweep_needs_a_design(tmp_path, capsys):
    d, _ = make_design(tmp_path)
    prog, _ = make_program(tmp_path, d)
    code, _, err = run(
        capsys, "estimate", str(prog), "--profile", "simulated", "--resample-voxel-length", "1,10"
    )
    assert code == 2 and "needs exactly one design file" in one_error_line(err)


def test_resample_levels_nearest():
    coarse = (3, -1, 0, 2, -3, 1, 1, 0, -2, 3)  # 10 voxels of 5 mm
    fine = resample_levels(coarse, 50.0, 1.0)
    assert fine == tuple(v for v in coarse for _ in range(5))
    assert resample_levels(fine, 50.0, 5.0) == coarse
    # 1 mm -> 10 mm picks the voxel holding each new centre: x = 5, 15, ... -> old voxels 5, 15, ...
    levels = tuple(range(50))
    assert resample_levels(levels, 50.0, 10.0) == (5, 15, 25, 35, 45)


def test_help_has_examples(capsys):
    for cmd in ("check", "estimate"):
        code, out, _ = run(capsys, cmd, "--help")
        assert code == 0 and "Example: voxfab " + cmd in out


# ---------------------------------------------------------------- report writer


def test_report_writer_html_escapes_and_embeds(tmp_path):
    from fab import report as rp

    png = rp.bar_chart(["a", "b"], [1.0, 2.0], title="t", xlabel="x", ylabel="y")
    rep = rp.Report("<b>title</b> & co").add(
        rp.Text("first para\n\nsecond <para>"),
        rp.Table("tab", ["k", "v"], [["<x>", 1.23456], ["y", 12345.6]]),
        rp.Chart("chart", png, "c1", "cap"),
    )
    (path,) = rp.write_report(rep, tmp_path / "r.html")
    text = path.read_text()
    assert "&lt;b&gt;title&lt;/b&gt; &amp; co" in text and "<b>" not in text
    assert text.count("<p>") == 2 and "second &lt;para&gt;" in text
    assert "<td>1.235</td>" in text and "<td>12346</td>" in text
    assert _pngs_in_html(text) == [png]


def test_report_writer_rejects_bad_suffix_and_non_png(tmp_path):
    from fab import report as rp
    from fab.errors import BadInput

    rep = rp.Report("r").add(rp.Text("x"))
    with pytest.raises(BadInput, match=r"\.html or \.md"):
        rp.write_report(rep, tmp_path / "r.pdf")
    with pytest.raises(ValueError, match="not a PNG"):
        rp.write_report(rp.Report("r").add(rp.Chart("c", b"GIF89a", "c")), tmp_path / "r.md")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_line_chart_is_a_readable_png(tmp_path):
    from fab import report as rp

    png = rp.line_chart([1, 2, 5, 10], {"a": [4, 3, 2, 1]}, title="t", xlabel="x", ylabel="y", logy=True)
    p = tmp_path / "c.png"
    p.write_bytes(png)
    img = plt.imread(p)
    assert png.startswith(PNG_MAGIC) and img.ndim == 3 and img.shape[1] > 300
