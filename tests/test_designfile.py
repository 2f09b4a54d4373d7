"""The design file schema: round trip, and one clear error per kind of bad input."""

from __future__ import annotations

import pytest
import yaml

from design.designfile import (
    Beam,
    Design,
    DesignFileError,
    Field,
    Material,
    design_from_dict,
    design_to_yaml,
    load_design,
    save_design,
)


def _design() -> Design:
    return Design(beam=Beam(50, 5, 3), levels=(3, 3, 2, 2, 2, 1, 1, 1, 0, -1), field=Field(40.0, 90.0))


def test_round_trip(tmp_path):
    d = _design()
    save_design(d, tmp_path / "d.yaml")
    assert load_design(tmp_path / "d.yaml") == d
    assert list(tmp_path.iterdir()) == [tmp_path / "d.yaml"]  # no temp file left behind


def test_hand_written_minimal_file(tmp_path):
    p = tmp_path / "hand.yaml"
    p.write_text(
        "beam: {length_mm: 20, voxel_length_mm: 5, layers: 2}\nlevels: [2, -1, 0, 1]\nfield: {magnitude_mT: 75}\n"
    )
    d = load_design(p)
    assert d.beam.voxels == 4 and d.field.angle_deg == 90.0 and d.material == Material()


@pytest.mark.parametrize(
    "mutate, needle",
    [
        (lambda d: d["beam"].update(length_mm=-5), "length_mm"),
        (lambda d: d["beam"].update(layers=0), "layers"),
        (lambda d: d.update(levels=[4] * 10), "levels[0] = 4"),
        (lambda d: d.update(levels=[1] * 9), "9 entries"),
        (lambda d: d["field"].update(angle_deg="up"), "field.angle_deg"),
        (lambda d: d.update(colour="red"), "colour: unknown key"),
        (lambda d: d.pop("field"), "field: missing key"),
        (lambda d: d["beam"].update(voxel_length_mm=3), "whole number of voxels"),
    ],
)
def test_bad_input_names_the_problem(tmp_path, mutate, needle):
    data = yaml.safe_load(design_to_yaml(_design()))
    mutate(data)
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(data))
    with pytest.raises(DesignFileError) as exc:
        load_design(p)
    assert needle in str(exc.value) and str(p) in str(exc.value)


def test_unreadable_files(tmp_path):
    with pytest.raises(DesignFileError, match="no such file"):
        load_design(tmp_path / "missing.yaml")
    (tmp_path / "x.yaml").write_text("beam: [unclosed\n")
    with pytest.raises(DesignFileError, match="not valid YAML"):
        load_design(tmp_path / "x.yaml")
    with pytest.raises(DesignFileError, match="expected a mapping"):
        design_from_dict([1, 2], "list.yaml")


def test_material_moduli():
    m = Material()
    assert m.youngs_modulus_Pa() == pytest.approx(2 * 300.5e3 * 1.495)
    ps = Material(stiffness="plane_strain")
    assert ps.youngs_modulus_Pa() == pytest.approx(2 * 300.5e3 * 1.495 / (1 - 0.495**2))
    cal = Material(m_calibration=((1.0, 40.8), (5.0, 70.7)))
    assert cal.magnetization_A_m(1.0) == pytest.approx(40.8e3)
    assert cal.magnetization_A_m(3.0) == pytest.approx((40.8 + 70.7) / 2 * 1e3)
