"""Shield a safe stop from a second Ctrl-C, so valves-off and the lift always run to the end.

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

GIVE_UP_AFTER = 3  # Ctrl-C presses during one stop before the interrupt goes through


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
