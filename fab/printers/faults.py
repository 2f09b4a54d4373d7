"""Fault plans for the simulated link: which replies are lost or garbled, when the line drops.

A ``FaultPlan`` is seeded, so a faulty run is reproducible. Probabilities apply per transmission;
the ``*_at`` fields are 0-based program line indices.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from fab.errors import BadInput


@dataclass(frozen=True)
class FaultPlan:
    """What the simulated link and controller do wrong.

    Recoverable (the run loop retries and every line still executes exactly once):
    ``drop_reply`` (a reply never arrives), ``garble`` (a reply arrives corrupted), ``resend`` (the
    controller received a corrupted line and asks for it again), ``timeout_at`` (the controller stalls
    once on that line, longer than the host's timeout). Reported: ``disconnect_at`` (the link drops
    before that line: PrinterIOError), ``silent_at`` (the controller stops answering from that line:
    PrinterIOError after the probes), ``fault_at`` (the controller faults on that line: MachineFault).
    """

    seed: int = 0
    drop_reply: float = 0.0
    garble: float = 0.0
    resend: float = 0.0
    timeout_at: int | None = None
    disconnect_at: int | None = None
    fault_at: int | None = None
    silent_at: int | None = None
    fault_text: str = "Position error fault on axis X (simulated)"

    def __post_init__(self) -> None:
        for name in ("drop_reply", "garble", "resend"):
            p = getattr(self, name)
            if not isinstance(p, (int, float)) or not 0.0 <= p < 1.0:
                raise BadInput(f"faults: {name} must be a probability in [0, 1), got {p!r}")
        for name in ("timeout_at", "disconnect_at", "fault_at", "silent_at"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, int) or isinstance(v, bool) or v < 0):
                raise BadInput(f"faults: {name} must be a line index >= 0, got {v!r}")

    @classmethod
    def parse(cls, spec: str) -> FaultPlan:
        """Parse ``"seed=1,drop_reply=0.05,fault_at=120"`` (for CLI options); BadInput names the key."""
        fields = {f.name: f for f in dataclasses.fields(cls)}
        values: dict[str, object] = {}
        for item in filter(None, (s.strip() for s in spec.split(","))):
            key, sep, raw = item.partition("=")
            key = key.strip()
            if not sep or key not in fields:
                raise BadInput(f"faults: unknown or malformed item {item!r} (keys: {', '.join(fields)})")
            try:
                if key == "fault_text":
                    values[key] = raw
                elif key in ("drop_reply", "garble", "resend"):
                    values[key] = float(raw)
                else:
                    values[key] = int(raw)
            except ValueError:
                raise BadInput(f"faults: {key}: not a number: {raw!r}") from None
        return cls(**values)  # type: ignore[arg-type]
