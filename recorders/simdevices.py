"""Simulated devices that serve real protocol bytes on pseudo-terminals.

Each simulated device owns a pty (``os.openpty``; the slave side is what a recorder opens with
pyserial, exactly like a USB serial port) published at a stable **symlink** ``link_path``
(a pty's own name changes at every replug, as ``/dev/ttyUSB0`` may; the symlink plays the part of
``/dev/serial/by-id/...``). A thread per device produces samples on the host clock and writes
their frames to the master side:

* :class:`SimMti` — an Xsens MTi: streams MTData2 (``recorders.xsens.build_mtdata2``) at the
  configured rate (100 Hz–1 kHz and more), answers GoToConfig / ReqDID / ReqProductCode /
  ReqFWRev / SetOutputConfiguration (honouring the requested items and per-item rates) /
  SetBaudrate / GoToMeasurement like the device; powers up in measurement mode.
* :class:`SimGps` — a receiver sending one epoch per UTC second of the host clock as NMEA
  (GGA, RMC, GSA, GSV, VTG via ``recorders.nmea.encode_epoch``), UBX NAV-PVT
  (``recorders.ubx.encode_nav_pvt``) or both.
* :class:`SimBaro` — a barometer sending ``P=...,T=...`` lines (``recorders.baro_line``).

Data come from a *source*: arrays (:class:`ImuArrays`, :class:`FixArrays`, :class:`BaroArrays`,
e.g. simulator output) or a deterministic synthetic motion (:class:`SyntheticImu`,
:class:`SyntheticFixes`, :class:`SyntheticBaro`) — sample ``i`` is a pure function of ``i``, so a
test can recompute what was sent.

Connection semantics (what the ``sent`` log means): a device only transmits while it is plugged
**and a host has the port open** (detected as the absence of POLLHUP on the master, the pty's
equivalent of a USB host opening the port), after a short settle time (pyserial flushes the input
when it opens a port, so bytes sent before that would be lost on real hardware too). Samples
produced while unplugged or not listened to are not sent (counted in ``unsent``); ``sent`` lists
the indices of the samples whose frames were completely written. :meth:`PtyDevice.unplug` first
waits (up to ``drain_timeout_s``) until the host has read everything written, then removes the
symlink and closes the pty (the host's next read fails like an unplugged USB device);
:meth:`PtyDevice.plug` creates a new pty and re-points the symlink. :meth:`PtyDevice.inject_garbage`
writes bytes between two frames.
"""

from __future__ import annotations

import abc
import fcntl
import math
import os
import select
import struct
import termios
import threading
import time
import tty
from dataclasses import dataclass

import numpy as np

from recorders import baro_line, nmea, ubx, xsens
from recorders.messages import FIX_GPS, GpsQuality, GpsVelocity, NavSatFix, SatelliteStatus

GRAVITY_MPS2 = 9.80665


def _noise(i: int, k: int) -> float:
    """Deterministic pseudo-random number in [-1, 1) from a sample index and a channel."""
    x = math.sin(i * 12.9898 + k * 78.233) * 43758.5453
    return 2.0 * (x - math.floor(x)) - 1.0


# ------------------------------------------------------------------------------------ sources

@dataclass
class ImuSample:
    """One MTi sample: specific force m/s² and rate rad/s in the sensor frame FLU, magnetic
    field in Xsens a.u., temperature °C, static pressure Pa (None: not available)."""

    accel_mps2: tuple[float, float, float]
    gyro_radps: tuple[float, float, float]
    mag_au: tuple[float, float, float] | None = None
    temperature_degC: float | None = None
    pressure_Pa: float | None = None


class SyntheticImu:
    """A device swaying about level with a slow turn, plus deterministic noise."""

    def __init__(self, rate_hz: float = 100.0, seed: int = 0):
        self.rate_hz = rate_hz
        self.seed = seed
        self.length = None  # unlimited

    def sample(self, i: int) -> ImuSample:
        t = i / self.rate_hz
        k = 7 * self.seed
        roll, pitch = 0.1 * math.sin(0.7 * t), 0.05 * math.sin(1.3 * t + 0.4)
        yaw = 0.2 * t
        acc = (-GRAVITY_MPS2 * math.sin(pitch) + 0.02 * _noise(i, k),
               GRAVITY_MPS2 * math.sin(roll) * math.cos(pitch) + 0.02 * _noise(i, k + 1),
               GRAVITY_MPS2 * math.cos(roll) * math.cos(pitch) + 0.02 * _noise(i, k + 2))
        gyr = (0.07 * math.cos(0.7 * t) + 0.002 * _noise(i, k + 3),
               0.065 * math.cos(1.3 * t + 0.4) + 0.002 * _noise(i, k + 4),
               0.2 + 0.002 * _noise(i, k + 5))
        mag = (0.4 * math.cos(yaw) + 0.003 * _noise(i, k + 6),
               -0.4 * math.sin(yaw) + 0.003 * _noise(i, k + 7), -0.9)
        return ImuSample(acc, gyr, mag, 25.0 + 0.5 * math.sin(t / 60.0),
                         101325.0 - 12.0 * math.sin(0.05 * t))


@dataclass
class ImuArrays:
    """IMU samples from arrays (e.g. simulator output converted to FLU): ``accel_mps2`` and
    ``gyro_radps`` (N, 3) sensor FLU, optional ``mag_au`` (N, 3) Xsens a.u., ``temperature_degC``
    (N,), ``pressure_Pa`` (N,), sampled at ``rate_hz``."""

    rate_hz: float
    accel_mps2: np.ndarray
    gyro_radps: np.ndarray
    mag_au: np.ndarray | None = None
    temperature_degC: np.ndarray | None = None
    pressure_Pa: np.ndarray | None = None

    @property
    def length(self) -> int:
        return len(self.accel_mps2)

    def sample(self, i: int) -> ImuSample:
        def row(a):
            return None if a is None else tuple(float(v) for v in a[i])

        def val(a):
            return None if a is None else float(a[i])

        return ImuSample(row(self.accel_mps2), row(self.gyro_radps), row(self.mag_au),
                         val(self.temperature_degC), val(self.pressure_Pa))


@dataclass
class GpsEpoch:
    lat_deg: float
    lon_deg: float
    height_m: float
    vel_enu_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)


class SyntheticFixes:
    """A receiver walking a 30 m circle at 1.4 m/s around ``origin`` (deg, deg, m)."""

    length = None

    def __init__(self, origin: tuple[float, float, float] = (43.5605, 1.4685, 150.0)):
        self.origin = origin

    def epoch(self, i: int) -> GpsEpoch:
        r, v = 30.0, 1.4
        a = v / r * i
        north, east = r * math.sin(a), r * (1 - math.cos(a))
        lat0, lon0, h0 = self.origin
        lat = lat0 + math.degrees(north / 6_378_137.0)
        lon = lon0 + math.degrees(east / (6_378_137.0 * math.cos(math.radians(lat0))))
        return GpsEpoch(lat, lon, h0 + 0.5 * _noise(i, 9),
                        (v * math.sin(a), v * math.cos(a), 0.0))


@dataclass
class FixArrays:
    """GPS epochs from arrays: latitude/longitude deg, ellipsoidal height m, optional ENU
    velocity (N, 3) m/s; epoch ``i`` is sent at the ``i``-th UTC second of the run."""

    lat_deg: np.ndarray
    lon_deg: np.ndarray
    height_m: np.ndarray
    vel_enu_mps: np.ndarray | None = None

    @property
    def length(self) -> int:
        return len(self.lat_deg)

    def epoch(self, i: int) -> GpsEpoch:
        vel = (0.0, 0.0, 0.0) if self.vel_enu_mps is None else tuple(map(float,
                                                                         self.vel_enu_mps[i]))
        return GpsEpoch(float(self.lat_deg[i]), float(self.lon_deg[i]), float(self.height_m[i]),
                        vel)


class SyntheticBaro:
    """Pressure of a slowly rising and falling device (±2 m) with noise; temperature °C."""

    length = None

    def __init__(self, rate_hz: float = 10.0):
        self.rate_hz = rate_hz

    def sample(self, i: int) -> tuple[float, float]:
        t = i / self.rate_hz
        return 100_500.0 + 24.0 * math.sin(0.1 * t) + 3.0 * _noise(i, 11), 21.0 + 0.1 * t / 60


@dataclass
class BaroArrays:
    rate_hz: float
    pressure_Pa: np.ndarray
    temperature_degC: np.ndarray | None = None

    @property
    def length(self) -> int:
        return len(self.pressure_Pa)

    def sample(self, i: int) -> tuple[float, float | None]:
        t = None if self.temperature_degC is None else float(self.temperature_degC[i])
        return float(self.pressure_Pa[i]), t


# ------------------------------------------------------------------------------ pty transport

class PtyDevice(abc.ABC):
    """Base of the simulated devices: the pty, the symlink, the thread, the ``sent`` log.

    Subclasses implement ``produce(now_s) -> [(index, frame bytes)]`` (every sample due by the
    monotonic time ``now_s``, whether or not it can be sent), ``on_input(bytes) -> bytes`` (answers
    to commands) and may override ``on_power_up()``.
    """

    def __init__(self, link_path: str | os.PathLike, tick_s: float = 0.005,
                 settle_s: float = 0.25, drain_timeout_s: float = 1.0):
        self.link_path = os.fspath(link_path)
        self.tick_s, self.settle_s, self.drain_timeout_s = tick_s, settle_s, drain_timeout_s
        self.sent: list[int] = []
        self.unsent = 0
        self.garbage_sent = 0
        self.bytes_sent = 0
        self.plugs = 0
        self._lock = threading.RLock()
        self._master: int | None = None
        self._slave_name = ""
        self._connected_since: float | None = None
        self._garbage: list[bytes] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.t0: float | None = None

    # -- public control
    def start(self) -> PtyDevice:
        """Plug the device in and start producing samples."""
        self.plug()
        self.t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name=f"sim-{self.link_path}",
                                        daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop producing (after draining what was written) and unplug."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self.unplug()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    @property
    def plugged(self) -> bool:
        return self._master is not None

    def plug(self) -> None:
        """New pty, symlink re-pointed to it, device powered up."""
        with self._lock:
            if self._master is not None:
                return
            master, slave = os.openpty()
            tty.setraw(slave)  # binary-safe before the host configures it
            name = os.ttyname(slave)
            os.close(slave)  # the host opens it by name; POLLHUP tells whether it has
            os.set_blocking(master, False)
            tmp = f"{self.link_path}.tmp{os.getpid()}"
            if os.path.lexists(tmp):
                os.unlink(tmp)
            os.symlink(name, tmp)
            os.replace(tmp, self.link_path)
            self._master, self._slave_name = master, name
            self._connected_since = None
            self.plugs += 1
            self.on_power_up()

    def unplug(self) -> None:
        """Wait until the host read what was written, then remove the link and close the pty."""
        with self._lock:
            master, self._master = self._master, None
            if master is None:
                return
            if os.path.islink(self.link_path) and os.readlink(self.link_path) == \
                    self._slave_name:
                os.unlink(self.link_path)
            self._drain()
            os.close(master)

    def inject_garbage(self, data: bytes) -> None:
        """Bytes to write between two frames at the next tick (not counted as samples)."""
        with self._lock:
            self._garbage.append(bytes(data))

    def wait_connected(self, timeout_s: float = 10.0) -> bool:
        """Block until a host has the port open (and the settle time passed)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._listening(time.monotonic()):
                return True
            time.sleep(0.01)
        return False

    # -- subclass hooks
    @abc.abstractmethod
    def produce(self, now_s: float) -> list[tuple[int, bytes]]:
        """(sample index or stamp, frame bytes) of every sample due by ``now_s``."""

    def on_input(self, data: bytes) -> bytes:
        return b""

    def on_power_up(self) -> None:
        """Called at every plug (a USB device is powered by its cable): garbage still queued
        for the previous connection is forgotten."""
        self._garbage.clear()

    def transmitting(self) -> bool:
        """False while the device has stopped streaming (e.g. MTi in config mode)."""
        return True

    # -- internals
    def _drain(self) -> None:
        if not self._slave_name:
            return
        try:
            fd = os.open(self._slave_name, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError:
            return
        try:
            deadline = time.monotonic() + self.drain_timeout_s
            while time.monotonic() < deadline:
                pending = struct.unpack("i", fcntl.ioctl(fd, termios.FIONREAD, b"\0" * 4))[0]
                if pending == 0:
                    break
                time.sleep(0.005)
        finally:
            os.close(fd)

    def _listening(self, now: float) -> bool:
        master = self._master
        if master is None:
            return False
        p = select.poll()
        p.register(master, select.POLLIN)
        hup = any(ev & select.POLLHUP for _, ev in p.poll(0))
        if hup:
            self._connected_since = None
            return False
        if self._connected_since is None:
            self._connected_since = now
        return now - self._connected_since >= self.settle_s

    def _write(self, data: bytes) -> bool:
        """Write all of ``data`` to the master (waiting up to 0.5 s for a slow reader)."""
        view = memoryview(data)
        deadline = time.monotonic() + 0.5
        while view:
            try:
                n = os.write(self._master, view)
                view = view[n:]
            except BlockingIOError:
                if time.monotonic() > deadline:
                    return False
                select.select([], [self._master], [], 0.01)
            except OSError:
                return False
        self.bytes_sent += len(data)
        return True

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            with self._lock:
                listening = self._listening(now)
                if self._master is not None and listening:
                    try:
                        cmd = os.read(self._master, 4096)
                    except (BlockingIOError, OSError):
                        cmd = b""
                    if cmd:
                        answer = self.on_input(cmd)
                        if answer:
                            self._write(answer)
                frames = self.produce(now)
                send = listening and self.transmitting()
                for index, frame in frames:
                    if self._garbage and send:
                        junk = self._garbage.pop(0)
                        if self._write(junk):
                            self.garbage_sent += len(junk)
                    if send and self._write(frame):
                        self.sent.append(index)
                    else:
                        self.unsent += 1
            self._stop.wait(self.tick_s)


# ------------------------------------------------------------------------------------ devices

_SIM_SUPPORTED = {
    xsens.XDI_PACKET_COUNTER, xsens.XDI_SAMPLE_TIME_FINE, xsens.XDI_SAMPLE_TIME_COARSE,
    xsens.XDI_ACCELERATION, xsens.XDI_RATE_OF_TURN, xsens.XDI_MAGNETIC_FIELD,
    xsens.XDI_TEMPERATURE, xsens.XDI_BARO_PRESSURE, xsens.XDI_STATUS_WORD, xsens.XDI_DELTA_V,
    xsens.XDI_DELTA_Q, xsens.XDI_UTC_TIME,
}


class SimMti(PtyDevice):
    """Simulated Xsens MTi (see the module docstring).

    ``source``: :class:`SyntheticImu` or :class:`ImuArrays` at ``source.rate_hz`` (the maximum
    output rate; lower requested rates decimate by an integer factor). ``clock_ppm``: the
    device's oscillator error (its samples come ``rate * (1 + ppm 1e-6)`` times per host second).
    ``utc``: whether UtcTime is available (a GNSS-aided MTi). ``reset_on_replug``: a replug
    power-cycles the device (packet counter and sample time restart at 0).
    """

    def __init__(self, link_path, source=None, rate_hz: int = 100, clock_ppm: float = 0.0,
                 device_id: int = 0x0123ABCD, product_code: str = "MTi-630-2A8G4",
                 utc: bool = False, has_baro: bool = True, reset_on_replug: bool = True,
                 **kwargs):
        super().__init__(link_path, **kwargs)
        self.source = source or SyntheticImu(rate_hz=max(rate_hz, 100))
        self.max_rate = int(round(self.source.rate_hz))
        self.clock_ppm = clock_ppm
        self.device_id, self.product_code = device_id, product_code
        self.utc, self.has_baro = utc, has_baro
        self.reset_on_replug = reset_on_replug
        self.rate_hz = rate_hz
        self.items: dict[int, int] = {
            xsens.XDI_PACKET_COUNTER: 0xFFFF, xsens.XDI_SAMPLE_TIME_FINE: 0xFFFF,
            xsens.XDI_ACCELERATION: rate_hz, xsens.XDI_RATE_OF_TURN: rate_hz,
            xsens.XDI_MAGNETIC_FIELD: min(rate_hz, 100), xsens.XDI_STATUS_WORD: 0xFFFF}
        self.measuring = True
        self.commands: list[str] = []
        self._produced = 0  # source samples due so far (device time runs while unplugged)
        self._power_index = 0  # first source sample of the current power-up
        self._parser = xsens.XbusParser()

    def on_power_up(self) -> None:
        super().on_power_up()
        self.measuring = True
        self._parser = xsens.XbusParser()
        if self.reset_on_replug or self.plugs == 1:
            self._power_index = self._produced

    def transmitting(self) -> bool:
        return self.measuring

    # -- commands
    def on_input(self, data: bytes) -> bytes:
        out = bytearray()
        for fr in self._parser.feed(data):
            self.commands.append(fr.name)
            mid = fr.mid
            if mid == xsens.MID_GOTO_CONFIG:
                self.measuring = False
                out += xsens.build_ack(mid)
            elif mid == xsens.MID_GOTO_MEASUREMENT:
                self.measuring = True
                out += xsens.build_ack(mid)
            elif mid == xsens.MID_REQ_DID:
                out += xsens.build_device_id(self.device_id)
            elif mid == xsens.MID_REQ_PRODUCT_CODE:
                out += xsens.build_product_code(self.product_code)
            elif mid == xsens.MID_REQ_FW_REV:
                out += xsens.build_frame(xsens.MID_FIRMWARE_REV, bytes((1, 8, 2)))
            elif mid == xsens.MID_SET_BAUDRATE:
                out += xsens.build_ack(mid)
            elif mid == xsens.MID_SET_OUTPUT_CONFIGURATION:
                out += self._set_outputs(fr.payload)
            elif mid == xsens.MID_WAKEUP_ACK:
                continue
            else:
                out += xsens.build_frame(xsens.MID_ERROR, bytes((0x04,)))  # invalid message
        return bytes(out)

    def _set_outputs(self, payload: bytes) -> bytes:
        if self.measuring:
            return xsens.build_frame(xsens.MID_ERROR, bytes((0x04,)))
        granted: dict[int, int] = {}
        for xdi, rate in xsens.parse_output_configuration(payload):
            typ = xdi & 0xFFF0
            if typ not in _SIM_SUPPORTED or (typ == xsens.XDI_UTC_TIME and not self.utc) or \
                    (typ == xsens.XDI_BARO_PRESSURE and not self.has_baro):
                continue
            if rate != 0xFFFF and (rate <= 0 or self.max_rate % rate):
                return xsens.build_frame(xsens.MID_ERROR, bytes((0x21,)))  # invalid period
            granted[xdi] = rate
        rates = [r for r in granted.values() if r != 0xFFFF]
        if not rates:
            return xsens.build_frame(xsens.MID_ERROR, bytes((0x20,)))  # invalid parameter
        self.items, self.rate_hz = granted, max(rates)
        return xsens.build_frame(xsens.MID_SET_OUTPUT_CONFIGURATION_ACK, b"".join(
            struct.pack(">HH", x, r) for x, r in granted.items()))

    # -- data
    def packet(self, index: int) -> bytes:
        """MTData2 frame of source sample ``index`` with the current output configuration."""
        s = self.source.sample(index)
        k = index - self._power_index  # samples since power-up at the maximum rate
        pkt = xsens.MtData2Packet()
        fmt = {}
        for xdi, rate in self.items.items():
            typ = xdi & 0xFFF0
            if rate != 0xFFFF and k % (self.max_rate // rate):
                continue
            if typ == xsens.XDI_PACKET_COUNTER:
                pkt.packet_counter = (k // (self.max_rate // self.rate_hz)) & 0xFFFF
            elif typ == xsens.XDI_SAMPLE_TIME_FINE:
                pkt.sample_time_fine = (k * 10000 // self.max_rate) & 0xFFFFFFFF
            elif typ == xsens.XDI_SAMPLE_TIME_COARSE:
                pkt.sample_time_coarse = k // self.max_rate
            elif typ == xsens.XDI_STATUS_WORD:
                pkt.status_word = 0x00000003  # self test ok, filter valid
            elif typ == xsens.XDI_UTC_TIME:
                pkt.utc = self._utc(index)
            elif typ == xsens.XDI_BARO_PRESSURE and s.pressure_Pa is not None:
                pkt.baro_pressure_Pa = int(round(s.pressure_Pa))
            else:
                name, value = {
                    xsens.XDI_ACCELERATION: ("acceleration_mps2", s.accel_mps2),
                    xsens.XDI_RATE_OF_TURN: ("rate_of_turn_radps", s.gyro_radps),
                    xsens.XDI_MAGNETIC_FIELD: ("magnetic_field_au", s.mag_au),
                    xsens.XDI_TEMPERATURE: ("temperature_degC", s.temperature_degC),
                    xsens.XDI_DELTA_V: ("delta_v_mps", None if s.accel_mps2 is None else
                                        tuple(a / self.max_rate for a in s.accel_mps2)),
                    xsens.XDI_DELTA_Q: ("delta_q", _delta_q(s.gyro_radps, self.max_rate)),
                }[typ]
                if value is not None:
                    setattr(pkt, name, value)
                    fmt[name] = xdi & 0xF
        pkt.fmt = fmt
        return xsens.build_mtdata2(pkt)

    def _utc(self, index: int) -> xsens.UtcTime:
        ns = self.utc_t0_ns + index * 1_000_000_000 // self.max_rate
        sec, nano = divmod(ns, 1_000_000_000)
        t = time.gmtime(sec)
        return xsens.UtcTime(nano, t.tm_year, t.tm_mon, t.tm_mday, t.tm_hour, t.tm_min, t.tm_sec,
                             0x07)

    utc_t0_ns = 1_700_000_000_000_000_000

    def produce(self, now_s: float) -> list[tuple[int, bytes]]:
        due = int((now_s - self.t0) * self.max_rate * (1 + self.clock_ppm * 1e-6))
        if self.source.length is not None:
            due = min(due, self.source.length)
        out = []
        step = self.max_rate // self.rate_hz
        while self._produced < due:
            i = self._produced
            self._produced += 1
            if (i - self._power_index) % step == 0:
                out.append((i, self.packet(i) if self.measuring and self.plugged else b""))
        return out

    def expected_imu(self, indices) -> tuple[np.ndarray, np.ndarray]:
        """(accel, gyro) arrays (N, 3) of the given source samples as float32 on the wire."""
        acc = np.array([self.source.sample(i).accel_mps2 for i in indices], np.float32)
        gyr = np.array([self.source.sample(i).gyro_radps for i in indices], np.float32)
        return acc.astype(float), gyr.astype(float)


def _delta_q(gyro, rate_hz):
    if gyro is None:
        return None
    wx, wy, wz = gyro
    n = math.sqrt(wx * wx + wy * wy + wz * wz)
    half = 0.5 * n / rate_hz
    k = math.sin(half) / n if n > 0 else 0.5 / rate_hz
    return (math.cos(half), wx * k, wy * k, wz * k)


class SimGps(PtyDevice):
    """Simulated receiver: one epoch per UTC second of the host clock (``time.time_ns``),
    ``protocol`` "nmea", "ubx" (NAV-PVT) or "mixed". ``sent`` holds the epochs' UTC stamps (ns)."""

    def __init__(self, link_path, source=None, protocol: str = "nmea", talker: str = "GP",
                 **kwargs):
        super().__init__(link_path, tick_s=kwargs.pop("tick_s", 0.02), **kwargs)
        if protocol not in ("nmea", "ubx", "mixed"):
            raise ValueError(f"unknown GPS protocol {protocol!r}")
        self.source = source or SyntheticFixes()
        self.protocol, self.talker = protocol, talker
        self._epoch = 0
        self._last_second: int | None = None

    def epoch_bytes(self, stamp_ns: int, ep: GpsEpoch) -> bytes:
        sats = [SatelliteStatus("G", prn, 30.0 + prn % 15, 20.0 + 5 * (prn % 10),
                                (37.0 * prn) % 360, used=True) for prn in (2, 5, 12, 15, 21, 29)]
        q = GpsQuality(stamp_ns, fix_type=3, hdop=1.2, vdop=1.9, pdop=2.2,
                       num_sats_used=len(sats), satellites=sats)
        fix = NavSatFix(stamp_ns, ep.lat_deg, ep.lon_deg, ep.height_m, FIX_GPS,
                        (6.25, 0, 0, 0, 6.25, 0, 0, 0, 16.0), 2)
        vel = GpsVelocity(stamp_ns, ep.vel_enu_mps)
        out = b""
        if self.protocol in ("ubx", "mixed"):
            out += ubx.encode_nav_pvt(fix, vel, q)
        if self.protocol in ("nmea", "mixed"):
            out += b"".join(s.encode("ascii") + b"\r\n"
                            for s in nmea.encode_epoch(fix, vel, q, self.talker))
        return out

    def produce(self, now_s: float) -> list[tuple[int, bytes]]:
        second = time.time_ns() // 1_000_000_000
        if second == self._last_second:
            return []
        self._last_second = second
        if self.source.length is not None and self._epoch >= self.source.length:
            return []
        ep = self.source.epoch(self._epoch)
        self._epoch += 1
        stamp = second * 1_000_000_000
        return [(stamp, self.epoch_bytes(stamp, ep) if self.plugged else b"")]


class SimBaro(PtyDevice):
    """Simulated barometer: ``P=<Pa>,T=<degC>`` lines at ``source.rate_hz``. ``sent`` holds the
    sample indices; :meth:`sent_pressures_Pa` the values as printed (0.01 Pa)."""

    def __init__(self, link_path, source=None, rate_hz: float = 10.0, **kwargs):
        super().__init__(link_path, tick_s=kwargs.pop("tick_s", 0.01), **kwargs)
        self.source = source or SyntheticBaro(rate_hz)
        self._produced = 0

    def produce(self, now_s: float) -> list[tuple[int, bytes]]:
        due = int((now_s - self.t0) * self.source.rate_hz)
        if self.source.length is not None:
            due = min(due, self.source.length)
        out = []
        while self._produced < due:
            i = self._produced
            self._produced += 1
            p, t = self.source.sample(i)
            out.append((i, baro_line.encode_line(p, t)))
        return out

    def sent_pressures_Pa(self) -> np.ndarray:
        return np.array([round(self.source.sample(i)[0], 2) for i in self.sent])
