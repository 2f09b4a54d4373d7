"""How Marlin reads the words after a command, for the one case where it matters to an operator: a
pause (``M0``/``M1``) whose message text Marlin would read as a timeout.

Marlin's ``GCodeParser::parse`` (src/gcode/parser.cpp, GCODE_CASE_INSENSITIVE, on by default) takes
every letter after the command word as a parameter (upper-cased), skips spaces, and gives it the
number that follows if there is one; a later occurrence of a letter replaces an earlier one. Only
M23/M28/M30/M117/M118/M928 take the rest of the line as text. ``M0_M1.cpp`` then waits ``P`` ms or
``S`` s *or* the user, whichever comes first: ``M0 Swap the tips 3`` ("...s 3") goes on after 3 s,
without the operator.
"""

from __future__ import annotations

import re

_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)")  # Marlin's valid_float, closely enough
_DECIMAL_SIGNED = set("0123456789.-+")


def marlin_parameters(args: str) -> dict[str, str | None]:
    """The parameters Marlin sees in ``args`` (the text after the command word): letter -> number text."""
    out: dict[str, str | None] = {}
    p, n = 0, len(args)
    while p < n:
        letter = args[p].upper()
        p += 1
        if "A" <= letter <= "Z":
            while p < n and args[p] == " ":
                p += 1
            m = _NUMBER.match(args, p)
            out[letter] = m.group(0) if m else None
        if p < n and not ("A" <= args[p] <= "Z"):  # not another parameter right away: skip its value
            while p < n and args[p] in _DECIMAL_SIGNED:
                p += 1
            while p < n and args[p] == " ":
                p += 1
    return out


def pause_timeout_s(line: str) -> float | None:
    """Seconds after which Marlin's M0/M1 on ``line`` goes on by itself; None if it waits for the user."""
    words = line.strip().split(None, 1)
    if not words or words[0].upper() not in ("M0", "M1"):
        return None
    params = marlin_parameters(words[1] if len(words) > 1 else "")
    ms = 0.0
    if params.get("P") is not None:
        ms = float(params["P"])
    if params.get("S") is not None:
        ms = float(params["S"]) * 1000.0
    return ms / 1000.0 if ms > 0 else None
