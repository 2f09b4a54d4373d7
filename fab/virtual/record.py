"""What a virtual firmware did, for an operator rehearsing a print (`voxfab simulator serve --log DIR`).

``write_record(folder, firmware, kind, profile)`` writes, each file atomically (temp + rename):

- ``lines.txt``: every command the firmware accepted, in the order it took them (Marlin: parsed,
  a move queued; A3200: every line received; Ultimus: every packet payload accepted);
- ``ran.txt`` (Marlin): what the machine did, in Marlin's order (M42 ahead of queued moves);
- ``deposits.csv``: every filament segment deposited, with its tool and ink (plate mm);
- ``state.json``: the final machine state (position, valves, tool, inks, homed, clock, safe),
  the counts (lines, deposits, deposit mm by ink, resets, protocol errors, lost moves, faults
  injected) and the deposits again;
- ``state.txt``: the same, for reading.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

from design.fileio import write_atomic
from fab.errors import BadInput


def check_log_dir(folder: Path) -> None:
    """BadInput (before anything is served) unless ``folder`` is or can be made a writable folder."""
    if folder.exists() and not folder.is_dir():
        raise BadInput(f"--log {folder}: exists and is not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / ".voxfab-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise BadInput(f"--log {folder}: cannot write there ({exc.strerror or exc})") from None


def _deposits(fw) -> list:
    plate = getattr(fw, "plate", None)
    if plate is not None:  # the virtual Marlin's plate outlives its resets
        return list(plate)
    machine = getattr(fw, "machine", None)
    return list(machine.deposits) if machine is not None else []


def _accepted(fw) -> list[str]:
    if hasattr(fw, "executed"):
        return list(fw.executed)
    state = getattr(fw, "state", None)
    for name in ("received", "commands"):
        if state is not None and hasattr(state, name):
            return list(getattr(state, name))
    return []


def record(fw, kind: str, profile) -> dict:
    """The firmware's record as one JSON-able dict (what ``state.json`` holds)."""
    deps = _deposits(fw)
    by_ink: dict[str, float] = {}
    rows = []
    for d in deps:
        length = math.dist(d.start_xyz_plate, d.end_xyz_plate)
        by_ink[str(d.ink)] = by_ink.get(str(d.ink), 0.0) + length
        rows.append({"tool": d.tool, "ink": d.ink, "start_mm": list(d.start_xyz_plate),
                     "end_mm": list(d.end_xyz_plate), "length_mm": round(length, 6)})  # fmt: skip
    out: dict = {"kind": kind, "profile": profile.name, "lines_accepted": len(_accepted(fw))}
    if hasattr(fw, "ran"):
        out["lines_ran"] = len(fw.ran)
    m = getattr(fw, "machine", None)
    if m is not None:
        out["machine"] = {
            "position_mm": [round(v, 6) for v in m.position_mm], "valves_open": sorted(m.open_valves),
            "active_tool": m.active_tool, "tool_inks": list(m.tool_inks), "homed": sorted(m.homed),
            "halted": m.halted, "paused_for_operator": m.paused_for_operator,
            "clock_s": round(m.clock_s, 6), "safe": m.is_safe(),
        }  # fmt: skip
    state = getattr(fw, "state", None)
    if kind == "ultimus" and state is not None:
        out["dispenser"] = {"pressure_psi": state.pressure_psi, "mode": state.mode,
                            "dispensing": state.dispensing, "shots": state.shots,
                            "rejected": len(state.rejected)}  # fmt: skip
    firmware = {k: getattr(fw, k) for k in ("resets", "errors_sent", "overflow_bytes") if hasattr(fw, k)}
    if hasattr(fw, "lost_moves"):
        firmware["lost_moves"] = list(fw.lost_moves)
    if getattr(fw, "injected", None):
        firmware["faults_injected"] = dict(fw.injected)
    if state is not None and hasattr(state, "fault_text"):
        firmware.update(faulted=state.faulted, fault_text=state.fault_text, aborts=state.aborts)
    out["firmware"] = firmware
    out["deposits"] = len(rows)
    out["deposit_mm_by_ink"] = {k: round(v, 3) for k, v in sorted(by_ink.items())}
    out["deposit_list"] = rows
    return out


def _text(rec: dict) -> str:
    """``state.txt``: the record for reading."""
    lines = [f"virtual {rec['kind']} for profile {rec['profile']}",
             f"lines accepted: {rec['lines_accepted']}"]  # fmt: skip
    if "lines_ran" in rec:
        lines.append(f"lines run by the machine: {rec['lines_ran']}")
    m = rec.get("machine")
    if m is not None:
        x, y, z = m["position_mm"]
        valves = ", ".join(f"T{t}" for t in m["valves_open"]) or "all closed"
        inks = ", ".join(f"T{t} {ink}" for t, ink in enumerate(m["tool_inks"]))
        lines += [
            f"position: X{x:g} Y{y:g} Z{z:g} mm (machine)", f"valves: {valves}",
            f"active tool: T{m['active_tool']}; inks: {inks}",
            f"homed: {' '.join(m['homed']) or 'no axis'}; machine time {m['clock_s']:.1f} s",
            "safe: valves closed, nozzle at safe Z" if m["safe"] else "NOT safe: a valve open or the nozzle low",
        ]  # fmt: skip
        if m["halted"]:
            lines.append("halted (M112 / kill)")
        if m["paused_for_operator"]:
            lines.append(f"waiting for the operator: {m['paused_for_operator']}")
    if "dispenser" in rec:
        d = rec["dispenser"]
        lines.append(f"dispenser: {d['pressure_psi']:g} psi, {d['mode']} mode, {d['shots']} shots")
    lines.append(f"deposits: {rec['deposits']}")
    lines += [f"  {ink}: {mm:g} mm" for ink, mm in rec["deposit_mm_by_ink"].items()]
    lines += [f"{k.replace('_', ' ')}: {v}" for k, v in rec["firmware"].items() if k != "lost_moves"]
    if rec["firmware"].get("lost_moves"):
        lines.append(f"queued moves lost (reset, M112, M410): {len(rec['firmware']['lost_moves'])}")
    return "\n".join(lines) + "\n"


def write_record(folder: Path, fw, kind: str, profile) -> list[Path]:
    """Write the firmware's record into ``folder`` (see the module docstring); the paths written."""
    folder.mkdir(parents=True, exist_ok=True)
    rec = record(fw, kind, profile)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["n", "tool", "ink", "x0_mm", "y0_mm", "z0_mm", "x1_mm", "y1_mm", "z1_mm", "length_mm"])
    for n, d in enumerate(rec["deposit_list"]):
        w.writerow([n, d["tool"], d["ink"], *(f"{v:g}" for v in d["start_mm"] + d["end_mm"]), f"{d['length_mm']:g}"])
    files = {
        "lines.txt": "".join(f"{t}\n" for t in _accepted(fw)),
        "deposits.csv": buf.getvalue(),
        "state.json": json.dumps(rec, indent=2) + "\n",
        "state.txt": _text(rec),
    }
    if hasattr(fw, "ran"):
        files["ran.txt"] = "".join(f"{t}\n" for t in fw.ran)
    out = []
    for name, text in files.items():
        write_atomic(folder / name, text)
        out.append(folder / name)
    return out
