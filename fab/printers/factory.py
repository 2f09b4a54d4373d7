"""Open the printer back end a profile asks for: simulated, gcode-serial (Marlin) or aerotech (A3200)."""

from __future__ import annotations

from fab.errors import BadInput
from fab.printers.base import Printer
from fab.printers.faults import FaultPlan
from fab.profiles import Profile


def open_printer(
    profile: Profile,
    port: str | None = None,
    *,
    dispenser_port: str | None = None,
    faults: FaultPlan | None = None,
) -> Printer:
    """The Printer for ``profile`` (not yet connected: use ``with printer:`` or ``connect()``).

    Simulated when no port is given (dry run of any profile, faults injected on request) or when the
    profile's connection kind is ``simulated``; otherwise the real driver for the connection kind,
    on ``port`` (a device path or a pyserial URL such as ``socket://host:8000``).
    Example: ``open_printer(load_profile("aerotech-a3200-dual"), "socket://127.0.0.1:8000")``.
    """
    kind = profile.connection.kind
    if port is None or kind == "simulated":
        from fab.printers.simulated import SimulatedPrinter

        return SimulatedPrinter(profile, faults)
    if faults is not None:
        raise BadInput(f"faults: fault injection is for the simulated printer, not a {kind} port ({port})")
    if kind == "gcode-serial":
        from fab.printers.gcode_serial import GcodeSerialPrinter

        return GcodeSerialPrinter(profile, port)
    if kind == "aerotech":
        from fab.printers.aerotech import AerotechPrinter

        return AerotechPrinter(profile, port, dispenser_port=dispenser_port)
    raise BadInput(f"profile {profile.name!r}: connection.kind {kind!r} has no printer back end")
