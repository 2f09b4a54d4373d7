"""examples/README.md's table is what tools/examples_table.py makes from the committed example files
(issue 10, item 12: it listed the roller's inchworm design for the ground example)."""

from __future__ import annotations

import importlib.util
import re
import shutil
import sys
from pathlib import Path

import pytest

from design.designfile import load_design, support_of

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"


def _tool():
    spec = importlib.util.spec_from_file_location("examples_table", ROOT / "tools" / "examples_table.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("examples_table", mod)  # its dataclass looks its module up
    spec.loader.exec_module(mod)
    return mod


def _readme_rows(readme: str) -> list[list[str]]:
    """The table's rows as cells, parsed from the README text (not through the tool)."""
    body = readme.split("<!-- examples table:", 1)[1].split("<!-- end of the generated table -->", 1)[0]
    lines = [ln for ln in body.splitlines() if ln.startswith("| ") and not ln.startswith("| example")]
    return [[c.strip() for c in ln.strip("|").split(" | ")] for ln in lines]


def test_the_committed_table_is_the_generated_one():
    tool = _tool()
    readme = (EXAMPLES / "README.md").read_text()
    assert tool.splice(readme, tool.render(tool.rows(EXAMPLES))) == readme, (
        "examples/README.md is stale: run python tools/examples_table.py --write"
    )
    assert tool.main(["--check"], examples=EXAMPLES) == 0


def test_every_row_says_what_its_design_file_holds():
    """Read independently of the tool: each row's command names a design file whose levels (the
    README's minus signs read back), fitness and support are the row's."""
    rows = _readme_rows((EXAMPLES / "README.md").read_text())
    made = {
        p.relative_to(EXAMPLES).as_posix()
        for p in EXAMPLES.rglob("*.yaml")
        if p.name != "body.yaml" and not p.name.startswith("states")  # body and states files
        and p.parent.name != "calibration"  # measurements, a material and its calibration beams (docs/calibration.md)
    }
    assert len(rows) == len(made), (rows, made)
    seen = set()
    for label, command, _beam, _field, levels, fitness in rows:
        out = re.search(r"(?:--out (\S+?)`|-o (\S+\.yaml))", command)
        path = f"{out.group(1)}/design.yaml" if out.group(1) else out.group(2)
        seen.add(path)
        d = load_design(EXAMPLES / path)
        if "see " in levels:
            assert levels == f"{d.beam.voxels} voxels, see {path}"
        else:
            assert [int(v.replace("\u2212", "-")) for v in levels.split()] == list(d.levels), label
        assert fitness == f"{100 * d.fitness:.2f} %", label
        sup = support_of(d)
        assert (f"on the {sup}" in label) if sup else ("on the" not in label), label
    assert seen == made


@pytest.mark.slow
def test_a_changed_design_file_makes_the_table_stale(tmp_path):
    """The negative control: after a design file changes, --check fails and --write mends it."""
    tool = _tool()
    ex = tmp_path / "examples"
    shutil.copytree(EXAMPLES, ex, ignore=shutil.ignore_patterns("*.png"))
    f = ex / "inchworm" / "design.yaml"
    text = f.read_text()
    levels = re.search(r"^levels: \[(.*)\]$", text, re.M).group(1)
    f.write_text(text.replace(f"levels: [{levels}]", "levels: [-2, -1, -1, 3, 3]").replace("fitness: 0.", "fitness: 0.9"))
    assert tool.main(["--check"], examples=ex) == 1
    assert tool.main(["--write"], examples=ex) == 0
    assert tool.main(["--check"], examples=ex) == 0
    assert "| \u22122 \u22121 \u22121 3 3 |" in (ex / "README.md").read_text()


def test_missing_markers_are_an_error(tmp_path):
    tool = _tool()
    with pytest.raises(SystemExit, match="markers are missing"):
        tool.splice("# no table here\n", "| a |")
