"""Synchronising points inside a deposit: bound what a killed host can print twice.

A firmware that answers a move when it is queued (Marlin's planner) confirms nothing until a
synchronising command answers; a host killed in between leaves the board finishing the queued
moves, and the resume (which starts at the first line not known to have run) prints them again. A
valve line already has its sync (``valve.sync_command``), but an inactive serpentine is one long
deposit of up to 2 x rows - 1 print moves with the valve open. ``insert_syncs`` puts a zero dwell
(``G4 P0`` in G-code: Marlin's G4 runs ``planner.synchronize()`` first) after a print move once
``SYNC_EVERY_PRINT_MOVES`` moves or ``SYNC_EVERY_MM`` of deposit have passed since the last sync,
when more of the same deposit follows. It is a Dwell op, so the estimator, the machine model, the
checks and the reader all see the stop it costs. Machines that run each line before answering (the
A3200, the simulated printer: no valve sync command) get none. The re-print this leaves is
``fab.job.resume.reprint_bound``; its measured cost and size are in the README.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from fab.profiles import Profile, valve_sync_command
from fab.toolpath import DispenseOff, DispenseOn, Dwell, Op, OperatorPause, Print, ToolChange

SYNC_EVERY_PRINT_MOVES = 2  # at most this many print moves between two synchronising commands
SYNC_EVERY_MM = 25.0  # ... and at most about this much deposit (a sync after the move that passes it)

_SYNCS = (DispenseOn, DispenseOff, Dwell, OperatorPause, ToolChange)  # ops that stop and synchronise


def queues_moves(profile: Profile) -> bool:
    """True when the machine answers moves before running them (a valve sync command is derived)."""
    return any(valve_sync_command(profile, t) is not None for t in range(len(profile.tools)))


def insert_syncs(
    ops: Sequence[Op],
    profile: Profile,
    *,
    every_moves: int = SYNC_EVERY_PRINT_MOVES,
    every_mm: float = SYNC_EVERY_MM,
) -> list[Op]:
    """``ops`` with a zero Dwell after a print move once ``every_moves`` print moves or ``every_mm``
    of deposit have passed since the last synchronising op, where the next op prints on."""
    if not queues_moves(profile):
        return list(ops)
    out: list[Op] = []
    moves, mm = 0, 0.0
    for k, op in enumerate(ops):
        out.append(op)
        if isinstance(op, _SYNCS):
            moves, mm = 0, 0.0
        elif isinstance(op, Print):
            moves += 1
            mm += math.dist(op.start, op.end)
            nxt = ops[k + 1] if k + 1 < len(ops) else None
            if isinstance(nxt, Print) and (moves >= every_moves or mm >= every_mm):
                out.append(Dwell(0.0, "other", op.prov))
                moves, mm = 0, 0.0
    return out
