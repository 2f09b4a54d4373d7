"""Target names take '-' and '_' alike everywhere a name is taken (issue 10, item 12):
`voxfab design quarter-circle` was refused as an unknown target."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from design.designfile import load_design
from design.evaluate import evaluate
from design.request import DesignOptions, DesignRequest, RequestError
from design.targets import PAPER_TARGETS, TargetError, paper_name, paper_target, resolve_target
from fab.cli import main


@pytest.mark.parametrize("name", PAPER_TARGETS)
def test_dashes_and_underscores_name_the_same_target(name):
    dashed = name.replace("_", "-")
    assert paper_name(dashed) == paper_name(name) == name
    a, b = resolve_target(dashed, 50.0), resolve_target(name, 50.0)
    assert a.name == b.name == name
    np.testing.assert_array_equal(a.points_mm(), b.points_mm())
    assert resolve_target({"name": dashed}, 50.0).spec == {"name": name}  # what a design file stores
    np.testing.assert_array_equal(paper_target(dashed, 20.0).x_mm, paper_target(name, 20.0).x_mm)


@pytest.mark.parametrize("name", ["quarter-circle", "half-circle", "inchworm-half", "dog-front", "dog_rear"])
def test_the_request_takes_either_spelling(name):
    """design and run resolve names through DesignRequest.resolve: the paper case, beam and design
    name are the same whichever spelling is typed."""
    canon = name.replace("-", "_")
    a = DesignRequest.resolve(name, DesignOptions())
    b = DesignRequest.resolve(canon, DesignOptions())
    assert (a.beam, a.field, a.boundary, a.support, a.name) == (b.beam, b.field, b.boundary, b.support, b.name)
    assert a.name.startswith(canon)


def test_unknown_names_are_still_refused():
    for bad in ("quarter-circl", "quarter circle", "-", "quarter--circle"):
        assert paper_name(bad) is None
        with pytest.raises(TargetError, match="unknown target"):
            resolve_target(bad, 50.0)
    with pytest.raises(RequestError, match="unknown target"):
        DesignRequest.resolve("quarter-circl", DesignOptions())


def test_a_design_file_naming_its_target_with_dashes_evaluates(tmp_path):
    d = {
        "beam": {"length_mm": 50, "voxel_length_mm": 25, "layers": 1},
        "levels": [0, 1],
        "field": {"magnitude_mT": 40},
        "target": {"name": "quarter-circle"},
    }
    (tmp_path / "d.yaml").write_text(yaml.safe_dump(d))
    ev = evaluate(load_design(tmp_path / "d.yaml"), tmp_path / "d.yaml")
    assert ev.target is not None and ev.target.name == "quarter_circle"


@pytest.mark.slow
def test_voxfab_design_quarter_dash_circle(tmp_path, capsys):
    out = tmp_path / "q.yaml"
    code = main(["design", "quarter-circle", "--voxels", "2", "--layers", "1", "-o", str(out), "--json"])
    _, err = capsys.readouterr()
    assert code == 0, err
    saved = load_design(out)
    assert saved.target == {"name": "quarter_circle"} and saved.name == "quarter_circle-25mm"
