"""A virtual Nordson EFD Ultimus V: the dispenser's side of the RS-232 protocol, with fault injection.

It answers ENQ with ACK, validates each STX...ETX packet (length field, checksum, command syntax),
answers A0 or A2 framed the same way, waits for EOT, and keeps the state a test can assert on:
pressure set-point, units, timed/steady mode, dispensing. Framing is in fab/printers/dispensers.py
(the protocol notes and their sources are there). Serve it on a pty (`serve_pty`) or TCP
(`serve_tcp`, so pyserial's ``socket://`` works too).
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field

from fab.printers.dispensers import (
    ACK,
    ENQ,
    EOT,
    ETX,
    FAIL,
    MAX_PRESSURE_PSI,
    OK,
    PRESSURE_UNITS,
    STX,
    FrameError,
    decode_frame,
    encode_payload,
)

# psi per wire count in each unit (PS data = value x 10 psi, x 1000 bar, x 10 kPa)
_PSI_PER_COUNT = {"00": 0.1, "01": 14.5037738 / 1000.0, "02": 0.145037738 / 10.0}
_MAX_PACKET = 300


@dataclass
class UltimusFaults:
    """Seeded fault injection: a silent unit, refused commands, garbled answers."""

    seed: int = 0
    silent: bool = False  # never answers (wrong port / unit switched off)
    fail_at: int | None = None  # the k-th packet (0-based) is answered A2 whatever it is
    garble: float = 0.0  # probability an answer is corrupted (bad checksum)


@dataclass
class UltimusState:
    """What the dispenser holds: set-point (wire counts), units, mode, dispensing."""

    pressure_counts: int = 0
    units: str = "00"  # E6 code: 00 psi, 01 bar, 02 kPa
    mode: str = "timed"  # the Ultimus powers up in timed mode
    dispensing: bool = False
    shots: int = 0  # timed-mode dispense cycles
    commands: list[str] = field(default_factory=list)  # payloads accepted (A0)
    rejected: list[str] = field(default_factory=list)  # payloads answered A2 (or undecodable packets)

    @property
    def pressure_psi(self) -> float:
        return round(self.pressure_counts * _PSI_PER_COUNT[self.units], 4)


class VirtualUltimus:
    """Byte handler for PtyServer / the TCP server: feed(bytes) -> bytes to send back."""

    def __init__(self, faults: UltimusFaults | None = None, name: str = "ultimus"):
        self.faults = faults or UltimusFaults()
        self.name = name
        self.state = UltimusState()
        self._rng = random.Random(self.faults.seed)
        self._phase = "idle"  # idle -> packet (after ENQ) -> eot (after the answer)
        self._buf = bytearray()
        self.packets = 0
        self.eots = 0
        self.junk_bytes = 0

    # PtyServer calls the handler with whatever bytes arrived
    def __call__(self, data: bytes) -> bytes:
        return self.feed(data)

    def feed(self, data: bytes) -> bytes:
        if self.faults.silent:  # switched off / wrong port: nothing is processed or answered
            return b""
        out = bytearray()
        for b in data:
            out += self._byte(b)
        return bytes(out)

    def _byte(self, b: int) -> bytes:
        if self._phase == "packet":
            if not self._buf and b != STX:
                if b == ENQ:  # host retried the enquiry
                    return bytes([ACK])
                self.junk_bytes += 1
                return b""
            self._buf.append(b)
            if b == ETX:
                packet, self._buf = bytes(self._buf), bytearray()
                self._phase = "eot"
                return self._answer(packet)
            if len(self._buf) > _MAX_PACKET:  # runaway packet: refuse and resynchronise
                self._buf = bytearray()
                self._phase = "eot"
                self.state.rejected.append("<overlong packet>")
                return encode_payload(FAIL)
            return b""
        if b == ENQ:
            self._phase = "packet"
            self._buf = bytearray()
            return bytes([ACK])
        if b == EOT:
            self.eots += 1
            self._phase = "idle"
            return b""
        self.junk_bytes += 1
        return b""

    def _answer(self, packet: bytes) -> bytes:
        k = self.packets
        self.packets += 1
        try:
            payload = decode_frame(packet)
        except FrameError:
            self.state.rejected.append(packet.decode("ascii", "replace"))
            return self._send(FAIL)
        if self.faults.fail_at is not None and k == self.faults.fail_at:
            self.state.rejected.append(payload)
            return self._send(FAIL)
        ok = self._execute(payload)
        (self.state.commands if ok else self.state.rejected).append(payload)
        return self._send(OK if ok else FAIL)

    def _send(self, answer: str) -> bytes:
        raw = encode_payload(answer)
        if self.faults.garble and self._rng.random() < self.faults.garble:
            raw = raw[:-3] + (b"00" if raw[-3:-1] != b"00" else b"FF") + raw[-1:]
        return raw

    def _execute(self, payload: str) -> bool:
        """Apply one command; False (answer A2) when the command or its data is not valid."""
        cmd, data = payload[:4], payload[4:]
        s = self.state
        if cmd == "PS  ":
            if len(data) != 4 or not data.isdigit():
                return False
            counts = int(data)
            if counts * _PSI_PER_COUNT[s.units] > MAX_PRESSURE_PSI + 1e-9:
                return False
            s.pressure_counts = counts
            return True
        if cmd == "E6  ":
            if data not in PRESSURE_UNITS.values():
                return False
            s.units = data
            return True
        if cmd == "MT  " and not data:
            s.mode = "steady"
            return True
        if cmd == "TT  " and not data:
            s.mode = "timed"
            s.dispensing = False
            return True
        if cmd == "DI  " and not data:
            if s.mode == "steady":
                s.dispensing = not s.dispensing
            else:
                s.shots += 1
            return True
        return False


def serve_pty(dispenser: VirtualUltimus):
    """Serve a virtual Ultimus on a pseudo-terminal; returns (server, device path)."""
    from fab.virtual.pty import PtyServer

    server = PtyServer(dispenser)
    return server, server.start()


def serve_tcp(dispenser: VirtualUltimus, port: int = 0, host: str = "127.0.0.1"):
    """Serve a virtual Ultimus on TCP; returns (server, ``socket://host:port``)."""
    from fab.virtual.a3200 import TcpServer

    server = TcpServer(dispenser, port=port, host=host)
    return server, server.start()


def serve(*, transport: str = "pty", port: int = 0, faults: UltimusFaults | None = None):
    """Make a virtual Ultimus and serve it; returns (server, address, dispenser).

    ``transport`` is ``pty`` (address = device path) or ``tcp`` (address = ``socket://127.0.0.1:port``).
    """
    from fab.virtual.a3200 import on_transport

    dispenser = VirtualUltimus(faults)
    server, address = on_transport(
        transport, lambda: serve_pty(dispenser), lambda: serve_tcp(dispenser, port=port)
    )
    return server, address, dispenser
