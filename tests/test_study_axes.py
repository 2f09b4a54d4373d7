"""`voxfab study grid` over materials and gravity, with robust and profile: each job gives what
`voxfab design` gives with the same options and seed (run through the CLI); a job's key holds a
material by its values (not its path); the keys of specs that do not use the new keys are the keys
the grid made before they existed (pinned hex, computed before this change), so their stored results
are reused; bad values are one line, exit 2, nothing written; the summary shows only what varies."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest

from fab.cli import main
from fab.study.grid import axes, run_grid, summary_columns, write_summary
from fab.study.spec import load_spec
from fab.study.store import ResultStore, job_key

TINY = """\
targets: [quarter_circle]
voxel_lengths_mm: [10]
layers: [1]
method: ea
generations: 2
population: 6
"""
REPO = Path(__file__).resolve().parent.parent
DESIGN_TINY = ["--layers", "1", "--voxel-length-mm", "10", "--method", "ea", "--generations", "2", "--population", "6"]
# The first job of tests/test_study_grid.py's SPEC and of a two-target default spec, keyed by the grid
# before materials/gravity/robust/profile existed (fab/study/grid.py at 0622d9a)
OLD_KEYS = {
    "s.yaml": ["16b7f41dd1e13b7c01e4d198", "9e8b07e5de0e2a583c570dd9", "81dcd91c31569d3cfd8a71e5", "87741ee86fcf0842f22b52c6"],
    "d.yaml": ["de60c4163eea9217c4779c40", "52549883fdb5044445ca3d81"],
}  # fmt: skip
OLD_SPECS = {
    "s.yaml": "targets: [quarter_circle]\nvoxel_lengths_mm: [10, 25]\nlayers: [1]\nseeds: [0, 1]\nmethod: ea\n"
    "generations: 2\npopulation: 6\n",
    "d.yaml": "targets: [quarter_circle, parabola]\nvoxel_lengths_mm: [5]\n",
}


STATES = REPO / "examples" / "dog_trot" / "states_theta10_flat.yaml"


def _ink(tmp_path, name="soft-ink", modulus="200.0", file="soft.yaml"):
    """The shipped paper-ink with another name and shear modulus (M comes from its calibration)."""
    from design.materialfile import resolve_material_path

    text = resolve_material_path("paper-ink").read_text()
    text = text.replace("name: paper-ink", f"name: {name}").replace("shear_modulus_kPa: 300.5", f"shear_modulus_kPa: {modulus}", 1)
    p = tmp_path / file
    p.write_text(text)
    return p


def _spec(tmp_path, text, name="s.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _design(capsys, tmp_path, *args):
    assert main(["design", "quarter_circle", *DESIGN_TINY, *args, "-o", str(tmp_path / "d.yaml"), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("name", sorted(OLD_SPECS))
def test_specs_without_the_new_keys_keep_their_old_keys(tmp_path, name):
    plain = load_spec(_spec(tmp_path, OLD_SPECS[name], name))
    assert [job_key(j) for j in plain.jobs()] == OLD_KEYS[name]
    # the defaults written out hash the same: gravity off, no material, no profile, no robust
    spelled = load_spec(_spec(tmp_path, OLD_SPECS[name] + "gravity: [off]\n", "g-" + name))
    assert [job_key(j) for j in spelled.jobs()] == OLD_KEYS[name]


def test_an_old_store_is_reused_by_a_spec_without_the_new_keys(tmp_path):
    spec = load_spec(_spec(tmp_path, OLD_SPECS["s.yaml"]))
    store = ResultStore(tmp_path / "store")
    old_job = {"field_mT": None, "generations": 2, "layers": 1, "method": "ea", "population": 6, "seed": 0,
               "target": "quarter_circle", "version": 1, "voxel_length_mm": 10.0}  # fmt: skip
    result = {"converged": True, "levels": [0, 0, 0, 0, 1], "fitness": 0.0647, "method": "ea", "evaluations": 73}
    for key in OLD_KEYS["s.yaml"]:  # as the grid stored them before (only the seed and length differ)
        store.put(key, old_job, result)
    run = run_grid(spec, store, serial=True)
    assert (run.computed, run.skipped) == (0, 4) and all(r == result for _j, r in run.rows)


def test_a_material_is_keyed_by_its_values_not_its_path(tmp_path):
    ink = _ink(tmp_path)
    (tmp_path / "sub").mkdir()
    shutil.copy(ink, tmp_path / "sub" / "copy.yaml")
    commented = _ink(tmp_path, file="commented.yaml")
    commented.write_text("# another comment, same values\n" + commented.read_text())
    stiffer = _ink(tmp_path, modulus="210.0", file="stiffer.yaml")

    def key(ref):
        return job_key(load_spec(_spec(tmp_path, TINY + f"materials: [{ref}]\n", "m.yaml")).jobs()[0])

    assert key("soft.yaml") == key("./sub/../soft.yaml") == key("sub/copy.yaml") == key("commented.yaml")
    assert key(stiffer.name) != key("soft.yaml") != key("paper-ink")
    job = load_spec(_spec(tmp_path, TINY + "materials: [soft.yaml]\n", "m.yaml")).jobs()[0]
    from design.materialfile import load_material

    assert job["material"]["sha256"] == load_material(ink).sha256 and str(tmp_path) not in json.dumps(job)


@pytest.mark.parametrize(
    "extra, message",
    [
        ("materials: [nope]\n", "s.yaml: materials: material 'nope': no such file, and not a shipped material"),
        ("materials: [missing.yaml]\n", "missing.yaml: no such file"),
        ("gravity: [sideways]\n", "s.yaml: gravity: must be one of off, down, up, got 'sideways'"),
        ("gravity: [off, 3]\n", "s.yaml: gravity: 3 is not a name"),
        ("robust: 'colour=10%'\n", "s.yaml: robust: unknown parameter 'colour'"),
        ("robust: 'layer_height=10'\n", "s.yaml: robust:"),
        ("robust_objective: mean\n", "s.yaml: robust_objective: only with --robust"),
        ("robust: 'layer_height=10%'\nrobust_samples: 0\n", "s.yaml: robust_samples:"),
        ("robust: 'layer_height=10%'\ngravity: [off, down]\n", "--robust: not with gravity on"),
        ("profile: nope\n", "s.yaml: profile: unknown profile 'nope'"),
        ("material: paper-ink\n", "unknown key 'material'"),
        ("states: [nope.yaml]\n", "s.yaml: states: "),
        (f"states: [{STATES}]\ngravity: [up]\n", "--gravity up: not with --state/--states (multi-state designs take"),
        (f"states: [{STATES}]\nrobust: default\n", "--robust: not with --state/--states (a robust design has one"),
        ("states: [3]\n", "s.yaml: states: 3 is not a name or a file name"),
        ("materials: []\n", "empty grid (materials: no values)"),
    ],
)
def test_bad_new_values_are_one_line_exit_2_and_nothing_written(tmp_path, capsys, extra, message):
    store = tmp_path / "store"
    assert main(["study", "grid", str(_spec(tmp_path, TINY + extra)), "--store", str(store), "--serial"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and "Traceback" not in err, err
    assert not store.exists()


def test_gravity_on_the_inchworm_and_a_material_against_the_profile_are_refused(tmp_path, capsys):
    store = tmp_path / "store"
    bad = TINY.replace("[quarter_circle]", "[quarter_circle, inchworm_half]") + "gravity: [down]\n"
    assert main(["study", "grid", str(_spec(tmp_path, bad)), "--store", str(store), "--serial"]) == 2
    assert "inchworm_half at 10 mm: --gravity down: the inchworm half model's weight" in capsys.readouterr().err
    m90 = re.sub(r"(?m)^  magnetization_kA_m: 70.7", "  magnetization_kA_m: 90.0", _ink(tmp_path).read_text())
    (tmp_path / "m90.yaml").write_text(m90)
    spec = _spec(tmp_path, TINY + "profile: simulated\nmaterials: [m90.yaml]\n")
    assert main(["study", "grid", str(spec), "--store", str(store), "--serial"]) == 2
    err = capsys.readouterr().err.strip()
    assert "M 90 kA/m, but profile 'simulated'" in err and len(err.splitlines()) == 1
    assert not store.exists()


@pytest.mark.slow
def test_materials_by_gravity_equal_voxfab_design_run_directly(tmp_path, capsys):
    ink = _ink(tmp_path)
    spec = load_spec(_spec(tmp_path, TINY + "materials: [paper-ink, soft.yaml]\ngravity: [off, up]\n"))
    store = ResultStore(tmp_path / "store")
    run = run_grid(spec, store, serial=True)
    assert [(j.get("material", {}).get("name"), j.get("gravity", "off")) for j, _r in run.rows] == [
        ("paper-ink", "off"), ("paper-ink", "up"), ("soft-ink", "off"), ("soft-ink", "up")
    ]  # fmt: skip
    fits = set()
    for (job, r), (mat, grav) in zip(run.rows, [("paper-ink", "off"), ("paper-ink", "up"), (ink, "off"), (ink, "up")]):
        d = _design(capsys, tmp_path, "--material", str(mat), "--gravity", grav)
        assert (r["levels"], r["fitness"], r["evaluations"], r["method"]) == (
            d["levels"], d["fitness"], d["evaluations"], d["method"]
        ), job  # fmt: skip
        assert d["material_file"]["sha256"] == job["material"]["sha256"]
        fits.add(r["fitness"])
    assert len(fits) == 4  # every axis changes the result: the comparison is not vacuous
    # the summary gains a material and a gravity column, because they vary
    write_summary(run, store)
    head = (store.root / "summary.csv").read_text().splitlines()[0].split(",")
    assert head[:7] == ["target", "voxel (mm)", "layers", "field (mT)", "material", "gravity", "seed"]


def test_the_summary_of_a_plain_spec_is_what_it_was(tmp_path):
    spec = load_spec(_spec(tmp_path, OLD_SPECS["s.yaml"] + "materials: [paper-ink]\n"))
    from fab.study.grid import SUMMARY_COLUMNS, GridRun

    run = GridRun(tuple((j, {"converged": True, "fitness": 0.1}) for j in spec.jobs()), 0, 4, 0.0, "serial")
    assert summary_columns(run) == SUMMARY_COLUMNS  # one material: it does not vary, no column
    assert axes(run) == {}  # and --json has no "axes"


@pytest.mark.slow
def test_robust_and_profile_jobs_equal_voxfab_design(tmp_path, capsys):
    spec = load_spec(_spec(tmp_path, TINY + "robust: 'layer_height=10%'\nrobust_samples: 8\nprofile: simulated\n"))
    job = spec.jobs()[0]
    assert job["robust"] == {"tolerances": "layer_height=10%", "objective": "worst", "samples": 8}
    assert (job["layer_height_mm"], job["width_mm"], job["magnetization_kA_m"]) == (0.3, 4.8, 70.7)
    run = run_grid(spec, ResultStore(tmp_path / "store"), serial=True)
    r = run.rows[0][1]
    d = _design(capsys, tmp_path, "--robust", "layer_height=10%", "--robust-samples", "8", "--profile", "simulated")
    assert (r["levels"], r["fitness"], r["evaluations"]) == (d["levels"], d["fitness"], d["evaluations"])
    assert r["robust_fitness"] == d["sensitivity"]["worst"] and r["robust_objective"] == "worst"
    assert summary_columns(run)[6] == "robust worst (% RMS/L)"


@pytest.mark.slow
def test_a_local_cluster_over_materials_and_gravity_equals_serial(tmp_path, capsys):
    _ink(tmp_path)
    path = _spec(tmp_path, TINY + "materials: [paper-ink, soft.yaml]\ngravity: [off, down]\n")
    serial = run_grid(load_spec(path), ResultStore(tmp_path / "serial"), serial=True)
    assert main(["study", "grid", str(path), "--store", str(tmp_path / "dask"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["where"] == "local cluster (2 workers)" and doc["computed"] == 4
    assert doc["axes"] == {"material": ["paper-ink", "soft-ink"], "gravity": ["off", "down"]}

    def same(rows):
        return [(j, r["levels"], r["fitness"], r["evaluations"]) for j, r in rows]

    assert same((x["job"], x["result"]) for x in doc["results"]) == same(serial.rows)


@pytest.mark.slow
def test_states_files_under_gravity_equal_voxfab_design_states(tmp_path, capsys):
    foot = STATES.with_name("states_theta10_foot.yaml")
    shutil.copy(foot, tmp_path / "foot.yaml")  # relative to the spec, as targets and materials are
    text = TINY.replace("[quarter_circle]", "[dog_front]").replace("[10]", "[5]").replace("layers: [1]\n", "")
    spec = load_spec(_spec(tmp_path, text + f"states: [{STATES}, foot.yaml]\ngravity: [down]\n"))
    run = run_grid(spec, ResultStore(tmp_path / "store"), serial=True)
    for (job, r), f in zip(run.rows, (STATES, foot)):
        assert job["states"]["name"] == f.stem.replace("states_", "dog-leg-").replace("_", "-")
        assert main(["design", "dog_front", "--voxel-length-mm", "5", "--method", "ea", "--generations", "2",
                     "--population", "6", "--states", str(f), "--gravity", "down", "-o", str(tmp_path / "m.yaml"),
                     "--json"]) == 0  # fmt: skip
        d = json.loads(capsys.readouterr().out)
        assert (r["levels"], r["fitness"], r["evaluations"]) == (d["levels"], d["fitness"], d["evaluations"])
        assert r["states_satisfied"] == [s["satisfied"] for s in d["states"]]
    assert summary_columns(run)[4] == "states"
