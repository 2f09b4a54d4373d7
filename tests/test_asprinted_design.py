"""`voxfab design --as-printed` (fab/asprinted_design.py): the fast as-printed M (stacks -> runs ->
filament M) against the full compile read back by geometry, and the climb against the as-printed
evaluation of its neighbours done the slow way."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from design.designfile import PAPER_M_CALIBRATION, Beam, Design, Field, Material, load_design
from design.evaluate import evaluate
from design.request import DesignOptions, DesignRequest, design
from fab.asprinted import as_printed, compile_in_memory, evaluate_as_printed
from fab.asprinted_design import design_as_printed, printed_m_kA_m
from fab.cli import main
from fab.profiles import load_profile

PAPER_INK = Material(m_calibration=PAPER_M_CALIBRATION)
SIM = load_profile("simulated")


@pytest.mark.parametrize("profile", ["simulated", "aerotech-a3200-dual"])
def test_the_fast_path_is_the_compiled_toolpath_read_by_geometry(profile):
    prof = load_profile(profile)
    rng = np.random.default_rng(3)
    for _ in range(3):
        levels = tuple(int(v) for v in rng.integers(-3, 4, 12))
        d = Design(Beam(12.0, 1.0, 3), levels, Field(40.0), PAPER_INK)
        slow = as_printed(compile_in_memory(d, prof), prof, 0, PAPER_INK).voxel_m_kA_m
        np.testing.assert_allclose(printed_m_kA_m(d, prof), slow, atol=1e-12)


def _printed_fitness(d: Design) -> float:
    printed = as_printed(compile_in_memory(d, SIM), SIM, 0, d.material)
    ev = evaluate_as_printed(d, "d.yaml", printed, source="d.yaml", profile=SIM.name, nodes=41)
    return ev.report["as_printed"]["fitness"]


@pytest.mark.slow
def test_the_climb_ends_where_no_neighbour_prints_better():
    """Parabola on 8 x 1 mm, one layer, the paper's ink: designed 0.2 % of L, 5.0 % as printed; the
    climb reaches 1.35 % as printed, and no single +-1 step (compiled, read back) does better."""
    rq = DesignRequest.resolve("parabola", DesignOptions(voxels=8, layers=1, length_mm=8.0, nodes=41))
    rq = dataclasses.replace(rq, material=PAPER_INK)
    found = design(rq)
    res = design_as_printed(found, SIM)
    rec = res.as_printed
    d = dataclasses.replace(res.design, target={"name": "parabola"})
    assert rec["start_levels"] == list(found.design.levels)
    assert rec["start_fitness"] == pytest.approx(_printed_fitness(found.design), abs=1e-9)
    assert rec["fitness"] == pytest.approx(_printed_fitness(d), abs=1e-9)
    assert rec["fitness"] < 0.5 * rec["start_fitness"]
    for i in range(d.beam.voxels):
        for step in (-1, 1):
            lv = d.levels[i] + step
            if abs(lv) <= d.beam.layers:
                nb = dataclasses.replace(d, levels=d.levels[:i] + (lv,) + d.levels[i + 1 :])
                assert _printed_fitness(nb) >= rec["fitness"] - 1e-12
    # the file's fitness is the design model's, as voxfab evaluate reproduces it
    assert res.design.fitness == pytest.approx(evaluate(d, "d.yaml", nodes=41).report["fitness"], abs=1e-12)
    assert res.design.search["as_printed"] == rec and "trust" in res.design.search
    assert res.summary("d.yaml", [])["as_printed"] == rec
    assert "as printed on simulated" in res.text("d.yaml", [])


@pytest.mark.slow
def test_cli_design_as_printed_and_its_bad_input(tmp_path, capsys):
    out = tmp_path / "d.yaml"
    code = main(["design", "parabola", "--voxels", "5", "--layers", "1", "--nodes", "41", "--as-printed",
                 "--profile", "simulated", "-o", str(out), "--json"])  # fmt: skip
    stdout, err = capsys.readouterr()
    assert code == 0, err
    js = json.loads(stdout)
    assert js["as_printed"]["profile"] == "simulated" and "no m_calibration" in err
    assert any("no m_calibration" in w for w in js["warnings"])
    assert load_design(out).search["as_printed"] == js["as_printed"]
    for argv, message in (
        (["--as-printed"], "needs --profile"),
        (["--as-printed", "--profile", "simulated", "--layer-height-mm", "0.5"], "differs from the profile"),
    ):
        bad = tmp_path / "bad.yaml"
        code = main(["design", "parabola", "--voxels", "5", "-o", str(bad), *argv])
        _, err = capsys.readouterr()
        assert code == 2 and message in err and err.count("\n") == 1 and not bad.exists()
