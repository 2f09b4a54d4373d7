"""Streaming throughput to the virtual Marlin over a real pty: the windowed driver vs stop-and-wait.

Both senders number and checksum every line and talk to the same firmware on the same pty, in the
same run, so the ratio is meaningful on a loaded machine. Three cases (``--cases``):

- ``pty``: the bare pty (far faster than any real link). Target: >= 2,000 lines/s windowed.
- ``fallback``: the profile's 127-byte window against a firmware with a 64-byte receive buffer
  (OctoPrint's virtual printer's default): the driver must find the overflow and fall back.
- ``wire``: the virtual Marlin paced to 115,200 baud (10 bits a byte each way) with a per-line
  firmware latency uniform in 1-3 ms (fab/virtual/pacing.py). Lines/s as a fraction of what the
  wire carries for the program's mean framed line: windowed >= 90 %, stop-and-wait beside it.

    python tools/bench_serial.py                    # 10,000 lines, firmware in this process
    python tools/bench_serial.py --firmware subprocess --faults resend=0.01,drop_ok=0.01 --json
    python tools/bench_serial.py --latency-ms 1        # a USB-like link: 1 ms each way
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import serial  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.progress import Progress  # noqa: E402
from rich.table import Table  # noqa: E402

from fab.printers.gcode_serial import GcodeSerialPrinter  # noqa: E402
from fab.printers.marlin_link import frame, program_commands  # noqa: E402
from fab.profiles import load_profile  # noqa: E402
from fab.virtual.marlin import MarlinFaults, VirtualMarlin  # noqa: E402
from fab.virtual.pacing import Paced  # noqa: E402
from fab.virtual.pty import PtyServer  # noqa: E402

TARGET_LINES_S = 2000.0
WIRE_TARGET = 0.90  # windowed lines/s as a fraction of what the wire carries


def make_program(n: int) -> list[str]:
    """A program shaped like the emitter's output: start lines, travels, valve-switched prints."""
    lines = ["G21", "G90", "M83", "G28"]
    i = 0
    while len(lines) < n:
        x, y = 20 + i % 60, 20 + (i // 60) % 60
        if i % 5 == 0:
            lines += ["M42 P4 S255", f"G1 X{x + 1}.25 F300", "M42 P4 S0"]
        lines.append(f"G0 X{x}.5 Y{y}.75 Z1.3 F1200")
        i += 1
    return lines[:n]


class Latency:
    """A link with a fixed one-way delay (USB frames: ~1 ms) in front of the firmware handler."""

    def __init__(self, fw: VirtualMarlin, one_way_s: float):
        self.fw, self.d = fw, one_way_s
        self._inbound: list[tuple[float, bytes]] = []
        self._outbound: list[tuple[float, bytes]] = []

    def __call__(self, data: bytes) -> bytes:
        self._inbound.append((time.monotonic() + self.d, data))
        return self.tick(time.monotonic())

    def on_connect(self) -> bytes:
        return self.fw.on_connect()

    def tick(self, now: float) -> bytes:
        while self._inbound and self._inbound[0][0] <= now:
            out = self.fw(self._inbound.pop(0)[1])
            if out:
                self._outbound.append((now + self.d, out))
        out = self.fw.tick(now)
        if out:
            self._outbound.append((now + self.d, out))
        ready = b""
        while self._outbound and self._outbound[0][0] <= now:
            ready += self._outbound.pop(0)[1]
        return ready


class Firmware:
    """The virtual Marlin, in this process (a PtyServer thread) or as `voxfab simulator serve`."""

    def __init__(
        self,
        profile_name: str,
        where: str,
        faults: str | None,
        advanced_ok: bool = False,
        latency_s: float = 0.0,
        rx_buffer_bytes: int | None = None,
        paced: tuple[int, tuple[float, float]] | None = None,
    ):
        self.where = where
        self.proc: subprocess.Popen | None = None
        self.server: PtyServer | None = None
        if where == "subprocess":
            cmd = [sys.executable, "-m", "fab.cli", "simulator", "serve", "--profile", profile_name]
            if faults:
                cmd += ["--faults", faults]
            if advanced_ok:
                cmd.append("--advanced-ok")
            self.proc = subprocess.Popen(
                cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=os.environ
            )
            self.path = self.proc.stdout.readline().strip()
        else:
            fw = VirtualMarlin(
                load_profile(profile_name),
                faults=MarlinFaults.parse(faults or ""),
                advanced_ok=advanced_ok,
                rx_buffer_bytes=rx_buffer_bytes,
            )
            self.fw = fw
            if paced is not None:  # a 115,200-baud wire and a per-line firmware latency
                self.server = PtyServer(Paced(fw, paced[0], latency_s=paced[1]), poll_s=0.0005)
            elif latency_s > 0:
                self.server = PtyServer(Latency(fw, latency_s), poll_s=0.001)
            else:
                self.server = PtyServer(fw)
            self.path = self.server.start()

    def close(self) -> None:
        if self.server is not None:
            self.server.close()
        if self.proc is not None:
            self.proc.terminate()
            self.proc.wait(10)


def stop_and_wait(path: str, commands: list[str], advance) -> float:
    """The printcore way: one numbered line, wait for its ok, the next. Returns seconds."""
    with serial.serial_for_url(path, baudrate=115200, timeout=2.0) as ser:
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:  # boot: start + echo line
            if ser.readline().startswith(b"echo:"):
                break
        t0 = time.perf_counter()
        ser.write(frame(0, "M110 N0"))
        _wait_ok(ser)
        for n, cmd in enumerate(commands, start=1):
            ser.write(frame(n, cmd))
            _wait_ok(ser)
            if n % 200 == 0:
                advance(200)
        return time.perf_counter() - t0


def _wait_ok(ser: serial.Serial) -> None:
    while True:
        line = ser.readline()
        if not line:
            raise RuntimeError("stop-and-wait: no ok within 2 s")
        if line.startswith(b"ok"):
            return
        if line.startswith(b"Resend"):
            raise RuntimeError("stop-and-wait sender does not handle resends: run it without --faults")


def windowed(path: str, profile, lines: list[str], advance) -> tuple[float, dict]:
    pr = GcodeSerialPrinter(profile, path)
    pr.connect()
    t0 = time.perf_counter()
    pr.run(lines, on_progress=lambda p: advance(1))
    dt = time.perf_counter() - t0
    stats = pr.status().extra
    pr.close()
    return dt, stats


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lines", type=int, default=10_000)
    ap.add_argument("--profile", default="simulated")
    ap.add_argument("--firmware", choices=("inprocess", "subprocess"), default="inprocess")
    ap.add_argument("--faults", default=None, help="faults for the windowed run only (marlin spec)")
    ap.add_argument("--advanced-ok", action="store_true", help="firmware answers ok N<line> (windowed run)")
    ap.add_argument(
        "--latency-ms",
        type=float,
        default=0.0,
        help="one-way link delay, e.g. 1 for USB (in-process firmware)",
    )
    ap.add_argument("--cases", default="pty,fallback,wire", help="which cases: pty, fallback, wire")
    ap.add_argument("--fallback-rx", type=int, default=64, help="the firmware's buffer in the fallback case")
    ap.add_argument("--wire-lines", type=int, default=2_000, help="program length of the wire-rate case")
    ap.add_argument("--baud", type=int, default=115_200, help="wire-rate case: 10 bits a byte each way")
    ap.add_argument("--fw-latency-ms", default="1,3", help="wire-rate case: per-line latency, uniform lo,hi")
    ap.add_argument("--json", action="store_true")
    return ap


def _pair(args, bar, case: str, lines: list[str], profile, saw_fw: dict, win_fw: dict) -> list[dict]:
    """Stop-and-wait then windowed, each against a fresh firmware made from its kwargs."""
    commands = [c for c, _ in program_commands(lines)]
    rows = []
    for sender, kw in (("stop-and-wait", saw_fw), ("windowed", win_fw)):
        if kw is None:
            continue
        task = bar.add_task(f"{case}: {sender}", total=len(commands))
        fw = Firmware(args.profile, **kw)
        advance = functools.partial(bar.advance, task)
        try:
            if sender == "stop-and-wait":
                dt, stats = stop_and_wait(fw.path, commands, advance), {}
            else:
                dt, stats = windowed(fw.path, profile, lines, advance)
        finally:
            fw.close()
        rows.append({"case": case, "sender": sender, "lines": len(commands), "seconds": dt, **stats})
    return rows


def wire_limit_lines_s(commands: list[str], baud: int) -> tuple[float, float]:
    """(mean framed line bytes, lines/s the wire carries at ``baud``, 10 bits a byte) for the program."""
    mean = sum(len(frame(n, c)) for n, c in enumerate(commands, start=1)) / len(commands)
    return mean, baud / 10.0 / mean


def _measure(args, profile, lines: list[str]) -> list[dict]:
    """Each case's senders against fresh firmwares, in one run: rows with seconds and the driver's stats."""
    cases = {c.strip() for c in args.cases.split(",") if c.strip()}
    rows: list[dict] = []
    latency_s = args.latency_ms / 1000.0
    base = {"where": args.firmware, "latency_s": latency_s}
    with Progress(console=Console(stderr=True), transient=True) as bar:
        if "pty" in cases:
            rows += _pair(args, bar, "pty", lines, profile, {**base, "faults": None},
                          {**base, "faults": args.faults, "advanced_ok": args.advanced_ok})  # fmt: skip
        if "fallback" in cases:  # the profile's 127-byte window against a smaller firmware buffer
            small = {"where": "inprocess", "faults": None, "rx_buffer_bytes": args.fallback_rx}
            rows += _pair(args, bar, f"fallback ({args.fallback_rx} B firmware)", lines, profile, None, small)
        if "wire" in cases:
            lo, hi = (float(v) / 1000.0 for v in args.fw_latency_ms.split(","))
            paced = {"where": "inprocess", "faults": None, "paced": (args.baud, (lo, hi))}
            wire_lines = make_program(args.wire_lines)
            _, limit = wire_limit_lines_s([c for c, _ in program_commands(wire_lines)], args.baud)
            wire_rows = _pair(args, bar, f"wire {args.baud} baud", wire_lines, profile, paced, paced)
            for r in wire_rows:
                r["wire_limit_lines_s"] = limit
            rows += wire_rows
    for r in rows:
        r["lines_per_s"] = r["lines"] / r["seconds"]
        if "wire_limit_lines_s" in r:
            r["fraction_of_wire"] = r["lines_per_s"] / r["wire_limit_lines_s"]
        same = [q for q in rows if q["case"] == r["case"] and q["sender"] == "stop-and-wait"]
        if same:
            r["ratio_vs_stop_and_wait"] = r["lines_per_s"] / (same[0]["lines"] / same[0]["seconds"])
    return rows


def _print_table(args, profile, rows: list[dict], meets: bool) -> None:
    table = Table(
        title=f"G-code streaming over a pty ({args.firmware} firmware, rx buffer "
        f"{profile.connection.rx_buffer_bytes} B, link delay {args.latency_ms:g} ms, "
        f"faults: {args.faults or 'none'})"
    )
    cols = ("case", "sender", "lines", "seconds", "lines/s", "vs s&w", "of wire", "window B", "resends")
    for col in cols:
        table.add_column(col, justify="left" if col in ("case", "sender") else "right")
    for r in rows:
        table.add_row(
            r["case"],
            r["sender"],
            str(r["lines"]),
            f"{r['seconds']:.2f}",
            f"{r['lines_per_s']:.0f}",
            f"{r['ratio_vs_stop_and_wait']:.2f}" if "ratio_vs_stop_and_wait" in r else "-",
            f"{100 * r['fraction_of_wire']:.1f} %" if "fraction_of_wire" in r else "-",
            str(r.get("window_bytes", "-")),
            str(r.get("resends", "-")),
        )
    Console(width=140).print(table)
    wire = [r for r in rows if "fraction_of_wire" in r]
    if wire:
        print(f"wire limit at {args.baud} baud: {wire[0]['wire_limit_lines_s']:.0f} lines/s for this program's "
              f"mean line; target windowed >= {100 * WIRE_TARGET:.0f} %")  # fmt: skip
    if args.latency_ms or args.faults:
        print(
            "(the 2,000 lines/s target is for the plain pty without faults; with a link delay the "
            "window's bound is rx_buffer_bytes per round trip)"
        )
    elif any(r["case"] == "pty" for r in rows):
        verdict = "meets" if meets else "MISSES"
        pty = next(r for r in rows if r["case"] == "pty" and r["sender"] == "windowed")
        print(f"windowed {pty['lines_per_s']:.0f} lines/s {verdict} the {TARGET_LINES_S:.0f} lines/s target")


def main(argv: list[str] | None = None) -> int:
    ap = _parser()
    args = ap.parse_args(argv)
    if args.latency_ms and args.firmware != "inprocess":
        ap.error("--latency-ms needs --firmware inprocess")
    profile = load_profile(args.profile)
    profile = dataclasses.replace(
        profile, connection=dataclasses.replace(profile.connection, kind="gcode-serial", timeout_s=0.5)
    )
    rows = _measure(args, profile, make_program(args.lines))
    win = {r["case"]: r for r in rows if r["sender"] == "windowed"}
    pty = win.get("pty")
    wire = next((r for r in rows if r["sender"] == "windowed" and "fraction_of_wire" in r), None)
    result = {
        "firmware": args.firmware,
        "rx_buffer_bytes": profile.connection.rx_buffer_bytes,
        "faults": args.faults,
        "advanced_ok": args.advanced_ok,
        "latency_ms": args.latency_ms,
        "target_lines_per_s": TARGET_LINES_S,
        "meets_target": pty is not None and pty["lines_per_s"] >= TARGET_LINES_S,
        "wire_target_fraction": WIRE_TARGET,
        "meets_wire_target": wire is not None and wire["fraction_of_wire"] >= WIRE_TARGET,
        "rows": rows,
    }
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        _print_table(args, profile, rows, result["meets_target"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
