"""What a Marlin-like firmware's reply texts mean: which errors are resend requests, who it is (M115).

Error texts differ between firmwares: Marlin says ``checksum mismatch, Last Line: 4`` and ``Line
Number is not Last Line Number+1``, Repetier ``Wrong checksum`` and ``expected line 5 got 7``,
OctoPrint's VirtualPrinter ``Checksum mismatch`` and ``Missing checksum``. Robust hosts (OctoPrint's
serial_comm.py ``_resend_request_communication_errors``) match words, not prefixes: any error that
names a checksum or a line number is a communication error that a ``Resend:`` follows, and the
number in that ``Resend:`` is authoritative (never the one in the error text).

``M115`` (Marlin's "report firmware info", also answered by Klipper, Repetier, RepRapFirmware and
Prusa) prints ``FIRMWARE_NAME:<name> SOURCE_CODE_URL:... PROTOCOL_VERSION:... MACHINE_TYPE:...``
and, with EXTENDED_CAPABILITIES_REPORT, ``Cap:<NAME>:0|1`` lines, before its ``ok``. A port that
answers ``ok`` without a ``FIRMWARE_NAME`` is not a printer the host can trust.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

# lower-case words; "format error" is Smoothieware's, the rest Marlin, Repetier, OctoPrint, Prusa
_LINE_WORDS = ("line number", "linenumber", "expected line", "line no", "lineno")
_CHECKSUM_WORDS = ("checksum", "format error")
_KEY = re.compile(r"(?:(?<=\s)|^)([A-Z][A-Z0-9_]*):")


def protocol_error_kind(body: str) -> str | None:
    """``"linenumber"`` or ``"checksum"`` for an error text (after ``Error:``) that is a
    communication error a resend request follows; None for anything else (a machine fault)."""
    low = body.lower()
    if any(w in low for w in _LINE_WORDS) and "checksum" not in low.split("line", 1)[0]:
        # "No Checksum with line number" names the checksum first: it is a checksum error
        return "linenumber"
    if any(w in low for w in _CHECKSUM_WORDS):
        return "checksum"
    return None


@dataclass(frozen=True)
class FirmwareIdentity:
    """What a firmware said of itself to M115: its name, the other fields, its capabilities."""

    name: str
    fields: dict[str, str] = field(default_factory=dict)
    capabilities: dict[str, bool] = field(default_factory=dict)

    def describe(self) -> str:
        """One line for the log and the preflight: the name, protocol, machine and key capabilities."""
        parts = [self.name]
        for key in ("PROTOCOL_VERSION", "MACHINE_TYPE"):
            if key in self.fields:
                parts.append(f"{key.lower()} {self.fields[key]}")
        if self.capabilities:
            on = sorted(k for k, v in self.capabilities.items() if v)
            parts.append(f"{len(on)}/{len(self.capabilities)} capabilities on")
            if "EMERGENCY_PARSER" in self.capabilities:
                ep = "on" if self.capabilities["EMERGENCY_PARSER"] else "OFF (M108/M410/M112 wait in the queue)"
                parts.append(f"EMERGENCY_PARSER {ep}")
        return ", ".join(parts)


def parse_m115(lines: list[str]) -> FirmwareIdentity | None:
    """The identity in the reply lines of an M115 (None: no ``FIRMWARE_NAME``)."""
    name: str | None = None
    values: dict[str, str] = {}
    caps: dict[str, bool] = {}
    for raw in lines:
        text = raw.strip()
        if text.lower().startswith("echo:"):
            text = text[5:].strip()
        if text.startswith("Cap:"):
            key, _, value = text[4:].partition(":")
            if key:
                caps[key.strip().upper()] = value.strip() == "1"
            continue
        if "FIRMWARE_NAME:" not in text:
            continue
        text = text[text.index("FIRMWARE_NAME:") :]
        keys = list(_KEY.finditer(text))
        for i, m in enumerate(keys):
            end = keys[i + 1].start() if i + 1 < len(keys) else len(text)
            values[m.group(1)] = text[m.end() : end].strip()
        name = values.pop("FIRMWARE_NAME", "").strip() or None
    if name is None:
        return None
    return FirmwareIdentity(name, values, caps)
