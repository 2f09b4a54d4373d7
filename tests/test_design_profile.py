"""`voxfab design --profile P` designs for the beam P prints and its ink, as `voxfab run --profile P`."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from design.designfile import load_design
from fab.cli import main
from fab.profiles import PROFILE_DIR

QUICK = ["--voxels", "5", "--layers", "2", "--generations", "4", "--population", "12", "--nodes", "41"]


def _profile(tmp_path: Path, layer_height_mm: float, m_kA_m: float) -> Path:
    data = yaml.safe_load((PROFILE_DIR / "simulated.yaml").read_text())
    data["process"]["layer_height_mm"] = layer_height_mm
    data["inks"]["magnetic"]["m_density_kA_m"] = m_kA_m
    path = tmp_path / "thick.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.slow
def test_design_takes_the_profiles_layer_height_and_ink(tmp_path, capsys):
    prof = _profile(tmp_path, 0.4, 60.0)
    out, plain = tmp_path / "d.yaml", tmp_path / "p.yaml"
    assert main(["design", "quarter_circle", *QUICK, "--profile", str(prof), "-o", str(out)]) == 0
    # the same design by hand: the profile's numbers given as options
    assert main(["design", "quarter_circle", *QUICK, "--layer-height-mm", "0.4", "-o", str(plain)]) == 0
    capsys.readouterr()
    d, p = load_design(out), load_design(plain)
    assert d.beam.layer_height_mm == 0.4 and d.material.magnetization_kA_m == 60.0
    assert p.beam.layer_height_mm == 0.4 and p.material.magnetization_kA_m == 70.7
    # an explicit option wins over the profile
    kept = tmp_path / "k.yaml"
    assert main(["design", "quarter_circle", *QUICK, "--profile", str(prof), "--layer-height-mm", "0.3",
                 "-o", str(kept)]) == 0  # fmt: skip
    assert load_design(kept).beam.layer_height_mm == 0.3


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--profile", "no-such-printer"], "no-such-printer"),
        (["--profile", "{prof}", "--material", "paper-ink"], "make them agree"),
    ],
)
def test_bad_profile_input_is_one_line_exit_2(tmp_path, capsys, argv, message):
    prof = _profile(tmp_path, 0.4, 60.0)
    out = tmp_path / "d.yaml"
    code = main(["design", "quarter_circle", *QUICK, *[a.format(prof=prof) for a in argv], "-o", str(out)])
    _, err = capsys.readouterr()
    assert code == 2 and message in err and err.count("\n") == 1 and not out.exists()
