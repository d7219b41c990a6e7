"""ROS 2 message definitions (``ros2msg`` concatenated form) embedded in every recording.

Standard types keep their ROS 2 names so Rerun's and Foxglove's importers understand them; the
rest are navscope's own ``navscope_msgs/msg/*`` types. Every navscope type starts with a
``std_msgs/Header`` so the device time (``header.stamp``, UTC) of any message can be read at the
same byte offset.
"""

from __future__ import annotations

SEP = "=" * 80

_DEPS = {
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec",
    "geometry_msgs/Quaternion": "float64 x\nfloat64 y\nfloat64 z\nfloat64 w",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Twist": "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular",
    "sensor_msgs/NavSatStatus": (
        "int8 STATUS_NO_FIX=-1\nint8 STATUS_FIX=0\nint8 STATUS_SBAS_FIX=1\nint8 STATUS_GBAS_FIX=2\n"
        "int8 status\nuint16 SERVICE_GPS=1\nuint16 SERVICE_GLONASS=2\nuint16 SERVICE_COMPASS=4\n"
        "uint16 SERVICE_GALILEO=8\nuint16 service"
    ),
    "navscope_msgs/SatelliteStatus": (
        "string system\nuint8 prn\nfloat64 cn0_dbhz\nfloat64 elevation_deg\nfloat64 azimuth_deg\n"
        "bool used"
    ),
}

_MAIN = {
    "sensor_msgs/msg/Imu": (
        "std_msgs/Header header\ngeometry_msgs/Quaternion orientation\n"
        "float64[9] orientation_covariance\ngeometry_msgs/Vector3 angular_velocity\n"
        "float64[9] angular_velocity_covariance\ngeometry_msgs/Vector3 linear_acceleration\n"
        "float64[9] linear_acceleration_covariance",
        ["std_msgs/Header", "builtin_interfaces/Time", "geometry_msgs/Quaternion",
         "geometry_msgs/Vector3"],
    ),
    "sensor_msgs/msg/MagneticField": (
        "std_msgs/Header header\ngeometry_msgs/Vector3 magnetic_field\n"
        "float64[9] magnetic_field_covariance",
        ["std_msgs/Header", "builtin_interfaces/Time", "geometry_msgs/Vector3"],
    ),
    "sensor_msgs/msg/Temperature": (
        "std_msgs/Header header\nfloat64 temperature\nfloat64 variance",
        ["std_msgs/Header", "builtin_interfaces/Time"],
    ),
    "sensor_msgs/msg/FluidPressure": (
        "std_msgs/Header header\nfloat64 fluid_pressure\nfloat64 variance",
        ["std_msgs/Header", "builtin_interfaces/Time"],
    ),
    "sensor_msgs/msg/NavSatFix": (
        "uint8 COVARIANCE_TYPE_UNKNOWN=0\nuint8 COVARIANCE_TYPE_APPROXIMATED=1\n"
        "uint8 COVARIANCE_TYPE_DIAGONAL_KNOWN=2\nuint8 COVARIANCE_TYPE_KNOWN=3\n"
        "std_msgs/Header header\nsensor_msgs/NavSatStatus status\nfloat64 latitude\n"
        "float64 longitude\nfloat64 altitude\nfloat64[9] position_covariance\n"
        "uint8 position_covariance_type",
        ["std_msgs/Header", "builtin_interfaces/Time", "sensor_msgs/NavSatStatus"],
    ),
    "geometry_msgs/msg/TwistStamped": (
        "std_msgs/Header header\ngeometry_msgs/Twist twist",
        ["std_msgs/Header", "builtin_interfaces/Time", "geometry_msgs/Twist",
         "geometry_msgs/Vector3"],
    ),
    "nmea_msgs/msg/Sentence": (
        "std_msgs/Header header\nstring sentence",
        ["std_msgs/Header", "builtin_interfaces/Time"],
    ),
    "navscope_msgs/msg/GpsQuality": (
        "std_msgs/Header header\nuint8 fix_type\nfloat64 hdop\nfloat64 vdop\nfloat64 pdop\n"
        "uint8 num_sats_used\nnavscope_msgs/SatelliteStatus[] satellites",
        ["std_msgs/Header", "builtin_interfaces/Time", "navscope_msgs/SatelliteStatus"],
    ),
    "navscope_msgs/msg/GnssRaw": (
        "std_msgs/Header header\nfloat64 rcv_tow_s\nuint16 week\nuint8[] system\nuint8[] prn\n"
        "string[] signal\nfloat64[] pseudorange_m\nfloat64[] carrier_phase_cycles\n"
        "float64[] doppler_hz\nfloat64[] cn0_dbhz\nfloat64[] lock_time_s\n"
        "float64[] pseudorange_std_m",
        ["std_msgs/Header", "builtin_interfaces/Time"],
    ),
    "navscope_msgs/msg/GpsEphemeris": (
        "std_msgs/Header header\nuint8 prn\nuint16 week\nfloat64 toe_s\nfloat64 toc_s\n"
        "float64 af0_s\nfloat64 af1_sps\nfloat64 af2_sps2\nfloat64 tgd_s\nfloat64 sqrt_a_sqrtm\n"
        "float64 e\nfloat64 i0_rad\nfloat64 omega0_rad\nfloat64 omega_rad\nfloat64 m0_rad\n"
        "float64 delta_n_radps\nfloat64 idot_radps\nfloat64 omegadot_radps\nfloat64 cuc_rad\n"
        "float64 cus_rad\nfloat64 crc_m\nfloat64 crs_m\nfloat64 cic_rad\nfloat64 cis_rad\n"
        "uint16 iode\nuint16 iodc\nuint8 health\nfloat64 ura_m\nfloat64 fit_interval_h\n"
        "float64 adot_mps\nfloat64 delta_n_dot_radps2",
        ["std_msgs/Header", "builtin_interfaces/Time"],
    ),
    "navscope_msgs/msg/GpsIono": (
        "std_msgs/Header header\nfloat64[4] alpha\nfloat64[4] beta\nstring source",
        ["std_msgs/Header", "builtin_interfaces/Time"],
    ),
    "navscope_msgs/msg/GnssIf": (
        "std_msgs/Header header\nfloat64 sample_rate_hz\nfloat64 if_freq_hz\nstring format\n"
        "uint8[] samples",
        ["std_msgs/Header", "builtin_interfaces/Time"],
    ),
    "navscope_msgs/msg/DeviceRaw": (
        "std_msgs/Header header\nuint8[] data",
        ["std_msgs/Header", "builtin_interfaces/Time"],
    ),
    "navscope_msgs/msg/TextEvent": (
        "std_msgs/Header header\nstring level\nstring text",
        ["std_msgs/Header", "builtin_interfaces/Time"],
    ),
    "navscope_msgs/msg/TruthGnss": (
        "std_msgs/Header header\nuint8[] prn\nfloat64[] range_m\nfloat64[] doppler_sat_hz\n"
        "float64[] doppler_user_hz\nfloat64[] doppler_rx_clock_hz\nfloat64[] code_phase_chips\n"
        "float64[] cn0_dbhz",
        ["std_msgs/Header", "builtin_interfaces/Time"],
    ),
    "navscope_msgs/msg/TruthState": (
        "std_msgs/Header header\nfloat64 lat_deg\nfloat64 lon_deg\nfloat64 height_m\n"
        "float64[3] pos_enu_m\nfloat64[3] vel_ned_mps\nfloat64[4] quat_wxyz_frd2ned\n"
        "float64 heading_deg\nfloat64 walking_heading_deg\nint32 floor",
        ["std_msgs/Header", "builtin_interfaces/Time"],
    ),
}


def definition(schema_name: str) -> str:
    """The concatenated ``ros2msg`` definition of ``schema_name`` with its dependencies."""
    body, deps = _MAIN[schema_name]
    parts = [body] + [f"{SEP}\nMSG: {dep}\n{_DEPS[dep]}" for dep in deps]
    return "\n".join(parts) + "\n"


SCHEMA_NAMES = tuple(_MAIN)
