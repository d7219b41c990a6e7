"""GPS LNAV broadcast ephemeris: the data type shared by decoders, simulator and estimators.

Field names follow IS-GPS-200 (Table 20-III / 20-I); units are SI: seconds, metres, radians
(semi-circles are converted to radians at the decoder boundary).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields


@dataclass(frozen=True)
class GpsEphemeris:
    """One GPS LNAV ephemeris set (subframes 1-3) in SI units.

    Times are GPS time: ``week`` is the full (un-rolled) GPS week, ``toe_s``/``toc_s`` seconds of
    that week. Angles in radians, angular rates in rad/s, ``sqrt_a_sqrtm`` in sqrt(m).
    """

    prn: int
    week: int
    toe_s: float
    toc_s: float
    af0_s: float
    af1_sps: float
    af2_sps2: float
    tgd_s: float
    sqrt_a_sqrtm: float
    e: float
    i0_rad: float
    omega0_rad: float
    omega_rad: float
    m0_rad: float
    delta_n_radps: float
    idot_radps: float
    omegadot_radps: float
    cuc_rad: float
    cus_rad: float
    crc_m: float
    crs_m: float
    cic_rad: float
    cis_rad: float
    iode: int = 0
    iodc: int = 0
    health: int = 0
    ura_m: float = 2.0
    fit_interval_h: float = 4.0

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> GpsEphemeris:
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in values.items() if k in names})
