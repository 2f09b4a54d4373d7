"""Serve a virtual firmware on a real pseudo-terminal, so real serial drivers can be tested on it.

API (shared by the Marlin, A3200 and Ultimus firmwares)::

    server = PtyServer(handler)      # handler(data: bytes) -> bytes  (what to write back)
    path = server.start()            # background thread; returns e.g. "/dev/pts/7"
    ser = serial.serial_for_url(path, baudrate=115200, timeout=1)
    ...
    server.close()                   # stops the thread, closes the pty (idempotent)

``serve_forever()`` runs the same loop in the calling thread (for `voxfab simulator serve`).

A handler may also define (all optional):

- ``tick(now_s: float) -> bytes``: called about every ``poll_s`` seconds (timed output such as
  Marlin's ``busy:`` keepalives or a delayed ``ok``);
- ``on_connect() -> bytes``: called when a host opens the device (a board resets on DTR, so
  Marlin answers ``start``); ``on_disconnect() -> None`` when the last host closes it.

Connect/disconnect are detected from ``POLLHUP`` on the master side: the server does not keep the
slave end open itself, so the master reports a hang-up while no host has the device open. Output
while no host is connected is discarded, as a real UART's is.
"""

from __future__ import annotations

import os
import select
import termios
import threading
import time
import tty
from collections.abc import Callable

Handler = Callable[[bytes], bytes]


class PtyServer:
    """A firmware handler behind a pseudo-terminal (raw mode, no echo)."""

    def __init__(self, handler: Handler, *, poll_s: float = 0.005, connect_delay_s: float = 0.02):
        self.handler = handler
        self.poll_s = poll_s
        # pyserial flushes the input buffer right after opening; a board's boot message also comes
        # a moment after the reset, so on_connect output is delayed by this much.
        self.connect_delay_s = connect_delay_s
        self._master: int | None = None
        self._path: str | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._connected = False
        self._connect_at: float | None = None
        self.bytes_in = 0
        self.bytes_out = 0
        self.handler_errors: list[BaseException] = []  # a handler bug must not kill the device

    # ---- lifecycle -----------------------------------------------------------------------------
    @property
    def path(self) -> str:
        if self._path is None:
            raise RuntimeError("PtyServer not started")
        return self._path

    def open(self) -> str:
        """Create the pty (raw mode) and return the slave device path; does not start serving."""
        if self._path is not None:
            return self._path
        master, slave = os.openpty()
        tty.setraw(slave, termios.TCSANOW)
        attrs = termios.tcgetattr(slave)
        attrs[3] &= ~(termios.ECHO | termios.ECHONL | termios.ICANON | termios.ISIG | termios.IEXTEN)
        termios.tcsetattr(slave, termios.TCSANOW, attrs)
        self._path = os.ttyname(slave)
        os.close(slave)  # no slave fd of our own: POLLHUP tells us when no host has it open
        os.set_blocking(master, False)
        self._master = master
        return self._path

    def start(self) -> str:
        """Open the pty and serve it from a daemon thread; returns the device path."""
        path = self.open()
        if self._thread is None:
            self._thread = threading.Thread(target=self._loop, name=f"pty:{path}", daemon=True)
            self._thread.start()
        return path

    def serve_forever(self) -> None:
        """Serve until close() (from another thread) or KeyboardInterrupt, then close.

        Runs the loop in the calling thread, or, if start() already runs it in the background,
        waits for it."""
        self.open()
        try:
            if self._thread is None:
                self._loop()
            else:
                while not self._stop.wait(0.2):
                    pass
        finally:
            self.close()

    def close(self) -> None:
        """Stop serving and close the pty. Safe to call twice."""
        self._stop.set()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout=2.0)
        self._thread = None
        with self._lock:
            if self._master is not None:
                try:
                    os.close(self._master)
                except OSError:
                    pass
                self._master = None

    def __enter__(self) -> PtyServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def connected(self) -> bool:
        return self._connected

    # ---- output --------------------------------------------------------------------------------
    def write(self, data: bytes) -> None:
        """Write to the host (thread-safe); discarded while no host is connected."""
        if not data or not self._connected:
            return
        with self._lock:
            fd = self._master
            if fd is None:
                return
            view = memoryview(data)
            deadline = time.monotonic() + 1.0
            while view:
                try:
                    n = os.write(fd, view)
                    self.bytes_out += n
                    view = view[n:]
                except BlockingIOError:
                    if time.monotonic() > deadline:  # host stopped reading: drop, as a UART would
                        return
                    select.select([], [fd], [], 0.01)
                except OSError:  # host hung up mid-write
                    return

    # ---- loop ----------------------------------------------------------------------------------
    def _loop(self) -> None:
        fd = self._master
        assert fd is not None
        poller = select.poll()
        poller.register(fd, select.POLLIN | select.POLLHUP | select.POLLERR)
        tick = getattr(self.handler, "tick", None)
        on_connect = getattr(self.handler, "on_connect", None)
        on_disconnect = getattr(self.handler, "on_disconnect", None)
        poll_ms = max(1, int(self.poll_s * 1000))
        while not self._stop.is_set():
            try:
                events = poller.poll(poll_ms)
            except (OSError, ValueError):
                break
            hup = any(ev & (select.POLLHUP | select.POLLERR) for _, ev in events)
            readable = any(ev & select.POLLIN for _, ev in events)
            now = time.monotonic()
            if hup and not readable:
                if self._connected:
                    self._connected = False
                    self._connect_at = None
                    if on_disconnect is not None:
                        on_disconnect()
                time.sleep(self.poll_s)  # POLLHUP is level-triggered: do not spin
                continue
            if not self._connected:
                self._connected = True
                self._connect_at = now + self.connect_delay_s
            if self._connect_at is not None and now >= self._connect_at:
                self._connect_at = None
                if on_connect is not None:
                    self.write(self._safe(on_connect))
            if readable:
                try:
                    data = os.read(fd, 65536)
                except BlockingIOError:
                    data = b""
                except OSError:  # EIO: host closed between poll and read
                    continue
                if data:
                    self.bytes_in += len(data)
                    self.write(self._safe(self.handler, data))
            if tick is not None and self._connect_at is None:
                self.write(self._safe(tick, now))

    def _safe(self, fn, *args) -> bytes:
        """Call the handler; an exception is recorded (``handler_errors``) and answers nothing."""
        try:
            return fn(*args) or b""
        except Exception as exc:  # noqa: BLE001 - keep serving; the test or operator sees it
            self.handler_errors.append(exc)
            return b""
