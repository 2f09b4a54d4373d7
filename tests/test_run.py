"""`voxfab run`: the main job in one command leaves a complete, consistent job folder."""

from __future__ import annotations

import base64
import json
import re

import pytest
import yaml

from fab.cli import main

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_main_job_quarter_circle(tmp_path, capsys):
    out = tmp_path / "job"
    code = main(["run", "quarter_circle", "--out", str(out), "--json"])
    res = json.loads(capsys.readouterr().out)
    assert code == 0
    names = {p.name for p in out.iterdir()}
    assert {
        "design.yaml",
        "beam.gcode",
        "shape.png",
        "fitness.png",
        "toolpath.png",
        "report.html",
        "print.log",
    } <= names
    for png in ("shape.png", "fitness.png", "toolpath.png"):
        assert (out / png).read_bytes().startswith(PNG)
    design = yaml.safe_load((out / "design.yaml").read_text())
    assert design["converged"] is True and design["fitness"] < 0.01  # the paper's 1 % bar
    assert res["levels"] == design["levels"]
    assert res["print"]["status"] == "done" and res["print"]["decoded"] == [design["levels"]]
    # fewer filaments and lifts than one voxel at a time
    assert res["compiled"]["filaments"] < res["naive"]["filaments"]
    assert res["compiled"]["lifts"] < res["naive"]["lifts"]
    html = (out / "report.html").read_text()
    imgs = re.findall(r'src="data:image/png;base64,([^"]+)"', html)
    assert len(imgs) >= 4 and all(base64.b64decode(i).startswith(PNG) for i in imgs)
    assert "Breakdown" in html and "naive" in html
    sent = re.findall(r"^\s*[\d.]+ > ", (out / "print.log").read_text(), flags=re.M)
    assert len(sent) == res["print"]["lines"]  # every line sent is in the log


@pytest.mark.slow
def test_main_job_on_the_aerotech_profile_dog_leg(tmp_path, capsys):
    out = tmp_path / "leg"
    assert main(["run", "dog_front", "--profile", "aerotech-a3200-dual", "--out", str(out), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["program"].endswith(".pgm") and res["print"]["matches_design"] is True
    assert (out / "beam.pgm").read_text().startswith("// voxfab program")


def test_run_bad_input(tmp_path, capsys):
    out = tmp_path / "nothing"
    assert main(["run", "no_such_shape", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no_such_shape" in err and "Traceback" not in err
    assert not out.exists()  # nothing written
    assert main(["run", "quarter_circle", "--out", str(out), "--field-mT", "strong"]) == 2
    assert not out.exists()
