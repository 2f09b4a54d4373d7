"""Nordson EFD Ultimus V pneumatic dispenser over RS-232 (pyserial): set-points at job start.

Protocol (Ultimus V manual, Appendix B "RS-232 protocol"; checked against public drivers: the CERN
MATLAB test VplateroIFIC/MATLAB_app2 tests/glue_dispenser/RS_232_test.m, whose worked example
``STX 08PS  0500 F0 ETX`` sets 50.0 psi, and A. Cook's Ultimus_V_Pump class, which writes the
count as ``{:02X}``)::

    host  -> ENQ (0x05)                         dispenser -> ACK (0x06)
    host  -> STX len cmd data cs ETX            dispenser -> STX len A0|A2 cs ETX
    host  -> EOT (0x04)

- ``len``: number of characters in cmd + data, two upper-case hex digits ("08" for ``PS  0500``);
- ``cmd``: four characters, space padded (``PS  ``, ``DI  ``, ``MT  ``, ``E6  ``);
- ``cs``: (-sum of the ASCII codes of len + cmd + data) mod 256, two upper-case hex digits;
- the answer's payload is ``A0`` (command done) or ``A2`` (command failed), framed the same way.

The valve is switched through the motion controller's digital output (it stays in step with the
motion); serial is for set-points: units, steady mode, pressure.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass

import serial

from fab.errors import BadInput, PrinterIOError

STX = 0x02
ETX = 0x03
EOT = 0x04
ENQ = 0x05
ACK = 0x06
NAK = 0x15

OK = "A0"
FAIL = "A2"

# Ultimus V pressure range (0-100 psi); the wire value is psi x 10 in four digits.
MAX_PRESSURE_PSI = 100.0
PRESSURE_UNITS = {"psi": "00", "bar": "01", "kpa": "02"}  # E6 command data
IDEMPOTENT = {"PS", "E6", "MT", "TT"}  # set-points: safe to send again after a lost answer

try:  # a pty whose other end is gone fails tcdrain with termios.error, which is not an OSError
    import termios

    LINK_ERRORS: tuple[type[BaseException], ...] = (serial.SerialException, OSError, termios.error)
except ImportError:  # pragma: no cover - not POSIX
    LINK_ERRORS = (serial.SerialException, OSError)


class FrameError(ValueError):
    """A packet that is not a valid Ultimus frame (framing, length or checksum)."""


def checksum(body: bytes) -> bytes:
    """Two upper-case hex digits of (-sum(body)) mod 256; body = len + cmd + data (ASCII)."""
    return f"{(-sum(body)) % 256:02X}".encode("ascii")


def encode_payload(payload: str) -> bytes:
    """STX + len + payload + checksum + ETX for an ASCII payload (cmd+data, or an A0/A2 answer)."""
    if len(payload) > 0xFF:
        raise ValueError(f"payload too long for the 2-digit length field: {len(payload)} chars")
    try:
        raw = payload.encode("ascii")
    except UnicodeEncodeError:
        raise ValueError(f"payload must be ASCII: {payload!r}") from None
    body = f"{len(raw):02X}".encode("ascii") + raw
    return bytes([STX]) + body + checksum(body) + bytes([ETX])


def frame(cmd: str, data: str = "") -> bytes:
    """A host command packet: ``cmd`` padded to four characters, then ``data``."""
    if not 1 <= len(cmd) <= 4:
        raise ValueError(f"command must be 1-4 characters, got {cmd!r}")
    return encode_payload(cmd.ljust(4) + data)


def decode_frame(packet: bytes) -> str:
    """The payload (cmd + data, or A0/A2) of a complete packet; FrameError when it is not valid."""
    if len(packet) < 1 + 2 + 2 + 1 or packet[0] != STX or packet[-1] != ETX:
        raise FrameError(f"not an STX...ETX packet: {packet!r}")
    body, cs = packet[1:-3], packet[-3:-1]
    try:
        count = int(body[:2].decode("ascii"), 16)
    except (UnicodeDecodeError, ValueError):
        raise FrameError(f"bad length field {body[:2]!r} in {packet!r}") from None
    payload = body[2:]
    if count != len(payload):
        raise FrameError(f"length field says {count} characters, packet has {len(payload)}: {packet!r}")
    if cs != checksum(body):
        raise FrameError(f"checksum {cs!r} does not match {checksum(body)!r}: {packet!r}")
    try:
        return payload.decode("ascii")
    except UnicodeDecodeError:
        raise FrameError(f"non-ASCII payload in {packet!r}") from None


def pressure_data(pressure_psi: float) -> str:
    """``PS`` data for a pressure: psi x 10 as four digits (30.0 psi -> ``0300``)."""
    if not isinstance(pressure_psi, int | float) or not 0 <= pressure_psi <= MAX_PRESSURE_PSI:
        raise BadInput(
            f"pressure_psi: {pressure_psi!r} is outside the Ultimus V range 0-{MAX_PRESSURE_PSI:g} psi"
        )
    return f"{int(round(pressure_psi * 10)):04d}"


def close_quietly(ser: serial.SerialBase | None) -> None:
    """Close a link whose other end may already be gone: closing must not raise on the way out."""
    if ser is None:
        return
    try:
        ser.close()
    except LINK_ERRORS:
        pass


def no_delay(ser: serial.SerialBase) -> None:
    """Disable Nagle on a ``socket://`` link: request/reply traffic of small packets would otherwise
    wait for delayed ACKs (tens of ms per exchange); a no-op for real serial ports."""
    sock = getattr(ser, "_socket", None)
    if sock is not None:
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        except OSError:
            pass


@dataclass
class Exchange:
    """One command sent and the dispenser's answer (for logs and tests)."""

    payload: str
    answer: str


class UltimusDispenser:
    """One Ultimus V on a serial port (device path or pyserial URL); errors raise PrinterIOError."""

    def __init__(
        self,
        port: str,
        *,
        baudrate: int = 115200,
        timeout_s: float = 1.0,
        name: str = "dispenser",
        retries: int = 2,
    ):
        self.port = port
        self.retries = retries
        self.baudrate = baudrate
        self.timeout_s = timeout_s
        self.name = name
        self._ser: serial.SerialBase | None = None
        self.history: list[Exchange] = []

    # ---- connection -----------------------------------------------------------------------------
    def connect(self) -> None:
        if self._ser is not None:
            return
        try:
            self._ser = serial.serial_for_url(
                self.port, baudrate=self.baudrate, timeout=self.timeout_s, exclusive=True
            )
        except (*LINK_ERRORS, ValueError) as exc:
            reason = "the port is in use by another program" if "exclusively lock" in str(exc) else exc
            raise PrinterIOError(f"{self.name}: cannot open Ultimus port {self.port}: {reason}") from None
        no_delay(self._ser)

    def close(self) -> None:
        ser, self._ser = self._ser, None
        close_quietly(ser)

    def __enter__(self) -> UltimusDispenser:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- commands -------------------------------------------------------------------------------
    def set_units_psi(self) -> None:
        """``E6  00``: pressure in psi (so ``PS`` data means psi x 10)."""
        self.command("E6", PRESSURE_UNITS["psi"])

    def set_steady_mode(self) -> None:
        """``MT  ``: steady mode (dispense while the valve is on, not timed shots)."""
        self.command("MT")

    def set_pressure_psi(self, pressure_psi: float) -> None:
        """``PS  pppp``: the pressure set-point in psi (0.1 psi resolution)."""
        self.command("PS", pressure_data(pressure_psi))

    def dispense_toggle(self) -> None:
        """``DI  ``: toggle dispensing (steady mode); prefer the controller's digital output."""
        self.command("DI")

    def command(self, cmd: str, data: str = "") -> None:
        """One ENQ/ACK, packet, A0/A2, EOT exchange; raises PrinterIOError unless the answer is A0.

        A set-point (``PS``, ``E6``, ``MT``, ``TT``) is repeated up to ``retries`` times after a lost
        or garbled answer (sending it twice does no harm); ``DI`` toggles, so it is never repeated. An
        A2 (refused) is final.
        """
        tries = 1 + (self.retries if cmd in IDEMPOTENT else 0)
        for attempt in range(tries):
            try:
                answer = self._exchange(cmd, data)
                break
            except _LostAnswer:
                if attempt + 1 == tries:
                    raise
        text = (cmd.ljust(4) + data).rstrip()
        if answer == FAIL:
            raise PrinterIOError(f"{self.name}: Ultimus at {self.port} refused {text!r} (A2)")
        if answer != OK:
            raise PrinterIOError(
                f"{self.name}: Ultimus at {self.port}: unexpected answer {answer!r} to {text!r}"
            )

    def _exchange(self, cmd: str, data: str) -> str:
        """ENQ -> ACK, the packet -> its answer's payload, then EOT."""
        self.connect()
        ser = self._ser
        assert ser is not None
        packet = frame(cmd, data)
        text = (cmd.ljust(4) + data).rstrip()
        try:
            ser.reset_input_buffer()
            ser.write(bytes([ENQ]))
            ack = ser.read(1)
            if ack != bytes([ACK]):
                what = "no answer" if not ack else "NAK" if ack == bytes([NAK]) else f"{ack!r} instead of ACK"
                raise PrinterIOError(
                    f"{self.name}: Ultimus at {self.port} gave {what} to ENQ within {self.timeout_s:g} s "
                    "(wrong port, not an Ultimus, or switched off?)"
                )
            ser.write(packet)
            raw = ser.read_until(bytes([ETX]), size=300)
            try:
                answer = decode_frame(raw[raw.find(bytes([STX])) :] if STX in raw else raw)
            except FrameError as exc:
                what = "no answer" if not raw else f"garbled answer ({exc})"
                raise _LostAnswer(f"{self.name}: Ultimus at {self.port}: {what} to {text!r}") from None
            finally:
                ser.write(bytes([EOT]))
        except LINK_ERRORS as exc:
            raise PrinterIOError(
                f"{self.name}: Ultimus at {self.port}: I/O error on {text!r}: {exc}"
            ) from None
        self.history.append(Exchange(packet.decode("ascii"), answer))
        return answer


class _LostAnswer(PrinterIOError):
    """The packet went out but no valid answer came back (the command may or may not have run)."""
