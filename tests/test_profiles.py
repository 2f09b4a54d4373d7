"""Printer profiles: shipped ones load, strict validation of every key (mutations), the profile hash, CLI."""

from __future__ import annotations

import copy
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from design.validate import from_dict
from fab.cli import main
from fab.emit import check_profile
from fab.errors import BadInput
from fab.profiles import (
    PROFILE_DIR,
    Profile,
    canonical_yaml,
    load_profile,
    profile_sha256,
    shipped_profiles,
)

SHIPPED = ["aerotech-a3200-dual", "marlin-pneumatic", "simulated"]


def test_shipped_profiles_load_and_can_be_emitted():
    assert shipped_profiles() == SHIPPED
    for name in SHIPPED:
        p = load_profile(name)
        assert p.name == name  # the name inside the file is its stem
        check_profile(p)


def test_shipped_profiles_say_what_the_issue_asks():
    aero = load_profile("aerotech-a3200-dual")
    assert aero.dialect.name == "aerobasic" and "G76" in aero.dialect.start
    assert [t.valve.kind for t in aero.tools] == ["digital_output", "digital_output"]
    assert aero.tools[1].offset_mm == (50.0, 0.0, 0.0)
    assert {t.dispenser for t in aero.tools} == set(aero.dispensers) and len(aero.dispensers) == 2
    assert all(d.kind == "ultimus" for d in aero.dispensers.values())
    assert aero.connection.kind == "aerotech" and aero.connection.port == "socket://127.0.0.1:8000"
    assert aero.motion.command_overhead_s > 0
    marlin = load_profile("marlin-pneumatic")
    assert marlin.manual_swap and marlin.dialect.name == "gcode" and marlin.dialect.pause == "M0 {message}"
    assert marlin.tools[0].valve.kind == "mcode"
    c = marlin.connection
    assert (c.kind, c.baudrate, c.rx_buffer_bytes) == ("gcode-serial", 115200, 127)
    assert marlin.motion.junction == "deviation" and marlin.motion.junction_deviation_mm > 0
    assert marlin.process.ink_swap_s > 0
    sim = load_profile("simulated")
    assert sim.connection.kind == "simulated" and len(sim.tools) == 2
    for p in (aero, marlin, sim):
        assert p.tool_for_ink(True) is not None  # a magnetised ink on some tool
        inactive = [k for k, ink in p.inks.items() if not ink.magnetised]
        assert inactive, p.name


# -- mutations of every key of every shipped profile -------------------------------------------------
def _walk(node, path, cls):
    """Yield (path, key-list, field_required) for every key of dataclass mappings in a profile tree."""
    import typing

    hints = {f.name: f for f in dataclasses.fields(cls)}
    types = typing.get_type_hints(cls)
    for key, value in node.items():
        f = hints[key]
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        dotted = f"{path}.{key}" if path else key
        yield dotted, [*_keys(path), key], required
        tp = types[key]
        inner = _dataclass_of(tp)
        if inner is not None and isinstance(value, dict):
            yield from _walk(value, dotted, inner)
        elif typing.get_origin(tp) is tuple and isinstance(value, list):
            item = _dataclass_of(typing.get_args(tp)[0])
            if item is not None:
                for i, v in enumerate(value):
                    yield from _walk(v, f"{dotted}[{i}]", item)
        elif _dict_of(tp) is not None and isinstance(value, dict):
            for k, v in value.items():
                yield from _walk(v, f"{dotted}.{k}", _dict_of(tp))


def _keys(path):
    out = []
    for part in path.replace("[", ".[").split(".") if path else []:
        out.append(int(part[1:-1]) if part.startswith("[") else part)
    return out


def _dataclass_of(tp):
    import typing

    if typing.get_origin(tp) in (dict, tuple, list):
        return None
    for cand in (tp, *typing.get_args(tp)):
        if dataclasses.is_dataclass(cand):
            return cand
    return None


def _dict_of(tp):
    import typing

    for cand in (tp, *typing.get_args(tp)):
        if typing.get_origin(cand) is dict:
            vt = typing.get_args(cand)[1]
            return vt if dataclasses.is_dataclass(vt) else None
    return None


def _get(tree, keys):
    for k in keys:
        tree = tree[k]
    return tree


def _write(tmp_path, data, name="mutated.yaml"):
    path = tmp_path / name
    path.write_text(yaml.dump(data, Dumper=getattr(yaml, "CSafeDumper", yaml.SafeDumper), sort_keys=False))
    return path


@pytest.mark.slow
@pytest.mark.parametrize("name", SHIPPED)
def test_every_key_missing_unknown_or_ill_typed_is_an_error_naming_file_and_key(tmp_path, name):
    base = yaml.safe_load((PROFILE_DIR / f"{name}.yaml").read_text())
    checked = {"missing": 0, "unknown": 0, "type": 0}
    seen_parents: set[str] = set()
    for dotted, keys, required in _walk(base, "", Profile):
        parent_keys, leaf = keys[:-1], keys[-1]
        # missing: a required key -> "<file>: <key>: missing key"; an optional one -> still loads
        data = copy.deepcopy(base)
        del _get(data, parent_keys)[leaf]
        path = _write(tmp_path, data)
        if required:
            with pytest.raises(BadInput) as exc:
                load_profile(str(path))
            assert str(exc.value) == f"{path}: {dotted}: missing key", str(exc.value)
            checked["missing"] += 1
        else:  # optional: loads, unless another field needs it (then the error names the enclosing key)
            try:
                load_profile(str(path))
            except BadInput as exc:
                msg = str(exc)
                named = msg.removeprefix(f"{path}: ").split(":")[0]
                assert msg.startswith(f"{path}: ") and named, msg
                assert dotted.startswith(named) or str(leaf).rstrip("s") in msg, msg
        # unknown: a sibling key nobody knows (once per mapping)
        bogus = ".".join([*dotted.split(".")[:-1], "bogus_key"]) if "." in dotted else "bogus_key"
        if bogus not in seen_parents:
            seen_parents.add(bogus)
            data = copy.deepcopy(base)
            _get(data, parent_keys)["bogus_key"] = 1
            path = _write(tmp_path, data)
            with pytest.raises(BadInput) as exc:
                load_profile(str(path))
            assert str(exc.value).startswith(f"{path}: {bogus}: unknown key (allowed: "), str(exc.value)
            checked["unknown"] += 1
        # ill-typed: a mapping becomes text, a list a number, a scalar a list
        value = _get(base, keys)
        wrong = "text" if isinstance(value, dict) else 7 if isinstance(value, list) else [1, 2]
        data = copy.deepcopy(base)
        _get(data, parent_keys)[leaf] = wrong
        path = _write(tmp_path, data)
        with pytest.raises(BadInput) as exc:
            load_profile(str(path))
        msg = str(exc.value)
        assert msg.startswith(f"{path}: {dotted}"), msg
        assert "expected" in msg or "must be one of" in msg, msg
        checked["type"] += 1
    assert checked["missing"] >= 25 and checked["type"] >= 60 and checked["unknown"] >= 10, checked


def test_hand_picked_errors_read_well(tmp_path):
    base = yaml.safe_load((PROFILE_DIR / "aerotech-a3200-dual.yaml").read_text())
    cases = [
        (("process", "filament_width_mm"), None, "process.filament_width_mm: missing key"),
        (("tools", 1, "valve", "output"), "one", "tools[1].valve.output: expected an integer, got 'one'"),
        (("motion", "x", "max_speed_mm_s"), "fast", "motion.x.max_speed_mm_s: expected a number, got 'fast'"),
        (("dialect", "name"), "rs274", "dialect.name: must be one of 'gcode', 'aerobasic', got 'rs274'"),
        (
            ("inks", "magnetic", "magnetised"),
            "yes",
            "inks.magnetic.magnetised: expected true or false, got 'yes'",
        ),
        (("tools", 0, "offset_mm"), [0, 0], "tools[0].offset_mm: expected 3 items, got 2"),
        (("tools", 0, "ink"), "glue", "unknown ink 'glue'"),
        (("tools", 0, "valve", "output"), None, "valve kind digital_output needs output"),
        (("dialect", "decimals"), 9, "decimals must be 0..6"),
        (("dialect", "pause"), "MSGPAUSE 0", "pause must contain {message}"),
        (("motion", "z", "max_mm"), -5.0, "motion.z: max_mm -5.0 must exceed min_mm 0.0"),
    ]
    for keys, value, expected in cases:
        data = copy.deepcopy(base)
        parent = _get(data, keys[:-1])
        if value is None and keys[-1] != "output":
            del parent[keys[-1]]
        else:
            parent[keys[-1]] = value
        path = _write(tmp_path, data)
        with pytest.raises(BadInput) as exc:
            load_profile(str(path))
        assert str(exc.value).startswith(str(path)) and expected in str(exc.value), (expected, str(exc.value))


def test_unreadable_profiles(tmp_path):
    with pytest.raises(BadInput, match="unknown profile 'nope'"):
        load_profile("nope")
    with pytest.raises(BadInput, match="no such profile file"):
        load_profile(str(tmp_path / "missing.yaml"))
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(BadInput, match="not valid YAML"):
        load_profile(str(bad))
    bad.write_text("- a list\n")
    with pytest.raises(BadInput, match="expected a mapping"):
        load_profile(str(bad))


# -- the profile hash --------------------------------------------------------------------------------
def test_profile_hash_ignores_spelling_but_not_meaning(tmp_path):
    text = (PROFILE_DIR / "simulated.yaml").read_text()
    p0 = load_profile("simulated")
    # same meaning written differently: no comments, keys reversed, ints for floats, defaults spelled out
    data = yaml.safe_load(text)
    data = dict(reversed(list(data.items())))
    data["motion"]["x"]["max_mm"] = 200  # int, was 200.0
    data["dialect"]["decimals"] = 4  # the default, spelled out
    data["connection"]["timeout_s"] = 5.0  # the default, spelled out
    same = _write(tmp_path, data, "same.yaml")
    assert profile_sha256(load_profile(str(same))) == profile_sha256(p0)
    data["process"]["print_speed_mm_s"] = 5.5
    other = _write(tmp_path, data, "other.yaml")
    assert profile_sha256(load_profile(str(other))) != profile_sha256(p0)
    digests = {profile_sha256(load_profile(n)) for n in SHIPPED}
    assert len(digests) == 3 and all(len(d) == 64 and int(d, 16) >= 0 for d in digests)


@pytest.mark.parametrize("name", SHIPPED)
def test_canonical_yaml_loads_back_to_the_same_profile(name):
    p = load_profile(name)
    assert from_dict(Profile, yaml.safe_load(canonical_yaml(p)), "canonical") == p


# -- CLI -----------------------------------------------------------------------------------------------
def test_cli_list(capsys):
    assert main(["profiles", "list"]) == 0
    out = capsys.readouterr().out
    assert all(n in out for n in SHIPPED) and "(manual" in out
    assert main(["profiles", "list", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == SHIPPED and all(r["ok"] for r in rows)
    aero = rows[0]
    assert aero["dialect"] == "aerobasic" and aero["tools"][1]["offset_mm"] == [50.0, 0.0, 0.0]
    assert aero["profile_sha256"] == profile_sha256(load_profile("aerotech-a3200-dual"))


def test_cli_show(capsys):
    assert main(["profiles", "show", "marlin-pneumatic"]) == 0
    out = capsys.readouterr().out
    assert (
        "M42 P6 S255" in out
        and "rx_buffer_bytes" in out
        and profile_sha256(load_profile("marlin-pneumatic")) in out
    )
    assert main(["profiles", "show", "aerotech-a3200-dual", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["profile"]["tools"][0]["valve"] == {
        "kind": "digital_output",
        "output": 0,
        "on_command": None,
        "off_command": None,
        "switch_s": 0.01,
        "sync_command": None,
    }
    assert data["profile_sha256"] == profile_sha256(load_profile("aerotech-a3200-dual"))
    assert main(["profiles", "show", "no-such-printer"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("voxfab: error: unknown profile 'no-such-printer'") and err.count("\n") == 1


def test_cli_validate(tmp_path, capsys):
    good = PROFILE_DIR / "simulated.yaml"
    assert main(["profiles", "validate", str(good)]) == 0
    assert capsys.readouterr().out.startswith("ok ")
    assert main(["profiles", "validate", str(good), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["ok"] is True
    data = yaml.safe_load(good.read_text())
    del data["process"]["layer_height_mm"]
    bad = _write(tmp_path, data, "bad.yaml")
    assert main(["profiles", "validate", str(bad)]) == 2
    cap = capsys.readouterr()
    assert cap.out == "" and cap.err == f"voxfab: error: {bad}: process.layer_height_mm: missing key\n"
    assert main(["profiles", "validate", str(bad), "--json"]) == 2
    cap = capsys.readouterr()
    assert json.loads(cap.out)["ok"] is False and cap.err.count("\n") == 1
    # loads, but no program could be written for it: G-code with digital-output valves
    data = yaml.safe_load(good.read_text())
    data["tools"][0]["valve"] = {"kind": "digital_output", "output": 3}
    unemittable = _write(tmp_path, data, "unemittable.yaml")
    assert main(["profiles", "validate", str(unemittable)]) == 2
    assert "must be mcode for G-code" in capsys.readouterr().err


def test_cli_help_has_examples(capsys):
    for cmd in ("list", "show", "validate"):
        assert main(["profiles", cmd, "--help"]) == 0
        assert "Example: voxfab profiles" in capsys.readouterr().out


@pytest.mark.slow
def test_cli_exit_codes_in_a_real_process(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\n")
    root = Path(__file__).resolve().parent.parent
    r = subprocess.run(
        [sys.executable, "-m", "fab.cli", "profiles", "validate", str(bad)],
        capture_output=True,
        text=True,
        cwd=root,
        timeout=60,
    )
    assert r.returncode == 2 and r.stdout == ""
    assert (
        r.stderr.startswith(f"voxfab: error: {bad}: ")
        and "missing key" in r.stderr
        and "Traceback" not in r.stderr
    )


def test_cli_list_marks_a_broken_shipped_profile_and_exits_1(tmp_path, monkeypatch, capsys):
    import fab.profiles as profiles_mod

    (tmp_path / "good.yaml").write_text(
        (PROFILE_DIR / "simulated.yaml").read_text().replace("name: simulated", "name: good")
    )
    (tmp_path / "broken.yaml").write_text("name: broken\n")
    monkeypatch.setattr(profiles_mod, "PROFILE_DIR", tmp_path)
    assert main(["profiles", "list", "--json"]) == 1
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)}
    assert rows["good"]["ok"] is True
    assert rows["broken"]["ok"] is False and "missing key" in rows["broken"]["error"]
