"""GPS CNAV (L2C and L5) broadcast messages -> :class:`GpsEphemeris` (thesis §2.1.3).

Message layout: IS-GPS-200 §30.3.3 (Tables 30-I ephemeris 1 = type 10, 30-II ephemeris 2 =
type 11, 30-III clock = types 30-37 bits 39-127, 30-IV group delays = type 30); L5 (IS-GPS-705
§20.3.3) uses the same 300-bit messages every 6 s instead of every 12 s. Every message ends with a
CRC-24Q (bits 277-300) over bits 1-276, checked here.

u-blox packing (RXM-SFRBX, ``gnssId`` 0, ``sigId`` 3/4 = L2 CL/CM, 6/7 = L5 I/Q, 10 words): the
300 message bits are the words concatenated most significant bit first (bits 31..0 of word 1,
then word 2, ..., bits 31..20 of word 10); the low 20 bits of word 10 are not message bits.
Verified on the rtklibexplorer walk_0827 X20 log: the CRC of all 148 GPS CNAV records passes.

Conversion to the LNAV-shaped orbit model of :mod:`estimators.gnss.orbit`
(IS-GPS-200 Table 30-II): ``sqrt_a_sqrtm`` = sqrt(A_REF + ΔA) (A_REF = 26 559 710 m, the A0 of
the model, with ``adot_mps`` = Ȧ so A_k = A0 + Ȧ t_k), ``delta_n_radps`` = Δn0 and
``delta_n_dot_radps2`` = Δn0-dot (Δn_A = Δn0 + ½ Δn0-dot t_k), ``omegadot_radps`` = Ω̇_REF + ΔΩ̇
(Ω̇_REF = -2.6e-9 semicircles/s), ``idot_radps`` = i0-n-DOT. Clock: ``tgd_s`` = T_GD - ISC_L1C/A
so the L1 C/A correction af(t) + Δt_r - ``tgd_s`` equals IS-GPS-200 §30.3.3.3.1.1.1
(Δt_SV - T_GD + ISC_L1C/A); with ``tgd_scale`` (f1/f2)² the L2 P(Y) value is off by γ·ISC_L1C/A
(ISC_L1C/A is a few ns at most). CNAV has no IODE/IODC (both 0); the fit interval is 3 h
(t_oe ± 1.5 h, t_oe nominally 90 min into a 2 h upload interval). ``health`` is the L1 signal
health bit of message 10 (L5 is still flagged unhealthy on every satellite of the walk log).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from estimators.gnss.ephemeris import GpsEphemeris

GPS_PI = 3.1415926535898  # IS-GPS-200 value of pi for semicircle conversion
A_REF_M = 26_559_710.0
OMEGADOT_REF_SCPS = -2.6e-9  # semicircles/s
PREAMBLE = 0x8B
MSG_BITS = 300
CNAV_FIT_H = 3.0
CLOCK_TYPES = frozenset(range(30, 38))
# u-blox RXM-SFRBX sigId of GPS signals carrying CNAV -> RINEX 3 signal code
CNAV_SIGNALS = {3: "2L", 4: "2S", 6: "5I", 7: "5Q"}


def _crc_table() -> list[int]:
    table = []
    for i in range(256):
        crc = i << 16
        for _ in range(8):
            crc <<= 1
            if crc & 0x1000000:
                crc ^= 0x1864CFB
        table.append(crc & 0xFFFFFF)
    return table


_CRC_TABLE = _crc_table()


def crc24q(data: bytes) -> int:
    """CRC-24Q (polynomial 0x1864CFB, initial value 0) of ``data``, as used by CNAV and RTCM3."""
    crc = 0
    for byte in data:
        crc = ((crc << 8) & 0xFFFFFF) ^ _CRC_TABLE[(crc >> 16) ^ byte]
    return crc


def crc_ok(bits300: int) -> bool:
    """True if the CRC-24Q of message bits 1-276 equals bits 277-300.

    The 276 bits are left-padded with 4 zero bits to 35 bytes: leading zeros do not change a CRC
    with initial value 0.
    """
    return crc24q((bits300 >> 24).to_bytes(35, "big")) == bits300 & 0xFFFFFF


def cnav_bits(words: list[int]) -> int | None:
    """300-bit message of the ten u-blox words of an RXM-SFRBX CNAV record (upright polarity),
    or None if the words are too few or the preamble (0x8B, or inverted 0x74) is absent."""
    if len(words) < 10:
        return None
    big = 0
    for w in words[:10]:
        big = (big << 32) | (int(w) & 0xFFFFFFFF)
    bits = big >> (320 - MSG_BITS)
    pre = bits >> (MSG_BITS - 8)
    if pre == 0x74:
        bits ^= (1 << MSG_BITS) - 1
    elif pre != PREAMBLE:
        return None
    return bits


def _u(bits: int, start: int, n: int) -> int:
    """Unsigned field of ``n`` bits starting at IS-GPS-200 bit number ``start`` (1-based)."""
    return (bits >> (MSG_BITS - (start - 1) - n)) & ((1 << n) - 1)


def _s(bits: int, start: int, n: int) -> int:
    v = _u(bits, start, n)
    return v - (1 << n) if v >> (n - 1) else v


def ura_nominal_m(index: int) -> float:
    """Nominal URA (m) of a CNAV URA_ED / URA_NED0 index (IS-GPS-200 §30.3.3.1.1.4): 2^(1+N/2)
    for N <= 6, 2^(N-2) for 6 < N < 15; N = 15 (no accuracy prediction) -> 6144 m."""
    if index >= 15:
        return 6144.0
    if index <= 6:
        return 2.0 ** (1 + index / 2)
    return 2.0 ** (index - 2)


def _isc(bits: int, start: int) -> float:
    v = _s(bits, start, 13)
    return 0.0 if v == -4096 else v * 2.0**-35  # 1 0000 0000 0000: not available


def decode_cnav_message(bits300: int) -> dict:
    """Header fields and, for types 10, 11 and 30-37, the parameters in SI units.

    Keys: ``prn``, ``type``, ``tow_s`` (SV time of the start of the *next* message), ``alert``;
    type 10: ``week``, ``health_l1/l2/l5``, ``top_s``, ``ura_ed_index``, ``toe_s``,
    ``delta_a_m``, ``adot_mps``, ``delta_n0_radps``, ``delta_n0_dot_radps2``, ``m0_rad``, ``e``,
    ``omega_rad``; type 11: ``toe_s``, ``omega0_rad``, ``i0_rad``, ``delta_omegadot_radps``,
    ``idot_radps``, ``cis/cic/cus/cuc_rad``, ``crs/crc_m``; 30-37: ``top_s``, ``ura_ned0_index``,
    ``ura_ned1_index``, ``ura_ned2_index``, ``toc_s``, ``af0_s``, ``af1_sps``, ``af2_sps2``;
    type 30 also ``tgd_s``, ``isc_l1ca_s``, ``isc_l2c_s``, ``isc_l5i5_s``, ``isc_l5q5_s``,
    Klobuchar ``alpha`` (s, s/sc, s/sc², s/sc³) and ``beta`` (s, ...) and ``week_op`` (8 bits).
    """
    b = bits300
    sc = GPS_PI  # semicircles -> rad
    typ = _u(b, 15, 6)
    out: dict = {"prn": _u(b, 9, 6), "type": typ, "tow_s": _u(b, 21, 17) * 6,
                 "alert": _u(b, 38, 1)}
    if typ == 10:
        out.update(
            week=_u(b, 39, 13), health_l1=_u(b, 52, 1), health_l2=_u(b, 53, 1),
            health_l5=_u(b, 54, 1), top_s=_u(b, 55, 11) * 300, ura_ed_index=_s(b, 66, 5),
            toe_s=_u(b, 71, 11) * 300, delta_a_m=_s(b, 82, 26) * 2.0**-9,
            adot_mps=_s(b, 108, 25) * 2.0**-21, delta_n0_radps=_s(b, 133, 17) * 2.0**-44 * sc,
            delta_n0_dot_radps2=_s(b, 150, 23) * 2.0**-57 * sc,
            m0_rad=_s(b, 173, 33) * 2.0**-32 * sc, e=_u(b, 206, 33) * 2.0**-34,
            omega_rad=_s(b, 239, 33) * 2.0**-32 * sc, integrity=_u(b, 272, 1),
            l2c_phasing=_u(b, 273, 1))
    elif typ == 11:
        out.update(
            toe_s=_u(b, 39, 11) * 300, omega0_rad=_s(b, 50, 33) * 2.0**-32 * sc,
            i0_rad=_s(b, 83, 33) * 2.0**-32 * sc,
            delta_omegadot_radps=_s(b, 116, 17) * 2.0**-44 * sc,
            idot_radps=_s(b, 133, 15) * 2.0**-44 * sc, cis_rad=_s(b, 148, 16) * 2.0**-30,
            cic_rad=_s(b, 164, 16) * 2.0**-30, crs_m=_s(b, 180, 24) * 2.0**-8,
            crc_m=_s(b, 204, 24) * 2.0**-8, cus_rad=_s(b, 228, 21) * 2.0**-30,
            cuc_rad=_s(b, 249, 21) * 2.0**-30)
    elif typ in CLOCK_TYPES:
        out.update(
            top_s=_u(b, 39, 11) * 300, ura_ned0_index=_s(b, 50, 5), ura_ned1_index=_u(b, 55, 3),
            ura_ned2_index=_u(b, 58, 3), toc_s=_u(b, 61, 11) * 300,
            af0_s=_s(b, 72, 26) * 2.0**-35, af1_sps=_s(b, 98, 20) * 2.0**-48,
            af2_sps2=_s(b, 118, 10) * 2.0**-60)
        if typ == 30:
            out.update(tgd_s=_isc(b, 128), isc_l1ca_s=_isc(b, 141), isc_l2c_s=_isc(b, 154),
                       isc_l5i5_s=_isc(b, 167), isc_l5q5_s=_isc(b, 180),
                       alpha=tuple(_s(b, 193 + 8 * k, 8) * 2.0**e
                                   for k, e in enumerate((-30, -27, -24, -24))),
                       beta=tuple(_s(b, 225 + 8 * k, 8) * 2.0**e
                                  for k, e in enumerate((11, 14, 16, 16))),
                       week_op=_u(b, 257, 8))
    return out


def _week_of(toe_s: float, week_tx: int, tow_tx_s: float) -> int:
    """Week of a reference time of week seen at transmit time (week_tx, tow_tx_s)."""
    if toe_s - tow_tx_s > 302400:
        return week_tx - 1
    if toe_s - tow_tx_s < -302400:
        return week_tx + 1
    return week_tx


def assemble_cnav_ephemeris(prn: int, m10: dict, m11: dict, clock: dict,
                            m30: dict) -> GpsEphemeris | None:
    """GpsEphemeris from one satellite's messages 10, 11, a clock message (30-37) and a type 30
    (group delays), or None unless 10 and 11 share t_oe and the clock's t_oc equals it and
    its t_op equals the one of message 10 (one upload)."""
    if not (m10["toe_s"] == m11["toe_s"] == clock["toc_s"] and clock["top_s"] == m10["top_s"]):
        return None
    tow_tx = m10["tow_s"] - 6  # TOW count: start of the next message; >= 6 s before is ours
    week = _week_of(m10["toe_s"], m10["week"], tow_tx % 604800)
    ura = math.hypot(ura_nominal_m(m10["ura_ed_index"]), ura_nominal_m(clock["ura_ned0_index"]))
    return GpsEphemeris(
        prn=prn, week=week, toe_s=float(m10["toe_s"]), toc_s=float(clock["toc_s"]),
        af0_s=clock["af0_s"], af1_sps=clock["af1_sps"], af2_sps2=clock["af2_sps2"],
        tgd_s=m30["tgd_s"] - m30["isc_l1ca_s"], sqrt_a_sqrtm=math.sqrt(A_REF_M + m10["delta_a_m"]),
        e=m10["e"], i0_rad=m11["i0_rad"], omega0_rad=m11["omega0_rad"],
        omega_rad=m10["omega_rad"], m0_rad=m10["m0_rad"], delta_n_radps=m10["delta_n0_radps"],
        idot_radps=m11["idot_radps"],
        omegadot_radps=OMEGADOT_REF_SCPS * GPS_PI + m11["delta_omegadot_radps"],
        cuc_rad=m11["cuc_rad"], cus_rad=m11["cus_rad"], crc_m=m11["crc_m"], crs_m=m11["crs_m"],
        cic_rad=m11["cic_rad"], cis_rad=m11["cis_rad"], iode=0, iodc=0,
        health=m10["health_l1"], ura_m=ura, fit_interval_h=CNAV_FIT_H,
        adot_mps=m10["adot_mps"], delta_n_dot_radps2=m10["delta_n0_dot_radps2"])


def is_cnav(eph: GpsEphemeris) -> bool:
    """True for a set made by :func:`assemble_cnav_ephemeris` (3 h fit, no IODE/IODC)."""
    return eph.fit_interval_h == CNAV_FIT_H and eph.iode == 0 and eph.iodc == 0


@dataclass
class CnavAssembler:
    """Collects the CNAV messages of each (PRN, signal) stream and returns each new ephemeris
    set once (messages of L2C and L5 are not mixed: they are separate broadcasts)."""

    messages: dict = field(default_factory=dict)  # (prn, signal) -> {type: decoded message}
    clocks: dict = field(default_factory=dict)  # (prn, signal) -> {(top, toc): clock message}
    emitted: set = field(default_factory=set)  # (prn, toe, toc, top) already returned
    bad_crc: int = 0
    last_iono: tuple | None = None  # (tow s, alpha, beta) of the last record, if a type 30

    def feed(self, prn: int, signal: str,
             words: list[int]) -> tuple[GpsEphemeris, int, int] | None:
        """Feed one record; returns (ephemeris, week, SV time of week of the end of its last
        message) when a new set is complete, else None. Records failing the CRC are counted and
        ignored."""
        bits = cnav_bits(words)
        if bits is None:
            return None
        if not crc_ok(bits):
            self.bad_crc += 1
            return None
        msg = decode_cnav_message(bits)
        self.last_iono = None
        if msg["prn"] != prn:
            return None
        if msg["type"] == 30:
            self.last_iono = (msg["tow_s"], msg["alpha"], msg["beta"])
        key = (prn, signal)
        store = self.messages.setdefault(key, {})
        typ = msg["type"]
        if typ == 10 or typ == 11 or typ == 30:
            store[typ] = msg
        if typ in CLOCK_TYPES:
            self.clocks.setdefault(key, {})[(msg["top_s"], msg["toc_s"])] = msg
        if not all(t in store for t in (10, 11, 30)):
            return None
        m10, m11 = store[10], store[11]
        clock = self.clocks.get(key, {}).get((m10["top_s"], m10["toe_s"]))
        if clock is None:
            return None
        eph = assemble_cnav_ephemeris(prn, m10, m11, clock, store[30])
        if eph is None:
            return None
        ident = (prn, eph.toe_s, eph.toc_s, m10["top_s"])
        if ident in self.emitted:
            return None
        self.emitted.add(ident)
        last_tow = max(m10["tow_s"], m11["tow_s"], clock["tow_s"])
        return eph, m10["week"], last_tow
