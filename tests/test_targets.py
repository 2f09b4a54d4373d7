"""Targets: paper shapes against their closed forms, user curves from files, and clear errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from design.fitness import point_to_polyline_distance
from design.targets import (
    PAPER_CASES,
    PAPER_TARGETS,
    TargetError,
    TargetWarning,
    curve_target,
    load_curve,
    paper_target,
    resample_by_arc_length,
    resolve_target,
)


def _chords(t):
    return np.hypot(np.diff(t.x_mm), np.diff(t.y_mm))


def test_every_paper_target_has_a_case_and_vice_versa():
    assert (
        set(PAPER_CASES)
        == set(PAPER_TARGETS)
        == {
            "quarter_circle",
            "parabola",
            "cosine",
            "half_circle",
            "inchworm_half",
            "dog_front",
            "dog_rear",
        }
    )
    assert PAPER_CASES["dog_front"].voxels == 6 and PAPER_CASES["dog_front"].layers == 2
    assert PAPER_CASES["inchworm_half"].boundary == "inchworm_half"
    assert PAPER_CASES["quarter_circle"].field_mT == 40.0
    assert PAPER_CASES["quarter_circle"].field_angle_deg == 90.0
    assert PAPER_CASES["half_circle"].field_angle_deg == 180.0


@pytest.mark.parametrize("name", PAPER_TARGETS)
@pytest.mark.parametrize("length_mm", [20.0, 50.0])
def test_paper_targets_have_length_L_unit_speed_root_and_tangent(name, length_mm):
    t = paper_target(name, length_mm, samples=401)
    c = _chords(t)
    h = length_mm / 400
    # unit speed: equal chords; chords of a smooth curve fall short of the arc by O(h^2 kappa^2)
    assert np.ptp(c) < 1e-4 * h
    assert abs(c.sum() - length_mm) < 1e-5 * length_mm
    assert t.length_mm == length_mm
    assert (t.x_mm[0], t.y_mm[0]) == (0.0, 0.0)
    assert abs(math.atan2(t.y_mm[1], t.x_mm[1])) < 0.02  # tangent to +X at the root
    assert t.spec == {"name": name}


def test_quarter_and_half_circle_closed_forms():
    L = 50.0
    q = paper_target("quarter_circle", L)
    R = 2 * L / math.pi
    assert np.allclose(np.hypot(q.x_mm, q.y_mm - R), R, atol=1e-9)
    assert q.x_mm[-1] == pytest.approx(R) and q.y_mm[-1] == pytest.approx(R)
    h = paper_target("half_circle", L)
    R = L / math.pi
    assert np.allclose(np.hypot(h.x_mm, h.y_mm - R), R, atol=1e-9)
    assert h.x_mm[-1] == pytest.approx(0.0, abs=1e-9) and h.y_mm[-1] == pytest.approx(2 * R)


def test_parabola_matches_closed_form_arc_length():
    L = 50.0
    t = paper_target("parabola", L)
    # arc length of y = x^2/X over [0, X] is X/4 (2 sqrt 5 + asinh 2), so X follows from L
    X = 4 * L / (2 * math.sqrt(5) + math.asinh(2))
    assert t.x_mm[-1] == pytest.approx(X, rel=1e-6)
    assert np.allclose(t.y_mm, t.x_mm**2 / X, atol=1e-4)
    d = paper_target("dog_front", 20.0)
    X = d.x_mm[-1]
    assert np.allclose(d.y_mm, 0.5 * d.x_mm**2 / X, atol=1e-4)


def test_cosine_sigmoid_and_inchworm_shapes():
    c = paper_target("cosine", 50.0)
    X = c.x_mm[-1]
    assert c.y_mm[-1] == pytest.approx(0.0, abs=1e-9)
    assert c.y_mm.max() == pytest.approx(X / (2 * math.pi), rel=1e-4)
    assert np.allclose(c.y_mm, X / (4 * math.pi) * (1 - np.cos(2 * math.pi * c.x_mm / X)), atol=1e-4)
    r = paper_target("dog_rear", 20.0)
    X = r.x_mm[-1]
    assert r.y_mm[-1] == pytest.approx(X / 4, rel=1e-6)
    assert np.all(np.diff(r.y_mm) >= -1e-12)  # a monotone step
    w = paper_target("inchworm_half", 25.0)
    X = w.x_mm[-1]
    H = 2 * 0.6 * X / math.pi
    assert w.y_mm[-1] == pytest.approx(-H, rel=1e-6)
    foot = w.x_mm > 0.6 * X + 1e-6
    assert np.allclose(w.y_mm[foot], -H)  # flat foot on the ground line


def test_at_arc_length_interpolates_uniform_samples():
    t = paper_target("quarter_circle", 50.0)
    R = 100 / math.pi
    s = np.array([0.0, 12.5, 25.0, 50.0, 60.0])
    p = t.at_arc_length(s)
    exact = np.column_stack([R * np.sin(np.minimum(s, 50) / R), R * (1 - np.cos(np.minimum(s, 50) / R))])
    assert np.allclose(p, exact, atol=2e-4)  # linear between samples 0.125 mm apart


def test_resample_l_shape_by_hand():
    pts, length = resample_by_arc_length(np.array([[0, 0], [10, 0], [10, 10]]), samples=5)
    assert length == 20.0
    assert np.allclose(pts, [[0, 0], [5, 0], [10, 0], [10, 5], [10, 10]])


@settings(max_examples=40, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(-50, 50), st.floats(-50, 50)),
        min_size=2,
        max_size=12,
    ),
    st.integers(2, 60),
)
def test_resampled_points_lie_on_the_polyline(raw, samples):
    pts = np.array(raw, dtype=float)
    seg = np.hypot(*np.diff(pts, axis=0).T)
    assume(not 0.5e-6 < seg.sum() < 2e-6)  # keep clear of the minimum-length threshold
    if seg.sum() < 1e-6:
        with pytest.raises(TargetError):
            resample_by_arc_length(pts, samples)
        return
    out, length = resample_by_arc_length(pts, samples)
    assert length == pytest.approx(seg.sum())
    assert np.allclose(out[0], pts[0]) and np.allclose(out[-1], pts[-1])
    assert np.all(point_to_polyline_distance(out, pts) < 1e-6 * max(1.0, length))


def test_csv_with_and_without_header(tmp_path):
    a = tmp_path / "a.csv"
    a.write_text("x_mm,y_mm\n0,0\n10,0\n10,10\n")
    b = tmp_path / "b.csv"
    b.write_text("# my curve\n0, 0\n10, 0\n\n10, 10\n")
    c = tmp_path / "c.csv"
    c.write_text("y_mm,x_mm\n0,0\n0,10\n10,10\n")  # columns found by name
    d = tmp_path / "d.txt"
    d.write_text("x_mm y_mm\n0 0\n10\t0\n10;10\n")  # whitespace / semicolons
    for p in (a, b, c, d):
        assert np.array_equal(load_curve(p), [[0, 0], [10, 0], [10, 10]])


def test_yaml_list_and_mapping(tmp_path):
    a = tmp_path / "a.yaml"
    a.write_text("- [0, 0]\n- [10, 0]\n- [10, 10]\n")
    b = tmp_path / "b.yml"
    b.write_text("x_mm: [0, 10, 10]\ny_mm: [0, 0, 10]\n")
    for p in (a, b):
        assert np.array_equal(load_curve(p), [[0, 0], [10, 0], [10, 10]])


def test_file_target_resampled_and_self_contained(tmp_path):
    p = tmp_path / "curve.csv"
    p.write_text("x_mm,y_mm\n0,0\n20,0\n20,30\n")
    t = resolve_target(str(p), beam_length_mm=50.0, samples=11)
    assert t.length_mm == 50.0 and t.warnings == ()
    assert np.allclose(t.points_mm()[4], [20, 0]) and np.allclose(t.points_mm()[-1], [20, 30])
    # the design file can store the points, so the target works without the file
    p.unlink()
    again = resolve_target(t.spec, beam_length_mm=50.0, samples=11)
    assert np.allclose(again.points_mm(), t.points_mm())


def test_length_mismatch_warns_by_how_much():
    with pytest.warns(
        TargetWarning, match=r"40\.000 mm long but the beam is 50\.000 mm \(-10\.000 mm, -20\.0 %\)"
    ):
        t = curve_target(np.array([[0, 0], [40, 0]]), "short", beam_length_mm=50.0)
    assert len(t.warnings) == 1


def test_start_direction_warning():
    with pytest.warns(TargetWarning, match=r"starts at 90\.0 deg from \+X"):
        curve_target(np.array([[0, 0], [0, 50]]), "up", beam_length_mm=50.0)


def test_curve_moved_to_root_with_warning():
    with pytest.warns(TargetWarning, match="moved to the root"):
        t = curve_target(np.array([[5, 5], [55, 5]]), "offset", beam_length_mm=50.0)
    assert (t.x_mm[0], t.y_mm[0]) == (0.0, 0.0) and t.x_mm[-1] == pytest.approx(50.0)


def test_resolve_design_file_mappings(tmp_path):
    assert resolve_target({"name": "cosine"}, 50.0).name == "cosine"
    (tmp_path / "c.yaml").write_text("- [0, 0]\n- [50, 0]\n")
    t = resolve_target({"file": "c.yaml"}, 50.0, base_dir=tmp_path)
    assert t.length_mm == pytest.approx(50.0)


@pytest.mark.parametrize(
    "content, suffix, needle",
    [
        ("x_mm,y_mm\n0,0\n1,abc\n", ".csv", "line 3: not a number"),
        ("a,b\n0,0\n1,1\n", ".csv", "no x_mm,y_mm columns"),
        ("x_mm,y_mm\n0,0\n", ".csv", "at least two points"),
        ("x_mm,y_mm\n0\n1\n", ".csv", "line 2: expected x_mm,y_mm"),
        ("[unclosed", ".yaml", "not valid YAML"),
        ("x_mm: [0, 1]\n", ".yaml", "expected keys x_mm and y_mm"),
        ("x_mm: [0, 1]\ny_mm: [0]\n", ".yaml", "equal length"),
        ("- [0, 0]\n- [1, two]\n", ".yaml", "point 1: not a number"),
        ("- [0, 0, 0]\n- [1, 1]\n", ".yaml", "point 0: expected [x_mm, y_mm]"),
        ("hello: 1\n", ".yaml", "expected keys"),
        ("x_mm,y_mm\n0,0\nnan,1\n", ".csv", "finite"),
        ("x_mm,y_mm\n1,1\n1,1\n", ".csv", "no length"),
        ("0 0\n", ".json", "unknown target file type"),
    ],
)
def test_bad_curve_files_name_the_problem(tmp_path, content, suffix, needle):
    p = tmp_path / f"bad{suffix}"
    p.write_text(content)
    with pytest.raises(TargetError) as exc:
        resolve_target(str(p), 50.0)
    assert needle in str(exc.value) and str(p) in str(exc.value)


def test_unknown_name_and_missing_file():
    with pytest.raises(TargetError, match="unknown target 'banana'.*quarter_circle"):
        resolve_target("banana", 50.0)
    with pytest.raises(TargetError, match="nope.csv: no such target file"):
        resolve_target("nope.csv", 50.0)
    with pytest.raises(TargetError, match="length_mm must be a positive"):
        paper_target("parabola", -5.0)
    with pytest.raises(TargetError, match="expected a 'name', 'file' or 'points_mm'"):
        resolve_target({"colour": "red"}, 50.0)
    assert issubclass(TargetError, ValueError)
