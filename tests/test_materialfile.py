"""Material files: the shipped paper ink, round trip, hash stability, and one-line refusals."""

from __future__ import annotations

import pytest

from design.designfile import PAPER_M_CALIBRATION, Material
from design.materialfile import (
    MaterialFileError,
    load_material,
    material_sha256,
    save_material,
    shipped_materials,
)


def test_shipped_paper_ink_is_the_papers_numbers_and_names_each_source():
    mf = load_material("paper-ink")
    m = mf.material
    # paper Fig. 4h and Methods, typed here by hand from the paper (not from the defaults module)
    assert (m.shear_modulus_kPa, m.poisson, m.magnetization_kA_m) == (300.5, 0.495, 70.7)
    assert m.m_calibration == ((1.0, 40.8), (5.0, 70.7), (10.0, 70.7)) == PAPER_M_CALIBRATION
    assert m.magnetization_A_m(1.0) == pytest.approx(40.8e3) and m.magnetization_A_m(3.0) == pytest.approx(55.75e3)
    assert set(mf.sources) >= {"shear_modulus_kPa", "poisson", "magnetization_kA_m", "m_calibration", "density_kg_m3"}
    assert "ASSUMPTION" in mf.sources["density_kg_m3"] and "ASSUMPTION" in mf.sources["layer_height_mm"]
    assert "paper-ink" in shipped_materials()


def test_round_trip_and_hash_ignores_comments_and_order(tmp_path):
    mf = load_material("paper-ink")
    out = tmp_path / "ink.yaml"
    save_material(mf, out)
    assert load_material(out) == mf
    text = out.read_text().splitlines()
    # reorder the material block and add comments: the same values, the same hash
    shuffled = tmp_path / "shuffled.yaml"
    body = [ln for ln in text if not ln.startswith("#")]
    i = body.index("material:")
    block = body[i + 1 : i + 7]
    body[i + 1 : i + 7] = block[::-1]
    shuffled.write_text("# a comment\n" + "\n".join(body).replace("70.7\n", "70.70\n", 1) + "\n")
    again = load_material(shuffled)
    assert again.sha256 == mf.sha256
    assert material_sha256(Material(magnetization_kA_m=70.8)) != material_sha256(Material())


@pytest.mark.parametrize(
    "body, needle",
    [
        ("name: x\nmaterial: {shear_modulus_kPa: -1}\n", "material"),
        ("name: x\nmaterial: {colour: red}\n", "material.colour"),
        ("name: x\nmaterial: {gravity: true}\n", "gravity"),
        ("material: {}\n", "name: missing key"),
        ("name: 'a b'\nmaterial: {}\n", "name"),
        ("name: x\nmaterial: {}\nsources: {viscosity: me}\n", "sources.viscosity"),
        ("name: x\nmaterial: {}\nlayer_height_mm: 0\n", "layer_height_mm"),
        ("name: x\nname: y\nmaterial: {}\n", "twice"),
        ("name: x\nmaterial: {magnetization_kA_m: .nan}\n", "finite"),
        ("[unclosed\n", "not valid YAML"),
    ],
)
def test_bad_files_name_file_and_key(tmp_path, body, needle):
    p = tmp_path / "bad.yaml"
    p.write_text(body)
    with pytest.raises(MaterialFileError) as exc:
        load_material(p)
    msg = str(exc.value)
    assert str(p) in msg and needle in msg and "\n" not in msg


def test_unknown_name_and_special_files_are_refused(tmp_path):
    with pytest.raises(MaterialFileError, match="not a shipped material.*paper-ink"):
        load_material("no-such-ink")
    with pytest.raises(MaterialFileError, match="regular file|not a regular"):
        load_material("/dev/zero")
