"""The byte window of a Marlin link, and how it falls back when the firmware's buffer is smaller.

The host keeps at most ``window_bytes`` unanswered bytes on the wire (initially the profile's
``connection.rx_buffer_bytes``). If the firmware really holds fewer, the bytes past its buffer are
lost, as a UART ring loses them, and the lines they belonged to come back refused, while lines sent
with little in flight get through. Noise refuses lines whatever the fill. ``OverflowWatch`` acts
fast, because each lost byte risks a merged line whose checksum happens to match (1 in 256):
``OVERFLOW_REFUSALS`` refusals within ``OVERFLOW_SPAN`` lines sent, each of a line sent behind others
with more bytes in flight than any line answered ok within the span (a refusal that does not fit
starts the count again), halve the window, down to stop-and-wait (0: one line at a time, since no
command line fits in under 16 bytes). Overflow never refuses a line that was alone on the wire (but
for the first line after a rewind, or any line after a refusal of a line sent behind others and
before the next ok, which may meet the part line an overflow left: that line's tail was lost), so
``NOISE_REFUSALS`` such refusals within ``NOISE_SPAN`` lines while the window is reduced mean it was
noise: the window goes back to the profile's and no reduction is tried for ``BACKOFF`` lines. The first
reduction is said to the operator, every change to the log.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

OVERFLOW_REFUSALS = 2
OVERFLOW_SPAN = 24
NOISE_REFUSALS = 4
NOISE_SPAN = 64
BACKOFF = 256
MIN_WINDOW_BYTES = 16  # below this no command line fits: stop-and-wait


@dataclass(frozen=True)
class WindowReduced:
    """The overflow pattern was seen: the window is now ``new_bytes`` (0: stop-and-wait)."""

    old_bytes: int
    new_bytes: int
    configured_bytes: int
    first: bool  # the first reduction on this link (the one the operator is told about)

    @property
    def text(self) -> str:
        """The operator's line: what happened, what the host does now, which setting to change."""
        now = "stop-and-wait (one line at a time)" if self.new_bytes == 0 else f"{self.new_bytes} bytes"
        return (
            f"the firmware keeps refusing lines sent behind others, the pattern of a receive buffer "
            f"smaller than connection.rx_buffer_bytes ({self.configured_bytes}): window reduced from "
            f"{self.old_bytes} to {now}; set connection.rx_buffer_bytes to this firmware's buffer "
            "(Marlin's RX_BUFFER_SIZE, OctoPrint's virtual printer: 64) to stream at full speed"
        )


@dataclass(frozen=True)
class WindowRestored:
    """Lines alone on the wire were refused after a reduction: noise, not overflow; the window is back."""

    window_bytes: int

    @property
    def text(self) -> str:
        return f"refusals of lines sent alone: the link is noisy, not overflowing; window back to {self.window_bytes} bytes"


class OverflowWatch:
    """The window in use and the evidence for shrinking it (see the module doc)."""

    def __init__(self, configured_bytes: int):
        self.configured_bytes = configured_bytes
        self.window_bytes = configured_bytes
        self.smallest_bytes = configured_bytes  # the smallest window used so far
        self._refusals: deque[int] = deque()  # lines sent so far, at each refusal fitting the pattern
        self._ok_fills: deque[tuple[int, int]] = deque(maxlen=2 * OVERFLOW_SPAN)  # (lines sent, fill)
        self._alone: deque[int] = deque()  # lines sent so far, at each refusal of a line sent alone
        self._quiet_until = -1  # no reduction before this many lines sent (after a restore)
        self._said = False
        self._part_line = False  # a line sent behind others was refused since the last ok: its
        # head may still sit in the firmware's buffer and spoil the next line, even one sent alone

    def answered(self, sent: int, fill: int) -> None:
        """A line sent with ``fill`` bytes in flight (itself included) was answered ok."""
        self._ok_fills.append((sent, fill))
        self._part_line = False

    def refused(
        self, sent: int, nbytes: int, fill: int, after_rewind: bool = False
    ) -> WindowReduced | WindowRestored | None:
        """A line of ``nbytes`` sent with ``fill`` bytes in flight was refused (a resend request);
        ``after_rewind``: it was the first line written after a rewind."""
        spoilt, self._part_line = self._part_line, self._part_line or nbytes < fill
        if self.window_bytes < self.configured_bytes and fill <= nbytes and not (after_rewind or spoilt):
            self._alone.append(sent)
            while self._alone[0] < sent - NOISE_SPAN:
                self._alone.popleft()
            if len(self._alone) >= NOISE_REFUSALS:  # overflow never refuses a line sent alone
                self.window_bytes = self.configured_bytes
                self._alone.clear()
                self._quiet_until = sent + BACKOFF
                return WindowRestored(self.window_bytes)
        if self.window_bytes == 0 or sent < self._quiet_until:
            return None
        since = sent - OVERFLOW_SPAN
        while self._refusals and self._refusals[0] < since:
            self._refusals.popleft()
        most_ok = max((f for at, f in self._ok_fills if at >= since), default=0)
        if not (nbytes < fill and most_ok < fill):
            self._refusals.clear()
            return None
        self._refusals.append(sent)
        if len(self._refusals) < OVERFLOW_REFUSALS:
            return None
        self._refusals.clear()
        old = self.window_bytes
        self.window_bytes = old // 2 if old // 2 >= MIN_WINDOW_BYTES else 0
        self.smallest_bytes = min(self.smallest_bytes, self.window_bytes)
        first, self._said = not self._said, True
        return WindowReduced(old, self.window_bytes, self.configured_bytes, first)
