"""u-blox UBX: mixed NMEA/UBX/RTCM3 stream parser, decoding to typed messages (pyubx2), GPS LNAV
ephemeris from RXM-SFRBX, and encoders for simulated receivers.

Decoded (via pyubx2): NAV-PVT -> NavSatFix (ellipsoidal height, covariance diag hAcc², hAcc²,
vAcc²) / GpsVelocity (ENU m/s) / GpsQuality (NAV-DOP and NAV-SAT of the same iTOW joined);
RXM-RAWX -> GnssRaw (UTC stamp from week/rcvTow with the leap-second table of
``estimators.gnss.time``; invalid pseudorange/phase -> NaN); RXM-SFRBX GPS L1 C/A subframes 1-3 ->
GpsEphemeris (IS-GPS-200 scale factors, semicircles -> radians, 10-bit week resolved to the full
week nearest the receiver's week); RXM-SFRBX GPS L2C/L5 CNAV messages 10, 11, 30-37 (CRC-24Q
checked) -> GpsEphemeris via :mod:`recorders.gps_cnav`; Klobuchar α/β (LNAV subframe 4 page 18,
CNAV message type 30) -> GpsIono when they change. NMEA sentences of the stream go to
:mod:`recorders.nmea`.

Framing: ``B5 62 class id len(u16 LE) payload ckA ckB`` (8-bit Fletcher over class..payload).
"""

from __future__ import annotations

import datetime as dt
import math
import re
import struct
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
from pyubx2 import UBXReader

from estimators.gnss.ephemeris import GpsEphemeris
from estimators.gnss.time import gps_to_utc_ns, utc_ns_to_gps
from recorders import nmea
from recorders.gps_cnav import CNAV_SIGNALS, CnavAssembler, crc24q
from recorders.messages import (
    FIX_GBAS,
    FIX_GPS,
    FIX_NONE,
    FIX_SBAS,
    Ephemeris,
    GnssRaw,
    GpsIono,
    GpsQuality,
    GpsVelocity,
    NavSatFix,
    SatelliteStatus,
)

SYNC1, SYNC2 = 0xB5, 0x62
MAX_UBX_PAYLOAD = 8192  # RXM-RAWX with 255 measurements is 8176 bytes
GPS_PI = 3.1415926535898  # IS-GPS-200 value of pi for semicircle conversion

CLS_NAV, CLS_RXM = 0x01, 0x02
NAV_PVT, NAV_DOP, NAV_SAT = 0x07, 0x04, 0x35
RXM_RAWX, RXM_SFRBX = 0x15, 0x13

GNSS_LETTER = {0: "G", 1: "S", 2: "E", 3: "C", 4: "M", 5: "J", 6: "R", 7: "I"}
# (gnssId, sigId) -> RINEX 3 observation code (u-blox interface description, "Signal identifiers")
SIGNAL_CODE = {
    (0, 0): "1C", (0, 3): "2L", (0, 4): "2S", (0, 6): "5I", (0, 7): "5Q",
    (1, 0): "1C",
    (2, 0): "1C", (2, 1): "1B", (2, 3): "5I", (2, 4): "5Q", (2, 5): "7I", (2, 6): "7Q",
    (2, 8): "6B", (2, 9): "6C", (2, 10): "6A",
    (3, 0): "2I", (3, 1): "2I", (3, 2): "7I", (3, 3): "7I", (3, 4): "6I", (3, 10): "6I",
    (3, 5): "1P", (3, 6): "1D", (3, 7): "5P", (3, 8): "5D",
    (5, 0): "1C", (5, 1): "1Z", (5, 4): "2S", (5, 5): "2L", (5, 8): "5I", (5, 9): "5Q",
    (5, 12): "1L", (5, 13): "1S",
    (6, 0): "1C", (6, 2): "2C",
    (7, 0): "5A",
}
URA_M = (2.4, 3.4, 4.85, 6.85, 9.65, 13.65, 24.0, 48.0, 96.0, 192.0, 384.0, 768.0, 1536.0,
         3072.0, 6144.0, 6144.0)


def ubx_checksum(body: bytes) -> tuple[int, int]:
    """8-bit Fletcher checksum (ckA, ckB) over class, id, length and payload."""
    b = np.frombuffer(body, dtype=np.uint8).astype(np.int64)
    n = len(b)
    ck_a = int(b.sum()) & 0xFF
    ck_b = int(np.dot(b, np.arange(n, 0, -1, dtype=np.int64))) & 0xFF
    return ck_a, ck_b


def build_ubx(cls: int, msg_id: int, payload: bytes = b"") -> bytes:
    """Complete UBX frame."""
    body = struct.pack("<BBH", cls, msg_id, len(payload)) + payload
    a, b = ubx_checksum(body)
    return bytes((SYNC1, SYNC2)) + body + bytes((a, b))


@dataclass(frozen=True)
class UbxFrame:
    cls: int
    msg_id: int
    payload: bytes

    @property
    def raw(self) -> bytes:
        return build_ubx(self.cls, self.msg_id, self.payload)


@dataclass(frozen=True)
class Rtcm3Frame:
    raw: bytes

    @property
    def message_type(self) -> int:
        return (self.raw[3] << 4) | (self.raw[4] >> 4) if len(self.raw) > 4 else 0


@dataclass
class StreamStats:
    """Counters of :class:`MixedStreamParser`."""

    ubx: int = 0
    nmea: int = 0
    rtcm3: int = 0
    bad_checksum: int = 0  # UBX frames whose Fletcher checksum failed
    bad_header: int = 0  # 0xB5 not followed by 0x62, or an impossible length
    truncated: int = 0  # incomplete frame/sentence at end of stream
    nmea_bad_checksum: int = 0
    garbage_bytes: int = 0
    decode_errors: int = 0  # frames with valid checksum that pyubx2 could not decode
    cnav_bad_crc: int = 0  # GPS CNAV messages (RXM-SFRBX L2C/L5) whose CRC-24Q failed
    by_type: dict[str, int] = field(default_factory=dict)


_START = re.compile(rb"[\xb5$\xd3]")


class MixedStreamParser:
    """Incremental parser of a byte stream mixing UBX frames, NMEA sentences and RTCM3 frames.

    ``feed(bytes)`` returns a list of :class:`UbxFrame`, NMEA ``str`` and :class:`Rtcm3Frame`.
    On any failure (bad checksum, bad header) only the first byte of the candidate is dropped,
    so a good frame hidden after a false sync byte is still found. Never raises.
    """

    def __init__(self, max_payload: int = MAX_UBX_PAYLOAD):
        self.max_payload = max_payload
        self.stats = StreamStats()
        self._nmea = nmea.NmeaLineParser()
        self._buf = bytearray()

    def feed(self, data: bytes) -> list:
        self._buf += data
        return self._parse(final=False)

    def finish(self) -> list:
        return self._parse(final=True)

    def _drop(self, n: int) -> None:
        del self._buf[:n]
        self.stats.garbage_bytes += n

    def _parse(self, final: bool) -> list:
        out: list = []
        buf = self._buf
        while buf:
            m = _START.search(buf)
            if m is None:
                self._drop(len(buf))
                break
            if m.start():
                self._drop(m.start())
            c = buf[0]
            if c == SYNC1:
                res = self._try_ubx(final)
            elif c == 0x24:
                res = self._try_nmea(final)
            else:
                res = self._try_rtcm(final)
            if res is None:  # need more data
                break
            if res is False:
                self._drop(1)
                continue
            frame, n = res
            del buf[:n]
            out.append(frame)
        return out

    def _incomplete(self, final: bool):
        if final:
            self.stats.truncated += 1
            return False
        return None

    def _try_ubx(self, final: bool):
        buf = self._buf
        if len(buf) < 2:
            return self._incomplete(final)
        if buf[1] != SYNC2:
            self.stats.bad_header += 1
            return False
        if len(buf) < 6:
            return self._incomplete(final)
        n = buf[4] | (buf[5] << 8)
        if n > self.max_payload:
            self.stats.bad_header += 1
            return False
        if len(buf) < 8 + n:
            return self._incomplete(final)
        a, b = ubx_checksum(bytes(buf[2 : 6 + n]))
        if a != buf[6 + n] or b != buf[7 + n]:
            self.stats.bad_checksum += 1
            return False
        self.stats.ubx += 1
        return UbxFrame(buf[2], buf[3], bytes(buf[6 : 6 + n])), 8 + n

    def _try_nmea(self, final: bool):
        buf = self._buf
        limit = nmea.MAX_SENTENCE + 2
        nl = buf.find(b"\n", 0, limit)
        if nl < 0:
            if len(buf) < limit and not final:
                return None
            if final and len(buf) < limit and all(32 <= x < 127 for x in buf):
                self.stats.truncated += 1
            return False
        raw = bytes(buf[:nl]).rstrip(b"\r")
        if any(x < 32 or x > 126 for x in raw):
            return False
        line = raw.decode("ascii")
        ok = nmea.check_sentence(line)
        if ok is False:
            self.stats.nmea_bad_checksum += 1
            return False
        if ok is None or len(line) < 7:
            return False
        self.stats.nmea += 1
        return line, nl + 1

    def _try_rtcm(self, final: bool):
        buf = self._buf
        if len(buf) < 3:
            return self._incomplete(final)
        if buf[1] & 0xFC:
            return False
        n = ((buf[1] & 0x03) << 8) | buf[2]
        if len(buf) < n + 6:
            return self._incomplete(final)
        frame = bytes(buf[: n + 6])
        if crc24q(frame[:-3]) != int.from_bytes(frame[-3:], "big"):
            return False
        self.stats.rtcm3 += 1
        return Rtcm3Frame(frame), n + 6


# --------------------------------------------------------------------------------------------
# GPS LNAV subframes


def _bits(data: int, total: int, start: int, n: int, signed: bool = False) -> int:
    v = (data >> (total - start - n)) & ((1 << n) - 1)
    if signed and v >> (n - 1):
        v -= 1 << n
    return v


def lnav_data_bits(words: list[int]) -> int | None:
    """240-bit integer of the ten 24-bit data fields of an RXM-SFRBX GPS L1 C/A subframe (bits
    29..6 of each u-blox word); upright polarity; None if the TLM preamble 0x8B is absent."""
    if len(words) < 10:
        return None
    data = [(w >> 6) & 0xFFFFFF for w in words[:10]]
    pre = data[0] >> 16
    if pre == 0x74:  # inverted polarity
        data = [d ^ 0xFFFFFF for d in data]
    elif pre != 0x8B:
        return None
    out = 0
    for d in data:
        out = (out << 24) | d
    return out


def lnav_subframe_id(bits240: int) -> int:
    return _bits(bits240, 240, 43, 3)


def lnav_tow_s(bits240: int) -> int:
    """Time of week of the *next* subframe start (HOW TOW count x 6 s)."""
    return _bits(bits240, 240, 24, 17) * 6


def decode_lnav_subframe(bits240: int) -> dict:
    """Fields of subframe 1, 2 or 3 in SI units (IS-GPS-200 Table 20-I/20-III)."""
    b = bits240
    sid = lnav_subframe_id(b)
    out: dict = {"id": sid, "tow_s": lnav_tow_s(b)}

    def u(start: int, n: int) -> int:
        return _bits(b, 240, start, n)

    def s(start: int, n: int) -> int:
        return _bits(b, 240, start, n, True)

    if sid == 1:
        out["week10"] = u(48, 10)
        out["ura_index"] = u(60, 4)
        out["health"] = u(64, 6)
        iodc_msb = u(70, 2)
        tgd = s(160, 8)
        out["tgd_s"] = 0.0 if tgd == -128 else tgd * 2.0**-31
        out["iodc"] = (iodc_msb << 8) | u(168, 8)
        out["toc_s"] = u(176, 16) * 16.0
        out["af2_sps2"] = s(192, 8) * 2.0**-55
        out["af1_sps"] = s(200, 16) * 2.0**-43
        out["af0_s"] = s(216, 22) * 2.0**-31
    elif sid == 2:
        out["iode"] = u(48, 8)
        out["crs_m"] = s(56, 16) * 2.0**-5
        out["delta_n_radps"] = s(72, 16) * 2.0**-43 * GPS_PI
        out["m0_rad"] = s(88, 32) * 2.0**-31 * GPS_PI
        out["cuc_rad"] = s(120, 16) * 2.0**-29
        out["e"] = u(136, 32) * 2.0**-33
        out["cus_rad"] = s(168, 16) * 2.0**-29
        out["sqrt_a_sqrtm"] = u(184, 32) * 2.0**-19
        out["toe_s"] = u(216, 16) * 16.0
        out["fit_flag"] = u(232, 1)
    elif sid == 3:
        out["cic_rad"] = s(48, 16) * 2.0**-29
        out["omega0_rad"] = s(64, 32) * 2.0**-31 * GPS_PI
        out["cis_rad"] = s(96, 16) * 2.0**-29
        out["i0_rad"] = s(112, 32) * 2.0**-31 * GPS_PI
        out["crc_m"] = s(144, 16) * 2.0**-5
        out["omega_rad"] = s(160, 32) * 2.0**-31 * GPS_PI
        out["omegadot_radps"] = s(192, 24) * 2.0**-43 * GPS_PI
        out["iode"] = u(216, 8)
        out["idot_radps"] = s(224, 14) * 2.0**-43 * GPS_PI
    return out


LNAV_IONO_SVID = 56  # subframe 4 page 18: ionospheric and UTC data
_IONO_ALPHA_EXP = (-30, -27, -24, -24)
_IONO_BETA_EXP = (11, 14, 16, 16)


def decode_lnav_iono(bits240: int) -> tuple[tuple, tuple] | None:
    """Klobuchar (α0..α3 in s, s/sc, s/sc², s/sc³; β0..β3 in s, s/sc, ...) of subframe 4 page 18
    (SV ID 56; IS-GPS-200 Fig. 20-1 sheet 8, Table 20-X), else None."""
    if lnav_subframe_id(bits240) != 4 or _bits(bits240, 240, 50, 6) != LNAV_IONO_SVID:
        return None
    alpha = tuple(_bits(bits240, 240, 56 + 8 * k, 8, True) * 2.0**e
                  for k, e in enumerate(_IONO_ALPHA_EXP))
    beta = tuple(_bits(bits240, 240, 88 + 8 * k, 8, True) * 2.0**e
                 for k, e in enumerate(_IONO_BETA_EXP))
    return alpha, beta


def resolve_week(week10: int, ref_week: int | None, default_epoch: int = 2048) -> int:
    """Full GPS week from a 10-bit week: the one nearest ``ref_week`` (the receiver's full week),
    or ``default_epoch + week10`` (the April 2019 roll-over era) if unknown."""
    if ref_week is None:
        return default_epoch + week10
    base = ref_week - ((ref_week - week10) % 1024)
    return base + 1024 if ref_week - base > 512 else base


def assemble_ephemeris(prn: int, sf1: dict, sf2: dict, sf3: dict,
                       ref_week: int | None = None) -> GpsEphemeris | None:
    """GpsEphemeris from decoded subframes 1-3 of one satellite, or None if their issue of data
    does not match (IODC low 8 bits == IODE of subframes 2 and 3)."""
    if not (sf2["iode"] == sf3["iode"] == (sf1["iodc"] & 0xFF)):
        return None
    week = resolve_week(sf1["week10"], ref_week)
    tx_tow = sf1["tow_s"] - 6
    toe = sf2["toe_s"]
    if toe - tx_tow > 302400:
        week_toe = week - 1
    elif toe - tx_tow < -302400:
        week_toe = week + 1
    else:
        week_toe = week
    fit = 4.0 if sf2["fit_flag"] == 0 else 6.0
    return GpsEphemeris(
        prn=prn, week=week_toe, toe_s=toe, toc_s=sf1["toc_s"], af0_s=sf1["af0_s"],
        af1_sps=sf1["af1_sps"], af2_sps2=sf1["af2_sps2"], tgd_s=sf1["tgd_s"],
        sqrt_a_sqrtm=sf2["sqrt_a_sqrtm"], e=sf2["e"], i0_rad=sf3["i0_rad"],
        omega0_rad=sf3["omega0_rad"], omega_rad=sf3["omega_rad"], m0_rad=sf2["m0_rad"],
        delta_n_radps=sf2["delta_n_radps"], idot_radps=sf3["idot_radps"],
        omegadot_radps=sf3["omegadot_radps"], cuc_rad=sf2["cuc_rad"], cus_rad=sf2["cus_rad"],
        crc_m=sf3["crc_m"], crs_m=sf2["crs_m"], cic_rad=sf3["cic_rad"], cis_rad=sf3["cis_rad"],
        iode=sf2["iode"], iodc=sf1["iodc"], health=sf1["health"],
        ura_m=URA_M[sf1["ura_index"]], fit_interval_h=fit)


def _put(acc: int, value: int, start: int, n: int) -> int:
    return acc | ((value & ((1 << n) - 1)) << (240 - start - n))


def encode_lnav_subframes(eph: GpsEphemeris, tow_s: int) -> list[list[int]]:
    """Three RXM-SFRBX word lists (10 u-blox words each, parity bits zero) of subframes 1-3;
    ``tow_s``: GPS time of week of the start of subframe 1 (multiple of 6)."""
    out = []
    ura = min(range(16), key=lambda i: abs(URA_M[i] - eph.ura_m))
    for sid in (1, 2, 3):
        b = _put(0, 0x8B, 0, 8)
        tow_next = (tow_s // 6 + sid) % 100800
        b = _put(b, tow_next, 24, 17)
        b = _put(b, sid, 43, 3)
        if sid == 1:
            b = _put(b, eph.week % 1024, 48, 10)
            b = _put(b, ura, 60, 4)
            b = _put(b, eph.health, 64, 6)
            b = _put(b, eph.iodc >> 8, 70, 2)
            b = _put(b, round(eph.tgd_s / 2.0**-31), 160, 8)
            b = _put(b, eph.iodc & 0xFF, 168, 8)
            b = _put(b, round(eph.toc_s / 16.0), 176, 16)
            b = _put(b, round(eph.af2_sps2 / 2.0**-55), 192, 8)
            b = _put(b, round(eph.af1_sps / 2.0**-43), 200, 16)
            b = _put(b, round(eph.af0_s / 2.0**-31), 216, 22)
        elif sid == 2:
            b = _put(b, eph.iode, 48, 8)
            b = _put(b, round(eph.crs_m / 2.0**-5), 56, 16)
            b = _put(b, round(eph.delta_n_radps / GPS_PI / 2.0**-43), 72, 16)
            b = _put(b, round(eph.m0_rad / GPS_PI / 2.0**-31), 88, 32)
            b = _put(b, round(eph.cuc_rad / 2.0**-29), 120, 16)
            b = _put(b, round(eph.e / 2.0**-33), 136, 32)
            b = _put(b, round(eph.cus_rad / 2.0**-29), 168, 16)
            b = _put(b, round(eph.sqrt_a_sqrtm / 2.0**-19), 184, 32)
            b = _put(b, round(eph.toe_s / 16.0), 216, 16)
            b = _put(b, 0 if eph.fit_interval_h <= 4.0 else 1, 232, 1)
        else:
            b = _put(b, round(eph.cic_rad / 2.0**-29), 48, 16)
            b = _put(b, round(eph.omega0_rad / GPS_PI / 2.0**-31), 64, 32)
            b = _put(b, round(eph.cis_rad / 2.0**-29), 96, 16)
            b = _put(b, round(eph.i0_rad / GPS_PI / 2.0**-31), 112, 32)
            b = _put(b, round(eph.crc_m / 2.0**-5), 144, 16)
            b = _put(b, round(eph.omega_rad / GPS_PI / 2.0**-31), 160, 32)
            b = _put(b, round(eph.omegadot_radps / GPS_PI / 2.0**-43), 192, 24)
            b = _put(b, eph.iode, 216, 8)
            b = _put(b, round(eph.idot_radps / GPS_PI / 2.0**-43), 224, 14)
        out.append([((b >> (24 * (9 - k))) & 0xFFFFFF) << 6 for k in range(10)])
    return out


def encode_lnav_iono_page(alpha, beta, tow_s: int) -> list[int]:
    """RXM-SFRBX words (parity zero) of subframe 4 page 18 carrying Klobuchar ``alpha``/``beta``
    (UTC terms zero); ``tow_s``: GPS time of week of the subframe's start (multiple of 6)."""
    b = _put(0, 0x8B, 0, 8)
    b = _put(b, (tow_s // 6 + 1) % 100800, 24, 17)
    b = _put(b, 4, 43, 3)
    b = _put(b, 1, 48, 2)  # data ID
    b = _put(b, LNAV_IONO_SVID, 50, 6)
    for k, (v, e) in enumerate(zip(alpha, _IONO_ALPHA_EXP, strict=True)):
        b = _put(b, round(v / 2.0**e), 56 + 8 * k, 8)
    for k, (v, e) in enumerate(zip(beta, _IONO_BETA_EXP, strict=True)):
        b = _put(b, round(v / 2.0**e), 88 + 8 * k, 8)
    return [((b >> (24 * (9 - k))) & 0xFFFFFF) << 6 for k in range(10)]


# --------------------------------------------------------------------------------------------
# Decoder


def _ns_from_calendar(y: int, mo: int, d: int, h: int, mi: int, s: int, nano: int) -> int | None:
    try:
        t = dt.datetime(y, mo, d, h, mi, s, tzinfo=dt.UTC)
    except ValueError:
        return None
    return int(t.timestamp()) * 1_000_000_000 + nano


@dataclass
class _NavEpoch:
    itow: int
    stamp_ns: int | None = None
    fix_type: int = 0
    pdop: float = math.nan
    hdop: float = math.nan
    vdop: float = math.nan
    num_sv: int = 0
    sats: list[SatelliteStatus] | None = None
    has_pvt: bool = False


class UbxDecoder:
    """Stateful decoder of UBX frames (and NMEA sentences of the same stream) to messages.

    ``nmea_fixes``: also turn NMEA GGA/RMC of the stream into fixes (off by default: a u-blox
    stream with NAV-PVT would otherwise give each fix twice). NmeaSentence is always produced.
    """

    def __init__(self, nmea_fixes: bool = False, date: dt.date | None = None):
        self.stats = StreamStats()
        self.nmea = nmea.NmeaDecoder(date=date)
        self.nmea_fixes = nmea_fixes
        self.week: int | None = None  # receiver's full GPS week (RAWX / NAV-PVT date)
        self._subframes: dict[int, dict[int, dict]] = {}
        self._last_eph: dict[int, tuple[int, float]] = {}
        self._seen_iono: set = set()
        self._pending_iono: list = []  # (tow s, alpha, beta, source) waiting for the week
        self.cnav = CnavAssembler()
        self._epoch: _NavEpoch | None = None

    # -- entry points
    def feed(self, item) -> list:
        if isinstance(item, UbxFrame):
            return self.feed_ubx(item)
        if isinstance(item, str):
            msgs = self.nmea.feed_sentence(item)
            if not self.nmea_fixes:
                msgs = [m for m in msgs if isinstance(m, nmea.NmeaSentence)]
            return msgs
        return []

    def flush(self) -> list:
        out = self._close_epoch()
        fl = self.nmea.flush()
        if self.nmea_fixes:
            out += fl
        return out

    def feed_ubx(self, frame: UbxFrame) -> list:
        msg = None
        for mode in (0, 1, 2):  # output (receiver -> host), then input SET / POLL layouts
            try:
                msg = UBXReader.parse(frame.raw, msgmode=mode)
                break
            except Exception:  # pyubx2 raises its own and builtin errors on odd payloads
                continue
        if msg is None:
            self.stats.decode_errors += 1
            return []
        ident = getattr(msg, "identity", "?")
        self.stats.by_type[ident] = self.stats.by_type.get(ident, 0) + 1
        try:
            if ident == "NAV-PVT":
                return self._nav_pvt(msg) + self._emit_iono()
            if ident == "NAV-DOP":
                return self._nav_dop(msg)
            if ident == "NAV-SAT":
                return self._nav_sat(msg)
            if ident == "RXM-RAWX":
                return self._rawx(msg) + self._emit_iono()
            if ident == "RXM-SFRBX":
                return self._sfrbx(msg)
        except (AttributeError, ValueError, TypeError, IndexError, KeyError):
            self.stats.decode_errors += 1
        return []

    # -- NAV epoch assembly
    def _nav(self, itow: int) -> tuple[_NavEpoch, list]:
        out: list = []
        if self._epoch is not None and self._epoch.itow != itow:
            out = self._close_epoch()
        if self._epoch is None:
            self._epoch = _NavEpoch(itow)
        return self._epoch, out

    def _close_epoch(self) -> list:
        ep, self._epoch = self._epoch, None
        if ep is None or ep.stamp_ns is None:
            if ep is not None and self.week is not None:
                ep.stamp_ns = gps_to_utc_ns(self.week, ep.itow / 1000.0)
            else:
                return []
        q = GpsQuality(ep.stamp_ns, fix_type=ep.fix_type, hdop=ep.hdop, vdop=ep.vdop,
                       pdop=ep.pdop, num_sats_used=ep.num_sv, satellites=ep.sats or [])
        if not ep.has_pvt and ep.sats is not None:
            q.num_sats_used = sum(s.used for s in ep.sats)
        return [q]

    def _nav_pvt(self, m) -> list:
        ep, out = self._nav(int(m.iTOW))
        stamp = None
        if m.validDate and m.validTime:
            stamp = _ns_from_calendar(m.year, m.month, m.day, m.hour, m.min, m.second, m.nano)
        if stamp is None and self.week is not None:
            stamp = gps_to_utc_ns(self.week, m.iTOW / 1000.0)
        if stamp is None:
            return out
        if self.week is None and m.validDate and m.validTime:
            self.week = int(utc_ns_to_gps(stamp)[0])
        ep.stamp_ns, ep.has_pvt = stamp, True
        ep.fix_type, ep.num_sv, ep.pdop = int(m.fixType), int(m.numSV), float(m.pDOP)
        ok = bool(m.gnssFixOk) and m.fixType in (2, 3, 4)
        status = FIX_NONE
        if ok:
            status = FIX_GBAS if m.carrSoln else FIX_SBAS if m.diffSoln else FIX_GPS
        h_acc, v_acc = m.hAcc / 1000.0, m.vAcc / 1000.0
        cov = (h_acc**2, 0.0, 0.0, 0.0, h_acc**2, 0.0, 0.0, 0.0, v_acc**2)
        if m.fixType != 0:
            out.append(NavSatFix(stamp, float(m.lat), float(m.lon), m.height / 1000.0, status,
                                 cov, 2))
            out.append(GpsVelocity(stamp, (m.velE / 1000.0, m.velN / 1000.0, -m.velD / 1000.0)))
        return out

    def _nav_dop(self, m) -> list:
        ep, out = self._nav(int(m.iTOW))
        ep.hdop, ep.vdop, ep.pdop = float(m.hDOP), float(m.vDOP), float(m.pDOP)
        return out

    def _nav_sat(self, m) -> list:
        ep, out = self._nav(int(m.iTOW))
        sats = []
        for k in range(1, int(m.numSvs) + 1):
            g = int(getattr(m, f"gnssId_{k:02d}"))
            sats.append(SatelliteStatus(
                GNSS_LETTER.get(g, "?"), int(getattr(m, f"svId_{k:02d}")),
                cn0_dbhz=float(getattr(m, f"cno_{k:02d}")),
                elevation_deg=float(getattr(m, f"elev_{k:02d}")),
                azimuth_deg=float(getattr(m, f"azim_{k:02d}")),
                used=bool(getattr(m, f"svUsed_{k:02d}"))))
        ep.sats = sats
        return out

    # -- raw measurements
    def _rawx(self, m) -> list:
        n = int(m.numMeas)
        week = int(m.week)
        self.week = week
        tow = float(m.rcvTow)
        system = np.zeros(n, dtype=np.uint8)
        prn = np.zeros(n, dtype=np.uint8)
        pr = np.full(n, np.nan)
        cp = np.full(n, np.nan)
        do = np.zeros(n)
        cn0 = np.zeros(n)
        lock = np.zeros(n)
        prs = np.full(n, np.nan)
        signal = []
        for k in range(1, n + 1):
            i = k - 1
            g = int(getattr(m, f"gnssId_{k:02d}"))
            system[i] = ord(GNSS_LETTER.get(g, "?"))
            prn[i] = int(getattr(m, f"svId_{k:02d}")) & 0xFF
            signal.append(SIGNAL_CODE.get((g, int(getattr(m, f"sigId_{k:02d}"))), "??"))
            if getattr(m, f"prValid_{k:02d}"):
                pr[i] = float(getattr(m, f"prMes_{k:02d}"))
            if getattr(m, f"cpValid_{k:02d}"):
                cp[i] = float(getattr(m, f"cpMes_{k:02d}"))
            do[i] = float(getattr(m, f"doMes_{k:02d}"))
            cn0[i] = float(getattr(m, f"cno_{k:02d}"))
            lock[i] = float(getattr(m, f"locktime_{k:02d}")) / 1000.0
            prs[i] = 0.01 * 2.0 ** int(getattr(m, f"prStd_{k:02d}"))
        stamp = gps_to_utc_ns(week, tow)
        return [GnssRaw(stamp, tow, week, system, prn, signal, pr, cp, do, cn0, lock, prs)]

    # -- broadcast navigation data
    def _sfrbx(self, m) -> list:
        sig = int(getattr(m, "sigId", 0))
        if int(m.gnssId) != 0 or int(m.numWords) < 10 or (sig != 0 and sig not in CNAV_SIGNALS):
            return []  # GPS only: L1 C/A LNAV, L2C/L5 CNAV
        words = [int(getattr(m, f"dwrd_{k:02d}")) for k in range(1, 11)]
        if sig != 0:
            got = self.cnav.feed(int(m.svId), CNAV_SIGNALS[sig], words)
            out = []
            if self.cnav.last_iono is not None:
                out = self._iono(*self.cnav.last_iono, "cnav")
            if got is not None:
                eph, week_tx, tow_tx = got
                out.append(Ephemeris(gps_to_utc_ns(week_tx, tow_tx % 604800), eph))
            return out
        bits = lnav_data_bits(words)
        if bits is None:
            return []
        sid = lnav_subframe_id(bits)
        if sid == 4:
            iono = decode_lnav_iono(bits)
            return [] if iono is None else self._iono(lnav_tow_s(bits), *iono, "lnav")
        if sid not in (1, 2, 3):
            return []
        prn = int(m.svId)
        sf = decode_lnav_subframe(bits)
        store = self._subframes.setdefault(prn, {})
        store[sid] = sf
        if not all(k in store for k in (1, 2, 3)):
            return []
        eph = assemble_ephemeris(prn, store[1], store[2], store[3], self.week)
        if eph is None:
            return []
        key = (eph.iode, eph.toe_s)
        if self._last_eph.get(prn) == key:
            return []
        self._last_eph[prn] = key
        week_tx = resolve_week(store[1]["week10"], self.week)
        stamp = gps_to_utc_ns(week_tx, max(store[1]["tow_s"], store[2]["tow_s"],
                                           store[3]["tow_s"]) % 604800)
        return [Ephemeris(stamp, eph)]

    def _iono(self, tow_s: float, alpha: tuple, beta: tuple, source: str) -> list:
        """A GpsIono at the first broadcast of each set of coefficients (every satellite repeats
        them, and satellites uploaded at different times may broadcast different sets); held
        until the receiver's week is known (RXM-RAWX, NAV-PVT) to stamp it."""
        if (alpha, beta) not in self._seen_iono:
            self._seen_iono.add((alpha, beta))
            self._pending_iono.append((tow_s, alpha, beta, source))
        return self._emit_iono()

    def _emit_iono(self) -> list:
        if not self._pending_iono or self.week is None:
            return []
        out = [GpsIono(gps_to_utc_ns(self.week, t % 604800), a, b, src)
               for t, a, b, src in self._pending_iono]
        self._pending_iono = []
        return out


@dataclass
class UbxResult:
    """Everything decoded from a UBX/NMEA byte stream, grouped by message type."""

    fixes: list = field(default_factory=list)
    velocities: list = field(default_factory=list)
    qualities: list = field(default_factory=list)
    raw: list = field(default_factory=list)
    ephemerides: list = field(default_factory=list)
    ionos: list = field(default_factory=list)
    sentences: list = field(default_factory=list)
    rtcm3: list = field(default_factory=list)
    stats: StreamStats = field(default_factory=StreamStats)

    LISTS: ClassVar[dict[type, str]] = {
        NavSatFix: "fixes", GpsVelocity: "velocities", GpsQuality: "qualities", GnssRaw: "raw",
        Ephemeris: "ephemerides", GpsIono: "ionos", nmea.NmeaSentence: "sentences"}

    def add(self, msgs: list) -> None:
        nmea.add_sorted(self, msgs)


def decode_ubx_bytes(data: bytes, nmea_fixes: bool = False) -> UbxResult:
    """Decode a complete mixed UBX/NMEA/RTCM3 log."""
    parser = MixedStreamParser()
    dec = UbxDecoder(nmea_fixes=nmea_fixes)
    res = UbxResult()
    for item in parser.feed(data) + parser.finish():
        if isinstance(item, Rtcm3Frame):
            res.rtcm3.append(item)
        else:
            res.add(dec.feed(item))
    res.add(dec.flush())
    parser.stats.decode_errors = dec.stats.decode_errors
    parser.stats.by_type = dec.stats.by_type
    parser.stats.cnav_bad_crc = dec.cnav.bad_crc
    res.stats = parser.stats
    return res


# --------------------------------------------------------------------------------------------
# Encoders (simulated receivers)

_PVT = struct.Struct("<IHBBBBBBIiBBBBiiiiIIiiiiiIIH6xihH")
_RAWX_HDR = struct.Struct("<dHbBBB2x")
_RAWX_MEAS = struct.Struct("<ddfBBBBHBBBBBx")
_LETTER_GNSS = {v: k for k, v in GNSS_LETTER.items()}
_CODE_SIG = {}
for (_g, _s), _c in SIGNAL_CODE.items():
    _CODE_SIG.setdefault((_g, _c), _s)


def encode_nav_pvt(fix: NavSatFix, velocity: GpsVelocity | None = None,
                   quality: GpsQuality | None = None, height_msl_m: float | None = None) -> bytes:
    """NAV-PVT frame of a fix (UTC date/time valid, iTOW from the leap-second table)."""
    week, tow = utc_ns_to_gps(fix.stamp_ns)
    itow = round(tow * 1000) % 604_800_000
    t = dt.datetime(1970, 1, 1) + dt.timedelta(microseconds=(fix.stamp_ns // 1000))
    sec_ns = fix.stamp_ns % 1_000_000_000
    ok = fix.status != FIX_NONE
    fix_type = quality.fix_type if quality is not None else (3 if ok else 0)
    flags = (1 if ok else 0) | (2 if fix.status == FIX_SBAS else 0) | (
        0x80 if fix.status == FIX_GBAS else 0)
    ve, vn, vu = velocity.vel_enu_mps if velocity is not None else (0.0, 0.0, 0.0)
    vu = 0.0 if math.isnan(vu) else vu
    h_acc = math.sqrt(max(fix.covariance_enu_m2[0], 0.0)) * 1000
    v_acc = math.sqrt(max(fix.covariance_enu_m2[8], 0.0)) * 1000
    hmsl = fix.height_m if height_msl_m is None else height_msl_m
    payload = _PVT.pack(
        itow, t.year, t.month, t.day, t.hour, t.minute, t.second, 0x07, 20, sec_ns, fix_type,
        flags, 0xE0, quality.num_sats_used if quality else 0, round(fix.lon_deg * 1e7),
        round(fix.lat_deg * 1e7), round(fix.height_m * 1000), round(hmsl * 1000), round(h_acc),
        round(v_acc), round(vn * 1000), round(ve * 1000), round(-vu * 1000),
        round(math.hypot(ve, vn) * 1000), round(math.degrees(math.atan2(ve, vn)) % 360 * 1e5),
        100, 100000, round((quality.pdop if quality and not math.isnan(quality.pdop) else 0) * 100),
        0, 0, 0)
    return build_ubx(CLS_NAV, NAV_PVT, payload)


def encode_rxm_rawx(raw: GnssRaw, leap_s: int = 18) -> bytes:
    """RXM-RAWX frame of one epoch (NaN pseudorange/phase -> invalid flags)."""
    n = len(raw.prn)
    out = bytearray(_RAWX_HDR.pack(raw.rcv_tow_s, raw.week, leap_s, n, 0x01, 1))
    for i in range(n):
        g = _LETTER_GNSS.get(chr(int(raw.system[i])), 0)
        sig = _CODE_SIG.get((g, raw.signal[i]), 0)
        pr, cp = float(raw.pseudorange_m[i]), float(raw.carrier_phase_cycles[i])
        trk = (0 if math.isnan(pr) else 1) | (0 if math.isnan(cp) else 2)
        prs = float(raw.pseudorange_std_m[i])
        prs_i = 0 if not prs > 0.01 else min(15, round(math.log2(prs / 0.01)))
        out += _RAWX_MEAS.pack(0.0 if math.isnan(pr) else pr, 0.0 if math.isnan(cp) else cp,
                               float(raw.doppler_hz[i]), g, int(raw.prn[i]), sig, 0,
                               min(65535, round(float(raw.lock_time_s[i]) * 1000)),
                               round(float(raw.cn0_dbhz[i])), prs_i, 1, 6, trk)
    return build_ubx(CLS_RXM, RXM_RAWX, bytes(out))


def encode_rxm_sfrbx(prn: int, words: list[int], gnss_id: int = 0, channel: int = 0) -> bytes:
    """RXM-SFRBX frame carrying ``words`` (u-blox 32-bit words)."""
    payload = struct.pack("<BBBBBBBB", gnss_id, prn, 0, 0, len(words), channel, 2, 0)
    payload += b"".join(struct.pack("<I", w & 0xFFFFFFFF) for w in words)
    return build_ubx(CLS_RXM, RXM_SFRBX, payload)


def encode_iono(alpha, beta, prn: int, tow_s: int) -> bytes:
    """One RXM-SFRBX frame (subframe 4 page 18 of satellite ``prn``) broadcasting Klobuchar
    ``alpha``/``beta`` at ``tow_s``."""
    return encode_rxm_sfrbx(prn, encode_lnav_iono_page(alpha, beta, tow_s))


def encode_ephemeris(eph: GpsEphemeris, tow_s: int) -> bytes:
    """Three RXM-SFRBX frames (subframes 1-3) broadcasting ``eph`` from ``tow_s``."""
    return b"".join(encode_rxm_sfrbx(eph.prn, w) for w in encode_lnav_subframes(eph, tow_s))
