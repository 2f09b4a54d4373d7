"""Small toolpaths built by hand from fab.toolpath ops (no compiler): the golden-file inputs.

Beam 0 on the plate at origin (20, 20): 2 voxels of 2 mm, 0.96 mm wide (2 filaments of 0.48 mm), 2
layers of 0.3 mm. Layer 0 is magnetised: voxel 0 printed toward +X (R), voxel 1 toward -X (L), one
filament per voxel and Y row, each with valve on, start dwell, print, valve off, stop dwell, lift.
Layer 1 is inactive ink, one serpentine filament pair across both voxels.
"""

from __future__ import annotations

from fab.toolpath import (
    BeamPlacement,
    Comment,
    DispenseOff,
    DispenseOn,
    Dwell,
    OperatorPause,
    Print,
    Provenance,
    ToolChange,
    Toolpath,
    Travel,
)

X0, Y0 = 20.0, 20.0
VOXEL = 2.0
PITCH = 0.48
H = 0.3
LIFT = 1.0
SAFE_Z = 10.0
PRINT_F, TRAVEL_F, Z_F = 5.0, 20.0, 5.0


def _filament(ops, x_from, x_to, y, z, tool, ink, direction, prov):
    ops.append(Travel((x_from, y, z + LIFT), TRAVEL_F, "travel", prov))
    ops.append(Travel((x_from, y, z), Z_F, "lower", prov))
    ops.append(DispenseOn(tool, prov))
    ops.append(Dwell(0.25, "start_flow", prov))
    ops.append(Print((x_from, y, z), (x_to, y, z), PRINT_F, tool, ink, direction, prov))
    ops.append(DispenseOff(tool, prov))
    ops.append(Dwell(0.15, "stop_flow", prov))
    ops.append(Travel((x_to, y, z + LIFT), Z_F, "lift", prov))


def handbuilt(profile_name: str, *, two_tools: bool = True, t1_offset=(30.0, 0.0, 0.0)) -> Toolpath:
    """The hand-built job; with one tool, the inactive layer is printed by T0 after an ink swap."""
    ops: list = [Comment("hand-built golden job"), Travel((X0, Y0, SAFE_Z), TRAVEL_F, "travel")]
    z0 = H
    fil = 0
    for row in range(2):
        y = Y0 + (row + 0.5) * PITCH
        # voxel 0: R (toward +X); voxel 1: L (toward -X)
        _filament(ops, X0, X0 + VOXEL, y, z0, 0, "magnetic", 1, Provenance(0, 0, (0,), fil))
        fil += 1
        _filament(ops, X0 + 2 * VOXEL, X0 + VOXEL, y, z0, 0, "magnetic", -1, Provenance(0, 0, (1,), fil))
        fil += 1
    ops.append(Travel((X0 + VOXEL, Y0 + 1.5 * PITCH, SAFE_Z), Z_F, "lift"))
    if two_tools:
        ops.append(ToolChange(0, 1, t1_offset))
        tool = 1
    else:
        ops.append(OperatorPause("load the inactive ink syringe, then resume", "inactive"))
        tool = 0
    z1 = 2 * H
    prov = Provenance(0, 1, (0, 1), fil)
    ya, yb = Y0 + 0.5 * PITCH, Y0 + 1.5 * PITCH
    ops.append(Travel((X0, ya, z1 + LIFT), TRAVEL_F, "travel", prov))
    ops.append(Travel((X0, ya, z1), Z_F, "lower", prov))
    ops.append(DispenseOn(tool, prov))
    ops.append(Dwell(0.25, "start_flow", prov))
    ops.append(Print((X0, ya, z1), (X0 + 2 * VOXEL, ya, z1), PRINT_F, tool, "inactive", 0, prov))
    ops.append(Print((X0 + 2 * VOXEL, ya, z1), (X0 + 2 * VOXEL, yb, z1), PRINT_F, tool, "inactive", 0, prov))
    ops.append(Print((X0 + 2 * VOXEL, yb, z1), (X0, yb, z1), PRINT_F, tool, "inactive", 0, prov))
    ops.append(DispenseOff(tool, prov))
    ops.append(Dwell(0.15, "stop_flow", prov))
    ops.append(Travel((X0, yb, z1 + LIFT), Z_F, "lift", prov))
    ops.append(Travel((X0, yb, SAFE_Z), Z_F, "lift"))
    for t in range(2 if two_tools else 1):
        ops.append(DispenseOff(t))
    ops.append(Travel((0.0, 0.0, 30.0), TRAVEL_F, "park"))
    beam = BeamPlacement(0, "golden", (X0, Y0), 2 * VOXEL, 2 * PITCH, 2, H, VOXEL, (1, -1))
    return Toolpath(tuple(ops), profile_name, (beam,), start=(0.0, 0.0, 0.0), start_tool=0)
