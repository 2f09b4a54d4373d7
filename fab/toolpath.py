"""The toolpath IR: an immutable sequence of typed ops, each with provenance.

Coordinates are absolute mm in the plate frame (X along each beam, root to tip; Y across; Z up from
the substrate) and always mean *the tip of the active tool's nozzle*. Tool offsets are applied by
the emitters (machine = plate + active tool's offset); checks derive where the idle nozzle is.
Emitters, checks, the time estimator and decode all read this IR; nothing reparses program text
except the simulated printer.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

Vec3 = tuple[float, float, float]
Ink = Literal["magnetic", "inactive"]
MoveKind = Literal["travel", "lift", "lower", "lead_in", "lead_out", "prime", "park"]


@dataclass(frozen=True)
class Provenance:
    """Where an op comes from: beam on the plate, layer, voxels, filament (None = not applicable)."""

    beam: int | None = None
    layer: int | None = None
    voxels: tuple[int, ...] = ()
    filament: int | None = None


NO_PROV = Provenance()


@dataclass(frozen=True)
class Travel:
    """A non-depositing move of the active nozzle to ``to`` (valve must be closed)."""

    to: Vec3
    feed_mm_s: float
    kind: MoveKind = "travel"
    prov: Provenance = NO_PROV


@dataclass(frozen=True)
class Print:
    """A depositing move from ``start`` (the current position) to ``end`` with ``tool``'s ink.

    ``direction`` is +1 (printed toward +X, "R"), -1 (toward -X, "L") or 0 for an inactive
    filament, whose direction carries no meaning.
    """

    start: Vec3
    end: Vec3
    feed_mm_s: float
    tool: int
    ink: Ink
    direction: int
    prov: Provenance = NO_PROV


@dataclass(frozen=True)
class DispenseOn:
    tool: int
    prov: Provenance = NO_PROV


@dataclass(frozen=True)
class DispenseOff:
    tool: int
    prov: Provenance = NO_PROV


@dataclass(frozen=True)
class Dwell:
    seconds: float
    reason: Literal["start_flow", "stop_flow", "settle", "other"] = "other"
    prov: Provenance = NO_PROV


@dataclass(frozen=True)
class ToolChange:
    """Switch the active tool; ``offset_mm`` is the new tool's offset from tool 0 (machine frame)."""

    from_tool: int
    to_tool: int
    offset_mm: Vec3
    prov: Provenance = NO_PROV


@dataclass(frozen=True)
class OperatorPause:
    """Stop and ask the operator (e.g. a manual ink swap on a one-nozzle machine)."""

    message: str
    ink: Ink | None = None
    prov: Provenance = NO_PROV


@dataclass(frozen=True)
class Comment:
    text: str
    prov: Provenance = NO_PROV


Op = Travel | Print | DispenseOn | DispenseOff | Dwell | ToolChange | OperatorPause | Comment


@dataclass(frozen=True)
class BeamPlacement:
    """Where one beam sits on the plate: root corner (x, y) of its footprint, and its design."""

    index: int
    name: str
    origin_mm: tuple[float, float]
    length_mm: float
    width_mm: float
    layers: int
    layer_height_mm: float
    voxel_length_mm: float
    levels: tuple[int, ...]


@dataclass(frozen=True)
class Toolpath:
    """A compiled job: ops in order plus what they were compiled from."""

    ops: tuple[Op, ...]
    profile: str
    beams: tuple[BeamPlacement, ...]
    start: Vec3 = (0.0, 0.0, 0.0)  # position of the active nozzle before the first op
    start_tool: int = 0
    meta: dict = field(default_factory=dict, compare=False, hash=False)

    def __len__(self) -> int:
        return len(self.ops)

    def prints(self) -> list[Print]:
        return [op for op in self.ops if isinstance(op, Print)]

    def counts(self) -> dict[str, int]:
        """Op counts by type, plus lifts, filaments and tool switches (for summaries)."""
        c: dict[str, int] = {}
        for op in self.ops:
            name = type(op).__name__
            c[name] = c.get(name, 0) + 1
        c["filaments"] = c.get("Print", 0)
        c["lifts"] = sum(1 for op in self.ops if isinstance(op, Travel) and op.kind == "lift")
        c["tool_changes"] = c.get("ToolChange", 0)
        c["operator_pauses"] = c.get("OperatorPause", 0)
        return c

    def motion_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(op_index, start xyz (k,3), end xyz (k,3), feed mm/s (k,)) for every Travel and Print."""
        idx, starts, ends, feeds = [], [], [], []
        pos = self.start
        for i, op in enumerate(self.ops):
            if isinstance(op, Travel):
                idx.append(i)
                starts.append(pos)
                ends.append(op.to)
                feeds.append(op.feed_mm_s)
                pos = op.to
            elif isinstance(op, Print):
                idx.append(i)
                starts.append(pos)
                ends.append(op.end)
                feeds.append(op.feed_mm_s)
                pos = op.end
        return (
            np.asarray(idx, dtype=np.int64),
            np.asarray(starts, dtype=float).reshape(-1, 3),
            np.asarray(ends, dtype=float).reshape(-1, 3),
            np.asarray(feeds, dtype=float),
        )
