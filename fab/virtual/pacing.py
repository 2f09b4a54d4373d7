"""A serial wire in front of a virtual firmware: bytes take their time at a baud rate, lines a latency.

A pty moves bytes as fast as the host writes them, far faster than any real link, so it cannot show
what a window buys. ``Paced(firmware, baudrate)`` (a PtyServer handler) delivers each byte the host
writes ``bits_per_byte / baudrate`` seconds after the one before (8N1: 10 bits a byte, each way on
its own wire: full duplex), lets the firmware take each complete line a per-line latency (uniform in
``latency_s``, seeded) after it arrived and after the previous line was done, and sends the
firmware's replies back at the same baud rate. Model times are kept exactly (a late poll does not
slow the wire); the firmware's own receive-buffer model sees one line at a time, so this wrapper
is for throughput, not for overflow.
"""

from __future__ import annotations

import random
import time
from collections import deque


class Paced:
    """A baud-rate wire with a per-line firmware latency around a firmware handler (``fw(data)``)."""

    def __init__(
        self,
        fw,
        baudrate: int = 115_200,
        *,
        latency_s: tuple[float, float] = (0.001, 0.003),
        bits_per_byte: int = 10,
        seed: int = 0,
    ):
        if baudrate <= 0 or not 0.0 <= latency_s[0] <= latency_s[1]:
            raise ValueError(f"bad pacing: baudrate {baudrate}, latency_s {latency_s}")
        self.fw = fw
        self.byte_s = bits_per_byte / baudrate
        self.latency_s = latency_s
        self._rng = random.Random(seed)
        self._partial = bytearray()
        self._rx_free = 0.0  # model time the host->firmware wire is free
        self._fw_free = 0.0  # model time the firmware finished its last line
        self._tx_free = 0.0  # model time the firmware->host wire is free
        self._lines: deque[tuple[float, bytes]] = deque()  # (done at, line) to hand to the firmware
        self._out: deque[tuple[float, bytes]] = deque()  # (arrives at the host, bytes)

    def __call__(self, data: bytes) -> bytes:
        now = time.monotonic()
        t = max(now, self._rx_free)
        for chunk in data.splitlines(keepends=True):
            t += len(chunk) * self.byte_s  # its last byte is in
            self._partial += chunk
            if chunk.endswith((b"\n", b"\r")):
                start = max(t, self._fw_free)
                self._fw_free = start + self._rng.uniform(*self.latency_s)
                self._lines.append((self._fw_free, bytes(self._partial)))
                self._partial.clear()
        self._rx_free = t
        return self.tick(now)

    def _send(self, at: float, reply: bytes) -> None:
        if reply:
            self._tx_free = max(at, self._tx_free) + len(reply) * self.byte_s
            self._out.append((self._tx_free, reply))

    def on_connect(self) -> bytes:
        self._send(time.monotonic(), self.fw.on_connect() if hasattr(self.fw, "on_connect") else b"")
        return b""

    def on_disconnect(self) -> None:
        self._lines.clear()
        self._partial.clear()
        if hasattr(self.fw, "on_disconnect"):
            self.fw.on_disconnect()

    def tick(self, now: float) -> bytes:
        while self._lines and self._lines[0][0] <= now:
            done, line = self._lines.popleft()
            self._send(done, self.fw(line))
        if hasattr(self.fw, "tick"):
            self._send(now, self.fw.tick(now))
        ready = bytearray()
        while self._out and self._out[0][0] <= now:
            ready += self._out.popleft()[1]
        return bytes(ready)
