"""Voxel levels <-> layer stacks (L/R/I per layer) and the compiler's choice of stack.

A voxel of n layers is a stack, bottom layer first, of symbols: "R" (printed toward +X), "L" (printed
toward -X) or "I" (inactive ink). A magnetised layer's magnetization along X is
``direction_sign * print_direction`` (R = +1, L = -1), where ``direction_sign`` is the magnetised ink's
calibration in the printer profile. Hence (design level > 0 = magnetization along +X):

    level = direction_sign * (#R - #L)

(The paper, and DESIGN.md section 2, count "left" as positive; voxfab's design file counts +X as
positive, and the profile's ``direction_sign`` ties either ink magnetisation to the print direction.)

Policies for the layers a level leaves over (n - |level|):
- ``inactive``: all of them inactive ink;
- ``cancel``: as L/R pairs (net zero), one I left when n - |level| is odd; magnetised ink only;
- ``auto``: any mix of pairs and I, whichever prints fastest (see ``StackCosts``).

For every policy the layer order of each voxel is chosen by a dynamic programme over the beam's
voxels that minimises the estimated print time of the beam (``StackCosts``): each change of symbol
between adjacent voxels in a layer breaks a continuous filament run (a magnetised run costs one
valve/lift cycle per filament row; an inactive run one serpentine), each magnetised voxel layer costs
its travel back, and each ink switch costs a tool change (or an operator's syringe swap). Ink switches
are a whole-layer property, so the DP is repeated for each number c of layers allowed to hold inactive
ink, the result's layers are permuted (the DP cost is permutation invariant) to the order with the
fewest switches, and the cheapest total (DP cost + switch cost) wins; ties keep the canonical order.
The run/voxel part is an exact optimum; the switch part is a heuristic (it matched brute force on the
test cases in tests/test_voxel.py).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np

from fab.errors import BadInput

Symbol = Literal["L", "R", "I"]
Stack = tuple[str, ...]
Policy = Literal["inactive", "cancel", "auto"]
POLICIES: tuple[str, ...] = ("inactive", "cancel", "auto")

# Integer codes used inside the DP.
_I, _L, _R = 0, 1, 2
_CODE = {"I": _I, "L": _L, "R": _R}
_SYM = ("I", "L", "R")
_MAX_FULL_MASK_LAYERS = 5  # above this: contiguous I-layer masks and rotated stacks only (DP size)


@dataclass(frozen=True)
class StackCosts:
    """Estimated seconds the compiler spends per layout feature; what ``auto`` and the ordering minimise.

    ``magnetised_run_s``: starting one continuous magnetised run (every filament row: valve on/off,
    dwells, lift, lower); ``inactive_run_s``: starting one serpentine inactive run; ``magnetised_voxel_s``:
    per magnetised voxel layer (the travel back of each row across it; serpentine has none);
    ``switch_s``: one ink switch (tool change or manual syringe swap, with the moves to safe Z).
    """

    magnetised_run_s: float = 10.0
    inactive_run_s: float = 1.5
    magnetised_voxel_s: float = 0.5
    switch_s: float = 5.0

    @classmethod
    def from_profile(cls, profile, width_mm: float, voxel_length_mm: float) -> StackCosts:
        """Costs from a printer profile's process and motion settings for a beam of this width/voxel."""
        p = profile.process
        rows = filament_rows(width_mm, p.filament_width_mm)
        valve = max((t.valve.switch_s for t in profile.tools), default=0.0)
        updown = 2.0 * p.lift_height_mm / p.z_speed_mm_s
        cycle = 2.0 * valve + p.start_dwell_s + p.stop_dwell_s + updown
        turn = p.filament_width_mm / p.print_speed_mm_s
        safe = 2.0 * max(p.safe_z_mm, p.lift_height_mm) / p.z_speed_mm_s
        swap = p.ink_swap_s if profile.manual_swap else p.tool_change_s
        return cls(
            magnetised_run_s=rows * cycle + p.filament_width_mm / p.travel_speed_mm_s,
            inactive_run_s=cycle + (rows - 1) * turn,
            magnetised_voxel_s=rows * voxel_length_mm / p.travel_speed_mm_s,
            switch_s=swap + safe,
        )


def filament_rows(width_mm: float, pitch_mm: float) -> int:
    """Filaments across the width of one voxel layer: ceil(W / pitch) (tolerant of float noise)."""
    return max(1, math.ceil(width_mm / pitch_mm - 1e-9))


def stack_level(stack: Sequence[str], direction_sign: int = 1) -> int:
    """The level a stack realises: direction_sign * (#R - #L)."""
    return direction_sign * (sum(1 for s in stack if s == "R") - sum(1 for s in stack if s == "L"))


def stacks_to_levels(stacks: Sequence[Sequence[str]], direction_sign: int = 1) -> tuple[int, ...]:
    """Inverse of ``levels_to_stacks``: the level of each voxel's stack."""
    for i, st in enumerate(stacks):
        bad = [s for s in st if s not in _CODE]
        if bad:
            raise BadInput(f"stacks[{i}]: unknown layer symbol {bad[0]!r} (expected L, R or I)")
    return tuple(stack_level(st, direction_sign) for st in stacks)


def _check_sign(direction_sign: int) -> None:
    if direction_sign not in (1, -1):
        raise BadInput(f"direction_sign must be 1 or -1, got {direction_sign!r}")


@lru_cache(maxsize=4096)
def _candidates(
    level: int, layers: int, policy: str, direction_sign: int, allow_inactive: bool, mask: int
) -> np.ndarray:
    """All distinct stacks (codes, shape (S, n)) realising ``level`` under ``policy``.

    ``mask`` bit j set = layer j may hold inactive ink. The canonical stack (needed direction at the
    bottom, then pairs, then I on top) comes first, so ties in the DP keep it.
    """
    k = abs(level)
    need = _R if level * direction_sign > 0 else _L
    rest = layers - k
    if policy == "inactive":
        pair_options = [0]
    elif policy == "cancel":
        pair_options = [rest // 2]
    else:
        pair_options = list(range(rest // 2, -1, -1))  # most pairs first (no ink switch) as canonical
    out: list[tuple[int, ...]] = []
    seen: set[tuple[int, ...]] = set()
    for pairs in pair_options:
        n_i = rest - 2 * pairs
        if n_i and not allow_inactive:
            continue
        canon = [need] * (k + pairs) + [_L if need == _R else _R] * pairs + [_I] * n_i
        if level == 0 and pairs:
            canon = [_R] * pairs + [_L] * pairs + [_I] * n_i
        if layers <= _MAX_FULL_MASK_LAYERS:
            perms = sorted(set(itertools.permutations(canon)))
            perms.sort(key=lambda p: p != tuple(canon))  # canonical first, stable otherwise
        else:  # many layers: the canonical order, its reverse and its rotations only (keeps the DP small)
            perms = [tuple(canon[r:] + canon[:r]) for r in range(layers)]
            perms += [tuple(reversed(p)) for p in perms]
        for p in perms:
            if any(c == _I and not (mask >> j) & 1 for j, c in enumerate(p)):
                continue
            if p not in seen:
                seen.add(p)
                out.append(p)
    arr = np.asarray(out, dtype=np.int8).reshape(-1, layers)
    arr.setflags(write=False)  # cached: shared between calls
    return arr


def _masks(layers: int) -> list[int]:
    """I-layer masks to try: the top c layers, c = n .. 0.

    The DP cost is a sum over layers, so it is invariant under a permutation of the layers applied
    to every voxel; the masks with c allowed layers are permutations of each other, hence one per c
    suffices and the best global layer permutation (``_best_layer_order``) then fixes the switches.
    """
    full = (1 << layers) - 1
    return [full & ~((1 << (layers - c)) - 1) for c in range(layers, -1, -1)]


def _layer_types(codes: np.ndarray) -> tuple[int, ...]:
    """Per layer: 1 = magnetised only, 0 = inactive only, 2 = both inks."""
    has_ina = (codes == _I).any(axis=0)
    has_mag = (codes != _I).any(axis=0)
    return tuple(int(2 if (mag and ina) else (1 if mag else 0)) for mag, ina in zip(has_mag, has_ina))


def _switches_of_types(types: Sequence[int], held: int = 1) -> int:
    """Ink switches for a sequence of layer types, starting with ink ``held`` in the nozzle."""
    switches = 0
    for t in types:
        inks = [1, 0] if t == 2 else [t]
        if held is not None and held in inks:
            inks.remove(held)
            inks.insert(0, held)
        for ink in inks:
            if held is not None and ink != held:
                switches += 1
            held = ink
    return switches


def _best_layer_order(codes: np.ndarray, held: int) -> tuple[np.ndarray, int]:
    """Apply the global layer permutation with fewest ink switches (identity on ties)."""
    types = _layer_types(codes)
    n = len(types)
    best_perm = tuple(range(n))
    best = _switches_of_types(types, held)
    if best == 0 or len(set(types)) == 1:
        return codes, best
    if n <= 6:
        perms = itertools.permutations(range(n))
    else:  # group by type in every order of the three types: enough for the switch count
        perms = (
            tuple(j for t in order for j in range(n) if types[j] == t)
            for order in itertools.permutations((0, 1, 2))
        )
    for perm in perms:
        sw = _switches_of_types([types[j] for j in perm], held)
        if sw < best:
            best, best_perm = sw, perm
    return codes[:, list(best_perm)], best


def count_switches(codes: np.ndarray, start_magnetised: bool = True) -> int:
    """Ink switches to print a (m, n) symbol array layer by layer, starting each layer with the ink in hand.

    Layers containing both inks cost one switch each; a layer with one ink costs one switch when it
    differs from the ink held at the end of the previous layer (``start_magnetised``: ink at start).
    """
    return _switches_of_types(_layer_types(codes), 1 if start_magnetised else 0)


def _cost_vectors(costs: StackCosts) -> tuple[np.ndarray, np.ndarray]:
    run_cost = np.array([costs.inactive_run_s, costs.magnetised_run_s, costs.magnetised_run_s])
    vox_cost = np.array([0.0, costs.magnetised_voxel_s, costs.magnetised_voxel_s])
    return run_cost, vox_cost


@lru_cache(maxsize=8192)
def _transition(prev_key: tuple, cur_key: tuple, costs: StackCosts) -> np.ndarray:
    """(Sp, Sc) cost of going from each candidate of the previous voxel to each of this one:
    a new run for every layer whose symbol changes, plus this voxel's magnetised layers."""
    prev, cur = _candidates(*prev_key), _candidates(*cur_key)
    run_cost, vox_cost = _cost_vectors(costs)
    differ = prev[:, None, :] != cur[None, :, :]  # (Sp, Sc, n)
    out = (differ * run_cost[cur][None, :, :]).sum(axis=2) + vox_cost[cur].sum(axis=1)[None, :]
    out.setflags(write=False)  # cached: shared between calls
    return out


def _dp(keys: list[tuple], costs: StackCosts) -> tuple[float, np.ndarray]:
    """Minimum-cost choice of one candidate per voxel; returns (cost, (m, n) codes)."""
    run_cost, vox_cost = _cost_vectors(costs)
    node0 = _candidates(*keys[0])
    total = run_cost[node0].sum(axis=1) + vox_cost[node0].sum(axis=1)
    back: list[np.ndarray] = []
    for pk, ck in zip(keys, keys[1:]):
        tot = total[:, None] + _transition(pk, ck, costs)
        arg = np.argmin(tot, axis=0)  # first minimum: keeps the canonical predecessor on ties
        back.append(arg)
        total = tot.min(axis=0)
    best = int(np.argmin(total))
    cost = float(total[best])
    choice = [best]
    for arg in reversed(back):
        choice.append(int(arg[choice[-1]]))
    choice.reverse()
    return cost, np.stack([_candidates(*k)[i] for k, i in zip(keys, choice)])


def levels_to_codes(
    levels: Sequence[int],
    layers: int,
    *,
    policy: str = "auto",
    direction_sign: int = 1,
    costs: StackCosts | None = None,
    allow_inactive: bool = True,
    start_magnetised: bool = True,
) -> np.ndarray:
    """As ``levels_to_stacks`` but returns the (m, n) int8 code array (0 = I, 1 = L, 2 = R)."""
    if policy not in POLICIES:
        raise BadInput(f"policy: must be one of {', '.join(POLICIES)}, got {policy!r}")
    _check_sign(direction_sign)
    if not isinstance(layers, int) or layers < 1:
        raise BadInput(f"layers must be a positive integer, got {layers!r}")
    levels = [int(v) for v in levels]
    if not levels:
        raise BadInput("levels: at least one voxel is needed")
    for i, lv in enumerate(levels):
        if abs(lv) > layers:
            raise BadInput(f"levels[{i}] = {lv} is beyond the {layers} layers of the voxel")
    costs = costs or StackCosts()
    best: tuple[float, int, np.ndarray] | None = None
    for mask in _masks(layers):
        keys = [(lv, layers, policy, direction_sign, allow_inactive, mask) for lv in levels]
        if any(_candidates(*k).shape[0] == 0 for k in set(keys)):
            continue
        cost, codes = _dp(keys, costs)
        codes, sw = _best_layer_order(codes, 1 if start_magnetised else 0)
        total = cost + sw * costs.switch_s
        if best is None or total < best[0] - 1e-9:
            best = (total, sw, codes)
    if best is None:
        i = next(
            i
            for i, lv in enumerate(levels)
            if _candidates(lv, layers, policy, direction_sign, allow_inactive, (1 << layers) - 1).shape[0]
            == 0
        )
        raise BadInput(
            f"levels[{i}] = {levels[i]} needs an inactive layer ({layers} layers), but the profile has "
            f"no inactive ink"
        )
    return best[2]


def levels_to_stacks(
    levels: Sequence[int],
    layers: int,
    *,
    policy: str = "auto",
    direction_sign: int = 1,
    costs: StackCosts | None = None,
    allow_inactive: bool = True,
    start_magnetised: bool = True,
) -> tuple[Stack, ...]:
    """One stack (bottom layer first) per voxel realising each level under ``policy``.

    ``direction_sign``: the magnetised ink's calibration (+1: magnetization along the print direction).
    ``allow_inactive=False`` when the machine has no inactive ink (then every remainder must cancel).
    ``start_magnetised``: the ink in the nozzle when the beam starts (for counting ink switches).
    """
    codes = levels_to_codes(
        levels,
        layers,
        policy=policy,
        direction_sign=direction_sign,
        costs=costs,
        allow_inactive=allow_inactive,
        start_magnetised=start_magnetised,
    )
    return codes_to_stacks(codes)


def codes_to_stacks(codes: np.ndarray) -> tuple[Stack, ...]:
    return tuple(tuple(_SYM[c] for c in row) for row in codes.tolist())


def stacks_to_codes(stacks: Sequence[Sequence[str]]) -> np.ndarray:
    return np.asarray([[_CODE[s] for s in st] for st in stacks], dtype=np.int8)


def layout_breaks(stacks: Sequence[Sequence[str]]) -> int:
    """Number of continuous runs summed over layers (1 per layer + 1 per symbol change)."""
    codes = stacks_to_codes(stacks)
    return int(codes.shape[1] + np.count_nonzero(codes[1:] != codes[:-1]))
