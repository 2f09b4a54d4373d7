"""Streaming throughput to the virtual Marlin over a real pty: the windowed driver vs stop-and-wait.

Both senders number and checksum every line and talk to the same firmware on the same pty, in the
same run, so the ratio is meaningful on a loaded machine. Target: >= 2,000 lines/s windowed.

    python tools/bench_serial.py                    # 10,000 lines, firmware in this process
    python tools/bench_serial.py --firmware subprocess --faults resend=0.01,drop_ok=0.01 --json
    python tools/bench_serial.py --latency-ms 1        # a USB-like link: 1 ms each way
"""

from __future__ import annotations

import argparse
import dataclasses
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
from fab.virtual.pty import PtyServer  # noqa: E402

TARGET_LINES_S = 2000.0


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
                load_profile(profile_name), faults=MarlinFaults.parse(faults or ""), advanced_ok=advanced_ok
            )
            if latency_s > 0:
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
    ap.add_argument("--json", action="store_true")
    return ap


def _measure(args, profile, lines: list[str]) -> list[dict]:
    """Both senders, each against a fresh firmware: one row each (seconds, and the driver's stats)."""
    commands = [c for c, _ in program_commands(lines)]
    rows = []
    latency_s = args.latency_ms / 1000.0
    with Progress(console=Console(stderr=True), transient=True) as bar:
        task = bar.add_task("stop-and-wait", total=len(commands))
        fw = Firmware(args.profile, args.firmware, None, latency_s=latency_s)
        try:
            saw = stop_and_wait(fw.path, commands, lambda k: bar.advance(task, k))
        finally:
            fw.close()
        rows.append({"sender": "stop-and-wait", "lines": len(commands), "seconds": saw})
        task = bar.add_task("windowed", total=len(commands))
        fw = Firmware(args.profile, args.firmware, args.faults, args.advanced_ok, latency_s)
        try:
            win, stats = windowed(fw.path, profile, lines, lambda k: bar.advance(task, k))
        finally:
            fw.close()
        rows.append({"sender": "windowed", "lines": len(commands), "seconds": win, **stats})
    for r in rows:
        r["lines_per_s"] = r["lines"] / r["seconds"]
        r["ratio_vs_stop_and_wait"] = r["lines_per_s"] / rows[0]["lines_per_s"]
    return rows


def _print_table(args, profile, rows: list[dict], meets: bool) -> None:
    table = Table(
        title=f"G-code streaming over a pty ({args.firmware} firmware, rx buffer "
        f"{profile.connection.rx_buffer_bytes} B, link delay {args.latency_ms:g} ms, "
        f"faults: {args.faults or 'none'})"
    )
    for col in ("sender", "lines", "seconds", "lines/s", "ratio", "resends", "probes"):
        table.add_column(col, justify="left" if col == "sender" else "right")
    for r in rows:
        table.add_row(
            r["sender"],
            str(r["lines"]),
            f"{r['seconds']:.2f}",
            f"{r['lines_per_s']:.0f}",
            f"{r['ratio_vs_stop_and_wait']:.2f}",
            str(r.get("resends", "-")),
            str(r.get("probes", "-")),
        )
    Console().print(table)
    if args.latency_ms or args.faults:
        print(
            "(the 2,000 lines/s target is for the plain pty without faults; with a link delay the "
            "window's bound is rx_buffer_bytes per round trip)"
        )
    else:
        verdict = "meets" if meets else "MISSES"
        print(
            f"windowed {rows[1]['lines_per_s']:.0f} lines/s {verdict} the {TARGET_LINES_S:.0f} lines/s target"
        )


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
    result = {
        "firmware": args.firmware,
        "rx_buffer_bytes": profile.connection.rx_buffer_bytes,
        "faults": args.faults,
        "advanced_ok": args.advanced_ok,
        "latency_ms": args.latency_ms,
        "target_lines_per_s": TARGET_LINES_S,
        "meets_target": rows[1]["lines_per_s"] >= TARGET_LINES_S,
        "rows": rows,
    }
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        _print_table(args, profile, rows, result["meets_target"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
