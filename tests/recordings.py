"""Small synthetic recordings for tests of the I/O and replay layers (not a simulator: a walk on
a circle with exact kinematics, enough to exercise every topic type)."""

from __future__ import annotations

import numpy as np
import pymap3d

from estimators.frames import euler_zyx_to_quat
from estimators.gnss.ephemeris import GpsEphemeris
from recorders import cdr
from recorders import messages as m
from recorders.mcap_io import RecordingWriter

T0_NS = 1_700_000_000_000_000_000
ORIGIN = (43.5605, 1.4685, 150.0)


def circle_walk(duration_s: float = 60.0, rate_hz: float = 100.0, radius_m: float = 20.0,
                speed_mps: float = 1.4):
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    omega = speed_mps / radius_m
    north, east = radius_m * np.sin(omega * t), radius_m * (1 - np.cos(omega * t))
    heading = np.arctan2(np.cos(omega * t) * 0 + np.sin(omega * t) * 1, np.cos(omega * t))
    lat, lon, h = pymap3d.ned2geodetic(north, east, np.zeros_like(t), *ORIGIN)
    return t, north, east, heading, lat, lon, h, omega


def sample_messages():
    """One message of every type (for round-trip tests)."""
    eph = GpsEphemeris(prn=5, week=2300, toe_s=7200.0, toc_s=7200.0, af0_s=1e-5, af1_sps=1e-12,
                       af2_sps2=0.0, tgd_s=-1e-8, sqrt_a_sqrtm=5153.7, e=0.01, i0_rad=0.96,
                       omega0_rad=1.0, omega_rad=0.5, m0_rad=0.1, delta_n_radps=4e-9,
                       idot_radps=1e-10, omegadot_radps=-8e-9, cuc_rad=1e-6, cus_rad=2e-6,
                       crc_m=200.0, crs_m=20.0, cic_rad=1e-7, cis_rad=-1e-7, iode=12, iodc=12)
    return [
        ("/imu", m.Imu(T0_NS, (0.1, -0.2, 9.81), (0.01, 0.02, -0.03), (0.0, 0.0, 0.6, 0.8))),
        ("/imu", m.Imu(T0_NS + 10_000_000, (0.1, -0.2, 9.81), (0.01, 0.02, -0.03), None)),
        ("/imu/mag", m.MagneticField(T0_NS, (2.2e-5, -1e-6, -3.6e-5))),
        ("/imu/temperature", m.Temperature(T0_NS, 31.5)),
        ("/baro", m.FluidPressure(T0_NS, 99_876.5)),
        ("/gps/fix", m.NavSatFix(T0_NS, *ORIGIN, m.FIX_GPS, (1.0, 0, 0, 0, 1.0, 0, 0, 0, 4.0), 2)),
        ("/gps/velocity", m.GpsVelocity(T0_NS, (0.5, 1.2, -0.01))),
        ("/gps/quality", m.GpsQuality(T0_NS, 3, 1.2, 1.8, 2.1, 7, [
            m.SatelliteStatus("G", 5, 42.0, 55.0, 120.0, True),
            m.SatelliteStatus("E", 11, 33.5, 12.0, 300.0, False)])),
        ("/gps/nmea", m.NmeaSentence(T0_NS, "$GPGGA,120000.00,4333.63,N,00128.11,E,1,07,1.2,"
                                            "150.0,M,49.0,M,,*6F")),
        ("/gnss/raw", m.GnssRaw(T0_NS, 345600.0, 2300, np.array([71, 69], np.uint8),
                                np.array([5, 11], np.uint8), ["1C", "1B"],
                                np.array([2.1e7, 2.3e7]), np.array([1.1e8, 1.2e8]),
                                np.array([-1234.5, 2345.6]), np.array([42.0, 33.5]),
                                np.array([10.0, 2.5]), np.array([3.0, 5.0]))),
        ("/gnss/ephemeris", m.Ephemeris(T0_NS, eph)),
        ("/gnss/iono", m.GpsIono(T0_NS, (9.313e-09, 1.49e-08, -5.96e-08, -1.192e-07),
                                 (88064.0, 49152.0, -131072.0, -327680.0), "lnav")),
        ("/gnss/if", m.GnssIf(T0_NS, 4e6, 0.0, "ci8", bytes(range(256)))),
        ("/device/mti/raw", m.DeviceRaw(T0_NS, b"\xfa\xff\x36\x00\xcb")),
        ("/truth/events", m.TextEvent(T0_NS, "INFO", "magnetic disturbance start")),
        ("/truth/gnss", m.TruthGnss(T0_NS, np.array([5, 11], np.uint8), np.array([2.1e7, 2.3e7]),
                                    np.array([-1200.0, 2300.0]), np.array([3.5, -2.0]),
                                    np.array([80.0, 80.0]), np.array([512.25, 13.5]),
                                    np.array([44.0, 22.0]))),
        ("/truth/state", m.TruthState(T0_NS, *ORIGIN, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0),
                                      (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0)),
    ]


def write_circle_recording(path, duration_s: float = 60.0, **writer_kw) -> dict:
    """IMU, magnetometer, barometer, 1 Hz GPS (fix, velocity, quality) and truth of a circle walk.
    Returns the columns written, for comparisons."""
    t, north, east, heading, lat, lon, h, omega = circle_walk(duration_s)
    stamps = T0_NS + np.round(t * 1e9).astype(np.int64)
    n = len(t)
    quat = euler_zyx_to_quat(np.zeros(n), np.zeros(n), heading)
    # FLU device frame: specific force +g up; yaw rate about z up is -omega (clockwise turn)
    accel = np.column_stack([np.zeros(n), 1.4 * omega * np.ones(n), 9.81 * np.ones(n)])
    gyro = np.column_stack([np.zeros(n), np.zeros(n), -omega * np.ones(n)])
    imu = {"stamp_ns": stamps, "accel_mps2": accel, "gyro_radps": gyro}
    truth = {"stamp_ns": stamps, "lat_deg": lat, "lon_deg": lon, "height_m": h,
             "pos_enu_m": np.column_stack([east, north, np.zeros(n)]),
             "vel_ned_mps": np.column_stack([1.4 * np.cos(heading), 1.4 * np.sin(heading),
                                             np.zeros(n)]),
             "quat_wxyz_frd2ned": quat, "heading_deg": np.degrees(heading),
             "walking_heading_deg": np.degrees(heading), "floor": np.zeros(n, np.int32)}
    with RecordingWriter(path, overwrite=True, **writer_kw) as w:
        w.write_columns("/imu", m.Imu, imu)
        w.write_columns("/imu/mag", m.MagneticField,
                        {"stamp_ns": stamps, "field_T": np.tile([2.2e-5, 0.0, -3.6e-5], (n, 1))})
        w.write_columns("/baro", m.FluidPressure,
                        {"stamp_ns": stamps[::4], "pressure_Pa": np.full(len(stamps[::4]), 1e5)})
        w.write_columns("/truth/state", m.TruthState, truth)
        for i in range(0, n, 100):
            w.write("/gps/fix", m.NavSatFix(int(stamps[i]), lat[i] + 1e-5, lon[i], h[i]))
            w.write("/gps/velocity", m.GpsVelocity(int(stamps[i]), (
                1.4 * np.sin(heading[i]), 1.4 * np.cos(heading[i]), 0.0)))
            w.write("/gps/quality", m.GpsQuality(int(stamps[i]), 3, 1.1, 1.5, 1.9, 8))
    return {"imu": imu, "truth": truth}


# -- what a recorder hands the live view -----------------------------------------------------------
LIVE_CLASSES = {"/imu": m.Imu, "/imu/mag": m.MagneticField, "/imu/temperature": m.Temperature,
                "/baro": m.FluidPressure, "/baro/temperature": m.Temperature,
                "/gps/fix": m.NavSatFix, "/gps/velocity": m.GpsVelocity}
LIVE_TOPICS = [*LIVE_CLASSES, "/gps/quality"]


def live_items(block) -> list[tuple[str, object, int]]:
    """The device topics of a loaded recording as the recorder's decoded ``(topic, message,
    host receive ns)`` items, in receive order."""
    items = []
    for topic, cls in LIVE_CLASSES.items():
        cols = block.columns.get(topic)
        if cols is not None and len(cols["stamp_ns"]):
            items += [(topic, msg, int(t)) for msg, t in
                      zip(cdr.columns_to_messages(cls, cols), cols["log_time_ns"], strict=True)]
    items += [("/gps/quality", q, int(q.stamp_ns)) for q in block.messages.get("/gps/quality", [])]
    items.sort(key=lambda x: x[2])
    return items


def live_windows(items, window_ns: int = 200_000_000) -> list[list]:
    """``items`` cut into windows of host receive time (the live view's ``window_s``)."""
    windows: dict[int, list] = {}
    for item in items:
        windows.setdefault((item[2] - items[0][2]) // window_ns, []).append(item)
    return list(windows.values())
