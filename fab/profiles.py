"""Printer profiles: YAML files describing a machine, its nozzles, inks, dispensers and dialect.

Validated strictly on load (unknown, missing or ill-typed keys name the file and the key). Shipped
profiles live in ``printer_profiles/``; a profile is named by its file stem or given as a path.
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import yaml

from design.fileio import read_input_text
from design.limits import MAX_PROFILE_FILE_BYTES
from design.validate import DuplicateKeyError, SchemaError, StrictLoader, from_dict, to_dict
from fab.errors import BadInput

PROFILE_DIR = Path(__file__).resolve().parent.parent / "printer_profiles"
# the strict loader is shared with the design file (design/validate.py)
_YAML_LOADER = StrictLoader

# Plausibility limits for profile numbers: far beyond any DIW machine, but small enough that the
# compiler, estimator and geometry never overflow (a 1e300 mm/s speed or a 1e-300 mm filament is a typo).
MAX_LENGTH_MM = 1e4  # 10 m
MAX_SPEED_MM_S = 1e4
MAX_ACCEL_MM_S2 = 1e7
MAX_TIME_S = 1e5  # ~28 h
MIN_FILAMENT_WIDTH_MM = 0.01  # 10 um: a beam is at most a few thousand rows wide
# valve.sync_command values: M400 ("finish moves": Marlin's planner.synchronize(), RepRap's M400).
# Only M400: the program reader must tell the sync line from a dwell op (G4 P0 would be a Dwell).
SYNC_COMMANDS = ("M400",)


def _require(
    obj: object, positive: tuple[str, ...] = (), non_negative: tuple[str, ...] = (), limit: float = 0.0
) -> None:
    """ValueError naming the first field of ``obj`` that is not > 0 (``positive``) or >= 0, or above ``limit``."""
    for name in positive + non_negative:
        v = getattr(obj, name)
        if v is None:
            continue
        if name in positive and not v > 0:
            raise ValueError(f"{name} must be positive, got {v!r}")
        if name in non_negative and not v >= 0:
            raise ValueError(f"{name} must be >= 0, got {v!r}")
        if limit and abs(v) > limit:
            raise ValueError(f"{name} = {v!r} is implausibly large (limit {limit:g})")


@dataclass(frozen=True)
class Axis:
    """One machine axis: travel limits (machine frame), speed and acceleration limits."""

    min_mm: float
    max_mm: float
    max_speed_mm_s: float
    max_accel_mm_s2: float

    def __post_init__(self) -> None:
        if not self.max_mm > self.min_mm:
            raise ValueError(f"max_mm {self.max_mm} must exceed min_mm {self.min_mm}")
        if not (self.max_speed_mm_s > 0 and self.max_accel_mm_s2 > 0):
            raise ValueError("max_speed_mm_s and max_accel_mm_s2 must be positive")
        for name in ("min_mm", "max_mm"):
            if abs(getattr(self, name)) > MAX_LENGTH_MM:
                raise ValueError(
                    f"{name} = {getattr(self, name)!r} is implausibly large (limit {MAX_LENGTH_MM:g})"
                )
        _require(self, positive=("max_speed_mm_s",), limit=MAX_SPEED_MM_S)
        _require(self, positive=("max_accel_mm_s2",), limit=MAX_ACCEL_MM_S2)


@dataclass(frozen=True)
class Motion:
    """Motion limits and cornering model used by the time estimator and the simulated printer."""

    x: Axis
    y: Axis
    z: Axis
    max_accel_mm_s2: float  # path acceleration limit
    junction: Literal["deviation", "square_corner", "stop"] = "deviation"
    junction_deviation_mm: float = 0.013
    square_corner_velocity_mm_s: float = 5.0
    command_overhead_s: float = 0.0  # fixed per-command cost where the controller has one
    # Klipper's minimum_cruise_ratio (0 = plain trapezoids; Klipper's own default is 0.5): each move's
    # cruise speed is capped by a lookahead at max_accel * (1 - ratio), see fab/timing.py
    minimum_cruise_ratio: float = 0.0
    # fixed wait each time motion restarts after a synchronising command (Klipper ~0.25 s, Marlin ~0.1 s)
    sync_delay_s: float = 0.0
    # Where homing leaves the machine (machine coordinates). None: (x.min, y.min, z.max), a DIW
    # gantry homing with the nozzle up; a Marlin homing Z onto the bed sets e.g. [0, 0, 0].
    home_mm: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        if self.home_mm is not None:
            for axis, v, ax in zip("xyz", self.home_mm, (self.x, self.y, self.z)):
                if not ax.min_mm - 1e-9 <= v <= ax.max_mm + 1e-9:
                    raise ValueError(
                        f"home_mm: {axis} = {v!r} is outside the {axis} travel {ax.min_mm}..{ax.max_mm}"
                    )
        _require(self, positive=("max_accel_mm_s2",), limit=MAX_ACCEL_MM_S2)
        _require(self, non_negative=("junction_deviation_mm",), limit=MAX_LENGTH_MM)
        _require(self, non_negative=("square_corner_velocity_mm_s",), limit=MAX_SPEED_MM_S)
        _require(self, non_negative=("command_overhead_s", "sync_delay_s"), limit=MAX_TIME_S)
        if not 0.0 <= self.minimum_cruise_ratio < 1.0:
            raise ValueError(f"minimum_cruise_ratio must be in [0, 1), got {self.minimum_cruise_ratio!r}")


@dataclass(frozen=True)
class Nozzle:
    """Nozzle geometry: bore, outer diameter at the tip, and the cone above it."""

    inner_diameter_mm: float
    outer_diameter_mm: float
    cone_half_angle_deg: float = 30.0  # 0 = straight barrel
    cone_height_mm: float = 5.0

    def __post_init__(self) -> None:
        if not 0 < self.inner_diameter_mm < self.outer_diameter_mm:
            raise ValueError("need 0 < inner_diameter_mm < outer_diameter_mm")
        _require(self, positive=("outer_diameter_mm",), non_negative=("cone_height_mm",), limit=MAX_LENGTH_MM)
        if not 0 <= self.cone_half_angle_deg < 90:
            raise ValueError(f"cone_half_angle_deg must be in [0, 90), got {self.cone_half_angle_deg!r}")


@dataclass(frozen=True)
class Valve:
    """How a tool's valve is switched: a controller digital output, M-codes, or a dispenser command."""

    kind: Literal["digital_output", "mcode", "dispenser"]
    output: int | None = None  # digital output bit for kind=digital_output
    on_command: str | None = None  # template for kind=mcode, e.g. "M42 P4 S255"
    off_command: str | None = None
    switch_s: float = 0.01  # time for the valve to switch
    # G-code written on its own line right before each on/off command: "M400" (finish every queued
    # move). Marlin queues G0/G1 in its planner and answers ok at once, but runs M42 the moment it
    # is parsed, so without it the valve switches while up to 16 earlier moves are still to run.
    # None: derived, see valve_sync_command() (M400 for an mcode valve on a gcode-serial machine).
    sync_command: str | None = None

    def __post_init__(self) -> None:
        if self.sync_command is not None:
            if self.kind != "mcode":
                raise ValueError(
                    f"sync_command: only an mcode valve takes one (a {self.kind} valve switches in step "
                    f"with motion), got {self.sync_command!r}"
                )
            if self.sync_command not in SYNC_COMMANDS:
                raise ValueError(
                    f"sync_command: must be one of {', '.join(SYNC_COMMANDS)}, got {self.sync_command!r}"
                )
        if self.kind == "digital_output" and (self.output is None or self.output < 0):
            raise ValueError("valve kind digital_output needs output (a bit number >= 0)")
        if self.kind == "mcode" and not (self.on_command and self.off_command):
            raise ValueError("valve kind mcode needs on_command and off_command")
        if self.switch_s < 0:
            raise ValueError(f"switch_s must be >= 0, got {self.switch_s}")
        _require(self, non_negative=("switch_s",), limit=MAX_TIME_S)


@dataclass(frozen=True)
class Tool:
    """A nozzle on the machine: which ink it carries, its offset from tool 0 and its valve."""

    name: str
    ink: str  # key into Profile.inks
    offset_mm: tuple[float, float, float]
    valve: Valve
    nozzle: Nozzle
    dispenser: str | None = None  # key into Profile.dispensers

    def __post_init__(self) -> None:
        if not self.name.strip():
            raise ValueError("name must not be empty")
        if any(abs(v) > MAX_LENGTH_MM for v in self.offset_mm):
            raise ValueError(
                f"offset_mm {list(self.offset_mm)} is implausibly large (limit {MAX_LENGTH_MM:g})"
            )


@dataclass(frozen=True)
class Ink:
    """An ink: magnetised or not, its calibration, and the pressure it prints at."""

    magnetised: bool
    pressure_psi: float
    # +1: a filament's magnetization points along its print direction; -1: against it.
    direction_sign: int = 1
    m_density_kA_m: float | None = None  # M of one filament (calibration); None for inactive ink
    # the ink's material file (a shipped name or a path, relative to the profile's folder): what
    # `voxfab run` designs with (docs/profiles.md); checked on load against m_density_kA_m
    material: str | None = None

    def __post_init__(self) -> None:
        if self.direction_sign not in (1, -1):
            raise ValueError(f"direction_sign must be 1 or -1, got {self.direction_sign}")
        if not self.pressure_psi > 0:
            raise ValueError(f"pressure_psi must be positive, got {self.pressure_psi}")
        _require(self, positive=("pressure_psi", "m_density_kA_m"), limit=1e4)
        if self.material is not None and not (self.magnetised and self.material.strip()):
            raise ValueError("material: a magnetised ink's material file (a shipped name or a path)")


@dataclass(frozen=True)
class Dispenser:
    """A pneumatic dispenser (Nordson EFD Ultimus V) on a serial port."""

    kind: Literal["ultimus", "none"] = "ultimus"
    port: str | None = None
    baudrate: int = 115200
    timeout_s: float = 1.0

    def __post_init__(self) -> None:
        _require(self, positive=("baudrate",))
        _require(self, positive=("timeout_s",), limit=MAX_TIME_S)


@dataclass(frozen=True)
class Process:
    """DIW process settings: raster, heights, speeds, dwells for pneumatic lag, clearances."""

    filament_width_mm: float
    layer_height_mm: float
    lift_height_mm: float  # above the top of printed material for travels between filaments
    print_speed_mm_s: float
    travel_speed_mm_s: float
    z_speed_mm_s: float
    start_dwell_s: float  # dwell after opening the valve to build flow
    stop_dwell_s: float  # dwell after closing the valve (tail)
    lead_in_mm: float = 0.0
    lead_out_mm: float = 0.0
    clearance_mm: float = 0.2  # minimum nozzle clearance over printed material
    safe_z_mm: float = 10.0  # height for tool changes and parking
    tool_change_s: float = 2.0
    ink_swap_s: float = 120.0  # operator time for a manual syringe swap
    prime_length_mm: float = 5.0
    plate_origin_mm: tuple[float, float] = (10.0, 10.0)  # where the first beam's root sits
    beam_spacing_mm: float = 5.0  # minimum gap between beams on one plate
    park_mm: tuple[float, float, float] = (0.0, 0.0, 20.0)
    max_layers: int = 8

    def __post_init__(self) -> None:
        lengths_pos = ("filament_width_mm", "layer_height_mm", "safe_z_mm")
        lengths_nn = (
            "lift_height_mm",
            "lead_in_mm",
            "lead_out_mm",
            "clearance_mm",
            "prime_length_mm",
            "beam_spacing_mm",
        )
        _require(self, positive=lengths_pos, non_negative=lengths_nn, limit=MAX_LENGTH_MM)
        _require(
            self, positive=("print_speed_mm_s", "travel_speed_mm_s", "z_speed_mm_s"), limit=MAX_SPEED_MM_S
        )
        _require(
            self,
            non_negative=("start_dwell_s", "stop_dwell_s", "tool_change_s", "ink_swap_s"),
            limit=MAX_TIME_S,
        )
        if self.filament_width_mm < MIN_FILAMENT_WIDTH_MM:
            raise ValueError(
                f"filament_width_mm must be >= {MIN_FILAMENT_WIDTH_MM} mm, got {self.filament_width_mm!r}"
            )
        for name in ("plate_origin_mm", "park_mm"):
            if any(abs(v) > MAX_LENGTH_MM for v in getattr(self, name)):
                raise ValueError(
                    f"{name} {list(getattr(self, name))} is implausibly large (limit {MAX_LENGTH_MM:g})"
                )
        if not 1 <= self.max_layers <= 1000:
            raise ValueError(f"max_layers must be in 1..1000, got {self.max_layers!r}")


@dataclass(frozen=True)
class Connection:
    """Which back end drives the machine and how to reach it."""

    kind: Literal["simulated", "gcode-serial", "aerotech"]
    port: str | None = None  # device path or pyserial URL (socket://host:8000)
    baudrate: int = 115200
    timeout_s: float = 5.0
    rx_buffer_bytes: int = 127  # firmware receive buffer: bytes in flight never exceed it
    resend_limit: int = 10

    def __post_init__(self) -> None:
        _require(self, positive=("baudrate",))
        _require(self, positive=("timeout_s",), limit=MAX_TIME_S)
        _require(self, non_negative=("resend_limit",))
        if self.rx_buffer_bytes < 16:
            raise ValueError(
                f"rx_buffer_bytes must be >= 16 (a command line must fit), got {self.rx_buffer_bytes!r}"
            )


@dataclass(frozen=True)
class Dialect:
    """Program dialect and the command templates it is written with."""

    name: Literal["gcode", "aerobasic"]
    start: tuple[str, ...] = ()  # lines emitted after the header (enable, home, units ...)
    end: tuple[str, ...] = ()  # lines emitted at the end (after valves are closed and the nozzle parked)
    pause: str | None = None  # operator pause template, e.g. 'M0 {message}'
    decimals: int = 4

    def __post_init__(self) -> None:
        if not 0 <= self.decimals <= 6:
            raise ValueError(f"decimals must be 0..6, got {self.decimals}")
        if self.pause is not None and self.pause.count("{message}") != 1:
            raise ValueError(f"pause must contain {{message}} exactly once, got {self.pause!r}")


@dataclass(frozen=True)
class Profile:
    """A printer profile: everything the compiler, checks, estimator, emitters and drivers need."""

    name: str
    description: str
    dialect: Dialect
    motion: Motion
    process: Process
    tools: tuple[Tool, ...]
    inks: dict[str, Ink]
    connection: Connection
    dispensers: dict[str, Dispenser] | None = None

    def __post_init__(self) -> None:
        for key in ("name", "description"):
            text = getattr(self, key)
            if any(c in text for c in "\r\n\0"):
                raise ValueError(
                    f"{key}: must be one line (it goes into program header comments), got {text!r}"
                )
        if not self.name.strip():
            raise ValueError("name: must not be empty")
        if not self.tools:
            raise ValueError("tools: at least one tool is required")
        for i, t in enumerate(self.tools):
            if t.ink not in self.inks:
                raise ValueError(f"tools[{i}].ink: unknown ink {t.ink!r} (inks: {', '.join(self.inks)})")
            if t.dispenser is not None and t.dispenser not in (self.dispensers or {}):
                raise ValueError(f"tools[{i}].dispenser: unknown dispenser {t.dispenser!r}")
        if not any(ink.magnetised for ink in self.inks.values()):
            raise ValueError("inks: need a magnetised ink")

    def tool_for_ink(self, magnetised: bool) -> int | None:
        """Index of the first tool loaded with a magnetised (or inactive) ink, None if there is none."""
        for i, t in enumerate(self.tools):
            if self.inks[t.ink].magnetised == magnetised:
                return i
        return None

    @property
    def manual_swap(self) -> bool:
        """True when one nozzle carries every ink and the operator swaps syringes."""
        return len(self.tools) == 1


def home_position_mm(motion: Motion) -> tuple[float, float, float]:
    """Where homing leaves the machine: ``motion.home_mm``, else (x.min, y.min, z.max) (nozzle up)."""
    if motion.home_mm is not None:
        return tuple(float(v) for v in motion.home_mm)
    return (float(motion.x.min_mm), float(motion.y.min_mm), float(motion.z.max_mm))


def valve_sync_command(profile: Profile, tool: int) -> str | None:
    """The command written before each on/off line of ``tool``'s valve, or None.

    ``valve.sync_command`` when set; else ``M400`` for an ``mcode`` valve of a ``gcode-serial``
    machine (Marlin runs M42 at once, ahead of the queued moves: MarlinFirmware/Marlin #3214,
    #11060); else None (the simulated printer and the A3200 switch valves in step with motion).
    """
    v = profile.tools[tool].valve
    if v.sync_command is not None:
        return v.sync_command
    if v.kind == "mcode" and profile.connection.kind == "gcode-serial":
        return SYNC_COMMANDS[0]
    return None


def shipped_profiles() -> list[str]:
    return sorted(p.stem for p in PROFILE_DIR.glob("*.yaml"))


def resolve_profile_path(name_or_path: str) -> Path:
    """The file a shipped profile name or a path stands for; BadInput for an unknown name."""
    if not str(name_or_path).strip():
        raise BadInput(
            f"empty profile name (shipped: {', '.join(shipped_profiles())}, or a path to a YAML file)"
        )
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        return p
    cand = PROFILE_DIR / f"{name_or_path}.yaml"
    if cand.exists():
        return cand
    raise BadInput(f"unknown profile {name_or_path!r} (shipped: {', '.join(shipped_profiles())})")


def load_profile(name_or_path: str) -> Profile:
    """Load and validate a profile by shipped name or path; raises BadInput naming file and key."""
    path = resolve_profile_path(name_or_path)
    if path.is_dir():
        raise BadInput(f"{path}: is a directory, not a profile file")
    try:  # a regular file of at most MAX_PROFILE_FILE_BYTES (a device or FIFO would never end)
        text = read_input_text(path, "a profile file", MAX_PROFILE_FILE_BYTES, BadInput)
        data = yaml.load(text, Loader=_YAML_LOADER)
    except FileNotFoundError:
        raise BadInput(f"{path}: no such profile file") from None
    except DuplicateKeyError as exc:
        raise BadInput(f"{path}: {exc}") from None
    except yaml.YAMLError:
        raise BadInput(f"{path}: not valid YAML") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise BadInput(f"{path}: cannot read: {exc}") from None
    try:
        profile = from_dict(Profile, data, str(path))
    except SchemaError as exc:
        raise BadInput(str(exc)) from None
    for name in profile.inks:  # each ink's material file read and checked now, not at design time
        ink_material(profile, name, path)
    return profile


def ink_material(profile: Profile, ink: str, profile_path: Path) -> tuple[Path, object] | None:
    """(path, MaterialFile) of ``inks.<ink>.material``: a shipped material name, else a path (relative
    to the profile's folder); None without one. BadInput (naming the profile and the key) when it is
    unreadable or its M differs from the ink's m_density_kA_m."""
    from design.materialfile import MATERIAL_DIR, MaterialFileError, load_material

    value = profile.inks[ink].material
    if value is None:
        return None
    shipped = MATERIAL_DIR / f"{value}.yaml"
    where = shipped if shipped.is_file() else Path(profile_path).parent / Path(value).expanduser()
    try:
        mf = load_material(where)
    except MaterialFileError as exc:
        raise BadInput(f"{profile_path}: inks.{ink}.material: {exc}") from None
    m = profile.inks[ink].m_density_kA_m
    if m is not None and abs(m - mf.material.magnetization_kA_m) > 1e-9 * m:
        raise BadInput(
            f"{profile_path}: inks.{ink}: m_density_kA_m {m:g} differs from material {mf.name}'s "
            f"magnetization_kA_m {mf.material.magnetization_kA_m:g}; give one, or make them agree"
        )
    return where, mf


def _without_defaults(obj: object) -> object:
    """to_dict(obj) with every field equal to its dataclass default left out (recursively)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out = {}
        for f in dataclasses.fields(obj):
            if not f.init:
                continue
            value = getattr(obj, f.name)
            if f.default is not dataclasses.MISSING and value == f.default:
                continue
            out[f.name] = _without_defaults(value)
        return out
    if isinstance(obj, (list, tuple)):
        return [_without_defaults(v) for v in obj]
    if isinstance(obj, dict):
        return {k: _without_defaults(v) for k, v in obj.items()}
    return obj


def canonical_yaml(profile: Profile) -> str:
    """The profile as canonical YAML: sorted keys, block style, defaults left out.

    Leaving defaults out makes the hash independent of comments, key order, number spelling and of
    optional fields added to the schema later, so a program stays valid for an unchanged machine.
    """
    return yaml.safe_dump(
        _without_defaults(profile), sort_keys=True, default_flow_style=False, allow_unicode=True, width=1000
    )


def profile_sha256(profile: Profile) -> str:
    """sha256 (hex) of :func:`canonical_yaml`: what a program header pins its profile with."""
    return hashlib.sha256(canonical_yaml(profile).encode("utf-8")).hexdigest()


def profile_to_dict(profile: Profile) -> dict:
    """Every field of the profile (defaults included) as a plain dict, for `profiles show --json`."""
    return to_dict(profile)


def longest_wire_line(profile: Profile, lines: list[str] | None = None) -> tuple[int, str]:
    """(bytes, command) of the longest line a serial G-code link would frame (``N<n> <cmd>*<cs>\\n``,
    with a 6-digit line number and a 3-digit checksum): of ``lines`` (a program), or else of the
    lines this profile itself writes (start, end, valves, syncs, a move to the far corner at the
    fastest feed). Operator messages are shortened to fit, so they do not count."""
    if lines is None:
        m, d = profile.motion, profile.dialect.decimals
        far = [max(abs(a.min_mm), abs(a.max_mm)) for a in (m.x, m.y, m.z)]
        feed = max(a.max_speed_mm_s for a in (m.x, m.y, m.z)) * 60.0
        lines = [*profile.dialect.start, *profile.dialect.end]
        lines.append(f"G1 X-{far[0]:.{d}f} Y-{far[1]:.{d}f} Z-{far[2]:.{d}f} F{feed:.{d}f}")
        for t in profile.tools:
            lines += [c for c in (t.valve.on_command, t.valve.off_command, t.valve.sync_command) if c]
    best = (0, "")
    for text in lines:
        cmd = text.split(";", 1)[0].strip()
        if not cmd or cmd.split(" ", 1)[0].upper() in ("M0", "M1", "M117"):
            continue
        size = len(f"N999999 {cmd}*255\n")
        best = max(best, (size, cmd))
    return best


def check_line_fit(profile: Profile, lines: list[str] | None = None) -> None:
    """BadInput (one line: the profile, the setting, the longest line) when a gcode-serial profile's
    longest line, or the longest of ``lines`` (a program compiled for it), cannot fit its own receive
    buffer ``connection.rx_buffer_bytes``: no print could start."""
    if profile.connection.kind != "gcode-serial":
        return
    size, cmd = max(longest_wire_line(profile), longest_wire_line(profile, lines) if lines else (0, ""))
    limit = profile.connection.rx_buffer_bytes
    if size > limit:
        raise BadInput(
            f"profile {profile.name!r}: connection.rx_buffer_bytes {limit} is less than its longest line "
            f"on the wire, {size} bytes ({cmd!r}); raise rx_buffer_bytes (Marlin: 128) or lower dialect.decimals"
        )
