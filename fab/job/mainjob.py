"""The main job, ``voxfab run``: design -> compile -> check -> estimate -> print, all left in one folder."""

from __future__ import annotations

import time
from pathlib import Path

from design.sensitivity import SENSITIVITY_COLUMNS, record_rows
from fab.emit.dialect import dialect_of
from fab.errors import EXIT_FAILED, BadInput, VoxfabError
from fab.job.session import PrintOptions, PrintSession, check_writable
from fab.job.ui import HeadlessUI, JobUI, ProgressEvent
from fab.profiles import Profile, ink_material, load_profile, resolve_profile_path
from fab.voxel import filament_rows


def profile_beam(profile: Profile, options: dict) -> dict:
    """``options`` with the beam the profile prints where not given: its layer height, and a width of
    whole filaments (the default 4.8 mm becomes ceil(W / filament width) rows, each one filament wide:
    what the compiler lays down). An explicit --layer-height-mm or --width-mm is kept as given."""
    from design.designfile import DEFAULT_WIDTH_MM

    p, out = profile.process, dict(options)
    if out.get("layer_height_mm") is None:
        out["layer_height_mm"] = p.layer_height_mm
    if out.get("width_mm") is None:
        out["width_mm"] = round(filament_rows(DEFAULT_WIDTH_MM, p.filament_width_mm) * p.filament_width_mm, 9)
    return out


def for_profile(profile: Profile, profile_name: str, options: dict) -> dict:
    """Design ``options`` for the beam ``profile`` prints and its magnetic ink, where not given
    (profile_beam, then profile_ink): what `voxfab run --profile` and `voxfab design --profile` design with."""
    return profile_ink(profile, resolve_profile_path(profile_name), profile_beam(profile, options))


def profile_ink(profile: Profile, profile_path: Path, options: dict) -> dict:
    """``options`` with the M of the profile's magnetic ink: its material file (inks.<ink>.material:
    recorded in the design) or its m_density_kA_m. A --material must agree with it (the same file
    contents, or the same M): the design is for the ink the printer holds; else BadInput."""
    from design.inputs import load_material_option
    from design.request import RequestError

    name = profile.tools[profile.tool_for_ink(True)].ink
    ink, found, out = profile.inks[name], ink_material(profile, name, profile_path), dict(options)
    given = out.get("material")
    if given is None:
        if found is not None:
            out["material"] = str(found[0])
        elif ink.m_density_kA_m is not None:
            out["magnetization_kA_m"] = ink.m_density_kA_m
        return out
    try:
        mf = load_material_option(given)
    except RequestError as exc:
        raise BadInput(str(exc)) from None
    where = f"profile {profile.name!r} (inks.{name}"
    if found is not None and found[1].sha256 != mf.sha256:
        raise BadInput(f"--material {given}: {where}.material) is material {found[1].name}, other values; "
                       f"the design would not be for the ink the printer holds (drop --material or edit the profile)")  # fmt: skip
    m = ink.m_density_kA_m
    if found is None and m is not None and abs(m - mf.material.magnetization_kA_m) > 1e-9 * m:
        raise BadInput(f"--material {given}: M {mf.material.magnetization_kA_m:g} kA/m, but {where}.m_density_kA_m) "
                       f"is {m:g}; make them agree (or set inks.{name}.material)")  # fmt: skip
    return out


def design_step(target: str, options: dict, ui: JobUI):
    """The design library on ``target`` with ``options`` (DesignOptions' names; None = not given),
    its search shown as progress; bad options are BadInput (exit 2), no convergence exit 1."""
    from design.request import DesignOptions, DesignRequest, NotConvergedError, RequestError, design

    try:
        request = DesignRequest.resolve(target, DesignOptions.of(**options))
    except RequestError as exc:
        raise BadInput(str(exc)) from None
    for m in request.warnings:  # before the search, as voxfab design says them
        ui.note(f"voxfab: warning: {m}", "warning")

    t0 = time.perf_counter()

    def progress(st, total: int) -> None:
        rate = st.evals / max(time.perf_counter() - t0, 1e-9)
        ui.progress(ProgressEvent("update", st.gen, total, request.progress_unit,
                                  detail=f"best {st.best:.5f}  {rate:,.0f} evals/s"))  # fmt: skip

    ui.progress(ProgressEvent("start", 0, None, "searching"))
    try:
        result = design(request, progress)
    except RequestError as exc:
        raise BadInput(str(exc)) from None
    except NotConvergedError as exc:
        raise VoxfabError(str(exc)) from None
    finally:
        ui.progress(ProgressEvent("end"))
    for m in result.warnings[len(request.warnings):]:  # the design's own (its weight not negligible)
        ui.note(f"voxfab: warning: {m}", "warning")
    return result


def run_job(
    target: str,
    out: Path,
    *,
    profile_name: str = "simulated",
    port: str | None = None,
    dispenser_port: str | None = None,
    design_options: dict | None = None,
    policy: str = "auto",
    force: bool = False,
    ui: JobUI | None = None,
) -> dict:
    """The main job: design -> compile -> check -> estimate -> print, everything left in ``out``."""
    ui = ui or HeadlessUI()
    from fab.compiler import summary
    from fab.job.prepare import check_policy, prepare
    from fab.plot_toolpath import render_png
    from fab.report import Chart, Table, Text, build_report, write_report

    check_policy(policy)  # before the design step, so a typo costs nothing and writes nothing
    if (out.exists() or out.is_symlink()) and not out.is_dir():  # a FIFO, device, dangling link
        raise BadInput(f"--out {out}: exists and is not a directory")
    names = ("design.yaml", "shape.png", "fitness.png", "beam.gcode", "beam.pgm", "toolpath.png", "report.html",
             "print.log", "print.journal.jsonl", "print.journal.jsonl.plate")  # fmt: skip
    for name in names:  # every file the job leaves, before any work (a FIFO or symlink there is refused)
        check_writable(out / name, "--out")
    if out.exists() and any(out.glob("*.journal.jsonl")):
        raise BadInput(
            f"--out {out}: holds an earlier job's journal; resume it with voxfab print --resume, or pick a new --out"
        )
    profile = load_profile(profile_name)  # files are written atomically, folders made as needed
    design_path, shape_png, history_png = out / "design.yaml", out / "shape.png", out / "fitness.png"
    wanted = for_profile(profile, profile_name, design_options or {})
    ui.note(f"1/5 design {target}", "step")
    result = design_step(target, wanted, ui)
    plots = result.write(design_path, plot=shape_png, history_plot=history_png)
    ui.note(result.text(design_path, plots))
    ui.note("2/5 compile", "step")
    program = out / f"beam{dialect_of(profile).suffix}"
    job = prepare([design_path], profile, policy, naive=True)
    designs = job.designs
    comp, comp_naive = summary(job.toolpath, profile), summary(job.naive, profile)
    toolpath_png = render_png(job.toolpath, profile, title=f"{designs[0].name} on {profile.name}")
    ui.note("3/5 check", "step")
    errors = [f for f in job.findings if f.severity == "error"]
    if errors and not force:
        raise VoxfabError(
            f"checks found {len(errors)} error(s), first: {errors[0].kind}: {errors[0].message}; "
            f"see voxfab check {design_path} --profile {profile.name}",
            exit_code=EXIT_FAILED,
        )
    from design.fileio import write_atomic

    write_atomic(out / "toolpath.png", toolpath_png)
    ui.note("4/5 estimate", "step")
    est = job.estimate
    rep = build_report(job, profile, est, None)
    d = designs[0]
    rep.title = f"voxfab run: {target} on {profile.name}"
    intro = [
        Text(
            f"Design {d.name}: {d.beam.voxels} voxels of {d.beam.voxel_length_mm:g} mm x {d.beam.layers} layers, "
            f"{d.beam.length_mm:g} x {d.beam.width_mm:g} mm, layers {d.beam.layer_height_mm:g} mm, field {d.field.magnitude_mT:g} mT at "
            f"{d.field.angle_deg:g} deg. Levels (root first): {list(d.levels)}. Fitness (RMS distance / L): "
            f"{d.fitness:.5f}; method {d.method}, seed {d.seed}."
        ),
        Chart("Predicted shape against the target", shape_png.read_bytes(), "shape"),
        Table("Sensitivity to the tolerances (fitness RMS/L; docs/robust.md)", SENSITIVITY_COLUMNS,
              record_rows(d.sensitivity) or [["-", "-", "-", "-"]]),
        Chart("Search history", history_png.read_bytes(), "fitness"),
        Chart("Toolpath: filaments per layer", toolpath_png, "toolpath"),
        Table(
            "Compiled layout against the naive one-voxel-at-a-time layout",
            ["", "voxfab", "naive"],
            [[k, comp[k], comp_naive[k]] for k in ("filaments", "lifts", "tool_changes", "operator_pauses",
                                                    "print_length_mm", "travel_length_mm", "ops")],
        ),
        Table(
            "Checks",
            ["severity", "kind", "message"],
            [[f.severity, f.kind, f.message] for f in job.findings] or [["-", "-", "no findings"]],
        ),
    ]  # fmt: skip
    rep.sections[:0] = intro
    ui.note(f"5/5 print on {'the simulated printer' if port is None else port}", "step")
    options = PrintOptions(port=port, dispenser_port=dispenser_port, force=force, program=program,
                           journal_path=out / "print.journal.jsonl", log_path=out / "print.log")  # fmt: skip
    printed = PrintSession(ui, options).run([design_path], profile_name, prepared=job)  # a path stays a path
    rep.add(
        Table(
            "Print",
            ["", ""],
            [[k, v] for k, v in printed.items() if k not in ("program", "journal", "log")],
        )
    )
    report = out / "report.html"
    write_report(rep, report)
    return {
        "out": str(out),
        "design": str(design_path),
        "program": str(program),
        "report": str(report),
        "log": str(out / "print.log"),
        "levels": list(d.levels),
        "layer_height_mm": d.beam.layer_height_mm,
        "width_mm": d.beam.width_mm,
        "material_file": None if d.material_file is None else {"name": d.material_file.name,
                                                               "sha256": d.material_file.sha256},
        "magnetization_kA_m": d.material.magnetization_kA_m,
        "gravity": result.request.gravity,
        "fitness": d.fitness,
        "estimated_time_s": round(est.total_s, 2),
        "compiled": comp,
        "naive": comp_naive,
        "check_errors": len(errors),
        "print": printed,
    }
