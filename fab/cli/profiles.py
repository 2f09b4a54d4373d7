"""`voxfab profiles list|show|validate`: the shipped printer profiles, one in detail, or check a file."""

from __future__ import annotations

import json

import typer
from rich.console import Console
from rich.table import Table

from fab.errors import EXIT_FAILED, BadInput, VoxfabError
from fab.profiles import (
    Profile,
    load_profile,
    profile_sha256,
    profile_to_dict,
    resolve_profile_path,
    shipped_profiles,
)

profiles_app = typer.Typer(
    help="Printer profiles: list the shipped ones, show one, validate a file.\n\n"
    "Example: voxfab profiles show aerotech-a3200-dual",
    no_args_is_help=True,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _load_checked(name_or_path: str) -> Profile:
    """Load a profile strictly and check that programs can be emitted for it (BadInput otherwise)."""
    from fab.emit import check_profile
    from fab.profiles import check_line_fit

    profile = load_profile(name_or_path)
    try:
        check_profile(profile)
        check_line_fit(profile)  # its longest line must fit its own receive buffer
    except BadInput as exc:
        raise BadInput(f"{resolve_profile_path(name_or_path)}: {exc}") from None
    return profile


def _summary(profile: Profile) -> dict:
    tools = [
        {
            "name": t.name,
            "ink": t.ink,
            "magnetised": profile.inks[t.ink].magnetised,
            "offset_mm": list(t.offset_mm),
            "valve": t.valve.kind,
        }
        for t in profile.tools
    ]
    return {
        "name": profile.name,
        "description": profile.description,
        "dialect": profile.dialect.name,
        "tools": tools,
        "manual_swap": profile.manual_swap,
        "connection": profile.connection.kind,
        "port": profile.connection.port,
        "profile_sha256": profile_sha256(profile),
    }


@profiles_app.command("list")
def list_profiles(
    json_out: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
) -> None:
    """List the shipped profiles (a broken one is listed with its error, and the exit code is 1).

    Example: voxfab profiles list --json
    """
    rows = []
    for name in shipped_profiles():
        try:
            rows.append({"ok": True, **_summary(_load_checked(name))})
        except VoxfabError as exc:
            rows.append({"ok": False, "name": name, "error": str(exc)})
    if json_out:
        typer.echo(json.dumps(rows, indent=2))
    else:
        table = Table(title="shipped printer profiles")
        for col in ("name", "dialect", "tools", "connection"):
            table.add_column(col, overflow="fold", no_wrap=col == "name")
        for r in rows:
            if not r["ok"]:
                table.add_row(r["name"], "-", f"[red]invalid: {r['error']}[/red]", "-")
                continue
            tools = ", ".join(f"{t['name']}:{t['ink']}" for t in r["tools"])
            if r["manual_swap"]:
                tools += " (manual swap)"
            conn = r["connection"] + (f" {r['port']}" if r["port"] else "")
            table.add_row(r["name"], r["dialect"], tools, conn)
        Console().print(table)
    if not all(r["ok"] for r in rows):
        raise typer.Exit(EXIT_FAILED)


def _kv_table(title: str, items: dict) -> Table:
    t = Table(title=title, show_header=False, title_justify="left")
    t.add_column("key", style="bold")
    t.add_column("value", overflow="fold")
    for k, v in items.items():
        t.add_row(k, json.dumps(v) if isinstance(v, (list, dict)) else str(v))
    return t


def _tools_table(profile: Profile) -> Table:
    tools = Table(title="tools", title_justify="left")
    for col in ("#", "name", "ink", "offset_mm", "valve", "nozzle ID/OD mm", "dispenser"):
        tools.add_column(col, overflow="fold")
    for i, t in enumerate(profile.tools):
        v = t.valve
        valve = (
            f"$DO[{v.output}]"
            if v.kind == "digital_output"
            else f"{v.on_command} / {v.off_command}"
            if v.kind == "mcode"
            else v.kind
        )
        tools.add_row(
            str(i),
            t.name,
            t.ink,
            json.dumps(list(t.offset_mm)),
            valve,
            f"{t.nozzle.inner_diameter_mm}/{t.nozzle.outer_diameter_mm}",
            t.dispenser or "-",
        )
    return tools


def _inks_table(profile: Profile) -> Table:
    inks = Table(title="inks", title_justify="left")
    for col in ("ink", "magnetised", "pressure_psi", "direction_sign", "m_density_kA_m"):
        inks.add_column(col)
    for k, ink in profile.inks.items():
        inks.add_row(
            k, str(ink.magnetised), str(ink.pressure_psi), str(ink.direction_sign), str(ink.m_density_kA_m)
        )
    return inks


@profiles_app.command("show")
def show(
    name: str = typer.Argument(..., help="A shipped profile name or a path to a profile YAML."),
    json_out: bool = typer.Option(False, "--json", help="Print every field (defaults included) as JSON."),
) -> None:
    """Show every setting of one profile and its profile_sha256 (what program headers pin).

    Example: voxfab profiles show marlin-pneumatic
    """
    profile = _load_checked(name)
    data = profile_to_dict(profile)
    digest = profile_sha256(profile)
    if json_out:
        out = {"path": str(resolve_profile_path(name)), "profile_sha256": digest, "profile": data}
        typer.echo(json.dumps(out, indent=2))
        return
    con = Console()
    con.print(f"[bold]{profile.name}[/bold]: {profile.description}")
    con.print(f"file {resolve_profile_path(name)}  profile_sha256 {digest}")
    con.print(_kv_table("dialect", data["dialect"]))
    axes = Table(title="motion: axes (machine frame)", title_justify="left")
    for col in ("axis", "min_mm", "max_mm", "max_speed_mm_s", "max_accel_mm_s2"):
        axes.add_column(col)
    for ax in ("x", "y", "z"):
        a = data["motion"][ax]
        axes.add_row(
            ax.upper(), *(str(a[k]) for k in ("min_mm", "max_mm", "max_speed_mm_s", "max_accel_mm_s2"))
        )
    con.print(axes)
    con.print(_kv_table("motion", {k: v for k, v in data["motion"].items() if k not in ("x", "y", "z")}))
    con.print(_kv_table("process", data["process"]))
    con.print(_tools_table(profile))
    con.print(_inks_table(profile))
    for k, d in (data.get("dispensers") or {}).items():
        con.print(_kv_table(f"dispenser {k}", d))
    con.print(_kv_table("connection", data["connection"]))


@profiles_app.command("validate")
def validate(
    path: str = typer.Argument(..., help="Path to a profile YAML (or a shipped name)."),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """Validate a profile file strictly: prints 'ok ...' (exit 0) or one error line naming file and key (exit 2).

    Example: voxfab profiles validate my-printer.yaml
    """
    try:
        profile = _load_checked(path)
    except BadInput as exc:
        if json_out:
            typer.echo(json.dumps({"ok": False, "path": path, "error": str(exc)}))
        raise
    digest = profile_sha256(profile)
    if json_out:
        typer.echo(json.dumps({"ok": True, "path": path, "name": profile.name, "profile_sha256": digest}))
    else:
        typer.echo(f"ok {path}: profile {profile.name!r} ({profile.dialect.name}), profile_sha256 {digest}")


def register(app: typer.Typer) -> None:
    """Add `voxfab profiles ...` to the voxfab app."""
    app.add_typer(profiles_app, name="profiles")
