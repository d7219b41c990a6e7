"""Xsens MT binary protocol (Xbus): framing, stream parser, configuration frames, MTData2 and
legacy MTData decoding/encoding, and the mapping to :mod:`recorders.messages`.

Frame layout (all multi-byte fields big-endian)::

    0xFA | BID | MID | LEN | [EXTLEN_HI EXTLEN_LO if LEN == 0xFF] | payload | CS

``CS`` makes the byte sum of ``BID .. CS`` equal 0 modulo 256. ``BID`` is 0xFF for the master
device (an MTi on a serial port) and 0x01.. for the sensors behind an Awinda master.

MTData2 (MID 0x36) payload is a sequence of items ``XDI (u16) | size (u8) | data``. The low
nibble of a measurement XDI selects the number format (bits 0-1: float32, fixed 12.20,
fixed 16.32, float64) and the coordinate system (bits 2-3: ENU, NED, NWU).

Frames and units of the decoded :class:`MtData2Packet`:

* ``acceleration_mps2``, ``rate_of_turn_radps``, ``magnetic_field_au``, ``delta_v_mps``,
  ``delta_q`` are in the *sensor* frame. With the ENU or NWU flag the sensor frame is the MTi's
  x forward, y left, z up (FLU). With the NED flag Xsens also turns the sensor frame to x forward,
  y right, z down (FRD). :func:`to_messages` converts both to FLU.
* ``quaternion_wxyz`` / ``rotation_matrix`` / ``euler_deg`` rotate sensor -> local frame named by
  the coordinate flag (ENU, NED or NWU); ``free_acceleration_mps2`` is in that local frame.
* ``magnetic_field_au``: Xsens arbitrary units, 1 a.u. = the field magnitude where the device was
  calibrated (Xsens factory, Enschede NL, |B| ~= 49.5 uT). :func:`to_messages` multiplies by the
  parameter ``mag_tesla_per_au`` (default :data:`DEFAULT_MAG_TESLA_PER_AU`); pass the local field
  magnitude after a user calibration (MFM) if it is known.
* ``temperature_degC`` in degrees Celsius, ``baro_pressure_Pa`` in pascal.
* ``sample_time_fine``: 10 kHz ticks since power-up (wraps at 2**32); ``sample_time_coarse``
  whole seconds since power-up.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from typing import Any

from recorders.messages import FluidPressure, Imu, MagneticField, Temperature

PREAMBLE = 0xFA
BID_MASTER = 0xFF
EXT_LEN_MARKER = 0xFF
MAX_PAYLOAD = 65535  # protocol limit of the extended length field

# Message identifiers (MIDs) used here. A device answers a request MID with MID + 1 (ack/data).
MID_REQ_DID = 0x00
MID_DEVICE_ID = 0x01
MID_INIT_MT = 0x02
MID_INIT_MT_RESULTS = 0x03
MID_SET_PERIOD = 0x04
MID_REQ_CONFIGURATION = 0x0C
MID_CONFIGURATION = 0x0D
MID_GOTO_MEASUREMENT = 0x10
MID_GOTO_MEASUREMENT_ACK = 0x11
MID_REQ_FW_REV = 0x12
MID_FIRMWARE_REV = 0x13
MID_SET_BAUDRATE = 0x18
MID_SET_BAUDRATE_ACK = 0x19
MID_REQ_PRODUCT_CODE = 0x1C
MID_PRODUCT_CODE = 0x1D
MID_GOTO_CONFIG = 0x30
MID_GOTO_CONFIG_ACK = 0x31
MID_MTDATA = 0x32
MID_REQ_DATA = 0x34
MID_MTDATA2 = 0x36
MID_WAKEUP = 0x3E
MID_WAKEUP_ACK = 0x3F
MID_RESET = 0x40
MID_RESET_ACK = 0x41
MID_ERROR = 0x42
MID_SET_OUTPUT_CONFIGURATION = 0xC0
MID_SET_OUTPUT_CONFIGURATION_ACK = 0xC1
MID_SET_OUTPUT_MODE = 0xD0
MID_SET_OUTPUT_MODE_ACK = 0xD1
MID_SET_OUTPUT_SETTINGS = 0xD2
MID_SET_OUTPUT_SETTINGS_ACK = 0xD3

MID_NAMES = {
    MID_REQ_DID: "ReqDID", MID_DEVICE_ID: "DeviceID", MID_INIT_MT: "InitMT",
    MID_INIT_MT_RESULTS: "InitMTResults", MID_SET_PERIOD: "SetPeriod",
    MID_REQ_CONFIGURATION: "ReqConfiguration", MID_CONFIGURATION: "Configuration",
    MID_GOTO_MEASUREMENT: "GoToMeasurement", MID_GOTO_MEASUREMENT_ACK: "GoToMeasurementAck",
    MID_REQ_FW_REV: "ReqFWRev", MID_FIRMWARE_REV: "FirmwareRev",
    MID_SET_BAUDRATE: "SetBaudrate", MID_SET_BAUDRATE_ACK: "SetBaudrateAck",
    MID_REQ_PRODUCT_CODE: "ReqProductCode", MID_PRODUCT_CODE: "ProductCode",
    MID_GOTO_CONFIG: "GoToConfig", MID_GOTO_CONFIG_ACK: "GoToConfigAck",
    MID_MTDATA: "MTData", MID_REQ_DATA: "ReqData", MID_MTDATA2: "MTData2",
    MID_WAKEUP: "WakeUp", MID_WAKEUP_ACK: "WakeUpAck", MID_RESET: "Reset",
    MID_RESET_ACK: "ResetAck", MID_ERROR: "Error",
    MID_SET_OUTPUT_CONFIGURATION: "SetOutputConfiguration",
    MID_SET_OUTPUT_CONFIGURATION_ACK: "OutputConfiguration",
    MID_SET_OUTPUT_MODE: "SetOutputMode", MID_SET_OUTPUT_MODE_ACK: "OutputMode",
    MID_SET_OUTPUT_SETTINGS: "SetOutputSettings", MID_SET_OUTPUT_SETTINGS_ACK: "OutputSettings",
}

# Baud-rate codes of SetBaudrate (XsBaudCode).
BAUD_CODES = {
    4800: 0x0B, 9600: 0x09, 14400: 0x08, 19200: 0x07, 28800: 0x06, 38400: 0x05, 57600: 0x04,
    76800: 0x03, 115200: 0x02, 230400: 0x01, 460800: 0x00, 921600: 0x0A, 2000000: 0x0C,
    4000000: 0x0D, 3686400: 0x0E,
}
BAUD_FROM_CODE = {v: k for k, v in BAUD_CODES.items()}

DEFAULT_MAG_TESLA_PER_AU = 49.5e-6  # field magnitude at Xsens (Enschede) where MTis are calibrated

# --------------------------------------------------------------------------------------------
# Framing


def checksum(body: bytes) -> int:
    """Checksum byte for ``body`` = BID, MID, length byte(s) and payload."""
    return (-sum(body)) & 0xFF


@dataclass(frozen=True)
class XbusFrame:
    """One Xbus frame: bus id, message id and payload (without preamble/length/checksum)."""

    bid: int
    mid: int
    payload: bytes = b""

    @property
    def name(self) -> str:
        return MID_NAMES.get(self.mid, f"MID_0x{self.mid:02X}")

    def to_bytes(self) -> bytes:
        return build_frame(self.mid, self.payload, self.bid)


def build_frame(mid: int, payload: bytes = b"", bid: int = BID_MASTER) -> bytes:
    """Complete Xbus frame bytes; payloads of 255 bytes or more use the extended length."""
    n = len(payload)
    if n > MAX_PAYLOAD:
        raise ValueError(f"Xbus payload too long: {n} > {MAX_PAYLOAD}")
    if n < 0xFF:
        body = bytes((bid & 0xFF, mid & 0xFF, n)) + payload
    else:
        body = bytes((bid & 0xFF, mid & 0xFF, EXT_LEN_MARKER, n >> 8, n & 0xFF)) + payload
    return bytes((PREAMBLE,)) + body + bytes((checksum(body),))


@dataclass
class XbusStats:
    """Counters of :class:`XbusParser`."""

    frames: int = 0
    bad_checksum: int = 0
    resyncs: int = 0  # times the parser had to drop bytes to find the next preamble
    skipped_bytes: int = 0  # bytes that were not part of any valid frame
    oversize: int = 0  # frames announcing a payload longer than ``max_payload``
    truncated: int = 0  # incomplete frame left at :meth:`XbusParser.finish`
    bytes_in: int = 0


class XbusParser:
    """Incremental Xbus frame parser.

    ``feed(data)`` returns the complete, checksum-valid frames found so far; partial frames wait
    for more bytes. Garbage, bad checksums and impossible lengths are skipped one byte at a time
    (so a valid frame hidden behind a false preamble is still found) and counted in ``stats``.
    Never raises on input bytes; work per call is bounded by the input size times a small factor
    (each byte is the start of at most one checksum test).

    ``bids``: accepted bus ids (default all). ``max_payload``: longer announced payloads are
    treated as garbage (the .mtb files of Awinda masters contain 19961-byte frames, so keep it
    high when reading logs).
    """

    def __init__(self, max_payload: int = MAX_PAYLOAD, bids: set[int] | None = None):
        self.max_payload = max_payload
        self.bids = bids
        self.stats = XbusStats()
        self._buf = bytearray()
        self._in_garbage = False

    def _skip(self, n: int) -> None:
        if n <= 0:
            return
        del self._buf[:n]
        self.stats.skipped_bytes += n
        if not self._in_garbage:
            self.stats.resyncs += 1
            self._in_garbage = True

    def feed(self, data: bytes) -> list[XbusFrame]:
        self.stats.bytes_in += len(data)
        self._buf += data
        return self._parse(final=False)

    def finish(self) -> list[XbusFrame]:
        """End of stream: drain what is left (an incomplete frame counts as truncated, and the
        bytes after its preamble are rescanned for complete frames)."""
        return self._parse(final=True)

    def _parse(self, final: bool) -> list[XbusFrame]:
        out: list[XbusFrame] = []
        buf = self._buf
        while buf:
            start = buf.find(PREAMBLE)
            if start < 0:
                self._skip(len(buf))
                break
            self._skip(start)
            if len(buf) < 4:
                if final:
                    self.stats.truncated += 1
                    self._skip(len(buf))
                break
            bid, mid, ln = buf[1], buf[2], buf[3]
            hdr = 4
            if ln == EXT_LEN_MARKER:
                if len(buf) < 6:
                    if final:
                        self.stats.truncated += 1
                        self._skip(1)
                        continue
                    break
                ln = (buf[4] << 8) | buf[5]
                hdr = 6
            if ln > self.max_payload or (self.bids is not None and bid not in self.bids):
                self.stats.oversize += ln > self.max_payload
                self._skip(1)
                continue
            end = hdr + ln + 1
            if len(buf) < end:
                if final:
                    self.stats.truncated += 1
                    self._skip(1)
                    continue
                break
            if sum(memoryview(buf)[1:end]) & 0xFF:
                self.stats.bad_checksum += 1
                self._skip(1)
                continue
            out.append(XbusFrame(bid, mid, bytes(buf[hdr : end - 1])))
            del buf[:end]
            self._in_garbage = False
            self.stats.frames += 1
        return out


def parse_frames(data: bytes, **kwargs: Any) -> tuple[list[XbusFrame], XbusStats]:
    """All frames of a complete byte string (e.g. a log file) and the parser counters."""
    parser = XbusParser(**kwargs)
    frames = parser.feed(data)
    frames += parser.finish()
    return frames, parser.stats


# --------------------------------------------------------------------------------------------
# Configuration exchange

# XDI identifiers (measurement type = xdi & 0xFFF0; format flags in the low nibble)
XDI_TEMPERATURE = 0x0810
XDI_UTC_TIME = 0x1010
XDI_PACKET_COUNTER = 0x1020
XDI_ITOW = 0x1030
XDI_SAMPLE_TIME_FINE = 0x1060
XDI_SAMPLE_TIME_COARSE = 0x1070
XDI_QUATERNION = 0x2010
XDI_ROTATION_MATRIX = 0x2020
XDI_EULER_ANGLES = 0x2030
XDI_BARO_PRESSURE = 0x3010
XDI_DELTA_V = 0x4010
XDI_ACCELERATION = 0x4020
XDI_FREE_ACCELERATION = 0x4030
XDI_ACCELERATION_HR = 0x4040
XDI_RATE_OF_TURN = 0x8020
XDI_DELTA_Q = 0x8030
XDI_RATE_OF_TURN_HR = 0x8040
XDI_MAGNETIC_FIELD = 0xC020
XDI_MAGNETIC_FIELD_CORRECTED = 0xC030
XDI_AWINDA_SNAPSHOT = 0xC810
XDI_STATUS_BYTE = 0xE010
XDI_STATUS_WORD = 0xE020
XDI_RSSI = 0xE040
XDI_DEVICE_ID = 0xE080
XDI_LOCATION_ID = 0xE090

PREC_FLOAT32, PREC_FP1220, PREC_FP1632, PREC_FLOAT64 = 0x0, 0x1, 0x2, 0x3
COORD_ENU, COORD_NED, COORD_NWU = 0x0, 0x4, 0x8
COORD_NAMES = {COORD_ENU: "ENU", COORD_NED: "NED", COORD_NWU: "NWU"}
PREC_NAMES = {PREC_FLOAT32: "float32", PREC_FP1220: "fp1220", PREC_FP1632: "fp1632",
              PREC_FLOAT64: "float64"}
PREC_SIZE = {PREC_FLOAT32: 4, PREC_FP1220: 4, PREC_FP1632: 6, PREC_FLOAT64: 8}


def build_goto_config(bid: int = BID_MASTER) -> bytes:
    return build_frame(MID_GOTO_CONFIG, b"", bid)


def build_goto_measurement(bid: int = BID_MASTER) -> bytes:
    return build_frame(MID_GOTO_MEASUREMENT, b"", bid)


def build_req_did(bid: int = BID_MASTER) -> bytes:
    return build_frame(MID_REQ_DID, b"", bid)


def build_req_product_code(bid: int = BID_MASTER) -> bytes:
    return build_frame(MID_REQ_PRODUCT_CODE, b"", bid)


def build_req_fw_rev(bid: int = BID_MASTER) -> bytes:
    return build_frame(MID_REQ_FW_REV, b"", bid)


def build_set_baudrate(baud: int, bid: int = BID_MASTER) -> bytes:
    """SetBaudrate with the XsBaudCode of ``baud`` (bit/s); applied by the device on reset."""
    try:
        code = BAUD_CODES[baud]
    except KeyError as exc:
        raise ValueError(f"baud rate {baud} not supported by Xsens devices") from exc
    return build_frame(MID_SET_BAUDRATE, bytes((code,)), bid)


def build_set_output_configuration(
    items: list[tuple[int, int]], bid: int = BID_MASTER
) -> bytes:
    """SetOutputConfiguration for MTData2: ``items`` = (XDI incl. format flags, rate Hz); a rate
    of 0xFFFF means "with every packet" (used for counters/status)."""
    payload = b"".join(struct.pack(">HH", xdi & 0xFFFF, rate & 0xFFFF) for xdi, rate in items)
    return build_frame(MID_SET_OUTPUT_CONFIGURATION, payload, bid)


def parse_output_configuration(payload: bytes) -> list[tuple[int, int]]:
    """(XDI, rate Hz) pairs of a SetOutputConfiguration or its ack."""
    n = len(payload) // 4
    return [struct.unpack_from(">HH", payload, 4 * i) for i in range(n)]


def build_ack(request_mid: int, payload: bytes = b"", bid: int = BID_MASTER) -> bytes:
    """The device's acknowledge of ``request_mid`` (MID + 1), as a simulated device sends it."""
    return build_frame((request_mid + 1) & 0xFF, payload, bid)


def build_device_id(device_id: int, bid: int = BID_MASTER) -> bytes:
    return build_frame(MID_DEVICE_ID, struct.pack(">I", device_id), bid)


def build_product_code(code: str, bid: int = BID_MASTER) -> bytes:
    return build_frame(MID_PRODUCT_CODE, code.encode("ascii"), bid)


def parse_device_id(payload: bytes) -> int:
    """DeviceID answer: 4 bytes (8 bytes on newer devices: the 32-bit id is the low half)."""
    if len(payload) >= 8:
        return struct.unpack(">Q", payload[:8])[0]
    return struct.unpack(">I", payload[:4])[0] if len(payload) >= 4 else 0


def parse_product_code(payload: bytes) -> str:
    return payload.decode("ascii", "replace").strip(" \x00")


def parse_error(payload: bytes) -> int:
    """Error code of an Error (0x42) message."""
    return payload[0] if payload else -1


# --------------------------------------------------------------------------------------------
# MTData2


@dataclass
class UtcTime:
    """XDI 0x1010: nanoseconds within the second, date and time of day, validity flags."""

    nano: int
    year: int
    month: int
    day: int
    hour: int
    minute: int
    second: int
    flags: int

    def to_ns(self) -> int | None:
        """Nanoseconds since the Unix epoch (UTC), or None if the date is not valid."""
        try:
            days = _days_from_civil(self.year, self.month, self.day)
        except ValueError:
            return None
        secs = ((days * 24 + self.hour) * 60 + self.minute) * 60 + self.second
        return secs * 1_000_000_000 + self.nano


def _days_from_civil(y: int, m: int, d: int) -> int:
    if not (1 <= m <= 12 and 1 <= d <= 31 and y >= 1970):
        raise ValueError("invalid date")
    y -= m <= 2
    era = y // 400
    yoe = y - era * 400
    doy = (153 * (m + (-3 if m > 2 else 9)) + 2) // 5 + d - 1
    doe = yoe * 365 + yoe // 4 - yoe // 100 + doy
    return era * 146097 + doe - 719468


@dataclass
class AwindaSnapshot:
    """XDI 0xC810 of MTw Awinda sensors: running integrals in device units. ``mag`` int16 in
    1/4096 a.u.; ``baro_Pa`` pascal; ``frame_number``'s low 16 bits are the PacketCounter."""

    device_id: int
    frame_number: int
    iq: tuple[int, int, int]
    iv: tuple[int, int, int]
    mag: tuple[int, int, int]
    baro_Pa: int
    status: int
    acc_clip_count: int
    gyr_clip_count: int
    retransmitted: bool = False  # XDI bit 0: the master re-sent this sample after a radio loss

    @property
    def magnetic_field_au(self) -> tuple[float, float, float]:
        return tuple(v / 4096.0 for v in self.mag)  # type: ignore[return-value]


_SNAPSHOT = struct.Struct(">II3i3i3hiHBB")

# field name -> (XDI type, number of values); value format depends on the precision flag
_FLOAT_FIELDS: dict[int, tuple[str, int]] = {
    XDI_TEMPERATURE: ("temperature_degC", 1),
    XDI_QUATERNION: ("quaternion_wxyz", 4),
    XDI_ROTATION_MATRIX: ("rotation_matrix", 9),
    XDI_EULER_ANGLES: ("euler_deg", 3),
    XDI_DELTA_V: ("delta_v_mps", 3),
    XDI_ACCELERATION: ("acceleration_mps2", 3),
    XDI_FREE_ACCELERATION: ("free_acceleration_mps2", 3),
    XDI_ACCELERATION_HR: ("acceleration_hr_mps2", 3),
    XDI_RATE_OF_TURN: ("rate_of_turn_radps", 3),
    XDI_DELTA_Q: ("delta_q", 4),
    XDI_RATE_OF_TURN_HR: ("rate_of_turn_hr_radps", 3),
    XDI_MAGNETIC_FIELD: ("magnetic_field_au", 3),
    XDI_MAGNETIC_FIELD_CORRECTED: ("magnetic_field_corrected_au", 3),
}
# field name -> (XDI, struct format) for fixed-format integer items
_INT_FIELDS: dict[int, tuple[str, str]] = {
    XDI_PACKET_COUNTER: ("packet_counter", ">H"),
    XDI_ITOW: ("itow_ms", ">I"),
    XDI_SAMPLE_TIME_FINE: ("sample_time_fine", ">I"),
    XDI_SAMPLE_TIME_COARSE: ("sample_time_coarse", ">I"),
    XDI_BARO_PRESSURE: ("baro_pressure_Pa", ">I"),
    XDI_STATUS_BYTE: ("status_byte", ">B"),
    XDI_STATUS_WORD: ("status_word", ">I"),
    XDI_RSSI: ("rssi_dbm", ">b"),
    XDI_DEVICE_ID: ("device_id", ">I"),
    XDI_LOCATION_ID: ("location_id", ">H"),
}
FLOAT_FIELD_XDI = {name: xdi for xdi, (name, _) in _FLOAT_FIELDS.items()}
INT_FIELD_XDI = {name: xdi for xdi, (name, _) in _INT_FIELDS.items()}


@dataclass
class MtData2Packet:
    """Decoded MTData2 packet; absent items are None. Units/frames: see the module docstring.

    ``rotation_matrix`` is row-major R[i][j] (sensor -> local), converted from the column-major
    wire order. ``fmt`` maps each float field name to its XDI format nibble (precision |
    coordinate flag) as received. ``unknown`` keeps (XDI, raw bytes) of identifiers not decoded;
    ``bad_items`` counts items whose size did not match their identifier.
    """

    packet_counter: int | None = None
    sample_time_fine: int | None = None
    sample_time_coarse: int | None = None
    itow_ms: int | None = None
    utc: UtcTime | None = None
    temperature_degC: float | None = None
    quaternion_wxyz: tuple[float, ...] | None = None
    rotation_matrix: tuple[float, ...] | None = None
    euler_deg: tuple[float, ...] | None = None
    baro_pressure_Pa: int | None = None
    delta_v_mps: tuple[float, ...] | None = None
    acceleration_mps2: tuple[float, ...] | None = None
    free_acceleration_mps2: tuple[float, ...] | None = None
    acceleration_hr_mps2: tuple[float, ...] | None = None
    rate_of_turn_radps: tuple[float, ...] | None = None
    delta_q: tuple[float, ...] | None = None
    rate_of_turn_hr_radps: tuple[float, ...] | None = None
    magnetic_field_au: tuple[float, ...] | None = None
    magnetic_field_corrected_au: tuple[float, ...] | None = None
    status_byte: int | None = None
    status_word: int | None = None
    rssi_dbm: int | None = None
    device_id: int | None = None
    location_id: int | None = None
    snapshot: AwindaSnapshot | None = None
    fmt: dict[str, int] = field(default_factory=dict)
    unknown: list[tuple[int, bytes]] = field(default_factory=list)
    bad_items: int = 0

    def coord_system(self, name: str) -> str:
        """'ENU', 'NED' or 'NWU' of a float field as received."""
        return COORD_NAMES.get(self.fmt.get(name, 0) & 0xC, "ENU")


def _decode_reals(data: bytes, prec: int, n: int) -> tuple[float, ...]:
    if prec == PREC_FLOAT32:
        return struct.unpack(f">{n}f", data)
    if prec == PREC_FLOAT64:
        return struct.unpack(f">{n}d", data)
    if prec == PREC_FP1220:
        return tuple(v / 1048576.0 for v in struct.unpack(f">{n}i", data))
    out = []
    for i in range(n):  # fp16.32: 4 bytes fraction then 2 bytes signed integer part
        frac, integer = struct.unpack_from(">Ih", data, 6 * i)
        out.append(((integer << 32) | frac) / 4294967296.0)
    return tuple(out)


def _encode_reals(values: tuple[float, ...], prec: int) -> bytes:
    n = len(values)
    if prec == PREC_FLOAT32:
        return struct.pack(f">{n}f", *values)
    if prec == PREC_FLOAT64:
        return struct.pack(f">{n}d", *values)
    if prec == PREC_FP1220:
        return struct.pack(f">{n}i", *(_fixed(v, 20, 32) for v in values))
    out = bytearray()
    for v in values:
        i48 = _fixed(v, 32, 48)
        out += struct.pack(">Ih", i48 & 0xFFFFFFFF, i48 >> 32)
    return bytes(out)


def _fixed(value: float, frac_bits: int, total_bits: int) -> int:
    lim = 1 << (total_bits - 1)
    if not math.isfinite(value):
        return 0
    return max(-lim, min(lim - 1, round(value * (1 << frac_bits))))


def decode_mtdata2(payload: bytes) -> MtData2Packet:
    """Decode an MTData2 payload. Unknown XDIs are kept in ``unknown``; truncated or
    wrongly-sized items are counted in ``bad_items``. Never raises on malformed payloads."""
    pkt = MtData2Packet()
    off, n = 0, len(payload)
    while off + 3 <= n:
        xdi = (payload[off] << 8) | payload[off + 1]
        size = payload[off + 2]
        data = payload[off + 3 : off + 3 + size]
        off += 3 + size
        if len(data) < size:
            pkt.bad_items += 1
            return pkt
        typ = xdi & 0xFFF0
        if typ in _FLOAT_FIELDS:
            name, count = _FLOAT_FIELDS[typ]
            prec = xdi & 0x3
            if size != count * PREC_SIZE[prec] or (xdi & 0xC) == 0xC:
                pkt.bad_items += 1
                continue
            vals = _decode_reals(data, prec, count)
            if typ == XDI_ROTATION_MATRIX:  # wire order column-major -> row-major
                vals = tuple(vals[3 * j + i] for i in range(3) for j in range(3))
            setattr(pkt, name, vals[0] if count == 1 else vals)
            pkt.fmt[name] = xdi & 0xF
        elif xdi in _INT_FIELDS:
            name, fmt = _INT_FIELDS[xdi]
            if size != struct.calcsize(fmt):
                pkt.bad_items += 1
                continue
            setattr(pkt, name, struct.unpack(fmt, data)[0])
        elif xdi == XDI_UTC_TIME:
            if size != 12:
                pkt.bad_items += 1
                continue
            pkt.utc = UtcTime(*struct.unpack(">IHBBBBBB", data))
        elif xdi & 0xFFFE == XDI_AWINDA_SNAPSHOT:  # bit 0 = retransmission flag
            if size != _SNAPSHOT.size:
                pkt.bad_items += 1
                continue
            t = _SNAPSHOT.unpack(data)
            pkt.snapshot = AwindaSnapshot(t[0], t[1], t[2:5], t[5:8], t[8:11], *t[11:],
                                          retransmitted=bool(xdi & 1))
        else:
            pkt.unknown.append((xdi, bytes(data)))
    if off != n:  # 1-2 trailing bytes: not even an item header
        pkt.bad_items += 1
    return pkt


def encode_mtdata2(
    pkt: MtData2Packet, precision: int = PREC_FLOAT32, coord: int = COORD_ENU
) -> bytes:
    """MTData2 payload of ``pkt``. Each float field uses its entry of ``pkt.fmt`` if present,
    else ``precision | coord``. Items are written in XDI order; unknown items are appended."""
    out = bytearray()

    def item(xdi: int, data: bytes) -> None:
        if len(data) > 255:
            raise ValueError("MTData2 item longer than 255 bytes")
        out.extend(struct.pack(">HB", xdi, len(data)))
        out.extend(data)

    entries: list[tuple[int, bytes]] = []
    if pkt.utc is not None:
        u = pkt.utc
        entries.append((XDI_UTC_TIME, struct.pack(">IHBBBBBB", u.nano, u.year, u.month, u.day,
                                                  u.hour, u.minute, u.second, u.flags)))
    for xdi, (name, fmt) in _INT_FIELDS.items():
        value = getattr(pkt, name)
        if value is not None:
            entries.append((xdi, struct.pack(fmt, value)))
    for typ, (name, count) in _FLOAT_FIELDS.items():
        value = getattr(pkt, name)
        if value is None:
            continue
        vals = (value,) if count == 1 else tuple(value)
        if len(vals) != count:
            raise ValueError(f"{name} needs {count} values")
        if typ == XDI_ROTATION_MATRIX:  # row-major -> column-major wire order
            vals = tuple(vals[3 * i + j] for j in range(3) for i in range(3))
        nib = pkt.fmt.get(name, (precision & 0x3) | (coord & 0xC))
        entries.append((typ | nib, _encode_reals(vals, nib & 0x3)))
    if pkt.snapshot is not None:
        s = pkt.snapshot
        entries.append((XDI_AWINDA_SNAPSHOT | s.retransmitted, _SNAPSHOT.pack(
            s.device_id, s.frame_number, *s.iq, *s.iv, *s.mag, s.baro_Pa, s.status,
            s.acc_clip_count, s.gyr_clip_count)))
    entries.sort(key=lambda e: e[0] & 0xFFF0)
    for xdi, data in entries + list(pkt.unknown):
        item(xdi, data)
    return bytes(out)


def build_mtdata2(pkt: MtData2Packet, bid: int = BID_MASTER, **kwargs: Any) -> bytes:
    """Complete MTData2 frame of ``pkt`` (see :func:`encode_mtdata2`)."""
    return build_frame(MID_MTDATA2, encode_mtdata2(pkt, **kwargs), bid)


# --------------------------------------------------------------------------------------------
# Legacy MTData (0x32) of the original MTi/MTx, shaped by OutputMode and OutputSettings

OM_TEMPERATURE = 0x0001
OM_CALIBRATED = 0x0002
OM_ORIENTATION = 0x0004
OM_AUXILIARY = 0x0008
OM_POSITION = 0x0010
OM_VELOCITY = 0x0020
OM_STATUS = 0x0800
OM_RAW_GPS = 0x1000
OM_RAW = 0x4000

OS_TIMESTAMP_COUNTER = 0x00000001
OS_TIMESTAMP_UTC = 0x00000002
OS_ORIENT_QUATERNION = 0x00000000
OS_ORIENT_EULER = 0x00000004
OS_ORIENT_MATRIX = 0x00000008
OS_CAL_NO_ACC = 0x00000010
OS_CAL_NO_GYR = 0x00000020
OS_CAL_NO_MAG = 0x00000040
OS_FORMAT_FLOAT = 0x00000000
OS_FORMAT_FP1220 = 0x00000100
OS_FORMAT_FP1632 = 0x00000200
OS_FORMAT_DOUBLE = 0x00000300
OS_AUX_NO_AIN1 = 0x00000400
OS_AUX_NO_AIN2 = 0x00000800
OS_COORD_NED = 0x80000000


@dataclass
class LegacyMtData:
    """Decoded legacy MTData. Orientation of the original MTi is sensor -> NWU (or NED with the
    NED output setting); sensor-frame vectors as for MTData2 (FLU, FRD when NED)."""

    raw: tuple[int, ...] | None = None  # acc xyz, gyr xyz, mag xyz, temp: raw 16-bit ADC
    temperature_degC: float | None = None
    acceleration_mps2: tuple[float, ...] | None = None
    rate_of_turn_radps: tuple[float, ...] | None = None
    magnetic_field_au: tuple[float, ...] | None = None
    quaternion_wxyz: tuple[float, ...] | None = None
    euler_deg: tuple[float, ...] | None = None
    rotation_matrix: tuple[float, ...] | None = None  # row-major
    aux: tuple[int, ...] | None = None
    position_lla: tuple[float, ...] | None = None
    velocity_ned_mps: tuple[float, ...] | None = None
    status: int | None = None
    sample_counter: int | None = None
    utc: UtcTime | None = None
    coord_ned: bool = False


def legacy_payload_size(mode: int, settings: int) -> int:
    """Expected MTData payload size for an OutputMode/OutputSettings pair."""
    prec = (settings >> 8) & 0x3
    r = PREC_SIZE[prec]
    n = 0
    if mode & OM_RAW:
        n += 20
    if mode & OM_RAW_GPS:
        n += 44
    if mode & OM_TEMPERATURE:
        n += r
    if mode & OM_CALIBRATED:
        n += 3 * r * sum(not settings & b for b in (OS_CAL_NO_ACC, OS_CAL_NO_GYR, OS_CAL_NO_MAG))
    if mode & OM_ORIENTATION:
        n += r * {0: 4, 1: 3, 2: 9}.get((settings >> 2) & 0x3, 4)
    if mode & OM_AUXILIARY:
        n += 2 * sum(not settings & b for b in (OS_AUX_NO_AIN1, OS_AUX_NO_AIN2))
    if mode & OM_POSITION:
        n += 3 * r
    if mode & OM_VELOCITY:
        n += 3 * r
    if mode & OM_STATUS:
        n += 1
    if settings & OS_TIMESTAMP_COUNTER:
        n += 2
    if settings & OS_TIMESTAMP_UTC:
        n += 12
    return n


def decode_mtdata(payload: bytes, mode: int, settings: int) -> LegacyMtData | None:
    """Decode a legacy MTData payload given the device's OutputMode and OutputSettings; None if
    the size does not match the configuration."""
    if len(payload) != legacy_payload_size(mode, settings):
        return None
    prec = (settings >> 8) & 0x3
    r = PREC_SIZE[prec]
    out = LegacyMtData(coord_ned=bool(settings & OS_COORD_NED))
    off = 0

    def reals(k: int) -> tuple[float, ...]:
        nonlocal off
        vals = _decode_reals(payload[off : off + k * r], prec, k)
        off += k * r
        return vals

    if mode & OM_RAW:
        out.raw = struct.unpack_from(">10H", payload, off)
        off += 20
    if mode & OM_RAW_GPS:
        off += 44  # raw GPS block of the MTi-G, not decoded
    if mode & OM_TEMPERATURE:
        out.temperature_degC = reals(1)[0]
    if mode & OM_CALIBRATED:
        if not settings & OS_CAL_NO_ACC:
            out.acceleration_mps2 = reals(3)
        if not settings & OS_CAL_NO_GYR:
            out.rate_of_turn_radps = reals(3)
        if not settings & OS_CAL_NO_MAG:
            out.magnetic_field_au = reals(3)
    if mode & OM_ORIENTATION:
        om = (settings >> 2) & 0x3
        if om == 1:
            out.euler_deg = reals(3)
        elif om == 2:
            m = reals(9)
            out.rotation_matrix = tuple(m[3 * j + i] for i in range(3) for j in range(3))
        else:
            out.quaternion_wxyz = reals(4)
    if mode & OM_AUXILIARY:
        k = sum(not settings & b for b in (OS_AUX_NO_AIN1, OS_AUX_NO_AIN2))
        out.aux = struct.unpack_from(f">{k}H", payload, off)
        off += 2 * k
    if mode & OM_POSITION:
        out.position_lla = reals(3)
    if mode & OM_VELOCITY:
        out.velocity_ned_mps = reals(3)
    if mode & OM_STATUS:
        out.status = payload[off]
        off += 1
    if settings & OS_TIMESTAMP_COUNTER:
        out.sample_counter = struct.unpack_from(">H", payload, off)[0]
        off += 2
    if settings & OS_TIMESTAMP_UTC:
        out.utc = UtcTime(*struct.unpack_from(">IHBBBBBB", payload, off))
    return out


def encode_mtdata(data: LegacyMtData, mode: int, settings: int) -> bytes:
    """Legacy MTData payload (inverse of :func:`decode_mtdata`); absent values are zeros."""
    prec = (settings >> 8) & 0x3
    out = bytearray()

    def reals(vals: tuple[float, ...] | None, k: int) -> None:
        out.extend(_encode_reals(tuple(vals) if vals is not None else (0.0,) * k, prec))

    if mode & OM_RAW:
        out += struct.pack(">10H", *(data.raw or (0,) * 10))
    if mode & OM_RAW_GPS:
        out += bytes(44)
    if mode & OM_TEMPERATURE:
        reals((data.temperature_degC,) if data.temperature_degC is not None else None, 1)
    if mode & OM_CALIBRATED:
        if not settings & OS_CAL_NO_ACC:
            reals(data.acceleration_mps2, 3)
        if not settings & OS_CAL_NO_GYR:
            reals(data.rate_of_turn_radps, 3)
        if not settings & OS_CAL_NO_MAG:
            reals(data.magnetic_field_au, 3)
    if mode & OM_ORIENTATION:
        om = (settings >> 2) & 0x3
        if om == 1:
            reals(data.euler_deg, 3)
        elif om == 2:
            m = data.rotation_matrix or (0.0,) * 9
            reals(tuple(m[3 * i + j] for j in range(3) for i in range(3)), 9)
        else:
            reals(data.quaternion_wxyz, 4)
    if mode & OM_AUXILIARY:
        k = sum(not settings & b for b in (OS_AUX_NO_AIN1, OS_AUX_NO_AIN2))
        out += struct.pack(f">{k}H", *((data.aux or (0,) * k)[:k]))
    if mode & OM_POSITION:
        reals(data.position_lla, 3)
    if mode & OM_VELOCITY:
        reals(data.velocity_ned_mps, 3)
    if mode & OM_STATUS:
        out.append((data.status or 0) & 0xFF)
    if settings & OS_TIMESTAMP_COUNTER:
        out += struct.pack(">H", (data.sample_counter or 0) & 0xFFFF)
    if settings & OS_TIMESTAMP_UTC:
        u = data.utc or UtcTime(0, 1970, 1, 1, 0, 0, 0, 0)
        out += struct.pack(">IHBBBBBB", u.nano, u.year, u.month, u.day, u.hour, u.minute,
                           u.second, u.flags)
    return bytes(out)


def build_set_output_mode(mode: int, bid: int = BID_MASTER) -> bytes:
    return build_frame(MID_SET_OUTPUT_MODE, struct.pack(">H", mode), bid)


def build_set_output_settings(settings: int, bid: int = BID_MASTER) -> bytes:
    return build_frame(MID_SET_OUTPUT_SETTINGS, struct.pack(">I", settings), bid)


# --------------------------------------------------------------------------------------------
# Mapping to typed messages


def _frd_to_flu(v: tuple[float, ...]) -> tuple[float, float, float]:
    return (v[0], -v[1], -v[2])


def _quat_mul(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


_H = math.sqrt(0.5)
# q_ENU<-NED (x<->y swap, z flipped) and q_ENU<-NWU (90 deg about z); q_FRD<-FLU (180 deg about x)
_Q_ENU_NED = (0.0, _H, _H, 0.0)
_Q_ENU_NWU = (_H, 0.0, 0.0, _H)
_Q_FRD_FLU = (0.0, 1.0, 0.0, 0.0)


def orientation_enu_flu(q_wxyz: tuple[float, ...], coord: str) -> tuple[float, ...]:
    """Quaternion (w, x, y, z) of body FLU -> ENU from an Xsens quaternion given in ``coord``
    ('ENU': sensor FLU -> ENU; 'NWU': sensor FLU -> NWU; 'NED': sensor FRD -> NED)."""
    if coord == "NED":
        q = _quat_mul(_quat_mul(_Q_ENU_NED, q_wxyz), _Q_FRD_FLU)
    elif coord == "NWU":
        q = _quat_mul(_Q_ENU_NWU, q_wxyz)
    else:
        q = tuple(q_wxyz)
    if q[0] < 0:
        q = tuple(-c for c in q)
    return q


def sensor_vector_flu(values: tuple[float, ...], coord: str) -> tuple[float, float, float]:
    """Sensor-frame vector in FLU (NED-flagged data are in FRD)."""
    return _frd_to_flu(values) if coord == "NED" else (values[0], values[1], values[2])


def to_messages(
    pkt: MtData2Packet | LegacyMtData,
    stamp_ns: int,
    mag_tesla_per_au: float = DEFAULT_MAG_TESLA_PER_AU,
    sample_period_s: float | None = None,
) -> list[Imu | MagneticField | Temperature | FluidPressure]:
    """Typed messages of one decoded packet, stamped ``stamp_ns`` (UTC ns; use
    :func:`packet_stamp_ns` or the host time).

    ``/imu`` needs acceleration and rate of turn; without them but with delta-v/delta-q and
    ``sample_period_s`` the rates are derived (dv/T, 2*atan2(|dq_v|, dq_w)/T). Magnetic field
    a.u. x ``mag_tesla_per_au`` -> tesla. Vectors are converted to body FLU.
    """
    out: list[Imu | MagneticField | Temperature | FluidPressure] = []
    if isinstance(pkt, LegacyMtData):
        coord = "NED" if pkt.coord_ned else "NWU"
        coords = dict.fromkeys(("acceleration_mps2", "rate_of_turn_radps", "magnetic_field_au",
                                "quaternion_wxyz", "delta_v_mps", "delta_q"), coord)
        dv = dq = None
        baro = None
    else:
        coords = {n: pkt.coord_system(n) for n in pkt.fmt}
        dv, dq = pkt.delta_v_mps, pkt.delta_q
        baro = pkt.baro_pressure_Pa
    acc, gyr = pkt.acceleration_mps2, pkt.rate_of_turn_radps
    acc_coord = coords.get("acceleration_mps2", "ENU")
    gyr_coord = coords.get("rate_of_turn_radps", "ENU")
    if acc is None and dv is not None and sample_period_s:
        acc = tuple(v / sample_period_s for v in dv)
        acc_coord = coords.get("delta_v_mps", "ENU")
    if gyr is None and dq is not None and sample_period_s:
        w, x, y, z = dq
        nv = math.sqrt(x * x + y * y + z * z)
        k = 2.0 * math.atan2(nv, w) / (nv * sample_period_s) if nv > 0 else 2.0 / sample_period_s
        gyr = (x * k, y * k, z * k)
        gyr_coord = coords.get("delta_q", "ENU")
    if acc is not None and gyr is not None:
        q = None
        if pkt.quaternion_wxyz is not None:
            w, x, y, z = orientation_enu_flu(pkt.quaternion_wxyz,
                                             coords.get("quaternion_wxyz", "ENU"))
            q = (x, y, z, w)
        out.append(Imu(stamp_ns, sensor_vector_flu(acc, acc_coord),
                       sensor_vector_flu(gyr, gyr_coord), q))
    if pkt.magnetic_field_au is not None:
        m = sensor_vector_flu(pkt.magnetic_field_au, coords.get("magnetic_field_au", "ENU"))
        out.append(MagneticField(stamp_ns, tuple(v * mag_tesla_per_au for v in m)))
    if pkt.temperature_degC is not None:
        out.append(Temperature(stamp_ns, float(pkt.temperature_degC)))
    if baro is not None:
        out.append(FluidPressure(stamp_ns, float(baro)))
    return out


def packet_stamp_ns(pkt: MtData2Packet) -> int | None:
    """UTC time of a packet from its UtcTime item when valid (flag bit 2 'UTC valid' or a
    plausible date), else None."""
    if pkt.utc is None or not (pkt.utc.flags & 0x04):
        return None
    return pkt.utc.to_ns()


def sample_time_s(pkt: MtData2Packet) -> float | None:
    """Device time since power-up in seconds: SampleTimeCoarse + the sub-second part of
    SampleTimeFine (10 kHz) when both are present, else SampleTimeFine / 10 kHz."""
    if pkt.sample_time_fine is None:
        return float(pkt.sample_time_coarse) if pkt.sample_time_coarse is not None else None
    if pkt.sample_time_coarse is not None:
        return pkt.sample_time_coarse + (pkt.sample_time_fine % 10000) / 1e4
    return pkt.sample_time_fine / 1e4
