"""Voxel stacks: every policy realises the level; policy rules; DP optimal against brute force."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fab.errors import BadInput
from fab.voxel import (
    POLICIES,
    StackCosts,
    count_switches,
    layout_breaks,
    levels_to_stacks,
    stack_level,
    stacks_to_codes,
    stacks_to_levels,
)


def level_by_hand(stack, sign):
    """Independent: magnetization sum of a stack (R = +X print, L = -X print, I = 0)."""
    total = 0
    for s in stack:
        total += {"R": sign, "L": -sign, "I": 0}[s]
    return total


@st.composite
def genotypes(draw, max_m=50):
    n = draw(st.integers(1, 5))
    m = draw(st.integers(1, max_m))
    levels = draw(st.lists(st.integers(-n, n), min_size=m, max_size=m))
    return n, levels


@pytest.mark.slow
@settings(max_examples=60, deadline=None)
@given(genotypes(), st.sampled_from(POLICIES), st.sampled_from([1, -1]))
def test_stacks_realise_levels_for_every_policy(g, policy, sign):
    n, levels = g
    stacks = levels_to_stacks(levels, n, policy=policy, direction_sign=sign)
    assert len(stacks) == len(levels)
    for lv, stack in zip(levels, stacks):
        assert len(stack) == n
        assert set(stack) <= {"L", "R", "I"}
        assert level_by_hand(stack, sign) == lv
        mag = [s for s in stack if s != "I"]
        n_i = n - len(mag)
        if policy == "inactive":
            # exactly |k| magnetised layers, all in the needed direction
            assert len(mag) == abs(lv)
            assert len(set(mag)) <= 1
        elif policy == "cancel":
            # magnetised ink only, except one I when the remainder is odd
            assert n_i == (n - abs(lv)) % 2
        else:
            assert (n - abs(lv) - n_i) % 2 == 0
    assert stacks_to_levels(stacks, sign) == tuple(levels)


def test_paper_equivalences():
    # paper Fig. 2: [LIL] == [LLI], [LRL] == [LII]; left is -X here, so with sign +1 they are -2 / -1
    assert stack_level("LIL") == stack_level("LLI") == -2
    assert stack_level("LRL") == stack_level("LII") == -1
    assert stack_level("LRL", direction_sign=-1) == 1
    assert stacks_to_levels([("R", "R", "R"), ("I", "I", "I"), ("L", "R", "I")]) == (3, 0, 0)


def test_direction_sign_flips_print_direction():
    # with direction_sign -1 a +X magnetization needs printing toward -X
    assert levels_to_stacks([3], 3, policy="inactive", direction_sign=-1) == (("L", "L", "L"),)
    assert levels_to_stacks([3], 3, policy="inactive", direction_sign=1) == (("R", "R", "R"),)


def test_canonical_order_merges_adjacent_voxels():
    # [2, 1] with 3 layers, inactive: the shared R sits in the same layer: 1 + 2 + 1 runs
    stacks = levels_to_stacks([2, 1], 3, policy="inactive")
    assert stacks == (("R", "R", "I"), ("R", "I", "I"))
    assert layout_breaks(stacks) == 4


def test_no_inactive_ink_forces_cancel_or_fails():
    assert levels_to_stacks([0, 2], 2, policy="auto", allow_inactive=False) in (
        (("R", "L"), ("R", "R")),
        (("L", "R"), ("R", "R")),
    )
    with pytest.raises(BadInput, match=r"levels\[0\] = 1 needs an inactive layer"):
        levels_to_stacks([1], 2, policy="cancel", allow_inactive=False)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"levels": [4], "layers": 3}, r"levels\[0\] = 4 is beyond the 3 layers"),
        ({"levels": [1], "layers": 3, "policy": "fast"}, "policy: must be one of"),
        ({"levels": [], "layers": 3}, "at least one voxel"),
        ({"levels": [1], "layers": 0}, "layers must be a positive integer"),
        ({"levels": [1], "layers": 3, "direction_sign": 2}, "direction_sign must be 1 or -1"),
    ],
)
def test_bad_input(kwargs, match):
    with pytest.raises(BadInput, match=match):
        levels_to_stacks(**kwargs)


def test_stacks_to_levels_rejects_unknown_symbol():
    with pytest.raises(BadInput, match=r"stacks\[1\]: unknown layer symbol 'X'"):
        stacks_to_levels([("R",), ("X",)])


# --- brute force: the DP's layout cost is the true minimum -----------------------------------------


def allowed(stack, lv, policy, sign):
    """Independent policy rule on one stack."""
    if level_by_hand(stack, sign) != lv:
        return False
    n_i = stack.count("I")
    mag = [s for s in stack if s != "I"]
    if policy == "inactive":
        return len(mag) == abs(lv)
    if policy == "cancel":
        return n_i == (len(stack) - abs(lv)) % 2
    return True


def brute_cost(assign, costs, with_switches):
    """Independent cost: runs per layer by symbol, magnetised voxel layers, and ink switches."""
    n = len(assign[0])
    total = 0.0
    for j in range(n):
        col = [s[j] for s in assign]
        for i, sym in enumerate(col):
            if sym != "I":
                total += costs.magnetised_voxel_s
            if i == 0 or col[i - 1] != sym:
                total += costs.inactive_run_s if sym == "I" else costs.magnetised_run_s
    if with_switches:
        held = "mag"
        sw = 0
        for j in range(n):
            inks = {"ina" if s[j] == "I" else "mag" for s in assign}
            order = sorted(inks, key=lambda ink: ink != held)
            for ink in order:
                if ink != held:
                    sw += 1
                held = ink
        total += sw * costs.switch_s
    return total


@pytest.mark.parametrize("policy", POLICIES)
@pytest.mark.parametrize(
    "levels, n",
    [((1, 0, -1), 2), ((2, 0, 1, -1), 3), ((0, 0, 1), 3), ((1, -1, 1, 0), 2), ((3, 1, 0), 3), ((0, 1), 4)],
)
def test_dp_layout_cost_is_the_brute_force_minimum(levels, n, policy):
    costs = StackCosts(magnetised_run_s=7.0, inactive_run_s=2.0, magnetised_voxel_s=0.5, switch_s=0.0)
    options = [[s for s in itertools.product("LRI", repeat=n) if allowed(s, lv, policy, 1)] for lv in levels]
    best = min(brute_cost(a, costs, False) for a in itertools.product(*options))
    got = levels_to_stacks(levels, n, policy=policy, costs=costs)
    assert all(allowed(s, lv, policy, 1) for s, lv in zip(got, levels))
    assert brute_cost(got, costs, False) == pytest.approx(best)


@pytest.mark.parametrize("policy", POLICIES)
@pytest.mark.parametrize(
    "levels, n", [((1, 0, -1), 2), ((2, 0, 1, -1), 3), ((1, -1, 1, 0), 2), ((0, 1, 2), 3)]
)
def test_switch_priced_layout_matches_brute_force(levels, n, policy):
    """With ink switches priced in (a whole-layer cost the DP handles through I-layer masks and a
    global layer permutation), the result matches the brute-force optimum on these small cases."""
    costs = StackCosts(magnetised_run_s=3.0, inactive_run_s=1.0, magnetised_voxel_s=0.2, switch_s=10.0)
    options = [[s for s in itertools.product("LRI", repeat=n) if allowed(s, lv, policy, 1)] for lv in levels]
    best = min(brute_cost(a, costs, True) for a in itertools.product(*options))
    got = levels_to_stacks(levels, n, policy=policy, costs=costs)
    assert brute_cost(got, costs, True) == pytest.approx(best)


def test_count_switches_alternates_layers():
    # RI / II / LI: layer 0 mixed (magnetised first, then inactive), layer 1 inactive only: 1 switch
    codes = stacks_to_codes([("R", "I"), ("I", "I"), ("L", "I")])
    assert count_switches(codes) == 1
    # both layers mixed: mag -> ina in layer 0, ina -> mag in layer 1
    assert count_switches(stacks_to_codes([("R", "I"), ("I", "L")])) == 2
    assert count_switches(stacks_to_codes([("I", "I")]), start_magnetised=True) == 1
    assert count_switches(stacks_to_codes([("I", "I")]), start_magnetised=False) == 0


def test_auto_prefers_cancel_when_swaps_are_expensive():
    # a manual syringe swap costs minutes: auto must avoid inactive ink where parity allows
    costs = StackCosts(magnetised_run_s=3.0, inactive_run_s=1.0, magnetised_voxel_s=0.2, switch_s=120.0)
    stacks = levels_to_stacks([1, 3, -1, 3], 3, policy="auto", costs=costs)
    assert all("I" not in s for s in stacks)
    # and prefers inactive ink when switches are free and magnetised runs dear
    cheap = StackCosts(magnetised_run_s=30.0, inactive_run_s=0.1, magnetised_voxel_s=1.0, switch_s=0.0)
    stacks = levels_to_stacks([1, 3, -1, 3], 3, policy="auto", costs=cheap)
    assert sum(s.count("I") for s in stacks) == 4
