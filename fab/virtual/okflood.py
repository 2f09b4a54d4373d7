"""A port that answers ``ok`` to every line and says nothing else: what a host must refuse as a printer.

It takes any bytes and writes one ``ok`` per line received (``per_line``) or, with ``flood_s`` > 0,
also an unasked ``ok`` every ``flood_s`` seconds; a naive host counts every line "done" on it.
"""

from __future__ import annotations


class OkFlood:
    """A PtyServer handler: ``ok`` for every line received, and unasked ones every ``flood_s``."""

    def __init__(self, flood_s: float = 0.0):
        self.flood_s = flood_s
        self.lines_in = 0
        self._next = 0.0

    def __call__(self, data: bytes) -> bytes:
        n = data.count(b"\n")
        self.lines_in += n
        return b"ok\n" * n

    def tick(self, now: float) -> bytes:
        if self.flood_s <= 0 or now < self._next:
            return b""
        self._next = now + self.flood_s
        return b"ok\n"
