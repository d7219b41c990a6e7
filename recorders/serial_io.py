"""Serial capture: one reader thread per device over pyserial, with reconnect.

A :class:`SerialReader` owns one port. It opens it, optionally runs the device's configuration
exchange (``handshake(io)``, e.g. the Xsens GoToConfig ... GoToMeasurement sequence), then reads
whatever bytes arrive and hands each chunk, stamped with the host receive time
(``time.time_ns()``, UTC ns, taken when the read returns), to ``sink(host_ns, data)``. The reader
does no decoding: it only reads, stamps and hands over, so that a slow consumer never delays the
port (the consumer's queue is bounded and counts what it has to drop).

When the port fails (USB unplugged: ``read`` raises ``SerialException``/``OSError``) the reader
reports ``disconnected``, closes the port and tries to reopen the same path every
``reconnect_interval_s`` until it comes back (a re-enumerated USB device, or a re-pointed symlink
such as ``/dev/serial/by-id/...``), reports ``reconnected`` and runs the handshake again. Events
go to ``on_event(host_ns, level, text)``; ``on_connect(host_ns)`` marks the start of a new byte
stream so that the consumer can reset its parsers in stream order.
"""

from __future__ import annotations

import errno
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import serial

DEFAULT_READ_TIMEOUT_S = 0.05
MAX_READ = 65536


class PortError(OSError):
    """A serial port that cannot be opened (absent path, permission, not a tty); one line."""


class HandshakeError(RuntimeError):
    """The device did not answer its configuration exchange as expected."""


def _reason(exc: BaseException) -> str:
    code = getattr(exc, "errno", None)
    if isinstance(code, int) and code in errno.errorcode:
        return os.strerror(code)
    text = str(exc)
    if "readiness to read but returned no data" in text:  # pyserial on a vanished device
        return "device disconnected"
    return text.split(": ", 1)[-1] if text else type(exc).__name__


def open_port(path: str, baud: int, timeout_s: float = DEFAULT_READ_TIMEOUT_S) -> serial.Serial:
    """Open ``path`` at ``baud`` bit/s (8N1, no flow control) with a read timeout.

    Raises :class:`PortError` with a one-line reason when the port cannot be opened.
    """
    try:
        return serial.Serial(path, int(baud), timeout=timeout_s, write_timeout=1.0)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise PortError(f"cannot open {path}: {_reason(exc)}") from exc


class PortIO:
    """The port as seen by a handshake: ``write`` commands, ``read`` answers.

    Every byte read here is also passed to the reader's sink, so the answers (and any data the
    device streamed meanwhile) are recorded like the rest of the stream.
    """

    def __init__(self, port: serial.Serial, sink: Callable[[int, bytes], None]):
        self.port = port
        self._sink = sink

    def write(self, data: bytes) -> None:
        self.port.write(data)
        self.port.flush()

    def read(self, timeout_s: float) -> bytes:
        """Bytes available within ``timeout_s`` (empty on timeout)."""
        deadline = time.monotonic() + timeout_s
        while True:
            n = self.port.in_waiting
            data = self.port.read(min(max(n, 1), MAX_READ))
            if data:
                self._sink(time.time_ns(), data)
                return data
            if time.monotonic() >= deadline:
                return b""


@dataclass
class ReaderStats:
    """Counters of one :class:`SerialReader` (written by its thread, read by anyone)."""

    bytes_read: int = 0
    chunks: int = 0
    connects: int = 0
    disconnects: int = 0
    handshake_failures: int = 0
    connected: bool = False
    disconnected_s: float = 0.0  # total time without a working connection after the first
    last_error: str = ""


class SerialReader(threading.Thread):
    """Reader thread of one device port (see the module docstring).

    ``port``: an already opened port (the recorder opens every port first, so a wrong path is an
    error before recording starts); ``None`` opens ``path`` in the thread.
    ``handshake``: called with a :class:`PortIO` after every (re)connection; raising
    :class:`HandshakeError`, ``SerialException`` or ``OSError`` closes the port and retries.
    """

    def __init__(self, name: str, path: str, baud: int, sink: Callable[[int, bytes], None],
                 on_event: Callable[[int, str, str], None] | None = None,
                 on_connect: Callable[[int], None] | None = None,
                 handshake: Callable[[PortIO], object] | None = None,
                 port: serial.Serial | None = None, reconnect_interval_s: float = 0.2,
                 read_timeout_s: float = DEFAULT_READ_TIMEOUT_S):
        super().__init__(name=f"reader-{name}", daemon=True)
        self.device_name = name
        self.path = path
        self.baud = baud
        self.sink = sink
        self.on_event = on_event or (lambda t, level, text: None)
        self.on_connect = on_connect or (lambda t: None)
        self.handshake = handshake
        self.reconnect_interval_s = reconnect_interval_s
        self.read_timeout_s = read_timeout_s
        self.stats = ReaderStats()
        self._port = port
        self._stop_event = threading.Event()
        self._down_since: float | None = None

    def stop(self, timeout_s: float = 2.0) -> None:
        """Ask the thread to end, wait for it and close the port."""
        self._stop_event.set()
        if self.is_alive():
            self.join(timeout_s)
        self._close()

    # -- thread body
    def run(self) -> None:
        first = True
        while not self._stop_event.is_set():
            if self._port is None:
                try:
                    self._port = open_port(self.path, self.baud, self.read_timeout_s)
                except PortError as exc:
                    self.stats.last_error = str(exc)
                    self._stop_event.wait(self.reconnect_interval_s)
                    continue
            if not self._connected(first):
                first = False
                continue
            first = False
            self._read_loop()

    def _connected(self, first: bool) -> bool:
        now = time.time_ns()
        self.on_connect(now)
        if not first:
            self.on_event(now, "INFO", f"{self.device_name}: reconnected on {self.path}")
        if self.handshake is not None:
            try:
                info = self.handshake(PortIO(self._port, self._chunk))
            except (HandshakeError, serial.SerialException, OSError) as exc:
                self.stats.handshake_failures += 1
                self.stats.last_error = f"configuration failed: {_reason(exc)}"
                self.on_event(time.time_ns(), "WARN",
                              f"{self.device_name}: configuration failed on {self.path}: "
                              f"{_reason(exc)}; retrying")
                self._close()
                self._stop_event.wait(self.reconnect_interval_s)
                return False
            if info:
                self.on_event(time.time_ns(), "INFO", f"{self.device_name}: {info}")
        self.stats.connects += 1
        self.stats.connected = True
        if self._down_since is not None:
            self.stats.disconnected_s += time.monotonic() - self._down_since
            self._down_since = None
        return True

    def _chunk(self, host_ns: int, data: bytes) -> None:
        self.stats.bytes_read += len(data)
        self.stats.chunks += 1
        self.sink(host_ns, data)

    def _read_loop(self) -> None:
        port = self._port
        while not self._stop_event.is_set():
            try:
                data = port.read(1)
                if data:
                    n = port.in_waiting
                    if n:
                        data += port.read(min(n, MAX_READ))
            except (serial.SerialException, OSError, TypeError) as exc:
                # TypeError: pyserial on a port closed under it (fd None) during stop()
                if self._stop_event.is_set():
                    return
                self.stats.disconnects += 1
                self.stats.connected = False
                self.stats.last_error = _reason(exc)
                self._down_since = time.monotonic()
                self.on_event(time.time_ns(), "WARN",
                              f"{self.device_name}: disconnected from {self.path} "
                              f"({_reason(exc)}); waiting for it to come back")
                self._close()
                self._stop_event.wait(self.reconnect_interval_s)
                return
            if data:
                self._chunk(time.time_ns(), data)

    def _close(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except (serial.SerialException, OSError):
                pass
