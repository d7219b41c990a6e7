"""Message <-> ROS 2 CDR mapping for every navscope message type.

Two paths, verified against each other by the tests:

* per message, through ``mcap_ros2``'s dynamic encoder/decoder (any type, any frame_id);
* in bulk, for fixed-layout types (every record of a channel has the same size once its
  ``frame_id`` is fixed): a numpy structured dtype that mirrors the CDR layout, so a whole channel
  is encoded with one ``tobytes`` and decoded with one ``np.frombuffer`` (DESIGN.md "Speed").

CDR little-endian (encapsulation ``00 01 00 00``); primitives are aligned to their size relative to
the first byte after the 4-byte encapsulation header.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

from estimators.gnss.ephemeris import GpsEphemeris
from recorders import messages as m
from recorders.schemas import definition

ENCAPSULATION = b"\x00\x01\x00\x00"
NAN = float("nan")


def _stamp(ns: int) -> dict:
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return {"sec": sec, "nanosec": nsec}


def _header(ns: int, frame_id: str) -> dict:
    return {"stamp": _stamp(ns), "frame_id": frame_id}


def _ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _v3(v) -> dict:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _xyz(obj) -> tuple[float, float, float]:
    return (float(obj.x), float(obj.y), float(obj.z))


# ---------------------------------------------------------------------------- per-message mapping

def _imu_to(msg: m.Imu, fid: str) -> dict:
    q = msg.orientation_xyzw
    cov0 = -1.0 if q is None else 0.0
    q = (0.0, 0.0, 0.0, 1.0) if q is None else q
    return {
        "header": _header(msg.stamp_ns, fid),
        "orientation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]},
        "orientation_covariance": [cov0] + [0.0] * 8,
        "angular_velocity": _v3(msg.gyro_radps),
        "angular_velocity_covariance": [0.0] * 9,
        "linear_acceleration": _v3(msg.accel_mps2),
        "linear_acceleration_covariance": [0.0] * 9,
    }


def _imu_from(o) -> m.Imu:
    q = None
    if o.orientation_covariance[0] != -1.0:
        q = (o.orientation.x, o.orientation.y, o.orientation.z, o.orientation.w)
    return m.Imu(_ns(o.header), _xyz(o.linear_acceleration), _xyz(o.angular_velocity), q)


def _quality_to(msg: m.GpsQuality, fid: str) -> dict:
    sats = [
        {"system": s.system, "prn": int(s.prn), "cn0_dbhz": float(s.cn0_dbhz),
         "elevation_deg": float(s.elevation_deg), "azimuth_deg": float(s.azimuth_deg),
         "used": bool(s.used)}
        for s in msg.satellites
    ]
    return {"header": _header(msg.stamp_ns, fid), "fix_type": int(msg.fix_type),
            "hdop": float(msg.hdop), "vdop": float(msg.vdop), "pdop": float(msg.pdop),
            "num_sats_used": int(msg.num_sats_used), "satellites": sats}


def _quality_from(o) -> m.GpsQuality:
    sats = [m.SatelliteStatus(s.system, s.prn, s.cn0_dbhz, s.elevation_deg, s.azimuth_deg,
                              bool(s.used)) for s in o.satellites]
    return m.GpsQuality(_ns(o.header), o.fix_type, o.hdop, o.vdop, o.pdop, o.num_sats_used, sats)


_RAW_ARRAYS = ("pseudorange_m", "carrier_phase_cycles", "doppler_hz", "cn0_dbhz", "lock_time_s",
               "pseudorange_std_m")


def _raw_to(msg: m.GnssRaw, fid: str) -> dict:
    d = {"header": _header(msg.stamp_ns, fid), "rcv_tow_s": float(msg.rcv_tow_s),
         "week": int(msg.week), "system": bytes(np.asarray(msg.system, np.uint8)),
         "prn": bytes(np.asarray(msg.prn, np.uint8)), "signal": list(msg.signal)}
    for name in _RAW_ARRAYS:
        d[name] = np.asarray(getattr(msg, name), np.float64).tolist()
    return d


def _raw_from(o) -> m.GnssRaw:
    arrays = {name: np.asarray(getattr(o, name), np.float64) for name in _RAW_ARRAYS}
    return m.GnssRaw(_ns(o.header), o.rcv_tow_s, o.week,
                     np.frombuffer(bytes(o.system), np.uint8).copy(),
                     np.frombuffer(bytes(o.prn), np.uint8).copy(), list(o.signal), **arrays)


def _eph_to(msg: m.Ephemeris, fid: str) -> dict:
    from dataclasses import asdict

    d = asdict(msg.ephemeris)  # every field, the CNAV terms included
    d["header"] = _header(msg.stamp_ns, fid)
    return d


def _eph_from(o) -> m.Ephemeris:
    from dataclasses import MISSING, fields

    # recordings written before the CNAV terms existed lack them: their defaults (0) apply
    values = {f.name: getattr(o, f.name) if f.default is MISSING else getattr(o, f.name, f.default)
              for f in fields(GpsEphemeris)}
    return m.Ephemeris(_ns(o.header), GpsEphemeris(**values))


def _truth_to(msg: m.TruthState, fid: str) -> dict:
    return {"header": _header(msg.stamp_ns, fid), "lat_deg": msg.lat_deg, "lon_deg": msg.lon_deg,
            "height_m": msg.height_m, "pos_enu_m": list(msg.pos_enu_m),
            "vel_ned_mps": list(msg.vel_ned_mps), "quat_wxyz_frd2ned": list(msg.quat_wxyz_frd2ned),
            "heading_deg": msg.heading_deg, "walking_heading_deg": msg.walking_heading_deg,
            "floor": int(msg.floor)}


def _truth_from(o) -> m.TruthState:
    return m.TruthState(_ns(o.header), o.lat_deg, o.lon_deg, o.height_m, tuple(o.pos_enu_m),
                        tuple(o.vel_ned_mps), tuple(o.quat_wxyz_frd2ned), o.heading_deg,
                        o.walking_heading_deg, o.floor)


@dataclass(frozen=True)
class MessageKind:
    """How one message dataclass is stored: schema, default frame_id, mapping functions, and the
    fixed CDR layout (``None`` for variable-size types)."""

    cls: type
    schema: str
    frame_id: str
    to_ros: Any
    from_ros: Any
    layout: tuple | None = None  # ((cdr_field, numpy_type, count), ...) after the header


KINDS: dict[type, MessageKind] = {}


def _kind(cls, schema, frame_id, to_ros, from_ros, layout=None):
    KINDS[cls] = MessageKind(cls, schema, frame_id, to_ros, from_ros, layout)


_kind(m.Imu, "sensor_msgs/msg/Imu", "imu", _imu_to, _imu_from,
      (("orientation", "f8", 4), ("orientation_covariance", "f8", 9),
       ("angular_velocity", "f8", 3), ("angular_velocity_covariance", "f8", 9),
       ("linear_acceleration", "f8", 3), ("linear_acceleration_covariance", "f8", 9)))
_kind(m.MagneticField, "sensor_msgs/msg/MagneticField", "imu",
      lambda x, f: {"header": _header(x.stamp_ns, f), "magnetic_field": _v3(x.field_T),
                    "magnetic_field_covariance": [0.0] * 9},
      lambda o: m.MagneticField(_ns(o.header), _xyz(o.magnetic_field)),
      (("magnetic_field", "f8", 3), ("magnetic_field_covariance", "f8", 9)))
_kind(m.Temperature, "sensor_msgs/msg/Temperature", "imu",
      lambda x, f: {"header": _header(x.stamp_ns, f), "temperature": x.temperature_degC,
                    "variance": 0.0},
      lambda o: m.Temperature(_ns(o.header), o.temperature),
      (("temperature", "f8", 1), ("variance", "f8", 1)))
_kind(m.FluidPressure, "sensor_msgs/msg/FluidPressure", "baro",
      lambda x, f: {"header": _header(x.stamp_ns, f), "fluid_pressure": x.pressure_Pa,
                    "variance": 0.0},
      lambda o: m.FluidPressure(_ns(o.header), o.fluid_pressure),
      (("fluid_pressure", "f8", 1), ("variance", "f8", 1)))
_kind(m.NavSatFix, "sensor_msgs/msg/NavSatFix", "gps",
      lambda x, f: {"header": _header(x.stamp_ns, f),
                    "status": {"status": int(x.status), "service": 1},
                    "latitude": x.lat_deg, "longitude": x.lon_deg, "altitude": x.height_m,
                    "position_covariance": list(x.covariance_enu_m2),
                    "position_covariance_type": int(x.covariance_type)},
      lambda o: m.NavSatFix(_ns(o.header), o.latitude, o.longitude, o.altitude, o.status.status,
                            tuple(o.position_covariance), o.position_covariance_type),
      (("status", "i1", 1), ("service", "u2", 1), ("latitude", "f8", 1), ("longitude", "f8", 1),
       ("altitude", "f8", 1), ("position_covariance", "f8", 9),
       ("position_covariance_type", "u1", 1)))
_kind(m.GpsVelocity, "geometry_msgs/msg/TwistStamped", "gps",
      lambda x, f: {"header": _header(x.stamp_ns, f),
                    "twist": {"linear": _v3(x.vel_enu_mps), "angular": _v3((0, 0, 0))}},
      lambda o: m.GpsVelocity(_ns(o.header), _xyz(o.twist.linear)),
      (("linear", "f8", 3), ("angular", "f8", 3)))
_kind(m.NmeaSentence, "nmea_msgs/msg/Sentence", "gps",
      lambda x, f: {"header": _header(x.stamp_ns, f), "sentence": x.sentence},
      lambda o: m.NmeaSentence(_ns(o.header), o.sentence))
_kind(m.GpsQuality, "navscope_msgs/msg/GpsQuality", "gps", _quality_to, _quality_from)
_kind(m.GnssRaw, "navscope_msgs/msg/GnssRaw", "gnss", _raw_to, _raw_from)
_kind(m.Ephemeris, "navscope_msgs/msg/GpsEphemeris", "gnss", _eph_to, _eph_from)
_kind(m.GpsIono, "navscope_msgs/msg/GpsIono", "gnss",
      lambda x, f: {"header": _header(x.stamp_ns, f), "alpha": [float(v) for v in x.alpha],
                    "beta": [float(v) for v in x.beta], "source": x.source},
      lambda o: m.GpsIono(_ns(o.header), tuple(float(v) for v in o.alpha),
                          tuple(float(v) for v in o.beta), o.source))
_kind(m.GnssIf, "navscope_msgs/msg/GnssIf", "gnss",
      lambda x, f: {"header": _header(x.stamp_ns, f), "sample_rate_hz": x.sample_rate_hz,
                    "if_freq_hz": x.if_freq_hz, "format": x.format, "samples": bytes(x.samples)},
      lambda o: m.GnssIf(_ns(o.header), o.sample_rate_hz, o.if_freq_hz, o.format,
                         bytes(o.samples)))
_kind(m.DeviceRaw, "navscope_msgs/msg/DeviceRaw", "device",
      lambda x, f: {"header": _header(x.stamp_ns, f), "data": bytes(x.data)},
      lambda o: m.DeviceRaw(_ns(o.header), bytes(o.data)))
_kind(m.TextEvent, "navscope_msgs/msg/TextEvent", "events",
      lambda x, f: {"header": _header(x.stamp_ns, f), "level": x.level, "text": x.text},
      lambda o: m.TextEvent(_ns(o.header), o.level, o.text))
_TRUTH_GNSS = ("range_m", "doppler_sat_hz", "doppler_user_hz", "doppler_rx_clock_hz",
               "code_phase_chips", "cn0_dbhz")
_kind(m.TruthGnss, "navscope_msgs/msg/TruthGnss", "truth",
      lambda x, f: {"header": _header(x.stamp_ns, f), "prn": bytes(np.asarray(x.prn, np.uint8)),
                    **{k: np.asarray(getattr(x, k), np.float64).tolist() for k in _TRUTH_GNSS}},
      lambda o: m.TruthGnss(_ns(o.header), np.frombuffer(bytes(o.prn), np.uint8).copy(),
                            **{k: np.asarray(getattr(o, k), np.float64) for k in _TRUTH_GNSS}))
_kind(m.TruthState, "navscope_msgs/msg/TruthState", "truth", _truth_to, _truth_from,
      (("lat_deg", "f8", 1), ("lon_deg", "f8", 1), ("height_m", "f8", 1), ("pos_enu_m", "f8", 3),
       ("vel_ned_mps", "f8", 3), ("quat_wxyz_frd2ned", "f8", 4), ("heading_deg", "f8", 1),
       ("walking_heading_deg", "f8", 1), ("floor", "i4", 1)))

KIND_BY_SCHEMA = {k.schema: k for k in KINDS.values()}


@cache
def encoder(schema: str):
    return serialize_dynamic(schema, definition(schema))[schema]


@cache
def decoder_for(schema: str, schema_text: str):
    return generate_dynamic(schema, schema_text)[schema]


def encode(msg, frame_id: str | None = None) -> bytes:
    """CDR bytes of one message (per-message path)."""
    kind = KINDS[type(msg)]
    return encoder(kind.schema)(kind.to_ros(msg, frame_id or kind.frame_id))


def decode(schema: str, data: bytes, schema_text: str | None = None):
    """Message dataclass from CDR bytes (per-message path).

    Variable-size navscope types written with navscope's own definition go through a direct
    decoder (:data:`_FAST`, same result and same failures as ``mcap_ros2``'s, 2-10x faster);
    any other definition text (older or foreign writers) or big-endian data through
    ``mcap_ros2``'s dynamic decoder."""
    kind = KIND_BY_SCHEMA[schema]
    fast = _FAST.get(schema)
    if (fast is not None and len(data) >= 4 and data[1] & 1
            and (not schema_text or schema_text == _definition_text(schema))):
        return fast(data)
    return kind.from_ros(decoder_for(schema, schema_text or definition(schema))(data))


@cache
def _definition_text(schema: str) -> str:
    return definition(schema)


# ------------------------------------------------------------- direct decoders, variable types
# They follow mcap_ros2's CdrReader exactly (little-endian only): primitives aligned to their
# size relative to byte 4; a string is a uint32 length (NUL included; 0 or 1 = empty) and UTF-8
# bytes; a uint8[] is a slice that may come out short at the end of the data (no error, as in
# mcap_ros2); reading any other value past the end raises; trailing bytes are ignored.

_U8 = struct.Struct("<B").unpack_from
_U16 = struct.Struct("<H").unpack_from
_U32 = struct.Struct("<I").unpack_from
_F64 = struct.Struct("<d").unpack_from
_F64X3 = struct.Struct("<ddd").unpack_from
_STAMP = struct.Struct("<iI").unpack_from


def _align(off: int, size: int) -> int:
    return off + (-(off - 4)) % size


def _string(data: bytes, off: int) -> tuple[str, int]:
    off = _align(off, 4)
    n = _U32(data, off)[0]
    off += 4
    if n <= 1:
        return "", off + n
    return data[off:off + n - 1].decode("utf-8"), off + n


def _u8_seq(data: bytes, off: int) -> tuple[bytes, int]:
    off = _align(off, 4)
    n = _U32(data, off)[0]
    off += 4
    return data[off:off + n], off + n


def _f64_seq(data: bytes, off: int) -> tuple[np.ndarray, int]:
    off = _align(off, 4)
    n = _U32(data, off)[0]
    off += 4
    if n == 0:
        return np.empty(0, np.float64), off
    off = _align(off, 8)
    return np.frombuffer(data, "<f8", n, off).astype(np.float64), off + 8 * n


def _f64(data: bytes, off: int) -> tuple[float, int]:
    off = _align(off, 8)
    return _F64(data, off)[0], off + 8


def _header_ns(data: bytes) -> tuple[int, int]:
    """Device time (ns) and the offset after ``std_msgs/Header`` (frame_id read and checked)."""
    sec, nanosec = _STAMP(data, 4)
    _, off = _string(data, 12)
    return sec * 1_000_000_000 + nanosec, off


def _fast_raw(data: bytes) -> m.GnssRaw:
    stamp, off = _header_ns(data)
    tow, off = _f64(data, off)
    off = _align(off, 2)
    week = _U16(data, off)[0]
    system, off = _u8_seq(data, off + 2)
    prn, off = _u8_seq(data, off)
    off = _align(off, 4)
    count = _U32(data, off)[0]
    off += 4
    signal = []
    for _ in range(count):  # _string inlined
        off += (4 - off) % 4
        n = _U32(data, off)[0]
        off += 4
        signal.append("" if n <= 1 else data[off:off + n - 1].decode("utf-8"))
        off += n
    arrays = {}
    for name in _RAW_ARRAYS:
        arrays[name], off = _f64_seq(data, off)
    return m.GnssRaw(stamp, tow, week, np.frombuffer(system, np.uint8).copy(),
                     np.frombuffer(prn, np.uint8).copy(), signal, **arrays)


def _fast_quality(data: bytes) -> m.GpsQuality:
    stamp, off = _header_ns(data)
    fix_type = _U8(data, off)[0]
    off = _align(off + 1, 8)
    hdop, vdop, pdop = _F64X3(data, off)
    num_used = _U8(data, off + 24)[0]
    off = _align(off + 25, 4)
    count = _U32(data, off)[0]
    off += 4
    sats = []
    status = m.SatelliteStatus
    for _ in range(count):  # _string and _align inlined: this loop dominates the type
        off += (4 - off) % 4
        n = _U32(data, off)[0]
        off += 4
        if n <= 1:
            system = ""
        else:
            system = data[off:off + n - 1].decode("utf-8")
        off += n
        prn = _U8(data, off)[0]
        off += 1
        off += (4 - off) % 8
        cn0, elev, azim = _F64X3(data, off)
        used = _U8(data, off + 24)[0] != 0
        off += 25
        sats.append(status(system, prn, cn0, elev, azim, used))
    return m.GpsQuality(stamp, fix_type, hdop, vdop, pdop, num_used, sats)


def _fast_truth_gnss(data: bytes) -> m.TruthGnss:
    stamp, off = _header_ns(data)
    prn, off = _u8_seq(data, off)
    arrays = {}
    for name in _TRUTH_GNSS:
        arrays[name], off = _f64_seq(data, off)
    return m.TruthGnss(stamp, np.frombuffer(prn, np.uint8).copy(), **arrays)


def _fast_text(data: bytes) -> m.TextEvent:
    stamp, off = _header_ns(data)
    level, off = _string(data, off)
    text, _ = _string(data, off)
    return m.TextEvent(stamp, level, text)


def _fast_nmea(data: bytes) -> m.NmeaSentence:
    stamp, off = _header_ns(data)
    return m.NmeaSentence(stamp, _string(data, off)[0])


def _fast_if(data: bytes) -> m.GnssIf:
    stamp, off = _header_ns(data)
    rate, off = _f64(data, off)
    if_hz, off = _f64(data, off)
    fmt, off = _string(data, off)
    return m.GnssIf(stamp, rate, if_hz, fmt, bytes(_u8_seq(data, off)[0]))


def _fast_device(data: bytes) -> m.DeviceRaw:
    stamp, off = _header_ns(data)
    return m.DeviceRaw(stamp, bytes(_u8_seq(data, off)[0]))


_FAST = {KINDS[m.GnssRaw].schema: _fast_raw, KINDS[m.GpsQuality].schema: _fast_quality,
         KINDS[m.TruthGnss].schema: _fast_truth_gnss, KINDS[m.TextEvent].schema: _fast_text,
         KINDS[m.NmeaSentence].schema: _fast_nmea, KINDS[m.GnssIf].schema: _fast_if,
         KINDS[m.DeviceRaw].schema: _fast_device}


def stamp_ns_of(data: bytes) -> int:
    """Device time of any navscope/ROS message: every type starts with a ``std_msgs/Header``."""
    sec = int.from_bytes(data[4:8], "little", signed=True)
    return sec * 1_000_000_000 + int.from_bytes(data[8:12], "little")


# --------------------------------------------------------------------------- bulk fixed layouts

@cache
def record_dtype(schema: str, frame_id_len: int) -> np.dtype:
    """Structured dtype of one CDR record of a fixed-layout type with ``frame_id`` of
    ``frame_id_len`` characters (without the terminating NUL)."""
    kind = KIND_BY_SCHEMA[schema]
    names, formats, offsets = ["encap", "sec", "nanosec", "frame_len", "frame_id"], \
        ["V4", "<i4", "<u4", "<u4", f"V{frame_id_len + 1}"], [0, 4, 8, 12, 16]
    pos = 12 + frame_id_len + 1  # payload offset after the string
    for name, typ, count in kind.layout:
        size = np.dtype(typ).itemsize
        pos = (pos + size - 1) // size * size
        names.append(name)
        formats.append((f"<{typ}", (count,)) if count > 1 else f"<{typ}")
        offsets.append(pos + 4)
        pos += size * count
    return np.dtype({"names": names, "formats": formats, "offsets": offsets,
                     "itemsize": pos + 4})


def _columns_to_records(kind: MessageKind, cols: dict, frame_id: str) -> np.ndarray:
    n = len(cols["stamp_ns"])
    rec = np.zeros(n, record_dtype(kind.schema, len(frame_id)))
    rec["encap"] = np.frombuffer(ENCAPSULATION, "V4")[0]
    stamp = np.asarray(cols["stamp_ns"], np.int64)
    rec["sec"], rec["nanosec"] = np.divmod(stamp, 1_000_000_000)
    rec["frame_len"] = len(frame_id) + 1
    rec["frame_id"] = np.frombuffer(frame_id.encode() + b"\0", f"V{len(frame_id) + 1}")[0]
    for cdr_name, column in BULK_MAP[kind.cls]:
        rec[cdr_name] = column.to_cdr(cols)
    return rec


def encode_columns(cls: type, cols: dict, frame_id: str | None = None) -> list[bytes]:
    """CDR bytes of every row of ``cols`` (bulk path; same bytes as :func:`encode`)."""
    kind = KINDS[cls]
    rec = _columns_to_records(kind, cols, frame_id or kind.frame_id)
    raw = rec.tobytes()
    size = rec.dtype.itemsize
    return [raw[i:i + size] for i in range(0, len(raw), size)]


def decode_records(schema: str, blob: bytes, count: int) -> dict:
    """Columns of ``count`` same-size records concatenated in ``blob`` (bulk path)."""
    kind = KIND_BY_SCHEMA[schema]
    if count == 0:
        return empty_columns(kind.cls)
    size = len(blob) // count
    if size < 16 or size * count != len(blob):
        raise ValueError(f"{schema}: {len(blob)} bytes are not {count} same-size CDR records")
    # frame_id lengths may differ between records of the same size (alignment padding absorbs
    # up to 7 characters), which moves the payload: decode each frame_id length on its own
    lens = np.ndarray((count,), "<u4", blob, 12, (size,))
    if np.any(lens != lens[0]):
        groups = [np.flatnonzero(lens == n) for n in np.unique(lens)]
        rows = np.frombuffer(blob, np.uint8).reshape(count, size)
        parts = [(idx, decode_records(schema, rows[idx].tobytes(), len(idx))) for idx in groups]
        out = {}
        for name, col in parts[0][1].items():
            out[name] = np.empty((count,) + col.shape[1:], col.dtype)
        for idx, cols in parts:
            for name, col in cols.items():
                out[name][idx] = col
        return out
    frame_len = int(lens[0]) - 1
    if not 0 <= frame_len <= size - 17 or record_dtype(schema, frame_len).itemsize != size:
        raise ValueError(f"{schema}: corrupt CDR record (frame_id length {frame_len} does not "
                         f"fit a {size}-byte record)")
    rec = np.frombuffer(blob, record_dtype(schema, frame_len), count)
    out = {"stamp_ns": rec["sec"].astype(np.int64) * 1_000_000_000 + rec["nanosec"]}
    for cdr_name, column in BULK_MAP[kind.cls]:
        column.from_cdr(out, rec[cdr_name], rec)
    return out


def empty_columns(cls: type) -> dict:
    out = {"stamp_ns": np.zeros(0, np.int64)}
    for _, column in BULK_MAP[cls]:
        column.from_cdr(out, None, None)
    return out


@dataclass(frozen=True)
class _Col:
    """One column of a bulk table: the dataclass field it holds and its CDR field."""

    name: str
    width: int = 1
    dtype: str = "f8"

    def to_cdr(self, cols):
        return np.asarray(cols[self.name], self.dtype)

    def from_cdr(self, out, values, rec):
        if values is None:
            shape = (0, self.width) if self.width > 1 else (0,)
            out[self.name] = np.zeros(shape, self.dtype)
        else:
            out[self.name] = np.array(values, self.dtype)


class _Orientation(_Col):
    def to_cdr(self, cols):
        q = np.asarray(cols.get(self.name, np.full((len(cols["stamp_ns"]), 4), NAN)), float)
        q = q.copy()
        q[np.isnan(q).any(axis=1)] = (0.0, 0.0, 0.0, 1.0)
        return q

    def from_cdr(self, out, values, rec):
        super().from_cdr(out, values, rec)
        if rec is not None:
            out[self.name][rec["orientation_covariance"][:, 0] == -1.0] = NAN


class _OrientationCov(_Col):
    def to_cdr(self, cols):
        q = np.asarray(cols.get("orientation_xyzw", np.full((len(cols["stamp_ns"]), 4), NAN)))
        cov = np.zeros((len(q), 9))
        cov[np.isnan(q).any(axis=1), 0] = -1.0
        return cov

    def from_cdr(self, out, values, rec):
        pass


class _Zeros(_Col):
    def to_cdr(self, cols):
        return np.zeros((len(cols["stamp_ns"]), self.width) if self.width > 1
                        else len(cols["stamp_ns"]), self.dtype)

    def from_cdr(self, out, values, rec):
        pass


class _Const(_Zeros):
    """A CDR field always written as 1 (NavSatStatus.service = GPS)."""

    def to_cdr(self, cols):
        return np.full(len(cols["stamp_ns"]), 1, self.dtype)


def _col(name, width=1, dtype="f8"):
    return _Col(name, width, dtype)


BULK_MAP = {
    m.Imu: (("orientation", _Orientation("orientation_xyzw", 4)),
            ("orientation_covariance", _OrientationCov("orientation_covariance", 9)),
            ("angular_velocity", _col("gyro_radps", 3)),
            ("angular_velocity_covariance", _Zeros("_", 9)),
            ("linear_acceleration", _col("accel_mps2", 3)),
            ("linear_acceleration_covariance", _Zeros("_", 9))),
    m.MagneticField: (("magnetic_field", _col("field_T", 3)),
                      ("magnetic_field_covariance", _Zeros("_", 9))),
    m.Temperature: (("temperature", _col("temperature_degC")), ("variance", _Zeros("_"))),
    m.FluidPressure: (("fluid_pressure", _col("pressure_Pa")), ("variance", _Zeros("_"))),
    m.NavSatFix: (("status", _col("status", 1, "i1")), ("service", _Const("_", 1, "u2")),
                  ("latitude", _col("lat_deg")), ("longitude", _col("lon_deg")),
                  ("altitude", _col("height_m")), ("position_covariance",
                                                   _col("covariance_enu_m2", 9)),
                  ("position_covariance_type", _col("covariance_type", 1, "u1"))),
    m.GpsVelocity: (("linear", _col("vel_enu_mps", 3)), ("angular", _Zeros("_", 3))),
    m.TruthState: tuple((name, _col(name, count, "i4" if typ == "i4" else "f8"))
                        for name, typ, count in KINDS[m.TruthState].layout),
}


def messages_to_columns(msgs: list) -> dict:
    """Columns (dict of arrays) of a list of fixed-layout messages of one type."""
    cls = type(msgs[0])
    cols: dict[str, Any] = {"stamp_ns": np.array([x.stamp_ns for x in msgs], np.int64)}
    for _, column in BULK_MAP[cls]:
        if column.name == "_" or isinstance(column, _OrientationCov):
            continue
        values = [getattr(x, column.name) for x in msgs]
        if column.name == "orientation_xyzw":
            values = [(NAN,) * 4 if v is None else v for v in values]
        cols[column.name] = np.array(values, column.dtype)
    return cols


def columns_to_messages(cls: type, cols: dict) -> list:
    """Dataclass messages from bulk columns (inverse of :func:`messages_to_columns`)."""
    names = [c.name for _, c in BULK_MAP[cls] if c.name != "_"
             and not isinstance(c, _OrientationCov)]
    out = []
    for i in range(len(cols["stamp_ns"])):
        kw = {}
        for name in names:
            v = cols[name][i]
            v = tuple(float(x) for x in v) if np.ndim(v) else v.item()
            if name == "orientation_xyzw" and np.isnan(v).any():
                v = None
            kw[name] = v
        out.append(cls(stamp_ns=int(cols["stamp_ns"][i]), **kw))
    return out
