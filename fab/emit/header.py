"""The program header (docs/program-format.md): write it, parse it, verify a program against a profile.

The header pins a program to one profile (name + profile_sha256) and to its own body (line count +
content_sha256), so a printer refuses a program compiled for another machine, or truncated or edited.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Sequence
from dataclasses import dataclass

from fab import __version__
from fab.emit.dialect import DIALECTS, get_dialect
from fab.errors import BadInput
from fab.profiles import Profile, profile_sha256

MAGIC = "voxfab program 1"
KEYS = (
    "design",
    "profile",
    "profile_sha256",
    "dialect",
    "tool_version",
    "estimated_time_s",
    "body_lines",
    "content_sha256",
)
HEADER_LINES = 1 + len(KEYS)
MARKERS = {d.name: d.marker for d in DIALECTS.values()}  # dialect name -> comment marker
_HEX64 = re.compile(r"[0-9a-f]{64}")
_SECONDS = re.compile(r"[0-9]+(?:\.[0-9]+)?")
_COUNT = re.compile(r"0|[1-9][0-9]*")


@dataclass(frozen=True)
class ProgramHeader:
    """The parsed header of a voxfab program."""

    design: str
    profile: str
    profile_sha256: str
    dialect: str
    tool_version: str
    estimated_time_s: float
    body_lines: int
    content_sha256: str


def comment_marker(dialect: str) -> str:
    """The comment marker of a dialect (';' for G-code, '//' for AeroBasic)."""
    return get_dialect(dialect).marker


def body_sha256(body: Sequence[str]) -> str:
    """sha256 of the body lines joined with '\\n' (no trailing newline).

    ``surrogatepass`` so text that no UTF-8 file can hold (a lone surrogate from an API caller) hashes
    instead of crashing; the reader then refuses the line itself.
    """
    return hashlib.sha256("\n".join(body).encode("utf-8", "surrogatepass")).hexdigest()


def make_header(
    body: Sequence[str], profile: Profile, *, design_name: str, estimated_time_s: float = 0.0
) -> list[str]:
    """The header lines for ``body`` compiled for ``profile``."""
    if "\n" in design_name or "\r" in design_name:
        raise BadInput(f"design name {design_name!r}: must be one line")
    if any(ord(ch) < 32 or ord(ch) == 127 for ch in design_name):  # NUL, tab, ESC ... in a program comment
        raise BadInput(f"design name {design_name!r}: control characters cannot go into a program")
    if not (estimated_time_s >= 0 and estimated_time_s < float("inf")):
        raise BadInput(f"estimated_time_s: must be a finite number >= 0, got {estimated_time_s!r}")
    c = comment_marker(profile.dialect.name)
    values = {
        "design": design_name,
        "profile": profile.name,
        "profile_sha256": profile_sha256(profile),
        "dialect": profile.dialect.name,
        "tool_version": __version__,
        "estimated_time_s": f"{estimated_time_s:.3f}",
        "body_lines": str(len(body)),
        "content_sha256": body_sha256(body),
    }
    return [f"{c} {MAGIC}"] + [f"{c} {k}: {values[k]}" for k in KEYS]


def _clean(lines: Sequence[str] | str) -> list[str]:
    if isinstance(lines, str):
        return lines.split("\n")[:-1] if lines.endswith("\n") else lines.split("\n")
    return [ln[:-1] if ln.endswith("\n") else ln for ln in lines]


def parse_header(lines: Sequence[str] | str, *, source: str = "program") -> tuple[ProgramHeader, list[str]]:
    """Split a program into its parsed header and its body; BadInput if it is not a voxfab program."""
    lines = _clean(lines)
    if not lines:
        raise BadInput(f"{source}: empty file, not a voxfab program")
    first = lines[0]
    marker = next((m for m in MARKERS.values() if first == f"{m} {MAGIC}"), None)
    if marker is None and first.endswith("\r"):
        raise BadInput(f"{source}: has CRLF line endings (edited on Windows?): convert it back to LF")
    if marker is None:
        raise BadInput(f"{source}: not a voxfab program (line 1 is {first[:60]!r}, expected '; {MAGIC}')")
    if len(lines) < HEADER_LINES:
        raise BadInput(f"{source}: truncated header ({len(lines)} lines, need {HEADER_LINES})")
    raw: dict[str, str] = {}
    for i, key in enumerate(KEYS, start=2):
        line = lines[i - 1]
        prefix = f"{marker} {key}: "
        if not line.startswith(prefix):
            raise BadInput(f"{source}: line {i}: expected '{prefix.strip()} ...', got {line[:60]!r}")
        raw[key] = line[len(prefix) :]
    if not _SECONDS.fullmatch(raw["estimated_time_s"]):
        raise BadInput(
            f"{source}: header: estimated_time_s is not a number of seconds: {raw['estimated_time_s'][:40]!r}"
        )
    if not _COUNT.fullmatch(raw["body_lines"]):
        raise BadInput(f"{source}: header: body_lines is not a line count: {raw['body_lines'][:40]!r}")
    est = float(raw["estimated_time_s"])
    n_body = int(raw["body_lines"])
    for key in ("profile_sha256", "content_sha256"):
        if not _HEX64.fullmatch(raw[key]):
            raise BadInput(f"{source}: header: {key} is not a sha256 hex digest: {raw[key][:70]!r}")
    if raw["dialect"] not in MARKERS or MARKERS[raw["dialect"]] != marker:
        raise BadInput(
            f"{source}: header: dialect {raw['dialect']!r} does not match comment marker {marker!r}"
        )
    header = ProgramHeader(
        design=raw["design"],
        profile=raw["profile"],
        profile_sha256=raw["profile_sha256"],
        dialect=raw["dialect"],
        tool_version=raw["tool_version"],
        estimated_time_s=est,
        body_lines=n_body,
        content_sha256=raw["content_sha256"],
    )
    return header, lines[HEADER_LINES:]


def verify_program(lines: Sequence[str] | str, profile: Profile, *, source: str = "program") -> ProgramHeader:
    """Check a program's header against its body and ``profile``; BadInput says what is wrong.

    Refuses: not a voxfab program; truncated or extended (line count); edited (content hash);
    compiled for another profile (name, dialect or profile hash).
    """
    header, body = parse_header(lines, source=source)
    if header.profile != profile.name:
        raise BadInput(
            f"{source}: compiled for profile {header.profile!r}, not {profile.name!r}: recompile it for this printer"
        )
    if header.dialect != profile.dialect.name:
        raise BadInput(
            f"{source}: dialect {header.dialect!r}, profile {profile.name!r} uses {profile.dialect.name!r}"
        )
    if header.profile_sha256 != profile_sha256(profile):
        raise BadInput(
            f"{source}: compiled for a different version of profile {profile.name!r} "
            f"(profile_sha256 {header.profile_sha256[:12]}... != {profile_sha256(profile)[:12]}...): recompile it"
        )
    if len(body) != header.body_lines:
        raise BadInput(
            f"{source}: truncated or extended: {len(body)} body lines, header says {header.body_lines}"
        )
    if body_sha256(body) != header.content_sha256:
        raise BadInput(f"{source}: edited or corrupted: body does not hash to content_sha256 in the header")
    return header
