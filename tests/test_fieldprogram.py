"""Field programs (design/fieldprogram.py): hand-computed values, properties, file round trip, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from design.fieldprogram import (
    FieldProgram,
    FieldProgramError,
    load_program,
    parse_shorthand,
    plot_program,
    program_to_yaml,
    ramp,
    resolve_program,
    save_program,
    square,
    triangle,
)


def test_triangle_breakpoints_and_midpoints():
    p = parse_shorthand("triangle:B=150mT,period=2s,cycles=3")
    assert p.times_s == (0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    assert p.field_mT == (0.0, 150.0, 0.0, 150.0, 0.0, 150.0, 0.0)
    assert p.period_s == 2.0 and p.interpolation == "linear" and p.duration_s == 6.0
    b, a = p.field_at(np.array([0.0, 0.5, 1.0, 1.5, 2.0, 4.25, 6.0, 7.0, -1.0]))
    np.testing.assert_allclose(b, [0.0, 75.0, 150.0, 75.0, 0.0, 37.5, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(a, 90.0)


def test_square_with_rise_hand_values():
    p = parse_shorthand("square:B=75mT,period=1s,cycles=2,rise=0.05s")
    assert p.times_s == (0.0, 0.05, 0.5, 0.55, 1.0, 1.05, 1.5, 1.55, 2.0, 2.05)
    assert p.field_mT == (0.0, 75.0, 75.0, -75.0, -75.0, 75.0, 75.0, -75.0, -75.0, 0.0)
    b, _ = p.field_at(np.array([0.025, 0.3, 0.525, 0.8, 1.025, 1.3, 2.025, 3.0]))
    np.testing.assert_allclose(b, [37.5, 75.0, 0.0, -75.0, 0.0, 75.0, -37.5, 0.0], atol=1e-9)


def test_ideal_square_is_piecewise_constant():
    p = square(75.0, 1.0, 2)
    assert p.interpolation == "step"
    b, _ = p.field_at(np.array([0.0, 0.4999, 0.5, 0.9999, 1.0, 1.75, 2.0, 9.0]))
    np.testing.assert_array_equal(b, [75.0, 75.0, -75.0, -75.0, 75.0, -75.0, 0.0, 0.0])


def test_ramp_hold_angle_and_vector():
    p = parse_shorthand("ramp:B=40mT,t=2s,hold=500ms,angle=135deg")
    assert p.times_s == (0.0, 2.0, 2.5) and p.field_mT == (0.0, 40.0, 40.0)
    b, a = p.field_at(1.0)
    assert float(b) == 20.0 and float(a) == 135.0
    bx, by = p.vector_mT(2.2)
    assert math.isclose(bx, -40 / math.sqrt(2)) and math.isclose(by, 40 / math.sqrt(2))
    assert ramp(1.0, 1.0).times_s == (0.0, 1.0)
    assert parse_shorthand("ramp:B=0.04T,t=2000ms").field_mT == (0.0, 40.0)
    assert p.then_hold(1.0).times_s == (0.0, 2.0, 2.5, 3.5)


@settings(max_examples=60, deadline=None)
@given(
    b=st.floats(-500, 500, allow_nan=False),
    period=st.floats(0.01, 10.0),
    cycles=st.integers(2, 5),
    frac=st.floats(0.0, 1.0),
)
def test_triangle_periodic_and_bounded(b, period, cycles, frac):
    p = triangle(b, period, cycles)
    t = np.linspace(0.0, (cycles - 1) * period, 37)
    b0, _ = p.field_at(t)
    b1, _ = p.field_at(t + period)
    np.testing.assert_allclose(b0, b1, atol=1e-9 * (1 + abs(b)))
    bt, _ = p.field_at(frac * p.duration_s * 1.2)
    assert min(0.0, b) - 1e-9 <= float(bt) <= max(0.0, b) + 1e-9
    assert p.peak_mT == abs(b)


@settings(max_examples=60, deadline=None)
@given(
    b=st.floats(0.0, 500, allow_nan=False),
    period=st.floats(0.05, 10.0),
    cycles=st.integers(2, 5),
    rise_frac=st.floats(0.0, 0.45),
)
def test_square_periodic_and_bounded(b, period, cycles, rise_frac):
    p = square(b, period, cycles, rise_s=rise_frac * period)
    r = rise_frac * period
    t = np.linspace(r, (cycles - 1) * period, 41, endpoint=False)  # the last cycle ends in 0
    b0, _ = p.field_at(t)
    b1, _ = p.field_at(t + period)
    np.testing.assert_allclose(b0, b1, atol=1e-9 * (1 + b))
    ball, _ = p.field_at(np.linspace(-1.0, p.duration_s + 1.0, 301))
    assert np.all(np.abs(ball) <= b + 1e-9)


programs = st.builds(
    lambda dts, bs, angs, interp, period: FieldProgram(
        tuple(np.cumsum(dts).tolist()), tuple(bs[: len(dts)]), tuple(angs[: len(dts)]), interp, period
    ),
    st.lists(st.floats(1e-3, 10.0), min_size=1, max_size=8),
    st.lists(st.floats(-1000, 1000, allow_nan=False), min_size=8, max_size=8),
    st.lists(st.floats(-360, 360, allow_nan=False), min_size=8, max_size=8),
    st.sampled_from(["linear", "step"]),
    st.one_of(st.none(), st.floats(0.01, 5.0)),
)


@pytest.mark.slow
@settings(max_examples=40, deadline=None)
@given(p=programs)
def test_file_round_trip(tmp_path_factory, p):
    d = tmp_path_factory.mktemp("fp")
    save_program(p, d / "a.yaml")
    q = load_program(d / "a.yaml")
    assert q == p
    save_program(q, d / "b.yaml")
    assert (d / "a.yaml").read_text() == (d / "b.yaml").read_text()
    assert resolve_program(str(d / "a.yaml")) == p


def test_yaml_is_documented_format(tmp_path):
    text = program_to_yaml(triangle(150.0, 2.0, 1))
    assert "format: voxfab-field-program" in text and "times_s: [0.0, 1.0, 2.0]" in text
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize(
    "spec, needle",
    [
        ("tri:B=1mT", "unknown shape 'tri'"),
        ("ramp:B=abc,t=1s", "B must be a number"),
        ("ramp:B=1kg,t=1s", "'1kg'"),
        ("ramp:B=1mT", "missing t"),
        ("ramp:B=1mT,t=-1s", "t must be > 0, got -1.0"),
        ("ramp:B=1mT,t=1s,foo=2", "unknown key 'foo'"),
        ("ramp:B=1mT,t=1s,t=2s", "given twice"),
        ("ramp:B=1mT,t", "expected key=value"),
        ("triangle:B=1mT,period=1s,cycles=1.5", "cycles must be a positive integer"),
        ("triangle:B=1mT,period=0s,cycles=1", "period must be > 0"),
        ("square:B=1mT,period=1s,cycles=1,rise=0.6s", "rise must be shorter"),
        ("ramp:B=20000mT,t=1s", "exceeds"),
    ],
)
def test_bad_shorthand(spec, needle):
    with pytest.raises(FieldProgramError, match=None) as exc:
        parse_shorthand(spec)
    assert needle in str(exc.value)
    assert isinstance(exc.value, ValueError)


@pytest.mark.parametrize(
    "kw, needle",
    [
        (dict(times_s=(0, 1, 1), field_mT=(0, 1, 2), angle_deg=(0, 0, 0)), "times_s[2] = 1.0"),
        (dict(times_s=(0, 2, 1), field_mT=(0, 1, 2), angle_deg=(0, 0, 0)), "increase strictly"),
        (dict(times_s=(-1, 1), field_mT=(0, 1), angle_deg=(0, 0)), "times_s[0] must be >= 0, got -1"),
        (dict(times_s=(0, 1), field_mT=(0, "x"), angle_deg=(0, 0)), "field_mT[1] must be a number, got 'x'"),
        (dict(times_s=(0, float("nan")), field_mT=(0, 1), angle_deg=(0, 0)), "times_s[1] must be finite"),
        (dict(times_s=(0, 1), field_mT=(0,), angle_deg=(0, 0)), "field_mT has 1 values"),
        (dict(times_s=(), field_mT=(), angle_deg=()), "at least one"),
        (dict(times_s=(0,), field_mT=(0,), angle_deg=(True,)), "angle_deg[0] must be a number"),
        (dict(times_s=(0,), field_mT=(0,), angle_deg=(0,), interpolation="cubic"), "interpolation"),
        (dict(times_s=(0,), field_mT=(0,), angle_deg=(0,), period_s=-1), "period_s must be > 0"),
    ],
)
def test_bad_program(kw, needle):
    with pytest.raises(FieldProgramError) as exc:
        FieldProgram(**kw)
    assert needle in str(exc.value)


@pytest.mark.parametrize(
    "text, needle",
    [
        ("times_s: [0, -1]\nfield_mT: [0, 1]\nangle_deg: [0, 0]\n", "times_s[1] must be >= 0"),
        (
            "times_s: [0, 1]\nfield_mT: [0, abc]\nangle_deg: [0, 0]\n",
            "field_mT[1] must be a number, got 'abc'",
        ),
        ("times_s: 3\nfield_mT: [0]\nangle_deg: [0]\n", "times_s must be a list"),
        ("times_s: [0]\nfield_mT: [0]\nangle_deg: [0]\nbogus: 1\n", "unknown key 'bogus'"),
        ("[1, 2]\n", "expected a mapping"),
        ("times_s: [0\n", "not valid YAML"),
        ("format: other\ntimes_s: [0]\nfield_mT: [0]\nangle_deg: [0]\n", "format must be"),
    ],
)
def test_bad_file(tmp_path, text, needle):
    f = tmp_path / "f.yaml"
    f.write_text(text)
    with pytest.raises(FieldProgramError) as exc:
        load_program(f)
    assert needle in str(exc.value) and str(f) in str(exc.value)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(FieldProgramError, match="no such file"):
        load_program(tmp_path / "nope.yaml")
    with pytest.raises(FieldProgramError, match="not a regular file"):
        load_program(tmp_path)
    with pytest.raises(FieldProgramError, match="no such file"):
        resolve_program(str(tmp_path / "nope.yaml"))


@pytest.mark.slow
@pytest.mark.parametrize("program", [square(75.0, 1.0, 2, rise_s=0.05), square(75.0, 1.0, 2), ramp(40, 2.0)])
def test_plot_writes_png(tmp_path, program):
    out = tmp_path / "field.png"
    plot_program(program, out)
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    assert [p.name for p in tmp_path.iterdir()] == ["field.png"]  # no temp file left behind
