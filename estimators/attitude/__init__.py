"""Attitude estimation: strapdown, levelling, magnetometer calibration, IKF/HKF drift-free filter
(thesis §3.2, §4.2, §4.3)."""
