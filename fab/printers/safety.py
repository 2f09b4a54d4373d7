"""Safety helpers every back end shares: the one safe Z, and a safe stop shielded from Ctrl-C.

``safe_z_mm(profile)`` is the height a safe stop (and a resume's preamble) lifts every nozzle to.

Shield a safe stop from a second Ctrl-C, so valves-off and the lift always run to the end.

A first Ctrl-C starts the safe stop; an impatient second one would raise KeyboardInterrupt in the
middle of it (after the valve lines were queued but before the lift, say) and leave the machine
unsafe. While a stop is shielded, Ctrl-C is counted, not raised; the third press in one stop gives
up the shield (an operator who insists gets the interrupt). Only the main thread has signals.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator

from fab.profiles import Profile

GIVE_UP_AFTER = 3  # Ctrl-C presses during one stop before the interrupt goes through


def safe_z_mm(profile: Profile) -> float:
    """Machine Z that puts every nozzle at least ``process.safe_z_mm`` above the plate (a tool may
    sit lower than tool 0: its Z offset counts), capped at the top of the Z travel."""
    zoff = max(0.0, max(t.offset_mm[2] for t in profile.tools))
    return min(profile.motion.z.max_mm, profile.process.safe_z_mm + zoff)


@contextlib.contextmanager
def ctrl_c_deferred(note: Callable[[str], None] | None = None) -> Iterator[None]:
    """Run the body with SIGINT counted instead of raised (main thread only; nests)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGINT)
    if previous is None or getattr(previous, "_voxfab_shield", False):  # not ours to swap, or nested
        yield
        return
    presses = 0

    def counted(signum, frame):
        nonlocal presses
        presses += 1
        if note is not None:
            note(f"Ctrl-C during the safe stop ({presses}): finishing the stop first")
        if presses >= GIVE_UP_AFTER:
            signal.signal(signal.SIGINT, previous)
            raise KeyboardInterrupt

    counted._voxfab_shield = True  # type: ignore[attr-defined]
    signal.signal(signal.SIGINT, counted)
    try:
        yield
    finally:
        if signal.getsignal(signal.SIGINT) is counted:
            signal.signal(signal.SIGINT, previous)
