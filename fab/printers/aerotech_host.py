"""The host side of the A3200 driver: what it knows of the machine, its queries, the dispensers.

``HostView`` follows the AeroBasic lines the controller confirmed (position, modes, valves, tool),
for ``status()``, the safe stop and each line's reply timeout (how long the move may take).
The dispenser helpers map ``--dispenser-port`` to the profile's dispensers and their pressures.
"""

from __future__ import annotations

import inspect
import math
import re
import time
from collections.abc import Callable, Mapping

from fab.errors import BadInput, PrinterIOError
from fab.profiles import Profile

TASKSTATE_ERROR = 8  # ~STATUS (task, TaskState): TASKSTATE_Error
REST_MM_S = 0.05  # machine_position: an axis slower than this is at rest
Vec3 = tuple[float, float, float]
Transact = Callable[[str, float], tuple[str, str]]  # (command, reply timeout s) -> (code, data)
_WORD = re.compile(r"([XYZF])(-?\d+(?:\.\d*)?|-?\.\d+)", re.IGNORECASE)
_DO = re.compile(r"\$DO\[(\d+)\]\.X\s*=\s*([01])\Z")


class _LinkLost(PrinterIOError):
    """The serial/TCP link failed (closed, EOF, OS error)."""


class _NoReply(PrinterIOError):
    """Nothing came back within the timeout."""


class _Garbled(PrinterIOError):
    """Something came back that is not a reply line."""


class HostView:
    """The machine as the host knows it from the lines confirmed (None: an axis not yet known)."""

    def __init__(self, profile: Profile):
        self.profile = profile
        self.pos: list[float | None] = [None, None, None]
        self.absolute = True
        self.feed_per_s = False
        self.tool: int | None = None
        self.enabled = False
        self.valve_bits = {
            t.valve.output: i for i, t in enumerate(profile.tools) if t.valve.kind == "digital_output"
        }
        self.open: set[int] = set()

    def track(self, text: str) -> None:
        """Follow a line the controller confirmed (``%``)."""
        norm = " ".join(text.split())
        up = norm.upper()
        m = _DO.match(norm)
        if m:
            tool = self.valve_bits.get(int(m.group(1)))
            if tool is not None:
                (self.open.add if m.group(2) == "1" else self.open.discard)(tool)
                if m.group(2) == "1":
                    self.tool = tool
            return
        head = up.split()[0]
        if head in ("G90", "G91"):
            self.absolute = head == "G90"
        elif head in ("G75", "G76"):
            self.feed_per_s = head == "G76"
        elif head == "ENABLE":
            self.enabled = True
        elif head == "DISABLE":
            self.enabled = False
        elif head == "HOME":
            axes = up.split()[1:]
            home = (self.profile.motion.x.min_mm, self.profile.motion.y.min_mm, self.profile.motion.z.max_mm)
            for k, a in enumerate("XYZ"):
                if a in axes:
                    self.pos[k] = home[k]
        elif head in ("G0", "G1", "G00", "G01", "LINEAR"):
            for letter, value in _WORD.findall(norm):
                k = "XYZ".find(letter.upper())
                if k >= 0:
                    v = float(value)
                    cur = self.pos[k]
                    self.pos[k] = v if self.absolute or cur is None else cur + v

    def expected_s(self, text: str, timeout_s: float) -> float:
        """Reply timeout for a line: the link timeout plus how long the machine may take to run it."""
        up = " ".join(text.split()).upper()
        head = up.split()[0]
        if head == "DWELL":
            try:
                return timeout_s + float(up.split()[1])
            except (IndexError, ValueError):
                return timeout_s
        if head == "HOME":
            # each named axis over its whole travel at a tenth of its top speed, and back off
            axes = [a for a in up.split()[1:] if a in "XYZ"] or list("XYZ")
            m = self.profile.motion
            ax = {"X": m.x, "Y": m.y, "Z": m.z}
            return timeout_s + sum(
                2.0 * (ax[a].max_mm - ax[a].min_mm) / (0.1 * ax[a].max_speed_mm_s) for a in axes
            )
        if head in ("G0", "G1", "G00", "G01", "LINEAR"):
            words = {a.upper(): float(v) for a, v in _WORD.findall(up)}
            d2 = 0.0
            for k, a in enumerate("XYZ"):
                if a in words:
                    cur = self.pos[k]
                    if cur is None:
                        ax = (self.profile.motion.x, self.profile.motion.y, self.profile.motion.z)[k]
                        d2 += (ax.max_mm - ax.min_mm) ** 2
                    else:
                        target = words[a] if self.absolute else cur + words[a]
                        d2 += (target - cur) ** 2
            feed = words.get("F")
            feed_mm_s = (feed if self.feed_per_s else feed / 60.0) if feed else 1.0
            # 2x the cruise time for acceleration and the ASCII round trip
            return timeout_s + 2.0 * math.sqrt(d2) / max(feed_mm_s, 1e-3)
        return timeout_s


def dispenser_ports(profile: Profile, given: str | Mapping[str, str] | None) -> dict[str, str]:
    """Dispenser name -> port for every dispenser a tool uses (empty: pressures are not set)."""
    used = [t.dispenser for t in profile.tools if t.dispenser is not None]
    names = list(dict.fromkeys(used))
    table = profile.dispensers or {}
    if given is None:
        return {n: table[n].port for n in names if table[n].kind == "ultimus" and table[n].port}
    if isinstance(given, str):
        if given.strip().lower() == "none":
            return {}
        if "=" not in given:
            if len(names) != 1:
                raise BadInput(
                    f"dispenser port {given!r}: profile {profile.name} has dispensers "
                    f"{', '.join(names) or '(none)'}; give name=port,name=port"
                )
            return {names[0]: given.strip()}
        pairs: dict[str, str] = {}
        for part in given.split(","):
            name, sep, port = part.partition("=")
            if not sep or not name.strip() or not port.strip():
                raise BadInput(f"dispenser port {given!r}: expected name=port,name=port, got {part!r}")
            pairs[name.strip()] = port.strip()
        given = pairs
    unknown = [n for n in given if n not in names]
    if unknown:
        raise BadInput(
            f"dispenser port: unknown dispenser {unknown[0]!r} (profile {profile.name} uses "
            f"{', '.join(names) or 'none'})"
        )
    return dict(given)


def dispenser_pressures(profile: Profile, ports: Mapping[str, str]) -> dict[str, float]:
    """Dispenser name -> the pressure of the ink its tool carries."""
    out: dict[str, float] = {}
    for t in profile.tools:
        if t.dispenser is None or t.dispenser not in ports:
            continue
        p = profile.inks[t.ink].pressure_psi
        if t.dispenser in out and out[t.dispenser] != p:
            raise BadInput(f"dispenser {t.dispenser}: tools need {out[t.dispenser]:g} and {p:g} psi")
        out[t.dispenser] = p
    return out


def drain_stale(ser, timeout_s: float, quiet_s: float = 0.05) -> None:
    """Discard replies still arriving from before this connection (a command of an interrupted
    connect or job on the same serial device), so the probe does not take one as its answer."""
    if ser is None:
        return
    deadline = time.monotonic() + timeout_s
    ser.reset_input_buffer()
    while time.monotonic() < deadline:
        time.sleep(quiet_s)
        if not ser.in_waiting:
            return
        ser.reset_input_buffer()


def query_faults(transact: Transact, timeout_s: float, port: str) -> str | None:
    """Is the controller faulted (an axis fault bit set, or task 1 in TASKSTATE_Error)? Its
    description, or None; PrinterIOError if it does not answer the question sensibly."""
    query = "~STATUS (X, AxisFault) (Y, AxisFault) (Z, AxisFault) (1, TaskState)"
    try:
        code, data = transact(query, timeout_s)
    except PrinterIOError as exc:
        raise PrinterIOError(f"{port}: no answer to the fault check: {exc}") from None
    values = data.split()
    if code != "%" or len(values) != 4 or not all(v.lstrip("-").isdigit() for v in values):
        raise PrinterIOError(f"{port}: unexpected reply {code + data!r} to {query}")
    if any(int(v) for v in values[:3]) or int(values[3]) == TASKSTATE_ERROR:
        return f"axis faults {' '.join(values[:3])}, task state {values[3]}"
    return None


def query_position(transact: Transact, timeout_s: float, settle_timeout_s: float) -> Vec3 | None:
    """The controller's own position once the axes are at rest, or None if it cannot say.

    ``~STATUS (X, ProgramPositionFeedback) ... (X, ProgramVelocityFeedback) ...``: the status
    items the EPICS drvA3200Asyn driver polls (program units: mm after G71). A move the dead
    host sent may still be running on a real controller, so it polls (every 50 ms, at most
    ``settle_timeout_s``) until every axis is below REST_MM_S (servo dither at rest is far
    below it, the slowest print move far above). A refused or odd reply,
    or axes still moving, gives None (resume then goes by the journal).
    """
    query = "~STATUS " + " ".join(
        f"({a}, {item})" for item in ("ProgramPositionFeedback", "ProgramVelocityFeedback") for a in "XYZ"
    )
    deadline = time.monotonic() + settle_timeout_s
    while True:
        try:
            code, data = transact(query, timeout_s)
        except (_Garbled, _NoReply):
            return None
        try:
            values = [float(v) for v in data.split()]
        except ValueError:
            return None
        if code != "%" or len(values) != 6 or not all(math.isfinite(v) for v in values):
            return None
        if all(abs(v) < REST_MM_S for v in values[3:]):
            return (values[0], values[1], values[2])
        if time.monotonic() >= deadline:
            return None
        time.sleep(0.05)


def query_valves_open(
    transact: Transact, timeout_s: float, valve_bits: dict[int, int]
) -> tuple[int, ...] | None:
    """Tools whose valve bit is on in ``~STATUS (X, DigitalOutput)`` (None if not answered)."""
    try:
        code, data = transact("~STATUS (X, DigitalOutput)", timeout_s)
    except (_Garbled, _NoReply):
        return None
    if code != "%" or not data.strip().isdigit():
        return None
    bits = int(data.strip())
    return tuple(sorted(t for b, t in valve_bits.items() if bits >> b & 1))


def _num(v: float) -> str:
    s = f"{v:.4f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def _pause_regex(template: str | None) -> re.Pattern[str] | None:
    if not template or "{message}" not in template:
        return None
    before, after = template.split("{message}", 1)
    return re.compile(re.escape(before.strip()) + r"\s*(.*?)" + re.escape(after.strip()) + r"\Z")


def _line_hook(hook: Callable | None) -> Callable[[str], None] | None:
    """The driver logs ``"> text"`` lines; a (direction, text) hook gets them split."""
    if hook is None:
        return None
    try:
        params = inspect.signature(hook).parameters.values()
        positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
        one = len(positional) == 1 and not any(p.kind == p.VAR_POSITIONAL for p in params)
    except (TypeError, ValueError):  # no signature to read: the Printer form
        one = False
    if one:
        return hook
    return lambda text: hook(text[:1], text[2:])
