"""Device definitions for recording: what to say to a device and how its bytes become messages.

Each device turns the chunks of bytes of its port into ``(topic, message)`` pairs of
:mod:`recorders.messages`; the recorder writes them with MCAP ``log_time`` = the host receive
time of the chunk that completed the message, and ``header.stamp`` = the device time below.

* :class:`MtiDevice` — Xsens MTi over the MT binary protocol (:mod:`recorders.xsens`). Before
  recording it runs the configuration exchange GoToConfig, ReqDID, ReqProductCode,
  SetOutputConfiguration, GoToMeasurement (:meth:`MtiDevice.configure`), then decodes MTData2
  (and legacy MTData when given its output mode/settings) to ``/imu``, ``/imu/mag``,
  ``/imu/temperature`` and the MTi barometer to ``/baro`` (``/imu/baro`` when a stand-alone
  barometer is recorded too).
* :class:`GpsDevice` — a receiver speaking NMEA and/or u-blox UBX (:class:`recorders.ubx.
  MixedStreamParser`) to ``/gps/fix``, ``/gps/velocity``, ``/gps/quality``, ``/gps/nmea``,
  ``/gnss/raw``, ``/gnss/ephemeris`` (``/gps2``, ``/gnss2`` for a second receiver).
* :class:`BaroDevice` — the line protocol of :mod:`recorders.baro_line` to ``/baro`` (and
  ``/baro/temperature``).

Device time (``stamp_ns``, UTC ns):

* MTi: the packet's UtcTime when it is present and valid (MTi-G/MTi-7/MTi-680 with a GNSS
  receiver). Otherwise the free-running SampleTimeFine (10 kHz ticks since power-up; legacy
  MTData: the 16-bit sample counter) is mapped to UTC by :class:`DeviceClock`: anchored at the
  **host receive time of the first packet** of a connection, then advanced by device increments
  (so sample spacing is the device's, not the USB scheduler's), with drift handling: over each
  window (10 s of device time) the clock finds the packet with the smallest latency
  ``host receive time - mapped time`` (the lower envelope of the receive times) and slews its
  rate so that the mapping converges on that envelope by the end of the next window — this
  removes the latency of the anchoring packet and follows the device oscillator's drift (a few
  tens of ppm) without ever stepping the time back. The slew is limited to ``max_slew`` (0.1 %,
  i.e. at most 1 ms per second); a mapped time more than ``step_threshold_s`` (1 s) ahead of the
  receive time, or a whole window later than the mapping by more than that (a host clock step,
  a device reset) re-anchors; a single late packet does not. So the MTi time is "host UTC at
  the fastest observed delivery", consistent within a connection with the device's own clock;
  a device reset (replug) re-anchors.
* GPS: the UTC time of the fixes (NMEA time of day + RMC date, UBX NAV-PVT date/time, RAWX
  week/TOW converted with the leap seconds).
* Barometer: it has no clock, so its stamp is the host receive time of its line.
"""

from __future__ import annotations

import abc
import time
from dataclasses import dataclass, field

from recorders import baro_line, ubx, xsens
from recorders.messages import (
    Ephemeris,
    FluidPressure,
    GnssRaw,
    GpsIono,
    GpsQuality,
    GpsVelocity,
    Imu,
    MagneticField,
    NavSatFix,
    NmeaSentence,
    Temperature,
)
from recorders.serial_io import HandshakeError, PortIO

TICK_NS_FINE = 100_000  # SampleTimeFine: 10 kHz
WRAP_FINE = 1 << 32


# ------------------------------------------------------------------------------- device clock

class DeviceClock:
    """Maps a free-running device counter to UTC ns (see the module docstring).

    ``tick_ns``: duration of one counter tick in ns; ``wrap_ticks``: counter modulus (2**32 for
    SampleTimeFine, 2**16 for the legacy sample counter). ``stamp(ticks, host_ns)`` is called
    per packet in stream order; ``reset()`` at a new connection.
    """

    def __init__(self, tick_ns: float, wrap_ticks: int, window_s: float = 10.0,
                 max_slew: float = 1e-3, max_drift: float = 5e-4, step_threshold_s: float = 1.0):
        self.tick_ns = float(tick_ns)
        self.wrap_ticks = wrap_ticks
        self.window_ticks = max(1, round(window_s * 1e9 / self.tick_ns))
        self.max_slew, self.max_drift = max_slew, max_drift
        self.step_threshold_ns = step_threshold_s * 1e9
        self.reanchors = 0
        self.reset()

    def reset(self) -> None:
        self._last_raw: int | None = None
        self._ticks = 0  # unwrapped device ticks since the anchor of the connection
        self._anchor_ticks = 0
        self._anchor_ns: float | None = None
        self.rate = 1.0  # host ns per device ns currently applied (drift + slew)
        self.drift = 1.0  # estimated host/device clock rate
        self._win_start = 0
        self._win_min: float | None = None  # smallest host - drift line in the window
        self._win_min_at: tuple[int, float] | None = None  # (ticks, host_ns) of that packet
        self._env_prev: tuple[int, float] | None = None

    def _mapped(self, ticks: int) -> float:
        return self._anchor_ns + (ticks - self._anchor_ticks) * self.tick_ns * self.rate

    def stamp(self, raw_ticks: int, host_ns: int) -> int:
        if self._last_raw is None or self._anchor_ns is None:
            self._last_raw, self._ticks = raw_ticks, 0
            self._anchor_ticks, self._anchor_ns = 0, float(host_ns)
            self._win_start, self._win_min, self._win_min_at = 0, None, None
            return int(host_ns)
        step = (raw_ticks - self._last_raw) % self.wrap_ticks
        if step > self.wrap_ticks // 2:  # counter went back: device reset without a reconnect
            self.reanchors += 1
            self.reset()
            return self.stamp(raw_ticks, host_ns)
        self._last_raw = raw_ticks
        self._ticks += step
        mapped = self._mapped(self._ticks)
        if mapped - host_ns > self.step_threshold_ns:  # stamp far in the future: re-anchor
            self.reanchors += 1
            self._anchor_ticks, self._anchor_ns = self._ticks, float(host_ns)
            self._win_start, self._win_min, self._win_min_at = self._ticks, None, None
            self._env_prev = None
            return int(host_ns)
        # receive time relative to the drift-only line from the window start: its minimum over
        # the window is the latency envelope, independent of the slew applied meanwhile
        offset = host_ns - (self._ticks - self._win_start) * self.tick_ns * self.drift
        if self._win_min is None or offset < self._win_min:
            self._win_min, self._win_min_at = offset, (self._ticks, float(host_ns))
        if self._ticks - self._win_start >= self.window_ticks:
            self._end_window(mapped)
        return int(round(mapped))

    def _end_window(self, mapped_now: float) -> None:
        target = self._win_min + (self._ticks - self._win_start) * self.tick_ns * self.drift
        if target - mapped_now > self.step_threshold_ns:
            # even the fastest delivery of the window is late by more than the threshold: the
            # host clock stepped forward (or the device clock stalled) - step to the envelope.
            # A single late packet (decoded late after garbage) never triggers this.
            self.reanchors += 1
            self._anchor_ticks, self._anchor_ns = self._ticks, target
            self._win_start, self._win_min, self._win_min_at = self._ticks, None, None
            self._env_prev = None
            return
        env = self._win_min_at
        if self._env_prev is not None and env[0] > self._env_prev[0]:
            measured = (env[1] - self._env_prev[1]) / ((env[0] - self._env_prev[0]) * self.tick_ns)
            measured = min(max(measured, 1 - self.max_drift), 1 + self.max_drift)
            self.drift += 0.5 * (measured - self.drift)  # smooth the envelope jitter
        self._env_prev = env
        span_ns = self.window_ticks * self.tick_ns
        slew = (target - mapped_now) / span_ns  # reach the envelope by the end of next window
        slew = min(max(slew, -self.max_slew), self.max_slew)
        self.rate = self.drift + slew
        self._anchor_ticks, self._anchor_ns = self._ticks, mapped_now
        self._win_start, self._win_min, self._win_min_at = self._ticks, None, None


# ------------------------------------------------------------------------------------ devices

@dataclass
class DeviceCounters:
    """Per-device decoding counters for the status line and the summary."""

    frames: int = 0  # protocol units decoded (frames, sentences, lines)
    samples: int = 0  # messages on the device's primary topic
    errors: int = 0  # bad checksums, undecodable frames
    garbage_bytes: int = 0  # bytes that were not part of any valid frame
    lost_samples: int = 0  # device-side gaps (MTi packet counter)
    by_topic: dict[str, int] = field(default_factory=dict)


class Device(abc.ABC):
    """Base of the device definitions. ``name`` names ``/device/<name>/raw``.

    Counters are cumulative over connections: ``_closed`` holds the error/garbage totals of the
    parsers of earlier connections, :meth:`_parser_totals` those of the current one."""

    kind = "device"
    default_baud = 115200

    def __init__(self, name: str, baud: int | None = None):
        self.name = name
        self.baud = baud or self.default_baud
        self.primary_topic = ""
        self.counters = DeviceCounters()
        self._closed = (0, 0)

    @property
    def raw_topic(self) -> str:
        return f"/device/{self.name}/raw"

    def configure(self, io: PortIO) -> str | None:
        """Configuration exchange after (re)connection; returns a line for the event log."""
        return None

    handshake = None  # set to self.configure by devices that need one

    @abc.abstractmethod
    def decode(self, host_ns: int, data: bytes) -> list[tuple[str, object]]:
        """Messages completed by ``data`` (received at ``host_ns``)."""

    @abc.abstractmethod
    def _parser_totals(self) -> tuple[int, int]:
        """(errors, garbage bytes) of the current connection's parser."""

    def _update_counters(self) -> None:
        errors, garbage = self._parser_totals()
        self.counters.errors = self._closed[0] + errors
        self.counters.garbage_bytes = self._closed[1] + garbage

    def _close_parser(self) -> None:
        errors, garbage = self._parser_totals()
        self._closed = (self._closed[0] + errors, self._closed[1] + garbage)

    def finish(self, host_ns: int) -> list[tuple[str, object]]:
        """End of a byte stream (disconnection or end of recording): what is still pending."""
        return []

    @abc.abstractmethod
    def new_stream(self) -> None:
        """A new connection starts: forget partial frames and per-connection state."""

    def _count(self, out: list[tuple[str, object]]) -> list[tuple[str, object]]:
        c = self.counters
        for topic, _ in out:
            c.by_topic[topic] = c.by_topic.get(topic, 0) + 1
            if topic == self.primary_topic:
                c.samples += 1
        return out


DEFAULT_MTI_OUTPUTS = (
    xsens.XDI_PACKET_COUNTER, xsens.XDI_SAMPLE_TIME_FINE, xsens.XDI_UTC_TIME,
    xsens.XDI_ACCELERATION, xsens.XDI_RATE_OF_TURN, xsens.XDI_MAGNETIC_FIELD,
    xsens.XDI_TEMPERATURE, xsens.XDI_BARO_PRESSURE, xsens.XDI_STATUS_WORD,
)
_EVERY_PACKET = 0xFFFF


class MtiDevice(Device):
    """Xsens MTi (MT binary protocol). ``rate_hz``: output rate requested for the inertial data
    (magnetometer at most 100 Hz, temperature and pressure at most 50 Hz, as the MTi 600/100
    series allow); ``configure=False`` records the device as it is configured.
    ``legacy_mode_settings``: (OutputMode, OutputSettings) to decode legacy MTData (0x32).
    ``mag_tesla_per_au``: see :func:`recorders.xsens.to_messages`."""

    kind = "mti"
    default_baud = 921600

    def __init__(self, name: str = "mti", baud: int | None = None, rate_hz: int = 100,
                 configure: bool = True, outputs: tuple[int, ...] = DEFAULT_MTI_OUTPUTS,
                 precision: int = xsens.PREC_FLOAT32, baro_topic: str = "/baro",
                 legacy_mode_settings: tuple[int, int] | None = None,
                 mag_tesla_per_au: float = xsens.DEFAULT_MAG_TESLA_PER_AU,
                 answer_timeout_s: float = 0.5, retries: int = 3):
        super().__init__(name, baud)
        self.rate_hz = int(rate_hz)
        self.outputs = outputs
        self.precision = precision
        self.baro_topic = baro_topic
        self.legacy = legacy_mode_settings
        self.mag_tesla_per_au = mag_tesla_per_au
        self.answer_timeout_s, self.retries = answer_timeout_s, retries
        self.primary_topic = "/imu"
        self.handshake = self.configure if configure else None
        self.device_id: int | None = None
        self.product_code = ""
        self.fine_clock = DeviceClock(TICK_NS_FINE, WRAP_FINE)
        self.counter_clock = DeviceClock(1e9 / self.rate_hz, 1 << 16)
        self.new_stream()

    def new_stream(self) -> None:
        if hasattr(self, "parser"):
            self._close_parser()
        self.parser = xsens.XbusParser(max_payload=2048)
        self._bad_items = 0
        self.fine_clock.reset()
        self.counter_clock.reset()
        self._last_counter: int | None = None

    # -- configuration exchange
    def output_configuration(self) -> list[tuple[int, int]]:
        """(XDI with format flags, rate Hz) pairs requested with SetOutputConfiguration."""
        items = []
        for xdi in self.outputs:
            rate = self.rate_hz
            if xdi in (xsens.XDI_PACKET_COUNTER, xsens.XDI_SAMPLE_TIME_FINE,
                       xsens.XDI_SAMPLE_TIME_COARSE, xsens.XDI_STATUS_WORD, xsens.XDI_UTC_TIME):
                rate = _EVERY_PACKET
            elif xdi == xsens.XDI_MAGNETIC_FIELD:
                rate = min(rate, 100)
            elif xdi in (xsens.XDI_TEMPERATURE, xsens.XDI_BARO_PRESSURE):
                rate = min(rate, 50)
            if (xdi & 0xFFF0) in xsens.FLOAT_FIELD_XDI.values():
                xdi |= self.precision
            items.append((xdi, rate))
        return items

    def _request(self, io: PortIO, frame: bytes, answer_mid: int) -> xsens.XbusFrame:
        parser = xsens.XbusParser(max_payload=2048)
        for _ in range(self.retries):
            io.write(frame)
            deadline = time.monotonic() + self.answer_timeout_s
            while time.monotonic() < deadline:
                for fr in parser.feed(io.read(deadline - time.monotonic())):
                    if fr.mid == answer_mid:
                        return fr
                    if fr.mid == xsens.MID_ERROR:
                        raise HandshakeError(f"device error 0x{xsens.parse_error(fr.payload):02X}"
                                             f" after {xsens.MID_NAMES.get(frame[2], '?')}")
        name = xsens.MID_NAMES.get(answer_mid, f"0x{answer_mid:02X}")
        raise HandshakeError(f"no {name} within {self.answer_timeout_s * self.retries:.1f} s "
                             "(not an Xsens device, or wrong baud rate?)")

    def configure(self, io: PortIO) -> str:
        """GoToConfig, ReqDID, ReqProductCode, SetOutputConfiguration, GoToMeasurement."""
        self._request(io, xsens.build_goto_config(), xsens.MID_GOTO_CONFIG_ACK)
        did = self._request(io, xsens.build_req_did(), xsens.MID_DEVICE_ID)
        self.device_id = xsens.parse_device_id(did.payload)
        pc = self._request(io, xsens.build_req_product_code(), xsens.MID_PRODUCT_CODE)
        self.product_code = xsens.parse_product_code(pc.payload)
        items = self.output_configuration()
        ack = self._request(io, xsens.build_set_output_configuration(items),
                            xsens.MID_SET_OUTPUT_CONFIGURATION_ACK)
        granted = xsens.parse_output_configuration(ack.payload)
        self._request(io, xsens.build_goto_measurement(), xsens.MID_GOTO_MEASUREMENT_ACK)
        refused = sorted({x for x, _ in items} - {x for x, _ in granted})
        note = f"; not available: {', '.join(f'0x{x:04X}' for x in refused)}" if refused else ""
        return (f"{self.product_code or 'Xsens device'} id {self.device_id:08X} configured: "
                f"{self.rate_hz} Hz, {len(granted)} outputs{note}")

    # -- decoding
    def _stamp(self, pkt, host_ns: int) -> int:
        if isinstance(pkt, xsens.MtData2Packet):
            utc = xsens.packet_stamp_ns(pkt)
            if utc is not None:
                return utc
            if pkt.sample_time_fine is not None:
                return self.fine_clock.stamp(pkt.sample_time_fine, host_ns)
            if pkt.packet_counter is not None:
                return self.counter_clock.stamp(pkt.packet_counter, host_ns)
            return host_ns
        if pkt.utc is not None and pkt.utc.flags & 0x04:
            ns = pkt.utc.to_ns()
            if ns is not None:
                return ns
        if pkt.sample_counter is not None:
            return self.counter_clock.stamp(pkt.sample_counter, host_ns)
        return host_ns

    def _topic(self, msg) -> str:
        if isinstance(msg, Imu):
            return "/imu"
        if isinstance(msg, MagneticField):
            return "/imu/mag"
        if isinstance(msg, Temperature):
            return "/imu/temperature"
        return self.baro_topic

    def _parser_totals(self) -> tuple[int, int]:
        st = self.parser.stats
        return st.bad_checksum + self._bad_items, st.skipped_bytes

    def decode(self, host_ns: int, data: bytes) -> list[tuple[str, object]]:
        return self._frames(self.parser.feed(data), host_ns)

    def _frames(self, frames: list[xsens.XbusFrame], host_ns: int) -> list[tuple[str, object]]:
        out: list[tuple[str, object]] = []
        c = self.counters
        for fr in frames:
            c.frames += 1
            if fr.mid == xsens.MID_MTDATA2:
                pkt = xsens.decode_mtdata2(fr.payload)
                self._bad_items += pkt.bad_items > 0
                counter = pkt.packet_counter
            elif fr.mid == xsens.MID_MTDATA and self.legacy is not None:
                pkt = xsens.decode_mtdata(fr.payload, *self.legacy)
                if pkt is None:
                    self._bad_items += 1
                    continue
                counter = pkt.sample_counter
            else:
                continue  # acknowledges and other answers: kept on the raw topic only
            if counter is not None:
                if self._last_counter is not None:
                    c.lost_samples += (counter - self._last_counter - 1) % 65536
                self._last_counter = counter
            stamp = self._stamp(pkt, host_ns)
            for msg in xsens.to_messages(pkt, stamp, self.mag_tesla_per_au, 1.0 / self.rate_hz):
                out.append((self._topic(msg), msg))
        self._update_counters()
        return self._count(out)

    def finish(self, host_ns: int) -> list[tuple[str, object]]:
        """Drain the parser (frames held back by a false preamble are recovered)."""
        return self._frames(self.parser.finish(), host_ns)


class GpsDevice(Device):
    """GNSS receiver speaking NMEA and/or UBX. ``prefix`` ``/gps`` (fix, velocity, quality,
    nmea) and ``gnss_prefix`` ``/gnss`` (raw, ephemeris); ``/gps2`` and ``/gnss2`` for a second
    receiver. Fixes come from NAV-PVT when the stream has it, else from NMEA; a fix, velocity or
    quality whose time is not after the last one of its topic (the same epoch reported by both
    protocols) is dropped, so each epoch appears once."""

    kind = "gps"
    default_baud = 9600

    def __init__(self, name: str = "gps", baud: int | None = None, prefix: str = "/gps",
                 gnss_prefix: str = "/gnss"):
        super().__init__(name, baud)
        self.prefix, self.gnss_prefix = prefix, gnss_prefix
        self.primary_topic = f"{prefix}/fix"
        self._last_stamp: dict[str, int] = {}
        self.decoder = ubx.UbxDecoder(nmea_fixes=True)
        self.new_stream()

    def new_stream(self) -> None:
        if hasattr(self, "parser"):
            self._close_parser()
        self.parser = ubx.MixedStreamParser()

    def _topic(self, msg) -> str | None:
        p, g = self.prefix, self.gnss_prefix
        if isinstance(msg, NavSatFix):
            return f"{p}/fix"
        if isinstance(msg, GpsVelocity):
            return f"{p}/velocity"
        if isinstance(msg, GpsQuality):
            return f"{p}/quality"
        if isinstance(msg, NmeaSentence):
            return f"{p}/nmea"
        if isinstance(msg, GnssRaw):
            return f"{g}/raw"
        if isinstance(msg, Ephemeris):
            return f"{g}/ephemeris"
        if isinstance(msg, GpsIono):
            return f"{g}/iono"
        return None

    def _messages(self, msgs: list) -> list[tuple[str, object]]:
        out = []
        for msg in msgs:
            topic = self._topic(msg)
            if topic is None:
                continue
            if isinstance(msg, NavSatFix | GpsVelocity | GpsQuality):
                last = self._last_stamp.get(topic)
                if last is not None and msg.stamp_ns <= last:
                    continue
                self._last_stamp[topic] = msg.stamp_ns
            out.append((topic, msg))
        return out

    def _parser_totals(self) -> tuple[int, int]:
        st = self.parser.stats
        return st.bad_checksum + st.nmea_bad_checksum, st.garbage_bytes

    def _update_counters(self) -> None:
        super()._update_counters()
        self.counters.errors += self.decoder.stats.decode_errors + \
            self.decoder.nmea.stats.decode_errors

    def decode(self, host_ns: int, data: bytes) -> list[tuple[str, object]]:
        msgs: list = []
        for item in self.parser.feed(data):
            self.counters.frames += 1
            if isinstance(item, ubx.UbxFrame) and item.cls == ubx.CLS_NAV and \
                    item.msg_id == ubx.NAV_PVT:
                self.decoder.nmea_fixes = False  # NAV-PVT is the better source of fixes
            if not isinstance(item, ubx.Rtcm3Frame):
                msgs += self.decoder.feed(item)
        self._update_counters()
        return self._count(self._messages(msgs))

    def finish(self, host_ns: int) -> list[tuple[str, object]]:
        msgs: list = []
        for item in self.parser.finish():
            if not isinstance(item, ubx.Rtcm3Frame):
                msgs += self.decoder.feed(item)
        msgs += self.decoder.flush()
        self._update_counters()
        return self._count(self._messages(msgs))


class BaroDevice(Device):
    """Stand-alone barometer on the line protocol of :mod:`recorders.baro_line` (``pattern``,
    ``pressure_scale_to_Pa``); stamped with the host receive time (no device clock)."""

    kind = "baro"
    default_baud = 115200

    def __init__(self, name: str = "baro", baud: int | None = None, prefix: str = "/baro",
                 pattern: str = baro_line.DEFAULT_PATTERN, pressure_scale_to_Pa: float = 1.0):
        super().__init__(name, baud)
        self.prefix = prefix
        self.primary_topic = prefix
        self._pattern, self._scale = pattern, pressure_scale_to_Pa
        self.new_stream()

    def new_stream(self) -> None:
        if hasattr(self, "parser"):
            self._close_parser()
        self.parser = baro_line.BaroLineParser(self._pattern, self._scale)

    def _parser_totals(self) -> tuple[int, int]:
        st = self.parser.stats
        return st.unparsed + st.bad_checksum + st.out_of_range + st.too_long, 0

    def decode(self, host_ns: int, data: bytes) -> list[tuple[str, object]]:
        out = []
        for msg in self.parser.feed(data, host_ns):
            out.append((self.prefix if isinstance(msg, FluidPressure) else
                        f"{self.prefix}/temperature", msg))
        self.counters.frames += len(out)
        self._update_counters()
        return self._count(out)

    # finish(): a line cut by a disconnection is dropped (its value could be truncated)
