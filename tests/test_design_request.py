"""The design library entry (design.request, design.evaluate) against `voxfab design`/`voxfab evaluate`
as the independent reference: the same options and seed give the same design file, the same JSON, the
same paper defaults and the same one-line errors."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from design.designfile import load_design, save_design
from design.evaluate import evaluate
from design.request import DesignOptions, DesignRequest, NotConvergedError, RequestError, design
from design.search import SearchSettings
from fab.cli import main

FAST = ["--nodes", "41"]


def cli(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def _without_timing(text: str) -> str:
    """Design file / JSON text with the search's wall time masked (the only non-reproducible field)."""
    return re.sub(r'("?wall_s"?: )[0-9.e+-]+', r"\1T", text)


CASES = [
    ("dog_front", ["--voxels", "3"], {"voxels": 3}),
    ("parabola", ["--voxels", "5", "--layers", "1"], {"voxels": 5, "layers": 1}),
    (
        "quarter_circle",
        ["--method", "ea", "--generations", "2", "--population", "6", "--seed", "7"],
        {"method": "ea", "generations": 2, "population": 6, "seed": 7},
    ),
    ("inchworm_half", ["--voxels", "2", "--support", "roller"], {"voxels": 2, "support": "roller"}),
    ("dog_front", ["--voxels", "2", "--field-angle-deg", "-90"], {"voxels": 2, "field_angle_deg": -90.0}),
]


@pytest.mark.slow
@pytest.mark.parametrize("target, argv, options", CASES)
def test_design_request_writes_what_the_cli_writes(tmp_path, capsys, target, argv, options):
    ref = tmp_path / "cli.yaml"
    code, stdout, err = cli(capsys, "design", target, *argv, *FAST, "-o", str(ref), "--json")
    assert code == 0, err
    request = DesignRequest.resolve(target, DesignOptions(nodes=41, **options))
    result = design(request)
    mine = tmp_path / "lib.yaml"
    save_design(result.design, mine)
    assert _without_timing(mine.read_text()) == _without_timing(ref.read_text())
    summary = result.summary(ref, [])
    assert _without_timing(json.dumps(summary, indent=2)) == _without_timing(stdout.strip())
    assert result.warnings == tuple(json.loads(stdout)["warnings"])


@pytest.mark.parametrize("target", ["quarter_circle", "inchworm_half", "dog_rear", "half_circle"])
def test_paper_defaults_are_what_the_cli_resolves(tmp_path, capsys, target):
    ref = tmp_path / "d.yaml"
    # the search budget is cut (and the method fixed) so the reference run is quick; the beam, field,
    # boundary, support, name and target are what is compared
    code, _, err = cli(
        capsys, "design", target, "--method", "ea", "--generations", "0", "--population", "2", *FAST, "-o", str(ref)
    )  # fmt: skip
    assert code == 0, err
    d = load_design(ref)
    rq = DesignRequest.resolve(target)
    assert (rq.beam, rq.field, rq.boundary, rq.support) == (d.beam, d.field, d.boundary, d.support)
    assert (rq.name, rq.target.spec, rq.material) == (d.name, d.target, d.material)
    assert rq.settings == SearchSettings()  # the CLI's defaults: auto, seed 0, 101 nodes, no co-design


def test_request_keywords_equal_options():
    assert DesignRequest.resolve("parabola", voxels=5) == DesignRequest.resolve(
        "parabola", DesignOptions(voxels=5)
    )
    # `voxfab run` passes command-line strings (None: not given)
    strings = DesignOptions.of(voxels="5", seed="0", nodes="101", layers=None, method="auto")
    assert strings == DesignOptions(voxels=5)


BAD = [
    (["dog_front", "--voxels", "0"], {"voxels": 0}),
    (["dog_front", "--layers", "0"], {"layers": 0}),
    (["dog_front", "--length-mm", "-5"], {"length_mm": -5}),
    (["dog_front", "--field-mT", "-1"], {"field_mT": -1}),
    (["dog_front", "--field-mT", "1e308"], {"field_mT": 1e308}),
    (["dog_front", "--seed", "1.5"], {"seed": "1.5"}),
    (["dog_front", "--field-angle-deg", "up"], {"field_angle_deg": "up"}),
    (["dog_front", "--method", "banana"], {"method": "banana"}),
    (["dog_front", "--boundary", "plate"], {"boundary": "plate"}),
    (["dog_front", "--voxels", "2", "--voxel-length-mm", "3"], {"voxels": 2, "voxel_length_mm": 3}),
    (["dog_front", "--field-max-mT", "30"], {"field_max_mT": 30}),
    (["dog_front", "--support", "roller"], {"support": "roller"}),
    (["banana"], {}),
    (["quarter_circle", "--voxel-length-mm", "3"], {"voxel_length_mm": 3}),
]


@pytest.mark.slow
@pytest.mark.parametrize("argv, options", BAD)
def test_bad_values_raise_the_cli_message(tmp_path, capsys, argv, options):
    code, _, err = cli(capsys, "design", *argv, "-o", str(tmp_path / "d.yaml"))
    assert code == 2
    line = err.strip()
    assert line.startswith("voxfab: error: ")
    with pytest.raises(RequestError) as exc:
        DesignRequest.resolve(argv[0], DesignOptions(**options))
    assert str(exc.value) == line.removeprefix("voxfab: error: ")


def test_search_refusal_is_a_request_error_with_the_cli_message(tmp_path, capsys):
    code, _, err = cli(
        capsys, "design", "quarter_circle", "--method", "exhaustive", "-o", str(tmp_path / "d.yaml")
    )
    assert code == 2
    with pytest.raises(RequestError) as exc:
        design(DesignRequest.resolve("quarter_circle", method="exhaustive"))
    assert str(exc.value) == err.strip().removeprefix("voxfab: error: ")


def test_nothing_converged_raises(monkeypatch):
    from design import search as search_module

    real = search_module.solve

    def never(problem, magnetization, **kw):
        sol = real(problem, magnetization, **kw)
        sol.converged[:] = False
        return sol

    monkeypatch.setattr(search_module, "solve", never)
    with pytest.raises(NotConvergedError, match="no design converged"):
        design(DesignRequest.resolve("dog_front", voxels=2, nodes=41))


@pytest.mark.parametrize(
    "extra", [[], ["--field-mT", "30", "--field-angle-deg", "45"], ["--support", "roller"]]
)
@pytest.mark.slow
def test_evaluate_reports_what_the_cli_prints(tmp_path, capsys, extra):
    f = tmp_path / "iw.yaml"
    code, _, err = cli(capsys, "design", "inchworm_half", "--voxels", "2", *FAST, "-o", str(f))
    assert code == 0, err
    code, stdout, err = cli(capsys, "evaluate", str(f), "--json", *FAST, *extra)
    assert code == 0, err
    kw = {"nodes": 41}
    if "--field-mT" in extra:
        kw.update(field_mT=30.0, field_angle_deg=45.0)
    if "--support" in extra:
        kw.update(support="roller")
    ev = evaluate(load_design(f), f, **kw)
    assert json.dumps(ev.report, indent=2) == stdout.strip()


@pytest.mark.slow
def test_the_main_jobs_design_step_writes_what_the_cli_writes(tmp_path, capsys):
    """`voxfab run` designs through fab.job.mainjob.design_step (the library, options by name)."""
    from fab.job.mainjob import design_step
    from fab.job.ui import HeadlessUI

    ref, mine = tmp_path / "cli.yaml", tmp_path / "fn.yaml"
    assert cli(capsys, "design", "dog_front", "--voxels", "2", *FAST, "-o", str(ref))[0] == 0
    result = design_step("dog_front", {"voxels": 2, "nodes": 41, "layers": None}, HeadlessUI())
    shape, hist = tmp_path / "shape.png", tmp_path / "fitness.png"
    assert result.write(mine, plot=shape, history_plot=hist) == [shape, hist]
    assert _without_timing(mine.read_text()) == _without_timing(ref.read_text())
    assert shape.stat().st_size > 5000 and hist.stat().st_size > 5000


@pytest.mark.slow
def test_result_write_renders_before_writing(tmp_path):
    result = design(DesignRequest.resolve("dog_front", voxels=2, nodes=41))
    out, png = tmp_path / "d.yaml", tmp_path / "s.png"
    assert result.write(out, plot=png) == [png]
    assert load_design(out) == result.design and Path(png).read_bytes().startswith(b"\x89PNG")
