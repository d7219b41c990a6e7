"""Typed messages for every topic of the data model (docs/data-model.md).

Each dataclass is one message as the codecs produce it and the MCAP layer stores it. Frames and
units are part of the field names:

* ``/imu``, ``/imu/mag``: the device's own sensor frame as the device outputs it — for an Xsens
  MTi x forward, y left, z up (FLU, ROS REP-103); accelerometers give the *specific force*
  (+g on the up axis at rest). Estimators work in NED/FRD; ``estimators.frames.flu_to_frd``
  converts at the boundary.
* ``/gps/velocity``: ENU m/s (ROS convention).
* ``stamp_ns``: the device's own time of the sample, nanoseconds since the Unix epoch, **UTC**
  (GPS time converted with the leap seconds).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from estimators.gnss.ephemeris import GpsEphemeris

NAN3 = (float("nan"),) * 3


@dataclass
class Imu:
    """``/imu`` (sensor_msgs/msg/Imu): specific force m/s², angular rate rad/s, body FLU."""

    stamp_ns: int
    accel_mps2: tuple[float, float, float]
    gyro_radps: tuple[float, float, float]
    orientation_xyzw: tuple[float, float, float, float] | None = None  # body FLU -> world ENU


@dataclass
class MagneticField:
    """``/imu/mag`` (sensor_msgs/msg/MagneticField): tesla, body FLU."""

    stamp_ns: int
    field_T: tuple[float, float, float]


@dataclass
class Temperature:
    """``/imu/temperature`` or ``/baro/temperature`` (sensor_msgs/msg/Temperature): °C."""

    stamp_ns: int
    temperature_degC: float


@dataclass
class FluidPressure:
    """``/baro`` (sensor_msgs/msg/FluidPressure): static pressure in pascal."""

    stamp_ns: int
    pressure_Pa: float


# sensor_msgs/NavSatStatus values
FIX_NONE, FIX_GPS, FIX_SBAS, FIX_GBAS = -1, 0, 1, 2


@dataclass
class NavSatFix:
    """``/gps/fix`` (sensor_msgs/msg/NavSatFix): WGS-84 latitude/longitude in degrees,
    ellipsoidal height in metres, covariance in ENU m² (row-major 3x3)."""

    stamp_ns: int
    lat_deg: float
    lon_deg: float
    height_m: float
    status: int = FIX_GPS
    covariance_enu_m2: tuple[float, ...] = (0.0,) * 9
    covariance_type: int = 0  # 0 unknown, 1 approximated, 2 diagonal known, 3 known


@dataclass
class GpsVelocity:
    """``/gps/velocity`` (geometry_msgs/msg/TwistStamped): receiver velocity ENU m/s."""

    stamp_ns: int
    vel_enu_mps: tuple[float, float, float]


@dataclass
class SatelliteStatus:
    """One satellite of ``/gps/quality``: system letter (G, R, E, C, J, S), PRN, C/N0 dB-Hz,
    elevation/azimuth degrees (azimuth from north clockwise), whether used in the fix."""

    system: str
    prn: int
    cn0_dbhz: float = float("nan")
    elevation_deg: float = float("nan")
    azimuth_deg: float = float("nan")
    used: bool = False


@dataclass
class GpsQuality:
    """``/gps/quality`` (navscope_msgs/msg/GpsQuality): fix type (0 none, 1 dead reckoning,
    2 2-D, 3 3-D, 4 GNSS+DR, 5 time only), dilutions of precision, satellites used and the
    per-satellite status joined across GSA/GSV (or NAV-SAT)."""

    stamp_ns: int
    fix_type: int = 0
    hdop: float = float("nan")
    vdop: float = float("nan")
    pdop: float = float("nan")
    num_sats_used: int = 0
    satellites: list[SatelliteStatus] = field(default_factory=list)


@dataclass
class NmeaSentence:
    """``/gps/nmea`` (nmea_msgs/msg/Sentence): one raw NMEA sentence without CR/LF."""

    stamp_ns: int
    sentence: str


@dataclass
class GnssRaw:
    """``/gnss/raw`` (navscope_msgs/msg/GnssRaw): one receiver epoch of raw measurements.

    Arrays have one entry per tracked signal. ``doppler_hz`` is positive when the received
    carrier is above nominal (satellite approaching; RINEX / u-blox / gnss-sdr convention).
    ``rcv_tow_s``/``week`` give the receiver's GPS time tag of the epoch.
    """

    stamp_ns: int
    rcv_tow_s: float
    week: int
    system: np.ndarray  # uint8 ASCII letter: ord('G'), ord('E'), ...
    prn: np.ndarray  # uint8
    signal: list[str]  # RINEX-like code: "1C", "5Q", "1B", ...
    pseudorange_m: np.ndarray
    carrier_phase_cycles: np.ndarray
    doppler_hz: np.ndarray
    cn0_dbhz: np.ndarray
    lock_time_s: np.ndarray
    pseudorange_std_m: np.ndarray


@dataclass
class Ephemeris:
    """``/gnss/ephemeris`` (navscope_msgs/msg/GpsEphemeris): one decoded GPS ephemeris (LNAV,
    or CNAV with ``adot_mps``/``delta_n_dot_radps2``); stamp = transmit time of its last part."""

    stamp_ns: int
    ephemeris: GpsEphemeris


@dataclass
class GpsIono:
    """``/gnss/iono`` (navscope_msgs/msg/GpsIono): broadcast Klobuchar coefficients
    (IS-GPS-200 §20.3.3.5.2.5): ``alpha`` α0..α3 (s, s/semicircle, s/sc², s/sc³), ``beta``
    β0..β3 (s, s/sc, s/sc², s/sc³); ``source``: ``lnav`` (subframe 4 page 18), ``cnav``
    (message type 30), ``rinex`` (navigation header) or ``sim``; stamp = transmit time (or the
    start of the recording for ``rinex``/``sim``)."""

    stamp_ns: int
    alpha: tuple[float, float, float, float]
    beta: tuple[float, float, float, float]
    source: str


@dataclass
class GnssIf:
    """``/gnss/if`` (navscope_msgs/msg/GnssIf): a block of IF samples.

    ``format``: ``cf32`` (complex float32), ``ci8`` (interleaved int8 I/Q), ``i8`` (real int8),
    ``i2`` (packed 2-bit). ``stamp_ns`` is the time of the first sample.
    """

    stamp_ns: int
    sample_rate_hz: float
    if_freq_hz: float
    format: str
    samples: bytes


@dataclass
class DeviceRaw:
    """``/device/<name>/raw`` (navscope_msgs/msg/DeviceRaw): raw bytes as read from a device."""

    stamp_ns: int
    data: bytes


@dataclass
class TextEvent:
    """``/truth/events`` and ``/events``-like records: level (INFO, WARN, ERROR) and text."""

    stamp_ns: int
    level: str
    text: str


@dataclass
class TruthState:
    """``/truth/state`` (navscope_msgs/msg/TruthState): simulated or reference navigation state.

    Position geodetic (deg, deg, ellipsoidal m) and local ENU metres about the scenario origin;
    velocity NED m/s; device attitude as quaternion body FRD -> NED (w, x, y, z); device heading
    (Euler/EASR, degrees from north clockwise); walking direction degrees (NaN when not walking);
    floor index. NaN marks what a reference does not provide.
    """

    stamp_ns: int
    lat_deg: float
    lon_deg: float
    height_m: float
    pos_enu_m: tuple[float, float, float]
    vel_ned_mps: tuple[float, float, float] = NAN3
    quat_wxyz_frd2ned: tuple[float, float, float, float] = (float("nan"),) * 4
    heading_deg: float = float("nan")
    walking_heading_deg: float = float("nan")
    floor: int = 0


@dataclass
class TruthGnss:
    """``/truth/gnss`` (navscope_msgs/msg/TruthGnss): per-satellite truth of one epoch (simulation).

    Arrays over the satellites: true geometric range m, satellite-motion (+ satellite clock)
    Doppler Hz, user-motion Doppler Hz, receiver-oscillator Doppler Hz, and the code phase of the
    received C/A code in chips at ``stamp_ns`` (for IF truth). Doppler positive = approaching.
    """

    stamp_ns: int
    prn: np.ndarray
    range_m: np.ndarray
    doppler_sat_hz: np.ndarray
    doppler_user_hz: np.ndarray
    doppler_rx_clock_hz: np.ndarray
    code_phase_chips: np.ndarray
    cn0_dbhz: np.ndarray
